"""Reading VCD files: the declarations and value changes of any VCD (display text of values:
:mod:`tb.io.vcd_text`, whose :func:`format_value` and :func:`printable` are re-exported here).

:func:`read_vcd` and :func:`read_vcd_header` stream one pass over the file with
:class:`VcdReader`, a small parser of the IEEE 1364 VCD format plus the GTKWave ``string``
extension. It reads what Amaranth, pyvcd, Icarus Verilog, Verilator and GTKWave write: ``$var``
of any type, vectors with a separate bit-select (``data [7:0]``), aliases (several names for one
identifier), ``b``/``r``/``s`` value changes, ``x``/``z``/other 9-state characters,
``$dumpvars``/``$dumpall``/``$dumpon``/``$dumpoff`` blocks and ``$comment`` anywhere,
gzip-compressed files, and pipes (``cat f.vcd | swarmpid waves /dev/stdin``). Malformed input
raises :class:`VcdError` (a :class:`ValueError`) with a one-line message
``"<file>:<line>: <what>"``, its control characters escaped (:func:`printable`).

Hostile files end in bounded memory and time: every line, header block, scope depth, vector
width, timestamp, the header as a whole and the value changes a caller keeps have a stated limit
(the ``MAX_*`` constants below, each generous for what simulators write); past one the reader
raises :class:`VcdError` naming the file, the line and the limit. Only the time to stream a
huge but well-formed file grows with its size (memory does not).

Why not vcdvcd (which the tests use as an independent check of what is written): it drops
``string`` value changes (Amaranth's FSM states and enums), cannot open gzip files, accepts most
malformed files silently and never returns on an unterminated ``$comment``; it is no faster.
The measurement is in docs/architecture.md, section "VCD reading".
"""

import fnmatch
import math
import os
import re
import sys
import zlib
from bisect import bisect_left, bisect_right
from dataclasses import dataclass

from tb.io.stream import open_text
from tb.io.vcd_text import format_value, printable
from tb.io.vcd_time import MAX_TIME_DIGITS, Timescale

__all__ = ["VcdError", "VcdVar", "VcdFile", "VcdReader", "DEFAULT_SCOPE_TYPE",
           "MAX_LINE_CHARS", "MAX_BLOCK_CHARS", "MAX_SCOPE_DEPTH", "MAX_VAR_WIDTH",
           "MAX_HEADER_BYTES", "MAX_KEPT_BYTES", "MAX_TIME_DIGITS",
           "read_vcd", "read_vcd_header", "format_value", "printable"]

#: at most this many characters in one line: writers put a declaration or a value change on a
#: line (the widest vector takes 64 Ki); bounds one line's text and tokens (/dev/zero, a sparse
#: file or a gzip bomb is one endless line)
MAX_LINE_CHARS = 1 << 20
#: at most this many characters in one header block (``$comment`` ... ``$end``, ``$var``, ...);
#: a ``$comment`` after ``$enddefinitions`` is skipped, not kept, so it has no limit
MAX_BLOCK_CHARS = 1 << 20
#: at most this many nested ``$scope``; real designs nest a few dozen deep
MAX_SCOPE_DEPTH = 1000
#: at most this many bits in a ``$var`` and in a vector value: the width every Verilog tool must
#: support (IEEE 1364: "at least 65536 bits"); Amaranth, Icarus and Verilator stay within it
MAX_VAR_WIDTH = 1 << 16
#: at most this much memory (an estimate, bytes) for the header's signals and scopes: some
#: 200 000 signals, so a few MB of declarations cannot take gigabytes (each scope keeps its
#: whole path, a hundred thousand nested ones would take a tuple each of up to that depth)
MAX_HEADER_BYTES = 96 << 20
#: at most this much memory (an estimate, bytes) for the value changes :func:`read_vcd` keeps
#: (the selected signals' in the selected time window): a million or more changes; streaming
#: (:meth:`VcdReader.changes`, the signal listing) keeps none and has no such limit
MAX_KEPT_BYTES = 96 << 20
# memory estimates: per signal (VcdVar, names, declaration, change counter), per scope (plus
# a pointer per level of its path), per kept change (two list slots; the value's text)
_VAR_COST = 400
_SCOPE_COST = 200
_CHANGE_COST = 24
_STR_COST = 56


class VcdError(ValueError):
    """A VCD file that cannot be read or combined; the message is one line (control and other
    non-printable characters escaped)."""

    def __init__(self, message):
        super().__init__(printable(" ".join(str(message).splitlines())))


@dataclass(frozen=True, slots=True)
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
        """Whether the var holds reals (``real``, ``realtime``, ``shortreal``)."""
        return self.var_type in ("real", "realtime", "shortreal")

    @property
    def is_string(self):
        """Whether the var holds strings (GTKWave's extension; Amaranth's FSM states, enums)."""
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
#: the scope type of a ``$scope`` that names none (``$scope top $end``)
DEFAULT_SCOPE_TYPE = "module"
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
    declarations : list of tuple
        The header's scopes and vars in file order: ``("scope", path)`` (a tuple of names) or
        ``("var", VcdVar)``; what :func:`~tb.io.vcd_write.merge_vcd_files` rebuilds headers from.
    """

    def __init__(self, path):
        self.path = os.fspath(path)
        self.timescale = None
        self.date = ""
        self.version = ""
        self.comments = []
        self.vars = []
        self.scope_types = {}
        self.declarations = []
        self.end_time = None
        self.change_counts = {}
        self._changes = {}     # ident -> ([times], [value tokens])
        self._loaded = None    # the identifiers whose changes were loaded (None: all)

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
                raise ValueError(f"no signal in {printable(self.path)} matches {pattern!r}")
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
            if self.change_counts.get(ident) and self._loaded is not None \
                    and ident not in self._loaded:
                raise KeyError(f"changes of {ident!r} were not loaded (see read_vcd's signals)")
            return [], []
        return entry

    def changes(self, var):
        """``[(time, value token), ...]`` of a var (or identifier); ``[]`` if it never changes.
        Tokens are as in the file: ``"0"``, ``"b1010"``, ``"r1.5"``, ``"sIDLE"``.
        :class:`KeyError` if its changes were not loaded; only those kept if they were read
        with a ``window`` (see :func:`read_vcd`)."""
        times, values = self._entry(var)
        return list(zip(times, values))

    def value_at(self, var, time):
        """The value token of ``var`` at ``time`` (VCD units, int or Fraction): the last change
        at or before it, ``None`` before the first change. :class:`KeyError` if its changes
        were not loaded."""
        times, values = self._entry(var)
        i = bisect_right(times, time)
        return values[i - 1] if i else None


class VcdReader:
    """One streaming pass over a VCD (plain or gzip, a file or a pipe): first
    :meth:`read_header`, then :meth:`changes`; use as a context manager (it closes the file).

    Memory stays bounded: the file is read line by line (each at most :data:`MAX_LINE_CHARS`)
    and nothing is kept but the header (at most :data:`MAX_HEADER_BYTES`).

    Parameters
    ----------
    path : str or os.PathLike
        A file, or a pipe or FIFO (read once, as it comes: a FIFO waits for its writer as
        ``cat`` does; SIGINT/SIGTERM end the wait).

    Attributes
    ----------
    header : VcdFile
        Filled in by :meth:`read_header` (``end_time`` and ``change_counts`` by
        :meth:`changes`, once exhausted).
    end_time : int or None
        The latest timestamp seen so far by :meth:`changes`.

    Raises
    ------
    OSError
        When the file cannot be opened.
    """

    def __init__(self, path):
        self.path = os.fspath(path)
        self.lineno = 0
        self._file = open_text(self.path)
        self._tokens = self._gen_tokens()
        self.header = VcdFile(self.path)
        self.end_time = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self._file.close()

    def _gen_tokens(self):
        readline = self._file.readline
        limit = MAX_LINE_CHARS + 1          # the line and its newline
        try:
            while True:
                line = readline(limit)
                if not line:
                    return
                self.lineno += 1
                if len(line) == limit and line[-1] != "\n":
                    self.error(f"a line longer than {MAX_LINE_CHARS} characters (the limit; "
                               f"not a VCD file, or a damaged one)")
                yield from line.split()
        except (EOFError, OSError, zlib.error) as exc:   # a damaged .gz, an unreadable file
            raise VcdError(f"{self.path}: cannot read: {exc}") from None

    def error(self, what):
        """Raise :class:`VcdError` ``"<file>:<line>: <what>"`` at the current line."""
        raise VcdError(f"{self.path}:{self.lineno}: {what}")

    def _until_end(self, keyword, keep=True, bounded=True):
        """The tokens up to ``$end`` (``keep``); a header block is at most
        :data:`MAX_BLOCK_CHARS` long even when skipped (an unknown keyword followed by an
        endless stream would otherwise be read for ever); ``bounded=False`` only for a
        ``$comment`` among the value changes, which a reader of the changes reads anyway."""
        parts = []
        size = 0
        for tok in self._tokens:
            if tok == "$end":
                return parts
            if tok in _KEYWORDS and keyword not in ("$comment", "$date", "$version"):
                break          # e.g. "$var wire 1 ! a" with the next "$var" on the next line
            if bounded:
                size += len(tok) + 1
                if size > MAX_BLOCK_CHARS:
                    self.error(f"{keyword} longer than {MAX_BLOCK_CHARS} characters (the "
                               f"limit), or without $end")
            if keep:
                parts.append(tok)
        self.error(f"{keyword} without $end")

    def _charge(self, cost):
        self._header_cost += cost
        if self._header_cost > MAX_HEADER_BYTES:
            h = self.header
            self.error(f"the header declares more than the reader's limit of "
                       f"{MAX_HEADER_BYTES >> 20} MiB of signals and scopes ({len(h.vars)} "
                       f"signals, {len(self._interned)} scopes so far)")

    def read_header(self):
        """Parse the declarations up to ``$enddefinitions``.

        Returns
        -------
        VcdFile
            :attr:`header`, without value changes.

        Raises
        ------
        VcdError
            For a malformed or cut-off header, a file that is not a VCD, or one past a limit.
        """
        h = self.header
        paths = [()]               # the open scopes' paths: each var shares its scope's tuple
        self._interned = {}        # path -> the one tuple of that path
        self._header_cost = 0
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
                self._charge(len(text) + _STR_COST)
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
                    self.error(f"bad $timescale {_short(text)}")
            elif tok == "$scope":
                parts = self._until_end(tok)
                if len(parts) == 2:
                    kind, name = parts
                elif len(parts) == 1:
                    kind, name = DEFAULT_SCOPE_TYPE, parts[0]
                else:
                    self.error(f"bad $scope {_short(' '.join(parts))}")
                if len(paths) > MAX_SCOPE_DEPTH:
                    self.error(f"$scope {_short(name)} nested more than {MAX_SCOPE_DEPTH} deep "
                               f"(the limit)")
                path = paths[-1] + (name,)
                shared = self._interned.get(path)
                self._charge(72)            # the declaration entry
                if shared is None:
                    self._charge(_SCOPE_COST + 8 * len(path) + len(name) + len(kind))
                    shared = self._interned[path] = path
                    h.scope_types[path] = kind
                paths.append(shared)
                h.declarations.append(("scope", shared))
            elif tok == "$upscope":
                self._until_end(tok)
                if len(paths) == 1:
                    self.error("$upscope without an open $scope")
                paths.pop()
            elif tok == "$var":
                parts = self._until_end(tok)
                if len(parts) < 4:
                    self.error(f"bad $var {_short(' '.join(parts))}: needs type, size, "
                               f"identifier and name")
                kind, size, ident, name = parts[:4]
                if not (size.isascii() and size.isdigit()):
                    self.error(f"bad $var size {_short(size)} for {_short(name)}")
                if len(size) > 9 or int(size) > MAX_VAR_WIDTH:
                    self.error(f"$var {_short(name)} is {_clip(size, 20)} bits wide; the limit "
                               f"is {MAX_VAR_WIDTH}")
                select = "".join(parts[4:])
                self._charge(_VAR_COST + len(kind) + len(ident) + len(name) + len(select))
                var = VcdVar(paths[-1], name, sys.intern(kind), int(size), ident, select)
                h.vars.append(var)
                h.declarations.append(("var", var))
            elif tok.startswith("$"):
                self._until_end(tok, keep=False)   # $attrbegin, $timezero, ...: not needed
            else:
                self.error(f"unexpected {_short(tok)} in the header")
        else:
            if not seen_any:
                raise VcdError(f"{self.path}: empty file, not a VCD")
            self.error("no $enddefinitions (not a VCD file, or its header is cut off)")
        if len(paths) > 1:
            self.error(f"$scope {_clip('.'.join(paths[-1]), 200)} is never closed")
        del self._interned
        return h

    def changes(self, wanted=None):
        """Yield ``(time, ident, value token)`` of the value changes, in file order.

        Parameters
        ----------
        wanted : set of str, optional
            Identifiers to yield; all by default. Every change is checked and counted
            (``header.change_counts``) either way.

        Raises
        ------
        VcdError
            For a malformed value change, a bad or backward timestamp (times are ASCII decimal
            digits, at most :data:`MAX_TIME_DIGITS`), an undeclared identifier, a vector wider
            than :data:`MAX_VAR_WIDTH` bits.
        """
        known = {v.ident for v in self.header.vars}
        counts = self.header.change_counts
        for ident in known:
            counts[ident] = 0
        t = 0
        self.end_time = 0
        tokens = self._tokens
        max_vector = MAX_VAR_WIDTH + 1
        for tok in tokens:
            c = tok[0]
            if c == "#":
                digits = tok[1:]
                # int() would take "1_000", " 12", "+5" and Arabic-Indic or other digits
                if not (digits.isascii() and digits.isdigit()):
                    self.error(f"bad timestamp {_short(tok)} (VCD times are decimal digits "
                               f"0-9)")
                if len(digits) > MAX_TIME_DIGITS:
                    self.error(f"timestamp {_short(tok)} has more than {MAX_TIME_DIGITS} "
                               f"digits (the limit)")
                nt = int(digits)
                if nt < t:
                    self.error(f"time goes backwards ({tok} after #{t})")
                t = self.end_time = nt
                continue
            if c == "$":
                if tok == "$comment":
                    self._until_end(tok, keep=False, bounded=False)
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
                    if len(tok) > max_vector:
                        self.error(f"vector value of {len(tok) - 1} bits for {_short(ident)}; "
                                   f"the limit is {MAX_VAR_WIDTH}")
                elif c in "rR":
                    try:
                        float(tok[1:])
                    except ValueError:
                        self.error(f"bad real value {_short(tok)}")
                value = tok
            else:
                self.error(f"bad value change {_short(tok)}")
            if ident not in known:
                self.error(f"value change for undeclared identifier {_short(ident)}")
            counts[ident] += 1
            if wanted is None or ident in wanted:
                yield t, ident, value
        self.header.end_time = self.end_time


def _short(tok, n=40):
    return repr(_clip(tok, n))


def _clip(text, n):
    return text if len(text) <= n else text[:n] + "..."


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
    with VcdReader(path) as r:
        return r.read_header()


def read_vcd(path, signals=None, *, window=None, at=None):
    """Read a VCD: its declarations and the value changes of ``signals``.

    Parameters
    ----------
    path : str or os.PathLike
    signals : iterable of str or VcdVar, optional
        Globs/names (as :meth:`VcdFile.select`) or vars whose changes to keep; all by default.
        The whole file is checked either way, and every identifier's change count is recorded.
    window : (lo, hi) or callable, optional
        Keep only what :meth:`VcdFile.value_at` needs for times from ``lo`` to ``hi`` (VCD
        units; ``hi`` ``None`` for the end): of the changes before ``lo`` only each signal's
        last one, none after ``hi``. A callable is given the header (:class:`VcdFile`) and
        returns the pair, for windows given in units that need the file's timescale.
    at : iterable of times, or callable, optional
        Keep only what :meth:`VcdFile.value_at` needs at these times (VCD units): per signal
        at most one change per time. A callable is given the header, as for ``window``.

    Raises
    ------
    VcdError
        For malformed content (one line: file, line number, what is wrong), or when the kept
        changes would pass :data:`MAX_KEPT_BYTES`; ValueError when a glob matches nothing;
        OSError when the file cannot be opened.
    """
    with VcdReader(path) as r:
        vcd = r.read_header()
        wanted = None
        if signals is not None:
            signals = list(signals)
            patterns = [s for s in signals if not isinstance(s, VcdVar)]
            chosen = [s for s in signals if isinstance(s, VcdVar)]
            if patterns:
                chosen += vcd.select(patterns)
            wanted = {v.ident for v in chosen}
        vcd._loaded = wanted
        lo, hi = (window(vcd) if callable(window) else window) if window else (None, None)
        # times in the file are ints: compare with ints (a Fraction compares a hundred times
        # slower); the last change at or before s is the last one at or before floor(s)
        lo = None if lo is None else math.ceil(lo)
        hi = None if hi is None else math.floor(hi)
        samples = None
        if at is not None:
            samples = sorted(math.floor(s) for s in (at(vcd) if callable(at) else at))
            hi = samples[-1] if samples and (hi is None or samples[-1] < hi) else hi
        store = vcd._changes
        kept = 0
        for t, ident, value in r.changes(wanted):
            if hi is not None and t > hi:
                continue
            entry = store.get(ident)
            if entry is None:
                entry = store[ident] = ([], [])
            times, values = entry
            if samples is not None and times and (
                    bisect_left(samples, times[-1]) == bisect_left(samples, t)):
                # no sample time from the last kept change up to this one: it is not needed
                kept += max(0, len(value) - len(values[-1]))
                times[-1], values[-1] = t, value
            elif lo is not None and t < lo and times:
                kept += max(0, len(value) - len(values[-1]))
                times[-1], values[-1] = t, value       # only the last change before lo
            else:
                kept += _CHANGE_COST + (len(value) + _STR_COST if len(value) > 1 else 0)
                times.append(t)
                values.append(value)
            if kept > MAX_KEPT_BYTES:
                r.error(f"the value changes to keep pass the reader's limit of "
                        f"{MAX_KEPT_BYTES >> 20} MiB (over {sum(len(e[0]) for e in store.values())}"
                        f" changes of {len(store)} signals so far): select fewer signals or a "
                        f"shorter time range")
    return vcd
