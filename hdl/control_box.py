"""Control box: the paper's 2-tier control FSM per PID block, and the queue for the shared tuner.

The paper (section "Detection of plant parameter disturbance and multiplexing") describes two tiers:

* Case 1: a comparator fires, the allocator connects a PID block to the channel, and if the PID
  with its current gains brings the error back inside the band within ``t_o``, the block becomes
  idle again (Fig. 8: a pulse from t=6 to t=8 is handled without the PSO).
* Case 2: if the error is not back within ``t_o``, the PSO is invoked to re-configure Kp, Ki, Kd;
  then the PID runs with the new gains (Figs. 9-10). "This switching of the control from the PID
  to the PSO and back to the PID is monitored by the Control Box."

One PSO tuner serves all channels "one at a time" (Conclusion). :class:`ControlBox` implements one
FSM per PID block, a FIFO of blocks waiting for the tuner, and the control side of the tuner port
(:func:`hdl.signatures.tuner_port_signature`). :class:`ControlBoxModel` is its cycle-exact
pure-Python reference model.
"""

from amaranth.hdl import Array, Module, Mux, Signal
from amaranth.lib import data, enum, wiring
from amaranth.lib.wiring import In, Out

from .signatures import tuner_port_signature
from .validation import check_int

__all__ = ["BlockState", "ControlBox", "ControlBoxModel", "MAX_CHANNELS"]

#: Largest number of sensor channels the core supports (the paper speaks of sixteen).
MAX_CHANNELS = 16
#: Largest ``t_o`` (ticks) and ``max_retunes`` accepted (24-bit and 8-bit counters).
MAX_T_O = 1 << 24
MAX_RETUNES = 255


class BlockState(enum.Enum, shape=2):
    """State of one PID block's control FSM (2-bit encoding, as seen on ``state[m]``)."""

    #: Not serving a channel; waits for ``assign``.
    IDLE = 0
    #: Serving a channel with its current gains (tier 1); the ``t_o`` timer and the settle
    #: counter run on the channel's ticks.
    ACTIVE = 1
    #: ``t_o`` expired; waiting in the FIFO for the shared tuner. The PID keeps running with the
    #: old gains meanwhile.
    QUEUED = 2
    #: The tuner owns this block (tier 2): the core routes the tuner's candidate codes to the
    #: block's switches.
    TUNING = 3


def _validate_tuners(owner, tuners, pid_blocks):
    # more tuners than blocks could never all be busy: T <= M
    return check_int(owner, "tuners", tuners, 1, pid_blocks,
                     what=f"an integer in 1..pid_blocks (1..{pid_blocks})")


def _validate(owner, channels, pid_blocks, gain_bits, t_o, settle, max_retunes):
    channels = check_int(owner, "channels", channels, 1, MAX_CHANNELS)
    pid_blocks = check_int(owner, "pid_blocks", pid_blocks, 1, channels,
                           what=f"an integer in 1..channels (1..{channels})")
    gain_bits = check_int(owner, "gain_bits", gain_bits, 2, 8)
    t_o = check_int(owner, "t_o", t_o, 1, what="a positive integer")
    settle = check_int(owner, "settle", settle, 1, t_o,
                       what=f"an integer in 1..t_o (1..{t_o})")
    max_retunes = check_int(owner, "max_retunes", max_retunes, 1, what="a positive integer")
    # upper limits: the counters are registers, and a huge value would only fail later, in
    # elaboration, with an overflow instead of a message
    if t_o > MAX_T_O:
        raise ValueError(f"{owner} t_o must be at most {MAX_T_O} ticks, not {t_o!r}")
    if max_retunes > MAX_RETUNES:
        raise ValueError(f"{owner} max_retunes must be at most {MAX_RETUNES}, "
                         f"not {max_retunes!r}")
    return channels, pid_blocks, gain_bits, t_o, settle, max_retunes


class ControlBox(wiring.Component):
    """The 2-tier control FSM of every PID block, and the FIFO that shares one tuner.

    Per PID block ``m`` (``0 <= m < M``) one FSM with the states of :class:`BlockState`:

    * IDLE -> ACTIVE on ``assign[m]``: the timer, the quiet (settle) count and the retune count
      are cleared and ``channel[m]`` is latched.
    * ACTIVE -> IDLE with ``release[m]`` on a tick that completes ``settle`` quiet ticks in a row
      (tier 1, paper Fig. 8).
    * ACTIVE -> QUEUED on the ``t_o``-th tick in ACTIVE if not settled and the block has been
      tuned fewer than ``max_retunes`` times since its assign (tier 2); the block is pushed into
      the FIFO.
    * ACTIVE -> IDLE with ``release[m]`` and ``fault[m]`` in the same situation after
      ``max_retunes`` tunings (fault policy, below).
    * QUEUED -> TUNING when the block is the FIFO head and the tuner is granted (retunes + 1).
    * TUNING -> ACTIVE on ``tuner.done`` (timer and quiet count cleared: the PID runs with the new
      gains, Figs. 9-10); ``load[m]`` if ``tuner.improved``, else the old codes stay.

    Exact cycle semantics. *All outputs are registered* (Moore): every output in cycle ``c`` is a function of the
    registers only, so no combinational path runs from any input to any output. A transition
    decided from the inputs of cycle ``c`` is visible from cycle ``c + 1``: the new ``state[m]``
    and the strobes that belong to it (``release``, ``fault``, ``load``, ``tuner.start``) are
    high exactly in cycle ``c + 1``.

    Ticks and counters (ACTIVE only). ``t_o`` and ``settle`` count *ticks* of the served channel:
    cycles of ACTIVE in which ``tick[m]`` is 1 (the per-channel sample strobe of the core's
    prescalers, ``docs/architecture.md``). Ticks in other states, and a tick in the cycle of
    ``assign`` (the block is still IDLE), are ignored. Number the ticks seen in ACTIVE 1, 2, ...
    (restarting at 1 after every tuning). At tick ``j`` the comparator bit ``out_of_band[m]`` of
    that cycle is sampled: the quiet count becomes 0 if it is 1, else quiet + 1. Then

    1. if the quiet count reached ``settle``: release (tier 1); this wins over the timeout when
       both happen at tick ``t_o``;
    2. else if ``j == t_o``: timeout: QUEUED, or the fault release if the block has already been
       tuned ``max_retunes`` times in this assignment;
    3. else stay ACTIVE.

    So a disturbance whose last out-of-band tick is tick ``k - 1`` (quiet from tick ``k`` on) is
    released at tick ``k + settle - 1`` when ``k + settle - 1 <= t_o``, i.e. ``k <= t_o - settle
    + 1``, and queued at tick ``t_o`` otherwise. A single out-of-band tick during the settle count
    restarts it. ``out_of_band`` is not looked at between ticks.

    Queue and tuner port. The FIFO holds block indices, each block at most once (a block is in
    it exactly while QUEUED), so depth M suffices and it never overflows. Blocks that time out
    in the same cycle enter it in ascending block index (the lower index is served first; a
    fixed, documented rule that costs nothing and cannot starve anyone, since every entry is
    served in turn). A *grant* happens in cycle ``c`` when the FIFO is not empty, no block is
    TUNING, and ``tuner.busy`` is 0; then, at the edge closing ``c``, the head is popped (a push
    in the same cycle is allowed), its state becomes TUNING, and ``tuner.start`` is high in cycle
    ``c + 1`` with ``tuner.block`` (the head), ``tuner.channel`` (the channel latched at its
    assign) and ``tuner.init_kp/ki/kd`` (``cur_kp/ki/kd[head]`` sampled in cycle ``c``). These
    port registers hold their value until the next grant, so they are stable until ``done``, as
    the port protocol asks. A block pushed at the edge closing ``c`` can be granted in ``c + 1``
    at the earliest (start in ``c + 2``). ``tuner.done`` in a cycle where a block is TUNING ends
    its tuning at that edge (``done`` with no block TUNING is ignored); ``kp/ki/kd`` are copied
    to ``load_kp/ki/kd`` and ``load[m]`` pulses in the next cycle if ``improved`` is 1,
    otherwise the old codes stay (no ``load``). The next grant can happen in the cycle after
    ``done`` (start two cycles after ``done``). With a tuner that answers ``L`` cycles after its
    start and is not busy otherwise, a block waits at most ``1 + (M - 1) * (L + 2)`` cycles
    in QUEUED (the tests check this bound).

    Assign. ``assign[m]`` is honoured only when block ``m`` is IDLE (including the cycle in which
    ``release[m]`` is high: back-to-back reuse is allowed); an assign for a busy block is ignored
    (no state change, the latched channel is kept). ``channel[m]`` need only be valid in the
    assign cycle.

    Fault policy (issue 8: a channel whose disturbance never clears must not starve the
    others). The retune counter counts tunings since the assign. When ``t_o`` expires again after
    ``max_retunes`` tunings, the block pulses ``fault[m]`` together with ``release[m]`` and goes
    IDLE instead of queueing once more; the channel then had ``max_retunes`` tunings plus
    ``(max_retunes + 1) * t_o`` ticks of PID time. The core is expected to mask the channel's
    request until its comparator goes quiet; a new assign starts with a fresh retune count. A
    block in QUEUED is not withdrawn when its disturbance clears meanwhile (it did miss
    ``t_o``, so the PID gains deserve the tuning, and removing entries from the middle of a
    FIFO costs hardware).

    Load codes. Only the block being tuned can load, so ``load_kp/ki/kd`` are shared by all
    blocks and qualified by the one-hot ``load``; they hold their last value. (Between the
    ``done`` edge and the ``load`` edge there is one cycle in which ``tuning[m]`` is already 0
    and the block's gain registers still hold the old codes; a core that wants no such cycle can
    show ``load_k*`` on the switches while ``load[m]`` is high.)

    Port representation. 1-bit per-block members (``assign``, ``out_of_band``, ``tick``,
    ``release``, ``fault``, ``load``, ``tuning``) are M-bit vectors, bit ``m`` for block ``m``.
    Multi-bit per-block members are :class:`~amaranth.lib.data.ArrayLayout` views indexed by the
    block (``channel[m]``, ``cur_kp[m]``, ``state[m]``...).

    Parameters
    ----------
    channels : int
        Number of sensor channels N, 1..16 (default 3, the paper's experiment). Sets the width of
        ``channel[m]`` and of the tuner port's ``channel``/``block`` (``range(max(N, 2))``).
    pid_blocks : int
        Number of PID blocks M, 1..channels (default 1).
    gain_bits : int
        Bits per gain code B, 2..8 (default 4, the paper's bit precision).
    t_o : int
        The paper's stipulated time ``t_o``, in ticks of the served channel (not clock cycles),
        >= 1. Default 64 (chosen: the core derives the real value from its time base; the paper
        uses 3 time equivalents).
    settle : int
        Consecutive quiet ticks (comparator inside the band) that count as "error back in the
        band", 1..t_o (default 8, chosen: t_o / 8). ``settle > t_o`` would make tier 1
        impossible, so it is rejected.
    max_retunes : int
        Tunings of one assignment in a row after which, if the channel still has not settled one
        ``t_o`` after the last tuning, the block gives the channel up with ``fault`` (default 3,
        chosen), >= 1.
    tuners : int
        Tuner ports T, 1..M (default 1: the paper's one shared tuner, and the semantics above).
        With T > 1 a tuner is free when its ``busy`` is low and no block is TUNING on it; a
        grant gives the FIFO's head to the lowest-numbered free tuner (one grant a cycle), the
        block remembers it (``owner``) and that tuner's ``done``/``improved``/codes end its
        TUNING; ``tuner`` is an array of T ports and ``load_kp/ki/kd`` hold one code per block.
        ``tb/verif/bounds.py`` ``queue_bound`` gives the QUEUED bound with T.

    Attributes
    ----------
    assign : In(M)
        Strobe from the allocator: block ``m`` has just been given channel ``channel[m]``.
    channel : In(ArrayLayout(range(max(N, 2)), M))
        Channel index given to each block, sampled with ``assign[m]``.
    out_of_band : In(M)
        Disturbance comparator of the block's channel (1 = error outside the band), sampled on
        ticks.
    tick : In(M)
        Sample strobe of the block's channel.
    cur_kp, cur_ki, cur_kd : In(ArrayLayout(B, M))
        The block's current gain codes, passed to the tuner as init codes.
    release : Out(M)
        One-cycle strobe to the allocator: the block is free again (tier 1 or fault).
    fault : Out(M)
        One-cycle strobe, high together with ``release[m]``: the channel was given up after
        ``max_retunes`` tunings.
    state : Out(ArrayLayout(BlockState, M))
        FSM state of each block.
    tuning : Out(M)
        Block ``m`` is TUNING: route the tuner's candidate codes to its switches.
    load : Out(M)
        One-cycle strobe: install ``load_kp/ki/kd`` in block ``m`` (and its channel's store).
    load_kp, load_ki, load_kd : Out(B)
        Codes to install with ``load`` (T > 1: ``Out(ArrayLayout(B, M))``, per block).
    tuner : Out(tuner_port_signature(N, B))
        Control side of the tuner port (see :mod:`hdl.signatures`); with T > 1 an array of T
        ports (``tuner[t]``).
    owner : list of Signal(range(T))
        Per block, the tuner serving it while TUNING (T > 1 only; not a port).
    chan : list of Signal(range(max(N, 2)))
        Per block, the channel latched at its assign (not a port; for observation).
    queue : list of Signal(range(max(M, 2))), count : Signal(range(M + 1))
        The tuner FIFO, head first, and its number of valid entries (not ports; for
        observation by testbenches and the formal proofs).

    Raises
    ------
    TypeError
        If a parameter is not an integer (``bool`` is rejected too).
    ValueError
        If a parameter is out of its range.
    """

    def __init__(self, channels=3, pid_blocks=1, gain_bits=4, t_o=64, settle=8, max_retunes=3,
                 tuners=1):
        (self._channels, self._pid_blocks, self._gain_bits, self._t_o, self._settle,
         self._max_retunes) = _validate("ControlBox", channels, pid_blocks, gain_bits, t_o,
                                        settle, max_retunes)
        self._tuners = _validate_tuners("ControlBox", tuners, self._pid_blocks)
        n, m, b = self._channels, self._pid_blocks, self._gain_bits
        chan = range(max(n, 2))
        port = Out(tuner_port_signature(n, b))
        # T > 1: one load-code register per block, since two tuners may finish in one cycle
        load = b if self._tuners == 1 else data.ArrayLayout(b, m)
        super().__init__({
            "assign": In(m),
            "channel": In(data.ArrayLayout(chan, m)),
            "out_of_band": In(m),
            "tick": In(m),
            "cur_kp": In(data.ArrayLayout(b, m)),
            "cur_ki": In(data.ArrayLayout(b, m)),
            "cur_kd": In(data.ArrayLayout(b, m)),
            "release": Out(m),
            "fault": Out(m),
            "state": Out(data.ArrayLayout(BlockState, m)),
            "tuning": Out(m),
            "load": Out(m),
            "load_kp": Out(load),
            "load_ki": Out(load),
            "load_kd": Out(load),
            "tuner": port if self._tuners == 1 else port.array(self._tuners),
        })
        # Observation signals (not ports): the latched channels and the FIFO, for testbenches
        # and the formal proofs (tb/verif/formal.py), which state properties over them.
        #: Per block, the channel latched at its assign.
        self.chan = [Signal(chan, name=f"chan{i}") for i in range(m)]
        #: FIFO of block indices, head first; entries at and above ``count`` are stale.
        self.queue = [Signal(range(max(m, 2)), name=f"queue{i}") for i in range(m)]
        #: Number of valid FIFO entries.
        self.count = Signal(range(m + 1), name="count")
        #: Per block, the tuner that serves it while TUNING (T > 1 only; empty for T = 1).
        self.owner = ([Signal(range(self._tuners), name=f"owner{i}") for i in range(m)]
                      if self._tuners > 1 else [])

    channels = property(lambda self: self._channels, doc="Number of channels N.")
    pid_blocks = property(lambda self: self._pid_blocks, doc="Number of PID blocks M.")
    gain_bits = property(lambda self: self._gain_bits, doc="Bits per gain code B.")
    t_o = property(lambda self: self._t_o, doc="Tier-1 time limit, in ticks.")
    settle = property(lambda self: self._settle, doc="Quiet ticks that mean settled.")
    max_retunes = property(lambda self: self._max_retunes, doc="Tunings before a fault.")
    tuners = property(lambda self: self._tuners, doc="Number of tuner ports T.")

    @property
    def tuner_ports(self):
        """The tuner ports as a list (one element for T = 1)."""
        return [self.tuner] if self._tuners == 1 else [self.tuner[t] for t in range(self._tuners)]

    def model(self):
        """A fresh :class:`ControlBoxModel` with this component's parameters."""
        return ControlBoxModel(self._channels, self._pid_blocks, self._gain_bits, self._t_o,
                               self._settle, self._max_retunes, tuners=self._tuners)

    def _pick_tuner(self, m, grant):
        """T > 1: drive ``grant``; return the picked tuner and the ports' answers indexed by
        tuner. A tuner is free when it is not busy and no block is TUNING on it; the head goes
        to the lowest-numbered free tuner, one grant per cycle (a FIFO that pops one entry a
        cycle stays a shift register)."""
        ports, owner, nb = self.tuner_ports, self.owner, self._pid_blocks
        free = Signal(len(ports))
        pick = Signal(range(len(ports)))
        for t, port in enumerate(ports):
            held = 0
            for i in range(nb):
                held = held | (self.tuning[i] & (owner[i] == t))
            m.d.comb += free[t].eq(~port.busy & ~held)
        for t in reversed(range(len(ports))):
            with m.If(free[t]):
                m.d.comb += pick.eq(t)
        m.d.comb += grant.eq(free.any() & (self.count != 0))
        done_of = Array(p.done for p in ports)
        improved_of = Array(p.improved for p in ports)
        codes_of = [Array(getattr(p, k) for p in ports) for k in ("kp", "ki", "kd")]
        return pick, done_of, improved_of, codes_of

    def elaborate(self, platform):
        m = Module()
        nb = self._pid_blocks
        t_o, settle, max_retunes = self._t_o, self._settle, self._max_retunes
        tuner = self.tuner

        # Per-block registers (widths at least 1 bit, so the Verilog has no zero-width nets).
        chan = self.chan
        timer = [Signal(range(max(t_o, 2)), name=f"timer{i}") for i in range(nb)]
        quiet = [Signal(range(max(settle, 2)), name=f"quiet{i}") for i in range(nb)]
        retunes = [Signal(range(max_retunes + 1), name=f"retunes{i}") for i in range(nb)]

        # FIFO of block indices: queue[0] is the head, count the number of valid entries.
        queue, count = self.queue, self.count
        head = queue[0]

        ports = self.tuner_ports
        multi = len(ports) > 1
        owner = self.owner
        tuning_any = Signal()
        grant = Signal()
        push = Signal(nb)
        for i in range(nb):
            m.d.comb += self.tuning[i].eq(self.state[i] == BlockState.TUNING)
        m.d.comb += tuning_any.eq(self.tuning.any())
        if not multi:
            m.d.comb += grant.eq(~tuning_any & ~tuner.busy & (count != 0))
        else:
            pick, done_of, improved_of, codes_of = self._pick_tuner(m, grant)

        # Strobes are high for one cycle unless set again below.
        m.d.sync += [
            self.release.eq(0),
            self.fault.eq(0),
            self.load.eq(0),
        ]
        m.d.sync += [p.start.eq(0) for p in ports]

        for i in range(nb):
            state = self.state[i]
            settled = Signal(name=f"settled{i}")
            timeout = Signal(name=f"timeout{i}")
            m.d.comb += [
                settled.eq(self.tick[i] & ~self.out_of_band[i] & (quiet[i] == settle - 1)),
                timeout.eq(self.tick[i] & (timer[i] == t_o - 1)),
            ]
            with m.Switch(state):
                with m.Case(BlockState.IDLE):
                    with m.If(self.assign[i]):
                        m.d.sync += [
                            state.eq(BlockState.ACTIVE),
                            chan[i].eq(self.channel[i]),
                            timer[i].eq(0),
                            quiet[i].eq(0),
                            retunes[i].eq(0),
                        ]
                with m.Case(BlockState.ACTIVE):
                    with m.If(settled):
                        m.d.sync += [state.eq(BlockState.IDLE), self.release[i].eq(1)]
                    with m.Elif(timeout):
                        with m.If(retunes[i] == max_retunes):
                            m.d.sync += [
                                state.eq(BlockState.IDLE),
                                self.release[i].eq(1),
                                self.fault[i].eq(1),
                            ]
                        with m.Else():
                            m.d.sync += state.eq(BlockState.QUEUED)
                            m.d.comb += push[i].eq(1)
                    with m.Elif(self.tick[i]):
                        m.d.sync += [
                            timer[i].eq(timer[i] + 1),
                            quiet[i].eq(Mux(self.out_of_band[i], 0, quiet[i] + 1)),
                        ]
                with m.Case(BlockState.QUEUED):
                    with m.If(grant & (head == i)):
                        m.d.sync += [
                            state.eq(BlockState.TUNING),
                            retunes[i].eq(retunes[i] + 1),
                        ]
                        if multi:
                            m.d.sync += owner[i].eq(pick)
                with m.Case(BlockState.TUNING):
                    done_i = tuner.done if not multi else done_of[owner[i]]
                    improved_i = tuner.improved if not multi else improved_of[owner[i]]
                    with m.If(done_i):
                        m.d.sync += [
                            state.eq(BlockState.ACTIVE),
                            timer[i].eq(0),
                            quiet[i].eq(0),
                        ]
                        with m.If(improved_i):
                            m.d.sync += self.load[i].eq(1)
                            if multi:
                                m.d.sync += [self.load_kp[i].eq(codes_of[0][owner[i]]),
                                             self.load_ki[i].eq(codes_of[1][owner[i]]),
                                             self.load_kd[i].eq(codes_of[2][owner[i]])]

        # Tuner port: start with the head's channel and codes (on the picked tuner).
        for t, port in enumerate(ports):
            with m.If(grant if not multi else grant & (pick == t)):
                m.d.sync += [
                    port.start.eq(1),
                    port.block.eq(head),
                    port.channel.eq(Array(chan)[head]),
                    port.init_kp.eq(self.cur_kp[head]),
                    port.init_ki.eq(self.cur_ki[head]),
                    port.init_kd.eq(self.cur_kd[head]),
                ]
        if not multi:
            with m.If(tuner.done & tuning_any & tuner.improved):
                m.d.sync += [
                    self.load_kp.eq(tuner.kp),
                    self.load_ki.eq(tuner.ki),
                    self.load_kd.eq(tuner.kd),
                ]

        self._fifo(m, grant, push)
        return m

    def _fifo(self, m, grant, push):
        """FIFO: pop the head on grant (shift down), then append this cycle's timeouts in
        ascending block index behind the remaining entries."""
        nb, queue, count = self._pid_blocks, self.queue, self.count
        base = Signal(range(nb + 1))
        m.d.comb += base.eq(count - grant)
        with m.If(grant):
            for k in range(nb):
                m.d.sync += queue[k].eq(queue[k + 1] if k + 1 < nb else 0)
        queue_arr = Array(queue)
        for i in range(nb):
            pos = base
            for j in range(i):
                pos = pos + push[j]
            with m.If(push[i]):
                m.d.sync += queue_arr[pos].eq(i)
        total = base
        for i in range(nb):
            total = total + push[i]
        m.d.sync += count.eq(total)


class ControlBoxModel:
    """Cycle-exact pure-Python reference model of :class:`ControlBox`.

    Use: each cycle, :meth:`outputs` gives what the RTL shows in that cycle (outputs are
    registered, so they do not depend on the inputs of the same cycle); :meth:`step` applies the
    inputs of that cycle and advances one clock edge. The RTL's reset state is the constructor's
    state (and :meth:`reset`'s).

    Parameters
    ----------
    channels, pid_blocks, gain_bits, t_o, settle, max_retunes, tuners : int
        As :class:`ControlBox` (same defaults, same validation).

    Attributes
    ----------
    state : list of BlockState
        FSM state per block.
    chan, timer, quiet, retunes : list of int
        Per-block latched channel, ticks in ACTIVE, quiet count, tunings since assign.
    queue : list of int
        FIFO of QUEUED blocks, head first.
    release, fault, load, tuning : int
        M-bit vectors as on the RTL ports (``tuning`` is derived from ``state``).
    load_kp, load_ki, load_kd : int
        Registered load codes.
    tuner_start, tuner_channel, tuner_block, tuner_init_kp, tuner_init_ki, tuner_init_kd : int
        Registered tuner-port outputs.

    Raises
    ------
    TypeError, ValueError
        As :class:`ControlBox` (the messages name ``ControlBoxModel``).
    """

    #: Keys of :meth:`outputs`, in a fixed order.
    OUTPUTS = ("state", "release", "fault", "tuning", "load", "load_kp", "load_ki", "load_kd",
               "tuner_start", "tuner_channel", "tuner_block", "tuner_init_kp", "tuner_init_ki",
               "tuner_init_kd")

    def __init__(self, channels=3, pid_blocks=1, gain_bits=4, t_o=64, settle=8, max_retunes=3,
                 tuners=1):
        (self.channels, self.pid_blocks, self.gain_bits, self.t_o, self.settle,
         self.max_retunes) = _validate("ControlBoxModel", channels, pid_blocks, gain_bits, t_o,
                                       settle, max_retunes)
        self.tuners = _validate_tuners("ControlBoxModel", tuners, self.pid_blocks)
        self._chan_mask = (1 << (max(self.channels, 2) - 1).bit_length()) - 1
        self._code_mask = (1 << self.gain_bits) - 1
        self.reset()

    def reset(self):
        """Return to the reset state (all blocks IDLE, FIFO empty, all registers 0)."""
        nb, nt = self.pid_blocks, self.tuners
        self.state = [BlockState.IDLE] * nb
        self.chan = [0] * nb
        self.timer = [0] * nb
        self.quiet = [0] * nb
        self.retunes = [0] * nb
        self.owner = [0] * nb
        self.queue = []
        self.release = self.fault = self.load = 0
        if nt == 1:
            self.load_kp = self.load_ki = self.load_kd = 0
            self.tuner_start = self.tuner_channel = self.tuner_block = 0
            self.tuner_init_kp = self.tuner_init_ki = self.tuner_init_kd = 0
        else:
            self.load_kp, self.load_ki, self.load_kd = [0] * nb, [0] * nb, [0] * nb
            self.tuner_start = 0
            self.tuner_channel, self.tuner_block = [0] * nt, [0] * nt
            self.tuner_init_kp, self.tuner_init_ki, self.tuner_init_kd = \
                [0] * nt, [0] * nt, [0] * nt

    @property
    def tuning(self):
        return sum(1 << i for i, s in enumerate(self.state) if s is BlockState.TUNING)

    def outputs(self):
        """The outputs of the current cycle, as a dict keyed by :attr:`OUTPUTS`.

        ``state`` is a list of :class:`BlockState`; the 1-bit per-block outputs are M-bit ints
        (bit ``m`` = block ``m``); ``tuner_*`` are the ``tuner.*`` port members. With T > 1
        tuners ``tuner_start`` is a T-bit int (bit ``t`` = port ``t``), the other ``tuner_*``
        are lists of T values and ``load_k*`` lists of M (one per block).
        """
        def copy(v):
            return list(v) if isinstance(v, list) else v
        return {key: copy(getattr(self, key)) for key in self.OUTPUTS}

    def step(self, *, assign=0, channel=None, out_of_band=0, tick=0, cur_kp=None, cur_ki=None,
             cur_kd=None, busy=0, done=0, kp=0, ki=0, kd=0, improved=0):
        """Apply the inputs of the current cycle and advance one clock edge.

        Parameters
        ----------
        assign, out_of_band, tick : int
            M-bit vectors (bit ``m`` = block ``m``), as on the RTL ports.
        channel, cur_kp, cur_ki, cur_kd : sequence of int, optional
            Per-block values (default all 0).
        busy, done, kp, ki, kd, improved : int
            The tuner's side of the port. With T > 1 tuners: ``busy``, ``done`` and
            ``improved`` are T-bit ints (bit ``t`` = port ``t``) and ``kp``, ``ki``, ``kd``
            sequences of T codes.

        Returns
        -------
        dict
            :meth:`outputs` of the next cycle.
        """
        nb, nt = self.pid_blocks, self.tuners
        zeros = [0] * nb
        channel = zeros if channel is None else channel
        cur_kp = zeros if cur_kp is None else cur_kp
        cur_ki = zeros if cur_ki is None else cur_ki
        cur_kd = zeros if cur_kd is None else cur_kd
        cm = self._code_mask
        if nt == 1:
            kp, ki, kd = [kp], [ki], [kd]

        tuning_any = any(s is BlockState.TUNING for s in self.state)
        held = 0
        for i, s in enumerate(self.state):
            if s is BlockState.TUNING:
                held |= 1 << self.owner[i]
        free = [t for t in range(nt) if not (busy >> t) & 1 and not (held >> t) & 1]
        grant = bool(free) and bool(self.queue)
        pick = free[0] if free else 0
        head = self.queue[0] if self.queue else None

        release = fault = load = 0
        pushes = []
        loads = {}
        for i in range(nb):
            s = self.state[i]
            tk = (tick >> i) & 1
            oob = (out_of_band >> i) & 1
            if s is BlockState.IDLE:
                if (assign >> i) & 1:
                    self.state[i] = BlockState.ACTIVE
                    self.chan[i] = channel[i] & self._chan_mask
                    self.timer[i] = self.quiet[i] = self.retunes[i] = 0
            elif s is BlockState.ACTIVE:
                if tk:
                    if not oob and self.quiet[i] == self.settle - 1:
                        self.state[i] = BlockState.IDLE
                        release |= 1 << i
                    elif self.timer[i] == self.t_o - 1:
                        if self.retunes[i] == self.max_retunes:
                            self.state[i] = BlockState.IDLE
                            release |= 1 << i
                            fault |= 1 << i
                        else:
                            self.state[i] = BlockState.QUEUED
                            pushes.append(i)
                    else:
                        self.timer[i] += 1
                        self.quiet[i] = 0 if oob else self.quiet[i] + 1
            elif s is BlockState.QUEUED:
                if grant and head == i:
                    self.state[i] = BlockState.TUNING
                    self.retunes[i] += 1
                    self.owner[i] = pick
            else:  # TUNING
                t = self.owner[i]
                if (done >> t) & 1:
                    self.state[i] = BlockState.ACTIVE
                    self.timer[i] = self.quiet[i] = 0
                    if (improved >> t) & 1:
                        load |= 1 << i
                        loads[i] = t

        self.release, self.fault, self.load = release, fault, load
        if nt == 1:
            self.tuner_start = int(grant)
            if grant:
                self.tuner_block = head
                self.tuner_channel = self.chan[head]
                self.tuner_init_kp = cur_kp[head] & cm
                self.tuner_init_ki = cur_ki[head] & cm
                self.tuner_init_kd = cur_kd[head] & cm
            if (done & 1) and tuning_any and (improved & 1):
                self.load_kp, self.load_ki, self.load_kd = kp[0] & cm, ki[0] & cm, kd[0] & cm
        else:
            self.tuner_start = (1 << pick) if grant else 0
            if grant:
                self.tuner_block[pick] = head
                self.tuner_channel[pick] = self.chan[head]
                self.tuner_init_kp[pick] = cur_kp[head] & cm
                self.tuner_init_ki[pick] = cur_ki[head] & cm
                self.tuner_init_kd[pick] = cur_kd[head] & cm
            for i, t in loads.items():
                self.load_kp[i], self.load_ki[i], self.load_kd[i] = \
                    kp[t] & cm, ki[t] & cm, kd[t] & cm
        if grant:
            self.queue.pop(0)
        self.queue.extend(pushes)
        return self.outputs()
