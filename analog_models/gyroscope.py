"""Gyroscope rate loop of channel 3: a motor-driven rotating axis and the rate gyro on it.

Axis (motor through a gear of ratio n; rotor quantities reflected to the axis)::

    L di/dt     = V - R i - n k_e W
    J_tot dW/dt = n k_t i - b_tot W - T_dist,   J_tot = J_axis + n^2 J_motor,
                                                  b_tot = b_axis + n^2 b_motor

Rate gyro (paper, Table 1): ``V = 2.5 V + 107.42 mV/(rad/s) x W``, full scale +-23.27 rad/s,
clipped at the 0 V and 5 V rails.
"""

import math

import numpy as np

from .closed_loop import LinearModel, Plant, Sensor
from .dc_motor import DcMotor
from .validation import (finite_number as _finite, nonnegative_number as _nonnegative,
                         positive_number as _positive)

__all__ = ["GyroAxis", "RateGyro"]


class GyroAxis(Plant):
    """A rotating axis (e.g. a small robot's yaw) driven by a geared DC micromotor.

    Defaults: the Faulhaber 1524 T 006 SR motor of :class:`~analog_models.dc_motor.DcMotor`
    (datasheet values) and chosen mechanics:

    * ``gear_ratio`` 30: the no-load axis rate at 6 V (32.9 rad/s) is a little above the
      gyro's +-23.27 rad/s full scale, so the whole sensor range is reachable.
    * ``axis_inertia`` 1.0e-4 kg m^2: a ~100 g robot platform of 45 mm radius turning about
      its vertical axis, as a uniform disc (0.5 x 0.1 kg x (0.045 m)^2). The reflected rotor
      adds n^2 J_rotor = 0.52e-4 kg m^2.
    * ``axis_friction`` 1e-5 N m s/rad: bearing/wheel scrub, small against the back-EMF
      damping n^2 k_t k_e / R = 6.4e-3 N m s/rad.

    Mechanical time constant at the axis
    ``R J_tot / (n^2 k_t k_e + R b_tot)`` = 23.6 ms; electrical L/R = 21.6 us.

    Parameters
    ----------
    motor : DcMotor, optional
        Default ``DcMotor()``.
    gear_ratio : float
        n (motor turns per axis turn), > 0.
    axis_inertia : float
        J_axis (kg m^2), > 0. A disturbance scenario changes it (a payload).
    axis_friction : float
        b_axis (N m s/rad), >= 0.
    disturbance_torque : float
        Nominal disturbance torque at the axis (N m), default 0.

    Raises
    ------
    TypeError, ValueError
        For wrong types or out-of-range parameters.
    """

    def __init__(self, motor=None, gear_ratio=30.0, axis_inertia=1.0e-4, axis_friction=1.0e-5,
                 disturbance_torque=0.0):
        c = "GyroAxis"
        if motor is None:
            motor = DcMotor()
        if not isinstance(motor, DcMotor):
            raise TypeError(f"{c} motor must be a DcMotor, not {motor!r}")
        self.motor = motor
        self.gear_ratio = _positive(c, "gear_ratio", gear_ratio)
        self.axis_inertia = _positive(c, "axis_inertia", axis_inertia)
        self.axis_friction = _nonnegative(c, "axis_friction", axis_friction)
        self.disturbance_torque = _finite(c, "disturbance_torque", disturbance_torque)
        self.input_range = motor.input_range

    @property
    def parameters(self):
        return {k: getattr(self, k) for k in (
            "motor", "gear_ratio", "axis_inertia", "axis_friction", "disturbance_torque")}

    @property
    def inertia(self):
        """J_tot at the axis (kg m^2)."""
        return self.axis_inertia + self.gear_ratio ** 2 * self.motor.inertia

    @property
    def friction(self):
        """b_tot at the axis (N m s/rad)."""
        return self.axis_friction + self.gear_ratio ** 2 * self.motor.viscous_friction

    def linear_model(self):
        """States ``[i (A), W (rad/s)]``; input V; disturbance torque; output axis rate."""
        m, n = self.motor, self.gear_ratio
        R, L = m.resistance, m.inductance
        kt, ke = n * m.torque_constant, n * m.back_emf_constant
        J, b = self.inertia, self.friction
        if L > 0:
            return LinearModel([[-R / L, -ke / L], [kt / J, -b / J]], [1 / L, 0.0], [0.0, 1.0],
                               E=[[0.0], [-1 / J]], input_name="motor voltage (V)",
                               output_name="axis rate (rad/s)",
                               disturbance_names=("disturbance_torque",),
                               state_names=("current", "rate"))
        return LinearModel([[-(b + kt * ke / R) / J]], [kt / (R * J)], [1.0], E=[[-1 / J]],
                           input_name="motor voltage (V)", output_name="axis rate (rad/s)",
                           disturbance_names=("disturbance_torque",), state_names=("rate",))

    def nominal_disturbance(self):
        return np.array([self.disturbance_torque])

    def steady_state_rate(self, voltage, torque=None):
        """Analytic steady axis rate (rad/s)."""
        m, n = self.motor, self.gear_ratio
        T = self.disturbance_torque if torque is None else torque
        kt, ke, R = n * m.torque_constant, n * m.back_emf_constant, m.resistance
        return (kt * np.asarray(voltage, dtype=float) - R * T) / (R * self.friction + kt * ke)

    def time_constants(self):
        m, n = self.motor, self.gear_ratio
        R = m.resistance
        kt, ke = n * m.torque_constant, n * m.back_emf_constant
        return {"electrical": m.inductance / R,
                "mechanical": R * self.inertia / (kt * ke + R * self.friction)}

    def __repr__(self):
        return "GyroAxis(" + ", ".join(f"{k}={v!r}" for k, v in self.parameters.items()) + ")"


class RateGyro(Sensor):
    """Analog rate gyro: ``V = offset + sensitivity x W``, clipped at 0 V and the supply.

    Parameters
    ----------
    offset : float
        Zero-rate output (V). Paper, Table 1: 2.5 V (mid-supply).
    sensitivity : float
        V per rad/s. Paper, Table 1: 107.42 mV/(rad/s).
    supply : float
        Output rails 0..supply (V). Paper, Table 1: 0-5 V output swing.
    bandwidth : float or None
        First-order bandwidth (Hz); None for a static sensor. Chosen 140 Hz in the channel
        preset, a typical internal low-pass of analog MEMS rate gyros.

    Attributes
    ----------
    full_scale : float
        Rate at which the output reaches a rail: ``min(offset, supply - offset) /
        sensitivity`` = 23.27 rad/s (Table 1: +-23.27 rad/s).
    output_range : tuple of float

    Raises
    ------
    TypeError, ValueError
        For non-numeric or out-of-range parameters.
    """

    def __init__(self, offset=2.5, sensitivity=0.10742, supply=5.0, bandwidth=None):
        c = "RateGyro"
        self.supply = _positive(c, "supply", supply)
        self.offset = _finite(c, "offset", offset)
        if not 0 < self.offset < self.supply:
            raise ValueError(f"{c} offset must be between 0 and supply, not {offset!r}")
        self.sensitivity = _positive(c, "sensitivity", sensitivity)
        self.bandwidth = None if bandwidth is None else _positive(c, "bandwidth", bandwidth)
        self.output_range = (0.0, self.supply)

    @property
    def parameters(self):
        return {"offset": self.offset, "sensitivity": self.sensitivity, "supply": self.supply,
                "bandwidth": self.bandwidth}

    @property
    def full_scale(self):
        return min(self.offset, self.supply - self.offset) / self.sensitivity

    def voltage(self, rate):
        """Steady output (V) for an angular rate (rad/s), clipped at the rails."""
        return np.clip(self.offset + self.sensitivity * np.asarray(rate, dtype=float),
                       0.0, self.supply)

    def rate(self, voltage):
        """Angular rate (rad/s) read from an output voltage."""
        return (np.asarray(voltage, dtype=float) - self.offset) / self.sensitivity

    def linear_model(self):
        """Input: axis rate (rad/s); output: gyro voltage before clipping."""
        if self.bandwidth is None:
            return LinearModel(np.zeros((0, 0)), [], [], D=self.sensitivity, y0=self.offset,
                               input_name="rate (rad/s)", output_name="gyro voltage (V)")
        wc = 2 * math.pi * self.bandwidth
        return LinearModel([[-wc]], [wc], [self.sensitivity], y0=self.offset,
                           input_name="rate (rad/s)", output_name="gyro voltage (V)",
                           state_names=("filtered_rate",))

    def time_constants(self):
        return {} if self.bandwidth is None else {"bandwidth": 1 / (2 * math.pi * self.bandwidth)}

    def __repr__(self):
        return "RateGyro(" + ", ".join(f"{k}={v!r}" for k, v in self.parameters.items()) + ")"
