"""Galois linear-feedback shift register: the chip's source of the PSO's random numbers R1, R2.

The PSO update needs two fresh uniform random numbers per particle and dimension. A maximal-length
LFSR gives them for a handful of flip-flops and XOR gates; its sequence is fully determined by its
seed, which is what makes a bit-exact software model of the tuner possible.
"""

from amaranth.hdl import Const, Module, Mux, Signal
from amaranth.lib import wiring
from amaranth.lib.wiring import In, Out

from .validation import check_int

__all__ = ["LFSR_TAPS", "Lfsr", "LfsrModel", "lfsr_mask"]


#: Maximal-length feedback polynomials, as the exponents of their non-constant terms
#: (e.g. 16: x^16 + x^15 + x^13 + x^4 + 1). Every entry is checked to be primitive over GF(2)
#: by ``tests/test_lfsr.py``, so the register walks through all 2**width - 1 non-zero states.
LFSR_TAPS = {
    2: (2, 1),
    3: (3, 2),
    4: (4, 3),
    5: (5, 3),
    6: (6, 5),
    7: (7, 6),
    8: (8, 6, 5, 4),
    9: (9, 5),
    10: (10, 7),
    11: (11, 9),
    12: (12, 6, 4, 1),
    13: (13, 4, 3, 1),
    14: (14, 5, 3, 1),
    15: (15, 14),
    16: (16, 15, 13, 4),
    17: (17, 14),
    18: (18, 11),
    19: (19, 6, 2, 1),
    20: (20, 17),
    21: (21, 19),
    22: (22, 21),
    23: (23, 18),
    24: (24, 23, 22, 17),
    25: (25, 22),
    26: (26, 6, 2, 1),
    27: (27, 5, 2, 1),
    28: (28, 25),
    29: (29, 27),
    30: (30, 6, 4, 1),
    31: (31, 28),
    32: (32, 22, 2, 1),
}


def _check_width(owner, width):
    # the tap table covers every width from its smallest to its largest
    lo, hi = min(LFSR_TAPS), max(LFSR_TAPS)
    return check_int(owner, "width", width, lo, hi, what=f"in {lo}..{hi}",
                     type_what="an integer")


def _check_seed(owner, width, seed):
    top = (1 << width) - 1
    return check_int(owner, "seed", seed, 1, top,
                     what=f"in 1..{top} for width {width} (zero is the lock-up state)",
                     type_what="an integer")


def lfsr_mask(width):
    """Toggle mask of the Galois register of ``width`` bits.

    Bit ``t - 1`` is set for every tap exponent ``t``; when the bit shifted out is 1, the
    shifted state is XORed with this mask.

    >>> hex(lfsr_mask(16))
    '0xd008'
    """
    width = _check_width("lfsr_mask", width)
    mask = 0
    for tap in LFSR_TAPS[width]:
        mask |= 1 << (tap - 1)
    return mask


class LfsrModel:
    """Bit-exact software model of :class:`Lfsr`.

    Parameters
    ----------
    width : int
        Register width in bits, 2..32.
    seed : int
        Initial state, 1..2**width - 1.

    Attributes
    ----------
    state : int
        The current register value (what the RTL's ``value`` shows).

    Raises
    ------
    TypeError, ValueError
        As :class:`Lfsr`.

    Examples
    --------
    >>> m = LfsrModel(4, seed=1)
    >>> [m.step() for _ in range(5)]
    [12, 6, 3, 13, 10]
    """

    def __init__(self, width=16, seed=1):
        width = _check_width("LfsrModel", width)
        seed = _check_seed("LfsrModel", width, seed)
        self.width = width
        self.seed = seed
        self.mask = lfsr_mask(width)
        self.state = seed

    def step(self):
        """Advance one clock with ``enable`` high; return the new state."""
        lsb = self.state & 1
        self.state >>= 1
        if lsb:
            self.state ^= self.mask
        return self.state

    def load(self, value):
        """Model of a ``load`` strobe: zero is replaced by the constructor seed."""
        self.state = value if value else self.seed
        return self.state

    def sequence(self, count):
        """The next ``count`` states, as a list."""
        return [self.step() for _ in range(count)]

    def period(self):
        """Steps until the state repeats, counted from the current state (pure Python)."""
        start = self.state
        s, mask, n = start, self.mask, 0
        while True:
            s = (s >> 1) ^ mask if s & 1 else s >> 1
            n += 1
            if s == start:
                return n


class Lfsr(wiring.Component):
    """Maximal-length Galois LFSR.

    Each cycle with ``enable`` high the register shifts right by one; when the bit shifted out is
    1 the result is XORed with the toggle mask of the width's primitive polynomial
    (:data:`LFSR_TAPS`). The register visits all ``2**width - 1`` non-zero states and cannot reach
    zero: the reset value (``seed``) is non-zero, the update maps non-zero to non-zero, and a
    runtime ``load`` of zero is replaced by the seed.

    Parameters
    ----------
    width : int
        Register width in bits, 2..32 (the PSO uses 16 by default).
    seed : int
        Reset value, 1..2**width - 1.

    Attributes
    ----------
    enable : In(1)
        Advance the register this cycle.
    load : In(1)
        Replace the state with ``load_value`` (or the seed, if ``load_value`` is zero). Takes
        precedence over ``enable``.
    load_value : In(width)
        New state for ``load``.
    value : Out(width)
        The current state (registered).

    Raises
    ------
    TypeError
        If ``width`` or ``seed`` is not an integer.
    ValueError
        If ``width`` has no tap table entry, or ``seed`` is zero or does not fit.
    """

    def __init__(self, width=16, seed=1):
        width = _check_width("Lfsr", width)
        seed = _check_seed("Lfsr", width, seed)
        self._width = width
        self._seed = seed
        self._mask = lfsr_mask(width)
        super().__init__({
            "enable": In(1),
            "load": In(1),
            "load_value": In(width),
            "value": Out(width, init=seed),
        })

    @property
    def width(self):
        return self._width

    @property
    def seed(self):
        return self._seed

    def model(self):
        """A fresh :class:`LfsrModel` with this register's width and seed."""
        return LfsrModel(self._width, self._seed)

    def elaborate(self, platform):
        m = Module()
        state = self.value
        shifted = Signal(self._width)
        m.d.comb += shifted.eq(Mux(state[0], (state >> 1) ^ Const(self._mask, self._width),
                                   state >> 1))
        with m.If(self.load):
            m.d.sync += state.eq(Mux(self.load_value == 0, self._seed, self.load_value))
        with m.Elif(self.enable):
            m.d.sync += state.eq(shifted)
        return m
