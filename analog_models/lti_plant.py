"""Any python-control LTI system (optionally with a dead time) as a channel plant.

Dead-time rule: the plant input is delayed by ``dead_time``; the closed loop holds the input
constant over each sample (zero-order hold), so the delay is discretised *exactly* for any
dead time (modified z-transform, see :func:`analog_models.discretise.zoh_input_delay`). A dead
time that is a multiple ``m dt`` of the sample period is a pure delay line of ``m`` samples;
otherwise the remainder splits one sample's input between two intervals. Exactness needs the
input to change only at sample instants, which holds in
:class:`~analog_models.closed_loop.ClosedLoop`.
"""

import math

import numpy as np

from .closed_loop import LinearModel, Plant
from .validation import nonnegative_number as _nonnegative, real_pair as _range

__all__ = ["LtiPlant"]


class LtiPlant(Plant):
    """A continuous-time SISO LTI system with an optional input dead time.

    Parameters
    ----------
    system : control.TransferFunction, control.StateSpace, or (num, den)
        Continuous-time, one input, one output. Its output is used as the channel's voltage
        (or wrap it in a :class:`~analog_models.closed_loop.SensedPlant`).
    dead_time : float
        Input dead time (s), >= 0.
    input_range : (float, float)
        Rated input range (for documentation and presets); default unlimited.
    output_range : (float, float) or None
        If given, the output is clipped to it (a sensor's swing); default no clipping.

    input_disturbance : float
        The disturbance input's set value: it adds to the plant input after the dead time (a
        load disturbance, in the input's units); default 0. A scenario changes it
        (``with_params(input_disturbance=-0.3)``).

    Raises
    ------
    TypeError
        ``system`` is not an LTI system or a (num, den) pair.
    ValueError
        It is discrete-time or not SISO, or an argument is out of range.
    """

    def __init__(self, system, dead_time=0.0, input_range=(-math.inf, math.inf),
                 output_range=None, input_disturbance=0.0):
        import control
        c = "LtiPlant"
        if isinstance(system, tuple) and len(system) == 2:
            try:
                sys = control.tf(*system)
            except Exception:
                raise TypeError(f"{c} system must be a TransferFunction, StateSpace or "
                                f"(num, den), not {system!r}") from None
        elif isinstance(system, (control.TransferFunction, control.StateSpace)):
            sys = system
        else:
            raise TypeError(f"{c} system must be a TransferFunction, StateSpace or (num, den), "
                            f"not {system!r}")
        if not sys.isctime(strict=False) or (sys.dt not in (0, None)):
            raise ValueError(f"{c} system must be continuous-time, not dt={sys.dt!r}")
        if sys.ninputs != 1 or sys.noutputs != 1:
            raise ValueError(f"{c} system must be SISO, not {sys.noutputs}x{sys.ninputs}")
        self.system = system
        self._ss = control.ss(sys)
        self.dead_time = _nonnegative(c, "dead_time", dead_time)
        self.input_delay = self.dead_time
        self.input_range = _range(c, "input_range", input_range, allow_inf=True)
        self.output_range = None if output_range is None else _range(c, "output_range",
                                                                     output_range)
        if isinstance(input_disturbance, bool) or not isinstance(input_disturbance,
                                                                 (int, float, np.floating,
                                                                  np.integer)) \
                or not math.isfinite(input_disturbance):
            raise ValueError(f"{c} input_disturbance must be a finite number, not "
                             f"{input_disturbance!r}")
        self.input_disturbance = float(input_disturbance)

    @property
    def parameters(self):
        return {"system": self.system, "dead_time": self.dead_time,
                "input_range": self.input_range, "output_range": self.output_range,
                "input_disturbance": self.input_disturbance}

    def nominal_disturbance(self):
        return np.array([self.input_disturbance])

    def linear_model(self):
        s = self._ss
        A, B = np.asarray(s.A, float), np.asarray(s.B, float)
        C, D = np.asarray(s.C, float), np.asarray(s.D, float)
        n = A.shape[0]
        return LinearModel(A, B.reshape(n), C.reshape(n), float(D[0, 0]), E=B.reshape(n, 1),
                           F=[float(D[0, 0])], disturbance_names=("input_disturbance",))

    def output_map(self, y):
        if self.output_range is None:
            return y
        return np.clip(y, *self.output_range)

    def inverse_output_map(self, v):
        if self.output_range is not None and not self.output_range[0] <= v <= self.output_range[1]:
            raise ValueError(f"LtiPlant output must be within {self.output_range}, not {v!r}")
        return v

    def time_constants(self):
        tc = super().time_constants()
        if self.dead_time:
            tc["dead_time"] = self.dead_time
        return tc

    def __repr__(self):
        return f"LtiPlant({self.system!r}, dead_time={self.dead_time!r})"

    def __reduce__(self):
        # python-control's systems hold lambdas and do not pickle; a plant travels to a
        # simulator process (the bridge's Verilog backends) as its state-space matrices
        s = self._ss
        mats = tuple(np.asarray(m, float).tolist() for m in (s.A, s.B, s.C, s.D))
        return (_rebuild, (mats, self.dead_time, self.input_range, self.output_range,
                           self.input_disturbance))


def _rebuild(mats, dead_time, input_range, output_range, input_disturbance):
    """An :class:`LtiPlant` from its state-space matrices (unpickling)."""
    import control
    return LtiPlant(control.ss(*(np.asarray(m, float) for m in mats)), dead_time=dead_time,
                    input_range=input_range, output_range=output_range,
                    input_disturbance=input_disturbance)
