"""The paper's experiments on the mixed-signal bridge (RTL core + analog channels)."""

import numpy as np
import pytest
import vcdvcd

from hdl.pso_tuner import PsoTunerModel
from tb.app import scenarios
from tb.bridge.mixed_signal import MixedSignalBridge
from tb.bridge.evaluation import Evaluator

#: one pytest-xdist worker runs this module (--dist loadgroup, pyproject.toml), so that its
#: module-scoped runs are computed once per session, not once per worker
pytestmark = pytest.mark.xdist_group("test_scenarios")

SMALL = dict(pso=dict(particles=4, iterations=3, seed=5), window=50)


@pytest.fixture(scope="module")
def momentary():
    return scenarios.momentary(**SMALL)


@pytest.fixture(scope="module")
def sustained_replica():
    return scenarios.sustained(mode="replica", **SMALL)


@pytest.fixture(scope="module")
def sustained_online():
    return scenarios.sustained(mode="online", **SMALL)


def test_momentary_pulse_is_handled_by_the_pid_and_the_tuner_is_not_called(momentary):
    notes, te = momentary.notes, momentary.te
    assert notes["tuner_called"] is False
    assert momentary.run.tunes == []
    # the block was connected when the pulse began and let go after it ended, before t_o
    # (within 5 ticks on the plain core; the chip's 2-flop synchroniser and select flip-flop
    # add 3)
    assert 6 * te <= notes["served_from"] <= 6 * te + 5 + 3
    assert 8 * te < notes["released_at"] < notes["served_from"] + momentary.bridge.t_o_ticks
    assert all(d["state"][0] in ("IDLE", "ACTIVE") for d in momentary.run.digital)
    assert momentary.run.digital[-1]["select"] == [0]


def test_sustained_disturbance_is_tuned_and_the_error_converges(sustained_online):
    res = sustained_online
    run, te = res.run, res.te
    assert len(run.tunes) >= 1
    tune = run.tunes[0]
    assert tune["channel"] == 0 and tune["init_codes"] == scenarios.SLUGGISH
    # the control box queued the channel only after t_o of PID time
    assert tune["start"] >= 2 * te + res.bridge.t_o_ticks
    assert tune["improved"] and tune["best_fitness"] < tune["init_fitness"]
    final = run.digital[-1]
    assert final["store"][0] == tune["result_codes"]
    # with the new codes the motor is back inside the comparator band and the block released
    motor = res.bridge.analog[0]
    assert abs(motor.v_meas - motor.v_ref) < motor.band
    assert final["select"] == [0] and final["out_of_band"] & 1 == 0


def _assert_tune_is_the_models(res, ev):
    """The bridge's first replica tune requested exactly the candidates of the tuner model run
    on ``ev``'s table, with its fitness figures; returns ``(tune, the model's result)``."""
    tune = res.run.tunes[0]
    model = PsoTunerModel(gain_bits=4, channels=3, **res.bridge.pso_params)
    want = model.run(lambda c: int(ev.lookup(c)), scenarios.SLUGGISH)
    got = [c[4] for c in res.run.candidates if c[1] == 0 and c[5]]
    assert got == list(want.requests)
    assert tune["best_fitness"] == want.fitness and tune["init_fitness"] == want.init_fitness
    return tune, want


def test_replica_tune_is_bit_exact_with_the_tuner_model_on_the_replica_table(
        sustained_replica):
    tune, want = _assert_tune_is_the_models(
        sustained_replica, Evaluator("motor", window_ticks=SMALL["window"], scenario="load"))
    assert tune["result_codes"] == want.codes
    assert tune["evals_actual"] == want.evals_actual


@pytest.mark.parametrize("small_step", [None, 0.2])
def test_a_weighted_accumulator_tunes_on_the_weighted_replica_table(small_step):
    """The core's late weights and error shift (issue 20) through the bridge, with and
    without its second (small-step) experiment: the tune is the tuner model's on the
    Evaluator's table of the same objective, and the scenario's per-experiment counts (from
    the bits the bridge played) are the chip's own."""
    res = scenarios.sustained(mode="replica", late_weights=True, beta_shift=3,
                              small_step=small_step, **SMALL)
    ev = Evaluator("motor", window_ticks=SMALL["window"], scenario="load", late_weights=True,
                   beta_shift=3, small_step=small_step)
    tune, want = _assert_tune_is_the_models(res, ev)
    plain = Evaluator("motor", window_ticks=SMALL["window"], scenario="load")
    assert want.init_fitness != int(plain.lookup(np.array(scenarios.SLUGGISH)))
    counts = res.notes["fitness"][0]
    if small_step is not None:
        # two experiments per evaluation: the large and the small step's windows, in turn
        assert len(counts) == 2 * tune["evals_actual"]
        counts = [a + b for a, b in zip(counts[::2], counts[1::2])]
    assert counts[0] == tune["init_fitness"]
    assert min(counts) == tune["best_fitness"]


PLAIN = dict(input_sync=0, switch_regs=False)
_plain_runs = {}


def _online_plain():
    """The sustained online scenario on the plain core (once per worker)."""
    if "online" not in _plain_runs:
        _plain_runs["online"] = scenarios.sustained(mode="online", **PLAIN, **SMALL)
    return _plain_runs["online"]


@pytest.mark.parametrize("option", [pytest.param(PLAIN, marks=pytest.mark.slow), {}],
                         ids=["plain", "chip"])
def test_a_stressed_core_tunes_on_the_three_experiment_replica_table(option):
    """The stressed core (issue 20's ``small-late3-x2``: large step, small step, small step at
    twice the PID's input gain) through the bridge, plain and with the synchronisers and
    registered switches (whose small_step/stress_step come a clock late, so the bridge knows
    each window by its order): the tune is the tuner model's on the Evaluator's table of the
    three experiments, and the per-experiment counts the bridge played add up to its answers,
    the third being the stress table's."""
    obj = dict(late_weights=True, beta_shift=3, small_step=0.2, stress_gain=2.0)
    res = scenarios.sustained(mode="replica", **obj, **option, **SMALL)
    ev = Evaluator("motor", window_ticks=SMALL["window"], scenario="load", **obj)
    tune, want = _assert_tune_is_the_models(res, ev)
    counts = res.notes["fitness"][0]
    assert len(counts) == 3 * tune["evals_actual"]
    assert counts[2] == int(ev.stress.lookup(np.array(scenarios.SLUGGISH)))
    sums = [a + b + c for a, b, c in zip(counts[::3], counts[1::3], counts[2::3])]
    assert sums[0] == tune["init_fitness"] and min(sums) == tune["best_fitness"]


def test_bridge_stress_gain_needs_a_small_step():
    with pytest.raises(ValueError) as info:
        MixedSignalBridge(mode="replica", stress_gain=2.0)
    assert str(info.value) == ("MixedSignalBridge stress_gain needs small_step (the stress "
                               "experiment is the small step at the stressed gain)")


@pytest.mark.parametrize("small_step", [None, 0.2])
@pytest.mark.parametrize("option, start_delay, answer_delay", [
    (dict(PLAIN, input_sync=2), 2, 2), (dict(PLAIN, switch_regs=True), 0, 1),
    # the class defaults, the chip: both
    ({}, 2, 3)], ids=["input_sync", "switch_regs", "chip"])
def test_latency_options_leave_the_replica_tune_the_tuner_models(option, start_delay,
                                                                 answer_delay, small_step):
    """Issue 14's latencies: 2-flop synchronisers on the comparator inputs, and registered
    switch controls (the banks take every code a tick later, and the bridge's bit player
    starts a tick later). The accumulator's window takes the same delay, so the replica tune
    is still the tuner model's on the Evaluator's table, candidate for candidate, with the
    same measurements; the synchronised control box sees the load 2 ticks late (the
    registered switches are not in the control path), and each answer comes that many ticks
    later. The base is the plain core."""
    res = scenarios.sustained(mode="replica", small_step=small_step, **option, **SMALL)
    base = scenarios.sustained(mode="replica", small_step=small_step, **PLAIN, **SMALL)
    tune, want = _assert_tune_is_the_models(
        res, Evaluator("motor", window_ticks=SMALL["window"], scenario="load",
                       small_step=small_step))
    tune0 = base.run.tunes[0]
    assert tune["result_codes"] == want.codes
    assert res.notes["fitness"] == base.notes["fitness"]
    assert tune["start"] == tune0["start"] + start_delay
    experiments = len(res.notes["fitness"][0])
    assert tune["end"] - tune["start"] == \
        tune0["end"] - tune0["start"] + answer_delay * experiments


@pytest.mark.parametrize("switch_regs", [False, True])
def test_synchronised_core_runs_the_live_experiment(switch_regs, sustained_online):
    """The live experiment with 2-flop synchronisers (and with registered switch controls, as
    ``swarmpid verilog`` generates the core): its guards see the comparator 2 ticks late and
    the banks take every code a tick later, yet every window is measured as on the plain core
    (same counts, experiment for experiment: the guards end near rest either way), so the tune
    installs the same codes, better than the start by the replica metric, and the motor ends
    back inside its band. (With the registered switches the bridge once ran each window at
    its strobe, a clock before the banks and the reference were released: every window was
    measured on the guard's codes at the guard's reference, all counts 0.)"""
    # sustained_online is the class default (the chip: both options), beside the plain core
    res = sustained_online if switch_regs else \
        scenarios.sustained(mode="online", input_sync=2, switch_regs=False, **SMALL)
    plain = _online_plain()
    assert (sustained_online.bridge.core.input_sync, sustained_online.bridge.core.switch_regs) \
        == (2, True)
    tune, base = res.run.tunes[0], plain.run.tunes[0]
    ev = Evaluator("motor", window_ticks=SMALL["window"], scenario="load")
    assert tune["init_codes"] == scenarios.SLUGGISH and not tune["comparator_stuck"]
    assert res.notes["fitness"] == plain.notes["fitness"]
    assert min(res.notes["fitness"][0]) > 0
    assert (tune["result_codes"], tune["improved"]) == (base["result_codes"], base["improved"])
    start = int(ev.lookup(np.array(scenarios.SLUGGISH)))
    assert tune["improved"] and int(ev.lookup(np.array(tune["result_codes"]))) < start
    motor = res.bridge.analog[0]
    assert abs(motor.v_meas - motor.v_ref) < motor.band


def test_online_candidates_run_in_the_live_loop(sustained_online):
    # online: each window continues from the live state, so the candidates' windows are
    # consecutive stretches of the motor's recorded trajectory during the tune
    res = sustained_online
    tune = res.run.tunes[0]
    ticks = np.array([s[0] for s in res.run.analog[0]])
    inside = ticks[(ticks > tune["start"]) & (ticks < tune["end"])]
    assert len(inside) >= tune["evals_actual"] * SMALL["window"]


def test_contention_serves_every_channel_in_round_robin_order():
    res = scenarios.contention(**SMALL)
    assert res.notes["order"] == ["motor", "thermal", "gyro"]
    waits = res.notes["waiting_ticks"]
    # (< 5 ticks on the plain core; +3 ticks: the synchroniser and the select flip-flop)
    assert waits["motor"] < 5 + 3
    assert 0 < waits["thermal"] < waits["gyro"]
    # one PID block: its select is never on two channels
    assert all(bin(d["select"][0]).count("1") <= 1 for d in res.run.digital)


def test_demo_vcd_holds_digital_and_real_valued_analog_nets(tmp_path):
    from tb.app.demo import run_and_write_scenario
    res = run_and_write_scenario(scenarios.momentary, str(tmp_path), **SMALL)
    path = res.notes["vcd"]
    vcd = vcdvcd.VCDVCD(path)
    names = vcd.get_signals()
    assert any(n.endswith("v_meas") and "motor" in n for n in names)
    motor = next(n for n in names if n.endswith("motor.v_meas"))
    values = [float(v) for _, v in vcd[motor].tv]
    assert len(values) > 10
    assert min(values) < res.bridge.analog[0].v_ref - res.bridge.analog[0].band  # the pulse
    assert any("select" in n for n in names)           # and the digital side
    assert (tmp_path / "momentary.gtkw").exists()
