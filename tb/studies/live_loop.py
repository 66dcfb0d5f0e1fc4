"""The chip's live experiment on one live loop: each online candidate answers a self-applied
test step from near rest (issue 13; the protocol is :mod:`hdl.live_experiment`'s).

:class:`LiveLoopExperiment` is the ``online`` fitness of ``swarmpid tune``. Per experiment, on
one closed loop whose state (plant, PID capacitor voltages, comparator) carries over from one
experiment to the next:

1. **guard**: the reference is lowered by the test step ``delta`` (``step_fraction`` x the
   channel's replica step ``v_final - v_initial``) and the *guard codes* hold the loop, until
   window comparator (the bridge's :class:`~tb.bridge.analog_channel.AnalogChannel` one, with
   the guard's band ``guard_band`` x the test step) has tripped, or been declared
   stuck after ``trip_ticks``, and then stayed quiet on ``guard_ticks`` consecutive ticks, or
   ``guard_timeout`` ticks have passed. The decision is made tick by tick by the RTL's own
   cycle model, :class:`~hdl.live_experiment.LiveExperimentModel`, fed with the comparator bit;
2. **measure**: the reference goes back up to the set point ``v_final``, the candidate's codes
   are switched in (capacitor voltages kept: codes change R and C, not charge) and the fitness
   accumulator counts the ``|e|`` and overshoot 1-bit streams over the window ``W`` exactly as
   :meth:`Evaluator.sensor_bits <tb.bridge.evaluation.Evaluator.sensor_bits>` does (sensors
   started fresh at the window start, full scale from the test step).

With the full step and a guard that ends at rest at ``v_initial``, every candidate sees the
replica experiment: the live fitness *is* the replica fitness (exactly at exact rest; the
rest state, plant at its ``v_initial`` equilibrium and integrator holding it, does not depend
on which codes brought the loop there as long as they integrate). How close to rest the guard
gets is the price/accuracy trade-off of ``guard_ticks``.

Two-step objective (``evaluator.small_step``, issue 20)
------------------------------------------------------
Each evaluation is two experiments under the same guard codes: the one above, then the same
guard again (reference ``v_final - delta``) followed by a rise of only ``small_step x delta``
(the window's reference ``v_final - delta + small_step x delta``), the sensors' full scales the
large step's in both, as the replica's small experiment (from ``v_initial`` up by
``small_step`` of the step) has them: at rest the two windows are the replica's two
experiments, and the answer is their saturated sum. On the chip the core's ``small_step`` output
tells the analog side which reference to apply once ``test_offset`` drops (the set point, or
``small_step`` of the test step above the guard's reference).

With a stress experiment (``evaluator.stress_gain``, objective ``small-late3-x2``) a third
experiment follows under the same guard codes and guard: the small step again, the window's
controller the stressed one (:attr:`Evaluator.stress <tb.bridge.evaluation.Evaluator.stress>`:
the error's gain at the PID block's input times ``stress_gain``, the capacitor voltages
carried over), the guard before it at the normal gain (on the chip the input stage's resistor
switches when
``test_offset`` drops while ``stress_step`` is high). At rest the three windows are the
replica's three experiments.

Guard codes (``guard_codes``)
-----------------------------
``"incumbent"``
    The protocol as written: the channel's stored codes, i.e. the start codes of the tune,
    hold every guard. A start that cannot follow the test step (the reset codes ``(0, 0, 0)``:
    Kp = 0.03, no integrator) never settles: every guard times out, nothing is comparable and
    nothing is installed; a start that settles slowly (a long integrator tail) ends every guard
    short of rest, and the candidates whose dynamics resemble it look best.
``"best"`` (default)
    The best codes so far: the lowest answer of a valid experiment among codes with integral
    action (Ki code > 0: without it the integrator's charge is never restored, so a P/PD guard
    cannot bring the loop to rest), ties keeping the older, as the tuner keeps its global
    best; the guard improves as the tune does. The incumbent guards the first experiment (the
    tuner's baseline). A guard that times out is dropped: until the next valid experiment
    each candidate guards its own experiment (it leads the loop down, then answers the step
    back up), and the first valid one (with Ki) becomes the guard again. On the chip: a guard
    register (codes, answer, valid) beside the tuner, loaded on a better valid answer with
    Ki > 0, cleared on a time-out.

Rest, not quiet, is what makes the window the replica experiment: the peak-held overshoot
sensor (full scale a quarter of the step) counts an overshoot of 0.5 % of the step caused by
an integrator charge not yet at rest as ~5 counts over the window, more than the spread between
the optimum and its neighbours. The 10 % disturbance band only says the loop is near the lowered
reference; ``band`` sets a narrower rest band for the guard (on the chip: a second pair of
comparator thresholds, or the window's resistor-string tap switched during the guard). See
``benchmarks/bench_live_tuning.py`` for what each choice costs and gives.

Validity: an experiment whose guard timed out did not start from rest, so its count is no
measurement of the candidate; with ``invalidate_timeouts`` (default) it answers the tuner
with the saturated fitness ``2**fitness_bits - 1`` (the worst), so it can neither become the
best nor beat the baseline.

Costs are recorded per experiment (:attr:`LiveLoopExperiment.records`) and in total
(:meth:`LiveLoopExperiment.summary`): plant seconds (guard + window ticks x tick seconds),
largest deviation of ``v_meas`` from the set point (every analog sample), guard lengths,
time-outs and stuck flags. :func:`tb.studies.live_confirmation.confirm` is the final
like-for-like check (start codes and winner re-measured back to back).

Simulation: the loop is stepped by :class:`~analog_models.scalar_loop.ScalarLoop`, a batch-1
scalar copy of :meth:`ClosedLoop.simulate <analog_models.closed_loop.ClosedLoop.simulate>` (the
same recursion, maps and clips, on Python floats; agrees with it to rounding, ~1e-15 V, tested),
~6x faster than the batched stepper at batch 1, for the linear and the stage-saturating PID
model alike; ``stepper="exact"`` runs ``ClosedLoop.simulate`` itself.
"""

import math
import numbers

import numpy as np

from analog_models.comparator import WindowComparator
from analog_models.delta_sigma import AbsErrorSensor, OvershootSensor
from analog_models.scalar_loop import ScalarLoop
from hdl.live_experiment import LiveExperimentModel, Phase
from tb.bridge.guard_lengths import CHANNEL_GUARD_SHIFTS

__all__ = ["LiveLoopExperiment", "GUARD_POLICIES", "CONFIRM_MODES", "STEPPERS", "DEFAULT_GUARD",
           "PLANT_GUARD_SCALE", "plant_guard"]

GUARD_POLICIES = ("best", "incumbent")
CONFIRM_MODES = ("chip", "pairs")
STEPPERS = ("scalar", "exact")
#: Default guard parameters, in ticks of the channel; ``guard_band`` as a fraction of the test
#: step. Chosen with ``benchmarks/bench_live_tuning.py --select`` on seeds 1..10 (motor, thermal,
#: gyro x reset / (15, 15, 15) / random starts): the configuration with the most tunes at
#: F/F_opt <= 1.10 and no worse install. The 10 % band with 16 quiet ticks (the protocol's own
#: numbers) ends guards far from rest (F/F_opt median 1.6-2.2 with the best-so-far guard, worse
#: installs); a 1 % band with 32 / 64 / 200 quiet ticks gave 14 / 23 / 32 % of the tunes within
#: 1.10 and none worse, at ~0.7x / 0.8x / 1x the plant time of the last. ``trip_ticks`` is not
#: tuned: the test step trips a healthy comparator on the first tick; 64 ticks of a stuck
#: comparator end the guard blind after max(guard_ticks, 64) ticks.
#: ``small_guard_scale`` (the guards before the two-step objective's small and stress
#: experiments; no effect without them): chosen among 1, 2, 4 on seeds 1..10 (reset starts,
#: ``small-late3-x2``) as the one that lost no plant: tunes at F/F_opt <= 1.10, motor /
#: thermal / gyro, 0.50 / 0.20 / 1.00 with 1, 0.90 / 0.60 / 1.00 with 2 (plant time x1.15-1.27),
#: 1.00 / 0.60 / 0.90 with 4 (x1.7-1.8).
DEFAULT_GUARD = {"guard_ticks": 200, "guard_timeout": 2000, "trip_ticks": 64, "guard_band": 0.01,
                 "small_guard_scale": 2}
#: Channel presets whose default guards are this many times longer, quiet ticks and time-out:
#: the core's ``channel_guard_shifts`` as factors (:mod:`tb.bridge.guard_lengths`, where the
#: thermal channel's 2 is explained and its figures are).
PLANT_GUARD_SCALE = {name: 1 << k for name, k in CHANNEL_GUARD_SHIFTS.items()}


def plant_guard(plant):
    """:data:`DEFAULT_GUARD` for channel preset (or ``tf:`` spec) ``plant``: quiet ticks and
    time-out times its :data:`PLANT_GUARD_SCALE` (1 for a plant not in it).

    >>> plant_guard("thermal")["guard_ticks"], plant_guard("motor")["guard_ticks"]
    (400, 200)
    """
    k = PLANT_GUARD_SCALE.get(plant, 1)
    return dict(DEFAULT_GUARD, guard_ticks=DEFAULT_GUARD["guard_ticks"] * k,
                guard_timeout=DEFAULT_GUARD["guard_timeout"] * k)


def _check_int(name, value, lo, hi, what=None):
    what = what or f"an integer in {lo}..{hi}"
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or \
            not lo <= value <= hi:
        raise ValueError(f"LiveLoopExperiment {name} must be {what}, not {value!r}")
    return int(value)


def _check_small_guard_scale(scale, guard_timeout):
    """``small_guard_scale``: a power of two 1..16 (the core's shift 0..4) whose time-out
    stays within the guard counter's 2**24."""
    if isinstance(scale, bool) or not isinstance(scale, numbers.Integral) \
            or scale not in (1, 2, 4, 8, 16):
        raise ValueError(f"LiveLoopExperiment small_guard_scale must be one of 1, 2, 4, 8, "
                         f"16, not {scale!r}")
    if guard_timeout * scale > 1 << 24:
        raise ValueError(f"LiveLoopExperiment guard_timeout x small_guard_scale must be at "
                         f"most {1 << 24}, not {guard_timeout * scale}")
    return int(scale)


def check_guard_parameters(guard_ticks, guard_timeout, trip_ticks, step_fraction):
    """Validated ``(guard_ticks, guard_timeout, trip_ticks, step_fraction)``.

    Raises
    ------
    ValueError
        One line naming the parameter and its allowed range, e.g.
        ``"LiveLoopExperiment guard_ticks must be an integer in 1..65535, not 0"``.
    """
    guard_ticks = _check_int("guard_ticks", guard_ticks, 1, 65535)
    guard_timeout = _check_int("guard_timeout", guard_timeout, guard_ticks, 1 << 24,
                               f"an integer in guard_ticks..{1 << 24} "
                               f"({guard_ticks}..{1 << 24})")
    trip_ticks = _check_int("trip_ticks", trip_ticks, 0, guard_timeout,
                            f"an integer in 0..guard_timeout (0..{guard_timeout})")
    if isinstance(step_fraction, bool) or not isinstance(step_fraction, numbers.Real) or \
            not math.isfinite(step_fraction) or not 0 < step_fraction <= 1:
        raise ValueError(f"LiveLoopExperiment step_fraction must be a number in (0, 1], "
                         f"not {step_fraction!r}")
    return guard_ticks, guard_timeout, trip_ticks, float(step_fraction)


class LiveLoopExperiment:
    """The chip's live experiment (guard, then measured window) on one live loop.

    Callable on a code triple -> int fitness (one experiment each call), so it can answer the
    tuner directly (:func:`tb.studies.tuner_runs.run_tuner`).

    Parameters
    ----------
    evaluator : tb.bridge.evaluation.Evaluator
        The channel, its loop, PID circuit, window, tick and fitness weights.
    guard_ticks, guard_timeout, trip_ticks : int
        As :class:`~hdl.live_experiment.LiveExperiment`, in ticks of the channel (defaults
        :data:`DEFAULT_GUARD`).
    step_fraction : float
        Test step as a fraction of the channel's replica step, in (0, 1]; the sensors' full
        scales follow it (so a linear loop gives the same counts for any step).
    guard_band : float, optional
        Half-width of the guard's window comparator as a fraction of the test step, in
        (0, 1) (default ``DEFAULT_GUARD["guard_band"]``), at least the comparator's
        hysteresis (so that it releases at all: it releases at ``band - hysteresis/2``).
    band : float, optional
        The half-width in volts instead (overrides ``guard_band``).
    guard_codes : {"best", "incumbent"}
        Which codes hold the loop during the guard (module docstring).
    incumbent : tuple of int, optional
        The channel's stored codes; default the codes of the first experiment (the tuner's
        baseline is the start codes).
    invalidate_timeouts : bool
        A timed-out experiment answers the saturated (worst) fitness.
    comparator : object, optional
        Replaces the window comparator (``run(v_meas, v_ref, dt, state=, return_state=)``
        and ``initial_state(shape, dt)``, as :class:`WindowComparator`), e.g. a faulty one.
    stepper : {"scalar", "exact"}
        ``"scalar"`` (default): the batch-1 scalar copy of the loop (module docstring), for
        the linear controller and for a ``"saturating"`` evaluator's circuit step alike
        (that one falls back to ``"exact"`` where the op-amps' slew binds, ``slew_rate x dt``
        under the rail span: no preset channel). ``"exact"``: ``ClosedLoop.simulate``.
    confirm : {"chip", "pairs"}
        How :func:`~tb.studies.live_confirmation.confirm` checks a result before it is
        installed. ``"chip"`` (default): as the core's
        :class:`~hdl.tune_confirmation.TuneConfirmation` does, the start codes then the
        result, each guarded as a tune experiment of those codes would be (the guard register,
        else the codes themselves), the register not loaded; install on a strict improvement
        with neither guard timed out. ``"pairs"`` (not in the RTL): the pair under
        the start's guard and again under the result's, with ``confirm_scale`` times longer
        guards; install only if the result wins both.
    confirm_scale : int
        The confirmation's guards: quiet ticks and time-out multiplier, 1..64 (default 4, the
        core's ``guard_ticks << 2``).
    small_guard_scale : {1, 2, 4, 8, 16}
        The guards before the two-step objective's small and stress experiments: quiet ticks
        and time-out multiplier (default ``DEFAULT_GUARD["small_guard_scale"]``; on the chip
        ``2 ** live_experiment["small_guard_shift"]`` of the core). Their windows count a
        fraction of the large step, so the large guard's residual is a larger share of what
        they measure. Inside a confirmation every guard is the confirmation's
        (``confirm_scale``).

    Attributes
    ----------
    records : list of dict
        Per experiment: ``codes``, ``guard_codes``, ``fitness`` (the answer), ``count`` (the
        accumulator's count, before invalidation), ``valid``, ``guard_ticks``, ``timed_out``,
        ``stuck``, ``max_deviation`` (V, largest ``|v_meas - v_final|``), ``start_error`` (V,
        ``v_meas - (v_final - delta)`` when the window opened), ``plant_s``.
    delta : float
        The test step (V).
    """

    def __init__(self, evaluator, *, guard_ticks=DEFAULT_GUARD["guard_ticks"],
                 guard_timeout=DEFAULT_GUARD["guard_timeout"],
                 trip_ticks=DEFAULT_GUARD["trip_ticks"], step_fraction=1.0, guard_band=None,
                 band=None, guard_codes="best", incumbent=None, invalidate_timeouts=True,
                 comparator=None, stepper="scalar", confirm="chip", confirm_scale=4,
                 small_guard_scale=DEFAULT_GUARD["small_guard_scale"]):
        self.guard_ticks, self.guard_timeout, self.trip_ticks, self.step_fraction = \
            check_guard_parameters(guard_ticks, guard_timeout, trip_ticks, step_fraction)
        self.small_guard_scale = _check_small_guard_scale(small_guard_scale,
                                                          self.guard_timeout)
        if guard_codes not in GUARD_POLICIES:
            raise ValueError(f"LiveLoopExperiment guard_codes must be one of "
                             f"{', '.join(GUARD_POLICIES)}, not {guard_codes!r}")
        if stepper not in STEPPERS:
            raise ValueError(f"LiveLoopExperiment stepper must be 'scalar' or 'exact', "
                             f"not {stepper!r}")
        self.ev = ev = evaluator
        ch = ev.channel
        self.loop = ev.loop
        self.protocol = LiveExperimentModel(
            self.guard_ticks, self.guard_timeout, self.trip_ticks, ev.fitness_bits,
            small_shift=self.small_guard_scale.bit_length() - 1)
        full = ch.v_final - ch.v_initial
        self.v_set = float(ch.v_final)
        self.delta = full * self.step_fraction
        #: the two-step objective's small step (V), or None: ``small_step`` x delta, taken
        #: from the same guard as the large one (module docstring)
        self.small_delta = None if ev.small_step is None else self.delta * ev.small_step
        self.direction = 1.0 if self.delta >= 0 else -1.0
        if band is None:
            gb = DEFAULT_GUARD["guard_band"] if guard_band is None else guard_band
            if isinstance(gb, bool) or not isinstance(gb, numbers.Real) or not 0 < gb < 1:
                raise ValueError(f"LiveLoopExperiment guard_band must be a number in (0, 1), "
                                 f"not {gb!r}")
            band = max(gb * abs(self.delta), WindowComparator(1.0).hysteresis)
        self.band = band
        self.comparator = WindowComparator(band) if comparator is None else comparator
        if comparator is None and not abs(self.delta) > self.band + \
                self.comparator.hysteresis / 2:
            raise ValueError(f"LiveLoopExperiment test step {abs(self.delta):.4g} V "
                             f"(step_fraction {self.step_fraction:g}) must exceed the "
                             f"comparator band {self.band:.4g} V + hysteresis/2, or a "
                             f"healthy comparator never trips on it")
        if self.step_fraction == 1.0:
            self.err_sensor, self.ovs_sensor = ev.err_sensor, ev.ovs_sensor
        else:
            self.err_sensor = AbsErrorSensor(full_scale=abs(self.delta))
            self.ovs_sensor = OvershootSensor(full_scale=abs(self.delta) / 4)
        if confirm not in CONFIRM_MODES:
            raise ValueError(f"LiveLoopExperiment confirm must be one of "
                             f"{', '.join(CONFIRM_MODES)}, not {confirm!r}")
        self.confirm_mode = confirm
        self.confirm_scale = _check_int("confirm_scale", confirm_scale, 1, 64)
        self.guard_policy = guard_codes
        self.invalidate_timeouts = bool(invalidate_timeouts)
        if stepper == "scalar" and getattr(ev, "controller", None) == "saturating":
            lo, hi = ev.circuit.rails
            if ev.circuit.opamp.slew_rate * ev.loop.dt < hi - lo:
                # the op-amps' slew makes their outputs states the scalar step does not carry
                stepper = "exact"
        self.stepper = stepper
        self.d, self.w = ev.decimation, ev.window_ticks
        self.tick_seconds = ev.tick_seconds
        self.worst = (1 << ev.fitness_bits) - 1
        self._loops = {}
        self.records = []
        self.best = None             # (answer, codes): the guard of policy "best", or None
        self.incumbent = None
        self.X = self.Xc = None
        if incumbent is not None:
            self.incumbent = tuple(int(c) for c in incumbent)
            self.rest_at(self.v_set, self.incumbent)

    # -- the loop ----------------------------------------------------------------------------

    def _loop_of(self, codes, stressed=False):
        key = (codes, stressed)
        if key not in self._loops:
            ev = self.ev.stress if stressed else self.ev
            ctrl = ev.controllers(np.array([codes]))
            self._loops[key] = (ctrl, self.stepper == "scalar" and ScalarLoop(self.loop, ctrl))
        return self._loops[key]

    def rest_at(self, v, codes):
        """Put the loop at rest at ``v_meas = v`` held by ``codes`` (plant at its equilibrium,
        integrator charged to hold it, derivative capacitor discharged, comparator low)."""
        codes = tuple(int(c) for c in codes)
        op = self.loop.plant.operating_point(output=v)
        md = self.loop.model
        self.X = list(md.lift(np.asarray(op.x, float), float(np.asarray(op.p).reshape(-1)[0])))
        u0 = self.loop.actuator_inverse(op.actuator)
        self.Xc = list(self._loop_of(codes)[0].equilibrium_state(u0)[0])
        self.comp_state = self.comparator.initial_state((1,), self.tick_seconds)

    def _run(self, codes, ref, ticks, stressed=False):
        """Advance ``ticks`` ticks with ``codes`` at reference ``ref``: (v_meas, e) samples
        (``stressed``: with the stress experiment's input gain)."""
        n = ticks * self.d
        ctrl, scalar = self._loop_of(codes, stressed)
        if self.stepper == "scalar":
            v, e, _, self.X, self.Xc = scalar.run(self.X, self.Xc, ref, n)
        else:
            # ClosedLoop.simulate restarts a dead-time line from its last input (exact for
            # the presets, which have none); the scalar stepper carries the whole line
            md = self.loop.model
            X = np.asarray(self.X)
            res = self.loop.simulate(ctrl, ref, n, x0=X[None, :md.n_plant],
                                     p_prev=np.array([X[md.n_plant] if md.n_states >
                                                      md.n_plant else 0.0]),
                                     controller_state=np.asarray(self.Xc)[None, :],
                                     store=("v_meas", "e"))
            v, e = res.v_meas[0], res.e[0]
            self.X, self.Xc = list(res.x_final[0]), list(res.xc_final[0])
        return v, e

    def _compare(self, v_ticks, ref):
        bits, self.comp_state = self.comparator.run(
            v_ticks[None, :], np.full((1, v_ticks.size), ref), self.tick_seconds,
            state=self.comp_state, return_state=True)
        return np.asarray(bits, dtype=np.uint8).reshape(-1)

    # -- one experiment ------------------------------------------------------------------------

    def guard_codes_for(self, codes):
        """The codes that will hold the guard of an experiment for ``codes``."""
        if self.incumbent is None or self.guard_policy == "incumbent":
            return codes if self.incumbent is None else self.incumbent
        if self.guard_policy == "best" and self.best is not None:
            return self.best[1]
        return self.incumbent if not self.records else codes

    def _guard(self, codes, small=False):
        """The guard phase: ``(ticks, timed_out, stuck, largest deviation)``; ``small``: a
        small step's guard (the protocol's ``small_shift``: ``small_guard_scale`` times the
        quiet ticks and time-out).

        The loop is simulated in runs that end at the earliest tick at which the guard could
        end (a quiet run of ``guard_ticks`` after the last trip, the stuck verdict, or the
        time-out), so no run goes past the end of the guard."""
        p = self.protocol
        p.step(start=1, small=int(small))
        ref = self.v_set - self.delta
        k = p.small_shift if small else 0
        g, trip, tmo, d = p.guard_ticks << k, p.trip_ticks, p.guard_timeout << k, self.d
        n = quiet = 0
        tripped = stuck = False
        dev = 0.0
        while p.phase is Phase.GUARD:
            end = n + g - quiet
            if trip and not tripped and not stuck:
                end = min(n + 1 + g, max(end, trip))
            end = min(max(end, n + 1), tmo)
            v, _ = self._run(codes, ref, end - n)
            dev = max(dev, float(np.max(np.abs(v - self.v_set))))
            for b in self._compare(v[d - 1::d], ref):
                p.step(sample=1, out_of_band=int(b))
                n += 1
                tripped = tripped or bool(b)
                quiet = 0 if b else min(quiet + 1, g)
                stuck = stuck or bool(p.stuck)
                if p.phase is not Phase.GUARD and n != end:
                    raise AssertionError("the guard ended before its predicted tick")
        return n, bool(p.timed_out), bool(p.stuck), dev

    def _measure(self, codes, rise, stressed=False):
        """The measured window after the reference rises by ``rise`` from the guard's
        (the test step, or the small step): ``(count, largest deviation, start error)``. The
        sensors' full scales are the (large) test step's in every experiment of the two-step
        objective, as in the replica experiment; ``stressed``: the stress experiment's."""
        ev, d, w = self.ev, self.d, self.w
        base = self.v_set - self.delta
        ref = base + rise
        v, e = self._run(codes, ref, w, stressed)
        start_error = float(v[0]) - base
        vm, ee = v[d - 1:d * w:d][None, :], e[d - 1:d * w:d][None, :]
        eb = self.err_sensor.run(ee)
        ob = self.ovs_sensor.run(vm, np.full_like(vm, ref), np.array([self.direction]))
        self._compare(vm[0], ref)
        count = int(ev.fitness_of_bits(eb[0], ob[0]))
        self.protocol.step(acc_valid=1, acc_fitness=count)
        return count, float(np.max(np.abs(v - self.v_set))), start_error

    def experiment(self, codes, guard_codes=None):
        """One evaluation of ``codes``: one experiment, or with the two-step objective
        (``evaluator.small_step``) two back to back under the same guard codes and the same
        guard, then the rise by the test step, then by the small step (module docstring),
        and with a stress experiment a third, the small step at the stressed gain; answered
        with the saturated sum (a time-out in any: the worst);
        returns its record (also appended to :attr:`records`). ``guard_codes`` overrides the
        policy's (and leaves the guard alone)."""
        codes = tuple(int(c) for c in codes)
        if self.incumbent is None:
            self.incumbent = codes
            self.rest_at(self.v_set, codes)
        gc = self.guard_codes_for(codes) if guard_codes is None else \
            tuple(int(c) for c in guard_codes)
        parts = []
        rises = [(self.delta, False), (self.small_delta, False)]
        if self.ev.stress is not None:
            rises.append((self.small_delta, True))
        for i, (rise, stressed) in enumerate(rises):
            if rise is None:
                continue
            n, timed_out, stuck, dev_g = self._guard(gc, small=i > 0)
            count, dev_m, start_error = self._measure(codes, rise, stressed)
            parts.append({"guard_ticks": n, "timed_out": timed_out, "stuck": stuck,
                          "count": count, "max_deviation": max(dev_g, dev_m),
                          "start_error": start_error})
        count = min(sum(p["count"] for p in parts), self.worst)
        timed_out = any(p["timed_out"] for p in parts)
        n = sum(p["guard_ticks"] for p in parts)
        valid = not timed_out
        fit = count if valid or not self.invalidate_timeouts else self.worst
        if guard_codes is None:
            if timed_out:
                self.best = None        # a guard that does not settle is no guard
            # a guard must integrate: without Ki the integrator's charge is never restored
            elif codes[1] > 0 and (self.best is None or fit < self.best[0]):
                self.best = (fit, codes)
        rec = {"codes": codes, "guard_codes": gc, "fitness": fit, "count": count,
               "valid": valid, "guard_ticks": n, "timed_out": timed_out,
               "stuck": any(p["stuck"] for p in parts),
               "max_deviation": max(p["max_deviation"] for p in parts),
               "start_error": parts[0]["start_error"],
               "plant_s": (n + self.w * len(parts)) * self.tick_seconds,
               "experiments": len(parts)}
        if len(parts) > 1:
            rec["parts"] = parts
        self.records.append(rec)
        return rec

    def __call__(self, codes):
        return self.experiment(codes)["fitness"]

    # -- totals --------------------------------------------------------------------------------

    def summary(self, records=None):
        """Totals over ``records`` (default all): ``experiments``, ``plant_time_s``,
        ``max_deviation_v``, ``max_deviation_rel`` (of the channel's step), ``guard_ticks``
        {total, median, max}, ``timeouts``, ``stuck``, ``invalid``."""
        recs = self.records if records is None else records
        ticks = [r["guard_ticks"] for r in recs]
        step = abs(self.ev.channel.v_final - self.ev.channel.v_initial)
        dev = max((r["max_deviation"] for r in recs), default=0.0)
        return {
            "experiments": sum(r.get("experiments", 1) for r in recs),
            "plant_time_s": sum(r["plant_s"] for r in recs),
            "max_deviation_v": dev, "max_deviation_rel": dev / step,
            "guard_ticks": {"total": int(sum(ticks)),
                            "median": float(np.median(ticks)) if ticks else 0.0,
                            "max": max(ticks, default=0)},
            "timeouts": sum(r["timed_out"] for r in recs),
            "stuck": sum(r["stuck"] for r in recs),
            "invalid": sum(not r["valid"] for r in recs),
        }

    def parameters(self):
        """The experiment's parameters, for the record."""
        return {"guard_ticks": self.guard_ticks, "guard_timeout": self.guard_timeout,
                "trip_ticks": self.trip_ticks, "step_fraction": self.step_fraction,
                "test_step_v": self.delta, "band_v": float(self.band),
                "guard_band": float(self.band) / abs(self.delta),
                "guard_codes": self.guard_policy, "confirm": self.confirm_mode,
                "confirm_scale": self.confirm_scale,
                "small_guard_scale": self.small_guard_scale,
                "invalidate_timeouts": self.invalidate_timeouts}
