# amaranth: UnusedElaboratable=no
"""FPGA boards for the prototype build, and the plan of which connector pin carries which bit.

A board is a platform from ``amaranth-boards`` plus the connectors the prototype may use, in the
order they are filled: comparator inputs first, then the switch controls, each on the next free
connector pin. A pin that any of the board's own resources uses (clock, LEDs, UART, flash) is
never free, so the plan cannot collide with what is soldered to the board. The plan is pure
Python: it needs no synthesis and runs in milliseconds, and the pin map of the build comes from
it.
"""

import dataclasses

from amaranth.build import Attrs, Pins, Resource

from hdl.board_pins import (STROBE_RESOURCE, IN_RESOURCE, LED_RESOURCE, OUT_RESOURCE,
                             UART_RESOURCE, BoardPins)
from hdl.board_top import BoardTop

__all__ = ["BOARDS", "Board", "BoardPlan", "PinRow", "board_names", "free_pins", "plan_board"]


@dataclasses.dataclass(frozen=True)
class Board:
    """One board the build knows.

    Attributes
    ----------
    name, title : str
        The ``--board`` name and what the board is.
    module, platform_class : str
        Where ``amaranth-boards`` defines its platform.
    connectors : tuple of (str, int)
        The connectors the prototype uses, filled in this order.
    reset : str or None
        A button resource to use as the platform's reset (``default_rst``; the platform ORs it
        with its power-on reset through a reset synchroniser), or None for power-on reset only.
    io_standard : str
        ``IO_STANDARD`` of the prototype's pins.
    """

    name: str
    title: str
    module: str
    platform_class: str
    connectors: tuple
    reset: str = None
    io_standard: str = "SB_LVCMOS"

    def platform(self):
        """A fresh platform instance (``amaranth-boards``), with :attr:`reset` as its reset."""
        try:
            mod = __import__(f"amaranth_boards.{self.module}", fromlist=[self.platform_class])
        except ImportError:
            raise RuntimeError("the build needs the pip package amaranth-boards "
                               "(pip install amaranth-boards)") from None
        cls = getattr(mod, self.platform_class)
        if self.reset is not None:
            cls = type(cls.__name__ + "WithReset", (cls,), {"default_rst": self.reset})
        return cls()


#: The boards ``swarmpid build --board`` takes.
BOARDS = {
    "icebreaker": Board(
        "icebreaker", "1BitSquared iCEBreaker (iCE40UP5K-SG48)", "icebreaker",
        "ICEBreakerPlatform", (("pmod", 0), ("pmod", 1), ("pmod", 2)), reset="button"),
    "hx8k-breakout": Board(
        "hx8k-breakout", "Lattice iCE40-HX8K breakout board (iCE40HX8K-CT256)",
        "ice40_hx8k_b_evn", "ICE40HX8KBEVNPlatform", (("j", 2), ("j", 3), ("j", 4), ("j", 1))),
}


#: Baud rate of the tune reports on the board's USB serial port (8N1).
UART_BAUD = 115200

def board_names():
    """The known board names, sorted."""
    return sorted(BOARDS)


def _pins_of(ios):
    """Every :class:`~amaranth.build.Pins` inside a resource's ``ios`` (subsignals, pairs)."""
    for io in ios:
        if isinstance(io, Pins):
            yield io
        elif hasattr(io, "p") and hasattr(io, "n"):       # DiffPairs
            yield io.p
            yield io.n
        elif hasattr(io, "ios"):                            # Subsignal
            yield from _pins_of(io.ios)


def _conn_mapping(platform):
    return {key: pin for conn in platform.connectors.values() for key, pin in conn}


def free_pins(platform, connectors):
    """``[(connector, number, connector pin, FPGA pin)]`` free for the prototype, in order.

    A connector pin is free when no resource of the platform uses its FPGA pin.
    """
    mapping = _conn_mapping(platform)
    used = set()
    for res in platform.resources.values():
        for pins in _pins_of(res.ios):
            used.update(pins.map_names(mapping, res))
    out = []
    for name, number in connectors:
        conn = platform.connectors[name, number]
        for pin, fpga in conn.mapping.items():
            if fpga not in used:
                out.append((name, number, pin, fpga))
    return out


@dataclasses.dataclass(frozen=True)
class PinRow:
    """One line of the pin map: a signal on a pin.

    ``kind`` is ``"comparator"``, ``"switch"``, ``"strobe"``, ``"led"``, ``"clock"`` or
    ``"reset"``;
    ``index`` its bit (resource number); ``port``/``element``/``bit`` where it is on the core
    (empty for clock, reset and LEDs); ``connector`` e.g. ``pmod 0 pin 3`` (empty for on-board
    parts); ``fpga_pin`` the package pin.
    """

    kind: str
    index: int
    direction: str
    port: str
    element: object
    bit: object
    connector: str
    fpga_pin: str
    meaning: str


@dataclasses.dataclass
class BoardPlan:
    """What :func:`plan_board` decided: the platform (with the prototype's resources added),
    the wrapper, the top level to build and the pin map."""

    board: Board
    platform: object
    top: BoardTop
    design: BoardPins
    rows: list


def _board_rows(platform, board, top):
    """Pin-map rows of the clock, the reset and the LEDs (the board's own resources)."""
    mapping = _conn_mapping(platform)

    def pin_of(name, number):
        res = platform.resources[name, number]
        return " ".join(n for p in _pins_of(res.ios) for n in p.map_names(mapping, res))

    clk = platform.default_clk
    freq = platform.default_clk_frequency / 1e6
    rows = [PinRow("clock", 0, "in", "", "", "", "on board", pin_of(clk, 0),
                   f"board clock {clk}, {freq:g} MHz: the core's clock")]
    if board.reset is not None:
        rows.append(PinRow("reset", 0, "in", "", "", "", "on board", pin_of(board.reset, 0),
                           f"button '{board.reset}': reset (with the 15 us power-on reset, "
                           "through a reset synchroniser)"))
    for i, text in enumerate(top.led_names):
        rows.append(PinRow("led", i, "out", "", "", "", "on board", pin_of(LED_RESOURCE, i),
                           f"LED {i}: {text}"))
    if hasattr(top, "uart_tx"):
        res = platform.resources[UART_RESOURCE, 0]
        tx = next(sub for sub in res.ios if sub.name == "tx")
        fpga = " ".join(n for p in _pins_of(tx.ios) for n in p.map_names(mapping, res))
        rate = platform.default_clk_frequency / top.uart_divisor
        rows.append(PinRow("uart_tx", 0, "out", "", "", "", "on board (USB serial)", fpga,
                           f"tune reports: one ASCII line per finished tune, {rate:.0f} baud "
                           f"8N1 ({UART_BAUD} asked; docs/prototype.md)"))
    return rows


def plan_board(core, board_name, serial_switches=False):
    """Place ``core`` on a board: the wrapper, the pins, the pin map.

    Parameters
    ----------
    core : hdl.core.SwarmPidCore
        The core (``tuner="pso"``, ``fitness="accumulator"``, ``input_sync`` >= 2).
    board_name : str
        A key of :data:`BOARDS`.
    serial_switches : bool
        The switch controls on three pins, for a shift-register chain
        (:class:`~hdl.board_top.BoardTop` ``serial_switches``).

    Returns
    -------
    BoardPlan

    Raises
    ------
    ValueError
        For an unknown board, a core the wrapper refuses, or more signals than the board's
        connectors have free pins (one-line messages).
    """
    if board_name not in BOARDS:
        raise ValueError(f"unknown board {board_name!r} (known: {', '.join(board_names())})")
    board = BOARDS[board_name]
    platform = board.platform()
    n_leds = sum(1 for name, _ in platform.resources if name == LED_RESOURCE)
    has_uart = (UART_RESOURCE, 0) in platform.resources
    top = BoardTop(core, leds=min(n_leds, core.channels + 1),
                   uart_divisor=(round(platform.default_clk_frequency / UART_BAUD)
                                 if has_uart else None), serial_switches=serial_switches)
    pins = free_pins(platform, board.connectors)
    need = len(top.input_names) + len(top.output_names) + len(top.strobe_names)
    if need > len(pins):
        raise ValueError(
            f"{core.channels}x{core.pid_blocks} needs {need} I/O pins "
            f"({len(top.input_names)} comparator inputs, {len(top.output_names)} switch "
            f"outputs, {len(top.strobe_names)} strobes); board {board.name} has "
            f"{len(pins)} free connector pins"
            + ("" if serial_switches else " (--serial-switches puts the switch outputs on "
               "3 pins)"))
    rows = _board_rows(platform, board, top)
    resources = []
    signals = [(IN_RESOURCE, "i", "in", i, name) for i, name in enumerate(top.input_names)] + \
              [(OUT_RESOURCE, "o", "out", i, name) for i, name in enumerate(top.output_names)] + \
              [(STROBE_RESOURCE, "o", "out", i, name) for i, name in enumerate(top.strobe_names)]
    attrs = Attrs(IO_STANDARD=board.io_standard)
    for (kind, d, direction, i, (port, element, bit, meaning)), pin in zip(signals, pins):
        conn, number, conn_pin, fpga = pin
        resources.append(Resource(kind, i, Pins(conn_pin, dir=d, conn=(conn, number)), attrs))
        rows.append(PinRow(kind, i, direction, port, element, bit,
                           f"{conn} {number} pin {conn_pin}", fpga, meaning))
    platform.add_resources(resources)
    return BoardPlan(board, platform, top, BoardPins(top), rows)
