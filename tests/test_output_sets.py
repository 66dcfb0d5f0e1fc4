"""Whole-run output sets (issue 16): a run's files in ``--out`` are replaced together or not at
all, temporaries live inside ``--out``, and one run at a time writes into a folder.

The protocol (``tb/io/output_set.py``) is tested in-process first: the commit, a failed run, a
commit cut short half-way (what SIGKILL or a power loss would leave) finished by the next run,
stale staging folders, the lock, signals deferred during the commit, symlinks. Then as a user
meets it, in subprocesses: two runs into one folder, an unwritable ``--out``, and SIGTERM /
SIGKILL sent at seeded random points of ``scenario`` and ``demo`` runs, after each of which
``--out`` must hold the previous complete set byte for byte or a complete new one, with nothing
in the system temp folder; the next run leaves no debris. The default run tries 3 times per
scenario and twice per demo; ``-m slow`` 21 times each.
"""

import json
import os
import random
import re
import signal
import subprocess
import sys
import threading
import time

import pytest

import tb.io.output_set as output_set
from tb.io.output_set import OutputBusy, OutputSet, OutputSetError
from tests.test_bad_input import SWARMPID, _run

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _visible(out):
    """``{name: bytes}`` of the files in ``out`` (not the hidden .swarmpid)."""
    return {p: open(os.path.join(out, p), "rb").read() for p in sorted(os.listdir(out))
            if p != ".swarmpid"}


def _commit(out, files, key="k"):
    """One run that writes ``files`` ({name: bytes}) as set ``key``."""
    with OutputSet(out) as outs:
        outs.prepare(files)
        for name, data in files.items():
            with open(outs.stage(name), "wb") as f:
                f.write(data)
        outs.commit({key: list(files)})


# -- the protocol, in-process --------------------------------------------------------------

def test_a_commit_replaces_its_set_and_leaves_other_files(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "mine.txt").write_text("the user's")
    _commit(out, {"a.vcd": b"old a", "a.json": b"old j", "a.png": b"old p"}, key="a")
    _commit(out, {"b.vcd": b"b"}, key="b")
    _commit(out, {"a.vcd": b"new a", "a.json": b"new j"}, key="a")     # no a.png this time
    # a.png went with the old set of key "a"; b and the user's file are untouched
    assert _visible(out) == {"a.json": b"new j", "a.vcd": b"new a", "b.vcd": b"b",
                             "mine.txt": b"the user's"}
    assert sorted(os.listdir(out / ".swarmpid")) == ["lock", "sets.json"]


def test_a_run_that_fails_before_its_commit_changes_nothing(tmp_path):
    out = tmp_path / "out"
    _commit(out, {"a.vcd": b"old a", "a.json": b"old j"})
    before = _visible(out)
    with pytest.raises(KeyboardInterrupt):
        with OutputSet(out) as outs:
            with open(outs.stage("a.vcd"), "wb") as f:
                f.write(b"new a")
            with open(os.path.join(outs.work, "digital.vcd"), "wb") as f:
                f.write(b"x" * 1000)
            raise KeyboardInterrupt
    assert _visible(out) == before
    assert sorted(os.listdir(out / ".swarmpid")) == ["lock", "sets.json"]


def test_a_full_disk_while_staging_names_the_folder_and_changes_nothing(tmp_path):
    # found by a hostile-input run: ENOSPC in a scenario's VCD writer said only
    # "[Errno 28] No space left on device", since a failed write names no file
    out = tmp_path / "out"
    _commit(out, {"a.vcd": b"old a"})
    before = _visible(out)
    with pytest.raises(OutputSetError) as err:
        with OutputSet(out) as outs:
            with open(outs.stage("a.vcd"), "wb") as f:
                f.write(b"new a")
            raise OSError(28, "No space left on device")
    assert str(err.value) == (f"--out {out}: No space left on device while writing the run's "
                              f"outputs; nothing in it was replaced")
    assert _visible(out) == before
    assert sorted(os.listdir(out / ".swarmpid")) == ["lock", "sets.json"]


def test_a_commit_cut_short_is_finished_by_the_next_run(tmp_path, monkeypatch):
    """os.replace fails after moving one file (as if the process died there): the journal
    holds the rest, and the next run into the folder moves it before anything else."""
    out = tmp_path / "out"
    _commit(out, {"a.gtkw": b"old g", "a.json": b"old j", "a.vcd": b"old v"})
    real, calls = os.replace, []

    def dying_replace(src, dst):
        calls.append(dst)
        if len(calls) == 2:
            raise SystemExit("killed")          # not an OSError: nothing may catch it
        real(src, dst)

    monkeypatch.setattr(output_set.os, "replace", dying_replace)
    with pytest.raises(SystemExit):
        _commit(out, {"a.gtkw": b"new g", "a.json": b"new j", "a.vcd": b"new v"})
    monkeypatch.setattr(output_set.os, "replace", real)
    # on disk now: one new file, two in the journal (the commit point was passed)
    assert os.path.isdir(out / ".swarmpid" / "commit")
    assert _visible(out)["a.gtkw"] == b"new g" and _visible(out)["a.json"] == b"old j"
    with OutputSet(out):
        pass
    assert _visible(out) == {"a.gtkw": b"new g", "a.json": b"new j", "a.vcd": b"new v"}
    assert sorted(os.listdir(out / ".swarmpid")) == ["lock", "sets.json"]


def _lock_holder(out):
    """Another process holding ``out``'s output set (the lock) until it is killed; returned
    once it holds it."""
    holder = subprocess.Popen(
        [sys.executable, "-c", "import time; from tb.io.output_set import OutputSet\n"
         f"with OutputSet({str(out)!r}):\n    print('held', flush=True); time.sleep(60)"],
        cwd=ROOT, stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
    except BaseException:
        holder.kill()
        raise
    return holder


def test_stale_staging_and_old_part_files_are_removed_at_the_start(tmp_path):
    out = tmp_path / "out"
    (out / ".swarmpid" / "run-99999-dead" / "work").mkdir(parents=True)
    (out / ".swarmpid" / "run-99999-dead" / "work" / "digital.vcd").write_bytes(b"x" * 10 ** 5)
    (out / ".a.vcd.k3j_x9qz.part").write_bytes(b"half")           # an older version's
    (out / ".other.v.abcdefgh.part").write_bytes(b"not ours")      # verilog -o's, maybe live
    with OutputSet(out) as outs:
        assert sorted(os.listdir(out / ".swarmpid")) == ["lock", os.path.basename(outs.run_dir)]
        outs.prepare(["a.vcd"])
        assert sorted(os.listdir(out)) == [".other.v.abcdefgh.part", ".swarmpid"]


def test_one_run_at_a_time_and_the_lock_dies_with_its_process(tmp_path):
    out = tmp_path / "out"
    holder = _lock_holder(out)
    try:
        with pytest.raises(OutputBusy, match=rf"another swarmpid run \(pid {holder.pid}\)"):
            with OutputSet(out):
                pass
        holder.kill()                 # SIGKILL: no clean-up ran, the OS drops the lock
        holder.wait(timeout=30)
    finally:
        holder.kill()
    with OutputSet(out) as outs:      # free again; the dead run's staging folder is gone
        assert sorted(os.listdir(out / ".swarmpid")) == ["lock", os.path.basename(outs.run_dir)]


def test_signals_wait_for_the_end_of_a_commit(tmp_path, monkeypatch):
    """SIGTERM arriving while the files move: the commit completes, then the signal acts."""
    out = tmp_path / "out"
    _commit(out, {"a.json": b"old j", "a.vcd": b"old v"})
    real = os.replace

    def replace_and_signal(src, dst):
        real(src, dst)
        os.kill(os.getpid(), signal.SIGTERM)

    class Terminated(Exception):
        pass

    def handler(signum, frame):
        raise Terminated

    previous = signal.signal(signal.SIGTERM, handler)
    try:
        monkeypatch.setattr(output_set.os, "replace", replace_and_signal)
        with pytest.raises(Terminated):
            _commit(out, {"a.json": b"new j", "a.vcd": b"new v"})
    finally:
        signal.signal(signal.SIGTERM, previous)
    assert _visible(out) == {"a.json": b"new j", "a.vcd": b"new v"}


def test_a_symlinked_output_is_replaced_and_its_target_kept(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    target = tmp_path / "elsewhere.json"
    target.write_text("precious")
    os.symlink(target, out / "a.json")
    _commit(out, {"a.json": b"new"})
    assert not os.path.islink(out / "a.json") and (out / "a.json").read_bytes() == b"new"
    assert target.read_text() == "precious"


def test_a_folder_in_the_way_and_a_file_as_out_are_refused_before_any_work(tmp_path):
    (tmp_path / "out" / "a.json").mkdir(parents=True)
    with pytest.raises(OutputSetError, match="a.json is a folder"):
        with OutputSet(tmp_path / "out") as outs:
            outs.prepare(["a.json"])
    (tmp_path / "f").write_text("")
    with pytest.raises(OutputSetError, match="exists and is not a folder"):
        with OutputSet(tmp_path / "f"):
            pass


# -- the commands, in subprocesses ----------------------------------------------------------

SHORT = {"name": "short", "channels": ["motor"], "mode": "replica",
         "pso": {"particles": 2, "iterations": 2, "seed": 5}, "window": 20,
         "events": [{"at": 1, "channel": "motor", "disturbance": "load"}], "duration": 4}


def _scenario_files(tmp_path):
    """Two variants of a short scenario with the same name (4 and 5 t.e.): their sets can be
    told apart by the summary's ticks and the VCD's last time."""
    paths = {}
    for duration in (4, 5):
        path = tmp_path / f"short{duration}.json"
        path.write_text(json.dumps(dict(SHORT, duration=duration)))
        paths[duration] = str(path)
    return paths


def test_a_second_run_into_the_same_out_is_refused(tmp_path):
    out = tmp_path / "out"
    holder = _lock_holder(out)
    try:
        proc = _run(["scenario", _scenario_files(tmp_path)[4], "--out", str(out)], tmp_path)
    finally:
        holder.kill()
        holder.wait(timeout=30)
    assert proc.returncode == 2
    assert proc.stderr.splitlines() == [
        f"swarmpid scenario: error: --out {out}: another swarmpid run (pid {holder.pid}) is "
        f"writing into this folder; wait for it to end or give another folder"]
    assert _visible(out) == {}


@pytest.mark.parametrize("argv", [
    ["scenario", "FILE"], ["demo", "--particles", "2", "--iterations", "2"],
    ["sweep", "--seeds", "1", "--quiet"]], ids=["scenario", "demo", "sweep"])
def test_an_unwritable_out_is_found_before_the_run(tmp_path, argv):
    blocker = tmp_path / "file"
    blocker.write_text("")
    argv = [_scenario_files(tmp_path)[4] if a == "FILE" else a for a in argv]
    t = time.monotonic()
    proc = _run(argv + ["--out", str(blocker / "sub")], tmp_path)
    assert proc.returncode == 2
    assert proc.stderr.splitlines() == [
        f"swarmpid {argv[0]}: error: --out {blocker / 'sub'}: cannot write in {blocker.parent} "
        f"(Not a directory)"]
    assert time.monotonic() - t < 30            # no simulation ran (it would print ticks)


# -- signals at random points ----------------------------------------------------------------

def _state(out):
    """``(visible files, hidden entries)`` of an output folder."""
    hidden = sorted(os.listdir(os.path.join(out, ".swarmpid"))) \
        if os.path.isdir(os.path.join(out, ".swarmpid")) else []
    return _visible(out) if os.path.isdir(out) else {}, hidden


def _vcd_end_us(data):
    """The last ``#time`` of a VCD, in microseconds (the bridge's clock period)."""
    text = data.decode()
    number, unit = re.match(r"\s*(\d+)\s*([munpf]?s)",
                            text.split("$timescale", 1)[1]).groups()
    per_us = {"s": 1e6, "ms": 1e3, "us": 1.0, "ns": 1e-3, "ps": 1e-6, "fs": 1e-9}[unit]
    last = [line for line in text.splitlines() if line.startswith("#")][-1]
    return round(int(last[1:]) * int(number) * per_us)


def _is_new_scenario_set(files, old, duration, out):
    """All four files of the ``duration`` variant, each newer than the old set's."""
    if sorted(files) != ["short.gtkw", "short.json", "short.png", "short.vcd"]:
        return False
    summary = json.loads(files["short.json"])
    te = summary["time_equivalent_ticks"]
    return (summary["ticks"] == duration * te
            and summary["vcd"] == os.path.join(out, "short.vcd")
            and _vcd_end_us(files["short.vcd"]) == duration * te       # 1 us ticks
            and f'[dumpfile] "{os.path.join(out, "short.vcd")}"'.encode() in files["short.gtkw"]
            and files["short.png"].startswith(b"\x89PNG")
            and all(files[n] != old.get(n) for n in ("short.json", "short.vcd")))


def _is_new_demo_set(files, old, seed, out):
    from tb.app.demo import FILES
    if sorted(files) != sorted(FILES):
        return False
    summary = json.loads(files["summary.json"])
    return (summary["pso"]["seed"] == seed
            and all(f.startswith(str(out)) for f in summary["files"])
            and all(files[n] != old.get(n) for n in FILES if n.endswith((".vcd", ".json")))
            and all(files[n].startswith(b"\x89PNG") for n in FILES if n.endswith(".png")))


def _run_until(argv, env, marker, delay, sig):
    """Start ``argv``; ``delay`` s after it prints a stderr line holding ``marker`` (None: after
    the start) send ``sig`` (None: let it finish). Returns ``(process, stderr)``."""
    proc = subprocess.Popen(argv, cwd=ROOT, env=env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True)
    lines, seen = [], threading.Event()

    def read():
        for line in proc.stderr:
            lines.append(line)
            if marker is not None and marker in line:
                seen.set()
        seen.set()                                  # ended without it: nothing to wait for

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    try:
        if sig is not None:
            if marker is not None:
                seen.wait(timeout=600)
            try:
                proc.wait(timeout=delay)
            except subprocess.TimeoutExpired:
                proc.send_signal(sig)
        proc.wait(timeout=600)
        reader.join(timeout=60)
    finally:
        proc.kill()
    return proc, "".join(lines)


def _interrupt_loop(tmp_path, tries, argv_of, is_new, variants, start, points, seed):
    """Run ``argv_of(variant)`` ``tries`` times, each stopped by SIGTERM (the second of every
    four by SIGHUP, the fourth by SIGKILL) at a seeded random point, the last one left to
    finish; check the folder after
    each: the set before, byte for byte, or ``is_new(files, old, variant, out)``. Each try runs
    the variant that is not in the folder (``start`` at first), so that the sets differ.

    A point is one of ``points`` (``(stderr marker or None, most seconds after it)``, the
    marker a progress line of a phase of the run) and a uniform delay after it: points follow
    the run's phases however fast the machine is."""
    rng = random.Random(seed)
    out, tmpdir = tmp_path / "out", tmp_path / "tmp"
    tmpdir.mkdir()
    env = {k: v for k, v in os.environ.items() if k != "SWARMPID_DEBUG"}
    env.update(TMPDIR=str(tmpdir), PYTHONPATH=ROOT)
    current = start                 # the variant of the set in the folder
    seen = {"old": 0, "new": 0}
    for i in range(tries):
        files_before, _ = _state(out)
        variant = next(v for v in variants if v != current)
        last = i == tries - 1
        sig = None if last else signal.SIGKILL if i % 4 == 3 else \
            signal.SIGHUP if i % 4 == 1 else signal.SIGTERM
        marker, most = rng.choice(points)
        delay = rng.uniform(0, most)
        proc, err = _run_until(SWARMPID + argv_of(variant) + ["--out", str(out)], env, marker,
                               delay, sig)
        where = (f"try {i}: {sig and sig.name} {delay:.2f} s after {marker!r}, status "
                 f"{proc.returncode}: {err[-500:]}")
        if last:
            assert proc.returncode == 0, where
        elif sig in (signal.SIGTERM, signal.SIGHUP):
            # 128 + signal with the handler in place; -signal while Python still imports
            # (nothing written)
            assert proc.returncode in (0, 128 + sig, -sig), where
        else:
            assert proc.returncode in (0, -signal.SIGKILL), where
        files, hidden = _state(out)
        if "commit" in hidden:          # SIGKILL inside the commit: it counts as done, and
            with OutputSet(out):        # the next run finishes it; do that now to look at it
                pass
            files, hidden = _state(out)
        if files == files_before:
            seen["old"] += 1
        else:
            assert is_new(files, files_before, variant, str(out)), where
            seen["new"] += 1
            current = variant
        assert os.listdir(tmpdir) == [], where           # nothing in the system temp folder
        if proc.returncode != -signal.SIGKILL:
            # (a killed run's staging folder stays until a run gets far enough to remove it)
            assert not [h for h in hidden if h.startswith(f"run-{proc.pid}-")], where
            assert not [p for p in os.listdir(out) if p.endswith(".part")], where
    assert seen["new"] >= 1
    # the last run finished: no debris of the killed ones
    assert sorted(os.listdir(out / ".swarmpid")) == ["lock", "sets.json"]
    assert not [p for p in os.listdir(out) if p.endswith(".part")]
    return seen


#: (stderr marker, most seconds after it) of the signal points: the start (imports, checks),
#: the simulation, its end (the waves, the JSON, the commit: 0.5 s after "(100 %)" on an idle
#: machine, 1.2 s with another run beside it) and after the commit ("wrote ...")
SCENARIO_POINTS = [(None, 3.0), ("tick 0/", 1.0), ("(100 %)", 1.5), ("(100 %)", 0.4),
                   ("wrote ", 0.3)]
#: the start, each of the three runs, the figures, the summary and the commit
#: (the figures to the end take ~3 s, twice that on a loaded machine)
DEMO_POINTS = [(None, 4.0), ("[1/3]", 3.0), ("[2/3]", 4.0), ("[3/3]", 8.0), ("figures", 4.0),
               ("figures", 8.0), ("figures", 12.0), ("figures", 20.0), ("figures", 20.0)]


def _scenario_loop(tmp_path, tries):
    paths = _scenario_files(tmp_path)
    out = tmp_path / "out"
    # the old set: a complete earlier run of the 4 t.e. variant
    assert _run(["scenario", paths[4], "--out", str(out)], tmp_path).returncode == 0
    return _interrupt_loop(tmp_path, tries, lambda v: ["scenario", paths[v]],
                           _is_new_scenario_set, (4, 5), 4, SCENARIO_POINTS, seed=16)


def _demo_loop(tmp_path, tries):
    from tb.app.demo import FILES
    out = tmp_path / "out"
    out.mkdir()
    for name in FILES:                      # stand-ins for an earlier run's set
        (out / name).write_bytes(f"OLD {name}\n".encode())
    return _interrupt_loop(
        tmp_path, tries, lambda v: ["demo", "--particles", "2", "--iterations", "2", "--mode",
                                    "replica", "--seed", str(v)],
        _is_new_demo_set, (1, 2), None, DEMO_POINTS, seed=1616)


def test_scenario_interrupted_at_random_points_keeps_a_whole_set(tmp_path):
    _scenario_loop(tmp_path, 3)


def test_demo_interrupted_at_random_points_keeps_a_whole_set(tmp_path):
    # one interrupted demo and one that finishes (each demo is ~20-50 s of the default run);
    # the 21-try loop is under -m slow
    _demo_loop(tmp_path, 2)


@pytest.mark.slow
def test_scenario_interrupted_20_times(tmp_path):
    seen = _scenario_loop(tmp_path, 21)
    assert seen["old"] >= 3 and seen["new"] >= 3, seen       # both outcomes were exercised


@pytest.mark.slow
def test_demo_interrupted_20_times(tmp_path):
    seen = _demo_loop(tmp_path, 21)
    assert seen["old"] >= 3 and seen["new"] >= 2, seen      # the last run is one of the new
