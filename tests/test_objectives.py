"""Fitness objectives (tb/studies/objectives.py) as the Evaluator forms them, against
independent reconstructions: per-quarter weights written out here, the delta-sigma count bound
of the small-step experiment, and the objective benchmark's own arithmetic."""

import importlib.util
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from analog_models.channels import all_codes
from tb.bridge.evaluation import Evaluator
from tb.studies.fitness_modes import make_evaluator
from tb.studies.objectives import experiments_of, objective_names, parse_objective
from tb.studies.tuning import tune

#: one pytest-xdist worker runs this module (--dist loadgroup, pyproject.toml), so that its
#: module-scoped runs are computed once per session, not once per worker
pytestmark = pytest.mark.xdist_group("test_objectives")

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def plain():
    return Evaluator("gyro")


@pytest.fixture(scope="module")
def two_step():
    return Evaluator("gyro", **parse_objective("small-late3"))


def test_names_parse_to_settings():
    assert parse_objective("b2") == {"beta_shift": 2, "late_weights": False, "small_step": None}
    assert parse_objective("tiny-late1") == {"beta_shift": 1, "late_weights": True,
                                             "small_step": 0.05}
    assert experiments_of("small3") == 2 and experiments_of("late3") == 1
    assert len(set(objective_names())) == len(objective_names()) == 30
    for bad in ("", "b", "late17", "small-tiny2", "Paper", None):
        with pytest.raises(ValueError) as info:
            parse_objective(bad)
        assert str(info.value).startswith(f"unknown objective {bad!r}: paper, b<k>")


def test_late_weights_reweigh_the_same_bit_streams(plain):
    err, ovs = plain.bit_table()
    w = np.array([1] * 125 + [2] * 62 + [4] * 63)          # W = 250: ticks 125.., 187..
    ev = Evaluator("gyro", late_weights=True, beta_shift=2)
    want = ((err.astype(np.int64) @ w) << 2) + ovs.sum(1)
    assert np.array_equal(ev.table(), want)
    codes = all_codes(4)[::997]
    assert np.array_equal(ev.fitness(codes), want[::997])


def test_the_small_step_experiment_is_added_and_counts_its_own_error(plain, two_step):
    small_only = two_step.table() - Evaluator("gyro", beta_shift=3, late_weights=True).table()
    assert np.all(small_only > 0)
    # delta-sigma bound: a window's error count is within one count of sum |e| / full scale,
    # here for the small step (0.2 of 0.5 V) measured with the large step's full scale
    ch = plain.channel
    small = replace(ch, v_final=ch.v_initial + 0.2 * (ch.v_final - ch.v_initial))
    codes = np.array([(5, 7, 5), (0, 0, 0), (15, 3, 9)])
    res = small.step_response(plain.controllers(codes), store=("v_meas", "e"))
    d = plain.decimation
    e = res.e[:, d - 1:d * plain.window_ticks:d]
    expected = np.abs(e).sum(1) / abs(ch.v_final - ch.v_initial)
    no_late = Evaluator("gyro", small_step=0.2)
    err_small = no_late.fitness(codes) - plain.fitness(codes) - _ovs_small(no_late, codes)
    assert np.all(np.abs(err_small - expected) < 1.0 + 1e-9)
    # the fitness of codes and the table agree
    assert np.array_equal(two_step.fitness(codes), two_step.lookup(codes))


def _ovs_small(ev, codes):
    # the small experiment's overshoot count, from its own evaluator's streams
    _, ovs = ev.small.bits(codes)
    return ovs.sum(1)


def test_the_benchmark_forms_the_same_fitness(plain, two_step):
    spec = importlib.util.spec_from_file_location("bench_objective",
                                                  ROOT / "benchmarks" / "bench_objective.py")
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    err, ovs = plain.bit_table()
    serr, sovs = two_step.small.bit_table()
    d = {"err": err, "ovs": ovs, "serr": serr, "sovs": sovs}
    assert np.array_equal(bench.objective("small-late3", d), two_step.table())
    assert np.array_equal(bench.objective("paper", d), plain.table())


def test_bad_settings_are_one_line_errors():
    with pytest.raises(ValueError, match=r"small_step must be None or a fraction in \(0, 1\)"):
        Evaluator("gyro", small_step=1.5)
    with pytest.raises(TypeError, match="late_weights must be a bool, not 1"):
        Evaluator("gyro", late_weights=1)
    with pytest.raises(ValueError, match="unknown objective 'x'"):
        make_evaluator("gyro", objective="x")
    with pytest.raises(ValueError, match="needs --mode replica or online"):
        tune("gyro", mode="online-square", objective="small1")


def test_tune_with_an_objective_reports_it():
    rec = tune("gyro", objective="small-late3", overrides={"particles": 6, "iterations": 4},
               exhaustive=True)
    assert rec["objective"] == {"name": "small-late3", "beta_shift": 3, "late_weights": True,
                                "small_step": 0.2, "stress_gain": None,
                                "experiments_per_evaluation": 2}
    ev = make_evaluator("gyro", objective="small-late3")
    assert rec["replica_fitness"] == int(ev.lookup(np.array(rec["codes"])))
    assert rec["exhaustive"]["fitness"] == int(ev.table().min())


def test_stress_names_parse_and_need_a_small_step():
    assert parse_objective("small-late3-x2") == {"beta_shift": 3, "late_weights": True,
                                                 "small_step": 0.2, "stress_gain": 2.0}
    assert parse_objective("tiny1-x4")["stress_gain"] == 4.0
    assert experiments_of("small-late3-x2") == 3
    for bad in ("late3-x2", "b2-x2", "small3-x5", "small3-x1", "small3-x", "paper-x2"):
        with pytest.raises(ValueError, match=f"unknown objective {bad!r}: .*-x2, -x3 or -x4"):
            parse_objective(bad)
    with pytest.raises(ValueError, match="stress_gain needs small_step"):
        Evaluator("gyro", stress_gain=2.0)
    with pytest.raises(ValueError, match=r"stress_gain must be None or a number in \(1, 8\]"):
        Evaluator("gyro", small_step=0.2, stress_gain=1.0)
    with pytest.raises(ValueError, match=r"loop_gain must be a number in \(0, 8\]"):
        Evaluator("gyro", loop_gain=0)


def test_the_stress_experiment_is_the_small_step_at_twice_the_gain():
    ev = Evaluator("gyro", controller="ideal", small_step=0.2, stress_gain=2.0, beta_shift=3,
                   late_weights=True)
    # the ideal PID is linear in its codes: without derivative (whose filter pole moves with
    # Kd) twice the input gain of (kp, ki, 0) is the code (2 kp, 2 ki, 0), its integrator
    # state twice the code's (unclipped here)
    codes = np.array([(3, 2, 0), (7, 6, 0), (1, 7, 0)])
    err_x, ovs_x = ev.stress.bits(codes)
    err_2, ovs_2 = ev.small.bits(2 * codes)
    assert np.array_equal(err_x, err_2) and np.array_equal(ovs_x, ovs_2)
    # the circuit: the error into the block times 2 (B and D), the states' read-out C, the
    # state limits and the rails unchanged: a loop at rest does not move when it switches
    circ = Evaluator("gyro", small_step=0.2, stress_gain=2.0)
    c1, c2 = circ.small.controllers(codes), circ.stress.controllers(codes)
    assert np.array_equal(c2.D, 2 * c1.D) and np.array_equal(c2.B, 2 * c1.B)
    assert np.array_equal(c2.A, c1.A) and np.array_equal(c2.C, c1.C)
    assert np.array_equal(c2.u_max, c1.u_max) and np.array_equal(c2.x_max, c1.x_max)
    assert np.allclose(c2.equilibrium_state(0.7), c1.equilibrium_state(0.7))
    # the three experiments' fitness add up (saturated), table and fitness() alike
    large = Evaluator("gyro", controller="ideal", beta_shift=3, late_weights=True).table()
    want = np.minimum(large + ev.small.table() + ev.stress.table(), 65535)
    assert np.array_equal(ev.table(), want)
    assert np.array_equal(ev.fitness(codes), want[ev.index(codes)])


def test_the_stress_at_the_input_is_the_stress_at_the_output_off_the_clip():
    """The doubled input gain (B, D x 2, the same states) and a doubled output gain (C, D x 2,
    its states half as large) are one loop under the change of variables z = 2 x: from their
    equilibria the small step's sensor bits are the same while no integrator clips. The input
    form is the one a loop at rest can switch to without a bump."""
    ev = Evaluator("gyro", small_step=0.2, stress_gain=2.0, beta_shift=3, late_weights=True)
    codes = np.array([(4, 7, 5), (6, 6, 6), (12, 3, 7), (2, 9, 1)])
    out = ev.small.controllers(codes)
    out.C, out.D = 2 * out.C, 2 * out.D
    res = ev.stress.channel.step_response(out, loop=ev.stress.loop, store=("v_meas", "e"),
                                          sensor_effects=ev.stress.effects)
    err_o, ovs_o = ev.stress.sensor_bits(res.v_meas, res.e)
    err_i, ovs_i = ev.stress.bits(codes)
    assert np.array_equal(err_o, err_i) and np.array_equal(ovs_o, ovs_i)
    assert err_i.any() and ovs_i.sum() < ovs_i.size       # not a trivially equal pair


def test_the_benchmark_forms_the_stress_fitness():
    spec = importlib.util.spec_from_file_location("bench_objective",
                                                  ROOT / "benchmarks" / "bench_objective.py")
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    ev = Evaluator("gyro", **parse_objective("small-late3-x2"))
    err, ovs = ev.bits(all_codes(4))
    d = {"err": err, "ovs": ovs}
    d["serr"], d["sovs"] = ev.small.bit_table()
    d["x2err"], d["x2ovs"] = bench._stressed(Evaluator("gyro"), 0.2, 2.0).bit_table()
    assert np.array_equal(bench.objective("small-late3-x2", d), ev.table())


def test_a_stress_tune_reports_three_experiments_per_evaluation():
    from tb.studies.tune_report import result_text
    rec = tune("gyro", objective="small-late3-x2", overrides={"particles": 4, "iterations": 2})
    assert rec["objective"]["stress_gain"] == 2.0
    assert rec["objective"]["experiments_per_evaluation"] == 3
    text = result_text(rec)
    assert "+ the same at 2x the input gain (stress)" in text
    assert f"({3 * rec['evaluations']['actual']} plant experiments, 3 each)" in text
