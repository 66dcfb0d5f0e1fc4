"""`swarmpid tune` and tb/studies/ (tuning, plants, fitness_modes, tuner_runs): plants, JSON
record, engines, online mode, bad input.

The command runs in-process through :func:`tb.app.cli.main` with ``tune`` added to
``tb.app.cli.COMMANDS`` for the test (it works before and after the lead registers it), which
exercises the real option parsing and the one-line error reporting.
"""

import json
import math

import numpy as np
import pytest
from scipy.optimize import brentq

import tb.app.cli
from hdl.pso_tuner import PSO_PRESETS, PsoTunerModel
from tb.bridge.evaluation import Evaluator
from tb.studies.fitness_modes import OnlineEvaluator, make_evaluator
from tb.studies.plants import parse_plant, parse_tf, tf_channel
from tb.studies.tuner_runs import run_tuner
from tb.studies.tuning import tune

#: one pytest-xdist worker runs this module (--dist loadgroup, pyproject.toml), so that its
#: module-scoped runs are computed once per session, not once per worker
pytestmark = pytest.mark.xdist_group("test_tune")

SMALL = ["--particles", "6", "--iterations", "4"]

TOP_KEYS = {"plant", "channel", "mode", "preset", "engine", "seed", "gain_bits", "tuner",
            "window_s", "window_ticks", "tick_s", "ranges", "init_codes", "init_fitness",
            "codes", "gains", "fitness", "replica_fitness", "improved", "metrics",
            "evaluations", "iterations_run", "convergence_iteration", "stopped_early",
            "tuner_cycles", "tune_time_s", "notes", "wall_time_s", "linear", "warnings"}


@pytest.fixture(autouse=True)
def _register(monkeypatch):
    commands = dict(tb.app.cli.COMMANDS)
    commands.setdefault("tune", ("tune", "tune one plant with the PSO tuner"))
    monkeypatch.setattr(tb.app.cli, "COMMANDS", commands)


def _run(capsys, *argv):
    status = tb.app.cli.main(["tune", *argv])
    out, err = capsys.readouterr()
    return status, out, err


@pytest.fixture(scope="module")
def gyro_table():
    return Evaluator("gyro").table().reshape(16, 16, 16)


# ----------------------------------------------------------------------------- output
def test_json_record_has_the_documented_keys(capsys):
    status, out, err = _run(capsys, "--plant", "gyro", "--json", "--exhaustive",
                            "--baseline", "all", *SMALL, "--seed", "7")
    assert status == 0
    rec = json.loads(out)            # one JSON object, nothing else on stdout
    assert TOP_KEYS | {"exhaustive", "baselines"} <= set(rec)
    assert set(rec["gains"]) == {"kp", "ki", "kd"}
    assert set(rec["metrics"]) >= {"overshoot_pct", "rise_time_s", "settling_time_s", "iae"}
    assert set(rec["evaluations"]) == {"nominal", "actual", "memo_hits", "distinct", "to_best"}
    ev = rec["evaluations"]
    assert ev["nominal"] == 6 * rec["iterations_run"]
    assert ev["distinct"] <= ev["actual"] <= ev["nominal"]
    assert rec["tuner"]["particles"] == 6 and rec["tuner"]["seed"] == 7
    x = rec["exhaustive"]
    assert set(x) >= {"codes", "fitness", "hit", "quality", "n_optimal"}
    assert x["hit"] == (rec["replica_fitness"] == x["fitness"])
    assert x["quality"] == pytest.approx(rec["replica_fitness"] / x["fitness"])
    assert [b["method"] for b in rec["baselines"]] == ["zn-step", "zn-ultimate", "relay",
                                                       "simc"]
    lin_keys = {"stable", "overshoot_pct", "settling_time_s", "settles_in_window", "iae",
                "steady_state_error", "gain_margin", "phase_margin_deg", "ms", "load_iae",
                "load_peak", "top_codes"}
    assert lin_keys <= set(rec["linear"]) and lin_keys <= set(x["linear"])
    assert rec["linear"]["codes"] == rec["codes"] and x["linear"]["codes"] == x["codes"]
    assert all(b["linear"] is None or lin_keys <= set(b["linear"]) for b in rec["baselines"])
    assert isinstance(rec["warnings"], list)
    # progress went to stderr, not into the JSON
    assert "tune:" in err


def test_text_output_and_quiet(capsys):
    status, out, err = _run(capsys, "--plant", "gyro", "--quiet", "--exhaustive", *SMALL)
    assert status == 0 and err == ""
    assert "best codes (kp, ki, kd)" in out and "exhaustive optimum" in out
    assert "plant experiments" in out and "wall time" in out


def test_tune_result_is_the_model_run_on_the_table(gyro_table):
    rec = tune("gyro", preset="paper", seed=3, overrides={"particles": 5, "iterations": 6})
    kw = dict(PSO_PRESETS["paper"], particles=5, iterations=6, seed=3)
    want = PsoTunerModel(**kw).run(gyro_table, (0, 0, 0))
    assert tuple(rec["codes"]) == want.codes and rec["fitness"] == want.fitness
    assert rec["evaluations"]["actual"] == want.evals_actual
    assert rec["evaluations"]["distinct"] == len(set(want.requests))
    assert rec["replica_fitness"] == gyro_table[want.codes]
    ev = Evaluator("gyro")
    assert rec["gains"]["kp"] == pytest.approx(float(ev.gains(np.array([want.codes]))[0][0]))


# ----------------------------------------------------------------------------- engines
RTL_CASES = [
    dict(particles=4, iterations=3, seed=1),
    dict(particles=5, iterations=4, seed=1234, skip_unmoved=True),
    dict(particles=6, iterations=6, seed=65535, skip_unmoved=True, stall_iterations=2),
    # the `fast` preset (w = 1, small v_max, 4 fraction bits, memo, budget), shortened
    dict(particles=14, iterations=5, seed=42, w=1.0, c1=3.0, c2=2.0, v_max=1.0, frac_bits=4,
         skip_unmoved=True),
    dict(PSO_PRESETS["fast"], seed=7, eval_budget=60),
    dict(PSO_PRESETS["fast"], seed=8, memo_bits=5, skip_unmoved=False, iterations=8),
]


@pytest.mark.parametrize("kw", RTL_CASES, ids=lambda kw: f"P{kw['particles']}-s{kw['seed']}")
def test_model_and_rtl_engines_give_identical_results(kw, gyro_table):
    kw = dict(PSO_PRESETS["paper"], **kw)
    init = (3, 0, 9)
    model = run_tuner(kw, gyro_table, init, engine="model")
    rtl = run_tuner(kw, gyro_table, init, engine="rtl")
    for key in ("codes", "fitness", "init_fitness", "improved", "evals_nominal",
                "evals_actual", "iterations_run", "stopped_early", "requests", "history",
                "evaluated", "best_history", "best_codes_history", "cycles", "memo_hits"):
        assert getattr(rtl, key) == getattr(model, key), key


def test_rtl_engine_through_the_command(capsys):
    _, out_m, _ = _run(capsys, "--plant", "gyro", "--json", "--quiet", *SMALL, "--seed", "5")
    _, out_r, _ = _run(capsys, "--plant", "gyro", "--json", "--quiet", *SMALL, "--seed", "5",
                       "--engine", "rtl")
    m, r = json.loads(out_m), json.loads(out_r)
    assert r["engine"] == "rtl"
    for key in ("codes", "fitness", "evaluations", "iterations_run", "tuner_cycles"):
        assert m[key] == r[key], key


# ----------------------------------------------------------------------------- online mode
def test_online_mode_runs_candidates_on_one_live_loop():
    ev = Evaluator("gyro")
    online = OnlineEvaluator(ev)
    codes = (7, 7, 8)
    f1 = online(codes)
    f2 = online((0, 0, 0))       # nearly open loop: the error stays large
    f3 = online(codes)
    assert online.windows == 3 and len(online.trace) == 3
    assert f2 > f1
    # the third window starts where the weak second candidate left the plant
    assert online.trace[2]["v_start"] == pytest.approx(online.trace[1]["v_end"])
    assert online.trace[0]["v_start"] == pytest.approx(ev.channel.v_initial, abs=1e-6)
    assert f3 != f1 or online.trace[2]["v_start"] != online.trace[0]["v_start"]
    # same sequence from the same start: repeatable
    again = OnlineEvaluator(Evaluator("gyro"))
    assert [again(c) for c in (codes, (0, 0, 0), codes)] == [f1, f2, f3]


def test_online_square_mode_through_tune():
    rec = tune("gyro", mode="online-square", preset="paper", seed=2, exhaustive=True,
               overrides={"particles": 3, "iterations": 2})
    assert rec["mode"] == "online-square"
    assert rec["online_windows"] == rec["evaluations"]["actual"] == 6
    assert rec["replica_fitness"] is not None
    assert rec["exhaustive"]["hit"] == (rec["replica_fitness"] == rec["exhaustive"]["fitness"])
    # the RTL asks for the same candidates in the same order: the same live-loop history
    rtl = tune("gyro", mode="online-square", preset="paper", seed=2, engine="rtl",
               overrides={"particles": 3, "iterations": 2})
    for key in ("codes", "fitness", "replica_fitness", "evaluations", "init_fitness"):
        assert rtl[key] == rec[key], key


def test_online_mode_is_the_live_experiment_on_both_engines():
    kw = dict(mode="online", seed=3, init_codes=(15, 15, 15), exhaustive=True,
              overrides={"particles": 4, "iterations": 3})
    rec = tune("gyro", **kw)
    lv = rec["live"]
    assert "online_windows" not in rec
    assert lv["tune_experiments"] == rec["evaluations"]["actual"]
    assert lv["parameters"]["guard_codes"] == "best"
    assert set(lv) >= {"plant_time_s", "max_deviation_v", "max_deviation_rel", "guard_ticks",
                       "timeouts", "stuck", "invalid", "confirmation", "improved_replica"}
    rtl = tune("gyro", engine="rtl", **kw)
    for key in ("codes", "fitness", "replica_fitness", "evaluations", "init_fitness",
                "improved", "live"):
        assert rtl[key] == rec[key], key
    # without the confirmation the tuner's own do-no-harm decides
    raw = tune("gyro", confirm=False, **kw)
    assert raw["improved"] == raw["live"]["tuner_improved"]
    assert raw["live"]["confirmation"] is None


def test_online_options_through_the_command(capsys):
    status, out, _ = _run(capsys, "--plant", "gyro", "--mode", "online", "--quiet", "--json",
                          *SMALL, "--guard-ticks", "8", "--guard-timeout", "300",
                          "--trip-ticks", "4", "--step-fraction", "0.5",
                          "--guard-codes", "incumbent", "--init", "5,7,5")
    assert status == 0
    p = json.loads(out)["live"]["parameters"]
    assert (p["guard_ticks"], p["guard_timeout"], p["trip_ticks"], p["step_fraction"],
            p["guard_codes"]) == (8, 300, 4, 0.5, "incumbent")
    status, out, _ = _run(capsys, "--plant", "gyro", "--mode", "online", "--quiet", *SMALL)
    assert status == 0 and "live loop: plant time" in out and "largest deviation" in out


# ----------------------------------------------------------------------------- plants
def test_parse_tf_accepts_the_documented_forms():
    assert parse_tf("tf:0.01;0.005,0.06,0.1001") == ([0.01], [0.005, 0.06, 0.1001], 0.0)
    assert parse_tf("tf:1, 2;3,4,5 ; delay=0.5") == ([1.0, 2.0], [3.0, 4.0, 5.0], 0.5)


def test_tf_channel_follows_the_documented_rules():
    ch = parse_plant("tf:2;5,1;delay=1")
    assert ch.v_initial == 0.0 and ch.v_final == pytest.approx(0.4 * 2.5 * 2.0)
    assert ch.window == pytest.approx(4 * (5.0 + 1.0)) and ch.n_steps == 2000
    # FOPDT K=2, tau=5, theta=1: Ku from atan(w tau) + w theta = pi (see test_baselines)
    w = brentq(lambda x: math.atan(5 * x) + x - math.pi, 1e-9, math.pi)
    ku = math.sqrt(1 + (5 * w) ** 2) / 2
    assert ch.ranges.maxima[0] == pytest.approx(2 * 0.6 * ku, rel=1e-6)
    assert ch.ranges.maxima[1] == pytest.approx(ch.ranges.maxima[0] / 6.0, rel=1e-9)
    assert "ultimate gain" in ch.notes
    given = parse_plant("tf:2;5,1;delay=1", kp_max=3.0, ki_max=0.5, kd_max=1.5, window=12.0)
    assert given.ranges.maxima == pytest.approx((3.0, 0.5, 1.5))
    assert given.window == pytest.approx(12.0)
    # integrating plant: step from the velocity gain, the integrating PD rule (K_v = T1 = 1,
    # N = 10: Kp = sqrt(N / (2 K_v T1)), Ki = K_v Kp^2 / 4, Kd = Kp T1; tops 2 x those)
    integ = parse_plant("tf:1;1,1,0")
    assert integ.v_final == pytest.approx(0.4 * 2.5 * 1.0 * 1.0)
    assert "integrating PD rule" in integ.notes
    kp = math.sqrt(10 / 2)
    assert integ.ranges.maxima == pytest.approx((2 * kp, 2 * kp ** 2 / 4, 2 * kp), rel=1e-9)
    # first order: no ZN estimate, twice Kuhn's fast T-sum rule (K = 2, T_sum = 0.5 s)
    first = parse_plant("tf:2;0.5,1")
    assert first.ranges.maxima == pytest.approx((2.0, 4.0, 2 * 1.0 * 0.194 * 0.5))
    assert "Kuhn" in first.notes
    # an unstable plant tunes when the ranges are given
    assert parse_plant("tf:1;1,-1", kp_max=10, ki_max=10, kd_max=1).v_final == 1.0


def test_presets_take_range_and_window_options():
    ch = parse_plant("motor", kp_max=30.0)
    assert ch.ranges.maxima == pytest.approx((30.0, 120.0, 0.075))
    assert parse_plant("thermal", window=50.0).n_steps == 1000
    ev = make_evaluator("gyro", gain_bits=3)
    assert ev.gain_bits == 3 and ev.table().shape == (512,)


def test_tf_plant_tunes_end_to_end():
    rec = tune("tf:1;1,3,3,1", seed=1, exhaustive=True,
               overrides={"particles": 8, "iterations": 6})
    assert rec["channel"] == "tf:1;1,3,3,1"
    assert rec["replica_fitness"] >= rec["exhaustive"]["fitness"]
    assert math.isfinite(rec["metrics"]["iae"])


# ----------------------------------------------------------------------------- bad input
BAD = [
    (["--plant", "boiler"], "unknown plant 'boiler'"),
    (["--plant", "tf:1"], "malformed plant 'tf:1'"),
    (["--plant", "tf:1;a,b"], "DEN must be comma-separated numbers"),
    (["--plant", "tf:1;1,2;lag=3"], "delay=SECONDS"),
    (["--plant", "tf:1;1,2;delay=-1"], "delay must be >= 0"),
    (["--plant", "tf:1,2,3;1,1"], "improper transfer function"),
    (["--plant", "tf:1;0,0"], "denominator is zero"),
    (["--plant", "tf:-1;1,1"], "negative DC gain"),
    (["--plant", "tf:1;1,1;delay=inf"], "delay must be >= 0"),
    (["--plant", "tf:1;1,-1"], "open-loop unstable: no default gain ranges"),
    (["--plant", "tf:1e6;1,1"], "PidCircuit kp_max must be realisable"),
    (["--plant", "motor", "--gain-bits", "1"], "--gain-bits must be in 2..8, not 1"),
    (["--plant", "motor", "--gain-bits", "9"], "--gain-bits must be in 2..8, not 9"),
    (["--plant", "motor", "--particles", "0"], "--particles must be >= 1, not 0"),
    (["--plant", "motor", "--particles", "65"], "particles must be an integer in 1..64"),
    (["--plant", "motor", "--seed", "0"], "--seed must be in 1..65535"),
    (["--plant", "motor", "--kp-max", "-3"], "--kp-max must be a positive number"),
    (["--plant", "motor", "--window", "0.0001"], "--window must be at least 10 samples"),
    (["--plant", "motor", "--init", "1,2"], "three comma-separated integers"),
    (["--plant", "motor", "--init", "1,2,16"], "init codes must be 3 integers in 0..15"),
    (["--plant", "motor", "--scenario", "storm"], "unknown scenario 'storm'"),
    (["--plant", "motor", "--preset", "slow"], "invalid choice: 'slow'"),
    (["--plant", "motor", "--mode", "offline"], "invalid choice: 'offline'"),
    (["--plant", "motor", "--guard-ticks", "8"], "--guard-ticks needs --mode online"),
    (["--plant", "motor", "--mode", "online-square", "--step-fraction", "0.5"],
     "--step-fraction needs --mode online"),
    (["--plant", "motor", "--mode", "online", "--guard-ticks", "0"],
     "--guard-ticks must be in 1..65535, not 0"),
    (["--plant", "motor", "--mode", "online", "--guard-ticks", "x"],
     "argument --guard-ticks: invalid int value: 'x'"),
    (["--plant", "motor", "--mode", "online", "--guard-ticks", "2000", "--guard-timeout",
      "1000"], "--guard-timeout must be in --guard-ticks..16777216 (2000..16777216), not 1000"),
    (["--plant", "motor", "--mode", "online", "--guard-timeout", "99999999"],
     "--guard-timeout must be in --guard-ticks..16777216"),
    (["--plant", "motor", "--mode", "online", "--trip-ticks", "-1"],
     "--trip-ticks must be in 0..--guard-timeout"),
    (["--plant", "motor", "--mode", "online", "--step-fraction", "0"],
     "--step-fraction must be in (0, 1], not 0"),
    (["--plant", "motor", "--mode", "online", "--step-fraction", "nan"],
     "--step-fraction must be in (0, 1], not nan"),
    (["--plant", "motor", "--mode", "online", "--step-fraction", "1.5"],
     "--step-fraction must be in (0, 1], not 1.5"),
    (["--plant", "motor", "--mode", "online", "--guard-band", "1"],
     "--guard-band must be in (0, 1), not 1"),
    (["--plant", "motor", "--guard-band", "0.05"], "--guard-band needs --mode online"),
    (["--plant", "motor", "--small-guard-scale", "4"], "--small-guard-scale needs --mode online"),
    (["--plant", "motor", "--mode", "online", "--small-guard-scale", "3"],
     "argument --small-guard-scale: invalid choice: 3 (choose from 1, 2, 4, 8, 16)"),
    (["--plant", "motor", "--mode", "online", "--small-guard-scale", "16", "--guard-timeout",
      "2000000"], "--guard-timeout x --small-guard-scale must be at most 16777216, not 32000000"),
    (["--plant", "motor", "--mode", "online", "--guard-codes", "newest"],
     "invalid choice: 'newest'"),
    (["--plant", "gyro", "--evaluate", "5,7,16"], "codes must be three integers in 0..15"),
    (["--plant", "gyro", "--evaluate", "5,7"], "must be three comma-separated integers"),
    (["--plant", "gyro", "--evaluate", "5,7,5", "--scenario", "bogus"],
     "unknown scenario 'bogus' for gyro: known drag, payload, or all"),
    (["--plant", "gyro", "--evaluate", "5,7,5", "--seed", "3"],
     "--seed does not apply to --evaluate"),
    (["--plant", "gyro", "--evaluate", "5,7,5", "--mode", "online"],
     "--mode does not apply to --evaluate"),
    (["--plant", "gyro", "--scenario", "all"], "--scenario all needs --evaluate"),
]


@pytest.mark.parametrize("argv,message", BAD, ids=[" ".join(a) for a, _ in BAD])
def test_bad_input_is_one_line_on_stderr_with_status_2(capsys, argv, message):
    try:
        status = tb.app.cli.main(["tune", *argv])
    except SystemExit as exc:            # argparse errors exit from the parser
        status = exc.code
    out, err = capsys.readouterr()
    assert status == 2
    assert out == ""
    assert len(err.strip().splitlines()) == 1, err
    assert "Traceback" not in err
    assert message in err


def test_tf_channel_builds_directly():
    ch = tf_channel([1.0], [1.0, 1.0], 0.0, ranges=(1.0, 1.0, 1.0))
    assert ch.ranges.maxima == pytest.approx((1.0, 1.0, 1.0))


@pytest.mark.parametrize("plant", ["motor", "thermal", "gyro"])
def test_fast_preset_meets_the_goal_of_issue_7(plant):
    """The exhaustive optimum in >= 95 of seeds 1..100 (replica mode, from the reset codes),
    every tune with <= 150 plant experiments (so <= 150 distinct evaluations)."""
    table = Evaluator(plant).table().reshape(16, 16, 16)
    hits = 0
    for seed in range(1, 101):
        r = PsoTunerModel(**dict(PSO_PRESETS["fast"], seed=seed)).run(table, (0, 0, 0))
        hits += r.fitness == table.min()
        assert len(set(r.requests)) <= r.evals_actual <= 150
    assert hits >= 95


# -- issue 17: the words and numbers of the text output ------------------------------------

def test_text_output_explains_fitness_and_iae_and_warns_of_no_settling_and_top_codes():
    from tb.studies.tuning import result_text, tune
    r = tune("motor", preset="fast", init_codes=(15, 0, 0),
             overrides={"particles": 3, "iterations": 2})
    assert r["metrics"]["settling_time_s"] is None
    assert r["warnings"][0] == ("the chip's step experiment never settles to 2 % inside the "
                                "window (the fitness counts error to its last tick)")
    lines = result_text(r).splitlines()
    assert ("  (fitness F: a count of pulses, no unit, over the 250-tick window; lower is better; "
            "0 = on the set point from the first tick, at most 500 (a pulse on each stream in "
            "each of the 250 ticks): |e| pulses, one per tick at an error of a whole step, plus "
            "held-overshoot pulses, one per tick at a quarter step)") in lines
    assert ("  (IAE: the integral of |error| over the step experiment, in V s; lower is better; "
            "the |e| pulses are the chip's count of it)") in lines
    assert ("warning: the chip's step experiment never settles to 2 % inside the window (the "
            "fitness counts error to its last tick)") in lines


def test_a_result_on_a_top_code_is_warned_with_the_code():
    from tb.studies.tune_report import step_warnings
    from tb.studies.linear_check import check_warnings, linear_check
    from tb.bridge.evaluation import Evaluator
    w = check_warnings(linear_check(Evaluator("motor"), (15, 2, 3)))
    assert "kp at the top code (15, the largest 4-bit code): the useful gains may lie outside " \
           "the range" in w
    assert step_warnings({"overshoot_pct": 1.0, "settling_time_s": 0.02}) == []
    assert step_warnings({"overshoot_pct": 1.0, "settling_time_s": float("nan")}) != []


def test_the_pso_row_of_the_baseline_table_has_its_quality_without_exhaustive(capsys,
                                                                               gyro_table):
    # up to 6 bits --baseline computes the full table: the PSO row's F/F_opt is the tuner's
    # replica fitness over that table's optimum, as the baselines' are (issue 17)
    status, out, _ = _run(capsys, "--plant", "gyro", "--baseline", "zn", "--quiet", *SMALL,
                          "--json")
    rec = json.loads(out)
    assert rec["quality"] == pytest.approx(rec["replica_fitness"] / int(gyro_table.min()))
    assert rec["baselines"][0]["quality"] == pytest.approx(
        rec["baselines"][0]["fitness"] / int(gyro_table.min()))
    from tb.studies.tune_report import result_text
    lines = result_text(rec).splitlines()
    assert any(line.startswith(f"  pso          {str(tuple(rec['codes'])):>15} "
                               f"{rec['replica_fitness']:>7} {rec['quality']:>7.3f}  overshoot ")
               for line in lines), lines
    # with --exhaustive the same number as the exhaustive line's
    rec2 = tune("gyro", seed=1, exhaustive=True, overrides={"particles": 6, "iterations": 4})
    assert rec2["quality"] == rec2["exhaustive"]["quality"]
    # and the result's own lines say it, with the optimum it is measured against
    assert rec["fitness_optimum"] == int(gyro_table.min())
    assert (f"  F/F_opt {rec['quality']:.3f}: the best of all 4096 codes scores "
            f"{int(gyro_table.min())} (replica metric; 1.000 = an optimal code)") in lines


def test_no_table_no_quality():
    rec = tune("gyro", gain_bits=7, overrides={"particles": 3, "iterations": 1})
    assert rec["quality"] is None and rec["fitness_optimum"] is None
    from tb.studies.tune_report import result_text
    assert "F/F_opt" not in result_text(rec)


@pytest.mark.parametrize("argv,want", [
    (["--plant", "motor"], (200, 2000)),
    (["--plant", "gyro"], (200, 2000)),
    (["--plant", "thermal"], (400, 4000)),
    (["--plant", "tf:1;1,3,3,1"], (200, 2000)),
    (["--plant", "thermal", "--guard-ticks", "300"], (300, 4000)),
    (["--plant", "thermal", "--guard-timeout", "900"], (400, 900)),
])
def test_online_guard_length_is_the_plants_own_unless_given(argv, want):
    # the thermal channel's guards are twice as long by default (the core's
    # channel_guard_shifts: hdl/core.py, tb/bridge/mixed_signal.py), each bound given wins
    import argparse
    from tb.app.commands import tune as tune_cmd
    parser = argparse.ArgumentParser()
    tune_cmd.add_arguments(parser)
    live = tune_cmd.live_options(parser.parse_args(argv + ["--mode", "online"]))
    assert (live["guard_ticks"], live["guard_timeout"]) == want


def test_plant_guard_scales_the_default_guard():
    from tb.bridge.guard_lengths import channel_guard_shifts
    from tb.studies.live_loop import DEFAULT_GUARD, plant_guard
    assert plant_guard("motor") == DEFAULT_GUARD
    thermal = plant_guard("thermal")
    assert (thermal["guard_ticks"], thermal["guard_timeout"]) == (
        2 * DEFAULT_GUARD["guard_ticks"], 2 * DEFAULT_GUARD["guard_timeout"])
    assert {k: v for k, v in thermal.items() if not k.startswith("guard_t")} == \
        {k: v for k, v in DEFAULT_GUARD.items() if not k.startswith("guard_t")}
    # the bridge's core gets the same factor as a shift
    assert channel_guard_shifts(("motor", "thermal", "gyro", "tf:1;1,1")) == (0, 1, 0, 0)
