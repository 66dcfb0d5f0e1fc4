# amaranth: UnusedElaboratable=no
"""ControlBox: exact cycle timing, queue, fault policy, RTL against the model, validation.

Every simulation here runs the RTL and :class:`ControlBoxModel` side by side and asserts that all
outputs agree in every cycle. Directed tests then check the recorded trace against timings
computed by hand from the documented semantics (cycle 0 is the first cycle after reset; inputs
set in cycle ``c`` act at the edge closing ``c``; registered outputs show the result in
``c + 1``). The tuner side of the port is driven by :class:`FakeTuner`.
"""

import random

import pytest
from amaranth.back import verilog
from amaranth.sim import Simulator
from hypothesis import given, settings, strategies as st

from hdl.control_box import BlockState, ControlBox, ControlBoxModel

IDLE, ACTIVE, QUEUED, TUNING = (BlockState.IDLE, BlockState.ACTIVE, BlockState.QUEUED,
                                BlockState.TUNING)


# --------------------------------------------------------------------------------------------
# Harness


class FakeTuner:
    """Tuner side of the port: answers ``latency`` cycles after the cycle of ``start``.

    Follows the protocol of ``hdl/signatures.py``: ``busy`` from the cycle after ``start`` until
    the cycle of ``done`` (inclusive), ``done`` for one cycle with the result. ``result`` maps
    the number of the job (0, 1, ...) to ``(kp, ki, kd, improved)``, or is a callable of
    ``(job, channel, block, init)``. ``starts`` records ``(cycle, block, channel, init codes)``.
    """

    def __init__(self, latency=5, result=None):
        self.latency = latency
        self.result = result if result is not None else (lambda job, ch, blk, init: (
            (init[0] + 1) & 0xF, init[1], (init[2] + 3) & 0xF, 1))
        self.remaining = 0
        self.job = 0
        self.current = None
        self.starts = []
        self.dones = []

    def drive(self, cycle):
        """The tuner's outputs in ``cycle`` (a Moore machine: they depend on its state only)."""
        if self.remaining:
            done = self.remaining == 1
            out = {"busy": 1, "done": int(done)}
            if done:
                kp, ki, kd, imp = self.current
                out.update(kp=kp, ki=ki, kd=kd, improved=imp)
                self.dones.append(cycle)
            return out
        return {"busy": 0, "done": 0}

    def observe(self, cycle, out):
        """Advance over the edge closing ``cycle``, seeing the control box's outputs."""
        busy = self.remaining > 0
        if self.remaining:
            self.remaining -= 1
        if out["tuner_start"]:
            assert not busy, f"start while the tuner is busy (cycle {cycle})"
            init = (out["tuner_init_kp"], out["tuner_init_ki"], out["tuner_init_kd"])
            self.starts.append((cycle, out["tuner_block"], out["tuner_channel"], init))
            res = self.result
            self.current = (res(self.job, out["tuner_channel"], out["tuner_block"], init)
                            if callable(res) else res[self.job])
            self.job += 1
            self.remaining = self.latency


def _pack(values, width):
    word = 0
    for i, v in enumerate(values):
        word |= v << (i * width)
    return word


def _chan_width(channels):
    return (max(channels, 2) - 1).bit_length()


def _read(ctx, dut):
    nb = dut.pid_blocks
    raw = ctx.get(dut.state.as_value())
    t = dut.tuner
    return {
        "state": [BlockState((raw >> (2 * i)) & 3) for i in range(nb)],
        "release": ctx.get(dut.release),
        "fault": ctx.get(dut.fault),
        "tuning": ctx.get(dut.tuning),
        "load": ctx.get(dut.load),
        "load_kp": ctx.get(dut.load_kp),
        "load_ki": ctx.get(dut.load_ki),
        "load_kd": ctx.get(dut.load_kd),
        "tuner_start": ctx.get(t.start),
        "tuner_channel": ctx.get(t.channel),
        "tuner_block": ctx.get(t.block),
        "tuner_init_kp": ctx.get(t.init_kp),
        "tuner_init_ki": ctx.get(t.init_ki),
        "tuner_init_kd": ctx.get(t.init_kd),
    }


_IN_DEFAULTS = {"assign": 0, "out_of_band": 0, "tick": 0, "busy": 0, "done": 0, "kp": 0,
                "ki": 0, "kd": 0, "improved": 0}


def set_tuner_ports(ctx, ports, inp):
    """Drive the tuners' side of the ports from ``inp`` as :meth:`ControlBoxModel.step` takes
    it: ``busy``/``done``/``improved`` bit ``t`` for port ``t``, codes as one int (one port) or
    a list of one per port."""
    for t, p in enumerate(ports):
        for key in ("busy", "done", "improved"):
            ctx.set(getattr(p, key), (inp[key] >> t) & 1)
        for key in ("kp", "ki", "kd"):
            v = inp[key]
            ctx.set(getattr(p, key), v[t] if isinstance(v, (list, tuple)) else v)


def simulate(params, stimulus, cycles, read=None):
    """Run RTL and model for ``cycles`` cycles; assert equal outputs every cycle.

    ``stimulus(cycle, outputs)`` returns the inputs of the cycle as keyword arguments of
    :meth:`ControlBoxModel.step` (missing ones are 0). ``read(ctx, dut)`` gives the RTL's
    outputs in the model's form (default :func:`_read`, one tuner). Returns the list of
    per-cycle ``(outputs, inputs)``.
    """
    read = _read if read is None else read
    dut = ControlBox(**params)
    model = dut.model()
    nb, b = dut.pid_blocks, dut.gain_bits
    cw = _chan_width(dut.channels)
    zeros = [0] * nb
    trace = []
    ports = dut.tuner_ports

    async def bench(ctx):
        for cycle in range(cycles):
            out = read(ctx, dut)
            exp = model.outputs()
            assert out == exp, f"cycle {cycle}: RTL {out} != model {exp}"
            inp = dict(_IN_DEFAULTS)
            inp.update(stimulus(cycle, out))
            for key in ("assign", "out_of_band", "tick"):
                ctx.set(getattr(dut, key), inp[key])
            ctx.set(dut.channel.as_value(), _pack(inp.get("channel", zeros), cw))
            for key in ("cur_kp", "cur_ki", "cur_kd"):
                ctx.set(getattr(dut, key).as_value(), _pack(inp.get(key, zeros), b))
            set_tuner_ports(ctx, ports, inp)
            trace.append((out, inp))
            model.step(**inp)
            await ctx.tick()

    sim = Simulator(dut)
    sim.add_clock(1e-6)
    sim.add_testbench(bench)
    sim.run()
    return trace


class Scenario:
    """Directed stimulus: assigns at given cycles, periodic ticks, comparator bits by cycle.

    Parameters
    ----------
    nb : int
        PID blocks.
    assigns : dict
        ``{cycle: {block: channel}}``.
    period, phase : int or list
        Ticks of block ``m`` at cycles ``c`` with ``c % period[m] == phase[m]``.
    oob : callable
        ``oob(block, cycle) -> 0/1``.
    tuner : FakeTuner
    cur : callable, optional
        ``cur(block, cycle) -> (kp, ki, kd)``, the codes on ``cur_k*``; default (5, 6, 7).
    """

    def __init__(self, nb, assigns, period, phase, oob, tuner, cur=None):
        self.nb = nb
        self.assigns = assigns
        self.period = period if isinstance(period, list) else [period] * nb
        self.phase = phase if isinstance(phase, list) else [phase] * nb
        self.oob = oob
        self.tuner = tuner
        self.cur = cur or (lambda blk, c: (5, 6, 7))

    def __call__(self, c, out):
        nb = self.nb
        inp = self.tuner.drive(c)
        self.tuner.observe(c, out)
        a = self.assigns.get(c, {})
        inp["assign"] = sum(1 << blk for blk in a)
        inp["channel"] = [a.get(blk, 0) for blk in range(nb)]
        inp["tick"] = sum(1 << blk for blk in range(nb)
                          if c % self.period[blk] == self.phase[blk])
        inp["out_of_band"] = sum(self.oob(blk, c) << blk for blk in range(nb))
        codes = [self.cur(blk, c) for blk in range(nb)]
        inp["cur_kp"] = [k[0] for k in codes]
        inp["cur_ki"] = [k[1] for k in codes]
        inp["cur_kd"] = [k[2] for k in codes]
        return inp


def states(trace, blk):
    return [out["state"][blk] for out, _ in trace]


def cycles_where(trace, key, blk=None):
    """Cycles in which output ``key`` (bit ``blk`` if given) is 1."""
    res = []
    for c, (out, _) in enumerate(trace):
        v = out[key]
        if (v >> blk) & 1 if blk is not None else v:
            res.append(c)
    return res


def transitions(trace, blk):
    """``[(cycle, new_state)]`` for every state change of block ``blk``."""
    res, prev = [], IDLE
    for c, s in enumerate(states(trace, blk)):
        if s is not prev:
            res.append((c, s))
            prev = s
    return res


# --------------------------------------------------------------------------------------------
# Tier 1 / tier 2 timing around t_o
#
# Common set-up: t_o = 8 ticks, ticks every 4 cycles at cycles 3, 7, 11, ... (c % 4 == 3),
# assign at cycle 1, so the block is ACTIVE from cycle 2 and tick j (j = 1, 2, ...) of the
# assignment is at cycle 4 j - 1. The disturbance "clears at tick k": the comparator is 1 at
# ticks 1 .. k-1 and 0 from tick k on (it drops at cycle 4 k - 2).

T_O = 8


def _clear_at(k):
    return lambda blk, c: int(c < 4 * k - 2)


@pytest.mark.parametrize("settle,k,expect", [
    # settle = 3: tier 1 is possible while k + settle - 1 <= t_o, i.e. k <= 6.
    (3, 5, ("release", 28)),  # clears one tick before the limit: released at tick 7, cycle 27
    (3, 6, ("release", 32)),  # clears exactly at the limit: released at tick 8 = t_o
    (3, 7, ("queue", 32)),    # one tick too late: timeout at tick 8 (cycle 31), QUEUED at 32
    # settle = 1: the limit is k = t_o itself.
    (1, 7, ("release", 28)),  # clears at tick 7, one before t_o
    (1, 8, ("release", 32)),  # clears at tick t_o: release wins over the timeout
    (1, 9, ("queue", 32)),    # clears at tick 9, after t_o
])
def test_disturbance_clears_around_t_o(settle, k, expect):
    tuner = FakeTuner(latency=5)
    scen = Scenario(1, {1: {0: 2}}, 4, 3, _clear_at(k), tuner)
    trace = simulate({"channels": 3, "pid_blocks": 1, "t_o": T_O, "settle": settle,
                      "max_retunes": 2}, scen, 60)
    kind, cycle = expect
    tr = transitions(trace, 0)
    assert tr[0] == (2, ACTIVE)
    if kind == "release":
        assert tr[1:] == [(cycle, IDLE)]
        assert cycles_where(trace, "release", 0) == [cycle]
        assert cycles_where(trace, "fault") == []
        assert tuner.starts == []
    else:
        # QUEUED at 32; granted in cycle 32, so start and TUNING in 33; the tuner's done at
        # 33 + 5 = 38; ACTIVE again at 39 with a cleared timer. Ticks of the new round are at
        # 39, 43, 47, ... and the comparator is quiet by then, so the block is released after
        # `settle` ticks: at tick `settle` of the new round, cycle 39 + 4 (settle - 1), seen + 1.
        rel = 39 + 4 * (settle - 1) + 1
        assert tr[1:] == [(cycle, QUEUED), (33, TUNING), (39, ACTIVE), (rel, IDLE)]
        assert tuner.starts == [(33, 0, 2, (5, 6, 7))]
        assert tuner.dones == [38]
        assert cycles_where(trace, "tuning", 0) == list(range(33, 39))
        assert cycles_where(trace, "load", 0) == [39]
        assert (trace[39][0]["load_kp"], trace[39][0]["load_ki"],
                trace[39][0]["load_kd"]) == (6, 6, 10)
        assert cycles_where(trace, "release", 0) == [rel]


def test_paper_fig8_pulse_handled_by_pid():
    # Fig. 8: a momentary pulse (switched on, then off after a while) is handled within t_o
    # without the tuner. The comparator fires before the assign and stays 1 for ticks 1..3.
    tuner = FakeTuner()
    scen = Scenario(1, {1: {0: 1}}, 4, 3, lambda blk, c: int(c < 14), tuner)
    trace = simulate({"channels": 3, "pid_blocks": 1, "t_o": T_O, "settle": 2}, scen, 40)
    # quiet from tick 4 (cycle 15); settle = 2 -> released at tick 5 = cycle 19, seen at 20.
    assert transitions(trace, 0) == [(2, ACTIVE), (20, IDLE)]
    assert tuner.starts == []


def test_settle_count_restarts_on_an_out_of_band_tick():
    # Comparator per tick of the assignment: 1, 0, 0, 1, 0, 0, 0 -> with settle = 3 the first
    # quiet run (ticks 2-3) is interrupted at tick 4; release at tick 7 (cycle 27, seen 28).
    pattern = {1: 1, 2: 0, 3: 0, 4: 1}
    oob = lambda blk, c: pattern.get((c + 1) // 4, 0) if c % 4 == 3 else 1
    tuner = FakeTuner()
    trace = simulate({"channels": 2, "pid_blocks": 1, "t_o": T_O, "settle": 3},
                     Scenario(1, {1: {0: 1}}, 4, 3, oob, tuner), 40)
    assert transitions(trace, 0) == [(2, ACTIVE), (28, IDLE)]
    # Without the interruption the same settle count would release at tick 4 (cycle 16).
    pattern[4] = 0
    trace = simulate({"channels": 2, "pid_blocks": 1, "t_o": T_O, "settle": 3},
                     Scenario(1, {1: {0: 1}}, 4, 3, oob, FakeTuner()), 40)
    assert transitions(trace, 0) == [(2, ACTIVE), (16, IDLE)]


def test_comparator_is_only_sampled_on_ticks():
    # The comparator glitches between ticks (cycles 8-10) but is 0 on every tick from tick 1 on:
    # the glitch is invisible. settle = 3 -> release at tick 3 (cycle 11, seen 12).
    oob = lambda blk, c: int(8 <= c <= 10 and c % 4 != 3)
    trace = simulate({"channels": 2, "pid_blocks": 1, "t_o": T_O, "settle": 3},
                     Scenario(1, {1: {0: 1}}, 4, 3, oob, FakeTuner()), 20)
    assert transitions(trace, 0) == [(2, ACTIVE), (12, IDLE)]


def test_t_o_of_one_tick():
    # t_o = 1, settle = 1: the first tick decides. Ticks every 3 cycles (c % 3 == 2).
    # Out of band on the first tick -> QUEUED at 3, TUNING 4, done 4 + 2 = 6, ACTIVE 7.
    # Next tick at 8 is quiet -> released, seen at 9.
    tuner = FakeTuner(latency=2)
    oob = lambda blk, c: int(c < 5)
    trace = simulate({"channels": 1, "pid_blocks": 1, "t_o": 1, "settle": 1, "max_retunes": 1},
                     Scenario(1, {0: {0: 0}}, 3, 2, oob, tuner), 15)
    assert transitions(trace, 0) == [(1, ACTIVE), (3, QUEUED), (4, TUNING), (7, ACTIVE),
                                     (9, IDLE)]
    assert cycles_where(trace, "tuner_start") == [4]


def test_not_improved_keeps_old_codes():
    tuner = FakeTuner(latency=3, result={0: (9, 9, 9, 0), 1: (1, 2, 3, 1), 2: (4, 4, 4, 0)})
    trace = simulate({"channels": 3, "pid_blocks": 1, "t_o": 2, "settle": 1, "max_retunes": 3},
                     Scenario(1, {0: {0: 2}}, 2, 1, lambda blk, c: int(c < 20), tuner), 40)
    # ACTIVE 1; ticks at 1, 3 -> QUEUED 4, TUNING 5, done 8 (not improved), ACTIVE 9, ticks
    # 9, 11 -> QUEUED 12, TUNING 13, done 16 (improved), ACTIVE 17 with load, ticks 17 (oob),
    # 19 (oob) -> QUEUED 20, TUNING 21, done 24 (not improved), ACTIVE 25, tick 25 quiet ->
    # released at 26.
    assert cycles_where(trace, "load", 0) == [17]
    out17 = trace[17][0]
    assert (out17["load_kp"], out17["load_ki"], out17["load_kd"]) == (1, 2, 3)
    assert transitions(trace, 0)[:7] == [(1, ACTIVE), (4, QUEUED), (5, TUNING), (9, ACTIVE),
                                         (12, QUEUED), (13, TUNING), (17, ACTIVE)]
    # load_k* hold their value.
    assert all(out["load_kp"] == 1 for out, _ in trace[17:])
    assert transitions(trace, 0)[7:] == [(20, QUEUED), (21, TUNING), (25, ACTIVE), (26, IDLE)]


# --------------------------------------------------------------------------------------------
# Fault policy


def test_retry_limit_faults_and_releases():
    # Disturbance never clears, max_retunes = 2, t_o = 8, ticks at c % 4 == 3, tuner latency 5.
    # Round 0: ACTIVE 2, timeout at tick 8 (cycle 31) -> QUEUED 32, TUNING 33, done 38.
    # Round 1: ACTIVE 39, ticks 39..67 -> QUEUED 68, TUNING 69, done 74.
    # Round 2: ACTIVE 75, tick 8 at 103 -> retunes == 2: release + fault at 104, IDLE.
    tuner = FakeTuner(latency=5)
    trace = simulate({"channels": 3, "pid_blocks": 1, "t_o": T_O, "settle": 2,
                      "max_retunes": 2},
                     Scenario(1, {1: {0: 1}}, 4, 3, lambda blk, c: 1, tuner), 130)
    assert transitions(trace, 0) == [(2, ACTIVE), (32, QUEUED), (33, TUNING), (39, ACTIVE),
                                     (68, QUEUED), (69, TUNING), (75, ACTIVE), (104, IDLE)]
    assert cycles_where(trace, "fault", 0) == [104]
    assert cycles_where(trace, "release", 0) == [104]
    assert [s[0] for s in tuner.starts] == [33, 69]
    # The second tuning starts from the codes on cur_k* (the core's job to update them).
    assert all(s[2] == 1 for s in tuner.starts)


def test_fault_frees_the_tuner_for_other_blocks_and_reassign_resets_the_count():
    # Block 0's channel never settles; block 1 times out later and must still get the tuner.
    # After the fault, block 0 is reassigned and gets max_retunes fresh tunings.
    tuner = FakeTuner(latency=4)
    oob = lambda blk, c: 1 if blk == 0 else int(c < 20)
    assigns = {0: {0: 0}, 12: {1: 2}, 60: {0: 1}}
    trace = simulate({"channels": 3, "pid_blocks": 2, "t_o": 3, "settle": 2, "max_retunes": 1},
                     Scenario(2, assigns, 2, 1, oob, tuner), 110)
    faults = cycles_where(trace, "fault", 0)
    assert cycles_where(trace, "fault", 1) == []
    assert len(faults) == 2 and faults[0] < 60 < faults[1]
    blocks = [s[1] for s in tuner.starts]
    assert blocks.count(1) >= 1
    # One tuning per assignment of block 0 (max_retunes = 1), then the fault.
    first = [s for s in tuner.starts if s[1] == 0 and s[0] < 60]
    second = [s for s in tuner.starts if s[1] == 0 and s[0] > 60]
    assert len(first) == 1 and len(second) == 1
    assert first[0][2] == 0 and second[0][2] == 1   # channel latched at each assign
    # Hand timing of the first assignment: ACTIVE 1, ticks 1, 3, 5 -> QUEUED 6, TUNING 7,
    # done 11, ACTIVE 12, ticks 13, 15, 17 -> fault + release at 18.
    assert faults[0] == 18
    assert transitions(trace, 0)[:5] == [(1, ACTIVE), (6, QUEUED), (7, TUNING), (12, ACTIVE),
                                         (18, IDLE)]


# --------------------------------------------------------------------------------------------
# Queue


def test_queue_serves_in_arrival_order_ties_by_index():
    # Blocks 0 and 2 assigned at cycle 1, block 1 at cycle 5; t_o = 4, ticks at odd cycles,
    # never settling. Blocks 0, 2: ticks 3, 5, 7, 9 -> QUEUED at 10 (same cycle: 0 before 2).
    # Block 1: ACTIVE 6, ticks 7, 9, 11, 13 -> QUEUED 14. Tuner latency 10:
    # start(0) 11, done 21; start(2) 23, done 33; start(1) 35, done 45.
    tuner = FakeTuner(latency=10)
    oob = lambda blk, c: int(c < 40)
    trace = simulate({"channels": 4, "pid_blocks": 3, "t_o": 4, "settle": 2, "max_retunes": 3},
                     Scenario(3, {1: {0: 3, 2: 0}, 5: {1: 1}}, 2, 1, oob, tuner,
                              cur=lambda blk, c: (blk, blk + 1, blk + 2)), 60)
    assert tuner.starts[:3] == [
        (11, 0, 3, (0, 1, 2)), (23, 2, 0, (2, 3, 4)), (35, 1, 1, (1, 2, 3))]
    assert tuner.dones[:3] == [21, 33, 45]
    assert transitions(trace, 0)[:4] == [(2, ACTIVE), (10, QUEUED), (11, TUNING), (22, ACTIVE)]
    assert transitions(trace, 2)[:4] == [(2, ACTIVE), (10, QUEUED), (23, TUNING), (34, ACTIVE)]
    assert transitions(trace, 1)[:4] == [(6, ACTIVE), (14, QUEUED), (35, TUNING), (46, ACTIVE)]
    # Only one block tuning at a time, and the tuning flag matches the state.
    for out, _ in trace:
        assert bin(out["tuning"]).count("1") <= 1
        assert out["tuning"] == sum(1 << i for i, s in enumerate(out["state"]) if s is TUNING)


def test_queue_later_index_first_when_it_arrives_first():
    # Block 2 times out one tick before block 0: it is served first.
    tuner = FakeTuner(latency=6)
    trace = simulate({"channels": 3, "pid_blocks": 3, "t_o": 3, "settle": 1},
                     Scenario(3, {0: {2: 2}, 2: {0: 0}}, 2, 1, lambda blk, c: 1, tuner), 40)
    # Block 2: ACTIVE 1, ticks 1, 3, 5 -> QUEUED 6, start 7. Block 0: ACTIVE 3, ticks 3, 5, 7
    # -> QUEUED 8, start after done(2) = 13: grant 14, start 15.
    assert [(s[0], s[1]) for s in tuner.starts][:2] == [(7, 2), (15, 0)]


def test_push_and_pop_in_the_same_cycle():
    # Block 1 times out exactly in the cycle in which block 0 is granted (queue count stays 1),
    # and block 1 is not lost. Block 0 (ticks at odd cycles): ACTIVE 1, ticks 1, 3 -> QUEUED 4,
    # granted in 4, start 5. Block 1 (a tick every cycle): ACTIVE 3, ticks 3, 4 -> timeout in
    # cycle 4 (t_o = 2) -> QUEUED 5: its push at the edge closing 4 goes behind the pop.
    tuner = FakeTuner(latency=3)
    trace = simulate({"channels": 2, "pid_blocks": 2, "t_o": 2, "settle": 1},
                     Scenario(2, {0: {0: 0}, 2: {1: 1}}, [2, 1], [1, 0],
                              lambda blk, c: int(c < 30), tuner), 30)
    assert transitions(trace, 0)[:2] == [(1, ACTIVE), (4, QUEUED)]
    assert transitions(trace, 1)[:2] == [(3, ACTIVE), (5, QUEUED)]
    # start(0) at 5, done 8, grant 9, start(1) at 10.
    assert [(s[0], s[1]) for s in tuner.starts][:2] == [(5, 0), (10, 1)]


def test_start_waits_for_busy_and_done_without_tuning_is_ignored():
    # An external busy (a tuner still finishing, e.g. after a reset of the control box only)
    # delays the grant; a spurious done while nothing is tuning changes nothing.
    params = {"channels": 2, "pid_blocks": 1, "t_o": 1, "settle": 1}

    def stim(c, out):
        inp = {"assign": int(c == 0), "tick": int(c == 2), "out_of_band": 1,
               "busy": int(c < 8), "done": int(c in (5, 12)), "kp": 3, "improved": 1}
        return inp

    trace = simulate(params, stim, 16)
    # ACTIVE 1, tick at 2 -> QUEUED 3; busy until cycle 7 -> grant 8, start/TUNING 9;
    # spurious done at 5 ignored (no load); done at 12 -> ACTIVE + load at 13.
    assert transitions(trace, 0) == [(1, ACTIVE), (3, QUEUED), (9, TUNING), (13, ACTIVE)]
    assert cycles_where(trace, "tuner_start") == [9]
    assert cycles_where(trace, "load", 0) == [13]


# --------------------------------------------------------------------------------------------
# Assign in the same cycle as something else


def test_tick_in_the_assign_cycle_is_not_counted():
    # Assign at cycle 3, which is a tick cycle: ACTIVE at 4, the first tick counted is at 7.
    # t_o = 2, never settling: ticks 7, 11 -> QUEUED at 12.
    trace = simulate({"channels": 2, "pid_blocks": 1, "t_o": 2, "settle": 1},
                     Scenario(1, {3: {0: 1}}, 4, 3, lambda blk, c: 1, FakeTuner()), 13)
    assert transitions(trace, 0) == [(4, ACTIVE), (12, QUEUED)]


def test_assign_to_a_busy_block_is_ignored():
    # Block serves channel 1; a stray assign with channel 0 at cycle 9 (ACTIVE), 12 (QUEUED)
    # and 15 (TUNING) changes nothing: the timer is not restarted, the channel is kept.
    tuner = FakeTuner(latency=3)
    assigns = {1: {0: 1}, 9: {0: 0}, 12: {0: 0}, 15: {0: 0}}
    trace = simulate({"channels": 2, "pid_blocks": 1, "t_o": 3, "settle": 1},
                     Scenario(1, assigns, 4, 3, lambda blk, c: 1, tuner), 20)
    # ACTIVE 2, ticks 3, 7, 11 -> QUEUED 12, start 13, done 16, ACTIVE 17.
    assert transitions(trace, 0) == [(2, ACTIVE), (12, QUEUED), (13, TUNING), (17, ACTIVE)]
    assert tuner.starts[0][2] == 1


def test_assign_in_the_release_cycle_is_accepted():
    # Released at cycle 8 (IDLE, release high); assigned again in that very cycle: ACTIVE at 9.
    oob = lambda blk, c: 0
    trace = simulate({"channels": 3, "pid_blocks": 1, "t_o": 4, "settle": 2},
                     Scenario(1, {1: {0: 1}, 8: {0: 2}}, 3, 1, oob, FakeTuner()), 20)
    # ACTIVE 2, ticks at 4, 7 (c % 3 == 1) -> settled at tick 2 (cycle 7) -> IDLE/release 8.
    # ACTIVE 9, ticks 10, 13 -> release 14.
    assert transitions(trace, 0) == [(2, ACTIVE), (8, IDLE), (9, ACTIVE), (14, IDLE)]
    assert cycles_where(trace, "release", 0) == [8, 14]


def test_assign_while_another_block_times_out_and_done_arrives():
    # Block 1 is assigned in the cycle in which block 0 times out; block 2 times out in the
    # cycle of block 0's done. All independent; the model agreement is checked every cycle.
    tuner = FakeTuner(latency=4)
    # Block 0: ACTIVE 1, ticks at odd cycles 1, 3 (t_o = 2) -> timeout at 3, QUEUED 4, start 5,
    # done 9. Block 1 assigned at 3. Block 2 assigned at 6: ticks 7, 9 -> timeout at 9.
    trace = simulate({"channels": 3, "pid_blocks": 3, "t_o": 2, "settle": 1},
                     Scenario(3, {0: {0: 0}, 3: {1: 1}, 6: {2: 2}}, 2, 1,
                              lambda blk, c: 1, tuner), 30)
    assert transitions(trace, 0)[:4] == [(1, ACTIVE), (4, QUEUED), (5, TUNING), (10, ACTIVE)]
    assert transitions(trace, 1)[:2] == [(4, ACTIVE), (8, QUEUED)]
    assert transitions(trace, 2)[:2] == [(7, ACTIVE), (10, QUEUED)]
    # Block 1 queued at 8 (before block 2 at 10): served next, grant 10, start 11.
    assert [(s[0], s[1]) for s in tuner.starts][:3] == [(5, 0), (11, 1), (17, 2)]


# --------------------------------------------------------------------------------------------
# Random stimulus, RTL against the model


class RandomStim:
    """Random inputs including protocol abuse (stray assigns, spurious done, busy glitches).

    Also checks invariants on the outputs and records coverage counters.
    """

    def __init__(self, nb, channels, gain_bits, seed, p_tick=0.4, latency=(1, 8), abuse=True):
        self.rng = random.Random(seed)
        self.nb, self.channels, self.mask = nb, channels, (1 << gain_bits) - 1
        self.p_tick = p_tick
        self.latency = latency
        self.abuse = abuse
        self.oob = [0] * nb
        self.p_clear = [self.rng.choice([0.05, 0.2, 0.6]) for _ in range(nb)]
        self.cur = [[self.rng.randrange(self.mask + 1) for _ in range(3)] for _ in range(nb)]
        self.tuner = FakeTuner(latency=1, result=self._result)
        self.prev = None
        self.entered = []      # blocks in the order they enter QUEUED (ties by index)
        self.cover = dict.fromkeys(["release", "fault", "queued", "start", "load", "two_push",
                                    "push_pop", "stray_assign", "reassign_on_release"], 0)

    def _result(self, job, ch, blk, init):
        r = self.rng
        return (r.randrange(self.mask + 1), r.randrange(self.mask + 1),
                r.randrange(self.mask + 1), r.randrange(2))

    def __call__(self, c, out):
        r, nb = self.rng, self.nb
        self._check(c, out)
        self.tuner.latency = r.randint(*self.latency)
        inp = self.tuner.drive(c)
        if self.abuse and not inp["busy"]:
            if r.random() < 0.01:
                inp.update(done=1, kp=r.randrange(16) & self.mask, improved=1)
            if r.random() < 0.01:
                inp["busy"] = 1
        self.tuner.observe(c, out)
        assign, channel = 0, [0] * nb
        for b in range(nb):
            idle = out["state"][b] is IDLE
            if (idle and r.random() < 0.2) or (self.abuse and r.random() < 0.02):
                assign |= 1 << b
                channel[b] = r.randrange(self.channels)
                if not idle:
                    self.cover["stray_assign"] += 1
                elif (out["release"] >> b) & 1:
                    self.cover["reassign_on_release"] += 1
            if self.oob[b]:
                if r.random() < self.p_clear[b] * 0.2:
                    self.oob[b] = 0
            elif r.random() < 0.05:
                self.oob[b] = 1
            if r.random() < 0.01:
                self.cur[b] = [r.randrange(self.mask + 1) for _ in range(3)]
        tick = sum(1 << b for b in range(nb) if r.random() < self.p_tick)
        # occasional comparator glitch on non-tick cycles
        oob = sum(self.oob[b] << b for b in range(nb))
        oob ^= sum(1 << b for b in range(nb) if not (tick >> b) & 1 and r.random() < 0.1)
        inp.update(assign=assign, channel=channel, tick=tick, out_of_band=oob,
                   cur_kp=[k[0] for k in self.cur], cur_ki=[k[1] for k in self.cur],
                   cur_kd=[k[2] for k in self.cur])
        return inp

    def _check(self, c, out):
        sts = out["state"]
        assert bin(out["tuning"]).count("1") <= 1
        assert out["tuning"] == sum(1 << i for i, s in enumerate(sts) if s is TUNING)
        assert out["fault"] & ~out["release"] == 0
        for b in range(self.nb):
            if (out["release"] >> b) & 1:
                assert sts[b] is IDLE
            if (out["load"] >> b) & 1:
                assert sts[b] is ACTIVE
        if out["tuner_start"]:
            assert sts[out["tuner_block"]] is TUNING
        if self.prev is not None:
            prev = self.prev["state"]
            new = [b for b in range(self.nb) if sts[b] is QUEUED and prev[b] is not QUEUED]
            self.entered.extend(new)
            self.cover["two_push"] += len(new) >= 2
            self.cover["push_pop"] += bool(new) and bool(out["tuner_start"])
        for key in ("release", "fault", "load"):
            self.cover[key] += bin(out[key]).count("1")
        self.cover["start"] += out["tuner_start"]
        self.cover["queued"] += sum(s is QUEUED for s in sts)
        self.prev = out

    def check_fifo(self, trace):
        started = [blk for (_, blk, _, _) in self.tuner.starts]
        assert started == self.entered[:len(started)], "tuner not served in FIFO order"
        waiting = [b for b in self.entered[len(started):]]
        final = trace[-1][0]["state"]
        # every block still in the FIFO is QUEUED, and no QUEUED block is missing from it
        assert sorted(waiting) == sorted(b for b, s in enumerate(final) if s is QUEUED)


RANDOM_CONFIGS = [
    # (channels, pid_blocks, gain_bits, t_o, settle, max_retunes, seed, cycles)
    (1, 1, 2, 1, 1, 1, 11, 3000),
    (3, 1, 4, 6, 2, 2, 12, 5000),
    (3, 3, 4, 5, 3, 1, 13, 5000),
    (8, 3, 5, 4, 4, 3, 14, 5000),
    (16, 4, 8, 7, 2, 2, 15, 5000),
]


@pytest.mark.parametrize("cfg", RANDOM_CONFIGS, ids=lambda cfg: f"N{cfg[0]}M{cfg[1]}")
def test_random_rtl_matches_model(cfg):
    n, nb, b, t_o, settle, retunes, seed, cycles = cfg
    stim = RandomStim(nb, n, b, seed)
    trace = simulate({"channels": n, "pid_blocks": nb, "gain_bits": b, "t_o": t_o,
                      "settle": settle, "max_retunes": retunes}, stim, cycles)
    stim.check_fifo(trace)
    cov = stim.cover
    for key in ("release", "fault", "start", "load", "stray_assign"):
        assert cov[key] > 0, (key, cov)
    if nb > 1:
        assert cov["push_pop"] + cov["two_push"] > 0, cov


@pytest.mark.slow
@pytest.mark.parametrize("cfg", [(16, 16, 4, 9, 3, 3, 21, 40000),
                                 (16, 2, 4, 12, 4, 2, 22, 40000),
                                 (5, 5, 3, 3, 1, 1, 23, 40000)],
                         ids=lambda cfg: f"N{cfg[0]}M{cfg[1]}")
def test_random_rtl_matches_model_long(cfg):
    n, nb, b, t_o, settle, retunes, seed, cycles = cfg
    stim = RandomStim(nb, n, b, seed)
    trace = simulate({"channels": n, "pid_blocks": nb, "gain_bits": b, "t_o": t_o,
                      "settle": settle, "max_retunes": retunes}, stim, cycles)
    stim.check_fifo(trace)


# --------------------------------------------------------------------------------------------
# Model-only properties (fast, hypothesis)


@settings(max_examples=30, deadline=None)
@given(n=st.integers(1, 16), data=st.data(), seed=st.integers(0, 2**32 - 1),
       latency=st.integers(1, 12))
def test_model_wait_bound_and_no_block_lost(n, data, seed, latency):
    """With a protocol-abiding tuner of fixed latency L, a QUEUED block starts within
    1 + (M - 1) (L + 2) cycles, in FIFO order, and no block is lost."""
    nb = data.draw(st.integers(1, n))
    t_o = data.draw(st.integers(1, 10))
    settle = data.draw(st.integers(1, t_o))
    model = ControlBoxModel(n, nb, 4, t_o, settle, data.draw(st.integers(1, 4)))
    stim = RandomStim(nb, n, 4, seed, latency=(latency, latency), abuse=False)
    bound = 1 + (nb - 1) * (latency + 2)
    queued_since = {}
    out = model.outputs()
    trace = []
    for c in range(2000):
        for b, s in enumerate(out["state"]):
            if s is QUEUED:
                queued_since.setdefault(b, c)
                assert c - queued_since[b] < bound, (b, c, queued_since[b], bound)
            else:
                queued_since.pop(b, None)
        inp = stim(c, out)
        trace.append((out, inp))
        out = model.step(**inp)
    stim.check_fifo(trace)


# --------------------------------------------------------------------------------------------
# Parameters


def test_defaults_and_properties():
    cb = ControlBox()
    assert (cb.channels, cb.pid_blocks, cb.gain_bits, cb.t_o, cb.settle,
            cb.max_retunes) == (3, 1, 4, 64, 8, 3)
    assert isinstance(cb.model(), ControlBoxModel)
    assert len(cb.state) == 1 and cb.channel.shape().length == 1


BAD = [
    ({"channels": 0}, ValueError, "ControlBox channels must be an integer in 1..16, not 0"),
    ({"channels": 17}, ValueError, "ControlBox channels must be an integer in 1..16, not 17"),
    ({"channels": "3"}, TypeError, "ControlBox channels must be an integer in 1..16, not '3'"),
    ({"channels": 3.0}, TypeError, "ControlBox channels must be an integer in 1..16, not 3.0"),
    ({"channels": True}, TypeError,
     "ControlBox channels must be an integer in 1..16, not True"),
    ({"channels": 3, "pid_blocks": 4}, ValueError,
     "ControlBox pid_blocks must be an integer in 1..channels (1..3), not 4"),
    ({"pid_blocks": 0}, ValueError,
     "ControlBox pid_blocks must be an integer in 1..channels (1..3), not 0"),
    ({"pid_blocks": None}, TypeError,
     "ControlBox pid_blocks must be an integer in 1..channels (1..3), not None"),
    ({"gain_bits": 1}, ValueError, "ControlBox gain_bits must be an integer in 2..8, not 1"),
    ({"gain_bits": 9}, ValueError, "ControlBox gain_bits must be an integer in 2..8, not 9"),
    ({"gain_bits": "4"}, TypeError, "ControlBox gain_bits must be an integer in 2..8, not '4'"),
    ({"t_o": 0}, ValueError, "ControlBox t_o must be a positive integer, not 0"),
    ({"t_o": -5}, ValueError, "ControlBox t_o must be a positive integer, not -5"),
    ({"t_o": 2.5}, TypeError, "ControlBox t_o must be a positive integer, not 2.5"),
    ({"t_o": 10, "settle": 0}, ValueError,
     "ControlBox settle must be an integer in 1..t_o (1..10), not 0"),
    ({"t_o": 10, "settle": 11}, ValueError,
     "ControlBox settle must be an integer in 1..t_o (1..10), not 11"),
    ({"settle": "8"}, TypeError,
     "ControlBox settle must be an integer in 1..t_o (1..64), not '8'"),
    ({"max_retunes": 0}, ValueError, "ControlBox max_retunes must be a positive integer, not 0"),
    ({"max_retunes": False}, TypeError,
     "ControlBox max_retunes must be a positive integer, not False"),
]


@pytest.mark.parametrize("kwargs,exc,msg", BAD, ids=[m for _, _, m in BAD])
def test_bad_parameters(kwargs, exc, msg):
    with pytest.raises(exc) as info:
        ControlBox(**kwargs)
    assert str(info.value) == msg
    with pytest.raises(exc) as info:
        ControlBoxModel(**kwargs)
    assert str(info.value) == msg.replace("ControlBox ", "ControlBoxModel ", 1)


def test_numpy_integers_are_accepted():
    np = pytest.importorskip("numpy")
    cb = ControlBox(np.int64(4), np.int32(2), t_o=np.int16(5), settle=np.uint8(5))
    assert (cb.channels, cb.pid_blocks, cb.t_o, cb.settle) == (4, 2, 5, 5)
    assert type(cb.t_o) is int


# --------------------------------------------------------------------------------------------
# Verilog


@pytest.mark.parametrize("kwargs", [
    {"channels": 1, "pid_blocks": 1, "t_o": 1, "settle": 1, "max_retunes": 1},
    {},
    {"channels": 16, "pid_blocks": 4, "gain_bits": 8, "t_o": 1000, "settle": 100},
])
def test_verilog_conversion(kwargs):
    text = verilog.convert(ControlBox(**kwargs), name="control_box")
    assert "module control_box" in text
    for port in ("assign", "out_of_band", "release", "fault", "tuner__start", "tuner__busy",
                 "load_kp", "state"):
        assert port in text
