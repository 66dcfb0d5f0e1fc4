"""Steady-state error of a channel's loop from its op-amps' input offset and bias current.

With integral action the loop comes to rest where the integrator's input current is zero. The
integrator stage sees the error through its attenuator (``alpha``, Thevenin resistance
``R_th``) and its switched conductance ``G_i``, so at rest ``G_tot (alpha e - vos_i) =
I_b`` with ``G_tot = G_i / (1 + G_i R_th)``::

    e_ss = (vos_i + I_b / G_tot) / alpha

The other stages' offsets (P, D, summer) are absorbed by the integrator (its capacitor takes
whatever voltage holds the output); only the integrator's own offset and bias current remain,
both divided by the attenuation. That is the price of the attenuator that keeps resistors
on chip (10 MOhm and less): ``alpha = 1e-3`` turns the OPA333's 10 uV maximum offset into
10 mV of error. The bias current enters as the equivalent offset ``I_b / G_tot`` (worst case
here: both of one sign); the time-stepped circuit has both (``PidCircuit(offsets=...,
bias_currents=...)``, :class:`~analog_models.pid_circuit.PidSimulator`), and its loop at rest
gives this figure (``tests/test_static_error.py``).

Sources: OPA333 (TI datasheet): input offset 2 uV typical, 10 uV maximum; input bias current
+-70 pA typical, +-200 pA maximum (25 C).

**On chip** (:func:`chip_design`, :func:`chip_node_current`) the op-amps' inputs are internal
gates without the packaged part's ESD diodes, so their bias current is negligible; what flows
out of the integrator's node is the junction leakage of the Ri bank's switches and, where the
resistors are switched capacitors, their charge injection
(:mod:`analog_models.switched_capacitor_resistor`: chosen process figures, not datasheet
values). Since ``alpha G_tot = Ki Ci``, a node current ``I`` leaves ``I / (Ki Ci)``
whatever the attenuation: the slow channel takes a larger ``Ci``.
"""

import numpy as np

from analog_models.pid_circuit import PidCircuit
from tb.bridge.evaluation import Evaluator, channel_preset, chip_circuit_for, ranges_for_bits

__all__ = ["OFFSET_MAX", "BIAS_TYPICAL", "BIAS_MAX", "static_error", "design",
           "chip_design", "chip_node_current", "static_error_rows", "chip_rows"]

#: OPA333: input offset voltage, maximum (V).
OFFSET_MAX = 10e-6
#: OPA333: input bias current, typical and maximum (A).
BIAS_TYPICAL = 70e-12
BIAS_MAX = 200e-12


def static_error(circuit, codes, offset=OFFSET_MAX, bias_current=BIAS_TYPICAL):
    """``|e_ss|`` (V) of a loop with integral action at ``codes`` (module docstring), the
    integrator's offset and bias current of one sign; ``inf`` without integral action
    (ki code 0: the loop keeps a proportional error that no offset sets)."""
    g = float(circuit.ri_bank.conductance(np.array([int(codes[1])]))[0])
    if g <= 0:
        return float("inf")
    g_tot = g / (1.0 + g * circuit.attenuator_thevenin)
    return (abs(offset) + abs(bias_current) / g_tot) / circuit.integrator_attenuation


def design(channel, max_resistance, gain_bits=4, **kwargs):
    """The channel's PID circuit with resistors up to ``max_resistance`` (``circuit_for``'s
    rule otherwise); raises ``ValueError`` where the ranges cannot be built so."""
    r = ranges_for_bits(channel.ranges, gain_bits)
    return PidCircuit.design_for_ranges(*r.maxima, gain_bits,
                                        derivative_hf_gain=channel.derivative_n,
                                        max_resistance=max_resistance, **kwargs)


def chip_design(name, **kwargs):
    """The preset channel ``name`` (or a channel) from parts a chip has
    (:func:`tb.bridge.evaluation.chip_circuit_for`; ``kwargs`` to the constructor: offsets,
    bias currents, mismatch)."""
    ch = channel_preset(name) if isinstance(name, str) else name
    return chip_circuit_for(ch, **kwargs)


def chip_node_current(circuit):
    """The constant current (A) out of the integrator's node: the circuit's
    ``node_currents[1]`` (bias current, the Ri bank's junction leakage, switched-capacitor
    injection)."""
    return float(circuit.node_currents[1])


def _channel_and_codes(name, codes):
    """The preset channel ``name`` and the codes to report: ``codes[name]`` if given, else its
    replica optimum (the first of the optimal codes of its 4-bit table)."""
    ev = Evaluator(name)
    at = codes.get(name) if codes else None
    if at is None:
        table = ev.table().reshape((16, 16, 16))
        at = tuple(int(c) for c in np.argwhere(table == table.min())[0])
    return ev.channel, at


def chip_rows(names=("motor", "thermal", "gyro"), codes=None):
    """Per channel, its :func:`chip_design`: the parts (switched-capacitor elements with their
    capacitor and clock), ``realism_problems()``, the node current and ``e_ss`` at ``codes``
    (default each channel's replica optimum) on chip and with the OPA333's typical bias."""
    rows = []
    for name in names:
        ch, at = _channel_and_codes(name, codes)
        c = chip_design(ch)
        i_node = chip_node_current(c)
        rows.append({
            "channel": name, "codes": list(at), "components": c.components(),
            "switched_capacitors": {k: {"resistance": v.resistance, "capacitance": v.capacitance,
                                        "clock": v.clock}
                                    for k, v in c.switched_capacitors.items()},
            "problems": c.realism_problems(), "node_current": i_node,
            "e_ss_chip": static_error(c, at, bias_current=i_node),
            "e_ss_opa333": static_error(c, at), "band": 0.1 * abs(ch.v_final - ch.v_initial)})
    return rows


def static_error_rows(names=("motor", "thermal", "gyro"), codes=None,
                      max_resistances=(10e9, 10e6)):
    """Per channel and design: the largest part, the attenuation and ``e_ss`` at ``codes``
    (default each channel's replica optimum) and at ki code 1 (the smallest conductance), as
    a share of the comparator band (10 % of the step)."""
    rows = []
    for name in names:
        ch, at = _channel_and_codes(name, codes)
        band = 0.1 * abs(ch.v_final - ch.v_initial)
        for r_max in max_resistances:
            try:
                c = design(ch, r_max)
            except ValueError as exc:
                rows.append({"channel": name, "max_resistance": r_max, "error": str(exc)})
                continue
            comp = c.components()
            largest = max(comp[k] for k in ("r1", "r2_unit", "ri_unit", "rd", "rs", "r_sum"))
            e_opt = static_error(c, at)
            e_low = static_error(c, (at[0], 1, at[2]))
            rows.append({"channel": name, "max_resistance": r_max, "codes": list(at),
                         "largest_resistor": largest, "alpha": c.integrator_attenuation,
                         "problems": c.realism_problems(), "e_ss": e_opt, "e_ss_ki1": e_low,
                         "band": band, "e_ss_max_bias": static_error(c, at, bias_current=BIAS_MAX)})
    return rows
