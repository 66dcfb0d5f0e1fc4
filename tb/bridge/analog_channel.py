"""One channel's analog side as the bridge runs it: plant, sensor, AFE, PID circuit, comparators.

The live loop of a channel, advanced tick by tick (one tick = ``decimation`` integration steps of
the channel's ``dt``, the sample period of its comparators and 1-bit sensors):

* while a PID block serves the channel, the op-amp PID circuit with the block's switch codes
  closes the loop (:class:`~analog_models.closed_loop.ClosedLoop`, exact ZOH steps);
* while no block serves it, the PWM driver holds its last duty (the analog multiplexer leaves
  the driver's input on its hold capacitor), so the plant runs open loop at a constant input;
* codes that change while connected keep the capacitor voltages (the switches change R and C,
  not the charge); a block that connects to a channel starts *bumpless*: its integrator is
  charged to the held control voltage;
* the window comparator gives the channel's ``out_of_band`` bit, the delta-sigma sensors the
  ``err_bit``/``ovs_bit`` streams;
* the reference ``v_ref`` (what the PID, the comparator and the sensors see) is the channel's
  set point, lowered by its test step while the core's ``test_offset`` asks for it
  (:meth:`AnalogChannel.set_offset`: the live experiment's guard, ``hdl/live_experiment.py``).

A channel whose state moves by less than ``rest_tolerance`` (relative) in a tick, with nothing
changing, is *at rest*: the bridge stops stepping it until something changes, which is exact up
to that tolerance and makes idle channels free.
"""

import numpy as np

from analog_models.affine_stepper import AffineLoopStepper
from analog_models.circuit_controller import CircuitController
from analog_models.closed_loop import BatchedController, LoopResult
from analog_models.comparator import WindowComparator
from analog_models.scalar_loop import ScalarLoop

__all__ = ["AnalogChannel", "hold_controller"]


def hold_controller(rails):
    """The PWM driver's held input as a controller: one state, which is its output.

    While no PID block serves a channel, the analog multiplexer leaves the driver's input on
    its hold capacitor; this stands in for the PID circuit then.

    Parameters
    ----------
    rails : (float, float)
        The channel's ``(u_min, u_max)`` (V relative to ``V_MID``).

    Returns
    -------
    analog_models.closed_loop.BatchedController
        A batch of one, with no input and a constant state (set it to the held voltage).
    """
    z = np.zeros((1, 1, 1))
    return BatchedController(z, z[:, :, 0], np.ones((1, 1)), np.zeros(1), rails[0], rails[1])


class AnalogChannel:
    """The live analog loop of one channel.

    Parameters
    ----------
    evaluator : tb.bridge.evaluation.Evaluator
        Gives the channel preset, the PID circuit for its gain ranges, the sensors and the
        tick length.
    band : float, optional
        Half-width of the disturbance comparator's window (V); default 10 % of the channel's
        step.
    rest_tolerance : float
        Relative state change per tick below which the channel counts as at rest.
    fast : bool
        Step the loop with :class:`~analog_models.affine_stepper.AffineLoopStepper` (affine
        blocks where the loop is affine, checked, exact steps elsewhere; agrees with the exact
        stepper to ~1e-13 V) instead of ``ClosedLoop.simulate`` alone; a PID block of an
        evaluator with ``controller="saturating"`` (every stage on its rails, not affine) with
        :class:`~analog_models.scalar_loop.ScalarLoop` (equal to ``ClosedLoop.simulate`` to
        rounding) unless the op-amps' slew binds.
    test_step : float, optional
        The live experiment's test step (V): while the offset is on, ``v_ref`` is
        ``set_point - test_step``. Default the channel's replica step ``v_final -
        v_initial`` (the same step as the replica experiment, 10 bands: a healthy comparator
        trips on it).

    Attributes
    ----------
    set_point : float
        The channel's reference (its preset's ``v_final``).
    v_ref : float
        The reference the loop sees now: ``set_point``, or ``set_point - test_step`` while
        :attr:`offset`.
    offset : bool
        The test offset is applied.
    rest_band : float or None
        Half-width of the comparator's window while the test offset is on (V), or None: the
        disturbance band throughout. A live experiment's guard judges *rest*, not only "back
        in the disturbance band": on a chip a second pair of thresholds (a resistor-string
        tap) switched in with the offset; :meth:`set_rest_band`.
    """

    def __init__(self, evaluator, band=None, rest_tolerance=1e-7, fast=True, test_step=None):
        self.ev = evaluator
        ch = evaluator.channel
        self.channel = ch
        self.name = ch.name
        self.set_point = ch.v_final
        self.v_ref = self.set_point
        self.offset = False
        self._small_released = False
        self._stress_released = False
        #: the PID block's input-gain factor now (the stressed core's third experiment,
        #: :meth:`set_offset`); 1.0 otherwise
        self.gain = 1.0
        self.test_step = float(ch.v_final - ch.v_initial if test_step is None else test_step)
        self.step_size = abs(ch.v_final - ch.v_initial)
        self.band = 0.1 * self.step_size if band is None else band
        self.decimation = evaluator.decimation
        self.tick_seconds = evaluator.tick_seconds
        self.rest_tolerance = rest_tolerance
        self.fast = bool(fast)
        self._stepper = None
        self.comparator = self._band_comparator = WindowComparator(self.band)
        self.rest_band = None
        self._rest_comparator = None
        self._loops = {}
        self.scenario = None
        self.loop = self._loop_for(None)
        op = self.loop.plant.operating_point(output=self.v_ref)
        self.x = np.asarray(op.x, float).reshape(1, -1)
        # the presets have no dead time, so the plant input before t = 0 only fills an empty
        # delay line; it is kept at the operating point's value
        self.p_prev = float(np.asarray(op.p).reshape(-1)[0])
        self.u = self.loop.actuator_inverse(op.actuator)
        self.codes = None
        self.controller = hold_controller(ch.rails)
        self.xc = np.array([[self.u]])
        self.comp_state = self.comparator.initial_state((1,), self.tick_seconds)
        self.out_of_band = 0
        self.v_meas = self.v_ref
        self.at_rest = True
        self.tick = 0                # ticks simulated so far

    # -- configuration --------------------------------------------------------------------------

    def _loop_for(self, scenario):
        key = repr(scenario)
        if key not in self._loops:
            ch = self.channel if scenario is None else self.channel.disturbed(scenario)
            self._loops[key] = ch.closed_loop()
        return self._loops[key]

    def set_scenario(self, scenario):
        """Change the plant (a named disturbance of the channel, a dict, or None = nominal)."""
        if repr(scenario) == repr(self.scenario):
            return
        self.scenario = scenario
        self.loop = self._loop_for(scenario)
        self._stepper = None
        self.at_rest = False

    def set_codes(self, codes):
        """Connect a PID block with ``codes`` (kp, ki, kd), or disconnect with ``None``."""
        codes = None if codes is None else tuple(int(c) for c in codes)
        if codes == self.codes:
            return
        if codes is None:
            # the driver's input holds the last control voltage
            self.controller = hold_controller(self.channel.rails)
            self.xc = np.array([[self.u]])
        else:
            new = self._controller(codes)
            if self.codes is None:
                self.xc = new.equilibrium_state(self.u)   # bumpless connect
            self.controller = new
        self.codes = codes
        self._stepper = None
        self.at_rest = False

    def _controller(self, codes):
        """The PID circuit at ``codes`` with the input gain :attr:`gain` (the error scaled as
        in :meth:`tb.bridge.evaluation.Evaluator.controllers`; states and rails kept)."""
        c = self.ev.controllers(np.array([codes]))
        if self.gain != 1.0:
            if isinstance(c, CircuitController):
                return CircuitController(c.circuit, c.codes, input_gain=c.input_gain * self.gain)
            c.B = c.B * self.gain
            c.D = c.D * self.gain
        return c

    def _set_gain(self, gain):
        """Switch the input stage's gain; the capacitor voltages (the state) are kept, so a
        loop at rest (``e = 0``) does not move."""
        if gain == self.gain:
            return
        self.gain = gain
        if self.codes is not None:
            self.controller = self._controller(self.codes)
            self._stepper = None
            self.at_rest = False

    def set_rest_band(self, band):
        """Use a window of half-width ``band`` (V) while the test offset is on (None: the
        disturbance band). The comparator's state (its level and delay line) carries over
        when the thresholds switch, as a tap switch would leave it."""
        if band is not None:
            band = float(band)
            if not band > 0:
                raise ValueError(f"AnalogChannel rest_band must be > 0 V, not {band!r}")
        self.rest_band = band
        self._rest_comparator = None if band is None else WindowComparator(band)
        self._use_comparator()

    def _use_comparator(self):
        rest = self._rest_comparator if self.offset else None
        self.comparator = self._band_comparator if rest is None else rest

    def set_offset(self, on, small=None, stress=None):
        """Lower the reference by the test step (``on``), or restore the set point.

        ``small`` (a fraction, the two-step core's small experiment: its ``small_step``
        output high): when the offset is released the reference rises by only ``small`` of
        the test step, to ``set_point - (1 - small) x test_step`` (a second resistor-string
        tap), so that the small experiment starts from the same guard as the large one, as
        the replica's small step starts from rest (:mod:`tb.studies.live_loop`). That tap is
        held from the release until ``small`` ends (a latch set by the offset's fall while
        ``small_step`` is high, cleared by ``small_step`` low): before its guard the small
        experiment sees the set point. Returns whether ``v_ref`` changed. The loop's state is
        kept (the reference is an input of the PID circuit, not a state).

        ``stress`` (a gain factor, the stressed core's third experiment: its ``stress_step``
        high, with ``small``): a second latch, set by the offset's fall while ``stress_step``
        is high and cleared by ``stress_step`` low, multiplies the PID block's input gain by
        ``stress`` (one switched resistor in the input stage; the capacitor voltages kept):
        the window sees the stressed loop, the guard before it the normal one.
        """
        on = bool(on)
        if small is None:
            self._small_released = False
        elif self.offset and not on:
            self._small_released = True
        if stress is None:
            self._stress_released = False
        elif self.offset and not on:
            self._stress_released = True
        self._set_gain(float(stress) if self._stress_released else 1.0)
        if on:
            v_ref = self.set_point - self.test_step
        elif self._small_released:
            v_ref = self.set_point - (1.0 - small) * self.test_step
        else:
            v_ref = self.set_point
        if on == self.offset and v_ref == self.v_ref:
            return False
        self.offset = on
        self.v_ref = v_ref
        self._use_comparator()
        self._stepper = None
        self.at_rest = False
        return True

    @property
    def test_direction(self):
        """Direction (+1 or -1) of the step the loop makes when the test offset is released:
        the overshoot sensor's direction in a live experiment's window."""
        return 1.0 if self.test_step >= 0 else -1.0

    # -- time -----------------------------------------------------------------------------------

    def advance(self, ticks, record=None):
        """Step the live loop ``ticks`` ticks; return per-tick arrays ``(v_meas, e, u)``.

        ``record`` (a list) receives ``(tick, v_meas, e, u)`` tuples for the waveforms.
        """
        if ticks <= 0:
            return None
        d = self.decimation
        if self.fast and isinstance(self.controller, CircuitController) and \
                not self._slew_binds():
            res = self._scalar_run(ticks * d)
        elif self.fast and not isinstance(self.controller, CircuitController):
            if self._stepper is None:
                self._stepper = AffineLoopStepper(self.loop, self.controller, self.v_ref)
            res = self._stepper.simulate(ticks * d, self.x[0], self.p_prev, self.xc)
        else:
            res = self.loop.simulate(self.controller, self.v_ref, ticks * d, x0=self.x,
                                     p_prev=self.p_prev, controller_state=self.xc,
                                     store=("v_meas", "e", "u"))
        x_new = res.x_final[:, :self.x.shape[1]]
        scale = 1.0 + np.abs(self.x)
        moved = np.max(np.abs(x_new - self.x) / scale) / ticks
        xc_moved = np.max(np.abs(res.xc_final - self.xc) / (1.0 + np.abs(self.xc))) / ticks \
            if self.xc.size else 0.0
        self.x = x_new
        self.xc = res.xc_final
        vm = res.v_meas[0, d - 1::d]
        e = res.e[0, d - 1::d]
        u = res.u[0, d - 1::d]
        self.u = float(res.u[0, -1])
        if ticks == 1 and self.comp_state is not None:
            # the guards' tick-by-tick steps: the comparator's scalar path (the same bit)
            bit, self.comp_state = self.comparator.run_one(float(vm[0]), self.v_ref,
                                                           self.tick_seconds, self.comp_state)
            oob = np.array([bit], dtype=np.uint8)
        else:
            bits, self.comp_state = self.comparator.run(vm[None, :],
                                                        np.full((1, ticks), self.v_ref),
                                                        self.tick_seconds,
                                                        state=self.comp_state,
                                                        return_state=True)
            oob = np.asarray(bits[0], dtype=np.uint8)
        changed = bool(np.any(oob != oob[-1])) or int(oob[-1]) != self.out_of_band
        self.out_of_band = int(oob[-1])
        self.v_meas = float(vm[-1])
        self.at_rest = (max(moved, xc_moved) < self.rest_tolerance) and not changed
        if record is not None:
            t0 = self.tick
            record.extend(zip(range(t0 + 1, t0 + ticks + 1), vm.tolist(), e.tolist(),
                              u.tolist()))
        self.tick += ticks
        return vm, e, u, oob

    def _slew_binds(self):
        lo, hi = self.ev.circuit.rails
        return self.ev.circuit.opamp.slew_rate * self.loop.dt < hi - lo

    def _scalar_run(self, n):
        """``n`` samples of the stage-saturating circuit in the loop by
        :class:`~analog_models.scalar_loop.ScalarLoop` (``ClosedLoop.simulate``'s recursion on
        floats, equal to it to rounding), as a :class:`LoopResult` of a batch of one."""
        if self._stepper is None:
            self._stepper = ScalarLoop(self.loop, self.controller)
        md = self.loop.model
        X = md.lift(self.x[0], self.p_prev)
        v, e, u, X, xc = self._stepper.run(X, self.xc[0], self.v_ref, n)
        return LoopResult(None, None, v[None, :], e[None, :], u[None, :], None,
                          np.array([X]), np.array([xc]))

    def window_bits(self, ticks, record=None, direction=None):
        """Advance a whole evaluation window; return the sensor bit streams (err, ovs).

        The overshoot sensor's peak hold starts empty at the window's start (reset, as at the
        accumulator's ``start``). ``direction`` (+1/-1) is the step's direction for the
        overshoot; default: towards the reference from the window's first sample (for a live
        experiment's window give :attr:`test_direction`).
        """
        vm, e, u, _ = self.advance(ticks, record)
        eb = self.ev.err_sensor.run(e[None, :])[0]
        if direction is None:
            direction = 1.0 if self.v_ref - vm[0] >= 0 else -1.0
        ob = self.ev.ovs_sensor.run(vm[None, :], np.full((1, ticks), self.v_ref),
                                    np.array([direction]))[0]
        return np.asarray(eb, np.uint8), np.asarray(ob, np.uint8)
