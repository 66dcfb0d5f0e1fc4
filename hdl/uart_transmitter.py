"""``UartTransmitter``: 8N1 serial output for the prototype's tune reports, with its software
reference (the frame of a byte, and a decoder of a sampled line).

The board's USB bridge (the iCEBreaker's FTDI channel B, the HX8K breakout's FT2232H) turns the
line into a serial port on the lab's computer, so tune reports need no extra hardware.
"""

from amaranth.hdl import Module, Signal
from amaranth.lib import wiring
from amaranth.lib.wiring import In, Out

from .validation import check_int

__all__ = ["UartTransmitter", "uart_frame", "uart_decode"]


def uart_frame(byte):
    """The line levels of one 8N1 frame, one entry per bit time: start (0), eight data bits
    LSB first, stop (1).

    >>> uart_frame(0x41)
    [0, 1, 0, 0, 0, 0, 0, 1, 0, 1]
    """
    byte = check_int("uart_frame", "byte", byte, 0, 255)
    return [0] + [(byte >> i) & 1 for i in range(8)] + [1]


def uart_decode(samples, divisor):
    """Bytes of a sampled 8N1 line (one sample per clock, ``divisor`` clocks per bit), read as
    a receiver does: a falling edge starts a frame, each bit is sampled in the middle of its
    bit time.

    Raises
    ------
    ValueError
        On a frame whose stop bit is low (a framing error), naming the sample index.

    >>> line = [1] * 3 + [b for b in uart_frame(0x41) for _ in range(4)] + [1] * 2
    >>> uart_decode(line, 4)
    b'A'
    """
    out = bytearray()
    i, n = 1, len(samples)
    while i < n:
        if samples[i - 1] and not samples[i]:
            mid = i + divisor // 2
            if mid + 9 * divisor >= n:
                break
            bits = [samples[mid + k * divisor] for k in range(10)]
            if bits[0]:
                i += 1            # a glitch, not a start bit
                continue
            if not bits[9]:
                raise ValueError(f"uart_decode: framing error in the frame starting at sample "
                                 f"{i} (stop bit low)")
            out.append(sum(b << k for k, b in enumerate(bits[1:9])))
            i = mid + 9 * divisor
        i += 1
    return bytes(out)


class UartTransmitter(wiring.Component):
    """8N1 transmitter with a valid/ready byte input.

    Parameters
    ----------
    divisor : int
        Clocks per bit, 2..65535 (12 MHz / 115 200 baud: 104, a 0.16 % rate error).

    Attributes
    ----------
    data : In(8)
        The byte to send, read in the cycle ``valid`` and ``ready`` are both high.
    valid : In(1)
        ``data`` holds a byte to send.
    ready : Out(1)
        The transmitter takes a byte in this cycle (high while the line is idle).
    tx : Out(1)
        The serial line: high when idle, then :func:`uart_frame` of each byte, each bit for
        ``divisor`` clocks, frames back to back. Registered.

    Raises
    ------
    TypeError, ValueError
        For a ``divisor`` that is not an integer in 2..65535.
    """

    def __init__(self, divisor):
        self.divisor = check_int("UartTransmitter", "divisor", divisor, 2, 65535)
        super().__init__({"data": In(8), "valid": In(1), "ready": Out(1), "tx": Out(1, init=1)})

    def elaborate(self, platform):
        m = Module()
        shift = Signal(10, init=(1 << 10) - 1)    # stop, data[7..0], start: sent LSB first
        bits_left = Signal(range(11))
        timer = Signal(range(self.divisor))
        m.d.comb += self.ready.eq(bits_left == 0)
        with m.If(bits_left == 0):
            with m.If(self.valid):
                m.d.sync += [shift.eq((1 << 9) | (self.data << 1)), bits_left.eq(10),
                             timer.eq(self.divisor - 1), self.tx.eq(0)]
        with m.Elif(timer != 0):
            m.d.sync += timer.eq(timer - 1)
        with m.Else():
            # the bit time is over: the next bit, or idle after the stop bit
            m.d.sync += [shift.eq(shift >> 1), bits_left.eq(bits_left - 1),
                         timer.eq(self.divisor - 1), self.tx.eq(shift[1] | (bits_left == 1))]
        return m
