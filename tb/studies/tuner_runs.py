"""One run of the chip's PSO tuner on either engine, its parameters and its statistics.

Engines
-------
``model``: :class:`hdl.pso_tuner.PsoTunerModel` (bit-exact reference model, fast).
``rtl``: the :class:`hdl.pso_tuner.PsoTuner` component in Amaranth's simulator, each
``eval_start`` answered one cycle later from the same fitness (:func:`run_rtl`).
"""

import math

from amaranth.hdl import Elaboratable, Module, Signal
from amaranth.sim import Simulator

from hdl.pso_tuner import PSO_PRESETS, PsoResult, PsoTuner, PsoTunerModel, preset_for_bits
from tb.verif.pysim_memory import skip_empty_writes

__all__ = ["ENGINES", "DEFAULT_INIT", "check_preset", "tuner_kwargs", "run_tuner", "run_rtl",
           "distinct", "evals_to_best", "convergence_iteration", "quality"]

ENGINES = ("model", "rtl")
#: The channel's codes before the first tune: the gain registers' reset value.
DEFAULT_INIT = (0, 0, 0)


# --------------------------------------------------------------------------- parameters
def check_preset(preset):
    """Raise unless ``preset`` names a tuner preset.

    Parameters
    ----------
    preset : str
        A key of :data:`hdl.pso_tuner.PSO_PRESETS`.

    Raises
    ------
    ValueError
        ``unknown preset ...: choose one of ...``.
    """
    if preset not in PSO_PRESETS:
        raise ValueError(f"unknown preset {preset!r}: choose one of "
                         f"{', '.join(sorted(PSO_PRESETS))}")


def tuner_kwargs(preset, gain_bits, seed, **overrides):
    """Constructor arguments of the tuner for a preset at ``gain_bits`` with an LFSR seed.

    The presets' ``v_max`` (in codes, chosen at 4 bits) is scaled with the code range,
    ``v_max * (2**B - 1) / 15``, so the swarm keeps its speed relative to the grid (a B-bit
    chip is elaborated with that value; :func:`hdl.pso_tuner.preset_for_bits`). Used by
    ``swarmpid tune`` and by every sweep run, so both build the same tuner.

    Parameters
    ----------
    preset : str
        A key of :data:`hdl.pso_tuner.PSO_PRESETS`.
    gain_bits : int
    seed : int
        LFSR seed, 1..65535.
    **overrides
        Tuner parameters replacing the preset's (``particles``, ``iterations``,
        ``eval_budget``, ``v_max``...); a None value keeps the preset's.

    Returns
    -------
    dict
        Keyword arguments of :class:`~hdl.pso_tuner.PsoTunerModel` /
        :class:`~hdl.pso_tuner.PsoTuner`.

    Raises
    ------
    ValueError
        Unknown preset (:func:`check_preset`).
    """
    check_preset(preset)
    kw = preset_for_bits(preset, gain_bits,
                         **{k: v for k, v in overrides.items() if v is not None})
    kw["seed"] = seed
    return kw


# --------------------------------------------------------------------------- engines
def run_tuner(kwargs, fitness, init_codes=DEFAULT_INIT, *, engine="model", progress=None):
    """One tune with ``engine``.

    Parameters
    ----------
    kwargs : dict
        Tuner arguments (:func:`tuner_kwargs`).
    fitness : callable or numpy.ndarray
        A callable on code tuples or a table ``[kp, ki, kd]``.
    init_codes : tuple of int
    engine : {"model", "rtl"}
    progress : Progress, optional
        Told of every evaluation (model with a callable fitness) or iteration (rtl).

    Returns
    -------
    PsoResult
    """
    if engine not in ENGINES:
        raise ValueError(f"unknown engine {engine!r}: choose model or rtl")
    if engine == "model":
        model = PsoTunerModel(**kwargs)
        if progress is None or hasattr(fitness, "shape"):
            return model.run(fitness, init_codes)
        cfg = model.config
        total = cfg.particles * cfg.iterations
        gen = model.tune(init_codes)
        n = 0
        try:
            codes = next(gen)
            while True:
                f = fitness(codes)
                n += 1
                progress.update(n, total, "evaluations")
                codes = gen.send(f)
        except StopIteration as stop:
            return stop.value
    fn = fitness
    if hasattr(fitness, "shape"):
        table = fitness
        fn = lambda c: int(table[c])       # noqa: E731
    return run_rtl(kwargs, fn, init_codes, progress=progress)


class _BusyCounter(Elaboratable):
    """The tuner under test and a count of its own busy cycles."""

    def __init__(self, dut):
        self.dut = dut
        self.busy_cycles = Signal(32)

    def elaborate(self, platform):
        m = Module()
        m.submodules.dut = dut = self.dut
        # Waiting for the memo sweep is not the tuner's own work (PsoResult.cycles).
        with m.If(dut.port.busy & ~dut.memo_wait):
            m.d.sync += self.busy_cycles.eq(self.busy_cycles + 1)
        return m


def _best_history(evaluated, requests, answers):
    """Global best fitness and codes after each iteration, from the answers in request order
    (ties keep the older best, as in the RTL; a memo hit never beats the best)."""
    best_hist, best_codes_hist = [], []
    gbf, gb, j = None, None, 0
    for it_eval in evaluated:
        for e in it_eval:
            if e:
                f, c = answers[j], requests[j]
                if gbf is None or f < gbf:
                    gbf, gb = f, c
                j += 1
        best_hist.append(gbf)
        best_codes_hist.append(gb)
    return best_hist, best_codes_hist


def run_rtl(kwargs, fitness, init_codes, *, progress=None):
    """One tune on the :class:`PsoTuner` RTL in Amaranth's simulator.

    Every ``eval_start`` is answered with ``fitness(codes)`` one cycle later
    (``fitness_valid`` in the cycle after ``eval_start``); ``kwargs`` are the tuner's
    arguments (:func:`tuner_kwargs`). Returns a
    :class:`~hdl.pso_tuner.PsoResult` built from what the RTL showed: the result port, the
    counters, every request (``eval_start``) and every candidate (``cand_strobe``); the
    best-fitness history is reconstructed from the answers (ties keep the older best, as in
    the RTL; a memo hit never beats the best). ``cycles`` are the busy cycles minus the fitness
    and memo-sweep waits.
    """
    dut = PsoTuner(**kwargs)
    cfg = dut.config
    top = _BusyCounter(dut)
    skip_empty_writes()      # a disabled write port costs nothing (pysim_memory)
    sim = Simulator(top)
    sim.add_clock(1e-6)
    out = {}
    total = cfg.particles * cfg.iterations

    async def bench(ctx):
        ctx.set(dut.port.init_kp, init_codes[0])
        ctx.set(dut.port.init_ki, init_codes[1])
        ctx.set(dut.port.init_kd, init_codes[2])
        ctx.set(dut.port.start, 1)
        await ctx.tick()
        ctx.set(dut.port.start, 0)
        requests, answers, history, evaluated, waits = [], [], [], [], 0
        while True:
            es, kp, ki, kd, it, done = await ctx.tick().sample(
                dut.eval_start, dut.cand_kp, dut.cand_ki, dut.cand_kd, dut.iteration,
                dut.port.done).until(dut.cand_strobe | dut.port.done)
            if done:
                break
            codes = (int(kp), int(ki), int(kd))
            while len(history) <= it:
                history.append([])
                evaluated.append([])
            history[it].append(codes)
            evaluated[it].append(bool(es))
            if progress is not None and len(history[it]) == cfg.particles:
                progress.update((it + 1) * cfg.particles, total, f"iteration {it + 1}")
            if not es:
                continue
            f = int(fitness(codes))
            requests.append(codes)
            answers.append(f)
            ctx.set(dut.fitness, f)
            ctx.set(dut.fitness_valid, 1)
            await ctx.tick()
            ctx.set(dut.fitness_valid, 0)
            waits += 1
        out.update(
            codes=(ctx.get(dut.port.kp), ctx.get(dut.port.ki), ctx.get(dut.port.kd)),
            improved=bool(ctx.get(dut.port.improved)), fitness=ctx.get(dut.best_fitness),
            init_fitness=ctx.get(dut.init_fitness), evals_nominal=ctx.get(dut.evals_nominal),
            evals_actual=ctx.get(dut.evals_actual), iterations_run=ctx.get(dut.iteration) + 1,
            memo_hits=ctx.get(dut.memo_hits),
            cycles=ctx.get(top.busy_cycles) - waits, requests=requests, answers=answers,
            history=history, evaluated=evaluated)

    sim.add_testbench(bench)
    sim.run()
    best_hist, best_codes_hist = _best_history(out["evaluated"], out["requests"],
                                               out["answers"])
    return PsoResult(
        codes=tuple(int(c) for c in out["codes"]), fitness=int(out["fitness"]),
        init_codes=tuple(init_codes), init_fitness=int(out["init_fitness"]),
        improved=out["improved"], evals_nominal=int(out["evals_nominal"]),
        evals_actual=int(out["evals_actual"]), iterations_run=int(out["iterations_run"]),
        stopped_early=int(out["evals_nominal"]) < cfg.particles * cfg.iterations,
        history=out["history"],
        evaluated=out["evaluated"], best_history=best_hist, best_codes_history=best_codes_hist,
        requests=out["requests"], cycles=int(out["cycles"]),
        memo_hits=int(out["memo_hits"]))


# --------------------------------------------------------------------------- statistics
def distinct(result):
    """Distinct codes evaluated (plant experiments with a cache of evaluated codes)."""
    return len(set(result.requests))


def evals_to_best(result):
    """Evaluation requests up to and including the one that found the final best codes."""
    try:
        return result.requests.index(tuple(result.codes)) + 1
    except ValueError:
        return 0


def convergence_iteration(result):
    """First iteration after which the global best had its final fitness (0-based)."""
    for i, f in enumerate(result.best_history):
        if f == result.fitness:
            return i
    return len(result.best_history) - 1


def quality(fitness, optimum):
    """``F / F_opt`` (1.0 = the optimum); a zero optimum gives 1.0 for a zero fitness, else inf.

    Parameters
    ----------
    fitness : int
    optimum : int
        The grid optimum's fitness.
    """
    return fitness / optimum if optimum else (1.0 if fitness == 0 else math.inf)
