"""The final like-for-like check of a live tune before it installs (issue 13): the start codes
and the tuner's result re-measured back to back on the live loop of a
:class:`~tb.studies.live_loop.LiveLoopExperiment`.

``"chip"`` is what the core's :class:`~hdl.tune_confirmation.TuneConfirmation` does;
``"pairs"`` a stricter check the RTL does not have (the pair under each side's guard).
"""

import contextlib

from hdl.live_experiment import LiveExperimentModel

__all__ = ["confirm"]


def confirm(live, start_codes, proposed_codes):
    """The final like-for-like check before the tuner's result is installed
    (``live.confirm_mode``: :class:`LiveLoopExperiment`'s ``confirm``).

    Returns
    -------
    dict
        ``pairs``: per pair measured ``{guard, start_fitness, proposed_fitness, valid}``
        (``guard``: the codes that held the two guards); ``start_fitness``,
        ``proposed_fitness``: of the last valid pair (None without one); ``valid`` (a valid
        pair decided), ``install`` (bool), ``records`` (the experiments).
    """
    start_codes = tuple(int(c) for c in start_codes)
    proposed_codes = tuple(int(c) for c in proposed_codes)
    if proposed_codes == start_codes:
        return {"pairs": [], "start_fitness": None, "proposed_fitness": None, "valid": None,
                "install": False, "records": []}
    if live.confirm_mode == "chip":
        return _confirm_chip(live, start_codes, proposed_codes)
    return _confirm_pairs(live, start_codes, proposed_codes)


def _confirm_chip(live, start_codes, proposed_codes):
    """:class:`~hdl.tune_confirmation.TuneConfirmation`'s check: start, then result, each
    under the guard a tune experiment of its codes would get (the register is not loaded),
    with ``confirm_scale`` times the quiet ticks and time-out (the core's long guards,
    :data:`hdl.core.CONFIRM_LONG_SHIFT`)."""
    guards = [live.guard_codes_for(start_codes), live.guard_codes_for(proposed_codes)]
    with _long_guards(live):
        r_start = live.experiment(start_codes, guards[0])
        r_prop = live.experiment(proposed_codes, guards[1])
    valid = not r_start["timed_out"] and not r_prop["timed_out"]
    pair = {"guard": [list(g) for g in guards], "start_fitness": r_start["count"],
            "proposed_fitness": r_prop["count"], "valid": valid}
    return {"pairs": [pair], "start_fitness": pair["start_fitness"] if valid else None,
            "proposed_fitness": pair["proposed_fitness"] if valid else None, "valid": valid,
            "install": bool(valid and r_prop["count"] < r_start["count"]),
            "records": [r_start, r_prop]}


@contextlib.contextmanager
def _long_guards(live):
    """Run ``live``'s experiments with ``confirm_scale`` times the quiet ticks and time-out."""
    k = live.confirm_scale
    tune_protocol = live.protocol
    live.protocol = LiveExperimentModel(
        min(live.guard_ticks * k, 65535), min(live.guard_timeout * k, 1 << 24),
        live.trip_ticks, tune_protocol.fitness_bits)
    try:
        yield
    finally:
        live.protocol = tune_protocol


def _confirm_pairs(live, start_codes, proposed_codes):
    """Re-measure the start codes and the proposed codes back to back under the protocol,
    and install only on a strict improvement.

    The guards last ``live.confirm_scale`` times longer than the tune's (closer to rest, the
    pair closer to the replica experiment). A measurement still slightly favours codes that
    resemble the guard's (it leaves its own slow tail), so the pair is measured under each
    side's guard: first guarded by the start codes (skipped when they cannot guard: no Ki, or
    their guard times out, i.e. they cannot even settle the test step), then, with the
    ``"best"`` policy, guarded by the proposed codes. The proposed codes are installed only if
    they are strictly better in every pair measured, and at least one pair was.

    Returns
    -------
    dict
        ``pairs``: per guard ``{guard, start_fitness, proposed_fitness, valid}``;
        ``start_fitness``, ``proposed_fitness``: of the last valid pair (None without one);
        ``valid`` (a pair was measured), ``install`` (bool), ``records`` (the experiments).
    """
    out = {"pairs": [], "start_fitness": None, "proposed_fitness": None, "valid": None,
           "install": False, "records": []}
    guards = [start_codes] if start_codes[1] > 0 else []
    if live.guard_policy == "best" or not guards:
        guards.append(proposed_codes)
    better = []
    with _long_guards(live):
        pairs = [(live.experiment(start_codes, g), live.experiment(proposed_codes, g))
                 for g in guards]
    for guard, (r_start, r_prop) in zip(guards, pairs):
        out["records"] += [r_start, r_prop]
        valid = r_start["valid"] and r_prop["valid"]
        out["pairs"].append({"guard": list(guard), "start_fitness": r_start["fitness"],
                             "proposed_fitness": r_prop["fitness"], "valid": valid})
        if valid:
            out["start_fitness"], out["proposed_fitness"] = r_start["fitness"], r_prop["fitness"]
            better.append(r_prop["fitness"] < r_start["fitness"])
        elif guard != start_codes:
            better.append(False)          # the proposed codes cannot settle: no install
    out["valid"] = bool(better)
    out["install"] = bool(better) and all(better)
    return out
