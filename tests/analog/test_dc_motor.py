"""DC motor vs analytic steady state and time constants (Faulhaber 1524 T 006 SR)."""

import math

import numpy as np
import pytest

from analog_models.dc_motor import DcMotor, RPM_PER_RAD_S


def test_steady_state_speed_matches_analytic_formula():
    # tolerance 1e-9 relative: equilibrium of the linear model vs V Kt / (R b + Kt Ke)
    m = DcMotor()
    R, kt, ke, b = m.resistance, m.torque_constant, m.back_emf_constant, m.viscous_friction
    for V in (1.0, 3.0, 6.0):
        op = m.operating_point(actuator=V)
        assert op.y == pytest.approx(V * kt / (R * b + kt * ke), rel=1e-9)
        assert op.x[0] == pytest.approx((V - ke * op.y) / R, rel=1e-9)   # current


def test_steady_state_with_load_torque_and_simulation():
    # after 20 mechanical time constants the simulated speed is within 1e-6 of the analytic
    m = DcMotor(load_torque=1e-3)
    dt = 1e-4
    K = int(20 * m.time_constants()["mechanical"] / dt)
    y = m.discretise(dt).response(np.full(K, 4.0), w=m.nominal_disturbance())
    expected = (m.torque_constant * 4.0 - m.resistance * 1e-3) / (
        m.resistance * m.viscous_friction + m.torque_constant * m.back_emf_constant)
    assert y[-1] == pytest.approx(expected, rel=1e-6)
    assert m.steady_state_speed(4.0) == pytest.approx(expected, rel=1e-12)


def test_datasheet_consistency():
    # datasheet: no-load speed 9500 rpm at 6 V, mechanical time constant 8.2 ms (tolerance 1 %:
    # the datasheet rounds k_M and k_E)
    m = DcMotor()
    assert m.steady_state_speed(6.0) * RPM_PER_RAD_S == pytest.approx(9500, rel=0.01)
    assert m.time_constants()["mechanical"] == pytest.approx(8.2e-3, rel=0.01)
    assert m.time_constants()["electrical"] == pytest.approx(110e-6 / 5.1, rel=1e-12)


def test_poles_are_the_electrical_and_mechanical_time_constants():
    # tau_e / tau_m = 0.3 %: the exact eigenvalues agree with -1/tau to 0.5 %
    m = DcMotor()
    poles = np.sort(-m.linear_model().poles().real)
    tc = m.time_constants()
    assert poles[0] == pytest.approx(1 / tc["mechanical"], rel=5e-3)
    assert poles[1] == pytest.approx(1 / tc["electrical"], rel=5e-3)


def test_step_reaches_63_percent_at_tau_m():
    # tolerance 1 %: first-order approximation of the speed step (tau_e adds a 22 us lag)
    m = DcMotor()
    tau = m.time_constants()["mechanical"]
    dt = 1e-5
    y = m.discretise(dt).response(np.full(int(round(tau / dt)) + 1, 6.0))
    assert y[-1] / m.steady_state_speed(6.0) == pytest.approx(1 - math.exp(-1), rel=0.01)


def test_zero_inductance_gives_first_order_model():
    m0 = DcMotor(inductance=0.0)
    assert m0.linear_model().n_states == 1
    assert m0.operating_point(actuator=6.0).y == pytest.approx(DcMotor().steady_state_speed(6.0))


def test_with_params_is_a_disturbance_scenario():
    m = DcMotor()
    m2 = m.with_params(load_torque=2e-3)
    assert m2.load_torque == 2e-3 and m.load_torque == 0.0
    assert m2.operating_point(actuator=6.0).y < m.operating_point(actuator=6.0).y
    with pytest.raises(TypeError) as info:
        m.with_params(mass=1.0)
    assert str(info.value) == ("DcMotor has no parameter 'mass'; valid: back_emf_constant, "
                               "inductance, load_inertia, load_torque, nominal_voltage, "
                               "resistance, rotor_inertia, torque_constant, viscous_friction")
    with pytest.raises(TypeError) as info:
        m.with_params(resistence=1.0)
    assert str(info.value).startswith("DcMotor has no parameter 'resistence' (did you mean "
                                      "'resistance'?); valid: back_emf_constant, ")


def test_validation_messages():
    with pytest.raises(ValueError, match=r"^DcMotor resistance must be a positive finite number, not -1\.0$"):
        DcMotor(resistance=-1.0)
    with pytest.raises(TypeError, match=r"^DcMotor inductance must be a real number, not 'a'$"):
        DcMotor(inductance="a")
    with pytest.raises(ValueError, match=r"^DcMotor viscous_friction must be a finite number >= 0, not -0\.1$"):
        DcMotor(viscous_friction=-0.1)
    with pytest.raises(TypeError, match=r"^DcMotor rotor_inertia must be a real number, not True$"):
        DcMotor(rotor_inertia=True)
