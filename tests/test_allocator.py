# amaranth: UnusedElaboratable=no
"""Allocator: RTL against AllocatorModel, invariants, fairness bound, parameter validation.

(a) Exhaustive, N <= 4 and M <= 2: the reachable state space of the model (``(blocks,
    pointer)`` from reset) is enumerated breadth-first; a covering walk from reset applies every
    input combination (all 2**N request x 2**M release patterns) in every reachable state; one
    RTL simulation per (N, M) replays the walk and compares every output and the pointer with the
    model in every cycle. The bench itself records the (state, input) pairs it applied and
    asserts that they are all of them. (N, M) = (4, 3), (5, 1), (5, 2) under ``-m slow``.
(b) Long random sequences for N = 16 (M = 1, 2, 4, 5000 cycles each; M up to 16, 2 x 20000
    cycles for M <= 4 and 2 x 6000 above, under ``-m slow``), RTL against model,
    with model-independent invariants checked every cycle (:class:`Checker`).
(c) Fairness: an exhaustive search over every reachable (state, hold timers, wait age) and every
    input shows that the longest wait equals :func:`waiting_bound` exactly (N <= 4, every M,
    H <= 3; larger N under ``-m slow``); constructed worst cases reach the bound on the RTL.
(d) Parameter validation with exact messages; Verilog conversion smoke test.
"""

import random
from collections import deque

import pytest
from amaranth.back import verilog
from amaranth.sim import Simulator
from hypothesis import given, settings
from hypothesis import strategies as st

from hdl.allocator import MAX_CHANNELS, Allocator, AllocatorModel, waiting_bound


# -- helpers --------------------------------------------------------------------------------------

def unpack(value, width, count):
    mask = (1 << width) - 1
    return [(value >> (width * i)) & mask for i in range(count)]


def popcount(x):
    return bin(x).count("1")


def rtl_outputs(ctx, dut):
    n, nb = dut.channels, dut.pid_blocks
    cw = len(dut.channel.as_value()) // nb
    return {
        "select": unpack(ctx.get(dut.select.as_value()), n, nb),
        "busy": ctx.get(dut.busy),
        "assign": ctx.get(dut.assign),
        "channel": unpack(ctx.get(dut.channel.as_value()), cw, nb),
    }


class Checker:
    """Model-independent properties, fed once per cycle with that cycle's outputs and inputs.

    Checks: select words one-hot or zero; busy and channel consistent with select; no channel on
    two blocks; a busy block keeps its channel until released and is free in the cycle after its
    release (break-before-make: never re-granted in its release cycle); a block only gets a channel
    that was waiting in the previous cycle, with ``assign`` exactly then; work conservation (the
    number of grants is min(free blocks, waiting channels)); and, when ``hold`` is given, no
    channel waits longer than ``waiting_bound(N, M, hold)`` and no block is busy longer than hold.
    """

    def __init__(self, n, nb, hold=None):
        self.n, self.nb = n, nb
        self.hold = hold
        self.bound = waiting_bound(n, nb, hold) if hold is not None else None
        self.prev = None
        self.age = [0] * n            # cycles waited so far, not yet granted
        self.busy_for = [0] * nb
        self.max_latency = [0] * n
        self.grants = 0

    def check(self, out, request, release):
        n, nb = self.n, self.nb
        sel = out["select"]
        occ = 0
        for b in range(nb):
            s = sel[b]
            assert 0 <= s < (1 << n) and s & (s - 1) == 0, f"select[{b}] = {s:#b} not one-hot"
            assert (out["busy"] >> b) & 1 == (s != 0)
            assert out["channel"][b] == (s.bit_length() - 1 if s else 0)
            assert occ & s == 0, f"channel on two blocks: {sel}"
            occ |= s
        if self.prev is not None:
            pout, preq, prel = self.prev
            psel = pout["select"]
            pocc = 0
            for s in psel:
                pocc |= s
            pwait = preq & ~pocc
            nfree = sum(1 for s in psel if s == 0)
            newly = 0
            for b in range(nb):
                was, now, a = psel[b], sel[b], (out["assign"] >> b) & 1
                if was:
                    assert a == 0
                    assert now == (0 if (prel >> b) & 1 else was), f"block {b}: {was} -> {now}"
                elif now:
                    assert a == 1 and now & pwait, f"block {b} got {now:#b}, waiting {pwait:#b}"
                    newly |= now
                else:
                    assert a == 0
            assert popcount(newly) == min(nfree, popcount(pwait)), "not work-conserving"
            self.grants += popcount(newly)
            for c in range(n):
                if (pwait >> c) & 1:
                    self.age[c] += 1
                    if (newly >> c) & 1:
                        self.max_latency[c] = max(self.max_latency[c], self.age[c])
                        self.age[c] = 0
                else:
                    self.age[c] = 0
            if self.bound is not None:
                assert max(self.age) < self.bound, f"wait {max(self.age)} >= bound {self.bound}"
                assert max(self.max_latency) <= self.bound
        for b in range(nb):
            self.busy_for[b] = self.busy_for[b] + 1 if sel[b] else 0
            if self.hold is not None:
                assert self.busy_for[b] <= self.hold, "environment broke its hold bound"
        self.prev = (out, request, release)


def simulate(n, nb, drive, cycles, checker=None):
    """Run the RTL for ``cycles`` cycles against the model. ``drive(t, outputs, model)`` returns
    the ``(request, release)`` of cycle t; outputs and pointer are compared in every cycle."""
    dut = Allocator(n, nb)
    model = AllocatorModel(n, nb)

    async def bench(ctx):
        for t in range(cycles + 1):
            out = rtl_outputs(ctx, dut)
            assert out == model.outputs(), f"cycle {t}: RTL {out} != model {model.outputs()}"
            assert ctx.get(dut.pointer) == model.pointer, f"cycle {t}: pointer"
            if t == cycles:
                break
            request, release = drive(t, out, model)
            if checker is not None:
                checker.check(out, request, release)
            ctx.set(dut.request, request)
            ctx.set(dut.release, release)
            model.step(request, release)
            await ctx.tick()

    sim = Simulator(dut)
    sim.add_clock(1e-6)
    sim.add_testbench(bench)
    sim.run()
    return model


def run_model(n, nb, drive, cycles, checker=None):
    """As :func:`simulate`, on the model alone (fast; for large parameter spaces)."""
    model = AllocatorModel(n, nb)
    for t in range(cycles):
        out = model.outputs()
        request, release = drive(t, out, model)
        if checker is not None:
            checker.check(out, request, release)
        model.step(request, release)
    return model


# -- (a) exhaustive over reachable states x inputs, N <= 4, M <= 2 --------------------------------

def reachable_graph(n, nb):
    """Breadth-first over the model's states from reset: ``{state: [next state per input]}``
    with inputs numbered ``request + (release << n)``."""
    model = AllocatorModel(n, nb)
    inputs = [(q, r) for r in range(1 << nb) for q in range(1 << n)]
    start = model.state()
    graph = {}
    todo = deque([start])
    seen = {start}
    while todo:
        s = todo.popleft()
        nxt = []
        for q, r in inputs:
            model.set_state(s)
            model.step(q, r)
            t = model.state()
            nxt.append(t)
            if t not in seen:
                seen.add(t)
                todo.append(t)
        graph[s] = nxt
    return start, graph, inputs


def covering_walk(start, graph, n_inputs):
    """A walk from ``start`` that applies every input in every state: greedy, taking an untried
    input where there is one, otherwise the shortest path to the nearest state with one."""
    untried = {s: set(range(n_inputs)) for s in graph}
    left = len(graph) * n_inputs
    walk, s = [], start
    while left:
        if untried[s]:
            i = min(untried[s])
            untried[s].discard(i)
            left -= 1
            walk.append(i)
            s = graph[s][i]
            continue
        parent = {s: None}
        todo = deque([s])
        goal = None
        while todo and goal is None:
            u = todo.popleft()
            for i, v in enumerate(graph[u]):
                if v not in parent:
                    parent[v] = (u, i)
                    if untried[v]:
                        goal = v
                        break
                    todo.append(v)
        path = []
        v = goal
        while parent[v] is not None:
            u, i = parent[v]
            path.append(i)
            v = u
        walk.extend(reversed(path))
        s = goal
    return walk


EXHAUSTIVE = [(n, nb) for n in range(1, 5) for nb in range(1, min(n, 2) + 1)]


def check_exhaustive(n, nb):
    start, graph, inputs = reachable_graph(n, nb)
    walk = covering_walk(start, graph, len(inputs))
    applied = set()

    def drive(t, out, model):
        i = walk[t]
        applied.add((model.state(), i))
        return inputs[i]

    simulate(n, nb, drive, len(walk), checker=Checker(n, nb))
    assert len(applied) == len(graph) * len(inputs)
    # Sanity of the enumeration: every free/busy pattern with distinct channels is reachable.
    patterns = {s[0] for s in graph}
    expected = 1
    for k in range(1, nb + 1):        # number of busy blocks
        ways = 1
        for j in range(k):
            ways *= n - j
        comb = 1
        for j in range(k):
            comb = comb * (nb - j) // (j + 1)
        expected += comb * ways
    assert len(patterns) == expected


@pytest.mark.parametrize("n,nb", EXHAUSTIVE)
def test_exhaustive_rtl_vs_model(n, nb):
    check_exhaustive(n, nb)


@pytest.mark.slow
@pytest.mark.parametrize("n,nb", [(4, 3), (5, 1), (5, 2)])
def test_exhaustive_rtl_vs_model_larger(n, nb):
    check_exhaustive(n, nb)


# -- directed tests of the cycle semantics ---------------------------------------------------------

def scripted(steps):
    """Drive from a list of (request, release); returns the outputs seen per cycle."""
    seen = []

    def drive(t, out, model):
        seen.append(out)
        return steps[t]
    return drive, seen


def test_grant_release_timing_and_break_before_make():
    # N=2, M=1. Cycle 0: channels 0 and 1 request; block 0 gets channel 0 (pointer 0).
    # Cycle 1: assign strobe, select shows channel 0. Cycle 2: release. Cycle 3: block free
    # (not re-granted in the release cycle although channel 1 waits). Cycle 4: channel 1.
    steps = [(0b11, 0), (0b10, 0), (0b10, 1), (0b11, 0), (0b01, 0), (0b01, 0)]
    drive, seen = scripted(steps)
    simulate(2, 1, drive, len(steps))
    assert [o["select"][0] for o in seen] == [0b00, 0b01, 0b01, 0b00, 0b10, 0b10]
    assert [o["assign"] for o in seen] == [0, 1, 0, 0, 1, 0]
    assert [o["busy"] for o in seen] == [0, 1, 1, 0, 1, 1]
    assert [o["channel"][0] for o in seen] == [0, 0, 0, 0, 1, 1]


def test_released_channel_requesting_again_waits_one_cycle():
    # N=1, M=1: the only channel keeps requesting through its release.
    steps = [(1, 0), (1, 1), (1, 0), (1, 0), (0, 0)]
    drive, seen = scripted(steps)
    simulate(1, 1, drive, len(steps))
    assert [o["busy"] for o in seen] == [0, 1, 0, 1, 1]
    assert [o["assign"] for o in seen] == [0, 1, 0, 1, 0]


def test_release_on_free_block_and_requests_of_served_channels_are_ignored():
    steps = [(0, 1), (0b001, 0), (0b001, 0), (0b001, 0)]
    drive, seen = scripted(steps)
    simulate(3, 1, drive, len(steps))
    assert [o["select"][0] for o in seen] == [0, 0, 0b001, 0b001]
    assert [o["assign"] for o in seen] == [0, 0, 1, 0]


def test_several_grants_per_cycle_lowest_free_blocks_round_robin():
    # N=4, M=3: block 1 busy with channel 3 first, then channels 0, 1, 2 request together.
    steps = [(0b1000, 0), (0b0000, 0), (0b0111, 0), (0, 0)]
    drive, seen = scripted(steps)
    model = simulate(4, 3, drive, len(steps))
    # cycle 1: block 0 got channel 3 (lowest free block); pointer wrapped to 0.
    assert seen[1]["select"] == [0b1000, 0, 0] and seen[1]["assign"] == 0b001
    # cycle 3: blocks 1 and 2 got channels 0 and 1 in round-robin order; channel 2 waits.
    assert seen[3]["select"] == [0b1000, 0b0001, 0b0010] and seen[3]["assign"] == 0b110
    assert model.pointer == 2


def test_ranked_allocator_keeps_the_order_as_a_mask():
    # 4 channels, 2 blocks: ones from the pointer up; a grant to channel 3 wraps to the empty
    # mask (pointer 0, the same order as all ones), grants to 0 and 1 leave channels 2..3
    assert Allocator(4, 1).order_mask is None and Allocator(16, 5).order_mask is None
    dut = Allocator(4, 2)
    seen = []
    steps = [(0b1000, 0), (0, 0b01), (0b0011, 0), (0, 0)]

    async def bench(ctx):
        for request, release in steps:
            seen.append((ctx.get(dut.order_mask), ctx.get(dut.pointer)))
            ctx.set(dut.request, request)
            ctx.set(dut.release, release)
            await ctx.tick()
        seen.append((ctx.get(dut.order_mask), ctx.get(dut.pointer)))

    sim = Simulator(dut)
    sim.add_clock(1e-6)
    sim.add_testbench(bench)
    sim.run()
    assert seen == [(0b1111, 0), (0b0000, 0), (0b0000, 0), (0b1100, 2), (0b1100, 2)]


def test_round_robin_pointer_passes_the_last_grant():
    # N=3, M=1, all request, each served for 1 cycle: order 0, 1, 2, 0, ...
    order = []

    def drive(t, out, model):
        if out["assign"]:
            order.append(out["channel"][0])
        return 0b111, out["busy"]            # release in the assign cycle (hold 1)
    simulate(3, 1, drive, 24, checker=Checker(3, 1, hold=1))
    assert order == [0, 1, 2] * (len(order) // 3) + [0, 1, 2][:len(order) % 3]
    assert len(order) >= 10


# -- (b) long random sequences, N = 16 -----------------------------------------------------------

class RandomEnv:
    """Channels with random disturbances; blocks hold each channel for 1..hold cycles; noise:
    requests of served channels and releases of free blocks. Bursts where every channel is
    disturbed alternate with calm phases."""

    def __init__(self, seed, n, nb, hold, phase=400):
        self.rng = random.Random(seed)
        self.n, self.nb, self.hold, self.phase = n, nb, hold, phase
        self.disturbed = 0
        self.plan = [0] * nb
        self.age = [0] * nb

    def __call__(self, t, out, model):
        rng, n, nb = self.rng, self.n, self.nb
        burst = (t // self.phase) % 3 == 1
        p_on, p_off = (0.5, 0.0) if burst else (0.03, 0.02)
        for c in range(n):
            bit = 1 << c
            if self.disturbed & bit:
                if rng.random() < p_off:
                    self.disturbed &= ~bit
            elif rng.random() < p_on:
                self.disturbed |= bit
        served = 0
        for s in out["select"]:
            served |= s
        request = self.disturbed & ~served
        if rng.random() < 0.05:
            request |= rng.getrandbits(n)      # includes served channels: must be ignored
        release = 0
        for b in range(nb):
            if out["select"][b]:
                if (out["assign"] >> b) & 1:
                    self.plan[b] = rng.randint(1, self.hold)
                    self.age[b] = 1
                else:
                    self.age[b] += 1
                if self.age[b] >= self.plan[b]:
                    release |= 1 << b
                    if not burst and rng.random() < 0.6:
                        self.disturbed &= ~out["select"][b]
            elif rng.random() < 0.05:
                release |= 1 << b                # spurious release of a free block
        return request, release


@pytest.mark.parametrize("nb", [1, 2, 4])
def test_random_rtl_vs_model_16_channels(nb):
    hold = 6
    checker = Checker(16, nb, hold=hold)
    simulate(16, nb, RandomEnv(nb, 16, nb, hold), 5000, checker=checker)
    assert checker.grants > 100


def test_random_rtl_vs_model_default_core_size():
    checker = Checker(3, 1, hold=5)
    simulate(3, 1, RandomEnv(7, 3, 1, 5), 2000, checker=checker)
    assert checker.grants > 100


@pytest.mark.slow
@pytest.mark.parametrize("nb", [1, 2, 3, 4, 8, 15, 16])
def test_random_rtl_vs_model_16_channels_long(nb):
    cycles = 20000 if nb <= 4 else 6000      # the Python simulator slows down with M
    for seed, hold in [(100 + nb, 3), (200 + nb, 12)]:
        checker = Checker(16, nb, hold=hold)
        simulate(16, nb, RandomEnv(seed, 16, nb, hold), cycles, checker=checker)


@settings(max_examples=60, deadline=None)
@given(n=st.integers(1, MAX_CHANNELS), frac=st.floats(0, 1), hold=st.integers(1, 8),
       seed=st.integers(0, 2**32 - 1))
def test_model_invariants_any_size(n, frac, hold, seed):
    nb = 1 + int(frac * (n - 1))
    checker = Checker(n, nb, hold=hold)
    run_model(n, nb, RandomEnv(seed, n, nb, hold, phase=100), 600, checker=checker)


# -- (c) fairness ---------------------------------------------------------------------------------

def exhaustive_max_wait(n, nb, hold, target):
    """Longest wait of channel ``target`` over every reachable (allocator state, busy time of
    each block, wait age of ``target``) and every input, when blocks are released after at most
    ``hold`` busy cycles. Requests of occupied channels are left out (the allocator ignores
    them)."""
    model = AllocatorModel(n, nb)
    start = (model.state(), (0,) * nb, 0)
    seen = {start}
    todo = deque([start])
    worst = 0
    while todo:
        key = todo.popleft()
        astate, ages, age = key
        blocks = astate[0]
        model.set_state(astate)
        occ = model.occupied
        may = sum(1 << b for b in range(nb) if blocks[b] is not None)
        must = sum(1 << b for b in range(nb) if blocks[b] is not None and ages[b] >= hold)
        releases = [r for r in range(1 << nb) if r & ~may == 0 and r & must == must]
        waits_possible = not (occ >> target) & 1
        for request in range(1 << n):
            if request & occ:
                continue
            waits = waits_possible and (request >> target) & 1
            for release in releases:
                model.set_state(astate)
                model.step(request, release)
                nblocks = model.blocks
                nage = 0
                if waits:
                    if target in nblocks:
                        worst = max(worst, age + 1)
                    else:
                        nage = age + 1
                nages = tuple(
                    (ages[b] + 1 if blocks[b] is not None and not (release >> b) & 1 else 1)
                    if nblocks[b] is not None else 0
                    for b in range(nb))
                nkey = (model.state(), nages, nage)
                if nkey not in seen:
                    seen.add(nkey)
                    todo.append(nkey)
    return worst


FAIR_SMALL = [(n, nb, h) for n in range(1, 5) for nb in range(1, n + 1) for h in (1, 2, 3)]


@pytest.mark.parametrize("n,nb,hold", FAIR_SMALL)
def test_waiting_bound_is_exact_exhaustive(n, nb, hold):
    worst = max(exhaustive_max_wait(n, nb, hold, c) for c in range(n))
    assert worst == waiting_bound(n, nb, hold)


FAIR_LARGE = [(5, 1, 4), (5, 2, 4), (5, 3, 3), (5, 4, 2), (5, 5, 1), (6, 1, 3), (6, 2, 3),
              (6, 3, 2), (6, 4, 2), (6, 5, 1), (7, 1, 2), (7, 2, 2), (7, 3, 2)]


@pytest.mark.slow
@pytest.mark.parametrize("n,nb,hold", FAIR_LARGE)
def test_waiting_bound_is_exact_exhaustive_large(n, nb, hold):
    worst = max(exhaustive_max_wait(n, nb, hold, c) for c in range(n))
    assert worst == waiting_bound(n, nb, hold)


def worst_case_schedule(n, nb):
    """Per channel ``(first cycle it requests, number of services)`` and the victim channel,
    for a sequence in which the victim waits exactly ``waiting_bound(n, nb, hold)`` when every
    block holds every channel for exactly ``hold`` cycles.

    * M = N: the victim never waits for a block (1 cycle).
    * M divides N - 1 (includes M = 1): every channel requests from cycle 0; the victim N - 1
      is last in round-robin order and waits (N - 1) / M rounds of H + 1 cycles, plus one.
    * otherwise: in cycle 0 channels 0..M-2 and N-1 fill all blocks, which leaves the pointer at
      0 with channels 0..M-2 ahead of the victim N - 2 again; from cycle 1 the victim and channels
      M-1..N-3 request, channels 0..M-2 request once more: the victim comes after N - 2 others,
      ceil((N - 1) / M) rounds of H + 1 cycles.
    """
    if nb == n or (n - 1) % nb == 0:
        return [(0, 1)] * n, n - 1
    plan = [(1, 1)] * n
    for c in range(nb - 1):
        plan[c] = (0, 2)
    plan[n - 1] = (0, 1)
    return plan, n - 2


class ScheduleEnv:
    def __init__(self, n, nb, hold):
        self.plan, self.victim = worst_case_schedule(n, nb)
        self.n, self.nb, self.hold = n, nb, hold
        self.done = [0] * n
        self.busy_for = [0] * nb

    def __call__(self, t, out, model):
        served = 0
        for b, s in enumerate(out["select"]):
            served |= s
            if (out["assign"] >> b) & 1:
                self.done[out["channel"][b]] += 1
        request = 0
        for c, (first, services) in enumerate(self.plan):
            if t >= first and self.done[c] < services and not (served >> c) & 1:
                request |= 1 << c
        release = 0
        for b, s in enumerate(out["select"]):
            self.busy_for[b] = self.busy_for[b] + 1 if s else 0
            if self.busy_for[b] >= self.hold:
                release |= 1 << b
        return request, release


WORST_RTL = [(1, 1, 3), (2, 1, 2), (3, 1, 4), (3, 2, 2), (4, 2, 3), (4, 3, 2), (5, 2, 2),
             (16, 1, 3), (16, 2, 5), (16, 3, 2), (16, 4, 7), (16, 6, 2), (16, 16, 3)]


@pytest.mark.parametrize("n,nb,hold", WORST_RTL)
def test_constructed_worst_case_reaches_bound_rtl(n, nb, hold):
    env = ScheduleEnv(n, nb, hold)
    checker = Checker(n, nb, hold=hold)
    bound = waiting_bound(n, nb, hold)
    simulate(n, nb, env, bound + 2 * (hold + 1) + 4, checker=checker)
    assert checker.max_latency[env.victim] == bound
    assert max(checker.max_latency) == bound


def test_constructed_worst_case_reaches_bound_model_all_sizes():
    for n in range(1, MAX_CHANNELS + 1):
        for nb in range(1, n + 1):
            for hold in (1, 2, 5):
                env = ScheduleEnv(n, nb, hold)
                checker = Checker(n, nb, hold=hold)
                bound = waiting_bound(n, nb, hold)
                run_model(n, nb, env, bound + 2 * (hold + 1) + 4, checker=checker)
                assert checker.max_latency[env.victim] == bound, (n, nb, hold)


def test_waiting_bound_values():
    assert waiting_bound(3, 1, 10) == 2 * 11 + 1
    assert waiting_bound(16, 1, 1) == 15 * 2 + 1
    assert waiting_bound(16, 4, 3) == 4 * 4          # ceil(15 / 4) = 4 rounds, 4 does not divide 15
    assert waiting_bound(16, 5, 3) == 3 * 4 + 1      # 5 divides 15
    assert waiting_bound(16, 16, 100) == 1
    for n in range(1, 17):
        for nb in range(1, n + 1):
            for h in (1, 4):
                simple = (h + 1) * -(-(n - 1) // nb) + 1
                assert waiting_bound(n, nb, h) <= simple


# -- (d) parameters, signature, Verilog ------------------------------------------------------------

@pytest.mark.parametrize("cls", [Allocator, AllocatorModel])
@pytest.mark.parametrize("args,exc,message", [
    ((0, 1), ValueError, "{cls} channels must be an integer in 1..16, not 0"),
    ((17, 1), ValueError, "{cls} channels must be an integer in 1..16, not 17"),
    ((-3, 1), ValueError, "{cls} channels must be an integer in 1..16, not -3"),
    (("3", 1), TypeError, "{cls} channels must be an integer in 1..16, not '3'"),
    ((3.0, 1), TypeError, "{cls} channels must be an integer in 1..16, not 3.0"),
    ((True, 1), TypeError, "{cls} channels must be an integer in 1..16, not True"),
    ((None, 1), TypeError, "{cls} channels must be an integer in 1..16, not None"),
    ((3, 0), ValueError, "{cls} pid_blocks must be an integer in 1..3, not 0"),
    ((3, 4), ValueError, "{cls} pid_blocks must be an integer in 1..3, not 4"),
    ((16, 17), ValueError, "{cls} pid_blocks must be an integer in 1..16, not 17"),
    ((3, 1.5), TypeError, "{cls} pid_blocks must be an integer in 1..3, not 1.5"),
    ((3, "1"), TypeError, "{cls} pid_blocks must be an integer in 1..3, not '1'"),
    ((3, False), TypeError, "{cls} pid_blocks must be an integer in 1..3, not False"),
])
def test_parameter_validation(cls, args, exc, message):
    with pytest.raises(exc) as info:
        cls(*args)
    assert str(info.value) == message.format(cls=cls.__name__)


@pytest.mark.parametrize("args,exc,message", [
    ((3, 1, 0), ValueError, "waiting_bound hold must be an integer >= 1, not 0"),
    ((3, 1, 2.0), TypeError, "waiting_bound hold must be an integer >= 1, not 2.0"),
    ((3, 4, 1), ValueError, "waiting_bound pid_blocks must be an integer in 1..3, not 4"),
])
def test_waiting_bound_validation(args, exc, message):
    with pytest.raises(exc) as info:
        waiting_bound(*args)
    assert str(info.value) == message


def test_model_input_validation():
    m = AllocatorModel(3, 2)
    with pytest.raises(ValueError) as info:
        m.step(8, 0)
    assert str(info.value) == "AllocatorModel request must be an integer in 0..7, not 8"
    with pytest.raises(ValueError) as info:
        m.step(0, 4)
    assert str(info.value) == "AllocatorModel release must be an integer in 0..3, not 4"


@pytest.mark.parametrize("n,nb,cw", [(1, 1, 1), (2, 2, 1), (3, 1, 2), (4, 2, 2), (5, 3, 3),
                                     (16, 4, 4)])
def test_signature_shapes(n, nb, cw):
    dut = Allocator(n, nb)
    assert (dut.channels, dut.pid_blocks) == (n, nb)
    assert len(dut.request) == n and len(dut.release) == nb
    assert len(dut.busy) == nb and len(dut.assign) == nb
    assert len(dut.select.as_value()) == n * nb and len(dut.select[nb - 1]) == n
    assert len(dut.channel.as_value()) == cw * nb
    flows = {name: member.flow.name for name, member in dut.signature.members.items()}
    assert flows == {"request": "In", "release": "In", "select": "Out", "busy": "Out",
                     "assign": "Out", "channel": "Out"}


@pytest.mark.parametrize("n,nb", [(1, 1), (3, 1), (16, 4)])
def test_verilog_conversion(n, nb):
    text = verilog.convert(Allocator(n, nb), name="allocator")
    assert "module allocator" in text
    assert f"input [{n - 1}:0] request" in text or (n == 1 and "input request" in text)


@pytest.mark.iverilog
def test_verilog_compiles_with_icarus(iverilog_compile):
    iverilog_compile(verilog.convert(Allocator(16, 4), name="allocator"))
