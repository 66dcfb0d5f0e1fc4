"""Monitors: sample level signals once per cycle and emit a :class:`Transaction` per change.

A monitor reads ports through anything with ``get(name)`` and ``cycle`` (a
:class:`~tb.verif.backend.SimBackend`, or a :class:`~tb.verif.scoreboard.ModelPorts` view of a
reference model, so the scoreboard turns the model's outputs into transactions with the *same*
monitor code). The testbench calls :meth:`Monitor.sample` once per cycle, after the drivers have
set the inputs of that cycle (the cycle loop in :mod:`tb.verif.drivers` does this); port values
are read packed (element 0 in the low bits, as ``SimBackend`` documents).

Reset baselines. Every monitor starts from the design's documented reset values (allocator
blocks free, control-box states IDLE, block gain registers 0, no fault), so a value that
differs from reset already in cycle 0 is reported as a change in cycle 0. The per-channel gain
store has parameter-dependent reset codes: :class:`StoreMonitor` reports them once as ``init``
transactions in cycle 0 (which also shows across simulators that reset left the same codes).
"""

from hdl.control_box import BlockState

from tb.verif.backend import unpack
from tb.verif.transactions import Transaction, TransactionLog

__all__ = ["Monitor", "AllocatorMonitor", "ControlStateMonitor", "GainMonitor", "StoreMonitor",
           "TunerPortMonitor", "FaultMonitor", "StrobeMonitor", "onehot_index", "core_monitors"]


def onehot_index(value):
    """Index of the single set bit of ``value``; -1 if ``value`` is not one-hot (or 0)."""
    if value and not value & (value - 1):
        return value.bit_length() - 1
    return -1


class Monitor:
    """Base class: holds the port reader and the log, and stamps transactions with the cycle.

    Parameters
    ----------
    be : SimBackend-like
        Port reader with ``get(name)`` and ``cycle``.
    log : TransactionLog or list, optional
        Where transactions go (``emit`` if it has one, else ``append``). Default: a new
        :class:`TransactionLog`, available as :attr:`log`.
    source : str, optional
        Overrides the class's default :attr:`source` name.
    """

    #: Name put into :attr:`Transaction.source`.
    source = "monitor"

    def __init__(self, be, log=None, source=None):
        self.be = be
        self.log = TransactionLog() if log is None else log
        if source is not None:
            self.source = source
        self._emit_to = getattr(self.log, "emit", self.log.append)

    def emit(self, kind, **fields):
        t = Transaction(self.be.cycle, self.source, kind, fields)
        self._emit_to(t)
        return t

    def sample(self):
        """Read the ports of the current cycle; emit transactions for what changed."""
        raise NotImplementedError


class AllocatorMonitor(Monitor):
    """Grants and releases of the allocator, from the per-block one-hot ``select`` lines.

    Emits ``grant(block, channel, select)`` when block ``m``'s select word becomes non-zero and
    ``release(block, channel)`` when it returns to zero; a direct change from one non-zero word
    to another (no idle cycle between two channels) is emitted as a release followed by a grant
    in the same cycle, which :class:`~tb.verif.scoreboard.ExclusivityChecker` rejects as a
    break-before-make violation. ``channel`` is -1 for a select word that is not one-hot; the
    raw word is kept in ``select`` so the checker can say what it saw.
    """

    source = "alloc"

    def __init__(self, be, channels, pid_blocks, log=None, port="select", source=None):
        super().__init__(be, log, source)
        self.channels, self.pid_blocks, self.port = channels, pid_blocks, port
        self.prev = [0] * pid_blocks

    def sample(self):
        words = unpack(self.be.get(self.port), self.channels, self.pid_blocks)
        for m, (old, new) in enumerate(zip(self.prev, words)):
            if old == new:
                continue
            if old:
                self.emit("release", block=m, channel=onehot_index(old))
            if new:
                self.emit("grant", block=m, channel=onehot_index(new), select=new)
        self.prev = words


class ControlStateMonitor(Monitor):
    """Control-box FSM state per block: ``state(block, state, prev)`` with state names."""

    source = "ctrl"

    def __init__(self, be, pid_blocks, log=None, port="state", source=None):
        super().__init__(be, log, source)
        self.pid_blocks, self.port = pid_blocks, port
        self.prev = [BlockState.IDLE.value] * pid_blocks

    def sample(self):
        codes = unpack(self.be.get(self.port), 2, self.pid_blocks)
        for m, (old, new) in enumerate(zip(self.prev, codes)):
            if old != new:
                self.emit("state", block=m, state=BlockState(new).name,
                          prev=BlockState(old).name)
        self.prev = codes


class _TripleMonitor(Monitor):
    """Per-element (kp, ki, kd) code triples from three packed ports."""

    def __init__(self, be, count, gain_bits, ports, log=None, source=None):
        super().__init__(be, log, source)
        self.count, self.gain_bits, self.ports = count, gain_bits, tuple(ports)

    def _read(self):
        cols = [unpack(self.be.get(p), self.gain_bits, self.count) for p in self.ports]
        return [tuple(c[i] for c in cols) for i in range(self.count)]


class GainMonitor(_TripleMonitor):
    """Codes on each block's R/C bank switches: ``load(block, kp, ki, kd)`` when they change.

    Baseline: all zero, the :class:`~hdl.gain_registers.GainRegisters` reset (every bank
    switch open).
    """

    source = "gains"

    def __init__(self, be, pid_blocks, gain_bits, log=None, ports=("kp", "ki", "kd"),
                 source=None):
        super().__init__(be, pid_blocks, gain_bits, ports, log, source)
        self.prev = [(0, 0, 0)] * pid_blocks

    def sample(self):
        now = self._read()
        for m, (old, new) in enumerate(zip(self.prev, now)):
            if old != new:
                self.emit("load", block=m, kp=new[0], ki=new[1], kd=new[2])
        self.prev = now


class StoreMonitor(_TripleMonitor):
    """The per-channel gain store: ``init(channel, ...)`` once in the first sample, then
    ``write(channel, kp, ki, kd)`` on every change."""

    source = "store"

    def __init__(self, be, channels, gain_bits, log=None,
                 ports=("store_kp", "store_ki", "store_kd"), source=None):
        super().__init__(be, channels, gain_bits, ports, log, source)
        self.prev = None

    def sample(self):
        now = self._read()
        if self.prev is None:
            for i, g in enumerate(now):
                self.emit("init", channel=i, kp=g[0], ki=g[1], kd=g[2])
        else:
            for i, (old, new) in enumerate(zip(self.prev, now)):
                if old != new:
                    self.emit("write", channel=i, kp=new[0], ki=new[1], kd=new[2])
        self.prev = now


class TunerPortMonitor(Monitor):
    """The control box <-> tuner port (``hdl/signatures.py``).

    ``start(channel, block, init)`` in the cycle ``start`` is high (``init`` = [kp, ki, kd]),
    ``result(kp, ki, kd, improved)`` in the cycle ``done`` is high. ``done`` and the result
    codes are inputs of the core: the monitor reads the values the tuner drives in this cycle,
    so it must sample after the drivers (the cycle loop's order).
    """

    source = "tuner"

    def __init__(self, be, log=None, prefix="tuner__", source=None):
        super().__init__(be, log, source)
        self.p = prefix

    def sample(self):
        get, p = self.be.get, self.p
        if get(p + "start"):
            self.emit("start", channel=get(p + "channel"), block=get(p + "block"),
                      init=[get(p + "init_kp"), get(p + "init_ki"), get(p + "init_kd")])
        if get(p + "done"):
            self.emit("result", kp=get(p + "kp"), ki=get(p + "ki"), kd=get(p + "kd"),
                      improved=get(p + "improved"))


class FaultMonitor(Monitor):
    """Per-channel fault flags: ``fault(channel)`` when set, ``clear(channel)`` when cleared."""

    source = "fault"

    def __init__(self, be, channels, log=None, port="faulted", source=None):
        super().__init__(be, log, source)
        self.channels, self.port = channels, port
        self.prev = 0

    def sample(self):
        now = self.be.get(self.port)
        changed = now ^ self.prev
        for i in range(self.channels):
            if (changed >> i) & 1:
                self.emit("fault" if (now >> i) & 1 else "clear", channel=i)
        self.prev = now


class StrobeMonitor(Monitor):
    """One transaction per set bit of a strobe vector (``release``, ``fault``, ``load``...).

    Parameters
    ----------
    port : str
        The strobe vector, bit ``m`` for element ``m``.
    width : int
        Number of strobe bits.
    kind : str
        Transaction kind; the element index goes into ``index_name`` (default ``block``).
    extra : dict, optional
        ``{field: port}``: more ports to read into the transaction when a strobe fires.
    """

    def __init__(self, be, port, width, kind, log=None, source="strobe", index_name="block",
                 extra=None):
        super().__init__(be, log, source)
        self.port, self.width, self.kind = port, width, kind
        self.index_name, self.extra = index_name, dict(extra or {})

    def sample(self):
        v = self.be.get(self.port)
        if not v:
            return
        more = {k: self.be.get(p) for k, p in self.extra.items()}
        for m in range(self.width):
            if (v >> m) & 1:
                self.emit(self.kind, **{self.index_name: m}, **more)


def core_monitors(be, channels, pid_blocks, gain_bits, log=None, tuner_prefix="tuner__",
                  tuners=1):
    """The standard monitor set of :class:`~hdl.core.SwarmPidCore` (``tuner="external"``),
    all emitting into one log, in a fixed order (so streams from different backends line up).
    With ``tuners`` > 1 one tuner-port monitor per port (``tuner__<t>__``, source
    ``tuner<t>``).
    """
    log = TransactionLog() if log is None else log
    ports = ([TunerPortMonitor(be, log, prefix=tuner_prefix)] if tuners == 1 else
             [TunerPortMonitor(be, log, prefix=f"{tuner_prefix}{t}__", source=f"tuner{t}")
              for t in range(tuners)])
    return [
        AllocatorMonitor(be, channels, pid_blocks, log),
        ControlStateMonitor(be, pid_blocks, log),
        GainMonitor(be, pid_blocks, gain_bits, log),
        StoreMonitor(be, channels, gain_bits, log),
        *ports,
        FaultMonitor(be, channels, log),
    ]
