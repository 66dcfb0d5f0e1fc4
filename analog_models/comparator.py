"""Comparators: a generic comparator with offset, hysteresis and propagation delay, and the
per-channel window ("disturbance") comparator whose 1-bit output ``out_of_band`` is what the
digital core sees (paper section "Detection of plant parameter disturbance": "an analog
comparator ... compares the plant output ... to the reference level ... and generates a high or
low signal").

Both are vectorised: inputs of shape (..., T) (leading batch axes, time last); the hysteresis
(a sequential property) is evaluated without a Python loop over time by forward-filling the
last decisive crossing. Time is sampled at a fixed step ``dt`` given per call; the
propagation delay is rounded to a whole number of samples, ``round(delay / dt)``.

Default parameters are those of the Microchip MCP6541 (push-pull, 600 nA, 1.6-5.5 V): internal
hysteresis 3.3 mV typical, propagation delay 4 us typical (100 mV overdrive). Offset defaults
to 0 (nominal part); the datasheet gives a few mV maximum -- set it for a Monte Carlo study.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from .validation import (check_dt as _check_dt, check_real as _check_real,
                         float_array as _as_float_array, format_value as _fmt)

__all__ = ["Comparator", "WindowComparator", "ComparatorState", "WindowComparatorState"]


class ComparatorState(NamedTuple):
    """``level`` (...,) bool: internal (undelayed) output; ``pipeline`` (..., d) bool: the
    outputs still in flight through the propagation delay, oldest first."""

    level: np.ndarray
    pipeline: np.ndarray


class WindowComparatorState(NamedTuple):
    """States of the upper and lower comparators of a :class:`WindowComparator`."""

    upper: ComparatorState
    lower: ComparatorState


def _hysteresis(x, th_up, th_down, level0):
    """Schmitt trigger over the last axis: rise when ``x > th_up``, fall when ``x < th_down``."""
    up = x > th_up
    down = x < th_down
    decisive = up | down
    n_t = x.shape[-1]
    idx = np.where(decisive, np.arange(n_t), -1)
    idx = np.maximum.accumulate(idx, axis=-1)
    last = np.take_along_axis(up, np.maximum(idx, 0), axis=-1)
    level = np.where(idx >= 0, last, level0[..., None])
    return level


def _delay(level, pipeline):
    """Shift ``level`` (..., T) by ``d = pipeline.shape[-1]`` samples through ``pipeline``."""
    d = pipeline.shape[-1]
    if d == 0:
        return level, pipeline
    full = np.concatenate([pipeline, level], axis=-1)
    n_t = level.shape[-1]
    return full[..., :n_t], full[..., n_t:]


class Comparator:
    """Comparator ``out = (v_plus - v_minus) > offset`` with hysteresis and delay.

    The output rises when ``v_plus - v_minus > offset + hysteresis/2`` and falls when
    ``v_plus - v_minus < offset - hysteresis/2``; in between it holds. The output seen outside
    is the internal level delayed by ``d = round(delay/dt)`` samples.

    Parameters
    ----------
    offset : float
        Input offset (V), |offset| <= 0.1 V. Default 0.
    hysteresis : float
        Total hysteresis width (V), >= 0. Default 3.3 mV (MCP6541 typical).
    delay : float
        Propagation delay (s), >= 0. Default 4 us (MCP6541 typical).

    Attributes
    ----------
    offset, hysteresis, delay : float
    threshold_rising, threshold_falling : float
        ``offset +- hysteresis/2`` (V).

    Raises
    ------
    TypeError
        Non-real parameters.
    ValueError
        Out-of-range parameters.
    """

    _owner = "Comparator"

    def __init__(self, offset=0.0, hysteresis=3.3e-3, delay=4e-6):
        o = self._owner
        self.offset = _check_real(o, "offset", offset, minimum=-0.1, maximum=0.1)
        self.hysteresis = _check_real(o, "hysteresis", hysteresis, minimum=0.0, maximum=1.0)
        self.delay = _check_real(o, "delay", delay, minimum=0.0)
        self.threshold_rising = self.offset + self.hysteresis / 2.0
        self.threshold_falling = self.offset - self.hysteresis / 2.0

    @classmethod
    def _unchecked(cls, offset, hysteresis, delay):
        comp = cls.__new__(cls)
        comp.offset, comp.hysteresis, comp.delay = float(offset), float(hysteresis), float(delay)
        comp.threshold_rising = comp.offset + comp.hysteresis / 2.0
        comp.threshold_falling = comp.offset - comp.hysteresis / 2.0
        return comp

    def __repr__(self):
        return (f"Comparator(offset={self.offset:g}, hysteresis={self.hysteresis:g}, "
                f"delay={self.delay:g})")

    def delay_samples(self, dt):
        """Propagation delay in samples, ``round(delay / dt)``."""
        return int(round(self.delay / _check_dt(self._owner, dt)))

    def initial_state(self, shape=(), dt=None, *, level=False):
        """A state with every output (internal and in flight) at ``level``."""
        d = 0 if dt is None else self.delay_samples(dt)
        lv = np.broadcast_to(np.asarray(level, dtype=bool), shape).copy()
        return ComparatorState(lv, np.repeat(lv[..., None], d, axis=-1))

    def run(self, v_plus, v_minus, dt, *, state=None, return_state=False):
        """Output samples for inputs of shape (..., T) (broadcast against each other).

        Parameters
        ----------
        v_plus, v_minus : array_like
            Input voltages (V), time on the last axis.
        dt : float
            Sample step (s).
        state : ComparatorState, optional
            State to continue from (from a previous call with ``return_state=True``);
            default: output low, nothing in flight (a low pipeline).
        return_state : bool
            Also return the final state, so a long record can be processed in chunks with
            identical results.

        Returns
        -------
        numpy.ndarray of bool, shape (..., T)  (or ``(out, state)``)
        """
        o = self._owner
        dt = _check_dt(o, dt)
        vp = _as_float_array(o, "v_plus", v_plus)
        vm = _as_float_array(o, "v_minus", v_minus)
        x = np.atleast_1d(vp - vm)
        return self._run_diff(x, dt, state, return_state)

    def _run_diff(self, x, dt, state, return_state):
        batch = x.shape[:-1]
        d = self.delay_samples(dt)
        if state is None:
            state = self.initial_state(batch, dt)
        if not isinstance(state, ComparatorState):
            raise TypeError(f"{self._owner} state must be a ComparatorState, not {_fmt(state)}")
        level0 = np.broadcast_to(np.asarray(state.level, dtype=bool), batch)
        pipe = np.broadcast_to(np.asarray(state.pipeline, dtype=bool), batch + (d,))
        level = _hysteresis(x, self.threshold_rising, self.threshold_falling, level0)
        out, pipe_new = _delay(level, pipe)
        if return_state:
            return out, ComparatorState(level[..., -1].copy(), pipe_new.copy())
        return out


class WindowComparator:
    """Per-channel disturbance detector: ``out_of_band = |v_meas - v_ref| > band``.

    Two comparators with hysteresis, OR-ed: the upper one watches ``v_meas - v_ref`` against
    ``+band``, the lower one ``v_ref - v_meas`` against ``band``. The flag asserts when the
    deviation exceeds ``band + hysteresis/2`` and releases when it is back below
    ``band - hysteresis/2``; both edges are delayed by ``round(delay/dt)`` samples. The
    reference window ``v_ref +- band`` would on chip be made by a resistor string from
    ``v_ref``; its accuracy is folded into the comparator offsets.

    Parameters
    ----------
    band : float
        Half-width of the tolerance band (V), > ``hysteresis/2 + max|offset|``.
    hysteresis : float
        Hysteresis of each comparator (V). Default 3.3 mV (MCP6541).
    offset_upper, offset_lower : float
        Input offsets of the two comparators (V); each shifts its own threshold outward when
        positive. Default 0.
    delay : float
        Propagation delay (s). Default 4 us (MCP6541).

    Attributes
    ----------
    band, hysteresis, delay : float
    upper, lower : Comparator

    Raises
    ------
    TypeError
        Non-real parameters.
    ValueError
        Out-of-range parameters, or a band too narrow for the hysteresis and offsets.
    """

    _owner = "WindowComparator"

    def __init__(self, band, hysteresis=3.3e-3, offset_upper=0.0, offset_lower=0.0, delay=4e-6):
        o = self._owner
        self.hysteresis = _check_real(o, "hysteresis", hysteresis, minimum=0.0, maximum=1.0)
        off_u = _check_real(o, "offset_upper", offset_upper, minimum=-0.1, maximum=0.1)
        off_l = _check_real(o, "offset_lower", offset_lower, minimum=-0.1, maximum=0.1)
        self.delay = _check_real(o, "delay", delay, minimum=0.0)
        min_band = self.hysteresis / 2.0 + max(abs(off_u), abs(off_l))
        self.band = _check_real(o, "band", band, minimum=min_band, maximum=5.0, min_open=True,
                                what=f"a number in ({min_band:g}, 5] V "
                                     f"(> hysteresis/2 + |offset|)")
        # the two comparators' thresholds include the band, so build them unchecked
        self.upper = Comparator._unchecked(self.band + off_u, self.hysteresis, self.delay)
        self.lower = Comparator._unchecked(self.band + off_l, self.hysteresis, self.delay)

    def __repr__(self):
        return (f"WindowComparator(band={self.band:g}, hysteresis={self.hysteresis:g}, "
                f"delay={self.delay:g})")

    def initial_state(self, shape=(), dt=None):
        """Both comparators low (in band), a low pipeline."""
        return WindowComparatorState(self.upper.initial_state(shape, dt),
                                     self.lower.initial_state(shape, dt))

    def run(self, v_meas, v_ref, dt, *, state=None, return_state=False):
        """``out_of_band`` samples (bool, shape (..., T)) for ``v_meas`` against ``v_ref``.

        Parameters
        ----------
        v_meas, v_ref : array_like
            Measured and reference voltages (V; absolute 0-5 V or relative, only the
            difference matters), time on the last axis, broadcast against each other.
        dt : float
            Sample step (s).
        state : WindowComparatorState, optional
            State to continue from; default both comparators low.
        return_state : bool
            Also return the final state.
        """
        o = self._owner
        dt = _check_dt(o, dt)
        vm = _as_float_array(o, "v_meas", v_meas)
        vr = _as_float_array(o, "v_ref", v_ref)
        dev = np.atleast_1d(vm - vr)
        if state is None:
            state = self.initial_state(dev.shape[:-1], dt)
        if not isinstance(state, WindowComparatorState):
            raise TypeError(f"WindowComparator state must be a WindowComparatorState, not "
                            f"{_fmt(state)}")
        hi = self.upper._run_diff(dev, dt, state.upper, True)
        lo = self.lower._run_diff(-dev, dt, state.lower, True)
        out = hi[0] | lo[0]
        if return_state:
            return out, WindowComparatorState(hi[1], lo[1])
        return out

    def run_one(self, v_meas, v_ref, dt, state):
        """One sample of one channel: ``(out_of_band, state)``, the same as
        ``run([[v_meas]], [[v_ref]], dt, state=state, return_state=True)`` (bit ``[0, 0]``, a
        state of a batch of one) without numpy's per-call cost: a live loop stepped a tick at
        a time calls it every tick. ``state`` is required (from :meth:`initial_state` of shape
        ``(1,)`` or a previous call)."""
        d = self.upper.delay_samples(dt)
        if d or not isinstance(state, WindowComparatorState) or \
                state.upper.level.shape != (1,) or not math.isfinite(v_meas - v_ref):
            # run's checks and messages (a non-finite voltage) and its delay pipeline
            out, new = self.run(np.array([[v_meas]], float), np.array([[v_ref]], float), dt,
                                state=state, return_state=True)
            return bool(out[0, 0]), new
        dev = float(v_meas) - float(v_ref)

        def level(comp, x, old):
            # the Schmitt trigger of _hysteresis on one sample
            return True if x > comp.threshold_rising else False \
                if x < comp.threshold_falling else bool(old[0])

        up = level(self.upper, dev, state.upper.level)
        lo = level(self.lower, -dev, state.lower.level)
        empty = np.zeros((1, 0), bool)
        new = WindowComparatorState(ComparatorState(np.array([up]), empty),
                                    ComparatorState(np.array([lo]), empty.copy()))
        return up or lo, new
