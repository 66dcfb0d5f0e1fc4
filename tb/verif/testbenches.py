"""The reusable testbenches: ``async def name(be, **params) -> list[Transaction]``.

Each one is written against :class:`~tb.verif.backend.SimBackend` only, so it runs unchanged on
Amaranth's simulator (:func:`run_amaranth`) and, through cocotb, on the generated Verilog under
Icarus Verilog or Verilator (:mod:`tb.verif.cross_sim`). It builds a
:class:`~tb.verif.drivers.CycleLoop` with drivers, monitors, a lock-step scoreboard against the
block's reference model and the invariant checkers; any violation raises in the cycle it
happens. It returns the monitors'
transaction stream, ended by one ``bench.end`` transaction with a few counts, which is what the
cross-simulation compares.

Every testbench is registered in :data:`TESTBENCHES` with the kind of design it drives
(``"allocator"``, ``"control_box"`` or ``"core"``). Its keyword parameters with defaults are
its whole configuration: the ones named in :data:`DUT_PARAMS` for its kind configure the design
(:meth:`Testbench.make_dut`), the others the stimulus. Parameters are JSON values, so a job can
be sent to a simulator process as is.

Writing a new one: an ``async def`` taking the backend and keyword parameters with defaults
(the design's parameters among them), building a :class:`~tb.verif.drivers.CycleLoop` with drivers,
monitors and checkers, and returning the transactions::

    @testbench("core")
    async def core_my_case(be, channels=3, pid_blocks=1, gain_bits=4, t_o=12, settle=3,
                           max_retunes=2, sample_div=1, initial_gains=None, cycles=100):
        return await core_bench(be, dut_params_from("core", locals()), [Pulse(0, 5, 9)],
                                cycles)

Then ``run_amaranth("core_my_case")`` runs it on Amaranth, and
``tb.verif.cross_sim.CrossSim("icarus", [Job("core_my_case")]).run()`` on the Verilog. A testbench
may live in another module: the simulator process imports the module that defines it
(``Testbench.module``) before looking it up, and :func:`register_dut` adds a kind of design.
"""

import inspect
import json
from dataclasses import dataclass

from hdl.allocator import Allocator
from hdl.control_box import BlockState, ControlBox
from hdl.core import PLAIN_CORE, SwarmPidCore

from tb.verif.backend import AmaranthBackend, unpack
from tb.verif.drivers import (BlockEpisode, BurstyDriver, ControlBoxStimulus, CycleLoop,
                              DisturbanceDriver, FakeTuner, Pulse, PulseTrain, RandomReleaser,
                              UntilServed)
from tb.verif.monitors import (AllocatorMonitor, ControlStateMonitor, StrobeMonitor,
                               TunerPortMonitor, core_monitors)
from tb.verif.scoreboard import (AllocatorAdapter, ControlBoxAdapter, CoreAdapter,
                                 ExclusivityChecker, FairnessChecker, LockstepScoreboard,
                                 StateChecker)
from tb.verif.transactions import Transaction, TransactionLog

__all__ = ["TESTBENCHES", "DUT_PARAMS", "Testbench", "testbench", "make_dut", "register_dut",
           "unregister_dut", "CORE_PARAMS",
           "run_amaranth", "core_bench", "dut_params_from"]

#: Design parameters per kind of design under test, in constructor order.
DUT_PARAMS = {
    "allocator": ("channels", "pid_blocks"),
    "control_box": ("channels", "pid_blocks", "gain_bits", "t_o", "settle", "max_retunes"),
    "core": ("channels", "pid_blocks", "gain_bits", "t_o", "settle", "max_retunes",
             "sample_div", "initial_gains", "fault_retry", "tuners"),
}


#: Design parameters added after the first testbenches, with the value that leaves them out
#: (the design's default). The testbenches pass ``fault_retry`` (0 unless they test the retry)
#: explicitly, as the core's default is a retry after 4 x t_o.
OPTIONAL_PARAMS = {"core": {"fault_retry": None, "tuners": 1}}


def _core_external(**params):
    # The external tuner port: the fake tuner plays the tuner, and the scoreboard's model
    # (SwarmPidCoreModel) covers exactly this configuration. The plain core (PLAIN_CORE: no
    # synchronisers, unregistered switches): the testbenches' recorded streams and bounds
    # are the plain logic's timing (the chip's options are checked beside the plain core in
    # tests/test_core_input_sync.py and tests/test_core_switch_regs.py).
    if isinstance(params.get("sample_div"), list):
        params["sample_div"] = tuple(params["sample_div"])
    return SwarmPidCore(**params, **PLAIN_CORE, tuner="external")


_FACTORIES = {
    "allocator": lambda channels, pid_blocks: Allocator(channels, pid_blocks),
    "control_box": lambda **p: ControlBox(**p),
    "core": _core_external,
}


def register_dut(kind, params, factory):
    """Add a kind of design: ``factory(**{name: value for name in params})`` makes one.

    For testbenches in other modules (the mixed-signal bridge, for instance) that drive a
    design this module does not know.
    """
    if kind in DUT_PARAMS:
        raise ValueError(f"design kind {kind!r} is already registered")
    DUT_PARAMS[kind] = tuple(params)
    _FACTORIES[kind] = factory


def unregister_dut(kind):
    """Remove a kind of design added by :func:`register_dut` (nothing if it is not there).

    Parameters
    ----------
    kind : str
        The kind given to :func:`register_dut`.
    """
    DUT_PARAMS.pop(kind, None)
    _FACTORIES.pop(kind, None)


def make_dut(kind, params):
    """A fresh design of ``kind`` with ``params`` (a dict of :data:`DUT_PARAMS` entries)."""
    try:
        factory = _FACTORIES[kind]
    except KeyError:
        raise ValueError(f"unknown design kind {kind!r}") from None
    return factory(**dict(params))


def _json(value):
    """``value`` as it comes back from JSON (tuples become lists), so that the Amaranth run and a
    simulator process see identical parameters."""
    return json.loads(json.dumps(value))


@dataclass(frozen=True)
class Testbench:
    """A registered testbench.

    Attributes
    ----------
    name : str
    func : async callable
        ``func(be, **params)``.
    dut : str
        Kind of design, a key of :data:`DUT_PARAMS`.
    defaults : dict
        The function's keyword defaults.
    """

    name: str
    func: object
    dut: str
    defaults: dict

    @property
    def module(self):
        """The module that defines (and on import registers) the testbench."""
        return self.func.__module__

    def params(self, **overrides):
        """All parameters (defaults updated by ``overrides``), JSON-normalised.

        Raises
        ------
        TypeError
            For a parameter the testbench does not have.
        """
        unknown = set(overrides) - set(self.defaults)
        if unknown:
            raise TypeError(f"testbench {self.name} has no parameter(s) {sorted(unknown)}; "
                            f"it has {sorted(self.defaults)}")
        return _json({**self.defaults, **overrides})

    def dut_params(self, **overrides):
        """The design's parameters for this run."""
        return dut_params_from(self.dut, self.params(**overrides))

    def make_dut(self, **overrides):
        return make_dut(self.dut, self.dut_params(**overrides))

    async def __call__(self, be, **params):
        return await self.func(be, **params)


#: name -> :class:`Testbench`
TESTBENCHES = {}


def testbench(dut):
    """Decorator: register ``async def name(be, **params)`` as a testbench for ``dut``."""
    if dut not in DUT_PARAMS:
        raise ValueError(f"unknown design kind {dut!r}")

    def register(func):
        defaults = {k: p.default for k, p in inspect.signature(func).parameters.items()
                    if p.default is not inspect.Parameter.empty}
        TESTBENCHES[func.__name__] = Testbench(func.__name__, func, dut, defaults)
        return func
    return register


def run_amaranth(name, vcd=None, **overrides):
    """Run testbench ``name`` on Amaranth's simulator; return its transactions."""
    tb = TESTBENCHES[name]
    params = tb.params(**overrides)
    return AmaranthBackend(make_dut(tb.dut, tb.dut_params(**overrides))).run(
        lambda be: tb.func(be, **params), vcd=vcd)


def _end(loop, log, **counts):
    log.emit(Transaction(loop.be.cycle, "bench", "end", counts))
    loop.close()
    return list(log)


def dut_params_from(kind, scope):
    """The design parameters of ``kind`` picked from ``scope`` (a testbench's ``locals()``);
    an optional parameter (:data:`OPTIONAL_PARAMS`) that the testbench does not take or
    leaves at its default is left out, so that equal designs keep equal keys (one build)."""
    optional = OPTIONAL_PARAMS.get(kind, {})
    return {k: scope[k] for k in DUT_PARAMS[kind]
            if k in scope and not (k in optional and scope[k] == optional[k])}


# -- allocator -------------------------------------------------------------------------------


@testbench("allocator")
async def allocator_random(be, channels=4, pid_blocks=2, cycles=900, seed=1, p_start=0.06,
                           p_stop=0.05, p_release=0.15, max_hold=9):
    """Random bursty requests and random releases (every block released within ``max_hold``
    cycles); the allocator against :class:`~hdl.allocator.AllocatorModel`, exclusivity and
    the documented waiting bound checked every cycle."""
    loop = CycleLoop(be)
    log = TransactionLog()

    def monitors(src, lg):
        return [AllocatorMonitor(src, channels, pid_blocks, lg)]

    loop.add_monitor(*monitors(loop.be, log))
    BurstyDriver(loop, "request", channels, seed, p_start, p_stop)
    RandomReleaser(loop, pid_blocks, seed + 1, p_release, max_hold)
    log.subscribe(ExclusivityChecker(pid_blocks))
    fair = FairnessChecker(loop.be, channels, pid_blocks, max_hold)
    loop.add_checker(LockstepScoreboard(loop.be, AllocatorAdapter(channels, pid_blocks),
                                        monitors, log), fair)
    await loop.run(cycles)
    grants = sum(1 for t in log if t.kind == "grant")
    return _end(loop, log, grants=grants, longest_wait=fair.longest, bound=fair.bound)


# -- control box -----------------------------------------------------------------------------

#: Per block: (start, channel, kind, arg) episodes of :func:`control_box_two_tier`.
_CB_EPISODES = [
    [[2, 0, "momentary", 4], [12, 1, "sustained", 2], [150, 0, "stuck", 0]],
    [[3, 2, "sustained", 3], [70, 1, "momentary", 12], [100, 2, "momentary", 2]],
]


@testbench("control_box")
async def control_box_two_tier(be, channels=3, pid_blocks=2, gain_bits=4, t_o=10, settle=3,
                               max_retunes=2, tick_div=(1, 2), latency=6, seed=5,
                               p_improve=0.75, episodes=None, cycles=300):
    """The control box's 2-tier flow, its tuner FIFO and its fault policy.

    :class:`~tb.verif.drivers.ControlBoxStimulus` plays allocator, plants and gain registers: per
    block a list of episodes (momentary: tier 1; sustained: queued, tuned, then back in band;
    stuck: given up with ``fault``), blocks ticking at different rates so that both queue
    for the one tuner. A seeded fake tuner answers with random codes (improved with
    probability ``p_improve``).
    """
    eps = episodes if episodes is not None else _CB_EPISODES
    eps = ([[BlockEpisode(*e) for e in block] for block in eps[:pid_blocks]]
           + [[] for _ in range(pid_blocks - len(eps))])
    ticks = list(tick_div)[:pid_blocks] + [1] * (pid_blocks - len(tick_div))
    loop = CycleLoop(be)
    log = TransactionLog()

    def monitors(src, lg):
        return [ControlStateMonitor(src, pid_blocks, lg),
                StrobeMonitor(src, "release", pid_blocks, "release", lg, source="ctrl"),
                StrobeMonitor(src, "fault", pid_blocks, "fault", lg, source="ctrl"),
                StrobeMonitor(src, "load", pid_blocks, "load", lg, source="ctrl",
                              extra={"kp": "load_kp", "ki": "load_ki", "kd": "load_kd"}),
                TunerPortMonitor(src, lg)]

    loop.add_monitor(*monitors(loop.be, log))
    ControlBoxStimulus(loop, channels, pid_blocks, gain_bits, eps, tick_div=ticks,
                       init_codes=[(1 + m, 2, 3) for m in range(pid_blocks)])
    tuner = FakeTuner(loop, gain_bits, latency, seed, p_improve=p_improve)
    log.subscribe(StateChecker(pid_blocks))
    loop.add_checker(LockstepScoreboard(
        loop.be, ControlBoxAdapter(channels, pid_blocks, gain_bits, t_o, settle, max_retunes),
        monitors, log))
    await loop.run(cycles)
    return _end(loop, log, tuner_jobs=len(tuner.jobs))


# -- core ------------------------------------------------------------------------------------

#: Core parameters shared by the directed core testbenches: one Verilog build serves them all.
#: t_o = 12 ticks and settle = 3 (a tick per clock): the paper's Fig. 8 pulse of 2 ticks is
#: handled by tier 1, a disturbance that outlasts 12 ticks is tuned.
CORE_PARAMS = dict(channels=3, pid_blocks=1, gain_bits=4, t_o=12, settle=3, max_retunes=2,
                   sample_div=1, initial_gains=((5, 6, 7), (4, 4, 4), (8, 2, 1)))


def _served_and_tuned(be, channels, pid_blocks, gain_bits):
    """``served()`` and ``tuned()`` for reactive disturbances, read from the core's ports:
    channels on a block, and channels whose stored gains changed (an improved result was
    installed) in this cycle."""
    prev = {}

    def served():
        mask = 0
        for w in unpack(be.get("select"), channels, pid_blocks):
            mask |= w
        return mask

    def tuned():
        now = tuple(be.get(p) for p in ("store_kp", "store_ki", "store_kd"))
        mask = 0
        if "v" in prev:
            cols_now = [unpack(v, gain_bits, channels) for v in now]
            cols_old = [unpack(v, gain_bits, channels) for v in prev["v"]]
            for ch in range(channels):
                if any(a[ch] != b[ch] for a, b in zip(cols_now, cols_old)):
                    mask |= 1 << ch
        prev["v"] = now
        return mask

    return served, tuned


async def core_bench(be, dut, episodes, cycles, latency=6, seed=0, results=None,
                     p_improve=1.0):
    """Core with scripted disturbances and a fake tuner, scoreboarded against
    :class:`~hdl.core.SwarmPidCoreModel` with the exclusivity and state invariants.

    Parameters
    ----------
    be : SimBackend
    dut : dict
        The core's parameters (:data:`DUT_PARAMS` ``["core"]``).
    episodes : list
        :class:`~tb.verif.drivers.Pulse`, :class:`~tb.verif.drivers.UntilServed` or
        :class:`~tb.verif.drivers.PulseTrain` disturbances.
    cycles : int
    latency, seed, results, p_improve
        The :class:`~tb.verif.drivers.FakeTuner`'s.
    """
    n, m, b = dut["channels"], dut["pid_blocks"], dut["gain_bits"]
    loop = CycleLoop(be)
    log = TransactionLog()

    def monitors(src, lg):
        return core_monitors(src, n, m, b, lg)

    loop.add_monitor(*monitors(loop.be, log))
    served, tuned = _served_and_tuned(loop.be, n, m, b)
    DisturbanceDriver(loop, episodes, served=served, tuned=tuned)
    tuner = FakeTuner(loop, b, latency, seed, results=results, p_improve=p_improve)
    log.subscribe(ExclusivityChecker(m))
    log.subscribe(StateChecker(m))
    loop.add_checker(LockstepScoreboard(loop.be, CoreAdapter(**dut), monitors, log))
    await loop.run(cycles)
    return _end(loop, log, tuner_jobs=len(tuner.jobs))


@testbench("core")
async def core_momentary(be, channels=3, pid_blocks=1, gain_bits=4, t_o=12, settle=3,
                         max_retunes=2, sample_div=1, initial_gains=CORE_PARAMS["initial_gains"],
                         fault_retry=0, channel=1, start=6, stop=8, cycles=40):
    """Paper Fig. 8: a pulse on one channel in cycles ``start <= c < stop``; the PID with its
    current gains brings the error back, the tuner is not called."""
    return await core_bench(be, dut_params_from("core", locals()),
                            [Pulse(channel, start, stop)], cycles)


@testbench("core")
async def core_sustained(be, channels=3, pid_blocks=1, gain_bits=4, t_o=12, settle=3,
                         max_retunes=2, sample_div=1, initial_gains=CORE_PARAMS["initial_gains"],
                         fault_retry=0, channel=2, start=4, after_tune=5, results=((9, 3, 2, 1),),
                         latency=6, cycles=80):
    """Paper Figs. 9-10: a lasting disturbance that the old gains cannot handle; the channel
    times out, is tuned, and ``after_tune`` cycles after the improved codes are installed it
    is back in band."""
    return await core_bench(be, dut_params_from("core", locals()),
                            [UntilServed(channel, start, None, after_tune)], cycles,
                            latency=latency, results=results)


@testbench("core")
async def core_contention(be, channels=3, pid_blocks=1, gain_bits=4, t_o=12, settle=3,
                          max_retunes=2, sample_div=1, initial_gains=CORE_PARAMS["initial_gains"],
                          fault_retry=0, start=5, service=(4, None, 2), after_tune=3,
                          results=((9, 3, 2, 1),), latency=6, cycles=70):
    """All channels disturbed in the same cycle with one PID block: each is served in
    round-robin order; channel ``k`` needs ``service[k]`` cycles on the block (``None``:
    only tuning helps, ``after_tune`` cycles after the improved codes)."""
    eps = [UntilServed(ch, start, service[ch], after_tune) for ch in range(channels)]
    return await core_bench(be, dut_params_from("core", locals()), eps, cycles,
                            latency=latency, results=results)


@testbench("core")
async def core_stuck(be, channels=3, pid_blocks=1, gain_bits=4, t_o=12, settle=3,
                     max_retunes=2, sample_div=1, initial_gains=CORE_PARAMS["initial_gains"],
                     fault_retry=0, stuck=0, other=1, other_start=10, other_service=3,
                     results=((3, 3, 3, 1), (10, 11, 12, 1)), latency=6, cycles=80):
    """A channel stuck out of band: tuned ``max_retunes`` times, then given up (fault) and
    masked, so that the other channel waiting behind it is served; with ``fault_retry`` it
    requests again after that many ticks."""
    eps = [Pulse(stuck, 0, None), UntilServed(other, other_start, other_service)]
    return await core_bench(be, dut_params_from("core", locals()), eps, cycles,
                            latency=latency, results=results)


@testbench("core")
async def core_random(be, channels=3, pid_blocks=2, gain_bits=4, t_o=9, settle=2,
                      max_retunes=1, sample_div=(1, 2, 3), initial_gains=None, fault_retry=0,
                      seed=7,
                      p_start=0.02, p_stop=0.04, p_improve=0.5, latency=7, cycles=1500):
    """Random bursty disturbances on every channel, two blocks, per-channel sample rates, a
    random tuner: the whole core against its model (as ``tests/test_core.py`` does it
    directly), plus the invariants."""
    n, m, b = channels, pid_blocks, gain_bits
    dut = dut_params_from("core", locals())
    loop = CycleLoop(be)
    log = TransactionLog()

    def monitors(src, lg):
        return core_monitors(src, n, m, b, lg)

    loop.add_monitor(*monitors(loop.be, log))
    BurstyDriver(loop, "out_of_band", n, seed, p_start, p_stop)
    tuner = FakeTuner(loop, b, latency, seed + 1, p_improve=p_improve)
    log.subscribe(ExclusivityChecker(m))
    log.subscribe(StateChecker(m))
    loop.add_checker(LockstepScoreboard(loop.be, CoreAdapter(**dut), monitors, log))
    await loop.run(cycles)
    states = {t.get("state") for t in log if t.source == "ctrl"}
    return _end(loop, log, tuner_jobs=len(tuner.jobs),
                states=sorted(states | {BlockState.IDLE.name}))


@testbench("core")
async def core_tuners(be, channels=6, pid_blocks=3, gain_bits=4, t_o=9, settle=2,
                      max_retunes=2, sample_div=1, initial_gains=None, fault_retry=0,
                      tuners=2, seed=11, p_start=0.03, p_stop=0.03, p_improve=0.7,
                      latencies=(13, 9), cycles=1500):
    """T tuners (issue 18): bursty disturbances on six channels, three blocks, two tuner ports
    each played by a fake tuner of its own latency; the whole core against its model and the
    invariants, as :func:`core_random` does for one tuner."""
    n, m, b = channels, pid_blocks, gain_bits
    dut = dut_params_from("core", locals())
    loop = CycleLoop(be)
    log = TransactionLog()

    def monitors(src, lg):
        return core_monitors(src, n, m, b, lg, tuners=tuners)

    loop.add_monitor(*monitors(loop.be, log))
    BurstyDriver(loop, "out_of_band", n, seed, p_start, p_stop)
    fakes = [FakeTuner(loop, b, latencies[t % len(latencies)], seed + 1 + t,
                       p_improve=p_improve, prefix=f"tuner__{t}__") for t in range(tuners)]
    log.subscribe(ExclusivityChecker(m))
    log.subscribe(StateChecker(m, tuners=tuners))
    loop.add_checker(LockstepScoreboard(loop.be, CoreAdapter(**dut), monitors, log))
    await loop.run(cycles)
    return _end(loop, log, **{f"tuner{t}_jobs": len(f.jobs) for t, f in enumerate(fakes)})


@testbench("core")
async def core_throughput(be, channels=3, pid_blocks=1, gain_bits=4, t_o=12, settle=3,
                          max_retunes=2, sample_div=1, initial_gains=CORE_PARAMS["initial_gains"],
                          fault_retry=0, period=40, width=2, cycles=20000, sample=True):
    """Long run with sparse stimuli for throughput: a train of momentary pulses (tier 1 only,
    so the tuner port stays idle), and the loop jumping from one pulse edge to the next
    (``per_cycle=False``: one ``tick(n)`` per edge). Monitors sample only at those cycles, so
    the stream is a coarse but exact record; there is no per-cycle scoreboard here. With
    ``sample=False`` there are no monitors at all (close to the simulator's own speed) and
    the end transaction carries every output's final value instead."""
    n, m, b = channels, pid_blocks, gain_bits
    loop = CycleLoop(be, per_cycle=False)
    log = TransactionLog()
    for k in ("busy", "done", "kp", "ki", "kd", "improved"):
        loop.be.set("tuner__" + k, 0)
    if sample:
        loop.add_monitor(*core_monitors(loop.be, n, m, b, log))
    DisturbanceDriver(loop, [PulseTrain(n, 5, period, width)])
    await loop.run(cycles)
    if not sample:
        outs = CoreAdapter(n, m, b).outputs()        # only for the list of output ports
        return _end(loop, log, **{p: loop.be.get(p) for p in outs})
    starts = sum(1 for t in log if t.source == "tuner")
    return _end(loop, log, tuner_events=starts)
