"""Cycles per second of the same testbenches on Amaranth's simulator, Icarus and Verilator.

Three testbenches of :mod:`tb.verif.testbenches`, chosen to show where the time goes:

* ``core_random``: per-cycle Python (drivers, six monitors, the lock-step scoreboard stepping
  ``SwarmPidCoreModel``), the way the verification testbenches run;
* ``core_throughput``: sparse stimuli, the cycle loop jumping from pulse edge to pulse edge
  with ``tick(n)``, monitors sampled at those edges only;
* ``core_throughput`` with ``sample=False``: no monitors, one wake-up per pulse edge, close to
  the simulator's own speed with the SimBackend interface.

The rate is simulated cycles over the testbench's own wall time (measured inside the simulator
process for Icarus and Verilator, so simulator start-up and the build are left out; both are
printed separately). Every run's transaction stream is compared with Amaranth's, so the figures
are for runs that did the same work.

Run: ``python benchmarks/bench_backends.py [--scale X] [--sims icarus,verilator]``.
"""

import argparse
import os
import platform
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from tb.verif.backend import AmaranthBackend  # noqa: E402
from tb.verif.cross_sim import SIMULATORS, CrossSim, Job, simulator_missing  # noqa: E402
from tb.verif.testbenches import TESTBENCHES  # noqa: E402
from tb.verif.transactions import first_difference  # noqa: E402


def _cases(scale):
    return [
        ("per-cycle, scoreboarded", Job("core_random", cycles=int(4000 * scale))),
        ("edge to edge, monitors", Job("core_throughput", cycles=int(100_000 * scale))),
        ("edge to edge, bare", Job("core_throughput", cycles=int(400_000 * scale),
                                   period=2000, sample=False)),
    ]


def _amaranth(job):
    """(transactions, testbench seconds, wall seconds incl. elaboration)."""
    tb = TESTBENCHES[job.testbench]
    params = job.params
    timing = {}

    async def timed(be):
        t0 = time.perf_counter()
        out = await tb.func(be, **params)
        timing["tb"] = time.perf_counter() - t0
        return out

    t0 = time.perf_counter()
    txs = AmaranthBackend(tb.make_dut(**job.kwargs)).run(timed)
    return txs, timing["tb"], time.perf_counter() - t0


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scale", type=float, default=1.0, help="multiply every cycle count")
    ap.add_argument("--sims", default=",".join(SIMULATORS),
                    help="comma-separated simulators (default: icarus,verilator)")
    args = ap.parse_args(argv)
    sims = [s for s in args.sims.split(",") if s]
    cases = _cases(args.scale)
    jobs = [j for _, j in cases]
    print(f"# {platform.node()} {platform.processor() or platform.machine()}, "
          f"{os.cpu_count()} cores, Python {platform.python_version()}")

    ref, rates = {}, {}
    for label, job in cases:
        txs, tb_s, wall = _amaranth(job)
        ref[job] = txs
        rates[(job, "amaranth")] = (job.params["cycles"] / tb_s, tb_s, True)
        print(f"amaranth  {label:26s} {job.params['cycles']:8d} cycles in {tb_s:6.2f} s "
              f"(wall {wall:.2f} s)")

    for sim in sims:
        missing = simulator_missing(sim)
        if missing:
            print(f"{sim}: skipped ({missing})")
            continue
        x = CrossSim(sim, jobs)
        x.build()
        results = x.run()
        print(f"{sim:9s} build {x.build_seconds:.1f} s (0 = cached), one process for all "
              f"cases {x.run_seconds:.1f} s wall")
        for label, job in cases:
            res = results[job]
            got = res.unwrap()
            same = first_difference(ref[job], got) is None
            rates[(job, sim)] = (res.cycles / res.seconds, res.seconds, same)
            print(f"{sim:9s} {label:26s} {res.cycles:8d} cycles in {res.seconds:6.2f} s, "
                  f"stream {'same as Amaranth' if same else 'DIFFERS from Amaranth'}")

    cols = ["amaranth"] + [s for s in sims if (jobs[0], s) in rates]
    print()
    print(f"{'cycles/s':28s}" + "".join(f"{c:>12s}" for c in cols)
          + "".join(f"{c + '/amaranth':>20s}" for c in cols[1:]))
    for label, job in cases:
        row = [rates[(job, c)][0] for c in cols]
        print(f"{label:28s}" + "".join(f"{r:12,.0f}" for r in row)
              + "".join(f"{r / row[0]:20.2f}" for r in row[1:]))
    bad = [k for k, v in rates.items() if not v[2]]
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
