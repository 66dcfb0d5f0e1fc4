"""The bridge harness as a Verilog-convertible component, for the cocotb bridge backends.

:class:`tb.bridge.harness.BridgeHarness` (the Amaranth backend's harness) is an ``Elaboratable``
whose sensor bit player is one ``2 * window``-bit signal, written whole by the bridge with
``ctx.set``. (It was an Amaranth ``Memory`` until the player's per-row writes and VCD rows were
found to be a large part of a run's VCD cost, profiled; the signal reads what the memory
read.)
The Verilog form has the same logic with one difference in where the player's bits live:

* ``player`` is an **input port** of ``2 * window`` bits, word ``k`` (bits ``2k``, ``2k+1`` =
  ``err_bit``, ``ovs_bit`` at tick ``k`` of the window) in the low bits first
  (:func:`tb.bridge.harness.pack_words`). The bridge writes the whole window with one VPI write
  when the window opens (``eval_start``, or the live experiment's ``measure_start``:
  :func:`tb.bridge.harness.window_start`), exactly when the Amaranth backend writes its
  player, and the port holds it until the next window. After the window (``position ==
  window``) the word reads what the memory's read port of the earlier Amaranth harness read
  there: the address is truncated to the memory's address width (word 0 when ``window`` is a
  power of two) and an address beyond the depth reads 0 (Amaranth's simulator; measured).
* ``cycle`` (48 bits, clock cycles since reset) and ``digest`` (the watched core outputs
  concatenated, :func:`tb.bridge.harness.watch_names`) are output ports: the cocotb backend
  waits on a change of ``digest`` and checks its own cycle count against ``cycle``.
* every port of the core except ``err_bit``/``ovs_bit`` (driven inside from the player) is a
  port of the harness with the same name and layout.

The core itself is **not** converted as part of this component: it is an ``Instance`` of the
module :data:`CORE_MODULE`, and :func:`bridge_verilog` appends ``to_verilog(core,
name=CORE_MODULE)``, the core's Verilog exactly as a user gets it. So what runs under Icarus
and Verilator is the user's Verilog of the core inside a small simulation-only wrapper.
"""

from amaranth.hdl import ClockSignal, Instance, Module, ResetSignal, Shape, Signal, Value
from amaranth.lib import wiring
from amaranth.lib.wiring import In, Out

from hdl.core import SwarmPidCore
from hdl.verilog import to_verilog
from tb.bridge.harness import play_window, watched

__all__ = ["BridgeHarnessComponent", "CORE_MODULE", "bridge_verilog", "DRIVEN_INSIDE"]

#: Module name of the core's own Verilog inside the bridge build.
CORE_MODULE = "swarmpid_bridge_core"
#: Core inputs the harness drives itself (from the player).
DRIVEN_INSIDE = ("err_bit", "ovs_bit")


class BridgeHarnessComponent(wiring.Component):
    """:class:`~tb.bridge.harness.BridgeHarness` with the player as a port, around an ``Instance``
    of the core's Verilog (module docstring).

    Parameters
    ----------
    core : SwarmPidCore
        Built with ``tuner="pso"`` and ``fitness="accumulator"``; only its signature and
        parameters are used here (the Verilog of the core is converted separately).
    window : int
        Player depth in ticks (the accumulator's window).

    Attributes
    ----------
    cycle : Out(48)
    digest : Out(width of the watched outputs)
    player : In(2 * window)
    """

    def __init__(self, core, window):
        if not isinstance(core, SwarmPidCore) or core.tuner_kind != "pso" \
                or core.fitness_kind != "accumulator":
            raise ValueError("BridgeHarnessComponent core must be a SwarmPidCore with "
                             "tuner='pso' and fitness='accumulator'")
        self.core = core
        self.window = int(window)
        members = {name: member for name, member in core.signature.members.items()
                   if name not in DRIVEN_INSIDE}
        members["cycle"] = Out(48)
        members["digest"] = Out(len(watched(core)))
        members["player"] = In(2 * self.window)
        self.core_members = [n for n in core.signature.members if n not in DRIVEN_INSIDE]
        super().__init__(members)

    def elaborate(self, platform):
        m = Module()
        core = self.core
        nb = core.pid_blocks
        err = Signal(nb)
        ovs = Signal(nb)
        ports = {"i_clk": ClockSignal("sync"), "i_rst": ResetSignal("sync"),
                 "i_err_bit": err, "i_ovs_bit": ovs}
        for name in self.core_members:
            member = core.signature.members[name]
            prefix = "i_" if member.flow == wiring.In else "o_"
            ports[prefix + name] = Value.cast(getattr(self, name))
        m.submodules.core = Instance(CORE_MODULE, **ports)

        m.d.sync += self.cycle.eq(self.cycle + 1)
        m.d.comb += self.digest.eq(watched(self))
        # The player: its word at the position here, its gating shared with BridgeHarness
        position = Signal(range(self.window + 1))
        word = Signal(2)
        # position == window: BridgeHarness feeds it to a read port of range(window), which
        # keeps the low address bits; an address beyond the depth reads 0
        after = self.window & ((1 << Shape.cast(range(self.window)).width) - 1)
        with m.Switch(position):
            for k in range(self.window):
                with m.Case(k):
                    m.d.comb += word.eq(self.player[2 * k:2 * k + 2])
            if after < self.window:
                with m.Case(self.window):
                    m.d.comb += word.eq(self.player[2 * after:2 * after + 2])
            with m.Default():
                m.d.comb += word.eq(0)
        play_window(m, self, word, position, self.window, err, ovs,
                    start_delay=int(core.switch_regs))
        return m


def bridge_verilog(core, window):
    """``(component, verilog_text_of_the_core)`` for a bridge build.

    The core's text is ``to_verilog(core, name=CORE_MODULE)``; the component (to be converted
    by the caller, usually through :class:`tb.verif.cross_sim.Bundle`) instantiates it.
    """
    core_text = to_verilog(core, name=CORE_MODULE)
    return BridgeHarnessComponent(core, window), core_text
