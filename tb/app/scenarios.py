"""The paper's experiments as bridge scenarios (Figs. 4, 8, 9, 10, and the contention case).

Times are in the paper's *time equivalents* (t.e.): one PSO iteration, ``particles x window``
ticks of the bridge (:attr:`tb.bridge.mixed_signal.MixedSignalBridge.time_equivalent`). Every
channel starts at rest on its set point (``v_final`` of its preset) with sluggish P-only codes
``(2, 0, 0)``: enough to ride out a short disturbance, not enough to remove the steady error of
a lasting one.

1. :func:`momentary` (Fig. 8): a load-torque pulse on the motor from t = 6 to t = 8, ``t_o`` = 3:
   the PID holds on until the pulse is gone, the error returns inside the band, the block is
   released, and the tuner is never called.
2. :func:`sustained` (Figs. 9-10): a lasting load torque on the motor from t = 2: the P-only
   loop keeps a steady error outside the band, ``t_o`` expires, the control box queues the
   channel, the tuner runs (``online``: candidates in the live loop, each as a live
   experiment: the chip lowers the motor's reference by its test step under the old codes,
   waits for the guard, then releases it with the candidate's codes and measures the window),
   installs better codes, and the error converges.
3. :func:`contention`: all three channels disturbed at once (motor load, thermal draught, gyro
   drag) with one PID block and one tuner: each is served in turn (``replica`` evaluation).
4. Swarm convergence (Fig. 4): the candidates of the sustained run, per iteration.

Every scenario takes the bridge's parameters as keyword overrides, and ``backend``
(``"amaranth"``, ``"icarus"``, ``"verilator"``) and ``channel_factory``, which go to
:meth:`~tb.bridge.mixed_signal.MixedSignalBridge.run`.
"""

from dataclasses import dataclass

import numpy as np

from tb.bridge.mixed_signal import Event, MixedSignalBridge

__all__ = ["ScenarioResult", "momentary", "sustained", "contention", "experiment_fitness",
           "DEFAULTS", "SLUGGISH"]

#: Codes every channel starts with: Kp at code 2, no integral, no derivative.
SLUGGISH = (2, 0, 0)

#: Bridge parameters of the demo (small enough to run in seconds; ``preset="paper"`` with
#: ``particles=50, iterations=50`` is the paper's schedule and takes minutes in online mode).
DEFAULTS = dict(preset="paper-skip", pso=dict(particles=10, iterations=10, seed=1), window=250,
                t_o=3.0, settle=16, max_retunes=2)


@dataclass
class ScenarioResult:
    """A scenario's bridge run and what it means."""

    name: str
    bridge: MixedSignalBridge
    run: object
    events: list
    notes: dict

    @property
    def te(self):
        return self.bridge.time_equivalent


#: Overrides that go to :meth:`MixedSignalBridge.run` instead of the bridge's constructor.
RUN_OPTIONS = ("backend", "channel_factory")


def _bridge(channels, mode, **overrides):
    params = dict(DEFAULTS)
    params.update({k: v for k, v in overrides.items() if k not in RUN_OPTIONS})
    gains = [SLUGGISH] * len(channels)
    return MixedSignalBridge(channels=channels, mode=mode, initial_gains=gains, **params)


def _run_options(overrides):
    """The :data:`RUN_OPTIONS` among a scenario's overrides (``backend="verilator"`` ...)."""
    return {k: overrides[k] for k in RUN_OPTIONS if k in overrides}


def momentary(progress=False, vcd=None, **overrides):
    """Paper Fig. 8: a pulse on the motor channel from t = 6 to t = 8 t.e., ``t_o`` = 3 t.e."""
    b = _bridge(("motor", "thermal", "gyro"), "online", progress=progress, **overrides)
    te = b.time_equivalent
    events = [Event(6 * te, 0, "load"), Event(8 * te, 0, None)]
    run = b.run(events, duration=12 * te, vcd=vcd, **_run_options(overrides))
    grants = [d for d in run.digital if d["select"][0] & 1]
    notes = {"tuner_called": bool(run.tunes),
             "served_from": grants[0]["tick"] if grants else None,
             "released_at": next((d["tick"] for d in run.digital
                                  if grants and d["tick"] > grants[0]["tick"]
                                  and d["select"][0] == 0), None)}
    return ScenarioResult("momentary", b, run, events, notes)


def sustained(mode="online", progress=False, vcd=None, **overrides):
    """Paper Figs. 9-10: a lasting load torque on the motor from t = 2 t.e.

    ``notes``: ``tunes`` (the run's tune records) and, per tune, ``fitness`` (what the chip
    measured of each plant experiment, in order: the start codes first) and ``guard_share``
    (the live experiment's guards over the tune's length).
    """
    b = _bridge(("motor", "thermal", "gyro"), mode, progress=progress, **overrides)
    te = b.time_equivalent
    events = [Event(2 * te, 0, "load")]
    # long enough for t_o, a whole tune (I iterations, each experiment stretched by the live
    # experiment's guard at most) and a settled error afterwards
    iterations = b.pso_params["iterations"]
    stretch = b.channel_experiment_ticks(0) / (b.window + 1) * b.experiments_per_evaluation
    run = b.run(events, duration=int((2 + b.t_o_ticks / te + iterations * 1.3 * stretch + 6)
                                     * te),
                vcd=vcd, idle_stop=2 * te, **_run_options(overrides))
    notes = {"tunes": run.tunes, "fitness": experiment_fitness(run, b),
             "guard_share": [t["guard_ticks"] / max(1, t["end"] - t["start"])
                             for t in run.tunes]}
    return ScenarioResult("sustained", b, run, events, notes)


def experiment_fitness(run, bridge=None):
    """Per tune of ``run``, the fitness the chip measured in each of its plant experiments
    (in order), counted from the sensor bits the bridge played (the accumulator's weights:
    ``bridge``'s evaluators, equal weights without one; a lower count is better)."""
    out = []
    for tune in run.tunes:
        ev = None if bridge is None else bridge.evaluators[tune["channel"]]
        row = []
        for tick, _, words in run.stimulus:
            if words is None or not tune["start"] <= tick <= tune["end"]:
                continue
            if ev is None:
                row.append(sum((w & 1) + (w >> 1 & 1) for w in words))
                continue
            w = np.asarray(words, dtype=np.int64)
            row.append(int(ev.fitness_of_bits(w & 1, w >> 1 & 1)))
        out.append(row)
    return out


def contention(mode="replica", progress=False, vcd=None, **overrides):
    """All three channels disturbed at t = 2 t.e., one PID block, one tuner."""
    b = _bridge(("motor", "thermal", "gyro"), mode, progress=progress, **overrides)
    te = b.time_equivalent
    events = [Event(2 * te, 0, "load"), Event(2 * te, 1, "draught"), Event(2 * te, 2, "drag")]
    iterations = b.pso_params["iterations"]
    per_channel = b.t_o_ticks / te + iterations * 1.3 + 3
    run = b.run(events, duration=int((2 + 3 * per_channel + 6) * te), vcd=vcd,
                idle_stop=2 * te, **_run_options(overrides))
    served = {}
    for d in run.digital:
        for i in range(3):
            if d["select"][0] >> i & 1 and i not in served:
                served[i] = d["tick"]
    waits = {b.names[i]: (served[i] - 2 * te) if i in served else None for i in range(3)}
    notes = {"first_served": served, "waiting_ticks": waits,
             "order": [b.names[i] for i in sorted(served, key=served.get)]}
    return ScenarioResult("contention", b, run, events, notes)
