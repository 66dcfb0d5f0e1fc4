# amaranth: UnusedElaboratable=no
"""The mixed-signal bridge's online mode with the core's live experiment (issue 13).

Every online plant experiment is a test step: the core raises ``test_offset``, the bridge
lowers the channel's reference by its test step while the block shows the incumbent codes,
and releases it at ``measure_start``, where the window's sensor bits are computed from the live
loop and loaded into the player. Checked here on the sustained scenario (motor, load) with the
small swarm of ``tests/test_scenarios.py``: the references applied, the guards, the windows,
the codes on the switches, what the chip measured (and that it is not a quiet loop), what the
plant saw, the waves, and the bridge's parameters.
"""

import numpy as np
import pytest
import vcdvcd

from tb.app import scenarios
from tb.bridge.analog_channel import AnalogChannel
from tb.bridge.evaluation import Evaluator
from tb.bridge.mixed_signal import MixedSignalBridge, live_experiment_defaults

SMALL = dict(pso=dict(particles=4, iterations=3, seed=5), window=50)

# the validation tests leave bridges whose cores were never simulated; one pytest-xdist worker
# runs this module (--dist loadgroup, pyproject.toml), so that its module-scoped runs are
# computed once per session, not once per worker
pytestmark = [pytest.mark.filterwarnings("ignore::amaranth.hdl.UnusedElaboratable"),
              pytest.mark.xdist_group("test_bridge_live")]


@pytest.fixture(scope="module")
def live():
    return scenarios.sustained(mode="online", **SMALL)


@pytest.fixture(scope="module")
def plain():
    return scenarios.sustained(mode="online", live_experiment=None, **SMALL)


def test_every_experiment_dips_the_reference_then_measures_from_its_release(live):
    run, b = live.run, live.bridge
    params = b.live_experiment
    assert params == live_experiment_defaults(SMALL["window"], scenarios.DEFAULTS["settle"],
                                              channels=("motor", "thermal", "gyro"))
    assert params == {"guard_ticks": 200, "guard_timeout": 2000, "trip_ticks": 8,
                      "guard_codes": "best", "guard_band": 0.01, "confirm": True,
                      "invalidate_timeouts": True, "small_guard_shift": 0,
                      "channel_guard_shifts": (0, 1, 0)}
    tune, = run.tunes
    motor = b.analog[0]
    # the tuner's experiments, then the confirmation's two (start codes, result)
    assert tune["confirmation"] is not None
    n = tune["evals_actual"] + 2
    assert tune["experiments"] == n
    # the motor's reference: down by the test step, back to the set point, once per experiment,
    # only inside the tune, on no other channel
    assert motor.test_step == pytest.approx(0.5) and motor.set_point == 2.5
    assert motor.rest_band == pytest.approx(0.005)
    assert [(c, v) for _, c, v in run.references] == [(0, 2.0), (0, 2.5)] * n
    ticks = [t for t, _, _ in run.references]
    assert all(tune["start"] < t < tune["end"] for t in ticks) and ticks == sorted(ticks)
    dips, releases = ticks[0::2], ticks[1::2]
    # each guard lasts from the dip to the release, at most guard_timeout ticks
    guards = [r - d for d, r in zip(dips, releases)]
    assert tune["guard_ticks"] == sum(guards)
    assert all(params["guard_ticks"] <= g <= params["guard_timeout"] for g in guards)
    # the P-only start codes keep a steady error outside the rest band under the load: the
    # first guard (theirs) runs to its time-out; the later ones, held by integrating codes,
    # settle
    timed_out = [g == params["guard_timeout"] for g in guards]
    assert timed_out[0] and tune["guard_timeouts"] == sum(timed_out) < n
    assert tune["experiment_timed_out"] == timed_out
    # the windows open at the releases (measure_start), one per experiment
    assert [t for t, _, words in run.stimulus if words is not None] == releases
    # the evaluated codes: each on the switches from its release; in each guard the codes the
    # guard register documents (SwarmPidCore guard_codes="best"), computed here from what the
    # chip measured: the start codes first, then the best answer so far with Ki > 0
    evaluated = [c[4] for c in run.candidates if c[5]]
    assert len(evaluated) == n - 2 and evaluated[0] == tune["init_codes"]
    evaluated += [tune["init_codes"], tune["result_codes"]]
    measured, = live.notes["fitness"]
    assert (measured[-2], measured[-1]) == (tune["confirmation"]["start_fitness"],
                                            tune["confirmation"]["result_fitness"])
    want, best = [], None
    for k, codes in enumerate(evaluated):
        want.append(tune["init_codes"] if k == 0 else best[1] if best else codes)
        if k >= n - 2:
            continue                   # the confirmation's answers do not load the register
        if timed_out[k]:
            best = None
        elif codes[1] > 0 and (best is None or measured[k] < best[0]):
            best = (measured[k], codes)
    assert len(set(want)) > 1
    for k, (d0, r) in enumerate(zip(dips, releases)):
        held = {tuple(d["codes"][0]) for d in run.digital
                if d0 < d["tick"] < r and d["test_offset"] & 1}
        assert held <= {tuple(want[k])}, k
    for r, codes in zip(releases, evaluated):
        at = [d for d in run.digital if d["tick"] == r]
        assert at and at[-1]["codes"][0] == codes and at[-1]["test_offset"] == 0


def test_candidates_are_measured_on_an_excited_loop_not_a_quiet_one(live, plain):
    fits = live.notes["fitness"][0]
    tune = live.run.tunes[0]
    # the P-only start's own guard times out: the tuner hears the worst fitness for it
    assert len(fits) == tune["evals_actual"] + 2 and tune["init_fitness"] == 0xFFFF
    assert min(fits[:-2]) == tune["best_fitness"] > 0
    # the confirmation re-measured start and result; installed only on a strict improvement
    assert tune["improved"] == (fits[-1] < fits[-2])
    assert len(set(fits[1:])) >= 6                     # the candidates are told apart
    assert live.notes["guard_share"][0] == tune["guard_ticks"] / (tune["end"] - tune["start"])
    # without it (the older online mode) the first candidates quiet the loop and all later
    # ones measure a settled loop
    old = plain.notes["fitness"][0]
    assert old[0] > 20 and set(old[3:]) == {0} and plain.run.references == []
    assert plain.run.tunes[0]["guard_ticks"] == 0 and "test_offset" not in plain.run.digital[0]


def test_do_no_harm_in_replica_terms_and_what_the_plant_saw(live):
    tune = live.run.tunes[0]
    ev = Evaluator("motor", window_ticks=SMALL["window"], scenario="load")
    assert tune["improved"] and tune["best_fitness"] < tune["init_fitness"]
    assert ev.lookup(np.array(tune["result_codes"])) <= ev.lookup(np.array(tune["init_codes"]))
    motor = live.bridge.analog[0]
    # the dip (one test step) plus the steady error the P-only codes keep under the load
    assert motor.test_step + motor.band < tune["max_deviation"] < 2 * motor.test_step
    assert tune["comparator_stuck"] is False
    # and after the tune the motor is back at its set point, the block released
    assert abs(motor.v_meas - motor.set_point) < motor.band and motor.v_ref == motor.set_point
    assert live.run.digital[-1]["select"] == [0]


def _multi_step_tune(**stress):
    """The sustained online scenario with the two-step objective (and ``stress``): its run,
    its one tune, the motor's analog channel, and the evaluations the tune answered (the
    tune's and the confirmation's two)."""
    res = scenarios.sustained(mode="online", small_step=0.2, late_weights=True, beta_shift=3,
                              pso=dict(particles=3, iterations=2, seed=5), window=50, **stress)
    tune, = res.run.tunes
    return res, tune, res.bridge.analog[0], tune["evals_actual"] + 2


def test_two_step_live_experiment_is_two_guarded_steps_per_evaluation_answered_with_the_sum():
    """``small_step`` with the live experiment: every evaluation dips to the guard's reference
    twice, released to the set point, then by the small step only; the tuner and the
    confirmation hear the sums of the two windows' counts."""
    res, tune, motor, evaluations = _multi_step_tune()
    sp, d = motor.set_point, motor.test_step
    assert tune["experiments"] == 2 * evaluations
    refs = [(c, round(v, 9)) for _, c, v in res.run.references]
    one = [(0, round(v, 9)) for v in (sp - d, sp, sp - d, sp - d + 0.2 * d, sp)]
    assert refs == one * evaluations
    counts, = res.notes["fitness"]
    assert len(counts) == 2 * evaluations
    sums = [min(a + b, 0xFFFF) for a, b in zip(counts[0::2], counts[1::2])]
    # the windows of a timed-out guard answer the worst: the P-only start codes' first guard
    ticks = [t for t, _, _ in res.run.references]
    large = [r - g for g, r in zip(ticks[0::5], ticks[1::5])]
    small = [r - g for g, r in zip(ticks[2::5], ticks[3::5])]
    assert tune["guard_ticks"] == sum(large) + sum(small)
    # the small steps' guards wait twice the quiet ticks (small_guard_shift 1), the
    # confirmation's (the last two evaluations) four times, in both steps
    live = res.bridge.live_experiment
    assert live["small_guard_shift"] == 1 and res.bridge.core.live_experiment == {
        k: v for k, v in live.items() if k != "guard_band"}
    g = live["guard_ticks"]
    assert min(small[:-2]) >= 2 * g and min(large[:-2]) < 2 * g
    assert min(large[-2:] + small[-2:]) >= 4 * g
    assert tune["init_fitness"] == 0xFFFF and tune["guard_timeouts"] >= 1
    assert tune["best_fitness"] == min(sums[1:-2]) < 0xFFFF
    conf = tune["confirmation"]
    assert (conf["start_fitness"], conf["result_fitness"]) == (sums[-2], sums[-1])
    assert tune["improved"] == (sums[-1] < sums[-2])
    # a small window's counts come from a rise of 0.2 of the step: far fewer error ticks
    assert all(b < a for a, b in zip(counts[2:-4:2], counts[3:-4:2]))


def test_stressed_live_experiment_is_three_guarded_steps_per_evaluation():
    """``stress_gain`` with the live experiment: every evaluation dips to the guard's
    reference three times, released to the set point, then twice by the small step only (the
    third at the stressed gain); the tuner and the confirmation hear the sums of the three
    windows' counts."""
    res, tune, motor, evaluations = _multi_step_tune(stress_gain=2.0)
    sp, d = motor.set_point, motor.test_step
    assert tune["experiments"] == 3 * evaluations
    refs = [(c, round(v, 9)) for _, c, v in res.run.references]
    lo, up = sp - d, sp - d + 0.2 * d
    one = [(0, round(v, 9)) for v in (lo, sp, lo, up, lo, up, sp)]
    assert refs == one * evaluations
    counts, = res.notes["fitness"]
    assert len(counts) == 3 * evaluations
    sums = [min(a + b + c, 0xFFFF) for a, b, c in zip(counts[0::3], counts[1::3],
                                                      counts[2::3])]
    assert len(tune["experiment_timed_out"]) == 3 * evaluations
    timed_out = [any(tune["experiment_timed_out"][3 * k:3 * k + 3])
                 for k in range(evaluations)]
    answers = [0xFFFF if t else f for t, f in zip(timed_out, sums)]
    assert tune["init_fitness"] == answers[0]
    assert tune["best_fitness"] == min(answers[:-2]) < 0xFFFF
    conf = tune["confirmation"]
    assert (conf["start_fitness"], conf["result_fitness"]) == (answers[-2], answers[-1])
    assert tune["improved"] == (answers[-1] < answers[-2])
    # after the tune the stress is off again: the motor holds its set point at gain 1
    assert motor.gain == 1.0 and motor.v_ref == sp


def test_analog_channel_stress_gain_applies_from_the_release_to_the_end():
    ch = AnalogChannel(Evaluator("gyro", window_ticks=50))
    ch.set_codes((8, 8, 2))
    plain = ch.controller
    ch.set_offset(True, 0.2, 2.0)                      # the stressed experiment's guard
    assert ch.gain == 1.0 and ch.controller is plain
    ch.advance(20)
    xc = ch.xc.copy()
    ch.set_offset(False, 0.2, 2.0)                     # released: the stressed window
    assert ch.gain == 2.0 and ch.v_ref == pytest.approx(3.5 - 0.8 * 0.5)
    # the error into the block doubled (B, D); the read-out of the states (C) is not, so the
    # output at e = 0 is what it was: switching the gain on a loop at rest moves nothing
    np.testing.assert_array_equal(ch.controller.B, 2 * plain.B)
    np.testing.assert_array_equal(ch.controller.D, 2 * plain.D)
    np.testing.assert_array_equal(ch.controller.C, plain.C)
    np.testing.assert_array_equal(ch.controller.A, plain.A)
    np.testing.assert_array_equal(ch.xc, xc)           # capacitor voltages kept
    assert (ch.controller.u_min, ch.controller.u_max) == (plain.u_min, plain.u_max)
    ch.set_codes((9, 8, 2))                            # codes change: still stressed
    assert ch.gain == 2.0
    np.testing.assert_array_equal(ch.controller.D, 2 * ch.ev.controllers([(9, 8, 2)]).D)
    ch.set_offset(False, None, None)                   # stress_step low: gain 1 again
    assert ch.gain == 1.0 and ch.v_ref == 3.5
    np.testing.assert_array_equal(ch.controller.D, ch.ev.controllers([(9, 8, 2)]).D)
    # the small experiment without stress never changes the gain
    ch.set_offset(True, 0.2, None)
    ch.set_offset(False, 0.2, None)
    assert ch.gain == 1.0


def test_waves_show_the_dip_on_v_ref_and_the_digital_test_offset(tmp_path):
    from tb.app.demo import run_and_write_scenario
    res = run_and_write_scenario(scenarios.sustained, str(tmp_path), mode="online", **SMALL)
    vcd = vcdvcd.VCDVCD(res.notes["vcd"])
    names = vcd.get_signals()
    v_ref = next(n for n in names if n.endswith("analog.motor.v_ref"))
    values = [float(v) for _, v in vcd[v_ref].tv]
    assert values[0] == 2.5 and 2.0 in values
    assert len(values) == 1 + len(res.run.references)
    offset = next(n for n in names if n.endswith("test_offset"))
    assert {int(v, 2) for _, v in vcd[offset].tv} == {0, 1}
    gtkw = (tmp_path / "sustained.gtkw").read_text()
    assert "test_offset" in gtkw


def test_analog_channel_test_offset():
    ch = AnalogChannel(Evaluator("gyro", window_ticks=50))
    ch.set_codes((8, 8, 2))
    assert (ch.set_point, ch.v_ref, ch.offset) == (3.5, 3.5, False)
    assert ch.test_step == pytest.approx(0.5) and ch.test_direction == 1.0
    assert ch.set_offset(True) and ch.v_ref == pytest.approx(3.0) and not ch.at_rest
    assert not ch.set_offset(True)                     # no change
    vm, e, u, oob = ch.advance(20)
    # the comparator trips on the step, the loop follows it down and settles in the band
    assert oob[0] and not oob[-10:].any() and abs(vm[-1] - 3.0) < ch.band
    assert ch.set_offset(False) and ch.v_ref == 3.5
    err, ovs = ch.window_bits(50, direction=ch.test_direction)
    assert len(err) == len(ovs) == 50 and err[0] == 1 and 0 < err.sum() < 50
    down = AnalogChannel(Evaluator("gyro", window_ticks=50), test_step=-0.25)
    down.set_offset(True)
    assert down.v_ref == 3.75 and down.test_direction == -1.0


def test_analog_channel_rest_band_while_the_offset_is_on():
    ch = AnalogChannel(Evaluator("gyro", window_ticks=50))
    ch.set_codes((8, 8, 2))
    ch.set_rest_band(0.01 * ch.step_size)
    hyst = ch.comparator.hysteresis
    ch.set_offset(True)
    vm, e, u, oob = ch.advance(200)
    dist = np.abs(vm - ch.v_ref)
    clear = np.abs(dist - ch.rest_band) > hyst        # away from the thresholds' hysteresis
    assert clear.sum() > 150
    assert np.array_equal(oob[clear].astype(bool), (dist > ch.rest_band)[clear])
    # out of the rest band long after it is inside the 10 % disturbance band
    assert np.any(oob.astype(bool) & (dist < ch.band - hyst))
    ch.set_offset(False)                               # the disturbance band again
    vm, e, u, oob = ch.advance(200)
    dist = np.abs(vm - ch.v_ref)
    clear = np.abs(dist - ch.band) > hyst
    assert np.array_equal(oob[clear].astype(bool), (dist > ch.band)[clear])
    with pytest.raises(ValueError, match=r"^AnalogChannel rest_band must be > 0 V, not -1.0$"):
        ch.set_rest_band(-1)


def test_bridge_live_experiment_parameters():
    b = MixedSignalBridge(**SMALL)
    # the thermal channel's guards twice as long (channel_guard_shifts), the others' as set
    assert b.live_experiment == {"guard_ticks": 200, "guard_timeout": 2000, "trip_ticks": 8,
                                 "guard_codes": "best", "guard_band": 0.01, "confirm": True,
                                 "invalidate_timeouts": True, "small_guard_shift": 0,
                                 "channel_guard_shifts": (0, 1, 0)}
    # the rest band is the analog side's: the core gets the rest
    core_live = {k: v for k, v in b.live_experiment.items() if k != "guard_band"}
    assert b.core.live_experiment == core_live == b.core_params["live_experiment"]
    assert [b.channel_experiment_ticks(n) for n in range(3)] == [50 + 1 + 2001,
                                                                 50 + 1 + 4001, 50 + 1 + 2001]
    assert b.experiment_ticks == 50 + 1 + 4001
    assert MixedSignalBridge(**b.init_args).live_experiment == b.live_experiment
    assert MixedSignalBridge(channels=("gyro", "motor"), **SMALL).live_experiment[
        "channel_guard_shifts"] == (0, 0)
    b = MixedSignalBridge(live_experiment={"guard_ticks": 4, "guard_codes": "incumbent",
                                           "guard_band": None}, **SMALL)
    assert b.live_experiment == {"guard_ticks": 4, "guard_timeout": 2000, "trip_ticks": 8,
                                 "guard_codes": "incumbent", "guard_band": None,
                                 "confirm": True, "invalidate_timeouts": True,
                                 "small_guard_shift": 0, "channel_guard_shifts": (0, 1, 0)}
    for kwargs in (dict(live_experiment=None), dict(mode="replica")):
        b = MixedSignalBridge(**kwargs, **SMALL)
        assert b.live_experiment is None and b.core.live_experiment is None
        assert "test_offset" not in b.core.signature.members
        assert b.experiment_ticks == 51
    # settle and window only bound the guard from below
    assert live_experiment_defaults(8, 300) == {"guard_ticks": 300, "guard_timeout": 2000,
                                                "trip_ticks": 8, "guard_codes": "best",
                                                "guard_band": 0.01, "confirm": True,
                                                "invalidate_timeouts": True,
                                                "small_guard_shift": 0}
    assert live_experiment_defaults(4000, 16)["guard_timeout"] == 4000
    for band in (0, 1.5, "1%", True):
        with pytest.raises(ValueError, match=r"^MixedSignalBridge live_experiment guard_band "
                                             r"must be None or a fraction of the test step in "
                                             r"\(0, 1\], not "):
            MixedSignalBridge(live_experiment={"guard_band": band}, **SMALL)
    with pytest.raises(ValueError, match=r"^MixedSignalBridge live_experiment needs "
                                         r"mode='online' \(replica candidates never enter the "
                                         r"live loop\), not mode='replica'$"):
        MixedSignalBridge(mode="replica", live_experiment={}, **SMALL)
    with pytest.raises(TypeError, match=r"^MixedSignalBridge live_experiment must be "
                                        r"'default', a dict or None, not 'on'$"):
        MixedSignalBridge(live_experiment="on", **SMALL)
    with pytest.raises(ValueError, match=r"^LiveExperiment guard_timeout must be an integer "
                                         r"in guard_ticks\.\.16777216 \(200\.\.16777216\), "
                                         r"not 10$"):
        MixedSignalBridge(live_experiment={"guard_timeout": 10}, **SMALL)
