"""Where ``swarmpid demo``'s wall time goes: VCD cost, tick rates, merging VCDs, figures.

Runs the demo's scenarios (:data:`tb.app.demo.PLAN`, the demo's parameters by default) side by
side in one process, each ``--repeat`` times **with** the digital VCD (and then the demo's own
wave writing: the analog VCD, the merge, the GTKWave file: :func:`tb.app.demo.run_and_write_scenario`)
and **without** it, alternating the two so that a change in the machine's load hits both alike,
then draws the demo's figures from the last runs. Printed per scenario: the ticks, the loop's
tick rate with and without VCD (median of the repeats), the VCD cost (median of the per-repeat
ratios ``with / without``; the goal of issue 18 is <= 1.5x) and the time spent writing the waves
(analog VCD + merge + GTKWave file). Then the shares of a demo's wall time: simulation, waves,
figures. Every run's records are compared with the first run of its scenario
(:func:`tb.bridge.records.first_record_difference`): the VCD must not change what is simulated.

The machine is shared and noisy: read the ratios and the medians, not one absolute time.

Run: ``python benchmarks/bench_demo_speed.py [--repeat N] [--scenarios momentary,sustained]
[--small] [--backend amaranth]``; ``--small`` uses the small parameters of
``tests/test_scenarios.py`` (4 particles x 3 iterations, window 50) for a quick look.
"""

import argparse
import os
import platform
import statistics
import sys
import tempfile
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

import matplotlib  # noqa: E402

matplotlib.use("Agg")

from tb.app import demo, figures, scenarios  # noqa: E402
from tb.bridge.records import first_record_difference  # noqa: E402

#: the demo's scenario functions and their arguments (as :func:`tb.app.demo._run_into`)
FUNCS = {"momentary": (scenarios.momentary, {}),
         "sustained": (scenarios.sustained, {"mode": "online"}),
         "contention": (scenarios.contention, {"mode": "replica"})}

SMALL = dict(pso=dict(particles=4, iterations=3, seed=5), window=50)


class _Timed:
    """``demo.merge_vcd`` with its wall time added up (the merge's share of the waves)."""

    def __init__(self, func):
        self.func, self.seconds = func, 0.0

    def __call__(self, *args, **kwargs):
        t = time.perf_counter()
        try:
            return self.func(*args, **kwargs)
        finally:
            self.seconds += time.perf_counter() - t


def _with_vcd(func, kwargs, out):
    """One run with the digital VCD and the demo's wave writing; ``(result, sim s, waves s,
    merge s)``."""
    merge = demo.merge_vcd = _Timed(demo.merge_vcd)
    try:
        t = time.perf_counter()
        res = demo.run_and_write_scenario(lambda progress, vcd, **kw: func(vcd=vcd, **kw),
                                          out, **kwargs)
        total = time.perf_counter() - t
    finally:
        demo.merge_vcd = merge.func
    return res, res.notes["wall"], total - res.notes["wall"], merge.seconds


def _without_vcd(func, kwargs):
    t = time.perf_counter()
    res = func(**kwargs)
    return res, time.perf_counter() - t


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=1, help="runs of each kind per scenario")
    ap.add_argument("--scenarios", default=",".join(FUNCS))
    ap.add_argument("--small", action="store_true", help="the tests' small parameters")
    ap.add_argument("--backend", default="amaranth")
    args = ap.parse_args(argv)
    names = [n for n in args.scenarios.split(",") if n]
    extra = dict(SMALL) if args.small else {}
    if args.backend != "amaranth":
        extra["backend"] = args.backend
    print(f"demo scenarios {', '.join(names)} ({'small' if args.small else 'demo'} parameters, "
          f"{args.backend}), {args.repeat} repeat(s); {platform.machine()}, {os.cpu_count()} "
          f"cores, load {os.getloadavg()[0]:.1f}, Python {platform.python_version()}")
    rows, last, ok = [], {}, True
    sim_total = waves_total = merge_total = 0.0
    with tempfile.TemporaryDirectory(prefix="bench-demo-speed-") as out:
        for name in names:
            func, kwargs = FUNCS[name]
            kwargs = {**kwargs, **extra}
            with_sim, with_waves, merges, without, ratios, ref = [], [], [], [], [], None
            for _ in range(max(1, args.repeat)):
                res_v, sim_v, waves_v, merge_v = _with_vcd(func, kwargs, out)
                res_n, sim_n = _without_vcd(func, kwargs)
                for res in (res_v, res_n):
                    ref = ref or res.run
                    diff = first_record_difference(ref, res.run, "first run", "this run")
                    if diff is not None:
                        ok = False
                        print(f"{name}: records differ between runs: {diff}")
                with_sim.append(sim_v)
                with_waves.append(waves_v)
                merges.append(merge_v)
                without.append(sim_n)
                ratios.append(sim_v / sim_n)
            ticks = ref.ticks
            row = (name, ticks, ref.wakes, ticks / statistics.median(with_sim),
                   ticks / statistics.median(without), statistics.median(ratios),
                   statistics.median(with_waves), statistics.median(with_sim),
                   statistics.median(merges))
            rows.append(row)
            sim_total += row[7]
            waves_total += row[6]
            merge_total += row[8]
            last[name] = res_v
        t_fig = None
        if set(FUNCS) <= set(last):
            t = time.perf_counter()
            figures.draw_demo_figures(last, out)
            t_fig = time.perf_counter() - t
    head = (f"{'scenario':<12}{'ticks':>8}{'wakes':>8}{'ticks/s VCD':>13}{'ticks/s none':>14}"
            f"{'VCD cost':>10}{'waves s':>9}{'merge s':>9}")
    print(head)
    print("-" * len(head))
    for name, ticks, wakes, rate_v, rate_n, ratio, waves, _, merge in rows:
        print(f"{name:<12}{ticks:>8}{wakes:>8}{rate_v:>13.0f}{rate_n:>14.0f}{ratio:>9.2f}x"
              f"{waves:>9.2f}{merge:>9.2f}")
    if rows:
        print(f"VCD cost over the scenarios (median per scenario): "
              f"{', '.join(f'{r[0]} {r[5]:.2f}x' for r in rows)} (goal <= 1.5x)")
    total = sim_total + waves_total + (t_fig or 0.0)
    if total > 0:
        fig = "not drawn (needs all three scenarios)" if t_fig is None else \
            f"{t_fig:.1f} s ({100 * t_fig / total:.0f} %)"
        print(f"a demo's wall, as measured here: {total:.1f} s; simulation with VCD "
              f"{sim_total:.1f} s ({100 * sim_total / total:.0f} %), waves (analog VCD, merge, "
              f"GTKWave) {waves_total:.1f} s ({100 * waves_total / total:.0f} %; of it merging "
              f"{merge_total:.1f} s, {100 * merge_total / total:.0f} %), figures {fig}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
