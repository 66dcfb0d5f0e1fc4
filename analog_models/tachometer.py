"""Tachometer of channel 1: a toothed (or slotted) shaft disc giving N pulses per revolution,
and a charge-pump frequency-to-voltage (F/V) converter that turns the pulse rate into
0-5 V.

Paper, Table 1: ``f_out = RPM x N / 60`` with N the shaft teeth, and Fig. 6: 2 pulses per
revolution (the NI white paper on decoding tachometer signals the paper cites), so N = 2.

F/V stage (modelled on the LM2907/LM2917 form ``V_out = V_cc f C1 R1``): every pulse moves a
charge ``Q = C_pump V_pump`` into a filter capacitor ``C_f`` that a load resistor ``R_L``
discharges. Averaged over the pulses this is the first-order filter

    C_f dV/dt = Q f - V / R_L,   f = N |w| / (2 pi),

with steady state ``V = Q R_L f`` and time constant ``R_L C_f``. The pulse ripple,
peak-to-peak about ``Q / C_f`` (a fraction ``1 / (f R_L C_f)`` of the mean), is not part of
the averaged model; :meth:`TachometerSensor.charge_pump` simulates it for waveform views.
"""

import math

import numpy as np

from .closed_loop import LinearModel, Sensor
from .validation import positive_integer as _positive_int, positive_number as _positive

__all__ = ["TachometerSensor"]


class TachometerSensor(Sensor):
    """Pulse tachometer with a charge-pump F/V converter, output 0-5 V.

    Parameters
    ----------
    pulses_per_rev : int
        N, pulses per shaft revolution. Paper (Table 1, Fig. 6): 2.
    pump_capacitance : float
        Charge-pump capacitor C_pump (F). Chosen 30 nF so that, with the defaults below,
        the gain is 15 mV/Hz and 5 V is reached at 333 Hz = 10 000 rpm, just above the
        motor's 9 450 rpm no-load speed at 6 V.
    pump_voltage : float
        Voltage the pump capacitor swings (V). Chosen: the 5 V supply.
    load_resistance : float
        R_L (ohm). Chosen 100 kohm.
    filter_capacitance : float
        C_f (F). Chosen 0.47 uF: R_L C_f = 47 ms keeps the ripple at 13 % of the mean at
        5 000 rpm (167 Hz), the price of only 2 pulses per revolution.
    supply : float
        Output limit (V): the F/V output cannot leave 0..supply. Paper, Table 1: 0-5 V.

    Attributes
    ----------
    volts_per_hz : float
        ``Q R_L`` (V/Hz).
    time_constant : float
        ``R_L C_f`` (s).
    output_range : tuple of float

    Raises
    ------
    TypeError, ValueError
        For non-numeric or out-of-range parameters.

    Notes
    -----
    A single-channel tachometer cannot tell the direction: the pulse rate is ``N |w| / 2 pi``
    (:meth:`frequency`, :meth:`pulse_train`). The linear model used in the closed loop is
    written for ``w >= 0`` (a negative speed reads as 0 V after clipping); the motor channel
    therefore drives the motor forward only (see :mod:`analog_models.channels`).
    """

    def __init__(self, pulses_per_rev=2, pump_capacitance=30e-9, pump_voltage=5.0,
                 load_resistance=100e3, filter_capacitance=0.47e-6, supply=5.0):
        c = "TachometerSensor"
        self.pulses_per_rev = _positive_int(c, "pulses_per_rev", pulses_per_rev)
        self.pump_capacitance = _positive(c, "pump_capacitance", pump_capacitance)
        self.pump_voltage = _positive(c, "pump_voltage", pump_voltage)
        self.load_resistance = _positive(c, "load_resistance", load_resistance)
        self.filter_capacitance = _positive(c, "filter_capacitance", filter_capacitance)
        self.supply = _positive(c, "supply", supply)
        self.output_range = (0.0, self.supply)

    @property
    def parameters(self):
        return {k: getattr(self, k) for k in (
            "pulses_per_rev", "pump_capacitance", "pump_voltage", "load_resistance",
            "filter_capacitance", "supply")}

    @property
    def charge_per_pulse(self):
        """``Q = C_pump V_pump`` (C)."""
        return self.pump_capacitance * self.pump_voltage

    @property
    def volts_per_hz(self):
        return self.charge_per_pulse * self.load_resistance

    @property
    def time_constant(self):
        return self.load_resistance * self.filter_capacitance

    def frequency(self, speed):
        """Pulse rate (Hz) for a shaft speed in rad/s: ``N |w| / (2 pi)``."""
        return self.pulses_per_rev * np.abs(np.asarray(speed, dtype=float)) / (2 * math.pi)

    def frequency_from_rpm(self, rpm):
        """Paper, Table 1: ``f = RPM N / 60`` (Hz)."""
        return np.abs(np.asarray(rpm, dtype=float)) * self.pulses_per_rev / 60.0

    def voltage(self, speed):
        """Steady F/V output (V) for a constant speed (rad/s), clipped to 0..supply."""
        return np.clip(self.volts_per_hz * self.frequency(speed), 0.0, self.supply)

    def speed(self, voltage):
        """Speed (rad/s, >= 0) that gives a steady F/V voltage."""
        return np.asarray(voltage, dtype=float) / self.volts_per_hz * 2 * math.pi / \
            self.pulses_per_rev

    def linear_model(self):
        """State: F/V capacitor voltage; input: speed (rad/s, >= 0); output: that voltage."""
        tau = self.time_constant
        k = self.volts_per_hz * self.pulses_per_rev / (2 * math.pi)   # V per rad/s
        return LinearModel([[-1.0 / tau]], [k / tau], [1.0], input_name="speed (rad/s)",
                           output_name="tachometer F/V voltage (V)", state_names=("v_fv",))

    def time_constants(self):
        return {"fv_filter": self.time_constant}

    def pulse_train(self, t, speed, high=5.0, duty=0.5):
        """Logic waveform of the pickup for a speed profile (for waveform views).

        Parameters
        ----------
        t : array_like, shape (K,)
            Increasing sample times (s).
        speed : float or array_like, shape (K,)
            Shaft speed (rad/s); the shaft angle is its trapezoidal integral (of ``|w|``:
            the pickup is direction-blind).
        high : float
            Logic-high level (V).
        duty : float
            Fraction of each pulse period that is high (tooth width), 0 < duty < 1.

        Returns
        -------
        numpy.ndarray, shape (K,)
            ``high`` or 0; low at angle 0, and each revolution contains ``pulses_per_rev``
            rising edges (a tooth passes the pickup in the second part of each pitch).
        """
        if not 0.0 < duty < 1.0:
            raise ValueError(f"TachometerSensor duty must be between 0 and 1, not {duty!r}")
        t = np.asarray(t, dtype=float)
        w = np.abs(np.broadcast_to(np.asarray(speed, dtype=float), t.shape))
        angle = np.concatenate([[0.0], np.cumsum(0.5 * (w[1:] + w[:-1]) * np.diff(t))])
        phase = angle * self.pulses_per_rev / (2 * math.pi)
        return np.where((phase % 1.0) >= 1.0 - duty, float(high), 0.0)

    @staticmethod
    def count_pulses(wave):
        """Number of rising edges of a logic waveform."""
        wave = np.asarray(wave) > 0.5 * np.max(wave, initial=0.0)
        return int(np.count_nonzero(wave[1:] & ~wave[:-1]))

    def charge_pump(self, t, wave, v0=0.0):
        """Switched F/V response to a pulse waveform (ripple included).

        Each rising edge of ``wave`` adds ``Q / C_f`` to the capacitor voltage; in between it
        decays with ``R_L C_f``; the result is clipped to 0..supply. Exact for edges on the
        sample grid.

        Returns
        -------
        numpy.ndarray, shape (K,)
            F/V output voltage at the sample times.
        """
        t = np.asarray(t, dtype=float)
        wave = np.asarray(wave) > 0.5 * np.max(wave, initial=0.0)
        edge = np.zeros(t.shape, dtype=bool)
        edge[1:] = wave[1:] & ~wave[:-1]
        decay = np.exp(-np.diff(t) / self.time_constant)
        dv = self.charge_per_pulse / self.filter_capacitance
        v = np.empty(t.shape)
        v[0] = v0
        for k in range(1, t.size):
            v[k] = min(self.supply, v[k - 1] * decay[k - 1] + (dv if edge[k] else 0.0))
        return v

    def __repr__(self):
        return "TachometerSensor(" + ", ".join(
            f"{k}={v!r}" for k, v in self.parameters.items()) + ")"
