"""White sensor noise at the loop's sample rate, as an additive sensor effect.

:class:`SensorNoise` adds an independent Gaussian sample of standard deviation ``rms`` to the
sensor output at every loop sample (``dt``): band-limited white noise whose one-sided density
is ``rms * sqrt(2 dt)`` V/sqrt(Hz) up to the loop's Nyquist frequency ``1 / (2 dt)``. Every
candidate of a batch, and every run started from the same seed, sees the same sequence: a
replica experiment compares codes under identical noise (common random numbers), and a
fitness table is reproducible.

Examples
--------
>>> n = SensorNoise(0.01, seed=3)
>>> state = n.start(2)
>>> v, state = n.sample(state, [1.0, 2.0], 1e-4)
>>> bool(v[0] == v[1])
True
"""

import numpy as np

from .validation import check_int, nonnegative_number as _nonnegative

__all__ = ["SensorNoise"]


class SensorNoise:
    """Additive white Gaussian noise on a sensor's output (module docstring).

    Parameters
    ----------
    rms : float
        Standard deviation per loop sample (V), >= 0.
    seed : int
        Seed of the sequence, >= 0.

    Attributes
    ----------
    rms : float
    seed : int

    Raises
    ------
    TypeError, ValueError
        For a non-numeric or negative ``rms`` or a seed that is not an integer >= 0.
    """

    def __init__(self, rms, seed=0):
        self.rms = _nonnegative("SensorNoise", "rms", rms)
        self.seed = check_int("SensorNoise", "seed", seed, minimum=0)

    def density(self, dt):
        """One-sided noise density (V/sqrt(Hz)) of the sequence at sample period ``dt``."""
        return self.rms * np.sqrt(2.0 * dt)

    def start(self, batch):
        """The effect's state: a generator at the start of the seed's sequence."""
        return np.random.default_rng(self.seed)

    def sample(self, state, v_sensor, dt):
        """``(noise, state)``: one sample, the same for every candidate (shape of
        ``v_sensor``)."""
        shape = np.shape(v_sensor)
        return np.full(shape, self.rms * state.standard_normal()), state

    def __repr__(self):
        return f"SensorNoise(rms={self.rms!r}, seed={self.seed!r})"
