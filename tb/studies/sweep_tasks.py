"""The sweep's tasks: plain tuples in, plain values out, module-level functions (they pickle),
each deterministic, so any executor (:func:`tb.studies.executors.execute`) gives the same
results.

Phase 1 (optima): :func:`table_task` (a slice of a fitness table), :func:`local_optimum_task`
(a local exhaustive search above ``table_max_bits``), :func:`tie_metrics_task` (the step
response of the codes tied at the optimum), :func:`synth_task` (the core's iCE40 resources).
Phase 2 (runs): :func:`runs_task` (tuner runs over a chunk of seeds).
"""

import numpy as np

from hdl.core import SwarmPidCore
from hdl.pso_tuner import PsoTunerModel
from hdl.verilog import to_verilog
from tb.studies.fitness_modes import BlockFitness, code_grid, make_evaluator
from tb.studies.synthesis import synth_ice40_report
from tb.studies.tuner_runs import (convergence_iteration, distinct, evals_to_best, quality,
                                   tuner_kwargs)

__all__ = ["model_key", "cached_evaluator", "realisable", "table_task", "LazyFitness", "local_optimum_task",
           "tie_metrics_task", "synth_task", "runs_task", "flat_index_codes", "LOCAL_RADIUS"]

#: Local optimum search box: +- codes per gain.
LOCAL_RADIUS = 4

_EVALUATORS = {}


def model_key(controller, parts="model"):
    """The one string that names a sweep's PID model in its tasks: the controller, with
    ``+chip`` for a chip's parts (``"saturating+chip"``)."""
    return controller if parts == "model" else f"{controller}+{parts}"


def cached_evaluator(plant, bits, controller="circuit"):
    """One :class:`~tb.bridge.evaluation.Evaluator` per (plant, bits, controller) per process
    (:func:`tb.studies.fitness_modes.make_evaluator`), so a worker builds it once for all the
    tasks it runs; ``controller`` is a :func:`model_key`."""
    key = (plant, bits, controller)
    if key not in _EVALUATORS:
        ctl, _, parts = controller.partition("+")
        _EVALUATORS[key] = make_evaluator(plant, gain_bits=bits, controller=ctl,
                                          parts=parts or "model")
    return _EVALUATORS[key]


def realisable(plant, bits, controller="circuit"):
    """None if the channel's PID can be built at ``bits``, else the reason (one line)."""
    try:
        cached_evaluator(plant, bits, controller)
    except ValueError as exc:
        return str(exc).splitlines()[0]
    return None


def flat_index_codes(i, bits):
    """The code triple at index ``i`` of a flat Kp-major fitness table of ``bits``-bit codes."""
    mask = (1 << bits) - 1
    return int(i >> (2 * bits)), int((i >> bits) & mask), int(i & mask)


def table_task(args):
    """Phase-1 task: fitness of the codes with ``kp`` in ``[kp_lo, kp_hi)``; returns the slice
    (int64, shape ``(kp_hi - kp_lo) * 2**(2B)``)."""
    plant, bits, kp_lo, kp_hi, controller = args
    ev = cached_evaluator(plant, bits, controller)
    g = np.arange(1 << bits)
    return ev.fitness(code_grid([np.arange(kp_lo, kp_hi), g, g]))


class LazyFitness(BlockFitness):
    """:class:`~tb.studies.fitness_modes.BlockFitness` of a sweep's (plant, bits,
    controller), on this process's :func:`cached_evaluator`: replica fitness computed on
    demand in aligned 8x8x8 blocks, cached.

    Callable on a code triple; :attr:`blocks` counts the blocks simulated.
    """

    def __init__(self, plant, bits, controller="circuit"):
        super().__init__(cached_evaluator(plant, bits, controller))
        self.plant, self.bits, self.controller = plant, bits, controller


def local_optimum_task(args):
    """Phase-1 task for ``bits > table_max_bits``: local exhaustive search around ``center``.

    Returns ``(codes, fitness, boxes_searched, codes_evaluated, tied_codes)``.
    """
    plant, bits, center, controller = args
    n = 1 << bits
    lazy = LazyFitness(plant, bits, controller)
    best_c, best_f, boxes, evaluated = None, None, 0, 0
    seen = {}
    c = tuple(int(x) for x in center)
    for _ in range(4):
        lo = [max(0, x - LOCAL_RADIUS) for x in c]
        hi = [min(n, x + LOCAL_RADIUS + 1) for x in c]
        codes, fit = lazy.box(lo, hi)
        boxes += 1
        evaluated += len(codes)
        for cc, ff in zip(map(tuple, codes.tolist()), fit.tolist()):
            seen[cc] = ff
        i = int(np.argmin(fit))
        if best_f is None or fit[i] < best_f:
            best_c, best_f = tuple(int(v) for v in codes[i]), int(fit[i])
        # re-centre while the best sits on a face of the box that is not the grid's edge
        on_face = any((best_c[d] == lo[d] and lo[d] > 0) or (best_c[d] == hi[d] - 1 and
                                                             hi[d] < n) for d in range(3))
        if not on_face or best_c == c:
            break
        c = best_c
    ties = sorted(cc for cc, ff in seen.items() if ff == best_f)
    return best_c, best_f, boxes, evaluated, ties


def tie_metrics_task(args):
    """Step metrics of the codes that share the optimum's fitness (the chip's count cannot
    tell them apart): ``(iae_min, iae_max, codes at iae_min, its overshoot %, its settling
    time)``."""
    plant, bits, ties, controller = args
    ev = cached_evaluator(plant, bits, controller)
    codes = np.asarray(ties, dtype=int).reshape(-1, 3)
    iae, ovs, st = [], [], []
    for lo in range(0, len(codes), 1024):
        res = ev.step_response(codes[lo:lo + 1024])
        m = res.metrics(y_final=ev.channel.v_final, y_initial=ev.channel.v_initial)
        iae.append(m["iae"])
        ovs.append(m["overshoot"])
        st.append(m["settling_time"])
    iae, ovs, st = (np.concatenate(x) for x in (iae, ovs, st))
    i = int(np.argmin(iae))
    return (float(iae.min()), float(iae.max()), tuple(int(c) for c in codes[i]),
            float(ovs[i]), float(st[i]))


def synth_task(args):
    """iCE40 resources of the digital core at ``bits`` with the preset's tuner (and tuner
    ``overrides``, ``args = (bits, preset[, overrides])``):
    ``{"lut4", "ff", "carry", "ram40", "mac16"}`` or ``{"error": message}``."""
    bits, preset = args[:2]
    overrides = args[2] if len(args) > 2 else ()
    kw = tuner_kwargs(preset, bits, 1, **dict(overrides))
    for key in ("gain_bits", "channels", "fitness_bits"):
        kw.pop(key, None)
    try:
        core = SwarmPidCore(gain_bits=bits, pso=kw)
        r = synth_ice40_report(to_verilog(core, name="swarmpid_core"))
    except (RuntimeError, OSError, ValueError) as exc:
        return {"error": str(exc).splitlines()[0] if str(exc) else type(exc).__name__}
    return {k: int(r[k]) for k in ("lut4", "ff", "carry", "ram40", "mac16")}


def _swarm_rows(res, **key):
    """The convergence study's rows of one tune: every particle's candidate per iteration,
    with the global best after it."""
    rows = []
    for it, (cands, evald) in enumerate(zip(res.history, res.evaluated)):
        gb = res.best_codes_history[it]
        for p, (c, e) in enumerate(zip(cands, evald)):
            rows.append({**key, "iteration": it, "particle": p, "kp": c[0], "ki": c[1],
                         "kd": c[2], "evaluated": int(e), "gbest_kp": gb[0],
                         "gbest_ki": gb[1], "gbest_kd": gb[2],
                         "gbest_fitness": res.best_history[it]})
    return rows


def runs_task(args):
    """Phase-2 task: tuner runs over a chunk of seeds.

    ``args = (study, plant, bits, preset, particles, iterations, seeds, init, table,
    optimum, controller[, overrides])``; ``table`` is the flat fitness table or None (lazy
    fitness); ``optimum`` the grid optimum's fitness; ``overrides`` ``(name, value)`` pairs
    of tuner parameters a study sets (:func:`tb.studies.sweep.plan`). Returns a list of row
    dicts, one per seed (for the convergence study one per particle and iteration).
    """
    (study, plant, bits, preset, particles, iterations, seeds, init, table, optimum,
     controller) = args[:11]
    overrides = args[11] if len(args) > 11 else ()
    n = 1 << bits
    if table is not None:
        fitness = np.asarray(table).reshape(n, n, n)
    else:
        fitness = LazyFitness(plant, bits, controller)
    rows = []
    for seed in seeds:
        kw = tuner_kwargs(preset, bits, seed, particles=particles, iterations=iterations,
                          **dict(overrides))
        res = PsoTunerModel(**kw).run(fitness, init)
        if study == "convergence":
            rows += _swarm_rows(res, study=study, plant=plant, bits=bits, preset=preset,
                                seed=seed)
            continue
        cfg = PsoTunerModel(**kw).config
        rows.append({
            "study": study, "plant": plant, "bits": bits, "preset": preset,
            "particles": cfg.particles, "iterations": cfg.iterations,
            "memo_bits": cfg.memo_bits, "eval_budget": cfg.eval_budget, "seed": seed,
            "fitness": res.fitness, "optimum": optimum, "hit": int(res.fitness <= optimum),
            "quality": quality(res.fitness, optimum), "evals_nominal": res.evals_nominal,
            "evals_actual": res.evals_actual, "memo_hits": res.memo_hits,
            "evals_distinct": distinct(res), "evals_to_best": evals_to_best(res),
            "convergence_iteration": convergence_iteration(res),
            "iterations_run": res.iterations_run, "kp": res.codes[0], "ki": res.codes[1],
            "kd": res.codes[2]})
    return rows
