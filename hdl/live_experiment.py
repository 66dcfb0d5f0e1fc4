"""Live experiment: each online plant experiment as a self-applied test step (issue 13).

In the live loop ("online" evaluation) every candidate is measured on the one real plant. Run
naively, a candidate starts from whatever state the previous candidate left: once a good
candidate has quieted the loop the later ones see no error and all score alike, and the
do-no-harm comparison (result vs start codes) compares windows measured from different states.
This block makes each measurement informative and comparable by itself: it sits between the
tuner's experiment handshake and the :class:`~hdl.fitness_accumulator.FitnessAccumulator` and
gives every candidate the same known step from near rest, the way the replica experiment does.

Protocol (cycles of the core clock; "tick" = a ``sample`` strobe, the channel's sample tick)
-------------------------------------------------------------------------------------------
1. ``IDLE``. A ``start`` (the tuner's ``eval_start``) is accepted only here (``busy`` = 0); a
   ``start`` while ``busy`` is ignored. From the next cycle on:
2. ``GUARD``: ``offset`` = 1 (the analog side lowers the channel's reference by its test step)
   and ``show_candidate`` = 0 (the block's switches show the incumbent codes, the channel's
   stored ones, so a known-good controller carries the loop through the step). The guard ends
   on the first tick at which either

   * the loop is *settled*: ``out_of_band`` has been 0 on the last ``guard_ticks`` ticks, and
     the comparator has either tripped since ``start`` or been declared stuck (below); or
   * ``guard_timeout`` ticks have passed since ``start``: the guard gives up, proceeds
     anyway, and ``timed_out`` is raised (a comparator stuck high, or incumbent codes that do
     not settle the step, show up this way). Settled wins over timed out on the same tick.

   Stuck-low detection (``trip_ticks`` > 0): a healthy comparator must trip on the test step,
   so if ``out_of_band`` was 0 on each of the first ``trip_ticks`` ticks, ``stuck`` is raised
   at the ``trip_ticks``-th. Quiet ticks before the comparator has seen the step are no evidence
   of settling (the step may not have reached the loop yet), which is why the settled condition
   waits for a trip; after a ``stuck`` verdict it does not (a quiet comparator then ends the
   guard after ``max(guard_ticks, trip_ticks)`` ticks). With ``trip_ticks`` = 0 there is no
   check and ``guard_ticks`` quiet ticks alone end the guard.
3. ``MEASURE``, from the cycle after the last guard tick: ``offset`` = 0 (the reference steps
   back up by the test step), ``show_candidate`` = 1, and ``acc_start`` pulses in this first
   ``MEASURE`` cycle only. The accumulator's ``acc_valid``/``acc_fitness`` pass through to
   ``valid``/``fitness`` (``valid`` only in ``MEASURE``: a strobe at any other time is not the
   answer to this experiment); the cycle after ``valid`` the block is back in ``IDLE``.

Guard lengths: ``guard_ticks`` and ``guard_timeout`` are scaled per guard by a power of two,
chosen with the accepted ``start``: ``long`` (the tune confirmation's guards) or ``small`` (the
two-step objective's small steps), and on top of that the tuned channel's own factor
(``channel_shifts``, read from ``channel``): one block serves channels whose loops come to rest
in very different numbers of their own ticks.

``guard_count`` counts the guard's ticks (from 0 at ``start``) and holds the last guard's length
afterwards: the time the settle guard costs, for testbenches and statistics. ``timed_out`` and
``stuck`` are sticky flags of the current (or last) experiment, cleared by an accepted ``start``.

What the plant sees during a tune
---------------------------------
Per experiment, a dip of one test step below its set point: the reference drops by the step and
the incumbent codes take the loop down and hold it there for the guard time; then the reference
returns to the set point and the candidate codes drive the loop back up, over the measured
window of ``W`` ticks (the accumulator's). Every candidate, and the start codes measured first
for the do-no-harm comparison, answers the same step from the same near-rest state.

Requirements on the analog side: the test step is larger than the comparator band, so that a
healthy comparator trips on it (otherwise a good channel is reported ``stuck`` and its guard
cannot tell settling from "not yet stepped"); it is small enough that the dip is harmless to the
plant and keeps the loop out of its rails; the overshoot peak hold is reset at the window start
(``acc_start``), as ``analog_models.delta_sigma`` models it.

Wiring in the core: ``start`` from the tuner's ``eval_start``; ``sample`` and ``out_of_band``
are the tuned channel's tick and comparator bit; ``acc_start`` to the accumulator's ``start``,
its ``valid``/``fitness`` to ``acc_valid``/``acc_fitness``; ``valid``/``fitness`` to the
tuner's ``fitness_valid``/``fitness``; the block under tuning shows the candidate codes only
while ``show_candidate``; ``offset`` goes to the tuned channel's reference-offset switch. The
tuner is latency-agnostic, so the guard needs nothing from it.
"""

from amaranth.hdl import Const, Module, Mux, Signal
from amaranth.lib import enum, wiring
from amaranth.lib.wiring import In, Out

from .validation import check_int as _check_int

__all__ = ["LiveExperiment", "LiveExperimentModel", "Phase"]

_GUARD_TICKS_MAX = 65535
_GUARD_TIMEOUT_MAX = 1 << 24


class Phase(enum.Enum, shape=2):
    """Phase of a :class:`LiveExperiment` (2-bit encoding, as seen on ``phase``)."""

    #: No experiment; a ``start`` is accepted.
    IDLE = 0
    #: Test step applied (``offset`` = 1), incumbent codes; waiting for the loop to settle.
    GUARD = 1
    #: Step released (``offset`` = 0), candidate codes; the accumulator's window is open.
    MEASURE = 2


def _check_long_shift(owner, long_shift, guard_timeout, name="long_shift"):
    """``long_shift`` (or ``small_shift``) in 0..4 with ``guard_timeout << shift`` within the
    counter's range."""
    long_shift = _check_int(owner, name, long_shift, 0, 4)
    if guard_timeout << long_shift > _GUARD_TIMEOUT_MAX:
        raise ValueError(f"{owner} guard_timeout << {name} must be at most "
                         f"{_GUARD_TIMEOUT_MAX}, not {guard_timeout << long_shift}")
    return long_shift


def _check_channel_shifts(owner, channel_shifts, guard_timeout, longest_shift):
    """``channel_shifts``: None, or a non-empty sequence of shifts 0..4, one per channel, with
    ``guard_timeout << (longest_shift + max(channel_shifts))`` within the counter's range."""
    if channel_shifts is None:
        return None
    what = "None or a non-empty sequence of integers in 0..4 (one per channel)"
    if isinstance(channel_shifts, (str, bytes)) or not hasattr(channel_shifts, "__len__") \
            or len(channel_shifts) == 0:
        raise TypeError(f"{owner} channel_shifts must be {what}, not {channel_shifts!r}")
    shifts = tuple(_check_int(owner, f"channel_shifts[{n}]", k, 0, 4)
                   for n, k in enumerate(channel_shifts))
    total = longest_shift + max(shifts)
    if guard_timeout << total > _GUARD_TIMEOUT_MAX:
        raise ValueError(f"{owner} guard_timeout << (longest shift + max(channel_shifts)) must "
                         f"be at most {_GUARD_TIMEOUT_MAX}, not {guard_timeout << total}")
    return shifts


def _check_params(owner, guard_ticks, guard_timeout, trip_ticks, fitness_bits):
    guard_ticks = _check_int(owner, "guard_ticks", guard_ticks, 1, _GUARD_TICKS_MAX)
    guard_timeout = _check_int(owner, "guard_timeout", guard_timeout, guard_ticks,
                               _GUARD_TIMEOUT_MAX,
                               what=f"an integer in guard_ticks..{_GUARD_TIMEOUT_MAX} "
                                    f"({guard_ticks}..{_GUARD_TIMEOUT_MAX})")
    trip_ticks = _check_int(owner, "trip_ticks", trip_ticks, 0, guard_timeout,
                            what=f"an integer in 0..guard_timeout (0..{guard_timeout}; "
                                 f"0 = no stuck check)")
    fitness_bits = _check_int(owner, "fitness_bits", fitness_bits, 1, 32)
    return guard_ticks, guard_timeout, trip_ticks, fitness_bits


class LiveExperimentModel:
    """Cycle-exact model of :class:`LiveExperiment`.

    Parameters
    ----------
    guard_ticks, guard_timeout, trip_ticks, fitness_bits
        As :class:`LiveExperiment`.

    Attributes
    ----------
    phase : Phase
        The phase register.
    acc_start, guard_count, timed_out, stuck : int
        The registered outputs in the current cycle.
    offset, show_candidate, busy : int
        Decoded from ``phase`` (properties).

    Raises
    ------
    TypeError, ValueError
        As :class:`LiveExperiment`, with ``LiveExperimentModel`` in the message.
    """

    #: Output names, in the order of :meth:`outputs`.
    OUTPUTS = ("phase", "offset", "show_candidate", "acc_start", "valid", "fitness", "busy",
               "guard_count", "timed_out", "stuck")

    def __init__(self, guard_ticks=16, guard_timeout=4096, trip_ticks=64, fitness_bits=16,
                 long_shift=0, small_shift=0, channel_shifts=None):
        (self.guard_ticks, self.guard_timeout, self.trip_ticks,
         self.fitness_bits) = _check_params("LiveExperimentModel", guard_ticks, guard_timeout,
                                            trip_ticks, fitness_bits)
        self.long_shift = _check_long_shift("LiveExperimentModel", long_shift,
                                            self.guard_timeout)
        self.small_shift = _check_long_shift("LiveExperimentModel", small_shift,
                                             self.guard_timeout, "small_shift")
        self.channel_shifts = _check_channel_shifts(
            "LiveExperimentModel", channel_shifts, self.guard_timeout,
            max(self.long_shift, self.small_shift))
        self.reset()

    def reset(self):
        """Back to the reset state (IDLE, all counters and flags 0)."""
        self.phase = Phase.IDLE
        self.acc_start = self.guard_count = self.timed_out = self.stuck = 0
        self._quiet = self._tripped = self._shift = 0

    offset = property(lambda self: int(self.phase is Phase.GUARD))
    show_candidate = property(lambda self: int(self.phase is Phase.MEASURE))
    busy = property(lambda self: int(self.phase is not Phase.IDLE))

    def outputs(self, acc_valid=0, acc_fitness=0):
        """The outputs of the current cycle (``valid``/``fitness`` pass the inputs through)."""
        return {
            "phase": self.phase, "offset": self.offset, "show_candidate": self.show_candidate,
            "acc_start": self.acc_start,
            "valid": int(bool(acc_valid) and self.phase is Phase.MEASURE),
            "fitness": acc_fitness & ((1 << self.fitness_bits) - 1), "busy": self.busy,
            "guard_count": self.guard_count, "timed_out": self.timed_out, "stuck": self.stuck,
        }

    def step(self, start=0, sample=0, out_of_band=0, acc_valid=0, acc_fitness=0, long=0,
             small=0, channel=0):
        """One clock: return :meth:`outputs` as seen in this cycle, then apply the edge.
        ``long`` (read with an accepted ``start``): this guard's quiet ticks and time-out
        are ``2**long_shift`` times the parameters; else ``small``: ``2**small_shift``
        times; with ``channel_shifts``, ``2**channel_shifts[channel]`` times that again
        (``channel`` read with the ``start``)."""
        out = self.outputs(acc_valid, acc_fitness)
        self.acc_start = 0
        if self.phase is Phase.IDLE:
            if start:
                self.phase = Phase.GUARD
                self.guard_count = self.timed_out = self.stuck = 0
                self._quiet = self._tripped = 0
                self._shift = self.long_shift if long and self.long_shift else \
                    self.small_shift if small else 0
                if self.channel_shifts is not None:
                    self._shift += self.channel_shifts[channel]
        elif self.phase is Phase.GUARD:
            if sample:
                k = self._shift
                g, tmo = self.guard_ticks << k, self.guard_timeout << k
                n1 = self.guard_count + 1
                tripped = self._tripped or bool(out_of_band)
                stuck_now = self.trip_ticks > 0 and n1 == self.trip_ticks and not tripped
                quiet = 0 if out_of_band else min(self._quiet + 1, g)
                settled = (quiet == g
                           and (self.trip_ticks == 0 or tripped or self.stuck or stuck_now))
                self.guard_count, self._quiet, self._tripped = n1, quiet, int(tripped)
                self.stuck = int(self.stuck or stuck_now)
                if settled or n1 == tmo:
                    self.timed_out = int(not settled)
                    self.phase = Phase.MEASURE
                    self.acc_start = 1
        elif acc_valid:
            self.phase = Phase.IDLE
        return out


class LiveExperiment(wiring.Component):
    """Runs each online plant experiment as a test step: settle guard, then measured window.

    See the module docstring for the protocol, what the plant sees and what the analog side must
    guarantee. Counters are sized by the parameters: ``guard_count`` by ``guard_timeout``, the
    quiet-run counter by ``guard_ticks``.

    Parameters
    ----------
    guard_ticks : int
        Consecutive quiet ticks that count as settled, 1..65535: long enough that the loop is
        near rest, not just crossing the band, when the candidate's step begins.
    guard_timeout : int
        Most ticks a guard may last, guard_ticks..2**24: a loop that never settles (or a
        comparator stuck high) must not stall the tune; the measurement then proceeds from
        wherever the loop is, flagged ``timed_out``.
    trip_ticks : int
        Ticks after ``start`` within which a healthy comparator must have tripped on the test
        step, 0..guard_timeout; 0 = no stuck-low check.
    fitness_bits : int
        Width of ``acc_fitness``/``fitness``, 1..32 (the accumulator's and the tuner's).
    long_shift : int
        0..4. With ``long_shift`` > 0 a guard started while ``long`` is 1 waits
        ``guard_ticks << long_shift`` quiet ticks and times out after ``guard_timeout <<
        long_shift`` (the tune confirmation's guards: near-exact rest for two experiments);
        0 = no such input (the block as before).
    small_shift : int
        0..4. With ``small_shift`` > 0 a guard started while ``small`` is 1 (and ``long`` is
        not) waits ``guard_ticks << small_shift`` quiet ticks and times out after
        ``guard_timeout << small_shift`` (the guards before the two-step objective's small
        and stress experiments, whose windows count a fraction of the large step: the large
        guard's residual would be a larger share of what they measure); 0 = no such input.
    channel_shifts : sequence of int, optional
        One shift 0..4 per channel: a guard started on channel ``n`` (``channel`` read with
        the accepted ``start``) waits ``2**channel_shifts[n]`` times the quiet ticks and the
        time-out it would otherwise (on top of ``long``/``small``): a slow plant's loop needs
        a longer quiet run to be near rest than a fast one's, in ticks of its own. None
        (default): no ``channel`` input, every channel alike.

    Attributes
    ----------
    start : In(1)
        Strobe from the tuner's ``eval_start``: begin an experiment (ignored while ``busy``).
    long : In(1)
        ``long_shift`` > 0 only: read with an accepted ``start``, the guard is a long one.
    small : In(1)
        ``small_shift`` > 0 only: read with an accepted ``start``, the guard is a small
        step's (``long`` wins).
    channel : In(range(len(channel_shifts)))
        ``channel_shifts`` only: the tuned channel, read with an accepted ``start``.
    sample : In(1)
        The tuned channel's sample tick (strobe).
    out_of_band : In(1)
        The tuned channel's window comparator, sampled at ``sample``: 1 = error outside the band.
    acc_valid, acc_fitness : In(1), In(fitness_bits)
        The accumulator's ``valid``/``fitness``.
    phase : Out(Phase)
        ``IDLE``, ``GUARD`` or ``MEASURE``.
    offset : Out(1)
        1 in ``GUARD``: lower the channel's reference by the test step.
    show_candidate : Out(1)
        1 in ``MEASURE``: the block under tuning shows the candidate codes (else the incumbent).
    acc_start : Out(1)
        Strobe to the accumulator's ``start``, in the first ``MEASURE`` cycle.
    valid, fitness : Out(1), Out(fitness_bits)
        To the tuner: ``acc_valid`` while in ``MEASURE`` (0 otherwise), ``acc_fitness`` as is.
    busy : Out(1)
        An experiment is running (phase is not ``IDLE``).
    guard_count : Out(range(guard_timeout + 1))
        Ticks of the current guard so far, then the last guard's length (held until ``start``).
    timed_out : Out(1)
        The last guard ended on ``guard_timeout``, not settled (sticky until ``start``).
    stuck : Out(1)
        The comparator did not trip within ``trip_ticks`` ticks of the step (sticky until
        ``start``; raised at the ``trip_ticks``-th tick): stuck-low comparator detection.

    Raises
    ------
    TypeError
        If a parameter is not an integer, e.g. ``"LiveExperiment guard_ticks must be an
        integer in 1..65535, not 'a'"``.
    ValueError
        If a parameter is out of range (same message form), e.g. ``"LiveExperiment
        guard_ticks must be an integer in 1..65535, not 0"``.
    """

    def __init__(self, guard_ticks=16, guard_timeout=4096, trip_ticks=64, fitness_bits=16,
                 long_shift=0, small_shift=0, channel_shifts=None):
        (self._guard_ticks, self._guard_timeout, self._trip_ticks,
         self._fitness_bits) = _check_params("LiveExperiment", guard_ticks, guard_timeout,
                                             trip_ticks, fitness_bits)
        self._long_shift = _check_long_shift("LiveExperiment", long_shift, self._guard_timeout)
        self._small_shift = _check_long_shift("LiveExperiment", small_shift,
                                              self._guard_timeout, "small_shift")
        self._channel_shifts = _check_channel_shifts(
            "LiveExperiment", channel_shifts, self._guard_timeout,
            max(self._long_shift, self._small_shift))
        longest = self._guard_timeout << self._longest_shift
        members = {
            "start": In(1),
            "sample": In(1),
            "out_of_band": In(1),
            "acc_valid": In(1),
            "acc_fitness": In(self._fitness_bits),
            "phase": Out(Phase),
            "offset": Out(1),
            "show_candidate": Out(1),
            "acc_start": Out(1),
            "valid": Out(1),
            "fitness": Out(self._fitness_bits),
            "busy": Out(1),
            "guard_count": Out(range(longest + 1)),
            "timed_out": Out(1),
            "stuck": Out(1),
        }
        if self._long_shift:
            members["long"] = In(1)
        if self._small_shift:
            members["small"] = In(1)
        if self._channel_shifts is not None:
            members["channel"] = In(range(len(self._channel_shifts)))
        super().__init__(members)

    @property
    def _longest_shift(self):
        extra = 0 if self._channel_shifts is None else max(self._channel_shifts)
        return max(self._long_shift, self._small_shift) + extra

    guard_ticks = property(lambda self: self._guard_ticks)
    guard_timeout = property(lambda self: self._guard_timeout)
    trip_ticks = property(lambda self: self._trip_ticks)
    fitness_bits = property(lambda self: self._fitness_bits)
    long_shift = property(lambda self: self._long_shift)
    small_shift = property(lambda self: self._small_shift)
    channel_shifts = property(lambda self: self._channel_shifts)

    def model(self):
        """A fresh :class:`LiveExperimentModel` with these parameters."""
        return LiveExperimentModel(self._guard_ticks, self._guard_timeout, self._trip_ticks,
                                   self._fitness_bits, self._long_shift, self._small_shift,
                                   self._channel_shifts)

    def elaborate(self, platform):
        m = Module()
        g, trip = self._guard_ticks, self._trip_ticks
        in_guard = self.phase == Phase.GUARD
        in_measure = self.phase == Phase.MEASURE
        m.d.comb += [
            self.offset.eq(in_guard),
            self.show_candidate.eq(in_measure),
            self.busy.eq(self.phase != Phase.IDLE),
            self.valid.eq(self.acc_valid & in_measure),
            self.fitness.eq(self.acc_fitness),
        ]

        k, ks = self._long_shift, self._small_shift
        quiet = Signal(range((g << self._longest_shift) + 1))   # saturating run of quiet ticks
        tripped = Signal()                 # the comparator was out of band since start
        n = self.guard_count
        tripped_next = Signal()
        quiet_full = Signal()
        armed = Signal()
        stuck_now = Signal()
        # the guard's own length: the parameters, or (long / small) 2**k times them
        g_now, last_tick = g, self._guard_timeout - 1
        if ks:
            is_small = Signal(name="small_guard")
            g_now = Mux(is_small, g << ks, g_now)
            last_tick = Mux(is_small, (self._guard_timeout << ks) - 1, last_tick)
        if k:
            is_long = Signal(name="long_guard")
            g_now = Mux(is_long, g << k, g_now)
            last_tick = Mux(is_long, (self._guard_timeout << k) - 1, last_tick)
        cs = self._channel_shifts
        if cs is not None:
            # the tuned channel's own factor, latched at start (the channel may not change
            # within an experiment, but a latch keeps the guard's length its own regardless)
            chan_shift = Signal(range(max(cs) + 1), name="channel_guard_shift")
            last_tick = ((Const(0) + last_tick + 1) << chan_shift) - 1
            g_now = (Const(0) + g_now) << chan_shift
        m.d.comb += [
            tripped_next.eq(tripped | self.out_of_band),
            # quiet + 1 reaches g (or stays there, saturated) on a quiet tick
            quiet_full.eq(~self.out_of_band & (quiet >= g_now - 1)),
        ]
        if trip:
            m.d.comb += [
                stuck_now.eq((n == trip - 1) & ~tripped_next),
                armed.eq(tripped_next | self.stuck | stuck_now),
            ]
        else:
            m.d.comb += armed.eq(1)
        settled = quiet_full & armed
        expired = n == last_tick

        m.d.sync += self.acc_start.eq(0)
        with m.Switch(self.phase):
            with m.Case(Phase.IDLE):
                with m.If(self.start):
                    m.d.sync += [self.phase.eq(Phase.GUARD), n.eq(0), quiet.eq(0),
                                 tripped.eq(0), self.timed_out.eq(0), self.stuck.eq(0)]
                    if k:
                        m.d.sync += is_long.eq(self.long)
                    if ks:
                        m.d.sync += is_small.eq(self.small & ~self.long if k else self.small)
                    if cs is not None:
                        with m.Switch(self.channel):
                            for n_, k_ in enumerate(cs):
                                with m.Case(n_):
                                    m.d.sync += chan_shift.eq(k_)
            with m.Case(Phase.GUARD):
                with m.If(self.sample):
                    m.d.sync += [n.eq(n + 1), tripped.eq(tripped_next)]
                    with m.If(self.out_of_band):
                        m.d.sync += quiet.eq(0)
                    with m.Elif(quiet != g_now):
                        m.d.sync += quiet.eq(quiet + 1)
                    if trip:
                        with m.If(stuck_now):
                            m.d.sync += self.stuck.eq(1)
                    with m.If(settled | expired):
                        m.d.sync += [self.phase.eq(Phase.MEASURE), self.acc_start.eq(1),
                                     self.timed_out.eq(~settled)]
            with m.Case(Phase.MEASURE):
                with m.If(self.acc_valid):
                    m.d.sync += self.phase.eq(Phase.IDLE)
        return m
