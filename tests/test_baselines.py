"""Classical baselines (tb/studies/baselines.py): rules, identification experiments vs closed forms.

The identification experiments run on a first-order-plus-dead-time plant
``K exp(-theta s) / (tau s + 1)`` (a ``tf:`` channel), whose reaction curve, ultimate gain and
relay limit cycle are known in closed form.
"""

import math

import numpy as np
import pytest
from scipy.optimize import brentq

from tb.studies.baselines import (BASELINE_GROUPS, BASELINE_METHODS, compute_baselines, fopdt_fit,
                          loop_plant, reaction_curve, relay_experiment, simc_integrating_rule,
                          simc_rule, snap_gains, ultimate_gain, zn_step_rule, zn_ultimate_rule)
from tb.bridge.evaluation import Evaluator
from tb.studies.plants import tf_channel

K, TAU, THETA = 2.0, 5.0, 1.0


@pytest.fixture(scope="module")
def fopdt():
    # explicit ranges: the ZN default rule is not under test here
    return tf_channel([K], [TAU, 1.0], THETA, ranges=(5.0, 2.0, 2.0))


def test_zn_and_simc_rules_are_the_textbook_formulas():
    kp, ki, kd = zn_step_rule(R=0.4, L=1.0)
    assert kp == pytest.approx(1.2 / 0.4) and ki == pytest.approx(kp / 2.0)
    assert kd == pytest.approx(kp * 0.5)
    kp, ki, kd = zn_ultimate_rule(Ku=10.0, Tu=4.0)
    assert (kp, ki, kd) == pytest.approx((6.0, 6.0 / 2.0, 6.0 * 0.5))
    kp, ki, kd = simc_rule(K, TAU, THETA)
    assert kp == pytest.approx(TAU / (K * 2 * THETA)) and ki == pytest.approx(kp / TAU)
    assert kd == 0.0
    # a lag-dominant plant: the integral time is 4 (tau_c + theta), not tau
    kp, ki, _ = simc_rule(1.0, 100.0, 1.0)
    assert ki == pytest.approx(kp / 8.0)
    kp, ki, _ = simc_integrating_rule(0.5, 2.0)
    assert (kp, ki) == pytest.approx((1.0 / (0.5 * 4.0), 1.0 / (0.5 * 4.0) / 16.0))
    with pytest.raises(ValueError, match="zn_step_rule needs"):
        zn_step_rule(0.0, 1.0)


def test_reaction_curve_of_a_fopdt_plant_gives_its_dead_time_and_slope(fopdt):
    rc = reaction_curve(fopdt)
    # steepest slope K/tau per unit of u, right after the dead time; tangent crosses at theta
    assert rc["R"] == pytest.approx(K / TAU, rel=0.01)
    assert rc["L"] == pytest.approx(THETA, abs=fopdt.dt)
    assert rc["K"] == pytest.approx(K, rel=1e-4)
    got = zn_step_rule(rc["R"], rc["L"])
    want = (1.2 * TAU / (K * THETA), 1.2 * TAU / (K * THETA) / (2 * THETA),
            1.2 * TAU / (K * THETA) * THETA / 2)
    assert got == pytest.approx(want, rel=0.02)


def test_fopdt_fit_recovers_the_plant(fopdt):
    rc = reaction_curve(fopdt)
    k, tau, theta = fopdt_fit(rc["t"], rc["y"], rc["du"])
    assert (k, tau, theta) == pytest.approx((K, TAU, THETA), rel=0.01)


def test_ultimate_gain_matches_the_closed_form(fopdt):
    # phase -180 deg: atan(w tau) + w theta = pi;  Ku = sqrt(1 + (w tau)^2) / K
    w = brentq(lambda x: math.atan(x * TAU) + x * THETA - math.pi, 1e-9, math.pi / THETA)
    ku, tu = ultimate_gain(loop_plant(fopdt))
    assert ku == pytest.approx(math.sqrt(1 + (w * TAU) ** 2) / K, rel=1e-6)
    assert tu == pytest.approx(2 * math.pi / w, rel=1e-6)


def test_second_order_plant_without_dead_time_has_no_ultimate_gain():
    ch = tf_channel([1.0], [1.0, 3.0, 2.0], 0.0, ranges=(1.0, 1.0, 1.0))
    assert ultimate_gain(loop_plant(ch)) is None
    ch3 = tf_channel([1.0], [1.0, 3.0, 3.0, 1.0], 0.0, ranges=(1.0, 1.0, 1.0))
    ku, tu = ultimate_gain(loop_plant(ch3))       # 1/(s+1)^3: Ku = 8 at w = sqrt(3)
    assert ku == pytest.approx(8.0, rel=1e-6) and tu == pytest.approx(2 * math.pi / math.sqrt(3))


def test_relay_limit_cycle_matches_the_exact_fopdt_solution(fopdt):
    r = relay_experiment(fopdt, hysteresis=0.0)
    d = r["d"]
    # exact limit cycle of a relay +-d on a FOPDT plant: half period
    # theta + tau ln(2 - e^(-theta/tau)), output amplitude K d (1 - e^(-theta/tau)); the sampled
    # relay switches up to one sample late
    period = 2 * THETA + 2 * TAU * math.log(2 - math.exp(-THETA / TAU))
    amp = K * d * (1 - math.exp(-THETA / TAU))
    assert r["Tu"] == pytest.approx(period, abs=4 * fopdt.dt)
    assert r["a"] == pytest.approx(amp, rel=0.01)
    assert r["Ku"] == pytest.approx(4 * d / (math.pi * r["a"]))
    # the describing-function estimate is close to the true ultimate gain (within ~20 %)
    ku, tu = ultimate_gain(loop_plant(fopdt))
    assert r["Ku"] == pytest.approx(ku, rel=0.2) and r["Tu"] == pytest.approx(tu, rel=0.2)


def test_relay_with_hysteresis_corrects_the_amplitude(fopdt):
    eps = 0.02
    r = relay_experiment(fopdt, hysteresis=eps)
    assert r["eps"] == eps
    assert r["Ku"] == pytest.approx(4 * r["d"] / (math.pi * math.sqrt(r["a"] ** 2 - eps ** 2)))


def test_snap_gains_picks_the_nearest_code_and_reports_clipping():
    ev = Evaluator("gyro")          # Kp LSB 2.5, Ki LSB 30, Kd LSB 1.2 ms
    codes, snapped, clipped = snap_gains(ev, 9.9, 44.0, 1e3)
    assert codes == (4, 1, 15) and clipped == ["kd"]
    assert snapped[1] == pytest.approx(30.0) and snapped[2] == pytest.approx(0.018)


@pytest.mark.parametrize("name", ["motor", "thermal", "gyro"])
def test_baselines_on_the_presets_are_scored_like_the_tuner(name):
    ev = Evaluator(name)
    table = ev.table()
    rows = compute_baselines(ev, BASELINE_METHODS)
    assert [b.method for b in rows] == list(BASELINE_METHODS)
    for b in rows:
        if b.gains is None:
            # the thermal plant (two lags) has no finite ultimate gain
            assert name == "thermal" and b.method == "zn-ultimate" and "-180" in b.note
            continue
        assert all(g >= 0 for g in b.gains)
        assert all(0 <= c <= 15 for c in b.codes)
        assert b.fitness == ev.lookup(b.codes)
        assert b.fitness >= table.min()     # nothing beats the exhaustive optimum
        assert set(b.metrics) >= {"overshoot", "rise_time", "settling_time", "iae"}


def test_baseline_groups_cover_the_methods():
    assert BASELINE_GROUPS["all"] == BASELINE_METHODS
    assert set(BASELINE_GROUPS["zn"]) == {"zn-step", "zn-ultimate"}


def test_integrating_plant_uses_the_ramp_of_the_reaction_curve():
    ch = tf_channel([1.0], [1.0, 1.0, 0.0], 0.0, ranges=(2.0, 1.0, 1.0))   # 1 / (s (s + 1))
    rc = reaction_curve(ch)
    # the ramp's asymptote y = k' (t - 1): slope 1 per unit of u, apparent dead time 1 s
    assert rc["R"] == pytest.approx(1.0, rel=0.01) and rc["L"] == pytest.approx(1.0, rel=0.02)
    ev = Evaluator(ch, window_ticks=250)
    (zn, _, _, simc) = compute_baselines(ev, BASELINE_METHODS)
    assert zn.gains == pytest.approx(zn_step_rule(rc["R"], rc["L"]))
    assert simc.identification["k_slope"] == pytest.approx(rc["R"])
    assert np.isfinite(simc.fitness)
