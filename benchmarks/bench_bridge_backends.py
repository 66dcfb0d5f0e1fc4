"""Cycles per second of the full mixed-signal scenario on Amaranth, Icarus and Verilator.

The sustained-disturbance scenario (:func:`tb.app.scenarios.sustained`, the demo's parameters by
default: 10 particles x 10 iterations, 250-tick window, online evaluation) runs once per
backend in one invocation, the digital side on Amaranth's simulator or on the generated Verilog
under cocotb (``MixedSignalBridge.run(backend=...)``). Every run's records are compared with
the Amaranth run's (:func:`tb.bridge.records.first_record_difference`), so the rates are for
runs that did exactly the same work.

Per backend it prints

* ``loop rate``: simulated cycles over the wall time of the coupling loop (the whole
  mixed-signal run: RTL simulation, wake-ups, analog models), measured inside the simulator
  process for Icarus and Verilator;
* ``analog``: the part of that time spent in the analog models (the same Python code on every
  backend), and ``digital rate``: cycles over the rest (simulator + coupling), which is what a
  faster simulator can speed up;
* ``setup``: Verilog conversion, build (0 when cached in ``sim_build/xsim``) and simulator
  start-up, or Amaranth's elaboration; ``end-to-end``: cycles over loop + setup.

Run: ``python benchmarks/bench_bridge_backends.py [--particles P --iterations I --window W
--mode online|replica --backends amaranth,icarus,verilator --repeat N]``.
"""

import argparse
import os
import platform
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from tb.app import scenarios  # noqa: E402
from tb.bridge.backends import BACKENDS, backend_missing  # noqa: E402
from tb.bridge.records import first_record_difference  # noqa: E402


def _run(backend, params, mode):
    t0 = time.perf_counter()
    res = scenarios.sustained(mode=mode, backend=backend, **params)
    return res, time.perf_counter() - t0


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--particles", type=int, default=10)
    ap.add_argument("--iterations", type=int, default=10)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--window", type=int, default=250)
    ap.add_argument("--mode", choices=("online", "replica"), default="online")
    ap.add_argument("--backends", default=",".join(BACKENDS),
                    help="comma-separated, amaranth first (the reference)")
    ap.add_argument("--repeat", type=int, default=1,
                    help="runs per backend; the fastest loop is reported")
    args = ap.parse_args(argv)
    backends = [b for b in args.backends.split(",") if b]
    if backends[0] != "amaranth":
        backends.insert(0, "amaranth")
    params = dict(pso=dict(particles=args.particles, iterations=args.iterations,
                           seed=args.seed), window=args.window)
    print(f"sustained disturbance, {args.mode} evaluation, {args.particles} particles x "
          f"{args.iterations} iterations, window {args.window} ticks; "
          f"{platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}")
    rows = []
    ref = None
    for backend in backends:
        missing = backend_missing(backend)
        if missing:
            print(f"{backend}: skipped ({missing})")
            continue
        best = None
        for _ in range(max(1, args.repeat)):
            res, total = _run(backend, params, args.mode)
            if best is None or res.run.wall < best[0].run.wall:
                best = (res, total)
        res, total = best
        run = res.run
        if ref is None:
            ref = run
            same = "reference"
        else:
            diff = first_record_difference(ref, run, "amaranth", backend)
            same = "identical" if diff is None else "DIFFERENT: " + diff.splitlines()[0]
        digital = run.wall - run.analog_wall
        rows.append((backend, run.ticks, run.wakes, run.wall, run.ticks / run.wall,
                     run.analog_wall, digital, run.ticks / digital if digital > 0 else
                     float("inf"), run.setup_wall, run.build_wall, total, same))
    head = (f"{'backend':<10}{'cycles':>8}{'wakes':>7}{'loop s':>8}{'loop rate':>11}"
            f"{'analog s':>10}{'digital s':>10}{'digital rate':>14}{'setup s':>9}"
            f"{'(build)':>9}{'end-to-end':>12}  records")
    print(head)
    print("-" * len(head))
    for (backend, ticks, wakes, wall, rate, analog, digital, drate, setup, build, total,
         same) in rows:
        print(f"{backend:<10}{ticks:>8}{wakes:>7}{wall:>8.2f}{rate:>11.0f}{analog:>10.2f}"
              f"{digital:>10.2f}{drate:>14.0f}{setup:>9.1f}{build:>9.1f}"
              f"{ticks / total:>12.0f}  {same}")
    if rows and rows[0][0] == "amaranth":
        base, dbase = rows[0][4], rows[0][7]
        print()
        for r in rows[1:]:
            print(f"{r[0]}: loop rate {r[4] / base:.2f}x Amaranth's, digital rate "
                  f"{r[7] / dbase:.1f}x (goal of issue 6: loop rate >= 10x)")
    return 0 if all(r[-1] in ("reference", "identical") for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
