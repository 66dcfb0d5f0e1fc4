"""Parameter checks shared by the gateware blocks and their models.

Every block validates its constructor arguments with these so that the RTL and its reference
model reject the same values with the same message, ``"<Owner> <param> must be ..., not <value>"``
(the tests match the messages exactly). ``bool`` is never accepted as an integer: ``True`` as a
width is always a mistake.
"""

import math
import numbers

__all__ = ["check_bool", "check_int", "check_real"]


def check_int(owner, name, value, lo, hi):
    """``value`` as ``int`` if it is an integer in ``lo..hi``.

    Raises
    ------
    TypeError
        If ``value`` is not an integer (``bool`` included).
    ValueError
        If it is outside ``lo..hi``.

    >>> check_int("Lfsr", "width", 16, 2, 32)
    16
    >>> check_int("Lfsr", "width", 1, 2, 32)
    Traceback (most recent call last):
    ...
    ValueError: Lfsr width must be an integer in 2..32, not 1
    """
    msg = f"{owner} {name} must be an integer in {lo}..{hi}, not {value!r}"
    if not isinstance(value, numbers.Integral) or isinstance(value, bool):
        raise TypeError(msg)
    if not lo <= value <= hi:
        raise ValueError(msg)
    return int(value)


def check_real(owner, name, value, lo, hi, *, lo_open=False, hi_open=False):
    """``value`` as ``float`` if it is a finite number in the interval from ``lo`` to ``hi``
    (closed unless ``lo_open`` / ``hi_open``).

    >>> check_real("PsoTuner", "w", 2.0, 0, 2, hi_open=True)
    Traceback (most recent call last):
    ...
    ValueError: PsoTuner w must be a number in [0, 2), not 2.0
    """
    lo_b = "(" if lo_open else "["
    hi_b = ")" if hi_open else "]"
    msg = f"{owner} {name} must be a number in {lo_b}{lo:g}, {hi:g}{hi_b}, not {value!r}"
    if not isinstance(value, numbers.Real) or isinstance(value, bool):
        raise TypeError(msg)
    value = float(value)
    if (not math.isfinite(value) or value < lo or value > hi or (lo_open and value == lo)
            or (hi_open and value == hi)):
        raise ValueError(msg)
    return value


def check_bool(owner, name, value):
    """``value`` if it is a ``bool`` (``0``/``1`` are refused: a flag is a flag)."""
    if not isinstance(value, bool):
        raise TypeError(f"{owner} {name} must be a bool, not {value!r}")
    return value
