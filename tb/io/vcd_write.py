"""Writing VCD files: analog nets as ``real`` variables, joining VCDs, GTKWave save files.

Amaranth's :meth:`~amaranth.sim.Simulator.write_vcd` emits only ``wire`` and ``string``
variables, so a mixed-signal run writes its analog nets into a second VCD with pyvcd
(:class:`AnalogVcdWriter`, ``$var real``) and :func:`merge_vcd` joins the two into one file with
both sets of variables. :func:`write_gtkw` writes a GTKWave save file that groups the signals
(per channel, say), shows the analog nets as analog waveforms (held values as steps) and opens
zoomed to the whole run.

Everything written goes through :mod:`tb.io.atomic`: a failed run leaves no half-written file.
"""

import datetime
import heapq
import math
import os
import re
from operator import itemgetter

import numpy as np
import vcd as pyvcd
from vcd.gtkw import GTKWFlag, GTKWSave

from tb.io.atomic import atomic_write
from tb.io.vcd_read import DEFAULT_SCOPE_TYPE, VcdError, VcdReader, read_vcd_header
from tb.io.vcd_time import Timescale

__all__ = ["AnalogVcdWriter", "write_analog_vcd", "merge_vcd", "merge_vcd_files", "write_gtkw"]


# --------------------------------------------------------------------------------------------
# Writing analog nets

_NAME_PART_RE = re.compile(r"[^\s.]+\Z")


class AnalogVcdWriter:
    """Collect analog nets (numpy time series) and write them as VCD ``real`` variables.

    Each net is a hierarchical name whose last part is the variable and the rest its scopes,
    for instance ``analog.motor.v_meas`` (scope ``analog`` > ``motor``, var ``v_meas``). Series
    may be added in several chunks (in time order). :meth:`write` quantises the times to the
    timescale (round to nearest, halves up; of several samples in one time unit the last one
    counts) and emits a value only when it differs from the last one emitted by more than
    ``atol``.
    Before its first sample a net shows its first value (VCD reals have no "unknown").

    Parameters
    ----------
    timescale : str
        The VCD's time unit, ``"1 ns"`` by default (chosen: resolves the fastest analog events
        of interest, the PWM edges, and keeps hours of simulated time in 64-bit integers).
    atol : float
        Changes of at most this size (in the net's unit) are not written; 0 writes every change.
    comment : str
        Text of the header's ``$comment``.

    Raises
    ------
    ValueError
        For a bad timescale or ``atol``.

    Examples
    --------
    >>> w = AnalogVcdWriter(timescale="1 ns")
    >>> w.add("analog.motor.v_meas", t, v)          # doctest: +SKIP
    >>> w.write("waves/run_analog.vcd")              # doctest: +SKIP
    """

    def __init__(self, timescale="1 ns", *, atol=0.0, comment="analog nets written by swarmpid"):
        try:
            self.timescale = Timescale.parse(timescale)
        except ValueError:
            raise ValueError(f"AnalogVcdWriter timescale must be a power of ten and a unit such "
                             f"as '1 ns', not {timescale!r}") from None
        if not isinstance(atol, (int, float)) or not math.isfinite(atol) or atol < 0:
            raise ValueError(f"AnalogVcdWriter atol must be a finite number >= 0, not {atol!r}")
        self.atol = float(atol)
        self.comment = str(comment)
        self._nets = {}     # name -> [list of time arrays, list of value arrays]

    @property
    def names(self):
        """The nets added so far, in order."""
        return list(self._nets)

    def add(self, name, times, values):
        """Add (or extend) net ``name`` with samples ``values`` at ``times`` (seconds).

        Parameters
        ----------
        name : str
            Dotted hierarchical name with at least one scope, ``"analog.motor.u"``.
        times : array_like of float
            1-D, seconds, finite, >= 0, non-decreasing, and not before the net's earlier samples.
        values : array_like of float
            Same shape as ``times``, finite.

        Raises
        ------
        ValueError
            For any violation above (one line naming the net).
        """
        if not isinstance(name, str) or name.count(".") < 1 or \
                not all(_NAME_PART_RE.match(p) for p in name.split(".")):
            raise ValueError(f"AnalogVcdWriter name must be a dotted name with a scope and no "
                             f"spaces, such as 'analog.motor.v_meas', not {name!r}")
        for other in self._nets:
            if other != name and (other.startswith(name + ".") or name.startswith(other + ".")):
                raise ValueError(f"AnalogVcdWriter name {name!r} cannot be both a net and a "
                                 f"scope (see {other!r})")
        try:
            t = np.asarray(times, dtype=float)
            v = np.asarray(values, dtype=float)
        except (TypeError, ValueError):
            raise ValueError(f"AnalogVcdWriter times and values of {name!r} must be arrays of "
                             f"numbers") from None
        if t.ndim != 1 or t.shape != v.shape or t.size == 0:
            raise ValueError(f"AnalogVcdWriter times and values of {name!r} must be 1-D arrays "
                             f"of the same non-zero length, not shapes {t.shape} and {v.shape}")
        if not np.all(np.isfinite(t)) or t[0] < 0:
            raise ValueError(f"AnalogVcdWriter times of {name!r} must be finite and >= 0")
        if not np.all(np.isfinite(v)):
            bad = int(np.flatnonzero(~np.isfinite(v))[0])
            raise ValueError(f"AnalogVcdWriter values of {name!r} must be finite, not {v[bad]} "
                             f"(at t={t[bad]:g} s)")
        back = np.flatnonzero(np.diff(t) < 0)
        if back.size:
            i = int(back[0]) + 1
            raise ValueError(f"AnalogVcdWriter times of {name!r} must be non-decreasing, not "
                             f"{t[i]:g} s after {t[i - 1]:g} s")
        chunks = self._nets.setdefault(name, [[], []])
        if chunks[0] and t[0] < chunks[0][-1][-1]:
            raise ValueError(f"AnalogVcdWriter times of {name!r} must continue in order, not "
                             f"{t[0]:g} s after {chunks[0][-1][-1]:g} s")
        chunks[0].append(t.copy())
        chunks[1].append(v.copy())

    def _prepare(self):
        """-> list of (name, ticks int64 array, values float array) after de-duplication."""
        scale = self.timescale.seconds
        out = []
        for name, (ts, vs) in self._nets.items():
            t = np.concatenate(ts)
            v = np.concatenate(vs)
            if t[-1] / scale >= 2 ** 62:
                raise ValueError(f"AnalogVcdWriter times of {name!r} reach {t[-1]:g} s, too long "
                                 f"for timescale {self.timescale}")
            ticks = np.floor(t / scale + 0.5).astype(np.int64)     # nearest, halves up
            last_of_tick = np.ones(ticks.size, dtype=bool)
            last_of_tick[:-1] = ticks[1:] != ticks[:-1]
            ticks, v = ticks[last_of_tick], v[last_of_tick]
            if self.atol == 0.0:
                keep = np.ones(v.size, dtype=bool)
                keep[1:] = v[1:] != v[:-1]
            else:
                keep = np.zeros(v.size, dtype=bool)
                keep[0] = True
                last = v[0]
                for i, x in enumerate(v.tolist()):
                    if abs(x - last) > self.atol:
                        keep[i] = True
                        last = x
            out.append((name, ticks[keep], v[keep]))
        return out

    def write(self, path, *, end_time=None):
        """Write the VCD (atomically) and return the number of value changes written.

        Parameters
        ----------
        path : str or os.PathLike
        end_time : float, optional
            Seconds; the file's last timestamp (so it can span the digital run). By default the
            last sample time of any net.
        """
        nets = self._prepare()
        scale = self.timescale.seconds
        last = max((int(np.floor(ts[-1][-1] / scale + 0.5)) for ts, _ in self._nets.values()),
                   default=0)
        if end_time is not None:
            if not isinstance(end_time, (int, float)) or not math.isfinite(end_time) \
                    or end_time < 0:
                raise ValueError(f"AnalogVcdWriter end_time must be a finite number >= 0 "
                                 f"(seconds), not {end_time!r}")
            last = max(last, int(np.floor(end_time / scale + 0.5)))
        all_ticks = np.concatenate([n[1] for n in nets]) if nets else np.zeros(0, np.int64)
        all_vals = np.concatenate([n[2] for n in nets]) if nets else np.zeros(0)
        all_idx = np.concatenate([np.full(n[1].size, i) for i, n in enumerate(nets)]) \
            if nets else np.zeros(0, np.int64)
        order = np.lexsort((all_idx, all_ticks))
        count = 0
        with atomic_write(path) as f:
            writer = pyvcd.VCDWriter(f, timescale=str(self.timescale), comment=self.comment,
                                     version="swarmpid tb.io.vcd_write.AnalogVcdWriter")
            variables = []
            for name, _, vals in nets:
                *scope, leaf = name.split(".")
                variables.append(writer.register_var(scope, leaf, "real", size=64,
                                                     init=float(vals[0])))
            for tick, idx, val in zip(all_ticks[order].tolist(), all_idx[order].tolist(),
                                      all_vals[order].tolist()):
                writer.change(variables[idx], tick, val)
                count += 1
            writer.close(last)
        return count


def write_analog_vcd(path, nets, timescale="1 ns", *, atol=0.0, end_time=None,
                     comment="analog nets written by swarmpid"):
    """Write ``nets`` (mapping name -> ``(times_s, values)``) as a VCD of ``real`` vars.

    A shortcut for :class:`AnalogVcdWriter`; returns the number of value changes written.
    """
    w = AnalogVcdWriter(timescale, atol=atol, comment=comment)
    for name, (times, values) in nets.items():
        w.add(name, times, values)
    return w.write(path, end_time=end_time)


# --------------------------------------------------------------------------------------------
# Merging

def _encode_ident(n):
    """Identifier code number ``n`` >= 1 -> base-94 printable string (as pyvcd does)."""
    out = ""
    while n:
        n -= 1
        out += chr(33 + n % 94)
        n //= 94
    return out


def merge_vcd(digital_path, analog_path, out_path, *, timescale=None, comments=(),
              exclude=()):
    """Join Amaranth's VCD (``Simulator.write_vcd``) and an analog VCD into one file.

    See :func:`merge_vcd_files`; this is the two-input form the simulation runs use.
    """
    return merge_vcd_files([digital_path, analog_path], out_path, timescale=timescale,
                           comments=comments, exclude=exclude)


def merge_vcd_files(in_paths, out_path, *, timescale=None, comments=(), exclude=()):
    """Join several VCD files into one with all their variables.

    - Identifiers are reassigned so they cannot collide; aliases inside one input stay aliases.
    - The output timescale is the finest of the inputs (or ``timescale``, which must divide
      every input's exactly); times are scaled by exact powers of ten.
    - Value changes are merged in time order (at equal times: in input order), value tokens
      copied unchanged, so ``string`` vars (Amaranth's FSM states and enums), x/z and reals
      survive as they were. The first timestamp's changes form the ``$dumpvars`` block; the end
      time is the latest of the inputs'.
    - Scopes of the same path are combined (``bench`` from one input and ``analog`` from
      another become two top scopes; two ``bench`` scopes become one).
    - The output is written atomically; it may be one of the inputs.
    - ``comments`` (one-line texts) are written as extra header ``$comment`` blocks after the
      one naming the inputs (the demo's time bases: :class:`tb.io.vcd_time.TimeBase`).
    - ``exclude``: globs (as :meth:`VcdVar.matches`) of signals left out, declarations and
      value changes (an identifier is kept while any of its names is).

    Returns
    -------
    VcdFile
        The output's header (``end_time`` filled in).

    Raises
    ------
    VcdError
        A malformed input, an input without ``$timescale``, a signal name present in two inputs,
        or a timescale coarser than an input's.
    OSError
        An input that cannot be opened.
    """
    in_paths = [os.fspath(p) for p in in_paths]
    if not in_paths:
        raise VcdError("merge_vcd_files needs at least one input")
    readers = []
    try:
        for p in in_paths:
            readers.append(VcdReader(p))
        headers = [r.read_header() for r in readers]
        out_ts, factors = _output_timescale(headers, timescale)
        root, ident_map = _merged_scope_tree(headers, tuple(exclude))
        sources = ", ".join(f"{os.path.basename(h.path)} ({h.timescale})" for h in headers)

        def stream(i):
            f, m = factors[i], ident_map[i]
            for t, ident, value in readers[i].changes():
                new = m.get(ident)
                if new is not None:
                    yield t * f, new, value

        with atomic_write(out_path) as out:
            out.write(f"$date {datetime.datetime.now().isoformat(' ', 'seconds')} $end\n")
            out.write("$version swarmpid tb.io.vcd_write.merge_vcd $end\n")
            out.write(f"$comment merged from {sources} $end\n")
            for text in comments:
                text = " ".join(str(text).split())
                if "$end" in text:
                    raise VcdError(f"a $comment cannot contain '$end': {text[:40]!r}")
                out.write(f"$comment {text} $end\n")
            out.write(f"$timescale {out_ts} $end\n")
            out.write("\n".join(_header_lines(root)))
            out.write("\n$enddefinitions $end\n")
            current = _write_changes(out, heapq.merge(*(stream(i) for i in range(len(readers))),
                                                      key=itemgetter(0)))
            end = max(r.end_time * f for r, f in zip(readers, factors))
            if current is None or end > current:
                out.write(f"#{end}\n")
    finally:
        for r in readers:
            r.__exit__(None, None, None)
    result = read_vcd_header(out_path)
    result.end_time = end
    return result


def _output_timescale(headers, timescale):
    """-> (output Timescale, per input the integer factor from its units to the output's)."""
    for h in headers:
        if h.timescale is None:
            raise VcdError(f"{h.path}: no $timescale, cannot align its times with the "
                           f"other inputs")
    if timescale is None:
        out_ts = min((h.timescale for h in headers), key=lambda ts: ts.exponent)
    else:
        try:
            out_ts = Timescale.parse(timescale)
        except ValueError as exc:
            raise VcdError(str(exc)) from None
    factors = []
    for h in headers:
        if h.timescale.exponent < out_ts.exponent:
            raise VcdError(f"timescale {out_ts} is coarser than {h.timescale} of {h.path}")
        factors.append(10 ** (h.timescale.exponent - out_ts.exponent))
    return out_ts, factors


def _merged_scope_tree(headers, exclude=()):
    """The combined scope tree of all inputs and fresh identifiers.

    Returns ``(root, ident_map)``: ``root`` is a node ``{"type", "items", "children"}`` whose
    ``items`` are ``("scope", name)`` and ``("var", VcdVar, new ident)`` in declaration order;
    ``ident_map[i]`` maps input ``i``'s identifiers to the new ones.
    """
    root = {"type": None, "items": [], "children": {}}
    owner = {}            # full name -> index of the input declaring it
    ident_map = []
    counter = 0
    for index, h in enumerate(headers):
        mapping = {}
        ident_map.append(mapping)
        for kind, item in h.declarations:
            path = item if kind == "scope" else item.scope
            node = root
            for depth, name in enumerate(path):
                child = node["children"].get(name)
                if child is None:
                    child = node["children"][name] = {
                        "type": h.scope_types.get(path[:depth + 1], DEFAULT_SCOPE_TYPE),
                        "items": [], "children": {}}
                    node["items"].append(("scope", name))
                node = child
            if kind == "var":
                var = item
                if exclude and any(var.matches(p) for p in exclude):
                    continue
                prev = owner.setdefault(var.full_name, index)
                if prev != index:
                    raise VcdError(f"signal {var.full_name!r} is in both "
                                   f"{headers[prev].path} and {h.path}")
                if var.ident not in mapping:
                    counter += 1
                    mapping[var.ident] = _encode_ident(counter)
                node["items"].append(("var", var, mapping[var.ident]))
    return root, ident_map


def _header_lines(node):
    """The ``$scope``/``$var``/``$upscope`` lines of a node of :func:`_merged_scope_tree`."""
    for item in node["items"]:
        if item[0] == "var":
            _, var, ident = item
            sel = f" {var.select}" if var.select else ""
            yield f"$var {var.var_type} {var.size} {ident} {var.name}{sel} $end"
        else:
            child = node["children"][item[1]]
            yield f"$scope {child['type']} {item[1]} $end"
            yield from _header_lines(child)
            yield "$upscope $end"


def _write_changes(out, changes):
    """Write time-ordered ``(time, ident, value)`` changes; the first time's form the
    ``$dumpvars`` block. Returns the last time written (``None`` for no changes)."""
    current = None
    in_dumpvars = False
    write = out.write
    for t, ident, value in changes:
        if t != current:
            if in_dumpvars:
                write("$end\n")
                in_dumpvars = False
            write(f"#{t}\n")
            if current is None:
                write("$dumpvars\n")
                in_dumpvars = True
            current = t
        if value[0] in "bBrRsS":
            write(f"{value} {ident}\n")
        else:
            write(f"{value}{ident}\n")
    if in_dumpvars:
        write("$end\n")
    return current


# --------------------------------------------------------------------------------------------
# GTKWave save file

def write_gtkw(vcd_path, out_path, groups, *, analog_height=4, datafmt="hex", strict=True,
               analog="step", end_time=None, width=1400):
    """Write a GTKWave save file (``.gtkw``) for ``vcd_path`` with the signals in groups.

    Parameters
    ----------
    vcd_path : str or os.PathLike
        The VCD the save file is for (its header is read to resolve the globs).
    out_path : str or os.PathLike
        Where to write the ``.gtkw`` (atomically).
    groups : mapping of str to iterable of str
        Group label (a channel, say) -> globs or names of its signals, in display order, e.g.
        ``{"motor": ["bench.top.ch0_*", "analog.motor.*"]}``. Within a group the signals appear
        in pattern order, then file order. A signal that is an alias of one already shown
        (the same VCD identifier under another name, anywhere in the file) is left out.
    analog_height : int
        Rows an analog (real) trace occupies (1..32); reals are drawn as analog waveforms,
        other signals as digital traces.
    analog : str
        How reals are drawn: ``"step"`` (default: a value held until the next change, as the
        sampled analog nets are) or ``"interpolated"`` (straight lines between changes).
    end_time : int, optional
        The VCD's last time (its units); with it the file opens zoomed to show 0 .. end_time
        across a window ``width`` pixels wide (GTKWave's zoom is ``-log2(time per pixel)``).
    width : int
        Window width in pixels written into the file (with ``end_time``).
    datafmt : str
        GTKWave number format of vector traces: ``hex``, ``dec``, ``bin``, ``oct``, ``signed``.
    strict : bool
        Raise when a pattern matches nothing (otherwise it is skipped).

    Returns
    -------
    dict
        Group label -> list of the trace names written.

    Raises
    ------
    ValueError
        For a pattern that matches no signal (``strict``), or bad ``analog_height``/``datafmt``.
    """
    if not isinstance(analog_height, int) or not 1 <= analog_height <= 32:
        raise ValueError(f"write_gtkw analog_height must be an integer in 1..32, not "
                         f"{analog_height!r}")
    if datafmt not in ("hex", "dec", "bin", "oct", "signed"):
        raise ValueError(f"write_gtkw datafmt must be one of hex, dec, bin, oct, signed, not "
                         f"{datafmt!r}")
    if analog not in ("step", "interpolated"):
        raise ValueError(f"write_gtkw analog must be 'step' or 'interpolated', not {analog!r}")
    flag = GTKWFlag.analog_step if analog == "step" else GTKWFlag.analog_interpolated
    header = read_vcd_header(vcd_path)
    layout = {}
    shown = set()             # identifiers already in the file: an alias shows the same values
    for label, patterns in groups.items():
        if isinstance(patterns, str):
            patterns = [patterns]
        chosen = []
        for pattern in patterns:
            hits = [v for v in header.vars if v.matches(pattern)]
            if not hits and strict:
                raise ValueError(f"write_gtkw: no signal in {header.path} matches {pattern!r} "
                                 f"(group {label!r})")
            for v in hits:
                if v.ident not in shown:
                    shown.add(v.ident)
                    chosen.append(v)
        layout[label] = chosen
    written = {}
    with atomic_write(out_path) as f:
        save = GTKWSave(f)
        save.comment("written by swarmpid tb.io.vcd_write.write_gtkw")
        save.dumpfile(os.path.abspath(os.fspath(vcd_path)))
        save.savefile(os.path.abspath(os.fspath(out_path)))
        names_px = max([len(v.name) for v in header.vars] + [16]) * 8 + 40
        if end_time:
            # the wave area is the window less the signal list and the names' column
            wave_px = max(200, width - names_px - 2 * 200)
            save.size(width, 900)
            save.timestart(0)
            save.zoom_markers(-math.log2(end_time / wave_px))
        for top in dict.fromkeys(v.scope[0] for v in header.vars if v.scope):
            save.treeopen(top)
        save.sst_expanded(True)
        save.signals_width(names_px)
        for label, chosen in layout.items():
            names = written[label] = []
            with save.group(label):
                for v in chosen:
                    name = v.gtkw_name
                    names.append(name)
                    if v.is_real:
                        save.trace(name, datafmt="real", extraflags=flag)
                        for _ in range(analog_height - 1):
                            save.blank(analog_extend=True)
                    elif v.is_string or v.size <= 1:
                        save.trace(name)
                    else:
                        save.trace(name, datafmt=datafmt)
    return written
