"""Fitness accumulator: the PSO's objective F = beta*Error + alpha*Overshoot, from comparator bits.

The chip has no multi-bit ADC, so the fitness of a candidate is measured by counting 1-bit pulse
streams over an evaluation window of W sample ticks of the channel being tuned:

- ``err_bit``: a delta-sigma (pulse-density) stream of |e|, the absolute control error; its count
  over the window is proportional to the integral of |e| (an IAE measure, "Error");
- ``ovs_bit``: a pulse-density stream of the held overshoot (the peak of the output beyond the
  reference, held by the analog side); its count measures the overshoot ("sys_overshoot").

``F = (err_count << beta_shift) + (ovs_count << alpha_shift)``, saturated to ``fitness_bits``
(never wrapped: a wrapped sum would make a terrible candidate look excellent). The weights are
powers of two so the "multiplier" is wiring; the default 0/0 weighs both equally, as the paper
does. The analog side that produces the two streams lives in ``analog_models``; this block only
counts.

``late_weights`` (off by default, the paper's count): an error tick in the window's second half
counts 2, in its last quarter 4 (:func:`late_tick_weights`). A slow tail the window would
otherwise barely see then costs what it costs the plant after the window: with equal weights a
code that leaves a small error for ever ranks beside one that settles, and the peak-held
overshoot term dominates F (issue 20). Two comparisons of the tick counter with constants and a
2-bit shift of the increment; no multiplier.
"""

import numbers

import numpy as np
from amaranth.hdl import Module, Mux, Signal
from amaranth.lib import wiring
from amaranth.lib.wiring import In, Out

from .validation import check_int as _check_int

__all__ = ["FitnessAccumulator", "FitnessAccumulatorModel", "window_fitness",
           "late_tick_weights", "weighted_error_count"]

_WINDOW_MAX = 1 << 20
_SHIFT_MAX = 16


def _check_params(owner, window, beta_shift, alpha_shift, fitness_bits, late_weights=False):
    if not isinstance(late_weights, bool):
        raise TypeError(f"{owner} late_weights must be a bool, not {late_weights!r}")
    return (_check_int(owner, "window", window, 1, _WINDOW_MAX),
            _check_int(owner, "beta_shift", beta_shift, 0, _SHIFT_MAX),
            _check_int(owner, "alpha_shift", alpha_shift, 0, _SHIFT_MAX),
            _check_int(owner, "fitness_bits", fitness_bits, 1, 32))


def _late_bounds(window):
    """First tick index (0-based) weighted 2 and first weighted 4."""
    return window // 2, (3 * window) // 4


def late_tick_weights(window):
    """Per-tick error weights of a ``late_weights`` window: 1, then 2 from tick ``W // 2``, then
    4 from tick ``3W // 4`` (0-based), as an int64 array.

    >>> late_tick_weights(8).tolist()
    [1, 1, 1, 1, 2, 2, 4, 4]
    """
    half, quarter = _late_bounds(window)
    w = np.ones(window, dtype=np.int64)
    w[half:] = 2
    w[quarter:] = 4
    return w


def weighted_error_count(err_bits, late_weights=False):
    """The error count of 1-bit streams ``(..., W)`` as the accumulator forms it (int64).

    >>> weighted_error_count(np.array([1, 0, 0, 1, 1, 0, 0, 1]), late_weights=True)
    np.int64(8)
    """
    err_bits = np.asarray(err_bits)
    if not late_weights:
        return err_bits.sum(axis=-1, dtype=np.int64)
    return err_bits.astype(np.int64) @ late_tick_weights(err_bits.shape[-1])


def window_fitness(err_count, ovs_count, *, beta_shift=0, alpha_shift=0, fitness_bits=16):
    """``min((err_count << beta_shift) + (ovs_count << alpha_shift), 2**fitness_bits - 1)``.

    Works element-wise on numpy integer arrays too (for vectorised sweeps).

    >>> window_fitness(10, 3)
    13
    >>> window_fitness(40000, 40000)
    65535
    """
    raw = (err_count << beta_shift) + (ovs_count << alpha_shift)
    top = (1 << fitness_bits) - 1
    if isinstance(raw, numbers.Integral):
        return min(int(raw), top)
    return np.minimum(raw, top)         # numpy arrays


class FitnessAccumulatorModel:
    """Cycle-exact model of :class:`FitnessAccumulator`.

    Parameters
    ----------
    window, beta_shift, alpha_shift, fitness_bits, late_weights
        As :class:`FitnessAccumulator`.

    Attributes
    ----------
    busy, valid, fitness, err_count, ovs_count : int
        The component's outputs in the current cycle.

    Raises
    ------
    TypeError, ValueError
        As :class:`FitnessAccumulator`, with ``FitnessAccumulatorModel`` in the message.
    """

    def __init__(self, window=256, beta_shift=0, alpha_shift=0, fitness_bits=16,
                 late_weights=False):
        (self.window, self.beta_shift, self.alpha_shift,
         self.fitness_bits) = _check_params("FitnessAccumulatorModel", window, beta_shift,
                                            alpha_shift, fitness_bits, late_weights)
        self.late_weights = late_weights
        self._bounds = _late_bounds(self.window) if late_weights else (self.window,) * 2
        self.busy = self.valid = self.fitness = 0
        self.err_count = self.ovs_count = 0
        self._n = 0

    def step(self, start=0, sample=0, err_bit=0, ovs_bit=0):
        """One clock: return ``(valid, fitness)`` as seen in this cycle, then apply the edge."""
        out = (self.valid, self.fitness)
        self.valid = 0
        if start:
            self.busy, self._n, self.err_count, self.ovs_count = 1, 0, 0, 0
        elif self.busy and sample:
            weight = 1 << ((self._n >= self._bounds[0]) + (self._n >= self._bounds[1]))
            self.err_count += weight if err_bit else 0
            self.ovs_count += 1 if ovs_bit else 0
            self._n += 1
            if self._n == self.window:
                self.busy = 0
                self.valid = 1
                self.fitness = window_fitness(self.err_count, self.ovs_count,
                                              beta_shift=self.beta_shift,
                                              alpha_shift=self.alpha_shift,
                                              fitness_bits=self.fitness_bits)
        return out

    def evaluate(self, err_bits, ovs_bits):
        """Fitness of one window given the bits at its ``window`` sample ticks."""
        err_bits, ovs_bits = list(err_bits), list(ovs_bits)
        if len(err_bits) != self.window or len(ovs_bits) != self.window:
            raise ValueError(f"FitnessAccumulatorModel evaluate needs {self.window} bits per "
                             f"stream, not {len(err_bits)} and {len(ovs_bits)}")
        err = int(weighted_error_count(np.array([1 if b else 0 for b in err_bits]),
                                       self.late_weights))
        return window_fitness(err, sum(1 for b in ovs_bits if b),
                              beta_shift=self.beta_shift, alpha_shift=self.alpha_shift,
                              fitness_bits=self.fitness_bits)


class FitnessAccumulator(wiring.Component):
    """Counts the error and overshoot pulse streams over a window of ``window`` sample ticks.

    Timing: a ``start`` pulse clears the counters and opens the window from the next cycle on (a
    ``sample`` in the ``start`` cycle itself is not counted). Each following cycle with
    ``sample`` high counts ``err_bit`` and ``ovs_bit``. In the cycle after the ``window``-th
    counted sample, ``valid`` pulses for one cycle and ``fitness`` shows the result, which it
    holds until the next ``valid``. A ``start`` during a window restarts it. Connect ``start`` to
    the tuner's ``eval_start`` (or a settled version of it) and ``valid``/``fitness`` to its
    ``fitness_valid``/``fitness``.

    Parameters
    ----------
    window : int
        W, the number of sample ticks per evaluation, 1..2**20.
    beta_shift : int
        log2 of the error weight beta, 0..16 (0: beta = 1, the paper's equal weights).
    alpha_shift : int
        log2 of the overshoot weight alpha, 0..16.
    fitness_bits : int
        Width of ``fitness``, 1..32; the sum saturates at ``2**fitness_bits - 1``.
    late_weights : bool
        Error ticks from ``W // 2`` on count 2, from ``3W // 4`` on count 4 (module
        docstring); False (default): every tick counts 1, the paper's sum.

    Attributes
    ----------
    start : In(1)
        Open a new window (strobe).
    sample : In(1)
        The channel's sample tick (strobe; need not be high every clock).
    err_bit : In(1)
        Pulse-density stream of |e|, sampled at ``sample``.
    ovs_bit : In(1)
        Pulse-density stream of the held overshoot, sampled at ``sample``.
    valid : Out(1)
        One-cycle strobe: ``fitness`` holds a new result.
    fitness : Out(fitness_bits)
        ``sat((err_count << beta_shift) + (ovs_count << alpha_shift))`` of the last window.
    busy : Out(1)
        A window is open.
    err_count, ovs_count : Out(range(window + 1))
        The running counts of the current (or last) window (with ``late_weights``,
        ``err_count`` runs up to ``sum(late_tick_weights(window))``, about ``2 W``).

    Raises
    ------
    TypeError
        If a parameter is not an integer, e.g. ``"FitnessAccumulator window must be an integer
        in 1..1048576, not 'a'"``.
    ValueError
        If a parameter is out of range (same message form).
    """

    def __init__(self, window=256, beta_shift=0, alpha_shift=0, fitness_bits=16,
                 late_weights=False):
        (self._window, self._beta_shift, self._alpha_shift,
         self._fitness_bits) = _check_params("FitnessAccumulator", window, beta_shift,
                                             alpha_shift, fitness_bits, late_weights)
        self._late = late_weights
        self._err_max = int(late_tick_weights(self._window).sum()) if late_weights \
            else self._window
        super().__init__({
            "start": In(1),
            "sample": In(1),
            "err_bit": In(1),
            "ovs_bit": In(1),
            "valid": Out(1),
            "fitness": Out(self._fitness_bits),
            "busy": Out(1),
            "err_count": Out(range(self._err_max + 1)),
            "ovs_count": Out(range(self._window + 1)),
        })

    window = property(lambda self: self._window)
    beta_shift = property(lambda self: self._beta_shift)
    alpha_shift = property(lambda self: self._alpha_shift)
    fitness_bits = property(lambda self: self._fitness_bits)
    late_weights = property(lambda self: self._late)

    def model(self):
        """A fresh :class:`FitnessAccumulatorModel` with these parameters."""
        return FitnessAccumulatorModel(self._window, self._beta_shift, self._alpha_shift,
                                       self._fitness_bits, self._late)

    def _max_raw(self):
        return (self._err_max << self._beta_shift) + (self._window << self._alpha_shift)

    def elaborate(self, platform):
        m = Module()
        n = Signal(range(self._window + 1))
        err_next = Signal(range(self._err_max + 1))
        ovs_next = Signal(range(self._window + 1))
        if self._late:
            half, quarter = _late_bounds(self._window)
            # the increment is the error bit shifted by 0, 1 or 2 places
            inc = Mux(n >= quarter, self.err_bit << 2,
                      Mux(n >= half, self.err_bit << 1, self.err_bit))
        else:
            inc = self.err_bit
        m.d.comb += [
            err_next.eq(self.err_count + inc),
            ovs_next.eq(self.ovs_count + self.ovs_bit),
        ]
        top = (1 << self._fitness_bits) - 1
        raw = (err_next << self._beta_shift) + (ovs_next << self._alpha_shift)
        m.d.sync += self.valid.eq(0)
        with m.If(self.start):
            m.d.sync += [self.busy.eq(1), n.eq(0), self.err_count.eq(0), self.ovs_count.eq(0)]
        with m.Elif(self.busy & self.sample):
            m.d.sync += [self.err_count.eq(err_next), self.ovs_count.eq(ovs_next), n.eq(n + 1)]
            with m.If(n == self._window - 1):
                m.d.sync += [
                    self.busy.eq(0),
                    self.valid.eq(1),
                    # Saturate: a wrapped sum would rank a bad candidate as a good one. The
                    # comparator is only built when the largest sum can exceed the word.
                    self.fitness.eq(Mux(raw > top, top, raw) if self._max_raw() > top
                                    else raw),
                ]
        return m
