"""``swarmpid demo``: the paper's experiment end to end, with waves, figures and a summary.

Runs the scenarios of :mod:`tb.app.scenarios` on the mixed-signal bridge (RTL of the core + analog
models of the paper's three channels), and writes into the output folder:

* ``<scenario>.vcd``: the core's digital signals and the analog nets (plant outputs, references,
  errors, PID outputs, PWM duty) as VCD ``real`` variables, in one file;
* ``<scenario>.gtkw``: a GTKWave save file grouping them per channel;
* ``fig4_swarm.png``, ``fig8_momentary.png``, ``fig9_sustained.png``, ``fig10_gains.png``,
  ``contention.png``: the paper's figures, redrawn from the runs;
* ``summary.json``: the table printed at the end, machine-readable.

The files replace an earlier demo's in that folder as one set, built in the folder's hidden
``.swarmpid`` staging folder (with every temporary file) and moved into place at the end
(:mod:`tb.io.output_set`): an interrupted or failed run leaves the earlier set as it was, and a
second run into the same folder is refused while one runs.
"""

import contextlib
import json
import os
import sys
import tempfile
import time
from fractions import Fraction

import numpy as np

from tb.app import figures, scenarios
from tb.bridge.evaluation import Evaluator
from tb.io.atomic import atomic_write
from tb.studies.linear_check import linear_check, top_code_warning
from tb.studies.power_budget import budget_lines, run_budget
from tb.studies.tune_report import fitness_maximum, metrics_record, step_warnings
from tb.io.output_set import OutputSet
from tb.io.progress import Progress
from tb.io.vcd_read import read_vcd_header
from tb.io.vcd_time import TimeBase
from tb.io.vcd_write import AnalogVcdWriter, merge_vcd, write_gtkw

__all__ = ["run_and_write_scenario", "run_demo", "result_warnings", "table_lines"]


# -- waves ---------------------------------------------------------------------------------

def _analog_nets(result):
    """``{name: (times_s, values)}`` of every channel's analog nets in a bridge run."""
    b, run = result.bridge, result.run
    nets = {}
    for i, ch in enumerate(b.analog):
        samples = run.analog[i]
        name = ch.name
        t0 = np.array([0.0])
        if samples:
            ticks, vm, e, u = (np.array(x) for x in zip(*samples))
        else:
            ticks, vm, e, u = (np.zeros(0),) * 4
        t = np.concatenate([t0, ticks * b.clock_period])
        first_v = ch.v_ref
        vm = np.concatenate([[first_v], vm])
        e = np.concatenate([[0.0], e])
        act = ch.channel.actuator
        u0 = ch.loop.actuator_inverse(ch.loop.plant.operating_point(output=ch.v_ref).actuator)
        u = np.concatenate([[u0], u])
        v_act = np.asarray(act.apply(u), float)
        duty = (v_act - act.v_min) / (act.v_max - act.v_min)
        nets[f"analog.{name}.v_meas"] = (t, vm)
        # the reference: the set point, with the live experiment's test-step dips
        refs = [(tick, v) for tick, c, v in getattr(run, "references", []) if c == i]
        nets[f"analog.{name}.v_ref"] = (
            np.concatenate([t0, [tick * b.clock_period for tick, _ in refs]]),
            np.array([ch.set_point] + [v for _, v in refs]))
        nets[f"analog.{name}.error"] = (t, e)
        nets[f"analog.{name}.pid_out"] = (t, u)
        nets[f"analog.{name}.pwm_duty"] = (t, duty)
    return nets


#: the bridge harness's bit player (``bench.top.player``, 2 bits per window
#: tick): the sensor streams the analog side preloads, left out of the VCD unless asked for
PLAYER_NETS = ("*.player[[]*]",)


def _write_waves(result, where, digital_vcd, full_vcd=False):
    """The merged VCD and the GTKWave file of ``result`` into ``where`` (a :class:`_Where`);
    returns the merged VCD's final path and its variable count. Without ``full_vcd`` the
    VCD leaves out :data:`PLAYER_NETS`."""
    name = result.name
    end = result.run.ticks * result.bridge.clock_period
    writer = AnalogVcdWriter(timescale="1 ns")
    for net, (t, v) in _analog_nets(result).items():
        writer.add(net, t, v)
    analog = os.path.join(where.work, f"{name}.analog.vcd")
    try:
        writer.write(analog, end_time=end)
        vcd_path = os.path.join(where.stage, f"{name}.vcd")
        merged = merge_vcd(digital_vcd, analog, vcd_path,
                           comments=[_time_base(result).comment()],
                           exclude=() if full_vcd else PLAYER_NETS)
    finally:
        with contextlib.suppress(OSError):
            os.unlink(analog)
    groups = {}
    for i, ch in enumerate(result.bridge.analog):
        groups[ch.name] = [f"analog.{ch.name}.*"]
    # the core's ports by exact name (globs ending in * also took Amaranth's internal copies,
    # select$23, and the struct views, \\select[0]); aliases are left out by write_gtkw
    groups["control"] = ["bench.top.select", "bench.top.\\state[[]*]", "bench.top.kp",
                         "bench.top.ki", "bench.top.kd", "*core.out_of_band",
                         "bench.top.tuner_busy", "*core.evals_actual", "bench.top.test_offset",
                         "*core.experiment_phase", "bench.top.measure_start"]
    gtkw_path = os.path.join(where.stage, f"{name}.gtkw")
    write_gtkw(vcd_path, gtkw_path, groups, strict=False, end_time=merged.end_time)
    final_vcd = os.path.join(where.final, f"{name}.vcd")
    if where.stage != where.final:
        _retarget_gtkw(gtkw_path, final_vcd, os.path.join(where.final, f"{name}.gtkw"))
    header = read_vcd_header(vcd_path)
    return final_vcd, len(header.vars)


def _time_base(result):
    """The run's three time bases (:class:`tb.io.vcd_time.TimeBase`) for the VCD header."""
    b = result.bridge
    return TimeBase(Fraction(repr(float(b.clock_period))), int(result.te),
                    tuple((ch.name, float(ch.tick_seconds)) for ch in b.analog))


def _retarget_gtkw(path, vcd, gtkw):
    """Point a GTKWave save file written in the staging folder at the files' final paths."""
    with open(path) as f:
        lines = f.read().splitlines(keepends=True)
    for i, line in enumerate(lines):
        if line.startswith("[dumpfile] "):
            lines[i] = f'[dumpfile] "{os.path.abspath(vcd)}"\n'
        elif line.startswith("[savefile] "):
            lines[i] = f'[savefile] "{os.path.abspath(gtkw)}"\n'
    with open(path, "w") as f:
        f.writelines(lines)


class _Where:
    """Where a scenario's files go: ``stage`` (written there), ``final`` (named there),
    ``work`` (temporaries) -- the three folders of an :class:`~tb.io.output_set.OutputSet`,
    or one plain folder (``stage == final``; temporaries in a hidden folder inside it)."""

    def __init__(self, out):
        if isinstance(out, OutputSet):
            self.stage, self.final, self.work = out.new, out.out, out.work
            self._tmp = None
        else:
            self.stage = self.final = os.fspath(out)
            self._tmp = tempfile.TemporaryDirectory(prefix=".swarmpid-work-", dir=self.stage)
            self.work = self._tmp.name

    def close(self):
        if self._tmp is not None:
            self._tmp.cleanup()


def run_and_write_scenario(func, out_dir, *, full_vcd=False, **kwargs):
    """Run one bridge scenario and write its waves (``<name>.vcd``, ``<name>.gtkw``).

    Parameters
    ----------
    func : callable
        ``func(progress=..., vcd=path, **kwargs)`` runs the scenario, dumping the digital
        signals to the VCD ``path``, and returns a :class:`tb.app.scenarios.ScenarioResult`
        (the functions of :mod:`tb.app.scenarios`, or a closure over
        :func:`tb.app.scenario_file.run_scenario`).
    out_dir : str or tb.io.output_set.OutputSet
        Existing folder for the merged VCD (digital signals and analog nets) and the GTKWave
        save file, or the output set of a run (the files are staged in it, and named by their
        final paths). The temporary VCDs go to the folder's (the set's) work folder.
    full_vcd : bool
        Keep the bit player (:data:`PLAYER_NETS`) in the VCD.
    **kwargs
        Passed on to ``func`` (bridge parameter overrides).

    Returns
    -------
    tb.app.scenarios.ScenarioResult
        The result, its ``notes`` extended by ``wall`` (seconds of simulation), ``vcd`` (the
        merged VCD's path) and ``vcd_vars`` (its variable count).
    """
    where = _Where(out_dir)
    digital = os.path.join(where.work, "digital.vcd")
    try:
        t = time.perf_counter()
        result = func(progress=True, vcd=digital, **kwargs)
        sim_wall = time.perf_counter() - t
        vcd_path, nvars = _write_waves(result, where, digital, full_vcd)
    finally:
        with contextlib.suppress(OSError):
            os.unlink(digital)
        where.close()
    result.notes["wall"] = sim_wall
    result.notes["vcd"] = vcd_path
    result.notes["vcd_vars"] = nvars
    return result


# -- figures -------------------------------------------------------------------------------

def _figures(results, out_dir):
    """The demo's figures (:mod:`tb.app.figures`) into ``out_dir``; returns their paths."""
    return figures.draw_demo_figures(results, out_dir)


# -- summary -------------------------------------------------------------------------------

def result_warnings(ev, codes, metrics):
    """The warnings ``swarmpid tune`` gives a result, for the codes a demo channel ends on:
    its step experiment (``metrics``, :meth:`Evaluator.metrics`) never settles inside the
    window, or a gain sits on its top code (list of str, maybe empty)."""
    top = (1 << ev.gain_bits) - 1
    on_top = [n for n, c in zip(("kp", "ki", "kd"), codes) if c == top]
    return step_warnings(metrics_record(metrics)) + (
        [top_code_warning(on_top, top)] if on_top else [])


def _summary(results):
    rows = []
    scenario_of = {"momentary": {0: "load"}, "sustained": {0: "load"},
                   "contention": {0: "load", 1: "draught", 2: "drag"}}
    for name, res in results.items():
        b = res.bridge
        for i, ch in enumerate(b.analog):
            scen = scenario_of[name].get(i)
            if scen is None:
                continue
            tunes = [t for t in res.run.tunes if t["channel"] == i]
            served = any(d["select"][0] >> i & 1 for d in res.run.digital)
            before = scenarios.SLUGGISH
            after = tunes[-1]["result_codes"] if tunes else before
            ev = Evaluator(ch.name, window_ticks=b.window, scenario=scen,
                           controller=b.controller, parts=b.parts)
            m_before, m_after = ev.metrics(before), ev.metrics(after)
            g_before = [float(x) for x in ev.gains(np.array(before))]
            g_after = [float(x) for x in ev.gains(np.array(after))]
            f_before, f_after = (int(f) for f in ev.fitness(np.array([before, after])))
            # the best of all codes under the event (~1-2 s a channel): only where a tune ran
            f_opt = int(ev.table().min()) if tunes else None
            rows.append({
                "scenario": name, "channel": ch.name, "event": scen,
                "window_ticks": int(b.window),
                "fitness_before": f_before, "fitness_after": f_after, "fitness_optimum": f_opt,
                "warnings": result_warnings(ev, after, m_after),
                "tier": "PSO (tier 2)" if tunes else ("PID (tier 1)" if served else "none"),
                "codes_before": list(before), "codes_after": list(after),
                "gains_before": g_before, "gains_after": g_after,
                "iae_before": m_before["iae"], "iae_after": m_after["iae"],
                "overshoot_before": m_before["overshoot"],
                "overshoot_after": m_after["overshoot"],
                "tuning_te": (sum(t["end"] - t["start"] for t in tunes) / res.te) if tunes
                else 0.0,
                "evaluations": sum(t["evals_actual"] for t in tunes),
                # the live experiment: share of the tune spent in its guards, and the largest
                # deviation of the plant from its set point during the tune
                "guard_share": (sum(t.get("guard_ticks", 0) for t in tunes)
                                / max(1, sum(t["end"] - t["start"] for t in tunes))) if tunes
                else 0.0,
                "max_deviation_V": max((t.get("max_deviation", 0.0) for t in tunes),
                                       default=0.0),
                "waiting_ticks": res.notes.get("waiting_ticks", {}).get(ch.name),
            })
    return rows


def _budgets(results, outs):
    """Per scenario, :func:`tb.studies.power_budget.run_budget` of its run (each channel's
    loop crossover at the codes it holds at the end, from the linear check; the core's
    toggles from its VCD, staged in ``outs``)."""
    crossover = {}
    out = {}
    for name, res in results.items():
        b, run = res.bridge, res.run
        f_loop = []
        for i, ev in enumerate(b.evaluators):
            codes = tuple(run.digital[-1]["store"][i]) if run.digital else scenarios.SLUGGISH
            key = (ev.channel.name, codes)
            if key not in crossover:
                wc = linear_check(ev, codes)["crossover_rad_s"]
                # no gain crossover (a loop gain under 1 everywhere): the tick rate / 100
                crossover[key] = wc / (2 * np.pi) if wc else 0.01 / ev.tick_seconds
            f_loop.append(crossover[key])
        out[name] = run_budget(b, run, f_loop, outs.stage(os.path.basename(res.notes["vcd"])))
    return out


def _print_table(rows, te):
    """The demo's table of ``rows`` (:func:`_summary`), its legend and the results' warnings
    (``te``: ticks per time equivalent)."""
    for line in table_lines(rows, te):
        print(line)


def table_lines(rows, te):
    """The lines :func:`_print_table` prints."""
    head = (f"{'scenario':<11}{'channel':<9}{'event':<9}{'tier':<14}{'codes':<25}"
            f"{'Kp, Ki, Kd after':<26}{'F before->after':<17}{'IAE before->after':<22}"
            f"{'F/F_opt':<9}{'OS% b->a':<14}{'tune t.e.':>9}{'evals':>7}{'guard%':>7}")
    lines = [head, "-" * len(head)]
    for r in rows:
        codes = f"{tuple(r['codes_before'])}->{tuple(r['codes_after'])}"
        g = r["gains_after"]
        gains = f"{g[0]:.3g}, {g[1]:.3g}/s, {g[2]:.3g}s"
        fit = f"{r['fitness_before']}->{r['fitness_after']}"
        iae = f"{r['iae_before']:.3g}->{r['iae_after']:.3g}"
        os_ = f"{r['overshoot_before']:.1f}->{r['overshoot_after']:.1f}"
        opt = r.get("fitness_optimum")
        q = f"{r['fitness_after'] / opt:.2f}" if opt else "-"
        lines.append(f"{r['scenario']:<11}{r['channel']:<9}{r['event']:<9}{r['tier']:<14}"
                     f"{codes:<25}{gains:<26}{fit:<17}{iae:<22}{q:<9}{os_:<14}"
                     f"{r['tuning_te']:>9.1f}{r['evaluations']:>7}"
                     f"{100 * r['guard_share']:>7.0f}")
    windows = sorted({r["window_ticks"] for r in rows})
    for w in windows:
        lines.append(
            f"F: the chip's fitness of the codes in a step experiment under the event (the "
            f"replica), a count of pulses over the {w}-tick window, no unit, lower is better, "
            f"at most {fitness_maximum({'window_ticks': w})} (one |e| and one overshoot pulse "
            f"per tick)")
    lines.append("IAE: the integral of |error| over the same step experiment, in V s; F/F_opt: "
                 "F after against the best F of all the codes under the event (1.00: the tune "
                 "found the optimum; rows without a tune: -); OS%: the step experiment's "
                 "overshoot in % of the step; tune t.e.: tuning time in time equivalents "
                 f"(1 t.e. = {te} ticks); evals: plant experiments")
    for r in rows:
        lines += [f"warning: {r['scenario']} {r['channel']} {tuple(r['codes_after'])}: {w}"
                  for w in r["warnings"]]
    return lines


#: the demo's scenarios, in run order
PLAN = ("momentary", "sustained", "contention")
#: the figures it may draw (``fig4_swarm.png`` only when the sustained run tuned)
FIGURES = ("fig4_swarm.png", "fig8_momentary.png", "fig9_sustained.png", "fig10_gains.png",
           "contention.png")
#: every file a demo run may write: one set (key ``demo``) of its output folder
FILES = tuple(f"{n}.{ext}" for n in PLAN for ext in ("vcd", "gtkw")) + FIGURES + ("summary.json",)


def _run_into(outs, mode, overrides):
    """Run the scenarios and stage their files in ``outs``; return ``(results, summary)``."""
    start = time.perf_counter()
    progress = Progress(sys.stderr)
    results = {}
    funcs = {"momentary": (scenarios.momentary, {}),
             "sustained": (scenarios.sustained, {"mode": mode}),
             "contention": (scenarios.contention, {"mode": "replica"})}
    for k, name in enumerate(PLAN, 1):
        func, kwargs = funcs[name]
        progress.note(f"[{k}/{len(PLAN)}] {name} ...")
        res = run_and_write_scenario(func, outs, **kwargs, **overrides)
        results[name] = res
        progress.note(f"      {res.run.ticks} ticks in {res.notes['wall']:.1f} s "
                      f"({res.run.ticks / res.notes['wall']:.0f} ticks/s, {res.run.wakes} "
                      f"analog wake-ups); {len(res.run.tunes)} tune(s); staged "
                      f"{os.path.basename(res.notes['vcd'])}")
    progress.note("figures ...")
    figures = [outs.final(os.path.basename(p)) for p in _figures(results, outs.new)]
    rows = _summary(results)
    progress.note("power budget ...")
    budgets = _budgets(results, outs)
    wall = time.perf_counter() - start
    summary = {"rows": rows, "wall_seconds": wall,
               "time_equivalent_ticks": results["sustained"].te,
               "t_o_ticks": results["sustained"].bridge.t_o_ticks,
               "pso": results["sustained"].bridge.pso_params,
               "input_sync": results["sustained"].bridge.core_params["input_sync"],
               "switch_regs": results["sustained"].bridge.core_params["switch_regs"],
               "controller": results["sustained"].bridge.controller,
               "parts": results["sustained"].bridge.parts,
               "momentary_tuner_called": results["momentary"].notes["tuner_called"],
               "sustained_live_experiment": results["sustained"].bridge.live_experiment,
               "sustained_fitness": results["sustained"].notes["fitness"],
               "sustained_guard_share": results["sustained"].notes["guard_share"],
               "power_budget": budgets,
               "contention_order": results["contention"].notes["order"],
               "contention_waiting_ticks": results["contention"].notes["waiting_ticks"],
               "files": [p for r in results.values()
                         for p in (r.notes["vcd"], r.notes["vcd"][:-4] + ".gtkw")] + figures}
    with atomic_write(outs.stage("summary.json")) as f:
        json.dump(summary, f, indent=1, default=float)
    return results, summary


def run_demo(out_dir, mode="online", overrides=None):
    """Run every scenario; write waves, figures and ``summary.json`` into ``out_dir``.

    The files replace an earlier demo's as one set (:class:`tb.io.output_set.OutputSet`): an
    interrupted or failed run leaves the earlier files as they were.
    """
    with OutputSet(out_dir) as outs:
        outs.prepare(FILES)
        results, summary = _run_into(outs, mode, overrides or {})
        outs.commit({"demo": [n for n in FILES if os.path.exists(outs.stage(n))]})
    print()
    core = results["sustained"].bridge.core_params
    chip = (f"{core['input_sync']}-flop synchronisers" if core["input_sync"]
            else "no synchronisers") + (", registered switches" if core["switch_regs"]
                                        else ", unregistered switches")
    if results["sustained"].bridge.controller == "saturating":
        chip += ", PID stages on their rails"
    if results["sustained"].bridge.parts == "chip":
        chip += ", a chip's parts"
    print(f"swarmpid demo: the paper's experiment (N=3 channels, M=1 PID block, one PSO tuner, "
          f"{chip}; 1 time equivalent = {results['sustained'].te} ticks, t_o = 3 t.e.)")
    _print_table(summary["rows"], results["sustained"].te)
    print()
    for line in budget_lines(summary["power_budget"]):
        print(line)
    print("adaptive: each op-amp biased for the bandwidth its stage must keep (weak inversion: "
          "GBW ~ bias), at least 1 % of its 17 uA; fixed: 17 uA each; comparators alike in "
          "both; load power excluded (tb/studies/power_budget.py)")
    print()
    print(f"momentary pulse: tuner called: {summary['momentary_tuner_called']}")
    sus = results["sustained"]
    for k, (tune, fits) in enumerate(zip(sus.run.tunes, sus.notes["fitness"])):
        live = sus.bridge.live_experiment
        # the tuned channel's own guard length (channel_guard_shifts)
        shifts = (live or {}).get("channel_guard_shifts") or ()
        shift = shifts[tune["channel"]] if shifts else 0
        how = ("live experiments (test step, guard "
               f"{live['guard_ticks'] << shift}..{live['guard_timeout'] << shift} ticks): "
               f"{100 * sus.notes['guard_share'][k]:.0f} % of the tune in guards, "
               f"{tune['guard_timeouts']} timed out; " if live else "")
        print(f"sustained tune {k + 1}: {tune['end'] - tune['start']} ticks, {how}measured "
              f"fitness {min(fits, default=0)}..{max(fits, default=0)} over {len(fits)} "
              f"experiments; largest deviation from the set point "
              f"{tune['max_deviation']:.3f} V")
    print(f"contention: served in order {', '.join(summary['contention_order'])}; waiting "
          + ", ".join(f"{k} {v / results['contention'].te:.1f} t.e." for k, v in
                      summary["contention_waiting_ticks"].items() if v is not None))
    print(f"wrote {len(summary['files']) + 1} files (VCD, GTKWave, PNG, summary.json) into "
          f"{out_dir}/ in {summary['wall_seconds']:.1f} s")
    return 0
