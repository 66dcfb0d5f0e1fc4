"""Tune confirmation: the like-for-like check before a live tune installs its result (issue 13).

A live tune's "improved" compares the tuner's best answer with the start codes' answer, the
first experiment of the tune. The two were measured at different times and from different
states (the start codes' experiment under their own guard, the best one under the guard
register's codes; one is the minimum of a hundred noisy measurements, the other a single one),
so the comparison favours the result: a tune could install codes no better than the start.
This block re-measures both back to back, under the same guard, before the control box hears
of the result, and lets it install only on a strict improvement of two valid measurements.

It sits on the tuner port between the :class:`~hdl.pso_tuner.PsoTuner` and the control box and
borrows the live experiment (:class:`~hdl.live_experiment.LiveExperiment`) for two more plant
experiments:

1. ``IDLE``: the tuner's ``done`` passes through when it does not claim an improvement
   (``improved`` = 0: nothing would be installed, nothing to check). A ``done`` with
   ``improved`` = 1 is held back: the result codes are latched and
2. ``START``: ``start`` pulses with ``codes`` = the start codes (the control box's
   ``init_kp/ki/kd``, stable until it sees ``done``); ``WAIT_START`` waits for the
   experiment's answer (``valid``), latching ``fitness`` and ``timed_out``;
3. ``RESULT`` / ``WAIT_RESULT``: the same for the result codes;
4. ``DONE``: ``done`` = 1 for one cycle with the tuner's result codes and ``improved`` = both
   measurements valid (no guard time-out) and the result's strictly lower.

``busy`` covers the tuner's busy and the whole check (so the control box keeps the block in
TUNING and the channel's reference dip stays a tuner matter); ``active`` is 1 from the held
``done`` to the cycle before ``DONE`` (the core shows ``codes`` as the candidate and keeps the
answers from the tuner and from the guard register). ``start_fitness`` and
``result_fitness`` hold the two measurements until the next check, ``checked`` says whether the
last ``done`` went through one; ``improved`` holds the last decision after ``done`` (the
tuner's own flag after a pass-through), as the tuner holds its flag.
"""

from amaranth.hdl import Module, Mux, Signal
from amaranth.lib import enum, wiring
from amaranth.lib.wiring import In, Out

from .validation import check_int as _check_int

__all__ = ["TuneConfirmation", "TuneConfirmationModel", "ConfirmState"]


class ConfirmState(enum.Enum, shape=3):
    """State of a :class:`TuneConfirmation`."""

    IDLE = 0
    START = 1
    WAIT_START = 2
    RESULT = 3
    WAIT_RESULT = 4
    DONE = 5


def _check(owner, gain_bits, fitness_bits):
    return (_check_int(owner, "gain_bits", gain_bits, 1, 16),
            _check_int(owner, "fitness_bits", fitness_bits, 1, 32))


class TuneConfirmationModel:
    """Cycle-exact model of :class:`TuneConfirmation`.

    :meth:`step` takes the inputs of a cycle, returns the outputs of that cycle and applies the
    clock edge.

    Parameters
    ----------
    gain_bits, fitness_bits : int
        As :class:`TuneConfirmation`.

    Raises
    ------
    TypeError, ValueError
        As :class:`TuneConfirmation`, with ``TuneConfirmationModel`` in the message.
    """

    def __init__(self, gain_bits=4, fitness_bits=16):
        self.gain_bits, self.fitness_bits = _check("TuneConfirmationModel", gain_bits,
                                                   fitness_bits)
        self.reset()

    def reset(self):
        self.state = ConfirmState.IDLE
        self.result = (0, 0, 0)
        self.start_fitness = self.result_fitness = 0
        self.start_timed_out = self.result_timed_out = 0
        self.checked = self.decision = 0

    def step(self, tuner_busy=0, tuner_done=0, tuner_improved=0, tuner_codes=(0, 0, 0),
             init_codes=(0, 0, 0), valid=0, fitness=0, timed_out=0):
        """One clock: the outputs of this cycle (a dict), then the edge."""
        s = self.state
        pass_through = s is ConfirmState.IDLE and tuner_done and not tuner_improved
        holding = s is ConfirmState.IDLE and tuner_done and tuner_improved
        ok = (not self.start_timed_out and not self.result_timed_out
              and self.result_fitness < self.start_fitness)
        out = {
            "busy": int(bool(tuner_busy) or s is not ConfirmState.IDLE or bool(holding)),
            "done": int(bool(pass_through) or s is ConfirmState.DONE),
            "improved": int(ok if s is ConfirmState.DONE else
                            (self.decision if self.checked else bool(tuner_improved))
                            if s is ConfirmState.IDLE and not holding else 0),
            "codes_out": tuple(tuner_codes) if s is ConfirmState.IDLE else self.result,
            "active": int(bool(holding) or s in (ConfirmState.START, ConfirmState.WAIT_START,
                                                  ConfirmState.RESULT,
                                                  ConfirmState.WAIT_RESULT)),
            "start": int(s in (ConfirmState.START, ConfirmState.RESULT)),
            "codes": (tuple(init_codes) if s in (ConfirmState.START, ConfirmState.WAIT_START)
                      else self.result),
            "start_fitness": self.start_fitness, "result_fitness": self.result_fitness,
            "checked": self.checked,
        }
        mask = (1 << self.fitness_bits) - 1
        if s is ConfirmState.IDLE:
            if pass_through:
                self.checked = 0
            if holding:
                self.result = tuple(tuner_codes)
                self.state = ConfirmState.START
        elif s is ConfirmState.START:
            self.state = ConfirmState.WAIT_START
        elif s is ConfirmState.WAIT_START and valid:
            self.start_fitness, self.start_timed_out = fitness & mask, int(bool(timed_out))
            self.state = ConfirmState.RESULT
        elif s is ConfirmState.RESULT:
            self.state = ConfirmState.WAIT_RESULT
        elif s is ConfirmState.WAIT_RESULT and valid:
            self.result_fitness, self.result_timed_out = fitness & mask, int(bool(timed_out))
            self.state = ConfirmState.DONE
        elif s is ConfirmState.DONE:
            self.checked, self.decision = 1, int(ok)
            self.state = ConfirmState.IDLE
        return out


class TuneConfirmation(wiring.Component):
    """Re-measures the start codes and a live tune's result back to back; passes the result on
    only on a strict, valid improvement (module docstring).

    Parameters
    ----------
    gain_bits : int
        Bits per gain code, 1..16.
    fitness_bits : int
        Width of the fitness word, 1..32.

    Attributes
    ----------
    tuner_busy, tuner_done, tuner_improved : In(1)
        The tuner's side of the port.
    tuner_kp, tuner_ki, tuner_kd : In(gain_bits)
        The tuner's result codes.
    init_kp, init_ki, init_kd : In(gain_bits)
        The start codes (the control box's ``init_*``).
    busy, done, improved : Out(1)
        To the control box.
    kp, ki, kd : Out(gain_bits)
        The result codes, to the control box.
    active : Out(1)
        A check is under way: the core shows ``codes_kp/ki/kd`` as the candidate.
    start : Out(1)
        Starts one of the two experiments (to the live experiment's ``start``).
    codes_kp, codes_ki, codes_kd : Out(gain_bits)
        The codes of the experiment under way.
    valid, timed_out : In(1); fitness : In(fitness_bits)
        The live experiment's answer and whether its guard timed out.
    start_fitness, result_fitness : Out(fitness_bits)
        The last check's two measurements.
    checked : Out(1)
        The last ``done`` went through a check.

    Raises
    ------
    TypeError
        A parameter that is not an integer.
    ValueError
        A parameter out of range, e.g. ``"TuneConfirmation gain_bits must be an integer in
        1..16, not 0"``.
    """

    def __init__(self, gain_bits=4, fitness_bits=16):
        self.gain_bits, self.fitness_bits = _check("TuneConfirmation", gain_bits, fitness_bits)
        b, f = self.gain_bits, self.fitness_bits
        super().__init__({
            "tuner_busy": In(1), "tuner_done": In(1), "tuner_improved": In(1),
            "tuner_kp": In(b), "tuner_ki": In(b), "tuner_kd": In(b),
            "init_kp": In(b), "init_ki": In(b), "init_kd": In(b),
            "busy": Out(1), "done": Out(1), "improved": Out(1),
            "kp": Out(b), "ki": Out(b), "kd": Out(b),
            "active": Out(1), "start": Out(1),
            "codes_kp": Out(b), "codes_ki": Out(b), "codes_kd": Out(b),
            "valid": In(1), "fitness": In(f), "timed_out": In(1),
            "start_fitness": Out(f), "result_fitness": Out(f), "checked": Out(1),
        })

    def elaborate(self, platform):
        m = Module()
        S = ConfirmState
        state = Signal(S, name="confirm_state")
        b = self.gain_bits
        result = [Signal(b, name=f"confirm_result_{k}") for k in ("kp", "ki", "kd")]
        start_to, result_to = Signal(name="confirm_start_to"), Signal(name="confirm_result_to")
        decision = Signal(name="confirm_decision")
        tuner = (self.tuner_kp, self.tuner_ki, self.tuner_kd)
        init = (self.init_kp, self.init_ki, self.init_kd)
        codes = (self.codes_kp, self.codes_ki, self.codes_kd)
        idle = state == S.IDLE
        pass_through = idle & self.tuner_done & ~self.tuner_improved
        holding = idle & self.tuner_done & self.tuner_improved
        measuring_start = (state == S.START) | (state == S.WAIT_START)
        ok = ~start_to & ~result_to & (self.result_fitness < self.start_fitness)
        m.d.comb += [
            self.busy.eq(self.tuner_busy | ~idle | holding),
            self.done.eq(pass_through | (state == S.DONE)),
            # held after the check, as the tuner holds its own ``improved`` after ``done``
            self.improved.eq(Mux(state == S.DONE, ok,
                                 idle & ~holding & Mux(self.checked, decision,
                                                       self.tuner_improved))),
            self.active.eq(holding | measuring_start | (state == S.RESULT)
                           | (state == S.WAIT_RESULT)),
            self.start.eq((state == S.START) | (state == S.RESULT)),
        ]
        for out, t, r, c, i in zip((self.kp, self.ki, self.kd), tuner, result, codes, init):
            m.d.comb += [out.eq(Mux(idle, t, r)), c.eq(Mux(measuring_start, i, r))]
        with m.Switch(state):
            with m.Case(S.IDLE):
                with m.If(pass_through):
                    m.d.sync += self.checked.eq(0)
                with m.If(holding):
                    m.d.sync += [r.eq(t) for r, t in zip(result, tuner)]
                    m.d.sync += state.eq(S.START)
            # the two experiments alike: start it, wait for its answer, keep it, go on
            for go, wait, fit, to, after in (
                    (S.START, S.WAIT_START, self.start_fitness, start_to, S.RESULT),
                    (S.RESULT, S.WAIT_RESULT, self.result_fitness, result_to, S.DONE)):
                with m.Case(go):
                    m.d.sync += state.eq(wait)
                with m.Case(wait):
                    with m.If(self.valid):
                        m.d.sync += [fit.eq(self.fitness), to.eq(self.timed_out),
                                     state.eq(after)]
            with m.Case(S.DONE):
                m.d.sync += [self.checked.eq(1), decision.eq(ok), state.eq(S.IDLE)]
        return m

