# amaranth: UnusedElaboratable=no
"""The Amaranth bridge backend's reads (:class:`tb.bridge.backends.AmaranthBridgeBackend`):
what it returns from its per-wake cache and from the packed array ports is what ``ctx.get`` of
the port (element) returns, after every wake and after every input it sets, and its player
holds the words it was loaded with."""

import random

from amaranth.sim import Simulator

from tb.app import scenarios
from tb.bridge.backends import AmaranthBridgeBackend
from tb.bridge.harness import BridgeHarness, pack_words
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
        words = [rng.randrange(4) for _ in range(bridge.window)]
        be.load_player(words)
        assert ctx.get(harness.player) == pack_words(words)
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


def test_player_word_reads_as_the_memory_read_port_did():
    """The player's word at each ``position``: word ``k`` inside the window, and at
    ``position == window`` what the earlier Memory's read port read there: the word of the
    address's low bits (a window of a power of two: word 0), or 0 beyond the depth."""
    for window, after in ((8, 0), (6, None)):
        bridge = MixedSignalBridge(initial_gains=[scenarios.SLUGGISH] * 3,
                                   **{**SMALL, "window": window, "settle": 2})
        harness = BridgeHarness(bridge.core, window)
        words = [(3 * k + 1) % 4 for k in range(window)]
        seen = []

        async def bench(ctx):
            ctx.set(harness.player, pack_words(words))
            for pos in range(window + 1):
                ctx.set(harness.position, pos)      # between edges: the comb word follows
                seen.append(ctx.get(harness.word))
            await ctx.tick()

        sim = Simulator(harness)
        sim.add_clock(bridge.clock_period)
        sim.add_testbench(bench)
        sim.run()
        assert seen == words + [0 if after is None else words[after]], window
