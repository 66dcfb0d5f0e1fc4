"""Run a mixed-signal scenario described in a JSON or TOML file.

The file names the channels, the bridge and tuner parameters and the disturbance events (times
in time equivalents); see ``tb/scenario_file.py`` for every key. Example::

    {"name": "overload", "mode": "replica", "pso": {"particles": 10, "iterations": 10},
     "events": [{"at": 2, "channel": "motor", "disturbance": "load"},
                {"at": 30, "channel": "motor", "disturbance": null}],
     "duration": 40}

Writes ``<name>.vcd`` (digital signals and analog nets), ``<name>.gtkw`` and ``<name>.json``
(per channel: final error, in band or not, tunes, final codes, faulted; every tune) into
``--out``, and prints one line per channel. The whole file is checked before anything runs;
``--check`` stops there.
"""

import json
import os
import sys

from tb.bridge.backends import BACKENDS


def add_arguments(parser):
    parser.add_argument("file", metavar="FILE", help="scenario file (.json or .toml)")
    parser.add_argument("--out", metavar="DIR", default="waves",
                        help="folder for the VCD, GTKWave save file and JSON summary")
    parser.add_argument("--backend", choices=BACKENDS, default="amaranth",
                        help="where the digital side runs: Amaranth's simulator, or the "
                             "generated Verilog under cocotb on Icarus or Verilator")
    parser.add_argument("--check", action="store_true",
                        help="only validate the file")


def run(args):
    from tb.io.atomic import atomic_write
    from tb.bridge.backends import backend_missing
    from tb.app.cli import UsageError
    from tb.app.demo import _run_scenario
    from tb.app.scenario_file import ScenarioFileError, load_scenario, run_scenario
    try:
        spec = load_scenario(args.file)
    except ScenarioFileError as exc:
        raise UsageError(str(exc)) from None
    if args.check:
        print(f"{args.file}: ok: {len(spec.bridge['channels'])} channels, "
              f"{len(spec.events)} events, {spec.duration:g} t.e.")
        spec.discard()
        return 0
    missing = backend_missing(args.backend)
    if missing:
        raise UsageError(f"--backend {args.backend}: {missing}")
    if os.path.exists(args.out) and not os.path.isdir(args.out):
        raise UsageError(f"--out {args.out}: exists and is not a folder")
    os.makedirs(args.out, exist_ok=True)

    def func(progress, vcd):
        return run_scenario(spec, backend=args.backend, vcd=vcd, progress=progress)

    result = _run_scenario(func, args.out)
    notes = result.notes
    summary = {k: notes[k] for k in ("time_equivalent_ticks", "ticks", "wall", "channels",
                                     "tunes")}
    summary["vcd"] = notes["vcd"]
    path = os.path.join(args.out, f"{spec.name}.json")
    with atomic_write(path) as f:
        json.dump(summary, f, indent=1, default=_plain)
    for c in notes["channels"]:
        print(f"{c['channel']:8} error {c['final_error']:+.4g} V "
              f"({'in band' if c['in_band'] else 'OUT OF BAND'}), {c['tunes']} tunes "
              f"({c['improved_tunes']} improved), codes {c['final_codes']}"
              + (", FAULTED" if c["faulted"] else ""))
    print(f"wrote {notes['vcd']}, {path}", file=sys.stderr)
    return 0


def _plain(v):
    if hasattr(v, "tolist"):
        return v.tolist()
    if isinstance(v, tuple):
        return list(v)
    return str(v)
