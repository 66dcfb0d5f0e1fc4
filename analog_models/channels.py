"""The paper's three channels as presets: plant, sensor, AFE, actuator, step experiment,
sample period, window and the Kp/Ki/Kd ranges the 4-bit codes span.

=========  ==============================  =================================  ==============
channel    plant + sensor                  time constants                     dt / window
=========  ==============================  =================================  ==============
motor      Faulhaber 1524 T 006 SR +       electrical 21.6 us, mechanical     0.1 ms / 0.2 s
           2-pulse tach, F/V 15 mV/Hz      8.13 ms, F/V filter 47 ms
thermal    0.5 J/K block, 60 K/W, 20 ohm   thermal 30 s, AD22100 lag 2 s      50 ms / 100 s
           heater + AD22100
gyro       geared 1524 motor on a 1e-4     electrical 21.6 us, mechanical     0.1 ms / 0.1 s
           kg m^2 axis + rate gyro         23.6 ms, gyro 140 Hz (1.14 ms)
=========  ==============================  =================================  ==============

Step experiment (one "plant experiment" of the tuner): each channel starts in equilibrium at
``v_initial`` (plant steady, the controller's integrator holding the actuator value) and the
reference steps to ``v_final`` at t = 0:

* motor: 2.0 V -> 2.5 V (4000 -> 5000 rpm);
* thermal: 2.3875 V -> 2.725 V (45 C -> 60 C);
* gyro: 3.0 V -> 3.5 V (4.65 -> 9.31 rad/s).

Sample period: small against the time constants that shape the loop (the electrical poles
are integrated exactly by the ZOH step and need no resolution): motor 0.1 ms = tau_m / 81,
thermal 50 ms = AD22100 lag / 40, gyro 0.1 ms = gyro filter / 11. The smallest derivative
filter ``LSB_kd / N`` is 5, 12 and 1.2 samples long (it is discretised exactly; only the loop's
sampling is an approximation). Check used to fix them: halving ``dt`` changed the reference
cost of the 20 best grid candidates by at most 1.3 % (motor), 0.4 % (thermal), 0.9 % (gyro)
and kept the same optimum. Window: > 5 times the settling time of the best candidates.

Gain ranges: gain = code x LSB, codes 0..15 (``docs/architecture.md``). They were chosen with
an exhaustive 16^3 grid of the ideal PID (:meth:`Channel.ideal_controller`, derivative filter
``tau_d = Kd / N`` with ``N = 10`` as in a practical differentiator with a fixed series
resistor, ``N = Rd / Rs``) on the step experiment, ranked by the reference cost
:func:`reference_cost` = IAE / (|step| x window) + overshoot / 100 (the paper's
``beta Error + alpha Overshoot`` with equal weights). The grid optimum lies inside on every
axis:

=========  =========================  =====================  =====================
channel    Kp LSB / max (V/V)         Ki LSB / max (1/s)     Kd LSB / max (s)
=========  =========================  =====================  =====================
motor      1.5 / 22.5                 8 / 120                5e-3 / 0.075
thermal    6 / 90                     0.03 / 0.45            6 / 90
gyro       2.5 / 37.5                 30 / 450               1.2e-3 / 0.018
=========  =========================  =====================  =====================

(see :data:`GRID_OPTIMA` for the optimum codes found and its figures). Without the ``N``-limited
derivative (a fixed 1 ms filter, say) the cost keeps improving slowly with Kp along a ridge
of saturated, almost bang-bang responses: for the motor and thermal channels the optimum
stayed at the top Kp code for every range tried (up to twice these).

Actuators (averaged PWM, :class:`~analog_models.closed_loop.LinearActuator`, rails +-2.5 V):
motor forward only, 0..6 V (2.4 V/V; a 2-pulse tachometer cannot see the direction); heater
0..5 V (2 V/V, a low-side switch); gyro axis +-6 V (2.4 V/V, full H-bridge). The heater uses
``P = V^2 / R`` of the drive voltage; with the ``PwmDriver`` of ``pwm_driver.py`` as the
actuator (its ``averaged()`` output is the *mean* of a switched voltage) set
``ThermalPlant(pwm_supply=5.0)`` so that ``P = V_s |V| / R``.
"""

from dataclasses import dataclass, field, replace

import numpy as np

from .ad22100 import Ad22100
from .afe import table1_afe
from .closed_loop import ClosedLoop, LinearActuator, SensedPlant, V_MID, ideal_pid
from .dc_motor import DcMotor
from .gyroscope import GyroAxis, RateGyro
from .sensor_noise import SensorNoise
from .sensor_ripple import ChargePumpRipple
from .tachometer import TachometerSensor
from .thermal import ThermalPlant
from .validation import positive_integer as _positive_int, positive_number as _positive

__all__ = ["GainRanges", "Channel", "motor_channel", "thermal_channel", "gyro_channel",
           "all_channels", "reference_cost", "GRID_OPTIMA", "all_codes"]


@dataclass(frozen=True)
class GainRanges:
    """LSBs of the three gain codes: gain = code x LSB, code 0..2^bits - 1 (0 = term off).

    Parameters
    ----------
    kp : float
        Kp per code step (V/V).
    ki : float
        Ki per code step (1/s).
    kd : float
        Kd per code step (s).
    bits : int
        Code width B (4 in the paper).
    """

    kp: float
    ki: float
    kd: float
    bits: int = 4

    def __post_init__(self):
        for name in ("kp", "ki", "kd"):
            _positive("GainRanges", name, getattr(self, name))
        _positive_int("GainRanges", "bits", self.bits)

    @property
    def max_code(self):
        return (1 << self.bits) - 1

    @property
    def maxima(self):
        """(Kp, Ki, Kd) at the top code."""
        m = self.max_code
        return (self.kp * m, self.ki * m, self.kd * m)

    def gains(self, codes):
        """``(kp, ki, kd)`` arrays (shape (batch,)) for codes of shape (3,) or (batch, 3)."""
        c = np.atleast_2d(np.asarray(codes))
        if c.ndim != 2 or c.shape[1] != 3:
            raise ValueError(f"GainRanges codes must have shape (batch, 3), not {c.shape}")
        if not np.issubdtype(c.dtype, np.integer):
            raise TypeError(f"GainRanges codes must be integers, not {c.dtype}")
        if c.size and (c.min() < 0 or c.max() > self.max_code):
            raise ValueError(f"GainRanges codes must be within 0..{self.max_code}, not "
                             f"{int(c.min())}..{int(c.max())}")
        c = c.astype(float)
        return c[:, 0] * self.kp, c[:, 1] * self.ki, c[:, 2] * self.kd


def all_codes(bits=4):
    """Every code triple, shape (2^(3 bits), 3), Kp-major order (row = kp*256 + ki*16 + kd
    for 4 bits)."""
    n = 1 << bits
    g = np.arange(n)
    return np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)


def reference_cost(metrics, step, window):
    """The cost used to choose the ranges: ``IAE / (|step| window) + overshoot / 100``.

    Dimensionless, 0 for an instantaneous exact step, 1 for a loop that never moves. (The
    tuner's fitness is the digital core's; this is only the yardstick of this module.)
    """
    return metrics["iae"] / (abs(step) * window) + metrics["overshoot"] / 100.0


@dataclass(frozen=True)
class Channel:
    """One channel preset.

    Parameters
    ----------
    name : str
    plant : SensedPlant
        Plant + sensor + AFE (output ``v_meas``).
    actuator : LinearActuator
    dt : float
        Sample period (s).
    n_steps : int
        Samples per step experiment (window = n_steps x dt).
    v_initial, v_final : float
        The step experiment (V).
    ranges : GainRanges
    derivative_n : float
        High-frequency derivative gain N (``tau_d = Kd / N``) of the reference ideal PID.
    rails : (float, float)
        Controller output limits (V relative to ``V_MID``).
    scenarios : dict
        Named disturbance scenarios: parameter changes of the physical plant.
    notes : str
    """

    name: str
    plant: SensedPlant
    actuator: LinearActuator
    dt: float
    n_steps: int
    v_initial: float
    v_final: float
    ranges: GainRanges
    derivative_n: float = 10.0
    rails: tuple = (-V_MID, V_MID)
    scenarios: dict = field(default_factory=dict)
    notes: str = ""

    @property
    def window(self):
        """Simulation window (s)."""
        return self.n_steps * self.dt

    def time_constants(self):
        """Time constants of plant and sensor (s)."""
        return self.plant.time_constants()

    def operating_points(self):
        """Plant equilibria at ``v_initial`` and ``v_final``."""
        return (self.plant.operating_point(output=self.v_initial),
                self.plant.operating_point(output=self.v_final))

    def gains(self, codes):
        return self.ranges.gains(codes)

    def ideal_controller(self, codes):
        """Reference ideal PID (:func:`ideal_pid`) for code triples, ``tau_d = Kd / N``."""
        kp, ki, kd = self.gains(codes)
        tau = np.where(kd > 0, kd / self.derivative_n, self.dt)
        return ideal_pid(kp, ki, kd, tau, *self.rails)

    def closed_loop(self, plant=None):
        """:class:`ClosedLoop` of this channel (or of a changed ``plant``)."""
        return ClosedLoop(self.plant if plant is None else plant, self.actuator, self.dt)

    def step_response(self, controller, *, loop=None, store=("v_meas", "e", "u"),
                      sensor_effects=()):
        """Run the step experiment for a :class:`BatchedController` (``sensor_effects``: see
        :meth:`sensor_effects`)."""
        loop = self.closed_loop() if loop is None else loop
        return loop.step(controller, self.v_final, self.n_steps, v_initial=self.v_initial,
                         store=store, sensor_effects=sensor_effects)

    def sensor_effects(self, ripple=False, noise_rms=0.0, noise_seed=0):
        """What the averaged sensor model leaves out, as effects for :meth:`step_response`.

        Parameters
        ----------
        ripple : bool
            The sensor's own ripple where it has one: the tachometer's charge-pump pulse
            ripple (:class:`~analog_models.sensor_ripple.ChargePumpRipple`); the AD22100 and
            the rate gyro have none in their models.
        noise_rms : float
            White noise (V rms per sample, :class:`~analog_models.sensor_noise.SensorNoise`)
            on the sensor output; 0: none.
        noise_seed : int

        Returns
        -------
        tuple
        """
        effects = []
        sensor = getattr(self.plant, "sensor", None)
        if ripple and hasattr(sensor, "charge_per_pulse"):
            effects.append(ChargePumpRipple(sensor))
        if SensorNoise(noise_rms, noise_seed).rms > 0:
            effects.append(SensorNoise(noise_rms, noise_seed))
        return tuple(effects)

    def cost(self, result):
        """:func:`reference_cost` of a step-experiment result."""
        m = result.metrics(y_final=self.v_final, y_initial=self.v_initial)
        return reference_cost(m, self.v_final - self.v_initial, self.window)

    def disturbed(self, scenario):
        """This channel with the plant changed by a named scenario (or a dict of changes)."""
        changes = self.scenarios[scenario] if isinstance(scenario, str) else dict(scenario)
        return replace(self, plant=self.plant.with_params(**changes))


def motor_channel():
    """DC motor + tachometer (channel 1)."""
    plant = SensedPlant(DcMotor(), TachometerSensor(), table1_afe("tachometer"))
    return Channel(
        name="motor", plant=plant, actuator=LinearActuator(2.4, 0.0, 0.0, 6.0), dt=1e-4,
        n_steps=2000, v_initial=2.0, v_final=2.5, ranges=GainRanges(1.5, 8.0, 5e-3),
        scenarios={"load": {"load_torque": 2.0e-3},          # ~30 % of the 6.98 mNm stall torque
                   "flywheel": {"load_inertia": 1.0e-7}},    # extra inertia ~1.7 x rotor
        notes="speed loop; forward-only drive because the 2-pulse tachometer is direction-blind")


def thermal_channel():
    """Heated block + AD22100 (channel 2)."""
    sensor = Ad22100(time_constant=2.0)
    plant = SensedPlant(ThermalPlant(), sensor, table1_afe("temperature"))
    return Channel(
        name="thermal", plant=plant, actuator=LinearActuator(2.0, 0.0, 0.0, 5.0), dt=0.05,
        n_steps=2000, v_initial=float(sensor.voltage(45.0)), v_final=float(sensor.voltage(60.0)),
        ranges=GainRanges(6.0, 0.03, 6.0),
        scenarios={"draught": {"thermal_resistance": 30.0},   # losses doubled
                   "cold": {"ambient": 0.0}},
        notes="one-sided (heater cannot cool); AD22100 lag chosen 2 s")


def gyro_channel():
    """Motor-driven axis + rate gyro (channel 3)."""
    plant = SensedPlant(GyroAxis(), RateGyro(bandwidth=140.0), table1_afe("gyroscope"))
    return Channel(
        name="gyro", plant=plant, actuator=LinearActuator(2.4, 0.0, -6.0, 6.0), dt=1e-4,
        n_steps=1000, v_initial=3.0, v_final=3.5, ranges=GainRanges(2.5, 30.0, 1.2e-3),
        scenarios={"payload": {"axis_inertia": 3.0e-4},       # inertia x3
                   "drag": {"disturbance_torque": 5.0e-3}},
        notes="rate loop; full H-bridge")


def all_channels():
    """The three presets, keyed by name."""
    return {c.name: c for c in (motor_channel(), thermal_channel(), gyro_channel())}


#: Exhaustive-grid optimum of :func:`reference_cost` with the ideal PID, per channel, found
#: with the presets above (codes (kp, ki, kd), cost, overshoot %, rise and 2 % settling time).
GRID_OPTIMA = {
    "motor": {"codes": (6, 6, 6), "gains": (9.0, 48.0, 0.030), "cost": 0.0547,
              "overshoot": 0.0, "rise_time": 12.7e-3, "settling_time": 20.1e-3},
    "thermal": {"codes": (5, 6, 4), "gains": (30.0, 0.18, 24.0), "cost": 0.0663,
                "overshoot": 0.0, "rise_time": 8.35, "settling_time": 17.4},
    "gyro": {"codes": (9, 7, 9), "gains": (22.5, 210.0, 0.0108), "cost": 0.0330,
             "overshoot": 0.0, "rise_time": 3.9e-3, "settling_time": 8.9e-3},
}
# Candidates within 2 % of the optimum cost span codes kp 6-8 / ki 6 / kd 6-8 (motor),
# kp 3-7 / ki 6 / kd 3-9 (thermal), kp 5-12 / ki 7 / kd 5-15 (gyro). The thermal rise time is
# set by the heater's 1.25 W; all the motor's and gyro's good candidates saturate the drive
# during the rise as well.
