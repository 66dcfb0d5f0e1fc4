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

from hdl.core import check_input_sync
from hdl.pso_tuner import PsoConfig, pso_preset
from tb.app import demo as paper_demo
from tb.app.commands.options import (add_backend_argument, add_chip_arguments,
                                     add_preset_argument, require_backend)

__all__ = ["add_arguments", "run"]


def add_arguments(parser):
    """The ``demo`` command's options."""
    parser.add_argument("--out", metavar="DIR", default="waves",
                        help="folder for the VCD files, GTKWave save files and figures")
    parser.add_argument("--mode", choices=("online", "replica"), default="online",
                        help="candidate evaluation in the sustained-disturbance run")
    parser.add_argument("--particles", type=int, default=10, metavar="P",
                        help="PSO swarm size (the paper uses 50: with 50 iterations the demo "
                             "takes over half an hour)")
    parser.add_argument("--iterations", type=int, default=10, metavar="I",
                        help="PSO iterations (the paper uses 50)")
    parser.add_argument("--seed", type=int, default=1, metavar="S", help="PSO LFSR seed")
    add_preset_argument(parser, default="paper-skip",
                        help="tuner preset (its swarm size and iterations are replaced by "
                             "--particles and --iterations)")
    add_backend_argument(parser)
    add_chip_arguments(parser)
    parser.add_argument("--controller", choices=("circuit", "saturating"), default="circuit",
                        help="the PID blocks' model in the live loops and the fitness "
                             "experiments: the circuit's linear model or every "
                             "op-amp stage on its rails (saturating: closer to SPICE at high "
                             "codes, ~1.2-1.5x the analog time)")
    parser.add_argument("--parts", choices=("model", "chip"), default="model",
                        help="the PID blocks' design: the fitness model's (resistors to "
                             "10 GOhm) or parts a chip has (poly to 10 MOhm, switched "
                             "capacitors for the thermal channel)")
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
    if args.controller != "circuit":
        overrides["controller"] = args.controller
    if args.parts != "model":
        overrides["parts"] = args.parts
    if args.backend != "amaranth":
        overrides["backend"] = args.backend
    if getattr(args, "full_vcd", False):
        overrides["full_vcd"] = True
    return paper_demo.run_demo(args.out, mode=args.mode, overrides=overrides)
