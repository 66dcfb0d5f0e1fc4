"""The chip's fitness of gain codes on a channel: the step experiment, the 1-bit sensors, the count.

One *plant experiment* (one evaluation of the PSO tuner) is the channel's step experiment
(:class:`analog_models.channels.Channel`: reference step from ``v_initial`` to ``v_final``, the
loop starting at rest) run with the op-amp PID circuit set to the candidate codes. The chip sees
it only through two 1-bit delta-sigma streams sampled on the channel's ticks:

* ``|e|`` (:class:`~analog_models.delta_sigma.AbsErrorSensor`, full scale = the step size, so a
  loop that never moves gives one count per tick);
* the peak-held overshoot (:class:`~analog_models.delta_sigma.OvershootSensor`, full scale a
  quarter of the step),

and the :class:`~hdl.fitness_accumulator.FitnessAccumulator` counts them over ``window_ticks``
ticks: ``F = (err_count << beta_shift) + (ovs_count << alpha_shift)``, equal weights as in the
paper. :func:`hdl.fitness_accumulator.window_fitness` is the one definition of that sum, used
here and by the RTL's model; with ``late_weights`` the error count weighs the window's second
half 2x and its last quarter 4x (:func:`hdl.fitness_accumulator.weighted_error_count`).

``small_step`` (a fraction, e.g. 0.2) adds a second step experiment of that fraction of the
step, with the same sensors (full scales of the large step), and sums the two windows'
fitness: a loop whose good large-step behaviour comes from the rails then pays for its
small-signal overshoot (issue 20; in the RTL: :class:`hdl.two_step_experiment.TwoStepExperiment`).

``stress_gain`` (with ``small_step``) adds a third experiment: the small step again with the
error's gain at the PID block's input multiplied by ``stress_gain`` (one switched resistor in the
input difference amplifier: ``C(s) -> g C(s)``, the loop's gain margin used up by ``g``). A code
whose loop rings or goes unstable at twice its gain pays for it, so the optimum keeps a margin
(issue 20: the peak sensitivity Ms). The gain sits at the input, not the output, so that
switching it on a loop at rest moves nothing (the states, and with them ``u``, are unchanged
at ``e = 0``): the live loop and the RTL (:class:`hdl.two_step_experiment.TwoStepExperiment`
with ``stress``) run the same experiment as the replica. The two forms differ only once the
integrator reaches its clip.

``sensor_ripple`` / ``sensor_noise`` put what the averaged sensor leaves out into the
experiment (:meth:`analog_models.channels.Channel.sensor_effects`): the tachometer's pulse
ripple and white noise on the sensor output, seen by the controller and by the 1-bit sensors
alike. Off by default, so the fitness tables every figure of the project was measured on stay
those of the averaged sensors; ``benchmarks/bench_sensor_effects.py`` measures what they change.

A tick is ``decimation`` analog samples of the channel (``decimation = n_steps //
window_ticks``): the loop is integrated at the channel's ``dt`` and the sensors are clocked at the
tick rate.

``replica`` evaluation: every candidate starts from the same state (the channel at rest at
``v_initial``), so all ``2**(3B)`` candidates run as one batch and :meth:`Evaluator.table` is
the exhaustive fitness table, which both the PSO model and the exhaustive oracle read.
"""

from dataclasses import dataclass, field, replace

import numpy as np
from scipy.signal import lfilter

from analog_models.channels import GainRanges, all_channels, all_codes
from analog_models.circuit_controller import CircuitController
from analog_models.closed_loop import BatchedController, ideal_pid
from analog_models.delta_sigma import AbsErrorSensor, OvershootSensor
from analog_models.pid_circuit import PidCircuit
from analog_models.switched_capacitor_resistor import SWITCH_LEAKAGE
from hdl.fitness_accumulator import weighted_error_count, window_fitness

__all__ = ["Evaluator", "channel_preset", "CHANNEL_NAMES", "CONTROLLERS", "PARTS", "circuit_for",
           "chip_circuit_for", "SWITCHED_CAPACITOR_CLOCKS"]

CHANNEL_NAMES = ("motor", "thermal", "gyro")

#: The controller models an :class:`Evaluator` runs (its ``controller``).
CONTROLLERS = ("circuit", "saturating", "ideal")

#: The PID circuit designs an :class:`Evaluator` runs (its ``parts``): :func:`circuit_for` or
#: :func:`chip_circuit_for`.
PARTS = ("model", "chip")

#: The switched-capacitor clocks :func:`chip_circuit_for` tries, slowest first (a slower
#: clock injects less charge).
SWITCHED_CAPACITOR_CLOCKS = (1e3, 1e4, 1e5)


def channel_preset(name):
    """The channel preset ``name`` (one of :data:`CHANNEL_NAMES`)."""
    channels = all_channels()
    if name not in channels:
        raise ValueError(f"unknown plant {name!r}: choose one of {', '.join(CHANNEL_NAMES)}")
    return channels[name]


def ranges_for_bits(ranges, gain_bits):
    """The same top gains as ``ranges`` (a 4-bit :class:`GainRanges`) spread over ``gain_bits``
    bits: the bank's full scale is a circuit choice, the bit count only sets its resolution."""
    scale = ((1 << ranges.bits) - 1) / ((1 << gain_bits) - 1)
    return GainRanges(ranges.kp * scale, ranges.ki * scale, ranges.kd * scale, bits=gain_bits)


def circuit_for(channel, gain_bits=4, **kwargs):
    """A :class:`PidCircuit` whose banks span the channel's gain ranges at ``gain_bits`` bits.

    The thermal channel's slow Ki and long Kd need resistors beyond the 10 MOhm of a plain
    on-chip resistor (MOS pseudo-resistors or switched-capacitor resistors, modelled as ideal
    resistors): they are allowed up to 10 GOhm here, and ``realism_problems()`` names them.
    """
    r = ranges_for_bits(channel.ranges, gain_bits)
    kp_max, ki_max, kd_max = r.maxima
    return PidCircuit.design_for_ranges(kp_max, ki_max, kd_max, gain_bits,
                                        derivative_hf_gain=channel.derivative_n,
                                        max_resistance=10e9, **kwargs)


def chip_circuit_for(channel, gain_bits=4, **kwargs):
    """The channel's PID circuit from parts a chip has: ``realism_problems()`` empty.

    Rule: plain poly resistors up to 10 MOhm where the ranges can be built so (the attenuator
    and the summer's D gain make up the range; the motor and gyro); else the GOhm elements
    as switched-capacitor resistors at the slowest clock of :data:`SWITCHED_CAPACITOR_CLOCKS`
    that keeps 100x over their fastest pole, with an integrator capacitor of at least 1 nF
    (a node current ``I`` leaves ``I / (Ki Ci)`` of static error: with 100 pF the thermal
    channel's injection, 0.77 pA, would leave 43 mV against its 34 mV band). The integrator's
    node carries the junction leakage of the Ri bank's switches (one per unit cell,
    :data:`~analog_models.switched_capacitor_resistor.SWITCH_LEAKAGE`) -- in the
    switched-capacitor design with their charge injection (:attr:`PidCircuit.node_currents`);
    the op-amps' own inputs are internal gates (``bias_currents`` adds to that).

    Raises
    ------
    ValueError
        ``"no buildable PID circuit for <name>: ..."`` where neither design exists.
    """
    r = ranges_for_bits(channel.ranges, gain_bits)
    kp_max, ki_max, kd_max = r.maxima
    args = (kp_max, ki_max, kd_max, gain_bits)
    extra = np.zeros(4)
    extra[1] = ((1 << gain_bits) - 1) * SWITCH_LEAKAGE
    ib = np.asarray(kwargs.pop("bias_currents", np.zeros(4)), dtype=float)
    why = []
    try:
        c = PidCircuit.design_for_ranges(*args, derivative_hf_gain=channel.derivative_n,
                                         bias_currents=ib + extra, **kwargs)
        if not c.realism_problems():
            return c
        why.append("poly: " + "; ".join(c.realism_problems()))
    except ValueError as exc:
        why.append(f"poly: {exc}")
    for clock in SWITCHED_CAPACITOR_CLOCKS:
        try:
            c = PidCircuit.design_for_ranges(*args, derivative_hf_gain=channel.derivative_n,
                                             max_resistance=10e9, switched_capacitor_clock=clock,
                                             min_integrator_capacitance=1e-9, bias_currents=ib,
                                             **kwargs)
        except ValueError as exc:
            why.append(f"switched capacitors: {exc}")
            break
        if not c.realism_problems():
            return c
        why.append(f"{clock:g} Hz: " + "; ".join(c.realism_problems()))
    raise ValueError(f"no buildable PID circuit for {channel.name}: {' | '.join(why)}")


@dataclass
class Evaluator:
    """Fitness of gain codes on one channel, as the chip would measure it (replica mode).

    Parameters
    ----------
    channel : Channel or str
        A channel preset or its name.
    gain_bits : int
        Bits per gain code, 2..8.
    window_ticks : int
        Ticks per evaluation window W (the accumulator's window).
    scenario : str or dict, optional
        A named disturbance of the channel (``Channel.scenarios``) or parameter changes.
    controller : {"circuit", "saturating", "ideal"}
        The op-amp PID circuit's linear model with the summer and integrator limited
        (default), the circuit time-stepped with every stage on its rails
        (:class:`~analog_models.circuit_controller.CircuitController`, slower), or the ideal
        PID with derivative filter.
    parts : {"model", "chip"}
        The circuit's design: :func:`circuit_for` (resistors to 10 GOhm, ideal; default, what
        every figure of the README was measured on) or :func:`chip_circuit_for` (parts a chip
        has: poly resistors to 10 MOhm, switched-capacitor resistors for the slow channel,
        with their node currents -- which only the ``"saturating"`` controller simulates; the
        linear one, like the offsets, leaves them out).
    beta_shift, alpha_shift : int
        Fitness weights as shifts (0, 0: equal weights, the paper's).
    fitness_bits : int
        Width of the fitness word (saturates).
    late_weights : bool
        The accumulator's late weights (module docstring).
    small_step : float, optional
        Fraction in (0, 1) of the step for a second, small step experiment whose fitness is
        added (module docstring); None (default): one experiment.
    stress_gain : float, optional
        With ``small_step``: a third experiment, the small step with the block's input gain
        times ``stress_gain`` (in (1, 8]), its fitness added (module docstring); None
        (default): none.
    loop_gain : float
        The gain of the error at the PID block's input (1.0: the circuit as designed); the
        stress experiment's evaluator has ``stress_gain``.
    sensor_ripple : bool
        The sensor's ripple in the experiment (the tachometer's charge-pump pulses:
        :meth:`Channel.sensor_effects`); False (default): the averaged sensor.
    sensor_noise : float
        White noise on the sensor output, V rms per loop sample (0, default: none); the same
        sequence (``noise_seed``) for every candidate.
    noise_seed : int
    sensor_filter : float
        Time constant (s) of an RC low-pass in front of the two 1-bit fitness sensors only
        (the PID sees the sensor unfiltered); 0 (default): none. A chip-side remedy for
        ripple and noise that the benchmark measures; not in the bridge.
    chunk : int
        Candidates per batch (bounds memory: ``chunk * n_steps * 16`` bytes).
    """

    channel: object
    gain_bits: int = 4
    window_ticks: int = 250
    scenario: object = None
    controller: str = "circuit"
    parts: str = "model"
    beta_shift: int = 0
    alpha_shift: int = 0
    fitness_bits: int = 16
    late_weights: bool = False
    small_step: object = None
    stress_gain: object = None
    loop_gain: float = 1.0
    sensor_ripple: bool = False
    sensor_noise: float = 0.0
    noise_seed: int = 0
    sensor_filter: float = 0.0
    chunk: int = 1024
    _table: object = field(default=None, init=False, repr=False)

    def __post_init__(self):
        if isinstance(self.channel, str):
            self.channel = channel_preset(self.channel)
        if self.scenario is not None:
            self.channel = self.channel.disturbed(self.scenario)
        if not isinstance(self.gain_bits, int) or not 2 <= self.gain_bits <= 8:
            raise ValueError(f"gain bits must be an integer in 2..8, not {self.gain_bits!r}")
        if self.controller not in CONTROLLERS:
            raise ValueError(f"controller must be 'circuit', 'saturating' or 'ideal', not "
                             f"{self.controller!r}")
        n_steps = self.channel.n_steps
        if not isinstance(self.window_ticks, int) or not 1 <= self.window_ticks <= n_steps:
            raise ValueError(f"window must be an integer in 1..{n_steps} ticks, "
                             f"not {self.window_ticks!r}")
        self.decimation = n_steps // self.window_ticks
        self.ranges = ranges_for_bits(self.channel.ranges, self.gain_bits)
        if self.parts not in PARTS:
            raise ValueError(f"parts must be 'model' or 'chip', not {self.parts!r}")
        if self.parts == "chip" and self.controller == "ideal":
            raise ValueError("parts 'chip' needs a circuit controller, not 'ideal'")
        design = chip_circuit_for if self.parts == "chip" else circuit_for
        self.circuit = design(self.channel, self.gain_bits) \
            if self.controller != "ideal" else None
        step = self.channel.v_final - self.channel.v_initial
        self.err_sensor = AbsErrorSensor(full_scale=abs(step))
        self.ovs_sensor = OvershootSensor(full_scale=abs(step) / 4)
        self.loop = self.channel.closed_loop()
        if not isinstance(self.late_weights, bool):
            raise TypeError(f"late_weights must be a bool, not {self.late_weights!r}")
        if not isinstance(self.sensor_ripple, bool):
            raise TypeError(f"sensor_ripple must be a bool, not {self.sensor_ripple!r}")
        n = self.sensor_noise
        if isinstance(n, bool) or not isinstance(n, (int, float)) or not 0 <= n < 1e308:
            raise ValueError(f"sensor_noise must be a number of volts >= 0, not {n!r}")
        self.effects = self.channel.sensor_effects(self.sensor_ripple, float(n),
                                                   self.noise_seed)
        tf = self.sensor_filter
        if isinstance(tf, bool) or not isinstance(tf, (int, float)) or not 0 <= tf < 1e308:
            raise ValueError(f"sensor_filter must be a time constant in s >= 0, not {tf!r}")
        g = self.loop_gain
        if isinstance(g, bool) or not isinstance(g, (int, float)) or not 0 < g <= 8:
            raise ValueError(f"loop_gain must be a number in (0, 8], not {g!r}")
        sg = self.stress_gain
        if sg is not None and (isinstance(sg, bool) or not isinstance(sg, (int, float))
                               or not 1 < sg <= 8):
            raise ValueError(f"stress_gain must be None or a number in (1, 8], not {sg!r}")
        if sg is not None and self.small_step is None:
            raise ValueError("stress_gain needs small_step (the stress experiment is the small "
                             "step at the stressed gain)")
        self._small = self._stress = None
        if self.small_step is not None:
            f = self.small_step
            if isinstance(f, bool) or not isinstance(f, (int, float)) or not 0 < f < 1:
                raise ValueError(f"small_step must be None or a fraction in (0, 1), not {f!r}")
            ch = self.channel
            small = replace(ch, v_final=ch.v_initial + f * (ch.v_final - ch.v_initial))
            self._small = Evaluator(small, gain_bits=self.gain_bits,
                                    window_ticks=self.window_ticks, controller=self.controller,
                                    parts=self.parts,
                                    beta_shift=self.beta_shift, alpha_shift=self.alpha_shift,
                                    fitness_bits=self.fitness_bits,
                                    late_weights=self.late_weights,
                                    sensor_ripple=self.sensor_ripple,
                                    sensor_noise=self.sensor_noise,
                                    noise_seed=self.noise_seed,
                                    sensor_filter=self.sensor_filter, chunk=self.chunk)
            # the large step's full scales: the two experiments' counts add up like for like
            self._small.err_sensor, self._small.ovs_sensor = self.err_sensor, self.ovs_sensor
            if sg is not None:
                self._stress = replace(self._small, loop_gain=float(sg) * self.loop_gain)
                self._stress.err_sensor = self.err_sensor
                self._stress.ovs_sensor = self.ovs_sensor

    @property
    def small(self):
        """The second (small-step) experiment's :class:`Evaluator`, or None."""
        return self._small

    @property
    def stress(self):
        """The third (stressed small-step) experiment's :class:`Evaluator`, or None."""
        return self._stress

    # -- physical view -----------------------------------------------------------------------

    @property
    def tick_seconds(self):
        """Analog seconds per tick of this channel."""
        return self.decimation * self.channel.dt

    def gains(self, codes):
        """Physical (Kp, Ki, Kd) of codes, shape (..., 3) -> three arrays."""
        codes = np.asarray(codes)
        if self.circuit is not None:
            g = self.circuit.gains(codes.reshape(-1, 3))
            return tuple(np.asarray(x).reshape(codes.shape[:-1]) for x in (g.kp, g.ki, g.kd))
        return self.ranges.gains(codes)

    def controllers(self, codes):
        codes = np.atleast_2d(np.asarray(codes, dtype=int))
        if self.controller == "saturating":
            return CircuitController(self.circuit, codes, input_gain=self.loop_gain)
        if self.circuit is not None:
            ss = self.circuit.state_space(codes)
            c = BatchedController.from_state_space(ss, self.circuit.rails,
                                                   *self.circuit.state_limits())
        else:
            kp, ki, kd = self.ranges.gains(codes)
            tau = np.where(kd > 0, kd / self.channel.derivative_n, self.channel.dt)
            c = ideal_pid(kp, ki, kd, tau, *self.channel.rails)
        if self.loop_gain != 1.0:
            # the input's gain: the block sees g e, so xc' = A xc + g B e and u = clip(C xc +
            # g D e): the states, the rails and the equilibrium at e = 0 unchanged
            c.B = c.B * self.loop_gain
            c.D = c.D * self.loop_gain
        return c

    def step_response(self, codes):
        """The step experiment for code triples (b, 3): a :class:`LoopResult`."""
        return self.channel.step_response(self.controllers(codes), loop=self.loop,
                                          store=("v_meas", "e", "u"),
                                          sensor_effects=self.effects)

    def metrics(self, codes):
        """python-control ``step_info`` style metrics (+ IAE) of one code triple."""
        res = self.step_response(np.asarray(codes).reshape(1, 3))
        m = res.metrics(y_final=self.channel.v_final, y_initial=self.channel.v_initial)
        return {k: float(np.asarray(v).reshape(-1)[0]) for k, v in m.items()}

    # -- what the chip measures -------------------------------------------------------------

    def _prefilter(self, v_meas, e):
        """``v_meas`` and ``e`` (b, K) through :attr:`sensor_filter`'s RC low-pass, exact for
        a signal held over each ``dt``, starting at rest on the first sample."""
        if not self.sensor_filter:
            return v_meas, e
        a = np.exp(-self.channel.dt / self.sensor_filter)
        out = []
        for x in (v_meas, e):
            y, _ = lfilter([1.0 - a], [1.0, -a], x, axis=-1, zi=a * x[:, :1])
            out.append(y)
        return tuple(out)

    def sensor_bits(self, v_meas, e):
        """1-bit streams at the tick rate from sampled ``v_meas`` and ``e`` (b, K) (through
        :attr:`sensor_filter` first, when set)."""
        v_meas, e = self._prefilter(v_meas, e)
        d = self.decimation
        w = self.window_ticks
        vm = v_meas[:, d - 1:d * w:d]
        ee = e[:, d - 1:d * w:d]
        err_bits = self.err_sensor.run(ee)
        ref = np.full_like(vm, self.channel.v_final)
        direction = np.sign(self.channel.v_final - self.channel.v_initial) or 1.0
        ovs_bits = self.ovs_sensor.run(vm, ref, np.full(vm.shape[:-1], direction))
        return err_bits.astype(np.uint8), ovs_bits.astype(np.uint8)

    def _chunk_bits(self, codes):
        """The sensor bit streams of ``codes``, ``chunk`` candidates per step experiment."""
        codes = np.atleast_2d(np.asarray(codes, dtype=int))
        for lo in range(0, len(codes), self.chunk):
            part = codes[lo:lo + self.chunk]
            res = self.channel.step_response(self.controllers(part), loop=self.loop,
                                             store=("v_meas", "e"),
                                             sensor_effects=self.effects)
            yield self.sensor_bits(res.v_meas, res.e)

    def bits(self, codes):
        """The two sensor bit streams (b, W) each, for code triples (b, 3)."""
        errs, ovss = zip(*self._chunk_bits(codes))
        return np.concatenate(errs), np.concatenate(ovss)

    def bit_table(self):
        """:meth:`bits` of every code triple, in :meth:`table` order (cached)."""
        if getattr(self, "_bit_table", None) is None:
            self._bit_table = self.bits(all_codes(self.gain_bits))
            if self._table is None:
                self._table = self._add_small(self.fitness_of_bits(*self._bit_table),
                                              lambda ev: ev.table())
        return self._bit_table

    def fitness_of_bits(self, err_bits, ovs_bits):
        """The accumulator's fitness of one window's streams ``(..., W)`` each (int64): the
        weighted error count (``late_weights``) and the overshoot count, shifted, saturated.
        Not the small-step experiment's part (:attr:`small_step`)."""
        return np.asarray(window_fitness(
            weighted_error_count(err_bits, self.late_weights),
            np.asarray(ovs_bits).sum(axis=-1, dtype=np.int64),
            beta_shift=self.beta_shift, alpha_shift=self.alpha_shift,
            fitness_bits=self.fitness_bits), dtype=np.int64)

    def _add_small(self, f, part):
        """``f`` plus the small-step (and stress) experiments' fitness (``part(evaluator)``),
        saturated."""
        extra = [e for e in (self._small, self._stress) if e is not None]
        if not extra:
            return f
        return np.minimum(f + sum(part(e) for e in extra),
                          (1 << self.fitness_bits) - 1).astype(np.int64)

    def index(self, codes):
        """Row of code triples in :meth:`table` / :meth:`bit_table`."""
        c = np.asarray(codes, dtype=int)
        b = self.gain_bits
        return (c[..., 0] << (2 * b)) | (c[..., 1] << b) | c[..., 2]

    def counts(self, codes):
        """``(err_count, ovs_count)`` arrays for code triples (b, 3) (the error count weighted
        with ``late_weights``; the large step's experiment only)."""
        # summed per chunk: a 6-bit grid's whole bit table would not fit in memory comfortably
        sums = [(weighted_error_count(eb, self.late_weights),
                 ob.sum(axis=-1, dtype=np.int64)) for eb, ob in self._chunk_bits(codes)]
        errs, ovss = zip(*sums)
        return np.concatenate(errs), np.concatenate(ovss)

    def fitness(self, codes):
        """The chip's fitness of code triples (b, 3) -> int64 array (b,) (with
        :attr:`small_step`: both experiments' sum)."""
        err, ovs = self.counts(codes)
        f = window_fitness(err, ovs, beta_shift=self.beta_shift, alpha_shift=self.alpha_shift,
                           fitness_bits=self.fitness_bits).astype(np.int64)
        return self._add_small(f, lambda ev: ev.fitness(codes))

    @property
    def has_table(self):
        """Whether :meth:`table` is already computed (a :meth:`lookup` then costs nothing)."""
        return self._table is not None

    def table(self):
        """Fitness of every code triple, indexed ``kp << 2B | ki << B | kd`` (cached)."""
        if self._table is None:
            self._table = self.fitness(all_codes(self.gain_bits))
        return self._table

    def lookup(self, codes):
        """Fitness of code triples from :meth:`table` (fast; ``codes`` (..., 3))."""
        return self.table()[self.index(codes)]
