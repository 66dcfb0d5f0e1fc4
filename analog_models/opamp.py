"""Behavioural model of the micropower CMOS op-amp used in every analog stage of the chip.

All four op-amps of the PID circuit (paper Fig. 3) and the amplifiers of the analog front end
are this op-amp. It runs from the chip's single 0-5 V supply; the signal ground is the mid-rail
``V_MID = 2.5 V`` (docs/architecture.md), and voltages passed to the helpers below are relative
to ``V_MID`` unless a name says ``absolute``.

Modelled non-idealities
-----------------------
* finite open-loop gain ``A0`` and a single dominant pole (gain-bandwidth product ``GBW``),
* slew-rate limit,
* output saturation at the rails minus an output headroom,
* input offset voltage,
* a supply-current model with **adaptive biasing** (the paper's AFE "incorporates adaptive
  biasing to ensure low power"): the bias current follows the slew demand of the signal with a
  floor, compared with a fixed bias sized for the full slew rate.

The default parameters are those of the TI OPA333 (micropower, zero-drift CMOS, 1.8-5.5 V,
first released 2008, automotive version 2010) -- a typical 2010s micropower CMOS op-amp. A
zero-drift (auto-zero) part is chosen on purpose: the integrators of the PID may sit behind an
input attenuator (see :mod:`analog_models.pid_circuit`), which multiplies the input-referred
offset, so a microvolt-level offset is what keeps the steady-state error small.

This module also holds the small argument-validation helpers shared by the circuit-block modules
(``banks``, ``pid_circuit``, ``comparator``, ``delta_sigma``, ``pwm_driver``).
"""

from __future__ import annotations

import math

import numpy as np

from .validation import (check_dt as _check_dt, check_real as _check_real,
                         float_array as _as_float_array, format_value as _fmt)

__all__ = ["V_DD", "V_SS", "V_MID", "OpAmp"]

#: Chip supply (V). Paper Table 1: every channel swings 0-5 V.
V_DD = 5.0
#: Negative supply / ground (V).
V_SS = 0.0
#: Mid-rail signal ground (V), docs/architecture.md.
V_MID = 2.5


# --------------------------------------------------------------------------------------------
# the op-amp
# --------------------------------------------------------------------------------------------

class OpAmp:
    """Micropower single-supply CMOS op-amp: finite gain, one pole, slew, rails, offset, bias.

    Open-loop model (relative to ``V_MID``)::

        dv_o/dt = omega_p * (A0 * (v_plus - v_minus + v_os) - v_o),   omega_p = 2*pi*GBW / A0

    followed by the slew-rate limit ``|dv_o/dt| <= SR`` and the output clamp
    ``v_o in [V_SS + headroom, V_DD - headroom] - V_MID``. The input is assumed ideal
    (infinite impedance, rail-to-rail common mode) and the output impedance zero.

    Parameters
    ----------
    a0 : float
        DC open-loop gain (V/V). Default ``10**(130/20) = 3.16e6`` (130 dB, OPA333 typical).
    gbw : float
        Gain-bandwidth product (Hz). Default 350 kHz (OPA333 typical).
    slew_rate : float
        Slew rate (V/s). Default 0.16 V/us = 1.6e5 V/s (OPA333 typical).
    headroom : float
        Output swing limit from each rail (V). Default 50 mV (OPA333: "rail-to-rail output that
        swings within 50 mV of the rails").
    offset : float
        Input offset voltage (V), added to the non-inverting input. Default 0 (nominal part);
        OPA333 maximum is 10 uV -- pass e.g. ``10e-6`` for a worst-case study.
    input_bias_current : float
        Current into each input pin (A), ``|I_b| <= 1 uA``. Default 0 (nominal part). The
        OPA333 datasheet gives +-70 pA typical, +-200 pA maximum at 25 C (most of it the
        packaged part's input ESD-diode leakage); see :class:`~analog_models.pid_circuit.
        PidSimulator` for where it acts in the PID stages.
    quiescent_current : float
        Supply current with the fixed (static) bias (A). Default 17 uA (OPA333 typical). The
        fixed bias is sized to support the full slew rate ``slew_rate`` at all times.
    bias_floor : float
        Adaptive biasing: minimum bias as a fraction of ``quiescent_current``. Default 0.1,
        chosen because in weak inversion the GBW scales with the bias current, and 10 % keeps a
        35 kHz GBW -- still two decades above the control loops' bandwidths (<~ 300 Hz).
    bias_margin : float
        Adaptive biasing: the bias follows ``bias_margin`` times the slew demand
        ``|dv/dt| / slew_rate`` so the amplifier is never slew-starved. Default 2, chosen (a
        2x margin over the instantaneous demand; the adaptive-biasing principle is that of
        Degrauwe et al., "Adaptive biasing CMOS amplifiers", IEEE JSSC 1982).
    v_dd : float
        Supply voltage (V), in the op-amp's 1.8-5.5 V range. Default 5.0 (:data:`V_DD`).

    Attributes
    ----------
    a0, gbw, slew_rate, headroom, offset, input_bias_current, quiescent_current, bias_floor, \
bias_margin, v_dd : float
        The parameters above.
    v_mid : float
        Signal ground ``v_dd / 2`` (V).
    omega_t : float
        Unity-gain angular frequency ``2*pi*gbw`` (rad/s).
    omega_p : float
        Open-loop pole ``omega_t / a0`` (rad/s).
    rails : tuple of float
        Output limits relative to ``v_mid``: ``(-(v_mid - headroom), v_mid - headroom)``,
        i.e. (-2.45, +2.45) V by default.
    rails_absolute : tuple of float
        Output limits in absolute volts, (0.05, 4.95) V by default.

    Raises
    ------
    TypeError
        If a parameter is not a real number.
    ValueError
        If a parameter is out of range (``a0 > 1``, ``gbw``, ``slew_rate``,
        ``quiescent_current`` > 0, ``0 <= headroom < v_dd/2``, ``|offset| <= 0.1 V``,
        ``|input_bias_current| <= 1e-6 A``, ``0 < bias_floor <= 1``, ``bias_margin >= 1``, ``1.8 <= v_dd <= 5.5``).
    """

    def __init__(self, a0=10.0 ** (130.0 / 20.0), gbw=350e3, slew_rate=0.16e6, headroom=0.05,
                 offset=0.0, quiescent_current=17e-6, bias_floor=0.1, bias_margin=2.0,
                 v_dd=V_DD, input_bias_current=0.0):
        o = "OpAmp"
        self.v_dd = _check_real(o, "v_dd", v_dd, minimum=1.8, maximum=5.5)
        self.a0 = _check_real(o, "a0", a0, minimum=1.0, min_open=True)
        self.gbw = _check_real(o, "gbw", gbw, minimum=0.0, min_open=True)
        self.slew_rate = _check_real(o, "slew_rate", slew_rate, minimum=0.0, min_open=True)
        self.headroom = _check_real(o, "headroom", headroom, minimum=0.0,
                                    maximum=self.v_dd / 2, max_open=True)
        self.offset = _check_real(o, "offset", offset, minimum=-0.1, maximum=0.1)
        self.input_bias_current = _check_real(o, "input_bias_current", input_bias_current,
                                              minimum=-1e-6, maximum=1e-6)
        self.quiescent_current = _check_real(o, "quiescent_current", quiescent_current,
                                             minimum=0.0, min_open=True)
        self.bias_floor = _check_real(o, "bias_floor", bias_floor, minimum=0.0, maximum=1.0,
                                      min_open=True)
        self.bias_margin = _check_real(o, "bias_margin", bias_margin, minimum=1.0)
        self.v_mid = self.v_dd / 2.0
        self.omega_t = 2.0 * math.pi * self.gbw
        self.omega_p = self.omega_t / self.a0
        swing = self.v_mid - self.headroom
        self.rails = (-swing, swing)
        self.rails_absolute = (self.headroom, self.v_dd - self.headroom)

    def __repr__(self):
        return (f"OpAmp(a0={self.a0:g}, gbw={self.gbw:g}, slew_rate={self.slew_rate:g}, "
                f"headroom={self.headroom:g}, offset={self.offset:g}, "
                f"input_bias_current={self.input_bias_current:g}, "
                f"quiescent_current={self.quiescent_current:g})")

    # ---------------------------------------------------------------- closed-form helpers
    def inverting_gain(self, r1, r2):
        """DC gain of an inverting amplifier with finite ``A0``.

        ``G = -(R2/R1) / (1 + (1 + R2/R1) / A0)``. Vectorised over ``r1``, ``r2`` (ohm).
        """
        r1 = np.asarray(r1, dtype=float)
        r2 = np.asarray(r2, dtype=float)
        ideal = r2 / r1
        return -ideal / (1.0 + (1.0 + ideal) / self.a0)

    def noninverting_gain(self, r1, r2):
        """DC gain of a non-inverting amplifier ``(1 + R2/R1) / (1 + (1 + R2/R1)/A0)``."""
        ng = 1.0 + np.asarray(r2, dtype=float) / np.asarray(r1, dtype=float)
        return ng / (1.0 + ng / self.a0)

    def closed_loop_bandwidth(self, noise_gain):
        """-3 dB bandwidth (Hz) of a stage with the given noise gain ``1/beta``.

        Exact for the single-pole model: ``f = (GBW/A0) * (1 + A0/noise_gain)``, which is
        ``~ GBW / noise_gain`` for large ``A0``.
        """
        ng = np.asarray(noise_gain, dtype=float)
        return (self.gbw / self.a0) * (1.0 + self.a0 / ng)

    def full_power_bandwidth(self, amplitude):
        """Highest sine frequency (Hz) of the given peak amplitude (V) before slewing."""
        return self.slew_rate / (2.0 * math.pi * np.asarray(amplitude, dtype=float))

    def clip(self, v, *, absolute=False):
        """Clamp output voltages to the rails (relative to ``v_mid`` unless ``absolute``)."""
        lo, hi = self.rails_absolute if absolute else self.rails
        return np.clip(np.asarray(v, dtype=float), lo, hi)

    # ---------------------------------------------------------------- time-domain stage
    def simulate_inverting(self, v_in, dt, r1, r2, *, v0=0.0):
        """Time-step an inverting amplifier (R1 input, R2 feedback) with all the limits.

        Step rule (input held constant over each step, zero-order hold):

        1. exact single-pole update of the output ``v_o`` (the op-amp's only state) over ``dt``:
           ``v_lin = v_ss + (v_o - v_ss) * exp(-dt/tau)`` with
           ``tau = 1 / (omega_p (1 + A0 beta))``, ``beta = R1/(R1+R2)`` and
           ``v_ss = A0 (v_os - (1-beta) v_in) / (1 + A0 beta)``;
        2. slew limit: the change is clamped to ``+-slew_rate * dt``;
        3. rail clamp to :attr:`rails`.

        Parameters
        ----------
        v_in : array_like, shape (..., T)
            Input samples relative to ``v_mid`` (V), one per step.
        dt : float
            Step (s).
        r1, r2 : float
            Input and feedback resistors (ohm).
        v0 : float or array_like
            Output at ``t = 0`` (V, relative), broadcast over the leading axes.

        Returns
        -------
        numpy.ndarray, shape (..., T)
            ``v_out[k]`` is the output at ``t = k*dt`` (``v_out[0] = v0``; the response to
            ``v_in[k]`` appears from ``v_out[k+1]`` on), the same convention as
            :func:`scipy.signal.dlsim`.
        """
        o = "OpAmp"
        dt = _check_dt(o, dt)
        r1 = _check_real(o, "r1", r1, minimum=0.0, min_open=True)
        r2 = _check_real(o, "r2", r2, minimum=0.0, min_open=True)
        v_in = _as_float_array(o, "v_in", v_in)
        if v_in.ndim == 0:
            v_in = v_in[None]
        beta = r1 / (r1 + r2)
        rate = self.omega_p * (1.0 + self.a0 * beta)
        phi = math.exp(-rate * dt)
        v_ss = self.a0 * (self.offset - (1.0 - beta) * v_in) / (1.0 + self.a0 * beta)
        lo, hi = self.rails
        step = self.slew_rate * dt
        out = np.empty_like(v_in)
        v = np.broadcast_to(np.asarray(v0, dtype=float), v_in.shape[:-1]).copy()
        for k in range(v_in.shape[-1]):
            out[..., k] = v
            v_lin = v_ss[..., k] + (v - v_ss[..., k]) * phi
            v = np.clip(v + np.clip(v_lin - v, -step, step), lo, hi)
        return out

    # ---------------------------------------------------------------- supply current / power
    def supply_current(self, waveform, dt, *, adaptive=True):
        """Supply current (A) drawn while the output follows ``waveform``.

        Fixed biasing: ``I = quiescent_current`` always (sized for the full slew rate).
        Adaptive biasing: the tail/bias current follows the slew demand with a margin and a
        floor, ``I = I_q * clip(bias_margin * |dv/dt| / slew_rate, bias_floor, 1)``, with
        ``dv/dt`` from :func:`numpy.gradient` along the last axis. The cap at ``I_q`` keeps the
        same maximum slew rate as the fixed bias, so the comparison is like for like. Load
        current is not included (it is the same for both schemes). The bias is assumed to
        follow the demand instantly, and the dynamic models keep the nominal GBW and slew
        rate; at the floor a weak-inversion GBW would drop to ~``bias_floor * gbw`` (35 kHz),
        still far above the loops' bandwidths.

        Parameters
        ----------
        waveform : array_like, shape (..., T)
            Output voltage samples (V; absolute or relative, only the slope matters).
        dt : float
            Sample spacing (s).
        adaptive : bool
            Adaptive (default) or fixed biasing.

        Returns
        -------
        numpy.ndarray, shape (..., T)
        """
        o = "OpAmp"
        dt = _check_dt(o, dt)
        v = _as_float_array(o, "waveform", waveform)
        if v.ndim == 0 or v.shape[-1] < 2:
            raise ValueError(f"OpAmp waveform must have at least 2 samples, not {_fmt(v)}")
        if not adaptive:
            return np.full(v.shape, self.quiescent_current)
        slope = np.abs(np.gradient(v, dt, axis=-1))
        demand = self.bias_margin * slope / self.slew_rate
        return self.quiescent_current * np.clip(demand, self.bias_floor, 1.0)

    def supply_power(self, waveform, dt, *, adaptive=True):
        """Average supply power (W) ``v_dd * mean(supply_current)`` over the last axis."""
        return self.v_dd * np.mean(self.supply_current(waveform, dt, adaptive=adaptive),
                                   axis=-1)
