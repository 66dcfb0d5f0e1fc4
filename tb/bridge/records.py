"""What a mixed-signal bridge run records, and how two runs of it are compared.

:class:`BridgeRun` is filled by the coupling loop (:mod:`tb.bridge.coupling`) on whichever
backend the digital side ran (:mod:`tb.bridge.backends`). The backends must give the same
records (:data:`RECORDS`) for the same run; :func:`first_record_difference` names the first one
that differs (``tests/test_bridge_cross_sim.py``, ``benchmarks/bench_bridge_backends.py``).
"""

from dataclasses import dataclass, field

__all__ = ["BridgeRun", "RECORDS", "first_record_difference"]


@dataclass
class BridgeRun:
    """What a bridge run recorded.

    Attributes
    ----------
    ticks : int
        Simulated clock cycles (= ticks).
    wall : float
        Wall-clock seconds of the simulation.
    wakes : int
        Times the analog side woke up.
    analog : list of list of (tick, v_meas, e, u)
        Per channel, the samples of every tick it was stepped (a channel at rest holds its last
        value).
    digital : list of dict
        Core outputs at every wake where one of them changed: ``tick``, ``select``, ``state``,
        ``codes`` (per block), ``store`` (per channel), ``tuner_busy``, ``evals_actual``,
        ``out_of_band``, ``faulted``.
    candidates : list of (tick, channel, iteration, particle, codes, evaluated)
        Every particle candidate the tuner presented.
    tunes : list of dict
        Per finished tune: ``channel``, ``start``, ``end`` (ticks), ``init_codes``,
        ``result_codes``, ``improved``, ``evals_actual``, ``evals_nominal``, ``best_fitness``,
        ``init_fitness``; what the plant saw: ``max_deviation`` (largest ``|v_meas - set
        point|`` of the channel during the tune, V), ``guard_ticks`` (ticks of all the live
        experiment's guards, 0 without it) and ``guard_timeouts`` (guards that ended on their
        timeout), ``experiment_timed_out`` (per live experiment in order, whether its guard
        ended on the timeout: the tuner was then answered the worst fitness, empty without
        the live experiment); with the live experiment also ``comparator_stuck`` (the core's
        flag for the channel at the end).
    references : list of (tick, channel, v_ref)
        Every change of a channel's reference (the live experiment's test offset applied or
        released), effective from that tick; a channel not listed stays on its set point.
    events : list of Event
    stimulus : list of (tick, out_of_band, player words or None)
        Every input the bridge gave the core, with its time: replaying it drives the same RTL
        through the same run without the analog side (``benchmarks/bench_bridge.py``).
    backend : str
        Where the digital side ran (:data:`tb.bridge.backends.BACKENDS`).
    analog_wall : float
        Seconds of ``wall`` spent in the analog models (stepping channels, window bit streams,
        replica tables, reconfiguration).
    setup_wall : float
        Seconds outside the coupling loop: elaboration (Amaranth), or Verilog conversion,
        build and simulator start-up (cocotb backends).
    build_wall : float
        Of ``setup_wall``, the simulator build (0.0 when cached or on Amaranth).
    """

    ticks: int = 0
    wall: float = 0.0
    wakes: int = 0
    analog: list = field(default_factory=list)
    digital: list = field(default_factory=list)
    candidates: list = field(default_factory=list)
    tunes: list = field(default_factory=list)
    events: list = field(default_factory=list)
    stimulus: list = field(default_factory=list)
    references: list = field(default_factory=list)
    backend: str = "amaranth"
    analog_wall: float = 0.0
    setup_wall: float = 0.0
    build_wall: float = 0.0


#: The records of a :class:`BridgeRun` that must be equal on every backend: the counts, the
#: digital record (grants, states, codes on the switches, store, tuner busy, evaluations,
#: comparator bits, faults, test offsets), the candidates, the tunes (results, fitness, guards),
#: every input given to the core, the references applied, and the analog samples (the same
#: inputs give the same floats).
RECORDS = ("digital", "candidates", "tunes", "stimulus", "references", "analog", "ticks",
           "wakes")


def _record_tick(record):
    if isinstance(record, dict):
        return record.get("tick", record.get("start"))
    if isinstance(record, tuple) and record and isinstance(record[0], int):
        return record[0]
    return None


def _field_of(run, name):
    return run[name] if isinstance(run, dict) else getattr(run, name)


def _first_analog_difference(a, b):
    """``(tick, where, x, y)`` of the first differing sample of per-channel lists ``a``, ``b``."""
    for ch, (sa, sb) in enumerate(zip(a, b)):
        if sa != sb:
            k = next((k for k, (x, y) in enumerate(zip(sa, sb)) if x != y),
                     min(len(sa), len(sb)))
            x = sa[k] if k < len(sa) else "<none>"
            y = sb[k] if k < len(sb) else "<none>"
            tick = _record_tick(x if k < len(sa) else y)
            return tick, f"analog[{ch}][{k}]", x, y
    return None


def _first_list_difference(name, a, b):
    """``(tick, where, x, y)`` of the first differing entry of record lists ``a``, ``b``."""
    k = next((k for k, (x, y) in enumerate(zip(a, b)) if x != y), min(len(a), len(b)))
    x = a[k] if k < len(a) else "<none: the record ends here>"
    y = b[k] if k < len(b) else "<none: the record ends here>"
    tick = _record_tick(x if k < len(a) else y)
    return tick, f"{name}[{k}]", x, y


def first_record_difference(ref, got, ref_name="amaranth", got_name="cocotb"):
    """The first record in which two runs differ.

    Parameters
    ----------
    ref, got : BridgeRun or dict
        The two runs (or dicts of their :data:`RECORDS`).
    ref_name, got_name : str
        What the message calls them.

    Returns
    -------
    str or None
        ``None`` if the two runs have the same :data:`RECORDS`, else a message naming the first
        differing record (the earliest tick over all the record lists; then the counts), the
        two values, and the other records that differ.
    """
    found = []
    for name in RECORDS:
        a, b = _field_of(ref, name), _field_of(got, name)
        if a == b:
            continue
        if name == "analog":
            diff = _first_analog_difference(a, b)
            if diff is not None:
                found.append(diff)
        elif not isinstance(a, list):
            found.append((None, name, a, b))
        else:
            found.append(_first_list_difference(name, a, b))
    if not found:
        return None
    found.sort(key=lambda f: (f[0] is None, f[0] if f[0] is not None else 0))
    tick, where, x, y = found[0]
    at = f" (tick {tick})" if tick is not None else ""
    others = ", ".join(f[1] for f in found[1:])
    return (f"first differing record: {where}{at}\n  {ref_name}: {x}\n  {got_name}: {y}"
            + (f"\n  also differ: {others}" if others else ""))
