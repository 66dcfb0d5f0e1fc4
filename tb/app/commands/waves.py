"""Inspect a VCD file: list its signals, print values at given times or as a table over a range.

Works on VCDs from any tool (Amaranth, pyvcd, Icarus Verilog, Verilator, GTKWave), including
``real`` and ``string`` variables and gzip-compressed files.

Examples::

    swarmpid waves waves/run.vcd                                  # list the signals
    swarmpid waves waves/run.vcd --signals 'analog.motor.*'       # list only some
    swarmpid waves waves/run.vcd --signals '*.cnt,*fsm_state' --at 1us,2.5us
    swarmpid waves waves/run.vcd --signals 'analog.*' --from 0 --to 3ms --step 100us

Times take a unit (``s``, ``ms``, ``us``, ``ns``, ``ps``, ``fs``: ``12us``, ``3.5ms``); a plain
number is in the file's VCD time units (and must be at least one of them: ``1.5e-3`` is
refused, not read as a fraction of a femtosecond). In a VCD of ``swarmpid demo`` or ``swarmpid
scenario``, whose header records the run's time bases (the listing shows them), times may also
be given in clock cycles (``2500ticks``; one tick is 1 us on the time axis by default) and in
the paper's time equivalents (``6te``, one PSO iteration: particles x window ticks); the analog
nets are drawn on the clock's axis, each tick standing for a channel's own analog time (motor
0.8 ms, thermal 0.4 s, gyro 0.4 ms by default). A value is the last change at or before the
time; ``-`` means the signal has no value yet. Rows and columns follow the order of
``--signals`` (the listing keeps the file's order); ``--radix hex`` shows ``0x1f``.

FILE may be a pipe (``zcat f.vcd.gz | swarmpid waves /dev/stdin``) or a FIFO, read once as it
comes (a FIFO with no writer yet is waited for, as ``cat`` waits, with a line on stderr after
half a second). Hostile or broken files end with one line and exit status 2, in bounded memory: the
reader's limits (:mod:`tb.io.vcd_read`: line length, header block, scope depth, vector width,
timestamp digits, header and kept-changes memory) and, here, :data:`MAX_STEP_ROWS` and
:data:`MAX_TABLE_CHARS`. Control characters in names and values are shown escaped
(``\\x1b``), never sent to the terminal.
"""

import argparse
import os
import stat
import sys
import threading
from fractions import Fraction

from tb.app.errors import UsageError
from tb.io.stdout import write_stdout
from tb.io.vcd_read import format_value, printable, read_vcd
from tb.io.vcd_time import (TIME_BASE_UNITS, TIME_UNITS, TimeBase, format_time, parse_time,
                            to_vcd_units)

#: at most this many rows from --step (a typo such as --step 1fs would print for ever)
MAX_STEP_ROWS = 100_000
#: at most this many characters of output (a table is checked whole before anything is
#: printed): a million rows of a few signals; more is not for reading, and a few MB of VCD can
#: ask for gigabytes (thousands of 65536-bit vectors in binary)
MAX_TABLE_CHARS = 64 << 20


def add_arguments(parser):
    # options without a value of their own use SUPPRESS so that --help does not say "None"
    none = argparse.SUPPRESS
    parser.add_argument("file", metavar="FILE", help="the VCD file (may be gzip-compressed)")
    parser.add_argument("--signals", metavar="GLOB[,GLOB...]", action="append", default=none,
                        help="signals to show: fnmatch globs on the full hierarchical name "
                             "(e.g. 'bench.top.*', '*.u'); repeatable; default: all")
    parser.add_argument("--at", metavar="TIME[,TIME...]", default=none,
                        help="print the values at these times (one row per signal)")
    parser.add_argument("--from", dest="t_from", metavar="T0", default=none,
                        help="start of a table over a range (default: 0)")
    parser.add_argument("--to", dest="t_to", metavar="T1", default=none,
                        help="end of a table over a range (default: the end of the file)")
    parser.add_argument("--step", metavar="DT", default=none,
                        help="one table row every DT (default: one row per change)")
    parser.add_argument("--radix", choices=("dec", "hex", "bin"), default="dec",
                        help="how bit vectors are shown")
    parser.add_argument("--unit", choices=TIME_UNITS, default=none,
                        help="show all times in this unit (default: a fitting unit per time)")


def _split(values):
    out = []
    for value in values or ():
        out.extend(p.strip() for p in value.split(",") if p.strip())
    return out


def _parse_times(option, text):
    parts = [p.strip() for p in text.split(",")]
    if not all(parts):
        raise UsageError(f"{option} needs a time or a comma-separated list of times, "
                         f"not {text!r}")
    try:
        return [(p, parse_time(p)) for p in parts]
    except ValueError as exc:
        raise UsageError(f"{option}: {exc}") from None


def _to_units(option, parsed, vcd):
    text, value = parsed
    try:
        base = _time_base(vcd) if value[1] in TIME_BASE_UNITS else None
        return to_vcd_units(value, vcd.timescale, base)
    except ValueError as exc:
        raise UsageError(f"{option} {text}: {exc}") from None


def _time_base(vcd):
    """The time base in ``vcd``'s header comments (:class:`TimeBase`), or ``None``; looked up
    once per header (a time list can be long, a header's comments large)."""
    key = id(vcd.comments)
    if _BASES.get(key, (None,))[0] is not vcd.comments:
        _BASES.clear()
        _BASES[key] = (vcd.comments, TimeBase.from_comments(vcd.comments))
    return _BASES[key][1]


_BASES = {}


def _table(path, make_rows, head=""):
    """The lines of a table: left-aligned columns separated by two spaces, trailing spaces
    trimmed, after ``head``. ``make_rows()`` gives the rows (lists of str) and is called twice:
    once to measure the columns (and refuse a table over :data:`MAX_TABLE_CHARS` before
    anything is printed), once to print, so that memory stays that of one row."""
    widths = []
    line = 0           # the widest line so far
    size = len(head)
    for n, row in enumerate(make_rows(), 1):
        if not widths:
            widths = [0] * len(row)
        for i, cell in enumerate(row):
            if len(cell) > widths[i]:
                line += len(cell) - widths[i]
                widths[i] = len(cell)
        if n * (line + 2 * len(widths) - 1) + size > MAX_TABLE_CHARS:
            raise UsageError(f"{printable(path)}: the output would pass the limit of "
                             f"{MAX_TABLE_CHARS >> 20} MiB ({n} rows of {len(widths)} columns "
                             f"so far): select fewer signals (--signals) or times")

    def lines():
        if head:
            yield head
        for row in make_rows():
            yield "  ".join(cell.ljust(w) for cell, w in zip(row, widths)).rstrip() + "\n"
    return lines()


def _write(lines):
    chunk, size = [], 0
    for text in lines:
        chunk.append(text)
        size += len(text)
        if size > 1 << 16:
            write_stdout("".join(chunk))
            chunk, size = [], 0
    write_stdout("".join(chunk))


def _note_when_a_fifo_waits(path):
    """A named FIFO: opening it waits for a writer (as ``cat`` does). If the read has not
    opened it half a second later, say so on stderr, so that the wait does not look like a
    hang. Returns the timer (cancel it when the read is done), or None for anything else."""
    try:
        if not stat.S_ISFIFO(os.stat(path).st_mode):
            return None
        target = os.path.realpath(path)
    except OSError:
        return None             # the read itself reports what is wrong

    def note():
        try:
            held = any(os.path.realpath(f"/proc/self/fd/{fd}") == target
                       for fd in os.listdir("/proc/self/fd"))
        except OSError:
            held = False
        if not held:
            print(f"swarmpid waves: waiting for a writer on {printable(path)} (a named pipe; "
                  f"Ctrl-C to stop)", file=sys.stderr, flush=True)

    timer = threading.Timer(0.5, note)
    timer.daemon = True
    timer.start()
    return timer


def run(args):
    opt = {name: getattr(args, name, None)
           for name in ("signals", "at", "t_from", "t_to", "step", "unit")}
    radix = getattr(args, "radix", "dec")
    patterns = _split(opt["signals"])
    if opt["signals"] is not None and not patterns:
        raise UsageError("--signals needs at least one glob")
    at, t_from, t_to, step = (
        _parse_times(option, opt[name]) if opt[name] is not None else None
        for option, name in (("--at", "at"), ("--from", "t_from"), ("--to", "t_to"),
                             ("--step", "step")))
    ranged = t_from is not None or t_to is not None or step is not None
    if at is not None and ranged:
        raise UsageError("--at cannot be combined with --from/--to/--step")
    for option, value in (("--from", t_from), ("--to", t_to), ("--step", step)):
        if value is not None and len(value) != 1:
            raise UsageError(f"{option} takes one time, not a list")

    if not os.path.exists(args.file):
        raise UsageError(f"no such file: {printable(args.file)}")
    timer = _note_when_a_fifo_waits(args.file)
    try:
        return _show(args, patterns, at, t_from, t_to, step, ranged, radix, opt["unit"])
    finally:
        if timer is not None:
            timer.cancel()


def _show(args, patterns, at, t_from, t_to, step, ranged, radix, unit):
    """The listing or the table of ``args.file`` on stdout; the exit status."""
    if at is None and not ranged:
        lines = _listing(args.file, patterns)
    else:
        # what to keep while reading: only the changes the table can show
        def at_times(header):
            return [_to_units("--at", p, header) for p in at]

        def window(header):
            return (_to_units("--from", t_from[0], header) if t_from else 0,
                    _to_units("--to", t_to[0], header) if t_to else None)

        # one pass; keeps only what is shown
        if at is not None:
            vcd = read_vcd(args.file, patterns or None, at=at_times)
        else:
            vcd = read_vcd(args.file, patterns or None, window=window)
        chosen = _in_pattern_order(vcd, patterns) if patterns else list(vcd.vars)
        if not chosen:
            raise UsageError(f"{printable(args.file)} declares no signals")
        if at is not None:
            lines = _values_at(vcd, chosen, [_to_units("--at", p, vcd) for p in at], radix,
                               unit)
        else:
            start = _to_units("--from", t_from[0], vcd) if t_from else Fraction(0)
            end = _to_units("--to", t_to[0], vcd) if t_to else Fraction(vcd.end_time)
            dt = _to_units("--step", step[0], vcd) if step else None
            if end < start:
                raise UsageError(f"--to {format_time(end, vcd.timescale)} is before --from "
                                 f"{format_time(start, vcd.timescale)}")
            if dt is not None and dt <= 0:
                raise UsageError(f"--step must be a positive time, not {step[0][0]!r}")
            lines = _range_table(vcd, chosen, start, end, dt, radix, unit)
    try:
        _write(lines)
    except BrokenPipeError:
        # `swarmpid waves ... | head`: the reader has all it wants; not an error
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    return 0


def _in_pattern_order(vcd, patterns):
    """The vars ``patterns`` select, in the order of the patterns (each pattern's in file
    order), each once."""
    vcd.select(patterns)                 # one-line error for a pattern that matches nothing
    chosen, seen = [], set()
    for pattern in patterns:
        for var in vcd.vars:
            if var not in seen and var.matches(pattern):
                seen.add(var)
                chosen.append(var)
    return chosen


def _width(var):
    return "-" if var.is_string else str(var.size)


def _listing(path, patterns):
    vcd = read_vcd(path, signals=[])     # whole file checked, change counts, no values kept
    chosen = vcd.select(patterns) if patterns else vcd.vars
    ts = vcd.timescale
    end = format_time(vcd.end_time, ts)
    summary = (f"{printable(path)}: timescale {ts if ts else 'none (plain VCD time units)'}, "
               f"end {end}, {len(vcd.vars)} signals")
    if patterns:
        summary += f", {len(chosen)} selected"
    base = TimeBase.from_comments(vcd.comments)
    if base is not None and ts is not None:
        tick = format_time(to_vcd_units((1, "ticks"), ts, base), ts)
        summary += (f"\ntime bases: 1 tick (clock cycle) = {tick}, 1 te (time equivalent) = "
                    f"{base.te_ticks} ticks")
        if base.channels:
            summary += "; one tick stands for " + ", ".join(
                f"{printable(name)} {format_time(seconds / ts.seconds, ts)}"
                for name, seconds in base.channels) + " of analog time"
    first = {}
    for var in vcd.vars:
        first.setdefault(var.ident, var)

    def rows():
        yield ("SIGNAL", "TYPE", "WIDTH", "CHANGES", "")
        for var in chosen:
            alias = first[var.ident]
            note = f"alias of {printable(alias.full_name)}" if alias is not var else ""
            yield (printable(var.full_name), printable(var.var_type), _width(var),
                   str(vcd.change_counts.get(var.ident, 0)), note)
    return _table(path, rows, summary + "\n")


def _time(t, vcd, unit):
    return format_time(t, vcd.timescale, unit if vcd.timescale else None)


def _values_at(vcd, chosen, times, radix, unit=None):
    def rows():
        yield ["SIGNAL"] + ["@" + _time(t, vcd, unit) for t in times]
        for var in chosen:
            yield [printable(var.full_name)] + [format_value(var, vcd.value_at(var, t), radix)
                                                for t in times]
    return _table(vcd.path, rows)


def _range_table(vcd, chosen, start, end, dt, radix, unit=None):
    if dt is None:
        times = {start}
        for var in chosen:
            for t, _ in vcd.changes(var):
                if start <= t <= end:
                    times.add(t)
        times = sorted(times)
    else:
        count = int((end - start) / dt) + 1
        if count > MAX_STEP_ROWS:
            raise UsageError(f"--step {format_time(dt, vcd.timescale)} gives {count} rows from "
                             f"{format_time(start, vcd.timescale)} to "
                             f"{format_time(end, vcd.timescale)}; at most {MAX_STEP_ROWS}")
        times = [start + k * dt for k in range(count)]
    def rows():
        yield ["TIME"] + [printable(v.full_name) for v in chosen]
        previous = None
        for t in times:
            cells = [format_value(var, vcd.value_at(var, t), radix) for var in chosen]
            if dt is None and cells == previous:
                continue  # a change that changed nothing shown (e.g. a re-dumped value)
            previous = cells
            yield [_time(t, vcd, unit)] + cells
    return _table(vcd.path, rows)
