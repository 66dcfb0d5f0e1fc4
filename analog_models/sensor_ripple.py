"""Pulse ripple of the tachometer's charge-pump F/V converter, as an additive sensor effect.

The averaged tachometer model (:class:`~analog_models.tachometer.TachometerSensor`) keeps only
the mean of the F/V output. The switched converter adds ``Q / C_f`` to the filter capacitor at
each pulse and lets ``R_L`` discharge it in between, so at a steady pulse rate ``f`` the
output is, over one pulse period ``T = 1 / f`` (phase ``phi = t / T`` in [0, 1)),

    v(phi) = V+ exp(-phi x),   x = T / (R_L C_f),   V+ = (Q / C_f) / (1 - exp(-x)),

whose mean is ``Q R_L f`` (the averaged model) and whose peak-to-peak is exactly ``Q / C_f``
whatever the speed. :class:`ChargePumpRipple` adds ``v(phi) - mean`` to the averaged output.
With the channel-1 defaults (2 pulses per revolution, ``Q / C_f`` = 0.32 V) that is 13 % of the
mean at 5000 rpm and larger than the fitness sensors' bands: it is what the paper's
comparators would see.

The pulse rate is taken from the averaged output (``f = v / (Q R_L)``): exact in steady state;
in a transient the ripple's frequency follows the shaft with the filter's lag
(``R_L C_f`` = 47 ms), while its amplitude, which does not depend on the speed, is right.

Examples
--------
>>> from analog_models.tachometer import TachometerSensor
>>> r = ChargePumpRipple(TachometerSensor())
>>> round(r.peak_to_peak, 4)
0.3191
"""

import math

import numpy as np

from .validation import finite_number as _finite

__all__ = ["ChargePumpRipple"]


class ChargePumpRipple:
    """Zero-mean pulse ripple of a charge-pump F/V tachometer (module docstring).

    Parameters
    ----------
    tachometer : TachometerSensor
        The converter whose ``Q``, ``C_f`` and ``R_L`` set the ripple.
    phase : float
        Pulse phase in [0, 1) at ``t = 0`` (0: a pulse has just arrived).

    Attributes
    ----------
    peak_to_peak : float
        ``Q / C_f`` (V).
    time_constant, volts_per_hz : float
        ``R_L C_f`` (s) and ``Q R_L`` (V/Hz) of the converter.

    Raises
    ------
    TypeError
        If ``tachometer`` has no charge-pump parameters.
    ValueError
        If ``phase`` is not in [0, 1).
    """

    def __init__(self, tachometer, phase=0.0):
        for name in ("charge_per_pulse", "filter_capacitance", "time_constant",
                     "volts_per_hz"):
            if not hasattr(tachometer, name):
                raise TypeError("ChargePumpRipple tachometer must be a TachometerSensor, not "
                                f"{tachometer!r}")
        phase = _finite("ChargePumpRipple", "phase", phase)
        if not 0.0 <= phase < 1.0:
            raise ValueError(f"ChargePumpRipple phase must be in [0, 1), not {phase!r}")
        self.peak_to_peak = tachometer.charge_per_pulse / tachometer.filter_capacitance
        self.time_constant = tachometer.time_constant
        self.volts_per_hz = tachometer.volts_per_hz
        self.phase = phase

    def waveform(self, phase, frequency):
        """The ripple (V) at pulse ``phase`` in [0, 1) for a steady pulse rate (Hz); 0 where
        the rate is not positive (no pulses, no ripple). Vectorised."""
        phase = np.asarray(phase, dtype=float)
        f = np.asarray(frequency, dtype=float)
        moving = f > 0
        x = np.where(moving, 1.0 / (np.where(moving, f, 1.0) * self.time_constant), 1.0)
        # -expm1(-x) = 1 - exp(-x) without cancellation at high rates (small x)
        r = np.exp(-phase * x) / -np.expm1(-x) - 1.0 / x
        return np.where(moving, self.peak_to_peak * r, 0.0)

    def start(self, batch):
        """The effect's state for ``batch`` candidates: the pulse phase of each."""
        return np.full(batch, self.phase)

    def sample(self, state, v_sensor, dt):
        """The ripple added to the averaged output ``v_sensor`` (V, shape (b,)) at this sample,
        and the state ``dt`` seconds later: ``(ripple, state)``."""
        f = np.maximum(np.asarray(v_sensor, dtype=float), 0.0) / self.volts_per_hz
        ripple = self.waveform(state, f)
        return ripple, np.mod(state + f * dt, 1.0)

    def __repr__(self):
        return (f"ChargePumpRipple(peak_to_peak={self.peak_to_peak:.4g}, "
                f"time_constant={self.time_constant:.4g}, phase={self.phase!r})")


def ripple_fraction(tachometer, rpm):
    """Peak-to-peak ripple as a fraction of the mean output at ``rpm``: ``1 / (f R_L C_f)``."""
    f = float(tachometer.frequency_from_rpm(rpm))
    return math.inf if f <= 0 else 1.0 / (f * tachometer.time_constant)
