"""Decoder/allocator: connects free PID blocks to disturbed channels (the paper's analog
multiplexer control).

Each of the N sensor channels has a comparator; when it fires and the channel is not served, the
core raises that channel's ``request``. The allocator gives the channel a free PID block by
closing one switch of that block's analog multiplexer (one-hot ``select`` lines) and holds the
connection until the block's ``release`` strobe. The paper (section "Detection of Plant parameter
disturbance and multiplexing") describes this block only as "an analog multiplexer or allocator
(comprising the decoder) which assigns a certain PID controller block to that channel where the
disturbance has occurred"; the arbitration and timing below are chosen here and documented in
:class:`Allocator`.
"""

import itertools

from amaranth.hdl import Cat, Const, Module, Mux, Signal
from amaranth.lib import data, wiring
from amaranth.lib.wiring import In, Out

from .validation import check_int

__all__ = ["MAX_CHANNELS", "Allocator", "AllocatorModel", "waiting_bound"]


#: Largest number of channels the allocator supports (the paper's experiment has sixteen).
MAX_CHANNELS = 16

#: Largest number of PID blocks whose grants come from ranks (``Allocator._ranked_grants``);
#: one block, or more than this, use the chained pickers (the same grants either way).
RANKED_MAX_BLOCKS = 4


def _is_int(value):
    return isinstance(value, int) and not isinstance(value, bool)


def _check_params(owner, channels, pid_blocks):
    channels = check_int(owner, "channels", channels, 1, MAX_CHANNELS)
    return channels, check_int(owner, "pid_blocks", pid_blocks, 1, channels)


def _channel_shape(channels):
    # At least one bit, so that a single-channel allocator has no zero-width ports.
    return range(max(channels, 2))


def waiting_bound(channels, pid_blocks, hold):
    """Longest time a channel can wait for a PID block, in clock cycles (exact, reachable).

    A channel *waits* in every cycle in which its ``request`` is high and it is not on any block.
    If it starts waiting in cycle ``t0`` and keeps requesting, its block's ``assign`` strobe
    (and ``select``) shows it in cycle ``t0 + D`` at the latest, where::

        D = 1                                              if M == N
        D = (H + 1) * ceil((N - 1) / M) + (1 if (N - 1) % M == 0 else 0)   if M < N

    with N channels, M PID blocks and H the longest time a block holds one channel (the number
    of cycles its ``busy`` is high, from its ``assign`` cycle to its ``release`` cycle inclusive;
    the block is free one cycle after that). A simpler upper bound for every case is
    ``(H + 1) * ceil((N - 1) / M) + 1``; for one block it is ``(N - 1) * (H + 1) + 1``: every
    other channel is served once, for H cycles plus the one idle cycle of break-before-make.

    The formula is checked exactly (maximum over every reachable state and input sequence
    equals D) by ``tests/test_allocator.py`` for small N, M, H, and the worst cases it describes
    are constructed there on the RTL.

    Parameters
    ----------
    channels : int
        N, 1..16.
    pid_blocks : int
        M, 1..N.
    hold : int
        H >= 1, the longest hold time of a block in cycles.

    Returns
    -------
    int

    Raises
    ------
    TypeError, ValueError
        On bad parameters, with messages like :class:`Allocator`'s.
    """
    channels, pid_blocks = _check_params("waiting_bound", channels, pid_blocks)
    hold = check_int("waiting_bound", "hold", hold, 1)
    n, m = channels, pid_blocks
    if m == n:
        return 1
    rounds = -(-(n - 1) // m)
    return (hold + 1) * rounds + (1 if (n - 1) % m == 0 else 0)


class AllocatorModel:
    """Cycle-exact pure-Python reference model of :class:`Allocator`.

    The model holds the allocator's registers. :meth:`outputs` returns what the RTL's outputs
    show in the current cycle; :meth:`step` applies the inputs of the current cycle, advances one
    clock edge and returns the outputs of the next cycle.

    Parameters
    ----------
    channels : int
        Number of channels N, 1..16.
    pid_blocks : int
        Number of PID blocks M, 1..N.

    Attributes
    ----------
    channels, pid_blocks : int
        The parameters.
    blocks : list of (int or None)
        Per block, the index of the channel it serves, or ``None`` when it is free.
    pointer : int
        The round-robin pointer (the RTL's :attr:`Allocator.pointer`).
    assign : int
        Bit mask of the ``assign`` strobes shown in the current cycle.

    Raises
    ------
    TypeError, ValueError
        On bad parameters, as :class:`Allocator` (with ``AllocatorModel`` in the message).

    Examples
    --------
    >>> m = AllocatorModel(3, 1)
    >>> m.step(request=0b110, release=0)        # cycle 0: channels 1 and 2 wait, pointer 0
    {'select': [2], 'busy': 1, 'assign': 1, 'channel': [1]}
    >>> m.step(request=0b110, release=1)["busy"]   # cycle 1: released, free in cycle 2
    0
    >>> m.step(request=0b110, release=0)["channel"]   # cycle 2: pointer past 1, so channel 2
    [2]
    """

    def __init__(self, channels, pid_blocks):
        channels, pid_blocks = _check_params("AllocatorModel", channels, pid_blocks)
        self.channels = channels
        self.pid_blocks = pid_blocks
        self.reset()

    def reset(self):
        """Return to the reset state: every block free, pointer 0, no strobes."""
        self.blocks = [None] * self.pid_blocks
        self.pointer = 0
        self.assign = 0

    # -- state access (for exhaustive checking) -------------------------------------------------

    def state(self):
        """The registers that determine the future: ``(tuple(blocks), pointer)``."""
        return (tuple(self.blocks), self.pointer)

    def set_state(self, state):
        """Load a state returned by :meth:`state` (``assign`` is cleared)."""
        blocks, pointer = state
        self.blocks = list(blocks)
        self.pointer = pointer
        self.assign = 0

    # -- outputs --------------------------------------------------------------------------------

    @property
    def occupied(self):
        """Bit mask of the channels that are on a block in the current cycle."""
        mask = 0
        for ch in self.blocks:
            if ch is not None:
                mask |= 1 << ch
        return mask

    @property
    def busy(self):
        """Bit mask of the busy blocks."""
        return sum(1 << b for b, ch in enumerate(self.blocks) if ch is not None)

    @property
    def select(self):
        """Per block, its one-hot multiplexer select word (0 when free)."""
        return [0 if ch is None else 1 << ch for ch in self.blocks]

    @property
    def channel(self):
        """Per block, the index of its channel (0 when free)."""
        return [0 if ch is None else ch for ch in self.blocks]

    def outputs(self):
        """The outputs in the current cycle, as a dict with the port names as keys:
        ``select`` and ``channel`` are lists (one entry per block), ``busy`` and ``assign`` bit
        masks."""
        return {"select": self.select, "busy": self.busy, "assign": self.assign,
                "channel": self.channel}

    def waiting(self, request):
        """Bit mask of the channels that wait in this cycle with this ``request``."""
        return request & ~self.occupied

    def grants(self, request):
        """The grants this cycle would make, as a list of ``(block, channel)`` pairs."""
        n = self.channels
        waiting = self.waiting(request)
        order = [(self.pointer + k) % n for k in range(n)]
        ready = [ch for ch in order if (waiting >> ch) & 1]
        free = [b for b, ch in enumerate(self.blocks) if ch is None]
        return list(zip(free, ready))

    # -- one clock edge -------------------------------------------------------------------------

    def step(self, request, release):
        """Apply ``request`` and ``release`` (bit masks) in the current cycle; advance one clock.

        Returns
        -------
        dict
            :meth:`outputs` of the next cycle.
        """
        if not _is_int(request) or not 0 <= request < (1 << self.channels):
            raise ValueError(f"AllocatorModel request must be an integer in "
                             f"0..{(1 << self.channels) - 1}, not {request!r}")
        if not _is_int(release) or not 0 <= release < (1 << self.pid_blocks):
            raise ValueError(f"AllocatorModel release must be an integer in "
                             f"0..{(1 << self.pid_blocks) - 1}, not {release!r}")
        grants = self.grants(request)
        blocks = list(self.blocks)
        for b, ch in enumerate(self.blocks):
            if ch is not None and (release >> b) & 1:
                blocks[b] = None
        assign = 0
        for b, ch in grants:
            blocks[b] = ch
            assign |= 1 << b
        if grants:
            self.pointer = (grants[-1][1] + 1) % self.channels
        self.blocks = blocks
        self.assign = assign
        return self.outputs()


def _lowest_one(value):
    """One-hot of the lowest set bit of ``value`` (0 when ``value`` is 0)."""
    width = len(value)
    return (value & (~value + 1))[:width]


def _any_of(terms):
    """OR of 1-bit values (0 for none)."""
    out = Const(0, 1)
    for t in terms:
        out = out | t
    return out


def _all_of(terms):
    """AND of 1-bit values (1 for none)."""
    out = Const(1, 1)
    for t in terms:
        out = out & t
    return out


def _subsets(items, size):
    """Every subset of ``items`` with ``size`` members, as tuples."""
    return list(itertools.combinations(items, size))


def _encode(onehot, width):
    """Binary index of a one-hot (or zero) vector: bit k is the OR of the lines whose index has
    bit k set."""
    bits = []
    for k in range(width):
        term = Const(0, 1)
        for i in range(len(onehot)):
            if (i >> k) & 1:
                term = term | onehot[i]
        bits.append(term)
    return Cat(*bits)


class Allocator(wiring.Component):
    """Decoder/allocator of PID blocks to channels (the analog multiplexer control).

    N channels, M PID blocks. Each block's analog multiplexer has one switch per channel; the
    allocator drives those switches (``select``) so that a block serves at most one channel and a
    channel is on at most one block.

    Arbitration
    -----------
    Round-robin over channels, several grants per cycle, lowest free blocks first. In each cycle
    the *waiting* channels are those with ``request`` high that are on no block (requests of
    channels already served are ignored). They are ordered cyclically starting at the round-robin
    :attr:`pointer`; the free blocks (``busy`` low) in ascending index order take them one each:
    the i-th free block gets the i-th waiting channel. If anything was granted, the pointer moves
    to one past the channel granted last in that order (modulo N).

    Why: every free block is given work in the same cycle (work-conserving, so no block idles
    while a channel waits and M blocks give M times the throughput); the rotating pointer makes
    the service order independent of channel numbers (a fixed priority would let low-numbered
    channels starve high-numbered ones); giving the lowest free blocks first is deterministic and
    costs nothing. The hardware for one block, or more than four, is M chained N-bit rotating
    priority pickers, which is small for N <= 16; for 2..4 blocks the same grants come from
    each waiting channel's rank in the order (parallel-prefix counts), with the order kept as
    a mask register, because the chain set the clock of the 16-channel, 4-block core.

    Cycle semantics
    ---------------
    All outputs are registers (``busy`` an OR of them): no combinational path from inputs to
    outputs.

    * Grant: a channel waiting in cycle t and picked for free block m appears on
      ``select[m]``/``channel[m]`` in cycle t + 1, with ``busy[m]`` and the one-cycle ``assign[m]``
      strobe high in that cycle.
    * Release: ``release[m]`` is sampled only while block m is busy (it is ignored on a free
      block). Asserted in cycle t, the block still serves its channel in cycle t and is free
      (``select[m]`` = 0, ``busy[m]`` = 0, ``channel[m]`` = 0) in cycle t + 1. A block that
      serves its channel for one cycle may be released in its ``assign`` cycle.
    * Break-before-make: a released block is not re-granted in its release cycle. It can be
      granted in cycle t + 1 at the earliest and show its next channel in cycle t + 2, so its
      multiplexer is fully open for at least one cycle between two channels (the analog nets of
      two channels are never joined through a block, whatever the switches' timing skew).
    * The released channel itself is still occupied in cycle t, so it cannot be granted in
      cycle t either; if its ``request`` is still high in cycle t + 1 it waits like any other.
    * Reset: every block free, pointer 0, no strobes.

    Waiting bound
    -------------
    If every block holds a channel for at most H cycles (``busy`` high from the ``assign``
    cycle to the ``release`` cycle inclusive), a channel that starts waiting in cycle t0 and keeps
    its ``request`` high is assigned by cycle ``t0 + D`` with
    ``D = (H + 1) * ceil((N - 1) / M) + [(N - 1) % M == 0]`` for M < N and ``D = 1`` for M = N
    (:func:`waiting_bound`). Why it is finite: while channel c waits, every other channel is
    granted at most once (after a grant the pointer lies past that channel, and it would have to
    pass c to reach it again), and in every cycle in which some block is free, c or a channel
    ahead of c is granted (work conservation). A block is free again at most H + 1 cycles after
    its grant, so c is granted within about ceil(N / M) rounds of H + 1 cycles; the exact value
    above is checked by exhaustive search over every reachable state and input sequence for
    small N, M, H and is reached by constructed worst cases (``tests/test_allocator.py``).
    Without a bound on H no allocator can bound the wait; in the core, the control box's
    ``t_o`` timer and ``max_retunes`` limit bound H, given a tuner that finishes.

    Integration note: gain registers loaded on ``assign[m]`` show the new channel's codes one
    cycle after ``select[m]`` shows the channel.

    Parameters
    ----------
    channels : int
        Number of channels N, 1..16 (chosen as the limit because the paper's experiment has
        sixteen).
    pid_blocks : int
        Number of PID blocks M, 1..N.

    Attributes
    ----------
    request : Signal(N), in
        Level per channel: the channel wants a PID block. The core drives it with "disturbed and
        not served and not faulted"; the allocator masks served channels itself as well.
    release : Signal(M), in
        Strobe per block: the block gives back its channel (ignored on a free block).
    select : View of ArrayLayout(N, M), out
        Per block, the N one-hot select lines of its analog multiplexer; all zero when the block
        is free. Registered.
    busy : Signal(M), out
        Per block, high while it serves a channel (``select[m]`` non-zero).
    assign : Signal(M), out
        Per block, one-cycle strobe: in the first cycle ``select[m]`` shows a new channel.
    channel : View of ArrayLayout(unsigned(max(1, ceil(log2 N))), M), out
        Per block, the index of the channel on it (0 when free). Registered.
    pointer : Signal(range(max(N, 2)))
        The round-robin pointer (not a port; for observation by testbenches).
    order_mask : Signal(N) or None
        With 2..4 blocks, the register the round-robin order is kept in: ones from the pointer
        up, or all zeros for pointer 0 after a grant to channel N - 1 (the same order as all
        ones); :attr:`pointer` is decoded from it. ``None`` otherwise (the pointer is the
        register).

    Raises
    ------
    TypeError
        If ``channels`` or ``pid_blocks`` is not an integer (``bool`` is rejected).
    ValueError
        If ``channels`` is not in 1..16, or ``pid_blocks`` is not in 1..``channels``. Messages
        read ``"Allocator channels must be an integer in 1..16, not 0"``.
    """

    def __init__(self, channels, pid_blocks):
        channels, pid_blocks = _check_params("Allocator", channels, pid_blocks)
        self._channels = channels
        self._pid_blocks = pid_blocks
        super().__init__({
            "request": In(channels),
            "release": In(pid_blocks),
            "select": Out(data.ArrayLayout(channels, pid_blocks)),
            "busy": Out(pid_blocks),
            "assign": Out(pid_blocks),
            "channel": Out(data.ArrayLayout(_channel_shape(channels), pid_blocks)),
        })
        self.pointer = Signal(_channel_shape(channels))
        # 2..RANKED_MAX_BLOCKS blocks keep the order as a mask (see elaborate)
        self.order_mask = (Signal(channels, init=(1 << channels) - 1, name="order_mask")
                           if 1 < pid_blocks <= RANKED_MAX_BLOCKS else None)

    @property
    def channels(self):
        """Number of channels N (:class:`int`)."""
        return self._channels

    @property
    def pid_blocks(self):
        """Number of PID blocks M (:class:`int`)."""
        return self._pid_blocks

    def elaborate(self, platform):
        m = Module()
        n, nb = self._channels, self._pid_blocks
        index_width = len(self.pointer)

        busy = Signal(nb)
        m.d.comb += busy.eq(Cat(*[self.select[b].any() for b in range(nb)]))
        m.d.comb += self.busy.eq(busy)

        occupied = Const(0, n)
        for b in range(nb):
            occupied = occupied | self.select[b]
        waiting = Signal(n)
        m.d.comb += waiting.eq(self.request & ~occupied)

        # Channels at or above the pointer come first in the round-robin order. M = 1 has no
        # chain; above RANKED_MAX_BLOCKS the rank logic grows as M^2 N.
        ranked = 1 < nb <= RANKED_MAX_BLOCKS
        if ranked:
            # the order is kept as its mask (ones from the pointer up), so neither a shifter
            # at the start of the cycle nor an encoder and incrementer at its end lies on the
            # path through the ranks; the pointer is decoded from the mask for observation
            upper = self.order_mask
            m.d.comb += self.pointer.eq(_encode(upper & ~(upper << 1)[:n], index_width))
        else:
            upper = Signal(n)
            m.d.comb += upper.eq((Const((1 << n) - 1, n) << self.pointer)[:n])
        if ranked:
            grants, granted = self._ranked_grants(m, waiting, upper, busy)
        else:
            grants = self._chained_pickers(m, waiting, upper, busy)
            granted = [grants[b].any() for b in range(nb)]

        for b in range(nb):
            m.d.sync += self.assign[b].eq(granted[b])
            if ranked:
                # a free block's grant is its next select (zero without one), so no OR over
                # the grant lines decides whether the registers load
                with m.If(busy[b]):
                    with m.If(self.release[b]):
                        m.d.sync += [self.select[b].eq(0), self.channel[b].eq(0)]
                with m.Else():
                    m.d.sync += [self.select[b].eq(grants[b]),
                                 self.channel[b].eq(_encode(grants[b], index_width))]
                continue
            with m.If(busy[b]):
                with m.If(self.release[b]):
                    m.d.sync += [self.select[b].eq(0), self.channel[b].eq(0)]
            with m.Elif(granted[b]):
                m.d.sync += [self.select[b].eq(grants[b]),
                             self.channel[b].eq(_encode(grants[b], index_width))]

        if not ranked:
            # The last block that got a grant holds the last channel in round-robin order.
            for b in range(nb):
                with m.If(grants[b].any()):
                    index = _encode(grants[b], index_width)
                    m.d.sync += self.pointer.eq(Mux(index == n - 1, 0, index + 1))

        return m

    def _ranked_grants(self, m, waiting, upper, busy):
        """The grants of :meth:`_chained_pickers` without the chain (M > 1): each waiting
        channel's rank in the round-robin order (how many waiting channels come before it,
        saturated at M) from two parallel-prefix counts, and free block b takes the channel
        whose rank is the number of free blocks below b. The same grants, in log2(N) levels
        of small gates instead of M chained N-bit pickers (the 16x4 core's critical path).

        Counts are thermometer codes (bit k-1 set: at least k), so a saturating sum is an
        AND-OR of a few bits (no adders, no carry chains): ``(a + b >= k) = OR over i of
        (a >= i) & (b >= k - i)``."""
        n, nb = self._channels, self._pid_blocks
        cap = nb

        def at_least(t, k):
            return Const(1, 1) if k == 0 else t[k - 1]

        def sat_add(a, b, name):
            out = Signal(cap, name=name)
            m.d.comb += out.eq(Cat(*[
                _any_of([at_least(a, i) & at_least(b, k - i) for i in range(k + 1)])
                for k in range(1, cap + 1)]))
            return out

        def exclusive_counts(bits, name):
            # Kogge-Stone over thermometer codes: counts at or below each position, shifted
            level = [Cat(bits[j], Const(0, cap - 1)) for j in range(n)]
            d = 1
            while d < n:
                level = [level[j] if j < d else sat_add(level[j], level[j - d],
                                                        f"{name}_{d}_{j}")
                         for j in range(n)]
                d *= 2
            return [Const(0, cap)] + level[:-1], level[-1]

        ex_a, total_a = exclusive_counts(waiting & upper, "rank_a")
        ex_b, total_b = exclusive_counts(waiting & ~upper, "rank_b")
        ranks = []
        for j in range(n):
            r = Signal(cap, name=f"rank_{j}")
            m.d.comb += r.eq(Mux(upper[j], ex_a[j], sat_add(total_a, ex_b[j], f"rank_b_{j}")))
            ranks.append(r)

        # The order moves past the channel granted last: channel j is past it when at least
        # G = min(free blocks, waiting channels) waiting channels come before j in the
        # present order. From the ranks (every channel's, waiting or not) and the free count,
        # which the busy registers give early, so the pointer adds no levels after the grants.
        free = [~busy[k] for k in range(nb)]
        free_count = [_any_of([_all_of([free[k] for k in chosen])
                               for chosen in _subsets(range(nb), c)]) for c in range(nb + 1)]
        total = sat_add(total_a, total_b, "waiting_count")

        def at_least_free(t):
            # t >= the number of free blocks (thermometer t, free_count[c]: at least c free)
            return _any_of([free_count[c] & ~(free_count[c + 1] if c < nb else Const(0, 1))
                            & at_least(t, c) for c in range(nb + 1)])

        # the grants wrap past channel N - 1 when the channels at or above the pointer are
        # fewer than the free blocks and some channel below it waits
        wrap = ~at_least_free(total_a) & total_b[0]
        after = Cat(*[at_least_free(ranks[j]) | (ranks[j] == total) for j in range(n)])
        with m.If(free_count[1] & total[0]):
            # an empty mask is pointer 0 again: every channel then counts as "below" it
            m.d.sync += upper.eq(Mux(wrap, upper | after, upper & after))
        grants, granted = [], []
        for b in range(nb):
            # rank == the number of free blocks below b: one term per way the lower blocks
            # can be busy or free
            terms = []
            for pattern in range(1 << b):
                free_below = b - bin(pattern).count("1")
                busy_match = _all_of([busy[k] if (pattern >> k) & 1 else ~busy[k]
                                      for k in range(b)])
                terms.append((busy_match, free_below))
            # granted when more channels wait than there are free blocks below b
            granted.append(~busy[b] & _any_of([match & at_least(total, k + 1)
                                               for match, k in terms]))
            grant = Signal(n, name=f"grant_{b}")
            bits_b = []
            for j in range(n):
                is_rank = _any_of([match & at_least(ranks[j], k) & ~at_least(ranks[j], k + 1)
                                   for match, k in terms])
                bits_b.append(~busy[b] & waiting[j] & is_rank)
            m.d.comb += grant.eq(Cat(*bits_b))
            grants.append(grant)
        return grants, granted

    def _chained_pickers(self, m, waiting, upper, busy):
        """One rotating priority picker per block, chained: each block sees the waiting channels
        that the blocks below it did not take. (Few intermediate signals on purpose: the
        Python simulator re-evaluates the combinational logic once per level of them.)"""
        n, nb = self._channels, self._pid_blocks
        remaining = waiting
        grants = []
        for b in range(nb):
            rem = Signal(n, name=f"remaining_{b}")
            m.d.comb += rem.eq(remaining)
            rem_upper = rem & upper
            grant = Signal(n, name=f"grant_{b}")
            m.d.comb += grant.eq(Mux(busy[b], 0, Mux(rem_upper.any(), _lowest_one(rem_upper),
                                                      _lowest_one(rem))))
            grants.append(grant)
            remaining = rem & ~grant
        return grants
