"""The figures of ``swarmpid demo`` and ``swarmpid scenario``, drawn from scenario results.

Every function takes :class:`tb.app.scenarios.ScenarioResult` objects (a bridge run and what it
means) and draws only what the run recorded (no figure reruns anything); the same result gives
the same PNG bytes. Times are in the paper's time equivalents (t.e.: one nominal PSO iteration,
``particles x window`` ticks).

* :func:`swarm_figure` (``fig4_swarm.png``, paper Fig. 4): every particle's Kp, Ki, Kd code per
  iteration with the global best's codes, and below the fitness of every plant experiment per
  iteration, the iteration's best and the global best so far.
* :func:`momentary_figure` (``fig8_momentary.png``, Fig. 8): the motor's ``v_meas`` against the
  reference and the comparator band during the load pulse, the error, and when the PID block
  was connected; the title says what the run did (connected, back in band, released before
  ``t_o`` or not, tuner called or not).
* :func:`sustained_figure` (``fig9_sustained.png``, Fig. 9): the motor's error with the
  disturbance onset, the band, the tune's span and the moment the new codes were installed,
  and the fitness the chip measured in each experiment of the tune (iterations on the top
  axis).
* :func:`gains_figure` (``fig10_gains.png``, Fig. 10): the Kp, Ki and Kd codes on the block's
  switches in three panels (physical gains on the right axis), the tuning span marked.
* :func:`channels_figure` (``contention.png``, and ``<name>.png`` of a scenario run): per
  channel the error with its comparator band, the disturbance events, the spans it held the
  PID block and was tuned, the codes installed; below, which channel holds each block when.

:func:`swarm_history` gives the data of Fig. 4 (per candidate fitness, per iteration best,
global best) for tests and other callers; Fig. 4 is drawn in :mod:`tb.app.swarm_figure`.
"""

import os

import numpy as np

from tb.app.swarm_figure import (CODE_NAMES, fitness_of, integer_ticks, pyplot, swarm_figure,
                                 swarm_history)
from tb.io.atomic import atomic_path

__all__ = ["DEMO_FIGURES", "draw_demo_figures", "swarm_figure", "momentary_figure",
           "sustained_figure", "gains_figure", "channels_figure", "write_figure",
           "swarm_history", "describe_disturbance", "pyplot"]

#: demo figure file names and what draws each (``fig4_swarm.png`` only when a tune ran)
DEMO_FIGURES = ("fig4_swarm.png", "fig8_momentary.png", "fig9_sustained.png", "fig10_gains.png",
                "contention.png")
TE_LABEL = "time equivalents (1 t.e. = one nominal PSO iteration)"
#: units of the disturbance parameters of the channel presets (analog_models/channels.py)
_UNITS = {"load_torque": (1e3, "mN m"), "disturbance_torque": (1e3, "mN m"),
          "thermal_resistance": (1.0, "K/W"), "ambient": (1.0, "degC"),
          "load_inertia": (1.0, "kg m^2"), "axis_inertia": (1.0, "kg m^2")}


def write_figure(fig, path):
    """Save ``fig`` as a PNG at ``path`` atomically, close it; return ``path``."""
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    pyplot().close(fig)
    return path


def draw_demo_figures(results, out_dir):
    """Write the demo's figures of ``results`` (``{"momentary", "sustained", "contention"}``
    :class:`~tb.app.scenarios.ScenarioResult`) into ``out_dir``; return their paths."""
    written = []
    mom, sus, con = results["momentary"], results["sustained"], results["contention"]
    figs = [("fig8_momentary.png", momentary_figure(mom)),
            ("fig9_sustained.png", sustained_figure(sus)),
            ("fig10_gains.png", gains_figure(sus)),
            ("contention.png", channels_figure(
                con, "Contention: three channels disturbed at once, one PID block, one tuner"))]
    swarm = swarm_figure(sus)
    if swarm is not None:
        figs.insert(0, ("fig4_swarm.png", swarm))
    for name, fig in figs:
        written.append(write_figure(fig, os.path.join(out_dir, name)))
    return written


# -- the records, as series -----------------------------------------------------------------

def _te(result, ticks):
    return np.asarray(ticks, float) / result.te


def _series(result, i):
    """Ticks, v_meas, e of channel ``i``: the stepped samples, with the value held from the
    start (at rest on the set point) and to the end of the run (a channel at rest is not
    stepped, so its last sample holds)."""
    samples = result.run.analog[i]
    ch = result.bridge.analog[i]
    arr = np.array(samples, float).reshape(-1, 4)
    ticks, vm, e = arr[:, 0], arr[:, 1], arr[:, 2]
    end = float(result.run.ticks)
    ticks = np.concatenate([[0.0], ticks, [end]])
    vm = np.concatenate([[ch.set_point], vm, [vm[-1] if len(vm) else ch.set_point]])
    e = np.concatenate([[0.0], e, [e[-1] if len(e) else 0.0]])
    return ticks, vm, e


def _digital(result, key, pick):
    """Times (t.e.) and values of a digital record field, held to the end of the run."""
    dig = result.run.digital
    if not dig:
        return _te(result, [0, result.run.ticks]), [0, 0]
    t = [d["tick"] for d in dig] + [result.run.ticks]
    v = [pick(d[key]) for d in dig]
    return _te(result, t), v + [v[-1]]


def _spans(result, pred):
    """``[(from_tick, to_tick)]`` over which ``pred(digital record)`` held."""
    out, start = [], None
    for d in result.run.digital:
        on = bool(pred(d))
        if on and start is None:
            start = d["tick"]
        elif not on and start is not None:
            out.append((start, d["tick"]))
            start = None
    if start is not None:
        out.append((start, result.run.ticks))
    return out


def _holder(select):
    """The channel a block's select mask connects (-1: none)."""
    return select.bit_length() - 1 if select else -1


def _installs(result, i):
    """``[(tick, old codes, new codes)]``: every change of channel ``i``'s stored codes."""
    out, prev = [], None
    for d in result.run.digital:
        c = tuple(d["store"][i])
        if prev is not None and c != prev:
            out.append((d["tick"], prev, c))
        prev = c
    return out


def describe_disturbance(result, channel, scenario):
    """``"load_torque 2 mN m"``: what an event's disturbance changes on ``channel`` (an
    index), its size in the parameter's unit; ``"removed"`` for ``None``."""
    if scenario is None:
        return "removed"
    if isinstance(scenario, str):
        preset = result.bridge.analog[channel].channel
        changes = preset.scenarios.get(scenario, {})
        label = f"{scenario}: "
    else:
        changes, label = dict(scenario), ""
    parts = []
    for k, v in changes.items():
        scale, unit = _UNITS.get(k, (1.0, ""))
        parts.append(f"{k.replace('_', ' ')} {v * scale:g} {unit}".rstrip())
    return label + (", ".join(parts) or str(scenario))


# -- Fig. 8 ---------------------------------------------------------------------------------

def _pulse(result, i):
    """``(start_tick, end_tick or None, scenario)`` of channel ``i``'s first disturbance."""
    evs = [e for e in result.events if e.channel == i]
    on = next((e for e in evs if e.scenario is not None), None)
    if on is None:
        return None
    off = next((e.tick for e in evs if e.scenario is None and e.tick > on.tick), None)
    return on.tick, off, on.scenario


def _momentary_story(result, i=0):
    """What the run did around channel ``i``'s pulse, in words (from the records only)."""
    te, t_o = result.te, result.bridge.t_o_ticks
    pulse = _pulse(result, i)
    grants = _spans(result, lambda d: any(s >> i & 1 for s in d["select"]))
    words = []
    if pulse is None:
        return ["no disturbance"]
    start, end, _ = pulse
    if len(grants) > 1:
        # a release and a reconnect (the error left the band again after the release): each
        # later connection, so that the title agrees with the VCD's select lines
        again = ", ".join(f"{a / te:.2f}" for a, _ in grants[1:])
        words.append(f"PID block connected at t = {grants[0][0] / te:.1f}, released at "
                     f"t = {grants[0][1] / te:.2f} and connected again at t = {again}")
    elif grants:
        words.append(f"PID block connected at t = {grants[0][0] / te:.1f}")
    else:
        words.append("PID block never connected")
    oob = _spans(result, lambda d: d["out_of_band"] >> i & 1)
    stop = end if end is not None else result.run.ticks
    inside = sum(max(0, min(z, stop) - max(a, start)) for a, z in oob)
    share = inside / max(1, stop - start)
    words.append("error out of band for the whole pulse" if share > 0.99 else
                 f"error out of band for {100 * share:.0f} % of the pulse")
    if end is not None and oob and oob[-1][1] < result.run.ticks:
        back = oob[-1][1]
        words.append(f"error back in band at t = {back / te:.2f}"
                     + (" after the pulse" if back >= end else " during the pulse"))
    elif oob and oob[-1][1] >= result.run.ticks:
        words.append("error still out of band at the end")
    if grants:
        longest = max(b - a for a, b in grants)
        released = grants[-1][1] < result.run.ticks
        if released:
            words.append(f"{'finally ' if len(grants) > 1 else ''}released at "
                         f"t = {grants[-1][1] / te:.2f}, "
                         + (f"before t_o ({longest / te:.1f} < {t_o / te:g} t.e. connected)"
                            if longest < t_o else
                            f"after t_o ({longest / te:.1f} t.e. connected)"))
        else:
            words.append("not released")
    tunes = [t for t in result.run.tunes if t["channel"] == i]
    words.append("the tuner was called" if tunes else "the tuner was not called")
    return words


def momentary_figure(result, i=0):
    """Fig. 8: channel ``i``'s momentary pulse (a ``Figure``)."""
    plt = pyplot()
    ticks, vm, e = _series(result, i)
    ch = result.bridge.analog[i]
    t = _te(result, ticks)
    fig, ax = plt.subplots(3, 1, figsize=(8, 7), sharex=True,
                           gridspec_kw={"height_ratios": [2, 1.3, 1]})
    fig.subplots_adjust(left=0.12, right=0.97, top=0.86, bottom=0.08, hspace=0.1)
    pulse = _pulse(result, i)
    grants = _spans(result, lambda d: any(s >> i & 1 for s in d["select"]))
    ax[0].plot(t, vm, drawstyle="steps-post", lw=1, label=f"{ch.name} v_meas")
    ax[0].axhline(ch.set_point, color="k", lw=0.8, label="reference (set point)")
    ax[0].axhspan(ch.set_point - ch.band, ch.set_point + ch.band, color="g", alpha=0.15,
                  label=f"comparator band (+-{ch.band:.3g} V)", gid="band")
    ax[1].plot(t, e, drawstyle="steps-post", lw=1, color="C0")
    ax[1].axhspan(-ch.band, ch.band, color="g", alpha=0.15, gid="band-error")
    ax[1].axhline(0, color="k", lw=0.6)
    if pulse is not None:
        start, end, scen = pulse
        span = (start / result.te, (end if end is not None else result.run.ticks) / result.te)
        for a in ax[:2]:
            a.axvspan(*span, color="r", alpha=0.1, gid="pulse",
                      label=f"load pulse ({describe_disturbance(result, i, scen)})"
                      if a is ax[0] else None)
    if grants:
        deadline = (grants[0][0] + result.bridge.t_o_ticks) / result.te
        for a in ax:
            a.axvline(deadline, color="purple", ls=":", lw=1,
                      label="t_o after the connection" if a is ax[2] else None, gid="t_o")
    ax[0].set_ylabel(f"{ch.name} v_meas (V)")
    ax[0].legend(fontsize=7, loc="lower left")
    ax[1].set_ylabel("error e = v_ref - v_meas (V)")
    ax[2].step(*_digital(result, "select", lambda s: int(any(x >> i & 1 for x in s))),
               where="post", label=f"PID block on {ch.name}")
    ax[2].step(*_digital(result, "tuner_busy", lambda b: 0.5 * b), where="post",
               label="tuner busy (x0.5)")
    ax[2].set_ylabel("connected (1)\n/ tuner busy")
    ax[2].set_yticks([0, 0.5, 1])
    ax[2].set_xlabel(TE_LABEL)
    ax[2].legend(fontsize=7, loc="upper left")
    story = _momentary_story(result, i)
    head = "Fig. 8: momentary pulse"
    if pulse is not None:
        end = pulse[1]
        head += (f" t = {pulse[0] / result.te:g}.." + (f"{end / result.te:g}" if end else "end")
                 + f", t_o = {result.bridge.t_o_ticks / result.te:g} t.e.")
    lines = [""]                # the story's phrases, whole, packed into lines
    for k, phrase in enumerate(story):
        phrase += "," if k < len(story) - 1 else ""
        if lines[-1] and len(lines[-1]) + len(phrase) > 90:
            lines.append("")
        lines[-1] += (" " if lines[-1] else "") + phrase
    fig.suptitle(head + ":\n" + "\n".join(lines), fontsize=10)
    return fig


# -- Figs. 9 and 10 -------------------------------------------------------------------------

def _mark_run(axis, result, i, *, labels=True):
    """On a time axis of channel ``i``: its disturbance events, its tunes, its code installs."""
    te = result.te
    for e in result.events:
        if e.channel == i:
            what = describe_disturbance(result, i, e.scenario)
            axis.axvline(e.tick / te, color="r" if e.scenario is not None else "grey",
                         ls="--", lw=1, gid="onset" if e.scenario is not None else "removed",
                         label=(f"disturbance ({what})" if e.scenario is not None else
                                "disturbance removed") if labels else None)
    for k, tn in enumerate(t for t in result.run.tunes if t["channel"] == i):
        axis.axvspan(tn["start"] / te, tn["end"] / te, color="orange", alpha=0.2, gid="tuning",
                     label="PSO tuning" if labels and k == 0 else None)
    for k, (tick, old, new) in enumerate(_installs(result, i)):
        axis.axvline(tick / te, color="k", ls="-.", lw=1.2, gid="installed",
                     label=f"codes installed {old} -> {new}" if labels and k == 0 else None)


def sustained_figure(result, i=0):
    """Fig. 9: channel ``i``'s error through the tune, and each experiment's fitness."""
    plt = pyplot()
    ch = result.bridge.analog[i]
    ticks, _, e = _series(result, i)
    # the legends sit right of the panels, where they cover no trace and no point
    fig, ax = plt.subplots(2, 1, figsize=(10.5, 6.8), sharex=True,
                           gridspec_kw={"height_ratios": [1.4, 1]})
    fig.subplots_adjust(left=0.09, right=0.70, top=0.83, bottom=0.08, hspace=0.08)
    ax[0].plot(_te(result, ticks), e, drawstyle="steps-post", lw=0.8, color="C0",
               label=f"{ch.name} error e = v_ref - v_meas")
    ax[0].axhspan(-ch.band, ch.band, color="g", alpha=0.25,
                  label=f"comparator band (+-{ch.band:.3g} V)", gid="band")
    ax[0].axhline(0, color="k", lw=0.6)
    _mark_run(ax[0], result, i)
    _mark_run(ax[1], result, i, labels=False)
    ax[0].set_ylabel("error e (V)")
    ax[0].legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    tunes = [k for k, t in enumerate(result.run.tunes) if t["channel"] == i]
    starts = [tick for tick, _, words in result.run.stimulus if words is not None]
    fits = fitness_of(result)
    if tunes and sum(len(f) for f in fits) == len(starts):
        _fitness_panel(ax[1], result, starts, fits)
        _iteration_axis(ax[0], result, tunes[0])
    else:
        ax[1].text(0.5, 0.5, "no plant experiment recorded", ha="center",
                   transform=ax[1].transAxes)
    ax[1].set_ylabel("measured fitness\n(counts, lower is better)")
    ax[1].set_xlabel(TE_LABEL)
    live = result.bridge.live_experiment is not None
    res = [t for t in result.run.tunes if t["channel"] == i]
    after = (f"codes {res[-1]['init_codes']} -> {res[-1]['result_codes']}"
             if res else "no tune")
    final = e[-1]
    how = ("live experiments: the error dips are the test steps" if live
           else f"{result.bridge.mode} evaluation")
    fig.suptitle(f"Fig. 9: sustained disturbance on the {ch.name}, tuned by the PSO\n"
                 f"({how}); {after};\nfinal error {final:+.3g} V "
                 f"({'inside' if abs(final) < ch.band else 'OUTSIDE'} the band)", fontsize=10)
    return fig


def _iteration_axis(axis, result, tune):
    """A top axis on ``axis`` marking where each PSO iteration of tune ``tune`` began."""
    rec = result.run.tunes[tune]
    first = {}
    for c in result.run.candidates:
        if c[1] == rec["channel"] and rec["start"] <= c[0] <= rec["end"] \
                and c[2] is not None:
            first.setdefault(c[2], c[0])
    if not first:
        return
    top = axis.secondary_xaxis("top")
    top.set_xticks([first[k] / result.te for k in sorted(first)],
                   [str(k) if k % 2 == 0 or len(first) <= 12 else "" for k in sorted(first)],
                   fontsize=7)
    top.set_xlabel("PSO iteration (start)", fontsize=8)


def _fitness_panel(axis, result, starts, fits):
    """Each plant experiment's measured fitness at the start of its window, the tuner's best
    so far (how the tune converges) and the confirmation's two re-measurements (start codes,
    result)."""
    k, labelled = 0, False
    for tune, per_tune in zip(result.run.tunes, fits):
        n_conf = 2 if tune.get("confirmation") else 0
        t = _te(result, starts[k:k + len(per_tune)])
        n = len(per_tune) - n_conf
        f = np.asarray(per_tune[:n], dtype=float)
        # a guard that timed out: the window was played, but with invalidate_timeouts the
        # tuner was answered the worst fitness, so the point is not a candidate's score
        flags = tune.get("experiment_timed_out") or []
        out = np.zeros(n, dtype=bool)
        if len(flags) == len(per_tune) and (result.bridge.live_experiment or {}).get(
                "invalidate_timeouts", True):
            out = np.asarray(flags[:n], dtype=bool)
        axis.plot(t[:n][~out], f[~out], "o", ms=3, color="C0",
                  label="experiment" if k == 0 else None)
        if out.any():
            axis.plot(t[:n][out], f[out], "x", ms=6, mew=1.5, color="C3", gid="timed-out",
                      label=None if labelled else
                      "guard timed out: measured,\nbut the tuner was told\nthe worst fitness")
            labelled = True
        seen = np.where(out, np.inf, f)
        best = np.minimum.accumulate(seen)
        axis.step(t[:n], np.where(np.isfinite(best), best, np.nan), where="post", color="C3",
                  label="best so far" if k == 0 else None, gid="best-so-far")
        if n_conf:
            # the confirmation re-measures the start codes, then the tuner's result
            axis.plot(t[n:n + 1], per_tune[n:n + 1], "s", ms=5, color="C1",
                      label="confirmation: start codes" if k == 0 else None)
            axis.plot(t[n + 1:], per_tune[n + 1:], "D", ms=5, color="C2",
                      label="confirmation: result" if k == 0 else None)
        k += len(per_tune)
    axis.grid(alpha=0.3)
    axis.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))


def _gain_axis(axis, result, i, k):
    """A right axis on a code panel with the physical gain of its code ticks."""
    ev = result.bridge.evaluators[i]
    right = axis.twinx()
    right.set_ylim(axis.get_ylim())
    top = (1 << ev.gain_bits) - 1
    ticks = [c for c in axis.get_yticks() if 0 <= c <= top]
    gains = []
    for c in ticks:
        codes = [0, 0, 0]
        codes[k] = int(c)
        gains.append(float(ev.gains(np.array(codes))[k]))
    unit = ("", "/s", " s")[k]
    right.set_yticks(ticks, [f"{g:.3g}{unit}" for g in gains], fontsize=7)
    right.set_ylabel(f"{CODE_NAMES[k]}", fontsize=8)


def gains_figure(result, i=0):
    """Fig. 10: the codes on channel ``i``'s PID block, one panel per gain."""
    plt = pyplot()
    fig, ax = plt.subplots(3, 1, figsize=(8, 7), sharex=True)
    fig.subplots_adjust(left=0.09, right=0.9, top=0.9, bottom=0.08, hspace=0.1)
    top = (1 << result.bridge.evaluators[i].gain_bits) - 1

    def on_switches(codes_per_block, select_per_block, k):
        # the codes of the block that serves channel i (0 while none does)
        for c, s in zip(codes_per_block, select_per_block):
            if s >> i & 1:
                return c[k]
        return 0

    dig = result.run.digital
    t = _te(result, [d["tick"] for d in dig] + [result.run.ticks]) if dig else np.zeros(0)
    for k, name in enumerate(CODE_NAMES):
        v = [on_switches(d["codes"], d["select"], k) for d in dig]
        ax[k].step(t, v + v[-1:], where="post", lw=0.8, color=f"C{k}", gid=f"code-{k}",
                   label=f"{name} code on the switches")
        ax[k].set_ylim(-0.5, top + 0.5)
        integer_ticks(ax[k], "y")
        ax[k].set_ylabel(f"{name} code")
        _mark_run(ax[k], result, i, labels=(k == 0))
        ax[k].grid(alpha=0.3)
        _gain_axis(ax[k], result, i, k)
    ax[0].legend(fontsize=7, loc="upper right")
    ax[-1].set_xlabel(TE_LABEL + "; 0 while the block serves no channel")
    res = [tn for tn in result.run.tunes if tn["channel"] == i]
    ch = result.bridge.analog[i]
    g = ", ".join(f"{n} {float(x):.3g}" for n, x in zip(
        CODE_NAMES, result.bridge.evaluators[i].gains(np.array(res[-1]["result_codes"]))))\
        if res else ""
    fig.suptitle(f"Fig. 10: the {ch.name}'s Kp, Ki, Kd codes during the tune (right axes: "
                 f"physical gains)" + (f";\nresult {res[-1]['result_codes']}: {g} (Ki /s, "
                                       f"Kd s)" if res else ""), fontsize=10)
    return fig


# -- contention and scenario runs -----------------------------------------------------------

def channels_figure(result, title=None):
    """Every channel's error with its comparator band, its events, the spans it held a PID
    block (green) and was tuned (orange), its code installs and faults; the bottom panel: the
    channel each PID block serves over time. A ``Figure``."""
    plt = pyplot()
    b = result.bridge
    n = len(b.analog)
    blocks = len(result.run.digital[0]["select"]) if result.run.digital else 1
    height = 2.1 * n + 2.2
    fig, ax = plt.subplots(n + 1, 1, figsize=(11, height), sharex=True,
                           gridspec_kw={"height_ratios": [2] * n + [1.2]})
    fig.subplots_adjust(left=0.08, right=0.7, top=1 - 0.5 / height, bottom=0.6 / height,
                        hspace=0.3)
    te = result.te
    for i, axis in enumerate(ax[:n]):
        ch = b.analog[i]
        ticks, _, e = _series(result, i)
        axis.plot(_te(result, ticks), e, drawstyle="steps-post", lw=1, color="C0",
                  label="error e")
        axis.axhspan(-ch.band, ch.band, color="g", alpha=0.2, gid="band",
                     label=f"comparator band +-{ch.band:.3g} V")
        axis.axhline(0, color="k", lw=0.5)
        for k, (a, z) in enumerate(_spans(result, lambda d, i=i: any(
                s >> i & 1 for s in d["select"]))):
            axis.axvspan(a / te, z / te, ymin=0.93, ymax=1.0, color="C2", alpha=0.8,
                         gid="holds-block", label="holds a PID block" if k == 0 else None)
            if z - a < 0.02 * result.run.ticks:
                # a hold too short to see (a channel the block brings back in band at
                # once): say how long it was
                axis.annotate(f"held {(z - a) / te:.2g} t.e.", (z / te, 1.0),
                              xycoords=("data", "axes fraction"), xytext=(3, -9),
                              textcoords="offset points", fontsize=7, color="C2",
                              gid="short-hold")
        for k, (a, z) in enumerate(_spans(result, lambda d, i=i: d.get("faulted", 0) >> i & 1)):
            axis.axvspan(a / te, z / te, color="r", alpha=0.15, gid="faulted",
                         label="faulted" if k == 0 else None)
        _mark_run(axis, result, i)
        for tick, old, new in _installs(result, i):
            axis.annotate(f"{new}", (tick / te, 0), xytext=(3, 6), textcoords="offset points",
                          fontsize=7)
        final = e[-1]
        axis.set_ylabel(f"{ch.name} e (V)")
        codes = tuple(result.run.digital[-1]["store"][i]) if result.run.digital else "-"
        axis.set_title(f"{ch.name}: final error {final:+.3g} V, "
                       f"{'inside' if abs(final) < ch.band else 'OUTSIDE'} the band; codes "
                       f"{codes}", fontsize=8, loc="left")
        axis.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    own = ax[n]
    for blk in range(blocks):
        own.step(*_digital(result, "select", lambda s, blk=blk: _holder(s[blk])), where="post",
                 lw=1.5, label=f"PID block {blk}", gid=f"holder-{blk}")
    for k, (a, z) in enumerate(_spans(result, lambda d: d["tuner_busy"])):
        own.axvspan(a / te, z / te, color="orange", alpha=0.2,
                    label="tuner busy" if k == 0 else None)
    own.set_yticks(range(-1, n), ["none"] + [c.name for c in b.analog])
    own.set_ylim(-1.5, n - 0.5)
    own.set_ylabel("block serves")
    own.set_xlabel(TE_LABEL)
    own.grid(alpha=0.3)
    own.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    fig.suptitle(title or f"Scenario {result.name}: {n} channels, {blocks} PID block(s)",
                 fontsize=10)
    return fig
