"""Tune one plant with the chip's PSO tuner and report gains, fitness, step response and cost.

PLANT is ``motor``, ``thermal``, ``gyro`` (the channel presets) or a transfer function
``tf:NUM;DEN[;delay=SECONDS]``: NUM and DEN are comma-separated coefficients in descending
powers of s, the two lists separated by a semicolon, and the optional third field an input dead
time in seconds. ``tf:1;1,3,3,1`` is 1 / (s^3 + 3 s^2 + 3 s + 1) = 1 / (s + 1)^3;
``tf:0.01;0.005,0.06,0.1001`` is 0.01 / (0.005 s^2 + 0.06 s + 0.1001) (a DC motor's speed);
``tf:2;10,1;delay=0.5`` is 2 e^(-0.5 s) / (10 s + 1). Quote it in the shell (a semicolon ends
a command there): ``--plant 'tf:1;1,3,3,1'``. Order at most 10, proper (NUM no longer than
DEN). For a ``tf:`` plant the chip's ``u`` drives the plant
input directly, the step goes from 0 to 0.4 x 2.5 V x |DC gain| (1.0 for an integrating plant),
the window is 4x the sum of the plant's time constants and dead time (sample period = window /
2000), and each gain's top code is twice its Ziegler-Nichols value (a lightly damped pole pair,
zeta < 0.3, or one integrator: twice a design whose zeros cancel the pair or the lag, the
pair-cancelling and integrating PD rules) unless ``--kp-max``, ``--ki-max``, ``--kd-max`` are
given (details: ``tb/studies/plants.py``).

Above 6 gain bits the replica fitness is simulated on demand (blocks of 8x8x8 codes) rather
than tabulated, unless --exhaustive asks for the full table (2^(3B) step experiments: minutes
at 7 bits, most of an hour at 8).

Progress goes to stderr; the result to stdout, as text or (``--json``) as one JSON object with
these keys (times in seconds, gains in V/V, 1/s, s; ``null`` for a time that never occurs):

  plant, channel, mode, preset, engine, seed, gain_bits
  tuner            the tuner's parameters (particles, iterations, w, c1, c2, v_max,
                   skip_unmoved, stall_iterations, frac_bits, fitness_bits, seed, gain_bits,
                   memo_bits, eval_budget); a preset's v_max is scaled to the gain bits
  window_s, window_ticks, tick_s   the evaluation window (s, accumulator ticks, s per tick)
  ranges           {kp_max, ki_max, kd_max}: the gains at the top code
  init_codes, init_fitness         the codes the tune started from and their fitness
  codes            the resulting [kp, ki, kd] codes (the tuner's best; online mode: the
                   codes installed, i.e. the start codes unless the confirmation agreed);
                   gains {kp, ki, kd}: their physical gains
  fitness          the tuner's best fitness (online modes: as measured on the live loop)
  replica_fitness  the replica fitness of ``codes`` (= fitness in replica mode)
  objective        {name, beta_shift, late_weights, small_step, stress_gain,
                   experiments_per_evaluation}: what the fitness counts
                   (tb/studies/objectives.py; 2 experiments per evaluation with a small step,
                   3 with a stress experiment)
  sensor           {ripple, noise_rms (V), noise_seed, effects}: sensor effects in the
                   fitness experiment (--sensor-ripple, --sensor-noise; effects lists the
                   ones the channel's sensor has: ChargePumpRipple for the tachometer,
                   SensorNoise); all off by default (the averaged sensors)
  controller       the PID model of the experiments: circuit (linear) or saturating
  parts            the circuit's design: model (resistors to 10 GOhm) or chip (--parts chip:
                   tb.bridge.evaluation.chip_circuit_for)
  improved         the codes changed: fitness < init_fitness; in online mode only when the
                   final confirmation (start and result re-measured back to back) agreed,
                   unless --no-confirm
  metrics          step response of ``codes`` (replica experiment): overshoot_pct,
                   rise_time_s, settling_time_s (2 %), iae (V s), peak_time_s, final_error (V)
  linear           the independent small-signal check of ``codes`` (python-control: the
                   plant linearised at the step's mid point, the ideal PID with the
                   circuit's derivative filter, no rails; tb/studies/linear_check.py):
                   stable, overshoot_pct, settling_time_s (2 %, null if still outside
                   after horizon_s = 10 windows), settles_in_window, iae (V s),
                   steady_state_error, gain_margin (null = infinite), phase_margin_deg,
                   ms (peak sensitivity), crossover_rad_s, load_iae (V s per V of a load
                   step on u), load_peak, top_codes, gains {kp, ki, kd, tau_d}, window_s,
                   controller {num, den}: the tuned C(s) as control.tf(num, den)
  plot             (--plot) the path of the loop figure
  warnings         one line each: unstable small-signal loop, no settling inside the
                   window, steady-state error, a gain at its top code, Ms > 2
  evaluations      {nominal: P x iterations run, actual: plant experiments (eval_start
                   pulses), memo_hits: evaluations answered by the fitness memo,
                   distinct: distinct codes evaluated, to_best: evaluations until the
                   final best was first requested}
  iterations_run, convergence_iteration (first iteration with the final best fitness),
  stopped_early, tuner_cycles (tuner clock cycles without the fitness waits), tune_time_s
  notes            the channel's notes (for a tf: plant: how its channel was derived)
  quality          F / F_opt: replica_fitness over the optimum of the full fitness table,
                   whenever one is computed (replica mode up to 6 bits, --baseline up to 6
                   bits, --exhaustive); else null
  exhaustive       (--exhaustive) {codes, fitness, n_optimal, gains, metrics, linear, hit (the
                   tuner's replica fitness equals the optimum), quality (F / F_opt),
                   evaluations}
  baselines        (--baseline) list of {method, gains (the rule's), codes, snapped_gains,
                   clipped, fitness, quality (F / F_opt; null above 6 bits without
                   --exhaustive), metrics, linear, identification, note}
  live             (online mode) the live loop: experiments (tune + confirmation),
                   tune_experiments, plant_time_s (guard + window ticks x tick_s, summed),
                   max_deviation_v / max_deviation_rel (largest |v_meas - v_final| over every
                   experiment, V / fraction of the channel's step), guard_ticks {total, median,
                   max}, timeouts, stuck, invalid (timed-out experiments, answered with the
                   saturated fitness), parameters {guard_ticks, guard_timeout, trip_ticks,
                   step_fraction, test_step_v, band_v, guard_band, guard_codes,
                   confirm, confirm_scale, small_guard_scale, invalidate_timeouts},
                   proposed_codes (the tuner's result), tuner_improved, confirmation
                   {pairs: [{guard, start_fitness, proposed_fitness, valid}] (start and
                   result re-measured under the start's guard, then the result's), valid,
                   install, start_fitness, proposed_fitness} (null without one);
                   with --exhaustive also init_replica_fitness, proposed_replica_fitness and
                   improved_replica (replica fitness of codes < of init_codes)
  online_windows   (online-square mode) windows run on the live loop
  wall_time_s      the whole command

With ``--evaluate KP,KI,KD`` no tune runs: the codes are scored as they are, on the nominal
plant or (``--scenario NAME``, ``--scenario all``) under the preset's plant changes; JSON keys
plant, channel, codes, objective, sensor, gain_bits, window_s, ranges, wall_time_s and rows: one per scenario
{scenario (null = nominal), gains, fitness, err_count, ovs_count, metrics, linear, warnings}.

Modes: ``replica`` (every candidate from the same state: the yardstick); ``online`` (the
chip's live experiment, hdl/live_experiment.py: per candidate a guard lowers the reference
by the test step and holds the loop with the guard codes until the window comparator is quiet,
then the candidate answers the step back up; tb/studies/live_loop.py); ``online-square``
(the earlier live loop driven by a square-wave reference, each candidate from the state the
previous one left).
"""

import json
import os
import sys

from tb.app.commands.options import (add_memo_budget_arguments, add_preset_argument,
                                     code_triple, require_at_least_one)
from tb.app.errors import UsageError
from tb.app.help_format import RawEpilogHelpFormatter
from tb.io.progress import Progress
from tb.studies.baselines import BASELINE_GROUPS
from tb.bridge.evaluation import CHANNEL_NAMES
from tb.studies.code_evaluation import evaluate_codes, evaluation_text
from tb.studies.fitness_modes import make_evaluator
from tb.studies.loop_plots import write_loop_figure
from tb.studies.objectives import CHOSEN
from tb.studies.live_loop import CONFIRM_MODES, DEFAULT_GUARD, GUARD_POLICIES, plant_guard
from tb.studies.tuning import MODES, result_text, tune

__all__ = ["add_arguments", "run"]


def add_arguments(parser):
    """The ``tune`` command's options (the JSON keys in the epilog of its ``--help``)."""
    parser.formatter_class = RawEpilogHelpFormatter  # the JSON keys as written
    doc = __doc__.strip()
    parser.epilog = doc[doc.index("PLANT is"):]
    parser.add_argument("--plant", required=True, metavar="PLANT",
                        help="motor, thermal, gyro or tf:NUM;DEN[;delay=SECONDS] (coefficients in "
                             "descending powers of s; below)")
    parser.add_argument("--mode", choices=MODES, default="replica",
                        help="replica: every candidate from the same state (repeatable); "
                             "online: the chip's live experiment (guard, then a test step) "
                             "on one live loop; online-square: the earlier square-wave live "
                             "loop")
    add_preset_argument(parser, default="fast",
                        help="tuner parameter set (hdl/pso_tuner.py PSO_PRESETS)")
    parser.add_argument("--engine", choices=("model", "rtl"), default="model",
                        help="model: bit-exact reference model; rtl: the Amaranth tuner in "
                             "simulation")
    parser.add_argument("--seed", type=int, default=1, help="LFSR seed, 1..65535")
    parser.add_argument("--gain-bits", type=int, default=4, metavar="B",
                        help="bits per gain code, 2..8")
    parser.add_argument("--kp-max", type=float, metavar="X", help="Kp at the top code (V/V)")
    parser.add_argument("--ki-max", type=float, metavar="X", help="Ki at the top code (1/s)")
    parser.add_argument("--kd-max", type=float, metavar="X", help="Kd at the top code (s)")
    parser.add_argument("--window", type=float, metavar="S",
                        help="step-experiment (evaluation window) length in seconds")
    parser.add_argument("--init", type=code_triple, default=(0, 0, 0), metavar="KP,KI,KD",
                        help="the channel's codes before the tune (evaluated first)")
    parser.add_argument("--scenario", metavar="NAME",
                        help="a named disturbance of a preset (motor: load, flywheel; "
                             "thermal: draught, cold; gyro: payload, drag); with --evaluate "
                             "also all (nominal and every named one)")
    parser.add_argument("--particles", type=int, metavar="P", help="override the preset's P")
    parser.add_argument("--iterations", type=int, metavar="I",
                        help="override the preset's iterations")
    add_memo_budget_arguments(parser)
    live = parser.add_argument_group("online mode (the live experiment)")
    live.add_argument("--guard-ticks", type=int, metavar="N",
                      help=f"quiet comparator ticks that end a guard, 1..65535 (default "
                           f"{DEFAULT_GUARD['guard_ticks']}, the thermal channel "
                           f"{plant_guard('thermal')['guard_ticks']})")
    live.add_argument("--guard-timeout", type=int, metavar="N",
                      help=f"most ticks a guard lasts, guard-ticks..16777216 (default "
                           f"{DEFAULT_GUARD['guard_timeout']}, the thermal channel "
                           f"{plant_guard('thermal')['guard_timeout']})")
    live.add_argument("--trip-ticks", type=int, default=DEFAULT_GUARD["trip_ticks"],
                      metavar="N", help="ticks within which the comparator must trip on the "
                                        "test step (else stuck), 0..guard-timeout; 0 = no check")
    live.add_argument("--guard-band", type=float, default=DEFAULT_GUARD["guard_band"],
                      metavar="X", help="the guard's comparator band (quiet = at rest) as a "
                                        "fraction of the test step, in (0, 1)")
    live.add_argument("--small-guard-scale", type=int, choices=(1, 2, 4, 8, 16),
                      default=DEFAULT_GUARD["small_guard_scale"], metavar="K",
                      help="the small and stress experiments' guards last K times the quiet "
                           "ticks and time-out (1, 2, 4, 8, 16; two-step objectives only)")
    live.add_argument("--step-fraction", type=float, default=1.0, metavar="X",
                      help="test step as a fraction of the channel's step, in (0, 1]")
    live.add_argument("--guard-codes", choices=GUARD_POLICIES, default=GUARD_POLICIES[0],
                      help="codes that hold the guards (tb/studies/live_loop.py)")
    live.add_argument("--no-confirm", action="store_true",
                      help="install the tuner's result without the final confirmation")
    live.add_argument("--confirm", choices=CONFIRM_MODES, default=CONFIRM_MODES[0],
                      help="the final confirmation: as the chip's TuneConfirmation (chip), or "
                           "under both sides' guards, 4x longer (pairs, not in the RTL)")
    parser.add_argument("--objective", default="paper", metavar="NAME",
                        help="the fitness objective: paper, b<k>, late<k>, small<k>, "
                             "small-late<k>, tiny<k>, tiny-late<k>, the small/tiny ones with "
                             "-x2/-x3/-x4 for a stress experiment at that input gain "
                             "(tb/studies/objectives.py; "
                             f"{CHOSEN} was chosen on the plant family's FIT half)")
    parser.add_argument("--controller", choices=("circuit", "saturating"), default="circuit",
                        help="the PID model of the fitness experiments: the op-amp circuit's "
                             "linear model, or the circuit with every stage on its rails "
                             "(saturating: closer to SPICE at high codes, ~1.2-1.6x the "
                             "table time; replica and online modes)")
    parser.add_argument("--parts", choices=("model", "chip"), default="model",
                        help="the PID circuit's design: the fitness model's (resistors to "
                             "10 GOhm) or parts a chip has (poly to 10 MOhm, "
                             "switched-capacitor resistors for the thermal channel; their "
                             "leakage and injection with --controller saturating)")
    parser.add_argument("--sensor-ripple", action="store_true",
                        help="put the sensor's ripple into the fitness experiment (the motor's "
                             "2-pulse tachometer: 0.32 V peak-to-peak; replica mode)")
    parser.add_argument("--sensor-noise", type=float, default=0.0, metavar="MV",
                        help="white noise on the sensor output in the fitness experiment, mV "
                             "rms per loop sample (replica mode)")
    parser.add_argument("--noise-seed", type=int, default=0, metavar="N",
                        help="seed of --sensor-noise's sequence")
    parser.add_argument("--exhaustive", action="store_true",
                        help="also search all 2^(3B) codes and say whether the tuner hit "
                             "the optimum")
    parser.add_argument("--baseline", choices=("all", "zn", "relay", "simc"),
                        help="classical tunings beside the PSO result (zn = step-response "
                             "and ultimate-gain Ziegler-Nichols)")
    parser.add_argument("--evaluate", type=code_triple, metavar="KP,KI,KD",
                        help="score these codes without tuning: fitness, step response and "
                             "the small-signal check (with --scenario NAME or all)")
    parser.add_argument("--plot", metavar="DIR",
                        help="also write DIR/tune_<plant>.png (with --evaluate "
                             "DIR/evaluate_<plant>.png): the chip's step, the small-signal "
                             "step, Bode and Nyquist of the loop (tb/studies/loop_plots.py)")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--quiet", action="store_true", help="no progress on stderr")


_LIVE_DEFAULTS = {"guard_ticks": None, "guard_timeout": None,
                  "trip_ticks": DEFAULT_GUARD["trip_ticks"], "step_fraction": 1.0,
                  "guard_band": DEFAULT_GUARD["guard_band"],
                  "small_guard_scale": DEFAULT_GUARD["small_guard_scale"],
                  "guard_codes": GUARD_POLICIES[0], "no_confirm": False,
                  "confirm": CONFIRM_MODES[0]}


def live_options(args):
    """The live-experiment options, checked (one-line :class:`UsageError` messages)."""
    given = [k for k, v in _LIVE_DEFAULTS.items() if getattr(args, k) != v]
    if args.mode != "online":
        if given:
            raise UsageError(f"--{given[0].replace('_', '-')} needs --mode online")
        return None
    own = plant_guard(args.plant)       # the plant's own guard length unless given
    g = own["guard_ticks"] if args.guard_ticks is None else args.guard_ticks
    t = own["guard_timeout"] if args.guard_timeout is None else args.guard_timeout
    r, f = args.trip_ticks, args.step_fraction
    if not 1 <= g <= 65535:
        raise UsageError(f"--guard-ticks must be in 1..65535, not {g}")
    if not g <= t <= 1 << 24:
        raise UsageError(f"--guard-timeout must be in --guard-ticks..16777216 "
                         f"({g}..16777216), not {t}")
    if not 0 <= r <= t:
        raise UsageError(f"--trip-ticks must be in 0..--guard-timeout (0..{t}), not {r}")
    if not 0 < f <= 1:        # also rejects nan
        raise UsageError(f"--step-fraction must be in (0, 1], not {f:g}")
    if not 0 < args.guard_band < 1:
        raise UsageError(f"--guard-band must be in (0, 1), not {args.guard_band:g}")
    if t * args.small_guard_scale > 1 << 24:
        raise UsageError(f"--guard-timeout x --small-guard-scale must be at most 16777216, "
                         f"not {t * args.small_guard_scale}")
    return {"guard_ticks": g, "guard_timeout": t, "trip_ticks": r, "step_fraction": f,
            "guard_band": args.guard_band, "guard_codes": args.guard_codes,
            "confirm": args.confirm, "small_guard_scale": args.small_guard_scale}


_TUNE_ONLY = ("mode", "engine", "seed", "particles", "iterations", "exhaustive", "baseline")


def _run_evaluate(args):
    """``--evaluate``: score fixed codes, no tuner (tb/studies/code_evaluation.py)."""
    parser_defaults = {"mode": "replica", "engine": "model", "seed": 1, "particles": None,
                       "iterations": None, "exhaustive": False, "baseline": None}
    for k in _TUNE_ONLY:
        if getattr(args, k) != parser_defaults[k]:
            raise UsageError(f"--{k} does not apply to --evaluate (no tune runs)")
    if not 2 <= args.gain_bits <= 8:
        raise UsageError(f"--gain-bits must be in 2..8, not {args.gain_bits}")
    if args.controller != "circuit":
        raise UsageError("--controller saturating does not apply to --evaluate (its linear "
                         "check needs the linear model)")
    if args.parts != "model":
        raise UsageError("--parts chip does not apply to --evaluate (its linear check is of "
                         "the fitness model's design)")
    record = evaluate_codes(args.plant, args.evaluate, scenario=args.scenario,
                            gain_bits=args.gain_bits, kp_max=args.kp_max, ki_max=args.ki_max,
                            kd_max=args.kd_max, window=args.window, objective=args.objective,
                            sensor=args.sensor)
    if args.plot:
        record["plot"] = _plot(args, "evaluate", [("codes", args.evaluate)])
    if args.json:
        print(json.dumps(record, allow_nan=False))
    else:
        print(evaluation_text(record))
    return 0


def _plot(args, what, entries):
    """Write the loop figure of ``entries`` ((label, codes) pairs) into ``args.plot``."""
    ev = make_evaluator(args.plant, gain_bits=args.gain_bits, kp_max=args.kp_max,
                        ki_max=args.ki_max, kd_max=args.kd_max, window=args.window,
                        objective=args.objective, sensor=args.sensor,
                        scenario=None if args.scenario in (None, "all") else args.scenario,
                        controller=args.controller, parts=args.parts)
    name = args.plant if args.plant in CHANNEL_NAMES else "tf"
    return write_loop_figure(ev, entries, os.path.join(args.plot, f"{what}_{name}.png"),
                             f"swarmpid tune {args.plant}")


def _sensor(args):
    """The sensor-effect options of the command line (one-line :class:`UsageError`)."""
    mv = args.sensor_noise
    if not 0 <= mv < float("inf"):           # also rejects nan
        raise UsageError(f"--sensor-noise must be a finite number of mV >= 0, not {mv:g}")
    if args.noise_seed < 0:
        raise UsageError(f"--noise-seed must be >= 0, not {args.noise_seed}")
    if args.noise_seed and not mv:
        raise UsageError("--noise-seed needs --sensor-noise")
    sensor = {"ripple": args.sensor_ripple, "noise_rms": mv * 1e-3,
              "noise_seed": args.noise_seed}
    if (args.sensor_ripple or mv) and args.mode != "replica":
        raise UsageError("--sensor-ripple and --sensor-noise need --mode replica (the live "
                         "loop's stepper runs the averaged sensors)")
    return sensor


def run(args):
    """Tune ``args.plant`` and print the result; return the exit status."""
    args.sensor = _sensor(args)
    if args.evaluate is not None:
        return _run_evaluate(args)
    if args.scenario == "all":
        raise UsageError("--scenario all needs --evaluate (a tune runs on one plant)")
    if not 1 <= args.seed <= 65535:
        raise UsageError(f"--seed must be in 1..65535, not {args.seed}")
    if not 2 <= args.gain_bits <= 8:
        raise UsageError(f"--gain-bits must be in 2..8, not {args.gain_bits}")
    require_at_least_one(args, ("particles", "iterations"))
    live = live_options(args)
    progress = Progress(None if args.quiet else sys.stderr, label="tune: ")
    record = tune(args.plant, mode=args.mode, preset=args.preset, engine=args.engine,
                  seed=args.seed, gain_bits=args.gain_bits, kp_max=args.kp_max,
                  ki_max=args.ki_max, kd_max=args.kd_max, window=args.window,
                  exhaustive=args.exhaustive,
                  baselines=BASELINE_GROUPS[args.baseline] if args.baseline else (),
                  init_codes=args.init, scenario=args.scenario,
                  overrides={"particles": args.particles, "iterations": args.iterations,
                             "memo_bits": args.memo_bits, "eval_budget": args.eval_budget},
                  progress=progress, live=live, confirm=not args.no_confirm,
                  objective=args.objective, sensor=args.sensor, controller=args.controller,
                  parts=args.parts)
    if args.plot:
        entries = [("result", record["codes"])]
        if "exhaustive" in record and record["exhaustive"]["codes"] != record["codes"]:
            entries.append(("optimum", record["exhaustive"]["codes"]))
        record["plot"] = _plot(args, "tune", entries)
    if args.json:
        print(json.dumps(record, indent=None, sort_keys=False, allow_nan=False))
    else:
        print(result_text(record))
    return 0
