"""Sensor ripple and noise in the fitness experiment (issue 20): the Evaluator, ``swarmpid tune``
and ``--evaluate`` with ``--sensor-ripple`` / ``--sensor-noise``."""

import json

import numpy as np
import pytest

from analog_models.sensor_ripple import ChargePumpRipple
from analog_models.tachometer import TachometerSensor
from tb.bridge.evaluation import Evaluator
from tb.studies.fitness_modes import make_evaluator, sensor_options
from tests.cli_server import ROOT, run_cli

CODES = np.array([[6, 6, 6], [10, 4, 10], [3, 2, 1]])


def test_effects_off_is_the_averaged_sensor_and_ripple_is_a_no_op_without_a_ripple_model():
    for ch in ("motor", "thermal", "gyro"):
        plain = Evaluator(ch).fitness(CODES)
        np.testing.assert_array_equal(
            Evaluator(ch, sensor_ripple=False, sensor_noise=0.0).fitness(CODES), plain)
        if ch != "motor":
            np.testing.assert_array_equal(Evaluator(ch, sensor_ripple=True).fitness(CODES),
                                          plain)


def test_tachometer_ripple_latches_the_peak_held_overshoot_sensor():
    # the ripple's positive peak above the mean (0.16 V) exceeds the overshoot sensor's full
    # scale (a quarter of the 0.5 V step): once the loop reaches the set point, the held
    # overshoot gives one count per tick to the window's end, whatever the codes
    ev0, ev1 = Evaluator("motor"), Evaluator("motor", sensor_ripple=True)
    peak = ChargePumpRipple(TachometerSensor()).waveform(0.0, 2.5 / 0.015)
    assert peak > ev1.ovs_sensor.full_scale
    _, ovs0 = ev0.counts(CODES[:2])
    _, ovs1 = ev1.counts(CODES[:2])
    w = ev1.window_ticks
    assert np.all(ovs0 < 0.05 * w)
    assert np.all(ovs1 > 0.85 * w)


def test_sensor_noise_is_reproducible_per_seed_and_costs_error_counts():
    a = Evaluator("gyro", sensor_noise=0.05, noise_seed=1)
    b = Evaluator("gyro", sensor_noise=0.05, noise_seed=1)
    c = Evaluator("gyro", sensor_noise=0.05, noise_seed=2)
    np.testing.assert_array_equal(a.fitness(CODES), b.fitness(CODES))
    assert not np.array_equal(a.bits(CODES)[0], c.bits(CODES)[0])
    # |e| of a loop at rest on the set point with noise sigma: E|e| = sigma sqrt(2/pi), so the
    # error count grows by about W sigma sqrt(2 / pi) / step for a well-damped code (the
    # controller moves the plant little at these frequencies); +-50 %: the loop does respond
    err0, _ = Evaluator("gyro").counts(CODES[:1])
    err1, _ = a.counts(CODES[:1])
    expected = a.window_ticks * 0.05 * np.sqrt(2 / np.pi) / 0.5
    assert 0.5 * expected < err1[0] - err0[0] < 1.5 * expected


def test_sensor_options_validate():
    assert sensor_options() == {"ripple": False, "noise_rms": 0.0, "noise_seed": 0}
    with pytest.raises(ValueError, match="unknown sensor option 'bogus'"):
        sensor_options({"bogus": 1})
    with pytest.raises(ValueError, match="sensor noise must be a finite number of volts >= 0"):
        sensor_options({"noise_rms": float("inf")})
    with pytest.raises(ValueError, match="noise seed must be an integer >= 0, not -1"):
        sensor_options({"noise_seed": -1})
    with pytest.raises(ValueError, match="sensor_noise must be a number of volts >= 0"):
        Evaluator("motor", sensor_noise=-0.1)
    with pytest.raises(TypeError, match="sensor_ripple must be a bool"):
        Evaluator("motor", sensor_ripple="yes")
    ev = make_evaluator("motor", sensor={"ripple": True})
    assert [type(fx).__name__ for fx in ev.effects] == ["ChargePumpRipple"]


def _swarmpid(*args):
    # forked after the CLI's common start-up (tests/cli_server.py)
    return run_cli(list(args), ROOT, timeout=300)


def test_tune_json_and_text_report_the_sensor_effects():
    r = _swarmpid("tune", "--plant", "motor", "--sensor-ripple", "--sensor-noise", "2",
                  "--noise-seed", "7", "--json", "--quiet")
    assert r.returncode == 0, r.stderr
    rec = json.loads(r.stdout)
    assert rec["sensor"] == {"ripple": True, "noise_rms": 0.002, "noise_seed": 7,
                             "effects": ["ChargePumpRipple", "SensorNoise"]}
    # the reported fitness is the rippled experiment's, not the averaged sensor's
    ev = make_evaluator("motor", sensor={"ripple": True, "noise_rms": 0.002, "noise_seed": 7})
    assert rec["fitness"] == int(ev.fitness(np.array([rec["codes"]]))[0])
    r = _swarmpid("tune", "--plant", "thermal", "--evaluate", "2,6,2", "--sensor-ripple")
    assert r.returncode == 0, r.stderr
    assert "sensor in the experiment: the averaged sensor (this channel's sensor has no " \
           "ripple model)" in r.stdout


def test_sensor_filter_is_an_rc_charging_curve_in_front_of_the_sensors_only():
    ev = Evaluator("motor", sensor_filter=2e-3)
    a = np.exp(-ev.channel.dt / 2e-3)
    x = np.concatenate([np.zeros((1, 1)), np.ones((1, 40))], axis=1)
    v, e = ev._prefilter(x, 2 * x)
    k = np.arange(41)
    np.testing.assert_allclose(v[0], np.where(k > 0, 1 - a ** k, 0.0), atol=1e-12)
    np.testing.assert_allclose(e, 2 * v)
    # the loop itself is not filtered: the step response is the unfiltered one's
    res0 = Evaluator("motor").step_response(CODES[:1])
    np.testing.assert_array_equal(ev.step_response(CODES[:1]).v_meas, res0.v_meas)
    with pytest.raises(ValueError, match="sensor_filter must be a time constant in s >= 0"):
        Evaluator("motor", sensor_filter=-1.0)
