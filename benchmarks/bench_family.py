"""Today's tuner on the test half of the plant family (issue 13), through the command line only.

For every plant of a half of :func:`analog_models.plant_family.plant_family` (default: the test
half of ``seed=2026, size=48``), every LFSR seed 1..N and every start code triple, this runs::

    swarmpid tune --plant SPEC --preset fast --exhaustive --seed S --init KP,KI,KD --json --quiet

in a subprocess and records the quality ``F / F_opt``, whether the tuner hit the exhaustive
optimum (``exhaustive.hit``: equal fitness), the plant experiments (``evaluations.actual``) and
the wall time of the command. It prints one row per (plant, start) and a summary: hit rate over
all (plant, seed) pairs per start, per kind, and the worst plants.

Time rule: when the first tune of a plant takes longer than ``--slow-s`` (30 s), that plant gets
only ``--slow-seeds`` (3) seeds. ``--save FILE`` writes the raw records (JSON);
``--load FILE [FILE ...]`` prints the table and summary of saved records without running
anything (e.g. to merge runs of several subsets).

``--pythonpath DIR`` is put first on the subprocesses' ``PYTHONPATH``: point it at an exported
snapshot of the project (``git archive HEAD hdl analog_models tb | tar -x -C DIR``) to measure
a fixed tuner while the working tree is being edited.

Usage::

    .venv/bin/python benchmarks/bench_family.py [--seeds 5] [--kinds lag1,rhpz] [--save out.json]
"""

import argparse
import json
import os
from pathlib import Path
import subprocess
import sys
import time

from analog_models.plant_family import KINDS, plant_family

TOP = 15  # top code at the default 4 gain bits


def _swarmpid():
    return str(Path(sys.executable).with_name("swarmpid"))


def run_one(exe, spec, seed, start, *, env, timeout):
    """One ``swarmpid tune`` run -> record dict (``error`` set on failure)."""
    cmd = [exe, "tune", "--plant", spec, "--preset", "fast", "--exhaustive", "--seed", str(seed),
           "--init", ",".join(map(str, start)), "--json", "--quiet"]
    t0 = time.perf_counter()
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=timeout)
    except subprocess.TimeoutExpired:
        return {"error": f"timeout after {timeout} s", "wall_s": time.perf_counter() - t0}
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        tail = (proc.stderr.strip().splitlines() or ["?"])[-1]
        return {"error": f"exit {proc.returncode}: {tail}", "wall_s": wall}
    d = json.loads(proc.stdout)
    ex = d["exhaustive"]
    return {"quality": ex["quality"], "hit": bool(ex["hit"]), "fitness": d["replica_fitness"],
            "f_opt": ex["fitness"], "codes": d["codes"], "opt_codes": ex["codes"],
            "n_optimal": ex["n_optimal"], "experiments": d["evaluations"]["actual"],
            "distinct": d["evaluations"]["distinct"], "init_fitness": d["init_fitness"],
            "tune_time_s": d["tune_time_s"], "cmd_wall_s": d["wall_time_s"], "wall_s": wall,
            "ranges": d["ranges"], "error": None}


def measure(plants, seeds, starts, *, exe, env, slow_s, slow_seeds, timeout, log):
    records = []
    for p in plants:
        n_seeds = seeds
        for start in starts:
            s = 1
            while s <= n_seeds:
                rec = run_one(exe, p.spec, s, start, env=env, timeout=timeout)
                rec.update(plant=p.name, kind=p.kind, spec=p.spec, seed=s, start=list(start))
                records.append(rec)
                status = rec["error"] or (f"F/Fopt {rec['quality']:.3f} "
                                          f"{'hit' if rec['hit'] else 'miss'}")
                print(f"  {p.name:11s} start {','.join(map(str, start)):8s} seed {s}: "
                      f"{status} ({rec['wall_s']:.1f} s)", file=log, flush=True)
                if rec["wall_s"] > slow_s and n_seeds > slow_seeds:
                    print(f"  {p.name}: {rec['wall_s']:.0f} s > {slow_s:g} s per tune, "
                          f"{slow_seeds} seeds only", file=log, flush=True)
                    n_seeds = slow_seeds
                s += 1
    return records


def _mean(xs):
    return sum(xs) / len(xs) if xs else float("nan")


def _start_key(rec):
    return ",".join(map(str, rec["start"]))


def report(records):
    """Print the per-(plant, start) table and the summary; return the summary dict."""
    ok = [r for r in records if not r.get("error")]
    bad = [r for r in records if r.get("error")]
    starts = sorted({_start_key(r) for r in records}, key=lambda k: [int(c) for c in k.split(",")])
    groups = {}
    for r in ok:
        groups.setdefault((r["plant"], _start_key(r)), []).append(r)
    print(f"{'plant':11s} {'start':8s} {'n':>2s} {'hits':>5s} {'F/Fopt':>7s} {'worst':>6s} "
          f"{'exps':>5s} {'wall s':>7s}  optimum (n_opt)  flags")
    for (name, start), rs in sorted(groups.items()):
        q = [r["quality"] for r in rs]
        opt = rs[0]["opt_codes"]
        flags = []
        if any(c == TOP for c in opt):
            flags.append("opt on top code " + "/".join(g for g, c in zip("PID", opt) if c == TOP))
        if opt[1] == 0:
            flags.append("opt Ki code 0")
        print(f"{name:11s} {start:8s} {len(rs):2d} {sum(r['hit'] for r in rs):2d}/{len(rs):<2d} "
              f"{_mean(q):7.3f} {max(q):6.3f} {_mean([r['experiments'] for r in rs]):5.0f} "
              f"{_mean([r['wall_s'] for r in rs]):7.1f}  {str(opt):13s} ({rs[0]['n_optimal']})  "
              f"{'; '.join(flags)}")
    errors = {}
    for r in bad:
        errors.setdefault((r["plant"], _start_key(r), r["error"]), []).append(r["seed"])
    for (name, start, err), seeds in sorted(errors.items()):
        print(f"{name:11s} {start:8s} seeds {','.join(map(str, seeds))}: ERROR {err}")
    summary = {}
    print("\nhit rate over (plant, seed) pairs, mean F/F_opt:")
    kinds = [k for k in KINDS if any(r["kind"] == k for r in ok)]
    header = f"{'kind':8s}" + "".join(f"  start {s:>8s}        " for s in starts)
    print(header)
    for kind in kinds + ["ALL"]:
        line = f"{kind:8s}"
        for s in starts:
            rs = [r for r in ok if _start_key(r) == s and (kind == "ALL" or r["kind"] == kind)]
            if not rs:
                line += f"  {'-':>22s}"
                continue
            hits = sum(r["hit"] for r in rs)
            line += f"  {hits:3d}/{len(rs):<3d} {100 * hits / len(rs):5.1f} %  {_mean([r['quality'] for r in rs]):.3f}"
            summary[(kind, s)] = (hits, len(rs), _mean([r["quality"] for r in rs]))
        print(line)
    for s in starts:
        rs = [r for r in records if _start_key(r) == s]
        fails = sorted({r["plant"] for r in rs if r.get("error")})
        if fails:
            hits = sum(bool(r.get("hit")) for r in rs)
            print(f"ALL incl. untunable as misses, start {s}: {hits}/{len(rs)} "
                  f"{100 * hits / len(rs):.1f} % (untunable: {', '.join(fails)})")
    print("\nworst plants (lowest hit rate, then highest mean F/F_opt), both starts together:")
    per_plant = {}
    for r in ok:
        per_plant.setdefault(r["plant"], []).append(r)
    ranked = sorted(per_plant.items(), key=lambda kv: (_mean([r["hit"] for r in kv[1]]),
                                                       -_mean([r["quality"] for r in kv[1]])))
    for name, rs in ranked[:6]:
        print(f"  {name:11s} hits {sum(r['hit'] for r in rs)}/{len(rs)}, mean F/F_opt "
              f"{_mean([r['quality'] for r in rs]):.3f}, worst {max(r['quality'] for r in rs):.3f}"
              f"  {rs[0]['spec']}")
    walls = [r["wall_s"] for r in ok]
    if walls:
        print(f"\n{len(ok)} tunes ({len(bad)} failed), wall per tune mean {_mean(walls):.1f} s, "
              f"max {max(walls):.1f} s, total {sum(walls) / 60:.1f} min")
    return summary


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--family-seed", type=int, default=2026)
    ap.add_argument("--size", type=int, default=48)
    ap.add_argument("--half", choices=("fit", "test"), default="test")
    ap.add_argument("--seeds", type=int, default=5, help="LFSR seeds 1..N (default 5)")
    ap.add_argument("--slow-s", type=float, default=30.0)
    ap.add_argument("--slow-seeds", type=int, default=3)
    ap.add_argument("--starts", nargs="+", default=["0,0,0", "15,15,15"])
    ap.add_argument("--kinds", default=None, help="comma-separated kinds to run (default all)")
    ap.add_argument("--skip-kinds", default="", help="comma-separated kinds to leave out")
    ap.add_argument("--plants", default=None, help="comma-separated plant names to run")
    ap.add_argument("--timeout", type=float, default=1200.0, help="per tune (s)")
    ap.add_argument("--pythonpath", default=None)
    ap.add_argument("--save", default=None)
    ap.add_argument("--load", nargs="+", default=None)
    args = ap.parse_args(argv)
    if args.load:
        records = []
        for f in args.load:
            records += json.loads(Path(f).read_text())
        report(records)
        return 0
    fam = [p for p in plant_family(seed=args.family_seed, size=args.size) if p.half == args.half]
    if args.kinds:
        fam = [p for p in fam if p.kind in args.kinds.split(",")]
    fam = [p for p in fam if p.kind not in args.skip_kinds.split(",")]
    if args.plants:
        fam = [p for p in fam if p.name in args.plants.split(",")]
    starts = [tuple(int(c) for c in s.split(",")) for s in args.starts]
    env = dict(os.environ)
    if args.pythonpath:
        env["PYTHONPATH"] = os.pathsep.join(
            [args.pythonpath] + ([env["PYTHONPATH"]] if env.get("PYTHONPATH") else []))
    print(f"family seed {args.family_seed} size {args.size}, {args.half} half: {len(fam)} plants, "
          f"seeds 1..{args.seeds}, starts {' '.join(args.starts)}", flush=True)
    t0 = time.perf_counter()
    records = measure(fam, args.seeds, starts, exe=_swarmpid(), env=env, slow_s=args.slow_s,
                      slow_seeds=args.slow_seeds, timeout=args.timeout, log=sys.stderr)
    if args.save:
        Path(args.save).write_text(json.dumps(records, indent=1))
    print(f"run took {(time.perf_counter() - t0) / 60:.1f} min\n")
    report(records)
    return 0


if __name__ == "__main__":
    sys.exit(main())
