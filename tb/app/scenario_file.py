"""Mixed-signal scenarios described in a file: parse, validate, run (``swarmpid scenario``).

A scenario file is JSON (``.json``) or TOML (``.toml``) with these keys; all but ``events`` and
``duration`` are optional (defaults: the demo's bridge parameters,
:data:`tb.app.scenarios.DEFAULTS`):

==================  ========================================================================
key                 meaning
==================  ========================================================================
``name``            output file stem (letters, digits, ``_``, ``-``); default the file's stem
``channels``        list of channels, each a core channel in that order (default the three
                    presets): a preset ``motor``, ``thermal``, ``gyro``, or ``LABEL=PLANT``
                    with any plant ``swarmpid tune --plant`` takes (``motor2=motor``,
                    ``lag3=tf:1;1,3,3,1``); at most 16. A ``tf:`` channel has no named
                    disturbances: give a table such as ``{input_disturbance = -0.3}`` (a
                    load at the plant's input, in its input units)
``pid_blocks``      analog PID blocks M (default 1)
``mode``            ``online`` or ``replica`` candidate evaluation (default ``online``)
``preset``          tuner preset (a key of :data:`hdl.pso_tuner.PSO_PRESETS`)
``pso``             tuner parameter overrides, e.g. ``{"particles": 10, "iterations": 10}``
``window``          ticks per evaluation window W
``t_o``, ``fault_retry``  in time equivalents (t.e. = one PSO iteration = P x W ticks);
                    ``fault_retry`` 0 = a channel given up is served again only after a
                    quiet comparator tick; default 4 x ``t_o``
``settle``, ``max_retunes``  control-box parameters
``input_sync``      synchroniser flip-flops on the core's comparator inputs, 2..4, or 0 for
                    none (default 2, as the chip has them; every answer then reaches the
                    tuner that many ticks later)
``switch_regs``     ``true`` (default, as the chip has them): the analog switches are driven
                    from flip-flops, a tick after the logic decides; ``false``: from the
                    logic's nets (the plain core)
``controller``      the PID blocks' model: ``circuit`` (default, the circuit's linear model)
                    or ``saturating`` (every op-amp stage on its rails)
``parts``           the PID blocks' design: ``model`` (default, resistors to 10 GOhm) or
                    ``chip`` (parts a chip has: poly to 10 MOhm, switched capacitors)
``initial_gains``   one ``[kp, ki, kd]`` for all channels or one per channel (default
                    ``[2, 0, 0]``: the demo's sluggish P-only codes)
``events``          list of ``{"at": T, "channel": NAME_OR_INDEX, "disturbance": D}``: at
                    ``T`` t.e. the channel's plant becomes ``D``: a scenario name of that
                    channel (``load``, ``flywheel``; ``draught``, ``cold``; ``payload``,
                    ``drag``), a table of plant parameter changes, or ``null`` (nominal)
``duration``        length of the run in t.e.
==================  ========================================================================

Every mistake is reported before anything runs, as one :class:`ScenarioFileError` line naming
the file and the key (``events[2].channel``), so a long run never dies half-way on a typo.
"""

import contextlib
import inspect
import json
import math
import os
import re
import tomllib
import warnings
from dataclasses import dataclass, field, replace

import numpy as np

from hdl.core import DEFAULT_INPUT_SYNC, DEFAULT_SWITCH_REGS
from hdl.pso_tuner import PSO_PRESETS, PsoConfig, pso_preset
from tb.app import scenarios
from tb.bridge.analog_channel import AnalogChannel
from tb.bridge.evaluation import Evaluator
from tb.bridge.mixed_signal import CHANNEL_LABEL, Event, MixedSignalBridge
from tb.studies.plants import parse_plant

__all__ = ["ScenarioFileError", "ScenarioSpec", "load_scenario", "run_scenario"]

_KEYS = {"name", "channels", "pid_blocks", "mode", "preset", "pso", "window", "t_o",
         "fault_retry", "settle", "max_retunes", "input_sync", "switch_regs",
         "controller", "parts", "initial_gains", "events", "duration"}
_CHANNELS = ("motor", "thermal", "gyro")
#: longest run accepted, in t.e. (a typo of 1e6 would otherwise run for days)
MAX_DURATION = 1000.0
#: most events in a file: one per t.e. of the longest run (a tune alone takes several t.e.,
#: so more could not each be seen), and each distinct disturbance costs a loop model and a
#: dry run (~15 ms) when the file is checked
MAX_EVENTS = 1000
#: deepest nesting of tables and lists: a scenario needs 4 (the top, ``events``, an event,
#: its disturbance table); far deeper ones would exhaust Python's recursion on reading
MAX_NESTING = 8
#: largest scenario file read (1000 events of ~150 bytes are ~150 KiB)
MAX_FILE_BYTES = 1 << 20
#: a key or table header of more than MAX_NESTING dotted parts at the start of a TOML line
#: (bare or quoted parts); quoted dots inside a part do not count
_DOTTED_TOO_DEEP = re.compile(
    r'^[ \t]*\[{0,2}[ \t]*(?:(?:[A-Za-z0-9_-]+|"[^"\n]*"|\'[^\'\n]*\')[ \t]*\.[ \t]*)'
    r'{%d,}' % MAX_NESTING, re.M)
#: ticks of each channel's dry run under each distinct disturbance (values that overflow do
#: so within the first few ticks; ~10 ms each)
DRY_TICKS = 20


class ScenarioFileError(ValueError):
    """A scenario file that cannot be run; the message is one line."""


@dataclass
class ScenarioSpec:
    """A validated scenario: bridge parameters, events (t.e.), duration (t.e.)."""

    name: str
    bridge: dict
    events: list = field(default_factory=list)      # (at_te, channel_index, disturbance)
    duration: float = 0.0
    built: object = field(default=None, repr=False)  # the MixedSignalBridge, checked

    def discard(self):
        """Drop the checked bridge without running it (and without Amaranth's warning that
        its core was never elaborated)."""
        if self.built is not None:
            self.built.discard()
            self.built = None


def _fail(path, where, what):
    raise ScenarioFileError(f"{path}: {where}: {what}")


def _number(path, where, v, lo, hi=None, *, integer=False):
    kind = "an integer" if integer else "a number"
    ok_type = isinstance(v, int) if integer else isinstance(v, (int, float))
    if isinstance(v, bool) or not ok_type or (not integer and not math.isfinite(v)):
        _fail(path, where, f"must be {kind}, not {_show(v)}")
    if v < lo or (hi is not None and v > hi):
        rng = f">= {lo}" if hi is None else f"in {lo}..{hi}"
        _fail(path, where, f"must be {kind} {rng}, not {_show(v)}")
    return v


def _read(path):
    try:
        with open(path, "rb") as f:
            raw = f.read(MAX_FILE_BYTES + 1)
    except FileNotFoundError:
        raise ScenarioFileError(f"{path}: no such file") from None
    except IsADirectoryError:
        raise ScenarioFileError(f"{path}: is a directory, not a scenario file") from None
    except OSError as exc:
        raise ScenarioFileError(f"{path}: cannot read: {exc.strerror}") from None
    if len(raw) > MAX_FILE_BYTES:
        # parsing comes before the event and nesting checks, and its memory grows with the
        # text (a 30 MB list of empty events took 1.5 GB)
        raise ScenarioFileError(f"{path}: larger than {MAX_FILE_BYTES >> 10} KiB (the limit; "
                                f"{MAX_EVENTS} events take a few hundred KiB)")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError:
        raise ScenarioFileError(f"{path}: not UTF-8 text") from None
    if path.lower().endswith(".toml") and _DOTTED_TOO_DEEP.search(text):
        # tomllib's memory grows with the square of a dotted key's length (30000 parts in
        # 60 KB took 2.6 GB), before the nesting check below could refuse it
        raise ScenarioFileError(f"{path}: tables and lists nested deeper than {MAX_NESTING} "
                                f"levels (a dotted key or table name of more than "
                                f"{MAX_NESTING} parts)")
    try:
        data = _parse(path, text)
    except RecursionError:
        raise ScenarioFileError(f"{path}: nested too deeply to read (tables or lists inside "
                                f"each other; a scenario needs at most {MAX_NESTING} levels)") \
            from None
    _check_nesting(path, data)
    return data


def _parse(path, text):
    """The JSON or TOML (by the name's suffix, any case) of ``text``."""
    if path.lower().endswith(".toml"):
        try:
            return tomllib.loads(text)
        except tomllib.TOMLDecodeError as exc:
            raise ScenarioFileError(f"{path}: not valid TOML: {exc}") from None
        except ValueError as exc:       # an integer beyond Python's int-string limit
            raise ScenarioFileError(f"{path}: not valid TOML: {_first(exc)}") from None
    try:
        return json.loads(text, object_pairs_hook=lambda pairs: _unique(path, pairs))
    except json.JSONDecodeError as exc:
        raise ScenarioFileError(f"{path}: not valid JSON: {exc.msg} at line {exc.lineno}, "
                                f"column {exc.colno}") from None
    except ScenarioFileError:
        raise
    except ValueError as exc:           # an integer beyond Python's int-string limit
        raise ScenarioFileError(f"{path}: not valid JSON: {_first(exc)}") from None


def _first(exc):
    """The first line of an exception's message, without the advice of Python's int-string
    limit message (``sys.set_int_max_str_digits``: not an option of this tool)."""
    text = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
    return text.split("; use sys.set_int_max_str_digits")[0]


def _unique(path, pairs):
    """A JSON object's dict; a key given twice is refused (JSON would keep only the last)."""
    out = {}
    for key, value in pairs:
        if key in out:
            raise ScenarioFileError(f"{path}: key {_show(key)} given twice in one table "
                                    f"(JSON would silently keep the last)")
        out[key] = value
    return out


def _check_nesting(path, data):
    """Refuse tables and lists nested deeper than :data:`MAX_NESTING` (without recursion)."""
    stack = [(data, 1)]
    while stack:
        value, depth = stack.pop()
        if isinstance(value, dict):
            children = value.values()
        elif isinstance(value, list):
            children = value
        else:
            continue
        if depth > MAX_NESTING:
            raise ScenarioFileError(f"{path}: tables and lists nested deeper than "
                                    f"{MAX_NESTING} levels")
        stack.extend((c, depth + 1) for c in children)


def _show(v, limit=60):
    """``repr(v)`` cut to ``limit`` characters, for one-line messages."""
    text = repr(v)
    return text if len(text) <= limit else text[:limit - 3] + "..."


def load_scenario(path):
    """Read and validate a scenario file; return a :class:`ScenarioSpec`.

    The keys are checked in a fixed order (the top level, ``name``, ``channels``, the bridge
    and tuner parameters, ``initial_gains``, ``duration``, ``events``, then the combination
    as the bridge builds it, then a dry run of each channel's loop under each distinct
    disturbance, :func:`_dry_run`), and the first mistake is the one reported.

    Raises
    ------
    ScenarioFileError
        For anything that would stop the run (message: ``"<path>: <key>: <what>"``).
    """
    data = _read(path)
    _check_keys(path, data)
    name = _name(path, data)
    entries, channels = _channels(path, data)
    bridge = {"channels": tuple(entries)}
    bridge.update(_bridge_params(path, data, len(channels)))
    bridge["initial_gains"] = _initial_gains(path, data, len(channels))
    duration = _number(path, "duration", data["duration"], 0, MAX_DURATION)
    if duration <= 0:
        _fail(path, "duration", f"must be > 0 t.e., not {_show(duration)}")
    events, firsts = _events(path, data["events"], channels, duration, entries)
    built = _build(path, bridge)
    try:
        _dry_run(path, built, bridge["initial_gains"], firsts)
    except BaseException:
        built.discard()
        raise
    return ScenarioSpec(name=name, bridge=bridge, events=events, duration=float(duration),
                        built=built)


def _check_keys(path, data):
    if not isinstance(data, dict):
        _fail(path, "top level", f"must be a table of keys, not {type(data).__name__}")
    unknown = sorted(set(data) - _KEYS)
    if unknown:
        _fail(path, unknown[0], f"unknown key (known: {', '.join(sorted(_KEYS))})")
    for key in ("events", "duration"):
        if key not in data:
            _fail(path, key, "missing")


def _name(path, data):
    stem = os.path.splitext(os.path.basename(path))[0]
    name = data.get("name", stem)
    if not isinstance(name, str) or not re.fullmatch(r"[A-Za-z0-9_-]{1,64}", name):
        _fail(path, "name", f"must be 1..64 letters, digits, '_' or '-', not {_show(name)}")
    return name


def _channels(path, data):
    """``(entries, names)``: per channel a preset name or a built Channel, and its label."""
    channels = data.get("channels", list(_CHANNELS))
    if (not isinstance(channels, list) or not channels
            or not all(isinstance(c, str) for c in channels)):
        _fail(path, "channels", f"must be a non-empty list of channel names, not {_show(channels)}")
    if len(channels) > 16:
        _fail(path, "channels", f"at most 16 channels, not {len(channels)}")
    entries, names = [], []
    for i, c in enumerate(channels):
        if "=" in c:
            label, spec = (part.strip() for part in c.split("=", 1))
            if not CHANNEL_LABEL.fullmatch(label):
                _fail(path, f"channels[{i}]", f"label {_show(label)} must be 1..32 letters, "
                      f"digits or '_' starting with a letter")
            try:
                built = parse_plant(spec)
            except ValueError as exc:
                _fail(path, f"channels[{i}]", str(exc).splitlines()[0])
            entries.append(replace(built, name=label))
            names.append(label)
        elif c in _CHANNELS:
            entries.append(c)
            names.append(c)
        else:
            _fail(path, f"channels[{i}]",
                  f"unknown channel {_show(c)} (one of {', '.join(_CHANNELS)}, or "
                  f"LABEL=PLANT such as lag3=tf:1;1,3,3,1)")
    dup = next((c for c in names if names.count(c) > 1), None)
    if dup is not None:
        # the waves name a channel's analog nets by its label: two would collide
        _fail(path, "channels", f"{_show(dup)} appears twice; each channel at most once")
    return entries, names


def _bridge_params(path, data, n):
    """The bridge's scalar parameters and tuner settings (defaults: the demo's)."""
    d = scenarios.DEFAULTS
    bridge = {"pid_blocks": _number(path, "pid_blocks", data.get("pid_blocks", 1), 1, n,
                                    integer=True)}
    mode = data.get("mode", "online")
    if mode not in ("online", "replica"):
        _fail(path, "mode", f"must be 'online' or 'replica', not {_show(mode)}")
    bridge["mode"] = mode
    bridge["preset"], bridge["pso"] = _tuner(path, data)
    bridge["window"] = _number(path, "window", data.get("window", d["window"]), 1, 1 << 20,
                               integer=True)
    bridge["t_o"] = _number(path, "t_o", data.get("t_o", d["t_o"]), 0, 1000)
    if "fault_retry" in data:   # absent: the core's default retry (4 x t_o)
        bridge["fault_retry"] = _number(path, "fault_retry", data["fault_retry"], 0, 1000)
    bridge["settle"] = _number(path, "settle", data.get("settle", d["settle"]), 1, None,
                               integer=True)
    bridge["max_retunes"] = _number(path, "max_retunes",
                                    data.get("max_retunes", d["max_retunes"]), 0, 255,
                                    integer=True)
    sync = _number(path, "input_sync", data.get("input_sync", DEFAULT_INPUT_SYNC), 0, 4,
                   integer=True)
    if sync == 1:
        _fail(path, "input_sync", "must be 0 (none) or 2..4 synchroniser flip-flops, not 1 "
                                  "(one flop does not give a metastable state time to resolve)")
    bridge["input_sync"] = sync
    regs = data.get("switch_regs", DEFAULT_SWITCH_REGS)
    if not isinstance(regs, bool):
        _fail(path, "switch_regs", f"must be true or false, not {_show(regs)}")
    bridge["switch_regs"] = regs
    controller = data.get("controller", "circuit")
    if controller not in ("circuit", "saturating"):
        _fail(path, "controller", f"must be circuit or saturating, not {_show(controller)}")
    bridge["controller"] = controller
    parts = data.get("parts", "model")
    if parts not in ("model", "chip"):
        _fail(path, "parts", f"must be model or chip, not {_show(parts)}")
    bridge["parts"] = parts
    return bridge


def _tuner(path, data):
    """``(preset, pso overrides)``, checked by building the tuner's configuration."""
    d = scenarios.DEFAULTS
    preset = data.get("preset", d["preset"])
    if not isinstance(preset, str) or preset not in PSO_PRESETS:
        _fail(path, "preset", f"unknown preset {_show(preset)} (one of "
                              f"{', '.join(sorted(PSO_PRESETS))})")
    pso = data.get("pso", d["pso"])
    if not isinstance(pso, dict):
        _fail(path, "pso", f"must be a table of tuner parameters, not {_show(pso)}")
    for key in ("gain_bits", "channels", "fitness_bits"):
        if key in pso:
            _fail(path, f"pso.{key}", "is set by the bridge, not the scenario")
    known = set(inspect.signature(PsoConfig).parameters) - {"owner"}
    bad = sorted(k for k in pso if k not in known)
    if bad:
        _fail(path, f"pso.{bad[0]}", f"unknown tuner parameter (known: {', '.join(sorted(known))})")
    try:
        PsoConfig("PsoTuner", **pso_preset(preset, **pso))
    except (TypeError, ValueError) as exc:
        _fail(path, "pso", str(exc))
    return preset, dict(pso)


def _initial_gains(path, data, n):
    """One ``(kp, ki, kd)`` per channel, from one triple for all or one per channel."""
    gains = data.get("initial_gains", list(scenarios.SLUGGISH))
    flat = (isinstance(gains, list) and len(gains) == 3
            and all(isinstance(c, int) and not isinstance(c, bool) for c in gains))
    triples = [gains] * n if flat else gains
    if (not isinstance(triples, list) or len(triples) != n
            or not all(isinstance(g, list) and len(g) == 3 for g in triples)):
        _fail(path, "initial_gains", f"must be one [kp, ki, kd] or one per channel ({n}), "
                                     f"not {_show(gains)}")
    for i, g in enumerate(triples):
        for j, c in enumerate(g):
            _number(path, f"initial_gains[{i}][{j}]", c, 0, 15, integer=True)
    return [tuple(g) for g in triples]


def _events(path, events, channels, duration, entries=None):
    """``([(at_te, channel_index, disturbance), ...] sorted by time, firsts)``; ``firsts``
    lists ``(k, channel_index, disturbance)`` for the first event ``k`` of each distinct
    (channel, disturbance) pair (for the dry run). Each distinct pair is checked once, so the
    check is linear in the number of events (at most :data:`MAX_EVENTS`)."""
    if not isinstance(events, list):
        _fail(path, "events", f"must be a list, not {_show(events)}")
    if len(events) > MAX_EVENTS:
        _fail(path, "events", f"at most {MAX_EVENTS} events, not {len(events)}")
    parsed = []
    evaluators = {}         # one per channel: building its loop models takes a while
    entries = list(channels) if entries is None else entries
    firsts = {}             # (channel index, repr of the disturbance) -> (k, disturbance)
    for k, ev in enumerate(events):
        where = f"events[{k}]"
        if not isinstance(ev, dict):
            _fail(path, where, f"must be a table with at, channel, disturbance, not {_show(ev)}")
        extra = sorted(set(ev) - {"at", "channel", "disturbance"})
        if extra:
            _fail(path, f"{where}.{extra[0]}", "unknown key (known: at, channel, disturbance)")
        for key in ("at", "channel"):
            if key not in ev:
                _fail(path, f"{where}.{key}", "missing")
        at = _number(path, f"{where}.at", ev["at"], 0, duration)
        idx = _event_channel(path, where, ev["channel"], channels)
        dist = ev.get("disturbance")
        cname = channels[idx]
        key = (idx, repr(dist))
        if key not in firsts:
            if cname not in evaluators:
                evaluators[cname] = Evaluator(entries[idx])
            _check_disturbance(path, f"{where}.disturbance", dist, cname,
                               evaluators[cname].channel)
            firsts[key] = (k, dist)
        parsed.append((float(at), idx, dist))
    parsed.sort(key=lambda e: e[0])
    return parsed, [(k, idx, dist) for (idx, _), (k, dist) in firsts.items()
                    if dist is not None]


@contextlib.contextmanager
def _strict_floats():
    """numpy's overflow, invalid-value and division warnings (and any RuntimeWarning) raise."""
    with np.errstate(over="raise", invalid="raise", divide="raise"), \
            warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        yield


def _dry_run(path, bridge, gains, firsts):
    """Step each channel's live loop (the run's own stepper, with the initial gains connected)
    :data:`DRY_TICKS` ticks from its operating point under each distinct disturbance, with
    numpy's overflow, invalid-value and division warnings as errors: values the loop cannot
    take fail here, naming the event, not as NaN after the whole simulation."""
    for k, idx, dist in firsts:
        ev = bridge.evaluators[idx]
        where = f"events[{k}].disturbance"
        why = None
        try:
            with _strict_floats():
                ch = AnalogChannel(ev)
                ch.set_codes(gains[idx])
                ch.set_scenario(dist)
                vm, _, u, _ = ch.advance(DRY_TICKS)
                # what the waves (the net's value at rest) and a replica tune (its step
                # experiment's end points) ask of the disturbed plant
                ch.loop.plant.operating_point(output=ch.set_point)
                ev.channel.disturbed(dist).operating_points()
                if not (np.all(np.isfinite(vm)) and np.all(np.isfinite(u))
                        and np.all(np.isfinite(ch.x))):
                    why = "a value is not finite"
        except (ArithmeticError, RuntimeWarning) as exc:
            why = _first(exc)
        except ValueError as exc:
            _fail(path, where, f"{_show(dist)}: {_first(exc)}")
        if why is not None:
            _fail(path, where, f"the {ev.channel.name} loop does not stay finite under "
                  f"{_show(dist)} in a {DRY_TICKS}-tick dry run ({why}); give physical values")
        _check_run_long(path, where, ev.channel.name, ch.loop, dist)


def _check_run_long(path, where, name, loop, dist):
    """What the dry run cannot see: where the plant goes in a run of any length. Its dynamics
    are linear with static input and output maps and its input is held between the rails, so
    if it is open-loop stable its state stays near the span of its equilibria under the two
    rails, whatever the controller does; those must lie inside the loop's ``state_guard``
    (1e12, never reached by physical values), else a run would pin its state at the guard
    (a slowly diverging plant: finite for the dry run's few ticks, nonsense later)."""
    plant = loop.plant
    poles = plant.linear_model().poles()
    worst = max(p.real for p in poles)
    if worst >= 0:
        _fail(path, where, f"the {name} plant under {_show(dist)} is not open-loop stable (a "
              f"pole at {worst + 0.0:.3g} /s); give physical values")
    lo, hi = plant.input_range
    act = getattr(loop, "actuator", None)
    if hasattr(act, "v_min"):
        # the actuator clips what reaches the plant (a tf: plant's own range is unlimited)
        lo, hi = max(lo, act.v_min), min(hi, act.v_max)
    for rail in (lo, hi):
        try:
            with _strict_floats():
                x = plant.operating_point(actuator=rail).x
                ok = bool(np.all(np.abs(x) < loop.state_guard))
        except (ArithmeticError, RuntimeWarning):
            ok = False
        if not ok:
            _fail(path, where, f"the {name} plant under {_show(dist)} would settle beyond the "
                  f"model's state guard ({loop.state_guard:g}) with its input at the {rail:g} V "
                  f"rail, so a long run would stop being physical; give physical values")


def _event_channel(path, where, ch, channels):
    """The index of an event's channel, given by preset name or by index."""
    if isinstance(ch, str):
        if ch not in channels:
            _fail(path, f"{where}.channel", f"{_show(ch)} is not one of the scenario's "
                                            f"channels ({', '.join(channels)})")
        return channels.index(ch)
    return _number(path, f"{where}.channel", ch, 0, len(channels) - 1, integer=True)


def _check_disturbance(path, where, dist, cname, chan):
    if isinstance(dist, str):
        if not chan.scenarios:
            _fail(path, where, f"{cname} has no named disturbances: give a table of plant "
                               f"parameters such as {{input_disturbance = -0.3}}")
        if dist not in chan.scenarios:
            _fail(path, where, f"{cname} has no scenario {_show(dist)} (one "
                               f"of {', '.join(sorted(chan.scenarios))})")
    elif isinstance(dist, dict):
        try:
            with _strict_floats():
                changed = chan.disturbed(dist).closed_loop().model.n_states
        except (ArithmeticError, RuntimeWarning) as exc:
            _fail(path, where, f"the {cname} loop's model does not stay finite under "
                               f"{_show(dist)} ({_first(exc)}); give physical values")
        except (TypeError, ValueError, AttributeError) as exc:
            _fail(path, where, str(exc).splitlines()[0])
        nominal = chan.closed_loop().model.n_states
        if changed != nominal:
            # the live loop carries its state across the event: the plant's order must stay
            _fail(path, where, f"changes the plant's order ({nominal} -> "
                               f"{changed} states); change values only")
    elif dist is not None:
        _fail(path, where, f"must be a scenario name, a table of plant "
                           f"parameters or null, not {_show(dist)}")


def _build(path, bridge):
    # The bridge checks the combinations (settle vs t_o, ...) when it builds the core: build it
    # now, so that they too fail before the run.
    try:
        return MixedSignalBridge(**bridge)
    except (TypeError, ValueError) as exc:
        _fail(path, "parameters", str(exc).splitlines()[0])


def run_scenario(spec, *, backend="amaranth", vcd=None, progress=False):
    """Run a :class:`ScenarioSpec` on the bridge; return a :class:`tb.app.scenarios.ScenarioResult`
    whose ``notes`` hold per-channel outcomes (``final_error``, ``in_band``, ``tunes``,
    ``faulted``; ``faults_raised`` and ``faults_cleared``, the times the channel was flagged
    faulty and cleared again; ``retries``, the tunes after it was first flagged; ``tune_te``,
    each finished tune's length in time equivalents)."""
    b = spec.built if spec.built is not None else MixedSignalBridge(**spec.bridge)
    spec.built = None                   # a bridge runs once from its fresh core
    b.progress = progress
    te = b.time_equivalent
    events = [Event(int(round(at * te)), idx, dist) for at, idx, dist in spec.events]
    run = b.run(events, duration=int(round(spec.duration * te)), vcd=vcd, backend=backend)
    per = []
    for i, ch in enumerate(b.analog):
        tunes = [t for t in run.tunes if t["channel"] == i]
        flags = [r["faulted"] >> i & 1 for r in run.digital]
        edges = list(zip([0] + flags, flags))
        raised = [r["tick"] for r, (a, f) in zip(run.digital, edges) if f and not a]
        per.append({
            "channel": ch.name, "final_v_meas": ch.v_meas, "v_ref": ch.v_ref,
            "final_error": ch.v_ref - ch.v_meas, "in_band": abs(ch.v_ref - ch.v_meas) < ch.band,
            "tunes": len(tunes), "improved_tunes": sum(bool(t["improved"]) for t in tunes),
            "final_codes": list(run.digital[-1]["store"][i]) if run.digital else None,
            "faulted": bool(run.digital and (run.digital[-1]["faulted"] >> i) & 1),
            # the fault policy: flagged after max_retunes tunes without settling, cleared by a
            # quiet comparator or the fault_retry time-out (which lets it request again)
            "faults_raised": len(raised),
            "faults_cleared": sum(1 for a, f in edges if a and not f),
            "retries": sum(1 for t in tunes if raised and raised[0] <= t["start"]),
            "tune_te": [(t["end"] - t["start"]) / te for t in tunes if "end" in t],
        })
    core = b.core_params
    notes = {"time_equivalent_ticks": te, "ticks": run.ticks, "wall": run.wall,
             "input_sync": core["input_sync"], "switch_regs": core["switch_regs"],
             "controller": b.controller, "parts": b.parts, "channels": per,
             "tunes": run.tunes}
    return scenarios.ScenarioResult(spec.name, b, run, events, notes)
