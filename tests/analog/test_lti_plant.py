"""LtiPlant: python-control systems as channel plants; dead time vs a shifted lsim."""

import math

import control
import numpy as np
import pytest
import scipy.signal

from analog_models.closed_loop import BatchedController, ClosedLoop, LinearActuator
from analog_models.lti_plant import LtiPlant

G = control.tf([2.0], [0.05, 1.0]) * control.tf([1.0], [0.01, 1.0])


def _lsim(sys, u, t):
    s = control.ss(sys)
    _, y, _ = scipy.signal.lsim((s.A, s.B, s.C, s.D), u, t, interp=False)
    return y


@pytest.mark.parametrize("system", [G, control.ss(G), ([2.0], [0.0005, 0.06, 1.0])])
def test_accepts_tf_ss_and_num_den(system):
    p = LtiPlant(system)
    assert p.linear_model().dc_gain() == pytest.approx(2.0)
    assert sorted(p.time_constants().values()) == pytest.approx([0.01, 0.05])


@pytest.mark.parametrize("dead_time", [0.0, 0.004, 0.0025])
def test_dead_time_equals_shifted_lsim(dead_time):
    # tolerance 1e-9: the delayed ZOH input is piecewise constant on a 2x finer grid
    dt = 1e-3
    K = 120
    rng = np.random.default_rng(4)
    u = rng.standard_normal(K)
    y = LtiPlant(G, dead_time=dead_time).discretise(dt).response(u)
    fine = 2
    t = np.arange(K * fine) * dt / fine
    shift = int(round(dead_time / (dt / fine)))
    ud = np.concatenate([np.zeros(shift), np.repeat(u, fine)])[:K * fine]
    np.testing.assert_allclose(y, _lsim(G, ud, t)[::fine], atol=1e-9)


def test_feedthrough_plant_reads_the_previous_input():
    # y_k = C x_k + D p_(k-1-m): with G = 3 (static) and a 2-sample dead time, y is u shifted 3
    p = LtiPlant(control.tf([3.0], [1.0]), dead_time=2e-3)
    u = np.arange(1.0, 8.0)
    y = p.discretise(1e-3).response(u, p_prev=0.0)
    np.testing.assert_allclose(y, 3 * np.concatenate([[0, 0, 0], u[:-3]]))


def test_closed_loop_with_dead_time_settles_with_p_error():
    # P control of G e^{-sT}: steady-state error 1/(1 + K G(0)) (tolerance 1e-6)
    p = LtiPlant(G, dead_time=0.002)
    K = 1.5
    c = BatchedController(np.zeros((1, 0, 0)), np.zeros((1, 0)), np.zeros((1, 0)), [K], -1e3, 1e3)
    r = ClosedLoop(p, LinearActuator(1.0, 0.0, -1e3, 1e3), 1e-3).simulate(c, 1.0, 3000)
    assert r.e[0, -1] == pytest.approx(1 / (1 + K * 2.0), rel=1e-6)


def test_rejections():
    with pytest.raises(TypeError, match="^LtiPlant system must be a TransferFunction, StateSpace or"):
        LtiPlant("1/s")
    with pytest.raises(ValueError, match=r"^LtiPlant system must be continuous-time, not dt=0\.1$"):
        LtiPlant(control.tf([1], [1, 0.5], 0.1))
    with pytest.raises(ValueError, match=r"^LtiPlant system must be SISO, not 2x1$"):
        LtiPlant(control.ss(-np.eye(2), [[1], [1]], np.eye(2), [[0], [0]]))
    with pytest.raises(ValueError, match=r"^LtiPlant dead_time must be a finite number >= 0, not -1$"):
        LtiPlant(G, dead_time=-1)
    with pytest.raises(ValueError, match=r"^LtiPlant output_range must be a \(low, high\) pair with low < high"):
        LtiPlant(G, output_range=(5, 0))
    assert LtiPlant(G, output_range=(0, 5)).output_map(np.array([-1.0, 7.0])).tolist() == [0, 5]
    assert math.isinf(LtiPlant(control.tf([1], [1, 0])).linear_model().dc_gain())


# -- long dead times: the delay line is a ring buffer in ClosedLoop.simulate, not a shift
# register inside Ad (a 333-sample line made a 4096-candidate step ~300x slower) ------------

def _held(u, b=1):
    """A controller whose output is the constant ``u`` (one state that never moves)."""
    return BatchedController(np.zeros((b, 1, 1)), np.zeros((b, 1)), np.ones((b, 1)),
                             np.zeros(b), -1e3, 1e3), np.full((b, 1), float(u))


@pytest.mark.parametrize("dead_time", [4.0, 4.0 + 0.3e-2, 0.37e-2])
def test_long_dead_time_step_is_the_closed_form(dead_time):
    # open-loop step u = 1 from rest into K e^{-Ls} / (T s + 1): y(t) = K (1 - exp(-(t-L)/T))
    # for t > L, else 0 -- exact (ZOH of a constant input), tolerance 1e-12 absolute (K = 2)
    K, T, dt = 2.0, 1.5, 1e-2
    plant = LtiPlant(([K], [T, 1.0]), dead_time=dead_time)
    loop = ClosedLoop(plant, LinearActuator(1.0, 0.0, -1e3, 1e3), dt)
    assert loop.model.n_states >= 1 + int(dead_time / dt)        # the line: up to 401 states
    ctrl, xc0 = _held(1.0)
    n = 1000
    res = loop.simulate(ctrl, 0.0, n, x0=np.zeros(1), p_prev=0.0, controller_state=xc0)
    t = np.arange(n) * dt
    want = np.where(t > dead_time, K * (1 - np.exp(-np.clip(t - dead_time, 0, None) / T)), 0)
    np.testing.assert_allclose(res.v_meas[0], want, rtol=0, atol=1e-12)
    # the final augmented state is [x, p_(K-1), ..., p_(K-L)]: all inputs were 1
    np.testing.assert_allclose(res.x_final[0, 1:], 1.0, rtol=0, atol=1e-12)


def _dense_reference(md, gains, r, n_steps, guard=1e12):
    """The step rules of analog_models.closed_loop on the full augmented Ad (P control,
    identity actuator with +-2.5 V rails), written out independently."""
    b = len(gains)
    X = md.lift(np.zeros((b, md.n_plant)), 0.0)
    v = np.empty((b, n_steps))
    for k in range(n_steps):
        v[:, k] = X @ md.Cd + md.y0
        p = np.clip(gains * (r - v[:, k]), -2.5, 2.5)
        X = np.clip(X @ md.Ad.T + p[:, None] * md.Bd + md.gd, -guard, guard)
    return v, X


@pytest.mark.parametrize("num,den,delay", [
    ([1.0], [2.0, 1.0], 4.0),                      # whole samples of delay
    ([1.0], [0.5, 1.5, 1.0], 0.537),               # second order, fractional delay
    ([0.5, 1.0], [0.25, 1.0], 0.2333),             # feed-through D: an output tap on the line
])
def test_ring_delay_line_follows_the_dense_step_rules(num, den, delay):
    # gains from sluggish to unstable (saturating at the rails): tolerance 1e-9 relative, the
    # plant rows sum the same products in another order
    plant = LtiPlant((num, den), dead_time=delay)
    loop = ClosedLoop(plant, LinearActuator(1.0, 0.0, -2.5, 2.5), 1e-2)
    md = loop.model
    gains = np.array([0.1, 0.5, 1.0, 3.0, 20.0])
    res = loop.simulate(_p_only_gains(gains), 1.0, 600, x0=np.zeros(md.n_plant), p_prev=0.0)
    v, X = _dense_reference(md, gains, 1.0, 600)
    np.testing.assert_allclose(res.v_meas, v, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(res.x_final, X, rtol=1e-9, atol=1e-12)


def _p_only_gains(gains):
    b = len(gains)
    return BatchedController(np.zeros((b, 0, 0)), np.zeros((b, 0)), np.zeros((b, 0)),
                             np.asarray(gains, float), -2.5, 2.5)
