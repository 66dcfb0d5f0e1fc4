"""Run-time monitors of the core's invariants, the bounds they check, and drivers that run them.

Invariants (checked every cycle by :class:`CoreMonitor`; a violation raises
:class:`InvariantViolation` naming the cycle)
-------------------------------------------------------------------------------------------
1. *Exclusivity*: every block's ``select`` is one-hot or zero, no channel is on two blocks,
   ``busy[m] == (select[m] != 0)``; a block that is not IDLE is busy; at most one block is
   TUNING (one tuner); break-before-make: a block's ``select`` never jumps from one channel to
   another without a free cycle in between.
2. *Service*: a channel appears on a block only if it requested in the cycle before
   (``out_of_band & ~served & ~faulted``); a faulted channel is not served; every channel that
   keeps requesting is served within ``D`` cycles (:func:`service_bound`); a block holds a
   channel at most ``H`` cycles (:func:`hold_bound`) and waits at most ``Q`` cycles for the
   tuner (:func:`queue_bound`).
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

The bounds (cycles; derivation in :func:`hold_bound`)
----------------------------------------------------
With N channels, M blocks, the control box's ``t_o`` (ticks), ``max_retunes`` R, sample divider
d (clock cycles per tick, the largest of the channels) and a tuner that answers ``done`` exactly
L cycles after ``start`` (at most L)::

    Q = 1 + (M - 1)(L + 2)                          QUEUED cycles of one block, at most
    H = 2 + (R + 1) t_o d + R (Q + L + 1)           cycles a block holds one channel, at most
    D = waiting_bound(N, M, H)                      cycles a requesting channel waits, at most
      = (H + 1) ceil((N - 1)/M) + [(N - 1) % M == 0]     (M < N)

For the on-chip PSO tuner, L is at most ``10 P + 24 P (I - 1) + 1 + P I E`` with E the cycles
from an ``eval_start`` to its ``fitness_valid`` (:func:`pso_latency_bound`); with the fitness
accumulator (window W ticks) ``E <= W d + 1`` (:func:`accumulator_latency`).

Drivers
-------
:class:`CoreProbe` wraps a :class:`~hdl.core.SwarmPidCore` for simulation: an explicit
``sync`` clock domain whose ``rst`` the testbench drives (``ctx.set(probe.rst, 1)``:
synchronous reset, registers at their reset values in the next cycle), and every output packed
into one signal so that a cycle costs one ``ctx.get``. :func:`run_external` runs the core with
``tuner="external"`` and a :class:`ScriptedTuner`, optionally in lockstep with
:class:`~hdl.core.SwarmPidCoreModel`; :func:`run_model` runs the model alone (long runs);
:func:`run_pso` runs the core with its PSO tuner and an external fitness, checking every
candidate against :class:`~hdl.pso_tuner.PsoTunerModel`.
"""

import random
from dataclasses import dataclass, field

from amaranth.hdl import Cat, ClockDomain, Elaboratable, Module, Signal, Value
from amaranth.sim import Simulator

from hdl.allocator import waiting_bound
from hdl.control_box import BlockState
from hdl.core import SwarmPidCore, SwarmPidCoreModel
from hdl.pso_tuner import PsoTunerModel

__all__ = ["InvariantViolation", "queue_bound", "hold_bound", "service_bound",
           "pso_latency_bound", "accumulator_latency", "CoreProbe", "ScriptedTuner",
           "CoreMonitor", "RunStats", "DisturbancePlan", "plan_masks", "run_external",
           "run_model", "run_pso"]


class InvariantViolation(AssertionError):
    """An invariant of the core failed; the message names the cycle and what was seen."""


# ------------------------------------------------------------------------------------------
# Bounds

def queue_bound(pid_blocks, tuner_latency):
    """Q: the longest a block stays QUEUED (cycles): ``1 + (M - 1)(L + 2)``.

    One tuner serves the FIFO in order; each block ahead costs at most one tune of L cycles
    plus the two cycles between a ``done`` and the next ``start`` (the block leaves TUNING in
    the cycle after ``done``, the next grant is in that cycle and ``start`` one later).
    """
    return 1 + (pid_blocks - 1) * (tuner_latency + 2)


def hold_bound(t_o, max_retunes, pid_blocks, tuner_latency, sample_div=1):
    """H: the longest a block holds one channel (cycles its ``busy`` is high, assign to
    release inclusive).

    Derivation (cycle a = the allocator's ``assign``; the control box is still IDLE in it)::

        1                    the assign cycle
      + (R + 1) * t_o * d    R + 1 ACTIVE spells of at most t_o ticks each (the t_o-th tick
                             of a spell comes at most t_o * d cycles after it began)
      + R * Q                R waits in QUEUED
      + R * (L + 1)          R spells of TUNING: from the cycle of ``start`` to ``done``
      + 1                    the release cycle (IDLE with ``release``; ``busy`` still high)

    The last ACTIVE spell ends with the fault release (the channel never settled); a settled
    channel is released earlier. It is reached exactly for M = 1, d = 1 by a channel that never
    settles (``tests/test_invariants.py``).
    """
    q = queue_bound(pid_blocks, tuner_latency)
    return 2 + (max_retunes + 1) * t_o * sample_div + max_retunes * (q + tuner_latency + 1)


def service_bound(channels, pid_blocks, t_o, max_retunes, tuner_latency, sample_div=1):
    """D: the longest a requesting channel waits for a block (cycles), the allocator's
    :func:`~hdl.allocator.waiting_bound` with the control box's hold time
    :func:`hold_bound`."""
    h = hold_bound(t_o, max_retunes, pid_blocks, tuner_latency, sample_div)
    return waiting_bound(channels, pid_blocks, h)


def pso_latency_bound(particles, iterations, eval_latency, memo_bits=0, eval_budget=0):
    """Longest ``start`` -> ``done`` time L (cycles) of the on-chip PSO tuner.

    ``10 P + 24 P (I - 1) + 1 + X E + S``: 10 cycles per particle of iteration 0, 24 per
    particle update, one ``done`` cycle (the tuner's own cycles, :attr:`PsoResult.cycles` with
    every slot evaluated), plus ``E = eval_latency`` cycles from each ``eval_start`` to its
    ``fitness_valid`` for ``X = P I`` experiments (``min(P I, eval_budget)`` with a budget), plus
    ``S = 2**memo_bits`` for the memo's invalidation sweep when there is a memo (an upper bound:
    the sweep overlaps the baseline). ``skip_unmoved``, ``stall_iterations``, memo hits and the
    budget only shorten a tune. With the fitness accumulator, ``E <= W d + 1``
    (:func:`accumulator_latency`). Measured equal on the RTL without memo and budget
    (``tests/test_invariants.py``).
    """
    p, i = particles, iterations
    experiments = p * i if not eval_budget else min(p * i, eval_budget)
    sweep = (1 << memo_bits) if memo_bits else 0
    return 10 * p + 24 * p * (i - 1) + 1 + experiments * eval_latency + sweep


def accumulator_latency(window, sample_div=1):
    """Longest ``eval_start`` -> ``fitness_valid`` time of the fitness accumulator: the window
    opens in the next cycle and counts W ticks, d cycles apart, the last one at most ``W d``
    cycles after ``eval_start``; ``valid`` follows in the next cycle. Exact for d = 1."""
    return window * sample_div + 1


# ------------------------------------------------------------------------------------------
# The probe: reset domain + one packed output word

_BLOCK_ARRAYS = ("select", "kp", "ki", "kd", "state")
_CHANNEL_ARRAYS = ("store_kp", "store_ki", "store_kd")
_SCALARS = ("busy", "tuning", "tick", "faulted")
_EXTERNAL = ("start", "channel", "block", "init_kp", "init_ki", "init_kd")
_PSO = ("tuner_busy", "eval_start", "cand_kp", "cand_ki", "cand_kd", "eval_channel",
        "improved", "result_kp", "result_ki", "result_kd", "best_fitness", "init_fitness",
        "evals_actual")


class CoreProbe(Elaboratable):
    """A :class:`~hdl.core.SwarmPidCore` with a drivable synchronous reset and a packed
    output word.

    Attributes
    ----------
    core : SwarmPidCore
    rst : Signal
        The ``sync`` domain's reset: set it to 1 in a cycle and every register of the core
        holds its reset value in the next cycle.
    digest : Signal
        Every output of the core, concatenated; :meth:`decode` unpacks it.
    """

    def __init__(self, core):
        self.core = core
        self.domain = ClockDomain("sync")
        self.rst = self.domain.rst
        m, n = core.pid_blocks, core.channels
        fields = []          # (key, width, count) ; count None = scalar
        values = []
        for name in _BLOCK_ARRAYS:
            v = Value.cast(getattr(core, name))
            fields.append((name, len(v) // m, m))
            values.append(v)
        for name in _CHANNEL_ARRAYS:
            v = Value.cast(getattr(core, name))
            fields.append((name, len(v) // n, n))
            values.append(v)
        for name in _SCALARS:
            v = Value.cast(getattr(core, name))
            fields.append((name, len(v), None))
            values.append(v)
        if core.tuner_kind == "external":
            for name in _EXTERNAL:
                v = Value.cast(getattr(core.tuner, name))
                fields.append(("tuner_" + name, len(v), None))
                values.append(v)
        else:
            for name in _PSO:
                v = Value.cast(getattr(core, name))
                fields.append((name, len(v), None))
                values.append(v)
        self._fields = []
        offset = 0
        for key, width, count in fields:
            self._fields.append((key, offset, width, count))
            offset += width * (count or 1)
        self.digest = Signal(offset)
        self._values = values

    def elaborate(self, platform):
        m = Module()
        m.domains.sync = self.domain
        m.submodules.core = self.core
        m.d.comb += self.digest.eq(Cat(*self._values))
        return m

    def decode(self, word):
        """The outputs in ``word`` as a dict in :meth:`SwarmPidCoreModel.outputs` form."""
        out = {}
        for key, offset, width, count in self._fields:
            mask = (1 << width) - 1
            if count is None:
                out[key] = (word >> offset) & mask
            else:
                vals = [(word >> (offset + k * width)) & mask for k in range(count)]
                if key == "state":
                    vals = [BlockState(v) for v in vals]
                out[key] = vals
        return out


# ------------------------------------------------------------------------------------------
# A tuner for the external port

class ScriptedTuner:
    """The tuner side of the external tuner port, with an exact latency.

    ``done`` comes exactly ``latency`` cycles after the cycle of ``start`` (an int, or a
    ``(lo, hi)`` range drawn per tune); ``busy`` is high from the cycle after ``start`` to the
    ``done`` cycle (the port protocol of :func:`hdl.signatures.tuner_port_signature`). The
    result codes and ``improved`` are drawn from ``rng``.

    Attributes
    ----------
    tunes : list of dict
        ``channel``, ``block``, ``init``, ``codes``, ``improved``, ``start``, ``done``.
    """

    def __init__(self, gain_bits, latency, rng=None, p_improved=0.5):
        self.top = (1 << gain_bits) - 1
        self.latency = latency
        self.rng = rng or random.Random(0)
        self.p_improved = p_improved
        self.tunes = []
        self.reset()

    @property
    def max_latency(self):
        return self.latency if isinstance(self.latency, int) else self.latency[1]

    def reset(self):
        """Back to idle (a tune in progress is dropped)."""
        self.current = None

    def inputs(self, cycle):
        """The port inputs of the core in ``cycle``."""
        t = self.current
        if t is None or cycle <= t["start"]:
            return _IDLE
        done = cycle == t["done"]
        if done:
            return dict(busy=1, done=1, kp=t["codes"][0], ki=t["codes"][1], kd=t["codes"][2],
                        improved=int(t["improved"]))
        return _BUSY

    def clock(self, cycle, outs):
        """The clock edge that ends ``cycle``; ``outs`` are the core's outputs in it."""
        t = self.current
        if t is not None and cycle >= t["done"]:
            self.tunes.append(t)
            self.current = t = None
        if outs["tuner_start"]:
            if t is not None:
                raise InvariantViolation(f"cycle {cycle}: tuner start while the tuner is busy "
                                         f"(tune started in cycle {t['start']})")
            lat = self.latency if isinstance(self.latency, int) else \
                self.rng.randint(*self.latency)
            r = self.rng
            self.current = {
                "channel": outs["tuner_channel"], "block": outs["tuner_block"],
                "init": (outs["tuner_init_kp"], outs["tuner_init_ki"], outs["tuner_init_kd"]),
                "codes": (r.randint(0, self.top), r.randint(0, self.top),
                          r.randint(0, self.top)),
                "improved": r.random() < self.p_improved, "start": cycle, "done": cycle + lat}


_IDLE = dict(busy=0, done=0, kp=0, ki=0, kd=0, improved=0)
_BUSY = dict(busy=1, done=0, kp=0, ki=0, kd=0, improved=0)


# ------------------------------------------------------------------------------------------
# The monitor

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
        raise InvariantViolation(f"cycle {self.cycle}: {what}")

    def observe(self, outs, out_of_band, reset=False, tuner_inputs=None, tuner_channel=None):
        """Check the outputs ``outs`` of the current cycle (see the class docstring)."""
        n, m = self.n, self.m
        st = self.stats
        select, state, busy = outs["select"], outs["state"], outs["busy"]
        store = list(zip(outs["store_kp"], outs["store_ki"], outs["store_kd"]))
        faulted = outs["faulted"]

        if self.expect_clean:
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

        # 1. exclusivity
        served = 0
        chan_of = [None] * m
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

        prev = self.prev
        if prev is not None:
            p_sel = prev["select"]
            p_served = 0
            for s in p_sel:
                p_served |= s
            p_request = self.prev_oob & ~p_served & ~prev["faulted"]
            for j in range(m):
                if select[j] and select[j] != p_sel[j]:
                    if p_sel[j]:
                        self._fail(f"block {j} switched from {p_sel[j]:#x} to {select[j]:#x} "
                                   f"without a free cycle (break-before-make)")
                    if not select[j] & p_request:
                        self._fail(f"block {j} got channel {chan_of[j]} which did not request "
                                   f"(request {p_request:#x}, faulted {prev['faulted']:#x})")
                    st.grants += 1
            # 3. fault flags
            newly = faulted & ~prev["faulted"]
            if newly:
                for c in range(n):
                    if not (newly >> c) & 1:
                        continue
                    j = next((j for j in range(m) if p_sel[j] == 1 << c), None)
                    if j is None or prev["state"][j] is not BlockState.IDLE:
                        self._fail(f"channel {c} flagged faulty without a fault release")
                    if self.prev_tunings[j] != self.max_retunes:
                        self._fail(f"channel {c} flagged faulty after {self.prev_tunings[j]} "
                                   f"tunings, not max_retunes = {self.max_retunes}")
                    st.faults += 1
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
            for j in range(m):
                if p_sel[j] and not select[j] and not newly & p_sel[j]:
                    st.settled_releases += 1

            # 4. codes on the switches
            for j in range(m):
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

            # 5. do no harm
            p_store = list(zip(prev["store_kp"], prev["store_ki"], prev["store_kd"]))
            for c in range(n):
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
                st.loads += 1
            for p in self.pending_loads:
                if p[0] == self.cycle and store[p[1]] != p[2]:
                    self._fail(f"an improved done for channel {p[1]} with {p[2]} was not "
                               f"installed (store {store[p[1]]})")
            self.pending_loads = [p for p in self.pending_loads if p[0] > self.cycle]

        # 2. service bounds
        request = out_of_band & ~served & ~faulted
        for c in range(n):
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
        self.prev_tunings = list(self.tunings)
        for j in range(m):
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

        # the tuner port
        if outs.get("tuner_start") or (self.tuner == "pso" and outs.get("tuner_busy")):
            self.tune_started = True
        if tuner_inputs is not None and tuner_inputs["done"] and tuner_inputs["improved"] \
                and any(tuning):
            codes = (tuner_inputs["kp"], tuner_inputs["ki"], tuner_inputs["kd"])
            self.pending_loads.append((self.cycle + 2, tuner_channel, codes))

        self.prev2_busy = prev["tuner_busy"] if (prev is not None and "tuner_busy" in prev) \
            else 0
        self.prev = outs
        self.prev_oob = out_of_band
        st.cycles += 1
        self.cycle += 1
        if reset:
            st.resets += 1
            for c in range(n):
                if self.wait[c]:
                    st.max_wait = max(st.max_wait, self.wait[c])
            self._clear()
            self.expect_clean = True

    def finish(self):
        """Fold the waits still open at the end of a run into the statistics."""
        for w in self.wait:
            self.stats.max_wait = max(self.stats.max_wait, w)
        return self.stats


# ------------------------------------------------------------------------------------------
# Stimulus

@dataclass
class DisturbancePlan:
    """A disturbance sequence for the N comparators (out_of_band), and reset pulses.

    Attributes
    ----------
    bursts : list of (channel, start, length)
        Disturbances that clear after ``length`` cycles.
    stuck : list of (channel, start)
        Disturbances that never clear.
    chatter : list of (channel, start, length, p)
        A comparator that toggles at random (probability ``p`` per cycle) for a while.
    background : (p_on, p_off) or None
        Random bursts on every channel: off -> on with ``p_on`` per cycle, on -> off with
        ``p_off``.
    resets : list of (cycle, length)
        Reset pulses.
    seed : int
        Seed of the random parts.
    """

    bursts: list = field(default_factory=list)
    stuck: list = field(default_factory=list)
    chatter: list = field(default_factory=list)
    background: tuple = None
    resets: list = field(default_factory=list)
    seed: int = 0


def plan_masks(plan, channels, cycles):
    """``(out_of_band per cycle, reset per cycle)`` lists for ``plan``."""
    rng = random.Random(plan.seed)
    full = (1 << channels) - 1
    masks = [0] * cycles
    if plan.background is not None:
        p_on, p_off = plan.background
        state = 0
        for t in range(cycles):
            for c in range(channels):
                if (state >> c) & 1:
                    if rng.random() < p_off:
                        state &= ~(1 << c)
                elif rng.random() < p_on:
                    state |= 1 << c
            masks[t] = state
    for c, start, length in plan.bursts:
        for t in range(max(0, start), min(cycles, start + length)):
            masks[t] |= 1 << (c % channels)
    for c, start in plan.stuck:
        for t in range(max(0, start), cycles):
            masks[t] |= 1 << (c % channels)
    for c, start, length, p in plan.chatter:
        bit = 1 << (c % channels)
        for t in range(max(0, start), min(cycles, start + length)):
            if rng.random() < p:
                masks[t] ^= bit
    resets = [False] * cycles
    for start, length in plan.resets:
        for t in range(max(0, start), min(cycles, start + length)):
            resets[t] = True
    return [x & full for x in masks], resets


# ------------------------------------------------------------------------------------------
# Drivers

def _bounds(params, latency, pid_blocks, channels):
    t_o, r = params.get("t_o", 64), params.get("max_retunes", 3)
    d = params.get("sample_div", 1)
    d = max(d) if isinstance(d, (tuple, list)) else d
    return (service_bound(channels, pid_blocks, t_o, r, latency, d),
            hold_bound(t_o, r, pid_blocks, latency, d),
            queue_bound(pid_blocks, latency))


def _monitor_for(params, tuner, latency, check_bounds, fitness=None):
    core = SwarmPidCoreModel(**{k: v for k, v in params.items()
                                if k in ("channels", "pid_blocks", "gain_bits", "t_o",
                                         "settle", "max_retunes", "sample_div",
                                         "initial_gains", "fault_retry")})
    n, m = core.channels, core.pid_blocks
    if check_bounds:
        wait, hold, queue = _bounds(params, latency, m, n)
    else:
        wait = hold = queue = None
    return CoreMonitor(n, m, core.gain_bits, core.ctrl.max_retunes, core.initial_gains,
                       tuner=tuner, wait_bound=wait, hold_bound=hold, queue_bound=queue,
                       fitness=fitness, fault_retry=core.fault_retry), core


def run_external(params, oob, resets, *, latency=7, seed=0, p_improved=0.5,
                 compare_model=True, check_bounds=True, tuner_resets=True):
    """Run :class:`SwarmPidCore` (``tuner="external"``) under :class:`CoreMonitor`.

    Parameters
    ----------
    params : dict
        Core parameters (``tuner`` is set here).
    oob, resets : list
        ``out_of_band`` mask and reset flag per cycle (:func:`plan_masks`).
    latency : int or (int, int)
        The :class:`ScriptedTuner`'s latency.
    compare_model : bool
        Also run :class:`SwarmPidCoreModel` in lockstep (reset with the RTL) and require equal
        outputs every cycle.
    check_bounds : bool
        Check D, H, Q (computed from ``params`` and the largest latency).
    tuner_resets : bool
        Reset the tuner with the chip (False: an off-chip tuner that keeps running through the
        chip's reset and answers a tune the chip has forgotten).

    Returns
    -------
    RunStats
    """
    probe = CoreProbe(SwarmPidCore(tuner="external", **params))
    core = probe.core
    tuner = ScriptedTuner(core.gain_bits, latency, random.Random(seed), p_improved)
    monitor, model = _monitor_for(params, "external", tuner.max_latency, check_bounds)
    model_tuner = ScriptedTuner(core.gain_bits, latency, random.Random(seed), p_improved)
    port = core.tuner
    cycles = len(oob)

    async def bench(ctx):
        last_inputs = None
        for t in range(cycles):
            ti = tuner.inputs(t)
            if ti is not last_inputs:
                for k, v in ti.items():
                    ctx.set(getattr(port, k), v)
                last_inputs = ti
            ctx.set(core.out_of_band, oob[t])
            rst = resets[t]
            ctx.set(probe.rst, int(rst))
            outs = probe.decode(ctx.get(probe.digest))
            monitor.observe(outs, oob[t], rst, ti,
                            tuner.current["channel"] if tuner.current else None)
            if compare_model:
                want = model.outputs()
                for key, value in want.items():
                    if outs[key] != value:
                        raise InvariantViolation(f"cycle {t}: RTL {key} {outs[key]} != model "
                                                 f"{value}")
                mi = model_tuner.inputs(t)
                if rst:
                    model.reset()
                else:
                    model.step(oob[t], **mi)
                model_tuner.clock(t, want)
                if rst and tuner_resets:
                    model_tuner.reset()
            tuner.clock(t, outs)
            if rst and tuner_resets:
                tuner.reset()
            await ctx.tick()

    sim = Simulator(probe)
    sim.add_clock(1e-6)
    sim.add_testbench(bench)
    sim.run()
    stats = monitor.finish()
    stats.tunes = len(tuner.tunes)
    return stats


def run_model(params, oob, resets, *, latency=7, seed=0, p_improved=0.5, check_bounds=True):
    """As :func:`run_external` on :class:`SwarmPidCoreModel` alone (for long runs)."""
    monitor, model = _monitor_for(params, "external",
                                  latency if isinstance(latency, int) else latency[1],
                                  check_bounds)
    tuner = ScriptedTuner(model.gain_bits, latency, random.Random(seed), p_improved)
    for t in range(len(oob)):
        outs = model.outputs()
        ti = tuner.inputs(t)
        rst = resets[t]
        monitor.observe(outs, oob[t], rst, ti,
                        tuner.current["channel"] if tuner.current else None)
        if rst:
            model.reset()
        else:
            model.step(oob[t], **ti)
        tuner.clock(t, outs)
        if rst:
            tuner.reset()
    return monitor.finish()


def run_pso(params, pso, fitness, oob, resets, *, latency=2, noise=None, seed=0,
            check_bounds=True):
    """Run :class:`SwarmPidCore` with its PSO tuner and ``fitness="external"`` under
    :class:`CoreMonitor`, checking each tune against :class:`PsoTunerModel`.

    Parameters
    ----------
    params : dict
        Core parameters.
    pso : dict
        :class:`~hdl.pso_tuner.PsoTuner` parameters.
    fitness : callable
        ``fitness(channel, codes) -> int``: the plant experiment's result.
    noise : callable, optional
        ``noise(rng) -> int`` added to every measurement (clipped at 0): the measured fitness
        is then not repeatable, and do-no-harm is checked against the tune's own measurements.
    latency : int
        Cycles from ``eval_start`` to ``fitness_valid``.
    check_bounds : bool
        Check D, H, Q with the tuner latency :func:`pso_latency_bound`.

    Every candidate the RTL requests must be the next request of a :class:`PsoTunerModel`
    fed the same measurements; the model is reset with the chip (its LFSR goes back to the
    seed), so a tune after a reset must be that of a fresh chip.

    Returns
    -------
    (RunStats, list of dict)
        The statistics and one record per finished tune (``channel``, ``init``, ``codes``,
        ``improved``, ``best``, ``init_fitness``).
    """
    probe = CoreProbe(SwarmPidCore(tuner="pso", fitness="external", pso=pso, **params))
    core = probe.core
    rng = random.Random(seed)
    oracle = None if noise is not None else fitness
    cfg = core.pso_config
    big_l = pso_latency_bound(cfg.particles, cfg.iterations, latency, cfg.memo_bits,
                              cfg.eval_budget)
    monitor, _ = _monitor_for(params, "pso", big_l, check_bounds, fitness=oracle)
    fbits = (1 << 16) - 1
    model = PsoTunerModel(gain_bits=core.gain_bits, channels=core.channels, **pso)
    records = []
    cycles = len(oob)

    async def bench(ctx):
        gen = None
        pending = None            # (cycle due, value)
        expected = None
        prev_busy = 0
        for t in range(cycles):
            outs = probe.decode(ctx.get(probe.digest))
            rst = resets[t]
            busy = outs["tuner_busy"]
            valid = 0
            if pending is not None and pending[0] == t:
                valid = 1
                ctx.set(core.fitness, pending[1])
                answer = pending[1]
                pending = None
            ctx.set(core.fitness_valid, valid)
            if busy and not prev_busy and gen is None:
                gen = model.tune(tuple(store_of(outs, outs["eval_channel"])))
                expected = next(gen)
            if outs["eval_start"]:
                cand = (outs["cand_kp"], outs["cand_ki"], outs["cand_kd"])
                ch = outs["eval_channel"]
                if expected is None or cand != expected:
                    raise InvariantViolation(f"cycle {t}: RTL candidate {cand} != model "
                                             f"{expected}")
                value = fitness(ch, cand)
                if noise is not None:
                    value = max(0, value + noise(rng))
                value = min(value, fbits)
                pending = (t + latency, value)
                requested = value
                try:
                    expected = gen.send(requested)
                except StopIteration as stop:
                    expected = None
                    res = stop.value
                    records.append({"channel": ch, "init": res.init_codes, "codes": res.codes,
                                    "improved": res.improved, "best": res.fitness,
                                    "init_fitness": res.init_fitness, "model": res})
            if prev_busy and not busy and not rst:
                gen = None
                if records:
                    r = records[-1]
                    got = (outs["result_kp"], outs["result_ki"], outs["result_kd"])
                    if got != r["codes"] or bool(outs["improved"]) != r["improved"] or \
                            outs["best_fitness"] != r["best"] or \
                            outs["init_fitness"] != r["init_fitness"]:
                        raise InvariantViolation(f"cycle {t}: RTL result {got} improved "
                                                 f"{outs['improved']} != model {r}")
            ctx.set(core.out_of_band, oob[t])
            ctx.set(probe.rst, int(rst))
            monitor.observe(outs, oob[t], rst)
            prev_busy = busy
            if rst:
                model.reset()
                gen = expected = pending = None
                prev_busy = 0
            await ctx.tick()

    def store_of(outs, c):
        return (outs["store_kp"][c], outs["store_ki"][c], outs["store_kd"][c])

    sim = Simulator(probe)
    sim.add_clock(1e-6)
    sim.add_testbench(bench)
    sim.run()
    return monitor.finish(), records
