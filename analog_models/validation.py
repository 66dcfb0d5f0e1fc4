"""Parameter checks shared by the analog models.

Every model validates its constructor and call arguments with these, so that a bad value is
rejected with a one-line message ``"<Owner> <param> must be ..., not <value>"`` (the tests match
the messages exactly): ``TypeError`` for a value of the wrong kind, ``ValueError`` for one out of
range. ``bool`` is never accepted as a number.

Two families of messages exist, and each model keeps the one its messages were written in:

* the plant and sensor models (:mod:`~analog_models.closed_loop`, the plants, the sensors)
  use :func:`real_number`, :func:`finite_number`, :func:`positive_number`,
  :func:`nonnegative_number`, :func:`positive_integer`, :func:`real_pair` and
  :func:`real_array`, which show the offending value as its ``repr``;
* the circuit blocks (:mod:`~analog_models.opamp`, the banks, the PID circuit, the comparators,
  the delta-sigma and PWM stages) use :func:`check_real`, :func:`check_int`,
  :func:`check_choice`, :func:`float_array`, :func:`check_dt`, :func:`make_rng` and
  :func:`check_codes`, which show it with :func:`format_value` (numpy scalars as plain
  numbers, arrays abbreviated).

This package does not import :mod:`hdl` (whose blocks have their own checks in
``hdl/validation.py``): the two are independent.
"""

import math
import numbers

import numpy as np

__all__ = ["check_choice", "check_codes", "check_dt", "check_int", "check_real", "finite_number",
           "float_array", "format_value", "make_rng", "nonnegative_number", "positive_integer",
           "positive_number", "real_array", "real_number", "real_pair"]


# -- plant and sensor models: the value shown as its repr -----------------------------------

def real_number(owner, name, value):
    """``value`` as ``float`` if it is a real number (not a ``bool``; inf and nan pass).

    Raises
    ------
    TypeError
        ``"<owner> <name> must be a real number, not <value!r>"``.
    """
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise TypeError(f"{owner} {name} must be a real number, not {value!r}")
    return float(value)


def finite_number(owner, name, value):
    """``value`` as ``float`` if it is a finite real number.

    Raises
    ------
    TypeError
        As :func:`real_number`.
    ValueError
        ``"<owner> <name> must be a finite number, not <value!r>"``.
    """
    v = real_number(owner, name, value)
    if not math.isfinite(v):
        raise ValueError(f"{owner} {name} must be a finite number, not {value!r}")
    return v


def positive_number(owner, name, value):
    """``value`` as ``float`` if it is a finite real number ``> 0``.

    Raises
    ------
    TypeError
        As :func:`real_number`.
    ValueError
        ``"<owner> <name> must be a positive finite number, not <value!r>"``.
    """
    v = real_number(owner, name, value)
    if not (math.isfinite(v) and v > 0):
        raise ValueError(f"{owner} {name} must be a positive finite number, not {value!r}")
    return v


def nonnegative_number(owner, name, value):
    """``value`` as ``float`` if it is a finite real number ``>= 0``.

    Raises
    ------
    TypeError
        As :func:`real_number`.
    ValueError
        ``"<owner> <name> must be a finite number >= 0, not <value!r>"``.
    """
    v = real_number(owner, name, value)
    if not (math.isfinite(v) and v >= 0):
        raise ValueError(f"{owner} {name} must be a finite number >= 0, not {value!r}")
    return v


def positive_integer(owner, name, value):
    """``value`` as ``int`` if it is an integer ``>= 1`` (not a ``bool``).

    Raises
    ------
    TypeError
        ``"<owner> <name> must be an integer, not <value!r>"``.
    ValueError
        ``"<owner> <name> must be an integer >= 1, not <value!r>"``.
    """
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise TypeError(f"{owner} {name} must be an integer, not {value!r}")
    if value < 1:
        raise ValueError(f"{owner} {name} must be an integer >= 1, not {value!r}")
    return int(value)


def real_pair(owner, name, value, allow_inf=False):
    """``(low, high)`` as floats if ``value`` is a pair of real numbers with ``low < high``.

    Parameters
    ----------
    allow_inf : bool
        Whether an infinite bound (an open-ended range) is accepted.

    Raises
    ------
    TypeError
        If ``value`` is not a 2-tuple or list of real numbers.
    ValueError
        ``"<owner> <name> must be a (low, high) pair with low < high, not <value>"``.
    """
    if not isinstance(value, (tuple, list)) or len(value) != 2:
        raise TypeError(f"{owner} {name} must be a (low, high) pair, not {value!r}")
    lo = real_number(owner, name, value[0])
    hi = real_number(owner, name, value[1])
    ok = (not math.isnan(lo) and not math.isnan(hi) and lo < hi
          and (allow_inf or (math.isfinite(lo) and math.isfinite(hi))))
    if not ok:
        raise ValueError(f"{owner} {name} must be a (low, high) pair with low < high, "
                         f"not {tuple(value)!r}")
    return lo, hi


def real_array(owner, name, value, shape=None):
    """A new finite float array from ``value``, of shape ``shape`` if given.

    Raises
    ------
    TypeError
        ``"<owner> <name> must be an array of real numbers, not <value!r>"``.
    ValueError
        For another shape, or a non-finite entry.
    """
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise TypeError(f"{owner} {name} must be an array of real numbers, "
                        f"not {value!r}") from None
    if shape is not None and arr.shape != shape:
        raise ValueError(f"{owner} {name} must have shape {shape}, not {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{owner} {name} must be finite, not {value!r}")
    return arr


# -- circuit blocks: the value shown by format_value ----------------------------------------

def format_value(value):
    """An offending value as shown in a one-line error message.

    numpy scalars and 0-d arrays print as the Python number they hold, integers without a
    decimal point, other reals as ``repr(float)``, arrays abbreviated by numpy.
    """
    if isinstance(value, np.generic) or (isinstance(value, np.ndarray) and value.ndim == 0):
        value = value.item()
    if isinstance(value, (bool, np.bool_)):
        return repr(bool(value))
    if isinstance(value, numbers.Integral):
        return str(int(value))
    if isinstance(value, numbers.Real):
        return repr(float(value))
    if isinstance(value, np.ndarray):
        return np.array2string(value, threshold=8)
    return repr(value)


def _describe(minimum, maximum, min_open, max_open):
    if minimum is not None and maximum is not None:
        lb = "(" if min_open else "["
        rb = ")" if max_open else "]"
        return f"a number in {lb}{minimum:g}, {maximum:g}{rb}"
    if minimum is not None:
        return f"a finite number {'>' if min_open else '>='} {minimum:g}"
    if maximum is not None:
        return f"a finite number {'<' if max_open else '<='} {maximum:g}"
    return "a finite number"


def check_real(owner, name, value, *, minimum=None, maximum=None, min_open=False,
               max_open=False, what=None):
    """Validate a real scalar; return it as ``float``.

    Raises ``TypeError`` for a non-real (or bool) and ``ValueError`` for a value outside the
    range, both with the one-line message ``"<owner> <name> must be <what>, not <value>"``
    (``what`` defaults to a description of the range, e.g. ``"a finite number > 0"``).
    """
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Real):
        raise TypeError(f"{owner} {name} must be a real number, not {format_value(value)}")
    v = float(value)
    ok = math.isfinite(v)
    if ok and minimum is not None:
        ok = v > minimum if min_open else v >= minimum
    if ok and maximum is not None:
        ok = v < maximum if max_open else v <= maximum
    if not ok:
        what = what or _describe(minimum, maximum, min_open, max_open)
        raise ValueError(f"{owner} {name} must be {what}, not {format_value(value)}")
    return v


def check_int(owner, name, value, *, minimum=None, maximum=None, what=None):
    """Validate an integer scalar (``bool`` rejected); return it as ``int``.

    Raises ``TypeError`` (``"... must be an integer, not <value>"``) or ``ValueError``
    (``"... must be <what>, not <value>"``, ``what`` by default ``"an integer in lo..hi"``,
    ``"an integer >= lo"`` or ``"an integer <= hi"``).
    """
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Integral):
        raise TypeError(f"{owner} {name} must be an integer, not {format_value(value)}")
    v = int(value)
    if (minimum is not None and v < minimum) or (maximum is not None and v > maximum):
        if what is None:
            if minimum is not None and maximum is not None:
                what = f"an integer in {minimum}..{maximum}"
            elif minimum is not None:
                what = f"an integer >= {minimum}"
            else:
                what = f"an integer <= {maximum}"
        raise ValueError(f"{owner} {name} must be {what}, not {format_value(value)}")
    return v


def check_choice(owner, name, value, choices):
    """``value`` if it is one of the strings ``choices``.

    Raises ``TypeError`` for a non-string, ``ValueError`` (``"... must be 'a' or 'b', not
    <value>"``) for another string.
    """
    if not isinstance(value, str):
        raise TypeError(f"{owner} {name} must be a string, not {format_value(value)}")
    if value not in choices:
        opts = " or ".join(repr(c) for c in choices)
        raise ValueError(f"{owner} {name} must be {opts}, not {format_value(value)}")
    return value


def float_array(owner, name, value):
    """Convert array-like input to a finite float64 array (no copy if it already is one).

    Raises ``TypeError`` if it is not numeric, ``ValueError`` (``"... must be finite"``) if an
    entry is inf or nan.
    """
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise TypeError(f"{owner} {name} must be an array of real numbers, not "
                        f"{format_value(value)}") from None
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{owner} {name} must be finite, not {format_value(value)}")
    return arr


def check_dt(owner, dt):
    """A time step: a finite number ``> 0`` (as :func:`check_real`), returned as ``float``."""
    return check_real(owner, "dt", dt, minimum=0.0, min_open=True)


def make_rng(owner, seed, rng):
    """A numpy Generator from ``seed`` or ``rng`` (exactly one may be given; default seed 0).

    Raises ``ValueError`` if both are given, ``TypeError`` if ``rng`` is not a
    :class:`numpy.random.Generator`, and as :func:`check_int` (``>= 0``) for ``seed``.
    """
    if rng is not None and seed is not None:
        raise ValueError(f"{owner} rng must be None when seed is given, not {format_value(rng)}")
    if rng is not None:
        if not isinstance(rng, np.random.Generator):
            raise TypeError(f"{owner} rng must be a numpy.random.Generator, "
                            f"not {format_value(rng)}")
        return rng
    if seed is None:
        seed = 0
    seed = check_int(owner, "seed", seed, minimum=0)
    return np.random.default_rng(seed)


def check_codes(owner, codes, bits):
    """Validate an array of gain codes: integers in ``0..2**bits-1``; return an int64 array.

    Raises ``TypeError`` for non-integer codes and ``ValueError`` for codes out of range, both
    ``"<owner> codes must be integers in 0..<max>, not <first offending value>"``.
    """
    max_code = (1 << bits) - 1
    what = f"integers in 0..{max_code}"
    arr = np.asarray(codes)
    kind = arr.dtype.kind
    if kind == "O" and arr.size and all(
            isinstance(c, numbers.Integral) and not isinstance(c, (bool, np.bool_))
            for c in arr.ravel()):
        arr = arr.astype(np.int64)
        kind = "i"
    if kind not in "iu":
        flat = arr.ravel()
        bad = codes
        if flat.size:
            bad = flat[0]
            if kind == "f":
                nonint = flat[~np.isfinite(flat) | (flat != np.round(flat))]
                bad = nonint[0] if nonint.size else flat[0]
        raise TypeError(f"{owner} codes must be {what}, not {format_value(bad)}")
    arr = arr.astype(np.int64, copy=False)
    if arr.size:
        bad = (arr < 0) | (arr > max_code)
        if np.any(bad):
            raise ValueError(f"{owner} codes must be {what}, "
                             f"not {format_value(arr[bad].ravel()[0])}")
    return arr
