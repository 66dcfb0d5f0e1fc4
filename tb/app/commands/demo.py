"""Run the paper's experiment end to end on the mixed-signal bridge.

Three channels (DC motor + tachometer, thermal + AD22100, gyroscope), one analog PID block, one
PSO tuner: a momentary disturbance handled by the PID alone (Fig. 8), a sustained one tuned by
the PSO (Figs. 9-10, swarm Fig. 4), and all three channels disturbed at once. Writes VCD waves
with the analog nets, GTKWave save files, PNG figures and a summary table.

``--backend icarus|verilator`` runs the digital side on the generated Verilog under cocotb
instead of Amaranth's simulator (same records; the first run per parameter set builds the
simulator model, cached in ``sim_build/xsim``). The VCD is then the simulator's own dump of
the Verilog (signal names as in the Verilog), merged with the analog nets as usual.
"""

import argparse

from hdl.core import DEFAULT_INPUT_SYNC, DEFAULT_SWITCH_REGS, check_input_sync
from hdl.pso_tuner import PsoConfig, pso_preset
from tb.app import demo as paper_demo
from tb.app.commands.options import add_backend_argument, add_preset_argument, require_backend

__all__ = ["add_arguments", "run"]


def add_arguments(parser):
    """The ``demo`` command's options."""
    parser.add_argument("--out", metavar="DIR", default="waves",
                        help="folder for the VCD files, GTKWave save files and figures")
    parser.add_argument("--mode", choices=("online", "replica"), default="online",
                        help="candidate evaluation in the sustained-disturbance run")
    parser.add_argument("--particles", type=int, default=10, metavar="P",
                        help="PSO swarm size (the paper uses 50; online runs take minutes)")
    parser.add_argument("--iterations", type=int, default=10, metavar="I",
                        help="PSO iterations (the paper uses 50)")
    parser.add_argument("--seed", type=int, default=1, metavar="S", help="PSO LFSR seed")
    add_preset_argument(parser, default="paper-skip",
                        help="tuner preset (its swarm size and iterations are replaced by "
                             "--particles and --iterations)")
    add_backend_argument(parser)
    parser.add_argument("--input-sync", type=int, default=DEFAULT_INPUT_SYNC, metavar="K",
                        help="K-flop synchronisers (2..4) on the core's comparator inputs, as "
                             "the chip has them; 0 = none (the plain logic)")
    parser.add_argument("--switch-regs", action=argparse.BooleanOptionalAction,
                        default=DEFAULT_SWITCH_REGS,
                        help="the core drives the analog switches from flip-flops, as the "
                             "chip does (--no-switch-regs: from the logic's nets)")
    parser.add_argument("--full-vcd", action="store_true",
                        help="keep the bridge harness's bit player (bench.top.player, "
                             "2 bits per window tick) in the VCD files")


def run(args):
    """Run the demo into ``args.out``; return the exit status."""
    # check the tuner parameters and the simulator before minutes of simulation
    PsoConfig("PsoTuner", **pso_preset(args.preset, particles=args.particles,
                                       iterations=args.iterations, seed=args.seed))
    require_backend(args.backend)
    check_input_sync("SwarmPidCore", args.input_sync)   # the core's message, now
    overrides = {"preset": args.preset,
                 "pso": dict(particles=args.particles, iterations=args.iterations,
                             seed=args.seed),
                 "input_sync": args.input_sync, "switch_regs": args.switch_regs}
    if args.backend != "amaranth":
        overrides["backend"] = args.backend
    if getattr(args, "full_vcd", False):
        overrides["full_vcd"] = True
    return paper_demo.run_demo(args.out, mode=args.mode, overrides=overrides)
