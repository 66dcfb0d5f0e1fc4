"""Tune one plant with the chip's PSO tuner: fitness table, tuner run, the result record.

The logic behind ``swarmpid tune`` (:mod:`tb.app.commands.tune`); the sweep
(:mod:`tb.studies.sweep`) and the benchmarks use its parts too: the plant specs
(:mod:`tb.studies.plants`), the fitness sources (:mod:`tb.studies.fitness_modes`), the tuner
runs on either engine (:mod:`tb.studies.tuner_runs`) and the record's text
(:mod:`tb.studies.tune_report`).

Fitness modes
-------------
``replica`` (default)
    :class:`tb.bridge.evaluation.Evaluator`: every candidate runs the same step experiment from the
    same state; up to 6 bits the whole ``2**(3B)`` table is computed once in batches and the
    tuner reads it (so ``--exhaustive`` costs nothing more); above, the fitness is simulated
    on demand in aligned 8x8x8 blocks (:class:`~tb.studies.fitness_modes.BlockFitness`) unless
    ``--exhaustive`` asks for the full table.
``online``
    :class:`~tb.studies.live_loop.LiveLoopExperiment`: the chip's live experiment
    (:mod:`hdl.live_experiment`) on one live loop. Each candidate answers a test step from
    near rest: a guard lowers the reference by the test step and holds the loop with the guard
    codes (the tuner's best so far, or the start codes) until the window comparator has been
    quiet for ``guard_ticks`` ticks in its rest band (``guard_band``: 1 % of the test step by
    default) or ``guard_timeout`` passed, then the reference steps back up and the
    candidate's window is counted. With the full step the measurement approximates the replica
    fitness up to how close to rest the guard ended, and the baseline (the start codes) is
    measured the same way. With ``confirm`` (default) the tuner's result is re-measured back
    to back with the start codes, under longer guards, before it is installed
    (:func:`~tb.studies.live_confirmation.confirm`): ``improved`` means *confirmed and installed*.
    The record's ``live`` object holds the plant time, the largest deviation from the set
    point and the guard statistics.
``online-square``
    :class:`~tb.studies.fitness_modes.OnlineEvaluator` (the earlier online mode, issue 13's
    "before"): the candidates run one after another on one live loop driven by a square-wave
    reference, each from the state the previous one left. Its fitness depends on the order of
    the candidates (it is not the replica fitness, and about twice as large: two steps).

Engines
-------
``model``: :class:`hdl.pso_tuner.PsoTunerModel` (bit-exact reference model, fast).
``rtl``: the :class:`hdl.pso_tuner.PsoTuner` component in Amaranth's simulator, each
``eval_start`` answered one cycle later from the same fitness
(:func:`tb.studies.tuner_runs.run_rtl`).
"""

import time

import numpy as np

from hdl.exhaustive_search import exhaustive_search
from hdl.pso_tuner import PsoTunerModel
from tb.io.progress import Progress
from tb.studies.baselines import compute_baselines
from tb.studies.fitness_modes import (BlockFitness, OnlineEvaluator, make_evaluator,
                                      physical_gains, sensor_record)
from tb.studies.live_confirmation import confirm as confirm_result
from tb.studies.live_loop import LiveLoopExperiment, plant_guard
# parse_plant, parse_tf, tf_channel and result_text are imported from here by the app's
# commands, tb.studies.faults and tests/analog: part of this module's API.
from tb.studies.plants import parse_plant, parse_tf, tf_channel
from tb.studies.linear_check import check_warnings, linear_check
from tb.studies.objectives import experiments_of
from tb.studies.tune_report import json_safe, metrics_record, result_text, step_warnings
from tb.studies.tuner_runs import (DEFAULT_INIT, ENGINES, convergence_iteration, distinct,
                                   evals_to_best, quality, run_tuner, tuner_kwargs)

__all__ = ["tune", "MODES", "TABLE_MAX_BITS", "parse_plant", "parse_tf",
           "tf_channel", "result_text"]

MODES = ("replica", "online", "online-square")
#: Largest bit count whose full fitness table ``tune`` computes without --exhaustive.
TABLE_MAX_BITS = 6


# --------------------------------------------------------------------------- tune
def _check_init_codes(init_codes, gain_bits):
    top = (1 << gain_bits) - 1
    init = tuple(int(c) for c in init_codes)
    if len(init) != 3 or not all(0 <= c <= top for c in init):
        raise ValueError(f"init codes must be 3 integers in 0..{top}, not {init_codes!r}")
    return init


def _fitness_table(ev, gain_bits, prog):
    """The replica fitness of every code, shape ``(n, n, n)``."""
    n = 1 << gain_bits
    if gain_bits > TABLE_MAX_BITS:
        prog.note(f"computing the fitness of all {n ** 3} codes at {gain_bits} bits "
                  f"(this takes long)")
    else:
        prog.note(f"computing the fitness table ({n ** 3} codes)")
    t_tab = time.perf_counter()
    table = ev.table().reshape(n, n, n)
    prog.note(f"table done in {time.perf_counter() - t_tab:.1f} s")
    return table


def _fitness_source(ev, mode, table, live):
    """What answers the tuner: the live loop (online modes), the table, or blocks on demand."""
    if mode == "online":
        return LiveLoopExperiment(ev, **live)
    if mode == "online-square":
        return OnlineEvaluator(ev)
    if table is not None:
        return table
    return BlockFitness(ev)


def _replica_fitness(ev, table, fitness, codes):
    if table is not None:
        return int(table[codes])
    if isinstance(fitness, BlockFitness):
        return fitness(codes)
    return int(ev.fitness(np.array([codes]))[0])


def _gains_record(gains):
    return dict(zip(("kp", "ki", "kd"), gains))


def _exhaustive_record(ev, table, gain_bits, replica_fit):
    """The grid optimum and how the tuner's result compares with it."""
    ex = exhaustive_search(lambda c: table.reshape(-1), gain_bits, vectorized=True)
    return {
        "codes": list(ex.codes), "fitness": int(ex.fitness), "n_optimal": ex.n_optimal,
        "gains": _gains_record(physical_gains(ev, ex.codes)),
        "metrics": metrics_record(ev.metrics(ex.codes)),
        "linear": linear_check(ev, ex.codes),
        "hit": bool(replica_fit == ex.fitness), "quality": ex.quality(replica_fit),
        "evaluations": ex.evaluations}


def _baseline_rows(ev, methods, table):
    """One record row per classical tuning rule, scored on the same fitness."""
    rows = []
    opt = int(table.min()) if table is not None else None
    for b in compute_baselines(ev, methods):
        rows.append({
            "method": b.method, "gains": None if b.gains is None else _gains_record(b.gains),
            "codes": None if b.codes is None else list(b.codes),
            "snapped_gains": None if b.snapped_gains is None else
            _gains_record(b.snapped_gains),
            "clipped": b.clipped, "fitness": b.fitness,
            "quality": None if b.fitness is None or opt is None else quality(b.fitness, opt),
            "metrics": None if b.metrics is None else metrics_record(b.metrics),
            "linear": None if b.codes is None else linear_check(ev, b.codes),
            "identification": b.identification, "note": b.note})
    return rows


def _tune_record(ev, res, replica_fit, *, plant, mode, preset, engine, seed, gain_bits,
                 model_cfg, init, tune_time, codes, improved):
    """The record's keys every tune has (documented in :mod:`tb.app.commands.tune`)."""
    kp, ki, kd = physical_gains(ev, codes)
    chk = linear_check(ev, codes)
    metrics = metrics_record(ev.metrics(codes))
    return {
        "plant": plant,
        "channel": ev.channel.name,
        "mode": mode,
        "preset": preset,
        "engine": engine,
        "seed": seed,
        "gain_bits": gain_bits,
        "tuner": {k: v for k, v in model_cfg.kwargs().items() if k != "channels"},
        "window_s": ev.channel.window,
        "window_ticks": ev.window_ticks,
        "tick_s": ev.tick_seconds,
        "ranges": dict(zip(("kp_max", "ki_max", "kd_max"), ev.ranges.maxima)),
        "init_codes": list(init),
        "init_fitness": res.init_fitness,
        "codes": list(codes),
        "gains": {"kp": kp, "ki": ki, "kd": kd},
        "fitness": res.fitness,
        "replica_fitness": replica_fit,
        "improved": improved,
        "metrics": metrics,
        "linear": chk,
        "warnings": step_warnings(metrics) + check_warnings(chk),
        "evaluations": {"nominal": res.evals_nominal, "actual": res.evals_actual,
                        "memo_hits": res.memo_hits, "distinct": distinct(res),
                        "to_best": evals_to_best(res)},
        "iterations_run": res.iterations_run,
        "convergence_iteration": convergence_iteration(res),
        "stopped_early": res.stopped_early,
        "tuner_cycles": res.cycles,
        "tune_time_s": tune_time,
        "notes": ev.channel.notes,
    }


def live_outcome(live, res, init, *, confirm=True):
    """What the chip installs after a tune in ``online`` mode.

    Parameters
    ----------
    live : LiveLoopExperiment
        The live loop the tuner ran on (the confirmation continues on it).
    res : PsoResult
        The tuner's result (its own do-no-harm: ``res.codes`` is ``init`` unless its best beat
        the baseline experiment).
    init : tuple of int
        The start codes.
    confirm : bool
        Re-measure the start codes and the tuner's result back to back under the protocol and
        install only on a strict improvement (:func:`tb.studies.live_confirmation.confirm`).

    Returns
    -------
    dict
        ``codes`` (installed), ``improved`` (bool: installed codes differ from the start, after
        the confirmation if asked), ``proposed_codes`` (the tuner's), ``confirmation`` (the
        check's record without its experiment records, or None).
    """
    proposed = tuple(res.codes)
    conf = None
    improved = bool(res.improved)
    if confirm and improved:
        conf = confirm_result(live, init, proposed)
        improved = conf["install"]
        conf = {k: v for k, v in conf.items() if k != "records"}
    return {"codes": proposed if improved else tuple(init), "improved": improved,
            "proposed_codes": proposed, "confirmation": conf}


def _live_record(live, res, outcome, table, init, tune_records):
    """The record's ``live`` object (online mode)."""
    rec = dict(live.summary())
    rec["tune_experiments"] = tune_records
    rec["parameters"] = live.parameters()
    rec["proposed_codes"] = list(outcome["proposed_codes"])
    rec["tuner_improved"] = bool(res.improved)
    rec["confirmation"] = outcome["confirmation"]
    if table is not None:
        f0, f1 = int(table[tuple(init)]), int(table[tuple(outcome["codes"])])
        rec["init_replica_fitness"] = f0
        rec["proposed_replica_fitness"] = int(table[tuple(outcome["proposed_codes"])])
        rec["improved_replica"] = f1 < f0
    return rec


def tune(plant="motor", *, mode="replica", preset="fast", engine="model", seed=1, gain_bits=4,
         kp_max=None, ki_max=None, kd_max=None, window=None, exhaustive=False, baselines=(),
         init_codes=DEFAULT_INIT, scenario=None, overrides=None, progress=None, live=None,
         confirm=True, objective="paper", sensor=None, controller="circuit", parts="model"):
    """Tune one plant; returns the result record (the JSON object of ``swarmpid tune``).

    Parameters
    ----------
    plant : str
        Plant spec (:func:`tb.studies.plants.parse_plant`).
    mode : {"replica", "online", "online-square"}
    preset : str
        A key of :data:`hdl.pso_tuner.PSO_PRESETS`.
    engine : {"model", "rtl"}
    seed : int
        LFSR seed, 1..65535.
    gain_bits : int
        2..8.
    kp_max, ki_max, kd_max, window : float, optional
        See :func:`tb.studies.plants.parse_plant`.
    exhaustive : bool
        Also compute the exhaustive optimum (replica table).
    baselines : sequence of str
        Methods of :data:`tb.studies.baselines.BASELINE_METHODS` to run beside the tuner.
    init_codes : tuple of int
        The channel's codes before the tune (evaluated first; default the registers' reset).
    scenario : str, optional
        A named disturbance of a preset channel.
    overrides : dict, optional
        Tuner parameters replacing the preset's (``particles``, ``iterations``, ...).
    progress : Progress, optional
    live : dict, optional
        ``online`` mode: arguments of :class:`~tb.studies.live_loop.LiveLoopExperiment`
        (``guard_ticks``, ``guard_timeout``, ``trip_ticks``, ``step_fraction``, ``band``,
        ``guard_codes``...; default :func:`~tb.studies.live_loop.plant_guard` of
        ``plant``: :data:`~tb.studies.live_loop.DEFAULT_GUARD`, the thermal channel's guards
        twice as long).
    confirm : bool
        ``online`` mode: confirm the result before installing it (:func:`live_outcome`).
    objective : str
        The fitness objective (:mod:`tb.studies.objectives`); one with a second (small-step)
        experiment needs ``mode="replica"``.
    sensor : dict, optional
        Sensor effects in the fitness experiment (:func:`tb.studies.fitness_modes.
        sensor_options`: the tachometer's ripple, white noise); ``mode="replica"`` only.
    controller : {"circuit", "saturating"}
        The PID model of the experiments (:class:`~tb.bridge.evaluation.Evaluator`): the
        circuit's linear model, or every stage on its rails (``online`` mode too: the live
        loop's scalar stepper runs the circuit's step; not ``online-square``).
    parts : {"model", "chip"}
        The circuit's design (:class:`~tb.bridge.evaluation.Evaluator`): resistors to 10 GOhm,
        or parts a chip has (:func:`~tb.bridge.evaluation.chip_circuit_for`).

    Returns
    -------
    dict
        Keys documented in :mod:`tb.app.commands.tune`.
    """
    t0 = time.perf_counter()
    if mode not in MODES:
        raise ValueError(f"unknown mode {mode!r}: choose replica, online or online-square")
    if engine not in ENGINES:
        raise ValueError(f"unknown engine {engine!r}: choose model or rtl")
    prog = progress or Progress(None)
    if controller not in ("circuit", "saturating"):
        raise ValueError(f"unknown controller {controller!r}: choose circuit or saturating")
    if controller == "saturating" and mode == "online-square":
        raise ValueError("controller 'saturating' needs --mode replica or online (the "
                         "square-wave loop steps the linear controller)")
    ev = make_evaluator(plant, gain_bits=gain_bits, kp_max=kp_max, ki_max=ki_max,
                        kd_max=kd_max, window=window, scenario=scenario, objective=objective,
                        sensor=sensor, controller=controller, parts=parts)
    if mode != "replica" and ev.effects:
        raise ValueError("sensor ripple and noise need --mode replica (the live loop's stepper "
                         "runs the averaged sensors)")
    if mode == "online-square" and (ev.small_step is not None or ev.late_weights):
        raise ValueError(f"objective {objective!r} needs --mode replica or online (the "
                         f"square-wave loop runs one unweighted window per candidate)")
    kwargs = tuner_kwargs(preset, gain_bits, seed, **(overrides or {}))
    model_cfg = PsoTunerModel(**kwargs).config       # validates (one-line messages)
    init = _check_init_codes(init_codes, gain_bits)
    # a full table up to TABLE_MAX_BITS (4096 codes in ~0.5 s at 4 bits, 262144 in ~40 s at
    # 6); above, replica fitness is simulated on demand in blocks unless --exhaustive asks
    need_table = (mode == "replica" and gain_bits <= TABLE_MAX_BITS) or exhaustive or \
        (bool(baselines) and gain_bits <= TABLE_MAX_BITS)
    table = _fitness_table(ev, gain_bits, prog) if need_table else None
    fitness = _fitness_source(ev, mode, table, dict(plant_guard(plant), **(live or {})))
    t_tune = time.perf_counter()
    prog.note(f"tuning {ev.channel.name} with preset {preset} ({model_cfg.particles} x "
              f"{model_cfg.iterations}, engine {engine}, mode {mode}, seed {seed})")
    res = run_tuner(kwargs, fitness, init, engine=engine,
                    progress=prog if (engine == "rtl" or mode != "replica") else None)
    outcome = {"codes": tuple(res.codes), "improved": bool(res.improved)}
    if mode == "online":
        n_tune = len(fitness.records)
        outcome = live_outcome(fitness, res, init, confirm=confirm)
    tune_time = time.perf_counter() - t_tune
    replica_fit = _replica_fitness(ev, table, fitness, outcome["codes"])
    out = _tune_record(ev, res, replica_fit, plant=plant, mode=mode, preset=preset,
                       engine=engine, seed=seed, gain_bits=gain_bits, model_cfg=model_cfg,
                       init=init, tune_time=tune_time, codes=outcome["codes"],
                       improved=outcome["improved"])
    if mode == "online":
        out["live"] = _live_record(fitness, res, outcome, table, init, n_tune)
    out["objective"] = {"name": objective, "beta_shift": ev.beta_shift,
                        "late_weights": ev.late_weights, "small_step": ev.small_step,
                        "stress_gain": ev.stress_gain,
                        "experiments_per_evaluation": experiments_of(objective)}
    out["sensor"] = sensor_record(ev)
    out["controller"] = controller
    out["parts"] = parts
    # the result's F / F_opt whenever the full table exists (the baselines' yardstick too)
    out["quality"] = None if table is None else quality(replica_fit, int(table.min()))
    out["fitness_optimum"] = None if table is None else int(table.min())
    if exhaustive:
        out["exhaustive"] = _exhaustive_record(ev, table, gain_bits, replica_fit)
    if baselines:
        prog.note(f"baselines: {', '.join(baselines)}")
        out["baselines"] = _baseline_rows(ev, baselines, table)
    if isinstance(fitness, OnlineEvaluator):
        out["online_windows"] = fitness.windows
    out["wall_time_s"] = time.perf_counter() - t0
    return json_safe(out)
