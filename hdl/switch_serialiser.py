"""``SwitchSerialiser``: the switch controls over three pins, into a chain of shift registers.

A 16-channel, 4-block core drives 129 analog switches (multiplexer selects, R/C bank codes, test
offsets): more pins than a prototype board has. Outside the FPGA a chain of serial-in,
parallel-out shift registers with output latches (74HC595-type: data shifted on the rising
edge of ``SRCLK``, moved to the outputs on the rising edge of ``RCLK``) turns three pins back
into the parallel controls. This block writes that chain.

Frame
-----
A frame is the ``width`` switch bits, shifted out last bit first (``sdata`` set while
``sclk`` is low, sampled by the chain on ``sclk``'s rise), so that after ``width`` shifts chain
output ``k`` holds bit ``k``; then ``latch`` pulses and every switch takes its new state at
once. One bit takes two clocks and the latch two more: a frame is :attr:`frame_clocks` =
``2 * width + 2`` clocks, and frames follow each other without a gap. Each frame is the
``parallel`` input as it was on the frame's first clock, so a change reaches the switches
between one and two frames after it happened (the analog side's latency; the core's ticks are
thousands of clocks).

Break before make
-----------------
Within a frame every switch changes at the same latch edge, so a multiplexer whose select
moved from one channel straight to another would close the new switch while the old one is
still opening. The core never does that in one clock, but two of its changes can fall into one
frame. ``groups`` names the bit ranges (one per PID block's select lines) that must pass
through all-zero: when a group's bits in the next frame are non-zero and differ from a
non-zero latched value, that frame sends the group as zero (the block disconnected), and the
frame after it the new value. Every other bit follows ``parallel``.

All three outputs come from flip-flops: the chain's clocks carry no glitches of the logic.
"""

from amaranth.hdl import Module, Mux, Signal
from amaranth.lib import wiring
from amaranth.lib.wiring import In, Out

__all__ = ["SwitchSerialiser", "SwitchSerialiserModel"]


def _check(owner, width, groups):
    if not isinstance(width, int) or isinstance(width, bool) or width < 1:
        raise ValueError(f"{owner} width must be a positive integer, not {width!r}")
    out = []
    for g in groups:
        if (not isinstance(g, tuple) or len(g) != 2
                or not all(isinstance(v, int) and not isinstance(v, bool) for v in g)
                or not 0 <= g[0] < g[1] <= width):
            raise ValueError(f"{owner} groups must be (start, stop) bit ranges inside "
                             f"0..{width}, not {g!r}")
        out.append(g)
    for (a, b), (c, d) in zip(sorted(out), sorted(out)[1:]):
        if c < b:
            raise ValueError(f"{owner} groups must not overlap, not {(a, b)!r} and {(c, d)!r}")
    return width, tuple(out)


def _with_breaks(frame, latched, groups):
    """``frame`` with each group that would go from one non-zero value to another zeroed."""
    for lo, hi in groups:
        mask = ((1 << (hi - lo)) - 1) << lo
        new, old = frame & mask, latched & mask
        if new and old and new != old:
            frame &= ~mask
    return frame


class SwitchSerialiserModel:
    """Cycle model of :class:`SwitchSerialiser` (same parameters): :meth:`step` returns the
    outputs of a clock and applies its edge."""

    def __init__(self, width, groups=()):
        self.width, self.groups = _check("SwitchSerialiserModel", width, groups)
        self.frame_clocks = 2 * self.width + 2
        self.phase = 0              # clock of the frame, 0..frame_clocks - 1
        self.shift = 0              # the frame being shifted out
        self.latched = 0            # the frame at the chain's outputs (after its latch)
        self.sdata = self.sclk = self.latch = 0

    def step(self, parallel):
        out = {"sdata": self.sdata, "sclk": self.sclk, "latch": self.latch}
        w, p = self.width, self.phase
        if p == 0:
            self.shift = _with_breaks(parallel, self.latched, self.groups)
        if p < 2 * w:
            bit = w - 1 - p // 2
            self.sdata = (self.shift >> bit) & 1
            self.sclk = p % 2
            self.latch = 0
        else:
            self.sclk = 0
            self.latch = int(p == 2 * w)
            if p == 2 * w:
                self.latched = self.shift
        self.phase = (p + 1) % self.frame_clocks
        return out


class SwitchSerialiser(wiring.Component):
    """The switch controls as frames for a chain of 74HC595-type shift registers.

    Parameters
    ----------
    width : int
        Switch bits (the chain's length in outputs).
    groups : sequence of (int, int)
        Bit ranges ``[start, stop)`` that change only through all-zero (the PID blocks'
        select lines); see the module docstring.

    Attributes
    ----------
    parallel : In(width)
        The switch controls (the core's, flattened).
    sdata, sclk, latch : Out(1)
        The chain's serial data, shift clock and latch clock (``SER``, ``SRCLK``, ``RCLK``).
    frame_clocks : int
        Clocks per frame, ``2 * width + 2``.
    latched : Out(width)
        What the chain's outputs hold after the last latch (for testbenches; not a pin).

    Raises
    ------
    ValueError
        For a width that is not a positive integer, or groups outside it or overlapping, e.g.
        ``"SwitchSerialiser groups must be (start, stop) bit ranges inside 0..8, not (6, 9)"``.
    """

    def __init__(self, width, groups=()):
        self._width, self._groups = _check("SwitchSerialiser", width, groups)
        self.frame_clocks = 2 * self._width + 2
        super().__init__({"parallel": In(self._width), "sdata": Out(1), "sclk": Out(1),
                          "latch": Out(1), "latched": Out(self._width)})

    width = property(lambda self: self._width)
    groups = property(lambda self: self._groups)

    def model(self):
        """A fresh :class:`SwitchSerialiserModel` with these parameters."""
        return SwitchSerialiserModel(self._width, self._groups)

    def elaborate(self, platform):
        m = Module()
        w = self._width
        phase = Signal(range(self.frame_clocks))
        shift = Signal(w)
        m.d.sync += phase.eq(Mux(phase == self.frame_clocks - 1, 0, phase + 1))
        # the next frame: the input, with a group zeroed where it would jump between channels
        frame = Signal(w)
        m.d.comb += frame.eq(self.parallel)
        for lo, hi in self._groups:
            new, old = self.parallel[lo:hi], self.latched[lo:hi]
            with m.If(new.any() & old.any() & (new != old)):
                m.d.comb += frame[lo:hi].eq(0)
        # the bit shifted in this pair of clocks: the frame's, from its top bit down
        current = Mux(phase == 0, frame, shift)
        index = Signal(range(w))
        m.d.comb += index.eq(w - 1 - (phase >> 1))
        with m.If(phase == 0):
            m.d.sync += shift.eq(frame)
        with m.If(phase < 2 * w):
            m.d.sync += [self.sdata.eq(current.bit_select(index, 1)), self.sclk.eq(phase[0]),
                         self.latch.eq(0)]
        with m.Else():
            m.d.sync += [self.sclk.eq(0), self.latch.eq(phase == 2 * w)]
            with m.If(phase == 2 * w):
                m.d.sync += self.latched.eq(shift)
        return m
