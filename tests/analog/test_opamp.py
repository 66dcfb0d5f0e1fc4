"""Op-amp model against closed forms (finite-gain formula, single-pole step, slew, rails,
offset, adaptive-bias power)."""

import math

import numpy as np
import pytest

from analog_models.opamp import V_MID, OpAmp


def test_defaults_are_opa333_class():
    op = OpAmp()
    assert op.gbw == 350e3 and op.slew_rate == 0.16e6 and op.quiescent_current == 17e-6
    assert op.rails == pytest.approx((-2.45, 2.45), abs=1e-12)
    assert op.rails_absolute == pytest.approx((0.05, 4.95), abs=1e-12)
    assert op.v_mid == V_MID == 2.5


@pytest.mark.parametrize("a0", [100.0, 1e3, 10 ** 6.5])
@pytest.mark.parametrize("r1,r2", [(10e3, 10e3), (10e3, 100e3), (100e3, 1.5e6), (1e6, 10e3)])
def test_inverting_dc_gain_matches_finite_gain_formula(a0, r1, r2):
    # independent expectation: G = -(R2/R1) / (1 + (1 + R2/R1)/A0); tolerance 1e-9 relative
    op = OpAmp(a0=a0)
    expect = -(r2 / r1) / (1.0 + (1.0 + r2 / r1) / a0)
    vin = 1e-3  # small enough to stay linear and never slew-limited
    beta = r1 / (r1 + r2)
    tau = 1.0 / (op.omega_p * (1 + a0 * beta))
    dt = tau / 4
    out = op.simulate_inverting(np.full(400, vin), dt, r1, r2)  # 100 time constants
    assert out[-1] / vin == pytest.approx(expect, rel=1e-9)
    assert op.inverting_gain(r1, r2) == pytest.approx(expect, rel=1e-15)


def test_step_response_is_single_pole_with_gbw_over_noise_gain():
    # closed-loop pole = omega_p (1 + A0 beta) ~ 2 pi GBW / noise gain; v(t) = G (1 - exp(-t/tau))
    op = OpAmp()
    r1, r2 = 10e3, 90e3  # noise gain 10
    tau = 1.0 / (op.omega_p * (1 + op.a0 * r1 / (r1 + r2)))
    assert 1 / (2 * math.pi * tau) == pytest.approx(op.gbw / 10, rel=1e-5)
    assert op.closed_loop_bandwidth(10) == pytest.approx(1 / (2 * math.pi * tau), rel=1e-12)
    dt = tau / 20
    vin = 1e-3
    out = op.simulate_inverting(np.full(200, vin), dt, r1, r2)
    t = np.arange(200) * dt
    expect = op.inverting_gain(r1, r2) * vin * (1 - np.exp(-t / tau))
    assert np.max(np.abs(out - expect)) < 1e-12  # absolute V, exact discretisation


def test_slew_rate_limit_and_rails():
    op = OpAmp()
    dt = 0.1e-6
    out = op.simulate_inverting(np.full(400, -1.0), dt, 10e3, 100e3)  # wants +10 V
    slope = np.diff(out[:100]) / dt
    assert np.allclose(slope, op.slew_rate, rtol=1e-9)  # slewing at exactly SR
    assert out[-1] == pytest.approx(op.rails[1], abs=1e-15)  # then stuck at 2.45 V
    assert np.all(out <= op.rails[1]) and np.all(out >= op.rails[0])


def test_offset_appears_times_noise_gain():
    op = OpAmp(offset=10e-6, a0=1e5)
    r1, r2 = 10e3, 40e3
    out = op.simulate_inverting(np.zeros(300), 1e-6, r1, r2)
    # closed form with finite gain: v_os * A0 / (1 + A0 beta); tolerance 1e-9 relative
    expect = 10e-6 * op.a0 / (1 + op.a0 * r1 / (r1 + r2))
    assert out[-1] == pytest.approx(expect, rel=1e-9)
    assert out[-1] == pytest.approx(10e-6 * 5, rel=1e-4)


def test_adaptive_bias_power_quiet_vs_busy():
    op = OpAmp()
    dt = 1e-6
    t = np.arange(200_000) * dt  # 0.2 s
    quiet = 0.01 * np.sin(2 * np.pi * 10 * t)  # 10 mV, 10 Hz: |dv/dt| <= 0.63 V/s
    # busy: 2 V p-p 5 kHz triangle, |dv/dt| = 4 * 1 V * 5 kHz = 2e4 V/s everywhere
    f = 5e3
    busy = 2.0 * np.abs(2 * ((t * f) % 1.0) - 1.0) - 1.0
    p_fixed_q = op.supply_power(quiet, dt, adaptive=False)
    p_fixed_b = op.supply_power(busy, dt, adaptive=False)
    p_adapt_q = op.supply_power(quiet, dt)
    p_adapt_b = op.supply_power(busy, dt)
    assert p_fixed_q == pytest.approx(5.0 * 17e-6, rel=1e-12)  # 85 uW
    assert p_fixed_b == pytest.approx(5.0 * 17e-6, rel=1e-12)
    # quiet: the bias sits on its floor -> ratio = bias_floor = 0.1 (tolerance 1e-9)
    assert p_adapt_q / p_fixed_q == pytest.approx(op.bias_floor, rel=1e-9)
    # busy: ratio = margin * slope / SR = 2 * 2e4 / 1.6e5 = 0.25 (triangle corners: 1 %)
    assert p_adapt_b / p_fixed_b == pytest.approx(0.25, rel=0.01)
    assert p_adapt_q < p_adapt_b < p_fixed_b
    # a full-slew signal needs the whole fixed bias
    fast = op.slew_rate * t[:2000]
    assert op.supply_power(fast, dt) == pytest.approx(p_fixed_q, rel=1e-12)


def test_supply_current_is_vectorised():
    op = OpAmp()
    w = np.zeros((3, 5, 100))
    assert op.supply_current(w, 1e-3).shape == (3, 5, 100)
    assert op.supply_power(w, 1e-3).shape == (3, 5)


@pytest.mark.parametrize("kwargs,exc,msg", [
    ({"a0": 1.0}, ValueError, "OpAmp a0 must be a finite number > 1, not 1.0"),
    ({"gbw": "1"}, TypeError, "OpAmp gbw must be a real number, not '1'"),
    ({"slew_rate": -1}, ValueError, "OpAmp slew_rate must be a finite number > 0, not -1"),
    ({"headroom": 2.5}, ValueError, "OpAmp headroom must be a number in [0, 2.5), not 2.5"),
    ({"v_dd": 12}, ValueError, "OpAmp v_dd must be a number in [1.8, 5.5], not 12"),
    ({"bias_floor": 0}, ValueError, "OpAmp bias_floor must be a number in (0, 1], not 0"),
    ({"offset": True}, TypeError, "OpAmp offset must be a real number, not True"),
    ({"input_bias_current": 2e-6}, ValueError,
     "OpAmp input_bias_current must be a number in [-1e-06, 1e-06], not 2e-06"),
])
def test_validation_messages(kwargs, exc, msg):
    with pytest.raises(exc) as info:
        OpAmp(**kwargs)
    assert str(info.value) == msg


def test_method_argument_validation():
    op = OpAmp()
    with pytest.raises(ValueError, match="^OpAmp dt must be a finite number > 0, not 0$"):
        op.simulate_inverting([0.0], 0, 1e3, 1e3)
    with pytest.raises(ValueError, match="^OpAmp waveform must have at least 2 samples"):
        op.supply_power([1.0], 1e-3)
    with pytest.raises(ValueError, match="^OpAmp waveform must be finite"):
        op.supply_power([1.0, np.nan], 1e-3)
