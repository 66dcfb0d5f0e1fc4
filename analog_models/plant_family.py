"""A seeded family of linear plants for honest tuning figures: fit on one half, report the other.

The tuner's presets were fitted on three plants (motor, thermal, gyro); a figure measured on the
plants a parameter was fitted on says little about the next plant. :func:`plant_family` draws a
family of transfer functions of the kinds a PID chip meets, from a seeded
:class:`numpy.random.Generator`, and splits it into a *fitting* half and a *test* half,
stratified by kind. Fit parameters on ``half == "fit"`` only; report ``half == "test"``.

Kinds (:data:`KINDS`), ``K`` the DC gain (velocity gain for ``integ``) and ``T`` the main time
constant:

``lag1``
    First-order lag ``K / (T s + 1)``.
``lag2``
    Two real poles ``K / ((T s + 1)(r T s + 1))``, ``r`` in 0.05..1.
``lag34``
    Lag-dominant, order 3 or 4: equal poles ``K / (T s + 1)^n`` or spread ones
    (each next time constant 0.2..0.7 of the previous).
``delay``
    Delay-dominant: a first- or second-order lag with an input dead time of 1..4 times the sum
    of its time constants.
``complex``
    A complex pole pair, ``zeta`` 0.3..0.7, ``K wn^2 / (s^2 + 2 zeta wn s + wn^2)`` with
    ``wn = 1/T``; half of the draws add a real pole of 0.1..0.5 ``T``.
``light``
    A lightly damped pair, ``zeta`` 0.05..0.25 (same form, no extra pole).
``rhpz``
    A right-half-plane zero: ``K (1 - a s) / ((T s + 1)(r T s + 1)[(r2 T s + 1)])``, second or
    third order, zero time ``a`` of 0.05..0.5 of the sum of the time constants (an inverse
    response, positive DC gain).
``integ``
    An integrator with a lag ``K / (s (T s + 1))``, the form ``tb.studies.tuning.tf_channel``
    gives default gain ranges for (a bare ``K / s`` has no dead time and no ultimate gain, so it
    has no rule).

Draws: ``T`` log-uniform over 1 ms .. 100 s, stratified over the kind's members (member ``i``
of ``n`` in the ``i``-th of ``n`` equal log-slices, then shuffled) so that every kind spans the
decades; ``K`` log-uniform in 0.2..5. Each kind draws from its own generator
(``default_rng([seed, kind index])``) so that one kind's members do not depend on the others.
Coefficients are rounded to 6 significant digits when the plant is built, so its
:attr:`FamilyPlant.spec` (printed with ``%.6g``) gives back exactly the same numbers.

Sizes: ``size`` members are shared between the kinds as evenly as possible (the first kinds in
:data:`KINDS` take the remainder). The split permutes each kind's members with a generator of
its own (``default_rng([seed, len(KINDS)])``) and gives the first half of the permutation to
``fit``; when a kind has an odd count the extra member goes to ``fit`` and ``test`` in turn, so
that the halves differ in size by at most one.
"""

from dataclasses import dataclass
import numbers

import numpy as np

__all__ = ["FamilyPlant", "plant_family", "KINDS", "HALVES", "T_RANGE", "K_RANGE"]

#: The kinds of plant, in the order sizes are shared out.
KINDS = ("lag1", "lag2", "lag34", "delay", "complex", "light", "rhpz", "integ")
#: The two halves of a family.
HALVES = ("fit", "test")
#: Main time constant range (s), drawn log-uniformly.
T_RANGE = (1e-3, 100.0)
#: DC gain range (velocity gain for ``integ``), drawn log-uniformly.
K_RANGE = (0.2, 5.0)
#: Significant digits of the coefficients (and of :attr:`FamilyPlant.spec`).
DIGITS = 6


def _round(x):
    return float(f"{float(x):.{DIGITS}g}")


def _fmt(x):
    return f"{x:.{DIGITS}g}"


@dataclass(frozen=True)
class FamilyPlant:
    """One member of a plant family.

    Attributes
    ----------
    name : str
        ``"<kind>-<NN>"``, ``NN`` the member's number in its kind from 01.
    kind : str
        One of :data:`KINDS`.
    num, den : tuple of float
        Transfer-function coefficients, highest power of ``s`` first (6 significant digits).
    delay : float
        Input dead time (s), >= 0.
    half : str
        ``"fit"`` or ``"test"``.
    note : str
        The drawn parameters in words (time constants, zeta, ...).
    """

    name: str
    kind: str
    num: tuple
    den: tuple
    delay: float
    half: str
    note: str = ""

    @property
    def spec(self):
        """The plant as ``tf:NUM;DEN[;delay=SECONDS]`` (``%.6g``; parses back to
        :attr:`num`, :attr:`den`, :attr:`delay` exactly)."""
        text = "tf:" + ",".join(map(_fmt, self.num)) + ";" + ",".join(map(_fmt, self.den))
        if self.delay > 0:
            text += f";delay={_fmt(self.delay)}"
        return text

    @property
    def order(self):
        """Degree of the denominator."""
        return len(self.den) - 1

    def poles(self):
        """Roots of :attr:`den` (``numpy.roots``)."""
        return np.roots(self.den)

    def zeros(self):
        """Roots of :attr:`num` (``numpy.roots``)."""
        return np.roots(self.num)

    def dc_gain(self):
        """``num(0) / den(0)``; ``inf`` for an integrating plant."""
        return self.num[-1] / self.den[-1] if self.den[-1] != 0 else float("inf")


# --------------------------------------------------------------------------- draws
def _loguniform(rng, lo, hi):
    return float(10.0 ** rng.uniform(np.log10(lo), np.log10(hi)))


def _lags(taus):
    """Coefficients of prod(tau s + 1)."""
    den = np.array([1.0])
    for t in taus:
        den = np.polymul(den, [t, 1.0])
    return den


def _taus_text(taus):
    return "T = " + ", ".join(f"{t:.3g}" for t in taus) + " s"


def _draw(kind, rng, t):
    """(num, den, delay, note) of one member of ``kind`` with main time constant ``t``."""
    k = _loguniform(rng, *K_RANGE)
    delay = 0.0
    if kind == "lag1":
        taus = [t]
        num, den, note = [k], _lags(taus), _taus_text(taus)
    elif kind == "lag2":
        taus = [t, t * _loguniform(rng, 0.05, 1.0)]
        num, den, note = [k], _lags(taus), _taus_text(taus)
    elif kind == "lag34":
        n = int(rng.integers(3, 5))
        if rng.random() < 0.5:
            taus = [t] * n
            note = f"{n} equal poles, " + _taus_text([t])
        else:
            taus = [t]
            for _ in range(n - 1):
                taus.append(taus[-1] * rng.uniform(0.2, 0.7))
            note = f"{n} spread poles, " + _taus_text(taus)
        num, den = [k], _lags(taus)
    elif kind == "delay":
        n = int(rng.integers(1, 3))
        taus = [t] if n == 1 else [t, t * rng.uniform(0.1, 1.0)]
        ratio = rng.uniform(1.0, 4.0)
        delay = ratio * sum(taus)
        num, den = [k], _lags(taus)
        note = _taus_text(taus) + f", L = {ratio:.2f} T_sum"
    elif kind in ("complex", "light"):
        zeta = rng.uniform(0.3, 0.7) if kind == "complex" else rng.uniform(0.05, 0.25)
        den = np.array([t * t, 2.0 * zeta * t, 1.0])
        note = f"zeta = {zeta:.3f}, 1/wn = {t:.3g} s"
        if kind == "complex" and rng.random() < 0.5:
            tp = t * rng.uniform(0.1, 0.5)
            den = np.polymul(den, [tp, 1.0])
            note += f", real pole T = {tp:.3g} s"
        num = [k]
    elif kind == "rhpz":
        taus = [t, t * rng.uniform(0.2, 1.0)]
        if rng.random() < 0.5:
            taus.append(t * rng.uniform(0.1, 0.5))
        a = rng.uniform(0.05, 0.5) * sum(taus)
        num, den = [-k * a, k], _lags(taus)
        note = _taus_text(taus) + f", zero at s = +1/{a:.3g}"
    elif kind == "integ":
        num, den = [k], np.polymul([1.0, 0.0], [t, 1.0])
        note = f"K_v = {k:.3g}, T = {t:.3g} s"
    else:  # pragma: no cover - KINDS is closed
        raise AssertionError(kind)
    return (tuple(_round(c) for c in num), tuple(_round(c) for c in den), _round(delay),
            f"K = {k:.3g}, " + note if kind != "integ" else note)


def _counts(size):
    base, extra = divmod(size, len(KINDS))
    return [base + (1 if i < extra else 0) for i in range(len(KINDS))]


def _check_args(seed, size):
    least = 2 * len(KINDS)
    if isinstance(size, bool) or not isinstance(size, numbers.Integral) or size < least:
        raise ValueError(f"plant_family size must be an integer >= {least}, not {size!r}")
    if isinstance(seed, bool) or not isinstance(seed, numbers.Integral) or seed < 0:
        raise ValueError(f"plant_family seed must be an integer >= 0, not {seed!r}")


def plant_family(seed=2026, size=48):
    """A seeded family of ``size`` plants of every kind, split into a fitting and a test half.

    Parameters
    ----------
    seed : int
        Seed (>= 0) of the generators; the same seed gives the same family.
    size : int
        Number of plants, at least two per kind (``2 * len(KINDS)`` = 16).

    Returns
    -------
    list of FamilyPlant
        Grouped by kind in the order of :data:`KINDS`, numbered from 01 within a kind; each
        kind has members in both halves.

    Raises
    ------
    ValueError
        ``size`` is not an integer >= 16, or ``seed`` not an integer >= 0.

    Examples
    --------
    >>> fam = plant_family(seed=2026, size=48)
    >>> len(fam), sorted({p.kind for p in fam}) == sorted(KINDS)
    (48, True)
    >>> sum(p.half == "test" for p in fam)
    24
    >>> p = fam[0]
    >>> p.name, p.kind, p.spec.startswith("tf:")
    ('lag1-01', 'lag1', True)
    >>> plant_family(seed=2026, size=48) == fam
    True
    """
    _check_args(seed, size)
    seed, size = int(seed), int(size)
    counts = _counts(size)
    split_rng = np.random.default_rng([seed, len(KINDS)])
    plants = []
    odd_to_fit = True
    for ki, (kind, n) in enumerate(zip(KINDS, counts)):
        rng = np.random.default_rng([seed, ki])
        # stratified log-uniform main time constants, shuffled
        lo, hi = np.log10(T_RANGE[0]), np.log10(T_RANGE[1])
        u = (np.arange(n) + rng.random(n)) / n
        ts = 10.0 ** (lo + (hi - lo) * rng.permutation(u))
        members = [_draw(kind, rng, float(t)) for t in ts]
        n_fit = n // 2
        if n % 2:
            n_fit += 1 if odd_to_fit else 0
            odd_to_fit = not odd_to_fit
        fit = set(split_rng.permutation(n)[:n_fit].tolist())
        for i, (num, den, delay, note) in enumerate(members):
            plants.append(FamilyPlant(name=f"{kind}-{i + 1:02d}", kind=kind, num=num, den=den,
                                      delay=delay, half="fit" if i in fit else "test",
                                      note=note))
    return plants
