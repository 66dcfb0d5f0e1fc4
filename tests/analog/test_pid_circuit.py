"""PID circuit (paper Fig. 3): batched state space vs the ideal PID with derivative pole
(frequency response, scipy lsim), gains() vs state-space step/ramp behaviour, integrator and
differentiator closed forms incl. rail saturation and soft wind-up, slew, design helper,
mismatch, and robustness over every code."""

import math

import numpy as np
import pytest
import scipy.signal as sig

from analog_models.opamp import OpAmp
from analog_models.pid_circuit import PidCircuit, PidState

ALL_CODES = np.stack(np.meshgrid(*[np.arange(16)] * 3, indexing="ij"), -1).reshape(-1, 3)
SOME_CODES = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1], [3, 5, 7], [15, 15, 15],
                       [15, 0, 15], [7, 15, 0], [2, 9, 4]])


def _ideal_tf(kp, ki, kd, tau):
    """Ideal PID with derivative pole: Kp + Ki/s + Kd s/(1 + tau s), as (num, den)."""
    if kd == 0:
        return [kp, ki], [1.0, 0.0]
    return [kp * tau + kd, kp + ki * tau, ki], [tau, 1.0, 0.0]


def test_interface_shapes_and_rails():
    pid = PidCircuit()
    assert pid.rails == pytest.approx((-2.45, 2.45), abs=1e-12)
    for dyn, n in ((False, 2), (True, 6)):
        A, B, C, D = pid.state_space(ALL_CODES, opamp_dynamics=dyn)
        assert A.shape == (4096, n, n) and B.shape == (4096, n, 1)
        assert C.shape == (4096, 1, n) and D.shape == (4096, 1, 1)
        for m in (A, B, C, D):
            assert np.all(np.isfinite(m))
        # stable or marginally stable (the integrator) for every code
        eig = np.linalg.eigvals(A)
        assert np.all(eig.real <= 1e-9 * np.abs(eig).max())
    A, B, C, D = pid.state_space([3, 4, 5])
    assert A.shape == (1, 2, 2)
    g = pid.gains([3, 4, 5])
    assert g.kp.shape == (1,)


def test_default_ranges_and_linear_code_mapping():
    pid = PidCircuit()
    assert pid.gain_max.kp == pytest.approx(15.0, rel=1e-12)
    assert pid.gain_max.kd == pytest.approx(15e-3, rel=1e-12)
    g = pid.gains(ALL_CODES)
    nom = pid.nominal_gains(ALL_CODES)
    # Ki and Kd are exactly code x LSB (tolerance: the attenuator's Thevenin resistance in
    # series with Ri bends Ki by < 1 %); Kp differs only by the bypass switches (B R_on / R1)
    np.testing.assert_allclose(g.kd, nom.kd, rtol=1e-12)
    np.testing.assert_allclose(g.ki, nom.ki, rtol=1e-2)
    assert np.all(np.abs(g.kp - nom.kp) <= 4 * 500 / 100e3 + 1e-12)
    assert np.all(g.ki[ALL_CODES[:, 1] == 0] == 0) and np.all(g.kd[ALL_CODES[:, 2] == 0] == 0)


def test_frequency_response_equals_ideal_pid_with_derivative_pole():
    # independent: H(jw) from the matrices vs Kp + Ki/jw + Kd jw/(1 + jw tau) from gains()
    pid = PidCircuit(mismatch_sigma=0.01, seed=3)
    A, B, C, D = pid.state_space(ALL_CODES)
    g = pid.gains(ALL_CODES)
    tau = pid.derivative_time_constant(ALL_CODES)
    for w in (0.1, 10.0, 1e3, 1e5):
        s = 1j * w
        x = np.linalg.solve(s * np.eye(2) - A, B.astype(complex))
        h = (C @ x)[:, 0, 0] + D[:, 0, 0]
        ideal = g.kp + g.ki / s + g.kd * s / (1 + s * tau)
        np.testing.assert_allclose(h, ideal, rtol=1e-9, atol=1e-12)


def test_simulate_matches_scipy_lsim_of_ideal_pid_zoh():
    # the nonlinear time stepper, kept in its linear range, vs scipy.signal.lsim (ZOH, i.e.
    # interp=False) of the ideal PID transfer function; tolerance 1e-9 V
    pid = PidCircuit(mismatch_sigma=0.005, seed=11)
    dt, n = 1e-4, 400
    t = np.arange(n) * dt
    e = 1e-3 * np.where(t < 0.01, 1.0, 0.0) + 0.02 * t * (t >= 0.02)  # step, then ramp
    resp = pid.simulate(e, dt, SOME_CODES)
    g = pid.gains(SOME_CODES)
    tau = pid.derivative_time_constant(SOME_CODES)
    for i in range(len(SOME_CODES)):
        num, den = _ideal_tf(g.kp[i], g.ki[i], g.kd[i], tau[i])
        _, y, _ = sig.lsim((num, den), e, t, interp=False)
        np.testing.assert_allclose(resp.u[i], y, rtol=0, atol=1e-9)


def test_state_space_ramp_response_closed_form():
    # continuous ramp e = r t: u = Kp r t + Ki r t^2/2 + Kd r (1 - exp(-t/tau)); lsim with
    # linear interpolation is exact for a ramp; tolerance 1e-9 relative to the peak
    pid = PidCircuit()
    A, B, C, D = pid.state_space(SOME_CODES)
    g = pid.gains(SOME_CODES)
    tau = pid.derivative_time_constant(SOME_CODES)
    t = np.linspace(0, 0.05, 501)
    r = 0.1
    for i in range(len(SOME_CODES)):
        _, y, _ = sig.lsim((A[i], B[i], C[i], D[i]), r * t, t)
        d_term = g.kd[i] * r * (1 - np.exp(-t / tau[i])) if g.kd[i] > 0 else 0.0
        expect = g.kp[i] * r * t + g.ki[i] * r * t ** 2 / 2 + d_term
        np.testing.assert_allclose(y, expect, atol=1e-9 * max(1.0, np.abs(expect).max()))


def test_gains_consistent_with_state_space_dc_slope_and_ramp_offset():
    # Late step response u = Kp + Ki t (derivative transient gone): intercept Kp, slope Ki.
    # Late ramp response minus Kp t + Ki t^2/2 -> Kd. Tolerances 1e-6 relative.
    pid = PidCircuit(mismatch_sigma=0.02, seed=5)
    codes = SOME_CODES[SOME_CODES[:, 2] > 0]
    A, B, C, D = pid.state_space(codes)
    g = pid.gains(codes)
    tau = pid.derivative_time_constant(codes)
    for i in range(len(codes)):
        t = np.linspace(0, 60 * tau[i], 3001)
        _, ys, _ = sig.lsim((A[i], B[i], C[i], D[i]), np.ones_like(t), t)
        slope = (ys[-1] - ys[-2]) / (t[-1] - t[-2])
        assert slope == pytest.approx(g.ki[i], rel=1e-6, abs=1e-9)
        assert ys[-1] - g.ki[i] * t[-1] == pytest.approx(g.kp[i], rel=1e-6)
        _, yr, _ = sig.lsim((A[i], B[i], C[i], D[i]), t, t)
        resid = yr[-1] - g.kp[i] * t[-1] - g.ki[i] * t[-1] ** 2 / 2
        assert resid == pytest.approx(g.kd[i], rel=1e-6)


def test_integrator_ramp_slope_is_minus_v_over_rc_then_rail():
    pid = PidCircuit()
    code = 5
    # independent: Ri from the bank formula, plus the divider's Thevenin resistance
    ri = (10e6 + 500.0) / code + 0.01 * 0.99 * 100e3
    rc = ri * 100e-12
    v = 0.2
    dt, n = 1e-4, 300
    resp = pid.simulate(np.full(n, v), dt, [0, code, 0])
    vi = resp.v_i[0]
    slope = np.diff(vi[:50]) / dt
    np.testing.assert_allclose(slope, -0.01 * v / rc, rtol=1e-9)   # -alpha V / (R C)
    t_sat = 2.45 / (0.01 * v / rc)
    assert np.all(vi[np.arange(n) * dt > t_sat + dt] == pytest.approx(-2.45, abs=1e-15))
    assert np.all(vi >= -2.45)


def test_integrator_soft_windup_and_recovery_closed_form():
    # alpha = 1, Ki = 1/(Ri Ci) ~ 1000/s; e = +1 V drives the output to the lower rail, the
    # released inverting input then pulls the capacitor towards e - v_rail with tau = Ri Ci;
    # after e -> -1 V the output leaves the rail at t = tau ln((v0 - 1.45)/(2.45 - 1.45)) and
    # ramps at 1/(Ri Ci) V/s. Tolerance 1e-9 V on the samples after leaving.
    pid = PidCircuit(integrator_attenuation=1.0)
    ri = 10e6 + 500.0
    tau = ri * 100e-12
    k = 1.0 / tau
    dt, n1, n2 = 1e-5, 1000, 600
    e = np.r_[np.ones(n1), -np.ones(n2)]
    resp, state = pid.simulate(e[:n1], dt, [0, 1, 0], return_state=True)
    lo = -2.45
    t_sat = 2.45 / k
    t1 = n1 * dt
    v_ci_expect = (1.0 - lo) + (-lo - (1.0 - lo)) * math.exp(-(t1 - t_sat) / tau)
    assert state.v_ci[0] == pytest.approx(v_ci_expect, abs=1e-9)   # soft wind-up: 3.45 V max
    resp2 = pid.simulate(e[n1:], dt, [0, 1, 0], state=state)
    t_leave = tau * math.log((v_ci_expect - 1.45) / (2.45 - 1.45))
    t = np.arange(n2) * dt
    after = (t > t_leave + dt) & (t < t_leave + 4.9 / k)   # until the upper rail
    np.testing.assert_allclose(resp2.v_i[0, after], lo + k * (t[after] - t_leave), atol=1e-9)
    assert np.all(resp2.v_i[0, t < t_leave] == pytest.approx(lo, abs=1e-15))


def test_differentiator_step_closed_form():
    # RC step: v_cd = E (1 - exp(-t/tau)), v_d = -N E exp(-t/tau), tau = Rs' Cd. 1e-12 V
    pid = PidCircuit()
    code = 6
    cd = code * 100e-12
    rs = 1e6 + 500.0 / code
    tau = rs * cd
    n_hf = 10e6 / rs
    big_e = 0.02
    dt, n = tau / 10, 100
    t = np.arange(n) * dt
    resp, st = pid.simulate(np.full(n, big_e), dt, [0, 0, code], return_state=True)
    np.testing.assert_allclose(resp.v_d[0], -n_hf * big_e * np.exp(-t / tau), atol=1e-12)
    assert st.v_cd[0] == pytest.approx(big_e * (1 - math.exp(-n * dt / tau)), abs=1e-12)
    assert pid.derivative_time_constant([0, 0, code])[0] == pytest.approx(tau, rel=1e-12)


def test_differentiator_saturated_step_closed_form():
    # E = 1 V wants -N E = -10 V: the output sits at -2.45 V while Cd charges through Rs'+Rd
    # towards E - v_rail; it leaves the rail when N (E - v_cd) = 2.45 and then decays with tau.
    pid = PidCircuit()
    code = 15
    cd = code * 100e-12
    rs = 1e6 + 500.0 / code
    tau, tau_s = rs * cd, (rs + 10e6) * cd
    n_hf = 10e6 / rs
    big_e, lo = 1.0, -2.45
    v_leave = big_e + lo / n_hf
    t_leave = -tau_s * math.log(1 - v_leave / (big_e - lo))
    dt, n = tau / 20, 2000
    t = np.arange(n) * dt
    resp = pid.simulate(np.full(n, big_e), dt, [0, 0, code])
    vd = resp.v_d[0]
    assert np.all(vd[t <= t_leave] == pytest.approx(lo, abs=1e-15))
    after = t > t_leave
    np.testing.assert_allclose(vd[after], lo * np.exp(-(t[after] - t_leave) / tau), atol=1e-9)


def test_slew_limit_on_stage_and_summer_outputs():
    pid = PidCircuit()
    sr = pid.opamp.slew_rate
    dt = 0.1e-6
    resp = pid.simulate(np.full(200, 0.1), dt, [15, 0, 0])   # P target -1.5 V, u +1.5 V
    vp, u = resp.v_p[0], resp.u[0]
    np.testing.assert_allclose(np.diff(vp[:90]), -sr * dt, rtol=1e-9)
    assert vp[-1] == pytest.approx(-1.5, rel=1e-12)
    assert np.all(np.abs(np.diff(u)) <= sr * dt * (1 + 1e-12))
    assert u[-1] == pytest.approx(1.5, rel=1e-12)


def test_summer_output_clips_at_rails():
    pid = PidCircuit()
    resp = pid.simulate(np.r_[np.full(50, 1.0), np.full(50, -1.0)], 1e-4, [15, 0, 0])
    assert resp.u[0, 10] == pytest.approx(2.45) and resp.u[0, -1] == pytest.approx(-2.45)


def test_no_nan_or_overflow_for_any_code_or_saturated_state():
    pid = PidCircuit(integrator_attenuation=1.0, mismatch_sigma=0.05, seed=9)
    rng = np.random.default_rng(0)
    e = rng.choice([-5.0, 5.0, 0.0, 1e-6], size=60)
    state = PidState(v_ci=rng.uniform(-10, 10, 4096), v_cd=rng.uniform(-10, 10, 4096),
                     v_out=np.zeros((4096, 4)))
    for dt in (1e-7, 1e-4, 1.0):
        for clip in (True, False):
            resp = pid.simulate(e, dt, ALL_CODES, state=state, clip_input=clip)
            for arr in resp:
                assert np.all(np.isfinite(arr))
                assert np.all(arr >= -2.45) and np.all(arr <= 2.45)


def test_chunked_and_stepwise_runs_equal_one_run():
    pid = PidCircuit(offsets=[1e-5, -2e-5, 3e-5, -1e-5])
    rng = np.random.default_rng(1)
    e = rng.normal(0, 0.3, size=(len(SOME_CODES), 300))
    full = pid.simulate(e, 1e-4, SOME_CODES)
    first, st = pid.simulate(e[:, :120], 1e-4, SOME_CODES, return_state=True)
    second = pid.simulate(e[:, 120:], 1e-4, SOME_CODES, state=st)
    np.testing.assert_array_equal(np.concatenate([first.u, second.u], axis=1), full.u)
    sim = pid.simulator(SOME_CODES, 1e-4)
    u = np.stack([sim.step(e[:, k]) for k in range(300)], axis=1)
    np.testing.assert_array_equal(u, full.u)


def test_offsets_give_expected_quiescent_output():
    # e = 0, no integrator: u = 4 vos_s - (vos_p (1 + Kp) + vos_d) (D code > 0: DC gain 1)
    offs = [1e-3, 0.0, 2e-3, -1e-3]
    pid = PidCircuit(offsets=offs)
    resp = pid.simulate(np.zeros(20), 1e-3, [[4, 0, 3], [0, 0, 0]])
    kp = pid.gains([[4, 0, 3], [0, 0, 0]]).kp
    expect = 4 * offs[3] - (offs[0] * (1 + kp) + offs[2])
    np.testing.assert_allclose(resp.u[:, -1], expect, atol=1e-15)


def test_bias_currents_shift_each_stage_and_ramp_the_integrator():
    # e = 0, no offsets, I_b into every inverting input: v_p = I_b R2, v_d = I_b Rd,
    # v_i = I_b t / Ci (the current comes through Ci from the output), u = I_b R_sum - sum
    i_b = 150e-12
    pid = PidCircuit(bias_currents=[i_b] * 4, derivative_summer_gain=10.0)
    codes = [[4, 3, 3], [4, 0, 3]]
    dt, n = 1e-3, 200
    resp = pid.simulate(np.zeros(n), dt, codes)
    r2 = pid.code_parameters(codes)["r2"]
    t = np.arange(n) * dt
    np.testing.assert_allclose(resp.v_p, (i_b * r2)[:, None] + 0 * t, rtol=1e-12)
    np.testing.assert_allclose(resp.v_d, i_b * pid.rd + 0 * resp.v_d, rtol=1e-12)
    np.testing.assert_allclose(resp.v_i, np.broadcast_to(i_b * t / pid.ci, (2, n)),
                               rtol=1e-9, atol=1e-15)
    gd = pid.derivative_summer_gain
    np.testing.assert_allclose(resp.u, i_b * pid.r_sum - (resp.v_p + resp.v_i + gd * resp.v_d),
                               rtol=1e-12, atol=1e-15)
    # ki code 0 (no input resistor): the ramp goes on to the rail and stays there
    lo, hi = pid.rails
    t_rail = hi * pid.ci / i_b
    late = pid.simulate(np.zeros(int(1.5 * t_rail / 0.01)), 0.01, [0, 0, 0])
    k = int(round(t_rail / 0.01))
    assert late.v_i[0, k - 2] < hi and late.v_i[0, k + 2] == hi == late.v_i[0, -1]


def test_bias_current_into_the_integrator_is_an_input_of_minus_ib_over_g():
    # with a resistor in, I_b acts as the input alpha e = -I_b / G_tot (railed or not):
    # the same circuit driven by that input without bias current gives the same run
    i_b = 80e-12
    with_ib = PidCircuit(bias_currents=[0.0, i_b, 0.0, 0.0])
    plain = PidCircuit()
    codes = [0, 5, 0]
    g = float(plain.ri_bank.conductance(np.array([5]))[0])
    g_tot = g / (1 + g * plain.attenuator_thevenin)
    e = np.concatenate([np.zeros(50), np.full(300, 0.4), np.full(300, -0.5)])
    a = with_ib.simulate(e, 1e-3, codes)
    b = plain.simulate(e - i_b / g_tot / plain.integrator_attenuation, 1e-3, codes,
                       clip_input=False)
    assert np.max(a.v_i) == pytest.approx(plain.rails[1])     # it rails, and leaves the rail
    np.testing.assert_allclose(a.v_i, b.v_i, atol=1e-12)


def test_design_keeps_the_integrator_slow_against_the_opamp_gbw():
    # a finite-GBW integrator needs the input (dv/dt) / omega_t to ramp: Ki is low by
    # 1 / (1 + 1 / (omega_t R Ci)); the design keeps R_top Ci >= 100 / omega_t (<= 1 %)
    kw = dict(derivative_hf_gain=10.0, max_resistance=10e6)
    slow = PidCircuit.design_for_ranges(22.5, 120.0, 0.075, **kw)
    fast = PidCircuit.design_for_ranges(22.5, 120.0, 0.075, opamp=OpAmp(gbw=35e6), **kw)
    for c in (slow, fast):
        r_top = (c.ri_bank.unit + c.r_switch) / c.max_code + c.attenuator_thevenin
        assert r_top * c.ci >= 100 / c.opamp.omega_t
        assert c.gain_max.ki == pytest.approx(120.0, rel=1e-9)
    # with 350 kHz the 100 pF / alpha 1e-3 design (8.3 us) is refused: 1 nF and alpha 0.01
    assert (slow.ci, slow.integrator_attenuation) == (1e-9, 0.01)
    assert (fast.ci, fast.integrator_attenuation) == (100e-12, 1e-3)


def _inverting(zf_over_zi, a_s):
    """Closed-loop gain of an inverting stage with op-amp gain A(s): -(Zf/Zi)/(1+(1+Zf/Zi)/A)."""
    return -zf_over_zi / (1 + (1 + zf_over_zi) / a_s)


@pytest.mark.parametrize("gd", [1.0, 10.0])
def test_opamp_dynamics_state_space_equals_impedance_closed_form(gd):
    # independent expectation: each stage from its impedances with A(s) = A0 wp/(s + wp),
    # the summer likewise (noise gain 3 + G_d); tolerance 1e-9 relative, 1e-3..1e7 rad/s
    pid = PidCircuit(derivative_summer_gain=gd, rs=1e6 * gd, mismatch_sigma=0.01, seed=2)
    codes = SOME_CODES
    Ad, Bd, Cd, Dd = pid.state_space(codes, opamp_dynamics=True)
    op = pid.opamp
    r2 = pid.r2_bank.resistance(codes[:, 0])
    g_i = pid.ri_bank.conductance(codes[:, 1])
    cd = pid.cd_bank.capacitance(codes[:, 2])
    rs = pid.rs + pid.cd_bank.series_resistance(codes[:, 2])
    for w in np.logspace(-3, 7, 21):
        s = 1j * w
        a_s = op.a0 * op.omega_p / (s + op.omega_p)
        h_p = _inverting(r2 / pid.r1, a_s)
        zi_i = 1 / np.where(g_i > 0, g_i, 1e-300) + pid.attenuator_thevenin
        h_i = pid.integrator_attenuation * _inverting(1 / (s * pid.ci * zi_i), a_s)
        h_i = np.where(g_i > 0, h_i, 0)
        with np.errstate(divide="ignore", invalid="ignore"):
            h_d = np.where(cd > 0, _inverting(pid.rd / (rs + 1 / (s * cd)), a_s), 0)
        u = -(h_p + h_i + gd * h_d) / (1 + (3 + gd) / a_s)
        hd = (Cd @ np.linalg.solve(s * np.eye(6) - Ad, Bd.astype(complex)))[:, 0, 0]
        np.testing.assert_allclose(hd, u, rtol=1e-9, atol=1e-12)


def test_opamp_dynamics_departure_from_ideal_is_small_in_the_loop_band():
    # Between the integrator's finite-gain leak and the stage poles the two models agree to
    # ~k/omega_t (the attenuated integrator's RC rate over 2 pi GBW, 0.7 % at code 15)
    pid = PidCircuit()
    Ai, Bi, Ci, Di = pid.state_space(SOME_CODES)
    Ad, Bd, Cd, Dd = pid.state_space(SOME_CODES, opamp_dynamics=True)
    for w in (10.0, 100.0):
        s = 1j * w
        hi = (Ci @ np.linalg.solve(s * np.eye(2) - Ai, Bi.astype(complex)))[:, 0, 0] + Di[:, 0, 0]
        hd = (Cd @ np.linalg.solve(s * np.eye(6) - Ad, Bd.astype(complex)))[:, 0, 0]
        np.testing.assert_allclose(hd, hi, rtol=1e-2)
    # DC: the finite-gain integrator is a lossy one with DC gain alpha A0 (not infinite)
    i_on = SOME_CODES[:, 1] > 0
    h0 = (-Cd[i_on] @ np.linalg.solve(Ad[i_on], Bd[i_on]))[:, 0, 0]
    np.testing.assert_allclose(h0, 0.01 * pid.opamp.a0, rtol=1e-3)


def test_opamp_dynamics_p_only_step_matches_two_pole_closed_form():
    # kp only: u = Kp e through the P stage pole and the summer pole (noise gains 1+Kp and 4)
    op = OpAmp(a0=1e5)
    pid = PidCircuit(opamp=op)
    A, B, C, D = pid.state_space([15, 0, 0], opamp_dynamics=True)
    kp = pid.gains([15, 0, 0]).kp[0]
    p1 = op.omega_p * (1 + op.a0 * pid.r1 / (pid.r1 + kp * pid.r1))
    p2 = op.omega_p * (1 + op.a0 / 4)
    g1 = -op.a0 * (kp / (1 + kp)) / (1 + op.a0 / (1 + kp))
    g2 = -(op.a0 / 4) / (1 + op.a0 / 4)
    t = np.linspace(0, 20 / min(p1, p2), 400)
    _, y, _ = sig.lsim((A[0], B[0], C[0], D[0]), np.ones_like(t), t)
    expect = g1 * g2 * (1 - (p2 * np.exp(-p1 * t) - p1 * np.exp(-p2 * t)) / (p2 - p1))
    np.testing.assert_allclose(y, expect, atol=1e-9)


@pytest.mark.parametrize("ranges", [(15, 150, 0.015), (20, 200, 0.01), (50, 5, 0.1),
                                    (5, 1.0, 0.002), (1000, 5000, 1e-4), (0.05, 2e4, 1e-5)])
@pytest.mark.parametrize("bits", [4, 6])
def test_design_for_ranges_top_code_hits_maxima_with_ic_values(ranges, bits):
    pid = PidCircuit.design_for_ranges(*ranges, gain_bits=bits)
    top = (1 << bits) - 1
    g = pid.gains([top, top, top])
    np.testing.assert_allclose([g.kp[0], g.ki[0], g.kd[0]], ranges, rtol=1e-9)
    assert pid.derivative_time_constant([top, top, top])[0] == pytest.approx(
        ranges[2] / 10.0, rel=1e-9)
    assert pid.realism_problems() == []
    comp = pid.components()
    for name in ("r1", "r2_unit", "ri_unit", "rd", "rs"):
        assert 1e3 <= comp[name] <= 10e6
    for name in ("ci", "cd_unit"):
        assert 0.1e-12 <= comp[name] <= 1e-9


@pytest.mark.parametrize("args,msg", [
    ((1, 0.1, 1e-3), "PidCircuit ki_max must be realisable with on-chip components (unit R "
                     "1000..1e+07 ohm, Ci 1e-12..1e-09 F, alpha >= 0.0001), not 0.1"),
    ((1, 10, 1.0), "PidCircuit kd_max must be realisable with on-chip components (Rd, Rs "
                   "1000..1e+07 ohm, unit Cd 1e-13..1e-10 F, G_d <= 100), not 1.0"),
    ((0, 10, 1e-3), "PidCircuit kp_max must be a finite number > 0, not 0"),
])
def test_design_for_ranges_rejects_unrealisable(args, msg):
    with pytest.raises(ValueError) as info:
        PidCircuit.design_for_ranges(*args)
    assert str(info.value) == msg


def test_mismatch_monte_carlo_is_seeded_and_scales_gains():
    a = PidCircuit(mismatch_sigma=0.01, seed=4).gains(ALL_CODES)
    b = PidCircuit(mismatch_sigma=0.01, seed=4).gains(ALL_CODES)
    c = PidCircuit(mismatch_sigma=0.01, seed=5).gains(ALL_CODES)
    np.testing.assert_array_equal(a.kd, b.kd)
    assert not np.array_equal(a.kd, c.kd)
    # top-code Kd over 400 chips: relative std = sigma / sqrt(15) within 15 %
    kd = np.array([PidCircuit(mismatch_sigma=0.01, seed=s).gains([0, 0, 15]).kd[0]
                   for s in range(400)])
    assert np.std(kd / 15e-3 - 1, ddof=1) == pytest.approx(0.01 / math.sqrt(15), rel=0.15)
    # process corner: Ki and Kd scale with R x C, Kp (a ratio) does not
    slow = PidCircuit(resistor_process=1.2, capacitor_process=1.1).gains([5, 5, 5])
    nom = PidCircuit().gains([5, 5, 5])
    # only the (MOS) bypass switches of the two clear bits do not scale with the poly corner
    assert slow.kp[0] == pytest.approx((5 * 1.2 * 100e3 + 2 * 500) / (1.2 * 100e3), rel=1e-12)
    assert slow.kp[0] == pytest.approx(nom.kp[0], rel=1e-3)
    assert slow.kd[0] == pytest.approx(nom.kd[0] * 1.32, rel=1e-12)
    ri = (1.2 * 10e6 + 500.0) / 5 + 1.2 * 0.01 * 0.99 * 100e3
    assert slow.ki[0] == pytest.approx(0.01 / (ri * 1.1 * 100e-12), rel=1e-12)
    assert slow.ki[0] == pytest.approx(nom.ki[0] / 1.32, rel=1e-3)


@pytest.mark.parametrize("call,exc,msg", [
    (lambda: PidCircuit(gain_bits=9), ValueError,
     "PidCircuit gain_bits must be an integer in 2..8, not 9"),
    (lambda: PidCircuit(ci=-1e-12), ValueError,
     "PidCircuit ci must be a finite number > 0, not -1e-12"),
    (lambda: PidCircuit(integrator_attenuation=0), ValueError,
     "PidCircuit integrator_attenuation must be a number in (0, 1], not 0"),
    (lambda: PidCircuit(opamp="fast"), TypeError,
     "PidCircuit opamp must be an OpAmp, not 'fast'"),
    (lambda: PidCircuit(offsets=[0, 0, 0]), ValueError,
     "PidCircuit offsets must be 4 finite values within +-0.1 V, not [0, 0, 0]"),
    (lambda: PidCircuit(bias_currents=[0, 2e-6, 0, 0]), ValueError,
     "PidCircuit bias_currents must be 4 finite values within +-1e-06 A, not [0, 2e-06, 0, 0]"),
    (lambda: PidCircuit(bias_currents="none"), TypeError,
     "PidCircuit bias_currents must be 4 real numbers, not 'none'"),
    (lambda: PidCircuit().gains([1, 2, 16]), ValueError,
     "PidCircuit codes must be integers in 0..15, not 16"),
    (lambda: PidCircuit().gains([1, 2]), ValueError,
     "PidCircuit codes must have shape (3,) or (batch, 3), not (2,)"),
    (lambda: PidCircuit().simulate([0.0], 0.0, [1, 1, 1]), ValueError,
     "PidSimulator dt must be a finite number > 0, not 0.0"),
    (lambda: PidCircuit().simulate([np.inf], 1e-3, [1, 1, 1]), ValueError,
     "PidSimulator e must be finite, not [inf]"),
])
def test_validation_messages(call, exc, msg):
    with pytest.raises(exc) as info:
        call()
    assert str(info.value) == msg


def test_design_for_ranges_beyond_poly_resistors_is_flagged():
    # a slow thermal-like channel (Kd = 90 s -> tau_d = 9 s) needs GOhm resistors: refused by
    # default, allowed (and reported by realism_problems) with max_resistance
    with pytest.raises(ValueError, match="^PidCircuit kd_max must be realisable"):
        PidCircuit.design_for_ranges(90, 0.45, 90)
    pid = PidCircuit.design_for_ranges(90, 0.45, 90, max_resistance=10e9)
    g = pid.gains([15, 15, 15])
    np.testing.assert_allclose([g.kp[0], g.ki[0], g.kd[0]], [90, 0.45, 90], rtol=1e-9)
    problems = pid.realism_problems()
    assert problems and all("outside 1000..1e+07" in p for p in problems)


def test_state_limits_match_integrator_rails():
    pid = PidCircuit(offsets=[0, 1e-3, 0, 0])
    x_min, x_max = pid.state_limits()
    np.testing.assert_allclose(x_min, [1e-3 - 2.45, -np.inf])
    np.testing.assert_allclose(x_max, [1e-3 + 2.45, np.inf])
    x_min, x_max = pid.state_limits(opamp_dynamics=True)
    np.testing.assert_allclose(x_min, [-2.45, -2.45, 1e-3 - 2.45, -2.45, -np.inf, -2.45])
    np.testing.assert_allclose(x_max, [2.45, 2.45, 1e-3 + 2.45, 2.45, np.inf, 2.45])


def test_finite_gain_reduced_model_keeps_dc_of_the_dynamic_model():
    # singular perturbation preserves the DC gain exactly (lossy integrator alpha A0); its
    # neglected O(k/omega_t) bandwidth term keeps it within 1 % of the 6-state model at 10 rad/s
    pid = PidCircuit()
    codes = SOME_CODES[SOME_CODES[:, 1] > 0]
    Ar, Br, Cr, Dr = pid.state_space(codes, finite_gain=True)
    Ad, Bd, Cd, Dd = pid.state_space(codes, opamp_dynamics=True)
    assert Ar.shape == (len(codes), 2, 2) and Dr.shape == (len(codes), 1, 1)
    h_r0 = (-Cr @ np.linalg.solve(Ar, Br) + Dr)[:, 0, 0]
    h_d0 = (-Cd @ np.linalg.solve(Ad, Bd))[:, 0, 0]
    np.testing.assert_allclose(h_r0, h_d0, rtol=1e-9)
    s = 10j
    h_r = (Cr @ np.linalg.solve(s * np.eye(2) - Ar, Br.astype(complex)))[:, 0, 0] + Dr[:, 0, 0]
    h_d = (Cd @ np.linalg.solve(s * np.eye(6) - Ad, Bd.astype(complex)))[:, 0, 0]
    np.testing.assert_allclose(h_r, h_d, rtol=1e-2)


def test_piecewise_exact_capacitor_update_vs_ode_solver():
    # independent: solve_ivp of the unified circuit ODEs (tight tolerances), integrated over
    # each held sample, against the closed-form piecewise stepping across many rail crossings:
    #   dv_ci/dt = (alpha e - clip(vos - v_ci) - v_ci) / (Ri' Ci)
    #   dv_cd/dt = (e - v_cd - clip(vos - N (e - v_cd - vos))) / ((Rs' + Rd) Cd)
    from scipy.integrate import solve_ivp
    vos = 2e-3
    pid = PidCircuit(integrator_attenuation=1.0, offsets=[0, vos, vos, 0])
    codes = [0, 3, 4]
    p = pid.code_parameters(codes)
    k = p["k_int"][0]
    n_hf = p["n_hf"][0]
    tau_s = p["tau_d_sat"][0]
    lo, hi = pid.rails
    rng = np.random.default_rng(12)
    dt = 4e-4                                      # ~1.2 tau_int, ~1 tau_d: big steps
    e = rng.choice([-2.0, -0.6, 0.0, 0.5, 1.5, 2.4], size=60)
    sim = pid.simulator(codes, dt)
    x = np.zeros(2)
    for ek in e:
        def f(t, y, ek=ek):
            vi = np.clip(vos - y[0], lo, hi)
            vd = np.clip(vos - n_hf * (ek - y[1] - vos), lo, hi)
            return [k * (ek - vi - y[0]), (ek - y[1] - vd) / tau_s]
        x = solve_ivp(f, (0, dt), x, rtol=1e-11, atol=1e-13, method="LSODA").y[:, -1]
        sim.step(ek)
        st = sim.state
        assert st.v_ci[0] == pytest.approx(x[0], abs=2e-8)
        assert st.v_cd[0] == pytest.approx(x[1], abs=2e-8)
