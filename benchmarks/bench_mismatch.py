"""Monte Carlo over component mismatch, with and without retuning (issue 8).

Each sample is one chip: every unit resistor of the Kp (R2) and Ki (Ri) banks with a relative
sigma ``--r-sigma`` (default 5 %), every unit capacitor of the Kd (Cd) bank ``--c-sigma``
(10 %), and the input offsets of the PID circuit's four op-amps drawn from N(0,
``--offset-sigma``) (2 mV), one independent circuit per channel (:class:`tb.studies.mismatch.
MismatchedEvaluator`; offsets enter the closed loop exactly, :class:`tb.studies.mismatch.
OffsetController`). Per channel (motor, thermal, gyro; replica fitness, W = 250 ticks):

* **without retuning**: the nominal chip's codes (the exhaustive optimum of the nominal
  circuit's fitness table) run on the mismatched circuit;
* **with retuning**: the PSO tuner model (``fast`` preset, P = 50, I = 50) re-optimises on the
  mismatched circuit's replica fitness table, starting from (and never worse than) those codes.

Each pair is simulated for 5 windows from the step experiment's start: IAE over the first
window, the error after 5 windows, "stable" = bounded and moving less than the comparator band
over the last window, "in band" = the final error inside the band (10 % of the step).

Printed: per channel the IAE spread relative to the nominal design's nominal IAE
(min / median / p95 / max), counts of unstable and out-of-band chips, the fitness spread. The
claim checked (exit status 1 if it fails): with retuning every chip is stable, ends in its band
and has IAE <= ``--iae-bound`` (1.5) x the nominal IAE.

Run: ``python benchmarks/bench_mismatch.py [--samples 200] [--jobs 2] [--json FILE]``
(~1 s of CPU per chip and channel), or ``pytest -m slow benchmarks/bench_mismatch.py``.
"""

import argparse
import json
import os
import platform
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

import pytest  # noqa: E402

from tb.studies.mismatch import monte_carlo, summarize  # noqa: E402


def _fmt(xs):
    return " / ".join(f"{x:.3f}" for x in xs)


def check(summary, iae_bound):
    """The claims, as a list of failures (empty = all hold)."""
    bad = []
    for name, s in summary.items():
        w = s["with"]
        if w["unstable"] or w["out_of_band"]:
            bad.append(f"{name}: {w['unstable']} unstable / {w['out_of_band']} out of band "
                       f"with retuning")
        if w["iae_rel"][3] > iae_bound:
            bad.append(f"{name}: IAE {w['iae_rel'][3]:.3f} x nominal > {iae_bound}")
        if s["fitness"]["worse_than_design"]:
            bad.append(f"{name}: retuning made the fitness worse in "
                       f"{s['fitness']['worse_than_design']} chips")
    return bad


def report(designs, summary, args, wall):
    print(f"python {platform.python_version()}, {os.cpu_count()} cpu(s); {args.samples} chips, "
          f"R sigma {args.r_sigma:.0%}, C sigma {args.c_sigma:.0%}, offsets sigma "
          f"{args.offset_sigma * 1e3:g} mV; {wall:.0f} s")
    for name, s in summary.items():
        d = designs[name]
        print(f"\n{name}: nominal design {d['codes']} fitness {d['fitness']}, IAE "
              f"{d['iae']:.4g} V s, band +-{d['band'] * 1e3:.1f} mV")
        print(f"  {'':18}{'IAE / nominal: min / median / p95 / max':44}{'unstable':>9}"
              f"{'out of band':>12}{'|e| after 5 W (max)':>21}")
        for key, label in (("without", "without retuning"), ("with", "with retuning")):
            w = s[key]
            print(f"  {label:18}{_fmt(w['iae_rel']):44}{w['unstable']:>9}{w['out_of_band']:>12}"
                  f"{w['long_error_max'] * 1e3:>18.1f} mV")
        f = s["fitness"]
        print(f"  fitness of the design codes on the chips: min/median/max "
              f"{_fmt(f['design'])}; after retuning {_fmt(f['retuned'])}; improved on "
              f"{f['improved']} chips; retuned/optimum median quality {f['quality_median']:.3f}")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=200, help="chips")
    ap.add_argument("--first-seed", type=int, default=0)
    ap.add_argument("--jobs", type=int, default=min(2, os.cpu_count() or 1))
    ap.add_argument("--r-sigma", type=float, default=0.05)
    ap.add_argument("--c-sigma", type=float, default=0.10)
    ap.add_argument("--offset-sigma", type=float, default=2e-3, help="V")
    ap.add_argument("--iae-bound", type=float, default=1.5)
    ap.add_argument("--json", metavar="FILE", help="also write the rows and summary (atomic)")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    designs, rows = monte_carlo(samples=args.samples, first_seed=args.first_seed,
                                jobs=args.jobs, r_sigma=args.r_sigma, c_sigma=args.c_sigma,
                                offset_sigma=args.offset_sigma)
    summary = summarize(designs, rows)
    wall = time.perf_counter() - t0
    report(designs, summary, args, wall)
    if args.json:
        from tb.io.atomic import atomic_write
        with atomic_write(args.json) as f:
            json.dump({"designs": designs, "summary": summary, "rows": rows}, f, indent=1,
                      default=lambda x: x if not hasattr(x, "tolist") else x.tolist())
    bad = check(summary, args.iae_bound)
    print("\nclaim (with retuning: stable, in band, IAE <= "
          f"{args.iae_bound} x nominal, never worse fitness): "
          + ("holds on every chip" if not bad else "FAILS: " + "; ".join(bad)))
    return 1 if bad else 0


@pytest.mark.slow
def test_monte_carlo_200_chips():
    assert main(["--samples", "200"]) == 0


if __name__ == "__main__":
    raise SystemExit(main())
