"""The mixed-signal bridge: the Amaranth simulation of the core coupled to the analog channels.

Time base
---------
The core's prescalers are set to 1: **one clock cycle is one sample tick of every channel**, and a
tick of channel ``n`` stands for ``tick_seconds[n]`` of that channel's analog time (motor 0.8 ms,
thermal 0.4 s, gyro 0.4 ms with the default 250-tick window; see
:class:`tb.bridge.evaluation.Evaluator`). A slow thermal plant and a fast gyro loop thus share
one clock without the slow one needing millions of cycles; a real chip would divide one clock
by per-channel prescalers, which the core has (``sample_div``) and the bridge simply sets to 1.
The paper's *time equivalent* (one PSO iteration) is ``particles x window`` ticks
(:attr:`MixedSignalBridge.time_equivalent`).

How the analog side advances
----------------------------
The bridge is a testbench that sleeps while nothing analog needs it. It wakes on a change of any
core output that drives the analog side (mux selects, the switch codes of every block,
``eval_start``, the control-box states, the live experiment's ``test_offset`` and
``measure_start``), at scheduled times (scenario events, the end of an evaluation window), and on
every tick only while some channel is moving and its comparator bit matters (a served channel in
ACTIVE, a disturbed channel waiting, a channel in a live experiment's guard). On each wake it
brings every channel up to the current tick with the configuration it had (exact ZOH steps in
one vectorised call), applies events, reads the digital outputs and reconfigures the channels. A
channel at rest costs nothing (:class:`tb.bridge.analog_channel.AnalogChannel`).

An evaluation window costs one wake-up: when it opens (``eval_start``, or with the live
experiment ``measure_start``) the bridge computes the candidate's sensor bit streams for the
whole window and writes them into the harness's bit player
(:class:`tb.bridge.harness.BridgeHarness`), which the simulation then reads natively.

Evaluation modes
----------------
``online`` (the paper): the candidate codes are on the block's switches in the live loop. By
default every plant experiment is a *live experiment* (the core's ``live_experiment``,
``hdl/live_experiment.py``): the core raises ``test_offset`` and the bridge lowers the evaluated
channel's reference by its test step (:meth:`tb.bridge.analog_channel.AnalogChannel.set_offset`)
and narrows its comparator to the rest band while the core's guard register holds the loop with
the best integrating codes so far; once the comparator has tripped and been quiet for the
guard (or the guard timed out), the reference returns to the set point, the candidate's codes
go onto the switches, and the window opens at ``measure_start``: every candidate answers the
same step from near rest, so the windows stay informative after the loop has quieted. Before a
claimed improvement is installed, the core's confirmation re-measures the start codes and the
result back to back (:func:`live_experiment_defaults`). During the guard the bridge wakes on every tick
(the comparator decides when it ends). ``live_experiment=None`` keeps the older online mode:
each window opens at ``eval_start`` and continues from the state the previous candidate left
(Fig. 10: the gains move while the error falls). ``replica``: every candidate runs the channel's
step experiment on a copy of the (disturbed) plant from the same state, so the tune is
repeatable and comparable with :func:`hdl.exhaustive_search.exhaustive_search`; the live loop
keeps the channel's old codes meanwhile.

Backends
--------
The coupling loop (:class:`tb.bridge.coupling.CouplingLoop`, started by
:meth:`MixedSignalBridge.run_on`) talks to the digital side only through
:class:`tb.bridge.backends.BridgeBackend` (get, set, load the player, tick, sleep until a time or
a digest change). ``run(backend="amaranth")`` (the default) runs it as a testbench of Amaranth's
simulator on :class:`tb.bridge.harness.BridgeHarness`; ``backend="icarus"`` or ``"verilator"``
runs the same loop inside a cocotb simulator process on the generated Verilog (the core's own
``to_verilog`` output in :class:`tb.bridge.harness_component.BridgeHarnessComponent`), with the same
wake-up cycles, so the records are identical (``tests/test_bridge_cross_sim.py``). See
:mod:`tb.bridge.simulator_side` for the phase rule that keeps the cycles equal.
"""

import re
import time
from dataclasses import dataclass

from amaranth.hdl import Fragment
from amaranth.sim import Simulator

from hdl.core import DEFAULT_INPUT_SYNC, DEFAULT_SWITCH_REGS, SwarmPidCore
from hdl.pso_tuner import pso_preset
from tb.bridge.analog_channel import AnalogChannel
from tb.bridge.backends import BACKENDS, AmaranthBridgeBackend, run_on_simulator
from tb.bridge.coupling import CouplingLoop
from tb.bridge.evaluation import Evaluator
from tb.bridge.guard_lengths import channel_guard_shifts
from tb.bridge.harness import BridgeHarness
from tb.bridge.records import BridgeRun
from tb.verif.pysim_memory import skip_empty_writes

# BridgeRun is defined with the other records (tb.bridge.records) and kept importable from here
__all__ = ["Event", "MixedSignalBridge", "BridgeRun", "live_experiment_defaults", "channel_names",
           "CHANNEL_LABEL"]


#: The live experiment's settle guard in the bridge, in ticks of the evaluated channel: the
#: numbers ``swarmpid tune --mode online`` uses (:data:`tb.studies.live_loop.DEFAULT_GUARD`,
#: chosen on seeds 1..10 of the model's live loop; see benchmarks/bench_live_tuning.py).
GUARD_TICKS, GUARD_TIMEOUT, GUARD_BAND = 200, 2000, 0.01
#: With a two-step core, the small and stress steps' guards are ``2 ** SMALL_GUARD_SHIFT`` times
#: longer: ``DEFAULT_GUARD["small_guard_scale"]`` of the live loop.
SMALL_GUARD_SHIFT = 1
def live_experiment_defaults(window, settle, two_step=False, channels=None):
    """The bridge's default live-experiment parameters (ticks of the evaluated channel;
    ``two_step``: the core runs the two-step objective; ``channels``: the channel presets,
    for their guard shifts).

    * ``guard_ticks`` = 200 quiet ticks in a rest band ``guard_band`` = 1 % of the test step
      (the comparator's window narrowed while the test offset is on,
      :meth:`AnalogChannel.set_rest_band
      <tb.bridge.analog_channel.AnalogChannel.set_rest_band>`: the analog side's part, not
      the core's), with ``guard_codes = "best"`` (the core's guard register,
      :class:`~hdl.core.SwarmPidCore`): the protocol of ``swarmpid tune --mode online``.
      The older defaults (16 quiet ticks = ``settle``, the 10 % disturbance band, the stored
      codes holding every guard, a time-out of one window) installed codes worse than the
      start in 8 of 20 sustained-load tunes (motor, 4 x 3 swarm, window 50, seeds 1..20,
      replica metric); these in 0 of 20;
    * ``guard_timeout = max(2000, window, settle)`` ticks: a start without integral action
      (the sluggish (2, 0, 0)) never reaches the rest band, so the first guard ends here;
    * ``trip_ticks = 8``: the test step is a hundred rest bands, so a healthy comparator trips
      within a tick or two of it (one tick for the step to reach the loop).

    * ``confirm = True``: the core's :class:`~hdl.tune_confirmation.TuneConfirmation`
      re-measures the start codes and the result back to back before a claimed improvement
      is installed; ``invalidate_timeouts = True``: an experiment whose guard timed out
      answers the tuner with the worst fitness (the start's own, P-only, guard among them: the
      confirmation then compares it like for like).

    * ``small_guard_shift`` = :data:`SMALL_GUARD_SHIFT` with ``two_step`` (else 0): the small
      and stress steps' guards twice as long (:class:`~hdl.core.SwarmPidCore`).

    * ``channel_guard_shifts`` = :func:`~tb.bridge.guard_lengths.channel_guard_shifts` of
      ``channels`` (None: no shifts): the thermal channel's guards twice as long (400 quiet ticks, time-out 4000).

    ``settle`` (the control box's quiet count) only bounds the guard from below.
    """
    guard = max(GUARD_TICKS, settle)
    timeout = max(GUARD_TIMEOUT, window, guard)
    params = {"guard_ticks": guard, "guard_timeout": timeout, "trip_ticks": min(8, timeout),
              "guard_codes": "best", "guard_band": GUARD_BAND, "confirm": True,
              "invalidate_timeouts": True,
              "small_guard_shift": SMALL_GUARD_SHIFT if two_step else 0}
    if channels is not None:
        params["channel_guard_shifts"] = channel_guard_shifts(channels)
    return params


@dataclass(frozen=True)
class Event:
    """At ``tick``, set channel ``channel``'s plant to ``scenario`` (None: back to nominal)."""

    tick: int
    channel: int
    scenario: object


#: A built channel's label: it names VCD nets (``analog.<label>.v_meas``) and records.
CHANNEL_LABEL = re.compile(r"[A-Za-z][A-Za-z0-9_]{0,31}")


def channel_names(entries):
    """The channel labels of ``entries`` (preset names, or built channels' ``name``).

    Raises
    ------
    ValueError
        A built channel's name that is not a label, or a label used twice.
    """
    names = []
    for k, entry in enumerate(entries):
        name = entry if isinstance(entry, str) else getattr(entry, "name", None)
        if not isinstance(entry, str) and (not isinstance(name, str)
                                           or not CHANNEL_LABEL.fullmatch(name)):
            raise ValueError(f"MixedSignalBridge channels[{k}]: a built channel's name must be "
                             f"1..32 letters, digits or '_' starting with a letter, not "
                             f"{name!r}")
        if name in names:
            raise ValueError(f"MixedSignalBridge channels[{k}]: {name!r} appears twice; each "
                             f"label at most once")
        names.append(name)
    return tuple(names)


class MixedSignalBridge:
    """The core's RTL simulation closed around the analog channels.

    Parameters
    ----------
    channels : sequence of str or Channel
        One per core channel (default the paper's three): a preset name, or a built
        :class:`~analog_models.channels.Channel` (a ``tf:`` plant, a preset's copy) whose
        ``name`` is its label: letters, digits and ``_``, starting with a letter, unique (it
        names the channel's analog nets and records).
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
    fault_retry : float, optional
        Time equivalents after which a channel given up may request again although its
        comparator never went quiet (the core's ``fault_retry``, converted to ticks); 0 = never.
        Default (None): the core's, :data:`hdl.core.FAULT_RETRY_T_O` x ``t_o``.
    initial_gains : sequence of (kp, ki, kd), optional
        The channels' codes at reset.
    live_experiment : "default", dict or None
        ``online`` only: the core's live experiment (module docstring). ``"default"``:
        :func:`live_experiment_defaults` in online mode, off in replica mode; a dict overrides
        single parameters of the defaults (``guard_ticks``, ``guard_timeout``,
        ``trip_ticks``, ``guard_codes``, ``guard_band``, ``confirm``,
        ``invalidate_timeouts``); None: off (the older online mode,
        windows from ``eval_start`` on the loop as the last candidate left it).
    beta_shift : int
        The accumulator's error weight (a left shift; 0 = the paper's equal weights).
    late_weights : bool
        The accumulator weighs the window's second half 2x and its last quarter 4x
        (:class:`~hdl.fitness_accumulator.FitnessAccumulator`); the evaluators count alike.
    small_step : float, optional
        The core runs every evaluation as two experiments (``SwarmPidCore(two_step=True)``),
        the second on a step of this fraction of the channel's step: in replica mode the
        replica bits of ``Evaluator(small_step=...)``; with the live experiment the test
        offset is this fraction of the test step while the core's ``small_step`` is high
        (:class:`tb.studies.live_loop.LiveLoopExperiment` on an evaluator with
        ``small_step`` models it). None (default): one experiment.
    stress_gain : float, optional
        With ``small_step``: a third experiment per evaluation (``SwarmPidCore(stress_step=
        True)``), the small step again with the error's gain at the PID block's input times this
        factor
        while the core's ``stress_step`` is high (``Evaluator(stress_gain=...)``; objective
        ``small-late3-x2``): in replica mode that experiment's replica bits; live, the
        evaluated channel's controller input is multiplied from the release of the stressed
        experiment's test offset until its answer (the guard runs at the normal gain, so a
        guard code that the stress would destabilise cannot time it out). None (default).
    input_sync : int
        Synchroniser stages on the core's comparator inputs (``SwarmPidCore(input_sync=)``;
        default 2, as the chip and ``swarmpid verilog`` have them; 0 = none, the plain
        logic; 2..4). The replica fitness is unchanged by them (the accumulator's window
        takes the same delay); every answer reaches the tuner that many ticks later.
    switch_regs : bool
        The core drives the analog switches from flip-flops (``SwarmPidCore(switch_regs=)``;
        default True, as the chip has them; False: from the logic's nets): the banks take
        each code one tick later, and so does every answer.
    controller : {"circuit", "saturating"}
        The PID blocks' model in the live loops and the replica experiments
        (:class:`~tb.bridge.evaluation.Evaluator`): the circuit's linear model (default) or
        every stage on its rails (closer to SPICE where stages rail; the live loops then run
        :class:`~analog_models.scalar_loop.ScalarLoop`, not the affine stepper).
    parts : {"model", "chip"}
        The PID blocks' design (:class:`~tb.bridge.evaluation.Evaluator`): the fitness
        model's (resistors to 10 GOhm; default) or parts a chip has
        (:func:`~tb.bridge.evaluation.chip_circuit_for`; its node currents act with
        ``controller="saturating"``).
    clock_period : float
        Seconds per clock cycle on the VCD's time axis (on the cocotb backends also the
        simulator's clock period, so it must be a multiple of 4 ps there).
    progress : bool
        Print progress to stderr.
    """

    def __init__(self, channels=("motor", "thermal", "gyro"), pid_blocks=1, preset="paper-skip",
                 pso=None, mode="online", window=250, t_o=3.0, settle=16, max_retunes=2,
                 initial_gains=None, clock_period=1e-6, progress=False, fault_retry=None,
                 live_experiment="default", beta_shift=0, late_weights=False,
                 small_step=None, input_sync=DEFAULT_INPUT_SYNC,
                 switch_regs=DEFAULT_SWITCH_REGS, stress_gain=None, controller="circuit",
                 parts="model"):
        if mode not in ("online", "replica"):
            raise ValueError(f"mode must be 'online' or 'replica', not {mode!r}")
        if controller not in ("circuit", "saturating"):
            raise ValueError(f"MixedSignalBridge controller must be 'circuit' or "
                             f"'saturating', not {controller!r}")
        if parts not in ("model", "chip"):
            raise ValueError(f"MixedSignalBridge parts must be 'model' or 'chip', not "
                             f"{parts!r}")
        #: the PID blocks' model, "circuit" (linear) or "saturating"
        self.controller = controller
        #: the PID blocks' design, "model" or "chip"
        self.parts = parts
        live = self._live_parameters(live_experiment, mode, window, settle,
                                     small_step is not None, tuple(channels))
        if small_step is not None and mode != "replica" and live is None:
            raise ValueError("MixedSignalBridge small_step needs mode='replica' or the live "
                             "experiment (its test offset is the small step's)")
        if stress_gain is not None and small_step is None:
            raise ValueError("MixedSignalBridge stress_gain needs small_step (the stress "
                             "experiment is the small step at the stressed gain)")
        #: the two-step core's small step (fraction of each channel's step), or None
        self.small_step = small_step
        #: the stressed core's input-gain factor in its third experiment, or None
        self.stress_gain = stress_gain
        #: plant experiments per evaluation of the tuner (1, 2 with small_step, 3 with stress)
        self.experiments_per_evaluation = 1 + (small_step is not None) + (stress_gain
                                                                         is not None)
        # what a simulator process needs to build the same bridge (init_args)
        self._init_args = dict(channels=tuple(channels), pid_blocks=pid_blocks, preset=preset,
                               pso=None if pso is None else dict(pso), mode=mode,
                               window=window, t_o=t_o, settle=settle, max_retunes=max_retunes,
                               initial_gains=initial_gains, clock_period=clock_period,
                               progress=False, fault_retry=fault_retry,
                               live_experiment=None if live is None else dict(live),
                               beta_shift=beta_shift, late_weights=late_weights,
                               small_step=small_step, input_sync=input_sync,
                               switch_regs=switch_regs, stress_gain=stress_gain,
                               controller=controller, parts=parts)
        self.mode = mode
        #: the core's live-experiment parameters (ticks), or None when it is off
        self.live_experiment = live
        #: per channel what it was built from: a preset name or a Channel
        self.channel_entries = tuple(channels)
        self.names = channel_names(self.channel_entries)
        self.evaluators = [Evaluator(entry, window_ticks=window, beta_shift=beta_shift,
                                     late_weights=late_weights, small_step=small_step,
                                     stress_gain=stress_gain, controller=controller,
                                     parts=parts)
                           for entry in self.channel_entries]
        self.window = window
        params = pso_preset(preset, **(pso or {}))
        self.pso_params = params
        self.time_equivalent = params["particles"] * window
        self.t_o_ticks = max(1, int(round(t_o * self.time_equivalent)))
        self._core_params = dict(channels=len(self.names), pid_blocks=pid_blocks, gain_bits=4,
                                 t_o=self.t_o_ticks, settle=settle, max_retunes=max_retunes,
                                 sample_div=1, initial_gains=initial_gains, tuner="pso",
                                 pso=params, fitness="accumulator", window=window,
                                 fault_retry=(None if fault_retry is None else
                                              max(1, int(round(fault_retry
                                                               * self.time_equivalent)))
                                              if fault_retry > 0 else 0),
                                 live_experiment=None if live is None else
                                 {k: v for k, v in live.items() if k != "guard_band"},
                                 beta_shift=beta_shift, late_weights=late_weights,
                                 two_step=small_step is not None, input_sync=input_sync,
                                 switch_regs=switch_regs,
                                 stress_step=stress_gain is not None)
        # built now so that a bad parameter fails here; the first run simulates this one
        self.core = SwarmPidCore(**self._core_params)
        self._fresh = True
        self.clock_period = clock_period
        self.progress = progress
        self.analog = None

    @staticmethod
    def _live_parameters(live, mode, window, settle, two_step, channels):
        """``live_experiment`` normalised: a dict of all its parameters, or None."""
        if isinstance(live, str) and live == "default":
            return live_experiment_defaults(window, settle, two_step, channels) \
                if mode == "online" else None
        if live is None:
            return None
        if not isinstance(live, dict):
            raise TypeError(f"MixedSignalBridge live_experiment must be 'default', a dict or "
                            f"None, not {live!r}")
        if mode != "online":
            raise ValueError(f"MixedSignalBridge live_experiment needs mode='online' (replica "
                             f"candidates never enter the live loop), not mode={mode!r}")
        params = live_experiment_defaults(window, settle, two_step, channels)
        params.update(live)
        band = params["guard_band"]
        if band is not None and (isinstance(band, bool) or not isinstance(band, (int, float))
                                 or not 0 < band <= 1):
            raise ValueError(f"MixedSignalBridge live_experiment guard_band must be None or a "
                             f"fraction of the test step in (0, 1], not {band!r}")
        return params

    @property
    def experiment_ticks(self):
        """Most ticks one plant experiment can take on any channel (the most of
        :meth:`channel_experiment_ticks`)."""
        return max(self.channel_experiment_ticks(n) for n in range(len(self.names)))

    def channel_experiment_ticks(self, channel):
        """Most ticks one plant experiment on ``channel`` can take: the window, plus the
        guard's timeout with the live experiment, the small step's with
        ``small_guard_shift``, times the channel's ``channel_guard_shifts`` factor (each plus
        the cycle of its hand-over)."""
        live = self.live_experiment
        if live is None:
            return self.window + 1
        shifts = live.get("channel_guard_shifts") or (0,) * len(self.names)
        shift = live.get("small_guard_shift", 0) + shifts[channel]
        return self.window + 1 + (live["guard_timeout"] << shift) + 1

    # -------------------------------------------------------------------------------------

    @property
    def init_args(self):
        """The constructor's arguments, normalised (a new dict).

        ``MixedSignalBridge(**bridge.init_args)`` builds an equal bridge: this is how a cocotb
        backend rebuilds it in the simulator process (:func:`tb.bridge.backends.run_on_simulator`),
        with ``progress`` off there.
        """
        return dict(self._init_args)

    @property
    def core_params(self):
        """The :class:`~hdl.core.SwarmPidCore` parameters of the bridge's core (a new dict):
        ``t_o``, ``fault_retry``, ``window`` ... already converted to ticks."""
        return dict(self._core_params)

    def discard(self):
        """Give up a bridge that will not run: its core was built only to check parameters, so
        Amaranth's warning that it was never elaborated is silenced.

        The core is elaborated (Amaranth's public criterion of "used", a few tens of ms) and a
        later :meth:`run` would build a fresh one.
        """
        Fragment.get(self.core, None)
        self._fresh = False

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
        period = self.clock_period
        done = []

        async def bench(ctx):
            be = AmaranthBridgeBackend(ctx, core, harness, period)
            done.append(await self.run_on(be, events, duration, idle_stop, factory))

        skip_empty_writes()      # a disabled write port costs nothing (pysim_memory)
        sim = Simulator(harness)
        sim.add_clock(period)
        sim.add_testbench(bench)
        if vcd is not None:
            with sim.write_vcd(vcd, traces=[]):
                sim.run()
        else:
            sim.run()
        run, = done
        run.setup_wall = time.perf_counter() - t_start - run.wall
        return run

    async def run_on(self, backend, events, duration, idle_stop=None, channel_factory=None):
        """One run of the coupling loop on a started digital side; return its :class:`BridgeRun`.

        :meth:`run` calls it inside Amaranth's simulator, and
        :func:`tb.bridge.simulator_side.cocotb_bridge_test` inside a cocotb simulator process.
        The analog channels are built fresh (``bridge.analog``).

        Parameters
        ----------
        backend : tb.bridge.backends.BridgeBackend
            The digital side, at cycle 0 (just after reset) of a core built with
            :attr:`core_params`.
        events : sequence of Event
        duration : int
            Ticks to run at most.
        idle_stop : int, optional
            As in :meth:`run`.
        channel_factory : callable, optional
            As in :meth:`run` (default :class:`~tb.bridge.analog_channel.AnalogChannel`).

        Returns
        -------
        BridgeRun
            With ``backend`` set to the backend's name; ``setup_wall`` and ``build_wall`` are
            the caller's to fill.
        """
        factory = AnalogChannel if channel_factory is None else channel_factory
        self.analog = [factory(ev) for ev in self.evaluators]
        rest = None if self.live_experiment is None else self.live_experiment["guard_band"]
        if rest is not None:
            for ch in self.analog:
                ch.set_rest_band(rest * abs(ch.test_step))
        run = BridgeRun(analog=[[] for _ in self.analog], events=list(events),
                        backend=backend.name)
        await CouplingLoop(self, backend, run, events, duration, idle_stop).run_loop()
        return run
