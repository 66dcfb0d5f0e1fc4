"""The core's invariants and :class:`CoreMonitor`, which checks them every cycle.

Invariants (checked every cycle by :class:`CoreMonitor`; a violation raises
:class:`InvariantError` naming the cycle)
--------------------------------------------------------------------------------------
1. *Exclusivity*: every block's ``select`` is one-hot or zero, no channel is on two blocks,
   ``busy[m] == (select[m] != 0)``; a block that is not IDLE is busy; at most one block is
   TUNING (one tuner); break-before-make: a block's ``select`` never jumps from one channel to
   another without a free cycle in between.
2. *Service*: a channel appears on a block only if it requested in the cycle before
   (``out_of_band & ~served & ~faulted``); a faulted channel is not served; every channel that
   keeps requesting is served within ``D`` cycles (:func:`~tb.verif.bounds.service_bound`);
   a block holds a channel at most ``H`` cycles (:func:`~tb.verif.bounds.hold_bound`) and
   waits at most ``Q`` cycles for the tuner (:func:`~tb.verif.bounds.queue_bound`).
3. *Fault policy*: the fault flag of a channel rises only in the cycle after the release of an
   assignment that had exactly ``max_retunes`` tunings, and falls only after a tick of the
   channel with its comparator quiet or (``fault_retry`` > 0) on the ``fault_retry``-th tick
   of the channel since it rose, and then it must; an assignment never gets more than
   ``max_retunes`` tunings.
4. *Codes on the switches*: a busy block that is not being tuned shows its channel's stored
   codes (from the cycle after its assign on); while TUNING with the on-chip tuner it shows the
   tuner's candidate (online evaluation).
5. *Do no harm*: a channel's stored codes change only two cycles after a ``done`` with
   ``improved`` for that channel, and to the codes the tuner returned; with the on-chip tuner
   the tune's measured ``best_fitness < init_fitness``, and with a fitness oracle the new codes'
   fitness is strictly lower than the old codes'.
6. *Reset*: in the cycle after a cycle with reset asserted, every block is free and IDLE, no
   channel is selected or faulted, nothing is TUNING, the gain registers are 0, the gain store
   holds the reset codes, the tuner port shows no ``start``; afterwards the store changes only
   through a tune started after the reset (no stale grant, no stale load).

The bounds D, H, Q and the tuner latencies are in :mod:`tb.verif.bounds`; the drivers that run
the RTL or the model under the monitor in :mod:`tb.verif.core_runs`, their random stimulus in
:mod:`tb.verif.disturbances`. :class:`InvariantError` is also what the transaction-stream
checkers of :mod:`tb.verif.scoreboard` raise.
"""

from dataclasses import dataclass, field

from hdl.control_box import BlockState

__all__ = ["InvariantError", "RunStats", "CoreMonitor"]


class InvariantError(AssertionError):
    """A documented property of the design failed: an invariant of the core seen by
    :class:`CoreMonitor`, or a transaction stream that breaks one (the checkers of
    :mod:`tb.verif.scoreboard`). The message names the cycle (or transaction) and what was
    seen."""


@dataclass
class RunStats:
    """What a monitored run saw (maxima are over the whole run)."""

    cycles: int = 0
    resets: int = 0
    max_wait: int = 0
    max_hold: int = 0
    max_queue: int = 0
    grants: int = 0
    tunes: int = 0
    loads: int = 0
    faults: int = 0
    settled_releases: int = 0
    wait_hist: dict = field(default_factory=dict)


class CoreMonitor:
    """Checks the invariants of the module docstring on every cycle of a core.

    Parameters
    ----------
    channels, pid_blocks, gain_bits, max_retunes : int
        The core's parameters.
    initial_gains : sequence of (kp, ki, kd)
        The gain store's reset codes, one triple per channel.
    tuner : {"external", "pso"}
        Which core variant the outputs come from.
    wait_bound, hold_bound, queue_bound : int, optional
        D, H, Q in cycles; None = not checked.
    fitness : callable, optional
        ``fitness(channel, codes) -> int``, a repeatable fitness of the codes (the "measured"
        fitness the tuner sees); with it, every store change must strictly improve it.
    fault_retry : int
        The core's ``fault_retry``: a fault flag may also fall on the ``fault_retry``-th tick
        of its channel since it was raised (0 = only on a quiet tick).

    Use: once per cycle, :meth:`observe` with that cycle's outputs, its ``out_of_band``, whether
    reset is asserted in it, and (external tuner) the port inputs the tuner drove.
    """

    def __init__(self, channels, pid_blocks, gain_bits, max_retunes, initial_gains, *,
                 tuner="external", wait_bound=None, hold_bound=None, queue_bound=None,
                 fitness=None, fault_retry=0):
        self.n, self.m, self.b = channels, pid_blocks, gain_bits
        self.fault_retry = fault_retry
        self.max_retunes = max_retunes
        self.initial = [tuple(g) for g in initial_gains]
        self.tuner = tuner
        self.wait_bound, self.hold_bound, self.queue_bound = wait_bound, hold_bound, queue_bound
        self.fitness = fitness
        self.stats = RunStats()
        self.cycle = 0
        self._clear()
        self.expect_clean = False

    def _clear(self):
        """Forget the history (at construction and after a reset)."""
        n, m = self.n, self.m
        self.prev = None
        self.prev_oob = 0
        self.wait = [0] * n
        self.hold = [0] * m
        self.queued = [0] * m
        self.tunings = [0] * m           # TUNING entries of the current assignment
        self.pending_loads = []          # (cycle, channel, codes)
        self.tune_started = False        # a tune began since the last reset
        self.prev_tunings = [0] * m
        self.prev2_busy = 0
        self.fault_ticks = [0] * n       # ticks of a flagged channel since its flag rose

    def _fail(self, what):
        raise InvariantError(f"cycle {self.cycle}: {what}")


    def observe(self, outs, out_of_band, reset=False, tuner_inputs=None, tuner_channel=None):
        """Check the outputs ``outs`` of the current cycle (see the class docstring).

        Parameters
        ----------
        outs : dict
            The core's outputs in :meth:`~hdl.core.SwarmPidCoreModel.outputs` form.
        out_of_band : int
            The comparator mask of this cycle.
        reset : bool
            Reset is asserted in this cycle (the next cycle must be clean, invariant 6).
        tuner_inputs : dict, optional
            External tuner: the port inputs the tuner drove in this cycle.
        tuner_channel : int, optional
            External tuner: the channel of the tune in progress.

        Raises
        ------
        InvariantError
            At the first invariant that fails, naming the cycle.
        """
        store = list(zip(outs["store_kp"], outs["store_ki"], outs["store_kd"]))
        if self.expect_clean:
            self._check_clean_after_reset(outs, store)
        served, chan_of, tuning = self._check_exclusivity(outs)
        prev = self.prev
        if prev is not None:
            self._check_grants(prev, outs, chan_of)
            newly = self._check_fault_flags(prev, outs["faulted"])
            self._count_settled_releases(prev, outs["select"], newly)
            self._check_codes_on_switches(prev, outs, store, chan_of, tuning)
            self._check_do_no_harm(prev, outs, store)
        self._check_waits(out_of_band & ~served & ~outs["faulted"])
        self._check_holds(prev, outs, chan_of, tuning)
        self._follow_tuner_port(outs, tuning, tuner_inputs, tuner_channel)
        self._end_cycle(outs, out_of_band, reset)

    def _check_clean_after_reset(self, outs, store):
        """6. reset: the cycle after a reset shows every block free and the store at its reset
        codes."""
        select, state, busy, faulted = outs["select"], outs["state"], outs["busy"], \
            outs["faulted"]
        bad = []
        if any(select) or busy:
            bad.append(f"select {select}, busy {busy}")
        if any(s is not BlockState.IDLE for s in state) or outs["tuning"]:
            bad.append(f"state {[s.name for s in state]}")
        if faulted:
            bad.append(f"faulted {faulted:#x}")
        if any(outs["kp"]) or any(outs["ki"]) or any(outs["kd"]):
            bad.append(f"gain registers {outs['kp']}, {outs['ki']}, {outs['kd']}")
        if store != self.initial:
            bad.append(f"store {store} != reset codes {self.initial}")
        if outs.get("tuner_start") or outs.get("tuner_busy") or outs.get("eval_start"):
            bad.append("tuner still active")
        if bad:
            self._fail("not clean after reset: " + "; ".join(bad))
        self.expect_clean = False

    def _check_exclusivity(self, outs):
        """1. exclusivity within the cycle; returns ``(served mask, channel per block or None,
        TUNING per block)``."""
        select, state, busy = outs["select"], outs["state"], outs["busy"]
        served = 0
        chan_of = [None] * self.m
        for j, sel in enumerate(select):
            if sel & (sel - 1):
                self._fail(f"block {j} select {sel:#x} is not one-hot")
            if served & sel:
                self._fail(f"channel mask {sel:#x} on two blocks: selects {select}")
            served |= sel
            if bool(sel) != bool((busy >> j) & 1):
                self._fail(f"block {j}: busy {(busy >> j) & 1} but select {sel:#x}")
            if sel:
                chan_of[j] = sel.bit_length() - 1
            if state[j] is not BlockState.IDLE and not sel:
                self._fail(f"block {j} is {state[j].name} without a channel")
        tuning = [s is BlockState.TUNING for s in state]
        if sum(tuning) > 1:
            self._fail(f"{sum(tuning)} blocks TUNING with one tuner: {[s.name for s in state]}")
        return served, chan_of, tuning

    def _check_grants(self, prev, outs, chan_of):
        """1. break-before-make and 2. service: a new channel on a block requested in the cycle
        before and the block was free."""
        select, p_sel = outs["select"], prev["select"]
        p_served = 0
        for s in p_sel:
            p_served |= s
        p_request = self.prev_oob & ~p_served & ~prev["faulted"]
        for j in range(self.m):
            if select[j] and select[j] != p_sel[j]:
                if p_sel[j]:
                    self._fail(f"block {j} switched from {p_sel[j]:#x} to {select[j]:#x} "
                               f"without a free cycle (break-before-make)")
                if not select[j] & p_request:
                    self._fail(f"block {j} got channel {chan_of[j]} which did not request "
                               f"(request {p_request:#x}, faulted {prev['faulted']:#x})")
                self.stats.grants += 1

    def _check_fault_flags(self, prev, faulted):
        """3. fault policy: when a flag may rise and when it may (or must) fall; returns the
        flags raised in this cycle."""
        n, p_sel = self.n, prev["select"]
        newly = faulted & ~prev["faulted"]
        if newly:
            for c in range(n):
                if not (newly >> c) & 1:
                    continue
                j = next((j for j in range(self.m) if p_sel[j] == 1 << c), None)
                if j is None or prev["state"][j] is not BlockState.IDLE:
                    self._fail(f"channel {c} flagged faulty without a fault release")
                if self.prev_tunings[j] != self.max_retunes:
                    self._fail(f"channel {c} flagged faulty after {self.prev_tunings[j]} "
                               f"tunings, not max_retunes = {self.max_retunes}")
                self.stats.faults += 1
        cleared = prev["faulted"] & ~faulted
        allowed = prev["tick"] & ~self.prev_oob
        for c in range(n):
            bit = 1 << c
            if prev["faulted"] & bit and prev["tick"] & bit:
                self.fault_ticks[c] += 1
                if self.fault_retry and self.fault_ticks[c] == self.fault_retry:
                    allowed |= bit
            if not faulted & bit or newly & bit:
                self.fault_ticks[c] = 0
        if cleared & ~allowed:
            self._fail(f"fault flags {cleared:#x} cleared without a quiet tick"
                       + (f" or {self.fault_retry} ticks" if self.fault_retry else ""))
        if self.fault_retry:
            # the flag must fall at the edge after the R-th tick, not one tick later
            late = [c for c in range(n) if faulted >> c & 1 and not newly >> c & 1
                    and self.fault_ticks[c] >= self.fault_retry]
            if late:
                self._fail(f"channels {late} still faulted after {self.fault_retry} ticks")
        return newly

    def _count_settled_releases(self, prev, select, newly):
        """Releases that were not fault releases (statistics only)."""
        p_sel = prev["select"]
        for j in range(self.m):
            if p_sel[j] and not select[j] and not newly & p_sel[j]:
                self.stats.settled_releases += 1

    def _check_codes_on_switches(self, prev, outs, store, chan_of, tuning):
        """4. a held block shows its channel's stored codes, or the candidate while the
        on-chip tuner tunes it."""
        select, p_sel = outs["select"], prev["select"]
        for j in range(self.m):
            c = chan_of[j]
            if c is None or p_sel[j] != select[j]:
                continue            # free, or the assign cycle (registers load at its end)
            codes = (outs["kp"][j], outs["ki"][j], outs["kd"][j])
            if tuning[j] and self.tuner == "pso":
                want = (outs["cand_kp"], outs["cand_ki"], outs["cand_kd"])
                what = "the tuner's candidate"
            else:
                want = store[c]
                what = f"channel {c}'s stored codes"
            if codes != want:
                self._fail(f"block {j} shows codes {codes}, not {what} {want}")

    def _check_do_no_harm(self, prev, outs, store):
        """5. do no harm: stored codes change only as the end of an improved tune, to better
        codes; every improved ``done`` is installed."""
        p_store = list(zip(prev["store_kp"], prev["store_ki"], prev["store_kd"]))
        for c in range(self.n):
            if store[c] == p_store[c]:
                continue
            if not self.tune_started:
                self._fail(f"channel {c}'s codes changed {p_store[c]} -> {store[c]} "
                           f"without a tune since reset (stale load)")
            if self.tuner == "external":
                hit = [p for p in self.pending_loads if p[0] == self.cycle and p[1] == c]
                if not hit or hit[0][2] != store[c]:
                    self._fail(f"channel {c}'s codes changed {p_store[c]} -> {store[c]} "
                               f"without an improved done two cycles before")
            else:
                fell = prev["tuner_busy"] == 0 and self.prev2_busy == 1
                result = (outs["result_kp"], outs["result_ki"], outs["result_kd"])
                if not (fell and outs["improved"] and result == store[c]
                        and outs["eval_channel"] == c):
                    self._fail(f"channel {c}'s codes changed {p_store[c]} -> {store[c]} "
                               f"not at the end of an improved tune of it")
                if not outs["best_fitness"] < outs["init_fitness"]:
                    self._fail(f"channel {c} installed codes with measured fitness "
                               f"{outs['best_fitness']} >= its old codes' "
                               f"{outs['init_fitness']}")
            if self.fitness is not None:
                new, old = self.fitness(c, store[c]), self.fitness(c, p_store[c])
                if not new < old:
                    self._fail(f"channel {c} installed {store[c]} (fitness {new}) over "
                               f"{p_store[c]} (fitness {old}): harm")
            self.stats.loads += 1
        for p in self.pending_loads:
            if p[0] == self.cycle and store[p[1]] != p[2]:
                self._fail(f"an improved done for channel {p[1]} with {p[2]} was not "
                           f"installed (store {store[p[1]]})")
        self.pending_loads = [p for p in self.pending_loads if p[0] > self.cycle]

    def _check_waits(self, request):
        """2. service bound D: how long each requesting channel has waited for a block."""
        st = self.stats
        for c in range(self.n):
            if (request >> c) & 1:
                w = self.wait[c] + 1
                self.wait[c] = w
                if self.wait_bound is not None and w > self.wait_bound:
                    self._fail(f"channel {c} has waited {w} cycles > D = {self.wait_bound}")
            elif self.wait[c]:
                w = self.wait[c]
                st.wait_hist[w] = st.wait_hist.get(w, 0) + 1
                st.max_wait = max(st.max_wait, w)
                self.wait[c] = 0

    def _check_holds(self, prev, outs, chan_of, tuning):
        """2. hold bound H, queue bound Q, and 3. at most ``max_retunes`` tunings of one
        assignment."""
        st = self.stats
        select, state = outs["select"], outs["state"]
        # the fault check of the next cycle looks at the tunings as they were before this one
        self.prev_tunings = list(self.tunings)
        for j in range(self.m):
            if select[j]:
                if prev is None or prev["select"][j] != select[j]:
                    self.hold[j] = 0
                    self.tunings[j] = 0
                self.hold[j] += 1
                st.max_hold = max(st.max_hold, self.hold[j])
                if self.hold_bound is not None and self.hold[j] > self.hold_bound:
                    self._fail(f"block {j} has held channel {chan_of[j]} for {self.hold[j]} "
                               f"cycles > H = {self.hold_bound}")
            else:
                self.hold[j] = 0
            if state[j] is BlockState.QUEUED:
                self.queued[j] += 1
                st.max_queue = max(st.max_queue, self.queued[j])
                if self.queue_bound is not None and self.queued[j] > self.queue_bound:
                    self._fail(f"block {j} has been QUEUED {self.queued[j]} cycles > "
                               f"Q = {self.queue_bound}")
            else:
                self.queued[j] = 0
            if tuning[j] and (prev is None or prev["state"][j] is not BlockState.TUNING):
                self.tunings[j] += 1
                st.tunes += 1
                if self.tunings[j] > self.max_retunes:
                    self._fail(f"block {j}: tuning {self.tunings[j]} of one assignment > "
                               f"max_retunes = {self.max_retunes}")

    def _follow_tuner_port(self, outs, tuning, tuner_inputs, tuner_channel):
        """Note tune starts (no stale load, 6.) and the loads an improved ``done`` promises
        two cycles later (5.)."""
        if outs.get("tuner_start") or (self.tuner == "pso" and outs.get("tuner_busy")):
            self.tune_started = True
        if tuner_inputs is not None and tuner_inputs["done"] and tuner_inputs["improved"] \
                and any(tuning):
            codes = (tuner_inputs["kp"], tuner_inputs["ki"], tuner_inputs["kd"])
            self.pending_loads.append((self.cycle + 2, tuner_channel, codes))

    def _end_cycle(self, outs, out_of_band, reset):
        """Keep this cycle for the next one's checks; after a reset, expect a clean cycle."""
        prev = self.prev
        st = self.stats
        self.prev2_busy = prev["tuner_busy"] if (prev is not None and "tuner_busy" in prev) \
            else 0
        self.prev = outs
        self.prev_oob = out_of_band
        st.cycles += 1
        self.cycle += 1
        if reset:
            st.resets += 1
            for c in range(self.n):
                if self.wait[c]:
                    st.max_wait = max(st.max_wait, self.wait[c])
            self._clear()
            self.expect_clean = True

    def finish(self):
        """Fold the waits still open at the end of a run into the statistics.

        Returns
        -------
        RunStats
        """
        for w in self.wait:
            self.stats.max_wait = max(self.stats.max_wait, w)
        return self.stats
