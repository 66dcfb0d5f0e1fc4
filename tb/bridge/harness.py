"""Simulation-only wrapper around :class:`~hdl.core.SwarmPidCore` for the mixed-signal bridge.

Two things the bridge needs that the chip does not have:

* a free-running ``cycle`` counter, so a testbench woken by a signal change knows the time
  (Amaranth 0.5 has no public "now");
* a *sensor bit player*: ``2 * W`` bits the bridge fills with the 1-bit sensor streams of one
  whole evaluation window (computed in one vectorised call on the analog side), read out by
  the harness on every sample of the window without a Python wake-up per tick. This is what
  lets a window cost one wake-up instead of ``W``.

The player is one wide signal, not an Amaranth ``Memory``: the bridge loads a window with one
``ctx.set`` instead of ``W``, and Amaranth's VCD writer (which writes every row of every memory
in the design and follows each write) has one variable to follow instead of ``W`` rows. It
reads what the memory's read port read, in every cycle (``BridgeHarness`` below), and it is the
form the Verilog harness has always had (:mod:`tb.bridge.harness_component`).

The player is indexed by the number of ticks since the window opened: the last ``eval_start``,
or, with the core's live experiment, the last ``measure_start`` (:func:`window_start`, the one
definition of when a window opens, for the coupling loop and both harnesses); its output drives
``err_bit``/``ovs_bit`` of the block under evaluation. Nothing here is part of the chip: the
generated Verilog is the core's alone.
"""

from amaranth.hdl import Cat, Elaboratable, Module, Mux, Shape, Signal, Value

__all__ = ["BridgeHarness", "pack_words", "WATCH", "LIVE_WATCH", "STRESS_WATCH",
           "has_live_experiment", "watch_names",
           "watched", "play_window", "window_start", "window_start_name"]

#: Core outputs whose change the analog side must see (concatenated in the harness's digest).
WATCH = ("select", "kp", "ki", "kd", "state", "eval_start", "cand_strobe", "tuner_busy")
#: Added to :data:`WATCH` when the core has the live experiment: the test offset (the
#: reference the analog side applies) and the start of the measured window.
LIVE_WATCH = ("test_offset", "measure_start")
#: Added when the core has the stressed experiment (``stress_step``): the analog side switches
#: the input gain when ``stress_step`` ends, not at the next change of another output.
STRESS_WATCH = ("small_step", "stress_step")


def has_live_experiment(ports):
    """Whether ``ports`` (the core, or a harness component with its port names) has the live
    experiment's outputs."""
    return hasattr(ports, "measure_start")


def watch_names(ports):
    """The names in the digest of ``ports``: :data:`WATCH`, plus :data:`LIVE_WATCH` with the
    live experiment and :data:`STRESS_WATCH` with the stressed experiment."""
    return WATCH + (LIVE_WATCH if has_live_experiment(ports) else ()) \
        + (STRESS_WATCH if hasattr(ports, "stress_step") else ())


def watched(ports):
    """The digest: the :func:`watch_names` outputs of ``ports`` (the core, or a harness
    component with the core's port names) concatenated, as one value."""
    return Cat(*(Value.cast(getattr(ports, name)) for name in watch_names(ports)))


def window_start_name(ports):
    """The core output whose strobe opens an evaluation window (the accumulator's ``start``):
    ``"measure_start"`` with the live experiment (after its settle guard), else
    ``"eval_start"``."""
    return "measure_start" if has_live_experiment(ports) else "eval_start"


def window_start(ports):
    """The strobe :func:`window_start_name` names, as a value of ``ports``."""
    return getattr(ports, window_start_name(ports))


def play_window(m, ports, word, position, window, err_bit, ovs_bit, start_delay=0):
    """The sensor bit player's gating, for both harnesses (Amaranth's and the Verilog one).

    Same timing as the :class:`~hdl.fitness_accumulator.FitnessAccumulator`: the window opens
    the cycle after its start strobe (:func:`window_start`: ``eval_start``, or the live
    experiment's ``measure_start``; ``position`` back to 0) and each following sample tick of
    the evaluated channel consumes one word, until ``window`` words are played; the word drives
    ``err_bit``/``ovs_bit`` of every block that is tuning.

    Parameters
    ----------
    m : amaranth.hdl.Module
    ports : object
        The core's ``tick``, ``eval_channel``, ``eval_start`` (or ``measure_start``) and
        ``tuning`` (the core, or a harness component with the core's port names).
    word : Value
        The player's 2-bit word at ``position`` (bit 0 ``err_bit``, bit 1 ``ovs_bit``).
    position : Signal(range(window + 1))
        Ticks of the current window already played (driven here, in ``sync``).
    window : int
        Ticks per window.
    err_bit, ovs_bit : Value
        The core's sensor inputs, one bit per PID block (driven here, in ``comb``).
    start_delay : int
        Clocks from the start strobe to the experiment's start on the banks (1 for a core with
        ``switch_regs``).
    """
    sample = ports.tick.bit_select(ports.eval_channel, 1)
    start = window_start(ports)
    # A core with registered switch controls (SwarmPidCore(switch_regs=True)) puts the
    # candidate on the banks a clock after its start strobe: the experiment, and so its bits,
    # begin that much later.
    for k in range(start_delay):
        late = Signal(name=f"player_start_d{k}")
        m.d.sync += late.eq(start)
        start = late
    with m.If(start):
        m.d.sync += position.eq(0)
    with m.Elif(sample & (position < window)):
        m.d.sync += position.eq(position + 1)
    for j in range(len(err_bit)):
        with m.If(ports.tuning[j]):
            m.d.comb += [err_bit[j].eq(word[0]), ovs_bit[j].eq(word[1])]


def pack_words(words):
    """One window's 2-bit player words as the player's bits: word ``k`` in bits ``2k``,
    ``2k + 1`` (the value both harnesses' ``player`` takes)."""
    packed = 0
    for k, w in enumerate(words):
        packed |= int(w) << (2 * k)
    return packed


class BridgeHarness(Elaboratable):
    """The core plus a cycle counter and a sensor bit player.

    Parameters
    ----------
    core : SwarmPidCore
        Built with ``tuner="pso"`` and ``fitness="accumulator"``.
    window : int
        Player depth in ticks (the accumulator's window).

    Attributes
    ----------
    cycle : Signal(48)
        Clock cycles since reset.
    player : Signal(2 * window)
        ``window`` words of 2 bits, word ``k`` in bits ``2k``, ``2k + 1`` (bit 0 = ``err_bit``,
        bit 1 = ``ovs_bit`` at tick ``k`` of the window). The bridge writes it whole with
        ``ctx.set`` when a window opens (:func:`pack_words`); it holds until the next window.
    position : Signal
        Ticks of the current window already played.
    word : Signal(2)
        The player's word at ``position`` (what drives the sensor bits of a tuning block).
    digest : Signal
        The concatenation of every core output that drives the analog side
        (:func:`watch_names`).
        The bridge waits on a change of this one signal: Amaranth 0.5 breaks a wait on several
        ``changed()`` signals that change in different delta cycles of one time step.
    """

    #: Core outputs whose change the analog side must see (:data:`WATCH`).
    WATCH = WATCH

    def __init__(self, core, window):
        self.core = core
        self.window = window
        self.cycle = Signal(48)
        self.player = Signal(2 * window)
        self.position = Signal(range(window + 1))
        self.word = Signal(2, name="player_word")
        self.digest = Signal(len(watched(core)))

    def elaborate(self, platform):
        m = Module()
        core = self.core
        m.submodules.core = core
        m.d.sync += self.cycle.eq(self.cycle + 1)
        m.d.comb += self.digest.eq(watched(core))
        # The word at ``position``, read as the earlier player (a Memory of ``window`` words
        # and a comb read port addressed by ``position``) read it, so that the runs stay the
        # same: the address keeps the low bits of ``position`` (the port's address width) and
        # an address beyond the depth reads 0 (both matter once ``position == window``). One
        # expression, no intermediate signals: each would cost the harness's comb process
        # another evaluation (a delta cycle) whenever the position moves.
        addr = self.position[:Shape.cast(range(self.window)).width]
        word = self.player.word_select(addr, 2)
        if self.window & (self.window - 1):      # not a power of two: addresses past the depth
            word = Mux(addr < self.window, word, 0)
        m.d.comb += self.word.eq(word)           # for the VCD and the tests; nothing reads it
        play_window(m, core, word, self.position, self.window, core.err_bit, core.ovs_bit,
                    start_delay=int(core.switch_regs))
        return m
