"""Is the chip's fitness optimum a good loop? Objectives scored by an independent check (issue 20).

For each plant the fitness of every 4-bit code triple is computed from the replica step
experiment's two 1-bit streams (:meth:`tb.bridge.evaluation.Evaluator.bit_table`), and every
code triple is also scored by the independent small-signal check
(:func:`tb.studies.linear_check.grid_check`: python-control's view of the linearised loop, no
rails, 10 windows long). An objective is a way of turning the streams into ``F``; its F-optimal
set is every code with the lowest ``F`` (a tuner that hits the optimum may return any of them),
and a plant passes a goal only when the whole set does:

* ``iae<=1.10``: the set's largest IAE in the chip's own step experiment (replica, rails and
  all, over the window) is within 1.10x of the grid's smallest; beside it the same ratio of the
  small-signal IAE (10 windows), against the grid's best stable code and against its best code
  with ``Ms <= 1.6``;
* ``step``: the chip's own step experiment (replica, rails and all) of every code in the set
  settles to 2 % inside the window with at most 10 % overshoot;
* ``ss-os<=15``: small-signal overshoot at most 15 %;
* ``Ms<=1.6``: peak sensitivity at most 1.6.

Objectives (:data:`OBJECTIVES`; ``b`` = error weight as a left shift, the accumulator's
``beta_shift``):

``paper``
    ``F = err + ovs`` over the window (today's chip).
``b<k>``
    ``F = (err << k) + ovs``: the error term weighted up (already in the RTL: ``beta_shift``).
``late<k>``
    error ticks in the window's 2nd half count twice, in its last quarter 4x (shift
    weights, a tick counter compare in the accumulator), with ``b = k``.
``small<k>``, ``tiny<k>``
    a second step experiment of 1/5 (``tiny``: 1/20) the amplitude, to stay off the rails,
    added: ``F = F_large + F_small`` with ``b = k`` in both (two experiments per candidate;
    the sensors keep the large step's full scale);
``small-late<k>``, ``tiny-late<k>``
    both: the late weights in both experiments.
``small<k>-x<g>``, ``small-late<k>-x<g>``
    a third experiment: the small step with the error's gain at the PID block's input times ``g`` (2-4)
    (``Evaluator(stress_gain=g)``): a code without gain margin rings or diverges there.

Protocol: an objective is chosen on the FIT half of the plant family
(:func:`analog_models.plant_family.plant_family`, seed 2026, size 48) and reported on the TEST
half, the three presets and Gaing's AVR (``tf:10;0.0004,0.0454,0.555,1.51,1``, ranges
Kp <= 1.5, Ki <= 1, Kd <= 1) beside it.

Per plant ~10 s (3 step-experiment tables and the linear grid); cached in ``--cache``
(default ``swarmpid_objective.npz`` in the system temporary directory).

Run: ``.venv/bin/python benchmarks/bench_objective.py [--objectives paper,b1,...]``.
"""

import argparse
from dataclasses import replace
import os
import platform
import sys
import tempfile
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

import numpy as np  # noqa: E402

from analog_models.plant_family import plant_family  # noqa: E402
from hdl.exhaustive_search import all_codes  # noqa: E402
from tb.bridge.evaluation import Evaluator  # noqa: E402
from tb.studies.fitness_modes import make_evaluator  # noqa: E402
from hdl.fitness_accumulator import weighted_error_count, window_fitness  # noqa: E402
from tb.studies.baselines import compute_baselines  # noqa: E402
from tb.studies.linear_check import grid_check, linear_check  # noqa: E402
from tb.studies.objectives import (SMALL_STEPS, experiments_of, objective_names,  # noqa: E402
                                   parse_objective)

CHANNELS = ("motor", "thermal", "gyro")
AVR = "tf:10;0.0004,0.0454,0.555,1.51,1"
AVR_RANGES = dict(kp_max=1.5, ki_max=1.0, kd_max=1.0)
FAMILY = dict(seed=2026, size=48)
FITNESS_BITS = 16
GRID_KEYS = ("stable", "iae", "overshoot_pct", "settling_time_s", "ms", "load_iae",
             "steady_state_error")


def _evaluator(name):
    if name in CHANNELS:
        return Evaluator(name)
    if name == AVR:
        return make_evaluator(name, **AVR_RANGES)
    return make_evaluator(name)


def _small(ev, frac):
    ch = ev.channel
    small = replace(ch, v_final=ch.v_initial + frac * (ch.v_final - ch.v_initial))
    sm = Evaluator(small, window_ticks=ev.window_ticks)
    # the sensors keep the large step's full scale: counts comparable across the two
    sm.err_sensor, sm.ovs_sensor = ev.err_sensor, ev.ovs_sensor
    return sm


def _replica_metrics(ev, chunk=512):
    """IAE, overshoot and settling time of the chip's own step experiment, every code."""
    out = {"iae": [], "overshoot": [], "settling_time": []}
    codes = all_codes(4)
    for lo in range(0, len(codes), chunk):
        res = ev.step_response(codes[lo:lo + chunk])
        m = res.metrics(y_final=ev.channel.v_final, y_initial=ev.channel.v_initial)
        for k in out:
            out[k].append(np.asarray(m[k], dtype=float).reshape(-1))
    return {k: np.concatenate(v) for k, v in out.items()}


def _stressed(ev, frac, gain):
    """The small step's experiment at ``gain`` times the block's input gain (the stress
    experiment of ``<small>-x<g>`` objectives), with the large step's sensors."""
    st = replace(_small(ev, frac), loop_gain=gain)
    st.err_sensor, st.ovs_sensor = ev.err_sensor, ev.ovs_sensor
    return st


def plant_data(name, cache, stress=()):
    """Bit tables (large and small step; the small step stressed at each gain of ``stress``),
    replica step metrics and the linear grid of one plant (cached)."""
    key = name.replace(";", "|")
    d = {k.split("/", 1)[1]: v for k, v in cache.items() if k.startswith(key + "/")}
    ev = _evaluator(name)
    if "err" not in d:
        err, ovs = ev.bit_table()
        serr, sovs = _small(ev, SMALL_STEPS["small"]).bit_table()
        g = grid_check(ev, all_codes(4))
        d.update({"err": err, "ovs": ovs, "serr": serr, "sovs": sovs,
                  **{f"g_{k}": np.asarray(g[k]) for k in GRID_KEYS}})
    if "terr" not in d:
        d["terr"], d["tovs"] = _small(ev, SMALL_STEPS["tiny"]).bit_table()
    if "r_iae" not in d:
        d.update({f"r_{k}": v for k, v in _replica_metrics(ev).items()})
    for g in stress:
        if f"x{g:g}err" not in d:
            d[f"x{g:g}err"], d[f"x{g:g}ovs"] = _stressed(ev, SMALL_STEPS["small"], g).bit_table()
    for k, v in d.items():
        cache[f"{key}/{k}"] = v
    return d


def objective(name, d):
    """F of every code under objective ``name`` (int64 array, table order), from the cached
    bit tables, as :class:`~tb.bridge.evaluation.Evaluator` forms it (the tests check that
    the two agree)."""
    o = parse_objective(name)

    def window_f(err, ovs):
        return window_fitness(weighted_error_count(err, o["late_weights"]),
                              ovs.sum(1, dtype=np.int64), beta_shift=o["beta_shift"],
                              fitness_bits=FITNESS_BITS).astype(np.int64)
    f = window_f(d["err"], d["ovs"])
    if o["small_step"] is None:
        return f
    second = ("serr", "sovs") if o["small_step"] == SMALL_STEPS["small"] else ("terr", "tovs")
    f = f + window_f(d[second[0]], d[second[1]])
    if "stress_gain" in o:
        if o["small_step"] != SMALL_STEPS["small"]:
            raise ValueError(f"{name}: the benchmark has stress tables of the small step only")
        g = f"{o['stress_gain']:g}"
        f = f + window_f(d[f"x{g}err"], d[f"x{g}ovs"])
    return np.minimum(f, (1 << FITNESS_BITS) - 1)


OBJECTIVES = objective_names()
GOALS = ("iae", "step", "ss_os", "ms")


def select(objs, data, fit):
    """The objective chosen on the FIT half: the largest sum of the four goals' pass
    fractions; ties to fewer experiments per candidate, then to the list order (simpler)."""
    def key(o):
        rows = [score(o, data[s]) for s in fit]
        total = sum(sum(r[g] for r in rows) / len(rows) for g in GOALS)
        return (-round(total, 9), experiments_of(o), objs.index(o))
    return min(objs, key=key)


def score(name, d):
    """Goal flags and figures of the F-optimal set of one objective on one plant."""
    f = objective(name, d)
    opt = np.nonzero(f == f.min())[0]
    stable = d["g_stable"].astype(bool)
    # the chip's own step (rails and all): the IAE the first row is about
    r_iae = np.where(np.isfinite(d["r_iae"]), d["r_iae"], np.inf)
    ratio = float(r_iae[opt].max() / r_iae.min())
    # small-signal IAE over 10 windows, against the grid's best stable code and its best
    # robust one (Ms <= 1.6: the usual constraint of IAE-optimal PID design)
    lin = np.where(stable, d["g_iae"], np.inf)
    robust = np.where(stable & (d["g_ms"] <= 1.6), d["g_iae"], np.inf)
    os_ = d["g_overshoot_pct"][opt]
    ms = d["g_ms"][opt]
    step_ok = np.isfinite(d["r_settling_time"][opt]) & (d["r_overshoot"][opt] <= 10.0)
    return {"n_opt": len(opt), "iae_ratio": ratio, "iae": ratio <= 1.10,
            "lin_ratio": float(lin[opt].max() / lin.min()),
            "robust_ratio": float(lin[opt].max() / robust.min()) if np.isfinite(
                robust.min()) else np.inf,
            "step": bool(np.all(step_ok)),
            "ss_os": bool(np.all(stable[opt]) and np.nanmax(os_) <= 15.0),
            "ms": bool(np.all(stable[opt]) and ms.max() <= 1.6),
            "os_max": float(np.nanmax(os_)) if np.all(stable[opt]) else np.inf,
            "ms_max": float(ms.max())}


def _line(label, rows):
    n = len(rows)
    frac = {k: sum(r[k] for r in rows) / n for k in GOALS}
    med = {k: np.median([r[k] for r in rows]) for k in ("iae_ratio", "lin_ratio",
                                                         "robust_ratio")}
    return (f"  {label:8} n={n:2}  iae<=1.10 {frac['iae']:.2f}  step {frac['step']:.2f}  "
            f"ss-os<=15 {frac['ss_os']:.2f}  Ms<=1.6 {frac['ms']:.2f}  median IAE ratio "
            f"{med['iae_ratio']:.3f} (small-signal {med['lin_ratio']:.2f}, vs robust "
            f"{med['robust_ratio']:.2f})")


def _plant_line(label, r):
    return (f"      {label:10} n_opt {r['n_opt']:3} IAE x{r['iae_ratio']:.3f} (small-signal "
            f"x{r['lin_ratio']:.2f}, robust x{r['robust_ratio']:.2f}) os {r['os_max']:.1f} % "
            f"Ms {r['ms_max']:.2f} step {'ok' if r['step'] else 'NO'}")


#: The preset scenarios the issue names for settling growth under plant changes.
PLANT_CHANGES = {"motor": "flywheel", "gyro": "payload", "thermal": "cold"}


def preset_details(name, objective_name, d):
    """The chip's optimum under an objective on a preset (or the AVR), in a control
    engineer's terms: replica step, small-signal check, load step against SIMC snapped to the
    chip's codes, and the step under the preset's plant change (one line each)."""
    f = objective(objective_name, d)
    opt = np.nonzero(f == f.min())[0]
    codes = [tuple(int(c) for c in all_codes(4)[i]) for i in opt]
    ev = _evaluator(name)
    rep = [ev.metrics(c) for c in codes]
    lin = [linear_check(ev, c) for c in codes]
    # an unstable small-signal loop (overshoot None) is the worst
    worst = max(range(len(codes)), key=lambda i: np.inf if lin[i]["overshoot_pct"] is None
                else lin[i]["overshoot_pct"])
    c, m, chk = codes[worst], rep[worst], lin[worst]
    st = chk["settling_time_s"]
    out = [f"    {objective_name:12} {name if name != AVR else 'AVR':8} F-opt {c} (worst of "
           f"{len(codes)} by small-signal overshoot): step os {m['overshoot']:.2f} % settle "
           f"{m['settling_time'] * 1e3:.4g} ms | small-signal os {chk['overshoot_pct']:.1f} % "
           f"settle {'never' if st is None else f'{st * 1e3:.4g} ms'} Ms {chk['ms']:.2f} "
           f"PM {chk['phase_margin_deg']:.0f} deg"]
    if name in CHANNELS:
        simc = compute_baselines(ev, ("simc",))[0]
        if simc.codes is not None:
            ls = linear_check(ev, simc.codes)["load_iae"]
            out.append(f"      load IAE {chk['load_iae']:.4g} vs SIMC snapped {simc.codes} "
                       f"{ls:.4g}: x{chk['load_iae'] / ls:.2f}")
        sc = PLANT_CHANGES[name]
        ms = Evaluator(name, scenario=sc).metrics(c)
        out.append(f"      under '{sc}': step os {ms['overshoot']:.2f} % settle "
                   f"{ms['settling_time'] * 1e3:.4g} ms (x{ms['settling_time'] / m['settling_time']:.2f}"
                   f" of nominal)")
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--objectives", default=",".join(OBJECTIVES))
    ap.add_argument("--cache", default=os.path.join(tempfile.gettempdir(),
                                                    "swarmpid_objective.npz"))
    ap.add_argument("--per-plant", action="store_true", help="one line per plant")
    ap.add_argument("--details", default="",
                    help="comma-separated objectives whose preset/AVR optima are detailed")
    ap.add_argument("--summary", action="store_true",
                    help="only the half lines of every objective (no preset lines)")
    args = ap.parse_args(argv)
    objs = [o for o in args.objectives.split(",") if o]
    stress = set()
    for o in objs:
        try:
            st = parse_objective(o)
        except ValueError as exc:
            ap.error(str(exc))
        if "stress_gain" in st:
            if st["small_step"] != SMALL_STEPS["small"]:
                ap.error(f"{o}: stress objectives of the small step only (small<k>-x<g>)")
            stress.add(st["stress_gain"])
    family = plant_family(**FAMILY)
    print(f"python {platform.python_version()}, numpy {np.__version__}; 4-bit codes; family "
          f"seed {FAMILY['seed']} size {FAMILY['size']}; small steps {SMALL_STEPS}")
    cache = {}
    if os.path.exists(args.cache):
        with np.load(args.cache) as z:
            cache = {k: z[k] for k in z.files}
    n_before = len(cache)
    data, skipped = {}, []
    names = list(CHANNELS) + [AVR] + [p.spec for p in family]
    for i, name in enumerate(names):
        t0 = time.perf_counter()
        try:
            data[name] = plant_data(name, cache, sorted(stress))
        except ValueError as exc:
            skipped.append(name)
            print(f"  skipped {name}: {str(exc).splitlines()[0][:80]}", file=sys.stderr)
            continue
        print(f"  [{i + 1}/{len(names)}] {name[:50]} {time.perf_counter() - t0:.1f} s",
              file=sys.stderr)
    if len(cache) != n_before:
        tmp = args.cache + ".tmp.npz"
        np.savez_compressed(tmp, **cache)
        os.replace(tmp, args.cache)
    halves = {h: [p.spec for p in family if p.half == h and p.spec in data]
              for h in ("fit", "test")}
    kinds = {p.spec: p.name for p in family}
    print(f"FIT {len(halves['fit'])} plants, TEST {len(halves['test'])}; skipped "
          f"{len(skipped)}")
    chosen = select(objs, data, halves["fit"])
    print(f"chosen on the FIT half: {chosen} (largest sum of the goals' pass fractions)")
    for o in objs:
        print(f"objective {o}" + (" (chosen)" if o == chosen else "") + ":")
        for h in ("fit", "test"):
            rows = [score(o, data[s]) for s in halves[h]]
            print(_line(h.upper(), rows))
            if args.per_plant:
                for s, r in zip(halves[h], rows):
                    print(_plant_line(kinds[s], r))
        if not args.summary:
            for s in list(CHANNELS) + [AVR]:
                print(_plant_line(s if s != AVR else "AVR", score(o, data[s])))
    for o in [x for x in args.details.split(",") if x]:
        print(f"details of {o}:")
        for s in list(CHANNELS) + [AVR]:
            print("\n".join(preset_details(s, o, data[s])))


if __name__ == "__main__":
    main()
