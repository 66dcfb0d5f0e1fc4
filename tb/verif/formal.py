"""Formal proofs of the digital core's safety properties with SymbiYosys (issue 14).

Each property set is a small Amaranth component that instantiates a block (the
:class:`~hdl.allocator.Allocator`, the :class:`~hdl.control_box.ControlBox`, or the whole
:class:`~hdl.core.SwarmPidCore` with ``tuner="external"``) and states its properties as
``Assert``\\ s over the block's ports and observation signals. The wrapper's own ports are the
block's inputs: SymbiYosys treats them as free inputs, so a proof covers every input sequence,
and the reset is free too (every property holds across a reset in any cycle). With
``tuner="external"`` the tuner's side of the port is free as well, so a core proof covers every
tuner, the on-chip PSO included, whether or not it keeps the port protocol. No ``Assume`` is
needed anywhere: every block here is specified for arbitrary inputs.

Temporal properties look one or two cycles back through history registers of the wrapper
(``prev_*``, reset with the design, so that "the cycle before" of the first cycle after a reset
is the reset state). Every set is proven by k-induction (``mode prove``): the basecase checks
the first k cycles after reset, the induction step shows that k cycles of the properties
holding imply the next. Some assertions are *helpers*: invariants over internal registers
(the round-robin pointer in range, the latched channel equal to the allocator's) that are
true anyway and make the set inductive at a small depth; they are named ``inv_*``.

Each set has covers too (``mode cover``), which show that the proof is not vacuous: the states
the properties talk about are reachable (every block busy, a channel switch through a free
cycle, TUNING, a fault, a full FIFO, a store update).

:func:`prove` and :func:`cover` run one set at one size; :data:`PROPERTY_SETS` lists the sets,
:data:`SIZES` the sizes ``make formal`` runs, and :mod:`tb.verif.mutants` the broken variants
that must fail.
"""

import functools
from dataclasses import dataclass
from pathlib import Path

from amaranth.hdl import Assert, Cat, Const, Cover, Module, Mux, ResetSignal, Signal
from amaranth.lib import wiring
from amaranth.lib.wiring import In

from hdl.allocator import Allocator
from hdl.control_box import BlockState, ControlBox
from hdl.core import SwarmPidCore

from .sby import run_sby

__all__ = ["AllocatorProperties", "ControlBoxProperties", "CoreProperties", "PROPERTY_SETS",
           "SIZES", "PropertySet", "prove", "cover", "build", "FORMAL_ROOT"]

#: Where the SymbiYosys work folders go (``build/`` is not committed).
FORMAL_ROOT = Path("build") / "formal"


def _popcount(value):
    return sum(value[i] for i in range(len(value)))


def _at_most_one(value):
    # x & (x - 1) clears the lowest set bit: zero iff at most one bit is set.
    return (value & (value - 1))[:len(value)] == 0


class _Props:
    """Collects named assertions and covers into a module (the names are the messages that
    SymbiYosys' result reports)."""

    def __init__(self, mod):
        self.mod = mod

    def check(self, name, cond):
        # src_loc_at=1: the log's source line is the property's, not this helper's
        self.mod.d.comb += Assert(cond, name, src_loc_at=1)

    def implies(self, name, premise, conclusion):
        self.mod.d.comb += Assert(~premise | conclusion, name, src_loc_at=1)

    def cover(self, name, cond):
        self.mod.d.comb += Cover(cond, name, src_loc_at=1)

    def past(self, value, name):
        """The value one cycle ago (reset with the design: 0 after a reset cycle)."""
        reg = Signal(value.shape(), name=name)
        self.mod.d.sync += reg.eq(value)
        return reg


def allocator_properties(p, a):
    """Add the :class:`~hdl.allocator.Allocator`'s properties for the block ``a`` (read from
    its ports, whoever drives them) to the collector ``p``.

    Per block ``b`` (and pairs of blocks):

    * ``one_channel_per_block[b]``: ``select[b]`` is one-hot or zero;
    * ``one_block_per_channel[a,b]``: no channel is on two blocks;
    * ``busy_is_or_of_select[b]``: ``busy[b] == select[b].any()``;
    * ``channel_matches_select[b]``: ``channel[b]`` is the index of ``select[b]``'s one bit,
      0 when free;
    * ``break_before_make[b]``: ``select[b]`` never changes from one channel to another without
      a cycle at zero between (a block busy in two cycles in a row shows the same channel);
    * ``release_honoured[b]``: a busy block released in cycle t is free in t + 1;
    * ``held_until_release[b]``: a busy block not released in t shows the same channel in t + 1;
    * ``assign_is_new_grant[b]``: ``assign[b]`` is high exactly in the first cycle of a grant;
    * ``no_grant_without_request[b]``: a new grant goes to a channel that requested in the
      cycle before and was on no block then;
    * ``lowest_free_blocks_first[a,b]``: a block is granted only if every lower free block is;
    * ``work_conserving``: the number of grants in a cycle is min(free blocks, waiting channels)
      of the cycle before;
    * helper ``inv_pointer_in_range``: the round-robin pointer is a valid channel index;
    * helper ``inv_order_mask_is_a_suffix`` (2..4 blocks): the order mask is ones from the
      pointer up, or empty.

    Covers: every block busy; a block switching to a different channel (through a free
    cycle); a cycle with a grant while another channel keeps waiting (contention).
    """
    mod = p.mod
    n, nb = a.channels, a.pid_blocks
    sel = [a.select[b] for b in range(nb)]
    occupied = Const(0, n)
    for s in sel:
        occupied = occupied | s
    waiting = a.request & ~occupied
    prev_sel = [p.past(sel[b], f"prev_select{b}") for b in range(nb)]
    prev_busy = p.past(a.busy, "prev_busy")
    prev_release = p.past(a.release, "prev_release")
    prev_waiting = p.past(waiting, "prev_waiting")
    # the last channel a block served, kept over its free cycles (for the switch cover)
    last_sel = [Signal(n, name=f"last_select{b}") for b in range(nb)]

    p.check("inv_pointer_in_range", a.pointer < n)
    if a.order_mask is not None:
        # ones from the pointer up (or none): the mask the ranked grants order channels by
        mask = a.order_mask
        p.check("inv_order_mask_is_a_suffix", ((mask << 1)[:n] & ~mask) == 0)
    for b in range(nb):
        busy = a.busy[b]
        p.check(f"one_channel_per_block[{b}]", _at_most_one(sel[b]))
        for c in range(b + 1, nb):
            p.check(f"one_block_per_channel[{b},{c}]", (sel[b] & sel[c]) == 0)
        p.check(f"busy_is_or_of_select[{b}]", busy == sel[b].any())
        p.check(f"channel_matches_select[{b}]",
                Mux(busy, sel[b] == (Const(1, n) << a.channel[b])[:n], a.channel[b] == 0)
                & (a.channel[b] < n))
        p.implies(f"break_before_make[{b}]", prev_busy[b] & busy, sel[b] == prev_sel[b])
        p.implies(f"release_honoured[{b}]", prev_busy[b] & prev_release[b], ~busy)
        p.implies(f"held_until_release[{b}]", prev_busy[b] & ~prev_release[b],
                  sel[b] == prev_sel[b])
        p.check(f"assign_is_new_grant[{b}]", a.assign[b] == (busy & ~prev_busy[b]))
        p.implies(f"no_grant_without_request[{b}]", busy & ~prev_busy[b],
                  (sel[b] & prev_waiting).any())
        for c in range(b):
            p.implies(f"lowest_free_blocks_first[{c},{b}]", a.assign[b] & ~prev_busy[c],
                      a.assign[c])
        with mod.If(busy):
            mod.d.sync += last_sel[b].eq(sel[b])
        p.cover(f"switch_through_free_cycle[{b}]",
                a.assign[b] & (last_sel[b] != 0) & (last_sel[b] != sel[b]))
    free = _popcount(~prev_busy)
    wanted = _popcount(prev_waiting)
    p.check("work_conserving", _popcount(a.assign) == Mux(free < wanted, free, wanted))
    p.cover("all_blocks_busy", a.busy.all())
    p.cover("contention", a.assign.any() & (wanted > _popcount(a.assign)))


def _select(values, index):
    """``values[index]`` as a mux chain (0 for an index out of range)."""
    out = Const(0, len(values[0]))
    for k, v in enumerate(values):
        out = Mux(index == k, v, out)
    return out


def control_box_properties(p, c):
    """Add the :class:`~hdl.control_box.ControlBox`'s properties for the block ``c`` (read
    from its ports and observation signals) to the collector ``p``.

    * ``at_most_one_tuning``: at most one block is TUNING (one tuner);
    * ``fifo_count_is_queued``: the FIFO's count equals the number of QUEUED blocks;
    * ``fifo_entry_queued[k]``: every valid entry names a QUEUED block;
    * ``fifo_entries_distinct[k,l]``: no block is in the FIFO twice (with the two above: the
      FIFO holds exactly the QUEUED blocks);
    * ``tuning_from_fifo_head[m]``: a block enters TUNING only from QUEUED at the FIFO's head
      with the tuner idle and no block TUNING (no second tuner grant);
    * ``start_with_tuning``: ``tuner.start`` is high exactly in the first cycle of a TUNING;
    * ``tuner_block_is_tuning``: while a block is TUNING, ``tuner.block`` names it;
    * ``tuner_channel_latched``: ... and ``tuner.channel`` is the channel latched at its
      assign;
    * ``tuner_init_codes``: ``tuner.init_k*`` are the block's codes of the grant cycle;
    * ``load_only_on_improved_done[m]``: ``load[m]`` only in the cycle after a ``done`` with
      ``improved`` for block m while TUNING, with the codes the tuner returned;
    * ``release_from_active[m]``, ``fault_with_release[m]``: the strobes' origin.

    Covers: a block TUNING, a fault, a full FIFO (count = M), a load.
    """
    nb = c.pid_blocks
    tuner = c.tuner
    state = [c.state[m] for m in range(nb)]
    queued = [s == BlockState.QUEUED for s in state]
    tuning_any = c.tuning.any()
    prev_state = [p.past(state[m], f"prev_state{m}") for m in range(nb)]
    prev_tuning_any = p.past(tuning_any, "prev_tuning_any")
    prev_tuner_busy = p.past(tuner.busy, "prev_tuner_busy")
    prev_head = p.past(c.queue[0], "prev_head")
    prev_count = p.past(c.count, "prev_count")
    # Mux, not &: a 1-bit operand of & is zero-extended, not replicated
    prev_load_ok = p.past(Mux(tuner.done & tuner.improved, c.tuning, 0), "prev_load_ok")
    prev_codes = p.past(Cat(tuner.kp, tuner.ki, tuner.kd), "prev_result_codes")
    prev_cur = [p.past(Cat(c.cur_kp[m], c.cur_ki[m], c.cur_kd[m]), f"prev_cur{m}")
                for m in range(nb)]

    p.check("at_most_one_tuning", _at_most_one(c.tuning))
    p.check("fifo_count_is_queued", c.count == _popcount(Cat(*queued)))
    for k in range(nb):
        named_queued = _select([Cat(q) for q in queued], c.queue[k])
        p.implies(f"fifo_entry_queued[{k}]", k < c.count, (c.queue[k] < nb) & named_queued)
        for j in range(k + 1, nb):
            p.implies(f"fifo_entries_distinct[{k},{j}]", j < c.count, c.queue[k] != c.queue[j])
    for m in range(nb):
        entered = (state[m] == BlockState.TUNING) & (prev_state[m] != BlockState.TUNING)
        p.implies(f"tuning_from_fifo_head[{m}]", entered,
                  (prev_state[m] == BlockState.QUEUED) & (prev_head == m) & (prev_count != 0)
                  & ~prev_tuner_busy & ~prev_tuning_any)
        p.implies(f"load_only_on_improved_done[{m}]", c.load[m],
                  prev_load_ok[m] & (Cat(c.load_kp, c.load_ki, c.load_kd) == prev_codes))
        p.implies(f"release_from_active[{m}]", c.release[m],
                  (state[m] == BlockState.IDLE) & (prev_state[m] == BlockState.ACTIVE))
        p.implies(f"fault_with_release[{m}]", c.fault[m], c.release[m])
    p.check("start_with_tuning", tuner.start == (tuning_any & ~prev_tuning_any))
    tuned = _select([Cat(c.tuning[m]) for m in range(nb)], tuner.block)
    p.implies("tuner_block_is_tuning", tuning_any, (tuner.block < nb) & tuned)
    p.implies("tuner_channel_latched", tuning_any, tuner.channel == _select(c.chan, tuner.block))
    p.implies("tuner_init_codes", tuner.start,
              Cat(tuner.init_kp, tuner.init_ki, tuner.init_kd) == _select(prev_cur, tuner.block))
    p.cover("tuning", tuning_any)
    p.cover("fault", c.fault.any())
    p.cover("fifo_full", c.count == nb)
    p.cover("load", c.load.any())


class AllocatorProperties(wiring.Component):
    """The :class:`~hdl.allocator.Allocator` alone, ``request`` and ``release`` free; the
    properties of :func:`allocator_properties`.

    Parameters
    ----------
    channels, pid_blocks : int
        The allocator's size N x M.
    allocator : type
        The allocator class (a mutant of :mod:`tb.verif.mutants` shows the proof can fail).
    """

    def __init__(self, channels, pid_blocks, allocator=Allocator):
        self.dut = allocator(channels, pid_blocks)
        super().__init__({"request": In(channels), "release": In(pid_blocks)})

    def elaborate(self, platform):
        mod = Module()
        mod.submodules.dut = a = self.dut
        mod.d.comb += [a.request.eq(self.request), a.release.eq(self.release)]
        allocator_properties(_Props(mod), a)
        return mod


def _free_tuner_inputs(dut):
    """The wrapper's inputs for the tuner side of ``dut``'s tuner port (``tuner_<name>``):
    free, so the proof covers every tuner, one that breaks the port protocol included."""
    tuner = dut.signature.members["tuner"].signature
    return {f"tuner_{name}": In(member.shape)
            for name, member in tuner.members.items() if member.flow == wiring.In}


def _drive_free_tuner(mod, wrapper, dut):
    """Connect the wrapper's ``tuner_<name>`` inputs to ``dut``'s tuner port."""
    for name in wrapper.signature.members:
        if name.startswith("tuner_"):
            mod.d.comb += getattr(dut.tuner, name[len("tuner_"):]).eq(getattr(wrapper, name))


class ControlBoxProperties(wiring.Component):
    """The :class:`~hdl.control_box.ControlBox` alone, every input free (``assign``,
    ``channel``, ``tick``, ``out_of_band``, the current codes and the tuner's side of the port,
    which need not keep the port protocol); the properties of :func:`control_box_properties`.

    Parameters
    ----------
    channels, pid_blocks : int
        Size N x M.
    gain_bits, t_o, settle, max_retunes : int
        As :class:`~hdl.control_box.ControlBox`. The small defaults (t_o = 3 ticks) keep the
        covers (a fault needs two time-outs) within a short bound; the safety properties do
        not depend on them (:data:`PROPERTY_SETS` proves the default timing too).
    control_box : type
        The control-box class (a mutant of :mod:`tb.verif.mutants`).
    """

    def __init__(self, channels, pid_blocks, gain_bits=4, t_o=3, settle=2, max_retunes=1,
                 control_box=ControlBox):
        self.dut = control_box(channels, pid_blocks, gain_bits, t_o=t_o, settle=settle,
                               max_retunes=max_retunes)
        sig = self.dut.signature
        inputs = {name: In(member.shape) for name, member in sig.members.items()
                  if member.is_port and member.flow == wiring.In}
        inputs.update(_free_tuner_inputs(self.dut))
        super().__init__(inputs)

    def elaborate(self, platform):
        mod = Module()
        mod.submodules.dut = c = self.dut
        _drive_free_tuner(mod, self, c)
        for name in self.signature.members:
            if not name.startswith("tuner_"):
                mod.d.comb += getattr(c, name).eq(getattr(self, name))
        control_box_properties(_Props(mod), c)
        return mod


def core_properties(p, k):
    """Add the properties of the whole :class:`~hdl.core.SwarmPidCore` (``tuner="external"``)
    that join its blocks, for the core ``k``, to the collector ``p``.

    * ``tuner_channel_is_served``: while a block is TUNING, the channel on the tuner port is
      the one on that block's ``select`` (the tuner is told the channel the block serves);
    * ``store_changes_only_on_improved[n]``: channel n's stored codes change (other than by
      reset) only two cycles after a ``done`` with ``improved`` of a tune of channel n, and
      to the codes the tuner returned;
    * ``improved_result_stored[n]``: ... and such a result is always stored;
    * ``switches_show_store[m]``: a block busy in this cycle and the one before shows its
      channel's stored codes on its switches (with the external tuner the candidates never
      reach the switches);
    * ``faulted_not_served``: a channel flagged ``faulted`` is on no block;
    * with ``switch_regs`` (the switch outputs from flip-flops), instead of
      ``switches_show_store``: ``switch_select_is_the_grant_a_cycle_late[m]`` (the switches'
      select is the allocator's of the cycle before), ``switches_show_store_registered[m]``
      (whenever a block's switches connect a channel, in every cycle of it, they show that
      channel's stored codes: no flash of another channel's or of the old codes),
      ``switch_break_before_make[m]`` (a block's switches go from one channel to another only
      through a cycle with none) and ``switch_channel_moves_through_a_gap[i]`` (a channel's
      switches move to another block only through a cycle on none);
    * helpers ``inv_active_is_busy[m]`` (a block not IDLE is busy, not in its assign cycle,
      and its latched channel is the allocator's), ``inv_idle_busy_is_transient[m]`` (busy
      and IDLE only in the assign or the release cycle), ``inv_release_while_busy[m]``.

    Candidate codes in 0..2**B - 1: with ``tuner="external"`` every code register and port is
    B bits wide, so the property holds by construction and is not stated.

    Covers: a store update, a fault flag.
    """
    n, nb = k.channels, k.pid_blocks
    a, c = k.allocator, k.control_box
    tuner = k.tuner
    state = [c.state[m] for m in range(nb)]
    # the reset in the cycle before; init 1: the first cycle follows the power-up "reset",
    # whose store codes the history registers (init 0) do not know
    prev_rst = Signal(reset_less=True, init=1, name="prev_rst")
    p.mod.d.sync += prev_rst.eq(ResetSignal())
    prev_busy = p.past(a.busy, "core_prev_busy")
    # the grants (the allocator's select); the switches show them a cycle late with
    # switch_regs, as they are without
    served = Const(0, n)
    for m in range(nb):
        served = served | a.select[m]
    stores = [Cat(k.store_kp[i], k.store_ki[i], k.store_kd[i]) for i in range(n)]
    result = Cat(tuner.kp, tuner.ki, tuner.kd)
    good = Cat(*[tuner.done & tuner.improved & c.tuning.any() & (tuner.channel == i)
                 for i in range(n)])
    good2 = p.past(p.past(good, "good1"), "good2")
    result2 = p.past(p.past(result, "result1"), "result2")
    tuning_any = c.tuning.any()

    for m in range(nb):
        idle = state[m] == BlockState.IDLE
        p.implies(f"inv_active_is_busy[{m}]", ~idle,
                  a.busy[m] & ~a.assign[m] & (c.chan[m] == a.channel[m]))
        p.implies(f"inv_idle_busy_is_transient[{m}]", a.busy[m] & idle,
                  a.assign[m] ^ c.release[m])
        p.implies(f"inv_release_while_busy[{m}]", c.release[m], a.busy[m] & idle)
        codes = Cat(k.kp[m], k.ki[m], k.kd[m])
        if not k.switch_regs:
            p.implies(f"switches_show_store[{m}]", a.busy[m] & prev_busy[m],
                      codes == _select(stores, a.channel[m]))
    if k.switch_regs:
        _switch_properties(p, k, stores, prev_rst)
    served_by_tuned = _select([a.select[m] for m in range(nb)], tuner.block)
    p.implies("tuner_channel_is_served", tuning_any,
              served_by_tuned == (Const(1, n) << tuner.channel)[:n])
    p.check("faulted_not_served", (k.faulted & served) == 0)
    for i in range(n):
        prev_store = p.past(stores[i], f"prev_store{i}")
        p.implies(f"store_changes_only_on_improved[{i}]", ~prev_rst & (stores[i] != prev_store),
                  good2[i] & (stores[i] == result2))
        p.implies(f"improved_result_stored[{i}]", good2[i], stores[i] == result2)
    p.cover("store_update", good2.any())
    p.cover("faulted", k.faulted.any())


def _switch_properties(p, k, stores, prev_rst):
    """The registered switch outputs of a ``switch_regs`` core (see :func:`core_properties`)."""
    n, nb, a = k.channels, k.pid_blocks, k.allocator
    prev_sel = [p.past(k.select[m], f"prev_switch_select{m}") for m in range(nb)]
    prev_grant = [p.past(a.select[m], f"prev_grant{m}") for m in range(nb)]
    for m in range(nb):
        sel = k.select[m]
        p.implies(f"switch_select_is_the_grant_a_cycle_late[{m}]", ~prev_rst,
                  sel == prev_grant[m])
        chan = Const(0, range(max(n, 2)))
        for i in range(n):
            chan = Mux(sel[i], i, chan)
        p.implies(f"switches_show_store_registered[{m}]", sel.any(),
                  Cat(k.kp[m], k.ki[m], k.kd[m]) == _select(stores, chan))
        p.implies(f"switch_break_before_make[{m}]", sel.any() & prev_sel[m].any(),
                  sel == prev_sel[m])
    for i in range(n):
        now = Cat(*[k.select[m][i] for m in range(nb)])
        before = Cat(*[prev_sel[m][i] for m in range(nb)])
        p.implies(f"switch_channel_moves_through_a_gap[{i}]", now.any() & before.any(),
                  now == before)


class CoreProperties(wiring.Component):
    """The whole core, :class:`~hdl.core.SwarmPidCore` with ``tuner="external"``, with free
    ``out_of_band`` and a free tuner side of the port (every tuner, protocol or not): the
    properties of :func:`allocator_properties`, :func:`control_box_properties` (on the core's
    own allocator and control box) and :func:`core_properties`.

    Parameters
    ----------
    channels, pid_blocks : int
        Size N x M.
    gain_bits, t_o, settle, max_retunes, sample_div, fault_retry, input_sync : int
        As :class:`~hdl.core.SwarmPidCore` (small timing by default, see
        :class:`ControlBoxProperties`). ``input_sync`` defaults to 0 here, not to the class's
        :data:`~hdl.core.DEFAULT_INPUT_SYNC`: the proofs take the plain logic (the
        synchronisers only delay ``out_of_band``, tested cycle by cycle).
    switch_regs : bool
        As :class:`~hdl.core.SwarmPidCore`: the registered switch properties replace
        ``switches_show_store``. False by default here (the ``core`` sets prove the plain core;
        ``core_switch_regs`` passes True), not the class's :data:`~hdl.core.DEFAULT_SWITCH_REGS`.
    core : type
        The core class.
    """

    def __init__(self, channels, pid_blocks, gain_bits=4, t_o=3, settle=2, max_retunes=1,
                 sample_div=1, fault_retry=0, input_sync=0, switch_regs=False,
                 core=SwarmPidCore):
        self.dut = core(channels=channels, pid_blocks=pid_blocks, gain_bits=gain_bits, t_o=t_o,
                        settle=settle, max_retunes=max_retunes, sample_div=sample_div,
                        fault_retry=fault_retry, input_sync=input_sync, tuner="external",
                        switch_regs=switch_regs)
        inputs = {"out_of_band": In(channels)}
        inputs.update(_free_tuner_inputs(self.dut))
        super().__init__(inputs)

    def elaborate(self, platform):
        mod = Module()
        mod.submodules.dut = k = self.dut
        mod.d.comb += k.out_of_band.eq(self.out_of_band)
        _drive_free_tuner(mod, self, k)
        p = _Props(mod)
        allocator_properties(p, k.allocator)
        control_box_properties(p, k.control_box)
        core_properties(p, k)
        return mod


@dataclass(frozen=True)
class PropertySet:
    """One set of properties: how to build its wrapper and how deep to check it.

    Attributes
    ----------
    name : str
    build : callable
        ``build(channels, pid_blocks, **options)`` -> the wrapper component.
    depth : int
        Induction length k of the proof (the basecase checks the first k cycles after reset).
    cover_depth : int
        Bound of the cover run, in cycles (long enough for a fault: two time-outs).
    mutant_option : str
        The wrapper's keyword for a replacement block class (:mod:`tb.verif.mutants`).
    """

    name: str
    build: object
    depth: int
    cover_depth: int
    mutant_option: str


#: The property sets, in the order ``make formal`` runs them, each at the smallest induction
#: length k that proves it (measured: the core's set is not inductive at k = 1, because its
#: store property looks two cycles back through history registers that the first cycle of
#: the induction step leaves unconstrained).
PROPERTY_SETS = {
    "allocator": PropertySet("allocator", AllocatorProperties, 1, 8, "allocator"),
    "control_box": PropertySet("control_box", ControlBoxProperties, 1, 14, "control_box"),
    # the plain core (no synchronisers, unregistered switches), explicitly: the class
    # defaults to the chip's options (hdl.core.DEFAULT_INPUT_SYNC/DEFAULT_SWITCH_REGS)
    "core": PropertySet("core", functools.partial(CoreProperties, input_sync=0,
                                                  switch_regs=False), 2, 16, "core"),
    # the core's switch outputs from flip-flops, as `swarmpid verilog` generates it (without
    # the synchronisers, which only delay out_of_band)
    "core_switch_regs": PropertySet("core_switch_regs",
                                    functools.partial(CoreProperties, input_sync=0,
                                                      switch_regs=True), 2, 16, "core"),
}
#: Sizes (channels, pid_blocks) of ``make formal``: the paper's 3 x 1, a shared 4 x 2 and the
#: largest 16 x 4.
SIZES = ((3, 1), (4, 2), (16, 4))


def build(set_name, channels, pid_blocks, **options):
    """The wrapper component of a property set at a size (``options`` go to its
    constructor)."""
    return PROPERTY_SETS[set_name].build(channels, pid_blocks, **options)


def _task(set_name, channels, pid_blocks, mode, tag=""):
    return f"{set_name}_{channels}x{pid_blocks}_{mode}{tag}"


def prove(set_name, channels, pid_blocks, *, depth=None, root=FORMAL_ROOT, **options):
    """Prove a property set at a size by k-induction; returns a
    :class:`~tb.verif.sby.SbyResult` (``status == "PASS"``: proven)."""
    ps = PROPERTY_SETS[set_name]
    depth = ps.depth if depth is None else depth
    return run_sby(build(set_name, channels, pid_blocks, **options),
                   _task(set_name, channels, pid_blocks, "prove"), root, mode="prove",
                   depth=depth)


def cover(set_name, channels, pid_blocks, *, depth=None, root=FORMAL_ROOT, **options):
    """Reach every cover of a property set at a size within ``depth`` cycles (``PASS``: all
    reached, so the proof is not vacuous)."""
    ps = PROPERTY_SETS[set_name]
    depth = ps.cover_depth if depth is None else depth
    return run_sby(build(set_name, channels, pid_blocks, **options),
                   _task(set_name, channels, pid_blocks, "cover"), root, mode="cover",
                   depth=depth)
