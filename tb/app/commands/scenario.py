"""Run a mixed-signal scenario described in a JSON or TOML file.

The file names the channels, the bridge and tuner parameters and the disturbance events (times
in time equivalents); see ``tb/app/scenario_file.py`` for every key. Example::

    {"name": "overload", "mode": "replica", "pso": {"particles": 10, "iterations": 10},
     "events": [{"at": 2, "channel": "motor", "disturbance": "load"},
                {"at": 30, "channel": "motor", "disturbance": null}],
     "duration": 40}

Writes ``<name>.vcd`` (digital signals and analog nets), ``<name>.gtkw``, ``<name>.json``
(per channel: final error, in band or not, tunes and their lengths in t.e., final codes, how
often it was flagged faulty, cleared and retried, faulted at the end; every tune) and
``<name>.png`` (per channel the error with its comparator band, the events, tunes, codes
installed and faults; which channel holds each PID block when:
:func:`tb.app.figures.channels_figure`) into ``--out``, and prints one line per channel with
the same. The whole file is checked before anything runs,
with a short dry run of each channel's loop under every disturbance (values that overflow fail
here, not after the simulation) and a look at where each disturbed plant settles with its input
at either rail (a plant that would drift out of the models' range later in the run fails
too); ``--check`` stops there. The four files replace an earlier
run's of the same name as one set (:mod:`tb.io.output_set`): an interrupted or failed run
leaves them as they were, and a second run into the same ``--out`` is refused while one runs.
"""

import json
import sys

from tb.app import figures
from tb.app.commands.options import add_backend_argument, require_backend
from tb.app.demo import run_and_write_scenario
from tb.app.errors import UsageError
from tb.app.scenario_file import ScenarioFileError, load_scenario, run_scenario
from tb.io.atomic import atomic_write
from tb.io.output_set import OutputSet

__all__ = ["add_arguments", "run"]


def add_arguments(parser):
    """The ``scenario`` command's options."""
    parser.add_argument("file", metavar="FILE", help="scenario file (.json or .toml)")
    parser.add_argument("--out", metavar="DIR", default="waves",
                        help="folder for the four outputs: <name>.vcd, <name>.gtkw, "
                             "<name>.json (summary) and <name>.png (figure)")
    add_backend_argument(parser)
    parser.add_argument("--check", action="store_true",
                        help="only validate the file")
    parser.add_argument("--full-vcd", action="store_true",
                        help="keep the bridge harness's bit player (bench.top.player, "
                             "2 bits per window tick) in the VCD")


def run(args):
    """Check (and without ``--check`` run) the scenario file; return the exit status."""
    try:
        spec = load_scenario(args.file)
    except ScenarioFileError as exc:
        raise UsageError(str(exc)) from None
    if args.check:
        print(f"{args.file}: ok: {len(spec.bridge['channels'])} channels, "
              f"{len(spec.events)} events, {spec.duration:g} t.e.")
        spec.discard()
        return 0
    names = [f"{spec.name}.{ext}" for ext in ("vcd", "gtkw", "json", "png")]
    try:
        require_backend(args.backend)
        with OutputSet(args.out) as outs:    # the lock, and a writable --out, before the run
            outs.prepare(names)

            def func(progress, vcd):
                return run_scenario(spec, backend=args.backend, vcd=vcd, progress=progress)

            result = run_and_write_scenario(func, outs,
                                            full_vcd=getattr(args, "full_vcd", False))
            notes = result.notes
            summary = {k: notes[k] for k in ("time_equivalent_ticks", "ticks", "wall",
                                             "input_sync", "switch_regs", "channels",
                                             "tunes")}
            summary["vcd"] = notes["vcd"]
            with atomic_write(outs.stage(f"{spec.name}.json")) as f:
                json.dump(summary, f, indent=1, default=_plain)
            figures.write_figure(figures.channels_figure(result),
                                 outs.stage(f"{spec.name}.png"))
            outs.commit({spec.name: names})
    finally:
        spec.discard()          # a no-op once the run has started (it took the bridge)
    path = outs.final(f"{spec.name}.json")
    for c in notes["channels"]:
        print(channel_line(c))
    print(f"wrote {notes['vcd']}, {path}, {outs.final(f'{spec.name}.png')}", file=sys.stderr)
    return 0


def channel_line(c):
    """One channel's outcome (an entry of the run's ``notes["channels"]``) as a line of text:
    its final error, whether in band, its tunes with their lengths in time equivalents, its
    final codes, how often the fault policy flagged it and the tunes after that (retries: the
    core's ``fault_retry``), and whether it ends faulted."""
    line = (f"{c['channel']:8} error {c['final_error']:+.4g} V "
            f"({'in band' if c['in_band'] else 'OUT OF BAND'}), {c['tunes']} tunes "
            f"({c['improved_tunes']} improved")
    times = c.get("tune_te") or []
    if times:
        line += f"; {', '.join(f'{t:.1f}' for t in times)} t.e."
    line += f"), codes {c['final_codes']}"
    if c.get("faults_raised"):
        retries = c.get("retries", 0)
        line += (f", flagged faulty {c['faults_raised']}x, "
                 + (f"{retries} retr{'y' if retries == 1 else 'ies'}" if retries else "no retry"))
    return line + (", FAULTED" if c["faulted"] else "")


def _plain(v):
    # json.dump's fallback for the numpy arrays and tuples in the notes
    if hasattr(v, "tolist"):
        return v.tolist()
    if isinstance(v, tuple):
        return list(v)
    return str(v)
