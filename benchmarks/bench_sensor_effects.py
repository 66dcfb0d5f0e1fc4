"""What the averaged sensors hide: the tachometer's pulse ripple and sensor noise in the fitness
experiment (issue 20).

Every fitness figure of the project is computed with averaged sensors. This benchmark puts what
they leave out into the replica step experiment (:class:`tb.bridge.evaluation.Evaluator` with
``sensor_ripple`` / ``sensor_noise``; the controller and the 1-bit sensors see it alike) and
asks, per plant and per effect, over all 4096 codes:

* ``opt``: the F-optimum under the effect (the codes a tuner that finds the optimum installs;
  the first of the optimal set) and ``n``, the size of that set;
* ``F/Fopt clean``: the largest averaged-sensor fitness over that set, over the averaged
  sensor's optimum (1.00: the effect does not change what the chip installs);
* ``rho``: Spearman rank correlation of the two fitness tables over all codes;
* ``os %`` and ``ss-os %``, ``Ms``: the chip's step (averaged sensor) and the independent
  small-signal check (:func:`tb.studies.linear_check.linear_check`) of the installed codes;
* ``u p-p``: peak-to-peak controller output (V) over the window's last quarter under the effect
  (the PWM sees it): what the loop passes of the ripple or noise to the actuator.

Effects: ``none``; the motor's charge-pump ripple (:class:`~analog_models.sensor_ripple.
ChargePumpRipple`) with the paper's 2 pulses per revolution and with 4..32 (the same volts per
rpm, ``C_pump`` scaled by 2/N: N times less ripple) -- how fine a tachometer the fitness needs;
white noise (:class:`~analog_models.sensor_noise.SensorNoise`) of 2, 5, 10 and 20 mV rms per
loop sample on every channel, three noise seeds each (the worst of the three is shown). Then an
RC low-pass in front of the two fitness sensors only (``Evaluator(sensor_filter=...)``, the PID
unfiltered), its time constant a fraction of the window (``--filters``: 1/800, 1/400, 1/200,
i.e. 0.25, 0.5, 1 ms on the motor), without effects, with each noise level and (motor) with the
2-pulse ripple: whether a filter could rescue the fitness. A sweep, shown whole: nothing is
selected from it.

``--objective NAME`` (:mod:`tb.studies.objectives`, default ``paper``) counts every table with
that objective; ``F/Fopt clean`` is then that objective's averaged-sensor fitness.

Nothing is fitted here: no parameter is chosen on these figures.

Run: ``.venv/bin/python benchmarks/bench_sensor_effects.py [--plants motor,thermal,gyro]
[--noise 2,5,10,20] [--pulses 2,4,8,16,32] [--seeds 3] [--filters 800,400,200] [--objective paper]``. One process, about 4 minutes.
"""

import argparse
from dataclasses import replace
import os
import platform
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

import numpy as np  # noqa: E402
from scipy.stats import spearmanr  # noqa: E402

from analog_models.channels import all_codes  # noqa: E402
from analog_models.tachometer import TachometerSensor  # noqa: E402
from tb.bridge.evaluation import Evaluator, channel_preset  # noqa: E402
from tb.studies.linear_check import linear_check  # noqa: E402
from tb.studies.objectives import parse_objective  # noqa: E402

#: the Evaluator settings of ``--objective`` (set by :func:`main`)
OBJECTIVE = parse_objective("paper")


def tachometer_channel(pulses):
    """The motor channel with an N-pulse tachometer of the paper's volts per rpm."""
    ch = channel_preset("motor")
    tach = TachometerSensor(pulses_per_rev=pulses, pump_capacitance=30e-9 * 2 / pulses)
    return replace(ch, plant=ch.plant.with_params(sensor=tach))


def row(channel, clean_table, label, **effect):
    """One effect's figures on ``channel`` (module docstring)."""
    ev = Evaluator(channel, **OBJECTIVE, **effect)
    table = ev.table()
    best = np.flatnonzero(table == table.min())
    codes = all_codes(4)[best]
    opt = tuple(int(c) for c in codes[0])
    ratio = float(clean_table[best].max() / clean_table.min())
    rho = float(spearmanr(clean_table, table).statistic)
    clean_ev = Evaluator(channel, **OBJECTIVE)
    m = clean_ev.metrics(opt)
    chk = linear_check(clean_ev, opt)
    res = ev.step_response(np.array([opt]))
    u = res.u[0, -channel.n_steps // 4:]
    return {"plant": channel.name, "effect": label, "opt": opt, "n": int(best.size),
            "F": int(table.min()), "ratio": ratio, "rho": rho, "os": m["overshoot"],
            "ss_os": chk["overshoot_pct"], "ms": chk["ms"], "u_pp": float(np.ptp(u))}


def fmt(r):
    def num(x, f):
        return "   -" if x is None or not np.isfinite(x) else format(x, f)
    return (f"{r['plant']:8s} {r['effect']:20s} {str(r['opt']):12s} {r['n']:4d} {r['F']:5d} "
            f"{r['ratio']:12.2f} {r['rho']:6.2f} {num(r['os'], '7.1f')} "
            f"{num(r['ss_os'], '7.1f')} {num(r['ms'], '5.2f')} {r['u_pp']:6.2f}")


HEADER = (f"{'plant':8s} {'effect':20s} {'opt':12s} {'n':>4s} {'F':>5s} {'F/Fopt clean':>12s} "
          f"{'rho':>6s} {'os %':>7s} {'ss-os %':>7s} {'Ms':>5s} {'u p-p':>6s}")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--plants", default="motor,thermal,gyro")
    ap.add_argument("--noise", default="2,5,10,20", help="noise levels, mV rms")
    ap.add_argument("--pulses", default="2,4,8,16,32", help="tachometer pulses per revolution")
    ap.add_argument("--seeds", type=int, default=3, help="noise seeds per level")
    ap.add_argument("--filters", default="800,400,200",
                    help="fitness-sensor RC filters: window / K for each K")
    ap.add_argument("--objective", default="paper", help="the fitness objective")
    args = ap.parse_args(argv)
    global OBJECTIVE
    OBJECTIVE = parse_objective(args.objective)
    t0 = time.perf_counter()
    print(f"# {platform.node()}, python {platform.python_version()}, numpy {np.__version__}, "
          f"objective {args.objective}")
    print(HEADER)
    for plant in args.plants.split(","):
        ch = channel_preset(plant)
        clean = Evaluator(ch, **OBJECTIVE).table()
        print(fmt(row(ch, clean, "none")), flush=True)
        if plant == "motor":
            for n in (int(x) for x in args.pulses.split(",")):
                tch = tachometer_channel(n)
                print(fmt(row(tch, Evaluator(tch, **OBJECTIVE).table(), f"ripple {n} p/rev",
                              sensor_ripple=True)), flush=True)
        noise = [float(x) for x in args.noise.split(",") if x]
        for k in [None] + [int(x) for x in args.filters.split(",") if x]:
            rc = {} if k is None else {"sensor_filter": ch.window / k}
            tag = "" if k is None else f"RC W/{k} "
            if k is not None:
                print(fmt(row(ch, clean, tag.strip(), **rc)), flush=True)
                if plant == "motor":
                    print(fmt(row(ch, clean, tag + "rip2", sensor_ripple=True, **rc)),
                          flush=True)
            for mv in noise:
                rows = [row(ch, clean, f"{tag}noise {mv:g}", sensor_noise=mv * 1e-3,
                            noise_seed=s, **rc) for s in range(args.seeds)]
                worst = max(rows, key=lambda r: r["ratio"])
                worst["effect"] += f" s{rows.index(worst)}"
                ratios = ", ".join(f"{r['ratio']:.2f}" for r in rows)
                print(fmt(worst) + f"   (ratios {ratios})", flush=True)
    print(f"# {time.perf_counter() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
