"""The fitness table on the stage-saturating circuit model against the linear one (issue 15).

For each channel and objective: the time of a full 4-bit fitness table (4096 candidates, every
experiment of the objective) with ``Evaluator(controller="circuit")`` (the ideal 2-state
state space, only the summer and integrator limited) and ``controller="saturating"`` (every
stage on its rails: :class:`analog_models.circuit_controller.CircuitController`), the two run
back to back in this process (best of ``--repeat``), their ratio; how many codes' fitness
changes, the optimum of each table, and where the linear table's optima land on the saturating
one. With ``--seeds N`` also the presets' hit rates on each table from reset, (15, 15, 15) and
random start codes (seeds 21 .. 20 + N, the held-out seeds of the README's tables). Then the
live loop (``LiveLoopExperiment``, scalar stepper): the same eight live experiments on each
model, back to back, best of ``--repeat``, and their ratio. With ``--bridge`` also the demo's
sustained-disturbance scenario (online, live experiment) through the mixed-signal bridge on
each model: wall time, the tune's result and the replica fitness of its codes.

``--against chip`` compares, on the saturating model, the fitness model's design
(``parts="model"``: resistors to 10 GOhm) with parts a chip has (``parts="chip"``:
:func:`tb.bridge.evaluation.chip_circuit_for`) instead: the same tables, hit rates and live
loop figures (no bridge).

Run: ``python benchmarks/bench_saturating_fitness.py [--objectives paper,small-late3-x2]
[--repeat 2] [--seeds 20] [--presets fast,field] [--against chip]``.
"""

import argparse
import os
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

import numpy as np  # noqa: E402

from tb.studies.fitness_modes import make_evaluator  # noqa: E402
from tb.studies.live_loop import LiveLoopExperiment  # noqa: E402
from tb.studies.tuner_runs import run_tuner, tuner_kwargs  # noqa: E402

CHANNELS = ("motor", "thermal", "gyro")


#: the two models each comparison runs: (label, controller, parts)
PAIRS = {"saturating": (("linear", "circuit", "model"), ("saturating", "saturating", "model")),
         "chip": (("model", "saturating", "model"), ("chip", "saturating", "chip"))}


def _table(plant, objective, controller, repeat, parts="model"):
    best, table = float("inf"), None
    for _ in range(repeat):
        ev = make_evaluator(plant, objective=objective, controller=controller, parts=parts)
        t0 = time.perf_counter()
        table = ev.table().reshape(16, 16, 16)
        best = min(best, time.perf_counter() - t0)
    return best, table


def _starts(seed):
    rnd = tuple(int(x) for x in np.random.default_rng(1000 + seed).integers(0, 16, 3))
    return {"reset": (0, 0, 0), "15": (15, 15, 15), "random": rnd}


def _hits(table, preset, seeds):
    fopt = table.min()
    out = {}
    for kind in ("reset", "15", "random"):
        q = []
        for s in seeds:
            res = run_tuner(tuner_kwargs(preset, 4, s), lambda c: int(table[tuple(c)]),
                            _starts(s)[kind])
            q.append(table[tuple(res.codes)] / fopt)
        q = np.array(q)
        out[kind] = (float(np.mean(q == 1)), float(np.mean(q <= 1.10)))
    return out


LIVE_CODES = [(15, 15, 15), (6, 6, 6), (2, 9, 14), (9, 1, 12), (15, 0, 15), (3, 4, 5),
              (11, 5, 11), (8, 8, 8)]


def _live(plant, controller, repeat, parts="model"):
    best = float("inf")
    for _ in range(repeat):
        live = LiveLoopExperiment(make_evaluator(plant, controller=controller, parts=parts))
        t0 = time.perf_counter()
        for c in LIVE_CODES:
            live(c)
        best = min(best, time.perf_counter() - t0)
    return best, live.stepper


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--objectives", default="paper,small-late3-x2")
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--seeds", type=int, default=0, help="tuner seeds per start (0: none)")
    ap.add_argument("--presets", default="fast,field")
    ap.add_argument("--bridge", action="store_true", help="also the sustained bridge scenario")
    ap.add_argument("--against", choices=tuple(PAIRS), default="saturating",
                    help="what to compare: the linear model with the saturating one "
                         "(default), or the model's parts with a chip's (both saturating)")
    args = ap.parse_args(argv)
    seeds = range(21, 21 + args.seeds)
    (a_name, a_ctrl, a_parts), (b_name, b_ctrl, b_parts) = PAIRS[args.against]
    for objective in args.objectives.split(","):
        print(f"objective {objective}: {a_name} -> {b_name}")
        for plant in CHANNELS:
            t_lin, lin = _table(plant, objective, a_ctrl, args.repeat, a_parts)
            t_sat, sat = _table(plant, objective, b_ctrl, args.repeat, b_parts)
            opt_lin = [tuple(map(int, c)) for c in np.argwhere(lin == lin.min())]
            opt_sat = [tuple(map(int, c)) for c in np.argwhere(sat == sat.min())]
            on_sat = sorted({round(float(sat[c] / sat.min()), 3) for c in opt_lin})
            print(f"  {plant:8s} table {t_lin:6.2f} s -> {t_sat:6.2f} s ({t_sat / t_lin:.2f}x); "
                  f"{int((lin != sat).sum())} of 4096 codes change; optimum F {int(lin.min())} "
                  f"({len(opt_lin)} codes, e.g. {opt_lin[0]}) -> F {int(sat.min())} "
                  f"({len(opt_sat)} codes, e.g. {opt_sat[0]}); the {a_name} optima score "
                  f"F/F_opt {on_sat} on the {b_name} table", flush=True)
            for preset in (args.presets.split(",") if args.seeds else ()):
                for name, table in ((a_name, lin), (b_name, sat)):
                    h = _hits(table, preset, seeds)
                    cells = ", ".join(f"{k} {v[0]:.2f}/{v[1]:.2f}" for k, v in h.items())
                    print(f"    {preset:6s} {name:10s} hit/within-1.10 ({len(seeds)} seeds): "
                          f"{cells}", flush=True)
    print("live loop, 8 experiments (guard + window), scalar stepper")
    for plant in CHANNELS:
        t_lin, _ = _live(plant, a_ctrl, args.repeat, a_parts)
        t_sat, stepper = _live(plant, b_ctrl, args.repeat, b_parts)
        print(f"  {plant:8s} {t_lin:6.2f} s -> {t_sat:6.2f} s ({t_sat / t_lin:.2f}x, "
              f"{stepper} stepper)", flush=True)
    if args.bridge and args.against == "saturating":
        _bridge()


def _bridge():
    import warnings

    from tb.app import scenarios
    warnings.filterwarnings("ignore")
    print("bridge: the demo's sustained scenario (online, live experiment)")
    for controller in ("circuit", "saturating"):
        t0 = time.perf_counter()
        res = scenarios.sustained(mode="online", controller=controller)
        wall = time.perf_counter() - t0
        for t in res.run.tunes:
            ev = res.bridge.evaluators[t["channel"]]
            codes = [tuple(t["init_codes"]), tuple(t["result_codes"])]
            f = [int(x) for x in ev.fitness(np.array(codes))]
            print(f"  {controller:10s} {wall:6.1f} s, {res.run.ticks} ticks; tune on "
                  f"{res.bridge.names[t['channel']]}: {codes[0]} -> {codes[1]}, replica F "
                  f"(this model, nominal plant) {f[0]} -> {f[1]}", flush=True)


if __name__ == "__main__":
    main()
