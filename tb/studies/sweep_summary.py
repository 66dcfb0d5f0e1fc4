"""The sweep's aggregation: one row per configuration over its seeds, and the terminal tables."""

import numpy as np

from analog_models.plant_family import HALVES, KINDS
from hdl.pso_tuner import PsoTunerModel
from tb.studies.fitness_modes import physical_gains
from tb.studies.sweep_tasks import cached_evaluator
from tb.studies.tuner_runs import tuner_kwargs

__all__ = ["summarise", "summary_text", "label_family_runs", "family_kinds"]


def _pct(values, q):
    return float(np.percentile(np.asarray(values, dtype=float), q)) if len(values) else \
        float("nan")


def _optimum_metrics(plant, bits, codes, controller="circuit"):
    ev = cached_evaluator(plant, bits, controller)
    m = ev.metrics(codes)
    kp, ki, kd = physical_gains(ev, codes)
    return {"opt_kp": kp, "opt_ki": ki, "opt_kd": kd, "opt_overshoot_pct": m["overshoot"],
            "opt_settling_time_s": m["settling_time"], "opt_iae": m["iae"]}


def _codes_text(codes):
    return "/".join(str(c) for c in codes)


def _convergence_summary(study, rows, cfg):
    """Per plant and iteration: the global best and the swarm's spread."""
    out = []
    for plant in cfg.plants:
        rs = [r for r in rows if r["plant"] == plant]
        its = sorted({r["iteration"] for r in rs})
        for it in its:
            sel = [r for r in rs if r["iteration"] == it]
            spread = np.mean([np.std([r[k] for r in sel]) for k in ("kp", "ki", "kd")])
            out.append({"study": study, "plant": plant, "seed": sel[0]["seed"],
                        "iteration": it, "gbest_fitness": sel[0]["gbest_fitness"],
                        "gbest_codes": f"{sel[0]['gbest_kp']}/{sel[0]['gbest_ki']}/"
                                       f"{sel[0]['gbest_kd']}",
                        "swarm_spread_codes": float(spread),
                        "evaluated": sum(r["evaluated"] for r in sel)})
    return out


def _unrun_rows(study, optima, planned):
    """A row of NaNs for each configuration whose (plant, bits) has no optimum (not run)."""
    out = []
    nan = float("nan")
    for plant, b, preset, p, it, seeds, over in planned:
        opt = optima[(plant, b)]
        if opt["codes"] is not None:
            continue
        cfg_kw = PsoTunerModel(**tuner_kwargs(preset, b, 1, particles=p, iterations=it,
                                              **dict(over))).config
        out.append({"study": study, "plant": plant, "bits": b, "preset": preset,
                    "particles": cfg_kw.particles, "iterations": cfg_kw.iterations,
                    "memo_bits": cfg_kw.memo_bits, "seeds": 0,
                    "hit_rate": nan, "quality_median": nan, "quality_p95": nan,
                    "fitness_median": nan, "evals_nominal_median": nan,
                    "evals_actual_median": nan, "evals_actual_max": nan,
                    "memo_hits_median": nan, "evals_distinct_median": nan,
                    "evals_to_best_median": nan, "convergence_iteration_median": nan,
                    "iterations_run_median": nan, "optimum_fitness": None,
                    "optimum_codes": "", "optimum_method": opt["method"],
                    "grid_codes": (1 << b) ** 3})
    return out


def _configuration_row(study, key, rs, opt, controller):
    """One configuration's row over its seeds' runs ``rs``."""
    plant, bits, preset, p, it, memo = key
    row = {"study": study, "plant": plant, "bits": bits, "preset": preset, "particles": p,
           "iterations": it, "memo_bits": memo, "seeds": len(rs),
           "hit_rate": float(np.mean([r["hit"] for r in rs])),
           "quality_median": _pct([r["quality"] for r in rs], 50),
           "quality_p95": _pct([r["quality"] for r in rs], 95),
           "fitness_median": _pct([r["fitness"] for r in rs], 50),
           "evals_nominal_median": _pct([r["evals_nominal"] for r in rs], 50),
           "evals_actual_median": _pct([r["evals_actual"] for r in rs], 50),
           "evals_actual_max": int(max(r["evals_actual"] for r in rs)),
           "memo_hits_median": _pct([r["memo_hits"] for r in rs], 50),
           "evals_distinct_median": _pct([r["evals_distinct"] for r in rs], 50),
           "evals_to_best_median": _pct([r["evals_to_best"] for r in rs], 50),
           "convergence_iteration_median": _pct([r["convergence_iteration"] for r in rs],
                                                50),
           "iterations_run_median": _pct([r["iterations_run"] for r in rs], 50),
           "optimum_fitness": opt["fitness"], "optimum_codes": _codes_text(opt["codes"]),
           "optimum_method": opt["method"], "grid_codes": (1 << bits) ** 3}
    if study == "bits":
        row.update(_optimum_metrics(plant, bits, opt["codes"], controller))
        row.update(n_optimal=opt.get("n_optimal"), ties_iae_min=opt.get("ties_iae_min"),
                   ties_iae_max=opt.get("ties_iae_max"),
                   ties_best_iae_codes=_codes_text(opt.get("ties_best_iae_codes", ())),
                   ties_best_overshoot_pct=opt.get("ties_best_overshoot_pct"),
                   ties_best_settling_time_s=opt.get("ties_best_settling_time_s"))
    return row


def summarise(study, rows, optima, cfg, planned=()):
    """One row per configuration: hit rate, F/F_opt median and 95th percentile, evaluations.

    Parameters
    ----------
    study : str
    rows : list of dict
        The study's run rows (:func:`tb.studies.sweep_tasks.runs_task`).
    optima : dict
        ``{(plant, bits): optimum}`` of :func:`tb.studies.sweep.run_sweep`.
    cfg : SweepConfig
    planned : sequence of tuple
        The study's configurations (:func:`tb.studies.sweep.plan`): one that could not run
        -- circuit not realisable -- gets a row of NaNs.

    Returns
    -------
    list of dict
        For ``convergence``: one row per plant and iteration.
    """
    if study == "convergence":
        return _convergence_summary(study, rows, cfg)
    if study == "family":
        return _family_summary(rows, optima, cfg)
    groups = {}
    for r in rows:
        key = (r["plant"], r["bits"], r["preset"], r["particles"], r["iterations"],
               r["memo_bits"])
        groups.setdefault(key, []).append(r)
    out = _unrun_rows(study, optima, planned)
    for key, rs in groups.items():
        out.append(_configuration_row(study, key, rs, optima[key[:2]], cfg.model))
    order = {p: i for i, p in enumerate(cfg.plants)}
    out.sort(key=lambda r: (order.get(r["plant"], 0), r["bits"], r["preset"], r["particles"],
                            r["iterations"], r["memo_bits"]))
    return out


# --------------------------------------------------------------------------- family study
def label_family_runs(rows, cfg):
    """The family study's run rows with the member's name as ``plant`` and its ``kind``,
    ``half``, ``spec`` and the start codes ``init`` beside it (the tasks know only the spec)."""
    by_spec = {p.spec: p for p in cfg.family}
    out = []
    for r in rows:
        p = by_spec[r["plant"]]
        rest = {k: v for k, v in r.items() if k not in ("study", "plant")}
        out.append({"study": r["study"], "plant": p.name, "kind": p.kind, "half": p.half,
                    "spec": p.spec, "init": _codes_text(cfg.init_codes), **rest})
    return out


def _family_summary(rows, optima, cfg):
    """One row per (family plant, preset): hits over the seeds, F/F_opt, experiments; a
    plant whose circuit cannot be built gets ``status`` "not realisable: ..." and NaNs."""
    nan = float("nan")
    out = []
    for p in cfg.family:
        opt = optima[(p.spec, 4)]
        for preset in cfg.presets:
            rs = [r for r in rows if r["plant"] == p.name and r["preset"] == preset]
            q = [r["quality"] for r in rs]
            row = {"study": "family", "plant": p.name, "kind": p.kind, "half": p.half,
                   "spec": p.spec, "preset": preset, "init": _codes_text(cfg.init_codes),
                   "seeds": len(rs), "hits": int(sum(r["hit"] for r in rs)),
                   "hit_rate": float(np.mean([r["hit"] for r in rs])) if rs else nan,
                   "quality_median": _pct(q, 50), "quality_p95": _pct(q, 95),
                   "quality_max": float(max(q)) if q else nan,
                   "fitness_median": _pct([r["fitness"] for r in rs], 50),
                   "evals_actual_median": _pct([r["evals_actual"] for r in rs], 50),
                   "evals_actual_max": int(max(r["evals_actual"] for r in rs)) if rs else nan,
                   "evals_distinct_median": _pct([r["evals_distinct"] for r in rs], 50),
                   "optimum_fitness": opt["fitness"],
                   "optimum_codes": "" if opt["codes"] is None else _codes_text(opt["codes"]),
                   "n_optimal": opt["n_optimal"],
                   "status": "ok" if opt["codes"] is not None else opt["method"]}
            out.append(row)
    return out


def _kind_row(preset, half, kind, plants, runs, seeds):
    ok = [p for p in plants if p["status"] == "ok"]
    hits = sum(r["hit"] for r in runs)
    q = [r["quality"] for r in runs]
    unreal = len(plants) - len(ok)
    nan = float("nan")
    return {"preset": preset, "half": half, "kind": kind, "plants": len(plants),
            "unrealisable": unreal, "runs": len(runs), "hits": int(hits),
            "hit_rate": hits / len(runs) if runs else nan,
            # an unrealisable plant counted as `seeds` misses
            "hit_rate_all_plants": hits / (len(runs) + unreal * seeds)
            if runs or unreal else nan,
            "quality_mean": float(np.mean(q)) if q else nan,
            "quality_median": _pct(q, 50), "quality_p95": _pct(q, 95),
            "evals_actual_median": _pct([r["evals_actual"] for r in runs], 50)}


def family_kinds(summary_rows, run_rows, cfg):
    """The family study per preset, half and kind (and ``ALL`` kinds; half ``all`` when both
    halves ran): plants, unrealisable plants, runs, hits, hit rate over the (plant, seed)
    runs of the realisable plants (and with each unrealisable plant as ``seeds`` misses),
    F/F_opt mean / median / 95th percentile, median plant experiments."""
    halves = [h for h in HALVES if any(p.half == h for p in cfg.family)]
    groups = [(h, (h,)) for h in halves] + ([("all", tuple(halves))] if len(halves) > 1
                                            else [])
    out = []
    for preset in cfg.presets:
        for label, hs in groups:
            kinds = [k for k in KINDS if any(p.kind == k and p.half in hs for p in cfg.family)]
            for kind in kinds + ["ALL"]:
                def chosen(r):
                    return (r["preset"] == preset and r["half"] in hs and
                            (kind == "ALL" or r["kind"] == kind))
                out.append(_kind_row(preset, label, kind,
                                     [r for r in summary_rows if chosen(r)],
                                     [r for r in run_rows if chosen(r)], cfg.seeds))
    return out


def _family_text(result):
    """The family study's terminal table: per (plant, preset), per kind, overall."""
    rows, kinds = result["summary"]["family"], result.get("family_kinds", [])
    fc = result.get("family_config")
    lines = [] if fc is None else [
        f"  family seed {fc['seed']} size {fc['size']}, "
        f"{'both halves' if fc['half'] == 'both' else fc['half'] + ' half'}: {fc['plants']} "
        f"plants; presets {', '.join(fc['presets'])}; {fc['seeds']} seed(s) from init "
        f"{_codes_text(fc['init'])}; replica fitness, 4 bits, hit = the exhaustive optimum"]
    pw = max([11] + [len(r["plant"]) for r in rows])       # plant names are never cut
    lines += [f"  {'plant':{pw}} {'kind':7} {'half':4} {'preset':>10} {'hits':>5} "
             f"{'F/Fopt50':>8} {'F/Fopt95':>8} {'F/Fmax':>7} {'exps50':>6} {'F_opt':>5}"]
    for r in rows:
        head = f"  {r['plant']:{pw}} {r['kind']:7} {r['half']:4} {r['preset']:>10} "
        if r["status"] != "ok":
            lines.append(head + r["status"])
            continue
        lines.append(head + f"{r['hits']:>2}/{r['seeds']:<2} {r['quality_median']:>8.3f} "
                            f"{r['quality_p95']:>8.3f} {r['quality_max']:>7.3f} "
                            f"{r['evals_actual_median']:>6.0f} {r['optimum_fitness']:>5}")
    lines.append(f"  -- per kind (hit rate over (plant, seed) runs; n/r = circuit not "
                 f"realisable)")
    lines.append(f"  {'preset':>10} {'half':4} {'kind':7} {'plants':>6} {'n/r':>3} "
                 f"{'hits':>9} {'hit %':>6} {'F/Fopt mean':>11} {'F/Fopt95':>8} {'exps50':>6}")
    for k in kinds:
        lines.append(f"  {k['preset']:>10} {k['half']:4} {k['kind']:7} {k['plants']:>6} "
                     f"{k['unrealisable']:>3} {k['hits']:>4}/{k['runs']:<4} "
                     f"{100 * k['hit_rate']:>6.1f} {k['quality_mean']:>11.3f} "
                     f"{k['quality_p95']:>8.3f} {k['evals_actual_median']:>6.0f}")
    top = "all" if any(k["half"] == "all" for k in kinds) else None
    for k in kinds:
        if k["kind"] == "ALL" and (top is None or k["half"] == top):
            extra = (f" ({100 * k['hit_rate_all_plants']:.1f} % with the {k['unrealisable']} "
                     f"unrealisable plant(s) as misses)" if k["unrealisable"] else "")
            lines.append(f"  overall {k['preset']}: {k['hits']}/{k['runs']} hits "
                         f"{100 * k['hit_rate']:.1f} %{extra}, mean F/F_opt "
                         f"{k['quality_mean']:.3f}")
    return lines


def summary_text(result):
    """Short per-study tables for the terminal."""
    lines = []
    for study, rows in result["summary"].items():
        lines.append(f"== {study}")
        if study == "family":
            lines += _family_text(result)
            continue
        if study == "convergence":
            for plant in dict.fromkeys(r["plant"] for r in rows):
                rs = [r for r in rows if r["plant"] == plant]
                lines.append(f"  {plant}: seed {rs[0]['seed']}, {len(rs)} iterations, best "
                             f"fitness {rs[0]['gbest_fitness']} -> {rs[-1]['gbest_fitness']}, "
                             f"swarm spread {rs[0]['swarm_spread_codes']:.2f} -> "
                             f"{rs[-1]['swarm_spread_codes']:.2f} codes")
            continue
        pw = max([10] + [len(r["plant"]) for r in rows])   # plant names are never cut
        lines.append(f"  {'plant':{pw}} {'bits':>4} {'preset':>10} {'P':>3} {'I':>3} {'memo':>4} "
                     f"{'hit':>5} "
                     f"{'F/Fopt50':>8} {'F/Fopt95':>8} {'distinct':>8} {'actual':>7} "
                     f"{'nominal':>7} {'conv.it':>7} {'F_opt':>6}")
        for r in rows:
            if r["optimum_fitness"] is None:
                lines.append(f"  {r['plant']:{pw}} {r['bits']:>4} {r['preset']:>10} "
                             f"{r['particles']:>3} {r['iterations']:>3} {r['memo_bits']:>4}  "
                             f"{r['optimum_method']}")
                continue
            lines.append(f"  {r['plant']:{pw}} {r['bits']:>4} {r['preset']:>10} "
                         f"{r['particles']:>3} {r['iterations']:>3} {r['memo_bits']:>4} "
                         f"{r['hit_rate']:>5.2f} "
                         f"{r['quality_median']:>8.3f} {r['quality_p95']:>8.3f} "
                         f"{r['evals_distinct_median']:>8.1f} {r['evals_actual_median']:>7.1f} "
                         f"{r['evals_nominal_median']:>7.1f} "
                         f"{r['convergence_iteration_median']:>7.1f} {r['optimum_fitness']:>6}"
                         + (f" LUT4 {r['lut4']}" if r.get("lut4") else "")
                         + (f" RAM40 {r['ram40']}" if r.get("ram40") is not None else "")
                         + (f" ({r['optimum_method']})" if r["optimum_method"] != "exhaustive"
                            else ""))
    return "\n".join(lines)
