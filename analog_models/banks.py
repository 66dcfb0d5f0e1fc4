"""Binary-weighted, switch-programmed resistor and capacitor banks (the paper's "bit-tunable
resistors and capacitors", Fig. 3).

Each bank is programmed by a B-bit code (B = 2..8; the paper uses 4); bit ``k`` of the code
switches a segment of ``2**k`` identical unit elements. Building every segment from unit
elements (rather than one scaled element per bit) is the standard way to get accurate binary
ratios on chip, and it makes the Monte Carlo statistics physical: each unit element gets an
independent relative error ``N(0, mismatch_sigma**2)``, so a segment of ``n`` units has a
relative error of ``mismatch_sigma / sqrt(n)`` (Pelgrom-style area scaling).

Three banks:

* :class:`SwitchedResistorBank` -- segments in **series**, each shorted by a switch when its
  bit is 0. ``R(code) = sum_{bit k set} R_seg,k + (number of clear bits) * R_on``.
  **Code 0 = only the switch resistance ``B * R_on``** (all segments shorted).
* :class:`SwitchedConductanceBank` -- segments in **parallel**; each unit cell is a unit
  resistor in series with its own unit switch. ``G(code) = sum_{units switched in}
  1/(R_u,i + R_on)``. **Code 0 = open circuit** (``G = 0``, ``R = inf``).
* :class:`SwitchedCapacitorBank` -- segments in **parallel**; each unit capacitor has its own
  unit switch. ``C(code) = sum_{units switched in} C_u,i (+ c_parasitic)``. **Code 0 = no
  capacitor** (``C = c_parasitic``, 0 F by default).

All value methods are vectorised over arrays of codes (any shape) and return float64 arrays of
the same shape. A bank instance is one Monte Carlo sample (one chip); draw many instances with
different seeds (or one shared :class:`numpy.random.Generator`) for a Monte Carlo run.
"""

from __future__ import annotations

import numpy as np

from .validation import (check_codes as _check_codes, check_int as _check_int,
                         check_real as _check_real, make_rng as _make_rng)

__all__ = ["SwitchedResistorBank", "SwitchedConductanceBank", "SwitchedCapacitorBank",
           "IC_RESISTOR_RANGE", "IC_CAPACITOR_RANGE"]

#: Resistances (ohm) considered realistic on chip (high-resistance poly; chosen bounds).
IC_RESISTOR_RANGE = (1e3, 10e6)
#: Unit / fixed capacitances (F) considered realistic on chip (MIM/PIP; chosen bounds).
IC_CAPACITOR_RANGE = (0.1e-12, 1e-9)

#: Smallest allowed unit element after a mismatch draw, as a fraction of nominal (keeps every
#: element positive for any sigma the constructor accepts; reached with probability < 1e-6).
_MIN_UNIT_FRACTION = 0.01


class _BinaryBank:
    """Common part: unit elements, mismatch draw, code -> bit matrix."""

    _owner = "_BinaryBank"

    def __init__(self, bits, unit, r_switch, mismatch_sigma, seed, rng, unit_name):
        o = self._owner
        self.bits = _check_int(o, "bits", bits, minimum=2, maximum=8)
        self.max_code = (1 << self.bits) - 1
        self.unit = _check_real(o, unit_name, unit, minimum=0.0, min_open=True)
        self.r_switch = _check_real(o, "r_switch", r_switch, minimum=0.0)
        self.mismatch_sigma = _check_real(o, "mismatch_sigma", mismatch_sigma, minimum=0.0,
                                          maximum=0.2)
        gen = _make_rng(o, seed, rng)
        self.seed = seed
        n_units = self.max_code
        draws = gen.standard_normal(n_units)
        factors = np.maximum(1.0 + self.mismatch_sigma * draws, _MIN_UNIT_FRACTION)
        #: actual value of each unit element, units of bit k at [2**k - 1, 2**(k+1) - 1)
        self.unit_values = self.unit * factors
        self.unit_values.setflags(write=False)
        self._owner_of_unit = np.repeat(np.arange(self.bits), 1 << np.arange(self.bits))

    def bit_matrix(self, codes):
        """Bits of ``codes`` as a bool array of shape ``codes.shape + (bits,)`` (LSB first)."""
        c = _check_codes(self._owner, codes, self.bits)
        return ((c[..., None] >> np.arange(self.bits)) & 1).astype(bool)

    def _segment_sum(self, per_unit):
        """Sum ``per_unit`` (one value per unit element) over each bit's segment -> (bits,)."""
        return np.bincount(self._owner_of_unit, weights=per_unit, minlength=self.bits)

    def codes(self):
        """All codes ``0 .. 2**bits - 1`` as an int64 array."""
        return np.arange(self.max_code + 1, dtype=np.int64)


class SwitchedResistorBank(_BinaryBank):
    """Series binary resistor bank (the proportional stage's feedback resistor R2).

    Segment ``k`` is ``2**k`` unit resistors in series, bypassed by one switch of on-resistance
    ``r_switch`` when bit ``k`` is 0. Nominally ``R(code) = code * r_unit + (B - popcount(code))
    * r_switch``; the top code has no switch in the path, so ``R(max_code) = max_code * r_unit``
    exactly (nominal). Off-switch leakage is neglected.

    Parameters
    ----------
    bits : int
        Code width B, 2..8 (paper: 4).
    r_unit : float
        Unit resistor (ohm), nominal value of one unit element.
    r_switch : float
        On-resistance of one bypass switch (ohm). Default 500 ohm, chosen: a CMOS transmission
        gate of W/L ~ 20 um / 0.5 um in a 5 V process is a few hundred ohm.
    mismatch_sigma : float
        Relative standard deviation of one unit resistor, 0..0.2. Default 0 (nominal);
        high-resistance poly with a few um width matches to ~0.1-0.5 %.
    seed : int, optional
        Seed for :func:`numpy.random.default_rng`. Default (with ``rng=None``) is seed 0, so a
        bank is reproducible by default.
    rng : numpy.random.Generator, optional
        Generator to draw the mismatch from (mutually exclusive with ``seed``).

    Attributes
    ----------
    bits, max_code : int
    unit, r_switch, mismatch_sigma : float
        ``unit`` is ``r_unit``.
    unit_values : numpy.ndarray, shape (2**bits - 1,)
        Drawn value of every unit resistor (ohm); those of bit k are at
        ``[2**k - 1, 2**(k+1) - 1)``.
    segment_values : numpy.ndarray, shape (bits,)
        Resistance of each bit's segment (ohm).

    Raises
    ------
    TypeError
        Non-integer ``bits``/``seed``, non-real values, ``rng`` not a Generator.
    ValueError
        ``bits`` outside 2..8, ``r_unit <= 0``, ``r_switch < 0``, ``mismatch_sigma`` outside
        [0, 0.2], both ``seed`` and ``rng`` given.
    """

    _owner = "SwitchedResistorBank"

    def __init__(self, bits, r_unit, *, r_switch=500.0, mismatch_sigma=0.0, seed=None,
                 rng=None):
        super().__init__(bits, r_unit, r_switch, mismatch_sigma, seed, rng, "r_unit")
        self.segment_values = self._segment_sum(self.unit_values)

    def resistance(self, codes):
        """Resistance (ohm) for each code; code 0 -> ``bits * r_switch``."""
        b = self.bit_matrix(codes)
        return b @ self.segment_values + (~b).sum(axis=-1) * self.r_switch

    value = resistance

    def nominal(self, codes):
        """Ideal linear mapping ``code * r_unit`` (no switches, no mismatch)."""
        return _check_codes(self._owner, codes, self.bits) * self.unit


class SwitchedConductanceBank(_BinaryBank):
    """Parallel binary resistor bank, linear in conductance (the integrator's input Ri).

    Segment ``k`` is ``2**k`` unit cells in parallel; each cell is a unit resistor in series
    with its own unit switch (on-resistance ``r_switch``). Because every cell carries its
    switch, the ratios stay binary: nominally ``G(code) = code / (r_unit + r_switch)``.
    **Code 0 = open** (G = 0 S, R = inf): an integrator fed by it holds its state.

    Parameters
    ----------
    bits : int
        Code width B, 2..8.
    r_unit : float
        Unit resistor (ohm).
    r_switch : float
        On-resistance of one unit switch (ohm). Default 500 ohm (chosen, as for
        :class:`SwitchedResistorBank`).
    mismatch_sigma, seed, rng
        As for :class:`SwitchedResistorBank` (mismatch on the unit resistors).

    Attributes
    ----------
    bits, max_code, unit, r_switch, mismatch_sigma, unit_values
        As for :class:`SwitchedResistorBank`.
    segment_conductances : numpy.ndarray, shape (bits,)
        Conductance of each bit's segment (S).
    unit_conductance : float
        Nominal conductance of one cell ``1/(r_unit + r_switch)`` (S).

    Raises
    ------
    TypeError, ValueError
        As for :class:`SwitchedResistorBank`.
    """

    _owner = "SwitchedConductanceBank"

    def __init__(self, bits, r_unit, *, r_switch=500.0, mismatch_sigma=0.0, seed=None,
                 rng=None):
        super().__init__(bits, r_unit, r_switch, mismatch_sigma, seed, rng, "r_unit")
        self.segment_conductances = self._segment_sum(1.0 / (self.unit_values + self.r_switch))
        self.unit_conductance = 1.0 / (self.unit + self.r_switch)

    def conductance(self, codes):
        """Conductance (S) for each code; code 0 -> 0 S (open)."""
        return self.bit_matrix(codes) @ self.segment_conductances

    value = conductance

    def resistance(self, codes):
        """Resistance (ohm) for each code; code 0 -> ``inf`` (open)."""
        g = self.conductance(codes)
        out = np.full(np.shape(g), np.inf)
        np.divide(1.0, g, out=out, where=g > 0)
        return out

    def nominal(self, codes):
        """Ideal linear mapping ``code * unit_conductance`` (S)."""
        return _check_codes(self._owner, codes, self.bits) * self.unit_conductance


class SwitchedCapacitorBank(_BinaryBank):
    """Parallel binary capacitor bank (the differentiator's input capacitor Cd).

    Segment ``k`` is ``2**k`` unit capacitors in parallel, each with its own unit switch of
    on-resistance ``r_switch``. Nominally ``C(code) = code * c_unit``. **Code 0 = no capacitor**
    (``C = c_parasitic``, default 0 F), so a differentiator fed by it passes no signal.

    The unit switches put a resistance in series with the bank. To first order in
    ``s * r_switch * C_u`` the admittance ``sum_i s C_i / (1 + s r_switch C_i)`` equals that of
    ``C(code)`` in series with ``R_eq = r_switch * sum_i C_i**2 / (sum_i C_i)**2``
    (nominally ``r_switch / code``); :meth:`series_resistance` returns it.

    Parameters
    ----------
    bits : int
        Code width B, 2..8.
    c_unit : float
        Unit capacitor (F).
    r_switch : float
        On-resistance of one unit switch (ohm). Default 500 ohm (chosen).
    c_parasitic : float
        Capacitance present whatever the code (F), e.g. switch junctions. Default 0.
    mismatch_sigma, seed, rng
        As for :class:`SwitchedResistorBank` (mismatch on the unit capacitors; MIM capacitors
        of ~100 fF-1 pF match to ~0.1-0.3 %).

    Attributes
    ----------
    bits, max_code, unit, r_switch, mismatch_sigma, unit_values
        As for :class:`SwitchedResistorBank` (``unit`` is ``c_unit``).
    c_parasitic : float
    segment_values : numpy.ndarray, shape (bits,)
        Capacitance of each bit's segment (F).

    Raises
    ------
    TypeError, ValueError
        As for :class:`SwitchedResistorBank`; ``c_parasitic < 0``.
    """

    _owner = "SwitchedCapacitorBank"

    def __init__(self, bits, c_unit, *, r_switch=500.0, c_parasitic=0.0, mismatch_sigma=0.0,
                 seed=None, rng=None):
        super().__init__(bits, c_unit, r_switch, mismatch_sigma, seed, rng, "c_unit")
        self.c_parasitic = _check_real(self._owner, "c_parasitic", c_parasitic, minimum=0.0)
        self.segment_values = self._segment_sum(self.unit_values)
        self._segment_sq = self._segment_sum(self.unit_values ** 2)

    def capacitance(self, codes):
        """Capacitance (F) for each code; code 0 -> ``c_parasitic``."""
        return self.bit_matrix(codes) @ self.segment_values + self.c_parasitic

    value = capacitance

    def series_resistance(self, codes):
        """Equivalent series switch resistance (ohm) of the switched-in capacitors.

        ``r_switch * sum C_i**2 / (sum C_i)**2`` over the units switched in; 0 for code 0 (no
        switched path).
        """
        b = self.bit_matrix(codes)
        s1 = b @ self.segment_values
        s2 = b @ self._segment_sq
        out = np.zeros(np.shape(s1))
        np.divide(self.r_switch * s2, s1 * s1, out=out, where=s1 > 0)
        return out

    def nominal(self, codes):
        """Ideal linear mapping ``code * c_unit`` (F)."""
        return _check_codes(self._owner, codes, self.bits) * self.unit
