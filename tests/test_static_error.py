"""tb/studies/static_error.py: the steady-state error an integrator's offset and bias current
leave, against the stage-saturating circuit model in a closed loop run to rest (an independent
simulation of the same physics: PidSimulator's offsets and bias currents in every stage)."""

import numpy as np
import pytest

from analog_models.circuit_controller import CircuitController
from tb.bridge.evaluation import channel_preset
from tb.studies.static_error import (OFFSET_MAX, chip_design, chip_node_current, chip_rows,
                                     design, static_error, static_error_rows)


def _error_at_rest(ch, circuit, codes):
    """The error the saturating circuit leaves in the channel's loop started at the set point
    and run 16 windows (its mean over the last tenth of a window)."""
    loop = ch.closed_loop()
    res = loop.simulate(CircuitController(circuit, codes), ch.v_final, 16 * ch.n_steps,
                        x0=loop.plant.operating_point(output=ch.v_final).x[None, :],
                        store=("e",))
    return float(np.mean(res.e[0, -ch.n_steps // 10:]))


@pytest.mark.parametrize("name, r_max, vos_i", [("gyro", 10e9, 2e-3), ("motor", 10e6, 20e-6),
                                                ("gyro", 10e6, -30e-6)])
def test_offset_error_is_the_integrator_offset_over_the_attenuation(name, r_max, vos_i):
    ch = channel_preset(name)
    # every stage offset: only the integrator's may remain at rest
    offsets = [3e-3, vos_i, -2e-3, 1e-3]
    c = design(ch, r_max, offsets=offsets)
    codes = (6, 6, 6)
    e_end = _error_at_rest(ch, c, codes)
    want = vos_i / c.integrator_attenuation
    assert e_end == pytest.approx(want, rel=0.02, abs=1e-7)
    # the closed form without bias current, and the sign-free worst case with it
    assert static_error(c, codes, offset=vos_i, bias_current=0.0) == pytest.approx(abs(want))
    assert static_error(c, codes) > static_error(c, codes, bias_current=0.0) == \
        pytest.approx(OFFSET_MAX / c.integrator_attenuation)


@pytest.mark.parametrize("name, r_max, vos_i, i_b", [("gyro", 10e6, 10e-6, 70e-12),
                                                     ("motor", 10e6, -5e-6, -200e-12),
                                                     ("motor", 10e9, 0.0, 70e-12)])
def test_bias_current_error_at_rest_matches_the_closed_form(name, r_max, vos_i, i_b):
    ch = channel_preset(name)
    # a bias current into every stage: the P, D and summer ones shift their outputs (I_b R),
    # which the integrator absorbs; its own remains as I_b / G_tot at its input
    c = design(ch, r_max, offsets=[1e-3, vos_i, -1e-3, 0.0], bias_currents=[i_b] * 4)
    codes = (6, 6, 6)
    e_end = _error_at_rest(ch, c, codes)
    g = float(c.ri_bank.conductance(np.array([codes[1]]))[0])
    g_tot = g / (1 + g * c.attenuator_thevenin)
    want = (vos_i + i_b / g_tot) / c.integrator_attenuation
    assert abs(i_b / g_tot) > 2 * abs(vos_i)       # the bias current's share dominates
    assert e_end == pytest.approx(want, rel=0.02)
    # the closed form is the worst case of the two signs: equal where they agree
    worst = static_error(c, codes, offset=vos_i, bias_current=i_b)
    if vos_i * i_b >= 0:
        assert worst == pytest.approx(abs(want), rel=1e-9)
    else:
        assert worst > abs(want)


def test_bias_current_error_is_the_current_through_the_integrator_resistance():
    c = design(channel_preset("motor"), 10e9)
    g = float(c.ri_bank.conductance(np.array([1]))[0])
    r_tot = 1 / g + c.attenuator_thevenin
    assert static_error(c, (6, 1, 6), offset=0.0, bias_current=70e-12) == \
        pytest.approx(70e-12 * r_tot / c.integrator_attenuation)
    assert static_error(c, (6, 0, 6)) == float("inf")


def test_rows_name_the_thermal_exception_and_the_buildable_designs():
    rows = static_error_rows(codes={"motor": (6, 6, 6), "thermal": (2, 6, 2),
                                    "gyro": (5, 7, 5)})
    by = {(r["channel"], r["max_resistance"]): r for r in rows}
    assert "kd_max must be realisable" in by[("thermal", 10e6)]["error"]
    for name in ("motor", "gyro"):
        assert by[(name, 10e6)]["problems"] == [] and by[(name, 10e9)]["problems"]
        assert by[(name, 10e6)]["largest_resistor"] <= 10e6


def test_chip_designs_are_buildable_and_hold_the_set_point_inside_the_band():
    rows = chip_rows(codes={"motor": (6, 6, 6), "thermal": (2, 6, 2), "gyro": (5, 7, 5)})
    by = {r["channel"]: r for r in rows}
    for name, r in by.items():
        assert r["problems"] == [], name
        assert r["e_ss_chip"] < r["band"], name
        big = [k for k in ("r1", "r2_unit", "ri_unit", "rd", "rs", "r_sum")
               if r["components"][k] > 10e6]
        assert sorted(big) == sorted(r["switched_capacitors"]), name
    assert by["motor"]["switched_capacitors"] == by["gyro"]["switched_capacitors"] == {}
    assert set(by["thermal"]["switched_capacitors"]) == {"ri_unit", "rd", "rs"}
    # with the packaged part's typical bias current the thermal channel misses its band
    assert by["thermal"]["e_ss_opa333"] > by["thermal"]["band"]


def test_thermal_chip_design_at_rest_leaves_the_node_current_over_ki_ci():
    ch = channel_preset("thermal")
    c = chip_design(ch)
    codes = (2, 6, 2)
    e_end = _error_at_rest(ch, c, codes)
    ki = float(c.gains(codes).ki[0])
    want = chip_node_current(c) / (ki * c.ci)
    assert want > 1e-3                               # millivolts: the check can fail
    assert e_end == pytest.approx(want, rel=0.01)
    assert static_error(c, codes, offset=0.0, bias_current=chip_node_current(c)) == \
        pytest.approx(want, rel=1e-9)
