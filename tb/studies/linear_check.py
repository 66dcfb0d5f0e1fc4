"""An independent linear check of a tuned loop: what a control engineer would compute.

The chip scores a code by counting 1-bit comparator events over one large step (the fitness
``F``); whether the codes it picks make a good loop is a separate question. This module answers
it with the textbook small-signal view, built with python-control and nothing of the project's
loop simulator:

* the plant linearised at the step's mid point, ``G(s)`` (:func:`tb.studies.baselines.loop_plant`:
  actuator, plant and sensor slopes, the input dead time);
* the ideal parallel PID with a first-order derivative filter at the codes' physical gains,
  ``C(s) = Kp + Ki/s + Kd s / (tau_d s + 1)`` (``tau_d`` the circuit's derivative pole, or
  ``Kd / N`` for the ideal controller);
* no rails, no integrator clamp, no comparator: a step small enough to stay linear.

Figures (:func:`linear_check`), all of the loop ``L = C G``:

``stable``
    Every closed-loop pole in the left half plane (the dead time as a Pade approximant of order
    :data:`PADE_ORDER`, normalised to a unit delay and rescaled so that long delays stay well
    conditioned).
``overshoot_pct``, ``settling_time_s``, ``iae``, ``steady_state_error``
    Set-point step response: peak above the set point (% of the step), last time outside
    +-2 % of the set point (None when still outside at the end of the horizon), integral of
    ``|r - y|`` (V s, scaled to the channel's step amplitude) and ``1 - T(0)``.
    The horizon is :data:`HORIZON_WINDOWS` windows, so a slow tail past the window counts.
``settles_in_window``
    ``settling_time_s`` is at most the evaluation window.
``gain_margin``, ``phase_margin_deg``, ``ms``
    From the exact frequency response (the delay as ``exp(-jw L)``) on a dense logarithmic
    grid: the smallest gain margin (ratio; None when the phase never crosses -180 deg), the
    smallest phase margin over the gain crossovers (None without a crossover), and the peak
    sensitivity ``Ms = max |1 / (1 + L)|``.
``load_iae``, ``load_peak``
    Input (load) disturbance: a unit step added to ``u``; integral of ``|y|`` (V s per V of
    disturbance) and the largest ``|y|`` (V per V).

Examples
--------
>>> from tb.bridge.evaluation import Evaluator
>>> chk = linear_check(Evaluator("gyro"), (6, 4, 2))
>>> chk["stable"], chk["ms"] < 2.0
(True, True)
"""

import math

import numpy as np

from tb.studies.baselines import loop_plant

__all__ = ["linear_check", "grid_check", "loop_systems", "controller_tf",
           "frequency_figures", "step_figures", "PADE_ORDER", "HORIZON_WINDOWS", "SETTLING",
           "MS_WARN", "check_warnings", "top_code_warning"]

#: Order of the Pade approximant of the dead time in the time-domain figures.
PADE_ORDER = 8
#: Length of the step simulations, in evaluation windows.
HORIZON_WINDOWS = 10
#: Settling band (fraction of the step).
SETTLING = 0.02
#: Peak sensitivity above which a result is flagged (Ms = 2: a 6 dB robustness margin).
MS_WARN = 2.0
#: Points of the step simulation.
_N_TIME = 8000
#: Points per decade of the frequency grid.
_PER_DECADE = 400


def controller_tf(kp, ki, kd, tau_d):
    """``C(s) = kp + ki/s + kd s / (tau_d s + 1)`` as a python-control transfer function.

    Parameters
    ----------
    kp, ki, kd : float
        Gains (V/V, 1/s, s), >= 0.
    tau_d : float
        Derivative filter time constant (s); ignored when ``kd == 0``.

    Examples
    --------
    >>> c = controller_tf(2.0, 1.0, 0.0, 0.1)
    >>> complex(c(1j)) == complex(2.0 - 1.0j)
    True
    """
    import control
    if kd > 0 and ki > 0:
        # over the common denominator s (tau_d s + 1)
        return control.tf([kp * tau_d + kd, kp + ki * tau_d, ki], [tau_d, 1.0, 0.0])
    if kd > 0:
        # no integrator: no pole at s = 0 (it would cancel, leaving a marginal mode)
        return control.tf([kp * tau_d + kd, kp], [tau_d, 1.0])
    if ki > 0:
        return control.tf([kp, ki], [1.0, 0.0])
    return control.tf([kp], [1.0])


def _pade_ss(delay, order):
    """State space of the Pade approximant of ``exp(-s delay)``, well conditioned for any
    delay: built for a unit delay and time-scaled (``A / delay``, ``B / delay``)."""
    import control
    num, den = control.pade(1.0, order)
    unit = control.ss(control.tf(num, den))
    return control.ss(unit.A / delay, unit.B / delay, unit.C, unit.D)


def _gains(evaluator, codes):
    codes = np.asarray(codes, dtype=int).reshape(1, 3)
    kp, ki, kd = (float(np.asarray(g).reshape(-1)[0]) for g in evaluator.gains(codes))
    if evaluator.circuit is not None:
        tau = float(np.asarray(evaluator.circuit.derivative_time_constant(codes)).reshape(-1)[0])
    else:
        tau = kd / evaluator.channel.derivative_n
    if not tau > 0:
        tau = evaluator.channel.dt
    return kp, ki, kd, tau


def loop_systems(evaluator, codes, *, pade_order=PADE_ORDER):
    """The python-control systems of the linear loop at ``codes``.

    Parameters
    ----------
    evaluator : tb.bridge.evaluation.Evaluator
        The channel (plant, sensor, actuator) and its code -> gain map.
    codes : sequence of 3 int
    pade_order : int
        Order of the dead time's Pade approximant.

    Returns
    -------
    dict
        ``plant`` (the :class:`~tb.studies.baselines.LoopPlant`), ``gains`` (kp, ki, kd,
        tau_d), ``C``, ``G`` (dead time approximated), ``T`` (r -> y), ``S`` (r -> e) and
        ``load`` (input disturbance -> y), python-control ``StateSpace``/``TransferFunction``.
    """
    import control
    lp = loop_plant(evaluator.channel)
    kp, ki, kd, tau = _gains(evaluator, codes)
    g = control.ss(lp.A, lp.B, lp.C, lp.D) * lp.gain if lp.A.size else \
        control.ss([], [], [], [[lp.gain * lp.D]])
    if lp.delay > 0:
        g = g * _pade_ss(lp.delay, pade_order)
    c = control.ss(controller_tf(kp, ki, kd, tau))
    loop = c * g
    return {"plant": lp, "gains": (kp, ki, kd, tau), "C": c, "G": g,
            "T": control.feedback(loop, 1), "S": control.feedback(control.ss([], [], [], [[1.0]]),
                                                                  loop),
            "load": control.feedback(g, c)}


def _last_outside(t, dev, band):
    """Time after which ``|dev| <= band`` stays true; None when it is outside at the end."""
    out = np.nonzero(np.abs(dev) > band)[0]
    if out.size == 0:
        return 0.0
    if out[-1] == len(t) - 1:
        return None
    return float(t[out[-1] + 1])


def step_figures(sys_t, sys_load, horizon, step):
    """Set-point and load-step figures of a stable closed loop (module docstring).

    Parameters
    ----------
    sys_t, sys_load : control system
        ``r -> y`` and ``d -> y``.
    horizon : float
        Simulation length (s).
    step : float
        Set-point step amplitude (V): scales ``iae``.

    Returns
    -------
    dict
    """
    import control
    t = np.linspace(0.0, horizon, _N_TIME)
    y = np.asarray(control.step_response(sys_t, T=t).outputs).reshape(-1)
    e = 1.0 - y
    iae = float(np.trapezoid(np.abs(e), t)) * abs(step)
    yl = np.asarray(control.step_response(sys_load, T=t).outputs).reshape(-1)
    dc = float(np.real(np.asarray(control.dcgain(sys_t)).reshape(-1)[0]))
    return {"overshoot_pct": max(0.0, float(y.max()) - 1.0) * 100.0,
            "settling_time_s": _last_outside(t, e, SETTLING),
            "iae": iae, "steady_state_error": 1.0 - dc,
            "load_iae": float(np.trapezoid(np.abs(yl), t)),
            "load_peak": float(np.abs(yl).max())}


def frequency_figures(lp, gains, w):
    """Gain and phase margins and ``Ms`` from the exact ``L(jw)`` on the grid ``w`` (rad/s).

    Parameters
    ----------
    lp : tb.studies.baselines.LoopPlant
    gains : (kp, ki, kd, tau_d)
    w : numpy.ndarray
        Increasing angular frequencies.

    Returns
    -------
    dict
        ``gain_margin`` (ratio, None = infinite), ``phase_margin_deg`` (None = no gain
        crossover), ``ms``, ``crossover_rad_s`` (the lowest gain crossover, None without one).
    """
    kp, ki, kd, tau = gains
    s = 1j * w
    c = kp + (ki / s if ki > 0 else 0.0) + (kd * s / (tau * s + 1.0) if kd > 0 else 0.0)
    loop = c * lp.freq(w)
    mag = np.abs(loop)
    phase = np.unwrap(np.angle(loop))
    ms = float(np.max(1.0 / np.abs(1.0 + loop)))
    # phase crossovers: phase = -180 deg (mod 360), found where the unwrapped phase crosses an
    # odd multiple of -pi
    k = np.floor((phase + np.pi) / (2 * np.pi))
    cross_p = np.nonzero(np.diff(k) != 0)[0]
    gm = None
    for i in cross_p:
        target = 2 * np.pi * max(k[i], k[i + 1]) - np.pi
        f = (target - phase[i]) / (phase[i + 1] - phase[i])
        m = mag[i] * (mag[i + 1] / mag[i]) ** f if mag[i] > 0 and mag[i + 1] > 0 else mag[i]
        if m > 0:
            gm = 1.0 / m if gm is None else min(gm, 1.0 / m)
    cross_g = np.nonzero(np.diff(np.sign(np.log(np.maximum(mag, 1e-300)))) != 0)[0]
    pm, wc = None, None
    for i in cross_g:
        lm0, lm1 = math.log(mag[i]), math.log(mag[i + 1])
        f = -lm0 / (lm1 - lm0)
        ph = phase[i] + f * (phase[i + 1] - phase[i])
        margin = math.degrees((ph + np.pi) % (2 * np.pi))
        margin = margin - 360.0 if margin > 180.0 else margin
        if pm is None or margin < pm:
            pm = margin
        if wc is None:
            wc = float(w[i] * (w[i + 1] / w[i]) ** f)
    return {"gain_margin": None if gm is None else float(gm), "phase_margin_deg": pm, "ms": ms,
            "crossover_rad_s": wc}


def _frequency_grid(lp, tau):
    fast, slow = lp.time_scales()
    fast = min(fast, tau)
    lo, hi = math.log10(1e-3 / slow), math.log10(1e3 / fast)
    return np.logspace(lo, hi, max(200, int((hi - lo) * _PER_DECADE)))


def linear_check(evaluator, codes, *, horizon=None, pade_order=PADE_ORDER):
    """The independent small-signal figures of ``codes`` on ``evaluator``'s channel.

    Parameters
    ----------
    evaluator : tb.bridge.evaluation.Evaluator
    codes : sequence of 3 int
    horizon : float, optional
        Step-simulation length (s); default :data:`HORIZON_WINDOWS` evaluation windows.
    pade_order : int
        Order of the dead time's Pade approximant (time-domain figures only).

    Returns
    -------
    dict
        The module docstring's figures plus ``codes``, ``window_s``, ``horizon_s``,
        ``gains`` {kp, ki, kd, tau_d}, ``top_codes`` (names of the gains at their top
        code) and ``controller`` {num, den}: ``C(s)`` as ``control.tf(num, den)``. For an
        unstable loop the time-domain figures are None.
    """
    import control
    codes = [int(c) for c in np.asarray(codes).reshape(3)]
    window = evaluator.window_ticks * evaluator.tick_seconds
    horizon = HORIZON_WINDOWS * window if horizon is None else float(horizon)
    sy = loop_systems(evaluator, codes, pade_order=pade_order)
    poles = control.poles(sy["T"])
    stable = bool(np.all(np.real(poles) < 0))
    step = evaluator.channel.v_final - evaluator.channel.v_initial
    kp, ki, kd, tau = sy["gains"]
    rec = {"codes": codes, "gains": {"kp": kp, "ki": ki, "kd": kd, "tau_d": tau},
           "stable": stable, "window_s": window, "horizon_s": horizon}
    if stable:
        rec.update(step_figures(sy["T"], sy["load"], horizon, step))
    else:
        rec.update({k: None for k in ("overshoot_pct", "settling_time_s", "iae",
                                      "steady_state_error", "load_iae", "load_peak")})
    st = rec["settling_time_s"]
    rec["settles_in_window"] = bool(stable and st is not None and st <= window)
    rec.update(frequency_figures(sy["plant"], sy["gains"], _frequency_grid(sy["plant"], tau)))
    top = (1 << evaluator.gain_bits) - 1
    rec["top_codes"] = [n for n, c in zip(("kp", "ki", "kd"), codes) if c == top]
    rec["top_code"] = top
    ctf = controller_tf(kp, ki, kd, tau)
    # the tuned controller, for python-control: control.tf(num, den)
    rec["controller"] = {"num": [float(x) for x in np.asarray(ctf.num[0][0])],
                         "den": [float(x) for x in np.asarray(ctf.den[0][0])]}
    return rec


def top_code_warning(names, top=None):
    """The warning for gains ``names`` (``["kp", ...]``) sitting on the top code ``top``.

    >>> top_code_warning(["kp"], 15)
    'kp at the top code (15, the largest 4-bit code): the useful gains may lie outside the range'
    """
    where = "" if top is None else f" ({top}, the largest {top.bit_length()}-bit code)"
    return f"{', '.join(names)} at the top code{where}: the useful gains may lie outside the range"


def check_warnings(chk):
    """The one-line warnings a result's linear check calls for (list of str, maybe empty).

    Parameters
    ----------
    chk : dict
        A :func:`linear_check` record.
    """
    out = []
    if not chk["stable"]:
        return ["the small-signal loop is UNSTABLE (rails hide it in the step experiment)"]
    if not chk["settles_in_window"]:
        st = chk["settling_time_s"]
        out.append("does not settle to 2 % inside the window (" +
                   ("not within the horizon" if st is None else
                    f"{st / chk['window_s']:.2g} windows") + ")")
    if chk["steady_state_error"] is not None and abs(chk["steady_state_error"]) > SETTLING:
        out.append(f"steady-state error {100 * chk['steady_state_error']:.3g} % (no integral "
                   f"action)")
    if chk["top_codes"]:
        out.append(top_code_warning(chk["top_codes"], chk.get("top_code")))
    if chk["ms"] > MS_WARN:
        out.append(f"peak sensitivity Ms {chk['ms']:.2f} > {MS_WARN:g} (poor robustness)")
    return out


# --------------------------------------------------------------------------- many codes at once
def _all_gains(evaluator, codes):
    codes = np.asarray(codes, dtype=int).reshape(-1, 3)
    kp, ki, kd = (np.asarray(g, dtype=float).reshape(-1) for g in evaluator.gains(codes))
    if evaluator.circuit is not None:
        tau = np.asarray(evaluator.circuit.derivative_time_constant(codes), dtype=float)
        tau = np.broadcast_to(tau, kp.shape).copy()
    else:
        tau = kd / evaluator.channel.derivative_n
    tau[~(tau > 0)] = evaluator.channel.dt
    return kp, ki, kd, tau


def grid_check(evaluator, codes, *, horizon=None, n_time=4000, pade_order=PADE_ORDER,
               chunk=1024):
    """The main :func:`linear_check` figures of many codes, vectorised (for whole grids).

    The same loop as :func:`linear_check`, but the closed loop is assembled here by hand for a
    batch of controllers and its step responses are the exact discretisation (matrix
    exponential, the step held constant) at ``n_time`` points over the horizon; the
    frequency figures use the same exact ``L(jw)``. The tests check it against
    :func:`linear_check` (python-control) code by code.

    Parameters
    ----------
    evaluator : tb.bridge.evaluation.Evaluator
    codes : array_like of int, shape (b, 3)
    horizon : float, optional
        Default :data:`HORIZON_WINDOWS` windows.
    n_time : int
        Time steps of the step simulations.
    pade_order : int
    chunk : int
        Codes per batch (memory).

    Returns
    -------
    dict of numpy.ndarray, shape (b,)
        ``stable``, ``overshoot_pct``, ``settling_time_s`` (inf when outside the band at the
        end), ``iae`` (V s), ``steady_state_error``, ``load_iae``, ``ms``; NaN for the
        time-domain figures of unstable loops.

    Raises
    ------
    ValueError
        A plant with direct feedthrough (the batch assembly assumes a strictly proper one).
    """
    import scipy.linalg
    codes = np.asarray(codes, dtype=int).reshape(-1, 3)
    window = evaluator.window_ticks * evaluator.tick_seconds
    horizon = HORIZON_WINDOWS * window if horizon is None else float(horizon)
    sy = loop_systems(evaluator, (0, 0, 0), pade_order=pade_order)
    lp, g = sy["plant"], sy["G"]
    ag, bg, cg, dg = (np.asarray(m, dtype=float) for m in (g.A, g.B, g.C, g.D))
    if np.any(dg != 0):
        raise ValueError("grid_check needs a strictly proper plant (no direct feedthrough)")
    n = ag.shape[0]
    step = evaluator.channel.v_final - evaluator.channel.v_initial
    dt = horizon / n_time
    t = dt * np.arange(1, n_time + 1)
    kp_all, ki_all, kd_all, tau_all = _all_gains(evaluator, codes)
    out = {k: np.empty(len(codes)) for k in ("overshoot_pct", "settling_time_s", "iae",
                                              "steady_state_error", "load_iae", "ms")}
    out["stable"] = np.empty(len(codes), dtype=bool)
    fast, slow = lp.time_scales()
    lo, hi = math.log10(1e-3 / slow), math.log10(1e3 / min(fast, float(tau_all.min())))
    w = np.logspace(lo, hi, max(200, int((hi - lo) * _PER_DECADE)))
    gw = lp.freq(w)
    for lo in range(0, len(codes), chunk):
        sl = slice(lo, lo + chunk)
        kp, ki, kd, tau = kp_all[sl], ki_all[sl], kd_all[sl], tau_all[sl]
        b = len(kp)
        m = n + 2
        A = np.zeros((b, m + 2, m + 2))
        dc = kp + kd / tau
        # plant rows: x' = Ag x + Bg (xi - kd/tau xf + dc (r - Cg x)) (+ Bg d)
        A[:, :n, :n] = ag[None] - dc[:, None, None] * (bg @ cg)[None]
        A[:, :n, n] = bg[:, 0][None]
        A[:, :n, n + 1] = -(kd / tau)[:, None] * bg[:, 0][None]
        A[:, :n, m] = dc[:, None] * bg[:, 0][None]        # the set point r
        A[:, :n, m + 1] = bg[:, 0][None]                  # the load disturbance d
        # integrator xi' = ki (r - Cg x); without Ki a decoupled, stable, unexcited mode
        A[:, n, :n] = -ki[:, None] * cg[0][None]
        A[:, n, n] = np.where(ki > 0, 0.0, -1.0)
        A[:, n, m] = ki
        # derivative filter xf' = (r - Cg x - xf) / tau
        A[:, n + 1, :n] = -cg[0][None] / tau[:, None]
        A[:, n + 1, n + 1] = -1.0 / tau
        A[:, n + 1, m] = 1.0 / tau
        eig = np.linalg.eigvals(A[:, :m, :m])
        stable = np.all(eig.real < 0, axis=1)
        phi = scipy.linalg.expm(A * dt)
        ad, bd = phi[:, :m, :m], phi[:, :m, m:]
        # the two experiments side by side: (set point 1, no load) and (no set point, load 1)
        x = np.zeros((b, m, 2))
        y = np.empty((b, n_time, 2))
        for k in range(n_time):
            x = ad @ x + bd
            y[:, k] = np.einsum("j,bjc->bc", cg[0], x[:, :n])
        e = 1.0 - y[..., 0]
        band = np.abs(e) > SETTLING
        last = np.where(band.any(1), n_time - 1 - np.argmax(band[:, ::-1], axis=1), -1)
        settle = np.where(last < 0, 0.0, np.where(last == n_time - 1, np.inf, t[last]))
        ysp = y[..., 0]
        c_w = kp[:, None] + ki[:, None] / (1j * w[None]) + \
            kd[:, None] * 1j * w[None] / (tau[:, None] * 1j * w[None] + 1.0)
        ms = np.max(1.0 / np.abs(1.0 + c_w * gw[None]), axis=1)
        # T(0): 1 with integral action, kp G(0) / (1 + kp G(0)) without
        g0 = lp.dc_gain()
        sse = np.where(ki > 0, 0.0, 1.0 - kp * g0 / (1.0 + kp * g0)) if math.isfinite(g0) \
            else np.zeros(b)
        nan = np.where(stable, 1.0, np.nan)
        out["overshoot_pct"][sl] = nan * np.maximum(0.0, ysp.max(1) - 1.0) * 100.0
        out["settling_time_s"][sl] = nan * settle
        out["iae"][sl] = nan * np.trapezoid(np.abs(np.concatenate(
            [np.ones((b, 1)), e], 1)), dx=dt, axis=1) * abs(step)
        out["steady_state_error"][sl] = nan * sse
        out["load_iae"][sl] = nan * np.trapezoid(np.abs(np.concatenate(
            [np.zeros((b, 1)), y[..., 1]], 1)), dx=dt, axis=1)
        out["ms"][sl] = ms
        out["stable"][sl] = stable
    return out
