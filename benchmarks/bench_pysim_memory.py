"""Amaranth's Python simulator with and without zero-mask memory writes (tb/verif/pysim_memory.py).

Runs the demo's momentary and sustained scenarios (default parameters, with their VCD, as
``swarmpid demo`` does) alternately with :func:`tb.verif.pysim_memory.skip_empty_writes` off and
on, in one process, ``--repeat`` times each, and prints each run's wall time and the ratio of the
medians (off / on: > 1 means the patch is faster). The records of both are compared: the patch
must change nothing but the time.

Run: ``python benchmarks/bench_pysim_memory.py [--repeat 2] [--scenarios momentary,sustained]``.
"""

import argparse
import os
import platform
import statistics
import sys
import tempfile
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from tb.app import scenarios  # noqa: E402
from tb.verif.pysim_memory import skip_empty_writes  # noqa: E402


def one(name, vcd):
    t0 = time.perf_counter()
    res = getattr(scenarios, name)(vcd=vcd)
    return time.perf_counter() - t0, res.run.digital, res.run.tunes


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--scenarios", default="momentary,sustained")
    args = ap.parse_args(argv)
    print(f"# bench_pysim_memory: Python {platform.python_version()} on {platform.machine()}, "
          f"{os.cpu_count()} CPUs, {args.repeat} runs each, alternating")
    with tempfile.TemporaryDirectory() as tmp:
        vcd = os.path.join(tmp, "run.vcd")
        for name in args.scenarios.split(","):
            walls = {False: [], True: []}
            records = {}
            for _ in range(args.repeat):
                for on in (False, True):
                    skip_empty_writes(on)
                    wall, digital, tunes = one(name, vcd)
                    walls[on].append(wall)
                    records[on] = (digital, tunes)
                    print(f"  {name:10} skip_empty_writes={on!s:5} {wall:6.2f} s", flush=True)
            same = records[False] == records[True]
            off, on = statistics.median(walls[False]), statistics.median(walls[True])
            print(f"{name:10} off {off:6.2f} s  on {on:6.2f} s  ratio {off / on:4.2f}x  "
                  f"records identical: {same}")
    skip_empty_writes(False)
    return 0


if __name__ == "__main__":
    sys.exit(main())
