# amaranth: UnusedElaboratable=no
"""Registered, glitch-free switch controls (issue 14): ``SwarmPidCore(switch_regs=True)``.

Oracles: beside a plain core fed the same inputs, every non-switch output is equal every
cycle, ``select`` is the plain core's one clock later, and the codes are the plain core's one
clock later except in a cycle that loads a block's registers, where they are the codes being
loaded (what the plain core shows one clock after that). The guarantee itself, checked on
every cycle: a block's banks show its channel's stored codes or, while it tunes, the tuner's
candidate; a block changes channel only through a cycle with no channel, and a channel moves
to another block only through a cycle on none. The same check finds the plain core's
one-cycle flashes, so it can fail. Through the bridge, the replica tune is unchanged
(``tests/test_scenarios.py``, with the synchronisers' latency beside it).
"""

import random

import pytest
from amaranth.hdl import Module
from amaranth.sim import Simulator

from hdl.core import DEFAULT_INPUT_SYNC, DEFAULT_SWITCH_REGS, SwarmPidCore, SwarmPidCoreModel
from hdl.verilog import to_verilog
from tests.test_core import _co_simulate
from tests.test_core_input_sync import _FitnessPins, _outputs

SWITCHED = ("select", "kp", "ki", "kd")


def _codes(ctx, dut, j):
    return ctx.get(dut.kp[j]), ctx.get(dut.ki[j]), ctx.get(dut.kd[j])


def _store(ctx, dut, i):
    return ctx.get(dut.store_kp[i]), ctx.get(dut.store_ki[i]), ctx.get(dut.store_kd[i])


class _SwitchGuarantee:
    """What a block's banks may show, judged cycle by cycle on the switch outputs of one core
    (``lag``: how many clocks the switch outputs trail the logic's tuning state).

    Records the violations instead of raising, so that the plain core's can be counted."""

    def __init__(self, dut, blocks, channels, lag):
        self.dut, self.blocks, self.channels, self.lag = dut, blocks, channels, lag
        self.history = []           # per cycle: (tuning mask, candidate codes)
        self.prev_select = [0] * blocks
        self.prev_served = [0] * blocks
        self.violations = []
        self.shown = {"store": 0, "candidate": 0, "switch": 0}

    def check(self, ctx, cycle):
        dut = self.dut
        self.history.append((ctx.get(dut.tuning),
                             (ctx.get(dut.cand_kp), ctx.get(dut.cand_ki), ctx.get(dut.cand_kd))))
        tuning, cand = self.history[-1 - self.lag] if len(self.history) > self.lag \
            else (0, None)
        for j in range(self.blocks):
            sel = ctx.get(dut.select[j])
            if sel:
                chan = sel.bit_length() - 1
                codes = _codes(ctx, dut, j)
                if (tuning >> j) & 1 and codes == cand:
                    self.shown["candidate"] += 1
                elif codes == _store(ctx, dut, chan):
                    self.shown["store"] += 1
                else:
                    self.violations.append((cycle, j, chan, codes))
            prev = self.prev_select[j]
            if sel and prev and sel != prev:
                self.violations.append((cycle, j, "no break before make"))
            if sel and not prev:
                self.shown["switch"] += 1
                # a channel arriving on this block must have been on no block a cycle ago
                for k in range(self.blocks):
                    if k != j and self.prev_select[k] & sel:
                        self.violations.append((cycle, j, "channel moved without a gap"))
        self.prev_select = [ctx.get(dut.select[j]) for j in range(self.blocks)]


@pytest.mark.parametrize("params", [
    dict(channels=3, pid_blocks=1),
    dict(channels=4, pid_blocks=2, sample_div=2, fault_retry=5),
])
def test_registered_switches_are_the_plain_core_one_clock_later_without_its_flashes(params):
    common = dict(t_o=8, settle=2, max_retunes=2, fitness="external",
                  pso=dict(particles=3, iterations=3), input_sync=2, **params)
    reg = SwarmPidCore(switch_regs=True, **common)
    plain = SwarmPidCore(switch_regs=False, **common)
    top = Module()
    top.submodules.reg = reg
    top.submodules.plain = plain
    n, m = common["channels"], common["pid_blocks"]
    rng = random.Random(m)
    pins = {id(reg): _FitnessPins(9), id(plain): _FitnessPins(9)}
    reg_check = _SwitchGuarantee(reg, m, n, lag=1)
    plain_check = _SwitchGuarantee(plain, m, n, lag=0)
    loads = {"count": 0}

    async def bench(ctx):
        oob = 0
        last = None           # the plain core's switch outputs and load strobes, last cycle
        for cycle in range(3000):
            if rng.random() < 0.02:
                oob ^= 1 << rng.randrange(n)
            for dut in (reg, plain):
                ctx.set(dut.out_of_band, oob)
                pins[id(dut)].drive(ctx, dut, cycle)
            for (path, a), (_, b) in zip(_outputs(reg), _outputs(plain)):
                if path.split(".")[0] not in SWITCHED:
                    assert ctx.get(a) == ctx.get(b), f"cycle {cycle}: {path}"
            now = {"select": [ctx.get(plain.select[j]) for j in range(m)],
                   "codes": [_codes(ctx, plain, j) for j in range(m)],
                   "load": [ctx.get(plain._regs[j].load) for j in range(m)],
                   "tuning": ctx.get(plain.tuning)}
            if last is not None:
                for j in range(m):
                    assert ctx.get(reg.select[j]) == last["select"][j], f"cycle {cycle}"
                    loaded = last["load"][j] and not (last["tuning"] >> j) & 1
                    want = now["codes"][j] if loaded else last["codes"][j]
                    assert _codes(ctx, reg, j) == want, f"cycle {cycle}: block {j} codes"
                    loads["count"] += last["load"][j]
            reg_check.check(ctx, cycle)
            plain_check.check(ctx, cycle)
            last = now
            await ctx.tick()

    sim = Simulator(top)
    sim.add_clock(1e-6)
    sim.add_testbench(bench)
    sim.run()
    assert reg_check.violations == []
    # the run covered assignments, candidates and loads, and the plain core flashed in it
    assert reg_check.shown["switch"] > 5 and reg_check.shown["candidate"] > 100
    assert loads["count"] > 5
    # the check can fail: on the plain core it finds the newly assigned block's flash of the
    # previous channel's codes (wherever the two channels' codes differ)
    assert len(plain_check.violations) > 0


@pytest.mark.parametrize("params, seed", [
    (dict(channels=3, pid_blocks=1, t_o=12, settle=3, max_retunes=2, input_sync=0,
          switch_regs=True), 7),
    # the class defaults (the chip): 2-flop synchronisers and registered switches
    (dict(channels=5, pid_blocks=2, t_o=6, settle=2, max_retunes=2, sample_div=(1, 2, 3, 4, 5),
          fault_retry=3), 8),
])
def test_rtl_matches_the_model_with_registered_switches(params, seed):
    """``SwarmPidCoreModel(switch_regs=True)``: select one clock late, the codes as the
    registers show them, against the RTL every cycle (external tuner)."""
    seen = _co_simulate(params, cycles=2000, seed=seed)
    assert seen["starts"] > 0


def test_switch_regs_is_validated():
    with pytest.raises(TypeError) as info:
        SwarmPidCore(switch_regs=1)
    assert str(info.value) == "SwarmPidCore switch_regs must be a bool, not 1"
    with pytest.raises(TypeError) as info:
        SwarmPidCoreModel(switch_regs=1)
    assert str(info.value) == "SwarmPidCoreModel switch_regs must be a bool, not 1"


def test_the_chip_options_are_the_class_defaults():
    """The core, its model and the bridge default to the chip as taped out (issue 14)."""
    from tb.bridge.mixed_signal import MixedSignalBridge
    assert (DEFAULT_INPUT_SYNC, DEFAULT_SWITCH_REGS) == (2, True)
    core, model = SwarmPidCore(), SwarmPidCoreModel()
    assert (core.input_sync, core.switch_regs) == (2, True)
    assert (model.input_sync, model.switch_regs) == (2, True)
    bridge = MixedSignalBridge(pso=dict(particles=2, iterations=1), window=20)
    assert (bridge.core.input_sync, bridge.core.switch_regs) == (2, True)
    assert bridge.core_params["input_sync"] == 2 and bridge.core_params["switch_regs"]
    bridge.discard()


def test_every_switch_output_is_a_flop_in_the_verilog():
    text = to_verilog(SwarmPidCore(channels=3, pid_blocks=1, switch_regs=True,
                                   live_experiment={}))
    plain = to_verilog(SwarmPidCore(channels=3, pid_blocks=1, switch_regs=False,
                                    live_experiment={}))
    top, plain = (t[t.index("module swarmpid_core("):] for t in (text, plain))
    top, plain = (t[:t.index("endmodule")] for t in (top, plain))
    for name in ("select", "kp", "ki", "kd", "test_offset"):
        assert f"{name}_next" in top and f"{name}_next" not in plain
        # the port is a register with a reset value, given a nonblocking (clocked)
        # assignment; in the plain core it is a net or a combinational `always @*` variable
        assert f"] {name} = " in top and f"    {name} <= " in top
        assert f"    {name} <= " not in plain


