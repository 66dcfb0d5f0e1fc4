"""``TuneReporter``: one ASCII line per finished tune on a serial line (the prototype's UART
tune report), with its software reference :func:`tune_report_line`.

The line, in hexadecimal digits (a fixed length for a core, so a terminal shows aligned
columns)::

    T1 F002E>0013 K536 +\\r\\n

``T`` and the channel; ``F`` the fitness of the channel's codes before the tune (the tuner's
baseline), ``>`` the best fitness found (a count, lower is better); ``K`` the result's Kp, Ki,
Kd codes; ``+`` if the tuner found codes better than the start codes (the control box installs
them), ``-`` if not; then ``!`` instead of the space when at least one earlier tune ended while
a line was still being sent and was not reported (tunes take seconds, a line ~2 ms at 115 200
baud, so this means a misconfigured divisor). A core with more than 4 gain bits or 16-bit
fitness gets more digits per field (``ceil(bits / 4)``).
"""

from amaranth.hdl import Array, Cat, Const, Module, Signal
from amaranth.lib import wiring
from amaranth.lib.wiring import In, Out

from .uart_transmitter import UartTransmitter
from .validation import check_int

__all__ = ["TuneReporter", "tune_report_line"]


def _digits(bits):
    return max(1, -(-bits // 4))


def tune_report_line(channel, init_fitness, best_fitness, codes, improved, overrun=False, *,
                     gain_bits=4, fitness_bits=16):
    """The bytes :class:`TuneReporter` sends for one tune.

    >>> tune_report_line(1, 46, 19, (5, 3, 6), True)
    b'T1 F002E>0013 K536 +\\r\\n'
    """
    f, k = _digits(fitness_bits), _digits(gain_bits)
    text = (f"T{channel:X} F{init_fitness:0{f}X}>{best_fitness:0{f}X} K"
            + "".join(f"{c:0{k}X}" for c in codes)
            + ("!" if overrun else " ") + ("+" if improved else "-") + "\r\n")
    return text.encode("ascii")


class TuneReporter(wiring.Component):
    """Watches the core's tuner and sends :func:`tune_report_line` when a tune ends.

    A tune ends when ``tuner_busy`` falls; the line reports ``eval_channel``,
    ``init_fitness``, ``best_fitness``, ``result_k*`` and ``improved`` as the core holds them
    after the tune, latched in the cycle after the fall.

    Parameters
    ----------
    gain_bits : int
        B of the core, 1..8.
    fitness_bits : int
        Width of the core's fitness values, 1..32.
    divisor : int
        Clocks per bit of the serial line (:class:`~hdl.uart_transmitter.UartTransmitter`).

    Attributes
    ----------
    tuner_busy, eval_channel, init_fitness, best_fitness, result_kp, result_ki, result_kd,
    improved : In
        The core's outputs of the same names.
    tx : Out(1)
        The serial line (idle high).
    """

    def __init__(self, gain_bits, fitness_bits, divisor):
        self.gain_bits = check_int("TuneReporter", "gain_bits", gain_bits, 1, 8)
        self.fitness_bits = check_int("TuneReporter", "fitness_bits", fitness_bits, 1, 32)
        self.divisor = divisor
        b = self.gain_bits
        super().__init__({
            "tuner_busy": In(1), "eval_channel": In(4), "init_fitness": In(fitness_bits),
            "best_fitness": In(fitness_bits), "result_kp": In(b), "result_ki": In(b),
            "result_kd": In(b), "improved": In(1), "tx": Out(1, init=1)})
        self.line_length = len(tune_report_line(0, 0, 0, (0, 0, 0), False,
                                                gain_bits=b, fitness_bits=fitness_bits))

    def elaborate(self, platform):
        m = Module()
        m.submodules.uart = uart = UartTransmitter(self.divisor)
        m.d.comb += self.tx.eq(uart.tx)
        f, k = _digits(self.fitness_bits), _digits(self.gain_bits)

        was_busy = Signal()
        ended = Signal()
        m.d.sync += [was_busy.eq(self.tuner_busy), ended.eq(was_busy & ~self.tuner_busy)]

        fields = {name: Signal(len(getattr(self, name)), name=f"latched_{name}")
                  for name in ("eval_channel", "init_fitness", "best_fitness", "result_kp",
                               "result_ki", "result_kd", "improved")}
        overrun, report_overrun = Signal(), Signal()
        sending = Signal()
        index = Signal(range(self.line_length + 1))
        with m.If(ended):
            with m.If(sending):
                m.d.sync += overrun.eq(1)
            with m.Else():
                m.d.sync += [sig.eq(getattr(self, name)) for name, sig in fields.items()]
                m.d.sync += [sending.eq(1), index.eq(0), report_overrun.eq(overrun),
                             overrun.eq(0)]

        def hex_chars(value, digits):
            width = 4 * digits
            v = Cat(value, Const(0, max(0, width - len(value))))
            chars = []
            for d in reversed(range(digits)):
                nib = v[4 * d:4 * d + 4]
                chars.append((nib + ord("0")) + (nib > 9) * (ord("A") - ord("9") - 1))
            return chars

        chars = [Const(ord("T"), 8), *hex_chars(fields["eval_channel"], 1), Const(ord(" "), 8),
                 Const(ord("F"), 8), *hex_chars(fields["init_fitness"], f), Const(ord(">"), 8),
                 *hex_chars(fields["best_fitness"], f), Const(ord(" "), 8), Const(ord("K"), 8),
                 *hex_chars(fields["result_kp"], k), *hex_chars(fields["result_ki"], k),
                 *hex_chars(fields["result_kd"], k),
                 report_overrun * (ord("!") - ord(" ")) + ord(" "),
                 fields["improved"] * (ord("+") - ord("-")) + ord("-"),
                 Const(ord("\r"), 8), Const(ord("\n"), 8)]
        assert len(chars) == self.line_length
        char = Array([Signal(8, name=f"char_{i}") for i in range(len(chars))])
        for i, c in enumerate(chars):
            m.d.comb += char[i].eq(c)
        m.d.comb += [uart.data.eq(char[index]), uart.valid.eq(sending)]
        with m.If(sending & uart.ready):
            m.d.sync += index.eq(index + 1)
            with m.If(index == self.line_length - 1):
                m.d.sync += sending.eq(0)
        return m
