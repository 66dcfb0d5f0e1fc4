"""The ngspice netlist of one PID block, and its open-loop cross-check against PidSimulator.

Tolerance (issue 15): max |u_spice - u_model| <= 10 mV outside the first 50 us after each
input edge (:data:`tb.studies.spice.EDGE_SETTLE`), for the open-loop test input of
:func:`tb.studies.spice.open_loop_stimulus` (0.05 V step, -1 V step that puts the P and D
stages and the summer on a rail, back to 0). Cases that miss it are strict xfails with the
measured figure and the cause. Closed loop (the channel's step experiment, ``--plant``):
overshoot within 0.3 percentage points, 2 % settling time within 3 %, final value within 1 mV
of SPICE, for PidSimulator in a loop (the matrix runs under ``-m slow``, the motor's top code
in the default run). The open-loop causes are the behavioural model's two simplifications
(quasi-static op-amps: infinite GBW; slewing not fed back into the capacitor currents), not the
netlist, and fixing the model is outside this change.
"""


import pytest

from tb.bridge.evaluation import channel_preset, circuit_for
from tb.studies.spice import ngspice_missing, open_loop_check, open_loop_netlist
from tb.studies.spice_loop import loop_check, loop_netlist
from tb.studies.static_error import chip_design
from tests.cli_server import ROOT, run_cli

TOLERANCE = 10e-3   # V, issue 15

#: the P stage leaves its rail with the time constant (1 + Kp) / (2 pi GBW) (10.7 us at the
#: motor's Kp 22.5, 17.5 us at the gyro's 37.5): 50 us is 4.7 / 2.9 of them, and 2.45 V has
#: not settled to 10 mV; the model's op-amps are quasi-static
P_GBW = "P stage's GBW-limited recovery from the rail (model: infinite GBW)"
#: while the D op-amp slews between rails (~30 us) its output is not at the rail the model
#: charges Cd against (PidSimulator: 'the slewed outputs do not feed back into the capacitor
#: currents'); the charge error is ~ N x 2.45 V x 15 us / tau_d_sat: large for small Cd
D_SLEW = "D stage's Cd charged against the slewing output, not the rail (model: no feedback)"

CASES = [
    ("motor", (8, 4, 0), None),
    ("motor", (4, 8, 0), None),
    ("motor", (6, 5, 9), f"14.2 mV: {D_SLEW}"),
    ("motor", (15, 15, 15), f"29.4 mV: {P_GBW}"),
    ("thermal", (5, 6, 4), None),
    ("thermal", (1, 1, 1), None),
    ("thermal", (15, 15, 15), None),
    ("gyro", (2, 3, 0), None),
    ("gyro", (3, 2, 1), f"209 mV: {D_SLEW}"),
    ("gyro", (9, 7, 9), f"32.6 mV: {P_GBW} and {D_SLEW}"),
    ("gyro", (15, 15, 15), f"157 mV: {P_GBW}"),
]


@pytest.fixture
def need_ngspice():
    missing = ngspice_missing()
    if missing:
        pytest.skip(missing)


def test_netlist_has_every_bank_element_and_v_mid_as_ground():
    text = open_loop_netlist("motor", (6, 5, 9))
    lines = text.splitlines()
    # code 6 = 0b0110: all 15 unit resistors of the series bank, bypass switches on bits 0, 3
    assert sum(ln.startswith("R2_") for ln in lines) == 15
    assert sorted(ln.split()[0] for ln in lines if ln.startswith("RSW2_")) == ["RSW2_0",
                                                                               "RSW2_3"]
    # code 5: 5 unit cells (resistor + own switch); code 9: 9 unit capacitors + switches
    assert sum(ln.startswith("RI_") for ln in lines) == 5
    assert sum(ln.startswith("RSWI_") for ln in lines) == 5
    assert sum(ln.startswith("CD_") for ln in lines) == 9
    assert "node 0 is V_MID" in text
    c = circuit_for(channel_preset("motor"))
    assert f"R1 e pm {c.r1:.10g}" in lines


def test_loop_netlist_has_the_plant_elements():
    text = loop_netlist("motor", (6, 5, 9))
    for element in ("LM mb mc", "EEMF mc 0 w 0", "CJ w 0", "FT 0 w EEMF", "Bpump vss vt",
                    "Bact ma 0"):
        assert element in text
    assert "Bheat 0 tb" in loop_netlist("thermal", (5, 6, 4))
    assert "CG wf 0" in loop_netlist("gyro", (9, 7, 9))


def test_code_zero_leaves_the_parallel_banks_open():
    lines = open_loop_netlist("gyro", (0, 0, 0)).splitlines()
    assert not any(ln.startswith(("RI_", "CD_")) for ln in lines)
    assert sum(ln.startswith("RSW2_") for ln in lines) == 4


@pytest.mark.parametrize("channel, codes, known", CASES,
                         ids=[f"{c}-{','.join(map(str, k))}" for c, k, _ in CASES])
def test_open_loop_matches_the_behavioural_model(channel, codes, known, need_ngspice, request):
    if known:
        request.applymarker(pytest.mark.xfail(strict=True, reason=known))
    result = open_loop_check(channel, codes)
    assert result.max_du <= TOLERANCE, result.summary()


@pytest.mark.parametrize("channel, codes", [("motor", (8, 4, 0)), ("thermal", (5, 6, 4)),
                                            ("gyro", (2, 3, 0))])
def test_open_loop_with_offsets_and_bias_currents_matches_spice(channel, codes, need_ngspice):
    # the OPA333's maximum offset (10 uV) and bias current (200 pA) into every stage: the
    # currents flow through GOhm-class feedback and integrator resistors, so they move u by
    # 0.28-4.9 V; model and SPICE must move together
    ch = channel_preset(channel)
    biased = open_loop_check(channel, codes, circuit=circuit_for(
        ch, offsets=[10e-6] * 4, bias_currents=[200e-12] * 4))
    plain = open_loop_check(channel, codes, circuit=circuit_for(ch, offsets=[10e-6] * 4))
    assert biased.max_du <= TOLERANCE, biased.summary()
    assert max(abs(biased.u_spice - plain.u_spice)) > 0.1
    assert max(abs(biased.u_model - plain.u_model)) > 0.1


CHIP_CASES = [("thermal", (5, 6, 4), None), ("thermal", (15, 15, 15), None),
              ("motor", (8, 4, 0), None), ("motor", (6, 6, 6), None), ("gyro", (2, 3, 0), None),
              ("gyro", (5, 7, 5), "44.5 mV, 0.66 ms after the large step ends: v_d 4.1 mV "
                                  "apart, times the summer's G_d = 10 of the poly design")]


@pytest.mark.parametrize("channel, codes, known", CHIP_CASES,
                         ids=[f"{c}-{','.join(map(str, k))}" for c, k, _ in CHIP_CASES])
def test_open_loop_of_the_chip_designs_matches_spice(channel, codes, known, need_ngspice,
                                                     request):
    # the buildable designs (tb.studies.static_error.chip_design): poly 10 MOhm for the motor
    # and gyro, switched-capacitor resistors (their averaged resistance and node currents)
    # with a 1 nF integrator for the thermal channel
    if known:
        request.applymarker(pytest.mark.xfail(strict=True, reason=known))
    result = open_loop_check(channel, codes, circuit=chip_design(channel, offsets=[10e-6] * 4))
    assert result.max_du <= TOLERANCE, result.summary()


def test_cli_writes_the_netlist_and_rejects_bad_codes(tmp_path):
    out = tmp_path / "m.cir"
    # forked after the CLI's common start-up (tests/cli_server.py)
    run = ["spice", "--channel", "motor"]
    proc = run_cli(run + ["--codes", "6,5,9", "-o", str(out)], ROOT)
    assert proc.returncode == 0, proc.stderr
    assert out.read_text() == open_loop_netlist("motor", (6, 5, 9))
    for codes, message in (("6,5", "--codes needs three"), ("6,5,16", "0..15")):
        proc = run_cli(run + ["--codes", codes], ROOT)
        assert proc.returncode == 2
        assert len(proc.stderr.splitlines()) == 1 and message in proc.stderr


def test_cli_writes_the_chip_design_with_its_currents(tmp_path):
    out = tmp_path / "t.cir"
    proc = run_cli(["spice", "--channel", "thermal", "--codes", "2,6,2", "--parts", "chip",
                    "--bias-current", "70e-12", "-o", str(out)], ROOT)
    assert proc.returncode == 0, proc.stderr
    c = chip_design("thermal", bias_currents=[70e-12] * 4)
    assert out.read_text() == open_loop_netlist("thermal", (2, 6, 2), circuit=c)
    text = out.read_text()
    assert "CI im vi 1e-09" in text
    # the integrator's inverting input carries the bias plus the switched capacitors' currents
    assert f"Ibn inn 0 {float(c.node_currents[1]):.10g}" in text
    assert c.node_currents[1] > 70e-12
    for bad in ("1e-3", "inf"):
        proc = run_cli(["spice", "--bias-current", bad, "-o", str(tmp_path / "x.cir")], ROOT)
        assert proc.returncode == 2
        assert proc.stderr.strip().splitlines() == [
            f"swarmpid spice: error: --bias-current must be a finite current within +-1e-06 A, "
            f"not {float(bad):g}"]
        assert not (tmp_path / "x.cir").exists()


def test_cli_run_prints_the_difference_and_where(need_ngspice):
    proc = run_cli(["spice", "--channel", "thermal", "--codes", "5,6,4", "--run"], ROOT)
    assert proc.returncode == 0, proc.stderr
    assert "ngspice-" in proc.stdout
    assert "thermal codes 5,6,4: open loop max |du| = " in proc.stdout and " at t = " in \
        proc.stdout


#: closed-loop tolerances (issue 15), against PidSimulator in a loop
OVERSHOOT_PP = 0.3      # percentage points
SETTLING_REL = 0.03     # relative
FINAL_V = 1e-3          # V
#: gyro: the response's later extremum grazes the 2 % band (+-10 mV), so a 1-2 mV difference
#: in v_meas moves the settling time by a whole oscillation half-period
GRAZE = "2 % settling grazes the band edge"
LOOP_CASES = [
    ("motor", (6, 6, 6), None),
    ("motor", (6, 5, 9), None),
    ("motor", (15, 15, 15), None),
    ("thermal", (5, 6, 4), None),
    ("thermal", (1, 1, 1), None),
    ("thermal", (15, 15, 15), None),
    ("gyro", (3, 2, 1), None),
    ("gyro", (9, 7, 9), f"settling SPICE 6.1 ms, model 8.6 ms: {GRAZE} (the undershoot dips to "
                        f"3.4910 V in SPICE, 3.4900 V in the model; band edge 3.490 V)"),
    ("gyro", (15, 15, 15), f"settling SPICE 8.5 ms, model 10.7 ms: {GRAZE} (second peak "
                           f"3.5094 V in SPICE, 3.5104 V in the model; band edge 3.510 V)"),
]


def _within(model, spice):
    assert abs(model["overshoot"] - spice["overshoot"]) <= OVERSHOOT_PP
    ts_m, ts_s = model["settling_time"], spice["settling_time"]
    assert ts_m == ts_s or abs(ts_m - ts_s) <= SETTLING_REL * ts_s
    assert abs(model["final"] - spice["final"]) <= FINAL_V


@pytest.mark.parametrize("channel, codes, known", [
    pytest.param(*case, marks=() if case[:2] == ("motor", (15, 15, 15)) else pytest.mark.slow)
    for case in LOOP_CASES], ids=[f"{c}-{','.join(map(str, k))}" for c, k, _ in LOOP_CASES])
def test_closed_loop_circuit_models_match_spice(channel, codes, known, need_ngspice, request):
    """PidSimulator in a sample-by-sample loop, and the fitness loop with every stage on its
    rails (Evaluator(controller="saturating")), against one ngspice run."""
    if known:
        request.applymarker(pytest.mark.xfail(strict=True, reason=known))
    result = loop_check(channel, codes)
    _within(result["pid_simulator"], result["spice"])
    _within(result["saturating"], result["spice"])
    assert result["saturating"]["max_dv"] <= 2.5e-3


CHIP_LOOP_CASES = [("motor", (6, 6, 6), None), ("motor", (15, 15, 15), None),
                   ("gyro", (5, 7, 5), None),
                   ("gyro", (15, 15, 15), "2 % settling 10.6 ms vs SPICE 8.6 ms (overshoot "
                                          "2.54 vs 2.44 %: the tail grazes the band)"),
                   ("thermal", (5, 6, 4), None), ("thermal", (15, 15, 15), None)]


@pytest.mark.parametrize("channel, codes, known", [
    pytest.param(*case, marks=() if case[:2] == ("thermal", (5, 6, 4)) else pytest.mark.slow)
    for case in CHIP_LOOP_CASES],
    ids=[f"{c}-{','.join(map(str, k))}" for c, k, _ in CHIP_LOOP_CASES])
def test_closed_loop_of_the_chip_designs_matches_spice(channel, codes, known, need_ngspice,
                                                       request):
    """The buildable designs with their node currents (the thermal channel's switched
    capacitors: 0.77 pA at the integrator) in the loop: the saturating model carries them,
    the linear one does not (thermal (5, 6, 4): it settles 5 s early, 2 mV off SPICE)."""
    if known:
        request.applymarker(pytest.mark.xfail(strict=True, reason=known))
    result = loop_check(channel, codes, circuit=chip_design(channel))
    _within(result["pid_simulator"], result["spice"])
    _within(result["saturating"], result["spice"])
    assert result["saturating"]["max_dv"] <= 2.5e-3
    if (channel, codes) == ("thermal", (5, 6, 4)):
        with pytest.raises(AssertionError):
            _within(result["closed_loop"], result["spice"])


@pytest.mark.slow
@pytest.mark.xfail(strict=True, reason="issue 15 item 1: the linear fitness model ignores stage "
                                       "saturation: overshoot 5.44 % vs SPICE 6.22 % (the "
                                       "'saturating' controller fixes it)")
def test_closed_loop_fitness_model_matches_spice_at_the_motor_top_code(need_ngspice):
    result = loop_check("motor", (15, 15, 15))
    _within(result["closed_loop"], result["spice"])


def test_cli_plant_run_prints_the_three_loops(need_ngspice):
    proc = run_cli(["spice", "--channel", "motor", "--codes", "6,5,9", "--plant", "--run"],
                   ROOT)
    assert proc.returncode == 0, proc.stderr
    for label in ("SPICE", "ClosedLoop (fitness)", "ClosedLoop (saturating)",
                  "PidSimulator loop"):
        assert label in proc.stdout
