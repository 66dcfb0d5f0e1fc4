"""The ``swarmpid`` command line.

Every sub-command lives in its own module under :mod:`tb.app.commands` and provides
``add_arguments(parser)`` and ``run(args)``. Errors a user can cause (a bad option, a parameter
a block rejects, a missing or malformed file) end as one line on stderr and exit status 2; no
traceback is shown for them (set ``SWARMPID_DEBUG=1`` to see one).
"""

import argparse
import importlib
import os
import sys

from tb.app.errors import UsageError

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
}


class _Parser(argparse.ArgumentParser):
    # argparse prints the whole usage block before the message; one line is what scripts and
    # people reading logs want, with a pointer to --help for the rest.
    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message} (see '{self.prog} --help')\n")


def build_parser():
    """The ``swarmpid`` argument parser, one sub-parser per entry of :data:`COMMANDS`.

    Returns
    -------
    argparse.ArgumentParser
        Its parsed namespace carries ``_run`` (the command's ``run``) and ``_prog``.
    """
    parser = _Parser(
        prog="swarmpid",
        description="Register-transfer model of a self-tuning N-input N-output analog PID chip "
                    "with a particle-swarm tuner, and its mixed-signal verification.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True
    for name, (module, help_text) in COMMANDS.items():
        mod = importlib.import_module(f"tb.app.commands.{module}")
        p = sub.add_parser(name, help=help_text, description=mod.__doc__.strip().splitlines()[0],
                           formatter_class=argparse.ArgumentDefaultsHelpFormatter)
        mod.add_arguments(p)
        p.set_defaults(_run=mod.run, _prog=p.prog)
    return parser


def main(argv=None):
    """Run the ``swarmpid`` command line (the console script's entry point).

    Parameters
    ----------
    argv : list of str, optional
        The arguments after the program name (default: ``sys.argv[1:]``).

    Returns
    -------
    int
        The exit status: the command's (0 on success), 2 for a usage error, 130 when
        interrupted.
    """
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        status = args._run(args)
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
    return status or 0


if __name__ == "__main__":
    sys.exit(main())
