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

from tb.bridge.backends import BACKENDS


def add_arguments(parser):
    parser.add_argument("--out", metavar="DIR", default="waves",
                        help="folder for the VCD files, GTKWave save files and figures")
    parser.add_argument("--mode", choices=("online", "replica"), default="online",
                        help="candidate evaluation in the sustained-disturbance run")
    parser.add_argument("--particles", type=int, default=10, metavar="P",
                        help="PSO swarm size (the paper uses 50; online runs take minutes)")
    parser.add_argument("--iterations", type=int, default=10, metavar="I",
                        help="PSO iterations (the paper uses 50)")
    parser.add_argument("--seed", type=int, default=1, metavar="S", help="PSO LFSR seed")
    parser.add_argument("--preset", choices=_preset_names(), default="paper-skip",
                        help="tuner preset (its swarm size and iterations are replaced by "
                             "--particles and --iterations)")
    parser.add_argument("--backend", choices=BACKENDS, default="amaranth",
                        help="where the digital side runs: Amaranth's simulator, or the "
                             "generated Verilog under cocotb on Icarus or Verilator")


def _preset_names():
    from hdl.pso_tuner import PSO_PRESETS
    return sorted(PSO_PRESETS)


def run(args):
    from hdl.pso_tuner import PsoConfig
    from tb.bridge.backends import backend_missing
    from tb.app.cli import UsageError
    from tb.app.demo import run_demo
    # check the tuner parameters and the simulator before minutes of simulation
    from hdl.pso_tuner import pso_preset
    PsoConfig("PsoTuner", **pso_preset(args.preset, particles=args.particles,
                                       iterations=args.iterations, seed=args.seed))
    missing = backend_missing(args.backend)
    if missing:
        raise UsageError(f"--backend {args.backend}: {missing}")
    overrides = {"preset": args.preset,
                 "pso": dict(particles=args.particles, iterations=args.iterations,
                             seed=args.seed)}
    if args.backend != "amaranth":
        overrides["backend"] = args.backend
    return run_demo(args.out, mode=args.mode, overrides=overrides)
