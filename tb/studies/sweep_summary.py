"""The sweep's aggregation: one row per configuration over its seeds, and the terminal tables."""

import numpy as np

from hdl.pso_tuner import PsoTunerModel
from tb.studies.fitness_modes import physical_gains
from tb.studies.sweep_tasks import cached_evaluator
from tb.studies.tuner_runs import tuner_kwargs

__all__ = ["summarise", "summary_text"]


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
    groups = {}
    for r in rows:
        key = (r["plant"], r["bits"], r["preset"], r["particles"], r["iterations"],
               r["memo_bits"])
        groups.setdefault(key, []).append(r)
    out = _unrun_rows(study, optima, planned)
    for key, rs in groups.items():
        out.append(_configuration_row(study, key, rs, optima[key[:2]], cfg.controller))
    order = {p: i for i, p in enumerate(cfg.plants)}
    out.sort(key=lambda r: (order.get(r["plant"], 0), r["bits"], r["preset"], r["particles"],
                            r["iterations"], r["memo_bits"]))
    return out


def summary_text(result):
    """Short per-study tables for the terminal."""
    lines = []
    for study, rows in result["summary"].items():
        lines.append(f"== {study}")
        if study == "convergence":
            for plant in dict.fromkeys(r["plant"] for r in rows):
                rs = [r for r in rows if r["plant"] == plant]
                lines.append(f"  {plant}: seed {rs[0]['seed']}, {len(rs)} iterations, best "
                             f"fitness {rs[0]['gbest_fitness']} -> {rs[-1]['gbest_fitness']}, "
                             f"swarm spread {rs[0]['swarm_spread_codes']:.2f} -> "
                             f"{rs[-1]['swarm_spread_codes']:.2f} codes")
            continue
        lines.append(f"  {'plant':10} {'bits':>4} {'preset':>10} {'P':>3} {'I':>3} {'memo':>4} "
                     f"{'hit':>5} "
                     f"{'F/Fopt50':>8} {'F/Fopt95':>8} {'distinct':>8} {'actual':>7} "
                     f"{'nominal':>7} {'conv.it':>7} {'F_opt':>6}")
        for r in rows:
            if r["optimum_fitness"] is None:
                lines.append(f"  {r['plant'][:10]:10} {r['bits']:>4} {r['preset']:>10} "
                             f"{r['particles']:>3} {r['iterations']:>3} {r['memo_bits']:>4}  "
                             f"{r['optimum_method']}")
                continue
            lines.append(f"  {r['plant'][:10]:10} {r['bits']:>4} {r['preset']:>10} "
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
