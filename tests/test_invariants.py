# amaranth: UnusedElaboratable=no
"""The core's invariants under randomised stimulus (issue 8), with monitors that raise.

What runs where:

* RTL: :class:`~hdl.core.SwarmPidCore` (``tuner="external"``, a scripted tuner with an exact
  latency) in Amaranth's simulator, in lockstep with :class:`~hdl.core.SwarmPidCoreModel`
  (equal outputs every cycle, including across resets), under :class:`tb.verif.invariants.
  CoreMonitor` (:mod:`tb.verif.core_runs`);
* RTL with the on-chip PSO tuner (``fitness="external"``): every candidate checked against
  :class:`~hdl.pso_tuner.PsoTunerModel`, every installed code checked for "do no harm";
* the model alone for the long (10^6-cycle) run.

The stimulus is hypothesis-drawn :class:`tb.verif.disturbances.DisturbancePlan` s: bursts,
disturbances that never clear, chattering comparators, random background bursts, and reset
pulses at any cycle. The default run simulates ~10^5 cycles in total; ``-m slow`` adds ~1.5 x 10^6.
"""

import random

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from hdl.allocator import AllocatorModel, waiting_bound
from hdl.control_box import ControlBoxModel
from hdl.core import SwarmPidCore, SwarmPidCoreModel
from hdl.landscapes import Bowl, Deceptive
from tb.verif.bounds import (accumulator_latency, hold_bound, pso_latency_bound, queue_bound,
                            service_bound)
from tb.verif.core_runs import run_external, run_model, run_pso
from tb.verif.disturbances import DisturbancePlan, plan_masks
from tb.verif.invariants import CoreMonitor, InvariantError

SETTINGS = dict(deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                      HealthCheck.data_too_large])

# --------------------------------------------------------------------------------------------
# strategies


@st.composite
def plans(draw, channels, cycles, resets=True):
    ch = st.integers(0, channels - 1)
    t = st.integers(0, cycles - 1)
    bursts = draw(st.lists(st.tuples(ch, t, st.integers(1, 400)), max_size=25))
    stuck = draw(st.lists(st.tuples(ch, t), max_size=3))
    chatter = draw(st.lists(st.tuples(ch, t, st.integers(1, 500),
                                      st.floats(0.05, 0.6)), max_size=3))
    background = draw(st.none() | st.tuples(st.floats(0.0005, 0.02), st.floats(0.003, 0.2)))
    rst = draw(st.lists(st.tuples(t, st.integers(1, 3)), max_size=4)) if resets else []
    seed = draw(st.integers(0, 2 ** 16))
    return DisturbancePlan(bursts=bursts, stuck=stuck, chatter=chatter, background=background,
                           resets=rst, seed=seed)


@st.composite
def core_params(draw):
    n = draw(st.integers(1, 16))
    m = draw(st.integers(1, min(n, 4)))
    b = draw(st.integers(2, 8))
    t_o = draw(st.integers(1, 24))
    settle = draw(st.integers(1, t_o))
    top = (1 << b) - 1
    div = draw(st.sampled_from([1, 1, 2, 3]) | st.lists(st.integers(1, 4), min_size=n,
                                                        max_size=n).map(tuple))
    gains = draw(st.lists(st.tuples(st.integers(0, top), st.integers(0, top),
                                    st.integers(0, top)), min_size=n, max_size=n))
    return dict(channels=n, pid_blocks=m, gain_bits=b, t_o=t_o, settle=settle,
                max_retunes=draw(st.integers(1, 3)), sample_div=div, initial_gains=gains,
                fault_retry=draw(st.sampled_from([0, 0, 1, 2, 7, 40])),
                # synchronisers on out_of_band: the monitors judge what the logic sees
                input_sync=draw(st.sampled_from([0, 0, 2, 3])))


latencies = st.integers(1, 30) | st.tuples(st.integers(1, 10), st.integers(10, 40))


def _masks(plan, params, cycles):
    return plan_masks(plan, params["channels"], cycles)


# --------------------------------------------------------------------------------------------
# the bounds


def test_stated_bounds_for_sixteen_channels():
    # The numbers quoted in the issue-8 report: N = 16, one tuner.
    # (a) the chip's default control box (t_o = 64 ticks, max_retunes = 3, one clock per tick)
    #     with the paper's PSO (P = 50, I = 50, every slot evaluated) and the fitness
    #     accumulator's W = 256-tick window (the issue-8 report had L = 701 801 with 24 cycles
    #     per particle update and 10 in iteration 0; issue 14's multiplier pipeline made them
    #     30 and 13)
    L = pso_latency_bound(50, 50, accumulator_latency(256))
    assert L == 716_651
    assert queue_bound(1, L) == 1 and queue_bound(2, L) == 716_654
    assert hold_bound(64, 3, 1, L) == 2_150_217
    assert hold_bound(64, 3, 2, L) == 4_300_176
    assert service_bound(16, 1, 64, 3, L) == 32_253_271
    assert service_bound(16, 2, 64, 3, L) == 34_401_416
    # (b) the randomised tests below: t_o = 12, max_retunes = 2, tuner latency <= 20
    assert service_bound(16, 1, 12, 2, 20) == 15 * (2 + 36 + 2 * 22 + 1) + 1 == 1246
    assert service_bound(16, 2, 12, 2, 20) == 8 * (2 + 36 + 2 * (23 + 21) + 1) == 1016
    # the formula is the allocator's with H from the control box
    for n, m in [(16, 1), (16, 2), (16, 3), (5, 2), (2, 1)]:
        h = hold_bound(12, 2, m, 20)
        assert service_bound(n, m, 12, 2, 20) == waiting_bound(n, m, h)


def test_pso_latency_bound_is_exact_on_the_rtl():
    from amaranth.sim import Simulator
    cases = [(2, 2, 4, 1), (3, 2, 5, 1), (2, 3, 3, 1), (2, 2, 4, 2), (2, 2, 3, 3)]
    for p, i, w, d in cases:
        # the plain core: the bound is the plain logic's (the chip's synchronisers and
        # switch registers delay every answer by input_sync + 1 clocks)
        core = SwarmPidCore(channels=2, pid_blocks=1, t_o=3, settle=1, max_retunes=1,
                            sample_div=d, window=w, input_sync=0, switch_regs=False,
                            pso=dict(particles=p, iterations=i, skip_unmoved=False,
                                     stall_iterations=0))
        seen = {}

        async def bench(ctx):
            ctx.set(core.out_of_band, 1)
            busy_cycles, prev, rng = 0, 0, random.Random(1)
            for _ in range(20000):
                ctx.set(core.err_bit, rng.randint(0, 1))
                busy = ctx.get(core.tuner_busy)
                busy_cycles += busy
                if prev and not busy:
                    seen["busy"] = busy_cycles
                    return
                prev = busy
                await ctx.tick()

        sim = Simulator(core)
        sim.add_clock(1e-6)
        sim.add_testbench(bench)
        sim.run()
        bound = pso_latency_bound(p, i, accumulator_latency(w, d))
        if d == 1:
            assert seen["busy"] == bound, (p, i, w, d)
        else:
            assert seen["busy"] <= bound, (p, i, w, d)


@pytest.mark.parametrize("latency", [1, 9, 23])
def test_waiting_bound_is_reached_exactly_with_one_block(latency):
    # Every one of 16 channels disturbed for ever from cycle 0, one block: each holds the block
    # for exactly H cycles (max_retunes tunings, then the fault release) and channel 15 waits
    # exactly D. On the RTL, in lockstep with the model.
    params = dict(channels=16, pid_blocks=1, t_o=12, settle=3, max_retunes=2)
    d = service_bound(16, 1, 12, 2, latency)
    cycles = d + 30
    stats = run_external(params, [0xFFFF] * cycles, [False] * cycles, latency=latency)
    assert stats.max_wait == d
    assert stats.max_hold == hold_bound(12, 2, 1, latency)
    assert stats.faults == 15            # everyone but the last, which is still being served


@pytest.mark.parametrize("m", [2, 3])
def test_bounds_hold_with_several_blocks_and_the_queue_bound_is_reached(m):
    params = dict(channels=16, pid_blocks=m, t_o=12, settle=3, max_retunes=2)
    latency = 9
    d = service_bound(16, m, 12, 2, latency)
    stats = run_model(params, [0xFFFF] * (d + 30), [False] * (d + 30), latency=latency)
    assert stats.max_queue == queue_bound(m, latency)
    assert stats.max_wait <= d and stats.max_hold <= hold_bound(12, 2, m, latency)


# --------------------------------------------------------------------------------------------
# random stimulus on the RTL


@settings(max_examples=10, **SETTINGS)
@given(params=core_params(), plan=plans(16, 2000), latency=latencies,
       seed=st.integers(0, 1000), p_improved=st.floats(0, 1))
def test_random_configurations_keep_every_invariant(params, plan, latency, seed, p_improved):
    oob, rst = _masks(plan, params, 2000)
    run_external(params, oob, rst, latency=latency, seed=seed, p_improved=p_improved)


@pytest.mark.parametrize("m", [1, 2])
@settings(max_examples=4, **SETTINGS)
@given(plan=plans(16, 3000), latency=latencies, seed=st.integers(0, 1000))
def test_sixteen_channels_keep_every_invariant(m, plan, latency, seed):
    params = dict(channels=16, pid_blocks=m, t_o=12, settle=3, max_retunes=2)
    oob, rst = _masks(plan, params, 3000)
    run_external(params, oob, rst, latency=latency, seed=seed)


def _episodes(length, offsets, script):
    """One run made of episodes: a reset at the start of each (clean chip) and one more at
    ``offset`` into it; ``script(t)`` is the disturbance at cycle t of an episode."""
    oob, rst = [], []
    for off in offsets:
        for t in range(length):
            oob.append(script(t))
            rst.append(t == 0 or t == off)
    return oob, rst


@pytest.mark.parametrize("input_sync", [0, 2])
def test_reset_at_every_cycle_of_a_contended_tune_leaves_a_clean_chip(input_sync):
    # Two channels that never settle and one burst, two blocks, one tuner: the episode passes
    # through every state (assign, ACTIVE, QUEUED, TUNING, the done and load cycles, the fault
    # release). A reset lands at every cycle of it in turn. With synchronisers, whose flops are
    # not reset, the logic sees the inputs of the cycles before a reset, in the RTL and the
    # model alike, and every invariant still holds.
    params = dict(channels=3, pid_blocks=2, t_o=6, settle=2, max_retunes=2,
                  initial_gains=[(1, 2, 3), (4, 5, 6), (7, 8, 9)], input_sync=input_sync)

    def script(t):
        return 0b011 | (0b100 if 20 <= t < 60 else 0)

    oob, rst = _episodes(130, range(1, 126), script)
    stats = run_external(params, oob, rst, latency=9, p_improved=1.0)
    assert stats.resets == 2 * 125
    assert stats.loads > 0 and stats.faults > 0


@pytest.mark.parametrize("reset_at", [7, 8, 20, 36, 37])
def test_reset_mid_tune_with_an_off_chip_tuner_that_keeps_running(reset_at):
    # tuner="external": the off-chip tuner is not reset with the chip and answers its tune
    # (improved, new codes) after the reset. The chip must ignore that done: no load, the store
    # keeps its reset codes (the monitor also fails on any store change without a tune since
    # the reset).
    params = dict(channels=2, pid_blocks=1, t_o=4, settle=2, max_retunes=2,
                  initial_gains=[(1, 1, 1), (2, 2, 2)])
    # channel 0 disturbed until the reset: assign 1, ACTIVE 2..5, QUEUED 6, TUNING from 7
    # (start in 7), done in 7 + 30 = 37
    oob = [1 if t <= reset_at else 0 for t in range(120)]
    rst = [t == reset_at for t in range(120)]
    stats = run_external(params, oob, rst, latency=30, p_improved=1.0, tuner_resets=False,
                         check_bounds=False)
    assert stats.resets == 1 and stats.loads == 0 and stats.tunes == 1


# --------------------------------------------------------------------------------------------
# do no harm, with the on-chip PSO tuner


def _tables(seed, kind):
    rng = np.random.default_rng(seed)
    out = []
    for c in range(3):
        if kind == "random":
            out.append(rng.integers(0, 1000, size=(16, 16, 16)))
        elif kind == "bowl":
            out.append(Bowl(4, center=tuple(int(x) for x in rng.integers(0, 16, 3))).table)
        else:
            out.append(Deceptive(4).table)
    return out


@settings(max_examples=6, **SETTINGS)
@given(seed=st.integers(0, 10_000), kind=st.sampled_from(["random", "bowl", "deceptive"]),
       noisy=st.booleans(), plan=plans(3, 3000), latency=st.integers(1, 6),
       m=st.integers(1, 2), pso_seed=st.integers(1, 65535))
def test_pso_never_installs_codes_worse_than_the_channel_had(seed, kind, noisy, plan, latency,
                                                            m, pso_seed):
    tables = _tables(seed, kind)
    params = dict(channels=3, pid_blocks=m, t_o=6, settle=2, max_retunes=2,
                  initial_gains=[(3, 3, 3), (8, 8, 8), (12, 1, 5)])
    pso = dict(particles=4, iterations=3, seed=pso_seed)
    oob, rst = plan_masks(plan, 3, 3000)
    noise = (lambda r: r.randint(-40, 40)) if noisy else None
    stats, records = run_pso(params, pso, lambda c, k: int(tables[c][k]), oob, rst,
                             latency=latency, noise=noise, seed=seed)
    for r in records:
        assert r["improved"] == (r["best"] < r["init_fitness"])
        if not r["improved"]:
            assert r["codes"] == r["init"]
        elif not noisy:
            c = r["channel"]
            assert tables[c][r["codes"]] < tables[c][r["init"]]


def test_pso_reset_at_every_fifth_cycle_of_a_tune_restarts_as_a_fresh_chip():
    # After every reset the next tune must request exactly the candidates of a fresh
    # PsoTunerModel (LFSR back at its seed, particle memory rewritten before it is read).
    params = dict(channels=2, pid_blocks=1, t_o=5, settle=2, max_retunes=1,
                  initial_gains=[(2, 3, 4), (9, 9, 9)])
    pso = dict(particles=3, iterations=2, seed=77)
    bowl = Bowl(4, center=(9, 5, 12)).table
    oob, rst = _episodes(150, range(1, 146, 5), lambda t: 0b01 | (0b10 if t > 60 else 0))
    stats, records = run_pso(params, pso, lambda c, k: int(bowl[k]), oob, rst, latency=2)
    assert stats.resets == 2 * 29
    assert records and any(r["improved"] for r in records)


# --------------------------------------------------------------------------------------------
# the monitors have teeth: each broken variant of the model is caught


def _monitored_model(params, oob, latency=5, **kw):
    return run_model(params, oob, [False] * len(oob), latency=latency, **kw)


def _starving_stimulus(cycles):
    # channels 0 and 1 take turns so that one of them always waits when the block frees;
    # channel 2 is disturbed for ever
    return [0b100 | (0b001 if t % 20 < 10 else 0b010) for t in range(cycles)]


def test_monitor_catches_a_fixed_priority_allocator(monkeypatch):
    params = dict(channels=3, pid_blocks=1, t_o=12, settle=2, max_retunes=2)
    oob = _starving_stimulus(2000)
    stats = _monitored_model(params, oob)          # round robin: fine
    assert stats.max_wait <= service_bound(3, 1, 12, 2, 5)

    def fixed_priority(self, request):
        waiting = self.waiting(request)
        ready = [c for c in range(self.channels) if (waiting >> c) & 1]
        free = [b for b, c in enumerate(self.blocks) if c is None]
        return list(zip(free, ready))

    monkeypatch.setattr(AllocatorModel, "grants", fixed_priority)
    with pytest.raises(InvariantError, match="channel 2 has waited"):
        _monitored_model(params, oob)


def test_monitor_catches_a_double_grant(monkeypatch):
    params = dict(channels=4, pid_blocks=2, t_o=12, settle=2, max_retunes=2)

    def greedy(self, request):
        waiting = self.waiting(request)
        ready = [c for c in range(self.channels) if (waiting >> c) & 1]
        free = [b for b, c in enumerate(self.blocks) if c is None]
        return [(b, ready[0]) for b in free] if ready else []

    monkeypatch.setattr(AllocatorModel, "grants", greedy)
    with pytest.raises(InvariantError, match="on two blocks"):
        _monitored_model(params, [0b0001] * 50)


def test_monitor_catches_a_control_box_that_ignores_improved(monkeypatch):
    params = dict(channels=2, pid_blocks=1, t_o=4, settle=2, max_retunes=3)
    step = ControlBoxModel.step

    def careless(self, **kw):
        kw["improved"] = kw.get("done", 0)
        return step(self, **kw)

    monkeypatch.setattr(ControlBoxModel, "step", careless)
    with pytest.raises(InvariantError, match="without an improved done"):
        _monitored_model(params, [0b01] * 400, p_improved=0.0)


def test_monitor_catches_a_reset_that_keeps_the_gain_store(monkeypatch):
    params = dict(channels=2, pid_blocks=1, t_o=4, settle=2, max_retunes=3)
    reset = SwarmPidCoreModel.reset

    def partial(self, out_of_band=None):
        store = getattr(self, "store", None)
        reset(self, out_of_band)
        if store is not None:
            self.store = store

    monkeypatch.setattr(SwarmPidCoreModel, "reset", partial)
    oob = [0b01] * 300
    with pytest.raises(InvariantError, match="not clean after reset"):
        run_model(params, oob, [t == 250 for t in range(300)], latency=5, p_improved=1.0)


def test_monitor_catches_codes_that_are_not_the_channels():
    mon = CoreMonitor(2, 1, 4, 2, [(1, 1, 1), (2, 2, 2)])
    model = SwarmPidCoreModel(channels=2, pid_blocks=1, t_o=4, settle=2, max_retunes=2,
                              initial_gains=[(1, 1, 1), (2, 2, 2)], input_sync=0,
                              switch_regs=False)
    outs = model.outputs()
    mon.observe(outs, 0b10)
    outs = model.step(0b10)
    mon.observe(outs, 0b10)            # the assign cycle: registers still loading
    outs = dict(model.step(0b10))
    outs["kp"] = [1]                   # channel 1's block showing channel 0's Kp
    with pytest.raises(InvariantError, match="shows codes"):
        mon.observe(outs, 0b10)


# --------------------------------------------------------------------------------------------
# long runs (-m slow): >= 10^5 cycles on the RTL, 10^6 on the model


@pytest.mark.slow
@pytest.mark.parametrize("m", [1, 2])
@settings(max_examples=3, **SETTINGS)
@given(plan=plans(16, 40_000), latency=latencies, seed=st.integers(0, 1000))
def test_long_random_runs_on_the_rtl(m, plan, latency, seed):
    # 2 x 3 x 40 000 = 240 000 RTL cycles (plus the model in lockstep)
    params = dict(channels=16, pid_blocks=m, t_o=12, settle=3, max_retunes=2)
    oob, rst = plan_masks(plan, 16, 40_000)
    run_external(params, oob, rst, latency=latency, seed=seed)


@pytest.mark.slow
@settings(max_examples=2, **SETTINGS)
@given(plan=plans(3, 50_000), seed=st.integers(0, 10_000), noisy=st.booleans())
def test_long_pso_runs_do_no_harm(plan, seed, noisy):
    # 2 x 50 000 cycles of the core with its PSO tuner
    tables = _tables(seed, "random")
    params = dict(channels=3, pid_blocks=2, t_o=6, settle=2, max_retunes=2)
    oob, rst = plan_masks(plan, 3, 50_000)
    noise = (lambda r: r.randint(-40, 40)) if noisy else None
    run_pso(params, dict(particles=5, iterations=4, seed=seed % 65535 + 1),
            lambda c, k: int(tables[c][k]), oob, rst, latency=3, noise=noise, seed=seed)


@pytest.mark.slow
def test_pso_reset_at_every_cycle_of_a_tune():
    params = dict(channels=2, pid_blocks=1, t_o=5, settle=2, max_retunes=1,
                  initial_gains=[(2, 3, 4), (9, 9, 9)])
    bowl = Bowl(4, center=(9, 5, 12)).table
    oob, rst = _episodes(150, range(1, 146), lambda t: 0b01 | (0b10 if t > 60 else 0))
    run_pso(params, dict(particles=3, iterations=2, seed=77), lambda c, k: int(bowl[k]),
            oob, rst, latency=2)


@pytest.mark.slow
@pytest.mark.parametrize("m", [1, 2])
def test_a_million_cycles_on_the_model(m):
    params = dict(channels=16, pid_blocks=m, t_o=12, settle=3, max_retunes=2)
    rng = random.Random(m)
    cycles = 500_000
    plan = DisturbancePlan(background=(0.002, 0.02),
                           stuck=[(rng.randrange(16), rng.randrange(cycles)) for _ in range(3)],
                           chatter=[(rng.randrange(16), rng.randrange(cycles), 5000, 0.2)
                                    for _ in range(5)],
                           bursts=[(rng.randrange(16), rng.randrange(cycles), 3000)
                                   for _ in range(20)],
                           resets=[(rng.randrange(cycles), 1) for _ in range(10)], seed=m)
    oob, rst = plan_masks(plan, 16, cycles)
    stats = run_model(params, oob, rst, latency=(1, 20), seed=m)
    assert stats.cycles == cycles and stats.faults > 0 and stats.loads > 0


# --------------------------------------------------------------------------------------------
# fault retry


@pytest.mark.parametrize("retry", [0, 1, 30])
def test_fault_retry_serves_a_channel_that_never_goes_quiet_again(retry):
    # Channel 0 is disturbed for ever: given up after max_retunes tunings. Without a retry it
    # stays masked; with one it requests again after `retry` of its ticks, is given up again,
    # and so on -- while channel 1 is still served within the bound. RTL == model every cycle.
    params = dict(channels=2, pid_blocks=1, t_o=4, settle=2, max_retunes=1, fault_retry=retry,
                  sample_div=(2, 1))
    oob = [0b01 | (0b10 if t % 300 < 3 else 0) for t in range(1500)]
    stats = run_external(params, oob, [False] * len(oob), latency=5, p_improved=0.0)
    if retry:
        assert stats.faults >= 3
    else:
        assert stats.faults == 1
    assert stats.max_wait <= service_bound(2, 1, 4, 1, 5, 2)


def test_monitor_catches_a_core_that_does_not_retry(monkeypatch):
    params = dict(channels=2, pid_blocks=1, t_o=4, settle=2, max_retunes=1, fault_retry=10)
    step = SwarmPidCoreModel.step

    def forgetful(self, *args, **kw):
        self.fault_age = [0] * self.channels      # the retry counter never advances
        return step(self, *args, **kw)

    monkeypatch.setattr(SwarmPidCoreModel, "step", forgetful)
    with pytest.raises(InvariantError, match="still faulted after 10 ticks"):
        _monitored_model(params, [0b01] * 400, p_improved=0.0)


def test_fault_retry_is_validated():
    with pytest.raises(ValueError, match="SwarmPidCore fault_retry must be an integer in "
                                         r"0\.\.16777216 \(ticks; 0 = never\), not -1"):
        SwarmPidCore(fault_retry=-1)


def test_monitor_catches_a_retry_one_tick_late(monkeypatch):
    params = dict(channels=2, pid_blocks=1, t_o=4, settle=2, max_retunes=1, fault_retry=10)
    step = SwarmPidCoreModel.step

    def late(self, *args, **kw):
        self.fault_retry = 11                     # the monitor was told 10
        try:
            return step(self, *args, **kw)
        finally:
            self.fault_retry = 10

    monkeypatch.setattr(SwarmPidCoreModel, "step", late)
    with pytest.raises(InvariantError, match="still faulted after 10 ticks"):
        _monitored_model(params, [0b01] * 400, p_improved=0.0)
