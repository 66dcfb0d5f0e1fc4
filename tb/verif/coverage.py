"""Functional coverage of the core: the bins, and a collector fed by the random-stimulus runs.

:data:`BINS` is the one list of what the verification must have seen, by group:

* ``ctrl``: every control-box state, every documented transition (:class:`~hdl.control_box.
  ControlBox`), the tuner FIFO holding two blocks, retunes, reset in each busy state;
* ``alloc``: allocator contention: more requests than free blocks, simultaneous requests and
  grants, a release while others wait, the round-robin pointer wrapping, every block busy;
* ``fault``: the fault policy's paths (raise, clear on a quiet tick, clear by ``fault_retry``, a
  masked request, a second fault of a channel, reset of a flagged channel);
* ``tuner``: results on the tuner port (improved or not, or a ``done`` the chip must ignore),
  and the PSO tuner's options that end or shorten a tune: a skipped particle (``skip_unmoved``), a memo hit (``memo_bits``), the budget
  stop (``eval_budget``), the stall stop (``stall_iterations``), the local phase, a full run.

:class:`CoreCoverage` counts the hits. It is fed exactly what :class:`~tb.verif.invariants.
CoreMonitor` is fed, once per cycle (:meth:`CoreCoverage.observe`: the core's outputs in
:meth:`~hdl.core.SwarmPidCoreModel.outputs` form, the comparator mask the logic sees, the
reset flag, the external tuner's port inputs), plus every finished PSO tune's
:class:`~hdl.pso_tuner.PsoResult` (:meth:`CoreCoverage.tune`; the drivers check each one
against the RTL). The drivers of :mod:`tb.verif.core_runs` take it as ``coverage=``; the
campaign of :mod:`tb.verif.coverage_campaign` runs them. :meth:`CoreCoverage.report` gives
hit/total and the bins never hit; collectors of several runs add up with :meth:`~CoreCoverage.
merge`.
"""

from collections import Counter
from dataclasses import dataclass

from hdl.control_box import BlockState

__all__ = ["Bin", "BINS", "CoreCoverage", "CoverageReport"]

_IDLE, _ACTIVE, _QUEUED, _TUNING = (BlockState.IDLE, BlockState.ACTIVE, BlockState.QUEUED,
                                    BlockState.TUNING)


@dataclass(frozen=True)
class Bin:
    """A functional coverage bin: ``group.name`` and what hitting it means."""

    group: str
    name: str
    description: str

    @property
    def key(self):
        return f"{self.group}.{self.name}"


def _bins(group, *items):
    return [Bin(group, name, text) for name, text in items]


#: Every bin, in report order.
BINS = (
    _bins("ctrl",
          *[(f"state_{s.name}", f"a block in {s.name}") for s in BlockState],
          ("IDLE_to_ACTIVE", "assign: a block starts serving a channel"),
          ("ACTIVE_to_IDLE_settled", "tier 1: released after settle quiet ticks, no fault"),
          ("ACTIVE_to_IDLE_fault", "fault release after max_retunes tunings"),
          ("ACTIVE_to_QUEUED", "t_o expired: the block queues for the tuner"),
          ("QUEUED_to_TUNING", "the tuner granted to the FIFO head"),
          ("TUNING_to_ACTIVE_load", "done with improved: new codes installed"),
          ("TUNING_to_ACTIVE_keep", "done without improved: the old codes stay"),
          ("retune", "a second tuning within one assignment"),
          ("fifo_two_queued", "two blocks QUEUED at once (FIFO depth 2)"),
          ("fifo_wait", "a block QUEUED while another is TUNING"),
          ("fifo_push_pop", "a block enters QUEUED in the cycle another enters TUNING"),
          ("reset_ACTIVE", "reset while a block is ACTIVE"),
          ("reset_QUEUED", "reset while a block is QUEUED"),
          ("reset_TUNING", "reset while a block is TUNING")) +
    _bins("alloc",
          ("oversubscribed", "more requesting channels than free blocks"),
          ("simultaneous_requests", "two channels start requesting in the same cycle"),
          ("simultaneous_grants", "two blocks granted in the same cycle"),
          ("release_while_waiting", "a block released while another channel waits"),
          ("regrant_after_release", "a released block granted to a waiting channel at once "
                                    "(one free cycle, break-before-make)"),
          ("rr_wrap", "a grant to a lower channel than the previous grant (pointer wraps)"),
          ("all_busy", "every block busy"),
          ("request_withdrawn", "a waiting channel's comparator goes quiet before service")) +
    _bins("fault",
          ("raised", "a channel flagged faulty"),
          ("cleared_quiet", "a flag cleared on a quiet tick of its channel"),
          ("cleared_retry", "a flag cleared by fault_retry ticks, comparator still out of band"),
          ("masked_request", "a flagged channel out of band (its request masked)"),
          ("raised_again", "a channel flagged a second time after its flag cleared"),
          ("reset_faulted", "reset while a channel is flagged")) +
    _bins("tuner",
          ("result_improved", "a tune ends with improved"),
          ("result_not_improved", "a tune ends without improvement"),
          ("done_ignored", "an off-chip tuner's done with no block TUNING (a tune the chip "
                           "forgot in a reset) is ignored"),
          ("pso_skip", "PSO: a particle that did not move is skipped (skip_unmoved)"),
          ("pso_memo_hit", "PSO: a candidate answered by the fitness memo"),
          ("pso_budget_stop", "PSO: eval_budget ends the tune"),
          ("pso_stall_stop", "PSO: stall_iterations end the swarm phase"),
          ("pso_local_phase", "PSO: the local phase runs"),
          ("pso_full_run", "PSO: every iteration runs (no early stop)"))
)


@dataclass
class CoverageReport:
    """Hit counts per bin (:meth:`CoreCoverage.report`)."""

    counts: dict       # bin key -> hits, every bin of BINS

    @property
    def hit(self):
        return sum(1 for v in self.counts.values() if v)

    @property
    def total(self):
        return len(self.counts)

    @property
    def unhit(self):
        """Keys of the bins never hit, in :data:`BINS` order."""
        return [k for k, v in self.counts.items() if not v]

    @property
    def percent(self):
        return 100.0 * self.hit / self.total

    def __str__(self):
        text = f"functional bins hit: {self.hit}/{self.total} ({self.percent:.1f} %)"
        return text + (f"; unhit: {', '.join(self.unhit)}" if self.unhit else "")


class CoreCoverage:
    """Counts the hits of :data:`BINS` over runs of a core (see the module docstring).

    One collector may follow several runs one after the other (:meth:`start` between them; a
    reset in a run restarts the history too), or one collector per run and :meth:`merge`.
    """

    def __init__(self):
        self.counts = Counter()
        self.start()

    def start(self):
        """Forget the previous cycle (the next :meth:`observe` begins a new run)."""
        self.cycle = 0
        self.prev = None
        self.prev_oob = 0
        self.prev_request = 0
        self.prev_improved = 0
        self.last_grant = None
        self.released_at = {}         # block -> cycle in which its select fell to 0
        self.tunings = {}             # block -> TUNING entries in its current assignment
        self.ever_faulted = 0         # channels whose flag rose before (since the reset)

    def hit(self, key, n=1):
        """Count ``n`` hits of bin ``key`` (``group.name``)."""
        if key not in _KEYS:
            raise KeyError(f"no coverage bin {key!r}")
        self.counts[key] += n

    def merge(self, other):
        """Add another collector's hits to this one's; returns self."""
        self.counts.update(other.counts)
        return self

    def report(self):
        """:class:`CoverageReport` over every bin of :data:`BINS`."""
        return CoverageReport({k: self.counts.get(k, 0) for k in _KEYS})

    # -- per cycle -------------------------------------------------------------------------

    def observe(self, outs, out_of_band, reset=False, tuner_inputs=None):
        """One cycle of a core (the arguments of :meth:`CoreMonitor.observe
        <tb.verif.invariants.CoreMonitor.observe>`).

        Parameters
        ----------
        outs : dict
            The core's outputs (``select``, ``state``, ``faulted``, ``tick``, the store, and
            ``improved`` with the on-chip tuner).
        out_of_band : int
            The comparator mask the core's logic sees in this cycle.
        reset : bool
            Reset is asserted in this cycle.
        tuner_inputs : dict, optional
            External tuner: the port inputs (``done``, ``improved``) of this cycle.
        """
        state, faulted = outs["state"], outs["faulted"]
        for s in set(state):
            self.hit(f"ctrl.state_{s.name}")
        served = _mask(outs["select"])
        request = out_of_band & ~served & ~faulted
        free = sum(1 for sel in outs["select"] if not sel)
        if bin(request).count("1") > free:
            self.hit("alloc.oversubscribed")
        if free == 0:
            self.hit("alloc.all_busy")
        if faulted & out_of_band:
            self.hit("fault.masked_request")
        queued = sum(1 for s in state if s is _QUEUED)
        if queued >= 2:
            self.hit("ctrl.fifo_two_queued")
        if queued and _TUNING in state:
            self.hit("ctrl.fifo_wait")
        if tuner_inputs is not None and tuner_inputs.get("done"):
            if _TUNING not in state:
                self.hit("tuner.done_ignored")
            else:
                self.hit("tuner.result_improved" if tuner_inputs.get("improved")
                         else "tuner.result_not_improved")
        if self.prev is not None:
            self._transitions(self.prev["state"], state)
            self._allocation(self.prev, outs, request, out_of_band)
            self._faults(self.prev, faulted)
        # the result of a tune ending in this cycle decides the load of the next transition
        self.prev_improved = (tuner_inputs or outs).get("improved", 0)
        self.prev, self.prev_oob, self.prev_request = outs, out_of_band, request
        self.cycle += 1
        if reset:
            for s in set(state) - {_IDLE}:
                self.hit(f"ctrl.reset_{s.name}")
            if faulted:
                self.hit("fault.reset_faulted")
            self.start()            # the chip starts afresh; the hits stay

    def _transitions(self, p_state, state):
        """Control-box edges of each block between the previous cycle and this one."""
        entered = Counter()
        for j, (a, b) in enumerate(zip(p_state, state)):
            if a is b:
                continue
            entered[b] += 1
            if a is _IDLE and b is _ACTIVE:
                self.hit("ctrl.IDLE_to_ACTIVE")
                self.tunings[j] = 0
            elif a is _ACTIVE and b is _QUEUED:
                self.hit("ctrl.ACTIVE_to_QUEUED")
            elif a is _QUEUED and b is _TUNING:
                self.hit("ctrl.QUEUED_to_TUNING")
                self.tunings[j] = self.tunings.get(j, 0) + 1
                if self.tunings[j] >= 2:
                    self.hit("ctrl.retune")
            elif a is _TUNING and b is _ACTIVE:
                # done was in the previous cycle, with the result's improved flag
                self.hit("ctrl.TUNING_to_ACTIVE_load" if self.prev_improved
                         else "ctrl.TUNING_to_ACTIVE_keep")
            # ACTIVE -> IDLE: settled or fault, told by the fault flag (_allocation)
        if entered[_QUEUED] and entered[_TUNING]:
            self.hit("ctrl.fifo_push_pop")

    def _allocation(self, prev, outs, request, out_of_band):
        """Grants, releases and requests between the previous cycle and this one."""
        p_sel, sel = prev["select"], outs["select"]
        if bin(request & ~self.prev_request).count("1") >= 2:
            self.hit("alloc.simultaneous_requests")
        if self.prev_request & ~out_of_band & ~_mask(sel):
            self.hit("alloc.request_withdrawn")
        grants = [j for j in range(len(sel)) if sel[j] and not p_sel[j]]
        releases = [j for j in range(len(sel)) if p_sel[j] and not sel[j]]
        if len(grants) >= 2:
            self.hit("alloc.simultaneous_grants")
        newly = outs["faulted"] & ~prev["faulted"]
        for j in releases:
            self.released_at[j] = self.cycle
            if request & ~p_sel[j]:
                self.hit("alloc.release_while_waiting")
            if not newly & p_sel[j]:
                self.hit("ctrl.ACTIVE_to_IDLE_settled")
        for j in grants:
            ch = sel[j].bit_length() - 1
            if self.last_grant is not None and ch < self.last_grant:
                self.hit("alloc.rr_wrap")
            self.last_grant = ch
            if self.released_at.get(j) == self.cycle - 1:
                self.hit("alloc.regrant_after_release")

    def _faults(self, prev, faulted):
        """The fault flags' paths between the previous cycle and this one."""
        newly = faulted & ~prev["faulted"]
        cleared = prev["faulted"] & ~faulted
        if newly:
            self.hit("fault.raised", bin(newly).count("1"))
            self.hit("ctrl.ACTIVE_to_IDLE_fault", bin(newly).count("1"))
            if newly & self.ever_faulted:
                self.hit("fault.raised_again")
            self.ever_faulted |= newly
        if cleared:
            quiet = cleared & prev["tick"] & ~self.prev_oob
            if quiet:
                self.hit("fault.cleared_quiet")
            if cleared & ~quiet:
                self.hit("fault.cleared_retry")

    # -- per tune ----------------------------------------------------------------------------

    def tune(self, result):
        """A finished PSO tune: its :class:`~hdl.pso_tuner.PsoResult` (the driver checks it
        against the RTL's outputs)."""
        skipped = result.evals_nominal - result.evals_actual - result.memo_hits
        if skipped > 0:
            self.hit("tuner.pso_skip")
        if result.memo_hits:
            self.hit("tuner.pso_memo_hit")
        if result.local_stop:
            self.hit("tuner.pso_local_phase")
        if "budget" in (result.swarm_stop, result.local_stop):
            self.hit("tuner.pso_budget_stop")
        if result.swarm_stop == "stall":
            self.hit("tuner.pso_stall_stop")
        if result.swarm_stop == "iterations":
            self.hit("tuner.pso_full_run")
        self.hit("tuner.result_improved" if result.improved else "tuner.result_not_improved")


def _mask(selects):
    """The channels on some block: the OR of the one-hot select words."""
    m = 0
    for s in selects:
        m |= s
    return m


_KEYS = [b.key for b in BINS]
