"""Does a tuner preset generalise? Start codes, held-out seeds and a held-out plant family (issue 13).

The ``fast`` preset was fitted on the three channels from the registers' reset codes. A chip
retunes from whatever codes the channel holds, on plants nobody fitted it to. This script measures
the bit-exact model (:class:`hdl.pso_tuner.PsoTunerModel`, replica mode: every fitness is a
lookup in the plant's exhaustive 4-bit table, so the exact optimum is known):

* plants: the channel presets ``motor``, ``thermal``, ``gyro``
  (:class:`tb.bridge.evaluation.Evaluator`); the family
  :func:`analog_models.plant_family.plant_family` (``seed=2026, size=48``), split into a FIT
  and a TEST half (``tb.studies.fitness_modes.make_evaluator`` on each member's ``tf:`` spec;
  a member whose gain ranges cannot be built as an on-chip circuit is listed and skipped);
  and the issue's extra landscapes ``tf:1;1,3,3,1``, ``tf:-0.1,1;1,3,3,1`` and the synthetic
  deceptive landscape (:class:`hdl.landscapes.Deceptive`);
* starts: ``reset`` (0, 0, 0), ``top`` (15, 15, 15) and ``random`` (per LFSR seed ``s``,
  ``numpy.random.default_rng(1000 + s).integers(0, 16, 3)``);
* figures: ``hit`` = share of tunes whose result has the exhaustive optimum's fitness (ties
  allowed); ``F/Fopt`` mean and 95th percentile; plant experiments (``eval_start`` pulses) per
  tune, median and max.

Protocol: the mechanisms (part 1) and the parameters of ``field`` were chosen on the channels and
the FIT half with LFSR seeds 1..20 only. Part 2 then reports the presets on what was held out:
the channels at seeds 21..60, the TEST half at seeds 1..20 (new plants) and 21..60 (new plants
and seeds), and the extra landscapes at seeds 21..60.

Computing the 51 exhaustive tables takes 10-25 minutes (a few plants are slow to simulate); they
are cached in ``--cache`` (default: ``swarmpid_generalise_tables.npz`` in the system temporary
directory; ``--no-cache`` recomputes and does not write). Delete the cache after a change to the
plant or fitness models.

Run: ``.venv/bin/python benchmarks/bench_generalise.py [--part 1|2|both] [--presets fast,field]
[--seeds-fit 20] [--seeds-held 21..60] [--objective small-late3]`` (``--objective``: the tables of
another fitness objective, cached separately).
"""

import argparse
import os
import platform
import sys
import tempfile
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

import numpy as np  # noqa: E402

from analog_models.plant_family import plant_family  # noqa: E402
from hdl.landscapes import Deceptive  # noqa: E402
from hdl.pso_tuner import PSO_PRESETS, PsoTunerModel, pso_preset  # noqa: E402
from tb.bridge.evaluation import Evaluator  # noqa: E402
from tb.studies.fitness_modes import make_evaluator  # noqa: E402
from tb.studies.objectives import parse_objective  # noqa: E402

CHANNELS = ("motor", "thermal", "gyro")
EXTRA = ("tf:1;1,3,3,1", "tf:-0.1,1;1,3,3,1", "deceptive")
STARTS = ("reset", "top", "random")
FAMILY = dict(seed=2026, size=48)

#: Part 1: the mechanisms, each a set of tuner arguments (measured on channels + FIT half,
#: seeds 1..20). ``fast`` and ``field`` are the presets; the others are ``fast``'s swarm with one
#: mechanism added, or ``field`` with one taken away.
_LOCAL = dict(local_dirs=26, local_steps=3, local_ties=True)
VARIANTS = {
    "fast": pso_preset("fast"),
    "fast +local 6 strict": pso_preset("fast", local_dirs=6, swarm_budget=110),
    "fast +local 6 ties": pso_preset("fast", local_dirs=6, local_ties=True, swarm_budget=110),
    "fast +local 26 ties": pso_preset("fast", local_dirs=26, local_ties=True, swarm_budget=110),
    "fast +local 26 ties steps 3": pso_preset("fast", **_LOCAL, swarm_budget=110),
    "fast v_max 3, w 0.7": pso_preset("fast", v_max=3.0, w=0.7, iterations=60),
    "field": pso_preset("field"),
    "field without local": pso_preset("field", local_dirs=0, local_steps=1, local_ties=False,
                                      swarm_budget=0),
    "field without local, budget 70": pso_preset("field", local_dirs=0, local_steps=1,
                                                 local_ties=False, swarm_budget=0,
                                                 eval_budget=70),
    "field local strict": pso_preset("field", local_ties=False),
    "field local 6 directions": pso_preset("field", local_dirs=6),
    "field local 18 directions": pso_preset("field", local_dirs=18),
    "field local steps 1": pso_preset("field", local_steps=1),
    "field swarm budget 100": pso_preset("field", swarm_budget=100),
}


# --------------------------------------------------------------------------- tables
#: The fitness objective of the tables (``--objective``; tb/studies/objectives.py).
OBJECTIVE = "paper"


def _table_of(name):
    if name == "deceptive":
        return np.asarray(Deceptive(4).table).reshape(16, 16, 16)
    if name in CHANNELS:
        return Evaluator(name, **parse_objective(OBJECTIVE)).table().reshape(16, 16, 16)
    return make_evaluator(name, objective=OBJECTIVE).table().reshape(16, 16, 16)


def load_tables(names, cache, log=print):
    """Exhaustive tables by plant name/spec (``None`` for a plant that cannot be built)."""
    have = {}
    if cache and os.path.exists(cache):
        with np.load(cache) as z:
            have = {k: z[k] for k in z.files}
    out, new = {}, False
    for n in names:
        if n in have:
            out[n] = have[n] if have[n].size > 1 else None
            continue
        t0 = time.perf_counter()
        try:
            out[n] = _table_of(n)
        except ValueError as exc:
            log(f"  {n}: cannot be built ({str(exc).splitlines()[0][:90]}), skipped")
            out[n] = None
        log(f"  table {n[:40]}: {time.perf_counter() - t0:.1f} s")
        have[n] = out[n] if out[n] is not None else np.zeros(1)
        new = True
    if cache and new:
        tmp = cache + ".tmp.npz"
        np.savez_compressed(tmp, **have)
        os.replace(tmp, cache)
    return out


# --------------------------------------------------------------------------- measurement
def start_codes(start, seed):
    if start == "reset":
        return (0, 0, 0)
    if start == "top":
        return (15, 15, 15)
    return tuple(int(c) for c in np.random.default_rng(1000 + seed).integers(0, 16, 3))


def measure(kwargs, tables, names, seeds):
    """``{(name, start): [(hit, F/Fopt, experiments), ...]}`` over ``seeds``."""
    rows = {}
    for n in names:
        t = tables[n]
        fmin = int(t.min())
        for start in STARTS:
            out = rows.setdefault((n, start), [])
            for s in seeds:
                r = PsoTunerModel(**kwargs, seed=s).run(t, start_codes(start, s))
                q = r.fitness / fmin if fmin else (1.0 if r.fitness == 0 else np.inf)
                out.append((r.fitness == fmin, q, r.evals_actual))
    return rows


def _pool(rows, names, starts=STARTS):
    return [x for n in names for st in starts for x in rows[(n, st)]]


def _hit(xs):
    return float(np.mean([x[0] for x in xs])) if xs else float("nan")


def summary(rows, names):
    """Hit per start, worst plant (hit over its starts), F/Fopt mean/p95, experiments."""
    xs = _pool(rows, names)
    q = [x[1] for x in xs]
    e = [x[2] for x in xs]
    per_plant = {n: _hit(_pool(rows, [n])) for n in names}
    worst = min(per_plant, key=per_plant.get)
    return {"hit": {st: _hit(_pool(rows, names, (st,))) for st in STARTS},
            "all": _hit(xs), "worst": (worst, per_plant[worst]), "q_mean": float(np.mean(q)),
            "q95": float(np.percentile(q, 95)), "e_med": float(np.median(e)), "e_max": int(max(e))}


def _label(name, family):
    for p in family:
        if p.spec == name:
            return p.name
    return name


# --------------------------------------------------------------------------- parts
def part1(tables, fit, family, seeds):
    print(f"\n== Part 1: mechanisms, channels + FIT half ({len(fit)} plants), seeds "
          f"{seeds[0]}..{seeds[-1]}, 3 starts")
    print("channels: the lowest channel hit rate per start; FIT: hit rate per start, the plant "
          "with the lowest hit rate, F/Fopt mean and 95th percentile; experiments per tune")
    head = (f"{'variant':30s} | {'channels reset top rand':>26s} | "
            f"{'FIT reset   top  rand':>20s} {'worst plant':>16s} {'F/Fopt':>6s} "
            f"{'p95':>5s} | {'exps med':>8s} {'max':>4s}")
    print(head)
    print("-" * len(head))
    for name, kw in VARIANTS.items():
        t0 = time.perf_counter()
        rc = measure(kw, tables, CHANNELS, seeds)
        rf = measure(kw, tables, fit, seeds)
        ch = [min(_hit(rc[(c, st)]) for c in CHANNELS) for st in STARTS]
        sf = summary(rf, fit)
        e = [x[2] for x in _pool(rc, CHANNELS) + _pool(rf, fit)]
        wn, wh = sf["worst"]
        print(f"{name:30s} | {ch[0]:8.2f} {ch[1]:8.2f} {ch[2]:8.2f} | "
              f"{sf['hit']['reset']:6.3f} {sf['hit']['top']:6.3f} {sf['hit']['random']:6.3f} "
              f"{_label(wn, family):>11s} {wh:4.2f} {sf['q_mean']:6.3f} {sf['q95']:5.2f} | "
              f"{np.median(e):8.0f} {max(e):4d}   ({time.perf_counter() - t0:.0f} s)",
              flush=True)


def _channel_table(name, kw, tables, seeds):
    rc = measure(kw, tables, CHANNELS, seeds)
    for c in CHANNELS:
        xs = _pool(rc, [c])
        print(f"  {name:8s} {c:8s} hit " + " ".join(f"{st} {_hit(rc[(c, st)]):4.2f}"
                                                    for st in STARTS)
              + f" | F/Fopt mean {np.mean([x[1] for x in xs]):.3f} max "
              f"{max(x[1] for x in xs):.3f} | exps med {np.median([x[2] for x in xs]):.0f} "
              f"max {max(x[2] for x in xs)}")


def _half_line(name, label, rows, names, family):
    s = summary(rows, names)
    wn, wh = s["worst"]
    print(f"  {name:8s} {label:24s} hit " + " ".join(f"{st} {s['hit'][st]:5.3f}" for st in STARTS)
          + f" all {s['all']:5.3f} | worst {_label(wn, family)} {wh:4.2f} | F/Fopt mean "
          f"{s['q_mean']:.3f} p95 {s['q95']:.2f} | exps med {s['e_med']:.0f} max {s['e_max']}")


def part2(tables, test, family, presets, seeds_fit, seeds_held):
    held = f"{seeds_held[0]}..{seeds_held[-1]}"
    print(f"\n== Part 2: held out. Channels at seeds {held}; TEST half ({len(test)} plants) at "
          f"seeds {seeds_fit[0]}..{seeds_fit[-1]} and {held}; extra landscapes at {held}; 3 starts")
    for name in presets:
        kw = pso_preset(name)
        t0 = time.perf_counter()
        _channel_table(name, kw, tables, seeds_held)
        for seeds, label in ((seeds_fit, f"TEST, seeds {seeds_fit[0]}..{seeds_fit[-1]}"),
                             (seeds_held, f"TEST, seeds {held}")):
            rows = measure(kw, tables, test, seeds)
            _half_line(name, label, rows, test, family)
        rx = measure(kw, tables, EXTRA, seeds_held)
        for x in EXTRA:
            xs = _pool(rx, [x])
            print(f"  {name:8s} {x:24s} hit " + " ".join(f"{st} {_hit(rx[(x, st)]):5.3f}"
                                                       for st in STARTS)
                  + f" | F/Fopt mean {np.mean([v[1] for v in xs]):.3f} | exps med "
                  f"{np.median([v[2] for v in xs]):.0f} max {max(v[2] for v in xs)}")
        print(f"  ({time.perf_counter() - t0:.0f} s)", flush=True)


def _seed_range(text):
    lo, _, hi = text.partition("..")
    return list(range(int(lo), int(hi or lo) + 1))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--part", choices=("1", "2", "both"), default="both")
    ap.add_argument("--presets", default="fast,field", help="presets of part 2")
    ap.add_argument("--seeds-fit", default="1..20", help="fitting seeds (part 1)")
    ap.add_argument("--seeds-held", default="21..60", help="held-out seeds (part 2)")
    ap.add_argument("--cache", help="table cache (default swarmpid_generalise_tables[_OBJ].npz "
                                    "in the system temporary directory)")
    ap.add_argument("--no-cache", action="store_true")
    ap.add_argument("--objective", default="paper",
                    help="fitness objective of the tables (tb/studies/objectives.py)")
    args = ap.parse_args(argv)
    global OBJECTIVE
    try:
        parse_objective(args.objective)
    except ValueError as exc:
        ap.error(str(exc))
    OBJECTIVE = args.objective
    if args.cache is None:
        tail = "" if OBJECTIVE == "paper" else f"_{OBJECTIVE}"
        args.cache = os.path.join(tempfile.gettempdir(), f"swarmpid_generalise_tables{tail}.npz")
    seeds_fit, seeds_held = _seed_range(args.seeds_fit), _seed_range(args.seeds_held)
    family = plant_family(**FAMILY)
    print(f"python {platform.python_version()}, numpy {np.__version__}, {platform.machine()}; "
          f"replica mode, 4-bit codes, model engine; family seed {FAMILY['seed']} size "
          f"{FAMILY['size']}; objective {OBJECTIVE}")
    names = list(CHANNELS) + list(EXTRA) + [p.spec for p in family]
    tables = load_tables(names, None if args.no_cache else args.cache)
    fit = [p.spec for p in family if p.half == "fit" and tables[p.spec] is not None]
    test = [p.spec for p in family if p.half == "test" and tables[p.spec] is not None]
    skipped = [p.name for p in family if tables[p.spec] is None]
    print(f"FIT half {len(fit)} plants, TEST half {len(test)} plants"
          + (f" (skipped, no circuit: {', '.join(skipped)})" if skipped else ""))
    if args.part in ("1", "both"):
        part1(tables, fit, family, seeds_fit)
    if args.part in ("2", "both"):
        presets = [p for p in args.presets.split(",") if p]
        for p in presets:
            if p not in PSO_PRESETS:
                ap.error(f"unknown preset {p!r}")
        part2(tables, test, family, presets, seeds_fit, seeds_held)
    for p in ("fast", "field"):
        if p in PSO_PRESETS:
            print(f"{p}: {PSO_PRESETS[p]}")


if __name__ == "__main__":
    main()
