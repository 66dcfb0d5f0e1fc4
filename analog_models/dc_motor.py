"""Permanent-magnet DC motor: armature circuit and rotor mechanics (channel 1's plant).

    L di/dt = V - R i - k_e w
    J dw/dt = k_t i - b w - T_load

with ``J`` the rotor plus any load inertia. Input: armature voltage ``V`` (from the PWM
H-bridge, averaged); disturbance: load torque ``T_load``; output: shaft speed ``w`` in rad/s
(the tachometer of :mod:`analog_models.tachometer` reads it).
"""

import math

import numpy as np

from .closed_loop import LinearModel, Plant
from .validation import (finite_number as _finite, nonnegative_number as _nonnegative,
                         positive_number as _positive)

__all__ = ["DcMotor", "RPM_PER_RAD_S"]

#: 1 rad/s in revolutions per minute.
RPM_PER_RAD_S = 60.0 / (2.0 * math.pi)

# Faulhaber 1524 T 006 SR coreless DC micromotor, 6 V winding, datasheet "Series 1524 ... SR"
# (values at 22 C and nominal voltage).
_R = 5.1                                   # terminal resistance, ohm
_L = 110e-6                                # rotor inductance, H
_KT = 6.0e-3                               # torque constant 6 mNm/A
_KE = 0.628e-3 * RPM_PER_RAD_S             # back-EMF constant 0.628 mV/rpm -> V s/rad
_J = 0.58e-7                               # rotor inertia 0.58 g cm^2 -> kg m^2
_B = 0.08e-3 / (9500.0 / RPM_PER_RAD_S)    # friction torque 0.08 mNm at n0 = 9500 rpm


class DcMotor(Plant):
    """Coreless DC micromotor with electrical and mechanical dynamics.

    Defaults are the Faulhaber 1524 T 006 SR (15 mm, 6 V coreless motor of the class used in
    miniature robots), from its datasheet: R = 5.1 ohm, L = 110 uH, k_M = 6 mNm/A,
    k_E = 0.628 mV/rpm, J = 0.58 g cm^2, friction torque 0.08 mNm, no-load speed 9500 rpm,
    mechanical time constant 8.2 ms. With these numbers the model gives a no-load speed of
    9447 rpm at 6 V (0.6 % under the datasheet, from the rounding of k_M and k_E) and
    ``tau_m`` = 8.1 ms; ``tau_e`` = L/R = 21.6 us.

    Parameters
    ----------
    resistance : float
        Armature (terminal) resistance R, ohm. Datasheet.
    inductance : float
        Armature inductance L, H; 0 drops the current state (first-order model). Datasheet.
    torque_constant : float
        k_t, N m/A. Datasheet.
    back_emf_constant : float
        k_e, V s/rad (0.628 mV/rpm). Datasheet.
    rotor_inertia : float
        kg m^2. Datasheet.
    viscous_friction : float
        b, N m s/rad. Chosen: the datasheet's friction torque (0.08 mNm) taken as viscous at
        the no-load speed, b = 0.08 mNm / 994.8 rad/s = 8.0e-8 N m s/rad.
    load_inertia : float
        Extra inertia on the shaft (kg m^2, reflected through any gear); chosen 0 (bare
        motor, as on a test bench). A scenario parameter.
    load_torque : float
        Nominal load torque (N m), the disturbance input's nominal value; 0 by default. A
        disturbance scenario sets it (a robot climbing a slope).
    nominal_voltage : float
        Rated voltage (V); the input range is +-nominal_voltage. Datasheet: 6 V.

    Attributes
    ----------
    input_range : tuple of float

    Raises
    ------
    TypeError
        A parameter is not a real number.
    ValueError
        A parameter is out of range (message ``"DcMotor <param> must be ..., not <value>"``).
    """

    def __init__(self, resistance=_R, inductance=_L, torque_constant=_KT,
                 back_emf_constant=_KE, rotor_inertia=_J, viscous_friction=_B,
                 load_inertia=0.0, load_torque=0.0, nominal_voltage=6.0):
        c = "DcMotor"
        self.resistance = _positive(c, "resistance", resistance)
        self.inductance = _nonnegative(c, "inductance", inductance)
        self.torque_constant = _positive(c, "torque_constant", torque_constant)
        self.back_emf_constant = _positive(c, "back_emf_constant", back_emf_constant)
        self.rotor_inertia = _positive(c, "rotor_inertia", rotor_inertia)
        self.viscous_friction = _nonnegative(c, "viscous_friction", viscous_friction)
        self.load_inertia = _nonnegative(c, "load_inertia", load_inertia)
        self.load_torque = _finite(c, "load_torque", load_torque)
        self.nominal_voltage = _positive(c, "nominal_voltage", nominal_voltage)
        self.input_range = (-self.nominal_voltage, self.nominal_voltage)

    @property
    def parameters(self):
        return {k: getattr(self, k) for k in (
            "resistance", "inductance", "torque_constant", "back_emf_constant",
            "rotor_inertia", "viscous_friction", "load_inertia", "load_torque",
            "nominal_voltage")}

    @property
    def inertia(self):
        """Total inertia on the shaft (kg m^2)."""
        return self.rotor_inertia + self.load_inertia

    def linear_model(self):
        """States ``[i (A), w (rad/s)]`` (``[w]`` when L = 0); input V; disturbance T_load."""
        R, L = self.resistance, self.inductance
        kt, ke = self.torque_constant, self.back_emf_constant
        J, b = self.inertia, self.viscous_friction
        if L > 0:
            A = [[-R / L, -ke / L], [kt / J, -b / J]]
            return LinearModel(A, [1 / L, 0.0], [0.0, 1.0], E=[[0.0], [-1 / J]],
                               input_name="armature voltage (V)", output_name="speed (rad/s)",
                               disturbance_names=("load_torque",),
                               state_names=("current", "speed"))
        return LinearModel([[-(b + kt * ke / R) / J]], [kt / (R * J)], [1.0], E=[[-1 / J]],
                           input_name="armature voltage (V)", output_name="speed (rad/s)",
                           disturbance_names=("load_torque",), state_names=("speed",))

    def nominal_disturbance(self):
        return np.array([self.load_torque])

    def steady_state_speed(self, voltage, load_torque=None):
        """Analytic steady speed (rad/s): ``(k_t V - R T_load) / (R b + k_t k_e)``."""
        T = self.load_torque if load_torque is None else load_torque
        R, kt, ke, b = self.resistance, self.torque_constant, self.back_emf_constant, \
            self.viscous_friction
        return (kt * np.asarray(voltage, dtype=float) - R * T) / (R * b + kt * ke)

    def time_constants(self):
        """``electrical`` = L/R and ``mechanical`` = R J / (k_t k_e + R b) (s)."""
        R, kt, ke, b = self.resistance, self.torque_constant, self.back_emf_constant, \
            self.viscous_friction
        return {"electrical": self.inductance / R,
                "mechanical": R * self.inertia / (kt * ke + R * b)}

    def __repr__(self):
        return "DcMotor(" + ", ".join(f"{k}={v!r}" for k, v in self.parameters.items()) + ")"
