"""Simulation-only wrapper around :class:`~hdl.core.SwarmPidCore` for the mixed-signal bridge.

Two things the bridge needs that the chip does not have:

* a free-running ``cycle`` counter, so a testbench woken by a signal change knows the time
  (Amaranth 0.5 has no public "now");
* a *sensor bit player*: a memory the bridge fills with the 1-bit sensor streams of one whole
  evaluation window (computed in one vectorised call on the analog side), read out by the
  harness on every sample of the window without a Python wake-up per tick. This is what lets a
  window cost one wake-up instead of ``W``.

The player is indexed by the number of ticks since the last ``eval_start``; its output drives
``err_bit``/``ovs_bit`` of the block under evaluation. Nothing here is part of the chip: the
generated Verilog is the core's alone.
"""

from amaranth.hdl import Cat, Elaboratable, Module, Signal, Value
from amaranth.lib.memory import Memory

__all__ = ["BridgeHarness"]


class BridgeHarness(Elaboratable):
    """The core plus a cycle counter and a sensor bit player.

    Parameters
    ----------
    core : SwarmPidCore
        Built with ``tuner="pso"`` and ``fitness="accumulator"``.
    window : int
        Player depth in ticks (the accumulator's window).

    Attributes
    ----------
    cycle : Signal(48)
        Clock cycles since reset.
    player : Memory
        ``window`` words of 2 bits: bit 0 = ``err_bit``, bit 1 = ``ovs_bit`` at that tick of
        the window. The bridge writes ``player.data[i]`` with ``ctx.set``.
    position : Signal
        Ticks of the current window already played.
    digest : Signal
        The concatenation of every core output that drives the analog side (:attr:`WATCH`).
        The bridge waits on a change of this one signal: Amaranth 0.5 breaks a wait on several
        ``changed()`` signals that change in different delta cycles of one time step.
    """

    #: Core outputs whose change the analog side must see.
    WATCH = ("select", "kp", "ki", "kd", "state", "eval_start", "cand_strobe", "tuner_busy")

    def __init__(self, core, window):
        self.core = core
        self.window = window
        self.cycle = Signal(48)
        self.player = Memory(shape=2, depth=window, init=[])
        self.position = Signal(range(window + 1))
        width = sum(len(Value.cast(getattr(core, name))) for name in self.WATCH)
        self.digest = Signal(width)

    def elaborate(self, platform):
        m = Module()
        core = self.core
        m.submodules.core = core
        m.submodules.player = self.player
        rd = self.player.read_port(domain="comb")
        m.d.sync += self.cycle.eq(self.cycle + 1)
        m.d.comb += self.digest.eq(Cat(*(Value.cast(getattr(core, name))
                                         for name in self.WATCH)))
        sample = core.tick.bit_select(core.eval_channel, 1)
        m.d.comb += rd.addr.eq(self.position)
        # Same timing as the FitnessAccumulator: the window opens the cycle after eval_start and
        # each following sample tick consumes one word.
        with m.If(core.eval_start):
            m.d.sync += self.position.eq(0)
        with m.Elif(sample & (self.position < self.window)):
            m.d.sync += self.position.eq(self.position + 1)
        for j in range(core.pid_blocks):
            with m.If(core.tuning[j]):
                m.d.comb += [core.err_bit[j].eq(rd.data[0]), core.ovs_bit[j].eq(rd.data[1])]
        return m
