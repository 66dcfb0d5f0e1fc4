"""VCD times: the ``$timescale`` and times as text such as ``"12us"``.

Times inside a VCD are integers in units of its ``$timescale``; these helpers convert between
those and text (:func:`parse_time`, :func:`to_vcd_units`, :func:`format_time`), exactly (with
:class:`~fractions.Fraction`), so a time given in ``us`` lands on the right VCD tick.

The three time bases of a swarmpid run (:class:`TimeBase`, recorded in the header of the VCDs
that ``swarmpid demo`` and ``swarmpid scenario`` write, as a ``$comment``):

* **clock cycles** (``ticks``): one clock cycle of the core is one sample tick of every
  channel; on the VCD's time axis it lasts ``tick_seconds`` (1 us by default), so ``12ms`` in
  such a VCD is tick 12000;
* **analog seconds per tick, per channel**: what one tick stands for in each channel's own
  physics (motor 0.8 ms, thermal 0.4 s, gyro 0.4 ms with the default 250-tick window): the
  analog nets are drawn on the clock's axis, not in their physical time;
* **time equivalents** (``te``): the paper's unit, one PSO iteration, ``particles x window``
  ticks.

``swarmpid waves`` takes times in all of them: ``12ms`` (the VCD's axis), ``2500ticks``,
``6te``.
"""

import decimal
import re
from fractions import Fraction
from typing import NamedTuple

from tb.io.vcd_text import int_to_decimal

__all__ = ["TIME_UNITS", "TIME_BASE_UNITS", "MAX_TIME_DIGITS", "MAX_TIME_EXPONENT",
           "Timescale", "TimeBase", "parse_time", "to_vcd_units", "format_time", "best_unit"]

#: at most this many digits in a time: a VCD timestamp (64-bit simulators write at most 20
#: digits; merging scales by at most 10^17, 1 s to 1 fs) or the number of a time given as text
#: (``--at``). More is a hostile or broken file; it also keeps the exact arithmetic fast.
MAX_TIME_DIGITS = 40
#: at most this exponent (either sign) in a time given as text (``1e-3s``, ``5e20fs``): with
#: :data:`MAX_TIME_DIGITS` it bounds every number this module computes (``1e999999999`` would
#: take for ever as an exact fraction)
MAX_TIME_EXPONENT = 40

#: unit -> power of ten of one unit in seconds
_UNIT_EXP = {"s": 0, "ms": -3, "us": -6, "ns": -9, "ps": -12, "fs": -15}
#: the time units, largest first
TIME_UNITS = tuple(_UNIT_EXP)
#: the units of a swarmpid run's time base (:class:`TimeBase`): clock cycles, time equivalents
TIME_BASE_UNITS = ("ticks", "te")
_UNIT_ALIASES = {"µs": "us", "μs": "us", "sec": "s", "tick": "ticks"}
# ASCII digits only (\d would take Arabic-Indic and other digits too); magnitude 1, 10 or 100
_TIMESCALE_RE = re.compile(r"\s*(1|10|100)\s*([a-zA-Zµμ]+)\s*\Z", re.ASCII)


class Timescale(NamedTuple):
    """A VCD ``$timescale``: ``magnitude`` (a power of ten: 1, 10, 100) times ``unit``."""

    magnitude: int
    unit: str

    @classmethod
    def parse(cls, text):
        """``"1 ns"``, ``"10ps"``, ``"1fs"`` -> :class:`Timescale`; else :class:`ValueError`."""
        m = _TIMESCALE_RE.match(str(text))
        unit = m and _UNIT_ALIASES.get(m.group(2), m.group(2).lower())
        if not m or unit not in _UNIT_EXP:
            raise ValueError(f"Timescale must be 1, 10 or 100 and a unit (s, ms, us, ns, ps, "
                             f"fs) such as '1 ns', not {_short(text)}")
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


def _short(text, n=40):
    text = str(text)
    return repr(text if len(text) <= n else text[:n] + "...")


# ASCII digits only, no "_" (Fraction("1_000") and int("١٢") would accept them)
_TIME_RE = re.compile(r"\s*((\d+(?:\.\d*)?|\.\d+)(?:[eE]([+-]?\d+))?)\s*([a-zA-Zµμ]*)\s*\Z",
                      re.ASCII)


def parse_time(text):
    """Parse a time such as ``"12us"``, ``"3.5 ms"``, ``"100ns"`` or ``"250"``.

    Returns
    -------
    (Fraction, str or None)
        The number (exact) and its unit (one of s, ms, us, ns, ps, fs, or ``ticks``, ``te`` of
        a :class:`TimeBase`), or ``None`` for a plain number, which means VCD time units.

    Raises
    ------
    ValueError
        For anything else (negative numbers, unknown units), with a one-line message.
    """
    m = _TIME_RE.match(str(text))
    unit = None
    if m and m.group(4):
        unit = _UNIT_ALIASES.get(m.group(4), m.group(4).lower())
    if not m or (unit is not None and unit not in _UNIT_EXP and unit not in TIME_BASE_UNITS):
        raise ValueError(f"bad time {_short(text)}: use a non-negative number with an optional "
                         f"unit s, ms, us, ns, ps, fs, ticks or te (e.g. 12us, 3.5ms, 2500ticks, "
                         f"6te); a plain number is in VCD time units")
    digits = len(m.group(2)) - ("." in m.group(2))
    exponent = m.group(3)
    if digits > MAX_TIME_DIGITS or (exponent is not None and (
            len(exponent.lstrip("+-")) > 6 or abs(int(exponent)) > MAX_TIME_EXPONENT)):
        raise ValueError(f"bad time {_short(text)}: at most {MAX_TIME_DIGITS} digits and an "
                         f"exponent of at most {MAX_TIME_EXPONENT} either way")
    return Fraction(m.group(1)), unit


def to_vcd_units(time, timescale, timebase=None):
    """Convert a time to (exact, possibly fractional) VCD time units.

    ``time`` is text for :func:`parse_time`, or a ``(value, unit)`` pair it returned.
    A time with a unit needs a ``timescale`` (:class:`Timescale`), ``ticks`` and ``te`` also a
    ``timebase`` (:class:`TimeBase`). A plain number is returned as it is, unless it is less
    than one VCD time unit (``1.5e-3``, most likely meant in seconds): :class:`ValueError`.
    """
    value, unit = parse_time(time) if isinstance(time, str) else time
    if unit is None:
        if 0 < value < 1:
            scale = f"{timescale} here" if timescale is not None else "no $timescale here"
            raise ValueError(f"a plain number counts VCD time units ({scale}) and "
                             f"{_fmt_number(value)} is less than one: give a unit (s, ms, us, "
                             f"ns, ps, fs, ticks, te)")
        return Fraction(value)
    if timescale is None:
        raise ValueError(f"the file has no $timescale: give times as plain numbers (VCD time "
                         f"units), not with a unit ({_fmt_number(value)}{unit})")
    if unit in TIME_BASE_UNITS:
        if timebase is None:
            raise ValueError(f"the file's header has no swarmpid time base (the $comment that "
                             f"swarmpid demo and scenario write): {unit} cannot be converted; "
                             f"give s, ms, us, ns, ps or fs")
        value = Fraction(value) * timebase.tick_seconds * (timebase.te_ticks if unit == "te"
                                                           else 1)
        return value / Fraction(10) ** timescale.exponent
    return Fraction(value) * Fraction(10) ** (_UNIT_EXP[unit] - timescale.exponent)


_TIME_BASE_RE = re.compile(
    r"swarmpid time bases: 1 tick \(clock cycle\) = (\d+(?:\.\d+)?(?:[eE][+-]?\d+)?) s on "
    r"the time axis; 1 te \(time equivalent\) = (\d+) ticks(?:; analog seconds per tick: "
    r"(.*))?\Z", re.ASCII)


class TimeBase(NamedTuple):
    """The time bases of a swarmpid run (see the module's docstring).

    Attributes
    ----------
    tick_seconds : Fraction
        One clock cycle (= one sample tick of every channel) on the VCD's time axis, seconds.
    te_ticks : int
        Ticks per time equivalent (``particles x window``).
    channels : tuple of (str, float)
        Per channel, the analog seconds one tick stands for.
    """

    tick_seconds: Fraction
    te_ticks: int
    channels: tuple = ()

    def comment(self):
        """The header ``$comment`` text that :meth:`from_comments` reads back (one line)."""
        text = (f"swarmpid time bases: 1 tick (clock cycle) = {float(self.tick_seconds)!r} s "
                f"on the time axis; 1 te (time equivalent) = {self.te_ticks} ticks")
        if self.channels:
            text += "; analog seconds per tick: " + ", ".join(
                f"{name} {seconds:g}" for name, seconds in self.channels)
        return text

    @classmethod
    def from_comments(cls, comments):
        """The time base in a VCD header's ``$comment`` texts, or ``None`` if none has one."""
        for text in comments:
            m = _TIME_BASE_RE.match(" ".join(str(text).split()))
            if m and int(m.group(2)) > 0 and Fraction(m.group(1)) > 0:
                channels = []
                for part in (m.group(3) or "").split(", "):
                    name, _, seconds = part.rpartition(" ")
                    try:
                        channels.append((name, float(seconds)))
                    except ValueError:
                        pass
                return cls(Fraction(m.group(1)), int(m.group(2)), tuple(channels))
        return None


def _fmt_number(value, digits=12):
    """An exact decimal (Fraction or int) in short text: 3.5, 12, 0.000125; others rounded to
    ``digits`` significant digits. In decimal arithmetic, not float, so that no time overflows
    (a float ends at 1.8e308)."""
    value = Fraction(value)
    if value.denominator == 1:
        return int_to_decimal(value.numerator)
    with decimal.localcontext() as ctx:
        ctx.prec = digits
        ctx.Emax, ctx.Emin = decimal.MAX_EMAX, decimal.MIN_EMIN
        d = (decimal.Decimal(value.numerator) / decimal.Decimal(value.denominator)).normalize()
    return format(d, "f")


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
