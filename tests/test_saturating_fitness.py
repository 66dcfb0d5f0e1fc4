"""The fitness loop on the stage-saturating circuit model (issue 15 item 1).

``Evaluator(controller="saturating")`` runs :class:`ClosedLoop` with a
:class:`CircuitController`: the op-amp PID circuit time-stepped with each stage on its rails
(:class:`PidSimulator`). Oracles: an independent sample-by-sample loop written here (the
plant's own ZOH matrices and the simulator stepped one candidate at a time), the linear model
where no stage reaches a rail, rest staying rest, and SPICE (``tests/test_spice.py``).
"""

import numpy as np
import pytest

from analog_models.circuit_controller import CircuitController
from analog_models.closed_loop import BatchedController, ClosedLoop
from analog_models.pid_circuit import PidCircuit
from tb.bridge.evaluation import Evaluator, channel_preset, circuit_for
from tb.studies.fitness_modes import make_evaluator
from tb.studies.live_loop import LiveLoopExperiment
from tests.cli_server import run_cli

ROOT = __import__("pathlib").Path(__file__).resolve().parents[1]


def _scalar_loop(ch, circuit, codes):
    """``v_meas`` of the step experiment, one candidate, in plain Python per sample."""
    plant = ch.plant
    md = plant.discretise(ch.dt)
    op = plant.operating_point(output=ch.v_initial)
    u0 = float(ch.actuator.inverse(op.actuator))
    # the integrator holds u0 (offsets zero in the presets: u = v_ci at rest)
    assert not np.any(circuit.offsets)
    sim = circuit.simulator(codes, ch.dt, state=circuit.initial_state(codes, v_ci=u0))
    w = plant.nominal_disturbance()
    x = md.lift(op.x, op.p)
    out = []
    for _ in range(ch.n_steps):
        v = float(plant.output_map(np.float64(md.Cd @ x + md.Fd @ w + md.y0)))
        u = float(sim.step(ch.v_final - v)[0])
        x = md.Ad @ x + md.Bd * float(plant.input_map(float(ch.actuator.apply(u)))) \
            + md.Ed @ w + md.gd
        out.append(v)
    return np.array(out)


@pytest.mark.parametrize("name, codes", [("motor", (15, 15, 15)), ("motor", (6, 5, 9)),
                                         ("gyro", (9, 7, 9)), ("gyro", (15, 0, 15))])
def test_batched_loop_equals_a_sample_by_sample_loop(name, codes):
    ev = Evaluator(name, controller="saturating")
    batch = [codes, (1, 1, 1), (8, 3, 12)]
    v = ev.step_response(np.array(batch)).v_meas
    ref = _scalar_loop(ev.channel, ev.circuit, np.array(codes))
    np.testing.assert_allclose(v[0], ref, rtol=0, atol=1e-12)


def test_stage_saturation_moves_the_motor_top_code_towards_spice():
    # SPICE 6.22 % (README's table, ngspice-checked in tests/test_spice.py); the linear model
    # 5.44 %: the P stage on its rail for 10-15 ms of the step is what it leaves out
    lin = Evaluator("motor").metrics((15, 15, 15))["overshoot"]
    sat = Evaluator("motor", controller="saturating").metrics((15, 15, 15))["overshoot"]
    assert lin == pytest.approx(5.44, abs=0.05)
    assert sat == pytest.approx(6.38, abs=0.05)
    assert abs(sat - 6.22) <= 0.3 < abs(lin - 6.22)


def test_without_stage_rails_it_is_the_linear_model():
    # the thermal channel's step is 0.34 V: its P and D stages stay inside the rails; the
    # summer rails (full heater) in both models alike, so the loops agree to rounding but
    # where the integrator stage itself rails (Kp code 0, fast Ki: soft wind-up against the
    # linear model's hard clamp, 0.26 uV at (0, 15, 8))
    lin, sat = Evaluator("thermal"), Evaluator("thermal", controller="saturating")
    codes = np.random.default_rng(5).integers(0, 16, (48, 3))
    d = np.max(np.abs(lin.step_response(codes).v_meas - sat.step_response(codes).v_meas),
               axis=1)
    assert np.sum(d < 1e-11) >= 46 and np.max(d) < 1e-6
    np.testing.assert_array_equal(np.stack(lin.counts(codes)), np.stack(sat.counts(codes)))


@pytest.mark.parametrize("name", ["motor", "thermal", "gyro"])
def test_rest_stays_at_rest(name):
    # equilibrium_state holds the actuator value: no step, no motion
    ev = Evaluator(name, controller="saturating")
    ch = ev.channel
    codes = np.array([(0, 0, 0), (15, 15, 15), (4, 9, 2)])
    res = ev.loop.step(ev.controllers(codes), ch.v_initial, ch.n_steps, v_initial=ch.v_initial)
    assert np.max(np.abs(res.v_meas - ch.v_initial)) < 1e-9


def test_stress_gain_scales_the_error_in_front_of_the_block():
    # the stress experiment's evaluator gains the error like the linear one: equal where no
    # stage rails (thermal), and a CircuitController with that input gain
    ev = Evaluator("thermal", controller="saturating", small_step=0.3, stress_gain=2.0)
    lin = Evaluator("thermal", small_step=0.3, stress_gain=2.0)
    ctrl = ev.stress.controllers(np.array([(5, 6, 4)]))
    assert isinstance(ctrl, CircuitController) and ctrl.input_gain == 2.0
    codes = np.array([(5, 6, 4), (2, 6, 2), (12, 3, 9)])
    np.testing.assert_array_equal(ev.fitness(codes), lin.fitness(codes))


def test_slew_clamp_skipped_only_where_it_cannot_bind():
    c = circuit_for(channel_preset("motor"))
    codes = np.array([(15, 15, 15), (3, 1, 7)])
    e = np.concatenate([np.full(40, 2.0), np.full(40, -3.0), np.zeros(40)])
    fast = c.simulator(codes, 1e-4)
    assert not fast._slew_binds            # 0.16 V/us x 100 us: further than rail to rail
    slow = c.simulator(codes, 1e-4)
    slow._slew_binds = True                # the clamps run, and change nothing
    a, b = fast.run(e), slow.run(e)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x, y)
    assert c.simulator(codes, 1e-6)._slew_binds


def test_saturating_table_differs_only_where_stages_rail():
    # motor: the optimum and the 2nd-best codes keep their fitness; the top codes change
    lin, sat = Evaluator("motor"), Evaluator("motor", controller="saturating")
    codes = np.array([(6, 6, 6), (7, 6, 7), (15, 15, 15), (15, 0, 15)])
    f_lin, f_sat = lin.fitness(codes), sat.fitness(codes)
    assert list(f_lin[:2]) == list(f_sat[:2]) == [13, 13]
    assert f_lin[2] != f_sat[2]


def test_controller_validation_messages():
    c = PidCircuit.design_for_ranges(10.0, 100.0, 0.01, 4)
    with pytest.raises(TypeError, match=r"^CircuitController circuit must be a PidCircuit, "
                                        r"not 'motor'$"):
        CircuitController("motor", (1, 1, 1))
    with pytest.raises(ValueError, match=r"^CircuitController input_gain must be a number in "
                                         r"\(0, 8\], not 0$"):
        CircuitController(c, (1, 1, 1), input_gain=0)
    with pytest.raises(ValueError, match=r"^controller must be 'circuit', 'saturating' or "
                                         r"'ideal', not 'spice'$"):
        Evaluator("motor", controller="spice")
    loop = channel_preset("motor").closed_loop()
    with pytest.raises(TypeError, match=r"^ClosedLoop controller must be a BatchedController "
                                        r"or a CircuitController, not 3$"):
        loop.simulate(3, 2.5, 10)


def test_take_and_equilibrium_shapes():
    c = PidCircuit.design_for_ranges(10.0, 100.0, 0.01, 4)
    ctrl = CircuitController(c, [(1, 2, 3), (4, 5, 6), (7, 8, 9)], input_gain=3)
    sub = ctrl.take([2, 0])
    assert sub.batch == 2 and sub.input_gain == 3.0
    assert sub.codes.tolist() == [[7, 8, 9], [1, 2, 3]]
    x = ctrl.equilibrium_state(0.7)
    assert x.shape == (3, 2) and np.allclose(x[:, 0], 0.7)
    # beyond the integrator stage's rails the capacitor stops at them
    lo, hi = c.rails
    assert np.allclose(ctrl.equilibrium_state(100.0)[:, 0], -lo)
    assert isinstance(BatchedController.from_state_space(c.state_space((1, 1, 1)), c.rails),
                      BatchedController)


def test_tune_cli_saturating(tmp_path):
    proc = run_cli(["tune", "--plant", "motor", "--controller", "saturating", "--exhaustive",
                    "--seed", "3", "--json", "--quiet"], ROOT)
    assert proc.returncode == 0, proc.stderr
    import json
    rec = json.loads(proc.stdout)
    assert rec["controller"] == "saturating"
    # scored on the saturating table: its own exhaustive optimum
    assert rec["exhaustive"]["fitness"] <= rec["replica_fitness"]
    for args, msg in (
            (["--mode", "online-square"], "controller 'saturating' needs --mode replica or "
                                          "online (the square-wave loop steps the linear "
                                          "controller)"),
            (["--evaluate", "6,6,6"], "--controller saturating does not apply to --evaluate "
                                      "(its linear check needs the linear model)")):
        proc = run_cli(["tune", "--plant", "motor", "--controller", "saturating", *args], ROOT)
        assert proc.returncode == 2
        assert proc.stderr.strip().splitlines() == [f"swarmpid tune: error: {msg}"]
        assert proc.stdout == ""


@pytest.mark.parametrize("name", ["motor", "thermal", "gyro"])
def test_live_scalar_stepper_steps_the_circuit_as_the_exact_one(name):
    """The live loop's scalar stepper runs PidSimulator's step on floats: the same guards and
    counts as ``ClosedLoop.simulate`` with the CircuitController, voltages to rounding, over
    codes that rail the P and D stages (15, 15, 15), (15, 0, 15) and the two-step objective's
    stressed experiment (input gain 2)."""
    ev = make_evaluator(name, controller="saturating", objective="small-late3-x2")
    codes = [(15, 15, 15), (6, 6, 6), (2, 9, 14), (15, 0, 15), (0, 0, 0)]
    runs = {}
    for stepper in ("scalar", "exact"):
        live = LiveLoopExperiment(ev, stepper=stepper)
        assert live.stepper == stepper
        for c in codes:
            live(c)
        runs[stepper] = live.records
    assert len(runs["scalar"]) == len(codes)
    for a, b in zip(runs["scalar"], runs["exact"]):
        for key in ("fitness", "count", "guard_ticks", "timed_out", "stuck", "guard_codes"):
            assert a[key] == b[key], key
        assert a["max_deviation"] == pytest.approx(b["max_deviation"], abs=1e-12)
        assert a["start_error"] == pytest.approx(b["start_error"], abs=1e-12)
    # the saturating loop is not the linear one at the top code (else this test shows nothing;
    # on the thermal channel no stage reaches a rail, test_without_stage_rails_...)
    if name == "thermal":
        return
    lin = LiveLoopExperiment(make_evaluator(name, objective="small-late3-x2"))
    lin((15, 15, 15))
    assert lin.records[0]["max_deviation"] != pytest.approx(runs["exact"][0]["max_deviation"],
                                                            abs=1e-9)


@pytest.mark.parametrize("name", ["motor", "gyro"])
def test_live_scalar_stepper_keeps_offsets_and_bias_currents(name):
    """With every stage's offset and the OPA333's maximum bias current (200 pA) the scalar
    stepper is still the exact one, and the currents move the measurements (not vacuous)."""
    runs = {}
    codes = [(15, 15, 15), (6, 6, 6), (3, 1, 9)]
    for stepper, ib in (("scalar", 200e-12), ("exact", 200e-12), ("exact", 0.0)):
        ev = make_evaluator(name, controller="saturating")
        ev.circuit = circuit_for(ev.channel, offsets=[10e-6, -10e-6, 5e-6, 10e-6],
                                 bias_currents=[ib] * 4)
        live = LiveLoopExperiment(ev, stepper=stepper)
        for c in codes:
            live(c)
        runs[stepper, ib] = live.records
    for a, b in zip(runs["scalar", 200e-12], runs["exact", 200e-12]):
        for key in ("fitness", "count", "guard_ticks", "timed_out", "stuck", "guard_codes"):
            assert a[key] == b[key], key
        assert a["max_deviation"] == pytest.approx(b["max_deviation"], abs=1e-12)
        assert a["start_error"] == pytest.approx(b["start_error"], abs=1e-12)
    moved = [abs(a["start_error"] - b["start_error"])
             for a, b in zip(runs["exact", 200e-12], runs["exact", 0.0])]
    assert max(moved) > 1e-4


def test_live_scalar_stepper_falls_back_where_slew_binds():
    ev = Evaluator("motor", controller="saturating")
    assert LiveLoopExperiment(ev).stepper == "scalar"
    lo, hi = ev.circuit.rails
    # an op-amp that slews less than rail to rail in one sample: its outputs are states
    ev.circuit.opamp.slew_rate = 0.5 * (hi - lo) / ev.loop.dt
    assert LiveLoopExperiment(ev).stepper == "exact"


@pytest.mark.parametrize("name, codes", [("motor", (15, 15, 15)), ("gyro", (15, 0, 15)),
                                         ("thermal", (6, 6, 6))])
def test_bridge_channel_steps_the_circuit_as_closed_loop_simulate(name, codes):
    """The bridge's live channel with the saturating model: its fast path (ScalarLoop) and
    ``ClosedLoop.simulate`` give the same samples to rounding through a connect, the test
    offset, the stressed small step, a code change and a disconnect."""
    from tb.bridge.analog_channel import AnalogChannel
    runs = []
    for fast in (True, False):
        ch = AnalogChannel(Evaluator(name, window_ticks=50, controller="saturating"), fast=fast)
        ch.set_codes(codes)
        assert isinstance(ch.controller, CircuitController)
        ch.set_offset(True)
        parts = [ch.advance(30)[0]]
        ch.set_offset(False, 0.3, 2.0)
        assert ch.controller.input_gain == 2.0
        parts.append(ch.advance(40)[0])
        ch.set_codes((3, 4, 5))
        parts.append(ch.advance(20)[0])
        ch.set_codes(None)
        parts.append(ch.advance(10)[0])
        runs.append(np.concatenate(parts))
    np.testing.assert_allclose(runs[0], runs[1], rtol=0, atol=1e-12)
    # the test step moves the loop (the comparison is not of two constant traces)
    assert np.ptp(runs[0]) > 0.1 * abs(ch.channel.v_final - ch.channel.v_initial)


def test_bridge_controller_option():
    from tb.bridge.mixed_signal import MixedSignalBridge
    b = MixedSignalBridge(controller="saturating", pso=dict(particles=4, iterations=3),
                          window=50)
    assert [ev.controller for ev in b.evaluators] == ["saturating"] * 3
    assert MixedSignalBridge(**b.init_args).controller == "saturating"
    with pytest.raises(ValueError, match=r"^MixedSignalBridge controller must be 'circuit' or "
                                         r"'saturating', not 'ideal'$"):
        MixedSignalBridge(controller="ideal")
