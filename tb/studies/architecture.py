"""How many PID blocks M and tuners T do N channels need? The architecture study.

The paper shares a few analog PID blocks and one PSO tuner between N channels. This study runs
the core's bit-exact model (:class:`~hdl.core.SwarmPidCoreModel` with ``tuners=T`` external
tuner ports, the plain core: no synchronisers, so the derived bound is exact) against T
tuners that answer every tune after exactly L cycles (the on-chip tuner's longest tune,
:func:`~tb.verif.bounds.pso_latency_bound`, with an improvement every time) and N *abstract
channels*:

* a **momentary** disturbance keeps its comparator out of band until the channel has been on a
  PID block for ``d`` ticks (the PID alone handles it, Fig. 8; it waits out of band while no
  block is free);
* a **sustained** one keeps it out of band until ``s`` ticks after a tune of that channel
  finished (Figs. 9-10), so it needs a block and the tuner.

No analog model runs: this is the queueing question alone, at the chip's timing. The chip's
timing (window W ticks, ``t_o`` = 3 time equivalents of P x W ticks, the preset's tune length
L, the bridge's ``settle`` and ``max_retunes``) is divided by ``scale`` (chosen so that
``t_o`` is ~150 ticks) to keep the runs short; the rounding moves the few-cycle constants
only, and every time is reported in time equivalents (t.e.) of the unscaled chip. The derived
waiting bound D (:func:`~tb.verif.bounds.service_bound`) is computed for the scaled system
(the measured maxima must stay below it) and for the chip itself (cycles, at 1 tick a cycle).

Scenarios: ``simultaneous`` (every channel a sustained disturbance at once: the worst case the
bound describes), ``staggered`` (a sustained one every t_o/2, channel by channel), ``random``
(per channel, disturbances with exponential gaps of mean ``interval`` t_o, 30 % sustained,
the rest momentary of 0.1..0.6 t_o, over ``duration`` t_o), ``stubborn`` (every channel at
once a disturbance no tune removes: each holds its block for ``max_retunes`` tunes and is given
up with a fault, the case that reaches the hold time H of the bound; the run ends when every
channel has been given up once).

Resources: the LUT4 / RAM40 cost per configuration is estimated from Yosys ``synth_ice40`` as
the core with T external tuner ports (control box, allocator, gain registers and store,
switch drivers) plus T times one tuner unit (:class:`~hdl.pso_tuner.PsoTuner` for N channels
with the preset and its :class:`~hdl.fitness_accumulator.FitnessAccumulator`), synthesized
apart and summed: the candidate-code multiplexers between tuners and blocks are not counted.
For T = 1 the built core with its tuner is synthesized too (``lut4_built``), which shows what
the sum leaves out.
"""

import math
import random
from dataclasses import dataclass

from hdl.core import PLAIN_CORE, SwarmPidCoreModel
from hdl.pso_tuner import PsoTuner, pso_preset
from tb.verif.bounds import accumulator_latency, pso_latency_bound, service_bound

__all__ = ["ARCH_SCENARIOS", "ArchitectureConfig", "chip_timing", "scaled_timing",
           "simulate", "configurations", "run_task", "synth_task", "summarise",
           "run_architecture"]

ARCH_SCENARIOS = ("simultaneous", "staggered", "random", "stubborn")
#: ``t_o`` of the scaled runs, ticks (the scale is chosen to come close to it)
TARGET_T_O = 150


def chip_timing(preset="fast", window=250, t_o_te=3.0, settle=16, max_retunes=2, channels=3):
    """The chip's time constants in clock cycles (one tick a cycle, as in the bridge).

    Returns
    -------
    dict
        ``te`` (ticks of one time equivalent, P x W), ``t_o``, ``settle``, ``max_retunes`` and
        ``latency`` (L, the tuner's longest ``start`` -> ``done``).
    """
    params = pso_preset(preset)
    cfg = PsoTuner(gain_bits=4, channels=channels, **params).config
    te = cfg.particles * window
    latency = pso_latency_bound(cfg.particles, cfg.iterations, accumulator_latency(window),
                                cfg.memo_bits, cfg.eval_budget, cfg.local_dirs,
                                cfg.local_steps)
    return {"preset": preset, "window": window, "te": te,
            "t_o": max(1, int(round(t_o_te * te))), "settle": settle,
            "max_retunes": max_retunes, "latency": latency}


def scaled_timing(chip, target_t_o=TARGET_T_O):
    """``chip``'s times divided by ``scale`` (``t_o`` near ``target_t_o`` ticks)."""
    scale = max(1, int(round(chip["t_o"] / target_t_o)))
    t_o = max(2, int(round(chip["t_o"] / scale)))
    return {"scale": scale, "t_o": t_o, "settle": min(t_o, max(1, round(chip["settle"] / scale))),
            "max_retunes": chip["max_retunes"],
            "latency": max(1, int(round(chip["latency"] / scale))), "te": chip["te"] / scale}


@dataclass(frozen=True)
class ArchitectureConfig:
    """Parameters of the architecture study (validated by the command line).

    Attributes
    ----------
    channels, pid_blocks, tuners : tuple of int
        The N, M and T to combine (M <= N and T <= M; other combinations are skipped).
    scenarios : tuple of str
        Of :data:`ARCH_SCENARIOS`.
    seeds, seed_start : int
        Seeds of the random scenario (the others are deterministic: one run each).
    preset : str
        The tuner preset whose tune length L the tuners take.
    interval, duration : float
        The random scenario's mean gap between a channel's disturbances and its length, in
        ``t_o``.
    synth : bool
        Estimate LUT4 / RAM40 with Yosys.
    """

    channels: tuple = (4, 8, 16)
    pid_blocks: tuple = (1, 2, 4)
    tuners: tuple = (1, 2)
    scenarios: tuple = ARCH_SCENARIOS
    seeds: int = 5
    seed_start: int = 1
    preset: str = "fast"
    interval: float = 40.0
    duration: float = 200.0
    synth: bool = True


def configurations(cfg):
    """The (N, M, T) triples of ``cfg`` that a core can have (M <= N, T <= M)."""
    return [(n, m, t) for n in cfg.channels for m in cfg.pid_blocks for t in cfg.tuners
            if m <= n and t <= m]


def _episodes(scenario, n, timing, rng, interval, duration):
    """Per channel, the disturbances ``[(onset tick, kind, ticks)]``: ``kind`` "m"
    (momentary: ticks on a block needed) or "s" (sustained: ticks after a tune)."""
    t_o = timing["t_o"]
    tail = max(1, t_o // 5)
    if scenario == "simultaneous":
        return [[(0, "s", tail)] for _ in range(n)]
    if scenario == "stubborn":
        return [[(0, "x", 0)] for _ in range(n)]
    if scenario == "staggered":
        return [[(c * t_o // 2, "s", tail)] for c in range(n)]
    horizon = int(duration * t_o)
    out = []
    for _ in range(n):
        eps, t = [], 0
        while True:
            t += 1 + int(rng.expovariate(1.0 / (interval * t_o)))
            if t >= horizon:
                break
            if rng.random() < 0.3:
                eps.append((t, "s", tail))
            else:
                eps.append((t, "m", max(1, int(rng.uniform(0.1, 0.6) * t_o))))
        out.append(eps)
    return out


def simulate(n, m, t, scenario, seed, timing, interval=40.0, duration=200.0,
             max_cycles=None):
    """One run of the core's model with T fixed-latency tuners and abstract channels.

    Parameters
    ----------
    n, m, t : int
        Channels, PID blocks, tuners.
    scenario : str
        Of :data:`ARCH_SCENARIOS`.
    seed : int
        The random scenario's seed.
    timing : dict
        :func:`scaled_timing`.

    Returns
    -------
    dict
        ``waits`` (cycles from a channel's first requesting cycle to the cycle its block's
        ``select`` shows it, one per wait), ``oob_cycles`` per channel, ``episode_oob`` (the
        out-of-band cycles of each disturbance), ``cycles``, ``tunes``, ``faults``,
        ``tuner_busy`` (busy cycles per tuner), ``bound`` (D of this scaled system).
    """
    rng = random.Random(seed)
    t_o, lat = timing["t_o"], timing["latency"]
    model = SwarmPidCoreModel(channels=n, pid_blocks=m, t_o=t_o, settle=timing["settle"],
                              max_retunes=timing["max_retunes"], tuners=t, **PLAIN_CORE)
    eps = _episodes(scenario, n, timing, rng, interval, duration)
    nxt = [0] * n                 # index of each channel's next episode
    active = [None] * n           # [kind, remaining, onset] of the running episode
    fixed_at = [None] * n         # cycle a tune of the channel finished (sustained)
    remaining = [0] * t           # tuner countdown to done
    serving = [None] * t          # channel each tuner tunes
    waiting_since = [None] * n
    waits, episode_oob = [], []
    oob_cycles = [0] * n
    busy_cycles = [0] * t
    tunes = faults = 0
    horizon = int(duration * t_o) if scenario == "random" else None
    limit = max_cycles or (horizon or 0) + 50 * n * (t_o + lat) + 10 * t_o
    prev_faulted = 0
    c = 0
    while c < limit:
        outs = model.outputs()
        served = 0
        for s in outs["select"]:
            served |= s
        faulted = outs["faulted"]
        faults += bin(faulted & ~prev_faulted).count("1")
        prev_faulted = faulted
        mask = 0
        for ch in range(n):
            ep = active[ch]
            if ep is None and nxt[ch] < len(eps[ch]) and eps[ch][nxt[ch]][0] <= c:
                onset, kind, ticks = eps[ch][nxt[ch]]
                active[ch] = ep = [kind, ticks, c]
                nxt[ch] += 1
                fixed_at[ch] = None
            if ep is not None:
                on_block = (served >> ch) & 1
                if ep[0] == "m" and on_block:
                    ep[1] -= 1
                elif ep[0] == "s" and fixed_at[ch] is not None:
                    ep[1] -= 1
                if ep[0] != "x" and ep[1] <= 0:
                    episode_oob.append(c - ep[2])
                    active[ch] = None
                else:
                    mask |= 1 << ch
                    oob_cycles[ch] += 1
            requesting = (mask >> ch) & 1 and not (served >> ch) & 1 and not (faulted >> ch) & 1
            if requesting and waiting_since[ch] is None:
                waiting_since[ch] = c
            elif (served >> ch) & 1 and waiting_since[ch] is not None:
                waits.append(c - waiting_since[ch])
                waiting_since[ch] = None
            elif not requesting and not (served >> ch) & 1:
                waiting_since[ch] = None
        # the tuners' side of the port (done L cycles after the cycle of start)
        busy = done = 0
        for k in range(t):
            if remaining[k]:
                busy |= 1 << k
                busy_cycles[k] += 1
                if remaining[k] == 1:
                    done |= 1 << k
                    fixed_at[serving[k]] = c
                    tunes += 1
        starts = outs["tuner_start"]
        chans = outs["tuner_channel"]
        for k in range(t):
            if remaining[k]:
                remaining[k] -= 1
            if (starts >> k) & 1:
                remaining[k] = lat
                serving[k] = chans[k] if t > 1 else chans
        codes = [9] * t if t > 1 else 9
        model.step(mask, busy=busy, done=done, kp=codes, ki=codes, kd=codes, improved=done)
        c += 1
        finished = all(nxt[ch] >= len(eps[ch]) and active[ch] is None for ch in range(n))
        if scenario == "stubborn":
            if faults >= n:          # every channel given up once: each held its block H
                break
        elif horizon is not None:
            if c >= horizon and finished:
                break
        elif finished and not any(remaining) and not outs["busy"]:
            break
    bound = service_bound(n, m, t_o, timing["max_retunes"], lat, 1, t)
    return {"waits": waits, "oob_cycles": oob_cycles, "episode_oob": episode_oob,
            "cycles": c, "tunes": tunes, "faults": faults, "tuner_busy": busy_cycles,
            "bound": bound, "unfinished": sum(a is not None for a in active)}


def _pct(values, q):
    if not values:
        return 0.0
    vs = sorted(values)
    k = min(len(vs) - 1, max(0, int(math.ceil(q * len(vs))) - 1))
    return float(vs[k])


def _mean_or_none(values):
    vs = [v for v in values if v is not None]
    return sum(vs) / len(vs) if vs else None


def run_task(args):
    """One run (a picklable task): ``(n, m, t, scenario, seed, timing, interval, duration)``
    -> a row of the runs CSV plus the raw waits and out-of-band times."""
    n, m, t, scenario, seed, timing, interval, duration = args
    r = simulate(n, m, t, scenario, seed, timing, interval, duration)
    te = timing["te"]
    row = {"channels": n, "pid_blocks": m, "tuners": t, "scenario": scenario, "seed": seed,
           "waits": len(r["waits"]),
           "wait_median_te": _pct(r["waits"], 0.5) / te,
           "wait_p95_te": _pct(r["waits"], 0.95) / te,
           "wait_max_te": max(r["waits"], default=0) / te,
           "bound_te": r["bound"] / te,
           "wait_max_over_bound": max(r["waits"], default=0) / r["bound"],
           "oob_fraction_mean": sum(r["oob_cycles"]) / (n * r["cycles"]),
           "oob_fraction_max": max(r["oob_cycles"]) / r["cycles"],
           # None: no disturbance ended (the stubborn scenario's never do)
           "oob_per_disturbance_te": (sum(r["episode_oob"]) / len(r["episode_oob"]) / te
                                      if r["episode_oob"] else None),
           "oob_per_disturbance_max_te": (max(r["episode_oob"]) / te if r["episode_oob"]
                                          else None),
           "tunes": r["tunes"], "faults": r["faults"],
           "tuner_utilisation": sum(r["tuner_busy"]) / (t * r["cycles"]),
           "run_te": r["cycles"] / te, "unfinished": r["unfinished"]}
    return row, r["waits"], r["episode_oob"]


def synth_task(args):
    """Yosys cells of one part: ``("external", n, m, t)`` (the core with T tuner ports),
    ``("unit", n, preset, window)`` (one PSO tuner for N channels and its fitness
    accumulator) or ``("built", n, m, preset, window)`` (the core with its on-chip tuner).
    Returns ``{"lut4", "ff", "ram40"}`` or ``{"error": message}``."""
    from hdl.core import SwarmPidCore
    from hdl.fitness_accumulator import FitnessAccumulator
    from hdl.verilog import to_verilog
    from tb.studies.synthesis import synth_ice40_report
    kind = args[0]
    try:
        if kind == "external":
            _, n, m, t = args
            parts = [(SwarmPidCore(channels=n, pid_blocks=m, tuner="external", tuners=t),
                      "swarmpid_core")]
        elif kind == "unit":
            _, n, preset, window = args
            parts = [(PsoTuner(gain_bits=4, channels=n, **pso_preset(preset)), "pso_tuner"),
                     (FitnessAccumulator(window), "fitness_accumulator")]
        else:
            _, n, m, preset, window = args
            parts = [(SwarmPidCore(channels=n, pid_blocks=m, pso=pso_preset(preset),
                                   window=window), "swarmpid_core")]
        total = {"lut4": 0, "ff": 0, "ram40": 0}
        for comp, name in parts:
            r = synth_ice40_report(to_verilog(comp, name=name), top=name)
            for k in total:
                total[k] += int(r[k])
        return total
    except (RuntimeError, OSError, ValueError) as exc:
        return {"error": str(exc).splitlines()[0] if str(exc) else type(exc).__name__}


def summarise(rows):
    """One summary row per (N, M, T, scenario): the worst of its seeds' maxima, the median of
    their medians, the mean out-of-band fractions."""
    groups = {}
    for r in rows:
        groups.setdefault((r["channels"], r["pid_blocks"], r["tuners"], r["scenario"]),
                          []).append(r)
    out = []
    for (n, m, t, sc), rs in groups.items():
        k = len(rs)
        out.append({
            "channels": n, "pid_blocks": m, "tuners": t, "scenario": sc, "runs": k,
            "wait_median_te": sorted(r["wait_median_te"] for r in rs)[k // 2],
            "wait_p95_te": max(r["wait_p95_te"] for r in rs),
            "wait_max_te": max(r["wait_max_te"] for r in rs),
            "bound_te": rs[0]["bound_te"],
            "wait_max_over_bound": max(r["wait_max_over_bound"] for r in rs),
            "oob_fraction_mean": sum(r["oob_fraction_mean"] for r in rs) / k,
            "oob_fraction_max": max(r["oob_fraction_max"] for r in rs),
            "oob_per_disturbance_te": _mean_or_none(r["oob_per_disturbance_te"] for r in rs),
            "tuner_utilisation": sum(r["tuner_utilisation"] for r in rs) / k,
            "tunes": sum(r["tunes"] for r in rs), "faults": sum(r["faults"] for r in rs),
        })
    return out


def run_architecture(cfg, execute, progress=None):
    """Run the study: every configuration x scenario x seed, then (``cfg.synth``) the
    syntheses.

    Parameters
    ----------
    cfg : ArchitectureConfig
    execute : callable
        ``execute(fn, tasks, label=...)`` -> results in task order (the sweep's executor).

    Returns
    -------
    dict
        ``rows`` (one per run), ``summary`` (per configuration and scenario, with the
        resource columns), ``chip`` and ``scaled`` (the timing), ``chip_bounds`` ({(N, M, T):
        D of the unscaled chip in cycles}).
    """
    chip = chip_timing(cfg.preset)
    timing = scaled_timing(chip)
    confs = configurations(cfg)
    tasks = []
    for n, m, t in confs:
        for sc in cfg.scenarios:
            seeds = range(cfg.seed_start, cfg.seed_start + cfg.seeds) if sc == "random" \
                else [cfg.seed_start]
            tasks += [(n, m, t, sc, s, timing, cfg.interval, cfg.duration) for s in seeds]
    if progress is not None:
        progress.note(f"architecture: {len(tasks)} runs of {len(confs)} configurations, "
                      f"the chip's times / {timing['scale']} (t_o {timing['t_o']} ticks, "
                      f"tune {timing['latency']} cycles)")
    res = execute(run_task, tasks, label="architecture runs")
    rows = [r[0] for r in res]
    summary = summarise(rows)
    chip_bounds = {(n, m, t): service_bound(n, m, chip["t_o"], chip["max_retunes"],
                                            chip["latency"], 1, t) for n, m, t in confs}
    for s in summary:
        s["chip_bound_cycles"] = chip_bounds[(s["channels"], s["pid_blocks"], s["tuners"])]
    if cfg.synth:
        jobs = sorted({("external", n, m, t) for n, m, t in confs}
                      | {("unit", n, cfg.preset, chip["window"]) for n, _, _ in confs}
                      | {("built", n, m, cfg.preset, chip["window"]) for n, m, t in confs
                         if t == 1}, key=str)
        if progress is not None:
            progress.note(f"architecture: {len(jobs)} syntheses (Yosys)")
        found = dict(zip(jobs, execute(synth_task, jobs, label="syntheses")))
        for s in summary:
            n, m, t = s["channels"], s["pid_blocks"], s["tuners"]
            ext, unit = found[("external", n, m, t)], found[("unit", n, cfg.preset,
                                                               chip["window"])]
            if "error" in ext or "error" in unit:
                s["synth_error"] = ext.get("error") or unit.get("error")
                continue
            s["lut4"] = ext["lut4"] + t * unit["lut4"]
            s["ram40"] = ext["ram40"] + t * unit["ram40"]
            built = found.get(("built", n, m, cfg.preset, chip["window"]))
            if t == 1 and built and "error" not in built:
                s["lut4_built"], s["ram40_built"] = built["lut4"], built["ram40"]
    return {"rows": rows, "summary": summary, "chip": chip, "scaled": timing,
            "chip_bounds": chip_bounds, "waits": [r[1] for r in res],
            "oob": [r[2] for r in res], "tasks": [t[:5] for t in tasks]}
