# amaranth: UnusedElaboratable=no
"""The Amaranth bridge backend's reads (:class:`tb.bridge.backends.AmaranthBridgeBackend`):
what it returns from its per-wake cache and from the packed array ports is what ``ctx.get`` of
the port (element) returns, after every wake and after every input it sets."""

import random

from amaranth.sim import Simulator

from tb.app import scenarios
from tb.bridge.backends import AmaranthBridgeBackend
from tb.bridge.harness import BridgeHarness
from tb.bridge.mixed_signal import MixedSignalBridge

SMALL = dict(scenarios.DEFAULTS, pso=dict(particles=4, iterations=3, seed=5), window=50)


def _direct(ctx, core, name, index):
    sig = getattr(core, name)
    return ctx.get(sig if index is None else sig[index])


def test_backend_reads_equal_ctx_get_after_every_wake_and_set():
    bridge = MixedSignalBridge(initial_gains=[scenarios.SLUGGISH] * 3, t_o=0.2, **{
        k: v for k, v in SMALL.items() if k != "t_o"})
    core = bridge.core
    harness = BridgeHarness(core, bridge.window)
    arrays = [n for n, m in core.signature.members.items()
              if type(m.shape).__name__ == "ArrayLayout"]
    checked = []

    async def bench(ctx):
        be = AmaranthBridgeBackend(ctx, core, harness, bridge.clock_period)
        rng = random.Random(1)
        for cycle in range(400):
            for step in range(2):
                for name in arrays:
                    for i in range(len(getattr(core, name))):
                        assert be.get(name, i) == _direct(ctx, core, name, i), (cycle, name, i)
                for name in ("tuner_busy", "eval_start", "cand_kp", "test_offset"):
                    assert be.get(name) == _direct(ctx, core, name, None), (cycle, name)
                checked.append(cycle)
                if step == 0:
                    # a read after a set must not come from the cache (an output that
                    # followed an input combinationally would differ here)
                    be.set("out_of_band", rng.randrange(8) if cycle > 20 else 0)
            if cycle % 7 == 3:
                await be.sleep(3)
            else:
                await be.tick()

    sim = Simulator(harness)
    sim.add_clock(bridge.clock_period)
    sim.add_testbench(bench)
    sim.run()
    assert len(checked) == 800
    assert arrays  # select, state, kp ... store_kd
