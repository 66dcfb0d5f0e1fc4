"""Exact ZOH discretisation vs scipy (expm, cont2discrete, lsim)."""

import numpy as np
import pytest
import scipy.linalg
import scipy.signal
from hypothesis import given, settings, strategies as st

from analog_models.discretise import expm, split_delay, zoh, zoh_input_delay, zoh_ss


def _stable(rng, n, scale):
    M = rng.standard_normal((n, n)) * scale
    return M - np.eye(n) * (np.abs(M).sum() * 0.6 + 1e-3)


def test_expm_matches_scipy_over_a_wide_range_of_norms():
    # tolerance: 1e-10 relative to the largest entry (Pade 13 is accurate to ~1e-15 per
    # squaring; 30 squarings for the stiffest matrices here)
    rng = np.random.default_rng(0)
    mats = np.array([_stable(rng, 4, s) for s in (1e-6, 1e-2, 1, 30, 1e3, 1e5) for _ in range(20)])
    got = expm(mats)
    for m, g in zip(mats, got):
        ref = scipy.linalg.expm(m)
        assert np.max(np.abs(g - ref)) <= 1e-10 * max(np.max(np.abs(ref)), 1e-300)


def test_expm_defective_and_batched_shapes():
    J = np.array([[0.0, 1, 0], [0, 0, 1], [0, 0, 0]]) * 5
    np.testing.assert_allclose(expm(J), scipy.linalg.expm(J), rtol=0, atol=1e-12)
    stack = np.stack([J, -J.T, np.zeros((3, 3))]).reshape(3, 1, 3, 3)
    out = expm(stack)
    assert out.shape == (3, 1, 3, 3)
    np.testing.assert_allclose(out[2, 0], np.eye(3))


def test_expm_rejects_bad_input():
    with pytest.raises(ValueError, match="^expm M must be a stack of square matrices, not shape"):
        expm(np.zeros((2, 3)))
    with pytest.raises(ValueError, match="^expm M must be finite"):
        expm(np.array([[np.inf]]))


def test_zoh_matches_cont2discrete():
    # tolerance 1e-12 absolute on O(1) matrices
    rng = np.random.default_rng(1)
    A = _stable(rng, 3, 2.0)
    B = rng.standard_normal((3, 2))
    C = rng.standard_normal((1, 3))
    D = rng.standard_normal((1, 2))
    Ad, Bd, Cd, Dd = zoh_ss(A, B, C, D, 0.05)
    ref = scipy.signal.cont2discrete((A, B, C, D), 0.05, method="zoh")
    np.testing.assert_allclose(Ad, ref[0], atol=1e-12)
    np.testing.assert_allclose(Bd, ref[1], atol=1e-12)
    np.testing.assert_array_equal(Cd, C)
    np.testing.assert_array_equal(Dd, D)


def test_zoh_batched_equals_one_by_one():
    rng = np.random.default_rng(2)
    A = np.array([_stable(rng, 2, s) for s in (0.1, 1, 10, 100)])
    B = rng.standard_normal((4, 2, 1))
    Ad, Bd = zoh(A, B, 1e-3)
    for i in range(4):
        a, b = zoh(A[i], B[i], 1e-3)
        np.testing.assert_allclose(Ad[i], a, rtol=1e-14, atol=1e-16)
        np.testing.assert_allclose(Bd[i], b, rtol=1e-14, atol=1e-16)
    # broadcasting one B against many A
    Ad2, Bd2 = zoh(A, B[0], 1e-3)
    np.testing.assert_allclose(Ad2, Ad)


def test_zoh_response_matches_lsim_with_held_input():
    # tolerance 1e-9 absolute (lsim integrates the same ZOH input exactly as well)
    A = np.array([[-2.0, 1.0], [-1.0, -0.5]])
    B = np.array([[0.0], [1.0]])
    C = np.array([[1.0, 0.0]])
    dt = 0.01
    t = np.arange(300) * dt
    u = np.sign(np.sin(2 * np.pi * 1.3 * t)) + 0.3
    _, y_ref, _ = scipy.signal.lsim((A, B, C, np.zeros((1, 1))), u, t, interp=False)
    Ad, Bd = zoh(A, B, dt)
    x = np.zeros(2)
    y = np.empty(t.size)
    for k in range(t.size):
        y[k] = (C @ x)[0]
        x = Ad @ x + Bd[:, 0] * u[k]
    np.testing.assert_allclose(y, y_ref, atol=1e-9)


def test_zoh_refuses_an_exponential_that_lost_its_digits():
    """The motor with a rotor inertia of 1e-300 kg m^2: eigenvalues from -21 /s to -8e292 /s.
    Scaling and squaring 976 times underflows to Ad = 0, Bd = 0, although the output filter's
    pole (-21.3 /s) must leave Ad[2, 2] = exp(-21.3 dt) = 0.998: refused by the exponential's
    own identity A Bd = (Ad - I) B, not returned as a plant that does nothing."""
    # the motor channel's continuous model under {"rotor_inertia": 1e-300} (a scenario file's
    # hostile value), and the same matrix rounded, whose squarings overflow to nan instead
    exact = np.array([[-4.636363636363636e4, -5.451780232456924e1, 0.0],
                      [6.0e297, -8.041512914116818e292, 0.0],
                      [0.0, 1.015882615480183e-1, -2.127659574468085e1]])
    rounded = np.array([[-4.636e4, -54.52, 0.0], [6.0e297, -8.042e292, 0.0],
                        [0.0, 0.1016, -21.28]])
    for A in (exact, rounded):
        with pytest.raises(FloatingPointError, match=r"^zoh: exp\(A dt\) lost its accuracy "
                                                     r"\(\|A dt\| = 6e\+293, .*too stiff for "
                                                     r"dt = 0.0001 s$"), \
                np.errstate(over="ignore", invalid="ignore"):
            zoh(A, np.array([[9090.90909090909], [0.0], [0.0]]), 1e-4)
    # a stiff but representable model (fast pole 1e9 /s against a slow one) is still exact
    A = np.array([[-1e9, 0.0], [1e9, -21.28]])
    B = np.array([[1e9], [0.0]])
    Ad, Bd = zoh(A, B, 1e-4)
    ref = scipy.signal.cont2discrete((A, B, np.eye(2), np.zeros((2, 1))), 1e-4)
    assert np.allclose(Ad, ref[0], rtol=1e-9, atol=1e-12)
    assert np.allclose(Bd, ref[1], rtol=1e-9, atol=1e-12)
    assert Ad[1, 1] == pytest.approx(np.exp(-21.28e-4))


def test_split_delay_rule():
    assert split_delay(0.003, 1e-3) == (3, 0.0)          # 2.9999999999999996 samples
    m, d = split_delay(0.0025, 1e-3)
    assert m == 2 and d == pytest.approx(0.5e-3, rel=1e-9)
    assert split_delay(0.0, 0.1) == (0, 0.0)
    with pytest.raises(ValueError, match=r"^split_delay delay must be a finite number >= 0, not -1\.0$"):
        split_delay(-1.0, 0.1)


def test_zoh_input_delay_whole_and_fractional_vs_lsim():
    # tolerance 1e-9: the delayed held input is exactly piecewise constant on a grid 4x finer
    A = np.array([[-3.0]])
    B = np.array([[2.0]])
    dt = 0.02
    K = 200
    rng = np.random.default_rng(3)
    u = rng.standard_normal(K)
    for delay in (0.06, 0.045):
        Ad, G0, G1, m = zoh_input_delay(A, B, dt, delay)
        x = 0.0
        y = np.empty(K)
        hist = np.concatenate([np.zeros(m + 1), u])
        for k in range(K):
            y[k] = x
            x = Ad[0, 0] * x + G0[0, 0] * hist[k + 1] + G1[0, 0] * hist[k]
        fine = 4
        tf_ = np.arange(K * fine) * dt / fine
        uf = np.repeat(u, fine)
        shift = int(round(delay / (dt / fine)))
        ud = np.concatenate([np.zeros(shift), uf])[:K * fine]
        _, yf, _ = scipy.signal.lsim((A, B, np.eye(1), np.zeros((1, 1))), ud, tf_, interp=False)
        np.testing.assert_allclose(y, yf[::fine], atol=1e-9)
        if delay == 0.06:
            assert m == 3 and np.all(G1 == 0)


def test_dt_validation_messages():
    with pytest.raises(ValueError, match=r"^zoh dt must be a positive finite number, not 0$"):
        zoh([[0.0]], [[1.0]], 0)
    with pytest.raises(TypeError, match=r"^zoh dt must be a real number, not 'x'$"):
        zoh([[0.0]], [[1.0]], "x")
    with pytest.raises(ValueError, match=r"^zoh B must have shape \(\.\.\., 2, m\), not \(3, 1\)$"):
        zoh(np.eye(2), np.ones((3, 1)), 0.1)


@settings(max_examples=40, deadline=None)
@given(a=st.floats(-50, -0.01), b=st.floats(-5, 5), c=st.floats(-5, 5),
       d=st.floats(-50, -0.01), dt=st.floats(1e-4, 0.5))
def test_zoh_property_matches_cont2discrete(a, b, c, d, dt):
    A = np.array([[a, b], [c * 0.1, d]])
    B = np.array([[1.0], [0.5]])
    Ad, Bd = zoh(A, B, dt)
    ref = scipy.signal.cont2discrete((A, B, np.eye(2), np.zeros((2, 1))), dt, method="zoh")
    np.testing.assert_allclose(Ad, ref[0], atol=1e-11)
    np.testing.assert_allclose(Bd, ref[1], atol=1e-11 * max(1.0, np.abs(ref[1]).max()))
