"""Drivers that run the core under :class:`~tb.verif.invariants.CoreMonitor`.

:class:`CoreProbe` wraps a :class:`~hdl.core.SwarmPidCore` for simulation: an explicit
``sync`` clock domain whose ``rst`` the testbench drives (``ctx.set(probe.rst, 1)``:
synchronous reset, registers at their reset values in the next cycle), and every output packed
into one signal so that a cycle costs one ``ctx.get``. :func:`run_external` runs the core with
``tuner="external"`` and a :class:`ScriptedTuner`, optionally in lockstep with
:class:`~hdl.core.SwarmPidCoreModel`; :func:`run_model` runs the model alone (long runs);
:func:`run_pso` runs the core with its PSO tuner and an external fitness, checking every
candidate against :class:`~hdl.pso_tuner.PsoTunerModel`. The stimulus comes from
:func:`tb.verif.disturbances.plan_masks`, the bounds checked from :mod:`tb.verif.bounds`.

The core they run is the plain one (:data:`hdl.core.PLAIN_CORE`: no synchronisers, switch
controls from the logic's nets) unless ``params`` say otherwise: the bounds D, H, Q are the
plain logic's, exact on it; ``input_sync`` (which the monitors follow through
:func:`synchronised`) is drawn by the random configurations, the registered switches are
checked beside the plain core in ``tests/test_core_switch_regs.py``.
"""

import random

from amaranth.hdl import Cat, ClockDomain, Elaboratable, Module, Signal, Value
from amaranth.sim import Simulator

from hdl.control_box import BlockState
from hdl.core import PLAIN_CORE, SwarmPidCore, SwarmPidCoreModel
from hdl.pso_tuner import PsoTunerModel

from tb.verif.bounds import hold_bound, pso_latency_bound, queue_bound, service_bound
from tb.verif.invariants import CoreMonitor, InvariantError
from tb.verif.pysim_memory import skip_empty_writes

__all__ = ["CoreProbe", "ScriptedTuner", "run_external", "run_model", "run_pso",
           "synchronised"]


# ------------------------------------------------------------------------------------------
# The probe: reset domain + one packed output word

_BLOCK_ARRAYS = ("select", "kp", "ki", "kd", "state")
_CHANNEL_ARRAYS = ("store_kp", "store_ki", "store_kd")
_SCALARS = ("busy", "tuning", "tick", "faulted")
_EXTERNAL = ("start", "channel", "block", "init_kp", "init_ki", "init_kd")
_PSO = ("tuner_busy", "eval_start", "cand_kp", "cand_ki", "cand_kd", "eval_channel",
        "improved", "result_kp", "result_ki", "result_kd", "best_fitness", "init_fitness",
        "evals_actual")


class CoreProbe(Elaboratable):
    """A :class:`~hdl.core.SwarmPidCore` with a drivable synchronous reset and a packed
    output word.

    Attributes
    ----------
    core : SwarmPidCore
    rst : Signal
        The ``sync`` domain's reset: set it to 1 in a cycle and every register of the core
        holds its reset value in the next cycle.
    digest : Signal
        Every output of the core, concatenated; :meth:`decode` unpacks it.
    """

    def __init__(self, core):
        self.core = core
        self.domain = ClockDomain("sync")
        self.rst = self.domain.rst
        m, n = core.pid_blocks, core.channels
        fields = []          # (key, width, count) ; count None = scalar
        values = []
        for name in _BLOCK_ARRAYS:
            v = Value.cast(getattr(core, name))
            fields.append((name, len(v) // m, m))
            values.append(v)
        for name in _CHANNEL_ARRAYS:
            v = Value.cast(getattr(core, name))
            fields.append((name, len(v) // n, n))
            values.append(v)
        for name in _SCALARS:
            v = Value.cast(getattr(core, name))
            fields.append((name, len(v), None))
            values.append(v)
        if core.tuner_kind == "external" and core.tuners > 1:
            # T ports: ``tuner_start`` a T-bit word, the others one element per port (the
            # form of ControlBoxModel's outputs)
            ports = [core.tuner[t] for t in range(core.tuners)]
            for name in _EXTERNAL:
                parts = [Value.cast(getattr(p, name)) for p in ports]
                count = None if name == "start" else core.tuners
                fields.append(("tuner_" + name, len(parts[0]) if count else core.tuners,
                               count))
                values.append(Cat(*parts))
        elif core.tuner_kind == "external":
            for name in _EXTERNAL:
                v = Value.cast(getattr(core.tuner, name))
                fields.append(("tuner_" + name, len(v), None))
                values.append(v)
        else:
            for name in _PSO:
                v = Value.cast(getattr(core, name))
                fields.append((name, len(v), None))
                values.append(v)
        self._fields = []
        offset = 0
        for key, width, count in fields:
            self._fields.append((key, offset, width, count))
            offset += width * (count or 1)
        self.digest = Signal(offset)
        self._values = values

    def elaborate(self, platform):
        m = Module()
        m.domains.sync = self.domain
        m.submodules.core = self.core
        m.d.comb += self.digest.eq(Cat(*self._values))
        return m

    def decode(self, word):
        """The outputs in ``word`` as a dict in :meth:`SwarmPidCoreModel.outputs` form."""
        out = {}
        for key, offset, width, count in self._fields:
            mask = (1 << width) - 1
            if count is None:
                out[key] = (word >> offset) & mask
            else:
                vals = [(word >> (offset + k * width)) & mask for k in range(count)]
                if key == "state":
                    vals = [BlockState(v) for v in vals]
                out[key] = vals
        return out


# ------------------------------------------------------------------------------------------
# A tuner for the external port

class ScriptedTuner:
    """The tuner side of the external tuner port, with an exact latency.

    ``done`` comes exactly ``latency`` cycles after the cycle of ``start`` (an int, or a
    ``(lo, hi)`` range drawn per tune); ``busy`` is high from the cycle after ``start`` to the
    ``done`` cycle (the port protocol of :func:`hdl.signatures.tuner_port_signature`). The
    result codes and ``improved`` are drawn from ``rng``.

    Attributes
    ----------
    tunes : list of dict
        ``channel``, ``block``, ``init``, ``codes``, ``improved``, ``start``, ``done``.
    """

    def __init__(self, gain_bits, latency, rng=None, p_improved=0.5):
        self.top = (1 << gain_bits) - 1
        self.latency = latency
        self.rng = rng or random.Random(0)
        self.p_improved = p_improved
        self.tunes = []
        self.reset()

    @property
    def max_latency(self):
        return self.latency if isinstance(self.latency, int) else self.latency[1]

    def reset(self):
        """Back to idle (a tune in progress is dropped)."""
        self.current = None

    def inputs(self, cycle):
        """The port inputs of the core in ``cycle``."""
        t = self.current
        if t is None or cycle <= t["start"]:
            return _IDLE
        done = cycle == t["done"]
        if done:
            return dict(busy=1, done=1, kp=t["codes"][0], ki=t["codes"][1], kd=t["codes"][2],
                        improved=int(t["improved"]))
        return _BUSY

    def clock(self, cycle, outs):
        """The clock edge that ends ``cycle``; ``outs`` are the core's outputs in it."""
        t = self.current
        if t is not None and cycle >= t["done"]:
            self.tunes.append(t)
            self.current = t = None
        if outs["tuner_start"]:
            if t is not None:
                raise InvariantError(f"cycle {cycle}: tuner start while the tuner is busy "
                                         f"(tune started in cycle {t['start']})")
            lat = self.latency if isinstance(self.latency, int) else \
                self.rng.randint(*self.latency)
            r = self.rng
            self.current = {
                "channel": outs["tuner_channel"], "block": outs["tuner_block"],
                "init": (outs["tuner_init_kp"], outs["tuner_init_ki"], outs["tuner_init_kd"]),
                "codes": (r.randint(0, self.top), r.randint(0, self.top),
                          r.randint(0, self.top)),
                "improved": r.random() < self.p_improved, "start": cycle, "done": cycle + lat}


_IDLE = dict(busy=0, done=0, kp=0, ki=0, kd=0, improved=0)
_BUSY = dict(busy=1, done=0, kp=0, ki=0, kd=0, improved=0)


# ------------------------------------------------------------------------------------------
# Drivers

def _bounds(params, latency, pid_blocks, channels):
    t_o, r = params.get("t_o", 64), params.get("max_retunes", 3)
    d = params.get("sample_div", 1)
    d = max(d) if isinstance(d, (tuple, list)) else d
    return (service_bound(channels, pid_blocks, t_o, r, latency, d),
            hold_bound(t_o, r, pid_blocks, latency, d),
            queue_bound(pid_blocks, latency))


def synchronised(oob, stages):
    """The ``out_of_band`` masks the core's logic sees each cycle behind ``stages``
    synchroniser flops (``SwarmPidCore(input_sync=)``): the input ``stages`` cycles earlier,
    0 before that (the flops are not reset, so a reset does not interrupt the delay). The
    invariant monitors judge the logic against these."""
    oob = list(oob)
    return oob if not stages else [0] * stages + oob[:len(oob) - stages]


def _plain(params):
    """``params`` with the plain core's options (:data:`~hdl.core.PLAIN_CORE`) where they do
    not give them (a new dict)."""
    return {**PLAIN_CORE, **params}


def _monitor_for(params, tuner, latency, check_bounds, fitness=None):
    core = SwarmPidCoreModel(**{k: v for k, v in _plain(params).items()
                                if k in ("channels", "pid_blocks", "gain_bits", "t_o",
                                         "settle", "max_retunes", "sample_div",
                                         "initial_gains", "fault_retry", "input_sync",
                                         "switch_regs")})
    n, m = core.channels, core.pid_blocks
    if check_bounds:
        wait, hold, queue = _bounds(params, latency, m, n)
    else:
        wait = hold = queue = None
    return CoreMonitor(n, m, core.gain_bits, core.ctrl.max_retunes, core.initial_gains,
                       tuner=tuner, wait_bound=wait, hold_bound=hold, queue_bound=queue,
                       fitness=fitness, fault_retry=core.fault_retry), core


def run_external(params, oob, resets, *, latency=7, seed=0, p_improved=0.5,
                 compare_model=True, check_bounds=True, tuner_resets=True, coverage=None):
    """Run :class:`SwarmPidCore` (``tuner="external"``) under :class:`CoreMonitor`.

    Parameters
    ----------
    params : dict
        Core parameters (``tuner`` is set here).
    oob, resets : list
        ``out_of_band`` mask and reset flag per cycle (:func:`plan_masks`).
    latency : int or (int, int)
        The :class:`ScriptedTuner`'s latency.
    compare_model : bool
        Also run :class:`SwarmPidCoreModel` in lockstep (reset with the RTL) and require equal
        outputs every cycle.
    check_bounds : bool
        Check D, H, Q (computed from ``params`` and the largest latency).
    tuner_resets : bool
        Reset the tuner with the chip (False: an off-chip tuner that keeps running through the
        chip's reset and answers a tune the chip has forgotten).
    coverage : tb.verif.coverage.CoreCoverage, optional
        Fed every cycle what the monitor sees (functional coverage).

    Returns
    -------
    RunStats
    """
    params = _plain(params)
    probe = CoreProbe(SwarmPidCore(tuner="external", **params))
    core = probe.core
    tuner = ScriptedTuner(core.gain_bits, latency, random.Random(seed), p_improved)
    monitor, model = _monitor_for(params, "external", tuner.max_latency, check_bounds)
    model_tuner = ScriptedTuner(core.gain_bits, latency, random.Random(seed), p_improved)
    port = core.tuner
    cycles = len(oob)
    seen = synchronised(oob, params["input_sync"])

    async def bench(ctx):
        last_inputs = None
        for t in range(cycles):
            ti = tuner.inputs(t)
            if ti is not last_inputs:
                for k, v in ti.items():
                    ctx.set(getattr(port, k), v)
                last_inputs = ti
            ctx.set(core.out_of_band, oob[t])
            rst = resets[t]
            ctx.set(probe.rst, int(rst))
            outs = probe.decode(ctx.get(probe.digest))
            monitor.observe(outs, seen[t], rst, ti,
                            tuner.current["channel"] if tuner.current else None)
            if coverage is not None:
                coverage.observe(outs, seen[t], rst, ti)
            if compare_model:
                want = model.outputs()
                for key, value in want.items():
                    if outs[key] != value:
                        raise InvariantError(f"cycle {t}: RTL {key} {outs[key]} != model "
                                                 f"{value}")
                mi = model_tuner.inputs(t)
                if rst:
                    model.reset(oob[t])
                else:
                    model.step(oob[t], **mi)
                model_tuner.clock(t, want)
                if rst and tuner_resets:
                    model_tuner.reset()
            tuner.clock(t, outs)
            if rst and tuner_resets:
                tuner.reset()
            await ctx.tick()

    skip_empty_writes()      # a disabled write port costs nothing (pysim_memory)
    sim = Simulator(probe)
    sim.add_clock(1e-6)
    sim.add_testbench(bench)
    sim.run()
    stats = monitor.finish()
    stats.tunes = len(tuner.tunes)
    return stats


def run_model(params, oob, resets, *, latency=7, seed=0, p_improved=0.5, check_bounds=True,
              coverage=None):
    """As :func:`run_external` on :class:`SwarmPidCoreModel` alone (for long runs)."""
    monitor, model = _monitor_for(params, "external",
                                  latency if isinstance(latency, int) else latency[1],
                                  check_bounds)
    tuner = ScriptedTuner(model.gain_bits, latency, random.Random(seed), p_improved)
    seen = synchronised(oob, model.input_sync)
    for t in range(len(oob)):
        outs = model.outputs()
        ti = tuner.inputs(t)
        rst = resets[t]
        monitor.observe(outs, seen[t], rst, ti,
                        tuner.current["channel"] if tuner.current else None)
        if coverage is not None:
            coverage.observe(outs, seen[t], rst, ti)
        if rst:
            model.reset(oob[t])
        else:
            model.step(oob[t], **ti)
        tuner.clock(t, outs)
        if rst:
            tuner.reset()
    return monitor.finish()


def run_pso(params, pso, fitness, oob, resets, *, latency=2, noise=None, seed=0,
            check_bounds=True, coverage=None):
    """Run :class:`SwarmPidCore` with its PSO tuner and ``fitness="external"`` under
    :class:`CoreMonitor`, checking each tune against :class:`PsoTunerModel`.

    Parameters
    ----------
    params : dict
        Core parameters.
    pso : dict
        :class:`~hdl.pso_tuner.PsoTuner` parameters.
    fitness : callable
        ``fitness(channel, codes) -> int``: the plant experiment's result.
    noise : callable, optional
        ``noise(rng) -> int`` added to every measurement (clipped at 0): the measured fitness
        is then not repeatable, and do-no-harm is checked against the tune's own measurements.
    latency : int
        Cycles from ``eval_start`` to ``fitness_valid``.
    check_bounds : bool
        Check D, H, Q with the tuner latency :func:`pso_latency_bound`.
    coverage : tb.verif.coverage.CoreCoverage, optional
        Fed every cycle what the monitor sees, and every finished tune's
        :class:`~hdl.pso_tuner.PsoResult` (functional coverage).

    Every candidate the RTL requests must be the next request of a :class:`PsoTunerModel`
    fed the same measurements; the model is reset with the chip (its LFSR goes back to the
    seed), so a tune after a reset must be that of a fresh chip.

    Returns
    -------
    (RunStats, list of dict)
        The statistics and one record per finished tune (``channel``, ``init``, ``codes``,
        ``improved``, ``best``, ``init_fitness``).
    """
    params = _plain(params)
    probe = CoreProbe(SwarmPidCore(tuner="pso", fitness="external", pso=pso, **params))
    seen = synchronised(oob, params["input_sync"])
    core = probe.core
    rng = random.Random(seed)
    oracle = None if noise is not None else fitness
    cfg = core.pso_config
    big_l = pso_latency_bound(cfg.particles, cfg.iterations, latency, cfg.memo_bits,
                              cfg.eval_budget, cfg.local_dirs, cfg.local_steps)
    monitor, _ = _monitor_for(params, "pso", big_l, check_bounds, fitness=oracle)
    fbits = (1 << 16) - 1
    model = PsoTunerModel(gain_bits=core.gain_bits, channels=core.channels, **pso)
    records = []
    cycles = len(oob)

    async def bench(ctx):
        gen = None
        pending = None            # (cycle due, value)
        expected = None
        prev_busy = 0
        for t in range(cycles):
            outs = probe.decode(ctx.get(probe.digest))
            rst = resets[t]
            busy = outs["tuner_busy"]
            valid = 0
            if pending is not None and pending[0] == t:
                valid = 1
                ctx.set(core.fitness, pending[1])
                answer = pending[1]
                pending = None
            ctx.set(core.fitness_valid, valid)
            if busy and not prev_busy and gen is None:
                gen = model.tune(tuple(store_of(outs, outs["eval_channel"])))
                expected = next(gen)
            if outs["eval_start"]:
                cand = (outs["cand_kp"], outs["cand_ki"], outs["cand_kd"])
                ch = outs["eval_channel"]
                if expected is None or cand != expected:
                    raise InvariantError(f"cycle {t}: RTL candidate {cand} != model "
                                             f"{expected}")
                value = fitness(ch, cand)
                if noise is not None:
                    value = max(0, value + noise(rng))
                value = min(value, fbits)
                pending = (t + latency, value)
                requested = value
                try:
                    expected = gen.send(requested)
                except StopIteration as stop:
                    expected = None
                    res = stop.value
                    records.append({"channel": ch, "init": res.init_codes, "codes": res.codes,
                                    "improved": res.improved, "best": res.fitness,
                                    "init_fitness": res.init_fitness, "model": res})
            if prev_busy and not busy and not rst:
                gen = None
                if records:
                    r = records[-1]
                    got = (outs["result_kp"], outs["result_ki"], outs["result_kd"])
                    if got != r["codes"] or bool(outs["improved"]) != r["improved"] or \
                            outs["best_fitness"] != r["best"] or \
                            outs["init_fitness"] != r["init_fitness"]:
                        raise InvariantError(f"cycle {t}: RTL result {got} improved "
                                                 f"{outs['improved']} != model {r}")
                    if coverage is not None:
                        coverage.tune(r["model"])      # the tune the RTL just finished
            ctx.set(core.out_of_band, oob[t])
            ctx.set(probe.rst, int(rst))
            monitor.observe(outs, seen[t], rst)
            if coverage is not None:
                coverage.observe(outs, seen[t], rst)
            prev_busy = busy
            if rst:
                model.reset()
                gen = expected = pending = None
                prev_busy = 0
            await ctx.tick()

    def store_of(outs, c):
        return (outs["store_kp"][c], outs["store_ki"][c], outs["store_kd"][c])

    skip_empty_writes()      # a disabled write port costs nothing (pysim_memory)
    sim = Simulator(probe)
    sim.add_clock(1e-6)
    sim.add_testbench(bench)
    sim.run()
    return monitor.finish(), records
