"""Run ``python -m tb.app.cli ARGV`` many times without paying the interpreter's start-up each time.

Every ``swarmpid`` process imports the same modules before it looks at its arguments (the
parser imports every command, and with them numpy, scipy and amaranth: about 2 s, more on a
loaded machine). The bad-input catalogue alone starts some 200 such processes. A *fork server*
does those imports once, then forks one child per request; each child is a real process that
runs the CLI exactly as ``python -m`` does (:func:`runpy._run_module_as_main` on
``tb.app.cli``, ``sys.argv[0]`` the module's path, ``sys.path[0]`` its working folder), with
fds 0/1/2 of its own (``/dev/null``, files), and ends with the interpreter's own exit (atexit
handlers, warnings at exit, the flush of stdout/stderr). Its exit status (``-N`` when a signal
ended it), stdout and stderr come back as a :class:`subprocess.CompletedProcess`, as from
``subprocess.run(..., capture_output=True, text=True)``.

What such a child does not redo is the common start-up: the interpreter's, and the imports of
``tb.app.cli`` and its parser (from the server's folder, the repository: a ``.py`` file in the
child's working folder shadows no module then). The server checks that those wrote nothing on
stderr and started no thread (a fork with threads running is unsafe), and refuses to serve
otherwise. The objects the start-up left alive are frozen out of the cyclic garbage collector
(:func:`gc.freeze`) before the first fork, so that each child's exit does not walk, and copy,
the whole inherited heap (about 1 s a child); what the command itself allocates is collected as
usual. ``tests/test_bad_input.py`` runs a sample of its cases in fresh interpreters as well in
the default run, and requires the same answer, byte for byte, from both; under ``-m slow`` it
runs every case that way.

:func:`run_cli` is the client (one server per test process, started on first use, ended at
exit); ``python -m tests.cli_server`` is the server (JSON lines: requests on stdin, replies on
stdout).
"""

import atexit
import base64
import gc
import json
import locale
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SWARMPID = [sys.executable, "-m", "tb.app.cli"]


# -- the server -------------------------------------------------------------------------------

def _warm_up():
    """What every ``python -m tb.app.cli`` does before it parses its arguments: import the
    module and build its parser (which imports every command). The module itself is then
    forgotten, so that each child executes it afresh as ``__main__``, as ``-m`` does (no
    command imports ``tb.app.cli``)."""
    import tb.app
    import tb.app.cli
    tb.app.cli.build_parser()
    del sys.modules["tb.app.cli"]
    del tb.app.cli


def _status(wait_status):
    if os.WIFSIGNALED(wait_status):
        return -os.WTERMSIG(wait_status)
    return os.WEXITSTATUS(wait_status)


def _serve(requests, reply_fd, capture_dir):
    """Serve requests until stdin closes (then return None); in a child, return its request
    and capture files."""
    out_path = os.path.join(capture_dir, "stdout")
    err_path = os.path.join(capture_dir, "stderr")

    def reply(obj):
        data = (json.dumps(obj) + "\n").encode()
        while data:
            data = data[os.write(reply_fd, data):]

    for line in requests:
        req = json.loads(line)
        for path in (out_path, err_path):
            open(path, "wb").close()
        pid = os.fork()
        if pid == 0:
            return req, out_path, err_path
        deadline = time.monotonic() + req["timeout"]
        timed_out = False
        while True:
            done, wait_status = os.waitpid(pid, os.WNOHANG)
            if done:
                break
            if time.monotonic() > deadline:
                os.kill(pid, signal.SIGKILL)
                _, wait_status = os.waitpid(pid, 0)
                timed_out = True
                break
            time.sleep(0.002)
        with open(out_path, "rb") as f:
            out = f.read()
        with open(err_path, "rb") as f:
            err = f.read()
        reply({"status": _status(wait_status), "timed_out": timed_out,
               "stdout": base64.b64encode(out).decode(), "stderr": base64.b64encode(err).decode()})
    return None


def _child(req, out_path, err_path, reply_fd, requests_fd):
    """Become ``python -m tb.app.cli ARGV`` started in ``req["cwd"]``; never returns (the CLI
    ends with ``sys.exit``, which unwinds to the interpreter's normal exit)."""
    import runpy
    import types
    os.close(reply_fd)
    null = os.open(os.devnull, os.O_RDONLY)
    os.dup2(null, 0)
    os.close(null)
    if requests_fd != 0:
        os.close(requests_fd)
    for fd, path in ((1, out_path), (2, err_path)):
        f = os.open(path, os.O_WRONLY | os.O_TRUNC)
        os.dup2(f, fd)
        os.close(f)
    sys.stdin = sys.__stdin__ = open(0, closefd=False)
    os.chdir(req["cwd"])
    sys.path[0] = os.getcwd()              # `python -m` puts its start folder first
    sys.argv = ["-m", *req["argv"]]        # runpy replaces argv[0] by the module's path
    sys.modules["__main__"] = types.ModuleType("__main__")
    runpy._run_module_as_main("tb.app.cli")
    sys.exit(0)


def _main():
    reply_fd = os.dup(1)
    requests = sys.stdin
    _warm_up()
    # The start-up's objects are frozen out of the cyclic collector: each child's exit would
    # otherwise walk (and so copy, page by page) the whole inherited heap, about 1 s each.
    # Only what the start-up left alive is frozen; the command's own garbage is collected.
    gc.collect()
    gc.freeze()
    sys.stdout.flush()
    sys.stderr.flush()
    threads = [t.name for t in threading.enumerate() if t is not threading.main_thread()]
    os.write(reply_fd, (json.dumps({"ready": True, "threads": threads}) + "\n").encode())
    if threads:
        return
    capture_dir = tempfile.mkdtemp(prefix="swarmpid-cli-server-")
    got = None
    try:
        got = _serve(requests, reply_fd, capture_dir)
    finally:
        if got is None:                 # the server, at its end (a child has its request)
            import shutil
            shutil.rmtree(capture_dir, ignore_errors=True)
    _child(*got, reply_fd, requests.fileno())


# -- the client -------------------------------------------------------------------------------

class _Server:
    def __init__(self, env):
        self.err = tempfile.TemporaryFile()
        self.proc = subprocess.Popen([sys.executable, "-m", "tests.cli_server"], cwd=ROOT,
                                     env=env, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                     stderr=self.err)
        hello = self._read()
        self.err.seek(0)
        noise = self.err.read().decode(errors="replace")
        if hello.get("threads") or noise:
            self.close()
            raise RuntimeError(f"the CLI's start-up is not clean enough to fork: threads "
                               f"{hello.get('threads')}, stderr {noise[-2000:]!r}")
        self.env = env

    def _read(self):
        line = self.proc.stdout.readline()
        if not line:
            self.err.seek(0)
            raise RuntimeError("the CLI fork server ended: "
                               + self.err.read().decode(errors="replace")[-3000:])
        return json.loads(line)

    def run(self, argv, cwd, timeout):
        self.proc.stdin.write((json.dumps({"argv": argv, "cwd": str(cwd),
                                           "timeout": timeout}) + "\n").encode())
        self.proc.stdin.flush()
        return self._read()

    def close(self):
        if self.err.closed:
            return
        try:
            self.proc.stdin.close()
            self.proc.wait(timeout=30)
        except Exception:                 # noqa: BLE001 - at exit, do not hang
            self.proc.kill()
        self.err.close()


_server = None
_lock = threading.Lock()


def _text(data):
    # as subprocess.run(..., text=True): the locale's encoding, universal newlines
    text = base64.b64decode(data).decode(locale.getpreferredencoding(False))
    return text.replace("\r\n", "\n").replace("\r", "\n")


def cli_env():
    """The environment of the CLI runs: this one without ``SWARMPID_DEBUG``, the repository
    first on ``PYTHONPATH``."""
    env = {k: v for k, v in os.environ.items() if k != "SWARMPID_DEBUG"}
    env["PYTHONPATH"] = ROOT + os.pathsep + env.get("PYTHONPATH", "")
    return env


def run_cli(argv, cwd, timeout=120):
    """``subprocess.run(SWARMPID + argv, capture_output=True, text=True, timeout=timeout,
    cwd=cwd, env=cli_env())``, served by a forked child of the fork server."""
    global _server
    argv = [str(a) for a in argv]
    env = cli_env()
    with _lock:
        if _server is not None and (_server.proc.poll() is not None or _server.env != env):
            # the environment is the start-up's (a test may have set a variable): a server
            # started in another one cannot serve this run
            _server.close()
            _server = None
        if _server is None:
            _server = _Server(env)
            atexit.register(_server.close)
        got = _server.run(argv, cwd, timeout)
    stdout, stderr = _text(got["stdout"]), _text(got["stderr"])
    if got["timed_out"]:
        raise subprocess.TimeoutExpired(SWARMPID + argv, timeout, stdout, stderr)
    return subprocess.CompletedProcess(SWARMPID + argv, got["status"], stdout, stderr)


if __name__ == "__main__":
    _main()
