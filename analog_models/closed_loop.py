"""Plant interface, batched linear controllers and the batched closed-loop simulation.

Signal chain of one channel (conventions of ``docs/architecture.md``)::

    v_ref(t) --(+)--> e --> controller --> u --> actuator --> v_act --> plant --> sensor --> AFE
              (-)^    (V)   (batched LTI,  (V rel.  (PWM       (V)       |        (V)       |
               |            rails u_min..   V_MID)   averaged)            |                  |
               +-------------------------------------------------------- v_meas (0-5 V) <--+

The plant interface
-------------------
Every plant (and every sensor, which is a "plant" whose input is the physical quantity it
measures) is a :class:`Plant`:

* :meth:`Plant.linear_model` -> :class:`LinearModel`, the continuous-time affine LTI part
  ``x' = A x + B p + E w + g``, ``y = C x + D p + F w + y0``, from the *linear input* ``p``
  (for instance armature voltage, or heater power) and the disturbance vector ``w`` (load
  torque, ambient temperature, ...) to the output ``y`` (speed, temperature, or -- for a
  sensor or a :class:`SensedPlant` -- the sensor voltage before clipping).
* :meth:`Plant.input_map` (actuator voltage -> linear input; identity for a motor,
  ``P = V^2/R`` for a heater) and :meth:`Plant.output_map` (linear output -> measured value;
  clipping of a sensor at its output swing, the AFE's gain/offset/clipping). These are the
  nonlinear parts; the closed loop applies them once per sample.
* :attr:`Plant.input_delay` (dead time in seconds), :attr:`Plant.input_range` (actuator
  voltage range the device is rated for), :meth:`Plant.nominal_disturbance`.
* :meth:`Plant.operating_point` (equilibrium for a wanted output, or for a given actuator
  voltage), :meth:`Plant.time_constants`, :attr:`Plant.parameters` and
  :meth:`Plant.with_params` (a copy with changed parameters: the disturbance scenarios, e.g.
  ``motor.with_params(load_torque=1e-3)``).

:class:`SensedPlant` chains a physical plant, its sensor and the AFE into one :class:`Plant`
whose output is ``v_meas``; that is what :class:`ClosedLoop` runs.

Step rules of the simulation (sample period ``dt``, sample ``k`` at ``t_k = k dt``)
----------------------------------------------------------------------------------
1. ``v_meas[k] = output_map(C x_k + D p_(k-1-m) + F w_k + y0)`` -- the sensor is read just
   before the new control value takes effect, so a plant feed-through ``D`` sees the input
   held over the previous interval (and ``m`` whole samples of dead time).
2. ``e[k] = v_ref[k] - v_meas[k]``.
3. ``u[k] = clip(Cc xc_k + Dc e[k], u_min, u_max)``; ``xc_(k+1) = clip(Acd xc_k + Bcd e[k],
   x_min, x_max)`` -- the controller's continuous state space discretised exactly for a
   zero-order-held ``e`` (its state limits model integrator op-amps saturating at their
   rails).
4. ``v_act[k] = actuator(u[k])`` (clipped), ``p[k] = input_map(v_act[k])``.
5. ``x_(k+1) = Ad x_k + (ZOH input terms of p, with dead time) + Ed w_k + gd``, exact for an
   input held over ``[t_k, t_(k+1))`` (see :mod:`analog_models.discretise`).

The analog loop is continuous; sampling it adds about half a sample of delay, so ``dt`` must
be small against the closed-loop time constants (the channel presets use 1/20 or less of the
fastest plant/sensor time constant that matters). Every state is also clipped to
``+-state_guard`` (default 1e12, never reached by the physical models) so that no gain
produces an overflow or a NaN: an unstable candidate just saturates at the rails.
"""

import difflib
import math
from typing import NamedTuple

import numpy as np

from .circuit_controller import CircuitController
from .discretise import split_delay, zoh, zoh_input_delay
from .opamp import V_MID
from .validation import (finite_number as _finite, positive_integer as _positive_int,
                         positive_number as _positive, real_array as _array)

__all__ = [
    "LinearModel", "DiscreteModel", "discretise_model", "Plant", "Sensor", "SensedPlant",
    "OperatingPoint", "LinearActuator", "BatchedController", "ideal_pid", "ClosedLoop",
    "LoopResult", "step_metrics", "V_MID",
]


# ----------------------------------------------------------------------------- linear models
class LinearModel:
    """Continuous-time affine SISO model with disturbance inputs.

    ``x' = A x + B p + E w + g`` and ``y = C x + D p + F w + y0``.

    Parameters
    ----------
    A : array_like, shape (n, n)
    B : array_like, shape (n,)
        From the linear input ``p``.
    C : array_like, shape (n,)
    D : float
        Feed-through from ``p``.
    E : array_like, shape (n, nw), optional
        From the disturbance vector ``w``; default no disturbance inputs.
    F : array_like, shape (nw,), optional
        Feed-through from ``w``.
    g : array_like, shape (n,), optional
        Constant drift (an affine term, e.g. from a sensor offset inside a series chain).
    y0 : float
        Output offset (e.g. the 1.375 V of the AD22100).
    input_name, output_name : str
        For documentation and plots, with units.
    disturbance_names : tuple of str
        One name per column of ``E``.
    state_names : tuple of str, optional

    Raises
    ------
    TypeError, ValueError
        For non-numeric, non-finite or inconsistently shaped matrices.
    """

    def __init__(self, A, B, C, D=0.0, E=None, F=None, g=None, y0=0.0, *,
                 input_name="p", output_name="y", disturbance_names=(), state_names=None):
        cls = "LinearModel"
        A = _array(cls, "A", A)
        if A.ndim != 2 or A.shape[0] != A.shape[1]:
            raise ValueError(f"{cls} A must be a square matrix, not shape {A.shape}")
        n = A.shape[0]
        self.A = A
        self.B = _array(cls, "B", B).reshape(-1) if n else np.zeros(0)
        if self.B.shape != (n,):
            raise ValueError(f"{cls} B must have {n} entries, not {self.B.size}")
        self.C = _array(cls, "C", C).reshape(-1) if n else np.zeros(0)
        if self.C.shape != (n,):
            raise ValueError(f"{cls} C must have {n} entries, not {self.C.size}")
        self.D = _finite(cls, "D", float(np.asarray(D, dtype=float).reshape(())))
        names = tuple(disturbance_names)
        nw = len(names)
        self.E = np.zeros((n, nw)) if E is None else _array(cls, "E", E)
        if self.E.size != n * nw:
            raise ValueError(f"{cls} E must have shape {(n, nw)}, not {self.E.shape}")
        self.E = self.E.reshape(n, nw)
        self.F = np.zeros(nw) if F is None else _array(cls, "F", F).reshape(-1)
        if self.F.shape != (nw,):
            raise ValueError(f"{cls} F must have {nw} entries, not {self.F.size}")
        self.g = np.zeros(n) if g is None else _array(cls, "g", g).reshape(-1)
        if self.g.shape != (n,):
            raise ValueError(f"{cls} g must have {n} entries, not {self.g.size}")
        self.y0 = _finite(cls, "y0", y0)
        self.input_name = str(input_name)
        self.output_name = str(output_name)
        self.disturbance_names = names
        self.state_names = (tuple(f"x{i}" for i in range(n)) if state_names is None
                            else tuple(state_names))
        if len(self.state_names) != n:
            raise ValueError(f"{cls} state_names must have {n} entries, not "
                             f"{len(self.state_names)}")

    @property
    def n_states(self):
        return self.A.shape[0]

    @property
    def n_disturbances(self):
        return len(self.disturbance_names)

    def poles(self):
        """Eigenvalues of ``A`` (1/s)."""
        return np.linalg.eigvals(self.A) if self.n_states else np.zeros(0, dtype=complex)

    def dc_gain(self):
        """Static gain ``dy/dp`` at s = 0 (``inf`` for a pure integrator path)."""
        if self.n_states == 0:
            return self.D
        try:
            return float(self.D - self.C @ np.linalg.solve(self.A, self.B))
        except np.linalg.LinAlgError:
            return math.inf

    def to_control(self):
        """The ``p -> y`` part as a :class:`control.StateSpace` (disturbances dropped)."""
        import control
        n = self.n_states
        return control.ss(self.A, self.B.reshape(n, 1), self.C.reshape(1, n), [[self.D]])

    def series(self, second):
        """This model followed by ``second`` (whose input is this model's output).

        ``second`` must have no disturbance inputs of its own.
        """
        if second.n_disturbances:
            raise ValueError("LinearModel second must have no disturbance inputs, not "
                             f"{second.disturbance_names!r}")
        n1, n2 = self.n_states, second.n_states
        A = np.zeros((n1 + n2, n1 + n2))
        A[:n1, :n1] = self.A
        A[n1:, :n1] = np.outer(second.B, self.C)
        A[n1:, n1:] = second.A
        B = np.concatenate([self.B, second.B * self.D])
        E = np.vstack([self.E, np.outer(second.B, self.F)]) if self.n_disturbances else None
        g = np.concatenate([self.g, second.g + second.B * self.y0])
        C = np.concatenate([second.D * self.C, second.C])
        return LinearModel(
            A, B, C, second.D * self.D, E, second.D * self.F if self.n_disturbances else None,
            g, second.D * self.y0 + second.y0, input_name=self.input_name,
            output_name=second.output_name, disturbance_names=self.disturbance_names,
            state_names=self.state_names + second.state_names)

    def equilibrium(self, *, output=None, p=None, w=None):
        """Steady state for a wanted output or a given input.

        Exactly one of ``output`` and ``p`` is given. Returns ``(x, p, y)``. Least squares is
        used when the equations are singular (e.g. a plant with a pure integrator).
        """
        n = self.n_states
        w = np.zeros(self.n_disturbances) if w is None else np.asarray(w, dtype=float)
        c = self.E @ w + self.g
        if (output is None) == (p is None):
            raise ValueError("LinearModel equilibrium needs exactly one of output and p")
        if output is not None:
            M = np.zeros((n + 1, n + 1))
            M[:n, :n] = self.A
            M[:n, n] = self.B
            M[n, :n] = self.C
            M[n, n] = self.D
            rhs = np.concatenate([-c, [float(output) - self.F @ w - self.y0]])
            sol = _solve(M, rhs)
            x, p = sol[:n], float(sol[n])
        else:
            p = float(p)
            x = _solve(self.A, -(self.B * p + c)) if n else np.zeros(0)
        y = float(self.C @ x + self.D * p + self.F @ w + self.y0)
        return x, p, y


def _solve(M, rhs):
    if M.size == 0:
        return np.zeros(0)
    try:
        return np.linalg.solve(M, rhs)
    except np.linalg.LinAlgError:
        return np.linalg.lstsq(M, rhs, rcond=None)[0]


class DiscreteModel:
    """Exact ZOH discretisation of a :class:`LinearModel`, with input dead time.

    Augmented state ``xi_k = [x_k, p_(k-1), ..., p_(k-L)]`` (the past inputs form a delay
    line when a dead time or a feed-through needs them)::

        xi_(k+1) = Ad xi_k + Bd p_k + Ed w_k + gd,     y_k = Cd xi_k + Fd w_k + y0.

    Disturbances enter after the dead time (they act on the plant itself).

    Attributes
    ----------
    Ad : numpy.ndarray, shape (N, N)
    Bd, gd, Cd : numpy.ndarray, shape (N,)
    Ed : numpy.ndarray, shape (N, nw)
    Fd : numpy.ndarray, shape (nw,)
    y0 : float
    dt : float
    n_plant : int
        Continuous states ``n``; the remaining ``N - n`` entries are the delay line.
    delay_samples : int
    """

    def __init__(self, model, dt, input_delay=0.0):
        n = model.n_states
        m, delta = split_delay(input_delay, dt)
        need_prev = delta > 0 or model.D != 0.0
        L = m + 1 if need_prev else m
        N = n + L
        Ad0, G0, G1, _ = zoh_input_delay(model.A, model.B.reshape(n, 1), dt, input_delay)
        G0, G1 = G0[:, 0], G1[:, 0]
        nw = model.n_disturbances
        if n:
            _, EG = zoh(model.A, np.column_stack([model.E, model.g]), dt)
        else:
            EG = np.zeros((0, nw + 1))
        Ad = np.zeros((N, N))
        Bd = np.zeros(N)
        Ad[:n, :n] = Ad0
        # input p_(k-j) sits at column n + j - 1 (j >= 1); the current input is Bd
        if m == 0:
            Bd[:n] = G0
        else:
            Ad[:n, n + m - 1] += G0
        if delta > 0:
            Ad[:n, n + m] += G1
        if L:
            Bd[n] = 1.0
            for i in range(1, L):
                Ad[n + i, n + i - 1] = 1.0
        Cd = np.zeros(N)
        Cd[:n] = model.C
        if model.D != 0.0:
            Cd[n + m] = model.D
        Ed = np.zeros((N, nw))
        Ed[:n] = EG[:, :nw]
        gd = np.zeros(N)
        gd[:n] = EG[:, nw]
        self.Ad, self.Bd, self.Ed, self.gd, self.Cd = Ad, Bd, Ed, gd, Cd
        self.Fd = model.F.copy()
        self.y0 = model.y0
        self.dt = float(dt)
        self.n_plant = n
        self.delay_samples = m
        self.delay_remainder = delta
        self.model = model

    @property
    def n_states(self):
        return self.Ad.shape[0]

    def lift(self, x, p_prev=0.0):
        """Augmented state from a continuous state ``x`` (shape (..., n)) and the input that
        was held before ``t = 0`` (fills the delay line)."""
        x = np.asarray(x, dtype=float)
        out = np.empty(x.shape[:-1] + (self.n_states,))
        out[..., :self.n_plant] = x
        out[..., self.n_plant:] = np.asarray(p_prev, dtype=float)[..., None]
        return out

    def response(self, p, w=None, x0=None, p_prev=0.0):
        """Open-loop response to an input sequence.

        Parameters
        ----------
        p : array_like, shape (K,)
            Linear input held over ``[t_k, t_(k+1))``.
        w : array_like, shape (nw,) or (K, nw), optional
            Disturbances (default zeros).
        x0 : array_like, shape (n,), optional
            Continuous initial state (default zeros).
        p_prev : float
            Input before ``t = 0``.

        Returns
        -------
        numpy.ndarray, shape (K,)
            Linear output ``y_k`` (before any output map) at ``t_k = k dt``.
        """
        p = np.asarray(p, dtype=float).reshape(-1)
        K = p.size
        nw = self.Fd.size
        w = np.zeros((K, nw)) if w is None else np.broadcast_to(np.asarray(w, float), (K, nw))
        xi = self.lift(np.zeros(self.n_plant) if x0 is None else x0, p_prev)
        y = np.empty(K)
        for k in range(K):
            y[k] = self.Cd @ xi + self.Fd @ w[k] + self.y0
            xi = self.Ad @ xi + self.Bd * p[k] + self.Ed @ w[k] + self.gd
        return y


def discretise_model(model, dt, input_delay=0.0):
    """Shorthand for :class:`DiscreteModel` ``(model, dt, input_delay)``."""
    return DiscreteModel(model, dt, input_delay)


# ----------------------------------------------------------------------------- plants
class OperatingPoint(NamedTuple):
    """Equilibrium of a plant.

    Attributes
    ----------
    x : numpy.ndarray, shape (n,)
        Continuous state.
    p : float
        Linear input (e.g. armature voltage, heater power).
    actuator : float
        Actuator voltage that gives ``p`` (inverse of the input map).
    y : float
        Linear output (before the output map).
    output : float
        Output after the output map (for a :class:`SensedPlant`: ``v_meas``).
    disturbance : numpy.ndarray, shape (nw,)
    """

    x: np.ndarray
    p: float
    actuator: float
    y: float
    output: float
    disturbance: np.ndarray


class Plant:
    """Interface of a channel plant (see the module docstring for the contract).

    Subclasses implement :meth:`linear_model` and :attr:`parameters`; everything else has a
    default (identity maps, no dead time, zero disturbances, unlimited input range).
    """

    #: actuator voltage range the device is rated for (V)
    input_range = (-math.inf, math.inf)
    #: dead time between the actuator and the plant (s)
    input_delay = 0.0

    def linear_model(self):
        """The affine LTI part, a :class:`LinearModel`."""
        raise NotImplementedError

    @property
    def parameters(self):
        """Constructor arguments as a dict (``type(self)(**parameters)`` rebuilds the plant)."""
        raise NotImplementedError

    def with_params(self, **changes):
        """A copy with some parameters changed (disturbance scenarios)."""
        params = dict(self.parameters)
        unknown = set(changes) - set(params)
        if unknown:
            bad = sorted(unknown)[0]
            close = sorted(p for p in params if bad in p) or \
                difflib.get_close_matches(bad, params, n=1, cutoff=0.6)
            hint = f" (did you mean {' or '.join(map(repr, close))}?)" if close else ""
            raise TypeError(f"{type(self).__name__} has no parameter {bad!r}{hint}; valid: "
                            f"{', '.join(sorted(params))}")
        params.update(changes)
        return type(self)(**params)

    def input_map(self, v):
        """Actuator voltage -> linear input (vectorised). Identity by default."""
        return v

    def inverse_input_map(self, p):
        """Linear input -> actuator voltage (for operating points)."""
        return p

    def output_map(self, y):
        """Linear output -> measured output (vectorised). Identity by default."""
        return y

    def inverse_output_map(self, v):
        """Measured output -> linear output, within the output range."""
        return v

    def sensor_voltage(self, y):
        """Linear output -> the sensor's own output voltage, before any front end (where
        :class:`ClosedLoop` adds sensor effects). :meth:`output_map` by default."""
        return self.output_map(y)

    def front_end(self, v):
        """Sensor voltage -> measured output (the analog front end). Identity by default."""
        return v

    def nominal_disturbance(self):
        """Nominal disturbance vector ``w`` (shape (nw,)), e.g. the set load torque."""
        return np.zeros(self.linear_model().n_disturbances)

    def time_constants(self):
        """Named time constants in seconds (dict)."""
        lm = self.linear_model()
        return {f"pole{i}": -1.0 / p.real for i, p in enumerate(lm.poles()) if p.real < 0}

    def discretise(self, dt):
        """Exact ZOH model for sample period ``dt``, a :class:`DiscreteModel`."""
        return DiscreteModel(self.linear_model(), dt, self.input_delay)

    def operating_point(self, output=None, *, actuator=None, disturbance=None):
        """Equilibrium for a wanted (measured) output or for a given actuator voltage.

        Parameters
        ----------
        output : float, optional
            Wanted output after the output map (for a :class:`SensedPlant`, ``v_meas``).
        actuator : float, optional
            Actuator voltage; exactly one of ``output`` and ``actuator`` is given.
        disturbance : array_like, optional
            Disturbance vector (default :meth:`nominal_disturbance`).

        Returns
        -------
        OperatingPoint
        """
        lm = self.linear_model()
        w = (self.nominal_disturbance() if disturbance is None
             else np.asarray(disturbance, dtype=float).reshape(lm.n_disturbances))
        if (output is None) == (actuator is None):
            raise ValueError(f"{type(self).__name__} operating_point needs exactly one of "
                             "output and actuator")
        if output is not None:
            x, p, y = lm.equilibrium(output=float(self.inverse_output_map(float(output))), w=w)
            act = float(self.inverse_input_map(p))
        else:
            act = float(actuator)
            x, p, y = lm.equilibrium(p=float(self.input_map(act)), w=w)
        return OperatingPoint(x, p, act, y, float(self.output_map(np.float64(y))), w)


class Sensor(Plant):
    """A sensor is a :class:`Plant` whose input is the measured physical quantity.

    Subclasses add :meth:`voltage` (static transfer of the datasheet, with clipping) and
    usually clip in :meth:`output_map` to the sensor's output swing :attr:`output_range`.
    """

    output_range = (-math.inf, math.inf)

    def output_map(self, y):
        lo, hi = self.output_range
        return np.minimum(np.maximum(y, lo), hi)

    def inverse_output_map(self, v):
        lo, hi = self.output_range
        if not lo <= v <= hi:
            raise ValueError(f"{type(self).__name__} output must be within {lo}..{hi} V, not {v!r}")
        return v

    def voltage(self, quantity):
        """Steady-state output voltage for a constant input quantity (vectorised)."""
        lm = self.linear_model()
        return self.output_map(lm.dc_gain() * np.asarray(quantity, dtype=float) + lm.y0)


class SensedPlant(Plant):
    """Physical plant + sensor + analog front end, as one plant with output ``v_meas``.

    Parameters
    ----------
    plant : Plant
        Physical plant (output a physical quantity, identity output map).
    sensor : Sensor, optional
        Default: none (the plant's output is used as a voltage directly).
    afe : object, optional
        Analog front end with ``apply(v)`` and ``inverse(v)`` (see
        :class:`analog_models.afe.Afe`); default none.

    Notes
    -----
    The linear parts are chained exactly (:meth:`LinearModel.series`); the sensor's clipping
    and the AFE act on the output. The plant's own output map must be the identity (a
    nonlinearity between two dynamic blocks cannot be chained exactly).
    """

    def __init__(self, plant, sensor=None, afe=None):
        if not isinstance(plant, Plant):
            raise TypeError(f"SensedPlant plant must be a Plant, not {plant!r}")
        if sensor is not None and not isinstance(sensor, Plant):
            raise TypeError(f"SensedPlant sensor must be a Sensor, not {sensor!r}")
        if afe is not None and not (hasattr(afe, "apply") and hasattr(afe, "inverse")):
            raise TypeError(f"SensedPlant afe must have apply() and inverse(), not {afe!r}")
        self.plant, self.sensor, self.afe = plant, sensor, afe
        lm = plant.linear_model()
        self._lm = lm if sensor is None else lm.series(sensor.linear_model())

    @property
    def parameters(self):
        return {"plant": self.plant, "sensor": self.sensor, "afe": self.afe}

    def with_params(self, **changes):
        """Change parameters of the physical plant (``plant``, ``sensor`` or ``afe`` replace
        the block itself)."""
        blocks = {k: changes.pop(k) for k in ("plant", "sensor", "afe") if k in changes}
        plant = blocks.get("plant", self.plant)
        if changes:
            plant = plant.with_params(**changes)
        return SensedPlant(plant, blocks.get("sensor", self.sensor), blocks.get("afe", self.afe))

    @property
    def input_range(self):
        return self.plant.input_range

    @property
    def input_delay(self):
        return self.plant.input_delay

    def linear_model(self):
        return self._lm

    def input_map(self, v):
        return self.plant.input_map(v)

    def inverse_input_map(self, p):
        return self.plant.inverse_input_map(p)

    def output_map(self, y):
        if self.sensor is not None:
            y = self.sensor.output_map(y)
        if self.afe is not None:
            y = self.afe.apply(y)
        return y

    def sensor_voltage(self, y):
        return y if self.sensor is None else self.sensor.output_map(y)

    def front_end(self, v):
        return v if self.afe is None else self.afe.apply(v)

    def inverse_output_map(self, v):
        if self.afe is not None:
            v = float(self.afe.inverse(v))
        if self.sensor is not None:
            v = self.sensor.inverse_output_map(v)
        return v

    def nominal_disturbance(self):
        return self.plant.nominal_disturbance()

    def time_constants(self):
        tc = {f"plant.{k}": v for k, v in self.plant.time_constants().items()}
        if self.sensor is not None:
            tc.update({f"sensor.{k}": v for k, v in self.sensor.time_constants().items()})
        return tc


# ----------------------------------------------------------------------------- actuator
class LinearActuator:
    """Averaged PWM driver + H-bridge: a linear map from ``u`` to the actuator voltage.

    ``v_act = clip(gain * u + offset, v_min, v_max)``. With the PID output ``u`` relative to
    ``V_MID`` and rails of about +-2.5 V, ``gain = V_supply / 2.5 V`` makes a full-scale ``u``
    a 100 % duty cycle; ``v_min = 0`` models a one-quadrant drive (heater switch, or a motor
    bridge run forward only), ``v_min = -V_supply`` a full H-bridge. This is the averaged
    model (the PWM ripple is not simulated); the PWM driver of ``pwm_driver.py`` can take its
    place: :class:`ClosedLoop` only calls ``apply(u)`` (vectorised) and ``inverse(v)``.

    Parameters
    ----------
    gain : float
        V per V of ``u``; nonzero.
    offset : float
        V at ``u = 0``.
    v_min, v_max : float
        Output limits (V), ``v_min < v_max``.

    Raises
    ------
    TypeError, ValueError
        For non-numeric or out-of-range arguments.
    """

    def __init__(self, gain=2.4, offset=0.0, v_min=-6.0, v_max=6.0):
        cls = "LinearActuator"
        self.gain = _finite(cls, "gain", gain)
        if self.gain == 0:
            raise ValueError(f"{cls} gain must be nonzero, not {gain!r}")
        self.offset = _finite(cls, "offset", offset)
        self.v_min = _finite(cls, "v_min", v_min)
        self.v_max = _finite(cls, "v_max", v_max)
        if not self.v_min < self.v_max:
            raise ValueError(f"{cls} v_max must be > v_min, not {v_max!r}")

    def apply(self, u):
        """Actuator voltage for control voltage ``u`` (vectorised)."""
        return np.minimum(np.maximum(self.gain * u + self.offset, self.v_min), self.v_max)

    def inverse(self, v):
        """Control voltage that gives actuator voltage ``v`` (no clipping)."""
        return (np.asarray(v, dtype=float) - self.offset) / self.gain

    def __repr__(self):
        return (f"LinearActuator(gain={self.gain!r}, offset={self.offset!r}, "
                f"v_min={self.v_min!r}, v_max={self.v_max!r})")


# ----------------------------------------------------------------------------- controllers
class BatchedController:
    """A batch of continuous-time linear controllers ``e -> u`` with output limits.

    ``xc' = A xc + B e``, ``u = clip(C xc + D e, u_min, u_max)``, each state clipped to
    ``[x_min, x_max]`` (an integrator op-amp's output cannot leave its rails).

    Parameters
    ----------
    A : array_like, shape (b, n, n) (or (n, n) for a batch of one)
    B : array_like, shape (b, n) or (b, n, 1)
    C : array_like, shape (b, n) or (b, 1, n)
    D : array_like, shape (b,) or (b, 1, 1)
    u_min, u_max : float or array_like, shape (b,)
        Output rails (V relative to ``V_MID``).
    x_min, x_max : array_like, shape (n,) or (b, n), optional
        State limits; default unlimited.

    Raises
    ------
    TypeError, ValueError
        For inconsistent shapes, non-finite entries or ``u_min >= u_max``.
    """

    def __init__(self, A, B, C, D, u_min, u_max, x_min=None, x_max=None):
        cls = "BatchedController"
        A = _array(cls, "A", A)
        if A.ndim == 2:
            A = A[None]
        if A.ndim != 3 or A.shape[1] != A.shape[2]:
            raise ValueError(f"{cls} A must have shape (batch, n, n), not {A.shape}")
        b, n = A.shape[0], A.shape[1]
        if b < 1:
            raise ValueError(f"{cls} A must hold at least one controller, not shape {A.shape}")
        self.A = A
        self.B = self._shape(cls, "B", B, b, (n,))
        self.C = self._shape(cls, "C", C, b, (n,))
        self.D = self._shape(cls, "D", D, b, ())
        with np.errstate(invalid="ignore"):
            self.u_min = np.broadcast_to(np.asarray(u_min, float), (b,)).copy()
            self.u_max = np.broadcast_to(np.asarray(u_max, float), (b,)).copy()
        if not (np.all(np.isfinite(self.u_min)) and np.all(np.isfinite(self.u_max))
                and np.all(self.u_min < self.u_max)):
            raise ValueError(f"{cls} u_max must be > u_min, not {u_max!r}")
        self.x_min = (np.full((b, n), -np.inf) if x_min is None
                      else np.broadcast_to(np.asarray(x_min, float), (b, n)).copy())
        self.x_max = (np.full((b, n), np.inf) if x_max is None
                      else np.broadcast_to(np.asarray(x_max, float), (b, n)).copy())
        if np.any(np.isnan(self.x_min)) or np.any(np.isnan(self.x_max)) or np.any(
                self.x_min > self.x_max):
            raise ValueError(f"{cls} x_max must be >= x_min, not {x_max!r}")

    @staticmethod
    def _shape(cls, name, value, b, tail):
        arr = _array(cls, name, value)
        size = int(np.prod(tail)) if tail else 1
        if arr.size == size and b == 1:
            return arr.reshape((1,) + tail)
        if arr.size != b * size:
            raise ValueError(f"{cls} {name} must have {b}x{size} entries, not shape {arr.shape}")
        return arr.reshape((b,) + tail)

    @classmethod
    def from_state_space(cls, abcd, rails, x_min=None, x_max=None):
        """From a batched ``(A, B, C, D)`` tuple (e.g. ``PidCircuit.state_space(codes)``)
        and ``rails = (u_min, u_max)`` (e.g. ``PidCircuit.rails``)."""
        A, B, C, D = abcd
        lo, hi = rails
        return cls(A, B, C, D, lo, hi, x_min, x_max)

    @property
    def batch(self):
        return self.A.shape[0]

    @property
    def n_states(self):
        return self.A.shape[1]

    def take(self, index):
        """Sub-batch (``index``: int, slice or index array)."""
        idx = np.atleast_1d(np.arange(self.batch)[index])
        return BatchedController(self.A[idx], self.B[idx], self.C[idx], self.D[idx],
                                 self.u_min[idx], self.u_max[idx], self.x_min[idx],
                                 self.x_max[idx])

    def discretise(self, dt):
        """``(Ad, Bd)`` of shapes (b, n, n) and (b, n): exact ZOH for a held ``e``."""
        Ad, Bd = zoh(self.A, self.B[:, :, None], dt)
        return Ad, Bd[:, :, 0]

    def equilibrium_state(self, u0):
        """States with ``xc' = 0`` and ``C xc = u0`` at ``e = 0`` (least squares, batched).

        For the ideal PID this charges the integrator to ``u0``. A controller that cannot
        hold ``u0`` at ``e = 0`` (a leaky integrator, e.g. an op-amp model with finite gain)
        gets the least-squares state and starts with a small transient.
        """
        b, n = self.batch, self.n_states
        if n == 0:
            return np.zeros((b, 0))
        M = np.concatenate([self.A, self.C[:, None, :]], axis=1)           # (b, n+1, n)
        rhs = np.zeros((b, n + 1))
        rhs[:, n] = np.broadcast_to(np.asarray(u0, float), (b,))
        x = np.einsum("bij,bj->bi", np.linalg.pinv(M), rhs)
        return np.clip(x, self.x_min, self.x_max)

    def transfer_function(self, i=0):
        """Candidate ``i`` as a :class:`control.TransferFunction` (limits ignored)."""
        import control
        n = self.n_states
        return control.tf(control.ss(self.A[i], self.B[i].reshape(n, 1),
                                     self.C[i].reshape(1, n), [[self.D[i]]]))


def ideal_pid(kp, ki, kd, tau_d, u_min=-2.5, u_max=2.5):
    """Batch of ideal PID controllers with a first-order derivative filter.

    ``C(s) = kp + ki/s + kd s / (tau_d s + 1)`` with states ``[x_i, x_f]``::

        x_i' = ki e                      (integrator output, volts; clipped to the rails)
        x_f' = (e - x_f) / tau_d         (derivative filter)
        u    = x_i + (kd/tau_d)(e - x_f) + kp e   = x_i - (kd/tau_d) x_f + (kp + kd/tau_d) e

    Parameters
    ----------
    kp : array_like
        Proportional gain (V/V), >= 0.
    ki : array_like
        Integral gain (1/s), >= 0.
    kd : array_like
        Derivative gain (s), >= 0.
    tau_d : float or array_like
        Derivative filter time constant (s), > 0.
    u_min, u_max : float
        Output rails (V relative to ``V_MID``); the integrator is clipped to them as well.

    Returns
    -------
    BatchedController
        Batch size = broadcast size of the gains.

    Raises
    ------
    ValueError
        For negative or non-finite gains or a non-positive ``tau_d``.
    """
    arrs = np.broadcast_arrays(*(np.atleast_1d(np.asarray(v, dtype=float))
                                 for v in (kp, ki, kd, tau_d)))
    kp, ki, kd, tau = (a.reshape(-1) for a in arrs)
    for name, a in (("kp", kp), ("ki", ki), ("kd", kd)):
        if not np.all(np.isfinite(a) & (a >= 0)):
            bad = float(a[~(np.isfinite(a) & (a >= 0))][0])
            raise ValueError(f"ideal_pid {name} must be finite and >= 0, not {bad!r}")
    if not np.all(np.isfinite(tau) & (tau > 0)):
        bad = float(tau[~(np.isfinite(tau) & (tau > 0))][0])
        raise ValueError(f"ideal_pid tau_d must be positive and finite, not {bad!r}")
    b = kp.size
    A = np.zeros((b, 2, 2))
    A[:, 1, 1] = -1.0 / tau
    B = np.stack([ki, 1.0 / tau], axis=1)
    C = np.stack([np.ones(b), -kd / tau], axis=1)
    D = kp + kd / tau
    x_min = np.stack([np.full(b, float(u_min)), np.full(b, -np.inf)], axis=1)
    x_max = np.stack([np.full(b, float(u_max)), np.full(b, np.inf)], axis=1)
    return BatchedController(A, B, C, D, u_min, u_max, x_min, x_max)


# ----------------------------------------------------------------------------- simulation
class LoopResult(NamedTuple):
    """Closed-loop time series, one row per candidate.

    Attributes
    ----------
    t : numpy.ndarray, shape (K,)
        Sample times ``k dt`` (s).
    v_ref : numpy.ndarray, shape (K,)
    v_meas, e, u : numpy.ndarray, shape (b, K) or None
        Measured voltage, error, controller output (V; ``u`` relative to ``V_MID``);
        ``None`` when not stored. ``u[:, k]`` is held over ``[t_k, t_(k+1))``.
    v_act : numpy.ndarray, shape (b, K) or None
        Actuator voltage (only when asked for in ``store``).
    x_final : numpy.ndarray, shape (b, N)
        Augmented plant state after the last step.
    xc_final : numpy.ndarray, shape (b, n_c)
        Controller state after the last step.
    """

    t: np.ndarray
    v_ref: np.ndarray
    v_meas: np.ndarray
    e: np.ndarray
    u: np.ndarray
    v_act: np.ndarray
    x_final: np.ndarray
    xc_final: np.ndarray

    def metrics(self, y_final=None, y_initial=None, **kw):
        """:func:`step_metrics` of ``v_meas`` (default ``y_final`` = last reference value)."""
        yf = self.v_ref[-1] if y_final is None else y_final
        return step_metrics(self.t, self.v_meas, yf, y_initial, e=self.e, **kw)


def _has_shift_delay_line(md):
    """Whether the augmented states ``n..N-1`` of ``md`` are the plain delay line of
    :class:`DiscreteModel` (``xi[n] <- p_k``, ``xi[n+i] <- xi[n+i-1]``, nothing else), which
    :class:`_RingDelayState` can keep outside the state matrix."""
    n, N = md.n_plant, md.n_states
    if N == n:
        return False
    shift = np.zeros((N - n, N))
    shift[np.arange(1, N - n), n + np.arange(N - n - 1)] = 1.0
    line_b = np.zeros(N - n)
    line_b[0] = 1.0
    return bool(np.array_equal(md.Ad[n:], shift) and np.array_equal(md.Bd[n:], line_b)
                and not np.any(md.gd[n:]) and not np.any(md.Ed[n:]))


class _DenseState:
    """The augmented plant state ``X`` (N, b) of a batch, advanced with the full ``Ad``
    (step rules 1 and 5 of the module docstring)."""

    def __init__(self, md, X, guard):
        self.Ad, self.Bd, self.Cd, self.g = md.Ad, md.Bd[:, None], md.Cd, guard
        self.X = X

    def output(self, k):
        """``Cd xi_k`` (b,) before the output map."""
        return self.Cd @ self.X

    def advance(self, k, p, c_state):
        """``xi_(k+1) = Ad xi_k + Bd p_k + c_state``, clipped to the state guard."""
        Xp = self.Ad @ self.X
        Xp += self.Bd * p
        Xp += c_state[:, None]
        np.maximum(Xp, -self.g, out=Xp)
        np.minimum(Xp, self.g, out=Xp)
        self.X = Xp

    def final(self, k):
        """The augmented state (N, b) after step ``k - 1``."""
        return self.X


class _RingDelayState(_DenseState):
    """The same state with the dead-time line kept as a ring buffer of past inputs.

    :class:`DiscreteModel` holds the inputs ``p_(k-1) .. p_(k-L)`` as states of a shift
    register inside ``Ad``, so a dense step costs ``O(N^2 b)`` with ``N = n + L``: for a dead
    time of hundreds of samples that is 10^4-10^5 times the plant's own ``O(n^2 b)``. Here
    ``p_i`` sits in row ``i mod L`` of an (L, b) ring; a step advances the ``n`` continuous
    states with ``Ad[:n, :n]``, the (at most two) line taps that feed them and ``Bd[:n]``, and
    the new input overwrites the oldest entry. Same arithmetic up to the order of the
    floating-point sums in the plant rows (``Ad @ X`` sums the zero entries too): results agree
    with the dense step to rounding (``tests/analog/test_lti_plant.py``).
    """

    def __init__(self, md, X, guard):
        n, N = md.n_plant, md.n_states
        self.n, self.L, self.g = n, N - n, guard
        self.A0 = md.Ad[:n, :n].copy()
        self.B0 = md.Bd[:n, None].copy()
        self.C0 = md.Cd[:n].copy()
        self.taps = [(j, md.Ad[:n, n + j][:, None].copy()) for j in range(self.L)
                     if np.any(md.Ad[:n, n + j])]
        self.out_taps = [(j, float(md.Cd[n + j])) for j in range(self.L) if md.Cd[n + j] != 0]
        self.Xs = np.ascontiguousarray(X[:n])
        self.ring = np.empty((self.L, X.shape[1]))
        for j in range(self.L):                # xi[n + j] = p_(-1-j)
            self.ring[(-1 - j) % self.L] = X[n + j]

    def _past(self, k, j):
        """``p_(k-1-j)`` (b,)."""
        return self.ring[(k - 1 - j) % self.L]

    def output(self, k):
        y = self.C0 @ self.Xs
        for j, c in self.out_taps:
            y += c * self._past(k, j)
        return y

    def advance(self, k, p, c_state):
        Xp = self.A0 @ self.Xs
        Xp += self.B0 * p
        for j, col in self.taps:
            Xp += col * self._past(k, j)
        Xp += c_state[:self.n, None]
        np.maximum(Xp, -self.g, out=Xp)
        np.minimum(Xp, self.g, out=Xp)
        self.Xs = Xp
        # p_(k-L) (row k mod L) was the oldest tap read above
        np.clip(p, -self.g, self.g, out=self.ring[k % self.L])

    def final(self, k):
        X = np.empty((self.n + self.L, self.Xs.shape[1]))
        X[:self.n] = self.Xs
        for j in range(self.L):
            X[self.n + j] = self._past(k, j)
        return X


class ClosedLoop:
    """Batched sampled-data simulation of one channel's loop.

    Parameters
    ----------
    plant : Plant
        Usually a :class:`SensedPlant`; its output is ``v_meas``.
    actuator : object
        :class:`LinearActuator`, or anything with a vectorised ``apply(u)`` or
        ``averaged(u)`` (the averaged :class:`~analog_models.pwm_driver.PwmDriver`), or a
        callable ``u -> v_act``. ``inverse(v)`` is used when present; otherwise
        :meth:`actuator_inverse` bisects.
    dt : float
        Sample period (s).
    state_guard : float
        Numerical guard on every state (default 1e12).

    Notes
    -----
    A dead time of ``m`` samples is ``m`` (or ``m + 1``) delay-line states of the
    :class:`DiscreteModel`; :meth:`simulate` keeps that line as a ring buffer of past inputs
    instead of multiplying it through ``Ad``, so a step costs about the same with or without
    a dead time (a 333-sample line: ~330x faster than the dense step; results equal to
    rounding, ~1e-13 V on the plant family's delay plants, fitness tables identical).

    Raises
    ------
    TypeError, ValueError
        For a wrong plant or actuator type or a non-positive ``dt``.
    """

    def __init__(self, plant, actuator, dt, *, state_guard=1e12):
        cls = "ClosedLoop"
        if not isinstance(plant, Plant):
            raise TypeError(f"{cls} plant must be a Plant, not {plant!r}")
        if not (hasattr(actuator, "apply") or hasattr(actuator, "averaged") or callable(actuator)):
            raise TypeError(f"{cls} actuator must have apply() or averaged(), not {actuator!r}")
        self.plant = plant
        self.actuator = actuator
        self._act = (actuator.apply if hasattr(actuator, "apply") else
                     actuator.averaged if hasattr(actuator, "averaged") else actuator)
        self.dt = _positive(cls, "dt", dt)
        self.state_guard = _positive(cls, "state_guard", state_guard)
        self.model = plant.discretise(self.dt)

    def rest_point(self, disturbance=None):
        """Plant equilibrium with ``u = 0`` (e.g. motor at rest, heater off)."""
        return self.plant.operating_point(
            actuator=float(self._act(np.zeros(1))[0]), disturbance=disturbance)

    def actuator_inverse(self, v, u_range=(-1e3, 1e3)):
        """Control voltage ``u`` that makes the actuator output ``v`` (``inverse`` of the
        actuator when it has one, else bisection of the monotonic map over ``u_range``)."""
        if hasattr(self.actuator, "inverse"):
            return float(self.actuator.inverse(v))
        lo, hi = u_range
        f = lambda u: float(self._act(np.array([u]))[0]) - v  # noqa: E731
        flo = f(lo)
        for _ in range(200):
            mid = 0.5 * (lo + hi)
            fm = f(mid)
            if (fm > 0) == (flo > 0) and fm != 0:
                lo, flo = mid, fm
            else:
                hi = mid
        return 0.5 * (lo + hi)

    def simulate(self, controller, v_ref, n_steps, *, x0=None, p_prev=None,
                 controller_state=None, disturbance=None, store=("v_meas", "e", "u"),
                 sensor_effects=(), input_offset=None):
        """Run the loop for ``n_steps`` samples for every candidate of ``controller``.

        Parameters
        ----------
        controller : BatchedController or CircuitController
            ``b`` candidates: linear (only ``u`` and the states limited) or the op-amp
            circuit with every stage on its rails.
        v_ref : float or array_like, shape (n_steps,)
            Reference voltage per sample (a step: a constant, with the plant starting elsewhere).
        n_steps : int
        x0 : array_like, shape (n,) or (b, n), optional
            Continuous plant state at ``t = 0``; default :meth:`rest_point`.
        p_prev : float or array_like, shape (b,), optional
            Linear plant input held before ``t = 0`` (fills a dead-time line); default the
            rest point's (or, with ``x0``, the input that holds ``x0`` when it is a rest point:
            pass it explicitly otherwise).
        controller_state : array_like, shape (b, n_c), optional
            Default zeros (integrator discharged).
        disturbance : array_like, shape (nw,) or (n_steps, nw), optional
            Default :meth:`Plant.nominal_disturbance`.
        store : tuple of str
            Which of ``"v_meas"``, ``"e"``, ``"u"``, ``"v_act"`` to return.
        sensor_effects : sequence, optional
            Additive effects on the sensor's output voltage (e.g.
            :class:`~analog_models.sensor_ripple.ChargePumpRipple`,
            :class:`~analog_models.sensor_noise.SensorNoise`): objects with ``start(b)`` and
            ``sample(state, v_sensor, dt) -> (extra, state)``. Their sum is added to
            :meth:`Plant.sensor_voltage` before :meth:`Plant.front_end`, so the controller and
            ``v_meas`` see it. Default none (the averaged sensor).
        input_offset : float or array_like, shape (n_steps,), optional
            A voltage added to the PID output ``u`` after its rails and before the actuator
            (a test disturbance the chip injects into its own output, e.g. the load-step
            experiment of :class:`tb.bridge.evaluation.Evaluator`); the recorded ``u`` is the
            PID's own. Default none.

        Returns
        -------
        LoopResult
        """
        stages = isinstance(controller, CircuitController)
        if not (stages or isinstance(controller, BatchedController)):
            raise TypeError("ClosedLoop controller must be a BatchedController or a "
                            f"CircuitController, not {controller!r}")
        n_steps = _positive_int("ClosedLoop", "n_steps", n_steps)
        bad = set(store) - {"v_meas", "e", "u", "v_act"}
        if bad:
            raise ValueError("ClosedLoop store must name v_meas, e, u or v_act, not "
                             f"{sorted(bad)[0]!r}")
        md = self.model
        b, nc = controller.batch, controller.n_states
        nw = md.Fd.size
        g = self.state_guard

        w = self.plant.nominal_disturbance() if disturbance is None else np.asarray(
            disturbance, dtype=float)
        if w.shape == (nw,):
            w_seq = None
            c_state = md.Ed @ w + md.gd                  # (N,)
            c_out = float(md.Fd @ w + md.y0)
        elif w.shape == (n_steps, nw):
            w_seq = w
            c_state_seq = w @ md.Ed.T + md.gd            # (K, N)
            c_out_seq = w @ md.Fd + md.y0                # (K,)
        else:
            raise ValueError(f"ClosedLoop disturbance must have shape ({nw},) or "
                             f"({n_steps}, {nw}), not {w.shape}")
        r = np.broadcast_to(np.asarray(v_ref, dtype=float), (n_steps,))
        if not np.all(np.isfinite(r)):
            raise ValueError("ClosedLoop v_ref must be finite")
        d_u = None
        if input_offset is not None:
            d_u = np.broadcast_to(np.asarray(input_offset, dtype=float), (n_steps,))
            if not np.all(np.isfinite(d_u)):
                raise ValueError("ClosedLoop input_offset must be finite")
            if not np.any(d_u):
                d_u = None

        if x0 is None:
            op = self.rest_point(w if w_seq is None else w_seq[0])
            x0, p0 = op.x, op.p
        else:
            p0 = 0.0
        if p_prev is not None:
            p0 = p_prev
        X = np.ascontiguousarray(np.broadcast_to(
            md.lift(np.broadcast_to(np.asarray(x0, float), (b, md.n_plant)),
                    np.broadcast_to(np.asarray(p0, float), (b,))), (b, md.n_states)).T)
        Xc = (np.zeros((nc, b)) if controller_state is None else np.ascontiguousarray(
            np.broadcast_to(np.asarray(controller_state, float), (b, nc)).T))

        # the circuit's own step, every stage on its rails (CircuitController), or the linear
        stepper = controller.stepper(self.dt, Xc.T) if stages else None
        if not stages:
            Acd, Bcd = controller.discretise(self.dt)
            Acd = np.ascontiguousarray(Acd.transpose(1, 2, 0))     # (nc, nc, b)
            Bcd = np.ascontiguousarray(Bcd.T)                       # (nc, b)
            Cc = np.ascontiguousarray(controller.C.T)               # (nc, b)
            Dc = controller.D.copy()
            umin, umax = controller.u_min, controller.u_max
            xmin = np.ascontiguousarray(np.clip(controller.x_min, -g, g).T)
            xmax = np.ascontiguousarray(np.clip(controller.x_max, -g, g).T)
        plant = (_RingDelayState if _has_shift_delay_line(md) else _DenseState)(md, X, g)
        act, in_map, out_map = self._act, self.plant.input_map, self.plant.output_map

        effects = tuple(sensor_effects)
        for fx in effects:
            if not (callable(getattr(fx, "start", None)) and callable(getattr(fx, "sample", None))):
                raise TypeError("ClosedLoop sensor_effects must have start() and sample(), not "
                                f"{fx!r}")
        fx_state = [fx.start(b) for fx in effects]
        sensor_v, front_end, dt = self.plant.sensor_voltage, self.plant.front_end, self.dt

        rec = {name: np.empty((n_steps, b)) for name in store}
        rv, re, ru, ra = (rec.get(k) for k in ("v_meas", "e", "u", "v_act"))
        pairs = [(i, j) for i in range(nc) for j in range(nc)]
        tmp = np.empty(b)
        for k in range(n_steps):
            if w_seq is not None:
                c_state, c_out = c_state_seq[k], c_out_seq[k]
            y = plant.output(k)
            y += c_out
            if effects:
                vs = sensor_v(y)
                extra = np.zeros(b)
                for i, fx in enumerate(effects):
                    x, fx_state[i] = fx.sample(fx_state[i], vs, dt)
                    extra += x
                v = front_end(vs + extra)
            else:
                v = out_map(y)
            e = r[k] - v
            if stepper is not None:
                u = stepper.step(e)
            else:
                u = Dc * e
                for i in range(nc):
                    np.multiply(Cc[i], Xc[i], out=tmp)
                    u += tmp
                np.maximum(u, umin, out=u)
                np.minimum(u, umax, out=u)
            if nc and stepper is None:
                Xn = Bcd * e
                if nc <= 3:                     # a few row operations beat einsum here
                    for i, j in pairs:
                        np.multiply(Acd[i, j], Xc[j], out=tmp)
                        Xn[i] += tmp
                else:
                    Xn += np.einsum("ijb,jb->ib", Acd, Xc)
                np.maximum(Xn, xmin, out=Xn)
                np.minimum(Xn, xmax, out=Xn)
                Xc = Xn
            a = act(u) if d_u is None or d_u[k] == 0 else act(u + d_u[k])
            plant.advance(k, in_map(a), c_state)
            if rv is not None:
                rv[k] = v
            if re is not None:
                re[k] = e
            if ru is not None:
                ru[k] = u
            if ra is not None:
                ra[k] = a
        t = np.arange(n_steps) * self.dt
        return LoopResult(t, np.array(r), *(None if x is None else x.T for x in (rv, re, ru, ra)),
                          plant.final(n_steps).T.copy(),
                          stepper.states() if stepper is not None else Xc.T.copy())

    def step(self, controller, v_final, n_steps, *, v_initial=None, disturbance=None,
             store=("v_meas", "e", "u"), sensor_effects=()):
        """Step response: reference ``v_final`` from ``t = 0``.

        With ``v_initial=None`` the plant starts at rest (:meth:`rest_point`) and the
        controller discharged. Otherwise the plant starts at its equilibrium for
        ``v_meas = v_initial`` and the controller at the equilibrium that holds it
        (:meth:`BatchedController.equilibrium_state`), both the averaged sensor's; any
        ``sensor_effects`` (as for :meth:`simulate`) start at ``t = 0``.
        """
        if v_initial is None:
            return self.simulate(controller, v_final, n_steps, disturbance=disturbance,
                                 store=store, sensor_effects=sensor_effects)
        w0 = None if disturbance is None else np.asarray(disturbance, dtype=float)
        if w0 is not None and w0.ndim == 2:
            w0 = w0[0]
        op = self.plant.operating_point(output=v_initial, disturbance=w0)
        u0 = self.actuator_inverse(op.actuator)
        xc0 = controller.equilibrium_state(u0)
        return self.simulate(controller, v_final, n_steps, x0=op.x, p_prev=op.p,
                             controller_state=xc0, disturbance=disturbance, store=store,
                             sensor_effects=sensor_effects)


# ----------------------------------------------------------------------------- metrics
def step_metrics(t, y, y_final, y_initial=None, *, e=None, settling_threshold=0.02,
                 rise_limits=(0.1, 0.9)):
    """Step-response figures of merit, batched over leading axes.

    The definitions are those of :func:`control.step_info` (python-control 0.10.2) applied
    to the response *relative to its initial value*: ``d = y - y_initial`` with final value
    ``dF = y_final - y_initial`` (python-control assumes a step from 0).

    * ``rise_time``: first sample with ``sgn(dF) (d - 0.9 dF) >= 0`` minus the first with
      ``sgn(dF) (d - 0.1 dF) >= 0``; ``inf`` if 90 % is never reached (python-control raises).
    * ``settling_time``: the sample after the last one with ``|d/dF - 1| >= 0.02``; ``inf``
      if the last sample is still outside (python-control gives NaN).
    * ``overshoot``: ``100 (max(sgn(dF) d) - |dF|) / |dF|`` in percent, >= 0.
    * ``peak``, ``peak_time``: ``y`` and ``t`` at the largest ``|d|``.
    * ``iae`` = ``sum |e_k| dt``, ``ise`` = ``sum e_k^2 dt`` (``e`` held over each sample, as
      the controller sees it); ``e`` defaults to ``y_final - y``.
    * ``final_error``: ``y_final - y`` at the last sample.

    Parameters
    ----------
    t : array_like, shape (K,)
        Uniformly spaced sample times.
    y : array_like, shape (..., K)
    y_final : float or array_like, shape (...)
        Wanted final value (the reference).
    y_initial : float or array_like, shape (...), optional
        Default ``y[..., 0]``.
    e : array_like, shape (..., K), optional
    settling_threshold : float
    rise_limits : (float, float)

    Returns
    -------
    dict of numpy.ndarray, each of shape (...)
        NaN entries where ``y_final == y_initial``.
    """
    t = np.asarray(t, dtype=float)
    y = np.asarray(y, dtype=float)
    K = t.size
    y0 = y[..., 0] if y_initial is None else np.broadcast_to(np.asarray(y_initial, float),
                                                             y.shape[:-1])
    yf = np.broadcast_to(np.asarray(y_final, float), y.shape[:-1])
    d = y - y0[..., None]
    dF = yf - y0
    sgn = np.sign(dF)
    mag = np.abs(dF)
    z = sgn[..., None] * d
    lo_hit = z >= rise_limits[0] * mag[..., None]
    hi_hit = z >= rise_limits[1] * mag[..., None]
    i_lo, i_hi = lo_hit.argmax(-1), hi_hit.argmax(-1)
    rise = np.where(hi_hit.any(-1) & lo_hit.any(-1), t[i_hi] - t[i_lo], np.inf)
    with np.errstate(divide="ignore", invalid="ignore"):
        outside = np.abs(d / dF[..., None] - 1.0) >= settling_threshold
        any_out = outside.any(-1)
        last_out = K - 1 - outside[..., ::-1].argmax(-1)
        idx = np.where(any_out, last_out + 1, 0)
        settling = np.where(idx < K, t[np.minimum(idx, K - 1)], np.inf)
        overshoot = np.maximum(0.0, 100.0 * (z.max(-1) - mag) / mag)
    ip = np.abs(d).argmax(-1)
    peak = np.take_along_axis(y, ip[..., None], -1)[..., 0]
    peak_time = t[ip]
    err = (yf[..., None] - y) if e is None else np.asarray(e, dtype=float)
    dt = float(t[1] - t[0]) if K > 1 else 0.0
    iae = np.abs(err).sum(-1) * dt
    ise = np.square(err).sum(-1) * dt
    nan = mag == 0
    out = {"rise_time": rise, "settling_time": settling, "overshoot": overshoot,
           "peak": peak, "peak_time": peak_time}
    for key in out:
        out[key] = np.where(nan, np.nan, out[key])
    out.update(iae=iae, ise=ise, final_error=yf - y[..., -1])
    return out
