# amaranth: UnusedElaboratable=no
"""The testbench framework on Amaranth's simulator: streams against hand-computed cycles, and
mutation checks that the scoreboard and the invariant checkers really raise.

Cycle arithmetic used below (``hdl/allocator.py``, ``hdl/control_box.py``, ``hdl/core.py``):
a request in cycle ``c`` shows on ``select`` in ``c + 1`` (with the ``assign`` strobe); the
block's gain registers load the channel's stored codes at the edge closing the assign cycle;
the control box is ACTIVE from ``assign + 1``; with a tick every clock, ACTIVE cycle ``j``
(1, 2, ...) is tick ``j``; settled after ``settle`` quiet ticks (release in the next cycle),
timed out at tick ``t_o`` (QUEUED in the next cycle, TUNING and ``tuner.start`` one later);
the fake tuner's ``done`` comes ``latency`` cycles after ``start``; ACTIVE and ``load`` one
cycle after ``done``, the codes on the registers and in the store one cycle after ``load``; the
allocator frees the block one cycle after ``release`` and can show the next channel one cycle
later still (break-before-make).
"""

import asyncio

import pytest

from hdl.core import SwarmPidCore
from tb.verif.backend import AmaranthBackend, SimBackend
from tb.verif.drivers import (CachedBackend, CycleLoop, FakeTuner, ProtocolError, PulseTrain,
                              UntilServed, pack)
from tb.verif.invariants import InvariantError
from tb.verif.monitors import core_monitors, onehot_index
from tb.verif.scoreboard import (CoreAdapter, FairnessChecker, ModelPorts, ScoreboardError,
                                 check_stream)
from tb.verif.testbenches import CORE_PARAMS, TESTBENCHES, core_bench, run_amaranth
from tb.verif.transactions import (StreamMismatch, Transaction, TransactionLog,
                                   assert_same_stream, dumps, first_difference, loads)

#: one pytest-xdist worker runs this module (--dist loadgroup, pyproject.toml), so that its
#: module-scoped runs are computed once per session, not once per worker
pytestmark = pytest.mark.xdist_group("test_testbenches")


def T(cycle, source, kind, **fields):
    return Transaction(cycle, source, kind, fields)


STORE_INIT = [T(0, "store", "init", channel=0, kp=5, ki=6, kd=7),
              T(0, "store", "init", channel=1, kp=4, ki=4, kd=4),
              T(0, "store", "init", channel=2, kp=8, ki=2, kd=1)]


@pytest.fixture(scope="module")
def streams():
    """Every registered testbench once, with its default parameters."""
    return {name: run_amaranth(name) for name in TESTBENCHES}


# -- directed core testbenches against hand-computed cycles ----------------------------------

def test_momentary_pulse_is_handled_without_the_tuner(streams):
    # Pulse on channel 1 in cycles 6, 7: grant @7; registers take store[1] = (4, 4, 4) and the
    # control box is ACTIVE @8; ticks 8, 9, 10 are quiet, settle = 3 -> IDLE @11; free @12.
    assert streams["core_momentary"] == STORE_INIT + [
        T(7, "alloc", "grant", block=0, channel=1, select=0b010),
        T(8, "ctrl", "state", block=0, state="ACTIVE", prev="IDLE"),
        T(8, "gains", "load", block=0, kp=4, ki=4, kd=4),
        T(11, "ctrl", "state", block=0, state="IDLE", prev="ACTIVE"),
        T(12, "alloc", "release", block=0, channel=1),
        T(40, "bench", "end", tuner_jobs=0),
    ]


def test_sustained_disturbance_is_tuned_and_then_released(streams):
    # Channel 2 from cycle 4: grant @5, ACTIVE @6 with store[2] = (8, 2, 1) @6; ticks 6..17
    # are out of band, tick 12 (cycle 17) times out -> QUEUED @18, TUNING and start @19;
    # done @25 (latency 6) -> ACTIVE @26, codes (9, 3, 2) on the registers and in the store
    # @27; in band from 27 + 1 + 5 = 33, quiet ticks 33, 34, 35 -> IDLE @36, free @37.
    assert streams["core_sustained"] == STORE_INIT + [
        T(5, "alloc", "grant", block=0, channel=2, select=0b100),
        T(6, "ctrl", "state", block=0, state="ACTIVE", prev="IDLE"),
        T(6, "gains", "load", block=0, kp=8, ki=2, kd=1),
        T(18, "ctrl", "state", block=0, state="QUEUED", prev="ACTIVE"),
        T(19, "ctrl", "state", block=0, state="TUNING", prev="QUEUED"),
        T(19, "tuner", "start", channel=2, block=0, init=[8, 2, 1]),
        T(25, "tuner", "result", kp=9, ki=3, kd=2, improved=1),
        T(26, "ctrl", "state", block=0, state="ACTIVE", prev="TUNING"),
        T(27, "gains", "load", block=0, kp=9, ki=3, kd=2),
        T(27, "store", "write", channel=2, kp=9, ki=3, kd=2),
        T(36, "ctrl", "state", block=0, state="IDLE", prev="ACTIVE"),
        T(37, "alloc", "release", block=0, channel=2),
        T(80, "bench", "end", tuner_jobs=1),
    ]


def test_contention_serves_every_channel_in_round_robin_order(streams):
    s = streams["core_contention"]
    grants = [(t.cycle, t.get("channel")) for t in s if t.kind == "grant"]
    releases = [(t.cycle, t.get("channel")) for t in s if t.kind == "release"]
    # All three request in cycle 5. Channel 0 first (pointer 0): grant @6, 4 served cycles
    # (6..9), quiet ticks 10..12 -> IDLE @13, free @14, channel 1 shown @15. Channel 1 needs
    # tuning: timeout at tick 12 = cycle 27, start @29, done @35, codes @37, in band from 41,
    # IDLE @44, free @45; channel 2 @46, 2 served cycles (46, 47), quiet 48..50, IDLE @51,
    # free @52.
    assert grants == [(6, 0), (15, 1), (46, 2)]
    assert releases == [(14, 0), (45, 1), (52, 2)]
    waits = {ch: c - 5 for c, ch in grants}
    assert waits == {0: 1, 1: 10, 2: 41}
    starts = [t for t in s if t.source == "tuner" and t.kind == "start"]
    assert [(t.cycle, t.get("channel"), t.get("init")) for t in starts] == [(29, 1, [4, 4, 4])]
    assert T(37, "store", "write", channel=1, kp=9, ki=3, kd=2) in s


def test_stuck_channel_is_given_up_and_the_waiting_channel_served(streams):
    s = streams["core_stuck"]
    # Channel 0 stuck from cycle 0: grant @1, ACTIVE @2, timeouts at ticks 12 (cycle 13) and,
    # after each tuning (done @21 and @41, ACTIVE @22 and @42), at cycles 33 and 53; the
    # third timeout comes after max_retunes = 2 tunings: release + fault strobes @54, the
    # fault flag and the free block @55. Channel 1 (waiting since 10) is shown @56.
    starts = [(t.cycle, t.get("channel")) for t in s if t.source == "tuner" and t.kind == "start"]
    assert starts == [(15, 0), (35, 0)]
    assert T(55, "fault", "fault", channel=0) in s
    assert T(55, "alloc", "release", block=0, channel=0) in s
    assert T(56, "alloc", "grant", block=0, channel=1, select=0b010) in s
    # the channel stays masked while it is stuck: never granted again, never cleared
    assert not [t for t in s if t.kind == "grant" and t.get("channel") == 0 and t.cycle > 55]
    assert not [t for t in s if t.source == "fault" and t.kind == "clear"]


def test_allocator_random_exercises_waiting_within_the_bound(streams):
    s = streams["allocator_random"]
    end = s[-1]
    assert end.kind == "end" and end.get("grants") > 100
    # the stimulus must make channels wait, or the fairness check proves nothing
    assert 0 < end.get("longest_wait") <= end.get("bound")
    assert all(t.get("channel") >= 0 for t in s if t.kind == "grant")
    check_stream(s, pid_blocks=2)


def test_control_box_flow_reaches_both_tiers_the_queue_and_a_fault(streams):
    s = streams["control_box_two_tier"]
    states = [(t.cycle, t.get("block"), t.get("prev"), t.get("state"))
              for t in s if t.kind == "state"]
    # tier 1: block 0's first assignment (momentary) ends without tuning
    first_release = next(t for t in s if t.kind == "release")
    assert first_release.get("block") == 0
    assert not [t for t in s if t.kind == "start" and t.cycle < first_release.cycle]
    # the FIFO: block 1 waits QUEUED while block 0 is TUNING, and is started 2 cycles after
    # block 0's done (the documented grant timing)
    (q1,) = [c for c, b, p, n in states if b == 1 and n == "QUEUED" and c < 30]
    tuning0 = [c for c, b, p, n in states if b == 0 and n == "TUNING"]
    assert tuning0[0] <= q1
    done0 = next(t.cycle for t in s if t.kind == "result" and t.cycle > q1)
    start1 = next(t for t in s if t.kind == "start" and t.get("block") == 1)
    assert start1.cycle == done0 + 2
    # an unimproved result loads nothing, an improved one loads its codes next cycle
    results = [t for t in s if t.kind == "result"]
    loads_ = {t.cycle: t for t in s if t.kind == "load"}
    assert {r.get("improved") for r in results} == {0, 1}
    for r in results:
        if r.get("improved"):
            ld = loads_[r.cycle + 1]
            assert (ld.get("kp"), ld.get("ki"), ld.get("kd")) == (r.get("kp"), r.get("ki"),
                                                                  r.get("kd"))
        else:
            assert r.cycle + 1 not in loads_
    faults = [t for t in s if t.kind == "fault"]
    assert len(faults) == 1 and T(faults[0].cycle, "ctrl", "release",
                                  block=faults[0].get("block")) in s


def test_core_random_covers_the_whole_flow(streams):
    s = streams["core_random"]
    end = s[-1]
    assert end.get("states") == ["ACTIVE", "IDLE", "QUEUED", "TUNING"]
    assert end.get("tuner_jobs") > 5
    assert {t.get("block") for t in s if t.kind == "grant"} == {0, 1}
    assert [t for t in s if t.source == "fault"]
    check_stream(s, pid_blocks=2)


def test_every_stream_passes_the_invariant_checkers(streams):
    for name, s in streams.items():
        params = TESTBENCHES[name].dut_params()
        check_stream(s, params.get("pid_blocks", 1), params.get("tuners", 1))


def test_bulk_ticks_sample_the_same_states_as_the_model():
    # core_throughput jumps from pulse edge to pulse edge with tick(n). Independent check: the
    # reference model stepped every cycle with the same pulse train, sampled by the same
    # monitors at the same cycles (0 and the pulse edges 5, 7, 45, 47, ...).
    cycles, period, width = 400, 40, 2
    got = run_amaranth("core_throughput", cycles=cycles, period=period, width=width)
    model = CoreAdapter(**{k: CORE_PARAMS[k] for k in CORE_PARAMS})
    view = ModelPorts()
    want = TransactionLog()
    mons = core_monitors(view, 3, 1, 4, want)
    train = PulseTrain(3, 5, period, width)
    visits = {0} | {c for c in range(cycles) if train.mask(c) != train.mask(c - 1)}
    assert sorted(visits)[:5] == [0, 5, 7, 45, 47]
    for c in range(cycles):
        oob = train.mask(c)
        if c in visits:
            view.values = {**model.outputs(), "out_of_band": oob, "tuner__done": 0}
            view.cycle = c
            for m in mons:
                m.sample()
        model.step({"out_of_band": oob, **{f"tuner__{k}": 0 for k in
                                            ("busy", "done", "kp", "ki", "kd", "improved")}})
    assert got[:-1] == list(want)
    assert got[-1] == T(cycles, "bench", "end", tuner_events=0)
    assert sum(1 for t in got if t.kind == "grant") == 10   # one per pulse


# -- mutation checks: the checkers must raise -------------------------------------------------

class FaultyBackend(SimBackend):
    """Passes everything through, except that ``port`` reads ``value ^ xor`` in ``cycle``."""

    def __init__(self, inner, port, cycle, xor):
        self.inner, self.port, self.at, self.xor = inner, port, cycle, xor

    @property
    def cycle(self):
        return self.inner.cycle

    @property
    def ports(self):
        return self.inner.ports

    def get(self, name):
        v = self.inner.get(name)
        return v ^ self.xor if name == self.port and self.inner.cycle == self.at else v

    def set(self, name, value):
        self.inner.set(name, value)

    async def tick(self, count=1):
        await self.inner.tick(count)


def _run_faulty(name, port, cycle, xor):
    tb = TESTBENCHES[name]
    params = tb.params()
    return AmaranthBackend(tb.make_dut()).run(
        lambda be: tb.func(FaultyBackend(be, port, cycle, xor), **params))


def test_invariants_raise_on_a_select_that_is_not_one_hot():
    # cycle 20: channel 1 is on block 0 (select 0b010); read as 0b110
    with pytest.raises(InvariantError, match=r"@20 alloc\.grant block=0 channel=-1 select=6"):
        _run_faulty("core_contention", "select", 20, 0b100)


def test_scoreboard_raises_on_gains_the_model_does_not_have():
    with pytest.raises(ScoreboardError) as e:
        _run_faulty("core_contention", "kp", 30, 0b0001)
    msg = str(e.value)
    assert "cycle 30" in msg and "model : <nothing>" in msg
    assert "design: @30 gains.load block=0 kp=5 ki=4 kd=4" in msg


def test_scoreboard_compares_ports_that_no_monitor_watches():
    with pytest.raises(ScoreboardError, match=r"cycle 20: ports differ .*busy=0x0 \(model 0x1\)"):
        _run_faulty("core_contention", "busy", 20, 1)


def test_scoreboard_raises_when_the_model_times_out_one_tick_early():
    # The RTL has t_o = 12; a model with t_o = 11 queues at cycle 17 instead of 18.
    rtl = dict(CORE_PARAMS)
    wrong = dict(CORE_PARAMS, t_o=11)

    async def bench(be):
        return await core_bench(be, wrong, [UntilServed(2, 4, None, 5)], 80,
                                 results=((9, 3, 2, 1),))

    with pytest.raises(ScoreboardError) as e:
        # the plain core, as the testbenches' model (CoreAdapter) is
        AmaranthBackend(SwarmPidCore(**rtl, tuner="external", input_sync=0,
                                     switch_regs=False)).run(bench)
    assert str(e.value).startswith("cycle 17:")
    assert "model : @17 ctrl.state block=0 state=QUEUED prev=ACTIVE" in str(e.value)
    assert "design: <nothing>" in str(e.value)


def _mutated(stream, index, replacement=None, insert=None):
    s = list(stream)
    if replacement is not None:
        s[index] = replacement
    if insert is not None:
        s.insert(index, insert)
    return s


def test_check_stream_rejects_broken_allocator_streams(streams):
    s = streams["core_contention"]
    i = next(k for k, t in enumerate(s) if t.kind == "grant" and t.get("channel") == 1) + 1
    with pytest.raises(InvariantError, match="block 0 already serves channel 1"):
        check_stream(_mutated(s, i, insert=T(20, "alloc", "grant", block=0, channel=2,
                                             select=4)), 1)
    with pytest.raises(InvariantError, match="channel 1 is already on block 0"):
        check_stream([T(1, "alloc", "grant", block=0, channel=1, select=2),
                      T(2, "alloc", "grant", block=1, channel=1, select=2)], 2)
    with pytest.raises(InvariantError, match="break-before-make"):
        check_stream([T(1, "alloc", "grant", block=0, channel=0, select=1),
                      T(5, "alloc", "release", block=0, channel=0),
                      T(5, "alloc", "grant", block=0, channel=1, select=2)], 1)
    with pytest.raises(InvariantError, match="released channel 2 but served 0"):
        check_stream([T(1, "alloc", "grant", block=0, channel=0, select=1),
                      T(5, "alloc", "release", block=0, channel=2)], 1)


def test_check_stream_rejects_impossible_state_changes(streams):
    s = streams["core_sustained"]
    i = next(k for k, t in enumerate(s) if t.get("state") == "QUEUED")
    with pytest.raises(InvariantError, match="ACTIVE -> TUNING is not a control-box"):
        check_stream(_mutated(s, i, T(18, "ctrl", "state", block=0, state="TUNING",
                                      prev="ACTIVE")), 1)
    with pytest.raises(InvariantError, match=r"more than 1 block\(s\) TUNING \(1 tuner\(s\)\)"):
        check_stream([T(c, "ctrl", "state", block=b, state=n, prev=p)
                      for c, b, p, n in [(1, 0, "IDLE", "ACTIVE"), (1, 1, "IDLE", "ACTIVE"),
                                         (2, 0, "ACTIVE", "QUEUED"), (2, 1, "ACTIVE", "QUEUED"),
                                         (3, 0, "QUEUED", "TUNING"), (3, 1, "QUEUED", "TUNING")]],
                     2)


def test_stream_comparison_names_the_first_difference(streams):
    a = streams["core_sustained"]
    k = 9
    b = _mutated(a, k, Transaction(a[k].cycle, a[k].source, a[k].kind,
                                   {**a[k].fields, "kp": 15}))
    assert first_difference(a, b) == k
    with pytest.raises(StreamMismatch) as e:
        assert_same_stream(a, b, "amaranth", "icarus")
    assert e.value.index == k
    assert f"amaranth: {a[k]}" in str(e.value) and f"  icarus: {b[k]}" in str(e.value)
    with pytest.raises(StreamMismatch, match="<end of stream>"):
        assert_same_stream(a, a[:-2], "amaranth", "verilator")
    assert_same_stream(a, loads(dumps(a)))


# -- framework units ---------------------------------------------------------------------------

class ScriptedBackend(SimBackend):
    """No simulator: outputs are functions of the cycle, inputs are stored."""

    def __init__(self, outputs):
        self.outputs = outputs
        self.inputs = {}
        self.cycle = 0

    @property
    def ports(self):
        return list(self.outputs) + list(self.inputs)

    def get(self, name):
        return self.inputs[name] if name in self.inputs else self.outputs[name](self.cycle)

    def set(self, name, value):
        self.inputs[name] = value

    async def tick(self, count=1):
        self.cycle += count


def test_fake_tuner_rejects_a_start_while_busy():
    be = ScriptedBackend({"tuner__start": lambda c: int(c in (0, 3)), "tuner__channel": lambda c: 0,
                          "tuner__block": lambda c: 0, "tuner__init_kp": lambda c: 0,
                          "tuner__init_ki": lambda c: 0, "tuner__init_kd": lambda c: 0})

    async def bench():
        loop = CycleLoop(be)
        tuner = FakeTuner(loop, 4, latency=5, results=[(1, 2, 3, 1)])
        await loop.run(10)
        return tuner

    with pytest.raises(ProtocolError, match="cycle 3: tuner start while the tuner is busy"):
        asyncio.run(bench())


def test_fake_tuner_follows_the_port_protocol():
    be = ScriptedBackend({"tuner__start": lambda c: int(c == 2), "tuner__channel": lambda c: 1,
                          "tuner__block": lambda c: 0, "tuner__init_kp": lambda c: 7,
                          "tuner__init_ki": lambda c: 0, "tuner__init_kd": lambda c: 0})
    seen = []

    async def bench():
        loop = CycleLoop(be)
        tuner = FakeTuner(loop, 4, latency=3, results=[(1, 2, 3, 1)])
        loop.add_checker(lambda: seen.append((be.get("tuner__busy"), be.get("tuner__done"))))
        await loop.run(8)
        return tuner

    tuner = asyncio.run(bench())
    # start in cycle 2: busy 3..5, done in 5 (latency 3), idle again from 6
    assert seen == [(0, 0), (0, 0), (0, 0), (1, 0), (1, 0), (1, 1), (0, 0), (0, 0)]
    assert be.inputs["tuner__kp"] == 0          # result codes are only driven with done
    assert tuner.jobs == [{"cycle": 2, "channel": 1, "block": 0, "init": [7, 0, 0],
                           "result": [1, 2, 3, 1]}]


def test_fairness_checker_raises_past_the_bound():
    # N = 2, M = 1, hold 3: D = (3 + 1) * 1 + 1 = 5; channel 0 waits from cycle 0 and is never
    # granted, so cycle 6 is one cycle too many.
    be = ScriptedBackend({"request": lambda c: 1, "select": lambda c: 0})
    chk = FairnessChecker(be, 2, 1, hold=3)
    assert chk.bound == 5
    for c in range(6):
        be.cycle = c
        chk()
    be.cycle = 6
    with pytest.raises(InvariantError, match="channel 0 has waited since cycle 0"):
        chk()


def test_cycle_loop_rejects_drivers_that_await_the_backend():
    be = ScriptedBackend({})

    async def bench():
        loop = CycleLoop(be)

        async def bad():
            await asyncio.sleep(0)      # a foreign awaitable (a simulator trigger, say)

        loop.start(bad())
        await loop.run(2)

    with pytest.raises(TypeError, match="drivers may only await CycleLoop.wait"):
        asyncio.run(bench())
    with pytest.raises(ValueError):
        CycleLoop(be).wait(0)


def test_cycle_loop_jumps_to_the_next_due_driver():
    be = ScriptedBackend({})
    visited, ticks = [], []
    orig = be.tick

    async def tick(count=1):
        ticks.append(count)
        await orig(count)

    be.tick = tick

    async def bench():
        loop = CycleLoop(be, per_cycle=False)

        async def sparse():
            await loop.wait(4)
            await loop.wait(10)

        loop.start(sparse())
        loop.add_checker(lambda: visited.append(be.cycle))
        await loop.run(20)

    asyncio.run(bench())
    assert visited == [0, 4, 14]
    assert ticks == [4, 10, 6]


def test_cached_backend_reads_once_per_cycle_and_sees_its_own_writes():
    reads = []
    be = ScriptedBackend({"x": lambda c: reads.append(c) or c})
    cb = CachedBackend(be)
    assert cb.get("x") == 0 and cb.get("x") == 0 and reads == [0]
    cb.set("y", 5)
    assert cb.get("y") == 5
    cb.set("y", 6)
    assert cb.get("y") == 6
    asyncio.run(cb.tick(2))
    assert cb.get("x") == 2 and reads == [0, 2]


def test_transactions_normalise_and_round_trip():
    from hdl.control_box import BlockState
    t = Transaction(3, "ctrl", "state", {"block": True, "state": BlockState.QUEUED,
                                         "init": (1, 2)})
    assert t.fields == {"block": 1, "state": "QUEUED", "init": [1, 2]}
    assert t == Transaction.from_json(t.to_json()) and hash(t) == hash(loads(dumps([t]))[0])
    assert Transaction(3, "a", "b", {"x": 1, "y": 2}) == Transaction(3, "a", "b", {"y": 2, "x": 1})
    with pytest.raises(TypeError):
        Transaction(1, "a", "b", {"x": 0.5})
    assert first_difference([t], [t, t]) == 1 and first_difference([t], [t]) is None


def test_helpers():
    assert [onehot_index(v) for v in (0, 1, 4, 6)] == [-1, 0, 2, -1]
    assert pack([3, 1, 2], 2) == 0b10_01_11


def test_testbench_parameters_are_checked():
    with pytest.raises(TypeError, match="testbench core_momentary has no parameter"):
        TESTBENCHES["core_momentary"].params(nonsense=1)
    assert TESTBENCHES["core_random"].dut_params()["sample_div"] == [1, 2, 3]


def test_a_testbench_for_a_registered_design_kind_runs_from_its_own_module():
    from hdl.gain_registers import GainRegisters
    from tb.verif.monitors import GainMonitor
    from tb.verif.testbenches import register_dut, testbench, unregister_dut

    with pytest.raises(ValueError, match="already registered"):
        register_dut("core", ("channels",), SwarmPidCore)
    register_dut("test_gains", ("gain_bits",), lambda gain_bits: GainRegisters(gain_bits))
    try:
        @testbench("test_gains")
        async def test_gains_load(be, gain_bits=4, code=9):
            loop = CycleLoop(be)
            log = TransactionLog()
            loop.add_monitor(GainMonitor(loop.be, 1, gain_bits, log))

            async def load():
                for k in ("load_kp", "load_ki", "load_kd"):
                    loop.be.set(k, code)
                loop.be.set("load", 1)
                await loop.wait(1)
                loop.be.set("load", 0)

            loop.start(load())
            await loop.run(3)
            return list(log)

        tb = TESTBENCHES["test_gains_load"]
        assert tb.module == __name__ and tb.dut_params() == {"gain_bits": 4}
        # load in cycle 0, codes on the registers from cycle 1
        assert run_amaranth("test_gains_load", code=5) == [
            T(1, "gains", "load", block=0, kp=5, ki=5, kd=5)]
    finally:
        TESTBENCHES.pop("test_gains_load", None)
        unregister_dut("test_gains")
