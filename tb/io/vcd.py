"""VCD files: analog nets as ``real`` variables, joining them with Amaranth's VCD, reading any VCD.

Amaranth's :meth:`~amaranth.sim.Simulator.write_vcd` emits only ``wire`` and ``string``
variables, so a mixed-signal run writes its analog nets into a second VCD with pyvcd
(:class:`AnalogVcdWriter`, ``$var real``) and :func:`merge_vcd` joins the two into one file with
both sets of variables. :func:`write_gtkw` writes a GTKWave save file that groups the signals
(per channel, say) and shows the analog nets as analog waveforms.

The reader here (:func:`read_vcd`, :func:`read_vcd_header`) is a small streaming parser of the
IEEE 1364 VCD format plus the GTKWave ``string`` extension. It reads what Amaranth, pyvcd,
Icarus Verilog, Verilator and GTKWave write: ``$var`` of any type, vectors with a separate
bit-select (``data [7:0]``), aliases (several names for one identifier), ``b``/``r``/``s``
value changes, ``x``/``z``/other 9-state characters, ``$dumpvars``/``$dumpall``/``$dumpon``/
``$dumpoff`` blocks and ``$comment`` anywhere, gzip-compressed files. Malformed input raises
:class:`VcdError` (a :class:`ValueError`) with a one-line message ``"<file>:<line>: <what>"``.

Times inside a VCD are integers in units of its ``$timescale``; helpers convert between those
and text such as ``"12us"`` (:func:`parse_time`, :func:`to_vcd_units`, :func:`format_time`).

Everything written goes through :mod:`tb.io.atomic`: a failed run leaves no half-written file.
"""

import datetime
import fnmatch
import gzip
import heapq
import io
import math
import os
import re
import zlib
from bisect import bisect_right
from dataclasses import dataclass
from fractions import Fraction
from operator import itemgetter
from typing import NamedTuple

import numpy as np

from tb.io.atomic import atomic_write

__all__ = [
    "VcdError", "Timescale", "VcdVar", "VcdFile",
    "read_vcd", "read_vcd_header",
    "TIME_UNITS", "parse_time", "to_vcd_units", "format_time", "best_unit", "format_value",
    "AnalogVcdWriter", "write_analog_vcd",
    "merge_vcd", "merge_vcd_files",
    "write_gtkw",
]


class VcdError(ValueError):
    """A VCD file that cannot be read or combined; the message is one line."""


# --------------------------------------------------------------------------------------------
# Time

#: unit -> power of ten of one unit in seconds
_UNIT_EXP = {"s": 0, "ms": -3, "us": -6, "ns": -9, "ps": -12, "fs": -15}
#: the time units, largest first
TIME_UNITS = tuple(_UNIT_EXP)
_UNIT_ALIASES = {"µs": "us", "μs": "us", "sec": "s"}
_TIMESCALE_RE = re.compile(r"\s*(\d+)\s*([a-zA-Zµμ]+)\s*\Z")


class Timescale(NamedTuple):
    """A VCD ``$timescale``: ``magnitude`` (a power of ten: 1, 10, 100) times ``unit``."""

    magnitude: int
    unit: str

    @classmethod
    def parse(cls, text):
        """``"1 ns"``, ``"10ps"``, ``"1fs"`` -> :class:`Timescale`; else :class:`ValueError`."""
        m = _TIMESCALE_RE.match(str(text))
        unit = m and _UNIT_ALIASES.get(m.group(2), m.group(2).lower())
        if not m or unit not in _UNIT_EXP or not _is_power_of_ten(int(m.group(1))):
            raise ValueError(f"Timescale must be a power of ten and a unit (s, ms, us, ns, ps, "
                             f"fs) such as '1 ns', not {str(text)!r}")
        return cls(int(m.group(1)), unit)

    @property
    def exponent(self):
        """The timescale as a power of ten of seconds (``1 ns`` -> -9, ``10 ps`` -> -11)."""
        return len(str(self.magnitude)) - 1 + _UNIT_EXP[self.unit]

    @property
    def seconds(self):
        """One VCD time unit in seconds (float)."""
        return 10.0 ** self.exponent

    def __str__(self):
        return f"{self.magnitude} {self.unit}"


def _is_power_of_ten(n):
    text = str(n)
    return text[0] == "1" and set(text[1:]) <= {"0"}


_TIME_RE = re.compile(r"\s*((?:\d+(?:\.\d*)?|\.\d+)(?:[eE][+-]?\d+)?)\s*([a-zA-Zµμ]*)\s*\Z")


def parse_time(text):
    """Parse a time such as ``"12us"``, ``"3.5 ms"``, ``"100ns"`` or ``"250"``.

    Returns
    -------
    (Fraction, str or None)
        The number (exact) and its unit (one of s, ms, us, ns, ps, fs), or ``None`` for a plain
        number, which means VCD time units.

    Raises
    ------
    ValueError
        For anything else (negative numbers, unknown units), with a one-line message.
    """
    m = _TIME_RE.match(str(text))
    unit = None
    if m and m.group(2):
        unit = _UNIT_ALIASES.get(m.group(2), m.group(2).lower())
    if not m or (unit is not None and unit not in _UNIT_EXP):
        raise ValueError(f"bad time {str(text)!r}: use a non-negative number with an optional "
                         f"unit s, ms, us, ns, ps or fs (e.g. 12us, 3.5ms, 100ns); a plain "
                         f"number is in VCD time units")
    return Fraction(m.group(1)), unit


def to_vcd_units(time, timescale):
    """Convert a time to (exact, possibly fractional) VCD time units.

    ``time`` is text for :func:`parse_time`, or a ``(value, unit)`` pair it returned.
    A time with a unit needs a ``timescale`` (:class:`Timescale`); a plain number is returned as
    it is.
    """
    value, unit = parse_time(time) if isinstance(time, str) else time
    if unit is None:
        return Fraction(value)
    if timescale is None:
        raise ValueError(f"the file has no $timescale: give times as plain numbers (VCD time "
                         f"units), not with a unit ({_fmt_number(value)}{unit})")
    return Fraction(value) * Fraction(10) ** (_UNIT_EXP[unit] - timescale.exponent)


def _fmt_number(value, digits=12):
    """An exact decimal (Fraction or int) in short text: 3.5, 12, 0.000125."""
    value = Fraction(value)
    if value.denominator == 1:
        return str(value.numerator)
    # every time here is a decimal fraction; fall back to rounding for others
    text = f"{float(value):.{digits}g}"
    if "e" in text:
        text = format(float(value), f".{digits}f").rstrip("0").rstrip(".")
    return text


def format_time(units, timescale, unit=None):
    """Text for a time given in VCD ``units`` (int or Fraction): ``"3.5us"``.

    The unit is the largest one in which the value is at least 1 (``unit`` forces one); zero is
    ``"0"``. Without a timescale the plain number is returned.
    """
    units = Fraction(units)
    if timescale is None or (units == 0 and unit is None):
        return _fmt_number(units)
    seconds = units * Fraction(10) ** timescale.exponent
    if unit is None:
        unit = best_unit(units, timescale)
    return _fmt_number(seconds / Fraction(10) ** _UNIT_EXP[unit]) + unit


def best_unit(units, timescale):
    """The largest unit (s ... fs) in which a time of ``units`` VCD units is at least 1; the
    timescale's unit for 0; ``None`` without a timescale."""
    if timescale is None:
        return None
    seconds = Fraction(units) * Fraction(10) ** timescale.exponent
    if seconds == 0:
        return timescale.unit
    for name, exp in _UNIT_EXP.items():  # s, ms, us, ... (largest first)
        if seconds >= Fraction(10) ** exp:
            return name
    return "fs"


# --------------------------------------------------------------------------------------------
# Reading

@dataclass(frozen=True)
class VcdVar:
    """One ``$var`` declaration.

    Attributes
    ----------
    scope : tuple of str
        Names of the enclosing scopes, outermost first.
    name : str
        The reference as written (Amaranth's struct fields keep their leading backslash).
    var_type : str
        ``wire``, ``reg``, ``real``, ``string``, ``integer``, ... as declared.
    size : int
        Width in bits as declared (reals: 1 or 64; Amaranth's strings: 1).
    ident : str
        The identifier code in the value changes; aliases share it.
    select : str
        A separate bit-select after the reference (``[7:0]`` in ``data [7:0]``), else ``""``.
    """

    scope: tuple
    name: str
    var_type: str
    size: int
    ident: str
    select: str = ""

    @property
    def full_name(self):
        """Hierarchical name: scopes, name and bit-select, ``"bench.top.cnt"``."""
        return ".".join(self.scope + (self.name,)) + self.select

    @property
    def is_real(self):
        return self.var_type in ("real", "realtime", "shortreal")

    @property
    def is_string(self):
        return self.var_type == "string"

    @property
    def gtkw_name(self):
        """The name GTKWave save files use: vectors carry a ``[msb:0]`` suffix."""
        if self.select or self.is_real or self.is_string or self.size <= 1:
            return self.full_name
        return f"{self.full_name}[{self.size - 1}:0]"

    def _names(self):
        names = {self.full_name, self.gtkw_name}
        if self.select:
            names.add(".".join(self.scope + (self.name,)))
        if self.name.startswith("\\"):      # Amaranth's struct fields / memory rows: \s.a
            names.add(".".join(self.scope + (self.name[1:],)) + self.select)
        return names

    def matches(self, pattern):
        """Whether ``pattern`` (an :mod:`fnmatch` glob, case-sensitive, or an exact name) matches
        the full name (with or without the bit-select, GTKWave's ``[msb:0]``, or the leading
        backslash of an escaped name)."""
        names = self._names()
        return pattern in names or any(fnmatch.fnmatchcase(n, pattern) for n in names)


_SCALAR = frozenset("01xXzZuUwWlLhH-")
_VECTOR_RE = re.compile(r"[bB][01xXzZuUwWlLhH-]+\Z")
_SCOPE_TYPES_DEFAULT = "module"
_KEYWORDS = frozenset("$comment $date $enddefinitions $scope $timescale $upscope $var $version "
                      "$dumpall $dumpoff $dumpon $dumpvars".split())


class VcdFile:
    """A VCD's header and (optionally) its value changes.

    Attributes
    ----------
    path : str
    timescale : Timescale or None
        ``None`` when the file has no ``$timescale``.
    date, version : str
    comments : list of str
        Header ``$comment`` texts.
    vars : list of VcdVar
        In declaration order; aliases appear once per name.
    scope_types : dict
        Scope path (tuple) -> scope type (``module``, ``begin``, ...).
    end_time : int or None
        The last timestamp in the file (``None`` when only the header was read).
    change_counts : dict
        Identifier -> number of value changes (when the body was read).
    """

    def __init__(self, path):
        self.path = os.fspath(path)
        self.timescale = None
        self.date = ""
        self.version = ""
        self.comments = []
        self.vars = []
        self.scope_types = {}
        self._decls = []       # ("scope", path) or ("var", VcdVar), in order
        self.end_time = None
        self.change_counts = {}
        self._changes = {}     # ident -> ([times], [value tokens])

    @property
    def idents(self):
        """Identifier -> list of the vars (names) sharing it."""
        out = {}
        for var in self.vars:
            out.setdefault(var.ident, []).append(var)
        return out

    def select(self, patterns):
        """Vars matching any of ``patterns`` (globs or names), in file order.

        Raises
        ------
        ValueError
            When a pattern matches no signal (the message names it).
        """
        patterns = list(patterns)
        chosen = []
        for pattern in patterns:
            hits = [v for v in self.vars if v.matches(pattern)]
            if not hits:
                raise ValueError(f"no signal in {self.path} matches {pattern!r}")
            chosen.extend(hits)
        seen = set(chosen)
        return [v for v in self.vars if v in seen]

    def var(self, name):
        """The first var with this exact name (full, or one of the forms :meth:`VcdVar.matches`
        accepts); :class:`KeyError` if there is none."""
        for var in self.vars:
            if name in var._names():
                return var
        raise KeyError(name)

    def _entry(self, var):
        ident = var.ident if isinstance(var, VcdVar) else var
        entry = self._changes.get(ident)
        if entry is None:
            if self.change_counts.get(ident):
                raise KeyError(f"changes of {ident!r} were not loaded (see read_vcd's signals)")
            return [], []
        return entry

    def changes(self, var):
        """``[(time, value token), ...]`` of a var (or identifier); ``[]`` if it never changes.
        Tokens are as in the file: ``"0"``, ``"b1010"``, ``"r1.5"``, ``"sIDLE"``.
        :class:`KeyError` if its changes were not loaded."""
        times, values = self._entry(var)
        return list(zip(times, values))

    def value_at(self, var, time):
        """The value token of ``var`` at ``time`` (VCD units, int or Fraction): the last change
        at or before it, ``None`` before the first change. :class:`KeyError` if its changes
        were not loaded."""
        times, values = self._entry(var)
        i = bisect_right(times, time)
        return values[i - 1] if i else None


class _Reader:
    """Streaming tokenizer + parser over one file; use as a context manager."""

    def __init__(self, path):
        self.path = os.fspath(path)
        self.lineno = 0
        with open(self.path, "rb") as probe:
            magic = probe.read(2)
        if magic == b"\x1f\x8b":
            self._file = io.TextIOWrapper(gzip.open(self.path, "rb"), encoding="utf-8",
                                          errors="replace")
        else:
            self._file = open(self.path, encoding="utf-8", errors="replace")
        self._tokens = self._gen_tokens()
        self.header = VcdFile(self.path)
        self.end_time = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self._file.close()

    def _gen_tokens(self):
        try:
            for self.lineno, line in enumerate(self._file, 1):
                yield from line.split()
        except (EOFError, OSError, zlib.error) as exc:   # a damaged .gz
            raise VcdError(f"{self.path}: cannot read: {exc}") from None

    def error(self, what):
        raise VcdError(f"{self.path}:{self.lineno}: {what}")

    def _until_end(self, keyword):
        parts = []
        for tok in self._tokens:
            if tok == "$end":
                return parts
            if tok in _KEYWORDS and keyword not in ("$comment", "$date", "$version"):
                break          # e.g. "$var wire 1 ! a" with the next "$var" on the next line
            parts.append(tok)
        self.error(f"{keyword} without $end")

    def read_header(self):
        h = self.header
        scope = []
        seen_any = False
        for tok in self._tokens:
            if not seen_any and not tok.startswith("$"):
                self.error(f"not a VCD file (it starts with {_short(tok)})")
            seen_any = True
            if tok == "$enddefinitions":
                self._until_end(tok)
                break
            elif tok in ("$date", "$version", "$comment"):
                text = " ".join(self._until_end(tok))
                if tok == "$date":
                    h.date = text
                elif tok == "$version":
                    h.version = text
                else:
                    h.comments.append(text)
            elif tok == "$timescale":
                text = " ".join(self._until_end(tok))
                try:
                    h.timescale = Timescale.parse(text)
                except ValueError:
                    self.error(f"bad $timescale {text!r}")
            elif tok == "$scope":
                parts = self._until_end(tok)
                if len(parts) == 2:
                    kind, name = parts
                elif len(parts) == 1:
                    kind, name = _SCOPE_TYPES_DEFAULT, parts[0]
                else:
                    self.error(f"bad $scope {' '.join(parts)!r}")
                scope.append(name)
                path = tuple(scope)
                h.scope_types.setdefault(path, kind)
                h._decls.append(("scope", path))
            elif tok == "$upscope":
                self._until_end(tok)
                if not scope:
                    self.error("$upscope without an open $scope")
                scope.pop()
            elif tok == "$var":
                parts = self._until_end(tok)
                if len(parts) < 4:
                    self.error(f"bad $var {' '.join(parts)!r}: needs type, size, identifier "
                               f"and name")
                kind, size, ident, name = parts[:4]
                if not size.isdigit():
                    self.error(f"bad $var size {size!r} for {name!r}")
                var = VcdVar(tuple(scope), name, kind, int(size), ident, "".join(parts[4:]))
                h.vars.append(var)
                h._decls.append(("var", var))
            elif tok.startswith("$"):
                self._until_end(tok)   # $attrbegin, $timezero, ...: not needed here
            else:
                self.error(f"unexpected {_short(tok)} in the header")
        else:
            if not seen_any:
                raise VcdError(f"{self.path}: empty file, not a VCD")
            self.error("no $enddefinitions (not a VCD file, or its header is cut off)")
        if scope:
            self.error(f"$scope {'.'.join(scope)} is never closed")
        return h

    def changes(self, wanted=None):
        """Yield ``(time, ident, value token)``; ``wanted`` = set of identifiers or None."""
        known = {v.ident for v in self.header.vars}
        counts = self.header.change_counts
        for ident in known:
            counts[ident] = 0
        t = 0
        self.end_time = 0
        tokens = self._tokens
        for tok in tokens:
            c = tok[0]
            if c == "#":
                try:
                    nt = int(tok[1:])
                except ValueError:
                    self.error(f"bad timestamp {_short(tok)}")
                if nt < t:
                    self.error(f"time goes backwards ({tok} after #{t})")
                t = self.end_time = nt
                continue
            if c == "$":
                if tok == "$comment":
                    self._until_end(tok)
                elif tok not in ("$dumpvars", "$dumpall", "$dumpon", "$dumpoff", "$end"):
                    self.error(f"unexpected {_short(tok)} after $enddefinitions")
                continue
            if c in _SCALAR and len(tok) > 1:
                ident, value = tok[1:], c
            elif c in "bBrRsS":
                ident = next(tokens, None)
                if ident is None:
                    self.error(f"value {_short(tok)} without an identifier")
                if c in "bB":
                    if not _VECTOR_RE.match(tok):
                        self.error(f"bad vector value {_short(tok)}")
                elif c in "rR":
                    try:
                        float(tok[1:])
                    except ValueError:
                        self.error(f"bad real value {_short(tok)}")
                value = tok
            else:
                self.error(f"bad value change {_short(tok)}")
            if ident not in known:
                self.error(f"value change for undeclared identifier {ident!r}")
            counts[ident] += 1
            if wanted is None or ident in wanted:
                yield t, ident, value
        self.header.end_time = self.end_time


def _short(tok, n=40):
    return repr(tok if len(tok) <= n else tok[:n] + "...")


def read_vcd_header(path):
    """Read only the declarations of a VCD (fast: the value changes are not parsed).

    Returns
    -------
    VcdFile
        With ``end_time`` = ``None`` and no changes loaded.

    Raises
    ------
    VcdError
        For a malformed header; :class:`OSError` when the file cannot be opened.
    """
    with _Reader(path) as r:
        return r.read_header()


def read_vcd(path, signals=None):
    """Read a VCD: its declarations and the value changes of ``signals``.

    Parameters
    ----------
    path : str or os.PathLike
    signals : iterable of str or VcdVar, optional
        Globs/names (as :meth:`VcdFile.select`) or vars whose changes to keep; all by default.
        The whole file is checked either way, and every identifier's change count is recorded.

    Raises
    ------
    VcdError
        For malformed content (one line: file, line number, what is wrong); ValueError when a
        glob matches nothing; OSError when the file cannot be opened.
    """
    with _Reader(path) as r:
        vcd = r.read_header()
        wanted = None
        if signals is not None:
            signals = list(signals)
            patterns = [s for s in signals if not isinstance(s, VcdVar)]
            chosen = [s for s in signals if isinstance(s, VcdVar)]
            if patterns:
                chosen += vcd.select(patterns)
            wanted = {v.ident for v in chosen}
        store = vcd._changes
        for t, ident, value in r.changes(wanted):
            entry = store.get(ident)
            if entry is None:
                entry = store[ident] = ([], [])
            entry[0].append(t)
            entry[1].append(value)
    return vcd


_STRING_ESCAPE_RE = re.compile(r"\\(x[0-9a-fA-F]{2}|[tnr\\])")


def _unescape(m):
    """Undo pyvcd's ``\\x20`` and ``\\\\``; control characters stay escaped (one line per row)."""
    code = m.group(1)
    if code[0] == "x":
        ch = chr(int(code[1:], 16))
        return ch if ch.isprintable() else m.group(0)
    return "\\" if code == "\\" else m.group(0)


def format_value(var, token, radix="dec"):
    """Display text of a value token of ``var``.

    Reals: 6 significant digits; strings: as stored, with pyvcd's ``\\x20`` (space) and
    ``\\\\`` escapes undone; bit vectors: ``radix`` ``dec`` (unsigned),
    ``hex`` or ``bin``; a value with x/z bits is shown as ``x``/``z`` when all bits are, else in
    binary (``hex``: per nibble, mixed nibbles as ``X``/``Z``). ``None`` (before the first
    change) -> ``"-"``.
    """
    if token is None:
        return "-"
    c = token[0]
    if c in "rR":
        return f"{float(token[1:]):.6g}"
    if c in "sS":
        # pyvcd escapes \t \n \r, space (\x20) and backslash in string values
        return _STRING_ESCAPE_RE.sub(_unescape, token[1:]) or '""'
    bits = (token[1:] if c in "bB" else token).lower()
    width = max(var.size if isinstance(var, VcdVar) else 1, len(bits))
    pad = bits[0] if bits[0] in "xz" else "0"
    bits = pad * (width - len(bits)) + bits
    if set(bits) <= {"0", "1"}:
        if width == 1 or radix == "bin":
            return bits
        return format(int(bits, 2), "x" if radix == "hex" else "d")
    if len(set(bits)) == 1:
        return bits[0]
    if radix == "hex":
        bits = "0" * (-len(bits) % 4) + bits
        out = []
        for i in range(0, len(bits), 4):
            nib = bits[i:i + 4]
            if set(nib) <= {"0", "1"}:
                out.append(format(int(nib, 2), "x"))
            elif len(set(nib)) == 1:
                out.append(nib[0])
            else:
                out.append("Z" if "z" in nib and "x" not in nib else "X")
        return "".join(out)
    return bits


# --------------------------------------------------------------------------------------------
# Writing analog nets

_NAME_PART_RE = re.compile(r"[^\s.]+\Z")


class AnalogVcdWriter:
    """Collect analog nets (numpy time series) and write them as VCD ``real`` variables.

    Each net is a hierarchical name whose last part is the variable and the rest its scopes,
    for instance ``analog.motor.v_meas`` (scope ``analog`` > ``motor``, var ``v_meas``). Series
    may be added in several chunks (in time order). :meth:`write` quantises the times to the
    timescale (round to nearest, halves up; of several samples in one time unit the last one counts) and
    emits a value only when it differs from the last one emitted by more than ``atol``.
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
        import vcd as pyvcd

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
                                     version="swarmpid tb.io.vcd.AnalogVcdWriter")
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


def merge_vcd(digital_path, analog_path, out_path, *, timescale=None):
    """Join Amaranth's VCD (``Simulator.write_vcd``) and an analog VCD into one file.

    See :func:`merge_vcd_files`; this is the two-input form the simulation runs use.
    """
    return merge_vcd_files([digital_path, analog_path], out_path, timescale=timescale)


def merge_vcd_files(in_paths, out_path, *, timescale=None):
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
            readers.append(_Reader(p))
        headers = [r.read_header() for r in readers]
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

        # combined scope tree and fresh identifiers
        root = {"type": None, "items": [], "children": {}}
        owner = {}            # full name -> index of the input declaring it
        ident_map = []        # per input: old ident -> new ident
        counter = 0
        for index, h in enumerate(headers):
            mapping = {}
            ident_map.append(mapping)
            for kind, item in h._decls:
                path = item if kind == "scope" else item.scope
                node = root
                for depth, name in enumerate(path):
                    child = node["children"].get(name)
                    if child is None:
                        child = node["children"][name] = {
                            "type": h.scope_types.get(path[:depth + 1], _SCOPE_TYPES_DEFAULT),
                            "items": [], "children": {}}
                        node["items"].append(("scope", name))
                    node = child
                if kind == "var":
                    var = item
                    prev = owner.setdefault(var.full_name, index)
                    if prev != index:
                        raise VcdError(f"signal {var.full_name!r} is in both "
                                       f"{headers[prev].path} and {h.path}")
                    if var.ident not in mapping:
                        counter += 1
                        mapping[var.ident] = _encode_ident(counter)
                    node["items"].append(("var", var, mapping[var.ident]))

        def header_lines(node):
            for item in node["items"]:
                if item[0] == "var":
                    _, var, ident = item
                    sel = f" {var.select}" if var.select else ""
                    yield f"$var {var.var_type} {var.size} {ident} {var.name}{sel} $end"
                else:
                    child = node["children"][item[1]]
                    yield f"$scope {child['type']} {item[1]} $end"
                    yield from header_lines(child)
                    yield "$upscope $end"

        sources = ", ".join(f"{os.path.basename(h.path)} ({h.timescale})" for h in headers)

        def stream(i):
            f, m = factors[i], ident_map[i]
            for t, ident, value in readers[i].changes():
                yield t * f, m[ident], value

        with atomic_write(out_path) as out:
            out.write(f"$date {datetime.datetime.now().isoformat(' ', 'seconds')} $end\n")
            out.write("$version swarmpid tb.io.vcd.merge_vcd $end\n")
            out.write(f"$comment merged from {sources} $end\n")
            out.write(f"$timescale {out_ts} $end\n")
            out.write("\n".join(header_lines(root)))
            out.write("\n$enddefinitions $end\n")
            current = None
            in_dumpvars = False
            write = out.write
            for t, ident, value in heapq.merge(*(stream(i) for i in range(len(readers))),
                                               key=itemgetter(0)):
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
            end = max(r.end_time * f for r, f in zip(readers, factors))
            if current is None or end > current:
                write(f"#{end}\n")
    finally:
        for r in readers:
            r.__exit__(None, None, None)
    result = read_vcd_header(out_path)
    result.end_time = end
    return result


# --------------------------------------------------------------------------------------------
# GTKWave save file

def write_gtkw(vcd_path, out_path, groups, *, analog_height=4, datafmt="hex", strict=True):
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
        in pattern order, then file order.
    analog_height : int
        Rows an analog (real) trace occupies (1..32); reals are drawn as interpolated analog
        waveforms, other signals as digital traces.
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
    from vcd.gtkw import GTKWFlag, GTKWSave

    if not isinstance(analog_height, int) or not 1 <= analog_height <= 32:
        raise ValueError(f"write_gtkw analog_height must be an integer in 1..32, not "
                         f"{analog_height!r}")
    if datafmt not in ("hex", "dec", "bin", "oct", "signed"):
        raise ValueError(f"write_gtkw datafmt must be one of hex, dec, bin, oct, signed, not "
                         f"{datafmt!r}")
    header = read_vcd_header(vcd_path)
    layout = {}
    for label, patterns in groups.items():
        if isinstance(patterns, str):
            patterns = [patterns]
        chosen, seen = [], set()
        for pattern in patterns:
            hits = [v for v in header.vars if v.matches(pattern)]
            if not hits and strict:
                raise ValueError(f"write_gtkw: no signal in {header.path} matches {pattern!r} "
                                 f"(group {label!r})")
            for v in hits:
                if v not in seen:
                    seen.add(v)
                    chosen.append(v)
        layout[label] = chosen
    written = {}
    with atomic_write(out_path) as f:
        save = GTKWSave(f)
        save.comment("written by swarmpid tb.io.vcd.write_gtkw")
        save.dumpfile(os.path.abspath(os.fspath(vcd_path)))
        save.savefile(os.path.abspath(os.fspath(out_path)))
        for top in dict.fromkeys(v.scope[0] for v in header.vars if v.scope):
            save.treeopen(top)
        save.sst_expanded(True)
        save.signals_width(max([len(v.name) for v in header.vars] + [16]) * 8 + 40)
        for label, chosen in layout.items():
            names = written[label] = []
            with save.group(label):
                for v in chosen:
                    name = v.gtkw_name
                    names.append(name)
                    if v.is_real:
                        save.trace(name, datafmt="real",
                                   extraflags=GTKWFlag.analog_interpolated)
                        for _ in range(analog_height - 1):
                            save.blank(analog_extend=True)
                    elif v.is_string or v.size <= 1:
                        save.trace(name)
                    else:
                        save.trace(name, datafmt=datafmt)
    return written
