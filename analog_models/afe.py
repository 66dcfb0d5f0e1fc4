"""Analog front end: the gain/offset stage between a sensor and the chip's 0-5 V input.

``v_meas = clip(gain x v_sensor + offset, v_min, v_max)`` with ``v_min..v_max`` = 0..5 V, the
input swing every channel of the paper's Table 1 has. The three sensors of Table 1 already
deliver voltages inside 0-5 V (AD22100 0.25-4.75 V, gyro 0-5 V, tachometer F/V 0-5 V), so
their presets (:func:`table1_afe`) are unity-gain buffers; :meth:`Afe.for_range` maps any
other sensor swing (say a 0-3.3 V part, or a zoomed-in temperature span) onto 0-5 V.
"""

import math

import numpy as np

from .validation import finite_number as _finite, real_number as _real

__all__ = ["Afe", "TABLE1", "table1_afe"]

#: Paper, Table 1: sensor output swing (V) and mapping, per device.
TABLE1 = {
    "temperature": {"input_swing": (0.0, 5.0), "output_swing": (0.25, 4.75),
                    "mapping": "22.5 mV/C", "notes": "200 C span (AD22100)"},
    "gyroscope": {"input_swing": (0.0, 5.0), "output_swing": (0.0, 5.0),
                  "mapping": "107.42 mV/(rad/s)", "notes": "-23.27 to 23.27 rad/s"},
    "tachometer": {"input_swing": (0.0, 5.0), "output_swing": (0.0, 5.0),
                   "mapping": "f_out = RPM x N / 60", "notes": "N is shaft teeth"},
}


class Afe:
    """Gain/offset stage with output clipping.

    Parameters
    ----------
    gain : float
        V/V, nonzero. Default 1 (buffer).
    offset : float
        V added after the gain. Default 0.
    v_min, v_max : float
        Output swing (V); default 0..5 V, the chip's input swing (Table 1).

    Raises
    ------
    TypeError, ValueError
        For non-numeric values, a zero gain or ``v_min >= v_max``.
    """

    def __init__(self, gain=1.0, offset=0.0, v_min=0.0, v_max=5.0):
        c = "Afe"
        self.gain = _finite(c, "gain", gain)
        if self.gain == 0:
            raise ValueError(f"{c} gain must be nonzero, not {gain!r}")
        self.offset = _finite(c, "offset", offset)
        self.v_min = _finite(c, "v_min", v_min)
        self.v_max = _finite(c, "v_max", v_max)
        if not self.v_min < self.v_max:
            raise ValueError(f"{c} v_max must be > v_min, not {v_max!r}")

    @classmethod
    def for_range(cls, in_low, in_high, out_low=0.0, out_high=5.0):
        """The stage mapping ``in_low..in_high`` linearly onto ``out_low..out_high``."""
        lo, hi = _finite("Afe", "in_low", in_low), _finite("Afe", "in_high", in_high)
        if lo == hi:
            raise ValueError(f"Afe in_high must differ from in_low, not {in_high!r}")
        olo, ohi = _finite("Afe", "out_low", out_low), _finite("Afe", "out_high", out_high)
        gain = (ohi - olo) / (hi - lo)
        return cls(gain, olo - gain * lo, min(olo, ohi), max(olo, ohi))

    @property
    def input_range(self):
        """Sensor voltages that map inside the output swing (no clipping)."""
        a = (self.v_min - self.offset) / self.gain
        b = (self.v_max - self.offset) / self.gain
        return (min(a, b), max(a, b))

    def apply(self, v):
        """Output voltage for sensor voltage(s) ``v`` (vectorised)."""
        return np.minimum(np.maximum(self.gain * v + self.offset, self.v_min), self.v_max)

    def inverse(self, v):
        """Sensor voltage for an output voltage inside the swing."""
        v = _real("Afe", "v", v) if np.ndim(v) == 0 else np.asarray(v, dtype=float)
        if np.any((np.asarray(v) < self.v_min) | (np.asarray(v) > self.v_max)):
            raise ValueError(f"Afe v must be within {self.v_min}..{self.v_max} V, not {v!r}")
        return (v - self.offset) / self.gain

    def __repr__(self):
        return (f"Afe(gain={self.gain!r}, offset={self.offset!r}, v_min={self.v_min!r}, "
                f"v_max={self.v_max!r})")


def table1_afe(device):
    """Preset for a Table 1 device (``"temperature"``, ``"gyroscope"``, ``"tachometer"``):
    a unity buffer, since each output swing lies inside the 0-5 V input swing."""
    if device not in TABLE1:
        raise ValueError(f"table1_afe device must be one of {sorted(TABLE1)}, not {device!r}")
    lo, hi = TABLE1[device]["input_swing"]
    olo, ohi = TABLE1[device]["output_swing"]
    assert lo <= olo and ohi <= hi and math.isfinite(lo)
    return Afe(1.0, 0.0, lo, hi)
