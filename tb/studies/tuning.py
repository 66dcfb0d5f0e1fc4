"""Tune one plant with the chip's PSO tuner: plants, fitness modes, engines, the result record.

This is the logic behind ``swarmpid tune`` (:mod:`tb.app.commands.tune`); the sweep
(:mod:`tb.studies.sweep`) and the benchmarks use it too.

Plants
------
``motor``, ``thermal``, ``gyro``
    The channel presets of :mod:`analog_models.channels` (``--kp-max`` etc. replace their
    gain ranges, ``--window`` their step-experiment length at the same sample period).
``tf:NUM;DEN[;delay=SECONDS]``
    A python-control transfer function, coefficients comma-separated in descending powers of
    ``s`` (e.g. ``tf:0.01;0.005,0.06,0.1001``, the classic DC-motor speed model), with an
    optional input dead time. :func:`tf_channel` makes a channel of it with these documented
    default rules:

    * **signals**: the plant's input is the chip's control voltage ``u`` itself (an identity
      actuator limited to the PID's +-2.5 V rails) and its output is the measured voltage, so
      the gains are in the plant's own units (``Kp`` = input per output unit);
    * **step experiment**: from the plant at rest (output 0) to ``0.4 * 2.5 V * |K_dc|``
      (holding the new set point needs 40 % of the rail, the rest is headroom for the
      transient); for a plant with one integrator (velocity gain ``K_v``) to
      ``0.4 * 2.5 V * K_v * T_sum`` (the distance covered in ``T_sum`` at 40 % of the rail),
      else to 1.0;
    * **time base**: window ``W = 4 T_sum`` with ``T_sum`` the sum of the plant's time
      constants ``1/|Re p|`` (poles at the origin skipped) plus the dead time (the presets'
      windows are 3.1-4 ``T_sum``); 1 s when there is none; ``--window`` overrides it.
      Sample period ``dt = W / 2000`` (the loop is simulated exactly between samples);
    * **gain ranges**: without ``--kp-max/--ki-max/--kd-max``, the top codes of Kp and Kd are
      twice the Ziegler-Nichols gains of the plant (ultimate-gain rule where the linear plant
      has a finite ultimate gain, else the reaction-curve rule; :mod:`tb.studies.baselines`), so the
      ZN point sits mid-range with room on both sides; the top Ki is ``Kp_max / T_sum`` (an
      integral time of the sum of time constants, as in Kuhn's T-sum rule: ZN's ``Ti = 2 L``
      is far too short for lag-dominant plants and put the optimum at Ki code 0-1 on the
      plants tried). A plant without dead time and without a finite ultimate gain (first
      order, or a biproper one) has no ZN estimate: twice Kuhn's "fast" T-sum rule is used,
      ``Kp_max = 4 / |K_dc|``, ``Ki_max = Kp_max / T_sum``, ``Kd_max = 0.78 T_sum / |K_dc|``.
      Any ``--k*-max`` given replaces its rule value. An open-loop unstable plant needs all
      three options.

Fitness modes
-------------
``replica`` (default)
    :class:`tb.bridge.evaluation.Evaluator`: every candidate runs the same step experiment from the
    same state; up to 6 bits the whole ``2**(3B)`` table is computed once in batches and the
    tuner reads it (so ``--exhaustive`` costs nothing more); above, the fitness is simulated
    on demand in aligned 8x8x8 blocks (:class:`BlockFitness`) unless ``--exhaustive`` asks
    for the full table.
``online``
    :class:`OnlineEvaluator`: the candidates are applied to one live loop one after another,
    each starting from the state (plant, PID capacitor voltages, delta-sigma integrators) the
    previous one left. Each evaluation is one period of a square-wave reference (a step up to
    ``v_final`` for one window, then back to ``v_initial`` for another): a live loop held at a
    constant set point shows no error once settled, and every candidate would look the same.
    The fitness then depends on the order of the candidates (it is not the replica fitness, and
    about twice as large: two steps); ``--exhaustive`` reports the replica optimum and the
    replica fitness of the online result. Each evaluation is two windows of the loop simulated
    sample by sample for one candidate (~0.05-0.1 s): a tune with the proposed fast preset
    (~340 evaluations) takes ~15 s (gyro) to ~35 s (motor, thermal).

Engines
-------
``model``: :class:`hdl.pso_tuner.PsoTunerModel` (bit-exact reference model, fast).
``rtl``: the :class:`hdl.pso_tuner.PsoTuner` component in Amaranth's simulator, each
``eval_start`` answered one cycle later from the same fitness (:func:`run_rtl`).
"""

from dataclasses import replace
import math
import sys
import time

import numpy as np

from analog_models.channels import GainRanges
from analog_models.closed_loop import LinearActuator, V_MID
from hdl.exhaustive_search import exhaustive_search
from hdl.pso_tuner import PSO_PRESETS, PsoResult, PsoTuner, PsoTunerModel, preset_for_bits
from tb.bridge.evaluation import CHANNEL_NAMES, Evaluator, channel_preset

__all__ = ["parse_plant", "tf_channel", "make_evaluator", "OnlineEvaluator", "run_rtl",
           "run_tuner", "tune", "Progress", "result_text", "json_safe", "DEFAULT_INIT",
           "MODES", "ENGINES", "BlockFitness"]

MODES = ("replica", "online")
ENGINES = ("model", "rtl")
#: The channel's codes before the first tune: the gain registers' reset value.
DEFAULT_INIT = (0, 0, 0)
#: Samples per step experiment of a ``tf:`` plant.
TF_STEPS = 2000
#: Accumulator window in ticks (the Evaluator's default).
WINDOW_TICKS = 250
#: Largest bit count whose full fitness table ``tune`` computes without --exhaustive.
TABLE_MAX_BITS = 6


# --------------------------------------------------------------------------- progress
class Progress:
    """Progress lines on a stream (stderr): ``\\r``-updated on a terminal, else one line per
    ~10 % (so logs stay short). ``Progress(None)`` is silent."""

    def __init__(self, stream=sys.stderr, label=""):
        self.stream = stream
        self.label = label
        self._tty = bool(stream is not None and getattr(stream, "isatty", lambda: False)())
        self._last = -1
        self._t0 = time.perf_counter()

    def reset(self):
        """Start a new count (a new phase of work)."""
        self._end_line()
        self._last = -1
        self._t0 = time.perf_counter()

    def note(self, text):
        if self.stream is not None:
            self._end_line()
            print(f"{self.label}{text}", file=self.stream, flush=True)

    def update(self, done, total, extra=""):
        if self.stream is None or total <= 0:
            return
        frac = min(done / total, 1.0)
        if self._tty:
            bar = "#" * int(30 * frac)
            self.stream.write(f"\r{self.label}[{bar:<30}] {done}/{total} {extra}   ")
            self.stream.flush()
            self._last = 1
            if done >= total:
                self._end_line()
        else:
            tenth = int(10 * frac)
            if tenth > self._last:
                self._last = tenth
                dt = time.perf_counter() - self._t0
                print(f"{self.label}{done}/{total} {extra} ({dt:.1f} s)", file=self.stream,
                      flush=True)

    def _end_line(self):
        if self._tty and self._last >= 0:
            self.stream.write("\n")
            self.stream.flush()
            self._last = -1


# --------------------------------------------------------------------------- plants
def _parse_coeffs(text, what, spec):
    parts = [p.strip() for p in text.split(",")]
    try:
        vals = [float(p) for p in parts]
    except ValueError:
        raise ValueError(f"malformed plant {spec!r}: {what} must be comma-separated numbers, "
                         f"not {text!r}") from None
    if not vals or not all(math.isfinite(v) for v in vals):
        raise ValueError(f"malformed plant {spec!r}: {what} must be finite numbers, "
                         f"not {text!r}")
    return vals


def parse_tf(spec):
    """``'tf:NUM;DEN[;delay=S]'`` -> ``(num, den, delay)`` (lists of float, float).

    Raises
    ------
    ValueError
        With a one-line message naming what is wrong.
    """
    body = spec[3:]
    fields = [f.strip() for f in body.split(";")]
    if len(fields) < 2 or len(fields) > 3:
        raise ValueError(f"malformed plant {spec!r}: expected tf:NUM;DEN[;delay=SECONDS]")
    num = _parse_coeffs(fields[0], "NUM", spec)
    den = _parse_coeffs(fields[1], "DEN", spec)
    delay = 0.0
    if len(fields) == 3:
        key, sep, val = fields[2].partition("=")
        if key.strip() != "delay" or not sep:
            raise ValueError(f"malformed plant {spec!r}: the third field must be "
                             f"delay=SECONDS, not {fields[2]!r}")
        try:
            delay = float(val)
        except ValueError:
            raise ValueError(f"malformed plant {spec!r}: delay must be a number of seconds, "
                             f"not {val.strip()!r}") from None
        if not (math.isfinite(delay) and delay >= 0):
            raise ValueError(f"malformed plant {spec!r}: delay must be >= 0 s, not {val!r}")
    while len(den) > 1 and den[0] == 0:
        den = den[1:]
    while len(num) > 1 and num[0] == 0:
        num = num[1:]
    if all(d == 0 for d in den):
        raise ValueError(f"malformed plant {spec!r}: the denominator is zero")
    if all(n == 0 for n in num):
        raise ValueError(f"malformed plant {spec!r}: the numerator is zero")
    if len(num) > len(den):
        raise ValueError(f"malformed plant {spec!r}: improper transfer function (numerator "
                         f"degree {len(num) - 1} > denominator degree {len(den) - 1})")
    if len(den) == 1:
        raise ValueError(f"malformed plant {spec!r}: a static gain has no dynamics to tune; "
                         f"give a denominator of degree >= 1")
    return num, den, delay


def _time_sum(poles, delay):
    tcs = [1.0 / abs(p.real) for p in poles if abs(p.real) > 1e-9 * max(1.0, abs(p))]
    return sum(tcs) + delay


def tf_channel(num, den, delay=0.0, *, window=None, ranges=None, name=None):
    """A :class:`~analog_models.channels.Channel` for a transfer-function plant (rules in the
    module docstring). ``ranges`` is a (kp_max, ki_max, kd_max) triple with None for the rule
    value; the returned channel's :attr:`notes` says which rule set what."""
    import control
    from analog_models.channels import Channel
    from analog_models.lti_plant import LtiPlant
    sys_tf = control.tf(num, den)
    plant = LtiPlant(sys_tf, dead_time=delay)
    lm = plant.linear_model()
    poles = lm.poles()
    stable = bool(np.all(poles.real < -1e-12))
    k_dc = lm.dc_gain()
    if stable and k_dc < 0:
        raise ValueError(f"plant {name or 'tf'} has a negative DC gain ({k_dc:.4g}): the chip's "
                         f"gains are >= 0, negate NUM")
    if math.isfinite(k_dc) and k_dc == 0:
        raise ValueError(f"plant {name or 'tf'} has a zero at s = 0: it cannot hold a step")
    finite = math.isfinite(k_dc) and abs(k_dc) < 1e12
    t_sum = _time_sum(poles, delay)
    step_rule = "0.4 x 2.5 V x |K_dc|"
    if finite:
        step = 0.4 * V_MID * abs(k_dc)
    else:
        # one integrator: the distance covered in T_sum at 40 % of the rail
        den_r = list(den)
        k_vel = None
        if den_r[-1] == 0 and len(den_r) > 1 and den_r[-2] != 0:
            k_vel = num[-1] / den_r[-2]
        if k_vel is not None and k_vel > 0 and t_sum > 0:
            step = 0.4 * V_MID * k_vel * t_sum
            step_rule = "0.4 x 2.5 V x K_v x T_sum (integrating)"
        else:
            step, step_rule = 1.0, "unit step"
    if not (step > 0 and math.isfinite(step)):
        step, step_rule = 1.0, "unit step"
    window_rule = "given" if window is not None else ("4 T_sum" if t_sum > 0 else "default")
    if window is None:
        window = 4.0 * t_sum if t_sum > 0 else 1.0
    dt = window / TF_STEPS
    notes = [f"step 0 -> {step:.4g} ({step_rule})",
             f"window {window:.4g} s ({window_rule}), "
             f"dt {dt:.4g} s"]
    # a placeholder range to build the channel the ZN rule is computed on
    placeholder = GainRanges(1.0, 1.0, 1.0)
    ch = Channel(name=name or "tf", plant=plant,
                 actuator=LinearActuator(1.0, 0.0, -V_MID, V_MID), dt=dt, n_steps=TF_STEPS,
                 v_initial=0.0, v_final=float(step), ranges=placeholder)
    given = [None, None, None] if ranges is None else list(ranges)
    if any(g is None for g in given):
        if np.any(poles.real > 1e-9):
            raise ValueError(f"plant {name or 'tf'} is open-loop unstable: no default gain "
                             f"ranges; give --kp-max, --ki-max and --kd-max")
        t_i = t_sum if t_sum > 0 else window / 4.0
        zn, how = _zn_estimate(ch)
        if zn is not None:
            rule = [2.0 * zn[0], 2.0 * zn[0] / t_i, 2.0 * zn[2]]
            what = f"2 x ZN ({how}), Ki = Kp/T_sum"
        elif finite:
            # no dead time and no ultimate gain (e.g. first order): 2 x Kuhn's fast T-sum rule
            kp = 2.0 * 2.0 / abs(k_dc)
            rule = [kp, kp / t_i, 2.0 * (2.0 / abs(k_dc)) * 0.194 * t_i]
            what = f"2 x Kuhn's fast T-sum rule ({how} for ZN)"
        else:
            raise ValueError(f"plant {name or 'tf'}: no rule for the default gain ranges "
                             f"({how}); give --kp-max, --ki-max and --kd-max")
        notes.append(f"gain ranges: {what}: kp {rule[0]:.4g}, ki {rule[1]:.4g}, "
                     f"kd {rule[2]:.4g}" + (" (some given)" if any(g is not None for g in given)
                                            else ""))
        given = [r if g is None else g for g, r in zip(given, rule)]
    top = 15
    ch = replace(ch, ranges=GainRanges(given[0] / top, given[1] / top, given[2] / top),
                 notes="; ".join(notes))
    return ch


def _zn_estimate(channel):
    """ZN PID gains of a channel: ultimate-gain rule if available, else reaction curve."""
    from tb.studies.baselines import loop_plant, reaction_curve, ultimate_gain, zn_step_rule, \
        zn_ultimate_rule
    try:
        res = ultimate_gain(loop_plant(channel))
    except (ValueError, np.linalg.LinAlgError):
        res = None
    if res is not None:
        return zn_ultimate_rule(*res), "ultimate gain"
    try:
        rc = reaction_curve(channel)
        if rc["L"] > 0 and rc["R"] > 0:
            return zn_step_rule(rc["R"], rc["L"]), "reaction curve"
        why = "no apparent dead time"
    except (ValueError, np.linalg.LinAlgError) as exc:
        why = str(exc)
    return None, why


def _positive_opt(name, value):
    if value is None:
        return None
    if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
        raise ValueError(f"--{name} must be a positive number, not {value!r}")
    return float(value)


def parse_plant(spec, *, kp_max=None, ki_max=None, kd_max=None, window=None):
    """The :class:`Channel` for a plant spec (see the module docstring).

    Parameters
    ----------
    spec : str
        ``motor``, ``thermal``, ``gyro`` or ``tf:NUM;DEN[;delay=SECONDS]``.
    kp_max, ki_max, kd_max : float, optional
        Gain at the top code (V/V, 1/s, s); replace the preset's or the rule's.
    window : float, optional
        Step-experiment length (s).

    Raises
    ------
    ValueError
        Unknown plant, malformed ``tf:``, bad option values (one-line messages).
    """
    kp_max, ki_max, kd_max = (_positive_opt(n, v) for n, v in
                              (("kp-max", kp_max), ("ki-max", ki_max), ("kd-max", kd_max)))
    window = _positive_opt("window", window)
    if not isinstance(spec, str) or not spec:
        raise ValueError(f"unknown plant {spec!r}: choose one of {', '.join(CHANNEL_NAMES)} "
                         f"or tf:NUM;DEN[;delay=SECONDS]")
    if spec.startswith("tf:"):
        num, den, delay = parse_tf(spec)
        return tf_channel(num, den, delay, window=window, ranges=(kp_max, ki_max, kd_max),
                          name=spec)
    if spec not in CHANNEL_NAMES:
        raise ValueError(f"unknown plant {spec!r}: choose one of {', '.join(CHANNEL_NAMES)} "
                         f"or tf:NUM;DEN[;delay=SECONDS]")
    ch = channel_preset(spec)
    if any(v is not None for v in (kp_max, ki_max, kd_max)):
        top = ch.ranges.max_code
        r = ch.ranges
        ch = replace(ch, ranges=GainRanges(
            r.kp if kp_max is None else kp_max / top, r.ki if ki_max is None else ki_max / top,
            r.kd if kd_max is None else kd_max / top, bits=r.bits))
    if window is not None:
        n = int(round(window / ch.dt))
        if n < 10:
            raise ValueError(f"--window must be at least 10 samples ({10 * ch.dt:g} s) for "
                             f"{spec}, not {window:g}")
        ch = replace(ch, n_steps=n)
    return ch


def make_evaluator(spec, *, gain_bits=4, kp_max=None, ki_max=None, kd_max=None, window=None,
                   scenario=None, controller="circuit"):
    """:class:`Evaluator` for a plant spec (see :func:`parse_plant`)."""
    if isinstance(gain_bits, bool) or not isinstance(gain_bits, int) or \
            not 2 <= gain_bits <= 8:
        raise ValueError(f"gain bits must be an integer in 2..8, not {gain_bits!r}")
    ch = parse_plant(spec, kp_max=kp_max, ki_max=ki_max, kd_max=kd_max, window=window)
    if scenario is not None and isinstance(scenario, str) and scenario not in ch.scenarios:
        known = ", ".join(sorted(ch.scenarios)) or "none"
        raise ValueError(f"unknown scenario {scenario!r} for {ch.name}: known {known}")
    return Evaluator(ch, gain_bits=gain_bits, window_ticks=min(WINDOW_TICKS, ch.n_steps),
                     scenario=scenario, controller=controller)


# --------------------------------------------------------------------------- online mode
class OnlineEvaluator:
    """Online fitness: candidates applied to one live loop one after another.

    One evaluation is one period of a square-wave reference on the live loop: the reference
    steps to ``v_final`` for ``n_steps`` samples (the channel's window), then back to
    ``v_initial`` for another ``n_steps``, with the candidate's codes switched in at the start.
    Every candidate thus sees the same set-point pattern (up and down), but starts from the
    state the previous candidate left: plant state, the PID circuit's capacitor voltages and the
    delta-sigma integrators carry over (the first candidate starts like the replica experiment,
    at rest at ``v_initial``). The fitness is the accumulator's count over both half-periods
    (``2 * window_ticks`` ticks); the overshoot sensor's peak hold is reset at each reference
    step and its direction follows the step. (A constant set point would not do: once the loop
    has settled every candidate shows no error and looks the same.)

    Dead time: the plant's delay line is refilled with the last input at each reference step
    (the loop simulator takes a continuous state); exact for plants without dead time, like
    the three presets.

    Attributes
    ----------
    windows : int
        Evaluations run so far.
    trace : list of dict
        Per evaluation: ``codes``, ``fitness``, ``v_start`` (v_meas when the candidate was
        switched in), ``v_end``.
    """

    def __init__(self, evaluator):
        self.ev = evaluator
        ch = evaluator.channel
        self.loop = evaluator.loop
        op = ch.plant.operating_point(output=ch.v_initial)
        self.x = op.x
        self.p_prev = op.p
        self._u0 = self.loop.actuator_inverse(op.actuator)
        self.xc = None
        self.err_state = None
        self.ovs_state = None
        self.windows = 0
        self.trace = []
        act = ch.actuator
        self._act = act.apply if hasattr(act, "apply") else act.averaged

    def _half(self, ctrl, ref, start):
        from analog_models.delta_sigma import OvershootState
        ev, ch = self.ev, self.ev.channel
        direction = 1.0 if ref >= start else -1.0
        res = self.loop.simulate(ctrl, ref, ch.n_steps, x0=self.x[None, :],
                                 p_prev=np.array([self.p_prev]), controller_state=self.xc,
                                 store=("v_meas", "e", "u"))
        d, w = ev.decimation, ev.window_ticks
        vm = res.v_meas[:, d - 1:d * w:d]
        ee = res.e[:, d - 1:d * w:d]
        err_bits, self.err_state = ev.err_sensor.run(ee, state=self.err_state,
                                                     return_state=True)
        ost = None if self.ovs_state is None else OvershootState(
            np.zeros_like(self.ovs_state.held), self.ovs_state.modulator)
        ovs_bits, self.ovs_state = ev.ovs_sensor.run(vm, np.full_like(vm, ref),
                                                     np.array([direction]), state=ost,
                                                     return_state=True)
        self.x = res.x_final[0, :self.loop.model.n_plant].copy()
        self.p_prev = float(self.ev.channel.plant.input_map(self._act(res.u[:, -1]))[0])
        self.xc = res.xc_final.copy()
        return int(err_bits.sum()), int(ovs_bits.sum()), res

    def __call__(self, codes):
        from hdl.fitness_accumulator import window_fitness
        ev, ch = self.ev, self.ev.channel
        codes = tuple(int(c) for c in codes)
        ctrl = ev.controllers(np.array([codes]))
        if self.xc is None:
            self.xc = ctrl.equilibrium_state(self._u0)
        e1, o1, r1 = self._half(ctrl, ch.v_final, ch.v_initial)
        e2, o2, r2 = self._half(ctrl, ch.v_initial, ch.v_final)
        fit = int(window_fitness(e1 + e2, o1 + o2, beta_shift=ev.beta_shift,
                                 alpha_shift=ev.alpha_shift, fitness_bits=ev.fitness_bits))
        self.trace.append({"codes": codes, "fitness": fit, "v_start": float(r1.v_meas[0, 0]),
                           "v_end": float(r2.v_meas[0, -1])})
        self.windows += 1
        return fit


class BlockFitness:
    """Replica fitness simulated on demand in aligned 8x8x8 blocks of codes and cached (one
    batch of 512 codes costs about as much as one code): for bit counts whose full table is
    too large (7 bits: 2.1 M codes)."""

    BLOCK = 8

    def __init__(self, evaluator):
        self.ev = evaluator
        self.cache = {}

    def __call__(self, codes):
        bs = self.BLOCK
        key = tuple(int(c) // bs for c in codes)
        if key not in self.cache:
            n = 1 << self.ev.gain_bits
            axes = [np.arange(k * bs, min((k + 1) * bs, n)) for k in key]
            block = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
            self.cache[key] = self.ev.fitness(block).reshape(tuple(len(a) for a in axes))
        return int(self.cache[key][tuple(int(c) % bs for c in codes)])


# --------------------------------------------------------------------------- RTL engine
def run_rtl(tuner_kwargs, fitness, init_codes, *, progress=None):
    """One tune on the :class:`PsoTuner` RTL in Amaranth's simulator.

    Every ``eval_start`` is answered with ``fitness(codes)`` one cycle later
    (``fitness_valid`` in the cycle after ``eval_start``). Returns a
    :class:`~hdl.pso_tuner.PsoResult` built from what the RTL showed: the result port, the
    counters, every request (``eval_start``) and every candidate (``cand_strobe``); the
    best-fitness history is reconstructed from the answers (ties keep the older best, as in
    the RTL; a memo hit never beats the best). ``cycles`` are the busy cycles minus the fitness
    and memo-sweep waits.
    """
    from amaranth.hdl import Elaboratable, Module, Signal
    from amaranth.sim import Simulator

    dut = PsoTuner(**tuner_kwargs)
    cfg = dut.config

    class _Top(Elaboratable):
        def __init__(self):
            self.busy_cycles = Signal(32)

        def elaborate(self, platform):
            m = Module()
            m.submodules.dut = dut
            # Waiting for the memo sweep is not the tuner's own work (PsoResult.cycles).
            with m.If(dut.port.busy & ~dut.memo_wait):
                m.d.sync += self.busy_cycles.eq(self.busy_cycles + 1)
            return m

    top = _Top()
    sim = Simulator(top)
    sim.add_clock(1e-6)
    out = {}
    total = cfg.particles * cfg.iterations

    async def bench(ctx):
        ctx.set(dut.port.init_kp, init_codes[0])
        ctx.set(dut.port.init_ki, init_codes[1])
        ctx.set(dut.port.init_kd, init_codes[2])
        ctx.set(dut.port.start, 1)
        await ctx.tick()
        ctx.set(dut.port.start, 0)
        requests, answers, history, evaluated, waits = [], [], [], [], 0
        while True:
            es, kp, ki, kd, it, done = await ctx.tick().sample(
                dut.eval_start, dut.cand_kp, dut.cand_ki, dut.cand_kd, dut.iteration,
                dut.port.done).until(dut.cand_strobe | dut.port.done)
            if done:
                break
            codes = (int(kp), int(ki), int(kd))
            while len(history) <= it:
                history.append([])
                evaluated.append([])
            history[it].append(codes)
            evaluated[it].append(bool(es))
            if progress is not None and len(history[it]) == cfg.particles:
                progress.update((it + 1) * cfg.particles, total, f"iteration {it + 1}")
            if not es:
                continue
            f = int(fitness(codes))
            requests.append(codes)
            answers.append(f)
            ctx.set(dut.fitness, f)
            ctx.set(dut.fitness_valid, 1)
            await ctx.tick()
            ctx.set(dut.fitness_valid, 0)
            waits += 1
        out.update(
            codes=(ctx.get(dut.port.kp), ctx.get(dut.port.ki), ctx.get(dut.port.kd)),
            improved=bool(ctx.get(dut.port.improved)), fitness=ctx.get(dut.best_fitness),
            init_fitness=ctx.get(dut.init_fitness), evals_nominal=ctx.get(dut.evals_nominal),
            evals_actual=ctx.get(dut.evals_actual), iterations_run=ctx.get(dut.iteration) + 1,
            memo_hits=ctx.get(dut.memo_hits),
            cycles=ctx.get(top.busy_cycles) - waits, requests=requests, answers=answers,
            history=history, evaluated=evaluated)

    sim.add_testbench(bench)
    sim.run()
    # best history from the answers, in request order per iteration
    best_hist, best_codes_hist = [], []
    gbf, gb, j = None, None, 0
    for it_eval in out["evaluated"]:
        for e in it_eval:
            if e:
                f, c = out["answers"][j], out["requests"][j]
                if gbf is None or f < gbf:
                    gbf, gb = f, c
                j += 1
        best_hist.append(gbf)
        best_codes_hist.append(gb)
    return PsoResult(
        codes=tuple(int(c) for c in out["codes"]), fitness=int(out["fitness"]),
        init_codes=tuple(init_codes), init_fitness=int(out["init_fitness"]),
        improved=out["improved"], evals_nominal=int(out["evals_nominal"]),
        evals_actual=int(out["evals_actual"]), iterations_run=int(out["iterations_run"]),
        stopped_early=int(out["evals_nominal"]) < cfg.particles * cfg.iterations,
        history=out["history"],
        evaluated=out["evaluated"], best_history=best_hist, best_codes_history=best_codes_hist,
        requests=out["requests"], cycles=int(out["cycles"]),
        memo_hits=int(out["memo_hits"]))


# --------------------------------------------------------------------------- tuner runs
def tuner_kwargs(preset, gain_bits, seed, **overrides):
    """Constructor arguments of the tuner for a preset, bits and seed (+ overrides)."""
    if preset not in PSO_PRESETS:
        raise ValueError(f"unknown preset {preset!r}: choose one of "
                         f"{', '.join(sorted(PSO_PRESETS))}")
    # v_max scales with the code range (the presets' are chosen at 4 bits), as in the sweep.
    kw = preset_for_bits(preset, gain_bits,
                         **{k: v for k, v in overrides.items() if v is not None})
    kw["seed"] = seed
    return kw


def run_tuner(kwargs, fitness, init_codes=DEFAULT_INIT, *, engine="model", progress=None):
    """One tune with ``engine`` (``model`` or ``rtl``); ``fitness`` a callable on code tuples
    or a table ``[kp, ki, kd]``. Returns a :class:`PsoResult`."""
    if engine not in ENGINES:
        raise ValueError(f"unknown engine {engine!r}: choose model or rtl")
    if engine == "model":
        model = PsoTunerModel(**kwargs)
        if progress is None or hasattr(fitness, "shape"):
            return model.run(fitness, init_codes)
        cfg = model.config
        total = cfg.particles * cfg.iterations
        gen = model.tune(init_codes)
        n = 0
        try:
            codes = next(gen)
            while True:
                f = fitness(codes)
                n += 1
                progress.update(n, total, "evaluations")
                codes = gen.send(f)
        except StopIteration as stop:
            return stop.value
    fn = fitness
    if hasattr(fitness, "shape"):
        table = fitness
        fn = lambda c: int(table[c])       # noqa: E731
    return run_rtl(kwargs, fn, init_codes, progress=progress)


def distinct(result):
    """Distinct codes evaluated (plant experiments with a cache of evaluated codes)."""
    return len(set(result.requests))


def evals_to_best(result):
    """Evaluation requests up to and including the one that found the final best codes."""
    try:
        return result.requests.index(tuple(result.codes)) + 1
    except ValueError:
        return 0


def convergence_iteration(result):
    """First iteration after which the global best had its final fitness (0-based)."""
    for i, f in enumerate(result.best_history):
        if f == result.fitness:
            return i
    return len(result.best_history) - 1


def json_safe(x):
    """Replace NaN/inf by None and numpy scalars by Python numbers, recursively."""
    if isinstance(x, dict):
        return {k: json_safe(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [json_safe(v) for v in x]
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, (float, np.floating)):
        x = float(x)
        return x if math.isfinite(x) else None
    if isinstance(x, np.bool_):
        return bool(x)
    return x


def _metrics(m):
    return {"overshoot_pct": m["overshoot"], "rise_time_s": m["rise_time"],
            "settling_time_s": m["settling_time"], "iae": m["iae"],
            "peak_time_s": m["peak_time"], "final_error": m["final_error"]}


def tune(plant="motor", *, mode="replica", preset="fast", engine="model", seed=1, gain_bits=4,
         kp_max=None, ki_max=None, kd_max=None, window=None, exhaustive=False, baselines=(),
         init_codes=DEFAULT_INIT, scenario=None, overrides=None, progress=None):
    """Tune one plant; returns the result record (the JSON object of ``swarmpid tune``).

    Parameters
    ----------
    plant : str
        Plant spec (:func:`parse_plant`).
    mode : {"replica", "online"}
    preset : str
        A key of :data:`hdl.pso_tuner.PSO_PRESETS`.
    engine : {"model", "rtl"}
    seed : int
        LFSR seed, 1..65535.
    gain_bits : int
        2..8.
    kp_max, ki_max, kd_max, window : float, optional
        See :func:`parse_plant`.
    exhaustive : bool
        Also compute the exhaustive optimum (replica table).
    baselines : sequence of str
        Methods of :data:`tb.studies.baselines.BASELINE_METHODS` to run beside the tuner.
    init_codes : tuple of int
        The channel's codes before the tune (evaluated first; default the registers' reset).
    scenario : str, optional
        A named disturbance of a preset channel.
    overrides : dict, optional
        Tuner parameters replacing the preset's (``particles``, ``iterations``, ...).
    progress : Progress, optional

    Returns
    -------
    dict
        Keys documented in :mod:`tb.app.commands.tune`.
    """
    t0 = time.perf_counter()
    if mode not in MODES:
        raise ValueError(f"unknown mode {mode!r}: choose replica or online")
    if engine not in ENGINES:
        raise ValueError(f"unknown engine {engine!r}: choose model or rtl")
    prog = progress or Progress(None)
    ev = make_evaluator(plant, gain_bits=gain_bits, kp_max=kp_max, ki_max=ki_max,
                        kd_max=kd_max, window=window, scenario=scenario)
    kwargs = tuner_kwargs(preset, gain_bits, seed, **(overrides or {}))
    model_cfg = PsoTunerModel(**kwargs).config       # validates (one-line messages)
    top = (1 << gain_bits) - 1
    init = tuple(int(c) for c in init_codes)
    if len(init) != 3 or not all(0 <= c <= top for c in init):
        raise ValueError(f"init codes must be 3 integers in 0..{top}, not {init_codes!r}")
    n = 1 << gain_bits
    # a full table up to TABLE_MAX_BITS (4096 codes in ~0.5 s at 4 bits, 262144 in ~40 s at
    # 6); above, replica fitness is simulated on demand in blocks unless --exhaustive asks
    need_table = (mode == "replica" and gain_bits <= TABLE_MAX_BITS) or exhaustive or \
        (bool(baselines) and gain_bits <= TABLE_MAX_BITS)
    table = None
    if need_table:
        if gain_bits > TABLE_MAX_BITS:
            prog.note(f"computing the fitness of all {n ** 3} codes at {gain_bits} bits "
                      f"(this takes long)")
        else:
            prog.note(f"computing the fitness table ({n ** 3} codes)")
        t_tab = time.perf_counter()
        table = ev.table().reshape(n, n, n)
        prog.note(f"table done in {time.perf_counter() - t_tab:.1f} s")
    t_tune = time.perf_counter()
    online = None
    if mode == "online":
        online = fitness = OnlineEvaluator(ev)
    elif table is not None:
        fitness = table
    else:
        fitness = BlockFitness(ev)
    prog.note(f"tuning {ev.channel.name} with preset {preset} ({model_cfg.particles} x "
              f"{model_cfg.iterations}, engine {engine}, mode {mode}, seed {seed})")
    res = run_tuner(kwargs, fitness, init, engine=engine,
                    progress=prog if (engine == "rtl" or mode == "online") else None)
    tune_time = time.perf_counter() - t_tune
    kp, ki, kd = (float(np.asarray(g).reshape(-1)[0]) for g in ev.gains(np.array([res.codes])))
    if table is not None:
        replica_fit = int(table[res.codes])
    elif isinstance(fitness, BlockFitness):
        replica_fit = fitness(res.codes)
    else:
        replica_fit = int(ev.fitness(np.array([res.codes]))[0])
    out = {
        "plant": plant,
        "channel": ev.channel.name,
        "mode": mode,
        "preset": preset,
        "engine": engine,
        "seed": seed,
        "gain_bits": gain_bits,
        "tuner": {k: v for k, v in model_cfg.kwargs().items() if k != "channels"},
        "window_s": ev.channel.window,
        "window_ticks": ev.window_ticks,
        "tick_s": ev.tick_seconds,
        "ranges": dict(zip(("kp_max", "ki_max", "kd_max"), ev.ranges.maxima)),
        "init_codes": list(init),
        "init_fitness": res.init_fitness,
        "codes": list(res.codes),
        "gains": {"kp": kp, "ki": ki, "kd": kd},
        "fitness": res.fitness,
        "replica_fitness": replica_fit,
        "improved": res.improved,
        "metrics": _metrics(ev.metrics(res.codes)),
        "evaluations": {"nominal": res.evals_nominal, "actual": res.evals_actual,
                        "memo_hits": res.memo_hits, "distinct": distinct(res),
                        "to_best": evals_to_best(res)},
        "iterations_run": res.iterations_run,
        "convergence_iteration": convergence_iteration(res),
        "stopped_early": res.stopped_early,
        "tuner_cycles": res.cycles,
        "tune_time_s": tune_time,
        "notes": ev.channel.notes,
    }
    if exhaustive:
        ex = exhaustive_search(lambda c: table.reshape(-1), gain_bits, vectorized=True)
        fit_ref = replica_fit
        out["exhaustive"] = {
            "codes": list(ex.codes), "fitness": int(ex.fitness), "n_optimal": ex.n_optimal,
            "gains": dict(zip(("kp", "ki", "kd"), (float(np.asarray(g).reshape(-1)[0])
                                                   for g in ev.gains(np.array([ex.codes]))))),
            "metrics": _metrics(ev.metrics(ex.codes)),
            "hit": bool(fit_ref == ex.fitness), "quality": ex.quality(fit_ref),
            "evaluations": ex.evaluations}
    if baselines:
        from tb.studies.baselines import compute_baselines
        prog.note(f"baselines: {', '.join(baselines)}")
        rows = []
        opt = int(table.min()) if table is not None else None
        for b in compute_baselines(ev, baselines):
            rows.append({
                "method": b.method, "gains": None if b.gains is None else
                dict(zip(("kp", "ki", "kd"), b.gains)),
                "codes": None if b.codes is None else list(b.codes),
                "snapped_gains": None if b.snapped_gains is None else
                dict(zip(("kp", "ki", "kd"), b.snapped_gains)),
                "clipped": b.clipped, "fitness": b.fitness,
                "quality": None if b.fitness is None or opt is None else
                (b.fitness / opt if opt else (1.0 if b.fitness == 0 else math.inf)),
                "metrics": None if b.metrics is None else _metrics(b.metrics),
                "identification": b.identification, "note": b.note})
        out["baselines"] = rows
    if online is not None:
        out["online_windows"] = online.windows
    out["wall_time_s"] = time.perf_counter() - t0
    return json_safe(out)


# --------------------------------------------------------------------------- text output
def _fmt_s(x):
    if x is None:
        return "never"
    if x == 0:
        return "0 s"
    for unit, f in (("s", 1.0), ("ms", 1e-3), ("us", 1e-6)):
        if abs(x) >= f:
            return f"{x / f:.3g} {unit}"
    return f"{x:.3g} s"


def _fmt_m(m):
    if m is None:
        return "-"
    ov = m["overshoot_pct"]
    return (f"overshoot {ov:.2f} %, rise {_fmt_s(m['rise_time_s'])}, "
            f"settling {_fmt_s(m['settling_time_s'])}, IAE {m['iae']:.4g} V s"
            if ov is not None else "no step")


def _fmt_g(g):
    return f"Kp {g['kp']:.4g} V/V, Ki {g['ki']:.4g} 1/s, Kd {g['kd']:.4g} s"


def result_text(r):
    """Human-readable lines of a :func:`tune` record."""
    t = r["tuner"]
    lines = [
        f"plant {r['plant']}: {r['mode']} mode, preset {r['preset']} "
        f"(P={t['particles']}, I={t['iterations']}, skip_unmoved={t['skip_unmoved']}, "
        f"stall={t['stall_iterations']}, memo={t['memo_bits']} bits, "
        f"budget={t['eval_budget'] or 'none'}), engine {r['engine']}, seed {r['seed']}, "
        f"{r['gain_bits']}-bit codes",
        f"  window {_fmt_s(r['window_s'])} ({r['window_ticks']} ticks of "
        f"{_fmt_s(r['tick_s'])}); ranges Kp <= {r['ranges']['kp_max']:.4g}, "
        f"Ki <= {r['ranges']['ki_max']:.4g}, Kd <= {r['ranges']['kd_max']:.4g}",
    ]
    if r.get("notes"):
        lines.append(f"  {r['notes']}")
    e = r["evaluations"]
    lines += [
        f"best codes (kp, ki, kd) = {tuple(r['codes'])}: {_fmt_g(r['gains'])}",
        f"  fitness {r['fitness']}" + (f" (replica {r['replica_fitness']})"
                                       if r["mode"] == "online" and r["replica_fitness"]
                                       is not None else "")
        + f", start {tuple(r['init_codes'])} fitness {r['init_fitness']}, "
          f"improved {'yes' if r['improved'] else 'no'}",
        f"  step response: {_fmt_m(r['metrics'])}",
        f"  evaluations: {e['nominal']} nominal, {e['actual']} plant experiments, "
        f"{e['memo_hits']} from the memo, {e['distinct']} distinct codes; best found at evaluation {e['to_best']}, "
        f"iteration {r['convergence_iteration']} of {r['iterations_run']}"
        + (" (stopped early)" if r["stopped_early"] else ""),
    ]
    if "exhaustive" in r:
        x = r["exhaustive"]
        lines.append(f"exhaustive optimum {tuple(x['codes'])} fitness {x['fitness']} "
                     f"({x['n_optimal']} optimal codes of {x['evaluations']}): "
                     f"{'HIT' if x['hit'] else 'missed'}, F/F_opt {x['quality']:.3f}")
        lines.append(f"  {_fmt_g(x['gains'])}; {_fmt_m(x['metrics'])}")
    if "baselines" in r:
        lines.append("baselines (physical gains snapped to the chip's codes, same fitness):")
        lines.append(f"  {'method':12} {'codes':>15} {'fitness':>7} {'F/F_opt':>7}  gains "
                     f"of the rule -> step response")
        pso_q = (r["replica_fitness"] / r["exhaustive"]["fitness"]
                 if "exhaustive" in r and r["exhaustive"]["fitness"] else None)
        lines.append(f"  {'pso':12} {str(tuple(r['codes'])):>15} "
                     f"{r['replica_fitness']!s:>7} "
                     f"{'' if pso_q is None else f'{pso_q:.3f}':>7}  {_fmt_m(r['metrics'])}")
        for b in r["baselines"]:
            if b["gains"] is None:
                lines.append(f"  {b['method']:12} {'-':>15} {'-':>7} {'-':>7}  n/a: {b['note']}")
                continue
            clip = f" (clipped {','.join(b['clipped'])})" if b["clipped"] else ""
            q = "" if b["quality"] is None else f"{b['quality']:.3f}"
            lines.append(f"  {b['method']:12} {str(tuple(b['codes'])):>15} {b['fitness']:>7} "
                         f"{q:>7}  {_fmt_g(b['gains'])}{clip}")
            lines.append(f"  {'':12} {'':>15} {'':>7} {'':>7}  -> {_fmt_m(b['metrics'])}")
    lines.append(f"wall time {r['wall_time_s']:.2f} s (tune {r['tune_time_s']:.2f} s)")
    return "\n".join(lines)
