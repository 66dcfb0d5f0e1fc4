"""Async drivers and the cycle loop that runs them, on any :class:`~tb.verif.backend.SimBackend`.

``SimBackend`` has one thread of control (``tick``), so concurrent drivers are run by
:class:`CycleLoop`, a small cooperative scheduler: a driver is an ``async`` coroutine that sets
inputs and then awaits :meth:`CycleLoop.wait` (one or more cycles), like a cocotb coroutine
awaiting clock edges. Every cycle the loop does, in this fixed order:

1. resume the drivers that are due, in the order they were started: they set the inputs of this
   cycle (and may read the outputs of this cycle, which are registered in every design here);
2. sample the monitors (outputs of this cycle, inputs as just driven);
3. call the checkers (scoreboards: compare with the reference model, step it with these inputs);
4. ``await be.tick()``.

The order is what makes streams identical on every backend: nothing depends on which simulator
schedules what first. Drivers are deterministic: random ones take a seed and use their own
``random.Random``.

With ``per_cycle=False`` the loop ticks straight to the next cycle in which some driver is due
(one ``tick(n)`` instead of ``n`` Python wake-ups); monitors and checkers then only see those
cycles. That is the fast path for long runs with sparse stimuli.
"""

import random

from tb.verif.backend import SimBackend, unpack

__all__ = ["CycleLoop", "CachedBackend", "ProtocolError", "Pulse", "UntilServed", "PulseTrain",
           "DisturbanceDriver", "BurstyDriver", "RandomReleaser", "FakeTuner",
           "BlockEpisode", "ControlBoxStimulus", "pack"]


def pack(values, width):
    """Inverse of :func:`tb.verif.backend.unpack`: element 0 in the low bits."""
    out = 0
    for i, v in enumerate(values):
        out |= (int(v) & ((1 << width) - 1)) << (width * i)
    return out


class ProtocolError(AssertionError):
    """The design broke an interface protocol that a driver relies on (names cycle and rule)."""


class CachedBackend(SimBackend):
    """A :class:`SimBackend` view that reads each port at most once per cycle.

    Monitors, drivers and scoreboards of one testbench read the same ports in the same cycle;
    this saves the repeated simulator calls. It relies on the port outputs being registered
    (no combinational path from an input to an output, true of every block of the core): then an
    output cannot change within a cycle. A :meth:`set` drops the cached value of that port, so
    reading an input back gives what was just driven, as on the plain backends.
    """

    def __init__(self, inner):
        self.inner = inner
        self._cache = {}

    @property
    def cycle(self):
        return self.inner.cycle

    @property
    def ports(self):
        return self.inner.ports

    def get(self, name):
        try:
            return self._cache[name]
        except KeyError:
            v = self._cache[name] = self.inner.get(name)
            return v

    def set(self, name, value):
        self._cache.pop(name, None)
        self.inner.set(name, value)

    async def tick(self, count=1):
        self._cache.clear()
        await self.inner.tick(count)


class _Wait:
    """What a driver awaits: resume ``cycles`` cycles later."""

    __slots__ = ("cycles",)

    def __init__(self, cycles):
        self.cycles = cycles

    def __await__(self):
        yield self


class _Proc:
    __slots__ = ("coro", "wake", "name")

    def __init__(self, coro, wake, name):
        self.coro, self.wake, self.name = coro, wake, name


class CycleLoop:
    """Runs drivers, monitors and checkers of one testbench in lock-step with the clock.

    Parameters
    ----------
    be : SimBackend
        The design under test. The loop wraps it in a :class:`CachedBackend`, available as
        :attr:`be`; drivers and monitors should use that.
    per_cycle : bool
        ``True`` (default): visit every cycle. ``False``: jump to the next cycle a driver is due
        (see the module docstring).

    Examples
    --------
    >>> from tb.verif.backend import AmaranthBackend
    >>> from hdl.allocator import Allocator
    >>> async def bench(be):
    ...     loop = CycleLoop(be)
    ...     async def requester():
    ...         loop.be.set("request", 0b01)      # channel 0 asks in cycles 0 and 1
    ...         await loop.wait(2)
    ...         loop.be.set("request", 0)
    ...     loop.start(requester())
    ...     seen = []
    ...     loop.add_checker(lambda: seen.append(loop.be.get("select")))
    ...     await loop.run(4)
    ...     return seen
    >>> AmaranthBackend(Allocator(2, 1)).run(bench)     # granted in cycle 1, never released
    [0, 1, 1, 1]
    """

    def __init__(self, be, per_cycle=True):
        self.be = be if isinstance(be, CachedBackend) else CachedBackend(be)
        self.per_cycle = per_cycle
        self._procs = []
        self.monitors = []
        self.checkers = []

    @property
    def cycle(self):
        return self.be.cycle

    def start(self, coro, name=None):
        """Start a driver coroutine; it first runs in the current cycle (like cocotb's
        ``start_soon``). Returns ``coro``."""
        self._procs.append(_Proc(coro, self.be.cycle, name or getattr(coro, "__name__", "?")))
        return coro

    def wait(self, cycles=1):
        """Awaitable for drivers: continue ``cycles`` (>= 1) cycles later."""
        if cycles < 1:
            raise ValueError(f"CycleLoop wait cycles must be >= 1, not {cycles!r}")
        return _Wait(cycles)

    def add_monitor(self, *monitors):
        self.monitors.extend(monitors)

    def add_checker(self, *checkers):
        """Callables ``f()`` run once per visited cycle after the monitors."""
        self.checkers.extend(checkers)

    def _resume(self, proc):
        try:
            req = proc.coro.send(None)
        except StopIteration:
            proc.wake = None
            return
        if not isinstance(req, _Wait):
            # A driver that awaited the backend (or anything else) would steal the clock from
            # the loop and run out of order.
            raise TypeError(f"driver {proc.name!r} awaited {req!r}; drivers may only await "
                            f"CycleLoop.wait()")
        proc.wake = self.be.cycle + req.cycles

    async def run(self, cycles):
        """Run ``cycles`` clock cycles (from the current one)."""
        end = self.be.cycle + cycles
        while self.be.cycle < end:
            c = self.be.cycle
            for p in self._procs:
                if p.wake is not None and p.wake <= c:
                    self._resume(p)
            for m in self.monitors:
                m.sample()
            for chk in self.checkers:
                chk()
            if self.per_cycle:
                await self.be.tick()
            else:
                nxt = min([p.wake for p in self._procs if p.wake is not None] + [end])
                await self.be.tick(max(1, nxt - c))

    def close(self):
        """Stop the drivers (closes their coroutines so they never warn "never awaited")."""
        for p in self._procs:
            p.coro.close()
            p.wake = None


# -- disturbance injection -------------------------------------------------------------------


class Pulse:
    """A fixed window of disturbance: channel ``channel`` out of band in cycles
    ``start <= c < stop`` (``stop=None``: for ever, a stuck channel)."""

    def __init__(self, channel, start, stop=None):
        self.channel, self.start, self.stop = channel, start, stop

    def level(self, c):
        return self.start <= c and (self.stop is None or c < self.stop)

    def mask(self, c):
        return (1 << self.channel) if self.level(c) else 0

    def observe(self, c, served, tuned):
        pass

    def next_change(self, c):
        """Next cycle > c at which the level may change (None: never)."""
        for t in (self.start, self.stop):
            if t is not None and t > c:
                return t
        return None

    reactive = False


class UntilServed:
    """A disturbance that the loop has to work off, as a plant does.

    The channel is out of band from ``start`` until it has been served (on a PID block) for
    ``service`` cycles in total: the PID with its current gains brings the error back. With
    ``service=None`` the current gains never manage it (a sustained plant change, paper
    Figs. 9-10) and only tuning helps: ``after_tune`` cycles after the first cycle in which
    the channel's gains were improved (``tuned`` shows it), the channel is back in band.
    ``after_tune=None`` as well: stuck for ever.
    """

    reactive = True

    def __init__(self, channel, start, service=None, after_tune=None):
        self.channel, self.start = channel, start
        self.service, self.after_tune = service, after_tune
        self.served = 0
        self.clear_at = None

    def level(self, c):
        return c >= self.start and (self.clear_at is None or c < self.clear_at)

    def mask(self, c):
        return (1 << self.channel) if self.level(c) else 0

    def observe(self, c, served, tuned):
        if not self.level(c):
            return
        bit = 1 << self.channel
        if served & bit:
            self.served += 1
            if self.service is not None and self.served == self.service:
                self.clear_at = c + 1
        if tuned & bit and self.after_tune is not None and self.clear_at is None:
            self.clear_at = c + 1 + self.after_tune

    def next_change(self, c):
        return None


class PulseTrain:
    """Periodic momentary disturbances for long runs: a pulse of ``width`` cycles every
    ``period`` cycles from ``start``, on channel ``k % channels`` for the ``k``-th pulse."""

    reactive = False

    def __init__(self, channels, start, period, width):
        if not 0 < width < period:
            raise ValueError(f"PulseTrain width must be in 1..period-1, not {width!r}")
        self.channels, self.start, self.period, self.width = channels, start, period, width

    def mask(self, c):
        if c < self.start:
            return 0
        k, phase = divmod(c - self.start, self.period)
        return (1 << (k % self.channels)) if phase < self.width else 0

    def observe(self, c, served, tuned):
        pass

    def next_change(self, c):
        if c < self.start:
            return self.start
        k, phase = divmod(c - self.start, self.period)
        base = self.start + k * self.period
        return base + self.width if phase < self.width else base + self.period


class DisturbanceDriver:
    """Drives the per-channel ``out_of_band`` comparator bits from a list of episodes.

    The port value in cycle ``c`` is the OR of the episodes' channel masks. Reactive episodes
    (:class:`UntilServed`) look at the design each cycle through ``served()`` (bit mask of
    channels on a block in this cycle) and ``tuned()`` (bit mask of channels whose gains were
    improved in this cycle); with only :class:`Pulse` episodes the driver sleeps until the next
    change, so a ``per_cycle=False`` loop can jump.

    Parameters
    ----------
    loop : CycleLoop
    episodes : list of Pulse, UntilServed or PulseTrain
    port : str
    served, tuned : callable, optional
        Needed when an episode is reactive.
    """

    def __init__(self, loop, episodes, port="out_of_band", served=None, tuned=None):
        self.loop, self.episodes, self.port = loop, list(episodes), port
        self.served, self.tuned = served, tuned
        self.reactive = any(e.reactive for e in self.episodes)
        if self.reactive and (served is None or tuned is None):
            raise ValueError("DisturbanceDriver needs served() and tuned() for reactive "
                             "episodes")
        self.value = None
        loop.start(self.run(), name="disturbance")

    async def run(self):
        be = self.loop.be
        while True:
            c = be.cycle
            v = 0
            for e in self.episodes:
                v |= e.mask(c)
            if v != self.value:
                be.set(self.port, v)
                self.value = v
            if self.reactive:
                served, tuned = self.served(), self.tuned()
                for e in self.episodes:
                    e.observe(c, served, tuned)
                await self.loop.wait(1)
            else:
                nxt = [t for t in (e.next_change(c) for e in self.episodes) if t is not None]
                if not nxt:
                    return
                await self.loop.wait(min(nxt) - c)


class BurstyDriver:
    """Random levels with memory on a ``width``-bit port: each bit switches on with
    probability ``p_start`` and off with ``p_stop`` per cycle (seeded, deterministic)."""

    def __init__(self, loop, port, width, seed, p_start, p_stop):
        self.loop, self.port, self.width = loop, port, width
        self.rng = random.Random(seed)
        self.p_start, self.p_stop = p_start, p_stop
        self.value = 0
        loop.start(self.run(), name=f"bursty:{port}")

    async def run(self):
        be, rng = self.loop.be, self.rng
        be.set(self.port, 0)
        while True:
            v = self.value
            for i in range(self.width):
                if (v >> i) & 1:
                    if rng.random() < self.p_stop:
                        v &= ~(1 << i)
                elif rng.random() < self.p_start:
                    v |= 1 << i
            if v != self.value:
                be.set(self.port, v)
                self.value = v
            await self.loop.wait(1)


class RandomReleaser:
    """Drives the allocator's ``release`` strobes: each busy block is released with
    probability ``p_release`` per cycle, and at the latest in its ``max_hold``-th busy cycle
    (so the allocator's documented waiting bound applies with ``H = max_hold``)."""

    def __init__(self, loop, pid_blocks, seed, p_release, max_hold, port="release",
                 busy="busy"):
        self.loop, self.pid_blocks = loop, pid_blocks
        self.rng = random.Random(seed)
        self.p_release, self.max_hold = p_release, max_hold
        self.port, self.busy = port, busy
        self.held = [0] * pid_blocks
        loop.start(self.run(), name="releaser")

    async def run(self):
        be = self.loop.be
        last = None
        while True:
            busy = be.get(self.busy)
            rel = 0
            for m in range(self.pid_blocks):
                if (busy >> m) & 1:
                    self.held[m] += 1
                    if self.held[m] >= self.max_hold or self.rng.random() < self.p_release:
                        rel |= 1 << m
                        self.held[m] = 0
                else:
                    self.held[m] = 0
            if rel != last:
                be.set(self.port, rel)
                last = rel
            await self.loop.wait(1)


class FakeTuner:
    """A scripted tuner on the tuner port (``hdl/signatures.py``), deterministic and seeded.

    It answers ``latency`` cycles after the cycle of ``start``: ``busy`` from the cycle after
    ``start`` through the cycle of ``done`` (inclusive), ``done`` for one cycle with the result.
    Results come from ``results`` (a list of ``(kp, ki, kd, improved)``, job ``k`` gets entry
    ``k % len``) or, without one, from ``random.Random(seed)``: uniformly random codes,
    ``improved`` with probability ``p_improve``.

    A ``start`` while the tuner is busy (including its ``done`` cycle) breaks the port protocol
    and raises :class:`ProtocolError`.

    Attributes
    ----------
    jobs : list of dict
        Per job: ``cycle`` (of start), ``channel``, ``block``, ``init`` and ``result``.
    """

    OUTPUTS = ("busy", "done", "kp", "ki", "kd", "improved")

    def __init__(self, loop, gain_bits, latency=5, seed=0, results=None, p_improve=1.0,
                 prefix="tuner__"):
        if latency < 1:
            raise ValueError(f"FakeTuner latency must be >= 1, not {latency!r}")
        self.loop, self.latency, self.prefix = loop, latency, prefix
        self.top = (1 << gain_bits) - 1
        self.rng = random.Random(seed)
        self.results, self.p_improve = results, p_improve
        self.until = None           # cycle of done of the running job
        self.result = None
        self.jobs = []
        self._driven = {}
        loop.start(self.run(), name="fake_tuner")

    def _draw(self):
        if self.results is not None:
            return tuple(self.results[len(self.jobs) % len(self.results)])
        r = self.rng
        return (r.randint(0, self.top), r.randint(0, self.top), r.randint(0, self.top),
                int(r.random() < self.p_improve))

    def _drive(self, **values):
        be, p = self.loop.be, self.prefix
        for k in self.OUTPUTS:
            v = values.get(k, 0)
            if self._driven.get(k) != v:
                be.set(p + k, v)
                self._driven[k] = v

    async def run(self):
        be, p = self.loop.be, self.prefix
        while True:
            c = be.cycle
            busy = self.until is not None and c <= self.until
            if busy and c == self.until:
                kp, ki, kd, imp = self.result
                self._drive(busy=1, done=1, kp=kp, ki=ki, kd=kd, improved=imp)
            else:
                self._drive(busy=int(busy))
            if be.get(p + "start"):
                if busy:
                    raise ProtocolError(f"cycle {c}: tuner start while the tuner is busy "
                                        f"(job started in cycle {self.jobs[-1]['cycle']})")
                self.result = self._draw()
                self.until = c + self.latency
                self.jobs.append({"cycle": c, "channel": be.get(p + "channel"),
                                  "block": be.get(p + "block"),
                                  "init": [be.get(p + "init_kp"), be.get(p + "init_ki"),
                                           be.get(p + "init_kd")],
                                  "result": list(self.result)})
            elif busy and c == self.until:
                self.until = None
            await self.loop.wait(1)


# -- control box stimulus ----------------------------------------------------------------------


class BlockEpisode:
    """One assignment of a channel to a PID block, as the control box's environment plays it.

    Parameters
    ----------
    start : int
        Earliest cycle of the ``assign`` strobe (it waits while the block is not IDLE).
    channel : int
        Channel index given with ``assign``.
    kind : {"momentary", "sustained", "stuck"}
        ``momentary``: the comparator is out of band for ``arg`` cycles from the assign cycle
        on, then quiet (tier 1). ``sustained``: out of band until ``arg`` cycles after the
        block's first ``load`` of improved codes (tier 2). ``stuck``: out of band until the
        block gives the channel up (fault).
    arg : int
    """

    def __init__(self, start, channel, kind, arg=0):
        if kind not in ("momentary", "sustained", "stuck"):
            raise ValueError(f"BlockEpisode kind must be 'momentary', 'sustained' or 'stuck', "
                             f"not {kind!r}")
        self.start, self.channel, self.kind, self.arg = start, channel, kind, arg


class ControlBoxStimulus:
    """Plays the control box's environment: the allocator's ``assign``/``channel``, the served
    channels' comparator bits and sample ticks, and the blocks' gain registers (``cur_k*``,
    updated on ``load`` as the core's :class:`~hdl.gain_registers.GainRegisters` are).

    Per block ``m`` a queue of :class:`BlockEpisode`; an episode is assigned when its start
    cycle has come and the block is IDLE (back to back in the cycle of a release, which the
    control box allows), and it ends when the block is IDLE again. ``tick[m]`` is high every
    ``tick_div[m]``-th cycle (cycles ``d - 1, 2d - 1, ...``, as the core's prescalers).
    """

    def __init__(self, loop, channels, pid_blocks, gain_bits, episodes, tick_div=None,
                 init_codes=None):
        self.loop, self.channels, self.pid_blocks, self.gain_bits = (loop, channels,
                                                                     pid_blocks, gain_bits)
        self.chan_bits = (max(channels, 2) - 1).bit_length()
        self.queues = [list(q) for q in episodes]
        if len(self.queues) != pid_blocks:
            raise ValueError(f"ControlBoxStimulus needs one episode list per block "
                             f"({pid_blocks}), not {len(self.queues)}")
        self.tick_div = list(tick_div or [1] * pid_blocks)
        self.codes = [list(c) for c in (init_codes or [(1, 2, 3)] * pid_blocks)]
        self.current = [None] * pid_blocks
        self.assigned_at = [None] * pid_blocks
        self.loaded_at = [None] * pid_blocks
        self._driven = {}
        loop.start(self.run(), name="control_box_stimulus")

    def _set(self, name, value):
        if self._driven.get(name) != value:
            self.loop.be.set(name, value)
            self._driven[name] = value

    def _oob(self, m, c):
        ep = self.current[m]
        if ep is None or c == self.assigned_at[m]:
            return 0
        if ep.kind == "momentary":
            return int(c < self.assigned_at[m] + ep.arg)
        if ep.kind == "sustained":
            return int(self.loaded_at[m] is None or c < self.loaded_at[m] + ep.arg)
        return 1

    async def run(self):
        be, nb = self.loop.be, self.pid_blocks
        while True:
            c = be.cycle
            state = unpack(be.get("state"), 2, nb)
            load = be.get("load")
            assign, chans, oob, tick = 0, [0] * nb, 0, 0
            for m in range(nb):
                if self.current[m] is not None and state[m] == 0 and c > self.assigned_at[m] + 1:
                    self.current[m] = None            # released: the episode is over
                if self.current[m] is None and self.queues[m] and self.queues[m][0].start <= c \
                        and state[m] == 0:
                    ep = self.current[m] = self.queues[m].pop(0)
                    self.assigned_at[m], self.loaded_at[m] = c, None
                    assign |= 1 << m
                    chans[m] = ep.channel
                oob |= self._oob(m, c) << m
                d = self.tick_div[m]
                tick |= int(c % d == d - 1) << m
            self._set("assign", assign)
            if assign:
                self._set("channel", pack(chans, self.chan_bits))
            self._set("out_of_band", oob)
            self._set("tick", tick)
            for k, name in enumerate(("cur_kp", "cur_ki", "cur_kd")):
                self._set(name, pack([cd[k] for cd in self.codes], self.gain_bits))
            if load:
                codes = (be.get("load_kp"), be.get("load_ki"), be.get("load_kd"))
                for m in range(nb):
                    if (load >> m) & 1:
                        self.codes[m] = list(codes)      # the register shows them from c + 1
                        if self.loaded_at[m] is None:
                            self.loaded_at[m] = c + 1
            await self.loop.wait(1)
