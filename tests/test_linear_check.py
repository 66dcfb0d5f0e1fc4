"""The independent small-signal check (tb/studies/linear_check.py) against closed forms.

References: a first-order lag under a PI whose zero cancels the lag (the loop is ``k/s``, the
closed loop first order: every figure has a closed form), the same with a dead time (the phase
margin and gain margin of ``k exp(-sL)/s`` in closed form, the step response from the delay
differential equation ``y' = k (1 - y(t - L))`` integrated here), python-control's own
``stability_margins`` for a third-order plant, and the closed-loop characteristic polynomial
built with numpy for stability.
"""

import json
import math

import numpy as np
import pytest

import tb.app.cli
from tb.bridge.evaluation import Evaluator
from tb.studies.code_evaluation import evaluate_codes
from tb.studies.fitness_modes import make_evaluator
from tb.studies.linear_check import (check_warnings, controller_tf, grid_check, linear_check,
                                     loop_systems)


def _ideal(spec, **kw):
    # lsb 1 per code: code c is gain c, so a code gives exactly the gain a closed form needs
    return make_evaluator(spec, kp_max=15.0, ki_max=15.0, kd_max=15.0, controller="ideal",
                          **kw)


def test_pi_cancelling_a_lag_is_a_first_order_closed_loop():
    ev = _ideal("tf:1;1,1")            # 1/(s + 1), step 0 -> 1 V, window 4 s
    k = 3.0
    chk = linear_check(ev, (3, 3, 0))  # C = 3 (s + 1)/s: L = 3/s, T = 1/(s/3 + 1)
    assert chk["stable"] and chk["gains"]["kp"] == pytest.approx(k)
    assert chk["overshoot_pct"] == pytest.approx(0.0, abs=1e-6)
    assert chk["settling_time_s"] == pytest.approx(math.log(50.0) / k, rel=2e-3)
    assert chk["iae"] == pytest.approx(1.0 / k, rel=1e-3)       # step 1 V x time constant
    assert chk["steady_state_error"] == pytest.approx(0.0, abs=1e-9)
    assert chk["settles_in_window"]
    # load step d -> y: s / ((s + 1)(s + 3)), y = (exp(-t) - exp(-3t)) / 2 >= 0
    assert chk["load_iae"] == pytest.approx(1.0 / 3.0, rel=1e-3)
    assert chk["load_peak"] == pytest.approx((3 ** -0.5 - 3 ** -1.5) / 2, rel=1e-3)
    assert chk["phase_margin_deg"] == pytest.approx(90.0, abs=0.1)
    assert chk["gain_margin"] is None                            # phase never reaches -180
    assert chk["ms"] == pytest.approx(1.0, abs=2e-3)             # |jw / (jw + 3)| < 1
    assert chk["crossover_rad_s"] == pytest.approx(k, rel=1e-3)


def _dde_step(k, delay, horizon, dt=1e-4):
    """``y' = k e(t - delay)``, ``e = 1 - y`` for ``t >= 0`` (0 before the step), from rest:
    explicit Euler on a fine grid."""
    n, lag = int(round(horizon / dt)), int(round(delay / dt))
    y = np.zeros(n + 1)
    for i in range(n):
        y[i + 1] = y[i] + dt * k * ((1.0 - y[i - lag]) if i >= lag else 0.0)
    return np.arange(n + 1) * dt, y


def test_dead_time_margins_and_step_match_the_closed_forms():
    ev = _ideal("tf:1;1,1;delay=0.2")
    k, delay = 3.0, 0.2
    chk = linear_check(ev, (3, 3, 0))           # L = 3 exp(-0.2 s) / s
    assert chk["phase_margin_deg"] == pytest.approx(90.0 - math.degrees(k * delay), abs=0.1)
    assert chk["gain_margin"] == pytest.approx(math.pi / (2 * k * delay), rel=1e-3)
    t, y = _dde_step(k, delay, chk["horizon_s"])
    assert chk["stable"]
    assert chk["overshoot_pct"] == pytest.approx(100 * (y.max() - 1.0), abs=0.3)
    assert chk["iae"] == pytest.approx(np.trapezoid(np.abs(1 - y), t), rel=1e-2)
    last = t[np.nonzero(np.abs(1 - y) > 0.02)[0][-1]]
    assert chk["settling_time_s"] == pytest.approx(last, rel=2e-2)


@pytest.mark.parametrize("codes", [(2, 1, 2), (4, 2, 6), (1, 1, 0)])
def test_margins_agree_with_python_control(codes):
    import control
    ev = _ideal("tf:1;1,3,3,1")
    chk = linear_check(ev, codes)
    kp, ki, kd, tau = (chk["gains"][k] for k in ("kp", "ki", "kd", "tau_d"))
    gm, pm, _, _ = control.margin(controller_tf(kp, ki, kd, tau) * control.tf([1], [1, 3, 3, 1]))
    assert chk["gain_margin"] == pytest.approx(gm, rel=1e-3)
    assert chk["phase_margin_deg"] == pytest.approx(pm, abs=0.05)


def _closed_loop_poles(num, den, kp, ki, kd, tau):
    """Roots of den_G den_C + num_G num_C, polynomials multiplied with numpy."""
    num_c, den_c = [kp * tau + kd, kp + ki * tau, ki], [tau, 1.0, 0.0]
    return np.roots(np.polyadd(np.polymul(den, den_c), np.polymul(num, num_c)))


@pytest.mark.parametrize("codes", [(15, 15, 1), (6, 2, 8), (9, 1, 0)])
def test_stability_is_the_characteristic_polynomial(codes):
    spec_num, spec_den = [1.0], [1.0, 1.2, 1.2, 1.0]       # lightly damped third order
    ev = make_evaluator("tf:1;1,1.2,1.2,1", controller="ideal")
    chk = linear_check(ev, codes)
    g = chk["gains"]
    poles = _closed_loop_poles(spec_num, spec_den, g["kp"], g["ki"], g["kd"], g["tau_d"])
    expected = bool(np.all(poles.real < 0))
    assert chk["stable"] == expected
    if not expected:
        assert chk["overshoot_pct"] is None and chk["settles_in_window"] is False
        assert check_warnings(chk) == [
            "the small-signal loop is UNSTABLE (rails hide it in the step experiment)"]


def test_the_default_optimum_of_a_lightly_damped_plant_is_unstable():
    """Issue 20's case: the fitness optimum of (15, 15, 1) on this plant is not a loop (under
    the gain ranges of the 2 x ZN, Ki = Kp/T_sum rule, given here: the pair-cancelling rule
    replaced it for this plant)."""
    ev = make_evaluator("tf:1;1,1.2,1.2,1", kp_max=0.5280000000001985,
                        ki_max=0.0251428571428667, kd_max=0.3785586558301411)
    assert not linear_check(ev, (15, 15, 1))["stable"]


def test_warnings_name_what_is_wrong():
    ev = Evaluator("motor")
    no_i = linear_check(ev, (3, 0, 4))
    assert no_i["stable"] and no_i["steady_state_error"] == pytest.approx(0.105, abs=0.01)
    w = check_warnings(no_i)
    assert any(x.startswith("does not settle to 2 % inside the window") for x in w)
    assert any(x.startswith("steady-state error 10.") for x in w)
    top = check_warnings(linear_check(ev, (15, 15, 15)))
    assert "kp, ki, kd at the top code (15, the largest 4-bit code): the useful gains may lie " \
           "outside the range" in top
    assert any(x.startswith("peak sensitivity Ms 2.4") for x in top)
    assert check_warnings(linear_check(ev, (6, 6, 6))) == []


@pytest.mark.parametrize("spec", ["motor", "thermal", "tf:1;1,1;delay=0.5", "tf:1;1,3,3,1"])
def test_grid_check_agrees_with_python_control(spec):
    ev = Evaluator(spec) if ":" not in spec else make_evaluator(spec)
    codes = np.array([(6, 6, 6), (2, 6, 2), (15, 15, 15), (10, 2, 0), (3, 0, 4), (1, 1, 1)])
    g = grid_check(ev, codes)
    for i, c in enumerate(codes):
        chk = linear_check(ev, c)
        assert bool(g["stable"][i]) == chk["stable"], c
        # the grids differ: a sharp resonance peak (Ms ~15) is sampled ~0.2 % apart
        assert g["ms"][i] == pytest.approx(chk["ms"], rel=1e-2)
        if not chk["stable"]:
            continue
        assert g["iae"][i] == pytest.approx(chk["iae"], rel=1e-2), c
        assert g["load_iae"][i] == pytest.approx(chk["load_iae"], rel=1e-2), c
        assert g["overshoot_pct"][i] == pytest.approx(chk["overshoot_pct"], abs=0.5), c
        assert g["steady_state_error"][i] == pytest.approx(chk["steady_state_error"], abs=1e-6)
        st = chk["settling_time_s"]
        if st is None:
            assert g["settling_time_s"][i] == np.inf
        else:
            assert g["settling_time_s"][i] == pytest.approx(st, rel=0.02, abs=chk["horizon_s"]
                                                            / 2000)


def test_loop_systems_are_the_plant_times_the_controller():
    ev = _ideal("tf:2;1,1")
    sy = loop_systems(ev, (1, 2, 0))
    # G(0) = 2, C = 1 + 2/s: the loop's load transfer G / (1 + CG) at s = 1j
    s = 1j
    g, c = 2 / (s + 1), 1 + 2 / s
    assert complex(sy["load"](s)) == pytest.approx(g / (1 + c * g))
    assert complex(sy["T"](s)) == pytest.approx(c * g / (1 + c * g))


# ----------------------------------------------------------------------------- --evaluate
def test_evaluate_scores_codes_on_every_scenario():
    r = evaluate_codes("gyro", (5, 7, 5), scenario="all")
    assert [row["scenario"] for row in r["rows"]] == [None, "drag", "payload"]
    nominal = Evaluator("gyro")
    assert r["rows"][0]["fitness"] == int(nominal.lookup(np.array([5, 7, 5])))
    for row in r["rows"]:
        ev = Evaluator("gyro", scenario=row["scenario"])
        assert row["fitness"] == int(ev.fitness(np.array([[5, 7, 5]]))[0])
        assert row["err_count"] + row["ovs_count"] == row["fitness"]   # equal weights
    # a constant disturbance torque leaves the linear model alone; a heavier axis does not
    assert r["rows"][1]["linear"]["ms"] == pytest.approx(r["rows"][0]["linear"]["ms"])
    assert r["rows"][2]["linear"]["ms"] != pytest.approx(r["rows"][0]["linear"]["ms"])


def test_evaluate_through_the_command(capsys, monkeypatch):
    commands = dict(tb.app.cli.COMMANDS)
    commands.setdefault("tune", ("tune", "tune one plant with the PSO tuner"))
    monkeypatch.setattr(tb.app.cli, "COMMANDS", commands)
    assert tb.app.cli.main(["tune", "--plant", "motor", "--evaluate", "3,0,4", "--json"]) == 0
    out, _ = capsys.readouterr()
    rec = json.loads(out)
    assert rec["codes"] == [3, 0, 4] and len(rec["rows"]) == 1
    assert any("steady-state error" in w for w in rec["rows"][0]["warnings"])
    assert tb.app.cli.main(["tune", "--plant", "motor", "--evaluate", "6,6,6"]) == 0
    out, _ = capsys.readouterr()
    assert "nominal: fitness 13" in out and "small-signal check" in out


def test_plot_option_writes_the_loop_figure_and_the_controller(tmp_path, capsys, monkeypatch):
    import control
    commands = dict(tb.app.cli.COMMANDS)
    commands.setdefault("tune", ("tune", "tune one plant with the PSO tuner"))
    monkeypatch.setattr(tb.app.cli, "COMMANDS", commands)
    assert tb.app.cli.main(["tune", "--plant", "gyro", "--particles", "4", "--iterations", "2",
                            "--exhaustive", "--plot", str(tmp_path), "--json",
                            "--quiet"]) == 0
    rec = json.loads(capsys.readouterr().out)
    assert rec["plot"] == str(tmp_path / "tune_gyro.png")
    with open(rec["plot"], "rb") as f:
        assert f.read(8) == b"\x89PNG\r\n\x1a\n"
    # the exported controller is C(s) at the result's gains
    c, g = rec["linear"]["controller"], rec["linear"]["gains"]
    s = 2j
    want = g["kp"] + g["ki"] / s + g["kd"] * s / (g["tau_d"] * s + 1)
    assert complex(control.tf(c["num"], c["den"])(s)) == pytest.approx(want)
    assert [p.name for p in tmp_path.iterdir()] == ["tune_gyro.png"]     # nothing half-written
