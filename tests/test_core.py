# amaranth: UnusedElaboratable=no
"""SwarmPidCore: RTL against its composed reference model, the 2-tier flow, Verilog."""

import random

import pytest
from amaranth.sim import Simulator

from hdl.control_box import BlockState
from hdl.core import SwarmPidCore, SwarmPidCoreModel
from hdl.verilog import to_verilog


class FakeTuner:
    """A tuner that answers ``latency`` cycles after ``start`` with pseudo-random codes."""

    def __init__(self, gain_bits, latency, seed):
        self.rng = random.Random(seed)
        self.top = (1 << gain_bits) - 1
        self.latency = latency
        self.count = None
        self.starts = []

    def inputs(self):
        """The tuner's outputs (core inputs) for the current cycle."""
        if self.count is None:
            return dict(busy=0, done=0, kp=0, ki=0, kd=0, improved=0)
        if self.count == 0:
            return dict(busy=1, done=1, **self.result)
        return dict(busy=1, done=0, kp=0, ki=0, kd=0, improved=0)

    def advance(self, outs):
        """Clock edge: look at the core's outputs of this cycle."""
        if self.count == 0:
            self.count = None
        elif self.count is not None:
            self.count -= 1
        if outs["tuner_start"]:
            assert self.count is None, "start while busy"
            self.starts.append((outs["tuner_channel"], outs["tuner_block"],
                                (outs["tuner_init_kp"], outs["tuner_init_ki"],
                                 outs["tuner_init_kd"])))
            self.count = self.latency
            self.result = dict(kp=self.rng.randint(0, self.top), ki=self.rng.randint(0, self.top),
                               kd=self.rng.randint(0, self.top),
                               improved=self.rng.randint(0, 1))


def _rtl_outputs(ctx, dut):
    m, n = dut.pid_blocks, dut.channels
    t = dut.tuner
    return {
        "select": [ctx.get(dut.select[j]) for j in range(m)],
        "busy": ctx.get(dut.busy),
        "kp": [ctx.get(dut.kp[j]) for j in range(m)],
        "ki": [ctx.get(dut.ki[j]) for j in range(m)],
        "kd": [ctx.get(dut.kd[j]) for j in range(m)],
        "state": [ctx.get(dut.state[j]) for j in range(m)],
        "tuning": ctx.get(dut.tuning), "tick": ctx.get(dut.tick),
        "faulted": ctx.get(dut.faulted),
        "store_kp": [ctx.get(dut.store_kp[i]) for i in range(n)],
        "store_ki": [ctx.get(dut.store_ki[i]) for i in range(n)],
        "store_kd": [ctx.get(dut.store_kd[i]) for i in range(n)],
        "tuner_start": ctx.get(t.start), "tuner_channel": ctx.get(t.channel),
        "tuner_block": ctx.get(t.block), "tuner_init_kp": ctx.get(t.init_kp),
        "tuner_init_ki": ctx.get(t.init_ki), "tuner_init_kd": ctx.get(t.init_kd),
    }


def _bursty(rng, channels, p_start, p_stop):
    """Disturbance flags with memory: each channel switches on/off with small probabilities."""
    state = 0
    while True:
        for i in range(channels):
            if (state >> i) & 1:
                if rng.random() < p_stop:
                    state &= ~(1 << i)
            elif rng.random() < p_start:
                state |= 1 << i
        yield state


def _co_simulate(params, cycles, seed, latency=7, p_start=0.01, p_stop=0.05):
    dut = SwarmPidCore(tuner="external", **params)
    model = SwarmPidCoreModel(**params)
    rng = random.Random(seed)
    flags = _bursty(rng, params.get("channels", 3), p_start, p_stop)
    rtl_tuner = FakeTuner(dut.gain_bits, latency, seed)
    model_tuner = FakeTuner(dut.gain_bits, latency, seed)
    seen = {"states": set(), "starts": 0, "faults": 0}

    async def bench(ctx):
        for cycle in range(cycles):
            oob = next(flags)
            ti = rtl_tuner.inputs()
            ctx.set(dut.out_of_band, oob)
            for k, v in ti.items():
                ctx.set(getattr(dut.tuner, k), v)
            got = _rtl_outputs(ctx, dut)
            want = model.outputs()
            assert got == want, f"cycle {cycle}: RTL {got} != model {want}"
            seen["states"].update(got["state"])
            seen["faults"] |= got["faulted"]
            mi = model_tuner.inputs()
            model.step(oob, **mi)
            rtl_tuner.advance(got)
            model_tuner.advance(want)
            await ctx.tick()

    sim = Simulator(dut)
    sim.add_clock(1e-6)
    sim.add_testbench(bench)
    sim.run()
    seen["starts"] = len(rtl_tuner.starts)
    return seen


@pytest.mark.parametrize("params, seed", [
    (dict(channels=3, pid_blocks=1, t_o=12, settle=3, max_retunes=2), 1),
    (dict(channels=3, pid_blocks=2, t_o=9, settle=2, max_retunes=1, sample_div=3), 2),
    (dict(channels=5, pid_blocks=2, t_o=6, settle=2, max_retunes=2, sample_div=(1, 2, 3, 4, 5),
          gain_bits=6, initial_gains=(3, 20, 63)), 3),
    (dict(channels=16, pid_blocks=3, t_o=10, settle=4, max_retunes=2, sample_div=2), 4),
])
def test_rtl_matches_model_under_random_disturbances(params, seed):
    seen = _co_simulate(params, cycles=2500, seed=seed)
    # the stimulus must have exercised the whole flow, or the comparison proves little
    assert set(seen["states"]) == set(BlockState)
    assert seen["starts"] > 0


def _directed(params, script, cycles):
    """Run the RTL with out_of_band given by ``script(cycle)`` and a fake tuner; return a trace."""
    dut = SwarmPidCore(tuner="external", **params)
    tuner = FakeTuner(dut.gain_bits, latency=5, seed=0)
    tuner.rng = random.Random(0)
    trace = []

    async def bench(ctx):
        for cycle in range(cycles):
            ctx.set(dut.out_of_band, script(cycle))
            for k, v in tuner.inputs().items():
                ctx.set(getattr(dut.tuner, k), v)
            outs = _rtl_outputs(ctx, dut)
            trace.append(outs)
            tuner.advance(outs)
            await ctx.tick()

    sim = Simulator(dut)
    sim.add_clock(1e-6)
    sim.add_testbench(bench)
    sim.run()
    return trace, tuner


@pytest.mark.parametrize("options, grant", [
    (dict(input_sync=0, switch_regs=False), 7),
    # the chip's defaults: +2 clocks the synchroniser, +1 the select flip-flop
    ({}, 10)], ids=["plain", "chip"])
def test_momentary_disturbance_is_handled_by_the_pid_without_the_tuner(options, grant):
    # Paper Fig. 8: a pulse on channel 1 from tick 6 to 8, t_o = 3 time units; here a tick is a
    # clock and the PID gets t_o = 12 ticks, settle = 3.
    params = dict(channels=3, pid_blocks=1, t_o=12, settle=3, initial_gains=(5, 6, 7), **options)
    trace, tuner = _directed(params, lambda c: 0b010 if 6 <= c < 8 else 0, 40)
    assert tuner.starts == []
    selected = [c for c, o in enumerate(trace) if o["select"][0]]
    assert trace[selected[0]]["select"][0] == 0b010
    # granted one cycle after the request (the plain core), released after settle quiet ticks
    assert selected[0] == grant
    assert trace[selected[0] + 1]["kp"][0] == 5 and trace[selected[0] + 1]["kd"][0] == 7
    assert all(o["select"][0] == 0 for o in trace[selected[-1] + 1:])
    assert all(o["state"][0] in (BlockState.IDLE, BlockState.ACTIVE) for o in trace)


def test_sustained_disturbance_is_tuned_and_improved_gains_are_stored():
    params = dict(channels=3, pid_blocks=1, t_o=8, settle=2, max_retunes=3,
                  initial_gains=[(1, 1, 1), (2, 2, 2), (3, 3, 3)])
    # channel 2 stays disturbed until cycle 60, then clears
    trace, tuner = _directed(params, lambda c: 0b100 if 4 <= c < 60 else 0, 120)
    assert tuner.starts, "the tuner was never called"
    chan, block, init = tuner.starts[0]
    assert (chan, block, init) == (2, 0, (3, 3, 3))
    final = trace[-1]
    assert final["select"] == [0] and final["faulted"] == 0
    # the channel's store ends with the last improved result, others untouched
    assert final["store_kp"][:2] == [1, 2]


def test_disturbance_that_never_clears_is_flagged_and_does_not_starve_others():
    # the mask without a retry (fault_retry=0; the default retry: tests/test_faults.py), on
    # the plain core (with the chip's select flip-flop the block shows channel 0 a clock
    # after the fault flag rises)
    params = dict(channels=3, pid_blocks=1, t_o=5, settle=2, max_retunes=2, fault_retry=0,
                  input_sync=0, switch_regs=False)
    # channel 0 is stuck out of band from the start; channel 1 is disturbed from cycle 10 to 90
    trace, tuner = _directed(params, lambda c: 0b001 | (0b010 if 10 <= c < 90 else 0), 200)
    first_fault = next(c for c, o in enumerate(trace) if o["faulted"] & 1)
    served_1 = [c for c, o in enumerate(trace) if o["select"][0] == 0b010]
    assert served_1, "channel 1 was never served"
    assert served_1[0] > first_fault  # it got the block only because channel 0 was given up
    assert all(o["faulted"] & 1 for o in trace[first_fault:])  # still stuck: stays masked
    assert all(o["select"][0] != 0b001 for o in trace[first_fault:])
    assert [s[0] for s in tuner.starts[:2]] == [0, 0]  # max_retunes tunings, then the fault


def test_sample_div_sets_tick_rate_per_channel():
    params = dict(channels=3, sample_div=(1, 2, 5))
    trace, _ = _directed(params, lambda c: 0, 20)
    ticks = [o["tick"] for o in trace]
    for i, d in enumerate((1, 2, 5)):
        fired = [c for c, t in enumerate(ticks) if (t >> i) & 1]
        assert fired == list(range(d - 1, 20, d))


@pytest.mark.parametrize("kwargs, exc, message", [
    (dict(channels=0), ValueError, "SwarmPidCore channels must be an integer in 1..16, not 0"),
    (dict(channels=17), ValueError, "SwarmPidCore channels must be an integer in 1..16, not 17"),
    (dict(channels=3, pid_blocks=4), ValueError,
     "SwarmPidCore pid_blocks must be an integer in 1..channels (1..3), not 4"),
    (dict(gain_bits=9), ValueError, "SwarmPidCore gain_bits must be an integer in 2..8, not 9"),
    (dict(gain_bits=2.0), TypeError, "SwarmPidCore gain_bits must be an integer in 2..8, not 2.0"),
    (dict(sample_div=0), ValueError,
     "SwarmPidCore sample_div must be an integer in 1..16777216 (clocks per tick), not 0"),
    (dict(initial_gains=(16, 0, 0)), ValueError,
     "SwarmPidCore initial_gains must be codes in 0..15, not 16"),
    (dict(tuner="pso9"), ValueError,
     "SwarmPidCore tuner must be 'pso' or 'external', not 'pso9'"),
    (dict(fitness="adc"), ValueError,
     "SwarmPidCore fitness must be 'accumulator' or 'external', not 'adc'"),
    (dict(pso=dict(gain_bits=4)), ValueError,
     "SwarmPidCore pso must not set 'gain_bits': it follows the core's own parameter"),
    (dict(pso=dict(particles=0)), ValueError,
     "PsoTuner particles must be an integer in 1..64, not 0"),
])
def test_parameter_validation(kwargs, exc, message):
    with pytest.raises(exc) as info:
        SwarmPidCore(**kwargs)
    assert str(info.value) == message


GRID = [dict(channels=n, pid_blocks=m, gain_bits=b)
        for n, m, b in [(1, 1, 2), (3, 1, 4), (3, 3, 4), (4, 2, 8), (16, 1, 4), (16, 4, 3)]]


@pytest.mark.parametrize("params", GRID, ids=lambda p: "n{channels}m{pid_blocks}b{gain_bits}"
                         .format(**p))
def test_verilog_converts_and_compiles_with_icarus(params, iverilog_compile):
    text = to_verilog(SwarmPidCore(**params))
    assert "module swarmpid_core" in text
    iverilog_compile(text, top="swarmpid_core")
