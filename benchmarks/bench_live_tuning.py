"""Online tuning with the live experiment on one live loop (issue 13): quality, safety, cost.

For each plant (motor, thermal, gyro), start codes {``reset`` (0, 0, 0) as ``swarmpid tune``
uses by default, ``15`` (15, 15, 15), ``random``: one random triple per seed} and seed, one tune
with the ``fast`` preset (4-bit codes) whose every candidate is measured by
:class:`tb.studies.live_loop.LiveLoopExperiment` on one live loop, then the confirmation
(:func:`tb.studies.tuning.live_outcome`): exactly what ``swarmpid tune --mode online`` runs.
Judged by the replica table (:meth:`Evaluator.table`, the yardstick):

* ``ok``: share of (seed, start) pairs whose installed codes have replica F / F_opt <= 1.10;
* ``hit``: share with the exhaustive optimum's fitness;
* ``worse``: installs whose replica fitness is worse than the start codes' (goal 0);
* ``flag``: share whose ``improved`` is right: True exactly when the installed codes are
  strictly better than the start by the replica metric (``tie``: installs of an equal code,
  counted as wrong flags);
* ``plant``: plant time per tune (guard + window ticks x tick seconds, confirmation included),
  median / max; ``dev``: largest deviation of v_meas from the set point over all tunes, as a
  fraction of the channel's step; ``wall``: seconds per tune (median / max, this machine);
  ``exp``: plant experiments per tune (median / max).

Honesty rule: the guard parameters are chosen with ``--select`` on seeds 1..10 only (a grid of
configurations, one table each); the report is on seeds 11..30 (default ``--seeds``).

``--family test`` runs the held-out test half of the plant family
(:func:`analog_models.plant_family.plant_family`, seed 2026, 48 plants: the one
``benchmarks/bench_generalise.py`` reports in replica mode; its exhaustive tables are read from
that benchmark's cache when it is there) instead of ``--plants``, with ``--preset`` (``field``
is the family's preset).

Run: ``python benchmarks/bench_live_tuning.py [--seeds 11..30] [--plants motor,thermal,gyro]
[--family test] [--preset fast] [--starts reset,15,random] [--config JSON] [--select]
[--objective small-late3] [--budget N] [--json PATH]``. One process; the three channels take about 15 minutes on one core.
"""

import argparse
import json
import os
import platform
import sys
import tempfile
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

import numpy as np  # noqa: E402

from analog_models.plant_family import plant_family  # noqa: E402
from tb.studies.fitness_modes import make_evaluator  # noqa: E402
from tb.studies.live_loop import DEFAULT_GUARD, LiveLoopExperiment, plant_guard  # noqa: E402
from tb.studies.tuner_runs import run_tuner, tuner_kwargs  # noqa: E402
from tb.studies.tuning import live_outcome  # noqa: E402

PLANTS = ("motor", "thermal", "gyro")
STARTS = ("reset", "15", "random")

#: The configurations ``--select`` compares on seeds 1..10 (the first is the protocol as
#: written: the incumbent guards, the 10 % disturbance band).
SELECT_GRID = [
    {"guard_codes": "incumbent", "guard_ticks": 16, "guard_timeout": 1000, "guard_band": 0.10},
    {"guard_codes": "best", "guard_ticks": 16, "guard_timeout": 1000, "guard_band": 0.10},
    {"guard_codes": "best", "guard_ticks": 32, "guard_timeout": 600, "guard_band": 0.01},
    {"guard_codes": "best", "guard_ticks": 64, "guard_timeout": 1200, "guard_band": 0.01},
    {"guard_codes": "best", "guard_ticks": 200, "guard_timeout": 2000, "guard_band": 0.01},
]


def start_codes(start, seed):
    """The start codes of a (start kind, seed) pair."""
    if start == "reset":
        return (0, 0, 0)
    if start == "15":
        return (15, 15, 15)
    return tuple(int(c) for c in np.random.default_rng([13, seed]).integers(0, 16, 3))


def live_kwargs(config, plant=None):
    """:class:`LiveLoopExperiment` arguments of a configuration on ``plant`` (its own guard
    length, :func:`~tb.studies.live_loop.plant_guard`, unless the configuration sets one)."""
    return dict(DEFAULT_GUARD if plant is None else plant_guard(plant), **config)


def one_tune(ev, table, config, start, seed, preset="fast", budget=None, plant=None):
    """One online tune and its figures (a dict)."""
    init = start_codes(start, seed)
    t0 = time.perf_counter()
    live = LiveLoopExperiment(ev, **live_kwargs(config, plant))
    res = run_tuner(tuner_kwargs(preset, 4, seed, eval_budget=budget), live, init)
    out = live_outcome(live, res, init)
    wall = time.perf_counter() - t0
    s = live.summary()
    f0, f1, fopt = int(table[init]), int(table[out["codes"]]), int(table.min())
    return {"start": start, "seed": seed, "init": init, "codes": out["codes"],
            "q": f1 / fopt, "hit": f1 == fopt, "worse": f1 > f0,
            "flag_ok": out["improved"] == (f1 < f0), "tie": out["improved"] and f1 == f0,
            "improved": out["improved"], "plant_s": s["plant_time_s"],
            "dev": s["max_deviation_rel"], "wall_s": wall, "experiments": s["experiments"],
            "timeouts": s["timeouts"], "stuck": s["stuck"]}


def summarise(rows):
    """The table's figures over ``rows``."""
    q = np.array([r["q"] for r in rows])
    pt = [r["plant_s"] for r in rows]
    wall = [r["wall_s"] for r in rows]
    ex = [r["experiments"] for r in rows]
    return {"n": len(rows), "ok": float(np.mean(q <= 1.10)), "hit": float(np.mean(q == 1.0)),
            "q50": float(np.median(q)), "q_max": float(q.max()),
            "worse": sum(r["worse"] for r in rows),
            "flag": float(np.mean([r["flag_ok"] for r in rows])),
            "tie": sum(r["tie"] for r in rows),
            "plant50": float(np.median(pt)), "plant_max": float(max(pt)),
            "dev": float(max(r["dev"] for r in rows)),
            "wall50": float(np.median(wall)), "wall_max": float(max(wall)),
            "exp50": float(np.median(ex)), "exp_max": int(max(ex)),
            "timeouts": float(np.mean([r["timeouts"] for r in rows]))}


def _fmt_time(s):
    return f"{s / 3600:.2f} h" if s >= 3600 else f"{s:.1f} s"


def print_table(title, per_plant):
    print(title)
    print(f"  {'plant':8} {'start':7} {'n':>3} {'ok':>5} {'hit':>5} {'F/Fo50':>6} "
          f"{'F/Fomax':>7} {'worse':>5} {'flag':>5} {'tie':>3} {'plant 50/max':>18} "
          f"{'dev':>5} {'wall 50/max':>12} {'exp 50/max':>10} {'t/o':>5}")
    for plant, by_start in per_plant.items():
        for start, s in by_start.items():
            print(f"  {plant:8} {start:7} {s['n']:>3} {s['ok']:>5.2f} {s['hit']:>5.2f} "
                  f"{s['q50']:>6.2f} {s['q_max']:>7.2f} {s['worse']:>5} {s['flag']:>5.2f} "
                  f"{s['tie']:>3} {_fmt_time(s['plant50']):>9}/{_fmt_time(s['plant_max']):>8} "
                  f"{s['dev']:>5.2f} {s['wall50']:>5.1f}/{s['wall_max']:>5.1f} "
                  f"{s['exp50']:>5.0f}/{s['exp_max']:>4} {s['timeouts']:>5.1f}")
    sys.stdout.flush()


def run_config(config, seeds, plants, starts, evaluators, tables, progress=True,
               preset="fast", budget=None):
    """Every (plant, start, seed) tune of one configuration; per-plant/per-start summaries and
    the rows."""
    out, rows_all = {}, []
    for plant in plants:
        out[plant] = {}
        rows_plant = []
        for start in starts:
            rows = []
            for s in seeds:
                rows.append(one_tune(evaluators[plant], tables[plant], config, start, s,
                                     preset, budget, plant))
                if progress:
                    r = rows[-1]
                    # one line per tune, so that a long run interrupted still says something
                    print(f"      {plant[:24]} {start} seed {s}: F/F_opt {r['q']:.3f} "
                          f"{'hit' if r['hit'] else '   '} worse {int(r['worse'])} flag "
                          f"{int(r['flag_ok'])} plant {r['plant_s']:.1f} s wall "
                          f"{r['wall_s']:.1f} s exp {r['experiments']}",
                          file=sys.stderr, flush=True)
            for r in rows:
                r["plant"] = plant
            out[plant][start] = summarise(rows)
            rows_plant += rows
            if progress:
                print(f"    ... {plant} {start}: ok {out[plant][start]['ok']:.2f}",
                      file=sys.stderr, flush=True)
        out[plant]["all"] = summarise(rows_plant)
        rows_all += rows_plant
    return out, rows_all


def family_plants(half, objective="paper"):
    """Evaluators and exhaustive tables of the family's ``half`` (members that can be built
    as a circuit), tables from bench_generalise's cache where it has them."""
    cache = os.path.join(tempfile.gettempdir(), "swarmpid_generalise_tables.npz")
    have = {}
    if objective == "paper" and os.path.exists(cache):
        with np.load(cache) as z:
            have = {k: z[k] for k in z.files}
    evaluators, tables = {}, {}
    for p in plant_family(seed=2026, size=48):
        if p.half != half:
            continue
        try:
            ev = make_evaluator(p.spec, objective=objective)
        except ValueError:
            continue
        t = have.get(p.spec)
        if t is not None and t.size <= 1:
            continue
        try:
            LiveLoopExperiment(ev, **DEFAULT_GUARD)
        except ValueError as exc:      # e.g. a step smaller than the comparator can see
            print(f"  {p.name}: no live experiment ({str(exc)[:90]}), skipped")
            continue
        evaluators[p.spec] = ev
        tables[p.spec] = t.reshape(16, 16, 16) if t is not None else \
            ev.table().reshape(16, 16, 16)
    return evaluators, tables


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", default="11..30", help="LFSR seeds, LO..HI")
    ap.add_argument("--plants", default=",".join(PLANTS))
    ap.add_argument("--starts", default=",".join(STARTS))
    ap.add_argument("--config", help="JSON object of LiveLoopExperiment arguments; default "
                                     "DEFAULT_GUARD")
    ap.add_argument("--select", action="store_true",
                    help="compare SELECT_GRID on seeds 1..10 (the selection data)")
    ap.add_argument("--json", metavar="PATH", help="also write every row and summary")
    ap.add_argument("--family", choices=("fit", "test"),
                    help="the plant family's half instead of --plants")
    ap.add_argument("--preset", default="fast")
    ap.add_argument("--objective", default="paper",
                    help="fitness objective (tb.studies.objectives), e.g. small-late3: the "
                         "live experiment then runs both steps per evaluation")
    ap.add_argument("--budget", type=int, help="the tuner's eval_budget (evaluations; with "
                                               "a two-step objective 2 plant experiments each)")
    args = ap.parse_args(argv)
    lo, hi = (int(x) for x in args.seeds.split(".."))
    seeds = range(1, 11) if args.select else range(lo, hi + 1)
    plants, starts = args.plants.split(","), args.starts.split(",")
    print(f"# bench_live_tuning: {platform.python_version()} on {platform.machine()}, seeds "
          f"{seeds.start}..{seeds.stop - 1}, preset {args.preset}, 4-bit codes"
          + (f", family {args.family} half" if args.family else "")
          + f", objective {args.objective}"
          + (f", eval budget {args.budget}" if args.budget else ""))
    if args.family:
        evaluators, tables = family_plants(args.family, args.objective)
        plants = list(evaluators)
    else:
        evaluators = {p: make_evaluator(p, objective=args.objective) for p in plants}
        tables = {p: evaluators[p].table().reshape(16, 16, 16) for p in plants}
    configs = SELECT_GRID if args.select else [json.loads(args.config) if args.config else {}]
    report = []
    for config in configs:
        t0 = time.perf_counter()
        per_plant, rows = run_config(config, seeds, plants, starts, evaluators, tables,
                                     preset=args.preset, budget=args.budget)
        if args.family:
            everything = [r for r in rows]
            per_plant["FAMILY"] = {"all": summarise(everything)}
        print_table(f"config {json.dumps(dict(DEFAULT_GUARD, **config))} (thermal's own "
                    f"guard length {plant_guard('thermal')['guard_ticks']} unless set) "
                    f"({time.perf_counter() - t0:.0f} s)", per_plant)
        report.append({"config": config, "objective": args.objective,
                       "budget": args.budget, "summary": per_plant, "rows": rows})
    if args.json:
        with open(args.json, "w") as f:
            json.dump(report, f, default=lambda o: o.item() if hasattr(o, "item") else str(o))
    return 0


if __name__ == "__main__":
    sys.exit(main())
