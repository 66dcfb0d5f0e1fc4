# amaranth: UnusedElaboratable=no
"""Build an FPGA prototype of the digital core: bitstream, pin map and report for a board.

The core's comparator inputs and switch controls go to connector pins (``pinmap.csv``,
``pinmap.md`` say which), a status LED per channel where the board has them; Yosys,
nextpnr-ice40 and icepack (the YoWASP packages) make ``swarmpid.bin``, and ``report.md`` /
``report.json`` give the resources and the timing at the board clock. The outputs replace
the folder's previous ones as one set, or not at all (a failed build leaves them untouched).
"""

import argparse
import json
import os
import shutil
import sys
import time

from tb.app.commands.verilog import add_core_arguments, core_from_args
from tb.app.errors import UsageError
from tb.io.output_set import OutputSet
from tb.studies.board_build import (NAME, BuildError, build_bitstream, design_files,
                                    pin_map_csv, pin_map_markdown, report_markdown)
from tb.studies.boards import BOARDS, board_names, plan_board

__all__ = ["add_arguments", "run", "OUTPUTS", "PIN_OUTPUTS"]

#: What a build writes into its folder; ``--pins-only`` writes :data:`PIN_OUTPUTS` alone.
PIN_OUTPUTS = ("pinmap.csv", "pinmap.md", f"{NAME}.pcf")
OUTPUTS = PIN_OUTPUTS + (f"{NAME}.bin", "report.md", "report.json")


def board_arg(text):
    """argparse type: a board name of :data:`tb.studies.boards.BOARDS`."""
    if text not in BOARDS:
        raise argparse.ArgumentTypeError(f"unknown board {text!r} (known: "
                                          f"{', '.join(board_names())})")
    return text


def add_arguments(parser):
    """The ``build`` command's options."""
    parser.add_argument("--board", type=board_arg, default="icebreaker",
                        help=f"the board: {', '.join(board_names())}")
    parser.add_argument("-o", "--out", metavar="DIR",
                        help="output folder (default build/<board>)")
    parser.add_argument("--pins-only", action="store_true",
                        help="write the pin map and the constraints only, no bitstream "
                             "(seconds instead of minutes)")
    parser.add_argument("--pnr-seed", type=int, default=1, metavar="S",
                        help="nextpnr placer seed")
    parser.add_argument("--serial-switches", action="store_true",
                        help="the switch controls on 3 pins, for a chain of 74HC595-type "
                             "shift registers (cores with more switches than the board has "
                             "pins: 16 x 4 has 129)")
    parser.add_argument("--quiet", action="store_true", help="no progress lines on stderr")
    add_core_arguments(parser)


def _config(args):
    return (f"{args.channels} channels x {args.pid_blocks} PID blocks, preset {args.preset}, "
            f"gain bits {args.gain_bits}, input_sync {args.input_sync}, "
            f"switch_regs {'on' if args.switch_regs else 'off'}"
            + (", serial switch chain" if args.serial_switches else ""))


def run(args):
    """Plan, build and write the prototype; return the exit status."""
    if args.tuner != "pso" or args.fitness != "accumulator":
        raise UsageError("build needs --tuner pso and --fitness accumulator (a board has no "
                         "pins for an external tuner or fitness)")
    if args.input_sync < 2:
        raise UsageError(f"build needs --input-sync 2..4 (the comparator inputs are "
                         f"asynchronous to the board clock), not {args.input_sync}")
    if args.pnr_seed < 0:
        raise UsageError(f"--pnr-seed must be >= 0, not {args.pnr_seed}")
    core = core_from_args(args)         # one-line ValueError for a bad N, M, preset ...
    # one-line ValueError when the pins do not suffice
    plan = plan_board(core, args.board, serial_switches=args.serial_switches)
    out = args.out or os.path.join("build", args.board)
    config = _config(args)
    t0 = time.monotonic()

    def note(text):
        if not args.quiet:
            print(f"build: [{time.monotonic() - t0:5.0f} s] {text}", file=sys.stderr)

    names = PIN_OUTPUTS if args.pins_only else OUTPUTS
    with OutputSet(out, label="-o") as outs:
        outs.prepare(names)
        with open(outs.stage("pinmap.csv"), "w") as f:
            f.write(pin_map_csv(plan.rows))
        with open(outs.stage("pinmap.md"), "w") as f:
            f.write(pin_map_markdown(plan, config))
        if args.pins_only:
            with open(outs.stage(f"{NAME}.pcf"), "w") as f:
                f.write(design_files(plan)[f"{NAME}.pcf"])
        else:
            try:
                result = build_bitstream(plan, outs.work, seed=args.pnr_seed, note=note)
            except BuildError as exc:
                raise UsageError(f"{args.board}, {args.channels}x{args.pid_blocks}: "
                                 f"{exc}") from None
            for fname in (f"{NAME}.bin", f"{NAME}.pcf"):
                shutil.copyfile(os.path.join(outs.work, fname), outs.stage(fname))
            result.update(board=args.board, config=config)
            with open(outs.stage("report.json"), "w") as f:
                json.dump(result, f, indent=2)
                f.write("\n")
            with open(outs.stage("report.md"), "w") as f:
                f.write(report_markdown(result, config, plan.board.title))
        outs.commit({"build": names})
    if not args.pins_only:
        print(f"{args.board} {args.channels}x{args.pid_blocks}: {result['lc']}/"
              f"{result['lc_available']} LC, {result['ram40']}/{result['ram40_available']} "
              f"RAM40, Fmax {result['fmax_mhz']:.1f} MHz at {result['clock_mhz']:g} MHz, "
              f"{result['bin_bytes']} byte bitstream, {result['seconds']['total']:.0f} s")
    for name in names:
        note(f"wrote {outs.final(name)}")
    return 0
