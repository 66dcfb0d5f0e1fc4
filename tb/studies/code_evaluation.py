"""Score fixed gain codes without tuning (``swarmpid tune --evaluate KP,KI,KD``).

A control engineer with codes in hand (a tune from last week, a hand design, a baseline) wants
to know how they do on the nominal plant and under the preset's plant changes, in the chip's
terms (the fitness ``F``, its two counts) and in textbook ones (the replica step response and
the independent small-signal check of :mod:`tb.studies.linear_check`, with its load-step
figures). :func:`evaluate_codes` gives one row per scenario.
"""

import time

import numpy as np

from tb.studies.fitness_modes import make_evaluator, physical_gains, sensor_record
from tb.studies.linear_check import check_warnings, linear_check
from tb.studies.plants import parse_plant
from tb.studies.tune_report import (format_gains, format_linear, format_metrics, json_safe,
                                    metrics_record, sensor_lines)

__all__ = ["evaluate_codes", "evaluation_text", "scenario_names"]


def scenario_names(plant, scenario, **plant_kwargs):
    """The scenarios ``scenario`` stands for: None -> nominal only, ``"all"`` -> nominal and
    every named one of the plant, a name -> that one.

    Raises
    ------
    ValueError
        An unknown scenario (one line naming the known ones).
    """
    if scenario is None:
        return [None]
    known = sorted(parse_plant(plant, **plant_kwargs).scenarios)
    if scenario == "all":
        return [None] + known
    if scenario not in known:
        raise ValueError(f"unknown scenario {scenario!r} for {plant}: known "
                         f"{', '.join(known) or 'none'}, or all")
    return [scenario]


def evaluate_codes(plant, codes, *, scenario=None, gain_bits=4, kp_max=None, ki_max=None,
                   kd_max=None, window=None, objective="paper", sensor=None):
    """The fitness, step response and linear check of ``codes`` on ``plant``.

    Parameters
    ----------
    plant : str
        A plant spec (:func:`tb.studies.plants.parse_plant`).
    codes : sequence of 3 int
        ``(kp, ki, kd)`` codes, each in ``0 .. 2**gain_bits - 1``.
    scenario : str, optional
        A named plant change, or ``"all"`` for the nominal plant and every named change.
    gain_bits : int
    kp_max, ki_max, kd_max, window : float, optional
        As for :func:`tb.studies.plants.parse_plant`.
    objective : str
        The fitness objective (:mod:`tb.studies.objectives`).
    sensor : dict, optional
        Sensor effects in the fitness experiment and the step metrics
        (:func:`tb.studies.fitness_modes.sensor_options`); the linear check has none.

    Returns
    -------
    dict
        ``plant``, ``channel``, ``codes``, ``gain_bits``, ``window_s``, ``ranges``, ``rows``:
        one per scenario with ``scenario`` (None = nominal), ``gains``, ``fitness``,
        ``err_count``, ``ovs_count``, ``metrics``, ``linear``, ``warnings``; ``wall_time_s``.

    Raises
    ------
    ValueError
        Codes out of range, an unknown plant or scenario (one-line messages).

    Examples
    --------
    >>> r = evaluate_codes("gyro", (5, 7, 5))
    >>> r["rows"][0]["fitness"], r["rows"][0]["linear"]["stable"]
    (8, True)
    """
    t0 = time.perf_counter()
    top = (1 << gain_bits) - 1 if isinstance(gain_bits, int) else None
    codes = tuple(codes)
    if len(codes) != 3 or top is None or not all(
            isinstance(c, (int, np.integer)) and 0 <= c <= top for c in codes):
        raise ValueError(f"codes must be three integers in 0..{top}, not {codes!r}")
    kw = {"kp_max": kp_max, "ki_max": ki_max, "kd_max": kd_max, "window": window}
    rows, ev = [], None
    for name in scenario_names(plant, scenario, **kw):
        ev = make_evaluator(plant, gain_bits=gain_bits, scenario=name, objective=objective,
                            sensor=sensor, **kw)
        err, ovs = ev.counts(np.array([codes]))
        chk = linear_check(ev, codes)
        rows.append({"scenario": name,
                     "gains": dict(zip(("kp", "ki", "kd"), physical_gains(ev, codes))),
                     "fitness": int(ev.fitness(np.array([codes]))[0]),
                     "err_count": int(err[0]), "ovs_count": int(ovs[0]),
                     "metrics": metrics_record(ev.metrics(codes)), "linear": chk,
                     "warnings": check_warnings(chk)})
    return json_safe({
        "plant": plant, "channel": ev.channel.name, "codes": list(codes), "objective": objective,
        "sensor": sensor_record(ev),
        "gain_bits": gain_bits, "window_s": ev.channel.window,
        "ranges": dict(zip(("kp_max", "ki_max", "kd_max"), ev.ranges.maxima)),
        "rows": rows, "wall_time_s": time.perf_counter() - t0})


def evaluation_text(r):
    """Human-readable lines of an :func:`evaluate_codes` record."""
    lines = [f"plant {r['plant']}: codes (kp, ki, kd) = {tuple(r['codes'])}, "
             f"{r['gain_bits']}-bit, window {r['window_s']:.4g} s"]
    lines += sensor_lines(r.get("sensor"))
    for row in r["rows"]:
        lines += [f"{row['scenario'] or 'nominal'}: fitness {row['fitness']} "
                  f"(error count {row['err_count']}, overshoot count {row['ovs_count']}); "
                  f"{format_gains(row['gains'])}",
                  f"  step response: {format_metrics(row['metrics'])}",
                  f"  small-signal check (linear, no rails): {format_linear(row['linear'])}"]
        lines += [f"  warning: {w}" for w in row["warnings"]]
    lines.append(f"wall time {r['wall_time_s']:.2f} s")
    return "\n".join(lines)
