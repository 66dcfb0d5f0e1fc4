# amaranth: UnusedElaboratable=no
"""Hostile scenario files and unbounded requests (issue 16): each is refused up front with one
line on stderr and exit status 2, within a stated limit.

Scenario files: values whose physics overflows (found by ``--check``'s dry run, not after the
simulation), deep nesting, an integer past Python's int-string limit, duplicate JSON keys,
``.TOML`` in capitals, too many events (and checking stays linear in their number). Caps:
``tf:`` plant order, ``tune --window``, ``sweep --jobs`` (and never more workers than tasks).
"""

import json
import re
import math
import time

import numpy as np
import pytest

import tb.studies.executors as executors
from tb.app.scenario_file import (DRY_TICKS, MAX_EVENTS, MAX_FILE_BYTES, MAX_NESTING,
                                  load_scenario)
from tb.app.commands.sweep import MAX_JOBS_PER_CORE
from tb.studies.plants import (MAX_TF_ORDER, MAX_WINDOW_FACTOR, MAX_WINDOW_SAMPLES, parse_plant,
                               parse_tf)
from tests.test_bad_input import _assert_one_line_status_2, _run

BASE = {"name": "x", "channels": ["motor"], "mode": "replica",
        "pso": {"particles": 2, "iterations": 2, "seed": 5}, "window": 20,
        "events": [{"at": 1, "channel": "motor", "disturbance": "load"}], "duration": 4}


def _event(dist, channel="motor"):
    return dict(BASE, channels=[channel], events=[{"at": 1, "channel": channel,
                                                  "disturbance": dist}])


def _file(tmp_path, content, name="s.json"):
    path = tmp_path / name
    path.write_text(content if isinstance(content, str) else json.dumps(content))
    return str(path)


def _error(proc):
    _assert_one_line_status_2(proc, proc.args)
    return proc.stderr.strip()


DRY = [
    ("load_torque", {"load_torque": 1e308}, "motor",
     f"events[0].disturbance: the motor loop does not stay finite under {{'load_torque': "
     f"1e+308}} in a {DRY_TICKS}-tick dry run (overflow encountered in matmul)"),
    # numpy/scipy builds differ in which failure comes first: an overflow flagged in a product
    # (older builds), or squarings that underflow, refused by zoh's identity check
    ("rotor_inertia", {"rotor_inertia": 1e-300}, "motor",
     r"events\[0\]\.disturbance: the motor loop's model does not stay finite under "
     r"\{'rotor_inertia': 1e-300\} \((overflow encountered in matmul|zoh: exp\(A dt\) lost its "
     r"accuracy \(\|A dt\| = 6e\+293, identity residual 1\): the model is too stiff for "
     r"dt = 0\.0001 s)\)"),
    ("ambient", {"ambient": 1e200}, "thermal",
     "events[0].disturbance: {'ambient': 1e+200}: ThermalPlant power must be >= 0 (a heater "
     "cannot cool)"),
]


@pytest.mark.parametrize("dist, channel, message", [d[1:] for d in DRY],
                         ids=[d[0] for d in DRY])
def test_check_runs_a_dry_step_of_the_physics(tmp_path, dist, channel, message):
    """Before: ``--check`` said ok, and the run ended after the whole simulation in NaN and a
    dozen numpy RuntimeWarnings (or the heater's error)."""
    path = _file(tmp_path, _event(dist, channel))
    for extra in (["--check"], ["--out", str(tmp_path / "out")]):
        err = _error(_run(["scenario", path, *extra], tmp_path))
        assert err.startswith(f"swarmpid scenario: error: {path}: ") and \
            re.match(message if dist == {"rotor_inertia": 1e-300} else re.escape(message),
                     err[len(f"swarmpid scenario: error: {path}: "):]), err
        assert not (tmp_path / "out").exists()          # found before the run


def test_physical_extremes_pass_the_dry_step(tmp_path):
    # a load the motor cannot hold is a scenario (out of band, rails), not an error
    spec = load_scenario(_file(tmp_path, _event({"load_torque": 1e3})))
    spec.discard()


def test_check_sees_a_plant_that_drifts_past_the_state_guard_after_the_dry_run(tmp_path):
    """A slowly diverging plant: under a 1e10 N m drag the gyro's state is still below the
    loop's 1e12 guard after the dry run's ticks and pinned at it 200 ticks later (a run that
    stays finite, and means nothing); its equilibrium at the rail says so up front."""
    from tb.bridge.analog_channel import AnalogChannel
    from tb.bridge.evaluation import Evaluator
    dist = {"disturbance_torque": 1e10}
    ch = AnalogChannel(Evaluator("gyro"))
    ch.set_codes((5, 5, 5))
    ch.set_scenario(dist)
    ch.advance(DRY_TICKS)
    guard = ch.loop.state_guard
    assert np.max(np.abs(ch.x)) < guard / 2
    ch.advance(200)
    assert np.max(np.abs(ch.x)) == guard
    path = _file(tmp_path, _event(dist, "gyro"))
    err = _error(_run(["scenario", path, "--check"], tmp_path))
    assert err == (f"swarmpid scenario: error: {path}: events[0].disturbance: the gyro plant "
                   f"under {{'disturbance_torque': 10000000000.0}} would settle beyond the "
                   f"model's state guard (1e+12) with its input at the -6 V rail, so a long "
                   f"run would stop being physical; give physical values")


def test_check_refuses_a_plant_without_loss(tmp_path):
    # heat capacity x thermal resistance overflows: the pole -1/(R C) is 0, an integrator
    path = _file(tmp_path, _event({"heat_capacity": 1e200, "thermal_resistance": 1e200},
                                  "thermal"))
    err = _error(_run(["scenario", path, "--check"], tmp_path))
    assert err.endswith("is not open-loop stable (a pole at 0 /s); give physical values"), err


PARSING = [
    ("deep.json", '{"name": ' + "[" * 100000 + "]" * 100000 + "}",
     "nested too deeply to read"),
    ("deep.toml", "name = " + "[" * 100000 + "]" * 100000 + "\n", "nested too deeply to read"),
    ("nine.json", '{"events": [], "duration": 4, "pso": ' + '{"a": ' * 9 + "1" + "}" * 10,
     f"tables and lists nested deeper than {MAX_NESTING} levels"),
    ("bigint.json", '{"duration": ' + "9" * 5000 + ', "events": []}',
     "not valid JSON: Exceeds the limit (4300 digits) for integer string conversion: value "
     "has 5000 digits"),
    ("bigint.toml", "duration = " + "9" * 5000 + "\nevents = []\n",
     "not valid TOML: Exceeds the limit (4300 digits)"),
    ("dup.json", '{"duration": 4, "events": [], "duration": 5}',
     "key 'duration' given twice in one table (JSON would silently keep the last)"),
    ("dup_inner.json", '{"duration": 4, "events": [{"at": 1, "at": 2, "channel": 0}]}',
     "key 'at' given twice in one table"),
    ("dup.toml", "duration = 4\nevents = []\nduration = 5\n", "not valid TOML"),
    # refused before parsing: tomllib took 2.6 GB for 30000 dotted parts in 60 KB, and
    # json 1.5 GB for 10^7 empty events in 30 MB (both before the checks that refuse them)
    ("dotted.toml", "duration = 5\n" + ".".join(["k"] * 30000) + " = 1\n",
     f"tables and lists nested deeper than {MAX_NESTING} levels (a dotted key or table name "
     f"of more than {MAX_NESTING} parts)"),
    ("dotted_header.toml", "duration = 5\n[" + ".".join(['"a.b"'] * 9) + "]\nx = 1\n",
     f"tables and lists nested deeper than {MAX_NESTING} levels"),
    ("huge.json", '{"duration": 5, "events": [' + ",".join(["{}"] * 400000) + "]}",
     f"larger than {MAX_FILE_BYTES >> 10} KiB (the limit; {MAX_EVENTS} events take a few "
     f"hundred KiB)"),
]


@pytest.mark.parametrize("name, content, message", PARSING, ids=[p[0] for p in PARSING])
def test_hostile_files_are_one_line_naming_the_file(tmp_path, name, content, message):
    path = _file(tmp_path, content, name)
    err = _error(_run(["scenario", path, "--check"], tmp_path))
    assert err.startswith(f"swarmpid scenario: error: {path}: {message}"), err
    assert "set_int_max_str_digits" not in err


def test_upper_case_toml_is_toml(tmp_path):
    path = _file(tmp_path, 'channels = ["motor"]\nduration = 4\nevents = []\n', "S.TOML")
    proc = _run(["scenario", path, "--check"], tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == f"{path}: ok: 1 channels, 0 events, 4 t.e."


def test_events_are_capped_and_checked_in_linear_time(tmp_path):
    def events(n, distinct):
        return [{"at": 1 + 2 * i / n, "channel": "motor",
                 "disturbance": {"load_torque": 1e-3 * (1 + i / n if distinct else 1)}}
                for i in range(n)]

    err = _error(_run(["scenario", _file(tmp_path, dict(BASE, events=events(MAX_EVENTS + 1,
                                                                          False))),
                       "--check"], tmp_path))
    assert err.endswith(f"events: at most {MAX_EVENTS} events, not {MAX_EVENTS + 1}")
    times = {}
    for n in (100, MAX_EVENTS):
        path = _file(tmp_path, dict(BASE, events=events(n, True)), f"e{n}.json")
        t = time.perf_counter()
        spec = load_scenario(path)
        times[n] = time.perf_counter() - t
        spec.discard()
        assert len(spec.events) == n
    # each distinct disturbance costs a loop model and a dry run: ~ms, not a quadratic walk
    # (10^4 events took 76 s before); generous bounds for a loaded machine
    assert times[MAX_EVENTS] < 60 and times[MAX_EVENTS] < 10 * times[100] + 20, times


def test_tf_plant_order_is_capped():
    den = ",".join(str(math.comb(MAX_TF_ORDER, k)) for k in range(MAX_TF_ORDER + 1))
    assert len(parse_tf(f"tf:1;{den}")[1]) == MAX_TF_ORDER + 1
    with pytest.raises(ValueError, match=f"of order {MAX_TF_ORDER + 1}: at most order "
                                         f"{MAX_TF_ORDER}"):
        parse_tf("tf:1;" + ",".join(["1"] * (MAX_TF_ORDER + 2)))


@pytest.mark.parametrize("command", ["tune", "sweep"])
def test_a_200th_order_plant_is_refused_up_front(tmp_path, command):
    """Before: minutes of simulation, and (s+1)^200 called "open-loop unstable"."""
    plant = "tf:1;" + ",".join(str(math.comb(200, k)) for k in range(201))
    argv = ([command, "--plant", plant] if command == "tune" else
            [command, "--plants", plant, "--out", str(tmp_path / "o")])
    err = _error(_run(argv + ["--quiet"], tmp_path))
    assert err == (f"swarmpid {command}: error: plant tf: of order 200: at most order "
                   f"{MAX_TF_ORDER} (the roots of higher-order polynomials are not computed "
                   f"accurately)")


@pytest.mark.parametrize("plant, message", [
    ("motor", f"--window must be at most {MAX_WINDOW_SAMPLES} samples (2 s) for motor, "
              f"not 1e+308"),
    ("tf:1;1,1", f"--window must be at most {MAX_WINDOW_FACTOR} x the plant's default window "
                 f"(400 s) for tf:1;1,1, not 1e+308")])
def test_tune_window_is_bounded(tmp_path, plant, message):
    """Before: exit 0 with a meaningless result (later an OverflowError or a MemoryError)."""
    for extra in ([], ["--evaluate", "1,1,1"]):
        err = _error(_run(["tune", "--plant", plant, "--window", "1e308", "--quiet", *extra],
                          tmp_path))
        assert err == f"swarmpid tune: error: {message}"
    assert parse_plant("motor", window=0.5).n_steps == 5000          # inside: accepted


def test_sweep_jobs_are_capped(tmp_path):
    import os
    cap = MAX_JOBS_PER_CORE * (os.cpu_count() or 1)
    err = _error(_run(["sweep", "--jobs", "10000", "--out", str(tmp_path / "o")], tmp_path))
    assert err == (f"swarmpid sweep: error: --jobs must be at most {cap} ({MAX_JOBS_PER_CORE} "
                   f"per core of {os.cpu_count()}), not 10000")
    assert not (tmp_path / "o").exists()


def test_the_pool_never_starts_more_workers_than_tasks(monkeypatch):
    started = []

    class Pool:
        def __init__(self, max_workers):
            started.append(max_workers)
            self.futures = []

        def __enter__(self):
            return self

        def __exit__(self, *exc):
            return False

        def submit(self, fn, task):
            import concurrent.futures as cf
            fut = cf.Future()
            fut.set_result(fn(task))
            return fut

    monkeypatch.setattr(executors.cf, "ProcessPoolExecutor", Pool)
    assert executors.execute(abs, [-1, -2, -3], jobs=64) == [1, 2, 3]
    assert started == [3]
