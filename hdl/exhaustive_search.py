"""Exhaustive search over every gain code: the oracle the PSO tuner's quality is measured against.

With B bits per gain there are only ``2**(3B)`` code triples (4096 at the paper's B=4), so the
exact optimum of any fitness on the grid is cheap to compute in software. The PSO tuner's result
is then judged as "found the optimum" (same fitness as the optimum) or by the ratio of its fitness
to the optimum's.

This file is pure Python/numpy: it belongs to ``hdl/`` because it is the oracle of a digital
block, and it imports nothing from :mod:`analog_models` or :mod:`tb`.
"""

from dataclasses import dataclass

import numpy as np

from .validation import check_int

__all__ = ["ExhaustiveResult", "all_codes", "exhaustive_search"]


def all_codes(gain_bits):
    """Every code triple ``(kp, ki, kd)`` as an ``(2**(3B), 3)`` integer array.

    Rows are in lexicographic order of ``(kp, ki, kd)``: row ``i`` holds
    ``kp = i >> 2B``, ``ki = (i >> B) & (2**B - 1)``, ``kd = i & (2**B - 1)``.

    Parameters
    ----------
    gain_bits : int
        Bits per gain code B, 1..8.

    Raises
    ------
    TypeError, ValueError
        If ``gain_bits`` is not an integer in 1..8.
    """
    b = check_int("all_codes", "gain_bits", gain_bits, 1, 8)
    n = 1 << b
    idx = np.arange(n ** 3, dtype=np.int64)
    return np.stack([idx >> (2 * b), (idx >> b) & (n - 1), idx & (n - 1)], axis=1)


@dataclass(frozen=True)
class ExhaustiveResult:
    """Result of :func:`exhaustive_search`.

    Attributes
    ----------
    codes : tuple of int
        Best code triple ``(kp, ki, kd)``; among equal fitness values the lexicographically
        smallest triple (the first in :func:`all_codes` order) wins.
    fitness : int or float
        Fitness of ``codes`` (the minimum of the table).
    table : numpy.ndarray
        Fitness of every code, shape ``(2**B, 2**B, 2**B)``, indexed ``table[kp, ki, kd]``.
    n_optimal : int
        How many codes reach the minimum (1 when the optimum is unique).
    evaluations : int
        Number of fitness evaluations made (always ``2**(3B)``).
    vectorized : bool
        Whether the fitness was called once on the whole ``(N, 3)`` array.
    """

    codes: tuple
    fitness: object
    table: np.ndarray
    n_optimal: int
    evaluations: int
    vectorized: bool

    def is_optimal(self, fitness):
        """True when ``fitness`` equals the optimum (any of the tied optimal codes)."""
        return fitness == self.fitness

    def quality(self, fitness):
        """``fitness / optimum`` (1.0 = optimum found); ``inf`` if the optimum is 0 and
        ``fitness`` is not."""
        if self.fitness == 0:
            return 1.0 if fitness == 0 else float("inf")
        return float(fitness) / float(self.fitness)


def exhaustive_search(fitness, gain_bits, *, vectorized=None):
    """Evaluate ``fitness`` on all ``2**(3B)`` code triples and return the best.

    Parameters
    ----------
    fitness : callable
        Lower is better. Called either once with the ``(N, 3)`` integer array of
        :func:`all_codes` (returning ``N`` values), or once per code with a tuple
        ``(kp, ki, kd)`` (returning one number).
    gain_bits : int
        Bits per gain code B, 1..8 (the table has ``2**(3B)`` entries; 4096 at B=4).
    vectorized : bool or None
        ``True``: call once with the array; ``False``: call per code; ``None`` (default): try the
        array call, and fall back to per-code calls if it raises ``TypeError``, ``ValueError`` or
        ``IndexError`` or does not return ``N`` values.

    Returns
    -------
    ExhaustiveResult
        Ties are broken deterministically: the lexicographically smallest ``(kp, ki, kd)`` among
        the codes of minimal fitness (``numpy.argmin`` over the :func:`all_codes` order).

    Raises
    ------
    TypeError, ValueError
        If ``gain_bits`` is invalid, ``vectorized`` is not a bool or None, a vectorised call with
        ``vectorized=True`` does not return ``N`` values, or a fitness value is NaN.
    """
    b = check_int("exhaustive_search", "gain_bits", gain_bits, 1, 8)
    if vectorized is not None and not isinstance(vectorized, bool):
        raise TypeError(f"exhaustive_search vectorized must be a bool or None, not {vectorized!r}")
    codes = all_codes(b)
    n_codes = codes.shape[0]
    values = None
    used_vector = False
    if vectorized is None or vectorized:
        try:
            out = np.asarray(fitness(codes))
        except (TypeError, ValueError, IndexError):
            if vectorized:
                raise
            out = None
        if out is not None and out.shape == (n_codes,):
            values, used_vector = out, True
        elif vectorized:
            shape = None if out is None else out.shape
            raise ValueError(f"exhaustive_search fitness must return {n_codes} values for the "
                             f"({n_codes}, 3) code array, not shape {shape}")
    if values is None:
        values = np.asarray([fitness((int(kp), int(ki), int(kd))) for kp, ki, kd in codes])
    if values.dtype.kind == "f" and np.isnan(values).any():
        raise ValueError("exhaustive_search fitness must not return NaN")
    best = int(np.argmin(values))      # first occurrence: the deterministic tie-break
    best_value = values[best]
    best_value = best_value.item() if hasattr(best_value, "item") else best_value
    n = 1 << b
    return ExhaustiveResult(
        codes=tuple(int(c) for c in codes[best]),
        fitness=best_value,
        table=values.reshape(n, n, n),
        n_optimal=int(np.count_nonzero(values == values[best])),
        evaluations=n_codes,
        vectorized=used_vector,
    )
