"""Synthetic fitness landscapes over the gain-code grid, for tests and benchmarks of the PSO tuner.

Each landscape maps a code triple ``(kp, ki, kd)`` (each ``0..2**B - 1``) to an unsigned integer
fitness in ``0..2**fitness_bits - 1`` (lower is better), the same contract the tuner's
``fitness`` input has. They are vectorised: call one with an ``(N, 3)`` integer array to get
``N`` values, or with one triple to get a Python ``int``.

- :class:`Bowl`: a separable quadratic bowl with its unique minimum at a known code.
- :class:`RandomTable`: independent uniform values per code (no structure at all: the PSO can only
  get lucky; its hit rate measures the coverage of its evaluations).
- :class:`Deceptive`: a broad shallow basin that attracts the swarm, and a narrow deeper basin
  elsewhere that holds the global minimum.

Pure numpy; no dependency on :mod:`analog_models` or :mod:`tb`.
"""

import numpy as np

from .validation import check_code_triple as _check_codes, check_int as _check_int

__all__ = ["Bowl", "Deceptive", "Landscape", "RandomTable", "standard_landscapes"]


class Landscape:
    """Base class: a fitness table over all codes, evaluated by indexing.

    Parameters
    ----------
    gain_bits : int
        Bits per gain code B, 1..8.
    fitness_bits : int
        Width of the fitness values, 1..32 (values are clipped to ``0..2**fitness_bits - 1``,
        as a saturating hardware accumulator would).

    Attributes
    ----------
    gain_bits, fitness_bits : int
    table : numpy.ndarray
        ``int64`` array of shape ``(2**B, 2**B, 2**B)``, indexed ``table[kp, ki, kd]``.
    name : str
        Short name for reports.
    """

    name = "landscape"

    def __init__(self, gain_bits=4, fitness_bits=16):
        owner = type(self).__name__
        self.gain_bits = _check_int(owner, "gain_bits", gain_bits, 1, 8)
        self.fitness_bits = _check_int(owner, "fitness_bits", fitness_bits, 1, 32)
        self.table = None

    @property
    def fitness_max(self):
        return (1 << self.fitness_bits) - 1

    def _finish(self, values):
        n = 1 << self.gain_bits
        values = np.clip(np.rint(np.asarray(values, dtype=np.float64)), 0, self.fitness_max)
        self.table = values.astype(np.int64).reshape(n, n, n)

    def _grid(self):
        n = 1 << self.gain_bits
        return np.meshgrid(np.arange(n), np.arange(n), np.arange(n), indexing="ij")

    def __call__(self, codes):
        """Fitness of one triple (returns ``int``) or of an ``(N, 3)`` array (returns ``(N,)``)."""
        arr = np.asarray(codes)
        if arr.ndim == 1:
            if arr.shape != (3,):
                raise ValueError(f"{type(self).__name__} codes must be a triple or an (N, 3) "
                                 f"array, not shape {arr.shape}")
            return int(self.table[arr[0], arr[1], arr[2]])
        if arr.ndim != 2 or arr.shape[1] != 3:
            raise ValueError(f"{type(self).__name__} codes must be a triple or an (N, 3) "
                             f"array, not shape {arr.shape}")
        return self.table[arr[:, 0], arr[:, 1], arr[:, 2]]

    def minimum(self):
        """``(codes, fitness)`` of the minimum; ties: lexicographically smallest code."""
        flat = int(np.argmin(self.table))
        n = 1 << self.gain_bits
        codes = (flat // (n * n), (flat // n) % n, flat % n)
        return codes, int(self.table.flat[flat])

    def __repr__(self):
        return f"<{type(self).__name__} B={self.gain_bits}>"


class Bowl(Landscape):
    """Quadratic bowl ``offset + scale * sum_d weight_d * (code_d - center_d)**2``.

    Parameters
    ----------
    gain_bits, fitness_bits : int
        See :class:`Landscape`.
    center : tuple of 3 int or None
        The minimum (unique, fitness ``offset``). ``None``: drawn from ``seed``.
    weights : tuple of 3 positive numbers
        Per-axis curvature (an anisotropic bowl is a harder test of the per-dimension update).
    offset : int
        Fitness at the minimum.
    seed : int
        Seed for ``center`` when it is ``None``.

    Notes
    -----
    ``scale`` is chosen so that the farthest code just fits ``fitness_bits``; values never clip,
    so the minimum is unique.
    """

    name = "bowl"

    def __init__(self, gain_bits=4, center=None, weights=(1.0, 1.0, 1.0), offset=100,
                 fitness_bits=16, seed=0):
        super().__init__(gain_bits, fitness_bits)
        top = (1 << self.gain_bits) - 1
        if center is None:
            rng = np.random.default_rng(seed)
            center = tuple(int(c) for c in rng.integers(0, top + 1, size=3))
        self.center = _check_codes("Bowl", "center", center, self.gain_bits)
        w = np.asarray(weights, dtype=np.float64)
        if w.shape != (3,) or not np.all(w > 0):
            raise ValueError(f"Bowl weights must be 3 positive numbers, not {weights!r}")
        self.weights = tuple(float(x) for x in w)
        self.offset = _check_int("Bowl", "offset", offset, 0, self.fitness_max - 1)
        kp, ki, kd = self._grid()
        c = self.center
        q = w[0] * (kp - c[0]) ** 2 + w[1] * (ki - c[1]) ** 2 + w[2] * (kd - c[2]) ** 2
        # Largest q over the grid: each axis at its farther end from the centre.
        qmax = sum(wd * max(cd, top - cd) ** 2 for wd, cd in zip(w, c)) or 1.0
        self.scale = max(1.0, np.floor((self.fitness_max - self.offset) / qmax))
        self._finish(self.offset + self.scale * q)


class RandomTable(Landscape):
    """Independent uniform integer fitness per code, ``0..2**fitness_bits - 1``.

    Parameters
    ----------
    gain_bits, fitness_bits : int
        See :class:`Landscape`.
    seed : int
        ``numpy.random.default_rng`` seed.
    """

    name = "random"

    def __init__(self, gain_bits=4, fitness_bits=16, seed=0):
        super().__init__(gain_bits, fitness_bits)
        n = 1 << self.gain_bits
        rng = np.random.default_rng(seed)
        self.seed = seed
        self._finish(rng.integers(0, self.fitness_max + 1, size=n ** 3))


class Deceptive(Landscape):
    """Broad shallow basin (local minimum) plus a narrow deep basin (global minimum).

    ``F = min(local_floor + broad * d2(code, local), global_floor + narrow * d2(code, global))``
    with ``d2`` the squared Euclidean code distance. The broad basin covers almost the whole grid,
    so a swarm that follows its gradient converges to the local minimum; only a particle that
    lands within a few codes of the global centre sees the deeper basin.

    Parameters
    ----------
    gain_bits, fitness_bits : int
        See :class:`Landscape`.
    local_center, global_center : tuple of 3 int or None
        ``None``: about 0.3 and 0.8 of the code range on each axis (kept apart).
    local_floor, global_floor : float
        Minimum values of the two basins, as fractions of the fitness range
        (``global_floor < local_floor``).
    narrow_radius : float or None
        Code distance from the global centre at which the narrow basin rises to the local floor;
        further out it keeps rising steeply until it meets the broad basin. ``None``: 1/6 of the
        code range, ``(2**B - 1) / 6`` (2.5 codes at B=4, where 81 of the 4096 codes beat the
        local minimum), so the basin stays a similar fraction of the grid for every B.
    """

    name = "deceptive"

    def __init__(self, gain_bits=4, local_center=None, global_center=None, local_floor=0.12,
                 global_floor=0.03, narrow_radius=None, fitness_bits=16):
        super().__init__(gain_bits, fitness_bits)
        top = (1 << self.gain_bits) - 1
        if local_center is None:
            local_center = tuple(int(round(f * top)) for f in (0.27, 0.33, 0.3))
        if global_center is None:
            global_center = tuple(int(round(f * top)) for f in (0.8, 0.87, 0.73))
        self.local_center = _check_codes("Deceptive", "local_center", local_center,
                                         self.gain_bits)
        self.global_center = _check_codes("Deceptive", "global_center", global_center,
                                          self.gain_bits)
        if self.local_center == self.global_center:
            raise ValueError("Deceptive local_center and global_center must differ")
        if not 0 <= global_floor < local_floor < 1:
            raise ValueError(f"Deceptive floors must satisfy 0 <= global_floor < local_floor "
                             f"< 1, not {global_floor!r}, {local_floor!r}")
        if narrow_radius is None:
            narrow_radius = top / 6
        if not narrow_radius > 0:
            raise ValueError(f"Deceptive narrow_radius must be positive, not {narrow_radius!r}")
        self.narrow_radius = float(narrow_radius)
        fmax = float(self.fitness_max)
        kp, ki, kd = self._grid()
        lc, gc = self.local_center, self.global_center
        d2l = (kp - lc[0]) ** 2 + (ki - lc[1]) ** 2 + (kd - lc[2]) ** 2
        d2g = (kp - gc[0]) ** 2 + (ki - gc[1]) ** 2 + (kd - gc[2]) ** 2
        d2l_max = max(int(d2l.max()), 1)
        broad = (0.95 - local_floor) * fmax / d2l_max
        narrow = (local_floor - global_floor) * fmax / (narrow_radius ** 2)
        values = np.minimum(local_floor * fmax + broad * d2l, global_floor * fmax + narrow * d2g)
        self.local_floor, self.global_floor = float(local_floor), float(global_floor)
        self._finish(values)


def standard_landscapes(gain_bits=4, seed=0):
    """The three landscapes the tests and benchmarks use, for one seed.

    The bowl's centre and the random table depend on ``seed``; the deceptive landscape is fixed
    (its basins sit at fixed fractions of the code range).

    Returns
    -------
    dict
        ``{"bowl": Bowl, "random": RandomTable, "deceptive": Deceptive}``.
    """
    return {
        "bowl": Bowl(gain_bits, seed=seed, weights=(1.0, 2.0, 0.5)),
        "random": RandomTable(gain_bits, seed=seed),
        "deceptive": Deceptive(gain_bits),
    }
