# amaranth: UnusedElaboratable=no
"""``swarmpid scenario FILE``: scenarios from JSON/TOML files, their checks and outputs."""

import json
import os
from fractions import Fraction

import pytest
import vcdvcd

from tb.app.scenario_file import ScenarioFileError, load_scenario
from tests.cli_server import run_cli

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

#: The overload of tests/test_faults.py as a file: the motor overloaded from 2 to 30 t.e.
OVERLOAD = {
    "name": "overload", "mode": "replica", "pso": {"particles": 4, "iterations": 3, "seed": 5},
    "window": 50,
    "events": [{"at": 2, "channel": "motor", "disturbance": {"load_torque": 4.0e-3}},
               {"at": 30, "channel": "motor", "disturbance": None},
               {"at": 5, "channel": "gyro", "disturbance": "drag"}],
    "duration": 50,
}


def _cli(*argv):
    # forked after the CLI's common start-up (tests/cli_server.py; fresh interpreters:
    # tests/test_bad_input.py)
    return run_cli(["scenario", *argv], ROOT, timeout=600)


def _write(tmp_path, data, name="s.json"):
    path = tmp_path / name
    path.write_text(data if isinstance(data, str) else json.dumps(data))
    return str(path)


@pytest.mark.parametrize("retry,recovers", [(5, True), (0, False)])
def test_overload_scenario_runs_and_writes_waves_and_summary(tmp_path, retry, recovers):
    spec = dict(OVERLOAD, fault_retry=retry, name=f"overload{retry}")
    out = tmp_path / "out"
    # the second run keeps the bit player (one 2W-bit vector) in its VCD (--full-vcd)
    res = _cli(_write(tmp_path, spec), "--out", str(out), *([] if recovers else ["--full-vcd"]))
    assert res.returncode == 0, res.stderr
    summary = json.loads((out / f"overload{retry}.json").read_text())
    motor, thermal, gyro = summary["channels"]
    assert motor["tunes"] >= 2 and summary["ticks"] == 50 * summary["time_equivalent_ticks"]
    # the core that ran: the chip's default (issue 14)
    assert (summary["input_sync"], summary["switch_regs"]) == (2, True)
    # The driver is left on the +rail by the failed attempts; only a retry brings it back.
    assert motor["in_band"] is recovers
    assert thermal["tunes"] == 0 and thermal["in_band"]
    assert gyro["in_band"]                         # the drag is the PID's job (tier 1)
    assert ("in band" if recovers else "OUT OF BAND") in res.stdout.splitlines()[0]
    # faults, retries and tune times in the text (issue 17); on the chip's default core each
    # of a tune's experiments is answered 3 ticks later (2-flop synchroniser, switch
    # registers). Before the tuner's pipelined multiplier (30 instead of 24 cycles per particle
    # update, 13 instead of 10 in iteration 0) they took 4.1, 4.4, 4.4 t.e., and the plain
    # core's 4.0, 4.2, 4.2 (4.0, 4.2 without a retry)
    assert res.stdout.splitlines()[0].split(", codes ")[0].endswith(
        "3 tunes (1 improved; 4.4, 4.7, 4.7 t.e.)" if recovers else
        "2 tunes (0 improved; 4.4, 4.7 t.e.)")
    assert res.stdout.splitlines()[0].endswith(
        "flagged faulty 1x, 1 retry" if recovers else "flagged faulty 1x, no retry, FAULTED")
    assert (motor["faults_raised"], motor["faults_cleared"], motor["retries"]) == (
        (1, 1, 1) if recovers else (1, 0, 0))
    assert res.stdout.splitlines()[1] == ("thermal  error +0 V (in band), 0 tunes (0 improved), "
                                          "codes [2, 0, 0]")
    vcd = vcdvcd.VCDVCD(str(out / f"overload{retry}.vcd"))
    names = set(vcd.references_to_ids)
    assert {"analog.motor.v_meas", "analog.gyro.pid_out"} <= {n.split("[")[0] for n in names}
    assert (out / f"overload{retry}.png").read_bytes().startswith(b"\x89PNG")
    assert f"overload{retry}.png" in res.stderr
    gtkw = (out / f"overload{retry}.gtkw").read_text().splitlines()
    # the save file (issue 17): opens on the whole run, the core's ports once each, no
    # Amaranth-internal copies (select$23) or aliases
    assert "[timestart] 0" in gtkw and any(line.startswith("*-") for line in gtkw)
    control = gtkw[gtkw.index("-control") + 1:]
    traces = [line for line in control if line.startswith(("bench.", "analog."))]
    assert traces[:5] == ["bench.top.select[2:0]", "bench.top.\\state[0]", "bench.top.kp[3:0]",
                          "bench.top.ki[3:0]", "bench.top.kd[3:0]"]
    assert len(traces) == len(set(traces)) and not any("$" in t for t in traces)
    # the header records the run's time bases (tb.io.vcd_time.TimeBase): 1 tick = 1 us on the
    # axis, 1 te = particles x window = 200 ticks
    from tb.io.vcd_read import read_vcd_header
    from tb.io.vcd_time import TimeBase
    header = read_vcd_header(out / f"overload{retry}.vcd")
    player = [v for v in header.vars if v.full_name == "bench.top.player"]
    assert [v.size for v in player] == ([] if recovers else [2 * 50])   # 2 bits per window tick
    base = TimeBase.from_comments(header.comments)
    assert (base.tick_seconds, base.te_ticks) == (Fraction(1, 10 ** 6), 200)
    assert [name for name, _ in base.channels] == ["motor", "thermal", "gyro"]
    # the --out help names every file the run wrote (it once listed three of four)
    written = sorted(p.name for p in out.iterdir() if not p.name.startswith("."))
    assert written == sorted(f"overload{retry}{x}" for x in (".gtkw", ".json", ".png", ".vcd"))
    if recovers:
        usage = _cli("--help").stdout
        assert all(f"<name>{x}" in usage for x in (".gtkw", ".json", ".png", ".vcd"))


def test_toml_and_json_give_the_same_scenario(tmp_path):
    toml = """
name = "overload"
mode = "replica"
window = 50
duration = 50
pso = { particles = 4, iterations = 3, seed = 5 }
events = [
  { at = 2, channel = "motor", disturbance = { load_torque = 4.0e-3 } },
  { at = 30, channel = "motor" },
  { at = 5, channel = "gyro", disturbance = "drag" },
]
"""
    a = load_scenario(_write(tmp_path, OVERLOAD))
    b = load_scenario(_write(tmp_path, toml, "s.toml"))
    a.discard()
    b.discard()
    assert (a.name, a.bridge, a.events, a.duration) == (b.name, b.bridge, b.events, b.duration)
    assert a.events[1] == (5.0, 2, "drag")           # sorted by time; channel by name -> index


def test_controller_key_reaches_the_bridge(tmp_path):
    spec = load_scenario(_write(tmp_path, OVERLOAD))
    spec.discard()
    assert spec.bridge["controller"] == "circuit"
    spec = load_scenario(_write(tmp_path, {**OVERLOAD, "controller": "saturating"}))
    assert spec.built.controller == "saturating"
    assert [ev.controller for ev in spec.built.evaluators] == ["saturating"] * 3
    spec.discard()


def test_parts_key_reaches_the_bridge(tmp_path):
    spec = load_scenario(_write(tmp_path, OVERLOAD))
    spec.discard()
    assert spec.bridge["parts"] == "model"
    spec = load_scenario(_write(tmp_path, {**OVERLOAD, "parts": "chip",
                                           "controller": "saturating"}))
    assert spec.built.parts == "chip"
    assert [ev.parts for ev in spec.built.evaluators] == ["chip"] * 3
    assert all(ev.circuit.realism_problems() == [] for ev in spec.built.evaluators)
    spec.discard()


def test_check_validates_and_writes_nothing(tmp_path):
    out = tmp_path / "out"
    res = _cli(_write(tmp_path, OVERLOAD), "--check", "--out", str(out))
    assert res.returncode == 0 and "ok: 3 channels, 3 events, 50 t.e." in res.stdout
    assert res.stderr == "" and not out.exists()


BAD = [
    ("[1, 2]", "top level: must be a table of keys, not list"),
    ('{"events": [], "duration": 5, "colour": 1}', "colour: unknown key"),
    ('{"events": []}', "duration: missing"),
    ('{"events": [], "duration": 0}', "duration: must be > 0 t.e., not 0"),
    ('{"events": [], "duration": 5000}', "duration: must be a number in 0..1000.0, not 5000"),
    ('{"events": [], "duration": 5, "channels": ["motor", "lidar"]}',
     "channels[1]: unknown channel 'lidar'"),
    ('{"events": [], "duration": 5, "mode": "batch"}', "mode: must be 'online' or 'replica'"),
    ('{"events": [], "duration": 5, "preset": "slow"}', "preset: unknown preset 'slow'"),
    ('{"events": [], "duration": 5, "preset": ["fast"]}', "preset: unknown preset ['fast']"),
    ('{"events": [], "duration": 5, "channels": ["motor", "motor"]}',
     "channels: 'motor' appears twice"),
    ('{"events": [], "duration": 5, "channels": ["motor", "m=motor", "m=gyro"]}',
     "channels: 'm' appears twice"),
    ('{"events": [], "duration": 5, "channels": ["motor", "2lag=tf:1;1,1"]}',
     "channels[1]: label '2lag' must be 1..32 letters, digits or '_' starting with a letter"),
    ('{"events": [], "duration": 5, "channels": ["motor", "lag=tf:1;0"]}',
     "channels[1]: malformed plant 'tf:1;0': the denominator is zero"),
    ('{"events": [{"at": 1, "channel": "lag", "disturbance": "load"}], "duration": 5, '
     '"channels": ["lag=tf:1;1,1"]}',
     "events[0].disturbance: lag has no named disturbances: give a table of plant parameters "
     "such as {input_disturbance = -0.3}"),
    ('{"events": [], "duration": 5, "pso": {"owner": "x"}}', "pso.owner: unknown tuner"),
    ('{"events": [], "duration": 5, "pso": {"particles": 0}}',
     "pso: PsoTuner particles must be an integer in 1..64, not 0"),
    ('{"events": [], "duration": 5, "pso": {"gain_bits": 6}}', "pso.gain_bits: is set by"),
    ('{"events": [], "duration": 5, "window": 2.5}', "window: must be an integer, not 2.5"),
    ('{"events": [], "duration": 5, "initial_gains": [1, 2]}', "initial_gains: must be one"),
    ('{"events": [], "duration": 5, "initial_gains": [1, 2, 16]}',
     "initial_gains[0][2]: must be an integer in 0..15, not 16"),
    ('{"events": [{"at": 9, "channel": "motor"}], "duration": 5}',
     "events[0].at: must be a number in 0..5, not 9"),
    ('{"events": [{"at": 1, "channel": "lidar"}], "duration": 5}',
     "events[0].channel: 'lidar' is not one of the scenario's channels"),
    ('{"events": [{"at": 1, "channel": 7}], "duration": 5}',
     "events[0].channel: must be an integer in 0..2, not 7"),
    ('{"events": [{"channel": 0}], "duration": 5}', "events[0].at: missing"),
    ('{"events": [{"at": 1, "channel": 0, "when": 2}], "duration": 5}',
     "events[0].when: unknown key"),
    ('{"events": [{"at": 1, "channel": "thermal", "disturbance": "load"}], "duration": 5}',
     "events[0].disturbance: thermal has no scenario 'load'"),
    ('{"events": [{"at": 1, "channel": 0, "disturbance": {"no_such": 1}}], "duration": 5}',
     "events[0].disturbance: DcMotor has no parameter 'no_such'; valid: back_emf_constant, "
     "inductance, load_inertia, load_torque, nominal_voltage, resistance, rotor_inertia, "
     "torque_constant, viscous_friction"),
    ('{"events": [{"at": 1, "channel": "gyro", "disturbance": {"torque": 1e-4}}], "duration": 5}',
     "events[0].disturbance: GyroAxis has no parameter 'torque' (did you mean "
     "'disturbance_torque'?); valid: axis_friction, axis_inertia, disturbance_torque, "
     "gear_ratio, motor"),
    # a change of the plant's order would meet the live loop's state mid-run
    ('{"events": [{"at": 1, "channel": 0, "disturbance": {"inductance": 0}}], "duration": 5}',
     "events[0].disturbance: changes the plant's order (3 -> 2 states)"),
    ('{"events": [{"at": 1, "channel": 0, "disturbance": 3}], "duration": 5}',
     "events[0].disturbance: must be a scenario name"),
    ('{"events": [], "duration": 5, "settle": 100000}',
     "parameters: ControlBox settle must be an integer in 1..t_o"),
    ('{"events": [], "duration": 5, "controller": "ideal"}',
     "controller: must be circuit or saturating, not 'ideal'"),
    ('{"events": [], "duration": 5, "parts": "asic"}',
     "parts: must be model or chip, not 'asic'"),
    ('{"events": [,], "duration": 5}', "not valid JSON: Expecting value at line 1, column 13"),
    ("\xff\xfe", "not UTF-8 text"),
]


@pytest.mark.parametrize("content,message", BAD, ids=[m.split(":")[0] for _, m in BAD])
def test_bad_files_give_one_line_exit_2_and_no_output(tmp_path, content, message):
    path = tmp_path / "s.json"
    path.write_bytes(content.encode("latin-1") if content.startswith("\xff") else
                     content.encode())
    out = tmp_path / "out"
    res = _cli(str(path), "--out", str(out))
    assert res.returncode == 2, res.stderr
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in res.stderr, res.stderr
    assert lines[0].startswith(f"swarmpid scenario: error: {path}: ") and message in lines[0]
    assert res.stdout == "" and not out.exists()


def test_missing_and_wrong_kind_files(tmp_path):
    for target, message in [(tmp_path / "nope.json", "no such file"),
                            (tmp_path, "is a directory, not a scenario file")]:
        with pytest.raises(ScenarioFileError, match=message):
            load_scenario(str(target))
        res = _cli(str(target))
        assert res.returncode == 2 and message in res.stderr


@pytest.mark.parametrize("name", sorted(os.listdir(os.path.join(ROOT, "examples"))))
def test_the_example_files_are_valid(name):
    spec = load_scenario(os.path.join(ROOT, "examples", name))
    spec.discard()
    assert spec.events and spec.duration > 0
