"""Thermal plant of channel 2: a small heated block with a resistive heater.

    C_th dT/dt = P - (T - T_amb) / R_th,     P = V^2 / R_heater

Input: heater drive voltage (through :meth:`ThermalPlant.input_map`, the nonlinear part);
disturbance: ambient temperature; output: block temperature in C (read by the AD22100).
"""

import math

import numpy as np

from .closed_loop import LinearModel, Plant
from .validation import finite_number as _finite, positive_number as _positive

__all__ = ["ThermalPlant"]


class ThermalPlant(Plant):
    """Lumped first-order thermal mass heated by a resistor.

    Defaults (all chosen, for a miniature robot's heated sensor/payload block):

    * ``heat_capacity`` 0.5 J/K: an aluminium block 10 x 10 x 2 mm (0.54 g, c = 0.90 J/(g K),
      0.48 J/K) plus the heater resistor and the AD22100 glued to it.
    * ``thermal_resistance`` 60 K/W to ambient: natural convection and radiation from its
      ~2.8 cm^2 surface (h ~ 16 W/(m^2 K) -> ~220 K/W) in parallel with conduction into the
      mounting PCB (~80 K/W).
    * ``heater_resistance`` 20 ohm: 1.25 W at 5 V, a 75 K rise at full drive.
    * ``ambient`` 25 C.

    Time constant ``R_th C_th`` = 30 s.

    Parameters
    ----------
    heat_capacity : float
        C_th (J/K), > 0.
    thermal_resistance : float
        R_th (K/W), > 0. A disturbance scenario changes it (a draught, a heat sink).
    heater_resistance : float
        R_heater (ohm), > 0.
    ambient : float
        T_amb (C), the nominal value of the disturbance input.
    max_voltage : float
        Heater supply (V); the input range is 0..max_voltage. Chosen 5 V (the chip's supply).
    pwm_supply : float or None
        None (default): the heater sees a DC drive voltage V, ``P = V^2 / R`` (a linear or
        filtered driver). A number V_s: the input is the *average* of a PWM switch between
        0 and V_s, so ``P = V_s |V| / R`` (duty ``|V|/V_s`` times ``V_s^2/R``).

    Raises
    ------
    TypeError, ValueError
        For non-numeric or out-of-range parameters.
    """

    def __init__(self, heat_capacity=0.5, thermal_resistance=60.0, heater_resistance=20.0,
                 ambient=25.0, max_voltage=5.0, pwm_supply=None):
        c = "ThermalPlant"
        self.heat_capacity = _positive(c, "heat_capacity", heat_capacity)
        self.thermal_resistance = _positive(c, "thermal_resistance", thermal_resistance)
        self.heater_resistance = _positive(c, "heater_resistance", heater_resistance)
        self.ambient = _finite(c, "ambient", ambient)
        self.max_voltage = _positive(c, "max_voltage", max_voltage)
        self.pwm_supply = None if pwm_supply is None else _positive(c, "pwm_supply", pwm_supply)
        self.input_range = (0.0, self.max_voltage)

    @property
    def parameters(self):
        return {k: getattr(self, k) for k in (
            "heat_capacity", "thermal_resistance", "heater_resistance", "ambient",
            "max_voltage", "pwm_supply")}

    def linear_model(self):
        """State: block temperature (C); input: heater power (W); disturbance: T_amb."""
        C, R = self.heat_capacity, self.thermal_resistance
        return LinearModel([[-1.0 / (R * C)]], [1.0 / C], [1.0], E=[[1.0 / (R * C)]],
                           input_name="heater power (W)", output_name="temperature (C)",
                           disturbance_names=("ambient",), state_names=("temperature",))

    def nominal_disturbance(self):
        return np.array([self.ambient])

    def input_map(self, v):
        """Heater power (W) for the drive voltage (V); a negative voltage heats as well."""
        if self.pwm_supply is None:
            return np.square(v) / self.heater_resistance
        return self.pwm_supply * np.abs(v) / self.heater_resistance

    def inverse_input_map(self, p):
        """Drive voltage (>= 0) for a heater power (W); a negative power is unreachable."""
        if p < -1e-12:
            raise ValueError(f"ThermalPlant power must be >= 0 (a heater cannot cool), not {p!r}")
        p = max(float(p), 0.0)
        if self.pwm_supply is None:
            return math.sqrt(p * self.heater_resistance)
        return p * self.heater_resistance / self.pwm_supply

    def step_response(self, t, power, T0=None):
        """Analytic response to a power step from ``T0`` (default ambient):
        ``T_amb + (T0 - T_amb) e^(-t/tau) + P R_th (1 - e^(-t/tau))``."""
        T0 = self.ambient if T0 is None else T0
        tau = self.thermal_resistance * self.heat_capacity
        x = np.exp(-np.asarray(t, dtype=float) / tau)
        return self.ambient + (T0 - self.ambient) * x + power * self.thermal_resistance * (1 - x)

    def time_constants(self):
        return {"thermal": self.thermal_resistance * self.heat_capacity}

    def __repr__(self):
        return "ThermalPlant(" + ", ".join(f"{k}={v!r}" for k, v in self.parameters.items()) + ")"
