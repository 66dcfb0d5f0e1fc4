# amaranth: UnusedElaboratable=no
"""PsoTuner RTL: scoreboard against PsoTunerModel, protocol, saturation, do-no-harm, Verilog.

The testbench answers every ``eval_start`` from a Python fitness function after a random latency
of 1..6 cycles, records what the tuner shows (requests, candidates per iteration via
``cand_strobe``, counters, result, busy cycles) and, after each tune, the particle memory; the
scoreboard requires all of it to equal the model's prediction.
"""

import itertools
import random

import pytest
from amaranth.back import verilog
from amaranth.hdl import Elaboratable, Module, Shape, Signal
from amaranth.sim import Simulator

from hdl.exhaustive_search import exhaustive_search
from hdl.landscapes import Bowl, Deceptive, RandomTable
from hdl.pso_tuner import PSO_PRESETS, PsoTuner, PsoTunerModel

# ---------------------------------------------------------------------------------------------
# Harness (also used by benchmarks/bench_pso_tuner.py)


class _Top(Elaboratable):
    """The tuner plus a counter of its busy cycles (so cycles need no Python wake-up each)."""

    def __init__(self, dut):
        self.dut = dut
        self.busy_cycles = Signal(32)
        self.memo_wait_cycles = Signal(32)

    def elaborate(self, platform):
        m = Module()
        m.submodules.dut = self.dut
        with m.If(self.dut.port.busy):
            m.d.sync += self.busy_cycles.eq(self.busy_cycles + 1)
        with m.If(self.dut.memo_wait):
            m.d.sync += self.memo_wait_cycles.eq(self.memo_wait_cycles + 1)
        return m


def simulate_tuner(dut, fitness, inits, latency=None, read_memory=True):
    """Run ``len(inits)`` back-to-back tunes of ``dut`` in the Amaranth simulator.

    Parameters
    ----------
    dut : PsoTuner
    fitness : callable
        ``fitness((kp, ki, kd)) -> int``.
    inits : list of tuple
        Init codes of each tune.
    latency : callable or None
        ``latency(n) -> int >= 1``: cycles from ``eval_start`` to ``fitness_valid`` for the n-th
        evaluation (``fitness_valid`` in the L-th cycle after ``eval_start``); default 1.
    read_memory : bool
        Read the particle memory after each tune.

    Returns
    -------
    list of dict
        Per tune: codes, improved, fitness, init_fitness, evals_nominal, evals_actual,
        iterations_run, memo_hits, requests, history, evaluated, cycles (busy cycles minus the
        cycles waiting for fitness or for the memo sweep), wait_cycles, memory (list of
        (x, v, pb, pbf)).
    """
    if latency is None:
        latency = lambda n: 1       # noqa: E731
    top = _Top(dut)
    sim = Simulator(top)
    sim.add_clock(1e-6)
    results = []

    async def bench(ctx):
        n_eval = 0
        for init in inits:
            ctx.set(dut.port.init_kp, init[0])
            ctx.set(dut.port.init_ki, init[1])
            ctx.set(dut.port.init_kd, init[2])
            ctx.set(dut.port.start, 1)
            await ctx.tick()
            ctx.set(dut.port.start, 0)
            busy0 = ctx.get(top.busy_cycles)
            memo0 = ctx.get(top.memo_wait_cycles)
            requests, history, evaluated, waits = [], [], [], 0
            while True:
                # Values sampled in the strobe's cycle (until() returns after the edge).
                es, kp, ki, kd, it, done = await ctx.tick().sample(
                    dut.eval_start, dut.cand_kp, dut.cand_ki, dut.cand_kd, dut.iteration,
                    dut.port.done).until(dut.cand_strobe | dut.port.done)
                if done:
                    break
                codes = (kp, ki, kd)
                while len(history) <= it:
                    history.append([])
                    evaluated.append([])
                history[it].append(codes)
                evaluated[it].append(bool(es))
                if not es:
                    continue
                requests.append(codes)
                lat = latency(n_eval)
                n_eval += 1
                for _ in range(lat - 1):
                    await ctx.tick()
                assert (ctx.get(dut.cand_kp), ctx.get(dut.cand_ki), ctx.get(dut.cand_kd)) == codes
                ctx.set(dut.fitness, int(fitness(codes)))
                ctx.set(dut.fitness_valid, 1)
                await ctx.tick()
                ctx.set(dut.fitness_valid, 0)
                waits += lat
            res = dict(
                codes=(ctx.get(dut.port.kp), ctx.get(dut.port.ki), ctx.get(dut.port.kd)),
                improved=bool(ctx.get(dut.port.improved)),
                fitness=ctx.get(dut.best_fitness),
                init_fitness=ctx.get(dut.init_fitness),
                evals_nominal=ctx.get(dut.evals_nominal),
                evals_actual=ctx.get(dut.evals_actual),
                iterations_run=ctx.get(dut.iteration) + 1,
                requests=requests, history=history, evaluated=evaluated,
                cycles=(ctx.get(top.busy_cycles) - busy0 - waits
                        - (ctx.get(top.memo_wait_cycles) - memo0)),
                wait_cycles=waits, memo_hits=ctx.get(dut.memo_hits),
                busy_after_done=ctx.get(dut.port.busy),
            )
            if read_memory:
                mem = []
                for p in range(dut.config.particles):
                    w = ctx.get(dut.state_memory[p])
                    mem.append((tuple(int(w.x[d]) for d in range(3)),
                                tuple(int(w.v[d]) for d in range(3)),
                                tuple(int(w.pb[d]) for d in range(3)), int(w.pbf)))
                res["memory"] = mem
            results.append(res)

    sim.add_testbench(bench)
    sim.run()
    return results


_KEYS = ("codes", "improved", "fitness", "init_fitness", "evals_nominal", "evals_actual",
         "memo_hits", "iterations_run", "requests", "history", "evaluated", "cycles")


def scoreboard(kwargs, fitness, inits, latency_seed=0):
    """RTL vs model for back-to-back tunes; returns the model results."""
    dut = PsoTuner(**kwargs)
    rng = random.Random(latency_seed)
    rtl = simulate_tuner(dut, fitness, inits, latency=lambda n: rng.randint(1, 6))
    model = dut.model()
    out = []
    for k, (init, got) in enumerate(zip(inits, rtl)):
        want = model.run(fitness, init, trace=True)
        for key in _KEYS:
            assert got[key] == getattr(want, key), f"tune {k}: {key} differs"
        # (A budget stop in iteration 0 leaves the words of particles never generated alone.)
        n = len(want.trace[-1])
        assert got["memory"][:n] == want.trace[-1], f"tune {k}: particle memory differs"
        assert not got["busy_after_done"]
        out.append(want)
    return out


def _land(kind, gain_bits, seed):
    if kind == "bowl" and gain_bits > 6:
        # A 2**24-entry table would take seconds to build: the same bowl as a function.
        center = (200, 17, 99)
        return lambda c: sum((a - b) ** 2 for a, b in zip(c, center)) // 4
    if kind == "bowl":
        return Bowl(gain_bits, seed=seed, weights=(1.0, 2.0, 0.5))
    if kind == "random":
        return RandomTable(gain_bits, seed=seed)
    if kind == "plateau":
        # A bowl in coarse steps: wide terraces of equal fitness (the local phase's ties).
        table = Bowl(gain_bits, seed=seed, weights=(1.0, 2.0, 0.5)).table // 800
        return lambda c: int(table[c])
    return Deceptive(gain_bits)


# ---------------------------------------------------------------------------------------------
# Scoreboards

SCOREBOARD_CASES = [
    # landscape, kwargs
    ("bowl", dict(particles=4, iterations=4, seed=1)),
    ("random", dict(particles=6, iterations=5, seed=2)),
    ("deceptive", dict(particles=5, iterations=6, seed=3)),
    ("bowl", dict(particles=8, iterations=8, seed=4, skip_unmoved=True)),
    ("bowl", dict(particles=8, iterations=12, seed=5, skip_unmoved=True, stall_iterations=3)),
    ("deceptive", dict(particles=3, iterations=12, gain_bits=3, seed=6, stall_iterations=2)),
    ("random", dict(particles=1, iterations=6, gain_bits=2, seed=7, skip_unmoved=True)),
    ("bowl", dict(particles=7, iterations=4, gain_bits=8, seed=0xACE1)),
    ("random", dict(particles=5, iterations=5, gain_bits=5, seed=9, skip_unmoved=True,
                    stall_iterations=2)),
    ("random", dict(particles=64, iterations=2, seed=10, skip_unmoved=True)),
    ("deceptive", dict(particles=2, iterations=1, seed=11)),
    ("bowl", dict(particles=6, iterations=6, seed=12, w=0.4, c1=2.0, c2=1.0, v_max=7,
                  frac_bits=4)),
    ("deceptive", dict(particles=6, iterations=6, gain_bits=6, seed=65535, w=0.9, c1=1.0,
                       c2=2.5, v_max=20.5, frac_bits=3, fitness_bits=16)),
    # Fitness memo: full (every code), and caches small enough that entries collide; sweeps
    # longer and shorter than the baseline's generation + latency (memo_wait on and off).
    ("bowl", dict(particles=8, iterations=10, seed=13, memo_bits=12)),
    ("random", dict(particles=6, iterations=8, gain_bits=2, seed=14, memo_bits=6,
                    skip_unmoved=True)),
    ("deceptive", dict(particles=10, iterations=8, gain_bits=3, seed=15, memo_bits=3)),
    ("random", dict(particles=5, iterations=6, gain_bits=2, seed=16, memo_bits=1,
                    stall_iterations=2)),
    ("bowl", dict(particles=14, iterations=12, seed=17, w=1.0, c1=3.0, c2=2.0, v_max=1.0,
                  frac_bits=4, skip_unmoved=True, memo_bits=7)),
    # Experiment budget: cut mid-iteration, in iteration 0, with the memo, with skipping.
    ("bowl", dict(particles=6, iterations=10, seed=18, eval_budget=23)),
    ("random", dict(particles=8, iterations=6, seed=19, eval_budget=5)),
    ("deceptive", dict(particles=9, iterations=20, gain_bits=3, seed=20, memo_bits="auto",
                       skip_unmoved=True, eval_budget=41)),
    # Local phase (issue 13): axis directions without a memo (revisits are experiments) and
    # strict moves; face diagonals and two step sizes on a small cache with moves onto ties;
    # all 26 neighbours at three step sizes after a swarm budget share, a stall stop or the
    # last iteration; the budget running out inside the local phase; one swarm iteration only.
    ("bowl", dict(particles=4, iterations=3, seed=21, eval_budget=60, local_dirs=6)),
    ("random", dict(particles=5, iterations=4, seed=22, memo_bits=7, eval_budget=70,
                    local_dirs=18, local_steps=2, local_ties=True)),
    ("deceptive", dict(particles=6, iterations=20, seed=23, memo_bits=12, eval_budget=90,
                       local_dirs=26, local_steps=3, local_ties=True, swarm_budget=30)),
    ("random", dict(particles=4, iterations=30, gain_bits=3, seed=24, memo_bits="auto",
                    skip_unmoved=True, stall_iterations=2, eval_budget=200, local_dirs=26,
                    local_ties=True)),
    ("random", dict(particles=6, iterations=3, seed=25, memo_bits=10, eval_budget=25,
                    local_dirs=26, local_steps=2, local_ties=True)),
    ("bowl", dict(particles=3, iterations=1, gain_bits=2, seed=26, eval_budget=40,
                  local_dirs=26, local_steps=3)),
    ("bowl", dict(particles=5, iterations=4, gain_bits=5, seed=27, memo_bits=8,
                  eval_budget=120, local_dirs=18, local_steps=4, swarm_budget=11)),
    ("plateau", dict(particles=4, iterations=2, seed=28, memo_bits=12, eval_budget=150,
                     local_dirs=26, local_steps=2, local_ties=True)),
    ("plateau", dict(particles=4, iterations=2, seed=29, memo_bits=5, eval_budget=100,
                     local_dirs=6, local_ties=True)),
]


@pytest.mark.parametrize("kind,kwargs", SCOREBOARD_CASES,
                         ids=[f"{k}-{'-'.join(f'{a}{b}' for a, b in kw.items())}"
                              for k, kw in SCOREBOARD_CASES])
def test_scoreboard_rtl_vs_model(kind, kwargs):
    b = kwargs.get("gain_bits", 4)
    land = _land(kind, b, kwargs["seed"])
    top = (1 << b) - 1
    inits = [(0, top, top // 2), (top // 3, 1, top)]
    scoreboard(kwargs, land, inits, latency_seed=kwargs["seed"])


def _random_local_config(rng):
    """A random small tuner with the local phase, for the random-table scoreboard."""
    B = rng.choice([2, 3, 4])
    memo = rng.choice([0, 3, "auto", 3 * B])
    dirs = rng.choice([6, 18, 26])
    budget = rng.randint(10, 80)
    return dict(particles=rng.randint(1, 6), iterations=rng.randint(1, 5), gain_bits=B,
                seed=rng.randint(1, 65535), skip_unmoved=rng.random() < 0.5,
                stall_iterations=rng.choice([0, 0, 1, 2]), memo_bits=memo, eval_budget=budget,
                local_dirs=dirs, local_steps=rng.randint(1, min(3, (1 << B) - 1)),
                local_ties=memo != 0 and rng.random() < 0.6,
                swarm_budget=rng.choice([0, rng.randint(1, budget)]),
                w=rng.choice([0.7, 1.0]), c1=rng.choice([1.5, 3.0]), c2=rng.choice([1.5, 2.0]),
                v_max=rng.choice([None, 1.0]), frac_bits=rng.choice([4, 8]))


def _strictly_better_neighbours(table, codes, n_dirs, steps):
    """Independent check: codes ``step * v`` away (v in {-1, 0, 1}^3 changing at most 1, 2 or
    3 codes for 6, 18, 26 directions) with a strictly lower fitness."""
    top = table.shape[0] - 1
    most = {6: 1, 18: 2, 26: 3}[n_dirs]
    out = []
    for v in itertools.product((-1, 0, 1), repeat=3):
        if not any(v) or sum(map(abs, v)) > most:
            continue
        for step in range(1, steps + 1):
            n = tuple(c + step * d for c, d in zip(codes, v))
            if all(0 <= c <= top for c in n) and table[n] < table[codes]:
                out.append(n)
    return out


@pytest.mark.parametrize("case", range(8))
def test_scoreboard_random_tables_with_the_local_phase(case):
    # Random fitness tables (coarse ones, so that ties occur) and random tuners with the local
    # phase: every request, candidate, counter, cycle count and the result equal the model's;
    # the result is never worse than the start codes, and it is a local optimum of the table
    # in the tuner's neighbourhood unless the budget ran out.
    rng = random.Random(1000 + case)
    kw = _random_local_config(rng)
    B = kw["gain_bits"]
    table = RandomTable(B, seed=case, fitness_bits=rng.choice([5, 16])).table
    top = (1 << B) - 1
    inits = [tuple(rng.randint(0, top) for _ in range(3)) for _ in range(2)]
    for init, res in zip(inits, scoreboard(kw, lambda c: int(table[c]), inits,
                                           latency_seed=case)):
        assert res.fitness == table[res.codes] <= table[init] == res.init_fitness
        assert res.evals_actual <= kw["eval_budget"]
        if res.evals_actual < kw["eval_budget"]:
            assert _strictly_better_neighbours(table, res.codes, kw["local_dirs"],
                                               kw["local_steps"]) == []


def test_options_change_only_the_evaluation_count():
    # With a repeatable fitness, skipping an unmoved particle changes nothing but the count of
    # plant experiments: same result and same candidates as without the option.
    land = _land("bowl", 4, 21)
    base = dict(particles=8, iterations=30, seed=21)
    off = scoreboard(base, land, [(2, 2, 2)])[0]
    on = scoreboard(dict(base, skip_unmoved=True), land, [(2, 2, 2)])[0]
    assert on.codes == off.codes and on.history == off.history
    assert on.evals_nominal == off.evals_nominal == 240
    assert on.evals_actual < off.evals_actual == 240
    stall = scoreboard(dict(base, skip_unmoved=True, stall_iterations=2), land, [(2, 2, 2)])[0]
    assert stall.stopped_early and stall.evals_nominal == 8 * stall.iterations_run < 240


# ---------------------------------------------------------------------------------------------
# Saturation, do no harm


@pytest.mark.parametrize("gain_bits,corner", [(2, (3, 0, 3)), (4, (15, 0, 15)), (4, (0, 15, 0))])
def test_saturation_at_code_range_ends(gain_bits, corner):
    # Extreme coefficients drive positions and velocities into both clamps every iteration; a
    # wrap-around anywhere would change the candidates, the result or the memory words, which
    # the scoreboard compares against the model; the model's trace shows the clamps were hit.
    kwargs = dict(particles=6, iterations=8, gain_bits=gain_bits, seed=33, w=1.99, c1=4, c2=4,
                  v_max=(1 << gain_bits) - 1)
    land = Bowl(gain_bits, center=corner)
    res = scoreboard(kwargs, land, [(1, 1, 1)])[0]
    cfg = PsoTuner(**kwargs).config
    xs = [x for it in res.trace for (x3, v3, pb, pbf) in it for x in x3]
    vs = [v for it in res.trace for (x3, v3, pb, pbf) in it for v in v3]
    assert min(xs) == 0 and max(xs) == cfg.x_max_q
    assert min(vs) == -cfg.v_max_q and max(vs) == cfg.v_max_q
    assert res.codes == corner


def test_do_no_harm_optimal_init_keeps_codes():
    land = _land("bowl", 4, 5)
    best = exhaustive_search(land, 4)
    res = scoreboard(dict(particles=6, iterations=5, seed=3), land, [best.codes])[0]
    assert res.improved is False and res.codes == best.codes
    assert res.init_fitness == res.fitness == best.fitness


def test_do_no_harm_flat_landscape_ties_keep_init():
    # Every code ties: ties keep the older best, so the init codes come back, improved = 0.
    res = scoreboard(dict(particles=5, iterations=4, seed=8), lambda c: 1234, [(9, 3, 7)])[0]
    assert res.codes == (9, 3, 7) and res.improved is False


# ---------------------------------------------------------------------------------------------
# Port protocol


def test_port_protocol_cycle_by_cycle():
    dut = PsoTuner(particles=3, iterations=3, seed=5, channels=3)
    model = dut.model()
    land = _land("random", 4, 4)
    want = model.run(land, (4, 5, 6))
    log = {}
    sim = Simulator(dut)
    sim.add_clock(1e-6)

    async def bench(ctx):
        assert not ctx.get(dut.port.busy)
        ctx.set(dut.port.channel, 2)
        ctx.set(dut.port.block, 1)
        ctx.set(dut.port.init_kp, 4)
        ctx.set(dut.port.init_ki, 5)
        ctx.set(dut.port.init_kd, 6)
        ctx.set(dut.port.start, 1)
        assert not ctx.get(dut.port.busy)           # busy rises the cycle after start
        await ctx.tick()
        ctx.set(dut.port.start, 0)
        # The control box may change its outputs; the tuner latched them.
        ctx.set(dut.port.channel, 0)
        ctx.set(dut.port.block, 0)
        ctx.set(dut.port.init_kp, 0)
        cycles, dones, pending, spurious = 0, 0, None, 0
        while True:
            busy, done = ctx.get(dut.port.busy), ctx.get(dut.port.done)
            assert busy, "busy must stay high until the done cycle"
            assert ctx.get(dut.eval_channel) == 2 and ctx.get(dut.eval_block) == 1
            if done:
                dones += 1
                log["result"] = (ctx.get(dut.port.kp), ctx.get(dut.port.ki),
                                 ctx.get(dut.port.kd), ctx.get(dut.port.improved))
                break
            if ctx.get(dut.eval_start):
                assert pending is None
                pending = [(ctx.get(dut.cand_kp), ctx.get(dut.cand_ki), ctx.get(dut.cand_kd)),
                           3]
            elif pending is not None:
                codes = (ctx.get(dut.cand_kp), ctx.get(dut.cand_ki), ctx.get(dut.cand_kd))
                assert codes == pending[0], "candidate must be stable until fitness_valid"
                pending[1] -= 1
                if pending[1] == 0:
                    ctx.set(dut.fitness, land(codes))
                    ctx.set(dut.fitness_valid, 1)
                    pending = None
            else:
                # Spurious strobes while not waiting must be ignored.
                if cycles % 5 == 0:
                    ctx.set(dut.fitness, 0)
                    ctx.set(dut.fitness_valid, 1)
                    spurious += 1
                # A start while busy must be ignored too.
                ctx.set(dut.port.start, cycles % 7 == 0)
            await ctx.tick()
            ctx.set(dut.fitness_valid, 0)
            ctx.set(dut.port.start, 0)
            cycles += 1
        await ctx.tick()
        assert not ctx.get(dut.port.busy) and not ctx.get(dut.port.done)
        # Results hold after done.
        for _ in range(3):
            await ctx.tick()
            assert (ctx.get(dut.port.kp), ctx.get(dut.port.ki), ctx.get(dut.port.kd),
                    ctx.get(dut.port.improved)) == log["result"]
        log["dones"], log["spurious"] = dones, spurious

    sim.add_testbench(bench)
    sim.run()
    assert log["dones"] == 1 and log["spurious"] > 0
    assert log["result"] == (*want.codes, int(want.improved))


# ---------------------------------------------------------------------------------------------
# Parameters, presets, Verilog


@pytest.mark.parametrize("kwargs,exc,msg", [
    (dict(particles=0), ValueError, "PsoTuner particles must be an integer in 1..64, not 0"),
    (dict(particles=65), ValueError, "PsoTuner particles must be an integer in 1..64, not 65"),
    (dict(particles=2.0), TypeError, "PsoTuner particles must be an integer in 1..64, not 2.0"),
    (dict(particles=True), TypeError,
     "PsoTuner particles must be an integer in 1..64, not True"),
    (dict(iterations=0), ValueError, "PsoTuner iterations must be an integer in 1..255, not 0"),
    (dict(iterations=256), ValueError,
     "PsoTuner iterations must be an integer in 1..255, not 256"),
    (dict(gain_bits=1), ValueError, "PsoTuner gain_bits must be an integer in 2..8, not 1"),
    (dict(gain_bits="4"), TypeError, "PsoTuner gain_bits must be an integer in 2..8, not '4'"),
    (dict(w=2), ValueError, "PsoTuner w must be a number in [0, 2), not 2"),
    (dict(w=-0.1), ValueError, "PsoTuner w must be a number in [0, 2), not -0.1"),
    (dict(w=None), TypeError, "PsoTuner w must be a number in [0, 2), not None"),
    (dict(c1=4.5), ValueError, "PsoTuner c1 must be a number in [0, 4], not 4.5"),
    (dict(c2=float("nan")), ValueError, "PsoTuner c2 must be a number in [0, 4], not nan"),
    (dict(v_max=0), ValueError, "PsoTuner v_max must be a number in (0, 15], not 0"),
    (dict(v_max=16), ValueError, "PsoTuner v_max must be a number in (0, 15], not 16"),
    (dict(seed=0), ValueError, "PsoTuner seed must be an integer in 1..65535, not 0"),
    (dict(seed=1 << 16), ValueError, "PsoTuner seed must be an integer in 1..65535, not 65536"),
    (dict(skip_unmoved=1), TypeError, "PsoTuner skip_unmoved must be a bool, not 1"),
    (dict(stall_iterations=-1), ValueError,
     "PsoTuner stall_iterations must be an integer in 0..255, not -1"),
    (dict(channels=0), ValueError, "PsoTuner channels must be an integer in 1..64, not 0"),
    (dict(fitness_bits=33), ValueError,
     "PsoTuner fitness_bits must be an integer in 1..32, not 33"),
    (dict(frac_bits=0), ValueError, "PsoTuner frac_bits must be an integer in 1..8, not 0"),
    (dict(local_dirs=4, eval_budget=10), ValueError,
     "PsoTuner local_dirs must be one of 0, 6, 18, 26, not 4"),
    (dict(local_dirs=6), ValueError,
     "PsoTuner local_dirs needs an eval_budget (the local phase stops at a local optimum or "
     "when the budget is spent)"),
    (dict(local_dirs=6, eval_budget=10, local_ties=True), ValueError,
     "PsoTuner local_ties needs a fitness memo (memo_bits > 0): a move onto an equal fitness "
     "is allowed only onto a code not measured before"),
    (dict(swarm_budget=10), ValueError,
     "PsoTuner swarm_budget needs the local phase (local_dirs > 0)"),
    (dict(local_dirs=6, eval_budget=10, local_steps=0), ValueError,
     "PsoTuner local_steps must be an integer in 1..15, not 0"),
])
def test_parameter_validation(kwargs, exc, msg):
    with pytest.raises(exc) as info:
        PsoTuner(**kwargs)
    assert str(info.value) == msg


def test_presets():
    paper = PsoTuner.from_preset("paper")
    cfg = paper.config
    assert (cfg.particles, cfg.iterations, cfg.skip_unmoved, cfg.stall_iterations) == \
        (50, 50, False, 0)
    assert (cfg.w_q, cfg.c1_q, cfg.c2_q) == (179, 384, 384)
    assert set(PSO_PRESETS) == {"paper", "paper-skip", "fast", "field"}
    fast = PsoTuner.from_preset("fast").config
    assert (fast.memo_bits, fast.eval_budget, fast.skip_unmoved) == (10, 150, True)
    assert fast.local_dirs == 0 and fast.max_slots == 14 * 25
    field = PsoTuner.from_preset("field").config
    assert (field.particles, field.memo_bits, field.eval_budget, field.swarm_budget) == \
        (16, 10, 150, 70)
    assert (field.local_dirs, field.local_steps, field.local_ties) == (26, 3, True)
    assert PsoTuner.from_preset("fast", gain_bits=2).config.memo_bits == 6
    assert PsoTuner.from_preset("paper", particles=8).config.particles == 8
    with pytest.raises(ValueError, match="pso_preset name must be one of fast, field, paper, "
                                         "paper-skip, not 'x'"):
        PsoTuner.from_preset("x")
    assert isinstance(paper.model(), PsoTunerModel)


def test_signature_members():
    dut = PsoTuner(particles=10, iterations=20, gain_bits=5, channels=5, fitness_bits=12)
    members = dut.signature.members
    assert set(members) == {
        "port", "cand_kp", "cand_ki", "cand_kd", "eval_start", "fitness_valid", "fitness",
        "cand_strobe", "eval_channel", "eval_block", "iteration", "particle", "evals_nominal",
        "evals_actual", "memo_hits", "memo_wait", "best_fitness", "init_fitness"}
    width = lambda name: Shape.cast(members[name].shape).width     # noqa: E731
    assert members["fitness"].flow.name == "In" and width("fitness") == 12
    assert members["cand_kp"].flow.name == "Out" and width("cand_kp") == 5
    assert width("evals_actual") == 8        # range(10 * 20 + 1)
    # With the local phase the counters also hold its slots: 200 + (budget + 1) x (18 x 2 + 1).
    local = PsoTuner(particles=10, iterations=20, eval_budget=100, local_dirs=18, local_steps=2)
    assert Shape.cast(local.signature.members["evals_nominal"].shape).width == 12  # 3937
    port = members["port"]
    assert port.flow.name == "In"
    # Seen from the tuner (flipped): the control box's outputs are the tuner's inputs.
    assert port.signature.members["start"].flow.name == "In"
    assert port.signature.members["busy"].flow.name == "Out"
    assert port.signature.members["init_kp"].flow.name == "In"
    assert Shape.cast(port.signature.members["channel"].shape).width == 3   # range(5)


def test_verilog_conversion_smoke():
    dut = PsoTuner.from_preset("paper")
    text = verilog.convert(dut, name="pso_tuner")
    assert "module pso_tuner" in text
    for port in ("eval_start", "fitness_valid", "cand_kp", "port__done", "port__improved"):
        assert port in text


def test_scoreboard_paper_size():
    # The paper's own configuration, P=50 x I=50 (2500 evaluations, ~70k cycles, ~6 s), once.
    land = _land("deceptive", 4, 0)
    res = scoreboard(PSO_PRESETS["paper"], land, [(3, 3, 3)])[0]
    assert res.evals_actual == res.evals_nominal == 2500
    assert res.codes == land.minimum()[0]


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["bowl", "random", "deceptive"])
@pytest.mark.parametrize("preset", ["paper", "fast", "field"])
def test_scoreboard_paper_size_sweep(kind, preset):
    for seed in (101, 202):
        land = _land(kind, 4, seed)
        scoreboard(dict(PSO_PRESETS[preset], seed=seed), land, [(1, 14, 7), (8, 8, 8)],
                   latency_seed=seed)


@pytest.mark.parametrize("memo_bits,latency", [(12, 1), (7, 3), (7, 200), (3, 1)])
def test_memo_sweep_overlaps_the_baseline(memo_bits, latency):
    # The sweep starts with `start`; the baseline's compare waits only for what is left of it
    # after generation (6), candidate (1), eval_start (1) and the experiment (L cycles).
    dut = PsoTuner(particles=3, iterations=2, seed=5, memo_bits=memo_bits)
    top = _Top(dut)
    sim = Simulator(top)
    sim.add_clock(1e-6)
    seen = {}

    async def bench(ctx):
        ctx.set(dut.port.start, 1)
        await ctx.tick()
        ctx.set(dut.port.start, 0)
        while True:
            es, done = await ctx.tick().sample(dut.eval_start, dut.port.done).until(
                dut.eval_start | dut.port.done)
            if done:
                break
            for _ in range(latency - 1):
                await ctx.tick()
            ctx.set(dut.fitness, 7)
            ctx.set(dut.fitness_valid, 1)
            await ctx.tick()
            ctx.set(dut.fitness_valid, 0)
        seen["wait"] = ctx.get(top.memo_wait_cycles)

    sim.add_testbench(bench)
    sim.run()
    assert seen["wait"] == max(0, (1 << memo_bits) - 11 - latency)


@pytest.mark.parametrize("plant", ["motor", "thermal", "gyro"])
def test_scoreboard_fast_preset_on_a_channel(plant):
    # The issue-7 preset as built (1024-entry memo, budget 150) and with the full memo, on a
    # channel's replica fitness table, two tunes back to back (the second must sweep the memo
    # of the first away).
    from tb.bridge.evaluation import Evaluator
    table = Evaluator(plant).table().reshape(16, 16, 16)
    for memo in ("auto", 12):
        res = scoreboard(dict(PSO_PRESETS["fast"], seed=3, memo_bits=memo),
                         lambda c: int(table[c]), [(0, 0, 0), (0, 0, 0)], latency_seed=3)
        for r in res:
            assert r.evals_actual <= 150 and r.memo_hits > 0 and r.fitness == table.min()
            if memo == 12:
                assert r.evals_actual == len(set(r.requests))


@pytest.mark.parametrize("plant", ["motor", "gyro"])
def test_scoreboard_field_preset_on_a_channel(plant):
    # Issue 13's preset as built (swarm for 70 experiments, then the local phase to 150) on a
    # channel's replica table, from the top codes and from mid-range codes, back to back.
    from tb.bridge.evaluation import Evaluator
    table = Evaluator(plant).table().reshape(16, 16, 16)
    res = scoreboard(dict(PSO_PRESETS["field"], seed=5), lambda c: int(table[c]),
                     [(15, 15, 15), (7, 3, 11)], latency_seed=5)
    for r, init in zip(res, [(15, 15, 15), (7, 3, 11)]):
        assert r.evals_actual <= 150 and r.fitness <= table[init]
        assert len(r.history) == r.iterations_run and len(r.history[-1]) > 0   # local phase
        if r.evals_actual < 150:
            assert _strictly_better_neighbours(table, r.codes, 26, 3) == []
