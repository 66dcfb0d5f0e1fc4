"""Sensor effects the averaged models leave out: the tachometer's charge-pump ripple and white
sensor noise, alone and inside the closed loop and the fitness experiment."""

import doctest
import math

import numpy as np
import pytest

import analog_models.sensor_noise
import analog_models.sensor_ripple
from analog_models.channels import gyro_channel, motor_channel, thermal_channel
from analog_models.sensor_noise import SensorNoise
from analog_models.sensor_ripple import ChargePumpRipple, ripple_fraction
from analog_models.tachometer import TachometerSensor


def _switched_steady(tach, rpm, dt=1e-6, periods=80):
    """The switched converter's own simulation at a constant speed, started at the averaged
    steady state, last 40 periods: (t, v)."""
    f = float(tach.frequency_from_rpm(rpm))
    t = np.arange(0.0, periods / f, dt)
    w = rpm / 60 * 2 * math.pi
    v = tach.charge_pump(t, tach.pulse_train(t, w), v0=float(tach.voltage(w)))
    keep = t >= (periods - 40) / f
    return t[keep], v[keep], f


@pytest.mark.parametrize("rpm", [1000, 5000, 9000])
def test_ripple_matches_the_switched_converter_in_steady_state(rpm):
    tach = TachometerSensor()
    t, v, f = _switched_steady(tach, rpm)
    r = ChargePumpRipple(tach)
    # closed form: peak-to-peak Q / C_f at every speed, mean of the switched output = Q R_L f
    assert r.peak_to_peak == pytest.approx(30e-9 * 5.0 / 0.47e-6)
    assert np.ptp(v) == pytest.approx(r.peak_to_peak, rel=2e-3)
    assert v.mean() == pytest.approx(tach.volts_per_hz * f, rel=2e-3)
    # the model's waveform over one period: zero mean, the same extremes around that mean
    phase = (np.arange(20000) + 0.5) / 20000              # midpoints: the mean to O(1e-9)
    wave = r.waveform(phase, f)
    assert abs(wave.mean()) < 1e-7
    assert wave.max() == pytest.approx(v.max() - v.mean(), abs=2e-3)
    assert wave.min() == pytest.approx(v.min() - v.mean(), abs=2e-3)


def test_ripple_fraction_is_documented_13_percent_at_5000_rpm():
    tach = TachometerSensor()
    assert ripple_fraction(tach, 5000) == pytest.approx(0.128, abs=1e-3)
    # more pulses per revolution at the same volts per rpm: N times less ripple
    fine = TachometerSensor(pulses_per_rev=16, pump_capacitance=30e-9 * 2 / 16)
    assert ChargePumpRipple(fine).peak_to_peak == pytest.approx(
        ChargePumpRipple(tach).peak_to_peak / 8)
    assert ripple_fraction(tach, 0) == math.inf


def test_ripple_sample_advances_the_phase_at_the_pulse_rate_and_stops_without_pulses():
    tach = TachometerSensor()
    r = ChargePumpRipple(tach, phase=0.25)
    state = r.start(3)
    v = np.array([0.0, 1.5, 2.5])                         # 0, 100, 166.7 Hz
    ripple, state = r.sample(state, v, 1e-3)
    assert ripple[0] == 0.0
    np.testing.assert_allclose(ripple[1:], r.waveform(0.25, v[1:] / tach.volts_per_hz))
    np.testing.assert_allclose(state, np.mod(0.25 + v / tach.volts_per_hz * 1e-3, 1.0))


def test_ripple_rejects_bad_arguments():
    with pytest.raises(TypeError, match="ChargePumpRipple tachometer must be a "
                                        "TachometerSensor, not 3"):
        ChargePumpRipple(3)
    with pytest.raises(ValueError, match=r"ChargePumpRipple phase must be in \[0, 1\), not 1.0"):
        ChargePumpRipple(TachometerSensor(), phase=1.0)


def test_noise_is_white_with_the_stated_rms_and_common_to_the_batch():
    n = SensorNoise(0.02, seed=5)
    state = n.start(4)
    x = []
    for _ in range(20000):
        s, state = n.sample(state, np.zeros(4), 1e-4)
        assert np.all(s == s[0])
        x.append(s[0])
    x = np.array(x)
    assert x.std() == pytest.approx(0.02, rel=0.03)        # 20000 samples: 1 % standard error
    assert abs(x.mean()) < 4 * 0.02 / math.sqrt(x.size)
    assert abs(np.corrcoef(x[1:], x[:-1])[0, 1]) < 0.03     # white
    assert n.density(1e-4) == pytest.approx(0.02 * math.sqrt(2e-4))
    # same seed, same sequence
    s1, _ = SensorNoise(0.02, seed=5).sample(SensorNoise(0.02, seed=5).start(1), [0.0], 1e-4)
    assert s1[0] == x[0]


def test_noise_rejects_bad_arguments():
    with pytest.raises(ValueError, match="SensorNoise rms must be a finite number >= 0, not -1"):
        SensorNoise(-1)
    with pytest.raises(ValueError, match="SensorNoise seed must be an integer >= 0, not -2"):
        SensorNoise(0.1, seed=-2)


def test_channels_have_ripple_only_where_the_sensor_does():
    assert [type(x) for x in motor_channel().sensor_effects(ripple=True)] == [ChargePumpRipple]
    assert thermal_channel().sensor_effects(ripple=True) == ()
    assert gyro_channel().sensor_effects(ripple=True) == ()
    fx = gyro_channel().sensor_effects(noise_rms=0.01, noise_seed=4)
    assert [(type(x), x.rms, x.seed) for x in fx] == [(SensorNoise, 0.01, 4)]


def test_loop_without_effects_is_unchanged_and_ripple_reaches_v_meas_and_u():
    ch = motor_channel()
    ctrl = ch.ideal_controller(np.array([[6, 3, 5], [10, 4, 10]]))
    plain = ch.step_response(ctrl)
    again = ch.step_response(ctrl, sensor_effects=())
    np.testing.assert_array_equal(plain.v_meas, again.v_meas)
    rippled = ch.step_response(ctrl, sensor_effects=ch.sensor_effects(ripple=True))
    tail = slice(-600, None)                       # the last 60 ms: the loop at the set point
    pp = ChargePumpRipple(TachometerSensor()).peak_to_peak
    np.testing.assert_allclose(np.ptp(rippled.v_meas[:, tail], axis=1), pp, rtol=0.02)
    # the ripple (167 Hz) is far above the speed loop's bandwidth: the mean speed barely moves
    assert np.all(np.abs(rippled.v_meas[:, tail].mean(1) - plain.v_meas[:, tail].mean(1)) < 0.02)
    # ... but the controller passes the pulse edges to the actuator: rail to rail
    assert np.all(np.ptp(plain.u[:, tail], axis=1) < 0.01)
    assert np.all(np.ptp(rippled.u[:, tail], axis=1) > 4.9)


def test_loop_rejects_an_effect_without_the_protocol():
    ch = motor_channel()
    with pytest.raises(TypeError, match="ClosedLoop sensor_effects must have start"):
        ch.step_response(ch.ideal_controller(np.array([[1, 1, 1]])), sensor_effects=[object()])


@pytest.mark.parametrize("module", [analog_models.sensor_ripple, analog_models.sensor_noise])
def test_docstring_examples(module):
    res = doctest.testmod(module, verbose=False)
    assert res.attempted > 0 and res.failed == 0
