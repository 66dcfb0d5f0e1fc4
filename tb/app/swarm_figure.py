"""Fig. 4 of the demo (``fig4_swarm.png``): the swarm's codes and fitness per iteration, and what
the figures share (matplotlib on Agg, the code names, integer ticks, each tune's measured
fitness).

:func:`swarm_history` gives the figure's data (per candidate fitness, per iteration best,
global best); :func:`replica_of_global_best` the replica fitness of a live tune's global best,
which the right axis shows.
"""

import dataclasses

import numpy as np

from tb.app.scenarios import experiment_fitness

__all__ = ["CODE_NAMES", "pyplot", "fitness_of", "swarm_history", "integer_ticks",
           "replica_of_global_best", "swarm_figure"]

CODE_NAMES = ("Kp", "Ki", "Kd")


def pyplot():
    """``matplotlib.pyplot`` on the Agg backend (imported on first use: ~0.5 s)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def fitness_of(result):
    """Per tune, the fitness of each plant experiment (``notes["fitness"]`` of a sustained
    run, else counted from the stimulus record)."""
    fits = result.notes.get("fitness")
    if fits is None or len(fits) != len(result.run.tunes):
        fits = experiment_fitness(result.run, result.bridge)
    return fits


def swarm_history(result, tune=0):
    """What the swarm of ``result``'s tune number ``tune`` did, per candidate and iteration.

    The chip measures one plant experiment per evaluated candidate, in order (after one of the
    start codes when no live experiment runs, and before the confirmation's two); a candidate
    not evaluated (unmoved, or a memo hit) has the fitness last measured for its codes.

    Returns
    -------
    dict or None
        ``None`` without that tune or without its candidates. Else ``iteration``, ``codes``,
        ``fitness`` (per candidate, ``None`` when not known), ``evaluated``; ``iterations``
        (sorted), ``iteration_best`` (lowest fitness of each iteration's candidates),
        ``global_best`` (the best so far after each iteration, the start codes' measurement
        included), ``global_best_codes`` (its codes: the first candidate reaching it, as the
        tuner's strict ``<``), ``init_fitness`` (the start codes' measurement or ``None``).
    """
    if tune >= len(result.run.tunes):
        return None
    rec = result.run.tunes[tune]
    ch = rec["channel"]
    cands = [c for c in result.run.candidates
             if c[1] == ch and rec["start"] <= c[0] <= rec["end"] and c[2] is not None]
    if not cands:
        return None
    fits = fitness_of(result)
    measured = list(fits[tune]) if tune < len(fits) else []
    n_conf = 2 if rec.get("confirmation") else 0
    n_eval = sum(1 for c in cands if c[5])
    extra = len(measured) - n_conf - n_eval
    init = measured[0] if extra == 1 else None
    it = iter(measured[extra:len(measured) - n_conf]) if extra in (0, 1) else iter(())
    seen, fitness = {}, []
    if init is not None:
        seen[tuple(rec["init_codes"])] = init
    for c in cands:
        f = next(it, None) if c[5] else seen.get(tuple(c[4]))
        if f is not None:
            seen[tuple(c[4])] = f
        fitness.append(f)
    iterations = sorted({c[2] for c in cands})
    best_f, best_c = init, tuple(rec["init_codes"]) if init is not None else None
    it_best, g_best, g_codes = [], [], []
    for k in iterations:
        fs = [(f, tuple(c[4])) for c, f in zip(cands, fitness) if c[2] == k and f is not None]
        it_best.append(min(f for f, _ in fs) if fs else None)
        for f, codes in fs:
            if best_f is None or f < best_f:
                best_f, best_c = f, codes
        g_best.append(best_f)
        g_codes.append(best_c)
    return {"iteration": [c[2] for c in cands], "codes": [tuple(c[4]) for c in cands],
            "fitness": fitness, "evaluated": [c[5] for c in cands], "iterations": iterations,
            "iteration_best": it_best, "global_best": g_best, "global_best_codes": g_codes,
            "init_fitness": init, "channel": ch}


def integer_ticks(axis, which="y"):
    """Integer tick positions on ``axis``'s ``which`` axis (codes, iterations)."""
    from matplotlib.ticker import MaxNLocator
    loc = MaxNLocator(integer=True, min_n_ticks=1)
    (axis.yaxis if which == "y" else axis.xaxis).set_major_locator(loc)



def replica_of_global_best(result, tune, history):
    """The replica fitness (:class:`~tb.bridge.evaluation.Evaluator`: the chip's step
    experiment on a copy of the plant, under the disturbance in force when the tune began) of
    the global best after each iteration and of the start codes: ``{"global_best": [...],
    "start": F}``, or ``None`` for a replica-mode run (its measurements are these already)."""
    b = result.bridge
    if b.mode == "replica":
        return None
    rec = result.run.tunes[tune]
    ch = rec["channel"]
    scenario = None
    for e in sorted(result.events, key=lambda e: e.tick):
        if e.channel == ch and e.tick <= rec["start"]:
            scenario = e.scenario
    ev = dataclasses.replace(b.evaluators[ch], scenario=scenario)
    codes = [tuple(rec["init_codes"])] + [c if c is not None else tuple(rec["init_codes"])
                                          for c in history["global_best_codes"]]
    f = [int(v) for v in ev.fitness(np.array(codes, dtype=np.int64))]
    return {"start": f[0], "global_best": f[1:]}


def swarm_figure(result, tune=0):
    """Fig. 4 of ``result``'s tune ``tune``: a ``Figure``, or ``None`` without one."""
    h = swarm_history(result, tune)
    if h is None:
        return None
    plt = pyplot()
    fig, ax = plt.subplot_mosaic([["kp", "ki", "kd"], ["fit", "fit", "fit"]],
                                 figsize=(11, 6.6))
    # fixed margins: a layout engine would double the time savefig takes
    fig.subplots_adjust(left=0.08, right=0.98, top=0.9, bottom=0.08, hspace=0.35, wspace=0.22)
    iters = np.array(h["iteration"], float)
    codes = np.array(h["codes"], float)
    ev = np.array(h["evaluated"], bool)
    ok = [k for k, c in enumerate(h["global_best_codes"]) if c is not None]
    for k, (key, label) in enumerate(zip(("kp", "ki", "kd"), CODE_NAMES)):
        a = ax[key]
        a.plot(iters[ev], codes[ev, k], ".", color="C0", alpha=0.5, label="particle (measured)")
        if (~ev).any():
            a.plot(iters[~ev], codes[~ev, k], "x", color="grey", alpha=0.6, ms=4,
                   label="particle (not re-measured)")
        a.step([h["iterations"][j] for j in ok], [h["global_best_codes"][j][k] for j in ok],
               where="post", color="C3", lw=1.8, label="global best", gid=f"gbest-{key}")
        a.set_title(f"{label} code of every particle")
        a.set_xlabel("iteration")
        a.set_ylabel(f"{label} code")
        integer_ticks(a, "y")
        integer_ticks(a, "x")
        a.grid(alpha=0.3)
    ax["kp"].legend(fontsize=7)
    a = ax["fit"]
    fit = np.array([np.nan if f is None else f for f in h["fitness"]], float)
    a.plot(iters[ev], fit[ev], ".", color="C0", alpha=0.5, label="experiment")
    a.plot(h["iterations"], [np.nan if f is None else f for f in h["iteration_best"]], "o-",
           color="C2", ms=4, lw=1, label="best of the iteration", gid="iteration-best")
    a.step(h["iterations"], [np.nan if f is None else f for f in h["global_best"]],
           where="post", color="C3", lw=1.8, label="global best so far", gid="gbest-fitness")
    if h["init_fitness"] is not None:
        a.axhline(h["init_fitness"], color="grey", ls=":", lw=1,
                  label=f"start codes {tuple(result.run.tunes[tune]['init_codes'])}")
    a.set_xlabel("iteration")
    a.set_ylabel("measured fitness\n(counts over the window, lower is better)")
    integer_ticks(a, "x")
    a.grid(alpha=0.3)
    handles, labels = a.get_legend_handles_labels()
    replica = replica_of_global_best(result, tune, h)
    if replica is not None:
        # what a live measurement cannot show by itself: how good the codes really are, on
        # the chip's own step experiment with a plant copy under the same disturbance
        r = a.twinx()
        r.step(h["iterations"], replica["global_best"], where="post", color="C1", ls="--",
               lw=1.4, label="global best's replica fitness (right axis)", gid="replica-gbest")
        r.axhline(replica["start"], color="C1", ls=":", lw=1,
                  label="start codes' replica fitness (right axis)")
        r.set_ylabel("replica fitness\n(step experiment on a plant copy)")
        top = max([replica["start"]] + replica["global_best"])
        r.set_ylim(0, 1.1 * top + 1)        # counts: from 0, so a small change looks small
        integer_ticks(r, "y")
        fig.subplots_adjust(right=0.91)     # room for the right axis' labels
        h2, l2 = r.get_legend_handles_labels()
        handles, labels = handles + h2, labels + l2
    a.legend(handles, labels, fontsize=7)
    last = h["global_best_codes"][-1]
    name = result.bridge.analog[h["channel"]].name
    fig.suptitle(f"Fig. 4: convergence of the swarm ({name}, {result.name} run): global best "
                 f"{last} at fitness {h['global_best'][-1]} after {len(h['iterations'])} "
                 f"iterations")
    return fig
