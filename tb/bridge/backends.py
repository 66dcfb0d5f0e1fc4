"""Where the mixed-signal bridge's digital side runs, as the caller sees it: Amaranth's
simulator in this process, or the generated Verilog under cocotb (Icarus Verilog, Verilator) in a
simulator process.

The coupling loop (:class:`tb.bridge.coupling.CouplingLoop`) is written against
:class:`BridgeBackend`, five operations:

``get(name, index=None)``
    a core output (``select``, ``state``, ``kp`` ... by element ``index`` for array ports,
    ``tuner_busy``, ``eval_start`` ... whole); ``state`` elements are :class:`BlockState`;
``set(name, value)``
    a core input (``out_of_band``);
``load_player(words)``
    the sensor bits of one evaluation window (word ``k``: bit 0 ``err_bit``, bit 1 ``ovs_bit``
    at tick ``k``) into the harness's bit player;
``await tick()``
    the next clock edge;
``await sleep(ticks)``
    Amaranth's ``ctx.delay((ticks - 0.5) * period).changed(digest)``: until that time, or a
    change of the watched core outputs, whichever comes first;

and ``cycle``, the harness's cycle counter after the last wake.

:class:`AmaranthBridgeBackend` maps them one to one onto the ``ctx`` calls the bridge made
before the abstraction existed, on :class:`tb.bridge.harness.BridgeHarness`, so the Amaranth
runs are unchanged.

On ``icarus`` and ``verilator`` the same loop runs inside the simulator process on the Verilog
of :class:`tb.bridge.harness_component.BridgeHarnessComponent`: the core's own ``to_verilog``
output inside a wrapper with the cycle counter, the digest and the player as a ``2 * window``-bit
input port. That side (:class:`tb.bridge.simulator_side.CocotbBridgeBackend`, and the phase rule
that makes it wake in the same clock cycles as Amaranth) is :mod:`tb.bridge.simulator_side`;
this module is the caller's side of it.

Why the harness goes to Verilog (and the player stays): the alternative, dropping the player
and driving ``err_bit``/``ovs_bit`` from Python on every tick of a window, would make every
evaluation window cost ``W`` wake-ups instead of one (25 000 of the demo's 45 000 cycles are
windows), so the cocotb runs would wake differently from the Amaranth runs (``wakes`` could
not be compared) and the gating of the bits (position counter, ``tuning``, the evaluated
channel's tick) would be re-implemented in Python instead of being the same RTL. With the
player as a port a window is one VPI write, and the wake-ups are the Amaranth ones one for one.

Running the loop in the simulator process
-----------------------------------------
:func:`run_on_simulator` (the caller side of ``MixedSignalBridge.run(backend="icarus")``)
converts the harness and the core to Verilog, builds it with :func:`tb.verif.simulators.build`
(cached under ``sim_build/xsim``), and starts the cocotb test
``tb.bridge.cocotb_entry.run_bridge`` on it with a pickle of the bridge's parameters
(:attr:`~tb.bridge.mixed_signal.MixedSignalBridge.init_args`) and evaluators, the events and
the channel factory (which must therefore be picklable: a class or a module-level function).
In the simulator, :func:`tb.bridge.simulator_side.cocotb_bridge_test`
rebuilds the bridge, runs the loop and pickles the :class:`~tb.bridge.records.BridgeRun` and the
analog channels back. The cocotb clock period is the bridge's ``clock_period``, so the
simulator's VCD has the same time axis as Amaranth's.

Waves (``vcd=``) on the cocotb backends: the simulator's own VCD of the whole Verilog
(Icarus: ``$dumpvars`` from a dump module in the build, switched on by a plusarg; Verilator: a
``--trace`` build, cached separately, run with ``--trace-file``), shifted so that cycle 0 is at
time 0 like Amaranth's, and written to ``vcd``. The signal names are the Verilog's
(``swarmpid_xsim.d0.core...``), not Amaranth's.
"""

import abc
import enum
import pickle
import shutil
import sys
import tempfile
import time
from pathlib import Path

from amaranth.hdl import Shape, Value
from amaranth.lib import data

from tb.bridge.harness import pack_words
from tb.bridge.harness_component import bridge_verilog
from tb.io.atomic import atomic_write
from tb.io.progress import Progress
from tb.verif.cross_sim import Bundle
from tb.verif.simulators import CrossSimError, build, log_tail, run_cocotb, simulator_missing

__all__ = ["BACKENDS", "BridgeBackend", "AmaranthBridgeBackend", "run_on_simulator",
           "bridge_source", "backend_missing", "ICARUS_DUMP_MODULE", "ENTRY_MODULE",
           "ENTRY_TEST"]

#: Values of ``MixedSignalBridge.run(backend=...)``.
BACKENDS = ("amaranth", "icarus", "verilator")

#: The cocotb test module and test of a bridge run in the simulator process.
ENTRY_MODULE = "tb.bridge.cocotb_entry"
ENTRY_TEST = "run_bridge"

#: Icarus dump module of the bridge build, instantiated in the wrapper: with the plusarg
#: ``+swarmpid_vcd`` the simulator writes ``bridge.vcd`` (in its run folder) of the harness
#: and everything below it.
ICARUS_DUMP_MODULE = """
module swarmpid_bridge_dump();
  initial begin
    if ($test$plusargs("swarmpid_vcd")) begin
      $dumpfile("bridge.vcd");
      $dumpvars(0, swarmpid_xsim.d0);
    end
  end
endmodule
"""


def backend_missing(backend):
    """Why ``backend`` cannot run here (a one-line reason), or ``None`` when it can."""
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {', '.join(BACKENDS)}, not {backend!r}")
    if backend == "amaranth":
        return None
    return simulator_missing(backend)


class BridgeBackend(abc.ABC):
    """What the bridge's coupling loop may do to the digital side (module docstring)."""

    #: Backend name (one of :data:`BACKENDS`).
    name = None

    @property
    @abc.abstractmethod
    def cycle(self):
        """Clock cycles (rising edges) since the start, as the harness counts them."""

    @abc.abstractmethod
    def get(self, name, index=None):
        """Core output ``name`` (element ``index`` of an array port)."""

    @abc.abstractmethod
    def set(self, name, value):
        """Drive core input ``name``."""

    @abc.abstractmethod
    def load_player(self, words):
        """Write one window of sensor words into the harness's bit player."""

    @abc.abstractmethod
    async def tick(self):
        """Until just after the next rising clock edge."""

    @abc.abstractmethod
    async def sleep(self, ticks):
        """Until ``(ticks - 0.5)`` clock periods from now or a change of the harness digest."""


class AmaranthBridgeBackend(BridgeBackend):
    """The bridge's ``ctx`` calls on :class:`tb.bridge.harness.BridgeHarness` in Amaranth's
    simulator.

    Parameters
    ----------
    ctx : amaranth.sim.SimulatorContext
    core : SwarmPidCore
    harness : BridgeHarness
    period : float
        Clock period in seconds (as given to ``add_clock``).
    """

    name = "amaranth"

    def __init__(self, ctx, core, harness, period):
        self.ctx = ctx
        self.core = core
        self.harness = harness
        self.period = period
        # Values read since the design last changed: the design only changes when the
        # testbench sets an input or waits, so a value read twice in between is the same.
        # (A wake reads some 20 outputs; through ``ctx.get`` of an array element each cost a
        # View slice and an evaluation: a quarter of a sustained run's wall, profiled.)
        self._cache = {}
        # per array port of unsigned or enum elements: (its bits as one Value, element width,
        # mask, enum or None): an element is then a shift and a mask of one ``ctx.get``
        self._arrays = {}
        for name, member in core.signature.members.items():
            shape = member.shape
            if isinstance(shape, data.ArrayLayout):
                elem = shape.elem_shape
                kind = elem if isinstance(elem, type) and issubclass(elem, enum.Enum) else None
                if kind is None and (not isinstance(elem, (int, Shape))
                                     or Shape.cast(elem).signed):
                    continue        # other element shapes: the View's own decoding (below)
                width = Shape.cast(elem).width
                self._arrays[name] = (Value.cast(getattr(core, name)), width,
                                      (1 << width) - 1, kind)

    @property
    def cycle(self):
        return self.ctx.get(self.harness.cycle)

    def get(self, name, index=None):
        key = (name, index)
        cache = self._cache
        if key in cache:
            return cache[key]
        array = self._arrays.get(name) if index is not None else None
        if array is not None:
            whole, width, mask, kind = array
            packed = cache.get((name, "bits"))
            if packed is None:
                packed = cache[(name, "bits")] = self.ctx.get(whole)
            v = (packed >> (width * index)) & mask
            v = v if kind is None else kind(v)
        else:
            sig = getattr(self.core, name)
            v = self.ctx.get(sig if index is None else sig[index])
        cache[key] = v
        return v

    def set(self, name, value):
        self._cache.clear()        # the core's combinational outputs may follow the input
        self.ctx.set(getattr(self.core, name), value)

    def load_player(self, words):
        self._cache.clear()
        self.ctx.set(self.harness.player, pack_words(words))

    async def tick(self):
        self._cache.clear()
        await self.ctx.tick()

    async def sleep(self, ticks):
        self._cache.clear()
        # mid-cycle wake-ups: inputs set there apply to that cycle's edge
        await self.ctx.delay((ticks - 0.5) * self.period).changed(self.harness.digest)


# -- caller side of the cocotb backends -----------------------------------------------------------


def _period_ns(clock_period):
    steps = round(clock_period * 1e12)           # cross_sim's TIMESCALE precision: 1 ps
    if steps <= 0 or steps % 4 or abs(steps * 1e-12 - clock_period) > 1e-6 * clock_period:
        raise ValueError(f"MixedSignalBridge clock_period must be a multiple of 4 ps on the "
                         f"cocotb backends, not {clock_period!r}")
    return steps / 1000 if steps % 1000 else steps // 1000


def bridge_source(core, window, simulator):
    """``(verilog, bundle)`` of a bridge build: the harness wrapper (top
    :data:`tb.verif.simulators.TOP`), the core's own Verilog and, for Icarus, the dump module."""
    comp, core_text = bridge_verilog(core, window)
    bundle = Bundle([("bridge", comp)])
    top = bundle.top()
    if simulator == "icarus":
        assert top.endswith("\nendmodule\n")
        top = top[:-len("endmodule\n")] + "  swarmpid_bridge_dump dump ();\nendmodule\n"
    text = "\n".join([top, *bundle.texts, core_text])
    if simulator == "icarus":
        text += ICARUS_DUMP_MODULE
    return text, bundle


def run_on_simulator(bridge, simulator, core, events, duration, idle_stop, factory, vcd):
    """``MixedSignalBridge.run`` on ``simulator``: build, run the loop in the simulator
    process, return the :class:`~tb.bridge.records.BridgeRun` (and set ``bridge.analog``).

    Raises
    ------
    tb.verif.simulators.CrossSimError
        If the simulator is missing, the build fails, or the loop raised in the simulator
        (with its traceback).
    ValueError
        If the channel factory or an event cannot be pickled for the simulator process.
    """
    progress = Progress(sys.stderr if bridge.progress else None)
    t_start = time.perf_counter()
    missing = backend_missing(simulator)
    if missing:
        raise CrossSimError(f"backend {simulator} is not available: {missing}")
    period_ns = _period_ns(bridge.clock_period)
    # the evaluators travel too, in case the caller replaced them after construction
    payload = {"init": bridge.init_args, "evaluators": bridge.evaluators,
               "events": list(events), "duration": duration, "idle_stop": idle_stop,
               "factory": factory}
    try:
        blob = pickle.dumps(payload)
    except (pickle.PicklingError, AttributeError, TypeError) as e:
        raise ValueError(f"MixedSignalBridge channel_factory and events must be picklable for "
                         f"the {simulator} backend (a class or a module-level function): "
                         f"{e}") from None
    verilog, bundle = bridge_source(core, bridge.window, simulator)
    waves = vcd is not None
    progress.note(f"  ... {simulator}: building the Verilog (cached in sim_build/xsim)")
    build_dir, build_seconds = build(simulator, verilog,
                                     waves=waves and simulator == "verilator")
    in_dir = Path(tempfile.mkdtemp(prefix="bridge-in-", dir=build_dir))
    try:
        (in_dir / "input.pkl").write_bytes(blob)
        plusargs, test_args = [], []
        if waves and simulator == "icarus":
            plusargs = ["+swarmpid_vcd"]                 # writes bridge.vcd in the run folder
        elif waves:
            test_args = ["--trace", "--trace-file", "bridge.vcd"]
        spec = {"period_ns": period_ns, "instances": bundle.spec(),
                "bridge_input": str(in_dir / "input.pkl")}
        progress.note(f"  ... {simulator}: running the bridge in the simulator")
        data_ = run_cocotb(simulator, build_dir, spec, test_module=ENTRY_MODULE,
                           testcase=ENTRY_TEST, keep=True, plusargs=plusargs,
                           test_args=test_args, icarus_vcd=waves and simulator == "icarus")
        run_dir = Path(data_["log"]).parent
        try:
            result_path = run_dir / "bridge.pkl"
            if not result_path.exists():
                raise CrossSimError(f"bridge on {simulator} wrote no result; end of "
                                    f"{data_['log']}:\n{log_tail(data_['log'])}")
            result = pickle.loads(result_path.read_bytes())
            if not result["ok"]:
                raise CrossSimError(f"bridge on {simulator} raised in the simulator: "
                                    f"{result['error']}\n{result['traceback']}")
            if waves:
                raw = run_dir / "bridge.vcd"
                if not raw.exists():
                    raise CrossSimError(f"{simulator} wrote no VCD ({raw})")
                _shift_vcd(raw, vcd, result["t0_steps"])
        finally:
            shutil.rmtree(run_dir, ignore_errors=True)
    finally:
        shutil.rmtree(in_dir, ignore_errors=True)
    run = result["run"]
    bridge.analog = result["analog"]
    run.backend = simulator
    run.setup_wall = time.perf_counter() - t_start - run.wall
    run.build_wall = build_seconds
    progress.note(f"  ... {simulator}: {run.ticks} ticks in {run.wall:.1f} s of loop "
                 f"(+{run.setup_wall:.1f} s build/start-up)")
    return run


def _shift_vcd(src, dst, offset):
    """Copy VCD ``src`` to ``dst`` with every time reduced by ``offset`` (clamped at 0; the
    changes before ``offset`` are the start-up, and their end state is the state at 0)."""
    with open(src) as fin, atomic_write(dst) as fout:
        last = None
        pending = None
        for line in fin:
            if line.startswith("#") and line[1:].strip().isdigit():
                t = max(int(line[1:]) - offset, 0)
                if t != last:
                    pending = f"#{t}\n"
                    last = t
                continue
            if pending is not None:
                fout.write(pending)
                pending = None
            fout.write(line)
        if pending is not None:
            fout.write(pending)
