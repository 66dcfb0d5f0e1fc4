"""Analog ramp-comparator PWM driver and its output bridge (paper: "the analog version of the
PWM driver, therefore eliminating digital blocks").

A ramp (sawtooth) generator at ``frequency`` and a comparator turn the PID output ``u``
(relative to ``V_MID``) into a duty cycle:

* ``mode="bipolar"`` (H-bridge, DC motor / gyro axis): the ramp spans ``V_MID +- u_fs``;
  ``d = clip(0.5 + u / (2 u_fs), 0, 1)``; two-level (bipolar) switching of a full bridge,
  ``v_load = +V_s`` during the on-time and ``-V_s`` during the off-time, minus the drop of the
  two conducting switches ``2 R_on i_load``.
* ``mode="unipolar"`` (heater): the ramp spans ``V_MID .. V_MID + u_fs``;
  ``d = clip(u / u_fs, 0, 1)``; one low-side switch, ``v_load = V_s - R_on i_load`` on,
  ``0`` off (resistive load, no freewheeling current).

Trailing-edge modulation: within each period the output is on while the ramp (rising from 0 to
1 over the period) is below ``d``. Two models, selectable with ``model``:

* ``"switched"`` -- the instantaneous bridge voltage at arbitrary times (naturally sampled:
  ``u`` is compared with the ramp at each time given), for short waveform views at a fine step;
* ``"averaged"`` -- the period-mean load voltage ``d V_on + (1 - d) V_off``, for long runs
  (the plant's electrical/thermal time constants are far longer than 50 us).

Defaults: ``frequency = 20 kHz`` (chosen: above the audio band so the motor does not whine, and
low enough for a micropower ramp comparator); ``u_fs = 2.45 V`` (the PID's output swing, so the
full PID range maps to the full duty range); ``v_supply = 5 V`` (the robot's single supply);
``r_on = 0.5 ohm`` per switch (chosen, conservative: small integrated H-bridges of the
DRV8833 class are specified at a few hundred mOhm for the high- plus low-side path).
"""

from __future__ import annotations

import numpy as np

from .validation import (check_choice as _check_choice, check_real as _check_real,
                         float_array as _as_float_array, format_value as _fmt)

__all__ = ["PwmDriver"]


class PwmDriver:
    """Ramp-comparator PWM driving an H-bridge (bipolar) or a low-side switch (unipolar).

    Parameters
    ----------
    mode : {"bipolar", "unipolar"}
        Duty mapping and bridge type (see module docstring). Default ``"bipolar"``.
    frequency : float
        PWM (ramp) frequency (Hz), > 0. Default 20 kHz.
    u_fs : float
        Input full scale (V relative to ``V_MID``), > 0. Default 2.45 V.
    v_supply : float
        Bridge supply (V), > 0. Default 5 V.
    r_on : float
        On-resistance of one bridge switch (ohm), >= 0. Default 0.5 ohm.
    model : {"averaged", "switched"}
        Which model :meth:`output` uses. Default ``"averaged"``.
    phase : float
        Ramp phase at ``t = 0`` as a fraction of a period, [0, 1). Default 0.

    Attributes
    ----------
    mode, model : str
    frequency, period, u_fs, v_supply, r_on, phase : float

    Raises
    ------
    TypeError
        Wrong types.
    ValueError
        Out-of-range values or unknown ``mode`` / ``model``.
    """

    _owner = "PwmDriver"

    def __init__(self, mode="bipolar", frequency=20e3, u_fs=2.45, v_supply=5.0, r_on=0.5,
                 model="averaged", phase=0.0):
        o = self._owner
        self.mode = _check_choice(o, "mode", mode, ("bipolar", "unipolar"))
        self.model = _check_choice(o, "model", model, ("averaged", "switched"))
        self.frequency = _check_real(o, "frequency", frequency, minimum=0.0, min_open=True)
        self.period = 1.0 / self.frequency
        self.u_fs = _check_real(o, "u_fs", u_fs, minimum=0.0, min_open=True)
        self.v_supply = _check_real(o, "v_supply", v_supply, minimum=0.0, min_open=True)
        self.r_on = _check_real(o, "r_on", r_on, minimum=0.0)
        self.phase = _check_real(o, "phase", phase, minimum=0.0, maximum=1.0, max_open=True)

    def __repr__(self):
        return (f"PwmDriver(mode={self.mode!r}, frequency={self.frequency:g}, "
                f"u_fs={self.u_fs:g}, v_supply={self.v_supply:g}, r_on={self.r_on:g}, "
                f"model={self.model!r})")

    # ------------------------------------------------------------------ mapping
    def duty(self, u):
        """Duty cycle in [0, 1] for control voltage ``u`` (V relative to ``V_MID``)."""
        u = _as_float_array(self._owner, "u", u)
        if self.mode == "bipolar":
            return np.clip(0.5 + u / (2.0 * self.u_fs), 0.0, 1.0)
        return np.clip(u / self.u_fs, 0.0, 1.0)

    def ramp(self, t):
        """Normalised ramp value in [0, 1) at times ``t`` (s)."""
        t = _as_float_array(self._owner, "t", t)
        return np.mod(t * self.frequency + self.phase, 1.0)

    def _levels(self, i_load, r_load):
        """(V_on, V_off) of the load for a given load current or resistance."""
        vs, ron = self.v_supply, self.r_on
        if r_load is not None:
            if i_load is not None:
                raise ValueError("PwmDriver i_load must be None when r_load is given, not "
                                 f"{_fmt(i_load)}")
            rl = _as_float_array(self._owner, "r_load", r_load)
            if np.any(rl <= 0):
                raise ValueError(f"PwmDriver r_load must be > 0, not {_fmt(r_load)}")
            if self.mode == "bipolar":
                v = vs * rl / (rl + 2.0 * ron)
                return v, -v
            return vs * rl / (rl + ron), np.zeros_like(rl)
        i = 0.0 if i_load is None else _as_float_array(self._owner, "i_load", i_load)
        if self.mode == "bipolar":
            return vs - 2.0 * ron * i, -vs - 2.0 * ron * i
        return vs - ron * i, np.zeros_like(np.asarray(i, dtype=float))

    # ------------------------------------------------------------------ models
    def averaged(self, u, *, i_load=None, r_load=None):
        """Period-mean load voltage (V) for ``u`` (broadcast with ``i_load`` / ``r_load``).

        ``i_load`` (A) is the load current (in the bipolar bridge it flows through two switches
        in both states; in the unipolar stage only during the on-time); ``r_load`` (ohm)
        instead gives a resistive load (mutually exclusive).
        """
        d = self.duty(u)
        v_on, v_off = self._levels(i_load, r_load)
        return d * v_on + (1.0 - d) * v_off

    def switched(self, u, t, *, i_load=None, r_load=None):
        """Instantaneous load voltage (V) at times ``t`` (s); ``u`` sampled at those times."""
        d = self.duty(u)
        on = self.ramp(t) < d
        v_on, v_off = self._levels(i_load, r_load)
        return np.where(on, v_on, v_off)

    def output(self, u, t=None, *, i_load=None, r_load=None):
        """The selected model: :meth:`averaged` (``t`` ignored) or :meth:`switched`."""
        if self.model == "averaged":
            return self.averaged(u, i_load=i_load, r_load=r_load)
        if t is None:
            raise ValueError("PwmDriver t must be given for the switched model, not None")
        return self.switched(u, t, i_load=i_load, r_load=r_load)

    def load_power(self, u, r_load):
        """Mean power (W) into a resistive load ``r_load`` (the heater): ``d V_on^2 / R`` plus
        ``(1-d) V_off^2 / R`` -- not ``(mean V)^2 / R``."""
        d = self.duty(u)
        v_on, v_off = self._levels(None, r_load)
        rl = np.asarray(r_load, dtype=float)
        return (d * v_on ** 2 + (1.0 - d) * v_off ** 2) / rl
