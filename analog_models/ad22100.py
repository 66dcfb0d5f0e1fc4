"""AD22100 voltage-output temperature sensor with signal conditioning (channel 2's sensor).

Datasheet (Analog Devices AD22100, the paper's reference [11] and Table 1):
``V_out = (V+ / 5 V) (1.375 V + 22.5 mV/C x T)``, ratiometric to the supply V+, specified over
-50 C .. +150 C, where the output swings from 0.25 V to 4.75 V at V+ = 5 V.
"""

import numpy as np

from .closed_loop import LinearModel, Sensor
from .validation import nonnegative_number as _nonnegative, positive_number as _positive

__all__ = ["Ad22100"]

OFFSET_AT_5V = 1.375        # V at 0 C, V+ = 5 V (datasheet)
SLOPE_AT_5V = 22.5e-3       # V/C at V+ = 5 V (datasheet)
T_MIN, T_MAX = -50.0, 150.0  # specified range (datasheet)


class Ad22100(Sensor):
    """AD22100 temperature sensor: ``V_out = (V+/5)(1.375 + 0.0225 T)``, clipped.

    Parameters
    ----------
    supply : float
        V+ (V). Datasheet nominal: 5 V (the output is ratiometric).
    time_constant : float
        First-order thermal lag between the heated body and the sensor die (s); 0 for an
        ideal sensor. Chosen for the thermal channel (see :mod:`analog_models.channels`):
        the datasheet gives response curves, not one number; a sensor epoxied onto a small
        heated block follows it within seconds.

    Attributes
    ----------
    output_range : tuple of float
        ``(0.05 V+, 0.95 V+)`` = 0.25..4.75 V at 5 V: the outputs at -50 C and +150 C, the
        ends of the specified range. Outside it the model clips (the datasheet guarantees
        nothing there).

    Raises
    ------
    TypeError, ValueError
        For non-numeric or out-of-range parameters.
    """

    def __init__(self, supply=5.0, time_constant=0.0):
        c = "Ad22100"
        self.supply = _positive(c, "supply", supply)
        self.time_constant = _nonnegative(c, "time_constant", time_constant)
        self.output_range = (self._raw(T_MIN), self._raw(T_MAX))

    @property
    def parameters(self):
        return {"supply": self.supply, "time_constant": self.time_constant}

    @property
    def sensitivity(self):
        """V/C at the present supply."""
        return self.supply / 5.0 * SLOPE_AT_5V

    def _raw(self, T):
        return self.supply / 5.0 * (OFFSET_AT_5V + SLOPE_AT_5V * np.asarray(T, dtype=float))

    def voltage(self, temperature):
        """Output voltage (V) for a steady temperature (C), clipped to :attr:`output_range`."""
        return np.clip(self._raw(temperature), *self.output_range)

    def temperature(self, voltage):
        """Temperature (C) read from an output voltage (inverse of the linear law)."""
        return (np.asarray(voltage, dtype=float) * 5.0 / self.supply - OFFSET_AT_5V) / SLOPE_AT_5V

    def linear_model(self):
        """Input: temperature of the body (C); output: V_out before clipping."""
        k, y0 = self.sensitivity, self.supply / 5.0 * OFFSET_AT_5V
        if self.time_constant > 0:
            tau = self.time_constant
            return LinearModel([[-1.0 / tau]], [1.0 / tau], [k], y0=y0,
                               input_name="temperature (C)", output_name="AD22100 V_out (V)",
                               state_names=("die_temperature",))
        return LinearModel(np.zeros((0, 0)), [], [], D=k, y0=y0, input_name="temperature (C)",
                           output_name="AD22100 V_out (V)")

    def time_constants(self):
        return {"sensor_lag": self.time_constant} if self.time_constant > 0 else {}

    def __repr__(self):
        return f"Ad22100(supply={self.supply!r}, time_constant={self.time_constant!r})"
