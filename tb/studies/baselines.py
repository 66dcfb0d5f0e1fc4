"""Classical PID tuning rules as baselines for the PSO tuner, scored like the chip scores a code.

Every baseline runs its identification experiment on the channel's own plant model (plant +
sensor + AFE + actuator, the nonlinear maps included), turns the result into physical gains
``(Kp, Ki, Kd)`` of the parallel PID ``u = Kp e + Ki int e + Kd de/dt`` (the chip's form,
``docs/architecture.md``), snaps them to the nearest chip codes and scores the codes with the same
:class:`~tb.bridge.evaluation.Evaluator` fitness and step metrics as the PSO result.

Methods
-------
``zn-step``
    Ziegler-Nichols reaction curve (step-response method). Open-loop step of the controller
    output ``u`` from the value that holds ``v_initial`` to the value that holds ``v_final``
    (simulated on the channel model at its sample period); the tangent at the point of steepest
    slope gives the apparent dead time ``L`` (where it crosses the initial value) and the slope
    ``R`` per volt of ``u``. ZN: ``Kp = 1.2 / (R L)``, ``Ti = 2 L``, ``Td = L / 2``.
``zn-ultimate``
    Ziegler-Nichols ultimate gain, on the linearised loop plant ``G(s)`` (u -> v_meas at the
    operating point half way through the step, input dead time included exactly as
    ``exp(-s L)``): the lowest frequency ``w_u`` where the phase of ``G(jw)`` is -180 deg,
    ``Ku = 1 / |G(j w_u)|``, ``Tu = 2 pi / w_u``. ZN: ``Kp = 0.6 Ku``, ``Ti = Tu / 2``,
    ``Td = Tu / 8``. A plant whose phase never reaches -180 deg (relative degree <= 2 without
    dead time) has no finite ultimate gain, and the experiment does not apply to an open-loop
    unstable plant: the method is then reported as not applicable.
``relay``
    Astrom-Hagglund relay autotuning: the loop is closed through a relay
    ``u = u_mid + d sign(e)`` (with hysteresis ``eps``) around the operating point half way
    through the step; once the limit cycle is established its output amplitude ``a`` and period
    ``Tu`` are measured over the last full periods, ``Ku = 4 d / (pi sqrt(a^2 - eps^2))`` (the
    describing function of the relay), and the ZN ultimate-gain rule above gives the gains.
``simc``
    Skogestad's SIMC rule on a first-order-plus-dead-time fit ``K exp(-theta s)/(tau s + 1)``
    of the same open-loop step as ``zn-step`` (two-point fit at 28.3 % and 63.2 % of the
    response: ``tau = 1.5 (t63 - t28)``, ``theta = t63 - tau``; ``theta`` is at least half a
    sample, the delay the sampling adds). ``tau_c = theta`` ("tight" control):
    ``Kp = tau / (K (tau_c + theta))``, ``Ti = min(tau, 4 (tau_c + theta))``, no derivative
    (SIMC's PID needs a second time constant, which a first-order fit does not give). For an
    integrating plant (pole at s = 0) SIMC's integrating rule on the reaction curve's slope
    ``k'`` and dead time: ``Kp = 1 / (k' (tau_c + theta))``, ``Ti = 4 (tau_c + theta)``.

Snapping: per gain, the code whose physical gain (:meth:`Evaluator.gains`, the op-amp circuit's
actual gain) is nearest; a gain above the top code is clipped to it (reported in ``clipped``).
"""

from dataclasses import dataclass, field
import math

import numpy as np

__all__ = ["Baseline", "BASELINE_METHODS", "BASELINE_GROUPS", "LoopPlant", "loop_plant",
           "ultimate_gain", "reaction_curve", "fopdt_fit", "relay_experiment", "zn_step_rule",
           "zn_ultimate_rule", "simc_rule", "simc_integrating_rule", "snap_gains",
           "compute_baselines", "open_loop_sim"]

BASELINE_METHODS = ("zn-step", "zn-ultimate", "relay", "simc")
#: ``--baseline`` choices -> methods
BASELINE_GROUPS = {"all": BASELINE_METHODS, "zn": ("zn-step", "zn-ultimate"),
                   "relay": ("relay",), "simc": ("simc",)}


# --------------------------------------------------------------------------- tuning rules
def zn_step_rule(R, L):
    """Ziegler-Nichols reaction-curve PID: slope ``R`` (output units per s per unit input) and
    apparent dead time ``L`` (s) -> ``(Kp, Ki, Kd)`` (parallel form)."""
    if not (R > 0 and L > 0):
        raise ValueError(f"zn_step_rule needs R > 0 and L > 0, not R={R!r}, L={L!r}")
    kp = 1.2 / (R * L)
    ti, td = 2.0 * L, 0.5 * L
    return kp, kp / ti, kp * td


def zn_ultimate_rule(Ku, Tu):
    """Ziegler-Nichols ultimate-gain PID: ``Kp = 0.6 Ku``, ``Ti = Tu/2``, ``Td = Tu/8``."""
    if not (Ku > 0 and Tu > 0):
        raise ValueError(f"zn_ultimate_rule needs Ku > 0 and Tu > 0, not Ku={Ku!r}, Tu={Tu!r}")
    kp = 0.6 * Ku
    return kp, kp / (Tu / 2.0), kp * Tu / 8.0


def simc_rule(K, tau, theta, tau_c=None):
    """SIMC PI for ``K exp(-theta s) / (tau s + 1)``: ``tau_c`` defaults to ``theta``.

    Returns ``(Kp, Ki, Kd)`` with ``Kd = 0``.
    """
    if not (K > 0 and tau > 0 and theta > 0):
        raise ValueError(f"simc_rule needs K, tau, theta > 0, not {K!r}, {tau!r}, {theta!r}")
    tc = theta if tau_c is None else tau_c
    kp = tau / (K * (tc + theta))
    ti = min(tau, 4.0 * (tc + theta))
    return kp, kp / ti, 0.0


def simc_integrating_rule(k_slope, theta, tau_c=None):
    """SIMC PI for an integrating plant ``k' exp(-theta s) / s``: ``Kp = 1/(k' (tau_c +
    theta))``, ``Ti = 4 (tau_c + theta)``, ``tau_c = theta`` by default."""
    if not (k_slope > 0 and theta > 0):
        raise ValueError(f"simc_integrating_rule needs k' > 0 and theta > 0, not "
                         f"{k_slope!r}, {theta!r}")
    tc = theta if tau_c is None else tau_c
    kp = 1.0 / (k_slope * (tc + theta))
    return kp, kp / (4.0 * (tc + theta)), 0.0


def _integrating(channel):
    """True when the plant has no finite static gain (a pole at s = 0)."""
    lm = channel.plant.linear_model()
    return bool(np.any(np.abs(lm.poles()) < 1e-9)) or not math.isfinite(lm.dc_gain())


# --------------------------------------------------------------------------- plant access
def _actuator_apply(actuator):
    if hasattr(actuator, "apply"):
        return actuator.apply
    if hasattr(actuator, "averaged"):
        return actuator.averaged
    return actuator


def _u_for_output(channel, loop, v):
    """Controller output ``u`` (V rel. V_MID) that holds the plant at ``v_meas = v``, and the
    operating point."""
    op = channel.plant.operating_point(output=v)
    return float(loop.actuator_inverse(op.actuator)), op


def _u_limits(channel, loop):
    """The range of ``u`` over which the actuator is not saturated, within the rails."""
    lo, hi = channel.rails
    act = channel.actuator
    if hasattr(act, "v_min") and hasattr(act, "inverse"):
        a, b = sorted((float(act.inverse(act.v_min)), float(act.inverse(act.v_max))))
        lo, hi = max(lo, a), min(hi, b)
    return lo, hi


def open_loop_sim(channel, policy, n_steps, *, v_start, loop=None, stop=None):
    """Sample-by-sample simulation of the channel with an arbitrary controller ``policy``.

    The step rules are those of :class:`analog_models.closed_loop.ClosedLoop` (read the sensor,
    compute ``u``, apply it over the next sample, exact ZOH plant update); the plant starts at
    its equilibrium for ``v_meas = v_start``.

    Parameters
    ----------
    policy : callable
        ``policy(k, v_meas) -> u`` (V relative to ``V_MID``; clipped to the channel's rails).
    n_steps : int
        Samples at most.
    v_start : float
    loop : ClosedLoop, optional
        The channel's loop (its discretised plant), to reuse.
    stop : callable, optional
        ``stop() -> bool``, checked after every sample: end the run early.

    Returns
    -------
    t, v_meas, u : numpy.ndarray, shape (n_steps,)
    """
    loop = channel.closed_loop() if loop is None else loop
    md = loop.model
    plant = channel.plant
    act = _actuator_apply(channel.actuator)
    w = plant.nominal_disturbance()
    c_state = md.Ed @ w + md.gd
    c_out = float(md.Fd @ w + md.y0)
    op = plant.operating_point(output=v_start)
    xi = md.lift(op.x, op.p)
    lo, hi = channel.rails
    vs = np.empty(n_steps)
    us = np.empty(n_steps)
    n = n_steps
    for k in range(n_steps):
        v = float(plant.output_map(np.array([md.Cd @ xi + c_out]))[0])
        u = min(max(float(policy(k, v)), lo), hi)
        p = float(plant.input_map(act(np.array([u])))[0])
        xi = md.Ad @ xi + md.Bd * p + c_state
        vs[k], us[k] = v, u
        if stop is not None and stop():
            n = k + 1
            break
    return np.arange(n) * md.dt, vs[:n], us[:n]


def _settle_time_scale(channel):
    """Sum of the plant's time constants plus its dead time (s): the open-loop time scale."""
    lm = channel.plant.linear_model()
    poles = lm.poles()
    tcs = [1.0 / abs(p.real) for p in poles if abs(p.real) > 1e-12]
    return sum(tcs) + channel.plant.input_delay or channel.window


# --------------------------------------------------------------------------- linear loop plant
@dataclass
class LoopPlant:
    """Linearised loop plant ``G(s) = gain (C (sI - A)^-1 B + D) exp(-s delay)``: from the
    controller output ``u`` (V) to ``v_meas`` (V) at an operating point.

    Attributes
    ----------
    A, B, C, D : numpy.ndarray / float
        The plant's linear model (input ``p``, output before the output map).
    gain : float
        ``d v_act/du * d p/d v_act * d v_meas/d y`` at the operating point.
    delay : float
        Input dead time (s).
    u_op, v_op : float
        The operating point.
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: float
    gain: float
    delay: float
    u_op: float
    v_op: float

    def freq(self, w):
        """``G(jw)`` for an array of angular frequencies (rad/s)."""
        w = np.atleast_1d(np.asarray(w, dtype=float))
        n = self.A.shape[0]
        out = np.empty(w.shape, dtype=complex)
        eye = np.eye(n)
        for i, wi in enumerate(w):
            h = self.D + (self.C @ np.linalg.solve(1j * wi * eye - self.A, self.B) if n else 0.0)
            out[i] = self.gain * h * np.exp(-1j * wi * self.delay)
        return out

    def dc_gain(self):
        n = self.A.shape[0]
        try:
            return self.gain * (self.D - (self.C @ np.linalg.solve(self.A, self.B) if n else 0.0))
        except np.linalg.LinAlgError:
            return math.inf

    def time_scales(self):
        """(fastest, slowest) time constant of the poles and the delay (s)."""
        tcs = [1.0 / abs(p) for p in np.linalg.eigvals(self.A) if abs(p) > 1e-12] \
            if self.A.size else []
        if self.delay > 0:
            tcs.append(self.delay)
        if not tcs:
            return 1.0, 1.0
        return min(tcs), max(tcs)


def _derivative(f, x, h):
    return (float(f(np.array([x + h]))[0]) - float(f(np.array([x - h]))[0])) / (2 * h)


def loop_plant(channel):
    """:class:`LoopPlant` of ``channel`` at the operating point half way through its step."""
    loop = channel.closed_loop()
    plant = channel.plant
    v_mid = 0.5 * (channel.v_initial + channel.v_final)
    u_mid, op = _u_for_output(channel, loop, v_mid)
    step = abs(channel.v_final - channel.v_initial)
    act = _actuator_apply(channel.actuator)
    hu = 1e-4 * max(1.0, abs(u_mid))
    k_act = _derivative(act, u_mid, hu)
    hv = 1e-4 * max(1.0, abs(op.actuator))
    k_in = _derivative(plant.input_map, op.actuator, hv)
    hy = 1e-4 * max(step, 1e-9)
    k_out = _derivative(plant.output_map, op.y, hy)
    lm = plant.linear_model()
    return LoopPlant(lm.A, lm.B, lm.C, lm.D, k_act * k_in * k_out, plant.input_delay,
                     u_mid, v_mid)


def ultimate_gain(lp):
    """``(Ku, Tu)`` of a :class:`LoopPlant`, or None when its phase never reaches -180 deg.

    The phase is unwrapped on a dense logarithmic grid from 1e-3 / (slowest time scale) to
    1e3 / (fastest); the first crossing of -180 deg is refined with Brent's method.
    """
    # scipy.optimize takes ~0.5 s to import and only this search needs it
    from scipy.optimize import brentq
    if lp.A.size and np.any(np.linalg.eigvals(lp.A).real > 1e-9):
        return None         # open-loop unstable: the ZN ultimate-gain experiment does not apply
    fast, slow = lp.time_scales()
    w = np.logspace(math.log10(1e-3 / slow), math.log10(1e3 / fast), 4000)
    g = lp.freq(w)
    if lp.gain < 0:
        return None
    phase = np.unwrap(np.angle(g))
    # the phase at low frequency starts at 0 (or -90 deg per integrator): shift the grid's
    # first value into (-2 pi, 0] so that -180 deg is the first crossing of -pi
    phase -= 2 * np.pi * np.round(phase[0] / (2 * np.pi))
    below = np.nonzero(phase <= -np.pi)[0]
    if below.size == 0 or below[0] == 0:
        return None
    i = below[0]
    f = lambda x: float(np.angle(-lp.freq(x)[0]))        # noqa: E731  (0 at -180 deg)
    try:
        wu = brentq(f, w[i - 1], w[i], xtol=1e-12 * w[i], maxiter=200)
    except ValueError:
        wu = w[i]
    ku = 1.0 / abs(lp.freq(wu)[0])
    return ku, 2 * math.pi / wu


# --------------------------------------------------------------------------- experiments
def _step_experiment(channel, loop=None, horizon=None):
    """Open-loop step of ``u`` from the value holding ``v_initial`` to the value holding
    ``v_final``; returns ``(t, y, du, loop)`` with ``y = v_meas``."""
    loop = channel.closed_loop() if loop is None else loop
    u0, _ = _u_for_output(channel, loop, channel.v_initial)
    u1, _ = _u_for_output(channel, loop, channel.v_final)
    lo, hi = _u_limits(channel, loop)
    if abs(u1 - u0) < 1e-9 * (hi - lo):
        # an integrating plant holds any output with the same input: step by 10 % of the
        # unsaturated range in the direction of the set-point step
        sgn = math.copysign(1.0, channel.v_final - channel.v_initial)
        u1 = u0 + sgn * 0.1 * (hi - lo)
    if horizon is None:
        horizon = 12.0 * _settle_time_scale(channel)
    n = int(min(max(math.ceil(horizon / channel.dt), 200), 200_000))
    t, y, _ = open_loop_sim(channel, lambda k, v: u1, n, v_start=channel.v_initial, loop=loop)
    return t, y, u1 - u0, loop


def reaction_curve(channel, *, horizon=None):
    """The ZN reaction curve of ``channel``: dict with ``R`` (slope per volt of u, 1/s), ``L``
    (apparent dead time, s), ``K`` (static gain ``dv_meas/du``), ``du`` and the trace
    (``t``, ``y``)."""
    t, y, du, _ = _step_experiment(channel, horizon=horizon)
    y0 = y[0]
    dy = np.diff(y) / np.diff(t)
    sgn = math.copysign(1.0, channel.v_final - channel.v_initial)
    i = int(np.argmax(sgn * dy))
    slope = float(dy[i])
    if sgn * slope <= 0:
        raise ValueError(f"reaction curve of {channel.name!r}: the output does not move")
    # the tangent through the midpoint of the steepest sample interval
    tm, ym = 0.5 * (t[i] + t[i + 1]), 0.5 * (y[i] + y[i + 1])
    L = tm - (ym - y0) / slope
    return {"R": slope / du, "L": max(L, 0.0), "K": float((y[-1] - y0) / du), "du": du,
            "t": t, "y": y}


def fopdt_fit(t, y, du, *, min_theta=0.0):
    """Two-point FOPDT fit of an open-loop step response (Smith's 28.3 % / 63.2 % method).

    Returns ``(K, tau, theta)``; ``theta`` is at least ``min_theta``.
    """
    y0, yf = y[0], y[-1]
    span = yf - y0
    if span == 0:
        raise ValueError("fopdt_fit: the step response does not move")
    z = (y - y0) / span

    def cross(level):
        j = int(np.argmax(z >= level))
        if z[j] < level:
            raise ValueError("fopdt_fit: the response does not reach 63 % of its final value")
        if j == 0:
            return t[0]
        return t[j - 1] + (level - z[j - 1]) / (z[j] - z[j - 1]) * (t[j] - t[j - 1])

    t28, t63 = cross(1 - math.exp(-1 / 3)), cross(1 - math.exp(-1))
    tau = 1.5 * (t63 - t28)
    theta = max(t63 - tau, min_theta)
    return span / du, tau, theta


def relay_experiment(channel, *, amplitude=None, hysteresis=None, periods=4, max_switches=40):
    """Astrom-Hagglund relay experiment on the channel model.

    The relay ``u = u_mid +- d`` switches on the sign of ``e = v_mid - v_meas`` with a
    hysteresis band ``+-eps``; the plant starts at its equilibrium for ``v_initial``.

    Parameters
    ----------
    amplitude : float, optional
        Relay amplitude ``d`` (V of u). Default: the input change of the step experiment,
        limited so that ``u_mid +- d`` stays where the actuator is not saturated.
    hysteresis : float, optional
        ``eps`` (V of v_meas); default 1 % of the step.
    periods : int
        Full periods at the end of the run used for the measurement.
    max_switches : int
        Relay switches simulated at most.

    Returns
    -------
    dict
        ``Ku``, ``Tu``, ``a`` (output amplitude), ``d``, ``eps``, ``switches``.
    """
    loop = channel.closed_loop()
    v_mid = 0.5 * (channel.v_initial + channel.v_final)
    u_mid, _ = _u_for_output(channel, loop, v_mid)
    u0, _ = _u_for_output(channel, loop, channel.v_initial)
    u1, _ = _u_for_output(channel, loop, channel.v_final)
    lo, hi = _u_limits(channel, loop)
    d = abs(u1 - u0) if amplitude is None else float(amplitude)
    d = min(d, u_mid - lo, hi - u_mid)
    if not d > 0:
        raise ValueError(f"relay experiment on {channel.name!r}: no room for a relay around "
                         f"u = {u_mid:.3g} V")
    step = abs(channel.v_final - channel.v_initial)
    eps = 0.01 * step if hysteresis is None else float(hysteresis)
    sgn = math.copysign(1.0, channel.v_final - channel.v_initial)
    state = {"out": 1.0, "switch": []}

    def policy(k, v):
        e = sgn * (v_mid - v)
        if state["out"] > 0 and e < -eps:
            state["out"] = -1.0
            state["switch"].append(k)
        elif state["out"] < 0 and e > eps:
            state["out"] = 1.0
            state["switch"].append(k)
        return u_mid + sgn * d * state["out"]

    # simulate in chunks until enough switches were seen
    scale = _settle_time_scale(channel)
    n_max = int(min(max(60 * scale / channel.dt, 2000), 400_000))
    t, y, u = open_loop_sim(channel, policy, n_max, v_start=channel.v_initial, loop=loop,
                            stop=lambda: len(state["switch"]) >= max_switches)
    sw = state["switch"]
    # switches to "+" (rising relay output) are every other one
    ups = [k for j, k in enumerate(sw) if j % 2 == 1]
    if len(ups) < periods + 2:
        raise ValueError(f"relay experiment on {channel.name!r}: no sustained oscillation")
    ks = ups[-(periods + 1):]
    Tu = (ks[-1] - ks[0]) * channel.dt / periods
    seg = y[ks[0]:ks[-1]]
    a = 0.5 * (seg.max() - seg.min())
    if a <= eps:
        raise ValueError(f"relay experiment on {channel.name!r}: oscillation below the "
                         f"hysteresis")
    Ku = 4 * d / (math.pi * math.sqrt(a * a - eps * eps))
    return {"Ku": Ku, "Tu": Tu, "a": a, "d": d, "eps": eps, "switches": len(sw),
            "u_mid": u_mid, "v_mid": v_mid}


# --------------------------------------------------------------------------- scoring
def snap_gains(evaluator, kp, ki, kd):
    """Nearest chip codes for physical gains; returns ``(codes, snapped_gains, clipped)``."""
    top = (1 << evaluator.gain_bits) - 1
    c = np.arange(top + 1)
    axes = evaluator.gains(np.stack([c, c, c], axis=1))
    codes, snapped, clipped = [], [], []
    for name, g, axis in zip(("kp", "ki", "kd"), (kp, ki, kd), axes):
        axis = np.asarray(axis, dtype=float)
        j = int(np.argmin(np.abs(axis - g)))
        codes.append(j)
        snapped.append(float(axis[j]))
        if g > axis[-1] * (1 + 0.5 / top):
            clipped.append(name)
    return tuple(codes), tuple(snapped), clipped


@dataclass
class Baseline:
    """One baseline's result.

    Attributes
    ----------
    method : str
        One of :data:`BASELINE_METHODS`.
    gains : tuple of float or None
        The rule's physical ``(Kp, Ki, Kd)`` (None when the method does not apply).
    codes : tuple of int or None
        Nearest chip codes.
    snapped_gains : tuple of float or None
        The chip's gains at ``codes``.
    clipped : list of str
        Gains that were above the chip's range (set to the top code).
    fitness : int or None
        The chip's fitness of ``codes`` (replica).
    metrics : dict or None
        Step metrics of ``codes`` (as :meth:`Evaluator.metrics`).
    identification : dict
        What the experiment measured (``L``, ``R``, ``Ku``, ``Tu``, ``K``, ``tau``, ...).
    note : str
        Why the method does not apply, or "".
    """

    method: str
    gains: tuple = None
    codes: tuple = None
    snapped_gains: tuple = None
    clipped: list = field(default_factory=list)
    fitness: int = None
    metrics: dict = None
    identification: dict = field(default_factory=dict)
    note: str = ""


def _identify(channel, method, cache):
    """Physical gains and identification data for ``method`` (raises ValueError when the
    method does not apply)."""
    if method in ("zn-step", "simc"):
        if "rc" not in cache:
            cache["rc"] = reaction_curve(channel)
        rc = cache["rc"]
        if method == "zn-step":
            if rc["L"] <= 0:
                raise ValueError("no apparent dead time in the reaction curve")
            return zn_step_rule(rc["R"], rc["L"]), {"R": rc["R"], "L": rc["L"], "K": rc["K"]}
        if _integrating(channel):
            theta = max(rc["L"], channel.dt / 2)
            return simc_integrating_rule(rc["R"], theta), {"k_slope": rc["R"], "theta": theta}
        K, tau, theta = fopdt_fit(rc["t"], rc["y"], rc["du"], min_theta=channel.dt / 2)
        return simc_rule(K, tau, theta), {"K": K, "tau": tau, "theta": theta}
    if method == "zn-ultimate":
        res = ultimate_gain(loop_plant(channel))
        if res is None:
            raise ValueError("the linearised plant's phase never reaches -180 deg "
                             "(no finite ultimate gain)")
        ku, tu = res
        return zn_ultimate_rule(ku, tu), {"Ku": ku, "Tu": tu}
    if method == "relay":
        r = relay_experiment(channel)
        return zn_ultimate_rule(r["Ku"], r["Tu"]), {k: r[k] for k in ("Ku", "Tu", "a", "d",
                                                                       "eps")}
    raise ValueError(f"unknown baseline method {method!r}")


def compute_baselines(evaluator, methods=BASELINE_METHODS):
    """Run the baselines ``methods`` on ``evaluator.channel`` and score them.

    Returns
    -------
    list of Baseline
        In the order of ``methods``; a method that does not apply has ``gains=None`` and a
        ``note``.
    """
    out, cache = [], {}
    for method in methods:
        try:
            gains, ident = _identify(evaluator.channel, method, cache)
        except (ValueError, ArithmeticError, np.linalg.LinAlgError) as exc:
            out.append(Baseline(method, note=str(exc).splitlines()[0]))
            continue
        codes, snapped, clipped = snap_gains(evaluator, *gains)
        fit = int(evaluator.lookup(codes)) if evaluator.has_table \
            else int(evaluator.fitness(np.array([codes]))[0])
        out.append(Baseline(method, tuple(float(g) for g in gains), codes, snapped, clipped,
                            fit, evaluator.metrics(codes), ident))
    return out
