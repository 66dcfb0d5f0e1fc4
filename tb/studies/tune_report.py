"""The record of one ``swarmpid tune``: JSON-safe values, step metrics, the text summary."""

import math

import numpy as np

__all__ = ["json_safe", "metrics_record", "result_text", "sensor_lines", "format_gains",
           "format_metrics", "format_linear", "step_warnings", "fitness_maximum"]


def json_safe(x):
    """Replace NaN/inf by None and numpy scalars by Python numbers, recursively."""
    if isinstance(x, dict):
        return {k: json_safe(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [json_safe(v) for v in x]
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, (float, np.floating)):
        x = float(x)
        return x if math.isfinite(x) else None
    if isinstance(x, np.bool_):
        return bool(x)
    return x


def metrics_record(m):
    """The record's step-response metrics (keys with units) of :meth:`Evaluator.metrics`.

    Parameters
    ----------
    m : dict
        ``overshoot``, ``rise_time``, ``settling_time``, ``iae``, ``peak_time``,
        ``final_error``.
    """
    return {"overshoot_pct": m["overshoot"], "rise_time_s": m["rise_time"],
            "settling_time_s": m["settling_time"], "iae": m["iae"],
            "peak_time_s": m["peak_time"], "final_error": m["final_error"]}


def step_warnings(m):
    """The warnings the chip's own step response (a :func:`metrics_record`) calls for: a
    result that never settles to 2 % inside the window (list of str, maybe empty)."""
    def finite(x):
        return x is not None and math.isfinite(x)
    if m is None or m["overshoot_pct"] is None or finite(m["settling_time_s"]):
        return []
    return ["the chip's step experiment never settles to 2 % inside the window (the fitness "
            "counts error to its last tick)"]


def fitness_maximum(r):
    """The largest fitness a record's objective can count, or ``None`` when the objective
    weighs ticks (then its own definition in tb/studies/objectives.py bounds it): for the
    paper's objective one ``|e|`` and one overshoot pulse per window tick, ``2 W``,
    saturated at the ``2**16 - 1`` of the 16-bit fitness."""
    obj = r.get("objective") or {"name": "paper"}
    if obj["name"] != "paper":
        return None
    return min(2 * r["window_ticks"], (1 << 16) - 1)


def _fitness_lines(r):
    top = fitness_maximum(r)
    bound = (f"at most {top} (a pulse on each stream in each of the {r['window_ticks']} "
             f"ticks)" if top is not None else "its maximum set by the objective's weights")
    if r.get("mode") == "online":
        bound += "; a live experiment whose guard timed out may answer 65535"
    return [
        f"  (fitness F: a count of pulses, no unit, over the {r['window_ticks']}-tick window; "
        f"lower is better; 0 = on the set point from the first tick, {bound}: |e| pulses, one "
        f"per tick at an error of a whole step, plus held-overshoot pulses, one per tick at a "
        f"quarter step)",
        "  (IAE: the integral of |error| over the step experiment, in V s; lower is better; "
        "the |e| pulses are the chip's count of it)",
    ]


def _quality_lines(r):
    """F / F_opt of the result whenever the full fitness table was computed."""
    if r.get("quality") is None or r.get("fitness_optimum") is None:
        return []
    n = 1 << (3 * r["gain_bits"])
    return [f"  F/F_opt {r['quality']:.3f}: the best of all {n} codes scores "
            f"{r['fitness_optimum']} (replica metric; 1.000 = an optimal code)"]


def _fmt_s(x):
    if x is None:
        return "never"
    if x == 0:
        return "0 s"
    for unit, f in (("s", 1.0), ("ms", 1e-3), ("us", 1e-6)):
        if abs(x) >= f:
            return f"{x / f:.3g} {unit}"
    return f"{x:.3g} s"


def format_metrics(m):
    if m is None:
        return "-"
    ov = m["overshoot_pct"]
    return (f"overshoot {ov:.2f} %, rise {_fmt_s(m['rise_time_s'])}, "
            f"settling {_fmt_s(m['settling_time_s'])}, IAE {m['iae']:.4g} V s"
            if ov is not None else "no step")


def format_gains(g):
    return f"Kp {g['kp']:.4g} V/V, Ki {g['ki']:.4g} 1/s, Kd {g['kd']:.4g} s"


def format_linear(c):
    """One line of a linear check (:func:`tb.studies.linear_check.linear_check`)."""
    if c is None:
        return "-"
    if not c["stable"]:
        return "small-signal loop UNSTABLE"
    st = c["settling_time_s"]
    settle = "never" if st is None else f"{_fmt_s(st)} ({st / c['window_s']:.2g} windows)"
    gm = "inf" if c["gain_margin"] is None else f"{c['gain_margin']:.3g}"
    pm = "-" if c["phase_margin_deg"] is None else f"{c['phase_margin_deg']:.0f} deg"
    return (f"overshoot {c['overshoot_pct']:.1f} %, settling {settle}, IAE {c['iae']:.4g} V s, "
            f"GM {gm}, PM {pm}, Ms {c['ms']:.2f}, load IAE {c['load_iae']:.3g} V s/V")


def _baseline_lines(r):
    lines = ["baselines (physical gains snapped to the chip's codes, same fitness):",
             f"  {'method':12} {'codes':>15} {'fitness':>7} {'F/F_opt':>7}  gains "
             f"of the rule -> step response"]
    pso_q = r.get("quality")
    lines.append(f"  {'pso':12} {str(tuple(r['codes'])):>15} "
                 f"{r['replica_fitness']!s:>7} "
                 f"{'' if pso_q is None else f'{pso_q:.3f}':>7}  {format_metrics(r['metrics'])}")
    for b in r["baselines"]:
        if b["gains"] is None:
            lines.append(f"  {b['method']:12} {'-':>15} {'-':>7} {'-':>7}  n/a: {b['note']}")
            continue
        clip = f" (clipped {','.join(b['clipped'])})" if b["clipped"] else ""
        q = "" if b["quality"] is None else f"{b['quality']:.3f}"
        lines.append(f"  {b['method']:12} {str(tuple(b['codes'])):>15} {b['fitness']:>7} "
                     f"{q:>7}  {format_gains(b['gains'])}{clip}")
        lines.append(f"  {'':12} {'':>15} {'':>7} {'':>7}  -> {format_metrics(b['metrics'])}")
        lines.append(f"  {'':12} {'':>15} {'':>7} {'':>7}  small-signal: "
                     f"{format_linear(b.get('linear'))}")
    return lines


def _live_line(lv):
    """One line: plant time and largest deviation of an online tune (and what it cost)."""
    c = lv["confirmation"]
    if c is None:
        conf = "no confirmation"
    else:
        pairs = ", ".join(f"{p['proposed_fitness']} vs {p['start_fitness']}"
                          + ("" if p["valid"] else " (timed out)") for p in c["pairs"])
        conf = (f"confirmation (result vs start) {pairs}: "
                f"{'installed' if c['install'] else 'kept the start codes'}")
    return (f"live loop: plant time {_fmt_s(lv['plant_time_s'])}, largest deviation "
            f"{lv['max_deviation_v'] * 1e3:.4g} mV from the set point "
            f"({100 * lv['max_deviation_rel']:.0f} % of the step); {lv['experiments']} "
            f"experiments, guard median {lv['guard_ticks']['median']:g} ticks, "
            f"{lv['timeouts']} timed out, {lv['stuck']} stuck; {conf}")


def sensor_lines(sensor):
    """What a record's ``sensor`` field put into the fitness experiment, as text lines (none
    for the averaged sensors)."""
    if not sensor or not (sensor["ripple"] or sensor["noise_rms"]):
        return []
    names = {"ChargePumpRipple": "the tachometer's pulse ripple",
             "SensorNoise": f"white noise {sensor['noise_rms'] * 1e3:g} mV rms "
                            f"(seed {sensor['noise_seed']})"}
    parts = [names[n] for n in sensor["effects"]]
    line = "  sensor in the experiment: " + (", ".join(parts) or "the averaged sensor")
    if sensor["ripple"] and "ChargePumpRipple" not in sensor["effects"]:
        line += " (this channel's sensor has no ripple model)"
    return [line]


def result_text(r):
    """Human-readable lines of a :func:`tb.studies.tuning.tune` record.

    Parameters
    ----------
    r : dict
        The record.

    Returns
    -------
    str
    """
    t = r["tuner"]
    lines = [
        f"plant {r['plant']}: {r['mode']} mode, preset {r['preset']} "
        f"(P={t['particles']}, I={t['iterations']}, skip_unmoved={t['skip_unmoved']}, "
        f"stall={t['stall_iterations']}, memo={t['memo_bits']} bits, "
        f"budget={t['eval_budget'] or 'none'}), engine {r['engine']}, seed {r['seed']}, "
        f"{r['gain_bits']}-bit codes",
        f"  window {_fmt_s(r['window_s'])} ({r['window_ticks']} ticks of "
        f"{_fmt_s(r['tick_s'])}); ranges Kp <= {r['ranges']['kp_max']:.4g}, "
        f"Ki <= {r['ranges']['ki_max']:.4g}, Kd <= {r['ranges']['kd_max']:.4g}",
    ]
    if r.get("notes"):
        lines.append(f"  {r['notes']}")
    e = r["evaluations"]
    obj = r.get("objective") or {"name": "paper", "experiments_per_evaluation": 1}
    per = obj["experiments_per_evaluation"]
    if obj["name"] != "paper":
        lines.append(f"  objective {obj['name']}: error weight << {obj['beta_shift']}"
                     + (", late ticks weighted 2x/4x" if obj["late_weights"] else "")
                     + (f", + a {obj['small_step']:g} x step experiment" if obj["small_step"]
                        else "")
                     + (f", + the same at {obj['stress_gain']:g}x the input gain (stress)"
                        if obj.get("stress_gain") else ""))
    if r.get("controller") == "saturating":
        lines.append("  PID model: the op-amp circuit with every stage on its rails "
                     "(saturating)")
    if r.get("parts") == "chip":
        lines.append("  parts: a chip's (poly resistors to 10 MOhm, switched-capacitor "
                     "resistors where longer time constants need them)")
    lines += sensor_lines(r.get("sensor"))
    lines += [
        f"best codes (kp, ki, kd) = {tuple(r['codes'])}: {format_gains(r['gains'])}",
        f"  fitness {r['fitness']}" + (f" (replica {r['replica_fitness']})"
                                       if r["mode"] != "replica" and r["replica_fitness"]
                                       is not None else "")
        + f", start {tuple(r['init_codes'])} fitness {r['init_fitness']}, "
          f"improved {'yes' if r['improved'] else 'no'}",
        *_quality_lines(r),
        *_fitness_lines(r),
        f"  step response: {format_metrics(r['metrics'])}",
        f"  small-signal check (linear, no rails): {format_linear(r['linear'])}",
        f"  evaluations: {e['nominal']} nominal, {e['actual']} "
        + (f"measured ({e['actual'] * per} plant experiments, {per} each), " if per > 1 else
           "plant experiments, ") +
        f"{e['memo_hits']} from the memo, {e['distinct']} distinct codes; best found at "
        f"evaluation {e['to_best']}, "
        f"iteration {r['convergence_iteration']} of {r['iterations_run']}"
        + (" (stopped early)" if r["stopped_early"] else ""),
    ]
    if "live" in r:
        lines.append(_live_line(r["live"]))
    if "exhaustive" in r:
        x = r["exhaustive"]
        lines.append(f"exhaustive optimum {tuple(x['codes'])} fitness {x['fitness']} "
                     f"({x['n_optimal']} optimal codes of {x['evaluations']}): "
                     f"{'HIT' if x['hit'] else 'missed'}, F/F_opt {x['quality']:.3f}")
        lines.append(f"  {format_gains(x['gains'])}; {format_metrics(x['metrics'])}")
        lines.append(f"  small-signal check: {format_linear(x['linear'])}")
    if "baselines" in r:
        lines += _baseline_lines(r)
    lines += [f"warning: {w}" for w in r.get("warnings", ())]
    lines.append(f"wall time {r['wall_time_s']:.2f} s (tune {r['tune_time_s']:.2f} s)")
    return "\n".join(lines)
