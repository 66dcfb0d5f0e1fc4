"""Where the mixed-signal bridge's digital side runs: Amaranth's simulator, or the generated
Verilog under cocotb (Icarus Verilog, Verilator).

The coupling loop of :class:`tb.bridge.mixed_signal.MixedSignalBridge` (``_couple``) is written against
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
before the abstraction existed, on :class:`tb.bridge.harness.BridgeHarness`, so the Amaranth runs are
unchanged.

:class:`CocotbBridgeBackend` runs the same loop inside the simulator process on the Verilog of
:class:`tb.bridge.harness_component.BridgeHarnessComponent`: the core's own ``to_verilog`` output
inside a wrapper with the cycle counter, the digest and the player as a ``2 * window``-bit input
port.

Why the harness goes to Verilog (and the player stays): the alternative, dropping the player
and driving ``err_bit``/``ovs_bit`` from Python on every tick of a window, would make every
evaluation window cost ``W`` wake-ups instead of one (25 000 of the demo's 45 000 cycles are
windows), so the cocotb runs would wake differently from the Amaranth runs (``wakes`` could
not be compared) and the gating of the bits (position counter, ``tuning``, the evaluated
channel's tick) would be re-implemented in Python instead of being the same RTL. With the
player as a port a window is one VPI write, and the wake-ups are the Amaranth ones one for one.

Same wakes, same cycles: the phase rule
---------------------------------------
The loop's records carry cycle numbers, so the cocotb backend must wake in the same clock cycle
as Amaranth. On Amaranth the clock rises at ``(k - 1/2) P`` (edge ``k``); a testbench that wakes
exactly at an edge sees the values after it; ``sleep(ticks)`` lasts ``(ticks - 0.5) P``. From a
wake just after an edge (a tick, a digest change) a sleep ends half-way between two edges, in
cycle ``now + ticks - 1``; from there the next sleep ends exactly on an edge, in cycle
``now + ticks`` (the loop often sleeps once more for one tick, and the phase alternates). The
cocotb backend therefore keeps Amaranth's time in femtoseconds (:class:`AmaranthClock`: delays
converted with ``round(seconds * 1e15)``, the clock with ``int(seconds * 1e15)``, as Amaranth
does), computes every wake there with the same float expression, and maps it to the cycle it
falls in: the number of rising edges at or before it. The simulator is then advanced to a fixed
point of that cycle, a quarter period before the next rising edge (no race with any clock edge;
the design has rising-edge registers only, so every point between two rising edges sees the
same values), where the loop reads and writes. A digest change (cocotb ``value_change``) can
only come at a rising edge (checked: the watched outputs are registered); it wakes the loop in
that cycle and sets Amaranth's time to that edge, as ``changed()`` does. A change that settles
back to the old value within the time step is not taken as a change (a guard against
delta-cycle glitches of an event-driven simulator; none has been seen: the wake-up counts are
equal in every compared run). After every wake the backend checks its cycle count against the
harness's ``cycle`` port.

Running the loop in the simulator process
-----------------------------------------
:func:`run_on_simulator` (the caller side of ``MixedSignalBridge.run(backend="icarus")``)
converts the harness and the core to Verilog, builds it with :func:`tb.verif.cross_sim.build` (cached
under ``sim_build/xsim``), and starts ``tb.verif.cocotb_entry.run_bridge`` on it with a pickle of the
bridge's parameters and evaluators, the events and the channel factory (which must therefore
be picklable: a class or a module-level function). :func:`cocotb_bridge_test` (in the simulator) starts the
design (:class:`tb.verif.cocotb_backend.CocotbSession`: inputs 0, Icarus' comb kick, one reset cycle;
cycle 0 is the falling edge after it, Amaranth's time 0), rebuilds the bridge, runs the loop and
pickles the :class:`~tb.bridge.mixed_signal.BridgeRun` and the analog channels back. The cocotb clock period
is the bridge's ``clock_period``, so the simulator's VCD has the same time axis as Amaranth's.

Waves (``vcd=``) on the cocotb backends: the simulator's own VCD of the whole Verilog
(Icarus: ``$dumpvars`` from a dump module in the build, switched on by a plusarg; Verilator: a
``--trace`` build, cached separately, run with ``--trace-file``), shifted so that cycle 0 is at
time 0 like Amaranth's, and written to ``vcd``. The signal names are the Verilog's
(``swarmpid_xsim.d0.core...``), not Amaranth's.
"""

import abc
import enum
import json
import os
import pickle
import shutil
import sys
import tempfile
import time
import traceback
from pathlib import Path

from amaranth.hdl import Shape
from amaranth.lib import data

__all__ = ["BACKENDS", "BridgeBackend", "AmaranthBridgeBackend", "AmaranthClock",
           "CocotbBridgeBackend", "run_on_simulator", "cocotb_bridge_test", "bridge_source",
           "backend_missing", "first_record_difference", "RECORDS", "ICARUS_DUMP_MODULE"]

#: Values of ``MixedSignalBridge.run(backend=...)``.
BACKENDS = ("amaranth", "icarus", "verilator")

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
    from tb.verif.cross_sim import simulator_missing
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
    """The bridge's ``ctx`` calls on :class:`tb.bridge.harness.BridgeHarness` in Amaranth's simulator.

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

    @property
    def cycle(self):
        return self.ctx.get(self.harness.cycle)

    def get(self, name, index=None):
        sig = getattr(self.core, name)
        return self.ctx.get(sig if index is None else sig[index])

    def set(self, name, value):
        self.ctx.set(getattr(self.core, name), value)

    def load_player(self, words):
        data_ = self.harness.player.data
        for k, wv in enumerate(words):
            self.ctx.set(data_[k], wv)

    async def tick(self):
        await self.ctx.tick()

    async def sleep(self, ticks):
        # mid-cycle wake-ups: inputs set there apply to that cycle's edge
        await self.ctx.delay((ticks - 0.5) * self.period).changed(self.harness.digest)


class AmaranthClock:
    """Amaranth's simulated time (integer femtoseconds) and its clock, for the phase rule.

    ``Simulator.add_clock(period)`` toggles the clock first at ``period / 2`` and then every
    ``period // 2`` (both converted with ``int(seconds * 1e15)``), starting low: rising edge
    ``k`` (1, 2, ...) is at ``phase + 2 (k - 1) half``. ``ctx.delay(x)`` lasts
    ``round(x * 1e15)`` fs. A wake exactly at an edge sees the values after it.
    """

    def __init__(self, period):
        self.period = period
        self.phase = int(period / 2 * 1e15)
        self.step = 2 * (int(period * 1e15) // 2)
        self.now = 0

    def edges(self, t):
        """Rising edges at or before time ``t`` (fs)."""
        return 0 if t < self.phase else (t - self.phase) // self.step + 1

    def edge_time(self, k):
        return self.phase + (k - 1) * self.step

    def delay_target(self, ticks):
        """Where ``ctx.delay((ticks - 0.5) * period)`` from now ends (fs)."""
        return self.now + round(float((ticks - 0.5) * self.period) * 1e15)


class CocotbBridgeBackend(BridgeBackend):
    """The bridge's operations on the Verilog harness under cocotb (module docstring).

    Parameters
    ----------
    session : tb.verif.cocotb_backend.CocotbSession
        Started; the backend's cycle 0 is the session's ``t0`` (the falling edge after reset).
    core : SwarmPidCore
        Gives the element layouts of the array ports (not simulated).
    ports : dict
        ``{name: (width, is_input)}`` of the harness component.
    prefix : str
        Prefix of the port handles on the toplevel (``"d0__"``).
    clock_period : float
        The bridge's clock period in seconds (Amaranth's; the phase rule is computed with it).
    """

    def __init__(self, session, core, ports, prefix, clock_period):
        import cocotb
        from cocotb.simtime import get_sim_time
        self._now_steps = lambda: get_sim_time("step")
        self.name = "verilator" if "verilator" in (cocotb.SIM_NAME or "").lower() else "icarus"
        self.session = session
        dut = session.dut
        self._handles = {}
        for name, (width, _) in ports.items():
            h = getattr(dut, prefix + name)
            if len(h) != width:
                raise ValueError(f"port {prefix + name} is {len(h)} bits wide in the simulator, "
                                 f"{width} in the design")
            self._handles[name] = h
        self._digest = self._handles["digest"]
        self._player = self._handles["player"]
        self._elements = {}
        for name, member in core.signature.members.items():
            shape = member.shape
            if isinstance(shape, data.ArrayLayout):
                elem = shape.elem_shape
                width = Shape.cast(elem).width
                kind = elem if isinstance(elem, type) and issubclass(elem, enum.Enum) else None
                self._elements[name] = (width, (1 << width) - 1, kind)
        self._cache = {}
        self.clock = AmaranthClock(clock_period)
        self._cycle = 0
        self._t0 = session.t0
        self._p = session.period_steps
        self.wakes = 0
        self._check_cycle()

    # -- values --------------------------------------------------------------------------------

    def _packed(self, name):
        v = self._cache.get(name)
        if v is None:
            h = self._handles[name]
            try:
                v = int(h.value)
            except ValueError:
                from tb.verif.cocotb_backend import UnresolvedValueError
                raise UnresolvedValueError(f"harness port {name} reads {str(h.value)!r} in "
                                           f"cycle {self._cycle}") from None
            self._cache[name] = v
        return v

    @property
    def cycle(self):
        return self._cycle

    def get(self, name, index=None):
        v = self._packed(name)
        if index is None:
            return v
        width, mask, kind = self._elements[name]
        v = (v >> (width * index)) & mask
        return v if kind is None else kind(v)

    def set(self, name, value):
        self._handles[name].value = int(value)

    def load_player(self, words):
        packed = 0
        for k, wv in enumerate(words):
            packed |= int(wv) << (2 * k)
        self._player.value = packed

    # -- time ----------------------------------------------------------------------------------

    def _point(self, cycle):
        """Simulator time (steps) where the loop reads and writes in ``cycle``: a quarter period
        before rising edge ``cycle + 1``."""
        return self._t0 + cycle * self._p + self._p // 4

    def _check_cycle(self):
        hw = self._packed("cycle")
        if hw != self._cycle:
            raise RuntimeError(f"bridge on {self.name}: the harness counts {hw} cycles, the "
                               f"backend {self._cycle} (a wake-up missed its clock cycle)")

    def _woke(self, t_fs, cycle):
        self.clock.now = t_fs
        self._cycle = cycle
        self._cache.clear()
        self.wakes += 1
        self._check_cycle()

    async def _goto(self, cycle):
        from cocotb.triggers import Timer
        await Timer(self._point(cycle) - self._now_steps(), "step")

    async def tick(self):
        k = self._cycle + 1
        await self._goto(k)
        self._woke(self.clock.edge_time(k), k)

    async def sleep(self, ticks):
        from cocotb.triggers import First, Timer
        target = self.clock.delay_target(ticks)
        c_target = self.clock.edges(target)
        if c_target == self._cycle:
            # no rising edge before the wake: nothing in the design can change meanwhile
            self._woke(target, c_target)
            return
        before = self._packed("digest")
        end = self._point(c_target)
        while True:
            timer = Timer(end - self._now_steps(), "step")
            fired = await First(timer, self._digest.value_change)
            if fired is timer:
                self._woke(target, c_target)
                return
            now = self._now_steps()
            k, off = divmod(now - self._t0 + self._p // 2, self._p)
            if off or not self._cycle < k <= c_target:
                raise RuntimeError(f"bridge on {self.name}: the digest changed at {now} steps, "
                                   f"not at a rising clock edge of cycles {self._cycle + 1}.."
                                   f"{c_target} (an output follows an input combinationally?)")
            await Timer(self._point(k) - now, "step")
            self._cache.clear()
            if self._packed("digest") != before:
                self._woke(self.clock.edge_time(k), k)
                return
            if k == c_target:                    # a glitch, and the time is up anyway
                self._woke(target, c_target)
                return


# -- comparing runs ------------------------------------------------------------------------------

#: The records of a :class:`~tb.bridge.mixed_signal.BridgeRun` that must be equal on every backend: the
#: counts, the digital record (grants, states, codes on the switches, store, tuner busy,
#: evaluations, comparator bits, faults), the candidates, the tunes (results and fitness), every
#: input given to the core, and the analog samples (the same inputs give the same floats).
RECORDS = ("digital", "candidates", "tunes", "stimulus", "analog", "ticks", "wakes")


def _record_tick(record):
    if isinstance(record, dict):
        return record.get("tick", record.get("start"))
    if isinstance(record, tuple) and record and isinstance(record[0], int):
        return record[0]
    return None


def first_record_difference(ref, got, ref_name="amaranth", got_name="cocotb"):
    """``None`` if the two runs have the same :data:`RECORDS`, else a message naming the first
    differing record (the earliest tick over all the record lists; then the counts).

    ``ref`` and ``got`` are :class:`~tb.bridge.mixed_signal.BridgeRun` objects (or dicts of the records).
    """
    def field_of(run, name):
        return run[name] if isinstance(run, dict) else getattr(run, name)

    found = []
    for name in RECORDS:
        a, b = field_of(ref, name), field_of(got, name)
        if a == b:
            continue
        if name == "analog":
            for ch, (sa, sb) in enumerate(zip(a, b)):
                if sa != sb:
                    k = next((k for k, (x, y) in enumerate(zip(sa, sb)) if x != y),
                             min(len(sa), len(sb)))
                    x = sa[k] if k < len(sa) else "<none>"
                    y = sb[k] if k < len(sb) else "<none>"
                    tick = _record_tick(x if k < len(sa) else y)
                    found.append((tick, f"analog[{ch}][{k}]", x, y))
                    break
            continue
        if not isinstance(a, list):
            found.append((None, name, a, b))
            continue
        k = next((k for k, (x, y) in enumerate(zip(a, b)) if x != y), min(len(a), len(b)))
        x = a[k] if k < len(a) else "<none: the record ends here>"
        y = b[k] if k < len(b) else "<none: the record ends here>"
        tick = _record_tick(x if k < len(a) else y)
        found.append((tick, f"{name}[{k}]", x, y))
    if not found:
        return None
    found.sort(key=lambda f: (f[0] is None, f[0] if f[0] is not None else 0))
    tick, where, x, y = found[0]
    at = f" (tick {tick})" if tick is not None else ""
    others = ", ".join(f[1] for f in found[1:])
    return (f"first differing record: {where}{at}\n  {ref_name}: {x}\n  {got_name}: {y}"
            + (f"\n  also differ: {others}" if others else ""))


# -- caller side ---------------------------------------------------------------------------------


def _period_ns(clock_period):
    steps = round(clock_period * 1e12)           # cross_sim's TIMESCALE precision: 1 ps
    if steps <= 0 or steps % 4 or abs(steps * 1e-12 - clock_period) > 1e-6 * clock_period:
        raise ValueError(f"MixedSignalBridge clock_period must be a multiple of 4 ps on the "
                         f"cocotb backends, not {clock_period!r}")
    return steps / 1000 if steps % 1000 else steps // 1000


def bridge_source(core, window, simulator):
    """``(verilog, bundle)`` of a bridge build: the harness wrapper (top
    :data:`tb.verif.cross_sim.TOP`), the core's own Verilog and, for Icarus, the dump module."""
    from tb.verif.cross_sim import Bundle
    from tb.bridge.harness_component import bridge_verilog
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


def _say(bridge, text):
    if bridge.progress:
        print(text, file=sys.stderr, flush=True)


def run_on_simulator(bridge, simulator, core, events, duration, idle_stop, factory, vcd):
    """``MixedSignalBridge.run`` on ``simulator``: build, run the loop in the simulator
    process, return the :class:`~tb.bridge.mixed_signal.BridgeRun` (and set ``bridge.analog``).

    Raises
    ------
    tb.verif.cross_sim.CrossSimError
        If the simulator is missing, the build fails, or the loop raised in the simulator
        (with its traceback).
    ValueError
        If the channel factory or an event cannot be pickled for the simulator process.
    """
    from tb.verif.cross_sim import CrossSimError, build, run_cocotb
    t_start = time.perf_counter()
    missing = backend_missing(simulator)
    if missing:
        raise CrossSimError(f"backend {simulator} is not available: {missing}")
    period_ns = _period_ns(bridge.clock_period)
    # the evaluators travel too, in case the caller replaced them after construction
    payload = {"init": bridge._init_args, "evaluators": bridge.evaluators,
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
    _say(bridge, f"  ... {simulator}: building the Verilog (cached in sim_build/xsim)")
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
        _say(bridge, f"  ... {simulator}: running the bridge in the simulator")
        data_ = run_cocotb(simulator, build_dir, spec, testcase="run_bridge", keep=True,
                           plusargs=plusargs, test_args=test_args,
                           icarus_vcd=waves and simulator == "icarus")
        run_dir = Path(data_["log"]).parent
        try:
            result_path = run_dir / "bridge.pkl"
            if not result_path.exists():
                from tb.verif.cross_sim import _tail
                raise CrossSimError(f"bridge on {simulator} wrote no result; end of "
                                    f"{data_['log']}:\n{_tail(data_['log'])}")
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
    _say(bridge, f"  ... {simulator}: {run.ticks} ticks in {run.wall:.1f} s of loop "
                 f"(+{run.setup_wall:.1f} s build/start-up)")
    return run


def _shift_vcd(src, dst, offset):
    """Copy VCD ``src`` to ``dst`` with every time reduced by ``offset`` (clamped at 0; the
    changes before ``offset`` are the start-up, and their end state is the state at 0)."""
    from tb.io.atomic import atomic_write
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


# -- simulator side ------------------------------------------------------------------------------


async def cocotb_bridge_test(dut):
    """The body of ``tb.verif.cocotb_entry.run_bridge``: one bridge run on the toplevel ``dut``.

    Writes ``bridge.pkl`` beside the spec's ``out`` (``{"ok", "run", "analog", "t0_steps"}``
    or ``{"ok": False, "error", "traceback"}``) and a small JSON status to ``out``.
    """
    from tb.io.atomic import atomic_write
    from tb.verif.cocotb_backend import CocotbSession
    spec_path = os.environ["SWARMPID_XSIM_SPEC"]
    with open(spec_path) as f:
        spec = json.load(f)
    out = Path(spec["out"])
    result = {"ok": False}
    try:
        with open(spec["bridge_input"], "rb") as f:
            payload = pickle.load(f)
        inst = spec["instances"]["d0"]
        ports = {name: (w, bool(i)) for name, (w, i) in inst["ports"].items()}
        prefix = inst["prefix"]
        inputs = [prefix + n for n, (_, i) in ports.items() if i]
        outputs = [prefix + n for n, (_, i) in ports.items() if not i]
        session = CocotbSession(dut, period_ns=spec["period_ns"])
        await session.start(inputs, outputs)
        from tb.bridge.mixed_signal import MixedSignalBridge
        bridge = MixedSignalBridge(**payload["init"])
        bridge.evaluators = payload["evaluators"]
        be = CocotbBridgeBackend(session, bridge.core, ports, prefix, bridge.clock_period)
        run = bridge._start_run(payload["events"], payload["factory"])
        run.backend = be.name
        await bridge._couple(be, run, payload["events"], payload["duration"],
                             payload["idle_stop"])
        result = {"ok": True, "run": run, "analog": bridge.analog, "t0_steps": session.t0}
    except Exception as e:
        result = {"ok": False, "error": f"{type(e).__name__}: {e}",
                  "traceback": traceback.format_exc()}
    tmp = out.with_name("bridge.pkl.tmp")
    tmp.write_bytes(pickle.dumps(result))
    os.replace(tmp, out.with_name("bridge.pkl"))
    with atomic_write(out) as f:
        json.dump({"ok": result["ok"], "error": result.get("error", "")}, f)
