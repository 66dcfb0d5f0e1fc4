"""Two-step experiment: every candidate measured on a large and on a small step (issue 20).

The paper's fitness counts one step experiment. A step large enough to push the PID's output
onto its rails lets saturation hide a badly damped small-signal loop: a code can look perfect
on the large step and overshoot 20-40 % on a small disturbance. This block makes each of the
tuner's evaluations two plant experiments with the same candidate codes, back to back: the
channel's large step, then a step of a fraction of it (the analog side scales its reference
step while ``small`` is high), and answers the tuner with the sum of the two windows' fitness,
saturated. Chosen on the plant family's fitting half (``benchmarks/bench_objective.py``:
objective ``small-late3`` = this block, the accumulator's late weights and an error weight
of 8).

It sits between the tuner's experiment handshake (``eval_start`` / ``fitness_valid``,
``fitness``) and the :class:`~hdl.fitness_accumulator.FitnessAccumulator`:

1. ``IDLE``: ``start`` passes straight through to ``acc_start`` (the first experiment opens in
   the same cycle as without this block);
2. ``FIRST``: waits for the accumulator's ``acc_valid``, latches its ``acc_fitness``;
3. ``SECOND_START``: ``acc_start`` pulses with ``small`` high: the second experiment;
4. ``SECOND``: ``small`` stays high until ``acc_valid``, which is passed on as ``valid`` in
   the same cycle with ``fitness = min(first + acc_fitness, 2**fitness_bits - 1)``.

``fitness`` is that sum at all times (the first latched, the second the accumulator's held
output), so it holds after ``valid`` as the accumulator's does. A ``start`` while busy is
ignored: the tuner never asks twice before an answer.
"""

from amaranth.hdl import Module, Mux, Signal
from amaranth.lib import enum, wiring
from amaranth.lib.wiring import In, Out

from .validation import check_int as _check_int

__all__ = ["TwoStepExperiment", "TwoStepExperimentModel", "TwoStepState"]


class TwoStepState(enum.Enum, shape=2):
    """State of a :class:`TwoStepExperiment`."""

    IDLE = 0
    FIRST = 1
    SECOND_START = 2
    SECOND = 3


class TwoStepExperimentModel:
    """Cycle-exact model of :class:`TwoStepExperiment`.

    Parameters
    ----------
    fitness_bits : int
        As :class:`TwoStepExperiment`.

    Raises
    ------
    TypeError, ValueError
        As :class:`TwoStepExperiment`, with ``TwoStepExperimentModel`` in the message.
    """

    def __init__(self, fitness_bits=16):
        self.fitness_bits = _check_int("TwoStepExperimentModel", "fitness_bits", fitness_bits,
                                       1, 32)
        self.state = TwoStepState.IDLE
        self.first = 0

    def step(self, start=0, acc_valid=0, acc_fitness=0):
        """One clock: the outputs of this cycle (a dict), then the edge."""
        s = self.state
        top = (1 << self.fitness_bits) - 1
        out = {"acc_start": int(bool(s is TwoStepState.IDLE and start)
                                or s is TwoStepState.SECOND_START),
               "small": int(s in (TwoStepState.SECOND_START, TwoStepState.SECOND)),
               "valid": int(s is TwoStepState.SECOND and bool(acc_valid)),
               "fitness": min(self.first + acc_fitness, top),
               "busy": int(s is not TwoStepState.IDLE)}
        if s is TwoStepState.IDLE and start:
            self.state = TwoStepState.FIRST
        elif s is TwoStepState.FIRST and acc_valid:
            self.first = acc_fitness
            self.state = TwoStepState.SECOND_START
        elif s is TwoStepState.SECOND_START:
            self.state = TwoStepState.SECOND
        elif s is TwoStepState.SECOND and acc_valid:
            self.state = TwoStepState.IDLE
        return out


class TwoStepExperiment(wiring.Component):
    """Each evaluation as a large and a small step experiment, fitness summed (module docstring).

    Parameters
    ----------
    fitness_bits : int
        Width of the fitness words, 1..32.

    Attributes
    ----------
    start : In(1)
        The tuner's ``eval_start`` (strobe).
    acc_valid, acc_fitness : In(1), In(fitness_bits)
        The accumulator's answer to each experiment.
    acc_start : Out(1)
        Strobe: an experiment begins (to the accumulator and the analog side).
    small : Out(1)
        The current experiment is the small step (from its ``acc_start`` to its answer).
    valid, fitness : Out(1), Out(fitness_bits)
        The evaluation's answer to the tuner: the saturated sum of the two experiments.
    busy : Out(1)
        An evaluation is under way.
    state : Out(TwoStepState)

    Raises
    ------
    TypeError
        ``fitness_bits`` not an integer: ``"TwoStepExperiment fitness_bits must be an
        integer in 1..32, not 'a'"``.
    ValueError
        ``fitness_bits`` out of range (same form).
    """

    def __init__(self, fitness_bits=16):
        self._fitness_bits = _check_int("TwoStepExperiment", "fitness_bits", fitness_bits, 1,
                                        32)
        super().__init__({
            "start": In(1), "acc_valid": In(1), "acc_fitness": In(self._fitness_bits),
            "acc_start": Out(1), "small": Out(1), "valid": Out(1),
            "fitness": Out(self._fitness_bits), "busy": Out(1), "state": Out(TwoStepState),
        })

    fitness_bits = property(lambda self: self._fitness_bits)

    def model(self):
        """A fresh :class:`TwoStepExperimentModel` with these parameters."""
        return TwoStepExperimentModel(self._fitness_bits)

    def elaborate(self, platform):
        m = Module()
        top = (1 << self._fitness_bits) - 1
        first = Signal(self._fitness_bits)
        total = Signal(self._fitness_bits + 1)
        s = self.state
        m.d.comb += [
            total.eq(first + self.acc_fitness),
            # saturate: a wrapped sum would rank a bad candidate as a good one
            self.fitness.eq(Mux(total > top, top, total)),
            self.acc_start.eq(((s == TwoStepState.IDLE) & self.start)
                              | (s == TwoStepState.SECOND_START)),
            self.small.eq((s == TwoStepState.SECOND_START) | (s == TwoStepState.SECOND)),
            self.valid.eq((s == TwoStepState.SECOND) & self.acc_valid),
            self.busy.eq(s != TwoStepState.IDLE),
        ]
        with m.Switch(s):
            with m.Case(TwoStepState.IDLE):
                with m.If(self.start):
                    m.d.sync += s.eq(TwoStepState.FIRST)
            with m.Case(TwoStepState.FIRST):
                with m.If(self.acc_valid):
                    m.d.sync += [first.eq(self.acc_fitness), s.eq(TwoStepState.SECOND_START)]
            with m.Case(TwoStepState.SECOND_START):
                m.d.sync += s.eq(TwoStepState.SECOND)
            with m.Case(TwoStepState.SECOND):
                with m.If(self.acc_valid):
                    m.d.sync += s.eq(TwoStepState.IDLE)
        return m
