"""Hardening (issue 16): termination signals, the last-resort handler, check before write.

Each case runs ``python -m tb.app.cli`` in a subprocess, as a user or a CI runner would.
SIGTERM and SIGHUP must end a run like SIGINT: one line on stderr, status 128 + signal, no
``.part`` file and no staging folder left in ``--out`` (the run's temporaries live in
``--out/.swarmpid``) and nothing in the system temp folder (the run's ``TMPDIR`` is a folder of
the test's, checked empty afterwards). Any exception the commands do not expect ends
as one line naming its type, with status 2.
"""

import os
import signal
import subprocess
import sys
import time

import pytest

from tests.test_bad_input import SWARMPID, _run

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _start(argv, tmpdir):
    env = dict(os.environ, TMPDIR=str(tmpdir))
    env.pop("SWARMPID_DEBUG", None)
    return subprocess.Popen(SWARMPID + argv, cwd=ROOT, env=env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True)


def _read_until(proc, text, timeout=90):
    """Read the run's stderr until a line holds ``text``; return everything read."""
    seen, end = [], time.monotonic() + timeout
    while time.monotonic() < end:
        line = proc.stderr.readline()
        if not line:
            break
        seen.append(line)
        if text in line:
            return "".join(seen)
    raise AssertionError("the run never printed " + repr(text) + ":\n" + "".join(seen))


@pytest.mark.parametrize("sig, status, word", [(signal.SIGTERM, 143, "terminated"),
                                               (signal.SIGHUP, 129, "hung up"),
                                               (signal.SIGINT, 130, "interrupted")])
def test_a_signal_mid_run_leaves_no_debris(tmp_path, sig, status, word):
    out, tmpdir = tmp_path / "out", tmp_path / "tmp"
    tmpdir.mkdir()
    proc = _start(["scenario", os.path.join(ROOT, "examples", "overload_retry.json"),
                   "--out", str(out)], tmpdir)
    try:
        head = _read_until(proc, "tick 2")        # the simulation is under way
        # the run's staging folder (its temporary VCDs) is there now: the check below can fail
        assert [p for p in os.listdir(out / ".swarmpid") if p.startswith("run-")]
        proc.send_signal(sig)
        _, err = proc.communicate(timeout=60)
        err = head + err
    finally:
        proc.kill()
    lines = err.strip().splitlines()
    assert proc.returncode == status, err
    assert lines[-1].endswith(word), err
    assert not [p for p in os.listdir(out) if p.endswith(".part")], os.listdir(out)
    assert sorted(os.listdir(out)) == [".swarmpid"]          # no file of an unfinished set
    assert sorted(os.listdir(out / ".swarmpid")) == ["lock"]
    assert os.listdir(tmpdir) == []


def test_an_unexpected_exception_is_one_line_and_status_2(tmp_path):
    """OverflowError is none of the expected types (the VCD writer's, issue 16): a sitecustomize
    injects one into the command, as a bug would."""
    hook = tmp_path / "sitecustomize.py"
    hook.write_text("import tb.app.commands.verilog as v\n"
                    "def boom(args):\n"
                    "    raise OverflowError('int too large to convert to float')\n"
                    "v.run = boom\n")
    env = dict(os.environ, PYTHONPATH=f"{tmp_path}{os.pathsep}{ROOT}")
    env.pop("SWARMPID_DEBUG", None)
    proc = subprocess.run(SWARMPID + ["verilog"], cwd=ROOT, env=env, capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines() == [
        "swarmpid verilog: error: OverflowError: int too large to convert to float "
        "(SWARMPID_DEBUG=1 shows the traceback)"]
    env["SWARMPID_DEBUG"] = "1"
    proc = subprocess.run(SWARMPID + ["verilog"], cwd=ROOT, env=env, capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 1 and "Traceback" in proc.stderr


def test_yosys_out_of_address_space_names_the_cause_and_the_fix(tmp_path):
    # before: "YosysError: Traceback (most recent call last):", the cause only with the debug
    # variable; the WebAssembly Yosys reserves several GB of address space up front
    import resource

    def limit():
        resource.setrlimit(resource.RLIMIT_AS, (3_000_000_000, 3_000_000_000))

    # once without the limit: a fresh machine compiles the WebAssembly module on first use
    assert subprocess.run(SWARMPID + ["verilog", "-o", str(tmp_path / "core.v")], cwd=ROOT,
                          capture_output=True, timeout=600).returncode == 0
    proc = subprocess.run(SWARMPID + ["verilog"], cwd=ROOT, capture_output=True, text=True,
                          timeout=120, preexec_fn=limit)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert lines[0].startswith("swarmpid verilog: error: YosysError: ") and \
        "Traceback" not in lines[0] and "raise the memory limit, ulimit -v" in lines[0], lines


def test_closed_stdout_is_one_line(tmp_path):
    proc = subprocess.run(SWARMPID + ["verilog"], cwd=ROOT, capture_output=False,
                          stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                          timeout=120, preexec_fn=lambda: os.close(1))
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert lines == ["swarmpid verilog: error: standard output is closed (give -o FILE, or "
                     "do not close it)"], proc.stderr


@pytest.mark.skipif(not os.path.exists("/dev/full"), reason="needs /dev/full")
@pytest.mark.parametrize("argv", [["verilog", "--channels", "2"], ["spice", "--channel", "gyro"]])
def test_a_full_standard_output_is_named(argv):
    with open("/dev/full", "w") as full:
        proc = subprocess.run(SWARMPID + argv, cwd=ROOT, stdout=full, stderr=subprocess.PIPE,
                              text=True, timeout=120)
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines() == [
        f"swarmpid {argv[0]}: error: No space left on device: standard output"], proc.stderr


def test_verilog_checks_every_option_before_it_writes(tmp_path):
    good = tmp_path / "good.v"
    assert _run(["verilog", "-o", str(good)], tmp_path).returncode == 0
    before = good.read_bytes()
    proc = _run(["verilog", "-o", str(good), "--channels", "2", "--fmax"], tmp_path)
    assert proc.returncode == 2 and proc.stderr.strip().endswith("--fmax needs --report")
    assert good.read_bytes() == before
    # --dsp only changes what --report synthesizes: alone it was accepted and did nothing
    proc = _run(["verilog", "-o", str(good), "--channels", "2", "--dsp"], tmp_path)
    assert proc.returncode == 2 and proc.stderr.strip().endswith("--dsp needs --report")
    assert good.read_bytes() == before


@pytest.mark.filterwarnings("ignore::pytest.PytestUnraisableExceptionWarning")
def test_a_signal_whose_exception_is_swallowed_still_stops_the_commit(tmp_path, monkeypatch,
                                                                       capsys):
    # found by a hostile-input run: SIGTERM arriving while a __del__ ran (Amaranth's MustUse,
    # a matplotlib weakref) raised there, Python printed "Exception ignored", and the run went
    # on to replace its output set and exit 0
    import signal as signal_module

    from tb.app import cli
    from tb.io.output_set import OutputSet

    out = tmp_path / "out"
    out.mkdir()
    (out / "a.txt").write_text("old")

    class Finaliser:
        def __del__(self):
            handler = signal_module.getsignal(signal_module.SIGTERM)
            handler(signal_module.SIGTERM, None)       # raises inside __del__: swallowed

    def run(args):
        with OutputSet(out) as outs:
            outs.prepare(["a.txt"])
            with open(outs.stage("a.txt"), "w") as f:
                f.write("new")
            Finaliser()                                # collected at once
            outs.commit({"a": ["a.txt"]})
        return 0

    assert _main_running(monkeypatch, run) == 143
    assert capsys.readouterr().err.splitlines()[-1] == "swarmpid waves: terminated"
    assert (out / "a.txt").read_text() == "old"
    assert not [p for p in (out / ".swarmpid").iterdir() if p.name.startswith("run-")]


def _main_running(monkeypatch, run):
    """``swarmpid waves x.vcd`` in-process with ``run`` as the command: its exit status."""
    from tb.app import cli
    parser = cli.build_parser(only={"waves"})
    real_parse = parser.parse_args

    def parse(argv=None):
        args = real_parse(["waves", "x.vcd"])
        args._run = run
        return args

    monkeypatch.setattr(cli, "build_parser", lambda only=None: parser)
    monkeypatch.setattr(parser, "parse_args", parse)
    return cli.main(["waves", "x.vcd"])


def test_a_signal_during_the_commands_imports_ends_with_its_line(monkeypatch, capsys):
    # found by a hostile-input run: SIGTERM in the first ~1.6 s of `scenario` (numpy, scipy
    # and Amaranth being imported, before the handler was installed) killed the process
    # without a word
    import signal as signal_module

    from tb.app import cli

    real = cli.build_parser

    def importing(only=None):
        signal_module.getsignal(signal_module.SIGTERM)(signal_module.SIGTERM, None)
        return real(only=only)

    monkeypatch.setattr(cli, "build_parser", importing)
    assert cli.main(["scenario", "examples/overload_retry.json"]) == 143
    assert capsys.readouterr().err == "swarmpid scenario: terminated\n"
    assert signal_module.getsignal(signal_module.SIGTERM) is not None


def test_a_signal_during_an_import_waits_for_the_import_to_finish(tmp_path, monkeypatch,
                                                                   capsys):
    # found by the interrupt loop of test_output_sets (status -6): SIGTERM while the figure's
    # matplotlib was being imported raised inside a C extension's initialisation
    # ("ImportError: initialization failed"), and the interpreter aborted at exit
    import signal as signal_module
    import sys
    import time

    from tb.app import cli

    module = tmp_path / "slow_module_for_signal_test.py"
    module.write_text("import signal, sys\n"
                      "signal.getsignal(signal.SIGTERM)(signal.SIGTERM, sys._getframe())\n"
                      "COMPLETE = True\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    seen = {}

    def run(args):
        import slow_module_for_signal_test as m      # the handler is called at its top level
        seen["complete"] = m.COMPLETE
        t0 = time.monotonic()
        while time.monotonic() - t0 < 5:             # the redelivered signal ends this
            time.sleep(0.01)
        seen["timed_out"] = True
        return 0

    try:
        assert _main_running(monkeypatch, run) == 143
    finally:
        sys.modules.pop("slow_module_for_signal_test", None)
    assert seen == {"complete": True}
    assert capsys.readouterr().err == "swarmpid waves: terminated\n"


@pytest.mark.parametrize("exc", [
    ImportError("libfoo.so: failed to map segment from shared object"), MemoryError()])
def test_libraries_that_cannot_load_are_one_line(monkeypatch, capsys, exc):
    # found by a hostile-input run: `ulimit -v 300000; swarmpid verilog --report` died with a
    # traceback while importing scipy (a shared library failed to map), before any handler
    from tb.app import cli

    def failing(only=None):
        raise exc

    monkeypatch.delenv("SWARMPID_DEBUG", raising=False)
    monkeypatch.setattr(cli, "build_parser", failing)
    assert cli.main(["verilog", "--report"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("swarmpid verilog: error: cannot load the program's libraries (") \
        and err.endswith("under a memory limit (ulimit -v), allow more\n")
    assert err.count("\n") == 1 and type(exc).__name__ in err


def test_a_memory_limit_on_the_imports_is_one_line(tmp_path):
    # the real thing: 300 MB of address space is too little for scipy's shared libraries
    import shlex
    res = subprocess.run(["bash", "-c",
                          f"ulimit -v 300000; exec {shlex.join(SWARMPID)} verilog --report"],
                         capture_output=True, text=True, cwd=tmp_path)
    assert res.returncode == 2, res.stderr
    assert len(res.stderr.splitlines()) == 1 and "Traceback" not in res.stderr
