# amaranth: UnusedElaboratable=no
"""GainRegisters: RTL against GainRegistersModel, reset values, hold, parameter validation."""

import random

import pytest
from amaranth.back import verilog
from amaranth.sim import Simulator

from hdl.gain_registers import GainRegisters, GainRegistersModel


def run(dut, bench):
    sim = Simulator(dut)
    sim.add_clock(1e-6)
    sim.add_testbench(bench)
    sim.run()


def read(ctx, dut):
    return (ctx.get(dut.kp), ctx.get(dut.ki), ctx.get(dut.kd))


def drive(ctx, dut, load, codes):
    ctx.set(dut.load, load)
    ctx.set(dut.load_kp, codes[0])
    ctx.set(dut.load_ki, codes[1])
    ctx.set(dut.load_kd, codes[2])


def test_load_readback_every_code():
    """Every code of every register (B = 4) loads and reads back one cycle after the strobe,
    and the three registers are independent (each triple differs in all three positions)."""
    dut = GainRegisters(4)

    async def bench(ctx):
        previous = (0, 0, 0)
        assert read(ctx, dut) == previous
        for code in range(16):
            triple = (code, (code + 5) % 16, 15 - code)
            drive(ctx, dut, 1, triple)
            assert read(ctx, dut) == previous
            await ctx.tick()
            assert read(ctx, dut) == triple
            previous = triple
    run(dut, bench)


def test_output_changes_only_after_the_edge():
    dut = GainRegisters(4)

    async def bench(ctx):
        drive(ctx, dut, 1, (7, 8, 9))
        assert read(ctx, dut) == (0, 0, 0)     # registered: no combinational path
        await ctx.tick()
        assert read(ctx, dut) == (7, 8, 9)
    run(dut, bench)


def test_hold_when_load_low():
    dut = GainRegisters(4)

    async def bench(ctx):
        drive(ctx, dut, 1, (5, 10, 3))
        await ctx.tick()
        for k in range(40):
            drive(ctx, dut, 0, ((k * 3) % 16, (k * 7) % 16, (k * 11) % 16))
            await ctx.tick()
            assert read(ctx, dut) == (5, 10, 3)
    run(dut, bench)


@pytest.mark.parametrize("gain_bits,reset", [(2, (3, 0, 2)), (4, (8, 8, 8)), (8, (255, 1, 128))])
def test_reset_values(gain_bits, reset):
    dut = GainRegisters(gain_bits, reset=reset)
    assert dut.reset == reset and dut.gain_bits == gain_bits

    async def bench(ctx):
        assert read(ctx, dut) == reset
        drive(ctx, dut, 0, (1, 1, 1))
        await ctx.tick()
        assert read(ctx, dut) == reset
        drive(ctx, dut, 1, (1, 1, 1))
        await ctx.tick()
        assert read(ctx, dut) == (1, 1, 1)
    run(dut, bench)


@pytest.mark.parametrize("gain_bits", range(2, 9))
def test_rtl_matches_model_random(gain_bits):
    rng = random.Random(gain_bits)
    reset = tuple(rng.randrange(1 << gain_bits) for _ in range(3))
    dut = GainRegisters(gain_bits, reset=reset)
    model = GainRegistersModel(gain_bits, reset=reset)
    top = (1 << gain_bits) - 1

    async def bench(ctx):
        for _ in range(300):
            assert read(ctx, dut) == model.codes
            load = int(rng.random() < 0.3)
            codes = tuple(rng.choice((0, top, rng.randrange(top + 1))) for _ in range(3))
            drive(ctx, dut, load, codes)
            await ctx.tick()
            model.step(load, *codes)
        assert read(ctx, dut) == model.codes
    run(dut, bench)


def test_signature_widths():
    dut = GainRegisters(6)
    for name in ("load_kp", "load_ki", "load_kd", "kp", "ki", "kd"):
        assert len(getattr(dut, name)) == 6
    assert len(dut.load) == 1
    assert dut.signature.members["kp"].flow.name == "Out"
    assert dut.signature.members["load"].flow.name == "In"


def test_model_basics():
    m = GainRegistersModel(3, reset=(1, 2, 3))
    assert m.codes == (1, 2, 3)
    assert m.step(1, 7, 0, 5) == (7, 0, 5)
    assert m.step(0, 1, 1, 1) == (7, 0, 5)
    m.reset()
    assert m.codes == (1, 2, 3)
    with pytest.raises(ValueError, match=r"^GainRegistersModel load_kp must be an integer in "
                                         r"0\.\.7, not 8$"):
        m.step(1, 8, 0, 0)
    with pytest.raises(ValueError, match=r"^GainRegistersModel load must be 0 or 1, not 2$"):
        m.step(2, 0, 0, 0)


@pytest.mark.parametrize("cls", [GainRegisters, GainRegistersModel])
@pytest.mark.parametrize("kwargs,exc,message", [
    ({"gain_bits": 1}, ValueError, "{cls} gain_bits must be an integer in 2..8, not 1"),
    ({"gain_bits": 9}, ValueError, "{cls} gain_bits must be an integer in 2..8, not 9"),
    ({"gain_bits": 4.0}, TypeError, "{cls} gain_bits must be an integer in 2..8, not 4.0"),
    ({"gain_bits": "4"}, TypeError, "{cls} gain_bits must be an integer in 2..8, not '4'"),
    ({"gain_bits": True}, TypeError, "{cls} gain_bits must be an integer in 2..8, not True"),
    ({"reset": (1, 2)}, TypeError,
     "{cls} reset must be a tuple (kp, ki, kd) of 3 integers, not (1, 2)"),
    ({"reset": 5}, TypeError, "{cls} reset must be a tuple (kp, ki, kd) of 3 integers, not 5"),
    ({"reset": (16, 0, 0)}, ValueError, "{cls} reset kp must be an integer in 0..15, not 16"),
    ({"reset": (0, -1, 0)}, ValueError, "{cls} reset ki must be an integer in 0..15, not -1"),
    ({"gain_bits": 2, "reset": (0, 0, 4)}, ValueError,
     "{cls} reset kd must be an integer in 0..3, not 4"),
    ({"reset": (0, 0, "1")}, TypeError, "{cls} reset kd must be an integer in 0..15, not '1'"),
])
def test_parameter_validation(cls, kwargs, exc, message):
    with pytest.raises(exc) as info:
        cls(**kwargs)
    assert str(info.value) == message.format(cls=cls.__name__)


@pytest.mark.parametrize("gain_bits", [2, 4, 8])
def test_verilog_conversion(gain_bits):
    text = verilog.convert(GainRegisters(gain_bits, reset=(1, 0, 1)), name="gain_registers")
    assert "module gain_registers" in text
    assert f"[{gain_bits - 1}:0] kp" in text


@pytest.mark.iverilog
def test_verilog_compiles_with_icarus(iverilog_compile):
    iverilog_compile(verilog.convert(GainRegisters(4, reset=(1, 2, 3)), name="gain_registers"))
