"""The ``swarmpid`` command line.

Every sub-command lives in its own module under :mod:`tb.app.commands` and provides
``add_arguments(parser)`` and ``run(args)``. Errors a user can cause (a bad option, a parameter
a block rejects, a missing or malformed file) end as one line on stderr and exit status 2; no
traceback is shown for them (set ``SWARMPID_DEBUG=1`` to see one). Any other exception ends
the same way, naming its type. SIGINT, SIGTERM and SIGHUP (what ``timeout``, ``kill`` and a
closed terminal send) unwind the run like an exception, so that partial outputs and temporary
folders are removed, and end with status 128 + the signal's number (130, 143, 129).
"""

import argparse
import contextlib
import importlib
import importlib.metadata
import os
import signal
import sys
import threading

from tb.app.errors import UsageError
from tb.io.output_set import PENDING_SIGNALS, SignalledBeforeCommit
from tb.app.help_format import HelpFormatter

__all__ = ["COMMANDS", "UsageError", "build_parser", "main"]

#: sub-command name -> (module under tb.app.commands, one-line help). The modules are imported
#: by name when the parser is built, so that a test (or a plug-in) can register one here.
COMMANDS = {
    "verilog": ("verilog", "write Verilog of the digital core (top module swarmpid_core)"),
    "demo": ("demo", "run the paper's experiment end to end"),
    "waves": ("waves", "inspect a VCD file: list signals, values at times, tables over a range"),
    "tune": ("tune", "tune one plant with the PSO tuner; classical baselines beside it"),
    "sweep": ("sweep", "design-space studies of the PSO tuner (bits, particles, presets)"),
    "scenario": ("scenario", "run a mixed-signal scenario from a JSON or TOML file"),
    "formal": ("formal", "prove the core's safety properties with SymbiYosys (k-induction)"),
    "build": ("build", "build an FPGA prototype: bitstream, pin map and report for a board"),
    "spice": ("spice", "write an ngspice netlist of one PID block; --run checks it against "
                       "the model"),
}


class _Parser(argparse.ArgumentParser):
    # argparse prints the whole usage block before the message; one line is what scripts and
    # people reading logs want, with a pointer to --help for the rest.
    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message} (see '{self.prog} --help')\n")


def build_parser(only=None):
    """The ``swarmpid`` argument parser, one sub-parser per entry of :data:`COMMANDS`.

    Parameters
    ----------
    only : collection of str, optional
        Import and fill in only these commands' sub-parsers (the others are listed, with
        their one-line help, but take no arguments): a command's module brings numpy,
        scipy and Amaranth with it (~2 s, 110 MB), which ``swarmpid --version``,
        ``swarmpid --help`` and ``swarmpid waves`` do not need. Default: every command.

    Returns
    -------
    argparse.ArgumentParser
        Its parsed namespace carries ``_run`` (the command's ``run``) and ``_prog``.
    """
    parser = _Parser(
        prog="swarmpid",
        description="Register-transfer model of a self-tuning N-input N-output analog PID chip "
                    "with a particle-swarm tuner, and its mixed-signal verification.")
    parser.add_argument("--version", action="version", version=f"swarmpid {version()}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True
    for name, (module, help_text) in COMMANDS.items():
        if only is not None and name not in only:
            sub.add_parser(name, help=help_text)
            continue
        mod = importlib.import_module(f"tb.app.commands.{module}")
        p = sub.add_parser(name, help=help_text, description=mod.__doc__.strip().splitlines()[0],
                           formatter_class=HelpFormatter)
        mod.add_arguments(p)
        p.set_defaults(_run=mod.run, _prog=p.prog)
    return parser


def _command_of(argv):
    """The sub-command ``argv`` names: its first word that is not an option (the top-level
    parser has only ``--help`` and ``--version``), or None."""
    for word in argv:
        if not word.startswith("-"):
            return word
    return None


def version():
    """The installed package's version (``importlib.metadata``), or ``"unknown (not
    installed)"`` when the package is run from a folder without being installed."""
    try:
        return importlib.metadata.version("swarmpid")
    except importlib.metadata.PackageNotFoundError:
        return "unknown (not installed)"


class Terminated(KeyboardInterrupt):
    """A termination signal received while a command runs (raised by the handler that
    :func:`main` installs, so the run unwinds through every ``finally`` and ``with``)."""

    def __init__(self, signum):
        super().__init__(signum)
        self.signum = signum


#: the signals that end a run cleanly, with how the one-line message names them
TERMINATING = {signal.SIGTERM: "terminated", signal.SIGHUP: "hung up"}


@contextlib.contextmanager
def _terminating_signals_raise():
    """While a command runs: SIGTERM and SIGHUP raise :class:`Terminated` (the previous
    handlers are restored after; only the main thread can install handlers)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    timers = []

    def handler(signum, frame):
        # noted first: if the exception below is swallowed (raised inside a __del__), the
        # output set still refuses to commit and main still ends with the signal's status
        if signum not in PENDING_SIGNALS:
            PENDING_SIGNALS.append(signum)
        if _inside_import(frame):
            # raised here it would leave a module half-initialised (a C extension's init
            # fails with "initialization failed", and the interpreter may abort at exit):
            # deliver it again shortly, until the import is over
            timer = threading.Timer(REDELIVER_S, os.kill, (os.getpid(), signum))
            timer.daemon = True
            timers.append(timer)
            timer.start()
            return
        raise Terminated(signum)

    PENDING_SIGNALS.clear()             # a run's own, not an earlier in-process run's
    previous = {sig: signal.signal(sig, handler) for sig in TERMINATING}
    try:
        yield
    finally:
        for timer in timers:            # none may fire once the default handlers are back
            timer.cancel()
        for sig, old in previous.items():
            signal.signal(sig, old)
        PENDING_SIGNALS.clear()


#: seconds after which a signal that arrived during an import is delivered again
REDELIVER_S = 0.05


def _inside_import(frame):
    """Whether ``frame`` runs inside an import (a module's top level, or a C extension's
    initialisation calling back into Python)."""
    while frame is not None:
        if frame.f_code.co_filename.startswith("<frozen importlib"):
            return True
        frame = frame.f_back
    return False


def main(argv=None):
    """Run the ``swarmpid`` command line (the console script's entry point).

    Parameters
    ----------
    argv : list of str, optional
        The arguments after the program name (default: ``sys.argv[1:]``).

    Returns
    -------
    int
        The exit status: the command's (0 on success), 2 for a usage error (or any other
        error; no arguments at all print the help on stderr and return 2), 130 when
        interrupted, 143 on SIGTERM, 129 on SIGHUP.
    """
    words = sys.argv[1:] if argv is None else list(argv)
    command = _command_of(words)
    try:
        with _terminating_signals_raise():
            # the command's imports take seconds (numpy, scipy, Amaranth): a signal then
            # ends the run as it would later, with its line and status
            parser = build_parser(only={command} & set(COMMANDS))
            if PENDING_SIGNALS:         # arrived during the imports, not yet redelivered
                raise Terminated(PENDING_SIGNALS[-1])
    except Terminated as exc:
        prog = "swarmpid" + (f" {command}" if command in COMMANDS else "")
        print(f"{prog}: {TERMINATING[exc.signum]}", file=sys.stderr)
        return 128 + exc.signum
    except (ImportError, MemoryError, OSError) as exc:
        # numpy/scipy/Amaranth could not be loaded: under a memory limit (ulimit -v) a shared
        # library fails to map; nothing has run yet, nothing was written
        if os.environ.get("SWARMPID_DEBUG"):
            raise
        prog = "swarmpid" + (f" {command}" if command in COMMANDS else "")
        text = (str(exc) or "").splitlines()
        print(f"{prog}: error: cannot load the program's libraries "
              f"({exc.__class__.__name__}{': ' + text[0] if text else ''}); under a memory "
              f"limit (ulimit -v), allow more", file=sys.stderr)
        return 2
    if not words:
        # bare `swarmpid`: a usage error like any missing argument (status 2), but with the
        # whole help, which lists the commands, instead of one line
        parser.print_help(sys.stderr)
        return 2
    args = parser.parse_args(argv)
    try:
        with _terminating_signals_raise():
            status = args._run(args)
            if PENDING_SIGNALS:
                raise Terminated(PENDING_SIGNALS[-1])
    except (Terminated, SignalledBeforeCommit) as exc:
        print(f"{args._prog}: {TERMINATING[exc.signum]}", file=sys.stderr)
        return 128 + exc.signum
    except (UsageError, ValueError, TypeError, OSError) as exc:
        if os.environ.get("SWARMPID_DEBUG"):
            raise
        # ValueError/TypeError come from the blocks' constructors, whose messages name the
        # parameter and the offending value; OSError from files that cannot be read or written.
        message = str(exc) or exc.__class__.__name__
        if isinstance(exc, OSError) and exc.filename is not None:
            message = f"{exc.strerror or exc}: {exc.filename}"
        print(f"{args._prog}: error: {message.splitlines()[0]}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"{args._prog}: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:            # noqa: BLE001 - the last resort: one line, no traceback
        if os.environ.get("SWARMPID_DEBUG"):
            raise
        text = [line for line in (str(exc) or "").splitlines() if line.strip()]
        if text and text[0].startswith("Traceback"):
            # an error carrying another process's traceback (the WebAssembly Yosys): its
            # cause is the last line that names an error, not the word "Traceback"
            causes = [line for line in text if not line.startswith((" ", "\t"))
                      and "rror" in line and not line.startswith("Traceback")]
            text = [(causes or text)[-1].strip()]
        detail = f": {text[0]}" if text else ""
        if isinstance(exc, AttributeError) and sys.stdout is None:
            # `swarmpid verilog >&-`: not a bug in the program, so no exception name either
            print(f"{args._prog}: error: standard output is closed (give -o FILE, or do not "
                  f"close it)", file=sys.stderr)
            return 2
        if exc.__class__.__name__ in ("YosysError", "WasmtimeError") and any(
                w in str(exc) for w in ("mmap failed", "Cannot allocate memory")):
            detail += (" (the WebAssembly Yosys reserves several GB of address space, 8 GB "
                       "was too little and 10 GB enough on this project's machines: raise the "
                       "memory limit, ulimit -v)")
        print(f"{args._prog}: error: {exc.__class__.__name__}{detail} (SWARMPID_DEBUG=1 shows "
              f"the traceback)", file=sys.stderr)
        return 2
    return status or 0


if __name__ == "__main__":
    sys.exit(main())
