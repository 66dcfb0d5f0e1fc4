"""Batched closed loop: against python-control, closed-form steady state, per-candidate runs."""

import control
import numpy as np
import pytest

from analog_models.channels import GRID_OPTIMA, all_channels, all_codes, reference_cost
from analog_models.closed_loop import (BatchedController, ClosedLoop, LinearActuator,
                                       SensedPlant, ideal_pid, step_metrics)
from analog_models.dc_motor import DcMotor
from analog_models.lti_plant import LtiPlant
from analog_models.tachometer import TachometerSensor

G = control.tf([2.0], [0.05, 1.0]) * control.tf([1.0], [0.01, 1.0])
WIDE = LinearActuator(1.0, 0.0, -1e6, 1e6)


def _p_only(K, b=1):
    return BatchedController(np.zeros((b, 0, 0)), np.zeros((b, 0)), np.zeros((b, 0)),
                             np.broadcast_to(K, (b,)), -1e6, 1e6)


def test_ideal_pid_transfer_function():
    # C(j w) = kp + ki/(j w) + kd j w / (tau j w + 1), tolerance 1e-10 relative
    kp, ki, kd, tau = [2.0, 0.0, 5.0], [30.0, 1.0, 0.0], [0.01, 0.2, 0.0], [1e-3, 0.05, 1e-2]
    c = ideal_pid(kp, ki, kd, tau)
    w = np.array([0.1, 3.0, 100.0, 1e4])
    s = 1j * w
    for i in range(3):
        got = np.asarray(c.transfer_function(i)(s))
        ref = kp[i] + ki[i] / s + kd[i] * s / (tau[i] * s + 1)
        np.testing.assert_allclose(got, ref, rtol=1e-10)


def test_linear_loop_equals_python_control_sampled_feedback():
    # no limit is reached: the simulation is the discrete loop Gd Cd / (1 + Gd Cd) with both
    # parts ZOH-discretised (tolerance 1e-9 V)
    dt = 1e-3
    kp, ki, kd, tau = 1.2, 15.0, 0.004, 2e-3
    c = ideal_pid(kp, ki, kd, tau, -1e6, 1e6)
    r = ClosedLoop(LtiPlant(G), WIDE, dt).simulate(c, 1.0, 400)
    Cs = control.tf([kp], [1]) + control.tf([ki], [1, 0]) + control.tf([kd, 0], [tau, 1])
    T = control.feedback(control.c2d(G, dt, "zoh") * control.c2d(Cs, dt, "zoh"), 1)
    _, y = control.step_response(T, T=r.t)
    np.testing.assert_allclose(r.v_meas[0], y, atol=1e-9)
    np.testing.assert_allclose(r.e[0], 1.0 - y, atol=1e-9)


def test_input_offset_is_an_input_disturbance_the_loop_rejects_like_python_control():
    # a step d added to u from sample 100 (the load-step experiment's test disturbance): the
    # response equals python-control's sampled loop from d to y, G/(1 + G C), tolerance 1e-9 V;
    # a P-only loop keeps the closed-form offset y = G(0) d / (1 + Kp G(0)); the recorded u is
    # the PID's own output
    dt, d, k0 = 1e-3, 0.3, 100
    kp, ki = 1.5, 20.0
    c = ideal_pid(kp, ki, 0.0, dt, -1e6, 1e6)
    offset = np.where(np.arange(600) >= k0, d, 0.0)
    loop = ClosedLoop(LtiPlant(G), WIDE, dt)
    r = loop.simulate(c, 0.0, 600, input_offset=offset, store=("v_meas", "u"))
    Gd = control.c2d(G, dt, "zoh")
    Cd = control.c2d(control.tf([kp], [1]) + control.tf([ki], [1, 0]), dt, "zoh")
    _, y = control.step_response(control.feedback(Gd, Cd), T=r.t[:600 - k0])
    np.testing.assert_allclose(r.v_meas[0, k0:], d * y, atol=1e-9)
    assert np.all(r.v_meas[0, :k0 + 1] == 0.0)
    p = loop.simulate(_p_only(kp), 0.0, 3000, input_offset=d)
    assert p.v_meas[0, -1] == pytest.approx(2.0 * d / (1 + 2.0 * kp), rel=1e-9)
    np.testing.assert_allclose(p.u[0], -kp * p.v_meas[0], atol=1e-15)
    with pytest.raises(ValueError, match="input_offset must be finite"):
        loop.simulate(c, 0.0, 10, input_offset=np.inf)


def test_p_only_steady_state_error_of_the_motor_channel_chain():
    # e_ss = r / (1 + K G(0)), G(0) = actuator gain x Kt/(R b + Kt Ke) x tach V per rad/s,
    # all from the analytic formulas (tolerance 1e-6 relative)
    motor, tach = DcMotor(), TachometerSensor()
    act = LinearActuator(2.4, 0.0, 0.0, 6.0)
    G0 = 2.4 * motor.steady_state_speed(1.0) * tach.volts_per_hz * 2 / (2 * np.pi)
    K = np.array([0.5, 1.0, 2.0])
    loop = ClosedLoop(SensedPlant(motor, tach), act, 1e-3)
    r = loop.simulate(_p_only(K, 3), 2.5, 2000)
    np.testing.assert_allclose(r.e[:, -1], 2.5 / (1 + K * G0), rtol=1e-6)
    assert np.all(r.u[:, -1] * 2.4 < 6.0)      # the drive is not saturated


def test_batch_equals_per_candidate_runs():
    ch = all_channels()["motor"]
    rng = np.random.default_rng(5)
    codes = rng.integers(0, 16, size=(24, 3))
    c = ch.ideal_controller(codes)
    loop = ch.closed_loop()
    kw = dict(n_steps=300)
    batch = loop.step(c, ch.v_final, v_initial=ch.v_initial, **kw)
    for i in range(len(codes)):
        one = loop.step(c.take(i), ch.v_final, v_initial=ch.v_initial, **kw)
        for name in ("v_meas", "e", "u"):
            np.testing.assert_allclose(getattr(one, name)[0], getattr(batch, name)[i],
                                       rtol=1e-12, atol=1e-12)


def test_no_nan_for_huge_gains_and_unstable_plants():
    kp = np.array([0.0, 1e9, 1e12, 1e3, 1e9])
    ki = np.array([1e12, 1e9, 0.0, 1e6, 1e12])
    kd = np.array([0.0, 1e3, 1e6, 1e3, 1e6])
    tau = np.array([1e-3, 1e-9, 1e-12, 1e-6, 1e-9])
    c = ideal_pid(kp, ki, kd, tau)
    for ch in all_channels().values():
        r = ch.closed_loop().step(c, ch.v_final, 400, v_initial=ch.v_initial, store=(
            "v_meas", "e", "u", "v_act"))
        for a in (r.v_meas, r.e, r.u, r.v_act, r.x_final, r.xc_final):
            assert np.all(np.isfinite(a))
        assert np.all((r.u >= -2.5) & (r.u <= 2.5))
        assert np.all((r.v_meas >= 0) & (r.v_meas <= 5))
    unstable = ClosedLoop(LtiPlant(control.tf([1.0], [1.0, -50.0])),
                          LinearActuator(1.0, 0.0, -1.0, 1.0), 1e-2)
    r = unstable.simulate(ideal_pid(kp, ki, kd, tau), 1.0, 2000)
    assert np.all(np.isfinite(r.v_meas)) and np.all(np.abs(r.x_final) <= 1e12)


def test_step_metrics_follow_python_control_step_info():
    # same sample-based definitions: exact equality up to rounding (1e-12)
    t = np.linspace(0, 8, 801)
    for zeta in (0.2, 0.5, 0.9, 1.5):
        _, y = control.step_response(control.tf([1.0], [1.0, 2 * zeta, 1.0]), T=t)
        ref = control.step_info(y, t)
        for offset in (0.0, 1.7):
            got = step_metrics(t, y + offset, y[-1] + offset)
            assert got["rise_time"] == pytest.approx(ref["RiseTime"], abs=1e-12)
            assert got["settling_time"] == pytest.approx(ref["SettlingTime"], abs=1e-12)
            assert got["overshoot"] == pytest.approx(ref["Overshoot"], abs=1e-9)
            assert got["peak_time"] == pytest.approx(ref["PeakTime"], abs=1e-12)
            assert got["peak"] - offset == pytest.approx(ref["Peak"], abs=1e-12)
    # downward step, never reaching 90 %, and IAE/ISE of a constant error
    y = 2.0 - 0.5 * (1 - np.exp(-t))
    m = step_metrics(t, y, 1.5)
    assert m["rise_time"] == pytest.approx(
        control.step_info(y - 2.0, t, yfinal=-0.5)["RiseTime"], abs=1e-12)
    m = step_metrics(t, np.full(t.size, 0.2), 1.0, y_initial=0.0)
    assert np.isinf(m["rise_time"]) and np.isinf(m["settling_time"])
    assert m["iae"] == pytest.approx(0.8 * t.size * 0.01) and m["ise"] == pytest.approx(
        0.64 * t.size * 0.01)
    batch = step_metrics(t, np.stack([y, y]), [1.5, 1.5])
    assert batch["overshoot"].shape == (2,)


def test_equilibrium_start_holds_and_pi_rejects_a_load_step():
    codes = np.array([GRID_OPTIMA[n]["codes"] for n in ("motor", "thermal", "gyro")])
    for ch in all_channels().values():
        r = ch.closed_loop().step(ch.ideal_controller(codes), ch.v_initial, 200,
                                  v_initial=ch.v_initial)
        assert np.max(np.abs(r.e)) < 1e-9
    ch = all_channels()["motor"]
    K = 6000
    w = np.zeros((K, 1))
    w[500:, 0] = 1.5e-3                                        # load torque step at 0.05 s
    r = ch.closed_loop().step(ch.ideal_controller(GRID_OPTIMA["motor"]["codes"]), 2.5, K,
                              v_initial=2.5, disturbance=w)
    e = r.e[0]
    assert np.max(np.abs(e[:500])) < 1e-9 and np.max(e) > 0.05   # speed dropped at the step
    # integral action restores it (slowly: the optimum's PI zero is at Ki/Kp = 5.3 rad/s)
    assert 0 < e[-1] < 0.1 * np.max(e)


def test_channel_grids_have_interior_optima():
    codes = all_codes()
    for name, ch in all_channels().items():
        r = ch.step_response(ch.ideal_controller(codes), store=("v_meas", "e"))
        m = r.metrics(y_final=ch.v_final, y_initial=ch.v_initial)
        J = reference_cost(m, ch.v_final - ch.v_initial, ch.window)
        best = codes[np.argmin(J)]
        assert np.all((best >= 1) & (best <= 14)), (name, best)
        stored = np.ravel_multi_index(GRID_OPTIMA[name]["codes"], (16, 16, 16))
        assert J[stored] <= 1.02 * J.min()
        assert J[stored] == pytest.approx(GRID_OPTIMA[name]["cost"], abs=1e-3)


def test_scenarios_and_actuator_duck_typing():
    ch = all_channels()["gyro"]
    heavy = ch.disturbed("payload")
    assert heavy.plant.plant.axis_inertia == 3e-4 and ch.plant.plant.axis_inertia == 1e-4
    c = ch.ideal_controller(GRID_OPTIMA["gyro"]["codes"])
    assert heavy.cost(heavy.step_response(c)) != pytest.approx(ch.cost(ch.step_response(c)))

    class Averaged:                       # like PwmDriver: averaged(u), no inverse()
        def averaged(self, u):
            return np.clip(2.4 * u, -6.0, 6.0)

    loop = ClosedLoop(ch.plant, Averaged(), ch.dt)
    a = loop.step(c, ch.v_final, 300, v_initial=ch.v_initial)
    b = ch.closed_loop().step(c, ch.v_final, 300, v_initial=ch.v_initial)
    np.testing.assert_allclose(a.v_meas, b.v_meas, atol=1e-9)


def test_from_state_space_shapes_and_validation():
    b = 3
    A = np.zeros((b, 2, 2))
    A[:, 1, 1] = -100.0
    B = np.ones((b, 2, 1))
    C = np.ones((b, 1, 2))
    D = np.ones((b, 1, 1))
    c = BatchedController.from_state_space((A, B, C, D), (-2.4, 2.4))
    assert c.batch == 3 and c.n_states == 2 and c.B.shape == (3, 2) and c.D.shape == (3,)
    with pytest.raises(ValueError, match=r"^BatchedController u_max must be > u_min, not -3$"):
        BatchedController(A, B, C, D, 2.0, -3)
    with pytest.raises(ValueError, match=r"^ideal_pid kp must be finite and >= 0, not -1\.0$"):
        ideal_pid(-1.0, 0, 0, 1e-3)
    with pytest.raises(ValueError, match=r"^ideal_pid tau_d must be positive and finite, not 0\.0$"):
        ideal_pid(1.0, 0, 0, 0.0)
    with pytest.raises(ValueError, match=r"^ClosedLoop dt must be a positive finite number, not 0$"):
        ClosedLoop(LtiPlant(G), WIDE, 0)
    with pytest.raises(TypeError, match=r"^ClosedLoop plant must be a Plant, not 3$"):
        ClosedLoop(3, WIDE, 1e-3)
    loop = ClosedLoop(LtiPlant(G), WIDE, 1e-3)
    with pytest.raises(ValueError, match=r"^ClosedLoop store must name v_meas, e, u or v_act, not 'x'$"):
        loop.simulate(c, 1.0, 10, store=("x",))
    with pytest.raises(ValueError, match=r"^ClosedLoop n_steps must be an integer >= 1, not 0$"):
        loop.simulate(c, 1.0, 0)
    with pytest.raises(ValueError, match=r"^LinearActuator gain must be nonzero, not 0$"):
        LinearActuator(gain=0)


def test_sensed_plant_is_the_series_connection():
    motor, tach = DcMotor(), TachometerSensor()
    sp = SensedPlant(motor, tach).linear_model().to_control()
    ref = control.series(motor.linear_model().to_control(), tach.linear_model().to_control())
    w = np.array([1.0, 30.0, 1e3, 1e5])
    np.testing.assert_allclose(np.asarray(sp(1j * w)), np.asarray(ref(1j * w)), rtol=1e-9)


def test_larger_controllers_take_the_einsum_path_with_the_same_result():
    # pad the ideal PID with two decoupled stable states: n_c = 4 uses the einsum update
    ch = all_channels()["gyro"]
    c = ch.ideal_controller(np.array([[9, 7, 9], [3, 2, 1]]))
    b = c.batch
    A = np.zeros((b, 4, 4))
    A[:, :2, :2] = c.A
    A[:, 2, 2] = A[:, 3, 3] = -50.0
    B = np.concatenate([c.B, np.ones((b, 2))], axis=1)
    C = np.concatenate([c.C, np.zeros((b, 2))], axis=1)
    big = BatchedController(A, B, C, c.D, c.u_min, c.u_max,
                            np.concatenate([c.x_min, np.full((b, 2), -np.inf)], axis=1),
                            np.concatenate([c.x_max, np.full((b, 2), np.inf)], axis=1))
    r1 = ch.step_response(c)
    r2 = ch.step_response(big)
    np.testing.assert_allclose(r2.v_meas, r1.v_meas, rtol=1e-12, atol=1e-12)
