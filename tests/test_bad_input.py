"""Bad input catalogue for the ``swarmpid`` CLI (issue 8), and atomic output files.

Every case runs ``python -m tb.app.cli ...`` in a process of its own and must end with exit
status 2 and exactly one line on stderr, no traceback, nothing else (warnings at exit included).
In the default run those processes are forked by :mod:`tests.cli_server` after the start-up
common to every run (the imports, ~2 s a process); a sample also runs in fresh interpreters
(and must answer exactly as the forked ones), and ``-m slow`` runs every case in a fresh
interpreter too. Two kinds of cases:

* generic ones, built from :data:`tb.app.cli.COMMANDS` and each command's own argparse parser when
  this module is collected, so commands added later are covered: an unknown option, a missing
  required argument, a bad value for every option that converts its value (int, float, or a
  custom type that rejects ``#bad#``) or has choices;
* a catalogue per command: out-of-range parameters, missing/unreadable/wrong-kind files,
  malformed VCD files, impossible combinations. Cases for commands that are not registered
  (yet) are skipped.

Atomic output: a run that fails while writing (an ``OSError`` half-way through a file, or an
interrupt) leaves no partial file and no temporary behind, and a good earlier file is kept.
"""

import errno
import gzip
import json
import os
import stat
import subprocess
import sys
import threading
import time

import pytest

import tb.io.atomic
import tb.app.cli
from tb.app.cli import COMMANDS, build_parser
from tests.cli_server import cli_env, run_cli

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SWARMPID = [sys.executable, "-m", "tb.app.cli"]

GOOD_VCD = """$timescale 1 ns $end
$scope module top $end
$var wire 1 ! clk $end
$var wire 4 " cnt [3:0] $end
$var real 64 # v $end
$upscope $end
$enddefinitions $end
#0
$dumpvars
0!
b0000 "
r0.5 #
$end
#10
1!
b0001 "
r1.5 #
#20
0!
"""

#: malformed VCD files: name -> contents (bytes)
BAD_VCDS = {
    "empty.vcd": b"",
    "garbage.vcd": bytes(range(256)) * 2,
    "bad_utf8.vcd": b"\xff\xfe\x00\x81 not text\n$enddefinitions $end\n",
    "truncated.vcd": GOOD_VCD[:60].encode(),
    "bad_timescale.vcd": GOOD_VCD.replace("1 ns", "3 parsecs").encode(),
    "bad_timestamp.vcd": GOOD_VCD.replace("#10", "#abc").encode(),
    "backwards.vcd": GOOD_VCD.replace("#20", "#5").encode(),
    "undeclared.vcd": GOOD_VCD.replace("1!\n", "1%\n").encode(),
    "bad_real.vcd": GOOD_VCD.replace("r1.5 #", "rxyz #").encode(),
    "bad_vector.vcd": GOOD_VCD.replace('b0001 "', 'b00012 "').encode(),
    "no_enddefinitions.vcd": GOOD_VCD.replace("$enddefinitions $end\n", "").encode(),
    "bad_var.vcd": GOOD_VCD.replace("$var wire 1 ! clk $end", "$var wire ! clk $end").encode(),
    "unclosed_scope.vcd": GOOD_VCD.replace("$upscope $end\n", "").encode(),
    "no_end_keywords.vcd": GOOD_VCD.replace(" $end", "").encode(),
    "fake_gzip.vcd": b"\x1f\x8b this is not gzip",
    "corrupt.vcd.gz": gzip.compress(GOOD_VCD.encode())[:40],
    "gzip_of_garbage.vcd.gz": gzip.compress(bytes(range(256))),
    "huge_comment.vcd": b"$comment " + b"x" * 2_000_000,
}


def _run(argv, cwd, timeout=120, fresh=False):
    """``python -m tb.app.cli ARGV`` in ``cwd``: a ``CompletedProcess`` (text stdout, stderr).

    ``fresh``: in a new interpreter (``subprocess.run``); else in a child that the fork server
    of :mod:`tests.cli_server` forks after the common start-up (the same process otherwise)."""
    if not fresh:
        return run_cli(argv, cwd, timeout=timeout)
    return subprocess.run(SWARMPID + list(argv), capture_output=True, text=True,
                          timeout=timeout, cwd=cwd, env=cli_env())


#: the ``fresh`` argument of :func:`_run` for the parametrised catalogues: served by the fork
#: server in the default run, fresh interpreters under ``-m slow``
RUNNERS = [pytest.param(False, id="forked"),
           pytest.param(True, id="fresh", marks=pytest.mark.slow)]


def _assert_one_line_status_2(proc, argv):
    lines = proc.stderr.splitlines()
    assert proc.returncode == 2, (argv, proc.returncode, proc.stderr[-2000:])
    assert "Traceback" not in proc.stderr, (argv, proc.stderr[-2000:])
    assert len(lines) == 1 and lines[0].strip(), (argv, proc.stderr[-2000:])
    assert lines[0].startswith("swarmpid"), (argv, lines[0])


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("inputs")
    (d / "good.vcd").write_text(GOOD_VCD)
    for name, data in BAD_VCDS.items():
        (d / name).write_bytes(data)
    (d / "a_directory.vcd").mkdir()
    (d / "a_file").write_text("not a directory\n")
    unreadable = d / "unreadable.vcd"
    unreadable.write_text(GOOD_VCD)
    unreadable.chmod(0)
    return d


def _unreadable(files):
    # root reads a mode-000 file; a file whose read fails is the portable stand-in then
    if os.geteuid() != 0:
        return str(files / "unreadable.vcd")
    if os.path.exists("/proc/self/mem"):
        return "/proc/self/mem"        # open succeeds, read fails with EIO
    pytest.skip("running as root without /proc: no unreadable file available")


# --------------------------------------------------------------------------------------------
# generic cases from the parsers


def _subparsers():
    parser = build_parser()
    for action in parser._actions:
        if action.__class__.__name__ == "_SubParsersAction":
            return dict(action.choices)
    return {}


def _rejects(converter, text):
    try:
        converter(text)
    except Exception:
        return True
    return False


def _generic_cases():
    # (no arguments at all print the whole help, status 2: tests/test_cli.py)
    cases = [(["no-such-command"], "unknown command"),
             (["--no-such-option"], "unknown top-level option")]
    for name, sub in sorted(_subparsers().items()):
        if name not in COMMANDS:
            continue
        cases.append(([name, "--no-such-option"], f"{name}: unknown option"))
        cases.append(([name, "--no-such-option=1", "extra-positional-1", "extra-2", "extra-3"],
                      f"{name}: junk arguments"))
        required = [a for a in sub._actions
                    if (not a.option_strings and a.nargs not in ("?", "*"))
                    or getattr(a, "required", False) and a.option_strings]
        if required:
            cases.append(([name], f"{name}: missing required argument"))
        missing = empty = False
        for a in sub._actions:
            if not a.option_strings or a.nargs == 0 or a.dest == "help":
                continue
            opt = max(a.option_strings, key=len)
            if a.choices:
                cases.append(([name, opt, "not-a-choice"], f"{name} {opt}: bad choice"))
            elif a.type is not None and _rejects(a.type, "#bad#"):
                cases.append(([name, opt, "#bad#"], f"{name} {opt}: bad value"))
                if not empty and _rejects(a.type, ""):
                    cases.append(([name, f"{opt}="], f"{name} {opt}: empty value"))
                    empty = True
            if a.nargs is None and not missing:
                cases.append(([name, opt], f"{name} {opt}: value missing"))
                missing = True
    return cases


GENERIC = _generic_cases()


@pytest.mark.parametrize("fresh", RUNNERS)
@pytest.mark.parametrize("argv, what", GENERIC, ids=[w for _, w in GENERIC])
def test_generic_bad_input(argv, what, files, fresh):
    _assert_one_line_status_2(_run(argv, files, fresh=fresh), argv)


def test_generic_cases_cover_every_command():
    covered = {argv[0] for argv, _ in GENERIC if argv and argv[0] in COMMANDS}
    assert covered == set(COMMANDS)


# --------------------------------------------------------------------------------------------
# the catalogue

BIG = "99999999999999999999"

VERILOG = [
    ["--channels", "0"], ["--channels", "17"], ["--channels", "-1"], ["--channels", "1e3"],
    ["--channels", "3", "--pid-blocks", "4"], ["--pid-blocks", "0"],
    ["--gain-bits", "1"], ["--gain-bits", "9"], ["--gain-bits", "4.5"],
    ["--t-o", "0"], ["--t-o", "-5"], ["--t-o", BIG], ["--settle", "0"], ["--settle", "100"],
    ["--max-retunes", "0"], ["--max-retunes", BIG],
    ["--sample-div", "0"], ["--sample-div", "1,2"], ["--sample-div", "2,x"],
    ["--input-sync", "1"], ["--input-sync", "5"],
    ["--sample-div", "0,1,1"], ["--sample-div", "-1"], ["--sample-div", BIG],
    ["--particles", "0"], ["--particles", "65"], ["--iterations", "0"],
    ["--iterations", "256"], ["--iterations", BIG], ["--seed", "0"], ["--seed", "65536"],
    ["--stall-iterations", "-1"], ["--stall-iterations", "256"],
    ["--window", "0"], ["--window", "2000000"], ["--window", BIG],
    ["--preset", "slow"], ["--tuner", "offchip"], ["--fitness", "adc"],
    ["--skip-unmoved", "maybe"],
    ["-o", "{files}/a_directory.vcd"], ["-o", "{files}/a_file/core.v"],
    ["-o", "{files}/no/such/dir/core.v"],
]

#: cases that violate the one-line rule, with the reason (none since the t_o and max_retunes
#: upper limits); strict xfail, so a fix makes them pass and they must then be un-marked
VERILOG_XFAIL = {}

DEMO = [
    ["--particles", "0"], ["--particles", "65"], ["--particles", "x"],
    ["--iterations", "0"], ["--iterations", "256"], ["--iterations", BIG],
    ["--seed", "0"], ["--seed", "70000"], ["--mode", "bogus"],
    ["--out", "{files}/a_file"], ["--out", "{files}/a_file/sub"],
]

WAVES = ([[name] for name in BAD_VCDS] + [
    ["{files}/no_such_file.vcd"], ["{files}/a_directory.vcd"], ["{unreadable}"],
    ["good.vcd", "--at", "12parsecs"], ["good.vcd", "--at", ","], ["good.vcd", "--at", "-3ns"],
    ["good.vcd", "--at", "5ns", "--from", "0"], ["good.vcd", "--step", "0"],
    ["good.vcd", "--step", "1fs"], ["good.vcd", "--from", "20ns", "--to", "10ns"],
    ["good.vcd", "--from", "1ns,2ns"], ["good.vcd", "--signals", ","],
    ["good.vcd", "--signals", "nomatch", "--at", "1ns"], ["good.vcd", "--unit", "parsec"],
    ["good.vcd", "--radix", "oct"], ["good.vcd", "extra.vcd"],
    ["bad_real.vcd", "--at", "15ns"], ["backwards.vcd", "--at", "15ns"],
    ["undeclared.vcd", "--from", "0", "--to", "20ns"],
])

TUNE = [
    [], ["--plant", "bogus"], ["--plant", "tf:1;0"], ["--plant", "tf:a;b"], ["--plant", "tf:"],
    ["--plant", "tf:1;1,1;delay=-1"], ["--plant", "motor", "--seed", "0"],
    ["--plant", "motor", "--gain-bits", "1"], ["--plant", "motor", "--gain-bits", "9"],
    ["--plant", "motor", "--particles", "0"], ["--plant", "motor", "--iterations", "0"],
    ["--plant", "motor", "--init", "1,2"], ["--plant", "motor", "--init", "16,0,0"],
    ["--plant", "motor", "--window", "-1"], ["--plant", "motor", "--kp-max", "-1"],
    ["--plant", "motor", "--scenario", "bogus"], ["--plant", "motor", "--mode", "bogus"],
    ["--plant", "motor", "--sensor-noise", "-1"], ["--plant", "motor", "--sensor-noise", "nan"],
    ["--plant", "motor", "--noise-seed", "3"],
    ["--plant", "motor", "--mode", "online", "--sensor-ripple"],
]

CATALOGUE = ([("verilog", a) for a in VERILOG] + [("demo", a) for a in DEMO]
             + [("waves", a) for a in WAVES] + [("tune", a) for a in TUNE])


def _case_id(case):
    cmd, args = case
    return " ".join([cmd] + [a.replace("{files}/", "") for a in args])[:80]


def _marks(case):
    cmd, args = case
    reason = VERILOG_XFAIL.get(tuple(args)) if cmd == "verilog" else None
    return [pytest.mark.xfail(strict=True, reason=reason)] if reason else []


def _catalogue_argv(cmd, args, files):
    unreadable = _unreadable(files) if "{unreadable}" in args else None
    return [cmd] + [a.replace("{files}", str(files)).replace("{unreadable}", unreadable or "")
                    for a in args]


@pytest.mark.parametrize("fresh", RUNNERS)
@pytest.mark.parametrize("cmd, args", [pytest.param(*c, marks=_marks(c), id=_case_id(c))
                                       for c in CATALOGUE])
def test_catalogue(cmd, args, files, fresh):
    if cmd not in COMMANDS:
        pytest.skip(f"{cmd!r} is not registered in tb.app.cli.COMMANDS yet")
    argv = _catalogue_argv(cmd, args, files)
    before = sorted(os.listdir(files))
    _assert_one_line_status_2(_run(argv, files, fresh=fresh), argv)
    # nothing written next to the inputs, no temporary left behind
    assert sorted(os.listdir(files)) == before


#: cases run in fresh interpreters in the default run as well: one of each kind (an unknown
#: command, a missing argument, a parameter a block rejects, a missing file, a malformed file,
#: a bad plant), across the commands; a fresh interpreter must give the forked child's answer
#: exactly
FRESH_SAMPLE = [
    ["no-such-command"], ["scenario"], ["verilog", "--channels", "0"],
    ["waves", "{files}/no_such_file.vcd"], ["waves", "garbage.vcd"], ["tune", "--plant", "bogus"],
]


@pytest.mark.parametrize("argv", FRESH_SAMPLE, ids=[" ".join(a) for a in FRESH_SAMPLE])
def test_a_fresh_interpreter_answers_as_the_forked_child(argv, files):
    argv = _catalogue_argv(argv[0], argv[1:], files)
    fresh, forked = _run(argv, files, fresh=True), _run(argv, files)
    _assert_one_line_status_2(fresh, argv)
    assert (forked.returncode, forked.stdout, forked.stderr) == \
        (fresh.returncode, fresh.stdout, fresh.stderr)


def test_catalogue_size():
    # the issue-8 report quotes these numbers
    assert len(CATALOGUE) == 43 + 11 + 37 + 21
    assert len(GENERIC) >= 35


# --------------------------------------------------------------------------------------------
# atomic output files


class _FailingFile:
    """A file object that writes ``budget`` bytes and then fails like a full disk (or is
    interrupted)."""

    def __init__(self, f, budget, exc):
        self._f, self._budget, self._exc = f, budget, exc

    def write(self, data):
        if len(data) >= self._budget:
            self._f.write(data[:self._budget])
            self._f.flush()
            raise self._exc
        self._budget -= len(data)
        return self._f.write(data)

    def __getattr__(self, name):
        return getattr(self._f, name)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return self._f.__exit__(*exc)


def _fail_nth_atomic_write(monkeypatch, n, budget=100, exc=None):
    """Make the n-th (1-based) temporary file that :mod:`tb.io.atomic` opens for writing fail
    after ``budget`` bytes (a full disk, or ``exc``)."""
    exc = exc or OSError(errno.ENOSPC, "No space left on device")
    seen = []
    real_open = open

    def counting_open(path, mode="r", *args, **kwargs):
        f = real_open(path, mode, *args, **kwargs)
        if "w" in mode and os.path.basename(path).endswith(".part"):
            seen.append(path)
            if len(seen) == n:
                return _FailingFile(f, budget, exc)
        return f

    monkeypatch.setattr(tb.io.atomic, "open", counting_open, raising=False)
    return seen


def _no_temporaries(folder):
    return [p for p in os.listdir(folder) if p.endswith(".part")]


@pytest.mark.parametrize("exc, status", [
    (OSError(errno.ENOSPC, "No space left on device"), 2), (KeyboardInterrupt(), 130)])
def test_verilog_failing_mid_write_keeps_the_good_file(tmp_path, monkeypatch, capsys, exc,
                                                       status):
    out = tmp_path / "core.v"
    assert tb.app.cli.main(["verilog", "-o", str(out)]) == 0
    good = out.read_bytes()
    _fail_nth_atomic_write(monkeypatch, 1, budget=5000, exc=exc)
    capsys.readouterr()
    assert tb.app.cli.main(["verilog", "-o", str(out), "--channels", "5"]) == status
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1
    assert out.read_bytes() == good
    assert _no_temporaries(tmp_path) == [] and os.listdir(tmp_path) == ["core.v"]


def test_verilog_to_a_new_file_that_fails_leaves_nothing(tmp_path, monkeypatch, capsys):
    _fail_nth_atomic_write(monkeypatch, 1, budget=1000)
    assert tb.app.cli.main(["verilog", "-o", str(tmp_path / "new.v")]) == 2
    assert os.listdir(tmp_path) == []


@pytest.fixture(scope="module")
def cached_scenarios(tmp_path_factory):
    """The demo's three scenario runs, small, computed once: (result, digital VCD bytes)."""
    from tb.app import scenarios
    small = dict(pso=dict(particles=4, iterations=3, seed=5), window=50)
    d = tmp_path_factory.mktemp("digital")
    cache = {}
    for name in ("momentary", "sustained", "contention"):
        path = d / f"{name}.vcd"
        res = getattr(scenarios, name)(vcd=str(path), **small)
        cache[name] = (res, path.read_bytes())
    return cache


def _fake_scenarios(monkeypatch, cache):
    from tb.app import demo

    def fake(name):
        def run(progress=False, vcd=None, **kwargs):
            res, digital = cache[name]
            with open(vcd, "wb") as f:
                f.write(digital)
            return res
        return run

    for name in cache:
        monkeypatch.setattr(demo.scenarios, name, fake(name))


DEMO_FILES = ["momentary.vcd", "momentary.gtkw", "sustained.vcd", "sustained.gtkw",
              "contention.vcd", "contention.gtkw", "fig8_momentary.png", "fig9_sustained.png",
              "fig10_gains.png", "fig4_swarm.png", "contention.png", "summary.json"]


def _complete(path):
    """Whether ``path`` is a whole file of its kind."""
    data = open(path, "rb").read()
    if path.endswith(".png"):
        return data.startswith(b"\x89PNG") and data.rstrip().endswith(b"IEND\xaeB`\x82")
    if path.endswith(".json"):
        json.loads(data)
        return True
    if path.endswith(".vcd"):
        from tb.io.vcd_read import read_vcd
        read_vcd(path, signals=[])
        return True
    if path.endswith(".gtkw"):
        return data.endswith(b"\n") and b"[dumpfile]" in data
    return False


#: the tests of cached_scenarios run on one pytest-xdist worker (--dist loadgroup,
#: pyproject.toml): the three scenario runs once per session, not once per worker
DEMO_GROUP = pytest.mark.xdist_group("test_bad_input.py::cached_scenarios")


@DEMO_GROUP
@pytest.mark.parametrize("where, exc, status", [
    ("sustained.vcd", OSError(errno.ENOSPC, "No space left on device"), 2),
    ("fig10_gains.png", KeyboardInterrupt(), 130),
    ("summary.json", OSError(errno.EIO, "Input/output error"), 2),
])
def test_demo_failing_mid_run_leaves_the_old_set(where, exc, status, tmp_path,
                                                 monkeypatch, capsys, cached_scenarios):
    # Earlier outputs ("GOOD ..." stand-ins) are in the folder; the new run fails half-way
    # through writing `where`. Every file must then be the old one, byte for byte (the set is
    # replaced as a whole or not at all); no temporary is left.
    _fake_scenarios(monkeypatch, cached_scenarios)
    out = tmp_path / "waves"
    out.mkdir()
    old = {name: f"GOOD {name}\n".encode() for name in DEMO_FILES}
    for name, data in old.items():
        (out / name).write_bytes(data)
    if where.endswith(".png"):
        import matplotlib.figure
        real = matplotlib.figure.Figure.savefig

        def savefig(self, fname, *args, **kwargs):
            real(self, fname, *args, **kwargs)
            if os.path.basename(str(fname)).startswith(f".{where}."):
                with open(fname, "r+b") as f:
                    f.truncate(1000)          # half a PNG on disk, then the interrupt
                raise exc

        monkeypatch.setattr(matplotlib.figure.Figure, "savefig", savefig)
    else:
        real_open = open

        def failing_open(path, mode="r", *args, **kwargs):
            f = real_open(path, mode, *args, **kwargs)
            if "w" in mode and os.path.basename(path).startswith(f".{where}."):
                return _FailingFile(f, 2000, exc)
            return f

        monkeypatch.setattr(tb.io.atomic, "open", failing_open, raising=False)
    assert tb.app.cli.main(["demo", "--out", str(out)]) == status
    err = capsys.readouterr().err.strip().splitlines()
    assert err and len(err[-1]) > 0
    if status == 2:
        assert err[-1].startswith("swarmpid demo: error:")
    assert _no_temporaries(out) == []
    # the files are replaced as one set (tb/io/output_set.py): a failed run leaves every old
    # file as it was, and no staging folder behind
    assert sorted(os.listdir(out)) == sorted(DEMO_FILES + [".swarmpid"])
    assert os.listdir(out / ".swarmpid") == ["lock"]
    for name in DEMO_FILES:
        assert (out / name).read_bytes() == old[name], name


@DEMO_GROUP
def test_demo_that_succeeds_replaces_every_file_whole(tmp_path, monkeypatch, capsys,
                                                      cached_scenarios):
    _fake_scenarios(monkeypatch, cached_scenarios)
    out = tmp_path / "waves"
    out.mkdir()
    for name in DEMO_FILES:
        (out / name).write_bytes(b"GOOD\n")
    assert tb.app.cli.main(["demo", "--out", str(out)]) == 0
    assert sorted(os.listdir(out)) == sorted(DEMO_FILES + [".swarmpid"])
    assert sorted(os.listdir(out / ".swarmpid")) == ["lock", "sets.json"]
    for name in DEMO_FILES:
        assert _complete(str(out / name)), name


def test_atomic_write_of_csv_text_is_all_or_nothing(tmp_path, monkeypatch):
    # No registered command writes CSV yet (tb/studies/sweep.py does); the helper they must use:
    path = tmp_path / "sweep.csv"
    path.write_text("a,b\n1,2\n")
    _fail_nth_atomic_write(monkeypatch, 1, budget=10)
    with pytest.raises(OSError):
        with tb.io.atomic.atomic_write(path) as f:
            f.write("a,b\n" + "3,4\n" * 1000)
    assert path.read_text() == "a,b\n1,2\n" and _no_temporaries(tmp_path) == []


def test_output_to_a_fifo_writes_through_it(tmp_path):
    fifo = tmp_path / "out.v"
    os.mkfifo(fifo)
    got = bytearray()
    done = threading.Event()

    def reader():
        fd = os.open(fifo, os.O_RDONLY | os.O_NONBLOCK)
        deadline = time.monotonic() + 60
        try:
            while time.monotonic() < deadline and not done.is_set():
                try:
                    chunk = os.read(fd, 65536)
                except BlockingIOError:
                    time.sleep(0.01)
                    continue
                if chunk:
                    got.extend(chunk)
                elif got:
                    break
                else:
                    time.sleep(0.01)
        finally:
            os.close(fd)

    t = threading.Thread(target=reader, daemon=True)
    t.start()
    time.sleep(0.1)
    try:
        proc = _run(["verilog", "-o", str(fifo)], tmp_path, timeout=60)
    finally:
        done.set()
        t.join(5)
    assert stat.S_ISFIFO(os.stat(fifo).st_mode), "the FIFO was replaced by a regular file"
    assert proc.returncode == 0 and b"module swarmpid_core" in bytes(got)
