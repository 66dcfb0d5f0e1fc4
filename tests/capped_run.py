"""Run the CLI, or a function, in a child process with a memory cap and a timeout.

For the hostile-input tests: a regression that reads a whole 2 GB file into memory must fail
the test (a ``MemoryError`` under the cap, or a timeout), not eat the machine. The child's peak
resident memory (its ``VmHWM``, Linux's high-water mark) is measured too, so each test can
assert it.

* :func:`run_cli` starts ``python -m tb.app.cli ...`` (the real entry point and interpreter
  start-up: about 2 s of imports and 110 MB). Its peak is the child's own high-water mark
  (``VmHWM``), read while it runs: ``ru_maxrss`` of a forked-then-exec'd child starts at the
  parent's resident size (Linux carries the pre-exec mm's high-water mark over ``execve``), so a
  300 MB pytest worker made every child look 300 MB big.
* :func:`run_forked` forks the test process and runs a function there (milliseconds: the
  imports are done); the peak it reports is the child's growth over its size at the fork.
"""

import io
import os
import resource
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SWARMPID = [sys.executable, "-m", "tb.app.cli"]


@dataclass
class Result:
    status: int            # exit status; -N for a signal; None after a timeout (killed)
    out: str
    err: str
    peak_mb: float         # peak resident memory (run_forked: the child's growth)
    seconds: float


def _status(wait_status):
    if os.WIFSIGNALED(wait_status):
        return -os.WTERMSIG(wait_status)
    return os.WEXITSTATUS(wait_status)


def _wait(pid, timeout, poll=0.01, ready=lambda: True):
    """Wait for ``pid`` at most ``timeout`` s (then SIGKILL): (status or None, rusage, the
    largest ``VmHWM`` seen once ``ready()``, kB: a high-water mark, so only growth in the last
    ``poll`` s before the exit can be missed)."""
    deadline = time.monotonic() + timeout
    hwm = 0
    while True:
        if ready():
            hwm = max(hwm, _status_kb("VmHWM", pid))
        done, wait_status, usage = os.wait4(pid, os.WNOHANG)
        if done:
            return _status(wait_status), usage, hwm
        if time.monotonic() > deadline:
            os.kill(pid, signal.SIGKILL)
            _, _, usage = os.wait4(pid, 0)
            return None, usage, hwm
        time.sleep(poll)


def _read(f):
    f.seek(0)
    return f.read().decode("utf-8", "replace")


def run_cli(argv, *, stdin=None, timeout=60, mem_mb=1024, cwd=None, signal_after=None):
    """``python -m tb.app.cli ARGV`` with ``RLIMIT_AS`` of ``mem_mb`` (the interpreter with
    numpy and scipy loaded maps some 350 MB before it reads anything).

    ``stdin``: bytes fed through a pipe (so ``/dev/stdin`` is a pipe), or None (no input).
    ``signal_after``: (seconds, signal) to send to the child once, e.g. to end a wait.
    """
    env = {k: v for k, v in os.environ.items() if k != "SWARMPID_DEBUG"}
    env["PYTHONPATH"] = ROOT + os.pathsep + env.get("PYTHONPATH", "")
    cap = mem_mb << 20

    def limit():
        resource.setrlimit(resource.RLIMIT_AS, (cap, cap))

    with tempfile.TemporaryFile() as out, tempfile.TemporaryFile() as err:
        start = time.monotonic()
        proc = subprocess.Popen(SWARMPID + [str(a) for a in argv], cwd=cwd or ROOT, env=env,
                                stdin=subprocess.PIPE if stdin is not None else
                                subprocess.DEVNULL, stdout=out, stderr=err,
                                preexec_fn=limit)
        if stdin is not None:
            try:
                proc.stdin.write(stdin)
            except BrokenPipeError:
                pass                 # the child stopped reading (an error): fine
            proc.stdin.close()
        if signal_after is not None:
            time.sleep(signal_after[0])
            proc.send_signal(signal_after[1])
        status, _, hwm_kb = _wait(proc.pid, timeout, poll=0.005)
        proc.returncode = status if status is not None else -9     # Popen must not wait again
        return Result(status, _read(out), _read(err), hwm_kb / 1024,
                      time.monotonic() - start)


def _status_kb(field, pid="self"):
    """A ``kB`` field of ``/proc/PID/status`` (0 when it is gone: a zombie has no mm)."""
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith(field + ":"):
                    return int(line.split()[1])
    except OSError:
        pass
    return 0


def _vm_bytes():
    return _status_kb("VmSize") << 10


def _reset_peak():
    """Start this process's ``VmHWM`` again from its current size (Linux: ``clear_refs`` 5):
    after a fork it is the parent's high-water mark, which may be far above its size now."""
    try:
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")
    except OSError:
        pass


def run_forked(fn, *, timeout=30, mem_mb=512, stdin_fd=None, close_fds=(), signal_after=None):
    """Fork; in the child set ``RLIMIT_AS`` to the parent's size plus ``mem_mb``, point fds
    1/2 (and ``sys.stdout``/``sys.stderr``) at files, run ``fn()`` and exit with what it
    returns (an exception that escapes it: status 99 and its traceback on stderr).

    ``stdin_fd`` becomes the child's fd 0; ``close_fds`` are closed in the child (the write
    end of a pipe the parent feeds, which the child would otherwise hold open for ever);
    ``signal_after``: (seconds, signal) to send to the child once.

    The peak is the child's growth over its own size just after the fork (which counts only
    the pages it maps: the parent's resident size also counts shared library pages the child
    has not touched). The child writes both figures to a file; if it is killed before it can
    write the second, the parent's last reading of its high-water mark stands in."""
    with tempfile.TemporaryFile() as out, tempfile.TemporaryFile() as err, \
            tempfile.TemporaryFile() as meter:
        sys.stdout.flush()
        sys.stderr.flush()
        start = time.monotonic()
        pid = os.fork()
        if pid == 0:                                   # the child: never returns
            status = 98
            try:
                # the files first, so that whatever fails after the fork is in the result
                os.dup2(out.fileno(), 1)
                os.dup2(err.fileno(), 2)
                _reset_peak()
                os.write(meter.fileno(), b"%d\n" % _status_kb("VmRSS"))
                cap = _vm_bytes() + (mem_mb << 20)
                resource.setrlimit(resource.RLIMIT_AS, (cap, cap))
                if stdin_fd is not None:
                    os.dup2(stdin_fd, 0)
                ours = {out.fileno(), err.fileno(), meter.fileno(), stdin_fd}
                for fd in close_fds:
                    # the parent's feeder may have closed it before the fork (a short input
                    # written at once), its number then free or taken by one of our files
                    if fd not in ours:
                        try:
                            os.close(fd)
                        except OSError:
                            pass
                sys.stdout = io.TextIOWrapper(io.FileIO(1, "w", closefd=False),
                                              encoding="utf-8", line_buffering=False)
                sys.stderr = io.TextIOWrapper(io.FileIO(2, "w", closefd=False),
                                              encoding="utf-8", line_buffering=True)
                status = fn()
                status = 0 if status is None else int(status)
            except SystemExit as exc:
                status = exc.code if isinstance(exc.code, int) else 1
            except BaseException as exc:               # noqa: BLE001 - reported to the parent
                import traceback
                try:
                    traceback.print_exc()
                except BaseException:                  # noqa: BLE001
                    # no memory left for a traceback (RLIMIT_AS): at least its type, raw
                    try:
                        os.write(2, b"run_forked child: %s\n" % type(exc).__name__.encode())
                    except BaseException:              # noqa: BLE001
                        pass
                status = 99
            finally:
                try:
                    sys.stdout.flush()
                    sys.stderr.flush()
                    os.write(meter.fileno(), b"%d\n" % _status_kb("VmHWM"))
                finally:
                    os._exit(status)
        if signal_after is not None:
            time.sleep(signal_after[0])
            os.kill(pid, signal_after[1])
        # the child's high-water mark counts only once it has been reset (the first line)
        status, _, polled = _wait(pid, timeout, ready=lambda: os.fstat(meter.fileno()).st_size)
        figures = [int(x) for x in _read(meter).split()]
        base = figures[0] if figures else 0
        hwm = figures[1] if len(figures) > 1 else polled
        return Result(status, _read(out), _read(err), max(0.0, (hwm - base) / 1024),
                      time.monotonic() - start)


def cli_in_fork(argv, *, setup=None, **kwargs):
    """:func:`tb.app.cli.main` on ``["waves", *argv]`` as :func:`run_forked` runs functions;
    ``setup()`` runs in the child first (e.g. to lower a limit there only)."""
    import tb.app.cli

    def child():
        if setup is not None:
            setup()
        return tb.app.cli.main([str(a) for a in argv])
    return run_forked(child, **kwargs)
