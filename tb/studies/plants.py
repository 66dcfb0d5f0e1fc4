"""Plant specs of ``swarmpid tune`` and ``swarmpid sweep``: the channel presets and ``tf:`` plants.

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
      Two plant classes, detected from the poles, get a design-based rule instead (ZN's
      rules put their well-damped region outside the grid: ``T_sum = 2/(zeta wn)`` of a lightly
      damped pair makes ``Kp_max / T_sum`` far too small a Ki, and the reaction curve of an
      integrating plant is erratic). Both cancel the dominant dynamics with the PID's zeros
      and set the remaining loop ``L = k g / (s (1 + Sigma s))`` to the technical (modulus)
      optimum ``k g Sigma = 1/2`` (closed-loop damping 0.7), where ``Sigma`` holds the
      derivative filter ``tau = Kd / N`` (``N`` = the channel's ``derivative_n``) and the lags
      and dead time left uncancelled; the top codes are ``RANGE_FACTOR`` (2) x the design, so
      it sits mid-range:

      - **pair-cancelling rule**: a complex pole pair with ``zeta < LIGHT_ZETA`` (the least
        damped one; ``wn`` its natural frequency): the zeros ``Kd (s^2 + 2 zeta wn s + wn^2)``
        cancel it, ``Kd = Ki / wn^2``, ``Kp = 2 zeta Ki / wn`` and ``Ki`` solves
        ``|K_dc| Ki (Ki / (N wn^2) + T_rest) = 1/2`` (``T_rest``: ``T_sum`` less the pair's
        ``2 / (zeta wn)``, i.e. the other lags plus the dead time);
      - **integrating PD rule**: exactly one pole at the origin and at least one lag, all
        real (velocity gain ``K_v``, largest lag ``T1``, the smaller lags plus the dead time
        counted as a dead time ``theta`` as in SIMC; a bare ``K_v / s`` keeps the ZN rule):
        ``Kd = Kp T1`` puts the derivative's zero on ``T1``, ``Kp`` solves
        ``K_v Kp (Kp T1 / N + theta) = 1/2`` and ``Ki = K_v Kp^2 / 4`` (SIMC's integral time
        ``4 (tau_c + theta) = 4 / (K_v Kp)``). Known limit: where ``Kp > N`` (``K_v T1 <
        1 / (2 N)`` without dead time) the filter ``tau = Kp T1 / N`` is slower than the lag
        it should cancel, and the design is bound by the filter, not the plant.

      The window rule is the same for all. Any ``--k*-max`` given replaces its rule value. An
      open-loop unstable plant needs all three options.
"""

from dataclasses import replace
import math

import numpy as np

from analog_models.channels import Channel, GainRanges
from analog_models.closed_loop import LinearActuator, V_MID
from analog_models.lti_plant import LtiPlant
from tb.bridge.evaluation import CHANNEL_NAMES, channel_preset
from tb.studies.baselines import (loop_plant, reaction_curve, ultimate_gain, zn_step_rule,
                                  zn_ultimate_rule)

__all__ = ["parse_plant", "parse_tf", "tf_channel", "MAX_TF_ORDER", "MAX_WINDOW_FACTOR",
           "MAX_WINDOW_SAMPLES", "TF_STEPS"]

#: Samples per step experiment of a ``tf:`` plant.
TF_STEPS = 2000
#: Highest denominator degree of a ``tf:`` plant: the roots of a polynomial lose accuracy as
#: eps^(1/n) for a root of multiplicity n (those of (s+1)^10 are already 5 % off, of
#: (s+1)^40 on the wrong side of the axis), and a tuner's three gains cannot shape more.
MAX_TF_ORDER = 10
#: Longest ``--window`` of a ``tf:`` plant, as a multiple of its default window (4 T_sum):
#: beyond it the whole response falls into the first of the window's TF_STEPS samples.
MAX_WINDOW_FACTOR = 100
#: Most samples in a channel preset's ``--window`` (its dt is fixed): 10x the presets' 2000
#: (a 20000-sample tune takes ~20 s and ~0.8 GB; the fitness experiments hold every sample).
MAX_WINDOW_SAMPLES = 20000
#: Pair-cancelling rule: a plant whose least damped complex pole pair has ``zeta`` below this
#: gets it (module docstring). Chosen on the FIT half of ``plant_family(2026, 48)``
#: (``benchmarks/bench_objective.py``): 0.6, which also takes the ``complex`` kind (zeta
#: 0.49 there), scored the same sum of goal fractions as 0.3, so the rule stays on the lightly
#: damped pairs (zeta <= 0.25 in the family) and the other kinds keep the ZN rule.
LIGHT_ZETA = 0.3
#: The pair-cancelling and integrating PD rules' top codes are this multiple of the design's
#: gains (the design sits mid-range).
RANGE_FACTOR = 2.0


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
    if len(den) - 1 > MAX_TF_ORDER:
        raise ValueError(f"plant tf: of order {len(den) - 1}: at most order {MAX_TF_ORDER} (the "
                         f"roots of higher-order polynomials are not computed accurately)")
    return num, den, delay


def _time_sum(poles, delay):
    tcs = [1.0 / abs(p.real) for p in poles if abs(p.real) > 1e-9 * max(1.0, abs(p))]
    return sum(tcs) + delay


def _step_target(num, den, k_dc, finite, t_sum):
    """The step experiment's final value and the rule that set it (module docstring)."""
    if finite:
        step, step_rule = 0.4 * V_MID * abs(k_dc), "0.4 x 2.5 V x |K_dc|"
    else:
        # one integrator: the distance covered in T_sum at 40 % of the rail
        k_vel = None
        if den[-1] == 0 and len(den) > 1 and den[-2] != 0:
            k_vel = num[-1] / den[-2]
        if k_vel is not None and k_vel > 0 and t_sum > 0:
            step = 0.4 * V_MID * k_vel * t_sum
            step_rule = "0.4 x 2.5 V x K_v x T_sum (integrating)"
        else:
            step, step_rule = 1.0, "unit step"
    if not (step > 0 and math.isfinite(step)):
        step, step_rule = 1.0, "unit step"
    return step, step_rule


def _least_damped_pair(poles):
    """``(wn, zeta)`` of the least damped complex pole pair, or None (real poles only)."""
    best = None
    for p in poles:
        if p.imag > 1e-9 * abs(p):
            wn = abs(p)
            zeta = -p.real / wn
            if best is None or zeta < best[1]:
                best = (wn, zeta)
    return best


def _optimum_gain(k, t_d, theta, n_d):
    """Loop gain ``g`` of the technical (modulus) optimum of ``L = k g / (s (1 + Sigma s))``.

    ``Sigma = g t_d / N + theta`` (the derivative filter ``tau = Kd / N`` with ``Kd = g t_d``,
    plus the lags and dead time the controller does not cancel): ``k g Sigma = 1/2``, the
    positive root of ``(k t_d / N) g^2 + k theta g - 1/2 = 0``.
    """
    a = k * t_d / n_d
    b = k * theta
    if a > 0:
        return (-b + math.sqrt(b * b + 2.0 * a)) / (2.0 * a)
    return 0.5 / b if b > 0 else None


def _pair_cancelling_ranges(poles, k_dc, delay, n_d):
    """Rule ranges for a lightly damped pair (module docstring: pair-cancelling rule), or None."""
    pair = _least_damped_pair(poles)
    if pair is None or not pair[1] < LIGHT_ZETA:
        return None
    wn, zeta = pair
    # the lags and dead time the PID's zeros do not cancel (the pair counted once)
    rest = max(_time_sum(poles, delay) - 2.0 / (zeta * wn), 0.0)
    # zeros on the pair: Kd (s^2 + 2 zeta wn s + wn^2) / s, so L = |K| Ki / (s (1 + tau s)...)
    # with Kd = Ki / wn^2
    ki = _optimum_gain(abs(k_dc), 1.0 / wn ** 2, rest, n_d)
    design = (2.0 * zeta * ki / wn, ki, ki / wn ** 2)
    return ([RANGE_FACTOR * g for g in design],
            f"pair-cancelling rule (zeta {zeta:.3g} < {LIGHT_ZETA:g}, wn {wn:.4g} rad/s, "
            f"T_rest {rest:.4g} s): {RANGE_FACTOR:g} x (2 zeta Ki/wn, Ki, Ki/wn^2), "
            f"|K| Ki (Ki/(N wn^2) + T_rest) = 1/2")


def _integrating_ranges(poles, k_vel, delay, n_d):
    """Rule ranges for one integrator with lags (module docstring: integrating PD rule)."""
    at_origin = np.abs(poles) <= 1e-9 * max(1.0, float(np.max(np.abs(poles))))
    if int(np.sum(at_origin)) != 1 or np.any(np.abs(poles[~at_origin].imag) > 0):
        return None
    if k_vel is None or not (k_vel > 0 and math.isfinite(k_vel)):
        return None
    taus = sorted((1.0 / abs(p.real) for p in poles[~at_origin]), reverse=True)
    if not taus:
        return None              # a bare integrator (with dead time): nothing for Kd to cancel
    t_1 = taus[0]
    theta = sum(taus[1:]) + delay            # SIMC: the smaller lags count as dead time
    # the derivative's zero cancels the lag T1 (Kd = Kp T1): L = Kp K_v e^(-theta s) /
    # (s (1 + tau s)) with tau = Kd/N = Kp T1/N; technical optimum K_v Kp (Kp T1/N + theta) = 1/2
    kp = _optimum_gain(k_vel, t_1, theta, n_d)
    # SIMC's integral time 4 (tau_c + theta) = 4 / (K_v Kp)
    design = (kp, k_vel * kp ** 2 / 4.0, kp * t_1)
    return ([RANGE_FACTOR * g for g in design],
            f"integrating PD rule (K_v {k_vel:.4g}, T1 {t_1:.4g} s, theta {theta:.4g} s): "
            f"{RANGE_FACTOR:g} x (Kp, K_v Kp^2/4, Kp T1), K_v Kp (Kp T1/N + theta) = 1/2")


def _velocity_gain(num, den):
    """``K_v = lim s G(s)`` for a plant with one pole at the origin (den[-1] == 0), else None."""
    if num is None or den is None or len(den) < 2 or den[-1] != 0 or den[-2] == 0:
        return None
    return num[-1] / den[-2]


def _rule_ranges(ch, label, poles, k_dc, finite, t_i, *, num=None, den=None, delay=0.0):
    """Rule values of ``(kp_max, ki_max, kd_max)`` and what rule gave them (module docstring)."""
    if np.any(poles.real > 1e-9):
        raise ValueError(f"plant {label} is open-loop unstable: no default gain "
                         f"ranges; give --kp-max, --ki-max and --kd-max")
    if finite:
        pair = _pair_cancelling_ranges(poles, k_dc, delay, ch.derivative_n)
        if pair is not None:
            return pair
    else:
        integ = _integrating_ranges(poles, _velocity_gain(num, den), delay,
                                    ch.derivative_n)
        if integ is not None:
            return integ
    zn, how = _zn_estimate(ch)
    if zn is not None:
        return [2.0 * zn[0], 2.0 * zn[0] / t_i, 2.0 * zn[2]], f"2 x ZN ({how}), Ki = Kp/T_sum"
    if finite:
        # no dead time and no ultimate gain (e.g. first order): 2 x Kuhn's fast T-sum rule
        kp = 2.0 * 2.0 / abs(k_dc)
        return ([kp, kp / t_i, 2.0 * (2.0 / abs(k_dc)) * 0.194 * t_i],
                f"2 x Kuhn's fast T-sum rule ({how} for ZN)")
    raise ValueError(f"plant {label}: no rule for the default gain ranges "
                     f"({how}); give --kp-max, --ki-max and --kd-max")


def tf_channel(num, den, delay=0.0, *, window=None, ranges=None, name=None):
    """A :class:`~analog_models.channels.Channel` for a transfer-function plant.

    Parameters
    ----------
    num, den : sequence of float
        Coefficients in descending powers of ``s``.
    delay : float
        Input dead time (s).
    window : float, optional
        Step-experiment length (s); default ``4 T_sum`` (module docstring).
    ranges : tuple, optional
        ``(kp_max, ki_max, kd_max)`` with None for the rule value.
    name : str, optional
        The channel's name (default ``"tf"``).

    Returns
    -------
    Channel
        Its :attr:`notes` say which rule set what.

    Raises
    ------
    ValueError
        A plant the rules cannot take (negative DC gain, zero at ``s = 0``, open-loop
        unstable without all three ranges); one-line messages.
    """
    # python-control takes ~2 s to import and only tf: plants need it
    import control
    label = name or "tf"
    plant = LtiPlant(control.tf(num, den), dead_time=delay)
    lm = plant.linear_model()
    poles = lm.poles()
    stable = bool(np.all(poles.real < -1e-12))
    k_dc = lm.dc_gain()
    if stable and k_dc < 0:
        raise ValueError(f"plant {label} has a negative DC gain ({k_dc:.4g}): the chip's "
                         f"gains are >= 0, negate NUM")
    if math.isfinite(k_dc) and k_dc == 0:
        raise ValueError(f"plant {label} has a zero at s = 0: it cannot hold a step")
    finite = math.isfinite(k_dc) and abs(k_dc) < 1e12
    t_sum = _time_sum(poles, delay)
    step, step_rule = _step_target(list(num), list(den), k_dc, finite, t_sum)
    window_rule = "given" if window is not None else ("4 T_sum" if t_sum > 0 else "default")
    default_window = 4.0 * t_sum if t_sum > 0 else 1.0
    if window is None:
        window = default_window
    elif window > MAX_WINDOW_FACTOR * default_window:
        raise ValueError(f"--window must be at most {MAX_WINDOW_FACTOR} x the plant's default "
                         f"window ({MAX_WINDOW_FACTOR * default_window:.4g} s) for {label}, "
                         f"not {window:g}")
    dt = window / TF_STEPS
    notes = [f"step 0 -> {step:.4g} ({step_rule})",
             f"window {window:.4g} s ({window_rule}), "
             f"dt {dt:.4g} s"]
    # a placeholder range to build the channel the ZN rule is computed on
    placeholder = GainRanges(1.0, 1.0, 1.0)
    ch = Channel(name=label, plant=plant,
                 actuator=LinearActuator(1.0, 0.0, -V_MID, V_MID), dt=dt, n_steps=TF_STEPS,
                 v_initial=0.0, v_final=float(step), ranges=placeholder)
    given = [None, None, None] if ranges is None else list(ranges)
    if any(g is None for g in given):
        t_i = t_sum if t_sum > 0 else window / 4.0
        rule, what = _rule_ranges(ch, label, poles, k_dc, finite, t_i, num=list(num),
                                  den=list(den), delay=delay)
        notes.append(f"gain ranges: {what}: kp {rule[0]:.4g}, ki {rule[1]:.4g}, "
                     f"kd {rule[2]:.4g}" + (" (some given)" if any(g is not None for g in given)
                                            else ""))
        given = [r if g is None else g for g, r in zip(given, rule)]
    top = 15
    return replace(ch, ranges=GainRanges(given[0] / top, given[1] / top, given[2] / top),
                   notes="; ".join(notes))


def _zn_estimate(channel):
    """ZN PID gains of a channel: ultimate-gain rule if available, else reaction curve."""
    try:
        res = ultimate_gain(loop_plant(channel))
    except (ValueError, np.linalg.LinAlgError):
        res = None
    if res is not None:
        return zn_ultimate_rule(*res), "ultimate gain"
    try:
        rc = reaction_curve(channel)
        # An apparent dead time under half a sample is not resolved by the sampled step
        # experiment: for a first-order lag the tangent construction gives ~1e-19 s of
        # rounding, and ZN's 1.2 / (R L) would then make kp_max ~1e19.
        if rc["L"] > 0.5 * channel.dt and rc["R"] > 0:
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
        if window / ch.dt > MAX_WINDOW_SAMPLES:
            raise ValueError(f"--window must be at most {MAX_WINDOW_SAMPLES} samples "
                             f"({MAX_WINDOW_SAMPLES * ch.dt:g} s) for {spec}, not {window:g}")
        n = int(round(window / ch.dt))
        if n < 10:
            raise ValueError(f"--window must be at least 10 samples ({10 * ch.dt:g} s) for "
                             f"{spec}, not {window:g}")
        ch = replace(ch, n_steps=n)
    return ch
