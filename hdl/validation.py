"""Parameter checks shared by the gateware blocks and their models.

Every block validates its constructor arguments with these so that the RTL and its reference
model reject the same values with the same message, ``"<Owner> <param> must be ..., not <value>"``
(the tests match the messages exactly). ``bool`` is never accepted as an integer: ``True`` as a
width is always a mistake.
"""

import math
import numbers

__all__ = ["check_bool", "check_code_triple", "check_int", "check_real"]


def check_int(owner, name, value, lo, hi=None, *, what=None, type_what=None):
    """``value`` as ``int`` if it is an integer in ``lo..hi`` (``>= lo`` if ``hi`` is None).

    Parameters
    ----------
    owner, name : str
        The block and the parameter, the start of the message.
    value
        The value to check.
    lo, hi : int
        Inclusive bounds; ``hi=None`` for none above.
    what : str, optional
        What the value must be, as the message says it: by default ``"an integer in lo..hi"``
        (``"an integer >= lo"`` without ``hi``); a block passes its own wording where the
        bounds mean something (``"an integer in 1..channels (1..3)"``).
    type_what : str, optional
        The wording of the ``TypeError`` message if it differs from ``what``.

    Raises
    ------
    TypeError
        If ``value`` is not an integer (``bool`` included):
        ``"<owner> <name> must be <type_what or what>, not <value!r>"``.
    ValueError
        If it is outside ``lo..hi``: ``"<owner> <name> must be <what>, not <value!r>"``.

    >>> check_int("Lfsr", "width", 16, 2, 32)
    16
    >>> check_int("Lfsr", "width", 1, 2, 32)
    Traceback (most recent call last):
    ...
    ValueError: Lfsr width must be an integer in 2..32, not 1
    """
    if what is None:
        what = f"an integer in {lo}..{hi}" if hi is not None else f"an integer >= {lo}"
    if not isinstance(value, numbers.Integral) or isinstance(value, bool):
        raise TypeError(f"{owner} {name} must be {type_what or what}, not {value!r}")
    if value < lo or (hi is not None and value > hi):
        raise ValueError(f"{owner} {name} must be {what}, not {value!r}")
    return int(value)


def check_code_triple(owner, name, value, gain_bits):
    """``value`` as a tuple of 3 ``int`` if it is 3 integers in ``0..2**gain_bits - 1``.

    Raises
    ------
    TypeError
        If ``value`` is not a sequence of 3 integers (``bool`` refused).
    ValueError
        If a code does not fit in ``gain_bits`` bits. Both with the message
        ``"<owner> <name> must be 3 integers in 0..<top>, not <value!r>"``.

    >>> check_code_triple("Bowl", "center", (1, 2, 16), 4)
    Traceback (most recent call last):
    ...
    ValueError: Bowl center must be 3 integers in 0..15, not (1, 2, 16)
    """
    top = (1 << gain_bits) - 1
    msg = f"{owner} {name} must be 3 integers in 0..{top}, not {value!r}"
    try:
        items = tuple(value)
    except TypeError:
        raise TypeError(msg) from None
    if len(items) != 3 or not all(isinstance(c, numbers.Integral) and not isinstance(c, bool)
                                  for c in items):
        raise TypeError(msg)
    if not all(0 <= c <= top for c in items):
        raise ValueError(msg)
    return tuple(int(c) for c in items)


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
