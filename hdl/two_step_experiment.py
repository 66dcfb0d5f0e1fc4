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

``stress=True`` adds a third experiment (objective ``small-late3-x2``, chosen on the family's
fitting half in session 10): after the second answer the block goes through ``SECOND_START``
and ``SECOND`` once more with ``stress`` high beside ``small``: the small step again, the
analog side multiplying the error's gain at the PID block's input (one switched resistor in
its input stage), so a code whose loop rings at twice its gain pays for it. The running sum is latched
after each of the first two answers; the third answer is the evaluation's. One flip-flop
(``stress``) is all it adds: the state encoding is the two-step one.
"""

from amaranth.hdl import Const, Module, Mux, Signal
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
    stress : bool
        As :class:`TwoStepExperiment`.

    Raises
    ------
    TypeError, ValueError
        As :class:`TwoStepExperiment`, with ``TwoStepExperimentModel`` in the message.
    """

    def __init__(self, fitness_bits=16, stress=False):
        self.fitness_bits = _check_int("TwoStepExperimentModel", "fitness_bits", fitness_bits,
                                       1, 32)
        self.stress = _check_stress("TwoStepExperimentModel", stress)
        self.state = TwoStepState.IDLE
        self.first = 0
        self.third = 0              # the stress round (the second state pair's second pass)

    def step(self, start=0, acc_valid=0, acc_fitness=0):
        """One clock: the outputs of this cycle (a dict), then the edge."""
        s = self.state
        top = (1 << self.fitness_bits) - 1
        total = min(self.first + acc_fitness, top)
        small = s in (TwoStepState.SECOND_START, TwoStepState.SECOND)
        last = not self.stress or self.third
        out = {"acc_start": int(bool(s is TwoStepState.IDLE and start)
                                or s is TwoStepState.SECOND_START),
               "small": int(small),
               "stress": int(small and bool(self.third)),
               "valid": int(s is TwoStepState.SECOND and bool(acc_valid) and bool(last)),
               "fitness": total,
               "busy": int(s is not TwoStepState.IDLE)}
        if s is TwoStepState.IDLE and start:
            self.state = TwoStepState.FIRST
        elif s is TwoStepState.FIRST and acc_valid:
            self.first = acc_fitness
            self.state = TwoStepState.SECOND_START
        elif s is TwoStepState.SECOND_START:
            self.state = TwoStepState.SECOND
        elif s is TwoStepState.SECOND and acc_valid and last:
            self.state = TwoStepState.IDLE
            self.third = 0
        elif s is TwoStepState.SECOND and acc_valid:
            self.first = total
            self.third = 1
            self.state = TwoStepState.SECOND_START
        return out


class TwoStepExperiment(wiring.Component):
    """Each evaluation as a large and a small step experiment, fitness summed (module docstring).

    Parameters
    ----------
    fitness_bits : int
        Width of the fitness words, 1..32.
    stress : bool
        A third experiment, the small step with ``stress`` high (module docstring).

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
    stress : Out(1)
        The current experiment is the stressed small step (with ``stress``; else always 0).
    valid, fitness : Out(1), Out(fitness_bits)
        The evaluation's answer to the tuner: the saturated sum of the two experiments.
    busy : Out(1)
        An evaluation is under way.
    state : Out(TwoStepState)

    Raises
    ------
    TypeError
        ``fitness_bits`` not an integer: ``"TwoStepExperiment fitness_bits must be an
        integer in 1..32, not 'a'"``; ``stress`` not a bool: ``"TwoStepExperiment stress
        must be a bool, not 1"``.
    ValueError
        ``fitness_bits`` out of range (same form).
    """

    def __init__(self, fitness_bits=16, stress=False):
        self._fitness_bits = _check_int("TwoStepExperiment", "fitness_bits", fitness_bits, 1,
                                        32)
        self._stress = _check_stress("TwoStepExperiment", stress)
        super().__init__({
            "start": In(1), "acc_valid": In(1), "acc_fitness": In(self._fitness_bits),
            "acc_start": Out(1), "small": Out(1), "stress": Out(1), "valid": Out(1),
            "fitness": Out(self._fitness_bits), "busy": Out(1), "state": Out(TwoStepState),
        })

    fitness_bits = property(lambda self: self._fitness_bits)
    has_stress = property(lambda self: self._stress)

    def model(self):
        """A fresh :class:`TwoStepExperimentModel` with these parameters."""
        return TwoStepExperimentModel(self._fitness_bits, self._stress)

    def elaborate(self, platform):
        m = Module()
        top = (1 << self._fitness_bits) - 1
        first = Signal(self._fitness_bits)
        total = Signal(self._fitness_bits + 1)
        # the stress round: a constant 0 without it, so the two-step design is unchanged
        third = Signal(name="third") if self._stress else Const(0)
        last = third if self._stress else Const(1)
        s = self.state
        small = (s == TwoStepState.SECOND_START) | (s == TwoStepState.SECOND)
        m.d.comb += [
            total.eq(first + self.acc_fitness),
            # saturate: a wrapped sum would rank a bad candidate as a good one
            self.fitness.eq(Mux(total > top, top, total)),
            self.acc_start.eq(((s == TwoStepState.IDLE) & self.start)
                              | (s == TwoStepState.SECOND_START)),
            self.small.eq(small),
            self.stress.eq(small & third),
            self.valid.eq((s == TwoStepState.SECOND) & self.acc_valid & last),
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
                with m.If(self.acc_valid & last):
                    m.d.sync += s.eq(TwoStepState.IDLE)
                    if self._stress:
                        m.d.sync += third.eq(0)
                if self._stress:
                    with m.Elif(self.acc_valid):
                        # a stressed evaluation's second answer: the stress round follows
                        m.d.sync += [first.eq(self.fitness), third.eq(1),
                                     s.eq(TwoStepState.SECOND_START)]
        return m


def _check_stress(owner, stress):
    if not isinstance(stress, bool):
        raise TypeError(f"{owner} stress must be a bool, not {stress!r}")
    return stress
