"""The fitness experiment on parts a chip has (``Evaluator(parts="chip")``,
:func:`tb.bridge.evaluation.chip_circuit_for`): every preset channel buildable, the node
currents of the design in the saturating model, and the command line."""

import json

import numpy as np
import pytest

from analog_models.switched_capacitor_resistor import SWITCH_LEAKAGE
from tb.bridge.evaluation import Evaluator, channel_preset, chip_circuit_for, circuit_for
from tb.studies.plants import parse_plant
from tests.cli_server import ROOT, run_cli


@pytest.mark.parametrize("name, switched", [("motor", set()), ("gyro", set()),
                                            ("thermal", {"ri_unit", "rd", "rs"})])
def test_every_preset_channel_is_buildable_with_the_same_top_gains(name, switched):
    ch = channel_preset(name)
    chip, model = chip_circuit_for(ch), circuit_for(ch)
    assert chip.realism_problems() == [] and model.realism_problems() != []
    assert set(chip.switched_capacitors) == switched
    for a, b in zip(chip.gain_max, model.gain_max):
        assert a == pytest.approx(b, rel=1e-9)
    # poly parts everywhere but the switched capacitors
    for k in ("r1", "r2_unit", "ri_unit", "rd", "rs", "r_sum"):
        assert chip.components()[k] <= 10e6 or k in switched
    # the integrator node: one junction leakage per Ri cell, plus injection where switched
    m = chip.max_code
    if switched:
        assert chip.node_currents[1] > m * SWITCH_LEAKAGE
    else:
        assert chip.node_currents[1] == pytest.approx(m * SWITCH_LEAKAGE)


def test_a_range_no_chip_can_build_is_refused_with_the_reason():
    ch = parse_plant("tf:1;1000,1", kd_max=2000.0)
    with pytest.raises(ValueError) as info:
        chip_circuit_for(ch)
    msg = str(info.value)
    assert msg.startswith("no buildable PID circuit for tf:1;1000,1: poly: ")
    assert "| switched capacitors: " in msg and "\n" not in msg


def test_evaluator_parts_validation():
    with pytest.raises(ValueError, match=r"^parts must be 'model' or 'chip', not 'asic'$"):
        Evaluator("motor", parts="asic")
    with pytest.raises(ValueError, match=r"^parts 'chip' needs a circuit controller"):
        Evaluator("motor", parts="chip", controller="ideal")


def test_the_small_and_stress_experiments_run_on_the_same_parts():
    ev = Evaluator("thermal", controller="saturating", parts="chip", small_step=0.2,
                   stress_gain=2.0)
    for part in (ev.small, ev.stress):
        assert part.parts == "chip" and part.circuit.switched_capacitors
        assert part.circuit.components() == ev.circuit.components()


def test_node_currents_act_in_the_saturating_model_only():
    # the thermal chip design's 0.77 pA at the integrator: the saturating loop settles off the
    # set point by I / (Ki Ci) (4.25 mV at (2, 6, 2)); the linear model has no such input
    sat = Evaluator("thermal", controller="saturating", parts="chip")
    lin = Evaluator("thermal", parts="chip")
    codes = np.array([(2, 6, 2)])
    e_sat = sat.channel.v_final - sat.step_response(codes).v_meas[0, -1]
    e_lin = lin.channel.v_final - lin.step_response(codes).v_meas[0, -1]
    c = sat.circuit
    want = c.node_currents[1] / (c.gains((2, 6, 2)).ki[0] * c.ci)
    assert abs(e_lin) < 0.1 * want
    # the window ends before the loop is fully at rest: most of the way there
    assert 0.6 * want < e_sat < 1.05 * want


def test_tune_cli_takes_chip_parts_and_records_them():
    proc = run_cli(["tune", "--plant", "gyro", "--parts", "chip", "--controller", "saturating",
                    "--json", "--quiet"], ROOT)
    assert proc.returncode == 0, proc.stderr
    rec = json.loads(proc.stdout)
    assert rec["parts"] == "chip" and rec["controller"] == "saturating"
    proc = run_cli(["tune", "--plant", "gyro", "--parts", "chip", "--evaluate", "5,7,5"], ROOT)
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines() == [
        "swarmpid tune: error: --parts chip does not apply to --evaluate (its linear check is "
        "of the fitness model's design)"]


def test_bridge_parts_option_and_a_live_channel_on_the_thermal_chip():
    from tb.bridge.analog_channel import AnalogChannel
    from tb.bridge.mixed_signal import MixedSignalBridge
    b = MixedSignalBridge(parts="chip", controller="saturating",
                          pso=dict(particles=4, iterations=3), window=50)
    assert [ev.parts for ev in b.evaluators] == ["chip"] * 3
    assert MixedSignalBridge(**b.init_args).parts == "chip"
    with pytest.raises(ValueError, match=r"^MixedSignalBridge parts must be 'model' or "
                                         r"'chip', not 'asic'$"):
        MixedSignalBridge(parts="asic")
    # the live channel's fast path (ScalarLoop) carries the switched capacitors' node
    # currents exactly as ClosedLoop.simulate does
    runs = []
    for fast in (True, False):
        ch = AnalogChannel(Evaluator("thermal", window_ticks=50, controller="saturating",
                                     parts="chip"), fast=fast)
        ch.set_codes((5, 6, 4))
        ch.set_offset(True)
        parts = [ch.advance(40)[0]]
        ch.set_offset(False)
        parts.append(ch.advance(40)[0])
        runs.append(np.concatenate(parts))
    np.testing.assert_allclose(runs[0], runs[1], rtol=0, atol=1e-12)


@pytest.mark.parametrize("bits", [5, 7, 8])
def test_wider_banks_of_the_thermal_chip_have_a_junction_per_cell(bits):
    # an 8-bit Ri bank has 255 cells on the integrator's node
    c = chip_circuit_for(channel_preset("thermal"), bits)
    assert c.realism_problems() == []
    assert c.switched_capacitors["ri_unit"].switches == (1 << bits) - 1


def test_sweep_runs_on_chip_parts_and_names_the_widths_they_cannot_build():
    from tb.studies.sweep import SweepConfig
    from tb.studies.sweep_tasks import cached_evaluator, model_key, realisable
    cfg = SweepConfig(studies=("bits",), plants=("thermal",), bits=(3, 4), parts="chip",
                      controller="saturating")
    assert cfg.model == model_key("saturating", "chip") == "saturating+chip"
    assert SweepConfig(studies=("bits",)).model == "circuit"
    ev = cached_evaluator("thermal", 4, cfg.model)
    assert (ev.parts, ev.controller) == ("chip", "saturating")
    assert ev.circuit.switched_capacitors
    assert realisable("thermal", 4, cfg.model) is None
    assert realisable("thermal", 3, cfg.model).startswith("no buildable PID circuit for thermal")
    for kwargs, msg in (({"parts": "asic"}, "sweep parts must be 'model' or 'chip', not 'asic'"),
                        ({"parts": "chip", "controller": "ideal"},
                         "sweep parts 'chip' needs the circuit or saturating controller")):
        with pytest.raises(ValueError) as info:
            SweepConfig(studies=("bits",), **kwargs)
        assert str(info.value) == msg
