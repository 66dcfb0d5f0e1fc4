"""Switched-capacitor resistor: the averaged resistance 1/(f C_s) against exact charge sharing
(closed form, stated tolerance), its error currents, its realism checks, and the PID circuit
that builds its GOhm elements from it."""

import doctest
import math

import numpy as np
import pytest

import analog_models.switched_capacitor_resistor as scr_module
from analog_models.pid_circuit import PidCircuit
from analog_models.switched_capacitor_resistor import (CLOCK_MARGIN, INJECTED_CHARGE,
                                                        SWITCH_LEAKAGE,
                                                        SwitchedCapacitorResistor)
from tb.bridge.evaluation import channel_preset, circuit_for


def test_docstring_examples():
    assert doctest.testmod(scr_module).failed == 0


@pytest.mark.parametrize("ratio", [0.001, 0.01, 0.1])
def test_sampled_charging_approaches_the_rc_curve_of_the_equivalent_resistor(ratio):
    # n periods of charge sharing, (c_load / (c_load + C_s))^n, against exp(-t / (R c_load))
    # at t = n / f: they differ by at most ~0.18 C_s / c_load (at n ~ c_load / C_s)
    c_load = 1e-9
    r = SwitchedCapacitorResistor(1.0 / (1e3 * ratio * c_load), 1e3)
    assert r.capacitance == pytest.approx(ratio * c_load, rel=1e-12)
    n = int(8 / ratio)
    v = r.sampled_charging(1.5, c_load, n)
    t = np.arange(1, n + 1) / r.clock
    rc = 1.5 * (1 - np.exp(-t / (r.resistance * c_load)))
    err = np.max(np.abs(v - rc)) / 1.5
    assert err <= 0.2 * ratio
    assert err >= 0.1 * ratio            # the sampling is there, not a copy of the RC curve
    assert v[-1] == pytest.approx(1.5, rel=1e-3)


def test_error_current_is_leakage_plus_injection():
    r = SwitchedCapacitorResistor(1e9, 2e3, switches=3)
    assert r.error_current == pytest.approx(3 * SWITCH_LEAKAGE + 2e3 * INJECTED_CHARGE)
    quiet = SwitchedCapacitorResistor(1e9, 2e3, switch_leakage=0.0, injected_charge=0.0)
    assert quiet.error_current == 0.0


def test_realism_names_capacitor_clock_and_pole():
    r = SwitchedCapacitorResistor(5e9, 1e3)           # C_s 0.2 pF
    assert r.realism_problems(1.0, "rd") == []
    tau = 1e-3                                        # a 159 Hz pole: the clock must be 15.9 kHz
    need = CLOCK_MARGIN / (2 * math.pi * tau)
    assert r.realism_problems(tau, "rd") == [
        f"rd: switched-capacitor clock 1000 Hz under 100x its fastest pole ({need:.3g} Hz)"]
    tiny = SwitchedCapacitorResistor(5e9, 2e6)
    assert tiny.realism_problems(1.0, "rs") == [
        "rs: switched-capacitor C_s = 1e-16 F outside 1e-14..1e-11 at 2e+06 Hz",
        "rs: switched-capacitor clock 2e+06 Hz above 1e+06"]


@pytest.mark.parametrize("kwargs, exc, msg", [
    ({"resistance": 0, "clock": 1e3}, ValueError,
     "SwitchedCapacitorResistor resistance must be a finite number > 0, not 0"),
    ({"resistance": 1e9, "clock": "fast"}, TypeError,
     "SwitchedCapacitorResistor clock must be a real number, not 'fast'"),
    ({"resistance": 1e9, "clock": 1e3, "switches": 0}, ValueError,
     "SwitchedCapacitorResistor switches must be an integer in 1..255, not 0"),
])
def test_validation_messages(kwargs, exc, msg):
    with pytest.raises(exc) as info:
        SwitchedCapacitorResistor(**kwargs)
    assert str(info.value) == msg


def test_circuit_builds_its_gohm_elements_as_switched_capacitors():
    ch = channel_preset("thermal")
    ideal = circuit_for(ch)
    sc = circuit_for(ch, switched_capacitor_clock=1e3, bias_currents=[1e-12] * 4)
    assert ideal.switched_capacitors == {} and len(ideal.realism_problems()) == 3
    assert set(sc.switched_capacitors) == {"ri_unit", "rd", "rs"}
    assert sc.realism_problems() == []
    # same element values: the same gains and the same fitness model
    assert sc.components() == ideal.components()
    assert sc.switched_capacitors["rd"].capacitance == pytest.approx(1 / (1e3 * ideal.rd))
    # node currents: bias plus the Ri cells' leakage and injection (I) and Rd's (D)
    ri, rd = sc.switched_capacitors["ri_unit"], sc.switched_capacitors["rd"]
    m = sc.max_code
    np.testing.assert_allclose(sc.node_currents, [
        1e-12, 1e-12 + m * SWITCH_LEAKAGE + m * INJECTED_CHARGE * 1e3,
        1e-12 + rd.error_current, 1e-12])
    assert ri.switches == m
    np.testing.assert_array_equal(ideal.node_currents, ideal.bias_currents)


def test_fast_channels_cannot_use_a_switched_capacitor_derivative():
    # the motor's derivative pole at Kd code 1 (Rs' Cd_unit = 0.5 ms) asks for a 32 kHz
    # clock, where Rd = 5 GOhm needs a 6 fF capacitor: its poly design is the buildable one
    c = circuit_for(channel_preset("motor"), switched_capacitor_clock=32e3)
    probs = c.realism_problems()
    assert any(p.startswith("rd: switched-capacitor C_s = 6.25e-15 F outside") for p in probs)


def test_circuit_rejects_a_bad_clock():
    with pytest.raises(ValueError) as info:
        PidCircuit(switched_capacitor_clock=-1.0)
    assert str(info.value) == ("PidCircuit switched_capacitor_clock must be a finite number > 0, "
                               "not -1.0")
