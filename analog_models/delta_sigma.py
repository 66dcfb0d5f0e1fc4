"""1-bit error sensors for the fitness accumulator: first-order delta-sigma modulators.

The digital core has no ADC (paper: "No ADCs were used in the entire system set-up"); the
fitness ``F = beta * Error + alpha * Overshoot`` is built by counting the ones of two 1-bit
streams over an evaluation window (DESIGN.md section 3):

* :class:`AbsErrorSensor` -- a precision full-wave rectifier ``|e|`` followed by a
  :class:`DeltaSigmaModulator` (full scale 2.5 V: ``|e|`` relative to ``V_MID`` cannot exceed
  the 2.5 V half-supply);
* :class:`OvershootSensor` -- ``overshoot = max(0, d (y - ref))`` with ``d = +-1`` the direction
  of the set-point step, **peak-held** over the window (the hold is reset at the window start),
  followed by a modulator (full scale 0.5 V, chosen: 20 % of the largest 2.5 V step; a larger
  overshoot saturates the sensor at one count per sample, the worst fitness anyway).

Modulator model (one sample per modulator clock, i.e. per channel ``tick``): the
integrate-and-fire form of a first-order delta-sigma modulator (integrator, comparator, 1-bit
feedback DAC)::

    s <- s + clip(x, 0, FS);  bit = (s >= FS);  s <- s - FS * bit,   s in [0, FS)

so ``count = sum(bits) = (sum(x) + s_start - s_end) / FS`` and, for any window,
``|count - sum(x)/FS| < 1`` (the integrator residual is less than one full scale). With the
default start ``s = FS/2`` the first window's error is below 1/2 count. The accumulation is
done in exact integer arithmetic on a 2**-32 FS grid (the quantisation adds < 2.4e-10 FS per
sample), fully vectorised (cumulative sum over time), batch on the leading axes.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from .validation import (check_real as _check_real, float_array as _as_float_array,
                         format_value as _fmt)

__all__ = ["DeltaSigmaModulator", "DeltaSigmaState", "AbsErrorSensor", "OvershootSensor",
           "OvershootState"]

_Q = 1 << 32  # integer grid: one full scale = 2**32


class DeltaSigmaState(NamedTuple):
    """Integrator residual ``s`` in [0, FS) (V), shape = batch shape."""

    residual: np.ndarray


class OvershootState(NamedTuple):
    """Peak-hold value (V) and modulator state of an :class:`OvershootSensor`."""

    held: np.ndarray
    modulator: DeltaSigmaState


class DeltaSigmaModulator:
    """First-order 1-bit delta-sigma modulator of a unipolar input ``0 <= x <= full_scale``.

    Parameters
    ----------
    full_scale : float
        Input giving a bit density of 1 (V), > 0. Default 2.5 V.
    initial : float
        Integrator start value as a fraction of ``full_scale``, in [0, 1). Default 0.5
        (mid-scale, halves the worst-case error of the first window).

    Attributes
    ----------
    full_scale, initial : float

    Raises
    ------
    TypeError
        Non-real parameters.
    ValueError
        ``full_scale <= 0`` or ``initial`` outside [0, 1).
    """

    _owner = "DeltaSigmaModulator"

    def __init__(self, full_scale=2.5, initial=0.5):
        o = self._owner
        self.full_scale = _check_real(o, "full_scale", full_scale, minimum=0.0, min_open=True)
        self.initial = _check_real(o, "initial", initial, minimum=0.0, maximum=1.0,
                                   max_open=True)

    def __repr__(self):
        return f"{type(self).__name__}(full_scale={self.full_scale:g})"

    def initial_state(self, shape=()):
        """Integrator at ``initial * full_scale`` for every batch element."""
        return DeltaSigmaState(np.full(shape, self.initial * self.full_scale))

    def _residual_int(self, state, shape):
        if state is None:
            state = self.initial_state(shape)
        if not isinstance(state, DeltaSigmaState):
            raise TypeError(f"{self._owner} state must be a DeltaSigmaState, not {_fmt(state)}")
        r = np.broadcast_to(np.asarray(state.residual, dtype=float), shape)
        if not np.all((r >= 0) & (r < self.full_scale)):
            raise ValueError(f"{self._owner} state must have residuals in [0, full_scale), not "
                             f"{_fmt(r)}")
        return np.minimum(np.round(r / self.full_scale * _Q).astype(np.int64), _Q - 1)

    def _modulate(self, x, state):
        xi = np.round(np.clip(x, 0.0, self.full_scale) / self.full_scale * _Q).astype(np.int64)
        s0 = self._residual_int(state, x.shape[:-1])
        total = s0[..., None] + np.cumsum(xi, axis=-1)
        fires = total // _Q
        prev = np.concatenate([np.zeros(x.shape[:-1] + (1,), np.int64), fires[..., :-1]],
                              axis=-1)
        bits = (fires - prev).astype(bool)
        residual = (total[..., -1] - _Q * fires[..., -1]) / _Q * self.full_scale
        return bits, DeltaSigmaState(residual)

    def run(self, x, *, state=None, return_state=False):
        """Bit stream for input samples ``x`` of shape (..., T) (V; clipped to [0, FS]).

        Returns
        -------
        numpy.ndarray of bool, shape (..., T)  (or ``(bits, state)``)
        """
        x = np.atleast_1d(_as_float_array(self._owner, "x", x))
        bits, st = self._modulate(x, state)
        return (bits, st) if return_state else bits

    def count(self, x, *, state=None, return_state=False):
        """Number of ones over the window (int64, batch shape). ``~ sum(x)/FS``, error < 1."""
        bits, st = self.run(x, state=state, return_state=True)
        n = bits.sum(axis=-1, dtype=np.int64)
        return (n, st) if return_state else n

    def expected_count(self, x):
        """The ideal count ``sum(clip(x, 0, FS)) / FS`` (float, batch shape)."""
        x = np.atleast_1d(_as_float_array(self._owner, "x", x))
        return np.clip(x, 0.0, self.full_scale).sum(axis=-1) / self.full_scale


class AbsErrorSensor(DeltaSigmaModulator):
    """``|e|`` sensor: ideal precision full-wave rectifier + :class:`DeltaSigmaModulator`.

    Parameters
    ----------
    full_scale : float
        ``|e|`` giving one count per sample (V). Default 2.5 V (the half supply: ``|e|``
        relative to ``V_MID`` cannot exceed it).
    initial : float
        As for :class:`DeltaSigmaModulator`.

    Attributes
    ----------
    full_scale, initial : float

    Raises
    ------
    TypeError, ValueError
        As for :class:`DeltaSigmaModulator`.
    """

    _owner = "AbsErrorSensor"

    def rectify(self, e):
        """The rectified input ``|e|`` (V)."""
        return np.abs(np.atleast_1d(_as_float_array(self._owner, "e", e)))

    def run(self, e, *, state=None, return_state=False):
        """Bit stream of ``|e|``; ``e`` of shape (..., T) in volts."""
        return super().run(self.rectify(e), state=state, return_state=return_state)

    def count(self, e, *, state=None, return_state=False):
        """Ones over the window, ``~ sum(|e|)/FS`` with error < 1."""
        return super().count(self.rectify(e), state=state, return_state=return_state)

    def expected_count(self, e):
        """``sum(clip(|e|, 0, FS)) / FS``."""
        return super().expected_count(self.rectify(e))


class OvershootSensor(DeltaSigmaModulator):
    """Peak-held overshoot sensor: ``held = running max of max(0, d (y - ref))`` -> modulator.

    The peak detector is ideal (no droop) and is reset to 0 at the start of each window
    (i.e. each call without ``state``); so the count is ``~ sum_k held_k / FS``, which weighs
    an early overshoot by the remaining window length.

    Parameters
    ----------
    full_scale : float
        Held overshoot giving one count per sample (V). Default 0.5 V (see module docstring).
    initial : float
        As for :class:`DeltaSigmaModulator`.

    Attributes
    ----------
    full_scale, initial : float

    Raises
    ------
    TypeError, ValueError
        As for :class:`DeltaSigmaModulator`.
    """

    _owner = "OvershootSensor"

    def __init__(self, full_scale=0.5, initial=0.5):
        super().__init__(full_scale, initial)

    def held(self, y, ref, direction=None, *, held0=None):
        """Peak-held overshoot (V), shape (..., T).

        Parameters
        ----------
        y, ref : array_like
            Plant output (measured voltage) and reference (V), time last, broadcast.
        direction : array_like of +-1, optional
            Direction of the set-point step per batch element; default
            ``sign(ref[..., 0] - y[..., 0])`` (0 -> +1): the step the loop starts to follow.
        held0 : array_like, optional
            Held value at the window start (default 0: reset).
        """
        o = self._owner
        y = np.atleast_1d(_as_float_array(o, "y", y))
        ref = np.atleast_1d(_as_float_array(o, "ref", ref))
        y, ref = np.broadcast_arrays(y, ref)
        if direction is None:
            d = np.where(ref[..., 0] - y[..., 0] < 0, -1.0, 1.0)
        else:
            d = np.asarray(direction, dtype=float)
            if not np.all(np.isin(d, (-1.0, 1.0))):
                raise ValueError(f"OvershootSensor direction must be +1 or -1, not {_fmt(d)}")
            d = np.broadcast_to(d, y.shape[:-1])
        over = np.maximum(0.0, d[..., None] * (y - ref))
        if held0 is not None:
            h0 = np.broadcast_to(np.asarray(held0, dtype=float), y.shape[:-1])
            over = np.concatenate([h0[..., None], over], axis=-1)
            return np.maximum.accumulate(over, axis=-1)[..., 1:]
        return np.maximum.accumulate(over, axis=-1)

    def run(self, y, ref, direction=None, *, state=None, return_state=False):
        """Bit stream of the peak-held overshoot (bool, shape (..., T))."""
        if state is not None and not isinstance(state, OvershootState):
            raise TypeError(f"OvershootSensor state must be an OvershootState, not "
                            f"{_fmt(state)}")
        held = self.held(y, ref, direction, held0=None if state is None else state.held)
        bits, mst = super().run(held, state=None if state is None else state.modulator,
                                return_state=True)
        if return_state:
            return bits, OvershootState(held[..., -1].copy(), mst)
        return bits

    def count(self, y, ref, direction=None, *, state=None, return_state=False):
        """Ones over the window, ``~ sum(held)/FS`` with error < 1."""
        bits, st = self.run(y, ref, direction, state=state, return_state=True)
        n = bits.sum(axis=-1, dtype=np.int64)
        return (n, st) if return_state else n

    def expected_count(self, y, ref, direction=None):
        """``sum(clip(held, 0, FS)) / FS``."""
        return super().expected_count(self.held(y, ref, direction))
