"""``BoardTop``: the digital core with its analog-side ports flattened into bit vectors for pins.

An FPGA board has a handful of connector pins, not the core's dozens of ports: this wrapper
keeps only what the analog side needs (comparator inputs in, switch controls out) and a status
LED per channel, and names every bit so that a pin map can say which pin carries which signal.
The pins themselves are attached by :class:`hdl.board_pins.BoardPins`; this component stays
free of any platform, so it elaborates and converts to Verilog on its own.
"""

from amaranth.hdl import Cat, Module, Signal, Value
from amaranth.lib import wiring
from amaranth.lib.wiring import In, Out

from .switch_serialiser import SwitchSerialiser
from .tune_reporter import TuneReporter
from .uart_transmitter import UartTransmitter

__all__ = ["BoardTop", "COMPARATOR_PORTS", "SWITCH_PORTS", "DEFAULT_BLINK_BIT"]

#: Core inputs that come from comparators on the analog side, in pin order.
COMPARATOR_PORTS = ("out_of_band", "err_bit", "ovs_bit")
#: Core outputs that drive analog switches, in pin order (the core's ``SWITCH_OUTPUTS``).
SWITCH_PORTS = ("select", "kp", "ki", "kd", "test_offset", "small_step")
#: Bit of the free-running counter that blinks a faulted channel's LED: 2**23 clocks is 0.7 s
#: at 12 MHz, slow enough to tell from "on" at a glance.
DEFAULT_BLINK_BIT = 23


def _bit_meaning(core, port, index):
    """(element, bit, text) of bit ``index`` of the flattened core port ``port``."""
    n, b = core.channels, core.gain_bits
    if port == "out_of_band":
        return index, 0, f"channel {index} window comparator: 1 = error outside the band"
    if port == "err_bit":
        return index, 0, f"block {index} 1-bit |e| stream (err comparator)"
    if port == "ovs_bit":
        return index, 0, f"block {index} 1-bit overshoot stream (ovs comparator)"
    if port == "select":
        m, ch = divmod(index, n)
        return m, ch, f"block {m} multiplexer: connect channel {ch}"
    if port in ("kp", "ki", "kd"):
        # what a high pin means follows the bank topologies of analog_models/banks.py
        m, bit = divmod(index, b)
        effect = {"kp": "R2 segment in the feedback path (its bypass switch open)",
                  "ki": "Ri cells connected", "kd": "Cd capacitors connected"}[port]
        return m, bit, (f"block {m} {port.upper()[0]}{port[1]} bank, code bit {bit} "
                        f"({1 << bit} units): high = {effect}")
    if port == "test_offset":
        return index, 0, f"channel {index} reference lowered by its test step"
    return 0, 0, "small reference step of a two-step experiment"


class BoardTop(wiring.Component):
    """The core behind flat pin vectors: comparators in, switch controls and LEDs out.

    Parameters
    ----------
    core : hdl.core.SwarmPidCore
        The core to wrap. It must run its on-chip tuner and fitness accumulator
        (``tuner="pso"``, ``fitness="accumulator"``: a board has nothing else to drive them)
        and synchronise its comparator inputs (``input_sync`` >= 2: the comparators are
        asynchronous to the board clock, and a metastable input could give the allocator two
        grants).
    leds : int
        Board LEDs to drive, 0..N+1. LED ``n`` < N shows channel ``n``: off = in band, on =
        served by a PID block (held or being tuned), blinking = given up (faulted). LED N, if
        there is one, is on while the tuner runs.
    blink_bit : int
        The faulted-LED blink toggles every ``2**blink_bit`` clocks, 1..31.
    uart_divisor : int or None
        Clocks per bit of a serial line that reports every finished tune
        (:class:`~hdl.tune_reporter.TuneReporter`; 104 for 115 200 baud at 12 MHz), or
        ``None`` for no serial line.
    serial_switches : bool
        False (default): one pin per switch control. True: the controls go out as frames for
        a chain of 74HC595-type shift registers (:class:`~hdl.switch_serialiser.
        SwitchSerialiser`) on three pins, for cores with more switches than the board has
        pins (16 x 4: 129); each PID block's select lines pass through all-zero between two
        channels, and a change reaches the switches within two to three frames
        (``2 * S + 2`` clocks each, S switch bits).

    Attributes
    ----------
    comparators : In(C)
        Every comparator input of the core, in the order of :attr:`input_names`.
    switches : Out(S)
        Every switch control of the core, in the order of :attr:`output_names`; with
        ``serial_switches`` the chain's three lines (serial data, shift clock, latch clock).
    strobes : Out(M + 1)
        Timing for the analog side, each from a flip-flop (a clock must not carry the
        glitches of the logic in front of it). Bit ``m`` < M: a one-clock pulse on every tick
        of the channel block ``m`` serves (none while it is free), the clock of the block's
        delta-sigma modulators, whose bits ``err_bit``/``ovs_bit`` the core samples on those
        ticks. Bit M: a one-clock pulse when an evaluation window opens (the core's
        ``measure_start`` with the live experiment, else ``eval_start``), which resets the
        overshoot sensor's peak hold.
    leds : Out(L)
        The status LEDs (present only when ``leds`` > 0).
    input_names, output_names : list of tuple
        Per bit, ``(port, element, bit, meaning)``: the core port it comes from or goes to,
        the element (channel or block) and bit inside that port, and a sentence for the pin
        map (with ``serial_switches`` the output names are the chain's three lines).
    chain_names : list of tuple
        ``serial_switches`` only: per output of the shift-register chain (0 = the first
        register's QA), as :attr:`output_names` would have them; else empty.
    strobe_names : list of tuple
        Per bit of :attr:`strobes`, as :attr:`output_names` (port ``"strobe"``, not a core
        port).
    led_names : list of str
        Per LED, what it shows.
    uart_tx : Out(1)
        The tune reports' serial line, idle high (present only with ``uart_divisor``).

    Raises
    ------
    ValueError
        For a core that a board cannot drive, or ``leds``/``blink_bit`` out of range.
    """

    def __init__(self, core, leds=0, blink_bit=DEFAULT_BLINK_BIT, uart_divisor=None,
                 serial_switches=False):
        if getattr(core, "tuner_kind", None) != "pso" or \
                getattr(core, "fitness_kind", None) != "accumulator":
            raise ValueError("BoardTop needs a core with tuner='pso' and fitness='accumulator' "
                             "(a board has no pins for an external tuner or fitness)")
        if core.input_sync < 2:
            raise ValueError(f"BoardTop needs a core with input_sync >= 2 (synchronisers on the "
                             f"asynchronous comparator inputs), not {core.input_sync}")
        if not isinstance(leds, int) or isinstance(leds, bool) or \
                not 0 <= leds <= core.channels + 1:
            raise ValueError(f"BoardTop leds must be an integer in 0..{core.channels + 1}, "
                             f"not {leds!r}")
        if not isinstance(blink_bit, int) or isinstance(blink_bit, bool) or \
                not 1 <= blink_bit <= 31:
            raise ValueError(f"BoardTop blink_bit must be an integer in 1..31, not {blink_bit!r}")
        if uart_divisor is not None:
            UartTransmitter(uart_divisor)          # the divisor's checks and message
        self.core, self.blink_bit, self.uart_divisor = core, blink_bit, uart_divisor
        if not isinstance(serial_switches, bool):
            raise ValueError(f"BoardTop serial_switches must be a bool, not {serial_switches!r}")
        self.input_names = self._names(COMPARATOR_PORTS)
        self.output_names = self._names(SWITCH_PORTS)
        self.chain_names, self._serialiser = [], None
        if serial_switches:
            self.chain_names = self.output_names
            # each block's select lines: one contiguous range of the flattened switches
            groups = []
            for blk in range(core.pid_blocks):
                at = [i for i, (port, el, *_) in enumerate(self.chain_names)
                      if port == "select" and el == blk]
                groups.append((at[0], at[-1] + 1))
            self._serialiser = SwitchSerialiser(len(self.chain_names), groups)
            frame = self._serialiser.frame_clocks
            self.output_names = [
                ("chain", 0, 0, f"shift-register chain serial data (SER), {len(groups)} "
                                f"select groups, {len(self.chain_names)} outputs"),
                ("chain", 1, 0, f"shift-register chain shift clock (SRCLK), rising edge "
                                f"shifts; {frame} clocks per frame"),
                ("chain", 2, 0, "shift-register chain latch clock (RCLK), rising edge moves "
                                "the frame to the switches")]
        self.strobe_names = [("strobe", m, 0, f"block {m} modulator clock: a 1-clock pulse "
                              f"on each tick of the channel it serves")
                             for m in range(core.pid_blocks)]
        self.strobe_names.append(("strobe", core.pid_blocks, 0, "window start: a 1-clock "
                                  "pulse as an evaluation window opens (resets the "
                                  "overshoot peak hold)"))
        self.led_names = [f"channel {n}: off = in band, on = served, blinking = faulted"
                          for n in range(min(leds, core.channels))]
        if leds > core.channels:
            self.led_names.append("tuner running")
        members = {"comparators": In(len(self.input_names)),
                   "switches": Out(len(self.output_names)),
                   "strobes": Out(core.pid_blocks + 1)}
        if leds:
            members["leds"] = Out(leds)
        if uart_divisor is not None:
            members["uart_tx"] = Out(1, init=1)
        super().__init__(members)

    serialiser = property(lambda self: self._serialiser,
                          doc="The :class:`~hdl.switch_serialiser.SwitchSerialiser` (serial_switches), or None.")

    def _names(self, ports):
        names = []
        for port in ports:
            value = getattr(self.core, port, None)
            if value is None:       # e.g. test_offset without the live experiment
                continue
            for i in range(len(Value.cast(value))):
                names.append((port, *_bit_meaning(self.core, port, i)))
        return names

    def _flat(self, names):
        """The core's bits in the order of ``names`` (one ``Value`` per entry)."""
        bits, seen = [], {}
        for port, *_ in names:
            i = seen.get(port, 0)
            bits.append(Value.cast(getattr(self.core, port))[i])
            seen[port] = i + 1
        return bits

    def elaborate(self, platform):
        m = Module()
        m.submodules.core = core = self.core
        for i, bit in enumerate(self._flat(self.input_names)):
            m.d.comb += bit.eq(self.comparators[i])
        if self._serialiser is None:
            for i, bit in enumerate(self._flat(self.output_names)):
                m.d.comb += self.switches[i].eq(bit)
        else:
            m.submodules.switch_serialiser = ser = self._serialiser
            m.d.comb += ser.parallel.eq(Cat(self._flat(self.chain_names)))
            m.d.comb += self.switches.eq(Cat(ser.sdata, ser.sclk, ser.latch))
        if self.uart_divisor is not None:
            m.submodules.tune_reporter = rep = TuneReporter(
                core.gain_bits, len(core.best_fitness), self.uart_divisor)
            m.d.comb += [getattr(rep, name).eq(getattr(core, name)) for name in (
                "tuner_busy", "eval_channel", "init_fitness", "best_fitness", "result_kp",
                "result_ki", "result_kd", "improved")]
            m.d.comb += self.uart_tx.eq(rep.tx)
        select = Value.cast(core.select)
        n = core.channels
        for blk in range(core.pid_blocks):
            m.d.sync += self.strobes[blk].eq((select[blk * n:(blk + 1) * n] & core.tick).any())
        start = core.measure_start if hasattr(core, "measure_start") else core.eval_start
        m.d.sync += self.strobes[core.pid_blocks].eq(start)
        if hasattr(self, "leds"):
            # free-running: the blink needs no reset and costs blink_bit + 1 flops
            blink = Signal(self.blink_bit + 1)
            m.d.sync += blink.eq(blink + 1)
            for ch in range(min(len(self.leds), n)):
                served = Signal(name=f"served_{ch}")
                m.d.comb += served.eq(
                    Cat(select[blk * n + ch] for blk in range(core.pid_blocks)).any())
                m.d.comb += self.leds[ch].eq(served | (core.faulted[ch] & blink[-1]))
            if len(self.leds) > n:
                m.d.comb += self.leds[n].eq(core.tuner_busy)
        return m
