# amaranth: UnusedElaboratable=no
"""The chip as taped out is the default (issue 14): 2-flop synchronisers on the comparator
inputs and the analog switches driven from flip-flops, in ``SwarmPidCore``, its model, the
bridge, scenario files and ``swarmpid demo`` alike (``swarmpid verilog`` already had them).
The plain core (``input_sync=0, switch_regs=False``) is one option away everywhere; a bad
value is refused as every bad input is: one line on stderr, exit status 2.
"""

import json
import os

import pytest

from hdl.core import DEFAULT_INPUT_SYNC, DEFAULT_SWITCH_REGS, PLAIN_CORE
from tb.app.cli import build_parser
from tb.app.scenario_file import load_scenario
from tests.test_bad_input import _assert_one_line_status_2, _run

pytestmark = pytest.mark.filterwarnings("ignore::amaranth.hdl.UnusedElaboratable")

SCENARIO = {"name": "x", "channels": ["motor"], "mode": "replica",
            "pso": {"particles": 2, "iterations": 2, "seed": 5}, "window": 20,
            "events": [{"at": 1, "channel": "motor", "disturbance": "load"}], "duration": 4}


def _file(tmp_path, **extra):
    path = tmp_path / "s.json"
    path.write_text(json.dumps(dict(SCENARIO, **extra)))
    return str(path)


def test_the_defaults_are_the_chips_and_the_plain_core_is_named():
    assert (DEFAULT_INPUT_SYNC, DEFAULT_SWITCH_REGS) == (2, True)
    assert dict(PLAIN_CORE) == {"input_sync": 0, "switch_regs": False}
    with pytest.raises(TypeError):
        PLAIN_CORE["input_sync"] = 2          # a shared constant: read-only
    for argv in (["demo"], ["verilog"]):
        args = build_parser().parse_args(argv)
        assert (args.input_sync, args.switch_regs) == (2, True), argv
    args = build_parser().parse_args(["demo", "--input-sync", "0", "--no-switch-regs"])
    assert (args.input_sync, args.switch_regs) == (0, False)


@pytest.mark.parametrize("extra, sync, regs", [
    ({}, 2, True), ({"input_sync": 0, "switch_regs": False}, 0, False),
    ({"input_sync": 3}, 3, True)], ids=["default", "plain", "three-flops"])
def test_scenario_file_keys_reach_the_core(tmp_path, extra, sync, regs):
    spec = load_scenario(_file(tmp_path, **extra))
    try:
        assert (spec.bridge["input_sync"], spec.bridge["switch_regs"]) == (sync, regs)
        assert (spec.built.core.input_sync, spec.built.core.switch_regs) == (sync, regs)
    finally:
        spec.discard()


@pytest.mark.parametrize("extra, message", [
    ({"input_sync": 1}, "input_sync: must be 0 (none) or 2..4 synchroniser flip-flops, not 1 "
                        "(one flop does not give a metastable state time to resolve)"),
    ({"input_sync": 5}, "input_sync: must be an integer in 0..4, not 5"),
    ({"input_sync": 2.0}, "input_sync: must be an integer, not 2.0"),
    ({"switch_regs": "yes"}, "switch_regs: must be true or false, not 'yes'"),
    ({"switch_regs": 1}, "switch_regs: must be true or false, not 1"),
], ids=["sync1", "sync5", "sync-float", "regs-str", "regs-int"])
def test_a_bad_scenario_option_is_one_line_and_status_2(tmp_path, extra, message):
    path = _file(tmp_path, **extra)
    for check in (["--check"], ["--out", str(tmp_path / "out")]):
        argv = ["scenario", path, *check]
        proc = _run(argv, tmp_path)
        _assert_one_line_status_2(proc, argv)
        assert proc.stderr.strip() == f"swarmpid scenario: error: {path}: {message}"
        assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("value, tail", [
    ("1", "not 1: one flop does not give a metastable state time to resolve"),
    ("5", "not 5")])
def test_demo_refuses_a_bad_input_sync_in_one_line(tmp_path, value, tail):
    argv = ["demo", "--input-sync", value, "--out", str(tmp_path / "out")]
    proc = _run(argv, tmp_path)
    _assert_one_line_status_2(proc, argv)
    assert proc.stderr.strip() == ("swarmpid demo: error: SwarmPidCore input_sync must be 0 or "
                                   "an integer in 2..4 (synchroniser stages), " + tail)
    assert not (tmp_path / "out").exists()


def test_demo_runs_the_plain_core_on_request_and_says_which_core_it_ran(tmp_path):
    """``--input-sync 0 --no-switch-regs`` reach every scenario's core; the header line and
    summary.json say which core ran (the default run, the chip's, is the demo test of
    tests/test_output_sets.py)."""
    out = tmp_path / "out"
    argv = ["demo", "--particles", "2", "--iterations", "1", "--mode", "replica",
            "--input-sync", "0", "--no-switch-regs", "--out", str(out)]
    proc = _run(argv, tmp_path, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "one PSO tuner, no synchronisers, unregistered switches;" in proc.stdout
    summary = json.loads((out / "summary.json").read_text())
    assert (summary["input_sync"], summary["switch_regs"]) == (0, False)
    assert os.path.exists(out / "momentary.vcd")
