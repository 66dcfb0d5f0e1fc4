# amaranth: UnusedElaboratable=no
"""LiveExperiment: RTL vs model every cycle, guard timing against an independent oracle,
protocol properties of the trace, a closed loop with the tuner, validation, Verilog.

Conventions: cycle 0 is the first after reset; inputs set in cycle ``c`` act at the edge closing
``c``; registered outputs show the result in ``c + 1``. A "tick" is a cycle with ``sample``.
"""

import random

import pytest
from amaranth.back import verilog
from amaranth.hdl import Module
from amaranth.sim import Simulator
from hypothesis import given, settings, strategies as st

from hdl.fitness_accumulator import FitnessAccumulator
from hdl.live_experiment import LiveExperiment, LiveExperimentModel, Phase
from hdl.pso_tuner import PsoTuner

IDLE, GUARD, MEASURE = Phase.IDLE, Phase.GUARD, Phase.MEASURE
INPUTS = ("start", "sample", "out_of_band", "acc_valid", "acc_fitness")
OUTPUTS = LiveExperimentModel.OUTPUTS
REGISTERED = ("phase", "busy", "acc_start", "guard_count", "timed_out", "stuck")


def guard_oracle(g, timeout, trip, oobs):
    """``(ticks, timed_out, stuck)`` of a guard whose comparator reads ``oobs[k - 1]`` at its
    k-th tick, straight from the documented rule (windows over the list, no counters)."""
    for k in range(1, timeout + 1):
        seen = oobs[:k]
        first_trip = next((i + 1 for i, b in enumerate(seen) if b), None)
        stuck = trip > 0 and k >= trip and (first_trip is None or first_trip > trip)
        quiet = k >= g and not any(seen[k - g:])
        if quiet and (trip == 0 or first_trip is not None or stuck):
            return k, False, stuck
        if k == timeout:
            return k, True, stuck
    raise AssertionError("unreachable")


def simulate(dut, policy, cycles, extra=None):
    """Run ``cycles`` cycles; ``policy(cycle, registered_outputs) -> inputs`` (and
    ``extra(cycle) -> more inputs``, e.g. ``long``). Returns a list of ``(inputs, outputs)``
    per cycle (outputs as seen in that cycle, after the inputs)."""
    rows = []
    sim = Simulator(dut)
    sim.add_clock(1e-6)

    async def bench(ctx):
        for c in range(cycles):
            regs = {k: ctx.get(getattr(dut, k)) for k in REGISTERED}
            inputs = {k: 0 for k in INPUTS}
            inputs.update(policy(c, regs))
            if extra is not None:
                inputs.update(extra(c))
            for k in inputs:
                ctx.set(getattr(dut, k), inputs[k])
            rows.append((inputs, {k: ctx.get(getattr(dut, k)) for k in OUTPUTS}))
            await ctx.tick()

    sim.add_testbench(bench)
    sim.run()
    return rows


def replay_model(dut, rows):
    model = dut.model()
    return [model.step(**inputs) for inputs, _ in rows]


class RandomPolicy:
    """Random stimulus with structure: per accepted experiment a comparator regime (healthy step
    response, stuck low, stuck high, random runs), random tick strobes, starts at random times
    (also while busy), the accumulator's answer a random delay after ``acc_start`` and stray
    ``acc_valid`` strobes at any time, random ``acc_fitness`` every cycle."""

    def __init__(self, seed, p_sample, p_start, p_flip, fitness_bits, max_delay=12):
        self.rng = random.Random(seed)
        self.p_sample, self.p_start, self.p_flip = p_sample, p_start, p_flip
        self.top, self.max_delay = (1 << fitness_bits) - 1, max_delay
        self.oob, self.regime, self.ticks, self.due = 0, "runs", 0, None
        self.prev_phase = IDLE

    def __call__(self, cycle, regs):
        rng = self.rng
        if regs["phase"] is GUARD and self.prev_phase is not GUARD:
            self.regime = rng.choice(["healthy", "healthy", "low", "high", "runs"])
            self.ticks, self.settle_at = 0, rng.randint(1, 6)
        self.prev_phase = regs["phase"]
        if regs["acc_start"]:
            self.due = cycle + rng.randint(0, self.max_delay)
        sample = int(rng.random() < self.p_sample)
        if self.regime == "healthy":
            self.oob = int(self.ticks < self.settle_at)
        elif self.regime == "low":
            self.oob = 0
        elif self.regime == "high":
            self.oob = int(rng.random() < 0.97)
        elif rng.random() < self.p_flip:
            self.oob ^= 1
        self.ticks += sample and regs["phase"] is GUARD
        valid = int(cycle == self.due or rng.random() < 0.01)
        return dict(start=int(rng.random() < self.p_start), sample=sample,
                    out_of_band=self.oob, acc_valid=valid, acc_fitness=rng.randint(0, self.top))


def experiments(rows):
    """Split a trace at accepted starts: ``[(start_cycle, [cycle rows after it until the next
    accepted start])]``."""
    starts = [c for c, (i, o) in enumerate(rows) if i["start"] and not o["busy"]]
    return [(s, rows[s + 1:e]) for s, e in zip(starts, starts[1:] + [len(rows)])]


def check_trace(dut, rows):
    """Protocol properties of a trace, each checked without the model. Returns the flags
    ``(settled, timed_out, stuck)`` seen over the finished guards (for coverage)."""
    g, timeout, trip = dut.guard_ticks, dut.guard_timeout, dut.trip_ticks
    seen = set()
    for inputs, out in rows:
        assert out["offset"] == (out["phase"] is GUARD)
        assert out["show_candidate"] == (out["phase"] is MEASURE)
        assert out["busy"] == (out["phase"] is not IDLE)
        assert out["fitness"] == inputs["acc_fitness"]
        assert out["valid"] == (inputs["acc_valid"] and out["phase"] is MEASURE)
    for start, after in experiments(rows):
        if not after:
            continue
        assert after[0][1]["phase"] is GUARD and after[0][1]["guard_count"] == 0
        assert not after[0][1]["timed_out"] and not after[0][1]["stuck"]
        guard = [r for r in after if r[1]["phase"] is GUARD]
        assert after[:len(guard)] == guard, "GUARD is one unbroken run from the start"
        if len(guard) == len(after):
            continue                                  # trace ended in the guard
        first = after[len(guard)][1]
        assert first["phase"] is MEASURE and first["acc_start"]
        assert sum(o["acc_start"] for _, o in after) == 1
        oobs = [i["out_of_band"] for i, _ in guard if i["sample"]]
        ticks, timed_out, stuck = guard_oracle(g, timeout, trip, oobs)
        assert (first["guard_count"], first["timed_out"], first["stuck"]) == (
            ticks, timed_out, stuck)
        assert len(oobs) == ticks
        seen.add("timed_out" if timed_out else "settled")
        seen |= {"stuck"} if stuck else set()
        measure = after[len(guard):]
        ends = [k for k, (i, o) in enumerate(measure) if o["valid"]]
        if ends:
            assert all(o["phase"] is MEASURE for _, o in measure[:ends[0] + 1])
            if ends[0] + 1 < len(measure):
                assert measure[ends[0] + 1][1]["phase"] is IDLE
            # flags and the guard length hold until the next accepted start
            for _, o in measure:
                assert (o["guard_count"], o["timed_out"], o["stuck"]) == (
                    ticks, timed_out, stuck)
    return seen


def assert_model_agrees(dut, rows):
    """The RTL's outputs of every cycle of ``rows`` are the cycle model's on the same inputs."""
    model = dut.model()
    for c, (inputs, got) in enumerate(rows):
        assert got == model.step(**inputs), f"cycle {c}"


def finished_guards(rows):
    """Per experiment whose guard ended inside ``rows``: ``(inputs of its start cycle,
    comparator bits of its guard ticks, outputs of its first MEASURE cycle)``."""
    for start, after in experiments(rows):
        guard = [r for r in after if r[1]["phase"] is GUARD]
        if guard and len(guard) < len(after):
            yield (rows[start][0], [i["out_of_band"] for i, _ in guard if i["sample"]],
                   after[len(guard)][1])


def select_inputs(rng, p_small=0.0, p_long=0.0, channels=0):
    """``extra(cycle)`` for :func:`simulate`: random ``channel`` (with ``channels`` > 0),
    ``small`` (with ``p_small`` > 0) and ``long`` (with ``p_long`` > 0) inputs each cycle."""
    def extra(cycle):
        x = {"channel": rng.randrange(channels)} if channels else {}
        if p_small:
            x["small"] = int(rng.random() < p_small)
        if p_long:
            x["long"] = int(rng.random() < p_long)
        return x
    return extra


# (guard_ticks, guard_timeout, trip_ticks, fitness_bits), p_sample, p_start, p_flip
RANDOM_SETS = [
    ((1, 1, 0, 4), 0.6, 0.05, 0.3),
    ((1, 1, 1, 1), 0.5, 0.05, 0.3),
    ((1, 7, 3, 8), 0.7, 0.04, 0.4),
    ((3, 3, 3, 16), 0.8, 0.04, 0.3),
    ((4, 20, 0, 16), 0.5, 0.03, 0.15),
    ((5, 40, 12, 12), 0.9, 0.02, 0.1),
    ((2, 9, 9, 16), 0.4, 0.03, 0.25),
    ((6, 30, 2, 32), 1.0, 0.03, 0.2),
]


@pytest.mark.parametrize("params,p_sample,p_start,p_flip", RANDOM_SETS)
def test_rtl_matches_model_and_oracle_random(params, p_sample, p_start, p_flip):
    dut = LiveExperiment(*params)
    policy = RandomPolicy(hash(params) & 0xFFFF, p_sample, p_start, p_flip, params[3])
    rows = simulate(dut, policy, 4000)
    want = replay_model(dut, rows)
    for c, ((_, got), exp) in enumerate(zip(rows, want)):
        assert got == exp, f"cycle {c}"
    seen = check_trace(dut, rows)
    n_exp = sum(1 for _, after in experiments(rows)
                if any(o["acc_start"] for _, o in after))
    assert n_exp >= 20
    g, timeout, trip, _ = params
    assert "settled" in seen
    if timeout > g or trip == 0:
        assert "timed_out" in seen
    if trip:
        assert "stuck" in seen


@settings(max_examples=300, deadline=None)
@given(g=st.integers(1, 12), extra=st.integers(0, 20), trip_frac=st.floats(0, 1),
       oobs=st.lists(st.booleans(), min_size=40, max_size=40), runs=st.booleans())
def test_model_guard_matches_oracle(g, extra, trip_frac, oobs, runs):
    timeout = g + extra
    trip = int(round(trip_frac * timeout))
    if runs:        # long runs instead of noise: step response then quiet
        k = oobs.index(True) if True in oobs else 40
        oobs = [True] * (k % 7) + [False] * 40
    model = LiveExperimentModel(g, timeout, trip, 8)
    model.step(start=1)
    ticks = 0
    while model.phase is GUARD:
        state = (model.guard_count, model.stuck, model.timed_out)
        model.step(out_of_band=int(not oobs[ticks]))   # a clock without a tick: no change
        assert model.phase is GUARD and (model.guard_count, model.stuck,
                                         model.timed_out) == state
        model.step(sample=1, out_of_band=int(oobs[ticks]))
        ticks += 1
    assert model.phase is MEASURE and model.acc_start
    assert (model.guard_count, bool(model.timed_out), bool(model.stuck)) == guard_oracle(
        g, timeout, trip, oobs) and ticks == model.guard_count


def _one_experiment(dut, oob_at_tick, gap=1, cycles=None):
    """Start at cycle 1, a tick every ``gap + 1`` cycles carrying ``oob_at_tick(k)`` (k = 1..),
    the accumulator's answer 5 cycles after ``acc_start``. Returns the trace."""
    state = {"k": 0, "due": None}

    def policy(c, regs):
        if regs["acc_start"]:
            state["due"] = c + 5
        sample = int(c % (gap + 1) == 0)
        inputs = dict(start=int(c == 1), sample=sample, acc_valid=int(c == state["due"]),
                      acc_fitness=1234 if c == state["due"] else 77)
        if regs["phase"] is GUARD and sample:
            state["k"] += 1
            inputs["out_of_band"] = oob_at_tick(state["k"])
        return inputs

    return simulate(dut, policy, cycles or (dut.guard_timeout + 20) * (gap + 1))


def _guard_summary(rows):
    guard = [c for c, (i, o) in enumerate(rows) if o["phase"] is GUARD]
    ticks = sum(rows[c][0]["sample"] for c in guard)
    first = rows[guard[-1] + 1][1]
    return guard, ticks, first


@pytest.mark.parametrize("g,timeout", [(1, 1), (4, 4), (16, 4096), (7, 30)])
def test_quiet_comparator_ends_guard_after_exactly_guard_ticks(g, timeout):
    rows = _one_experiment(LiveExperiment(g, timeout, 0), lambda k: 0, gap=2)
    guard, ticks, first = _guard_summary(rows)
    assert guard[0] == 2 and ticks == g                # from the cycle after the start
    assert first["phase"] is MEASURE and first["guard_count"] == g
    assert not first["timed_out"] and not first["stuck"]
    assert all(o["offset"] and not o["show_candidate"] for c, (i, o) in enumerate(rows)
               if c in guard)


@pytest.mark.parametrize("g,timeout,trip,trip_len", [(16, 4096, 64, 1), (3, 10, 1, 2),
                                                     (5, 50, 50, 6), (1, 1, 1, 1)])
def test_healthy_step_response_ends_guard_after_trip_plus_guard_ticks(g, timeout, trip,
                                                                      trip_len):
    rows = _one_experiment(LiveExperiment(g, timeout, trip), lambda k: int(k <= trip_len))
    _, ticks, first = _guard_summary(rows)
    want = min(trip_len + g, timeout)
    assert ticks == first["guard_count"] == want
    assert first["timed_out"] == (trip_len + g > timeout) and not first["stuck"]


@pytest.mark.parametrize("g,timeout,trip", [(16, 4096, 64), (1, 1, 0), (3, 3, 3), (2, 25, 0)])
def test_never_quiet_comparator_times_out_at_exactly_guard_timeout(g, timeout, trip):
    rows = _one_experiment(LiveExperiment(g, timeout, trip), lambda k: 1)
    _, ticks, first = _guard_summary(rows)
    assert ticks == first["guard_count"] == timeout
    assert first["timed_out"] and not first["stuck"]


@pytest.mark.parametrize("g,timeout,trip", [(16, 4096, 64), (8, 40, 3), (1, 5, 5), (4, 4, 4)])
def test_comparator_that_never_trips_is_stuck_after_trip_ticks(g, timeout, trip):
    rows = _one_experiment(LiveExperiment(g, timeout, trip), lambda k: 0)
    tick_cycles = [c for c, (i, o) in enumerate(rows) if o["phase"] is GUARD and i["sample"]]
    stuck_from = next(c for c, (i, o) in enumerate(rows) if o["stuck"])
    assert stuck_from == tick_cycles[trip - 1] + 1      # the cycle after the trip_ticks-th tick
    assert not any(o["stuck"] for _, o in rows[:stuck_from])
    assert all(o["stuck"] for _, o in rows[stuck_from:])  # sticky past the experiment
    _, ticks, first = _guard_summary(rows)
    assert ticks == max(g, trip) and not first["timed_out"]


def test_acc_start_once_and_pass_through():
    dut = LiveExperiment(2, 10, 1, 16)
    rows = _one_experiment(dut, lambda k: int(k == 1))
    starts = [c for c, (i, o) in enumerate(rows) if o["acc_start"]]
    assert len(starts) == 1
    c0 = starts[0]
    assert rows[c0][1]["phase"] is MEASURE and rows[c0 - 1][1]["phase"] is GUARD
    v = [c for c, (i, o) in enumerate(rows) if o["valid"]]
    assert v == [c0 + 5] and rows[c0 + 5][1]["fitness"] == 1234
    assert rows[c0 + 6][1]["phase"] is IDLE and not rows[c0 + 6][1]["busy"]
    assert all(o["fitness"] == i["acc_fitness"] for i, o in rows)


def test_start_while_busy_is_ignored_and_stray_valid_dropped():
    dut = LiveExperiment(3, 20, 0, 8)
    script = {1: dict(start=1), 3: dict(start=1, sample=1), 4: dict(sample=1, acc_valid=1),
              5: dict(start=1, sample=1), 7: dict(start=1), 9: dict(start=1, acc_valid=1,
                                                                    acc_fitness=9),
              10: dict(start=1)}
    rows = simulate(dut, lambda c, regs: script.get(c, {}), 14)
    phases = [o["phase"] for _, o in rows]
    # guard from cycle 2; ticks at 3, 4, 5 (quiet) end it; a valid in GUARD is not passed on
    assert phases[:7] == [IDLE, IDLE, GUARD, GUARD, GUARD, GUARD, MEASURE]
    assert not rows[4][1]["valid"] and rows[4][1]["guard_count"] == 1
    assert rows[6][1]["acc_start"] and rows[6][1]["guard_count"] == 3
    assert phases[7:10] == [MEASURE] * 3 and rows[9][1]["valid"] and rows[9][1]["fitness"] == 9
    # the start in the valid cycle is ignored (busy); the one at cycle 10 is accepted
    assert phases[10] is IDLE and phases[11] is GUARD and rows[11][1]["guard_count"] == 0
    assert sum(o["acc_start"] for _, o in rows) == 1


def test_closed_loop_with_tuner_and_accumulator():
    # Tuner -> LiveExperiment -> accumulator -> tuner. Synthetic plant: the comparator is out of
    # band on the first 2 ticks of each guard (the test step), then quiet; in the window the
    # error stream has min(16, kp + ki + kd) ones of 16 samples. A tick every 3rd clock. The
    # tuner must make the same requests and reach the same result as its model.
    tuner = PsoTuner(particles=3, iterations=3, seed=4, fitness_bits=16)
    live = LiveExperiment(guard_ticks=4, guard_timeout=64, trip_ticks=3, fitness_bits=16)
    acc = FitnessAccumulator(window=16)
    m = Module()
    m.submodules.tuner, m.submodules.live, m.submodules.acc = tuner, live, acc
    m.d.comb += [live.start.eq(tuner.eval_start), acc.start.eq(live.acc_start),
                 acc.sample.eq(live.sample), live.acc_valid.eq(acc.valid),
                 live.acc_fitness.eq(acc.fitness), tuner.fitness_valid.eq(live.valid),
                 tuner.fitness.eq(live.fitness)]
    fitness = lambda c: min(16, c[0] + c[1] + c[2])     # noqa: E731
    want = tuner.model().run(fitness, (9, 9, 9))
    got = {"requests": [], "guards": []}
    sim = Simulator(m)
    sim.add_clock(1e-6)

    async def bench(ctx):
        for k, v in (("init_kp", 9), ("init_ki", 9), ("init_kd", 9), ("start", 1)):
            ctx.set(getattr(tuner.port, k), v)
        await ctx.tick()
        ctx.set(tuner.port.start, 0)
        clock, k, ticks = 0, 0, 0
        while not ctx.get(tuner.port.done):
            if ctx.get(live.acc_start):
                assert ctx.get(live.show_candidate)
                codes = (ctx.get(tuner.cand_kp), ctx.get(tuner.cand_ki), ctx.get(tuner.cand_kd))
                got["requests"].append(codes)
                got["guards"].append((ctx.get(live.guard_count), ctx.get(live.timed_out),
                                      ctx.get(live.stuck)))
                ones, k = fitness(codes), 0
            phase = ctx.get(live.phase)
            sample = clock % 3 == 0
            ticks = 0 if phase is IDLE else ticks
            ctx.set(live.sample, sample)
            ctx.set(live.out_of_band, phase is GUARD and ticks < 2)
            ctx.set(acc.err_bit, sample and phase is MEASURE and k < ones)
            ticks += sample and phase is GUARD
            k += sample and phase is MEASURE
            await ctx.tick()
            clock += 1
        got["codes"] = (ctx.get(tuner.port.kp), ctx.get(tuner.port.ki), ctx.get(tuner.port.kd))

    sim.add_testbench(bench)
    sim.run()
    assert got["requests"] == want.requests and got["codes"] == want.codes
    assert got["guards"] == [(2 + 4, 0, 0)] * len(want.requests)


P = "LiveExperiment"


@pytest.mark.parametrize("kwargs,exc,msg", [
    (dict(guard_ticks=0), ValueError, f"{P} guard_ticks must be an integer in 1..65535, not 0"),
    (dict(guard_ticks=65536), ValueError,
     f"{P} guard_ticks must be an integer in 1..65535, not 65536"),
    (dict(guard_ticks="4"), TypeError,
     f"{P} guard_ticks must be an integer in 1..65535, not '4'"),
    (dict(guard_ticks=True), TypeError,
     f"{P} guard_ticks must be an integer in 1..65535, not True"),
    (dict(guard_ticks=16, guard_timeout=15), ValueError,
     f"{P} guard_timeout must be an integer in guard_ticks..16777216 (16..16777216), not 15"),
    (dict(guard_timeout=(1 << 24) + 1), ValueError,
     f"{P} guard_timeout must be an integer in guard_ticks..16777216 (16..16777216), "
     f"not 16777217"),
    (dict(guard_timeout=4096.0), TypeError,
     f"{P} guard_timeout must be an integer in guard_ticks..16777216 (16..16777216), "
     f"not 4096.0"),
    (dict(guard_timeout=100, trip_ticks=101), ValueError,
     f"{P} trip_ticks must be an integer in 0..guard_timeout (0..100; 0 = no stuck check), "
     f"not 101"),
    (dict(trip_ticks=-1), ValueError,
     f"{P} trip_ticks must be an integer in 0..guard_timeout (0..4096; 0 = no stuck check), "
     f"not -1"),
    (dict(trip_ticks=None), TypeError,
     f"{P} trip_ticks must be an integer in 0..guard_timeout (0..4096; 0 = no stuck check), "
     f"not None"),
    (dict(fitness_bits=0), ValueError, f"{P} fitness_bits must be an integer in 1..32, not 0"),
    (dict(fitness_bits=33), ValueError,
     f"{P} fitness_bits must be an integer in 1..32, not 33"),
])
def test_parameter_validation(kwargs, exc, msg):
    with pytest.raises(exc) as info:
        LiveExperiment(**kwargs)
    assert str(info.value) == msg
    with pytest.raises(exc) as info:
        LiveExperimentModel(**kwargs)
    assert str(info.value) == msg.replace(f"{P} ", f"{P}Model ")


def test_defaults_and_counter_widths():
    dut = LiveExperiment()
    assert (dut.guard_ticks, dut.guard_timeout, dut.trip_ticks, dut.fitness_bits) == (
        16, 4096, 64, 16)
    assert len(dut.guard_count) == 13 and len(dut.fitness) == 16
    assert len(LiveExperiment(1, 1 << 24, 0, 8).guard_count) == 25


@pytest.mark.parametrize("params", [(16, 4096, 64, 16), (1, 1, 0, 1), (65535, 1 << 24, 1 << 24,
                                                                       32)])
def test_verilog_conversion(params):
    text = verilog.convert(LiveExperiment(*params), name="live_experiment")
    assert "module live_experiment" in text
    for port in ("out_of_band", "acc_start", "show_candidate", "guard_count", "stuck"):
        assert port in text


@pytest.mark.parametrize("params,long_shift", [((2, 9, 3, 8), 1), ((3, 12, 0, 16), 2),
                                                ((1, 5, 4, 4), 3)])
def test_long_guards_rtl_matches_model_and_oracle(params, long_shift):
    # ``long`` read with an accepted start: that guard waits g << k quiet ticks and times out
    # after timeout << k; the others as before
    dut = LiveExperiment(*params, long_shift=long_shift)
    policy = RandomPolicy(7 + long_shift, 0.7, 0.04, 0.3, params[3])
    rng = random.Random(long_shift)
    rows = simulate(dut, policy, 5000, extra=lambda c: {"long": int(rng.random() < 0.5)})
    assert_model_agrees(dut, rows)
    g, timeout, trip, _ = params
    lengths = {0: set(), 1: set()}
    for i0, oobs, first in finished_guards(rows):
        is_long = i0["long"]
        k = long_shift if is_long else 0
        assert (first["guard_count"], first["timed_out"], first["stuck"]) == guard_oracle(
            g << k, timeout << k, trip, oobs)
        lengths[is_long].add(first["guard_count"])
    assert lengths[0] and lengths[1] and max(lengths[1]) > timeout


@pytest.mark.parametrize("params,long_shift,small_shift", [((2, 9, 3, 8), 2, 1),
                                                            ((3, 12, 0, 16), 0, 2),
                                                            ((1, 5, 4, 4), 1, 3)])
def test_small_guards_rtl_matches_model_and_oracle(params, long_shift, small_shift):
    # ``small`` read with an accepted start: that guard waits g << ks quiet ticks and times
    # out after timeout << ks, unless ``long`` is high too (long wins)
    dut = LiveExperiment(*params, long_shift=long_shift, small_shift=small_shift)
    policy = RandomPolicy(11 + small_shift, 0.7, 0.04, 0.3, params[3])
    extra = select_inputs(random.Random(small_shift), p_small=0.5,
                          p_long=0.3 if long_shift else 0.0)
    rows = simulate(dut, policy, 6000, extra=extra)
    assert_model_agrees(dut, rows)
    g, timeout, trip, _ = params
    seen = set()
    for i0, oobs, first in finished_guards(rows):
        is_long, is_small = i0.get("long", 0), i0["small"]
        k = long_shift if is_long else small_shift if is_small else 0
        assert (first["guard_count"], first["timed_out"], first["stuck"]) == guard_oracle(
            g << k, timeout << k, trip, oobs)
        seen.add((is_long, is_small, first["timed_out"]))
    # each kind of guard ran, and a small one outlasted the plain time-out
    assert {(0, 0), (0, 1)} <= {s[:2] for s in seen}
    assert (0, 1, 1) in seen
    if long_shift:
        assert (1, 1) in {s[:2] for s in seen}


def test_long_shift_validation():
    with pytest.raises(ValueError, match=r"^LiveExperiment long_shift must be an integer in "
                                         r"0\.\.4, not 5$"):
        LiveExperiment(long_shift=5)
    with pytest.raises(ValueError, match=r"^LiveExperimentModel guard_timeout << long_shift "
                                         r"must be at most 16777216, not 33554432$"):
        LiveExperimentModel(guard_timeout=1 << 24, long_shift=1)
    assert "long" not in LiveExperiment().signature.members
    assert "long" in LiveExperiment(long_shift=2).signature.members
    with pytest.raises(ValueError, match=r"^LiveExperiment small_shift must be an integer in "
                                         r"0\.\.4, not -1$"):
        LiveExperiment(small_shift=-1)
    with pytest.raises(ValueError, match=r"^LiveExperiment guard_timeout << small_shift "
                                         r"must be at most 16777216, not 33554432$"):
        LiveExperiment(guard_timeout=1 << 23, small_shift=2)
    assert "small" not in LiveExperiment(long_shift=2).signature.members
    assert "small" in LiveExperiment(small_shift=1).signature.members


@pytest.mark.parametrize("params,shifts,long_shift,small_shift", [
    ((2, 9, 3, 8), (0, 1, 0), 0, 0),
    ((3, 12, 0, 16), (2, 0), 1, 1),
    ((1, 5, 4, 4), (0, 3, 1, 2), 2, 1),
])
def test_channel_guards_rtl_matches_model_and_oracle(params, shifts, long_shift, small_shift):
    # ``channel`` read with an accepted start: that guard's quiet ticks and time-out are
    # 2**shifts[channel] times what long/small make them; a channel changed mid-guard does
    # not change the guard under way
    dut = LiveExperiment(*params, long_shift=long_shift, small_shift=small_shift,
                         channel_shifts=shifts)
    policy = RandomPolicy(23 + sum(shifts), 0.7, 0.04, 0.3, params[3])
    extra = select_inputs(random.Random(len(shifts)), p_small=0.4 if small_shift else 0.0,
                          p_long=0.3 if long_shift else 0.0, channels=len(shifts))
    rows = simulate(dut, policy, 9000, extra=extra)
    assert_model_agrees(dut, rows)
    g, timeout, trip, _ = params
    seen = set()
    for i0, oobs, first in finished_guards(rows):
        k = long_shift if i0.get("long") else small_shift if i0.get("small") else 0
        k += shifts[i0["channel"]]
        assert (first["guard_count"], first["timed_out"], first["stuck"]) == guard_oracle(
            g << k, timeout << k, trip, oobs)
        seen.add((i0["channel"], first["timed_out"]))
    # every channel's guards ran; a channel with a shift outlasted the plain time-out
    assert {c for c, _ in seen} == set(range(len(shifts)))
    longest = max(range(len(shifts)), key=lambda c: shifts[c])
    assert (longest, 1) in seen


def test_channel_shifts_validation():
    assert "channel" not in LiveExperiment().signature.members
    dut = LiveExperiment(channel_shifts=[0, 1, 0])
    assert "channel" in dut.signature.members and dut.channel_shifts == (0, 1, 0)
    assert dut.model().channel_shifts == (0, 1, 0)
    with pytest.raises(ValueError, match=r"^LiveExperiment channel_shifts\[1\] must be an "
                                         r"integer in 0\.\.4, not 5$"):
        LiveExperiment(channel_shifts=(0, 5))
    with pytest.raises(TypeError, match=r"^LiveExperimentModel channel_shifts must be None or "
                                        r"a non-empty sequence of integers in 0\.\.4 \(one per "
                                        r"channel\), not \(\)$"):
        LiveExperimentModel(channel_shifts=())
    with pytest.raises(TypeError, match=r"^LiveExperiment channel_shifts\[0\] must be an "
                                        r"integer in 0\.\.4, not True$"):
        LiveExperiment(channel_shifts=[True])
    with pytest.raises(ValueError, match=r"^LiveExperiment guard_timeout << \(longest shift \+ "
                                         r"max\(channel_shifts\)\) must be at most 16777216, "
                                         r"not 33554432$"):
        LiveExperiment(guard_timeout=1 << 22, long_shift=2, channel_shifts=(1, 0))
