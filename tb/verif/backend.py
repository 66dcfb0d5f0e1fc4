"""The small simulation interface every testbench is written against.

A testbench is an ``async def bench(be)`` that only uses :class:`SimBackend`: it drives inputs
with :meth:`~SimBackend.set`, reads outputs with :meth:`~SimBackend.get` and advances time with
:meth:`~SimBackend.tick`. The same testbench then runs on Amaranth's simulator
(:class:`AmaranthBackend`, here) and on the generated Verilog under cocotb (Icarus Verilog or
Verilator), which is how the project shows that the Verilog behaves as the Amaranth model.

Ports are named as in the generated Verilog: the signature member's path joined with ``__``
(``out_of_band``, ``select``, ``tuner__start``). Values are plain non-negative integers; members
with an array layout (``select``, ``kp``, ``state``...) are read packed, element 0 in the low
bits, and :func:`unpack` splits them.
"""

import abc

from amaranth.hdl import Value
from amaranth.lib import wiring
from amaranth.sim import Simulator

from tb.verif.pysim_memory import skip_empty_writes

__all__ = ["SimBackend", "AmaranthBackend", "unpack", "port_map"]


def unpack(value, width, count):
    """Split a packed array port into ``count`` elements of ``width`` bits, element 0 first.

    >>> unpack(0b10_01_11, 2, 3)
    [3, 1, 2]
    """
    mask = (1 << width) - 1
    return [(value >> (width * i)) & mask for i in range(count)]


def port_map(component):
    """``{verilog_port_name: (value, is_input)}`` for a component's signature members."""
    ports = {}
    for path, member, value in component.signature.flatten(component):
        ports["__".join(map(str, path))] = (Value.cast(value), member.flow == wiring.In)
    return ports


class SimBackend(abc.ABC):
    """What a testbench may do to the design under test.

    Timing contract (both implementations keep it): :meth:`set` takes effect before the next
    clock edge; after ``await tick(n)`` returns, :meth:`get` shows the values settled after the
    ``n``-th edge. :attr:`cycle` counts edges since the testbench started.
    """

    cycle = 0

    @abc.abstractmethod
    def get(self, name):
        """Value of port ``name`` (an int)."""

    @abc.abstractmethod
    def set(self, name, value):
        """Drive input port ``name`` with ``value`` (an int)."""

    @abc.abstractmethod
    async def tick(self, count=1):
        """Advance ``count`` clock cycles."""

    async def run_until(self, predicate, timeout, step=1):
        """Tick ``step`` cycles at a time until ``predicate()`` is true; return the cycles spent.

        Raises
        ------
        TimeoutError
            If ``predicate()`` is still false after ``timeout`` cycles.
        """
        spent = 0
        while not predicate():
            if spent >= timeout:
                raise TimeoutError(f"condition not met within {timeout} cycles "
                                   f"(at cycle {self.cycle})")
            await self.tick(step)
            spent += step
        return spent

    #: ``{port name: backend-specific handle}``, filled by the implementation.
    _ports = {}
    #: What the design is called in error messages.
    design_name = "this design"

    def has_port(self, name):
        return name in self.ports

    @property
    def ports(self):
        """The names of all ports."""
        return list(self._ports)

    def _port(self, name):
        try:
            return self._ports[name]
        except KeyError:
            raise KeyError(f"no port {name!r} on {self.design_name}") from None


class AmaranthBackend(SimBackend):
    """:class:`SimBackend` on Amaranth's Python simulator.

    Parameters
    ----------
    dut : wiring.Component
        The design under test (its signature gives the port names).
    clock_period : float
        Seconds per clock cycle, for the VCD's time axis.

    Examples
    --------
    >>> from hdl.lfsr import Lfsr
    >>> async def bench(be):
    ...     be.set("enable", 1)
    ...     await be.tick(3)
    ...     return be.get("value")
    >>> AmaranthBackend(Lfsr(4, seed=1)).run(bench)
    3
    """

    def __init__(self, dut, clock_period=1e-6):
        self.dut = dut
        self.clock_period = clock_period
        self._ports = port_map(dut)
        self.design_name = type(dut).__name__
        self._ctx = None
        self.cycle = 0

    def get(self, name):
        return self._ctx.get(self._port(name)[0])

    def set(self, name, value):
        sig, is_input = self._port(name)
        if not is_input:
            raise ValueError(f"port {name!r} is an output and cannot be driven")
        self._ctx.set(sig, value)

    async def tick(self, count=1):
        if count == 1:
            await self._ctx.tick()
        else:
            await self._ctx.tick().repeat(count)
        self.cycle += count

    def run(self, bench, vcd=None, traces=()):
        """Run ``bench(self)`` to completion; return what it returns.

        Parameters
        ----------
        bench : async callable
            The testbench.
        vcd : str, optional
            Path of a VCD file to write (Amaranth's writer: digital signals only).
        traces : sequence of Value
            Extra signals for the VCD.
        """
        result = {}

        async def wrapper(ctx):
            self._ctx = ctx
            self.cycle = 0
            result["value"] = await bench(self)

        skip_empty_writes()      # a disabled write port costs nothing (pysim_memory)
        sim = Simulator(self.dut)
        sim.add_clock(self.clock_period)
        sim.add_testbench(wrapper)
        if vcd is not None:
            with sim.write_vcd(vcd, traces=list(traces)):
                sim.run()
        else:
            sim.run()
        return result.get("value")
