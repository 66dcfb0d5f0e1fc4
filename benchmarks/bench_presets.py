"""Tuner presets per plant: exact-optimum hit rate, F/F_opt, and plant experiments.

For each plant (replica mode, :class:`tb.bridge.evaluation.Evaluator` table, 4-bit codes) and each
preset of :data:`hdl.pso_tuner.PSO_PRESETS`, 100 seeds (LFSR seeds 1..100) of the bit-exact
model (:class:`hdl.pso_tuner.PsoTunerModel`) from the registers' reset codes (0, 0, 0):

* ``hit``: share of seeds whose result has the exhaustive optimum's fitness (ties allowed);
* ``F/Fopt 50 / 95``: median and 95th percentile of fitness / optimum;
* ``distinct``: median number of distinct codes evaluated;
* ``actual``: median plant experiments (``eval_start`` pulses) -- equal to ``distinct`` with
  the fitness memo, more without (a particle that moves back to a code already tried runs it
  again); ``max``: the most experiments any seed ran;
* ``nominal``: median particle slots passed (``P x iterations run``).

Goal of issue 7 for ``fast``: hit >= 0.95 with <= 150 distinct evaluations on each of motor,
thermal and gyro (``goal`` column: hit >= 0.95 and ``max`` <= 150 plant experiments, the
stricter reading). These are the plants and the start codes ``fast`` was fitted on; for other
start codes (``--init``) and for plants nobody fitted a preset to (issue 13, the ``field``
preset) see ``benchmarks/bench_generalise.py``.

Run: ``python benchmarks/bench_presets.py [--seeds N] [--plants motor,thermal,gyro]
[--init KP,KI,KD] [--scenario NAME] [--presets fast,field]``.
"""

import argparse
import os
import platform
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

import numpy as np  # noqa: E402

from hdl.pso_tuner import PSO_PRESETS, PsoTunerModel  # noqa: E402
from tb.bridge.evaluation import Evaluator  # noqa: E402

def presets(names=None):
    """The presets to measure: all of :data:`PSO_PRESETS`, or those named (in that order)."""
    if not names:
        return dict(PSO_PRESETS)
    return {n: PSO_PRESETS[n] for n in names}


def bench(plant, kwargs, seeds, init=(0, 0, 0), scenario=None, table=None):
    """Figures of one preset on one plant; returns a dict."""
    if table is None:
        table = Evaluator(plant, scenario=scenario).table()
    t = table.reshape(16, 16, 16)
    fmin = int(t.min())
    hits, q, dist, act, nom = [], [], [], [], []
    for s in seeds:
        r = PsoTunerModel(**kwargs, seed=s).run(t, init)
        hits.append(r.fitness == fmin)
        q.append(r.fitness / fmin if fmin else (1.0 if r.fitness == 0 else np.inf))
        dist.append(len(set(r.requests)))
        act.append(r.evals_actual)
        nom.append(r.evals_nominal)
    return {"hit": float(np.mean(hits)), "q50": float(np.median(q)),
            "q95": float(np.percentile(q, 95)), "distinct": float(np.median(dist)),
            "actual": float(np.median(act)), "max": int(max(act)),
            "nominal": float(np.median(nom)), "f_opt": fmin}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=100, help="seeds 1..N per preset and plant")
    ap.add_argument("--plants", default="motor,thermal,gyro")
    ap.add_argument("--init", default="0,0,0", help="the codes the tune starts from")
    ap.add_argument("--scenario", default=None, help="a named disturbance of every plant")
    ap.add_argument("--presets", default=None,
                    help=f"comma-separated presets (default all: {','.join(PSO_PRESETS)})")
    args = ap.parse_args(argv)
    names = [n for n in (args.presets or "").split(",") if n]
    for n in names:
        if n not in PSO_PRESETS:
            ap.error(f"unknown preset {n!r}: choose from {', '.join(PSO_PRESETS)}")
    init = tuple(int(c) for c in args.init.split(","))
    seeds = range(1, args.seeds + 1)
    print(f"python {platform.python_version()}, numpy {np.__version__}, {platform.machine()}; "
          f"{args.seeds} seeds, init {init}, replica mode, 4-bit codes, model engine")
    header = (f"{'plant':8} {'preset':14} {'hit':>5} {'F/Fopt50':>8} {'F/Fopt95':>8} "
              f"{'distinct':>8} {'actual':>7} {'max':>5} {'nominal':>7} {'goal':>5} {'s':>5}")
    print(header)
    print("-" * len(header))
    for plant in args.plants.split(","):
        table = Evaluator(plant, scenario=args.scenario).table()
        for name, kw in presets(names).items():
            t0 = time.perf_counter()
            r = bench(plant, kw, seeds, init, table=table)
            goal = "yes" if r["hit"] >= 0.95 and r["max"] <= 150 else "no"
            print(f"{plant:8} {name:14} {r['hit']:5.2f} {r['q50']:8.3f} {r['q95']:8.3f} "
                  f"{r['distinct']:8.1f} {r['actual']:7.1f} {r['max']:5d} {r['nominal']:7.1f} {goal:>5} "
                  f"{time.perf_counter() - t0:5.1f}")
    for name, kw in presets(names).items():
        print(f"{name}: {kw}")


if __name__ == "__main__":
    main()
