"""Shared fixtures: which HDL simulators this machine has, and compiling Verilog with Icarus.

A test that needs a simulator is skipped only when that simulator is absent
(:func:`tb.verif.simulators.simulator_missing`, asked once per session):

* ``need_simulator("icarus")`` (fixture) skips the calling test from that point on, so a test
  may check what needs no simulator first;
* ``@pytest.mark.iverilog`` (registered in ``pyproject.toml``) skips the whole test;
* ``iverilog_compile(text, top=None)`` (fixture) compiles Verilog text with ``iverilog -g2012``
  and asserts that it compiles, after ``need_simulator("icarus")``.
"""

import functools
import signal
import subprocess

import pytest

from tb.verif.simulators import simulator_missing

# A suite started in the background of a non-interactive shell (`make test &`, a CI step run
# that way) inherits SIGINT ignored, as POSIX shells start background jobs, and so would every
# CLI process the tests start: the tests of what Ctrl-C does need a terminal's disposition.
if signal.getsignal(signal.SIGINT) == signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)


@functools.cache
def _missing(simulator):
    # simulator_missing runs `verilator --version` and friends: once per session is enough
    return simulator_missing(simulator)


def _need(simulator):
    missing = _missing(simulator)
    if missing:
        pytest.skip(f"{simulator}: {missing}")


def pytest_runtest_setup(item):
    if item.get_closest_marker("iverilog") is not None:
        _need("icarus")


@pytest.fixture(scope="session")
def need_simulator():
    """``need_simulator(simulator)``: skip the test unless ``simulator`` (``"icarus"`` or
    ``"verilator"``) can be used here."""
    return _need


@pytest.fixture
def iverilog_compile(tmp_path):
    """``iverilog_compile(text, top=None)``: compile Verilog ``text`` (top module ``top``, or
    every root module) with ``iverilog -g2012``; skips without Icarus, fails with iverilog's
    messages when it does not compile; returns the ``CompletedProcess``."""
    def compile_verilog(text, top=None):
        _need("icarus")
        src = tmp_path / f"{top or 'design'}.v"
        src.write_text(text)
        cmd = ["iverilog", "-g2012", *(["-s", top] if top else []),
               "-o", str(tmp_path / "a.out"), str(src)]
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
        assert proc.returncode == 0, proc.stderr
        return proc
    return compile_verilog
