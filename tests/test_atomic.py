"""tb/io/atomic.py: whole files or nothing, and no temporaries left by a writer killed with
SIGKILL once the same file is written again."""

import os
import signal
import subprocess
import sys

from tb.io.atomic import atomic_write, remove_stale_parts

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _dead_pid():
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    return p.pid


def test_a_write_removes_only_the_temporaries_of_dead_writers_of_that_file(tmp_path):
    dead = _dead_pid()
    sleeper = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        names = {f".core.v.{dead}.abc123.part": False,         # dead writer of core.v: removed
                 f".core.v.{sleeper.pid}.def456.part": True,   # a live writer's: kept
                 ".core.v.ghi789.part": True,                  # not the pattern: kept
                 f".other.v.{dead}.jkl.part": True,            # another file's: kept
                 f".core.v.{dead}.mno.txt": True}              # not a temporary: kept
        for name in names:
            (tmp_path / name).write_text("old")
        with atomic_write(tmp_path / "core.v") as f:
            f.write("module m; endmodule\n")
        assert (tmp_path / "core.v").read_text() == "module m; endmodule\n"
        left = {p.name for p in tmp_path.iterdir()}
        assert left == {"core.v"} | {n for n, keep in names.items() if keep}
    finally:
        sleeper.kill()
        sleeper.wait()


def test_remove_stale_parts_reports_what_it_removed_and_survives_a_missing_folder(tmp_path):
    dead = _dead_pid()
    (tmp_path / f".a.png.{dead}.x.part").write_text("")
    assert remove_stale_parts(str(tmp_path), "a.png") == [f".a.png.{dead}.x.part"]
    assert remove_stale_parts(str(tmp_path), "a.png") == []
    assert remove_stale_parts(str(tmp_path / "nowhere"), "a.png") == []


def test_the_temporary_of_a_writer_killed_with_sigkill_goes_with_the_next_write(tmp_path):
    target = tmp_path / "out.v"
    code = ("import sys, time; sys.path.insert(0, sys.argv[2]);"
            "from tb.io.atomic import atomic_write\n"
            "with atomic_write(sys.argv[1]) as f:\n"
            "    f.write('half'); f.flush(); print('writing', flush=True); time.sleep(60)\n")
    p = subprocess.Popen([sys.executable, "-c", code, str(target), ROOT],
                         stdout=subprocess.PIPE, text=True)
    try:
        assert p.stdout.readline().strip() == "writing"
        os.kill(p.pid, signal.SIGKILL)
        p.wait()
    finally:
        if p.poll() is None:
            p.kill()
        p.stdout.close()
    parts = [n.name for n in tmp_path.iterdir()]
    assert len(parts) == 1 and parts[0].startswith(f".out.v.{p.pid}.") and not target.exists()
    with atomic_write(target) as f:
        f.write("whole\n")
    assert [n.name for n in tmp_path.iterdir()] == ["out.v"] and target.read_text() == "whole\n"
