"""tb/studies/power_budget.py: the chip's supply power per run, adaptive against fixed bias.

Oracles: the weak-inversion rule in closed form (GBW and slew rate proportional to the bias),
the physical gains of the evaluator (independent of the circuit's code parameters), a VCD
written here with a known number of bit toggles, and budgets of runs built by hand.
"""

import math
from types import SimpleNamespace

import numpy as np
import pytest

from analog_models.opamp import OpAmp
from tb.bridge.evaluation import Evaluator
from tb.studies.power_budget import (BANDWIDTH_MARGIN, BIAS_FLOOR, SLEW_MARGIN, bias_fraction,
                                     budget_lines, core_toggles, pid_stage_needs, run_budget)

OPA = OpAmp()


def test_bias_follows_bandwidth_and_slew_in_proportion():
    # weak inversion: GBW(I) = GBW_q I / I_q, so a tenth of the GBW takes a tenth of the bias
    assert bias_fraction(0.1 * OPA.gbw) == pytest.approx(0.1)
    assert bias_fraction(0.37 * OPA.gbw) == pytest.approx(0.37)
    # the slew rate scales alike; SLEW_MARGIN over the demand
    slope = 0.2 * OPA.slew_rate / SLEW_MARGIN
    assert bias_fraction(0.0, slope) == pytest.approx(0.2)
    assert bias_fraction(0.3 * OPA.gbw, slope) == pytest.approx(0.3)     # the larger need
    assert bias_fraction(1.0) == BIAS_FLOOR and bias_fraction(10 * OPA.gbw) == 1.0


def test_pid_stage_needs_are_the_noise_gains_at_the_stage_pole():
    ev = Evaluator("motor")
    f = 40.0
    f_p = BANDWIDTH_MARGIN * f
    codes = (9, 5, 7)
    need = pid_stage_needs(ev.circuit, codes, f)
    kp, ki, kd = (float(g) for g in ev.gains(np.array(codes)))
    assert need[0] == pytest.approx(f_p * (1 + kp), rel=1e-3)
    gd = ev.circuit.derivative_summer_gain
    assert need[3] == pytest.approx(f_p * (3 + gd))
    # the integrator's noise gain |1 + k_int / (jw)|, k_int = 1 / (Ri' Ci) (the capacitor's
    # rate before the attenuator, so not the evaluator's Ki)
    k_int = float(ev.circuit.code_parameters(codes)["k_int"][0])
    w = 2 * math.pi * f_p
    assert need[1] == pytest.approx(f_p * math.hypot(1, k_int / w))
    # the D stage: 1 at low frequency, 1 + N_d far above its pole
    p = ev.circuit.code_parameters(codes)
    n, tau = float(p["n_hf"][0]), float(p["tau_d"][0])
    assert 1 < need[2] / f_p < 1 + n
    assert pid_stage_needs(ev.circuit, codes, 1e6)[2] / (BANDWIDTH_MARGIN * 1e6) == \
        pytest.approx(1 + n, rel=1e-3)
    assert tau > 0
    # more gain, more bandwidth to keep; no derivative capacitor, noise gain 1
    assert pid_stage_needs(ev.circuit, (15, 5, 7), f)[0] > need[0]
    assert pid_stage_needs(ev.circuit, (9, 5, 0), f)[2] == pytest.approx(f_p)
    assert ki > 0 and kd > 0


VCD = """$timescale 1 ns $end
$scope module bench $end
$scope module top $end
$var wire 1 ! clk $end
$var wire 1 ? other $end
$scope module core $end
$var wire 1 ! clk $end
$var wire 1 " bit $end
$var wire 4 # vec [3:0] $end
$var real 64 $ level $end
$scope module sub $end
$var wire 1 " bit_alias $end
$upscope $end
$upscope $end
$upscope $end
$upscope $end
$enddefinitions $end
#0
0!
0"
b0000 #
r0.5 $
0?
#1
1!
1"
b1111 #
r0.7 $
1?
#2
0!
0"
b1110 #
1?
#3
1!
x"
0?
"""


def test_core_toggles_counts_bits_once_per_signal(tmp_path):
    path = tmp_path / "t.vcd"
    path.write_text(VCD)
    toggles, signals = core_toggles(str(path))
    # bit: 0 -> 1 -> 0 -> x(=0): 2; vec: 0000 -> 1111 (4) -> 1110 (1): 5; the alias, the clock,
    # the real and the signal outside the core are not counted
    assert (toggles, signals) == (7, 2)


def _bridge_and_run(select, codes, ticks=1000):
    evs = [Evaluator(n) for n in ("motor", "thermal", "gyro")]
    bridge = SimpleNamespace(evaluators=evs, core_params={"pid_blocks": 1})
    digital = [{"tick": 0, "select": [0], "codes": [(0, 0, 0)]},
               {"tick": 200, "select": [select], "codes": [codes]},
               {"tick": 600, "select": [0], "codes": [(0, 0, 0)]}]
    run = SimpleNamespace(digital=digital, ticks=ticks, analog=[[], [], []])
    return bridge, run


def test_budget_of_an_idle_block_is_the_floor_and_the_rows_add_up():
    bridge, run = _bridge_and_run(0, (0, 0, 0))
    b = run_budget(bridge, run, [40.0, 0.05, 100.0])
    pid = b["rows"][0]
    uw = OPA.v_dd * OPA.quiescent_current * 1e6
    assert pid["part"] == "PID block op-amps"
    assert pid["fixed_uW"] == pytest.approx(4 * uw)
    assert pid["adaptive_uW"] == pytest.approx(4 * BIAS_FLOOR * uw)
    assert b["total_adaptive_uW"] == pytest.approx(sum(r["adaptive_uW"] for r in b["rows"]))
    assert b["total_fixed_uW"] == pytest.approx(sum(r["fixed_uW"] for r in b["rows"]))
    assert all(r["adaptive_uW"] <= r["fixed_uW"] + 1e-12 for r in b["rows"])
    assert b["core_toggles_per_tick"] is None          # no VCD: clock power only


def test_budget_follows_what_the_served_loop_needs():
    low = run_budget(*_bridge_and_run(0b001, (1, 1, 1)), [40.0, 0.05, 100.0])
    high = run_budget(*_bridge_and_run(0b001, (15, 15, 15)), [40.0, 0.05, 100.0])
    fast = run_budget(*_bridge_and_run(0b001, (15, 15, 15)), [400.0, 0.05, 100.0])
    idle = run_budget(*_bridge_and_run(0, (0, 0, 0)), [40.0, 0.05, 100.0])
    p = [r["rows"][0]["adaptive_uW"] for r in (idle, low, high, fast)]
    assert p[0] <= p[1] < p[2] < p[3], p          # low codes need no more than the floor
    # the thermal channel's 0.05 Hz loop needs nothing above the floor
    thermal = run_budget(*_bridge_and_run(0b010, (15, 15, 15)), [40.0, 0.05, 100.0])
    assert thermal["rows"][0]["adaptive_uW"] == pytest.approx(p[0], rel=0.5)
    lines = budget_lines({"sustained": high, "idle": idle})
    assert lines[0].startswith("power budget, uW adaptive/fixed")
    assert lines[-1].startswith("chip total") and len(lines) == 2 + len(high["rows"]) + 1
