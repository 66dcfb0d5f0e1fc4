"""Cost of the analog coupling: the same RTL run with and without the analog side.

Three runs of the sustained-disturbance scenario's core, side by side in one process:

1. ``bridge``: the mixed-signal bridge (RTL + analog channels, online evaluation);
2. ``replay``: the same RTL driven by the inputs the bridge gave it (recorded with their
   times), with the same number of testbench wake-ups but no analog computation;
3. ``bare``: the same RTL for the same number of cycles with the disturbance flag held and the
   fitness bits constant (no testbench work at all).

The ratio bridge/replay is the cost of the analog side; replay/bare the cost of the wake-ups.
Usage: ``python benchmarks/bench_bridge.py [--particles P --iterations I --window W]``.
"""

import argparse
import time

from amaranth.sim import Simulator

from tb.app import scenarios
from tb.bridge.harness import BridgeHarness, pack_words
from hdl.core import SwarmPidCore


def _replay(core_params, window, stimulus, cycles, period=1e-6):
    core = SwarmPidCore(**core_params)
    harness = BridgeHarness(core, window)

    async def bench(ctx):
        now = 0
        for tick, oob, words in stimulus:
            if tick > now:
                await ctx.delay((tick - now - 0.5) * period)
                now = ctx.get(harness.cycle)
            if oob is not None:
                ctx.set(core.out_of_band, oob)
            if words is not None:
                ctx.set(harness.player, pack_words(words))
        if cycles > now:
            await ctx.delay((cycles - now - 0.5) * period)

    sim = Simulator(harness)
    sim.add_clock(period)
    sim.add_testbench(bench)
    t = time.perf_counter()
    sim.run()
    return time.perf_counter() - t


def _bare(core_params, window, cycles, period=1e-6):
    core = SwarmPidCore(**core_params)
    harness = BridgeHarness(core, window)

    async def bench(ctx):
        ctx.set(core.out_of_band, 1)
        await ctx.delay((cycles - 0.5) * period)

    sim = Simulator(harness)
    sim.add_clock(period)
    sim.add_testbench(bench)
    t = time.perf_counter()
    sim.run()
    return time.perf_counter() - t


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--particles", type=int, default=10)
    ap.add_argument("--iterations", type=int, default=10)
    ap.add_argument("--window", type=int, default=250)
    ap.add_argument("--mode", default="online", choices=("online", "replica"))
    a = ap.parse_args()
    res = scenarios.sustained(mode=a.mode, window=a.window,
                              pso=dict(particles=a.particles, iterations=a.iterations, seed=1))
    run = res.run
    cycles = run.ticks
    params = res.bridge.core_params
    t_replay = _replay(params, a.window, run.stimulus, cycles)
    t_bare = _bare(params, a.window, cycles)
    print(f"sustained scenario, {a.mode} mode, P={a.particles} I={a.iterations} W={a.window}: "
          f"{cycles} cycles, {run.wakes} bridge wake-ups, {len(run.stimulus)} stimulus events")
    print(f"{'run':<8}{'wall s':>9}{'cycles/s':>11}")
    for name, wall in (("bridge", run.wall), ("replay", t_replay), ("bare", t_bare)):
        print(f"{name:<8}{wall:>9.2f}{cycles / wall:>11.0f}")
    print(f"analog coupling costs {100 * (1 - t_replay / run.wall):.0f} % of the bridge's time "
          f"(bridge rate = {t_replay / run.wall:.2f} x replay rate; goal >= 0.70)")
    print(f"wake-ups and player writes cost {100 * (1 - t_bare / t_replay):.0f} % of the "
          f"replay's time")


if __name__ == "__main__":
    main()
