"""Deliberately broken variants of the core's blocks, to show that the formal proofs of
:mod:`tb.verif.formal` can fail.

Each mutant is the real block with one extra rule added after its own logic (Amaranth lets a
later assignment in the same module override an earlier one), so the mutant differs from the
RTL in exactly that rule. :data:`MUTANTS` lists them with the property set they break, the
assertion that must fail and a size at which the bug is reachable; bounded model checking
(``mode bmc``) finds the counterexample.
"""

from dataclasses import dataclass

from amaranth.hdl import Const, Fragment, Mux

from hdl.allocator import Allocator
from hdl.control_box import BlockState, ControlBox
from hdl.core import SwarmPidCore

__all__ = ["RegrantInReleaseAllocator", "MultiGrantAllocator", "SecondGrantControlBox", "caught",
           "LoadWithoutImprovedControlBox", "LoadWithoutImprovedCore", "FlashingSwitchCore", "Mutant", "MUTANTS",
           "run_mutant"]


def _waiting(a):
    occupied = Const(0, a.channels)
    for b in range(a.pid_blocks):
        occupied = occupied | a.select[b]
    return a.request & ~occupied


def _lowest(value):
    return (value & (~value + 1))[:len(value)]


def _index(onehot, width):
    out = Const(0, width)
    for i in range(len(onehot)):
        out = Mux(onehot[i], i, out)
    return out


class RegrantInReleaseAllocator(Allocator):
    """Re-grants a released block in its release cycle (no break-before-make): a busy block
    whose ``release`` is high takes the lowest waiting channel at once."""

    def elaborate(self, platform):
        m = super().elaborate(platform)
        waiting = _waiting(self)
        pick = _lowest(waiting)
        for b in range(self.pid_blocks):
            with m.If(self.busy[b] & self.release[b] & waiting.any()):
                m.d.sync += [self.select[b].eq(pick), self.assign[b].eq(1),
                             self.channel[b].eq(_index(pick, len(self.channel[b])))]
        return m


class MultiGrantAllocator(Allocator):
    """A picker that grants every waiting channel to a free block 0 at once (what a
    metastable request seen differently by two flops can do to a lowest-one picker: select =
    0b011, two sensor nets shorted through one block's multiplexer)."""

    def elaborate(self, platform):
        m = super().elaborate(platform)
        waiting = _waiting(self)
        with m.If(~self.busy[0] & waiting.any()):
            m.d.sync += [self.select[0].eq(waiting), self.assign[0].eq(1)]
        return m


class SecondGrantControlBox(ControlBox):
    """Grants the tuner to the FIFO's head while another block is still TUNING (the grant
    ignores "no block TUNING"): a second tuner grant."""

    def elaborate(self, platform):
        m = super().elaborate(platform)
        for i in range(self.pid_blocks):
            with m.If((self.state[i] == BlockState.QUEUED) & (self.queue[0] == i)
                      & (self.count != 0) & ~self.tuner.busy & self.tuning.any()):
                m.d.sync += [self.state[i].eq(BlockState.TUNING), self.tuner.start.eq(1),
                             self.tuner.block.eq(i)]
        return m


class LoadWithoutImprovedControlBox(ControlBox):
    """Installs the tuner's result on every ``done``, improved or not (no "do no harm")."""

    def elaborate(self, platform):
        m = super().elaborate(platform)
        for i in range(self.pid_blocks):
            with m.If(self.tuning[i] & self.tuner.done):
                m.d.sync += [self.load[i].eq(1), self.load_kp.eq(self.tuner.kp),
                             self.load_ki.eq(self.tuner.ki), self.load_kd.eq(self.tuner.kd)]
        return m


class LoadWithoutImprovedCore(SwarmPidCore):
    """The core with :class:`LoadWithoutImprovedControlBox` in place of its control box
    (the core builds its control box in its constructor; the mutant swaps it before
    elaboration, with the same parameters)."""

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        c = self.control_box
        # elaborated once so that Amaranth does not warn that the replaced block went unused
        Fragment.get(c, None)
        self._control = LoadWithoutImprovedControlBox(
            c.channels, c.pid_blocks, c.gain_bits, t_o=c.t_o, settle=c.settle,
            max_retunes=c.max_retunes)


class FlashingSwitchCore(SwarmPidCore):
    """The core with registered switches (``switch_regs``) that register the gain registers'
    present codes instead of the codes they take: in a block's assign cycle, and in the cycle
    that installs a tune's result, the switches then show the codes of before."""

    def _shown_codes(self, reg):
        return (reg.kp, reg.ki, reg.kd)


@dataclass(frozen=True)
class Mutant:
    """A broken variant and what must catch it.

    Attributes
    ----------
    name : str
    property_set : str
        Key of :data:`tb.verif.formal.PROPERTY_SETS` whose wrapper takes the mutant.
    cls : type
        The mutant class (passed as the wrapper's ``allocator``, ``control_box`` or ``core``).
    size : (int, int)
        Channels x blocks at which the bug is reachable.
    must_fail : tuple of str
        Assertions of which at least one must fail (others may fail too): BMC stops in the
        first failing cycle, and which assertion a bug breaks first depends on the trace.
    depth : int
        BMC bound in cycles, enough to reach the bug.
    options : tuple of (str, object)
        Further keywords of the property set's wrapper.
    """

    name: str
    property_set: str
    cls: type
    size: tuple
    must_fail: str
    depth: int
    options: tuple = ()


#: The mutants ``make formal`` and the tests run.
MUTANTS = (
    Mutant("regrant_in_release_cycle", "allocator", RegrantInReleaseAllocator, (3, 1),
           ("break_before_make",), 6),
    Mutant("multi_grant_picker", "allocator", MultiGrantAllocator, (3, 1),
           ("one_channel_per_block",), 6),
    Mutant("second_tuner_grant", "control_box", SecondGrantControlBox, (4, 2),
           ("at_most_one_tuning", "tuning_from_fifo_head"), 12),
    Mutant("load_without_improved", "core", LoadWithoutImprovedCore, (3, 1),
           ("store_changes_only_on_improved", "load_only_on_improved_done"), 14),
    Mutant("switches_flash_old_codes", "core_switch_regs", FlashingSwitchCore, (3, 1),
           ("switches_show_store_registered",), 8),
)


def run_mutant(mutant, root=None):
    """Bounded model check of the property set with the mutant in place; returns the
    :class:`~tb.verif.sby.SbyResult` (``FAIL`` with ``mutant.must_fail`` among
    ``failed``: the proof catches the bug)."""
    from .formal import FORMAL_ROOT, PROPERTY_SETS, build
    from .sby import run_sby
    ps = PROPERTY_SETS[mutant.property_set]
    design = build(mutant.property_set, *mutant.size, **{ps.mutant_option: mutant.cls},
                   **dict(mutant.options))
    return run_sby(design, f"mutant_{mutant.name}", FORMAL_ROOT if root is None else root,
                   mode="bmc", depth=mutant.depth)


def caught(mutant, result):
    """True when ``result`` is a FAIL that names one of ``mutant.must_fail`` (or one of its
    indexed instances, ``name[...]``)."""
    return result.status == "FAIL" and any(
        f == name or f.startswith(name + "[") for f in result.failed for name in mutant.must_fail)
