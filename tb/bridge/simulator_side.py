"""The simulator side of the mixed-signal bridge's cocotb backends: what runs inside the
cocotb process (Icarus Verilog, Verilator).

:func:`cocotb_bridge_test` (the body of the cocotb test ``tb.bridge.cocotb_entry.run_bridge``,
started by :func:`tb.bridge.backends.run_on_simulator`) starts the design
(:class:`tb.verif.cocotb_backend.CocotbSession`: inputs 0, Icarus' comb kick, one reset cycle;
cycle 0 is the falling edge after it, Amaranth's time 0), rebuilds the bridge from the caller's
pickle, runs the coupling loop on a :class:`CocotbBridgeBackend` over the Verilog harness
(:class:`tb.bridge.harness_component.BridgeHarnessComponent`) and pickles the
:class:`~tb.bridge.records.BridgeRun` and the analog channels back.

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
"""

import enum
import json
import os
import pickle
import traceback
from pathlib import Path

import cocotb
from amaranth.hdl import Shape
from amaranth.lib import data
from cocotb.simtime import get_sim_time
from cocotb.triggers import First, Timer

from tb.bridge.backends import BridgeBackend
from tb.bridge.harness import pack_words
from tb.bridge.mixed_signal import MixedSignalBridge
from tb.io.atomic import atomic_write
from tb.verif.cocotb_backend import CocotbSession, UnresolvedValueError

__all__ = ["AmaranthClock", "CocotbBridgeBackend", "cocotb_bridge_test"]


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
        """Time of rising edge ``k`` (fs)."""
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
        self._player.value = pack_words(words)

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

    @staticmethod
    def _now_steps():
        return get_sim_time("step")

    async def _goto(self, cycle):
        await Timer(self._point(cycle) - self._now_steps(), "step")

    async def tick(self):
        k = self._cycle + 1
        await self._goto(k)
        self._woke(self.clock.edge_time(k), k)

    async def sleep(self, ticks):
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


async def cocotb_bridge_test(dut):
    """The body of ``tb.bridge.cocotb_entry.run_bridge``: one bridge run on the toplevel ``dut``.

    Writes ``bridge.pkl`` beside the spec's ``out`` (``{"ok", "run", "analog", "t0_steps"}``
    or ``{"ok": False, "error", "traceback"}``) and a small JSON status to ``out``.
    """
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
        bridge = MixedSignalBridge(**payload["init"])
        bridge.evaluators = payload["evaluators"]
        be = CocotbBridgeBackend(session, bridge.core, ports, prefix, bridge.clock_period)
        run = await bridge.run_on(be, payload["events"], payload["duration"],
                                  payload["idle_stop"], payload["factory"])
        result = {"ok": True, "run": run, "analog": bridge.analog, "t0_steps": session.t0}
    except Exception as e:
        result = {"ok": False, "error": f"{type(e).__name__}: {e}",
                  "traceback": traceback.format_exc()}
    tmp = out.with_name("bridge.pkl.tmp")
    tmp.write_bytes(pickle.dumps(result))
    os.replace(tmp, out.with_name("bridge.pkl"))
    with atomic_write(out) as f:
        json.dump({"ok": result["ok"], "error": result.get("error", "")}, f)
