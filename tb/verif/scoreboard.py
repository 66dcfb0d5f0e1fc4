"""Scoreboards and invariant checkers.

:class:`LockstepScoreboard` steps a block's bit-exact reference model (``hdl/*Model``) once per
cycle with the inputs the design under test saw in that cycle, runs the *same* monitors over the
model's outputs (through :class:`ModelPorts`) and requires the same transactions, then compares
every output port as well. A difference raises :class:`ScoreboardError` in the cycle it happens,
naming the first differing transaction (or port).

The invariant checkers are model-independent: they follow a transaction stream (live, as
:class:`~tb.verif.transactions.TransactionLog` subscribers, or afterwards with :func:`check_stream`)
and raise :class:`~tb.verif.invariants.InvariantError` when the stream breaks a property the
design documents:

* :class:`ExclusivityChecker`: a block serves at most one channel, a channel is on at most one
  block, select words are one-hot, a block is idle for at least one cycle between two channels
  (break-before-make, ``hdl/allocator.py``);
* :class:`StateChecker`: control-box states only move along the documented edges
  (``hdl/control_box.py``) and at most one block is TUNING (one tuner);
* :class:`FairnessChecker` (per cycle, on ports): no channel waits longer than
  :func:`hdl.allocator.waiting_bound`.
"""

from hdl.allocator import AllocatorModel, waiting_bound
from hdl.control_box import BlockState, ControlBoxModel
from hdl.core import PLAIN_CORE, SwarmPidCoreModel

from tb.verif.backend import unpack
from tb.verif.drivers import pack
from tb.verif.invariants import InvariantError
from tb.verif.transactions import TransactionLog

__all__ = ["ScoreboardError", "ModelPorts", "ModelAdapter",
           "AllocatorAdapter", "ControlBoxAdapter", "CoreAdapter", "LockstepScoreboard",
           "ExclusivityChecker", "StateChecker", "FairnessChecker", "check_stream",
           "chan_bits"]


class ScoreboardError(AssertionError):
    """The design under test and its reference model disagree."""


def chan_bits(channels):
    """Width of a channel index port, ``range(max(N, 2))`` as in the RTL."""
    return (max(channels, 2) - 1).bit_length()


class ModelPorts:
    """Read-only port view of a reference model for the monitors: ``get(name)`` and ``cycle``.

    :class:`LockstepScoreboard` fills :attr:`values` with the model's outputs of the current
    cycle (packed, under the Verilog port names) and the inputs the design saw.
    """

    def __init__(self):
        self.values = {}
        self.cycle = 0

    def get(self, name):
        try:
            return self.values[name]
        except KeyError:
            raise KeyError(f"the reference model has no port {name!r}") from None


class ModelAdapter:
    """A reference model behind the port names of its RTL block.

    Subclasses set :attr:`inputs` (the input ports the model steps with) and implement
    :meth:`outputs` (packed output port values of the current cycle) and :meth:`step`.
    """

    inputs = ()

    def outputs(self):
        raise NotImplementedError

    def step(self, inputs):
        """Apply the inputs of the current cycle (``{port: int}``) and advance one clock."""
        raise NotImplementedError


class AllocatorAdapter(ModelAdapter):
    """:class:`~hdl.allocator.AllocatorModel` as the :class:`~hdl.allocator.Allocator`'s ports."""

    inputs = ("request", "release")

    def __init__(self, channels, pid_blocks, model=None):
        self.n, self.m = channels, pid_blocks
        self.model = model or AllocatorModel(channels, pid_blocks)

    def outputs(self):
        o = self.model.outputs()
        return {"select": pack(o["select"], self.n), "busy": o["busy"], "assign": o["assign"],
                "channel": pack(o["channel"], chan_bits(self.n))}

    def step(self, inputs):
        self.model.step(inputs["request"], inputs["release"])


_TUNER_OUT = ("start", "channel", "block", "init_kp", "init_ki", "init_kd")
_TUNER_IN = ("busy", "done", "kp", "ki", "kd", "improved")


class ControlBoxAdapter(ModelAdapter):
    """:class:`~hdl.control_box.ControlBoxModel` as the :class:`~hdl.control_box.ControlBox`'s
    ports."""

    inputs = ("assign", "channel", "out_of_band", "tick", "cur_kp", "cur_ki", "cur_kd") + tuple(
        "tuner__" + k for k in _TUNER_IN)

    def __init__(self, channels=3, pid_blocks=1, gain_bits=4, t_o=64, settle=8, max_retunes=3,
                 model=None):
        self.n, self.m, self.b = channels, pid_blocks, gain_bits
        self.model = model or ControlBoxModel(channels, pid_blocks, gain_bits, t_o, settle,
                                              max_retunes)

    def outputs(self):
        o = self.model.outputs()
        out = {"state": pack([s.value for s in o["state"]], 2)}
        for k in ("release", "fault", "tuning", "load", "load_kp", "load_ki", "load_kd"):
            out[k] = o[k]
        for k in _TUNER_OUT:
            out["tuner__" + k] = o["tuner_" + k]
        return out

    def step(self, inputs):
        m, b = self.m, self.b
        self.model.step(
            assign=inputs["assign"], channel=unpack(inputs["channel"], chan_bits(self.n), m),
            out_of_band=inputs["out_of_band"], tick=inputs["tick"],
            cur_kp=unpack(inputs["cur_kp"], b, m), cur_ki=unpack(inputs["cur_ki"], b, m),
            cur_kd=unpack(inputs["cur_kd"], b, m),
            **{k: inputs["tuner__" + k] for k in _TUNER_IN})


def tuner_prefixes(tuners):
    """Port-name prefixes of the core's tuner ports: ``["tuner__"]`` for one tuner,
    ``["tuner__0__", ...]`` for T > 1 (the flattened array member)."""
    return ["tuner__"] if tuners == 1 else [f"tuner__{t}__" for t in range(tuners)]


class CoreAdapter(ModelAdapter):
    """:class:`~hdl.core.SwarmPidCoreModel` as the ports of :class:`~hdl.core.SwarmPidCore`
    with ``tuner="external"``, the plain core (:data:`~hdl.core.PLAIN_CORE`) as the
    testbenches build it (``tuners`` > 1: one set of tuner ports per tuner)."""

    inputs = ("out_of_band",) + tuple("tuner__" + k for k in _TUNER_IN)

    def __init__(self, channels=3, pid_blocks=1, gain_bits=4, t_o=64, settle=8, max_retunes=3,
                 sample_div=1, initial_gains=None, fault_retry=0, tuners=1, model=None):
        self.n, self.m, self.b, self.t = channels, pid_blocks, gain_bits, tuners
        self.model = model or SwarmPidCoreModel(channels, pid_blocks, gain_bits, t_o, settle,
                                                max_retunes, sample_div, initial_gains,
                                                fault_retry=fault_retry, tuners=tuners,
                                                **PLAIN_CORE)
        self.prefixes = tuner_prefixes(tuners)
        if tuners > 1:
            self.inputs = ("out_of_band",) + tuple(p + k for p in self.prefixes
                                                   for k in _TUNER_IN)

    def outputs(self):
        o = self.model.outputs()
        n, b = self.n, self.b
        out = {"select": pack(o["select"], n), "busy": o["busy"],
               "kp": pack(o["kp"], b), "ki": pack(o["ki"], b), "kd": pack(o["kd"], b),
               "state": pack([s.value for s in o["state"]], 2), "tuning": o["tuning"],
               "tick": o["tick"], "faulted": o["faulted"],
               "store_kp": pack(o["store_kp"], b), "store_ki": pack(o["store_ki"], b),
               "store_kd": pack(o["store_kd"], b)}
        if self.t == 1:
            for k in _TUNER_OUT:
                out["tuner__" + k] = o["tuner_" + k]
            return out
        for t, p in enumerate(self.prefixes):
            out[p + "start"] = (o["tuner_start"] >> t) & 1
            for k in _TUNER_OUT[1:]:
                out[p + k] = o["tuner_" + k][t]
        return out

    def step(self, inputs):
        if self.t == 1:
            self.model.step(inputs["out_of_band"],
                            **{k: inputs["tuner__" + k] for k in _TUNER_IN})
            return
        ps = self.prefixes
        bits = {k: sum(inputs[p + k] << t for t, p in enumerate(ps))
                for k in ("busy", "done", "improved")}
        codes = {k: [inputs[p + k] for p in ps] for k in ("kp", "ki", "kd")}
        self.model.step(inputs["out_of_band"], **bits, **codes)


class LockstepScoreboard:
    """Checks a design against its reference model, cycle by cycle, at transaction level.

    Use as a :class:`~tb.verif.drivers.CycleLoop` checker (it must see every cycle). Each call:

    1. puts the model's outputs of this cycle and the design's inputs into a
       :class:`ModelPorts` view and samples the mirror monitors (built by ``monitors`` over that
       view), giving the expected transactions of this cycle;
    2. requires that the design's monitors emitted exactly those (same order) into ``log``;
    3. compares every output port the adapter models (catches what no monitor looks at);
    4. steps the model with the inputs of this cycle.

    Parameters
    ----------
    be : SimBackend
    adapter : ModelAdapter
    monitors : callable
        ``monitors(view, log) -> list of Monitor``: the same factory the testbench used for the
        design's monitors.
    log : TransactionLog
        The design's transaction log.
    compare_ports : bool
        Step 3 (default True).

    Attributes
    ----------
    expected : list of Transaction
        The model's transaction stream so far.
    """

    def __init__(self, be, adapter, monitors, log, compare_ports=True):
        self.be, self.adapter, self.log = be, adapter, log
        self.view = ModelPorts()
        self.expected = TransactionLog()
        self.mirror = monitors(self.view, self.expected)
        self.sources = {m.source for m in self.mirror}
        self.compare_ports = compare_ports
        self._seen = 0
        self._cycle = None

    def __call__(self):
        be = self.be
        c = be.cycle
        if self._cycle is not None and c != self._cycle + 1:
            raise ScoreboardError(f"cycle {c}: the lock-step scoreboard must see every cycle "
                                  f"(last saw {self._cycle}); use a per-cycle loop")
        self._cycle = c
        inputs = {p: be.get(p) for p in self.adapter.inputs}
        expected_out = self.adapter.outputs()
        self.view.values = {**expected_out, **inputs}
        self.view.cycle = c
        first = len(self.expected)
        for m in self.mirror:
            m.sample()
        want = self.expected[first:]
        got = [t for t in self.log[self._seen:] if t.source in self.sources]
        self._seen = len(self.log)
        if got != want:
            k = next((i for i, (a, b) in enumerate(zip(want, got)) if a != b),
                     min(len(want), len(got)))
            w = want[k] if k < len(want) else "<nothing>"
            g = got[k] if k < len(got) else "<nothing>"
            raise ScoreboardError(f"cycle {c}: design and reference model differ at "
                                  f"transaction {k} of this cycle:\n  model : {w}\n  design: {g}")
        if self.compare_ports:
            bad = [(p, be.get(p), v) for p, v in expected_out.items() if be.get(p) != v]
            if bad:
                lines = ", ".join(f"{p}={g:#x} (model {w:#x})" for p, g, w in bad)
                raise ScoreboardError(f"cycle {c}: ports differ from the reference model: "
                                      f"{lines}")
        self.adapter.step(inputs)


class ExclusivityChecker:
    """Allocator exclusivity from the ``alloc`` transactions (see module docstring).

    Attributes
    ----------
    holder : dict
        Channel -> block, for the channels on a block now.
    """

    def __init__(self, pid_blocks, source="alloc"):
        self.source = source
        self.serving = [None] * pid_blocks
        self.holder = {}
        self.released_at = {}

    def __call__(self, t):
        if t.source != self.source:
            return
        b, ch = t.get("block"), t.get("channel")
        if t.kind == "grant":
            if ch is None or ch < 0:
                raise InvariantError(f"{t}: select word {t.get('select')!r} of block {b} is "
                                     f"not one-hot")
            if self.serving[b] is not None:
                raise InvariantError(f"{t}: block {b} already serves channel "
                                     f"{self.serving[b]}")
            if ch in self.holder:
                raise InvariantError(f"{t}: channel {ch} is already on block "
                                     f"{self.holder[ch]}")
            if self.released_at.get(b) == t.cycle:
                raise InvariantError(f"{t}: block {b} switched channels without an idle cycle "
                                     f"(break-before-make)")
            self.serving[b] = ch
            self.holder[ch] = b
        elif t.kind == "release":
            if self.serving[b] is None or self.serving[b] != ch:
                raise InvariantError(f"{t}: block {b} released channel {ch} but served "
                                     f"{self.serving[b]}")
            self.serving[b] = None
            del self.holder[ch]
            self.released_at[b] = t.cycle


class StateChecker:
    """Control-box state changes follow the documented edges; at most ``tuners`` blocks
    TUNING (one per tuner)."""

    EDGES = {("IDLE", "ACTIVE"), ("ACTIVE", "IDLE"), ("ACTIVE", "QUEUED"),
             ("QUEUED", "TUNING"), ("TUNING", "ACTIVE")}

    def __init__(self, pid_blocks, source="ctrl", tuners=1):
        self.source, self.tuners = source, tuners
        self.state = ["IDLE"] * pid_blocks

    def __call__(self, t):
        if t.source != self.source or t.kind != "state":
            return
        b, new, old = t.get("block"), t.get("state"), t.get("prev")
        if old != self.state[b]:
            raise InvariantError(f"{t}: block {b} was {self.state[b]}, the transaction says "
                                 f"{old}")
        if (old, new) not in self.EDGES:
            raise InvariantError(f"{t}: {old} -> {new} is not a control-box transition")
        self.state[b] = new
        if self.state.count(BlockState.TUNING.name) > self.tuners:
            raise InvariantError(f"{t}: more than {self.tuners} block(s) TUNING "
                                 f"({self.tuners} tuner(s))")


class FairnessChecker:
    """No channel waits longer than :func:`~hdl.allocator.waiting_bound` (per cycle, ports).

    A channel waits in a cycle when its ``request`` is high and it is on no block; a channel
    that starts waiting in cycle ``t0`` and keeps waiting must be on a block by ``t0 + D``.
    The bound holds when every block is released within ``hold`` cycles of its assign, which
    the testbench's release driver guarantees.
    """

    def __init__(self, be, channels, pid_blocks, hold, request="request", select="select"):
        self.be, self.n, self.m = be, channels, pid_blocks
        self.bound = waiting_bound(channels, pid_blocks, hold)
        self.request, self.select = request, select
        self.since = [None] * channels
        self.longest = 0

    def __call__(self):
        c = self.be.cycle
        occupied = 0
        for w in unpack(self.be.get(self.select), self.n, self.m):
            occupied |= w
        waiting = self.be.get(self.request) & ~occupied
        for ch in range(self.n):
            if (occupied >> ch) & 1 and self.since[ch] is not None:
                wait = c - self.since[ch]
                if wait > self.bound:
                    raise InvariantError(f"cycle {c}: channel {ch} waited {wait} cycles "
                                         f"(since cycle {self.since[ch]}), longer than the "
                                         f"bound {self.bound}")
                self.longest = max(self.longest, wait)
                self.since[ch] = None
            if (waiting >> ch) & 1:
                if self.since[ch] is None:
                    self.since[ch] = c
                elif c - self.since[ch] > self.bound:
                    raise InvariantError(f"cycle {c}: channel {ch} has waited since cycle "
                                         f"{self.since[ch]}, longer than the bound "
                                         f"{self.bound}")
            elif not (occupied >> ch) & 1:
                self.since[ch] = None        # gave up waiting: the bound restarts


def check_stream(transactions, pid_blocks, tuners=1):
    """Run the transaction-level invariant checkers over a recorded stream; raise
    :class:`InvariantError` at the first violation."""
    checkers = [ExclusivityChecker(pid_blocks), StateChecker(pid_blocks, tuners=tuners)]
    for t in transactions:
        for chk in checkers:
            chk(t)
