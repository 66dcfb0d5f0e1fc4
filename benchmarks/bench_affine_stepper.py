"""The live loop of one channel: exact steps vs the affine block stepper, side by side.

Per channel preset, the bridge's situation: a candidate's circuit PID connected on a disturbed
loop, three consecutive 250-tick windows (``advance`` calls), from the channel's initial
operating point. Runs ``ClosedLoop.simulate`` (one sample at a time) and
:class:`analog_models.affine_stepper.AffineLoopStepper` on the same candidates, checks they
agree (largest difference of v_meas, V), and prints both wall times, the ratio, and the share of
samples the stepper propagated in affine blocks.

``--tol`` runs the stepper at other acceptance tolerances (the default 1e-12 admits rounding
only; a larger one lets the thermal channel's curved heater map through, within that much
on the output map per sample, and ``max |dv|`` says what it cost).

Run: ``python benchmarks/bench_affine_stepper.py [--candidates N] [--channels motor,thermal]
[--tol 1e-12,1e-9]``.
"""

import argparse
import os
import platform
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

import numpy as np  # noqa: E402

from analog_models.affine_stepper import AffineLoopStepper  # noqa: E402
from tb.bridge.evaluation import Evaluator  # noqa: E402


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--candidates", type=int, default=8, help="random candidates per channel")
    ap.add_argument("--channels", default="motor,thermal,gyro")
    ap.add_argument("--tol", default="1e-12", help="comma-separated acceptance tolerances")
    args = ap.parse_args(argv)
    tols = [float(t) for t in args.tol.split(",")]
    print(f"python {platform.python_version()}, numpy {np.__version__}, {platform.machine()}")
    header = (f"{'channel':8} {'scenario':9} {'tol':>7} {'samples':>8} {'exact s':>8} "
              f"{'affine s':>9} {'ratio':>6} {'affine %':>9} {'max |dv| V':>11}")
    print(header)
    print("-" * len(header))
    for name, tol in ((n, t) for n in args.channels.split(",") for t in tols):
        rng = np.random.default_rng(1)          # the same candidates at every tolerance
        ev = Evaluator(name)
        for scenario in [None] + list(ev.channel.scenarios):
            ch = ev.channel if scenario is None else ev.channel.disturbed(scenario)
            loop = ch.closed_loop()
            op = loop.plant.operating_point(output=ch.v_initial)
            p0 = float(np.asarray(op.p).reshape(-1)[0])
            n = 250 * ev.decimation
            t_exact = t_fast = 0.0
            worst, aff, total = 0.0, 0, 0
            for _ in range(args.candidates):
                ctl = ev.controllers(rng.integers(0, 16, (1, 3)))
                xc0 = ctl.equilibrium_state(loop.actuator_inverse(op.actuator))
                stepper = AffineLoopStepper(loop, ctl, ch.v_final, tol=tol)
                x, xc = np.asarray(op.x, float), xc0
                for _ in range(3):
                    t = time.perf_counter()
                    ref = loop.simulate(ctl, ch.v_final, n, x0=x, p_prev=p0, controller_state=xc)
                    t_exact += time.perf_counter() - t
                    t = time.perf_counter()
                    got = stepper.simulate(n, x, p0, xc)
                    t_fast += time.perf_counter() - t
                    worst = max(worst, float(np.max(np.abs(got.v_meas - ref.v_meas))))
                    x, xc = ref.x_final[0, :len(x)], ref.xc_final
                aff += stepper.affine_samples
                total += stepper.affine_samples + stepper.exact_samples
            print(f"{name:8} {str(scenario):9} {tol:7.0e} {total:8d} {t_exact:8.3f} {t_fast:9.3f} "
                  f"{t_exact / t_fast:6.1f} {100 * aff / total:8.1f}% {worst:11.1e}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
