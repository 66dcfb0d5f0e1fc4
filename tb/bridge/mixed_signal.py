"""The mixed-signal bridge: the Amaranth simulation of the core coupled to the analog channels.

Time base
---------
The core's prescalers are set to 1: **one clock cycle is one sample tick of every channel**, and a
tick of channel ``n`` stands for ``tick_seconds[n]`` of that channel's analog time (motor 0.8 ms,
thermal 0.4 s, gyro 0.4 ms with the default 250-tick window; see :class:`tb.bridge.evaluation.Evaluator`).
A slow thermal plant and a fast gyro loop thus share one clock without the slow one needing
millions of cycles; a real chip would divide one clock by per-channel prescalers, which the core
has (``sample_div``) and the bridge simply sets to 1. The paper's *time equivalent* (one PSO
iteration) is ``particles x window`` ticks (:attr:`MixedSignalBridge.time_equivalent`).

How the analog side advances
----------------------------
The bridge is a testbench that sleeps while nothing analog needs it. It wakes on a change of any
core output that drives the analog side (mux selects, the switch codes of every block,
``eval_start``, the control-box states), at scheduled times (scenario events, the end of an
evaluation window), and on every tick only while some channel is moving and its comparator bit
matters (a served channel in ACTIVE, or a disturbed channel waiting). On each wake it brings every
channel up to the current tick with the configuration it had (exact ZOH steps in one vectorised
call), applies events, reads the digital outputs and reconfigures the channels. A channel at rest
costs nothing (:class:`tb.bridge.analog_channel.AnalogChannel`).

An evaluation window costs one wake-up: at ``eval_start`` the bridge computes the candidate's
sensor bit streams for the whole window and writes them into the harness's bit player
(:class:`tb.bridge.harness.BridgeHarness`), which the simulation then reads natively.

Evaluation modes
----------------
``online`` (the paper): the candidate codes are on the block's switches in the live loop; each
window continues from the state the previous candidate left (Fig. 10: the gains move while the
error falls). ``replica``: every candidate runs the channel's step experiment on a copy of the
(disturbed) plant from the same state, so the tune is repeatable and comparable with
:func:`hdl.exhaustive_search.exhaustive_search`; the live loop keeps the channel's old codes
meanwhile.

Backends
--------
The coupling loop (:meth:`MixedSignalBridge._couple`) talks to the digital side only through
:class:`tb.bridge.backends.BridgeBackend` (get, set, load the player, tick, sleep until a time or
a digest change). ``run(backend="amaranth")`` (the default) runs it as a testbench of Amaranth's
simulator on :class:`tb.bridge.harness.BridgeHarness`; ``backend="icarus"`` or ``"verilator"`` runs the
same loop inside a cocotb simulator process on the generated Verilog (the core's own
``to_verilog`` output in :class:`tb.bridge.harness_component.BridgeHarnessComponent`), with the same
wake-up cycles, so the records are identical (``tests/test_bridge_cross_sim.py``). See
:mod:`tb.bridge.backends` for the phase rule that keeps the cycles equal.
"""

import sys
import time
from dataclasses import dataclass, field

import numpy as np
from amaranth.sim import Simulator

from hdl.control_box import BlockState
from hdl.core import SwarmPidCore
from hdl.pso_tuner import pso_preset
from tb.bridge.analog_channel import AnalogChannel
from tb.bridge.backends import BACKENDS, AmaranthBridgeBackend, run_on_simulator
from tb.bridge.evaluation import Evaluator
from tb.bridge.harness import BridgeHarness

__all__ = ["Event", "MixedSignalBridge", "BridgeRun"]


@dataclass(frozen=True)
class Event:
    """At ``tick``, set channel ``channel``'s plant to ``scenario`` (None: back to nominal)."""

    tick: int
    channel: int
    scenario: object


@dataclass
class BridgeRun:
    """What a bridge run recorded.

    Attributes
    ----------
    ticks : int
        Simulated clock cycles (= ticks).
    wall : float
        Wall-clock seconds of the simulation.
    wakes : int
        Times the analog side woke up.
    analog : list of list of (tick, v_meas, e, u)
        Per channel, the samples of every tick it was stepped (a channel at rest holds its last
        value).
    digital : list of dict
        Core outputs at every wake where one of them changed: ``tick``, ``select``, ``state``,
        ``codes`` (per block), ``store`` (per channel), ``tuner_busy``, ``evals_actual``,
        ``out_of_band``, ``faulted``.
    candidates : list of (tick, channel, iteration, particle, codes, evaluated)
        Every particle candidate the tuner presented.
    tunes : list of dict
        Per finished tune: ``channel``, ``start``, ``end`` (ticks), ``init_codes``,
        ``result_codes``, ``improved``, ``evals_actual``, ``evals_nominal``, ``best_fitness``,
        ``init_fitness``.
    events : list of Event
    stimulus : list of (tick, out_of_band, player words or None)
        Every input the bridge gave the core, with its time: replaying it drives the same RTL
        through the same run without the analog side (``benchmarks/bench_bridge.py``).
    backend : str
        Where the digital side ran (:data:`tb.bridge.backends.BACKENDS`).
    analog_wall : float
        Seconds of ``wall`` spent in the analog models (stepping channels, window bit streams,
        replica tables, reconfiguration).
    setup_wall : float
        Seconds outside the coupling loop: elaboration (Amaranth), or Verilog conversion,
        build and simulator start-up (cocotb backends).
    build_wall : float
        Of ``setup_wall``, the simulator build (0.0 when cached or on Amaranth).
    """

    ticks: int = 0
    wall: float = 0.0
    wakes: int = 0
    analog: list = field(default_factory=list)
    digital: list = field(default_factory=list)
    candidates: list = field(default_factory=list)
    tunes: list = field(default_factory=list)
    events: list = field(default_factory=list)
    stimulus: list = field(default_factory=list)
    backend: str = "amaranth"
    analog_wall: float = 0.0
    setup_wall: float = 0.0
    build_wall: float = 0.0


class MixedSignalBridge:
    """The core's RTL simulation closed around the analog channels.

    Parameters
    ----------
    channels : sequence of str
        Channel presets, one per core channel (default the paper's three).
    pid_blocks : int
        Analog PID blocks M.
    preset : str
        A key of :data:`hdl.pso_tuner.PSO_PRESETS` (default ``"paper-skip"``); ``pso``
        overrides single parameters.
    pso : dict, optional
        PsoTuner parameter overrides (``particles``, ``iterations``, ``seed``, ...).
    mode : {"online", "replica"}
        Candidate evaluation mode.
    window : int
        Ticks per evaluation window (the fitness accumulator's W).
    t_o : float
        The paper's ``t_o`` in time equivalents (PSO iterations); converted to ticks.
    settle : int
        Quiet comparator ticks that release a block.
    max_retunes : int
        Tunes in a row without settling before a channel is flagged faulty.
    fault_retry : float
        Time equivalents after which a channel given up may request again although its
        comparator never went quiet (the core's ``fault_retry``, converted to ticks); 0 = never.
    initial_gains : sequence of (kp, ki, kd), optional
        The channels' codes at reset.
    clock_period : float
        Seconds per clock cycle on the VCD's time axis (on the cocotb backends also the
        simulator's clock period, so it must be a multiple of 4 ps there).
    progress : bool
        Print progress to stderr.
    """

    def __init__(self, channels=("motor", "thermal", "gyro"), pid_blocks=1, preset="paper-skip",
                 pso=None, mode="online", window=250, t_o=3.0, settle=16, max_retunes=2,
                 initial_gains=None, clock_period=1e-6, progress=False, fault_retry=0.0):
        if mode not in ("online", "replica"):
            raise ValueError(f"mode must be 'online' or 'replica', not {mode!r}")
        # what a simulator process needs to build the same bridge (tb.bridge.backends)
        self._init_args = dict(channels=tuple(channels), pid_blocks=pid_blocks, preset=preset,
                               pso=None if pso is None else dict(pso), mode=mode,
                               window=window, t_o=t_o, settle=settle, max_retunes=max_retunes,
                               initial_gains=initial_gains, clock_period=clock_period,
                               progress=False, fault_retry=fault_retry)
        self.mode = mode
        self.names = tuple(channels)
        self.evaluators = [Evaluator(name, window_ticks=window) for name in self.names]
        self.window = window
        params = pso_preset(preset, **(pso or {}))
        self.pso_params = params
        self.time_equivalent = params["particles"] * window
        self.t_o_ticks = max(1, int(round(t_o * self.time_equivalent)))
        self._core_params = dict(channels=len(self.names), pid_blocks=pid_blocks, gain_bits=4,
                                 t_o=self.t_o_ticks, settle=settle, max_retunes=max_retunes,
                                 sample_div=1, initial_gains=initial_gains, tuner="pso",
                                 pso=params, fitness="accumulator", window=window,
                                 fault_retry=(max(1, int(round(fault_retry
                                                               * self.time_equivalent)))
                                              if fault_retry > 0 else 0))
        # built now so that a bad parameter fails here; the first run simulates this one
        self.core = SwarmPidCore(**self._core_params)
        self._fresh = True
        self.clock_period = clock_period
        self.progress = progress
        self.analog = None

    # -------------------------------------------------------------------------------------

    def discard(self):
        """Give up a bridge that will not run: its core was built only to check parameters, so
        Amaranth's warning that it was never elaborated is silenced."""
        core = self.core
        for obj in [core] + [v for v in vars(core).values() if hasattr(v, "_MustUse__silence")]:
            obj._MustUse__silence = True

    def run(self, events=(), duration=None, vcd=None, idle_stop=None, backend="amaranth",
            channel_factory=None):
        """Simulate up to ``duration`` ticks with scenario ``events``; return a
        :class:`BridgeRun`.

        ``duration`` defaults to 4 time equivalents after the last event. With ``idle_stop``
        (ticks), the run ends earlier once every event has happened and the chip has been idle
        (all blocks IDLE, tuner idle, every channel at rest) for that long.

        ``backend``: where the digital side runs, ``"amaranth"`` (Amaranth's simulator, the
        default), ``"icarus"`` or ``"verilator"`` (the generated Verilog under cocotb, the
        coupling loop inside the simulator process; :mod:`tb.bridge.backends`). The records are
        the same on all three (``tests/test_bridge_cross_sim.py``). ``vcd``: Amaranth's VCD of
        the harness, or on a cocotb backend the simulator's own VCD of the Verilog.

        ``channel_factory(evaluator)`` makes each channel's analog side (default
        :class:`~tb.bridge.analog_channel.AnalogChannel`; fault-injecting subclasses, for instance).
        On a cocotb backend it is pickled into the simulator process, so it must be a class or
        a module-level function.
        """
        if backend not in BACKENDS:
            raise ValueError(f"MixedSignalBridge backend must be one of "
                             f"{', '.join(BACKENDS)}, not {backend!r}")
        t_start = time.perf_counter()
        # the module's AnalogChannel at call time (tb.studies.faults may have swapped it)
        factory = AnalogChannel if channel_factory is None else channel_factory
        events = list(events)
        if duration is None:
            last_event = max((e.tick for e in events), default=0)
            duration = last_event + 4 * self.time_equivalent
        duration = int(duration)
        # a fresh design per run: an elaborated memory cannot be elaborated again
        if not self._fresh:
            self.core = SwarmPidCore(**self._core_params)
        self._fresh = False
        core = self.core
        if backend != "amaranth":
            self.harness = None
            return run_on_simulator(self, backend, core, events, duration, idle_stop, factory,
                                    vcd)
        self.harness = harness = BridgeHarness(core, self.window)
        run = self._start_run(events, factory)
        period = self.clock_period

        async def bench(ctx):
            be = AmaranthBridgeBackend(ctx, core, harness, period)
            await self._couple(be, run, events, duration, idle_stop)

        sim = Simulator(harness)
        sim.add_clock(period)
        sim.add_testbench(bench)
        if vcd is not None:
            with sim.write_vcd(vcd, traces=[]):
                sim.run()
        else:
            sim.run()
        run.setup_wall = time.perf_counter() - t_start - run.wall
        return run

    def _start_run(self, events, factory):
        """Fresh analog channels (``factory(evaluator)`` each) and an empty record."""
        self.analog = [factory(ev) for ev in self.evaluators]
        return BridgeRun(analog=[[] for _ in self.analog], events=list(events))

    async def _couple(self, be, run, events, duration, idle_stop):
        """The coupling loop, on a :class:`tb.bridge.backends.BridgeBackend`."""
        m = self._core_params["pid_blocks"]
        n = self._core_params["channels"]
        replica_cache = {}
        clock = time.perf_counter
        analog_wall = 0.0
        now = 0
        pending = sorted(events, key=lambda e: e.tick)
        window_end = [None] * n          # tick up to which a channel's window is computed
        tune = None
        last_digital = None
        idle_since = None
        wall0 = last_report = clock()
        while True:
            run.wakes += 1
            # 1. bring every channel up to now with the configuration it had
            t_a = clock()
            for i, ch in enumerate(self.analog):
                if window_end[i] is not None and window_end[i] > now:
                    continue
                window_end[i] = None
                if ch.tick < now:
                    if ch.at_rest:
                        ch.tick = now          # frozen: nothing moved
                    else:
                        ch.advance(now - ch.tick, run.analog[i])
            # 2. scenario events due now
            while pending and pending[0].tick <= now:
                ev = pending.pop(0)
                self.analog[ev.channel].set_scenario(ev.scenario)
            analog_wall += clock() - t_a
            # 3. the digital outputs that drive the analog side
            select = [be.get("select", j) for j in range(m)]
            states = [be.get("state", j) for j in range(m)]
            codes = [(be.get("kp", j), be.get("ki", j), be.get("kd", j)) for j in range(m)]
            store = [(be.get("store_kp", i), be.get("store_ki", i), be.get("store_kd", i))
                     for i in range(n)]
            busy = be.get("tuner_busy")
            t_a = clock()
            for i, ch in enumerate(self.analog):
                block = next((j for j in range(m) if (select[j] >> i) & 1), None)
                if block is None:
                    ch.set_codes(None)
                elif self.mode == "replica" and states[block] is BlockState.TUNING:
                    ch.set_codes(store[i])     # the replica gets the candidates
                else:
                    ch.set_codes(codes[block])
            analog_wall += clock() - t_a
            # 4. candidates and evaluation windows
            if be.get("cand_strobe"):
                chan = be.get("eval_channel")
                cand = (be.get("cand_kp"), be.get("cand_ki"), be.get("cand_kd"))
                run.candidates.append((now, chan, be.get("iteration"), be.get("particle"), cand,
                                       bool(be.get("eval_start"))))
            if be.get("eval_start"):
                chan = be.get("eval_channel")
                cand = (be.get("cand_kp"), be.get("cand_ki"), be.get("cand_kd"))
                t_a = clock()
                if self.mode == "online":
                    ch = self.analog[chan]
                    err, ovs = ch.window_bits(self.window, run.analog[chan])
                    window_end[chan] = ch.tick
                else:
                    ev = self.evaluators[chan]
                    key = (chan, repr(self.analog[chan].scenario))
                    if key not in replica_cache:
                        replica_cache[key] = Evaluator(
                            self.names[chan], window_ticks=self.window,
                            scenario=self.analog[chan].scenario).bit_table()
                    eb, ob = replica_cache[key]
                    row = ev.index(cand)
                    err, ovs = eb[row], ob[row]
                words = (err.astype(int) | (ovs.astype(int) << 1)).tolist()
                analog_wall += clock() - t_a
                be.load_player(words)
                run.stimulus.append((now, None, words))
            if busy and tune is None:
                chan = be.get("eval_channel")
                tune = {"channel": chan, "start": now, "init_codes": store[chan]}
            elif not busy and tune is not None:
                chan = tune["channel"]
                tune.update(end=now,
                            result_codes=(be.get("result_kp"), be.get("result_ki"),
                                          be.get("result_kd")),
                            improved=bool(be.get("improved")),
                            evals_actual=be.get("evals_actual"),
                            evals_nominal=be.get("evals_nominal"),
                            best_fitness=be.get("best_fitness"),
                            init_fitness=be.get("init_fitness"))
                run.tunes.append(tune)
                tune = None
            # 5. comparator bits
            oob = sum(ch.out_of_band << i for i, ch in enumerate(self.analog))
            if not run.stimulus or run.stimulus[-1][1] != oob:
                run.stimulus.append((now, oob, None))
            be.set("out_of_band", oob)
            digital = (select, [s.name for s in states], codes, store, busy,
                       be.get("faulted"), oob)
            if digital != last_digital:
                run.digital.append({"tick": now, "select": select,
                                    "state": [s.name for s in states], "codes": codes,
                                    "store": store, "tuner_busy": busy,
                                    "evals_actual": be.get("evals_actual"),
                                    "out_of_band": oob, "faulted": be.get("faulted")})
                last_digital = digital
            if self.progress and clock() - last_report > 2.0:
                last_report = clock()
                print(f"  ... tick {now}/{duration} ({100 * now / duration:.0f} %), "
                      f"{now / (last_report - wall0):.0f} ticks/s", file=sys.stderr)
            idle = (not pending and not busy and all(st is BlockState.IDLE for st in states)
                    and all(ch.at_rest for ch in self.analog))
            if not idle:
                idle_since = None
            elif idle_since is None:
                idle_since = now
            if now >= duration or (idle_stop is not None and idle_since is not None
                                   and now - idle_since >= idle_stop):
                break
            # 6. sleep until something needs the analog side
            watched = any(not ch.at_rest and window_end[i] is None
                          and self._comparator_matters(i, select, states)
                          for i, ch in enumerate(self.analog))
            if watched:
                await be.tick()
            else:
                wake = duration
                if idle_stop is not None and idle_since is not None:
                    wake = min(wake, idle_since + idle_stop)
                if pending:
                    wake = min(wake, pending[0].tick)
                for w in window_end:
                    if w is not None:
                        wake = min(wake, w)
                # mid-cycle wake-ups: inputs set there apply to that cycle's edge
                await be.sleep(max(wake - now, 1))
            now = be.cycle
        run.ticks = now
        run.wall = clock() - wall0
        run.analog_wall = analog_wall

    def _comparator_matters(self, i, select, states):
        """Whether channel ``i``'s comparator bit can change what the core does now."""
        for j, sel in enumerate(select):
            if (sel >> i) & 1:
                return states[j] is BlockState.ACTIVE
        return True   # unserved: a change is a request to the allocator
