"""``BoardPins``: a :class:`~hdl.board_top.BoardTop` on a board's pins (the build's top level).

The platform supplies the board clock and the ``sync`` domain's reset: Amaranth's iCE40
platforms hold ``sync`` in reset for 15 us after configuration (the iCE40 block RAMs read as
zero for ~3 us after it), and when the board names a reset button (``default_rst``) OR it in
through a :class:`~amaranth.lib.cdc.ResetSynchronizer`. This block only attaches the wrapper's
bit vectors to the resources that the build added to the platform, one pin per bit.
"""

from amaranth.hdl import Elaboratable, Module
from amaranth.lib import io

__all__ = ["BoardPins", "IN_RESOURCE", "OUT_RESOURCE", "STROBE_RESOURCE", "LED_RESOURCE",
           "UART_RESOURCE"]

#: Platform resource names, one resource number per bit: ``comparator`` i carries
#: ``BoardTop.comparators[i]``, ``switch`` j ``BoardTop.switches[j]``, ``sample_clock`` m
#: ``BoardTop.strobes[m]``, ``led`` k the board's k-th LED (the board's own resource).
IN_RESOURCE = "comparator"
OUT_RESOURCE = "switch"
STROBE_RESOURCE = "strobe"
LED_RESOURCE = "led"
#: The board's own serial port (its USB bridge): ``BoardTop.uart_tx`` drives its ``tx``.
UART_RESOURCE = "uart"


class BoardPins(Elaboratable):
    """Attach a :class:`~hdl.board_top.BoardTop` to platform resources.

    Parameters
    ----------
    top : hdl.board_top.BoardTop
        The wrapper; its ``comparators``, ``switches`` and ``leds`` bits go to resources
        ``IN_RESOURCE`` 0.., ``OUT_RESOURCE`` 0.. and ``LED_RESOURCE`` 0.. of the platform,
        its ``strobes`` to ``STROBE_RESOURCE`` 0...

    Notes
    -----
    Elaborating needs a platform that has those resources (``platform.add_resources``); the
    pins are plain buffers, so the comparators' only synchronisers are the core's own
    (``input_sync``), which the wrapper insists on.
    """

    def __init__(self, top):
        self.top = top

    def elaborate(self, platform):
        if platform is None:
            raise ValueError("BoardPins needs a platform (it places the wrapper on its pins)")
        m = Module()
        m.submodules.top = top = self.top
        for i in range(len(top.comparators)):
            buf = io.Buffer("i", platform.request(IN_RESOURCE, i, dir="-"))
            m.submodules[f"comparator_{i}"] = buf
            m.d.comb += top.comparators[i].eq(buf.i)
        for i in range(len(top.switches)):
            buf = io.Buffer("o", platform.request(OUT_RESOURCE, i, dir="-"))
            m.submodules[f"switch_{i}"] = buf
            m.d.comb += buf.o.eq(top.switches[i])
        for i in range(len(top.strobes)):
            buf = io.Buffer("o", platform.request(STROBE_RESOURCE, i, dir="-"))
            m.submodules[f"strobe_{i}"] = buf
            m.d.comb += buf.o.eq(top.strobes[i])
        for i in range(len(getattr(top, "leds", ()))):
            # the board's LED resources carry their polarity (PinsN for active-low LEDs)
            buf = io.Buffer("o", platform.request(LED_RESOURCE, i, dir="-"))
            m.submodules[f"led_{i}"] = buf
            m.d.comb += buf.o.eq(top.leds[i])
        if hasattr(top, "uart_tx"):
            uart = platform.request(UART_RESOURCE, 0, dir="-")
            m.submodules.uart_tx = buf = io.Buffer("o", uart.tx)
            m.d.comb += buf.o.eq(top.uart_tx)
        return m
