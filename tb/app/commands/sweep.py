"""Design-space studies of the PSO tuner (particles, iterations, gain bits, presets, swarm).

Writes, per study, ``sweep_<study>.csv`` (one row per configuration: hit rate of the exact
optimum, median and 95th-percentile F/F_opt, median nominal / actual / distinct evaluations,
median convergence iteration, the grid optimum), ``sweep_<study>_runs.csv`` (one row per tune,
or per particle and iteration for ``convergence``) and ``sweep_<study>.png`` into ``--out``.

Studies: ``particles`` (convergence time vs swarm size, paper Fig. 5), ``iterations``,
``bits`` (best fitness vs gain bits 2..8, exhaustive up to ``--table-max-bits``, a local
search above; tuning cost; the core's iCE40 LUT4 / flip-flop counts from Yosys when available),
``presets`` (each preset per plant), ``convergence`` (the swarm's codes per iteration, Fig. 4),
``memo`` (plant experiments vs the size of the tuner's fitness memo), ``family`` (each of
``--presets`` on a half of the seeded plant family, ``--family-seed``/``--family-size``/
``--half``: hit rate per plant, kind and half; ``sweep_family_kinds.csv`` beside the usual
files), ``architecture`` (N channels, M PID blocks, T tuners: waits for a block against the
derived bound, time out of band, tuner use, iCE40 LUT4 / RAM40; ``--channels``,
``--pid-blocks``, ``--tuners``; :mod:`tb.studies.architecture`). The particles and iterations
studies run the preset without its experiment budget.
Every tune starts from ``--init``.

Runs on the local cores (a process pool, progress on stderr) or, with ``--scheduler``, on a
Dask distributed cluster; the results are identical either way.
"""

import os
import sys

from tb.app.commands.options import (add_preset_argument, code_triple, int_list, plant_list,
                                     require_at_least_one)
from tb.app.errors import UsageError
from tb.bridge.evaluation import CONTROLLERS
from tb.io.output_set import OutputSet
from tb.io.progress import Progress
from tb.studies.sweep import (DEFAULT_BITS, DEFAULT_FAMILY_PRESETS, DEFAULT_ITERATIONS,
                              DEFAULT_MEMO_BITS, DEFAULT_PARTICLES, FAMILY_HALVES, STUDIES,
                              SweepConfig, run_sweep, summary_text, write_outputs)
from tb.studies.architecture import ArchitectureConfig, configurations, run_architecture
from tb.studies.architecture_outputs import architecture_text, write_architecture_outputs
from tb.studies.executors import execute
from tb.studies.tuner_runs import DEFAULT_INIT
from tb.studies.tuning import parse_plant

__all__ = ["add_arguments", "run"]


#: The architecture study's defaults (the issue's 4, 8, 16 channels, 1, 2, 4 blocks, 1, 2
#: tuners).
ARCH_DEFAULTS = ArchitectureConfig()


def _names(text):
    return tuple(p.strip() for p in text.split(",") if p.strip())


#: most local worker processes per core: each imports numpy, Amaranth and the models (~100 MB)
#: and more than a few per core only adds memory and start-up time
MAX_JOBS_PER_CORE = 4


def _max_jobs():
    return MAX_JOBS_PER_CORE * (os.cpu_count() or 1)


def _files(studies, plots):
    """The names the studies may write: one output set per study (key ``sweep_<study>``)."""
    sets = {}
    for study in studies:
        names = [f"sweep_{study}.csv", f"sweep_{study}_runs.csv"]
        if plots:
            names.append(f"sweep_{study}.png")
        if study == "family":
            names.append("sweep_family_kinds.csv")
        sets[f"sweep_{study}"] = names
    return sets


def _by_study(paths, sets):
    """The written ``paths`` (staged) as ``{set key: [names]}``."""
    key_of = {name: key for key, names in sets.items() for name in names}
    out = {}
    for p in paths:
        name = os.path.basename(p)
        out.setdefault(key_of[name], []).append(name)
    return out


def _connect(address):
    """A Dask ``Client`` for ``address`` (before any work, so a wrong address is one line)."""
    try:
        from distributed import Client   # optional, and slow to import: only for --scheduler
    except ImportError:
        raise UsageError("--scheduler needs dask[distributed]: pip install "
                         "'dask[distributed]'") from None
    try:
        return Client(address, timeout="10s", set_as_default=False)
    except (OSError, TimeoutError, ValueError) as exc:
        raise UsageError(f"cannot connect to the Dask scheduler {address}: "
                         f"{str(exc).splitlines()[0] if str(exc) else type(exc).__name__}") \
            from None


def add_arguments(parser):
    """The ``sweep`` command's options."""
    parser.add_argument("--study", type=_names, default=("particles",), metavar="NAMES",
                        help="comma-separated: particles, iterations, bits, presets, "
                             "convergence, memo, family, architecture, or all. Cost as shipped, "
                             "with --jobs 1 on a 2-core machine: 3-5 s each, family 16 s, bits "
                             "~9 min (above --table-max-bits its codes are simulated on demand, "
                             "not tabled), architecture 1-2 min with --no-synth and several "
                             "more for its Yosys runs")
    parser.add_argument("--plants", type=plant_list, default=("motor", "thermal", "gyro"),
                        metavar="PLANTS",
                        help="comma-separated plant specs, e.g. 'motor,tf:1;1,3,3,1,gyro' "
                             "(quoted: a semicolon ends a shell command); a tf: plant's "
                             "coefficients run up to the next plant name or tf: (see tune "
                             "--help for tf:)")
    parser.add_argument("--seeds", type=int, default=None, metavar="N",
                        help="seeds per configuration (default: 20; the architecture "
                             "study's random scenario 5)")
    parser.add_argument("--seed-start", type=int, default=1, metavar="S",
                        help="first LFSR seed")
    add_preset_argument(parser, default="fast",
                        help="base tuner preset of the particles, iterations, bits and memo "
                             "studies")
    parser.add_argument("--particles", type=int_list, default=DEFAULT_PARTICLES,
                        metavar="LIST", help="swarm sizes of the particles study")
    parser.add_argument("--iterations", type=int_list, default=DEFAULT_ITERATIONS,
                        metavar="LIST", help="iteration budgets of the iterations study")
    parser.add_argument("--fixed-iterations", type=int, default=50, metavar="I",
                        help="iterations of the particles study")
    parser.add_argument("--bits", type=int_list, default=DEFAULT_BITS, metavar="LIST",
                        help="gain bits of the bits study (2..8)")
    parser.add_argument("--memo-bits", type=int_list, default=DEFAULT_MEMO_BITS,
                        metavar="LIST", help="memo index bits of the memo study (0..12)")
    parser.add_argument("--init", type=code_triple, default=DEFAULT_INIT, metavar="KP,KI,KD",
                        help="the codes every tune starts from (evaluated first)")
    family = parser.add_argument_group("family study (analog_models/plant_family.py)")
    family.add_argument("--family-seed", type=int, default=2026, metavar="S",
                        help="seed of the plant family")
    family.add_argument("--family-size", type=int, default=48, metavar="N",
                        help="plants in the family (>= 16, shared between 8 kinds)")
    family.add_argument("--half", choices=FAMILY_HALVES, default="test",
                        help="the family's half to run: report test, fit on fit")
    family.add_argument("--presets", type=_names, default=DEFAULT_FAMILY_PRESETS,
                        metavar="NAMES", help="comma-separated tuner presets of the family "
                                              "study")
    arch = parser.add_argument_group("architecture study (tb/studies/architecture.py)")
    arch.add_argument("--channels", type=int_list, default=ARCH_DEFAULTS.channels,
                      metavar="LIST", help="channel counts N (1..16)")
    arch.add_argument("--pid-blocks", type=int_list, default=ARCH_DEFAULTS.pid_blocks,
                      metavar="LIST", help="PID block counts M (combinations with M > N are "
                                           "skipped)")
    arch.add_argument("--tuners", type=int_list, default=ARCH_DEFAULTS.tuners, metavar="LIST",
                      help="tuner counts T (combinations with T > M are skipped)")
    parser.add_argument("--table-max-bits", type=int, default=6, metavar="B",
                        help="largest bit count with a full fitness table (above: local "
                             "optimum search and lazily simulated fitness)")
    parser.add_argument("--lazy-seeds", type=int, default=10, metavar="N",
                        help="seeds of the tuner runs above --table-max-bits")
    parser.add_argument("--controller", choices=CONTROLLERS, default="circuit",
                        help="PID model: the op-amp circuit's linear model, the circuit with "
                             "every stage on its rails (saturating; ~1.2-1.6x the table time), "
                             "or the ideal PID (no on-chip R/C limits; the thermal channel's "
                             "circuit needs >= 4 bits)")
    parser.add_argument("--parts", choices=("model", "chip"), default="model",
                        help="the PID circuit's design: the fitness model's (resistors to "
                             "10 GOhm) or parts a chip has (poly to 10 MOhm, switched "
                             "capacitors; bit counts no such design builds are reported as "
                             "not realisable)")
    parser.add_argument("--out", default="sweep-out", metavar="DIR",
                        help="output folder (created)")
    parser.add_argument("--jobs", type=int, metavar="N",
                        help="local worker processes (default: all cores; 1 = in-process)")
    parser.add_argument("--scheduler", metavar="ADDRESS",
                        help="run the tasks on a Dask distributed scheduler "
                             "(e.g. tcp://10.0.0.5:8786)")
    parser.add_argument("--no-plots", action="store_true", help="CSV only")
    parser.add_argument("--no-synth", action="store_true",
                        help="bits study: no Yosys synthesis (LUT counts) of the core")
    parser.add_argument("--quiet", action="store_true", help="no progress on stderr")


def _architecture_config(args, studies):
    """The architecture study's config, or None when ``studies`` do not include it; its
    options given without it are an error (a choice the run would silently ignore)."""
    given = [opt for opt, key in (("--channels", "channels"), ("--pid-blocks", "pid_blocks"),
                                  ("--tuners", "tuners"))
             if getattr(args, key) is not getattr(ARCH_DEFAULTS, key)]
    if "architecture" not in studies:
        if given:
            raise UsageError(f"{given[0]} is an option of the architecture study, which "
                             f"--study does not include")
        return None
    for key, lo, hi in (("channels", 1, 16), ("pid_blocks", 1, 16), ("tuners", 1, 16)):
        for v in getattr(args, key):
            if not lo <= v <= hi:
                raise UsageError(f"--{key.replace('_', '-')} must be integers in {lo}..{hi}, "
                                 f"not {v}")
    seeds = 5 if args.seeds is None else args.seeds
    if not 1 <= seeds <= 1000:
        raise UsageError(f"--seeds must be in 1..1000 for the architecture study, not {seeds}")
    cfg = ArchitectureConfig(channels=args.channels, pid_blocks=args.pid_blocks,
                             tuners=args.tuners, seeds=seeds, seed_start=args.seed_start,
                             preset=args.preset, synth=not args.no_synth)
    if not configurations(cfg):
        raise UsageError("no configuration of --channels, --pid-blocks, --tuners has "
                         "M <= N and T <= M")
    return cfg


def run(args):
    """Run the studies of ``args.study`` and write their files; return the exit status."""
    studies = STUDIES + ("architecture",) if args.study == ("all",) else args.study
    if args.jobs is not None and args.jobs < 1:
        raise UsageError(f"--jobs must be >= 1, not {args.jobs}")
    if args.jobs is not None and args.jobs > _max_jobs():
        raise UsageError(f"--jobs must be at most {_max_jobs()} ({MAX_JOBS_PER_CORE} per core "
                         f"of {os.cpu_count() or 1}), not {args.jobs}")
    if args.jobs is not None and args.scheduler:
        raise UsageError("give either --jobs or --scheduler, not both")
    require_at_least_one(args, ("particles", "iterations"))
    if args.presets is not DEFAULT_FAMILY_PRESETS and "family" not in studies:
        # given but unused would look like a choice the run honoured
        raise UsageError("--presets chooses the tuner presets of the family study, which "
                         "--study does not include; the presets study always compares every "
                         "preset")
    arch = _architecture_config(args, studies)
    tuner_studies = tuple(s for s in studies if s != "architecture")
    for p in args.plants:
        parse_plant(p)          # one-line error for an unknown or malformed plant
    cfg = None
    if tuner_studies or arch is None:
        cfg = SweepConfig(studies=tuner_studies, plants=args.plants,
                          seeds=20 if args.seeds is None else args.seeds,
                          seed_start=args.seed_start, preset=args.preset,
                          particles=args.particles, iterations=args.iterations,
                          bits=args.bits, memo_bits=args.memo_bits,
                          fixed_iterations=args.fixed_iterations,
                          table_max_bits=args.table_max_bits, lazy_seeds=args.lazy_seeds,
                          controller=args.controller, parts=args.parts,
                          synth=not args.no_synth, init_codes=args.init,
                          family_seed=args.family_seed, family_size=args.family_size,
                          half=args.half, presets=args.presets)
    sets = _files(cfg.studies if cfg is not None else (), not args.no_plots)
    if arch is not None:
        sets.update(_files(("architecture",), not args.no_plots))
    # the lock and a writable --out before any work; the files replace the studies' earlier
    # ones as one set (tb/io/output_set.py)
    client = _connect(args.scheduler) if args.scheduler else None
    texts = []
    try:
        with OutputSet(args.out) as outs:
            outs.prepare(name for names in sets.values() for name in names)
            progress = Progress(None if args.quiet else sys.stderr, label="sweep: ")
            staged = []
            if cfg is not None:
                result = run_sweep(cfg, jobs=args.jobs, scheduler=client, progress=progress)
                staged += write_outputs(result, outs.new, plots=not args.no_plots)
                texts.append(summary_text(result))
            if arch is not None:
                def run_tasks(fn, tasks, label=""):
                    return execute(fn, tasks, jobs=args.jobs, scheduler=client,
                                   progress=progress, label=label)
                result = run_architecture(arch, run_tasks, progress=progress)
                staged += write_architecture_outputs(result, outs.new,
                                                     plots=not args.no_plots)
                texts.append(architecture_text(result))
            outs.commit(_by_study(staged, sets))
    finally:
        if client is not None:
            client.close()
    paths = [outs.final(os.path.basename(p)) for p in staged]
    print("\n\n".join(texts))
    if not args.quiet:
        for p in paths:
            print(f"wrote {p}", file=sys.stderr)
    return 0
