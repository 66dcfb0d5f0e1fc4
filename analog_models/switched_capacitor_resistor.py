"""A switched-capacitor resistor: how a chip builds the GOhm resistances of a slow channel.

A capacitor ``C_s`` between two switches clocked on non-overlapping phases at ``f_sc`` moves
the charge ``C_s (v_a - v_b)`` from one terminal to the other once per period, so on average
it passes the current ``f_sc C_s (v_a - v_b)``: a resistor of ``R = 1 / (f_sc C_s)``. With
``C_s`` = 0.3 pF and ``f_sc`` = 1 kHz that is 3.3 GOhm from an element a hundredth the area
of a 10 MOhm poly resistor. The equivalence holds for signals far below the clock (each
period moves a fraction ``C_s / C`` of the difference onto the node capacitance ``C``); the
averaged resistor is what :class:`~analog_models.pid_circuit.PidCircuit` time-steps, and
:meth:`SwitchedCapacitorResistor.sampled_charging` is the exact per-period solution the tests
hold it against.

What it adds to an ideal resistor, at the node it feeds (an op-amp's virtual ground):

* **junction leakage** of its switches' diffusions, a current of ``switches *
  switch_leakage`` out of the node (it adds to the op-amp's input bias current, see
  :attr:`~analog_models.pid_circuit.PidCircuit.bias_currents`);
* **charge injection**: each switch opening dumps part of its channel charge on the node;
  complementary switches with dummies leave a residual ``injected_charge`` per period, a
  current ``injected_charge * f_sc``. It depends on the signal through the switch's overdrive
  (the nonlinearity of this element), bounded here by the residual's full value;
* **sampling**: a discrete charge step per period (``C_s / C``) in place of a continuous
  current, and a half-period delay; :meth:`realism_problems` asks for a clock at least
  :data:`CLOCK_MARGIN` times the fastest pole the element sets.

Constants (chosen, not datasheet values; order-of-magnitude figures for a 0.18 um CMOS
process at 25 C): :data:`SWITCH_LEAKAGE` 1 fA per minimum switch junction (doubling about
every 8 C), :data:`INJECTED_CHARGE` 0.05 fC residual per period (a minimum switch holds ~1 fC
of channel charge at 1.8 V; complementary switches and half-size dummies cancel ~95 %),
:data:`CAPACITANCE_RANGE` 10 fF..10 pF (below 10 fF the switches' own parasitics, ~1 fF, are
no longer small even in a parasitic-insensitive topology).

Examples
--------
>>> r = SwitchedCapacitorResistor(3.3e9, 1e3)
>>> round(r.capacitance * 1e12, 3)          # pF
0.303
>>> r.error_current                         # A: 2 fA of leakage + 50 fA of injection
5.2e-14
"""

from __future__ import annotations

import math

import numpy as np

from .validation import check_int as _check_int, check_real as _check_real

__all__ = ["SwitchedCapacitorResistor", "SWITCH_LEAKAGE", "INJECTED_CHARGE",
           "CAPACITANCE_RANGE", "CLOCK_MAX", "CLOCK_MARGIN"]

#: Reverse junction leakage of one minimum switch at the node (A, 25 C; chosen).
SWITCH_LEAKAGE = 1e-15
#: Residual charge injected per clock period after complementary switches and dummies (C;
#: chosen).
INJECTED_CHARGE = 0.05e-15
#: Sampling capacitors considered realistic (F; chosen).
CAPACITANCE_RANGE = (10e-15, 10e-12)
#: Highest switching clock (Hz): the non-overlapping phases come from the chip's 1 MHz clock.
CLOCK_MAX = 1e6
#: The clock must be this many times the fastest pole (``1 / (2 pi tau)``) the element sets.
CLOCK_MARGIN = 100.0


class SwitchedCapacitorResistor:
    """Capacitor ``C_s`` between two non-overlapping-clocked switches: ``R = 1 / (f_sc C_s)``.

    Parameters
    ----------
    resistance : float
        The equivalent resistance it must give (ohm), > 0.
    clock : float
        Switching frequency ``f_sc`` (Hz), > 0; ``C_s = 1 / (clock * resistance)``.
    switches : int
        Switch junctions on the node it feeds, 1..255 (a bank of up to 8 bits). Default 2 (one
        cell's two switches).
    switch_leakage : float
        Leakage of each (A), >= 0. Default :data:`SWITCH_LEAKAGE`.
    injected_charge : float
        Residual charge injected per period (C), >= 0. Default :data:`INJECTED_CHARGE`.

    Attributes
    ----------
    resistance, clock, capacitance : float
        ``R`` (ohm), ``f_sc`` (Hz), ``C_s`` (F).
    error_current : float
        The constant current it adds at its node (A): ``switches * switch_leakage +
        injected_charge * clock``.

    Raises
    ------
    TypeError, ValueError
        A parameter of the wrong kind or out of range (``"SwitchedCapacitorResistor <name>
        must be ..., not <value>"``).
    """

    def __init__(self, resistance, clock, *, switches=2, switch_leakage=SWITCH_LEAKAGE,
                 injected_charge=INJECTED_CHARGE):
        o = "SwitchedCapacitorResistor"
        pos = dict(minimum=0.0, min_open=True)
        self.resistance = _check_real(o, "resistance", resistance, **pos)
        self.clock = _check_real(o, "clock", clock, **pos)
        self.switches = _check_int(o, "switches", switches, minimum=1, maximum=255)
        self.switch_leakage = _check_real(o, "switch_leakage", switch_leakage, minimum=0.0)
        self.injected_charge = _check_real(o, "injected_charge", injected_charge, minimum=0.0)
        self.capacitance = 1.0 / (self.clock * self.resistance)
        self.error_current = (self.switches * self.switch_leakage
                              + self.injected_charge * self.clock)

    def __repr__(self):
        return (f"SwitchedCapacitorResistor({self.resistance:g} ohm: {self.capacitance:g} F "
                f"at {self.clock:g} Hz)")

    def sampled_charging(self, v_source, c_load, periods):
        """Voltage on ``c_load`` (F) charged from 0 V towards ``v_source`` (V) through this
        element, after each of ``periods`` clock periods (exact charge sharing: each period
        the sampling capacitor, charged to ``v_source``, shares with the load)::

            v_n = v_source (1 - (c_load / (c_load + C_s))^n)

        Its averaged counterpart is the RC curve ``v_source (1 - exp(-t / (R c_load)))`` at
        ``t = n / f_sc``; they differ by ``O(C_s / c_load)`` per time constant.

        Returns
        -------
        numpy.ndarray, shape (periods,)
        """
        o = "SwitchedCapacitorResistor"
        c_load = _check_real(o, "c_load", c_load, minimum=0.0, min_open=True)
        periods = _check_int(o, "periods", periods, minimum=1)
        v = _check_real(o, "v_source", v_source)
        n = np.arange(1, periods + 1)
        return v * (1.0 - (c_load / (c_load + self.capacitance)) ** n)

    def realism_problems(self, fastest_time_constant, name="element"):
        """What keeps this element from a chip (empty list: buildable).

        Parameters
        ----------
        fastest_time_constant : float
            The shortest time constant (s) the element sets in its stage (e.g. the derivative
            pole at the smallest capacitor code): the clock must be :data:`CLOCK_MARGIN` times
            its pole frequency.
        name : str
            The element's name in the messages.
        """
        lo, hi = CAPACITANCE_RANGE
        out = []
        if not lo <= self.capacitance <= hi:
            out.append(f"{name}: switched-capacitor C_s = {self.capacitance:.3g} F outside "
                       f"{lo:g}..{hi:g} at {self.clock:g} Hz")
        if self.clock > CLOCK_MAX:
            out.append(f"{name}: switched-capacitor clock {self.clock:g} Hz above "
                       f"{CLOCK_MAX:g}")
        need = CLOCK_MARGIN / (2.0 * math.pi * fastest_time_constant)
        if self.clock < need:
            out.append(f"{name}: switched-capacitor clock {self.clock:g} Hz under "
                       f"{CLOCK_MARGIN:g}x its fastest pole ({need:.3g} Hz)")
        return out
