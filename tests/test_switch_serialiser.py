"""SwitchSerialiser (hdl/switch_serialiser.py): the RTL against its cycle model, and against a
model of what it drives, a chain of 74HC595-type shift registers: each latched frame is the
input of the frame's first clock (with the break-before-make rule), a select group never goes
from one channel to another in one latch, and a change reaches the outputs within two frames
(three when a group must pass through zero first)."""

import random

import pytest
from amaranth.sim import Simulator

from hdl.switch_serialiser import SwitchSerialiser, SwitchSerialiserModel


class Chain595:
    """Shift on ``sclk``'s rise (the new bit into output 0's stage, the rest move up one),
    outputs take the stages on ``latch``'s rise."""

    def __init__(self, width):
        self.width, self.stages, self.outputs = width, 0, 0
        self._sclk = self._latch = 0

    def step(self, sdata, sclk, latch):
        latched = False
        if sclk and not self._sclk:
            self.stages = ((self.stages << 1) | sdata) & ((1 << self.width) - 1)
        if latch and not self._latch:
            self.outputs, latched = self.stages, True
        self._sclk, self._latch = sclk, latch
        return latched


def _one_hot_or_zero(rng, n):
    return 0 if rng.random() < 0.3 else 1 << rng.randrange(n)


def simulate(width, groups, inputs):
    """``[(outputs of the cycle)]`` of the RTL for ``inputs[c]`` on each cycle."""
    dut = SwitchSerialiser(width, groups)
    rows = []

    async def bench(ctx):
        for value in inputs:
            ctx.set(dut.parallel, value)
            rows.append({k: ctx.get(getattr(dut, k)) for k in ("sdata", "sclk", "latch")})
            await ctx.tick()

    sim = Simulator(dut)
    sim.add_clock(1e-6)
    sim.add_testbench(bench)
    sim.run()
    return dut, rows


def _stimulus(seed, width, groups, cycles, hold):
    """Random switch words, held for random runs of up to ``hold`` clocks; the group bits
    one-hot or zero (a block's select), and often straight from one channel to another."""
    rng = random.Random(seed)
    out, value = [], 0
    while len(out) < cycles:
        value = rng.getrandbits(width)
        for lo, hi in groups:
            mask = ((1 << (hi - lo)) - 1) << lo
            value = (value & ~mask) | (_one_hot_or_zero(rng, hi - lo) << lo)
        out += [value] * rng.randint(1, hold)
    return out[:cycles]


@pytest.mark.parametrize("width,groups,seed", [(1, (), 1), (5, ((0, 3),), 2),
                                               (12, ((0, 4), (4, 8)), 3),
                                               (21, ((3, 9), (9, 15), (15, 21)), 4)])
def test_rtl_matches_model_and_the_chain_shows_each_frame(width, groups, seed):
    frame = 2 * width + 2
    inputs = _stimulus(seed, width, groups, 40 * frame, 3 * frame)
    dut, rows = simulate(width, groups, inputs)
    assert dut.frame_clocks == frame
    model = SwitchSerialiserModel(width, groups)
    for c, (value, got) in enumerate(zip(inputs, rows)):
        assert got == model.step(value), f"cycle {c}"
    # the chain: a latch every frame, each latched word the input of its frame's first clock
    # unless a select group would have jumped between two channels (then that group is 0)
    chain, latched = Chain595(width), []
    for c, r in enumerate(rows):
        if chain.step(r["sdata"], r["sclk"], r["latch"]):
            latched.append((c, chain.outputs))
    assert [c for c, _ in latched] == [2 * width + 1 + k * frame for k in range(len(latched))]
    prev = 0
    jumps = 0
    for k, (c, word) in enumerate(latched):
        want = inputs[k * frame]
        for lo, hi in groups:
            mask = ((1 << (hi - lo)) - 1) << lo
            new, old = want & mask, prev & mask
            if new and old and new != old:
                want &= ~mask
                jumps += 1
            # break before make at the switches: never from one channel to another directly
            assert not (word & mask and prev & mask and word & mask != prev & mask), k
        assert word == want, k
        prev = word
    assert not groups or jumps > 3           # the stimulus did ask for direct jumps


def test_a_held_value_reaches_the_outputs_within_three_frames():
    width, groups = 10, ((0, 4),)
    frame = 2 * width + 2
    rng = random.Random(7)
    for trial in range(30):
        start = rng.getrandbits(6) << 4 | (1 << rng.randrange(4))
        target = rng.getrandbits(6) << 4 | (1 << rng.randrange(4))
        offset = rng.randrange(frame)
        inputs = [start] * (3 * frame + offset) + [target] * (4 * frame)
        _, rows = simulate(width, groups, inputs)
        chain = Chain595(width)
        for c, r in enumerate(rows):
            if chain.step(r["sdata"], r["sclk"], r["latch"]) and chain.outputs == target:
                assert c - (3 * frame + offset) <= 3 * frame
                break
        else:
            raise AssertionError(f"trial {trial}: {target:#x} never latched")


@pytest.mark.parametrize("kwargs,message", [
    (dict(width=0), "SwitchSerialiser width must be a positive integer, not 0"),
    (dict(width=8, groups=((6, 9),)),
     "SwitchSerialiser groups must be (start, stop) bit ranges inside 0..8, not (6, 9)"),
    (dict(width=8, groups=((0, 4), (3, 6))),
     "SwitchSerialiser groups must not overlap, not (0, 4) and (3, 6)"),
])
def test_parameter_validation(kwargs, message):
    with pytest.raises(ValueError) as info:
        SwitchSerialiser(**kwargs)
    assert str(info.value) == message
