# amaranth: UnusedElaboratable=no
"""Synchronisers on the analog side's inputs (issue 14): ``SwarmPidCore(input_sync=K)``.

Oracles: the synchronised control path behaves exactly like the unsynchronised one fed
``out_of_band`` K clocks later (every output, every cycle, random stimulus; PSO tuner with the
fitness from pins, and the external tuner against the composed reference model, which gains
the same latency); the accumulator's window takes the bits' delay, so a replica tune through
the bridge is unchanged (``tests/test_scenarios.py``); the flops are in the Verilog.
"""

import random

import pytest
from amaranth.hdl import Module
from amaranth.lib.wiring import Out
from amaranth.sim import Simulator

from hdl.core import SwarmPidCore, SwarmPidCoreModel
from hdl.verilog import to_verilog
from tests.test_core import _co_simulate

INPUTS = ("out_of_band", "err_bit", "ovs_bit")


def _outputs(dut):
    """Every output signal of the core, by path."""
    return [(".".join(map(str, path)), sig) for path, member, sig in
            dut.signature.flatten(dut) if member.flow == Out]


class _FitnessPins:
    """The fitness pins of a ``fitness="external"`` core: ``latency`` clocks after
    ``eval_start`` they answer with a fitness that depends only on the candidate's codes."""

    def __init__(self, latency):
        self.latency, self.due, self.value = latency, None, 0

    def drive(self, ctx, dut, cycle):
        valid = self.due == cycle
        ctx.set(dut.fitness_valid, valid)
        ctx.set(dut.fitness, self.value if valid else 0)
        if ctx.get(dut.eval_start):
            codes = (ctx.get(dut.cand_kp), ctx.get(dut.cand_ki), ctx.get(dut.cand_kd))
            self.due = cycle + self.latency
            self.value = (codes[0] * 7 + codes[1] * 13 + codes[2] * 29) % 97


@pytest.mark.parametrize("stages, params", [
    (2, dict(channels=3, pid_blocks=1)),
    (3, dict(channels=4, pid_blocks=2, sample_div=2, fault_retry=5)),
])
def test_synchronised_control_path_is_the_plain_core_fed_k_clocks_later(stages, params):
    """PSO tuner, fitness from pins: every output of the synchronised core equals the plain
    core's, every cycle, when the plain core gets ``out_of_band`` ``stages`` clocks later."""
    # both without the switch registers (tests/test_core_switch_regs.py puts them beside it)
    common = dict(t_o=8, settle=2, max_retunes=2, fitness="external",
                  pso=dict(particles=3, iterations=3), switch_regs=False, **params)
    sync = SwarmPidCore(input_sync=stages, **common)
    plain = SwarmPidCore(input_sync=0, **common)
    top = Module()
    top.submodules.sync = sync
    top.submodules.plain = plain
    rng = random.Random(stages)
    n = common["channels"]
    pins = {id(sync): _FitnessPins(9), id(plain): _FitnessPins(9)}
    history = []
    seen = {"tuning": 0}

    async def bench(ctx):
        oob = 0
        for cycle in range(3000):
            if rng.random() < 0.02:       # bursty disturbances, so that channels get tuned
                oob ^= 1 << rng.randrange(n)
            history.append(oob)
            ctx.set(sync.out_of_band, oob)
            ctx.set(plain.out_of_band, history[-1 - stages] if len(history) > stages else 0)
            for dut in (sync, plain):
                pins[id(dut)].drive(ctx, dut, cycle)
            for (path, a), (_, b) in zip(_outputs(sync), _outputs(plain)):
                assert ctx.get(a) == ctx.get(b), f"cycle {cycle}: {path}"
            seen["tuning"] += ctx.get(plain.tuner_busy)
            await ctx.tick()

    sim = Simulator(top)
    sim.add_clock(1e-6)
    sim.add_testbench(bench)
    sim.run()
    # the comparison must have covered tunes, or it proves little
    assert seen["tuning"] > 500


@pytest.mark.parametrize("params, seed", [
    (dict(channels=3, pid_blocks=1, t_o=12, settle=3, max_retunes=2, input_sync=2), 5),
    (dict(channels=5, pid_blocks=2, t_o=6, settle=2, max_retunes=2, sample_div=(1, 2, 3, 4, 5),
          fault_retry=3, input_sync=3), 6),
])
def test_rtl_matches_the_model_with_its_synchroniser_latency(params, seed):
    seen = _co_simulate(params, cycles=2000, seed=seed)
    assert seen["starts"] > 0


def test_model_sees_a_pulse_input_sync_clocks_later():
    for k in (2, 3):
        model = SwarmPidCoreModel(channels=2, pid_blocks=1, t_o=4, settle=1, input_sync=k)
        states = []
        for cycle in range(8):
            model.step(0b01 if cycle == 0 else 0)
            states.append(model.alloc.outputs()["busy"])
        # the request reaches the allocator k clocks late: granted one clock after that
        assert states.index(next(s for s in states if s)) == k


@pytest.mark.parametrize("value, exc, message", [
    (1, ValueError, "SwarmPidCore input_sync must be 0 or an integer in 2..4 (synchroniser "
                    "stages), not 1: one flop does not give a metastable state time to resolve"),
    (5, ValueError, "SwarmPidCore input_sync must be 0 or an integer in 2..4 (synchroniser "
                    "stages), not 5"),
    (True, TypeError, "SwarmPidCore input_sync must be 0 or an integer in 2..4 (synchroniser "
                      "stages), not True"),
])
def test_input_sync_is_validated(value, exc, message):
    with pytest.raises(exc) as info:
        SwarmPidCore(input_sync=value)
    assert str(info.value) == message


def test_synchronisers_are_flops_in_the_verilog():
    plain = to_verilog(SwarmPidCore(channels=3, pid_blocks=1, input_sync=0))
    text = to_verilog(SwarmPidCore(channels=3, pid_blocks=1, input_sync=2))
    for name in INPUTS:
        assert f"{name}_sync" in text and f"{name}_sync" not in plain
        # two clocked stages, the first fed by the port itself, neither reset (a reset would
        # put a second asynchronous path into the first flop)
        body = text[text.index(f"module \\swarmpid_core.sync_{name} "):]
        body = body[:body.index("endmodule")]
        assert f"stage0 <= {name};" in body and "stage1 <= stage0;" in body
        assert "if (rst)" not in body
