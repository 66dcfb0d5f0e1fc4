"""tb/verif/pysim_memory.py: skipping the Python simulator's zero-mask memory writes changes
nothing but the time: the same records and the same VCD, byte for byte, on a scenario whose
PSO tuner's particle RAM is "written" (with the port disabled) on every clock; and a write with
a mask still writes."""

import pytest
from amaranth.hdl import Module, Signal
from amaranth.lib.memory import Memory
from amaranth.sim import Simulator

from tb.app import scenarios
from tb.verif.pysim_memory import empty_writes_skipped, skip_empty_writes


@pytest.fixture
def restore():
    before = empty_writes_skipped()
    yield
    skip_empty_writes(before)


def test_the_patch_applies_and_undoes(restore):
    assert skip_empty_writes(True) is True and empty_writes_skipped()
    assert skip_empty_writes(True) is True          # idempotent: not wrapped twice
    assert skip_empty_writes(False) is False and not empty_writes_skipped()


def test_a_scenario_gives_the_same_records_and_vcd_with_and_without(tmp_path, restore):
    out = {}
    for on in (False, True):
        skip_empty_writes(on)
        vcd = tmp_path / f"{on}.vcd"
        res = scenarios.momentary(vcd=str(vcd))
        out[on] = (res.run.digital, res.run.tunes, res.run.stimulus, vcd)
    assert out[False][:3] == out[True][:3]
    # the same VCD but for the line with the time it was written and the order of the value
    # changes inside one time step (the simulator collects them in a set)
    off, on = (_changes(o[3]) for o in (out[False], out[True]))
    assert len(off[1]) > 1000 and off == on


def _changes(path):
    """A VCD as (header without its $date line, [(time, sorted value changes)])."""
    lines = path.read_text().splitlines()
    end = lines.index("$enddefinitions $end")
    header = [line for line in lines[:end] if not line.startswith("$date")]
    steps, now, changes = [], None, []
    for line in lines[end + 1:]:
        if line.startswith("#"):
            steps.append((now, sorted(changes)))
            now, changes = line, []
        else:
            changes.append(line)
    steps.append((now, sorted(changes)))
    return header, steps


@pytest.mark.parametrize("on", [False, True])
def test_enabled_and_masked_writes_still_write(on, restore):
    skip_empty_writes(on)
    m = Module()
    m.submodules.mem = mem = Memory(shape=8, depth=4, init=[])
    wr = mem.write_port(granularity=4)
    rd = mem.read_port(domain="comb")
    addr, data, en = Signal(2), Signal(8), Signal(2)
    m.d.comb += [wr.addr.eq(addr), wr.data.eq(data), wr.en.eq(en), rd.addr.eq(addr)]
    sim = Simulator(m)
    sim.add_clock(1e-6)
    seen = []

    async def bench(ctx):
        for a, d, e in [(1, 0xAB, 0b11), (1, 0xCD, 0b00), (1, 0xEF, 0b01), (2, 0x12, 0b10)]:
            ctx.set(addr, a)
            ctx.set(data, d)
            ctx.set(en, e)
            await ctx.tick()
            seen.append(ctx.get(rd.data))

    sim.add_testbench(bench)
    sim.run()
    # whole write, disabled write (kept), low nibble only, high nibble only
    assert seen == [0xAB, 0xAB, 0xAF, 0x10]
