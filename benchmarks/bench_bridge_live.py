"""Does the chip's live tune ever install worse codes, through the bridge, from any start? (issue 13)

The Python live loop (``bench_live_tuning.py``) runs the core's guard protocol on a model of
the loop; this script runs the core itself (Amaranth's simulation of the RTL, the analog
channels, the bridge's default live experiment: guards per channel, the best-codes guard
register, the confirmation, invalidated time-outs). Per (channel, start, seed): the channel
starts at rest with the start codes, its preset disturbance comes at t = 2 t.e. (motor
``load``, thermal ``draught``, gyro ``payload``) and lasts, the tuner runs online, and the codes it
installs are judged by the replica metric (the channel's exhaustive fitness table under the
disturbance, :class:`tb.bridge.evaluation.Evaluator`, the chip's own objective):

* ``worse``: tunes whose installed codes have a higher replica fitness than the start codes;
* ``flag``: tunes whose ``improved`` says what the replica metric says (strictly lower);
* ``F/Fopt``: the installed codes' replica fitness over the table's best.

Starts: ``sluggish`` (2, 0, 0), the demo's; ``top`` (15, 15, 15); ``random`` (per seed,
``numpy.random.default_rng([29, seed])``); ``random-pd``: the same Kp and Kd with Ki = 0 (no
integral action, so that a lasting disturbance leaves an error and the chip must tune). A
channel whose start codes bring the disturbed loop back into its band is never tuned: such a
pair counts as not ``tuned`` (nothing installed, nothing worse). The gyroscope's scenarios
(``payload``, ``drag``) leave no lasting error even under P-only codes, so it is not tuned
from any of these starts. The swarm is small (``--particles 6 --iterations 4`` of ``fast``, default) so that a
tune takes seconds of simulation; the protections judged here (guards, the guard register,
the confirmation) do not depend on the swarm's size.

Usage: ``python benchmarks/bench_bridge_live.py [--plants motor,thermal,gyro] [--seeds 1..10]
[--starts sluggish,top,random,random-pd] [--particles 6 --iterations 4] [--window 100]``. One process.
"""

import argparse
import os
import platform
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

import numpy as np  # noqa: E402

from tb.bridge.evaluation import Evaluator  # noqa: E402
from tb.bridge.mixed_signal import Event, MixedSignalBridge  # noqa: E402

DISTURBANCE = {"motor": "load", "thermal": "draught", "gyro": "payload"}
PRESETS = ("motor", "thermal", "gyro")
SLUGGISH = (2, 0, 0)


def start_codes(start, seed):
    if start == "sluggish":
        return SLUGGISH
    if start == "top":
        return (15, 15, 15)
    kp, ki, kd = (int(c) for c in np.random.default_rng([29, seed]).integers(0, 16, 3))
    if start == "random-pd":
        return (kp, 0, kd)
    if start == "random":
        return (kp, ki, kd)
    raise ValueError(f"unknown start {start!r}")


def one_tune(plant, start, seed, particles, iterations, window):
    """One bridge run; a dict of its figures."""
    ch = PRESETS.index(plant)
    gains = [SLUGGISH] * 3
    gains[ch] = start_codes(start, seed)
    b = MixedSignalBridge(channels=PRESETS, mode="online", preset="fast",
                          pso=dict(particles=particles, iterations=iterations, seed=seed),
                          window=window, initial_gains=gains)
    te = b.time_equivalent
    # long enough for t_o, the tune (every experiment at its longest) and a settled error
    per = b.channel_experiment_ticks(ch) * b.experiments_per_evaluation
    duration = int(2 * te + b.t_o_ticks + (particles * iterations + 4) * per + 6 * te)
    t0 = time.perf_counter()
    run = b.run([Event(2 * te, ch, DISTURBANCE[plant])], duration=duration, idle_stop=2 * te)
    wall = time.perf_counter() - t0
    ev = Evaluator(plant, window_ticks=window, scenario=DISTURBANCE[plant])
    table = ev.table()
    init = gains[ch]
    f0 = int(ev.lookup(np.array(init)))
    tunes = [t for t in run.tunes if t["channel"] == ch]
    if not tunes:
        return {"plant": plant, "start": start, "seed": seed, "tuned": False, "wall": wall,
                "ticks": run.ticks}
    # the codes the channel holds at the end, judged against the codes it started with
    final = tuple(tunes[-1]["result_codes"]) if tunes[-1]["improved"] else \
        tuple(tunes[-1]["init_codes"])
    f1 = int(ev.lookup(np.array(final)))
    first_flag = [bool(t["improved"]) == (int(ev.lookup(np.array(t["result_codes"])))
                                         < int(ev.lookup(np.array(t["init_codes"]))))
                  for t in tunes]
    return {"plant": plant, "start": start, "seed": seed, "tuned": True, "tunes": len(tunes),
            "init": init, "final": final, "f0": f0, "f1": f1, "q": f1 / int(table.min()),
            "worse": f1 > f0, "flag_ok": all(first_flag), "wall": wall, "ticks": run.ticks,
            "experiments": sum(t["experiments"] for t in tunes),
            "timeouts": sum(t["guard_timeouts"] for t in tunes)}


def _range(text):
    lo, _, hi = text.partition("..")
    return list(range(int(lo), int(hi or lo) + 1))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--plants", default="motor,thermal,gyro")
    ap.add_argument("--seeds", default="1..10")
    ap.add_argument("--starts", default="sluggish,top,random,random-pd")
    ap.add_argument("--particles", type=int, default=6)
    ap.add_argument("--iterations", type=int, default=4)
    ap.add_argument("--window", type=int, default=100)
    args = ap.parse_args(argv)
    plants = [p for p in args.plants.split(",") if p]
    for p in plants:
        if p not in PRESETS:
            ap.error(f"unknown plant {p!r} (one of {', '.join(PRESETS)})")
    seeds, starts = _range(args.seeds), [s for s in args.starts.split(",") if s]
    print(f"# bench_bridge_live: {platform.python_version()} on {platform.machine()}, Amaranth "
          f"backend, preset fast {args.particles} x {args.iterations}, window {args.window}, "
          f"seeds {seeds[0]}..{seeds[-1]}")
    print(f"  {'plant':8} {'start':9} {'n':>3} {'tuned':>5} {'worse':>5} {'flag':>5} "
          f"{'F/Fo50':>6} {'F/Fomax':>7} {'exp50':>5} {'t/o':>4} {'wall50':>7}")
    rows = []
    for plant in plants:
        for start in starts:
            rs = []
            for s in seeds:
                r = one_tune(plant, start, s, args.particles, args.iterations, args.window)
                rs.append(r)
                print(f"      {plant} {start} seed {s}: " + (
                    f"{r['init']} -> {r['final']} F {r['f0']} -> {r['f1']} "
                    f"worse {int(r['worse'])} flag {int(r['flag_ok'])} "
                    f"exp {r['experiments']} wall {r['wall']:.1f} s" if r["tuned"] else
                    f"not tuned (wall {r['wall']:.1f} s)"), file=sys.stderr, flush=True)
            rows += rs
            tuned = [r for r in rs if r["tuned"]]
            q = [r["q"] for r in tuned] or [float("nan")]
            print(f"  {plant:8} {start:9} {len(rs):>3} {len(tuned):>5} "
                  f"{sum(r['worse'] for r in tuned):>5} "
                  f"{sum(r['flag_ok'] for r in tuned):>5} {np.median(q):>6.2f} "
                  f"{max(q):>7.2f} "
                  f"{np.median([r['experiments'] for r in tuned] or [0]):>5.0f} "
                  f"{sum(r['timeouts'] for r in tuned):>4} "
                  f"{np.median([r['wall'] for r in rs]):>6.1f}s", flush=True)
    tuned = [r for r in rows if r["tuned"]]
    print(f"  all: {len(rows)} runs, {len(tuned)} tuned, worse than the start "
          f"{sum(r['worse'] for r in tuned)}, improved flag right "
          f"{sum(r['flag_ok'] for r in tuned)} of {len(tuned)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
