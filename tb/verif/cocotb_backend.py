""":class:`~tb.verif.backend.SimBackend` over a cocotb 2 ``dut`` handle (Icarus Verilog, Verilator).

The testbenches of :mod:`tb.verif.testbenches` run unchanged on the generated Verilog through
this backend. Ports have the same names as on :class:`~tb.verif.backend.AmaranthBackend` (the
Verilog port names: signature paths joined with ``__``), optionally behind a prefix when several
designs share one toplevel (:mod:`tb.verif.cross_sim`); values are plain ints, arrays packed.

Timing (the ``SimBackend`` contract). The clock is cocotb's :class:`~cocotb.clock.Clock` on
``clk`` with a 50 % duty cycle (its C implementation on every simulator, see
:class:`CocotbSession`); rising edges are the active edges of the design. The testbench
runs at falling edges: there all values are settled from the rising edge half a period before,
and what :meth:`CocotbBackend.set` writes there takes effect long before the next rising edge.
``await tick(n)`` returns at the falling edge after ``n`` more rising edges. One or two cycles
are counted edge by edge; longer jumps use one :class:`~cocotb.triggers.Timer` to the middle of
the high phase before the target falling edge (never onto an edge, so there is no race with the
clock's own update in that time step) and then wait for that falling edge, so ``tick(n)`` costs
two Python wake-ups whatever ``n`` is. Every tick checks the simulation time against the number
of periods it should have taken.

Reads. Outputs are read from the simulator. Inputs read back the value last set: a cocotb
write is applied in a later phase of the current time step, so reading the handle would still
show the old value, while Amaranth's ``ctx.set`` is visible at once. Outputs that depend
combinationally on inputs set in the same cycle would therefore show the new value only after
the next tick; no port of the core's blocks does (their outputs are registered), and
:class:`~tb.verif.drivers.CachedBackend` relies on the same property.

X and Z: the rule. Values are never resolved silently. Reading a port that is not all 0/1
raises :class:`UnresolvedValueError` naming the port, the value and the cycle. To give the design
a defined state before the first sample, :meth:`CocotbSession.start`

1. drives every input of every design to 0 at time 0 (an undriven input reads Z in Icarus);
2. on four-state simulators (Icarus), pulses the generator's combinational trigger registers:
   Yosys' Verilog backend makes every ``always @*`` block depend on a register
   ``$auto$verilog_backend...`` initialised to 0, meant to run each block once at time 0; Icarus
   11 does not schedule an event for that initialiser, so a block whose other inputs never
   change (for example a decoder of an FSM register that stays in its reset state) keeps its
   outputs at X. Writing 1 and then 0 to those registers runs every such block once, which is
   what the generator intends (and what SystemVerilog ``always_comb`` does by definition); the
   logic of the blocks does not look at the register (``if (trigger) begin end``);
3. holds ``rst`` high over one rising edge (every register takes its reset value, which equals
   its initial value, so the state equals Amaranth's at time 0), releases it at the next falling
   edge, and then checks that no output of any design reads X or Z; if one does, it raises
   :class:`UnresolvedValueError` listing them, because that is a real defect of the Verilog (or
   of this procedure), not something to map to 0.

Cycle 0 of a testbench is that falling edge; :meth:`CocotbSession.reset` starts another
testbench with another reset cycle. A reset restores registers, not memories: a design with a
RAM (the PSO tuner's particle memory) keeps its contents from one testbench to the next in one
simulator process, so a testbench that depends on the RAM's initial contents must run in a
process of its own (``CrossSim.run([job])``).
"""

import cocotb
from cocotb.clock import Clock
from cocotb.simtime import convert, get_sim_time
from cocotb.triggers import FallingEdge, RisingEdge, Timer

from tb.verif.backend import SimBackend

__all__ = ["CocotbSession", "CocotbBackend", "UnresolvedValueError", "is_four_state"]

#: Name fragment of the registers that Yosys' Verilog backend puts into every ``always @*``.
YOSYS_COMB_TRIGGER = "$auto$verilog_backend"


class UnresolvedValueError(RuntimeError):
    """A port reads X or Z (see the module docstring for the rule)."""


def is_four_state():
    """True on simulators with X/Z (everything but Verilator, which is two-state)."""
    return "verilator" not in (cocotb.SIM_NAME or "").lower()


def _find_triggers(handle, depth=0, found=None):
    """The Yosys comb trigger registers in ``handle``'s hierarchy."""
    found = [] if found is None else found
    for child in handle:
        name = child._name
        if YOSYS_COMB_TRIGGER in name:
            found.append(child)
        elif type(child).__name__ == "HierarchyObject" and depth < 32:
            _find_triggers(child, depth + 1, found)
    return found


def _read(handle):
    """``(int or None, binstr)``: None when the value has X/Z (or any non-0/1 state)."""
    s = str(handle.value)
    if s.strip("01"):
        return None, s
    return int(s, 2), s


class CocotbSession:
    """Clock, reset and start-up of one cocotb toplevel (shared by all backends on it).

    Parameters
    ----------
    dut : cocotb.handle.HierarchyObject
        The toplevel (``cocotb.top``).
    period_ns : int
        Clock period; must be a multiple of 4 time steps (the long-tick jump lands a quarter
        period before a falling edge).
    clock, reset : str
        Names of the clock and the synchronous active-high reset (Amaranth's ``clk``/``rst``).
    kick_comb : bool or "auto"
        Step 2 of the start-up (module docstring); ``"auto"``: on four-state simulators.
    clock_impl : {"gpi", "py"}
        cocotb's clock in C (``"gpi"``, default) or as a Python task. cocotb picks ``"py"`` on
        Icarus unless ``COCOTB_TRUST_INERTIAL_WRITES`` is set, because Icarus may order a
        zero-delay VPI write freely against events already pending in that time step
        (iverilog issue 223). That matters for a write in the time step of an active edge;
        here the testbench writes only at falling edges, half a period away from any rising
        edge, so the C clock is safe, and it makes Icarus about 2.5 times faster (measured
        by ``benchmarks/bench_backends.py``; the cross-simulation tests show the streams
        unchanged).
    """

    def __init__(self, dut, period_ns=10, clock="clk", reset="rst", kick_comb="auto",
                 clock_impl="gpi"):
        self.dut = dut
        self.clk = getattr(dut, clock)
        self.rst = getattr(dut, reset) if reset else None
        self.period_ns = period_ns
        self.period_steps = convert(period_ns, "ns", to="step")
        if self.period_steps % 4:
            raise ValueError(f"CocotbSession period_ns must be a multiple of 4 simulator "
                             f"steps, not {period_ns} ns ({self.period_steps} steps)")
        self.kick_comb = is_four_state() if kick_comb == "auto" else bool(kick_comb)
        self.clock_impl = clock_impl
        self.inputs = []
        self.outputs = []
        self.started = False
        self.t0 = None
        self.triggers_kicked = 0

    def _drive_inputs(self):
        for h in self.inputs:
            h.value = 0

    def _check_resolved(self, when):
        bad = []
        for name, h in self.outputs:
            v, s = _read(h)
            if v is None:
                bad.append(f"{name}={s}")
        if bad:
            raise UnresolvedValueError(
                f"{when}: outputs read X/Z after all inputs were driven and the design was "
                f"reset: {', '.join(bad)} (the Verilog leaves them undefined)")

    async def start(self, inputs, outputs):
        """Start-up at time 0 (module docstring); returns at the falling edge of cycle 0.

        Parameters
        ----------
        inputs, outputs : list of str
            Full handle names of every design input (driven to 0) and output (checked).
        """
        if self.started:
            raise RuntimeError("CocotbSession.start() called twice")
        self.inputs = [getattr(self.dut, n) for n in inputs]
        self.outputs = [(n, getattr(self.dut, n)) for n in outputs]
        self._drive_inputs()
        self.clk.value = 0
        if self.rst is not None:
            self.rst.value = 1
        if self.kick_comb:
            triggers = _find_triggers(self.dut)
            for t in triggers:
                t.value = 1
            await Timer(1, "step")
            for t in triggers:
                t.value = 0
            self.triggers_kicked = len(triggers)
        await Timer(1, "step")
        # Clock low first: the first rising edge comes half a period after the start.
        Clock(self.clk, self.period_ns, "ns", impl=self.clock_impl).start(start_high=False)
        await RisingEdge(self.clk)
        await FallingEdge(self.clk)
        if self.rst is not None:
            self.rst.value = 0
        self.started = True
        self._check_resolved("after reset")
        self.t0 = get_sim_time("step")

    async def reset(self):
        """Start a new testbench: inputs to 0, ``rst`` over one rising edge, back at a falling
        edge (cycle 0 of the next testbench)."""
        self._drive_inputs()
        if self.rst is not None:
            self.rst.value = 1
        await FallingEdge(self.clk)
        if self.rst is not None:
            self.rst.value = 0
        self.t0 = get_sim_time("step")

    def backend(self, ports, prefix=""):
        """A :class:`CocotbBackend` for one design on this toplevel."""
        return CocotbBackend(self, ports, prefix)


class CocotbBackend(SimBackend):
    """:class:`SimBackend` on one design of a cocotb toplevel.

    Parameters
    ----------
    session : CocotbSession
    ports : dict
        ``{name: (width, is_input)}`` (as :func:`tb.verif.backend.port_map` gives, widths as ints):
        the design's ports, without the prefix.
    prefix : str
        Prepended to every port name to find the handle.

    Raises
    ------
    ValueError
        If a handle's width differs from ``ports`` (the Verilog and the Python side disagree
        on the design).
    """

    def __init__(self, session, ports, prefix=""):
        self.session = session
        self.prefix = prefix
        self._ports = {}
        self._driven = {}
        for name, (width, is_input) in ports.items():
            h = getattr(session.dut, prefix + name)
            if len(h) != width:
                raise ValueError(f"port {prefix + name} is {len(h)} bits wide in the "
                                 f"simulator, {width} in the design")
            self._ports[name] = (h, width, bool(is_input))
            if is_input:
                self._driven[name] = 0       # CocotbSession drives every input to 0
        self.cycle = 0
        if session.t0 is None:
            raise RuntimeError("CocotbBackend needs a started session (await session.start())")
        # Cycle 0 is the falling edge at which the session started or was last reset: make
        # the backend right after start()/reset().
        self._t0 = session.t0

    def get(self, name):
        h, width, is_input = self._port(name)
        if is_input:
            return self._driven[name]
        v, s = _read(h)
        if v is None:
            raise UnresolvedValueError(f"port {self.prefix + name} reads {s!r} in cycle "
                                       f"{self.cycle}")
        return v

    def set(self, name, value):
        h, width, is_input = self._port(name)
        if not is_input:
            raise ValueError(f"port {name!r} is an output and cannot be driven")
        value = int(value)
        if not 0 <= value < (1 << width):
            raise ValueError(f"value {value} does not fit port {name!r} ({width} bits)")
        h.value = value
        self._driven[name] = value

    async def tick(self, count=1):
        s = self.session
        if count <= 2:
            for _ in range(count):
                await FallingEdge(s.clk)
        else:
            await Timer(count * s.period_steps - s.period_steps // 4, "step")
            await FallingEdge(s.clk)
        self.cycle += count
        now = get_sim_time("step")
        if now != self._t0 + self.cycle * s.period_steps:
            raise RuntimeError(f"cycle {self.cycle}: simulation time {now} steps is not "
                               f"{self.cycle} clock periods after the start of the testbench "
                               f"({self._t0} + {self.cycle} x {s.period_steps})")
