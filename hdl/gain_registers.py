"""Gain registers of one analog PID block: the Kp, Ki, Kd codes that switch its R/C banks.

The paper (section "Implementation"): "Kp, Ki and Kd are stored in 4-bit registers each and each
of these 12 bits programs the bit-tunable resistors and capacitors"; and "Bit-tunable resistors
and capacitors have been designed by simple switches connected to the corresponding bits of the
register". The register width is a parameter here (2..8 bits, the paper's 4 by default).
"""

from amaranth.hdl import Module
from amaranth.lib import wiring
from amaranth.lib.wiring import In, Out

from .validation import check_int

__all__ = ["GAIN_BITS_RANGE", "GainRegisters", "GainRegistersModel"]


#: Allowed code widths in bits (inclusive bounds). 2 is the smallest bank with more than on/off;
#: 8 bits of binary weights already span a 255:1 ratio, beyond what unit mismatch of an on-chip
#: R/C bank resolves.
GAIN_BITS_RANGE = (2, 8)

_NAMES = ("kp", "ki", "kd")


def _check(owner, gain_bits, reset):
    gain_bits = check_int(owner, "gain_bits", gain_bits, *GAIN_BITS_RANGE)
    if not isinstance(reset, (tuple, list)) or len(reset) != 3:
        raise TypeError(f"{owner} reset must be a tuple (kp, ki, kd) of 3 integers, "
                        f"not {reset!r}")
    top = (1 << gain_bits) - 1
    return tuple(check_int(owner, f"reset {name}", code, 0, top)
                 for name, code in zip(_NAMES, reset))


class GainRegisters(wiring.Component):
    """Kp, Ki, Kd code registers of one PID block.

    The register bits are the switch controls of the block's binary-weighted R/C banks: bit i of
    ``kp`` closes the switch of the weight-2**i element of the proportional stage's R2 bank, bit i
    of ``ki`` that of the integrator's Ri conductance bank, bit i of ``kd`` that of the
    differentiator's Cd capacitor bank, so gain = code x LSB and code 0 switches that term off
    (``docs/architecture.md``, "Analog signal conventions"). Because the outputs come straight
    from flip-flops, the switches never see a glitch from the load path.

    Cycle semantics: when ``load`` is high in cycle t, ``load_kp/load_ki/load_kd`` are sampled and
    ``kp/ki/kd`` show them from cycle t + 1 on; while ``load`` is low the registers hold
    (``load_*`` are ignored). After reset they show ``reset``.

    Parameters
    ----------
    gain_bits : int
        Bits per code B, 2..8 (default 4, the paper's 4-bit registers).
    reset : (int, int, int)
        Codes (kp, ki, kd) after reset, each in 0..2**B - 1. Default (0, 0, 0): every bank
        switch open, so a block that was never loaded contributes no P, I or D action
        (chosen, because it is the safe state of an unconnected block).

    Attributes
    ----------
    load : Signal(1), in
        Strobe: take ``load_kp/load_ki/load_kd`` at the next clock edge.
    load_kp, load_ki, load_kd : Signal(B), in
        The codes to load.
    kp, ki, kd : Signal(B), out
        The stored codes (registered; read-back and bank switch controls).

    Raises
    ------
    TypeError
        If ``gain_bits`` or a reset code is not an integer, or ``reset`` is not a 3-sequence.
    ValueError
        If ``gain_bits`` is not in 2..8 or a reset code does not fit in ``gain_bits`` bits, e.g.
        ``"GainRegisters gain_bits must be an integer in 2..8, not 9"``.
    """

    def __init__(self, gain_bits=4, reset=(0, 0, 0)):
        self._reset = _check("GainRegisters", gain_bits, reset)
        self._gain_bits = gain_bits
        kp0, ki0, kd0 = self._reset
        super().__init__({
            "load": In(1),
            "load_kp": In(gain_bits),
            "load_ki": In(gain_bits),
            "load_kd": In(gain_bits),
            "kp": Out(gain_bits, init=kp0),
            "ki": Out(gain_bits, init=ki0),
            "kd": Out(gain_bits, init=kd0),
        })

    @property
    def gain_bits(self):
        """Bits per code (:class:`int`)."""
        return self._gain_bits

    @property
    def reset(self):
        """Codes after reset, ``(kp, ki, kd)``."""
        return self._reset

    def elaborate(self, platform):
        m = Module()
        with m.If(self.load):
            m.d.sync += [
                self.kp.eq(self.load_kp),
                self.ki.eq(self.load_ki),
                self.kd.eq(self.load_kd),
            ]
        return m


class GainRegistersModel:
    """Cycle-exact reference model of :class:`GainRegisters`.

    Parameters
    ----------
    gain_bits : int
        As :class:`GainRegisters`.
    reset : (int, int, int)
        As :class:`GainRegisters`.

    Attributes
    ----------
    kp, ki, kd : int
        The codes shown in the current cycle.

    Raises
    ------
    TypeError, ValueError
        As :class:`GainRegisters` (with ``GainRegistersModel`` in the message).

    Examples
    --------
    >>> r = GainRegistersModel(4)
    >>> r.step(load=1, load_kp=3, load_ki=9, load_kd=15)
    (3, 9, 15)
    >>> r.step(load=0, load_kp=1, load_ki=1, load_kd=1)
    (3, 9, 15)
    """

    def __init__(self, gain_bits=4, reset=(0, 0, 0)):
        self.reset_codes = _check("GainRegistersModel", gain_bits, reset)
        self.gain_bits = gain_bits
        self.reset()

    def reset(self):
        """Return to the reset codes."""
        self.kp, self.ki, self.kd = self.reset_codes

    @property
    def codes(self):
        """``(kp, ki, kd)`` in the current cycle."""
        return (self.kp, self.ki, self.kd)

    def step(self, load, load_kp=0, load_ki=0, load_kd=0):
        """Apply the inputs of the current cycle and advance one clock; return the new codes.

        Raises
        ------
        ValueError
            If ``load`` is not 0/1 or a code does not fit in ``gain_bits`` bits.
        """
        if load not in (0, 1):
            raise ValueError(f"GainRegistersModel load must be 0 or 1, not {load!r}")
        top = (1 << self.gain_bits) - 1
        codes = (load_kp, load_ki, load_kd)
        for name, code in zip(_NAMES, codes):
            if not isinstance(code, int) or isinstance(code, bool) or not 0 <= code <= top:
                raise ValueError(f"GainRegistersModel load_{name} must be an integer in "
                                 f"0..{top}, not {code!r}")
        if load:
            self.kp, self.ki, self.kd = codes
        return self.codes
