# amaranth: UnusedElaboratable=no
"""The prototype's UART tune report: the 8N1 transmitter against its frame reference over every
byte, the decoder, and the reporter's lines against :func:`tune_report_line`."""

import doctest

import pytest
from amaranth.sim import Simulator

import hdl.tune_reporter
import hdl.uart_transmitter
from hdl.tune_reporter import TuneReporter, tune_report_line
from hdl.uart_transmitter import UartTransmitter, uart_decode, uart_frame


def _expected_line(data, divisor, lead):
    """The tx levels of ``data`` sent back to back from cycle ``lead`` (the first accept):
    each frame's bits for ``divisor`` clocks, and one idle clock (the next accept) between
    frames."""
    out = [1] * (lead + 1)
    for i, byte in enumerate(data):
        if i:
            out.append(1)
        out += [b for b in uart_frame(byte) for _ in range(divisor)]
    return out


@pytest.mark.parametrize("divisor", [2, 5])
def test_transmitter_sends_every_byte_exactly_as_its_frames(divisor):
    dut = UartTransmitter(divisor)
    data = list(range(256))
    line = []

    async def bench(ctx):
        for _ in range(3):
            line.append(ctx.get(dut.tx))
            assert ctx.get(dut.ready)
            await ctx.tick()
        k = 0
        while len(line) < len(_expected_line(data, divisor, 3)) + 5:
            ctx.set(dut.valid, k < len(data))
            ctx.set(dut.data, data[k] if k < len(data) else 0)
            accepted = k < len(data) and ctx.get(dut.ready)
            line.append(ctx.get(dut.tx))
            await ctx.tick()
            k += accepted

    sim = Simulator(dut)
    sim.add_clock(1e-6)
    sim.add_testbench(bench)
    sim.run()
    expected = _expected_line(data, divisor, 3)
    assert line[:len(expected)] == expected
    assert all(line[len(expected):])                    # idle again
    assert uart_decode(line, divisor) == bytes(data)


def test_decoder_finds_a_framing_error():
    bad = [1, 1] + [b for b in uart_frame(0x55)[:-1] + [0] for _ in range(4)] + [0] * 8
    with pytest.raises(ValueError, match="framing error in the frame starting at sample 2"):
        uart_decode(bad, 4)


@pytest.mark.parametrize("value, message", [
    (1, "UartTransmitter divisor must be an integer in 2..65535, not 1"),
    (65536, "UartTransmitter divisor must be an integer in 2..65535, not 65536"),
])
def test_transmitter_validates_its_divisor(value, message):
    with pytest.raises(ValueError, match=message):
        UartTransmitter(value)


def _report(dut, tunes, cycles, divisor):
    """Drive tunes ``[(busy_cycles, fields), ...]`` one after another (a 1-cycle gap) and
    return the decoded serial bytes after ``cycles`` more clocks."""
    line = []

    async def bench(ctx):
        for busy, fields in tunes:
            ctx.set(dut.tuner_busy, 1)
            for _ in range(busy):
                line.append(ctx.get(dut.tx))
                await ctx.tick()
            for name, value in fields.items():
                ctx.set(getattr(dut, name), value)
            ctx.set(dut.tuner_busy, 0)
            line.append(ctx.get(dut.tx))
            await ctx.tick()
        for _ in range(cycles):
            line.append(ctx.get(dut.tx))
            await ctx.tick()

    sim = Simulator(dut)
    sim.add_clock(1e-6)
    sim.add_testbench(bench)
    sim.run()
    return uart_decode(line, divisor)


def _fields(ch, init, best, codes, improved):
    return {"eval_channel": ch, "init_fitness": init, "best_fitness": best,
            "result_kp": codes[0], "result_ki": codes[1], "result_kd": codes[2],
            "improved": improved}


@pytest.mark.parametrize("gain_bits, fitness_bits", [(4, 16), (6, 10)])
def test_reporter_sends_one_line_per_tune_as_the_reference(gain_bits, fitness_bits):
    divisor = 3
    dut = TuneReporter(gain_bits, fitness_bits, divisor)
    top = (1 << gain_bits) - 1
    tunes = [(20, _fields(2, 500, 46, (top, 0, 9 % (top + 1)), 1)),
             (4000, _fields(0, (1 << fitness_bits) - 1, 7, (1, 2, 3), 0))]
    got = _report(dut, tunes, 40 * 10 * divisor, divisor)
    want = b"".join(tune_report_line(f["eval_channel"], f["init_fitness"], f["best_fitness"],
                                     (f["result_kp"], f["result_ki"], f["result_kd"]),
                                     f["improved"], gain_bits=gain_bits,
                                     fitness_bits=fitness_bits) for _, f in tunes)
    assert got == want
    assert got.startswith(b"T2 F") and got.endswith(b"K123 -\r\n" if gain_bits == 4
                                                     else b"K010203 -\r\n")


def test_a_tune_ending_while_a_line_is_sent_is_counted_on_the_next_line():
    divisor = 3
    dut = TuneReporter(4, 16, divisor)
    first, lost, third = (_fields(1, 46, 19, (5, 3, 6), 1), _fields(2, 9, 9, (0, 0, 0), 0),
                          _fields(0, 30, 12, (7, 7, 7), 1))
    tunes = [(10, first), (10, lost), (2000, third)]
    got = _report(dut, tunes, 40 * 10 * divisor, divisor)
    assert got == (tune_report_line(1, 46, 19, (5, 3, 6), True)
                   + tune_report_line(0, 30, 12, (7, 7, 7), True, overrun=True))
    assert got.splitlines()[1] == b"T0 F001E>000C K777!+"


def test_doctests():
    for module in (hdl.uart_transmitter, hdl.tune_reporter):
        assert doctest.testmod(module).failed == 0
