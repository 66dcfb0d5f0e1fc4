# amaranth: UnusedElaboratable=no
"""ControlBox with T > 1 tuners: RTL against the model, the grant rule, per-block load codes,
the T-tuner queue bound, validation.

The one-tuner control box is checked in ``tests/test_control_box.py``; its Verilog is unchanged
by the ``tuners`` parameter (``test_one_tuner_verilog_has_no_tuner_array``).
"""

import random

import pytest
from amaranth.back import verilog
from hypothesis import given, settings, strategies as st

from hdl.control_box import BlockState, ControlBox, ControlBoxModel
from tb.verif.bounds import queue_bound
from tests.test_control_box import simulate as simulate_one_box

IDLE, ACTIVE, QUEUED, TUNING = (BlockState.IDLE, BlockState.ACTIVE, BlockState.QUEUED,
                                BlockState.TUNING)


class PortTuner:
    """One tuner on port ``index``: ``busy`` from the cycle after ``start`` to the cycle of
    ``done``, ``done`` ``latency`` cycles after the cycle of ``start``, with a random result.
    ``jobs`` records ``(start cycle, block, channel, init, result)``."""

    def __init__(self, index, rng, mask, latency):
        self.index, self.rng, self.mask, self.latency = index, rng, mask, latency
        self.remaining = 0
        self.jobs = []

    def drive(self):
        if not self.remaining:
            return 0, 0, (0, 0, 0), 0
        done = self.remaining == 1
        res = self.jobs[-1][4]
        return 1, int(done), res[:3] if done else (0, 0, 0), res[3] if done else 0

    def observe(self, cycle, out, multi):
        busy = self.remaining > 0
        if self.remaining:
            self.remaining -= 1
        started = (out["tuner_start"] >> self.index) & 1
        if started:
            assert not busy, f"cycle {cycle}: start on busy tuner {self.index}"
            pick = (lambda key: out[key][self.index]) if multi else (lambda key: out[key])
            init = (pick("tuner_init_kp"), pick("tuner_init_ki"), pick("tuner_init_kd"))
            r, m = self.rng, self.mask
            res = (r.randrange(m + 1), r.randrange(m + 1), r.randrange(m + 1), r.randrange(2))
            self.jobs.append((cycle, pick("tuner_block"), pick("tuner_channel"), init, res))
            lat = self.latency
            self.remaining = lat if isinstance(lat, int) else r.randint(*lat)


def _unpack(word, width, count):
    return [(word >> (k * width)) & ((1 << width) - 1) for k in range(count)]


def _read(ctx, dut):
    nb, nt, b = dut.pid_blocks, dut.tuners, dut.gain_bits
    raw = ctx.get(dut.state.as_value())
    ports = dut.tuner_ports
    out = {
        "state": [BlockState((raw >> (2 * i)) & 3) for i in range(nb)],
        "release": ctx.get(dut.release), "fault": ctx.get(dut.fault),
        "tuning": ctx.get(dut.tuning), "load": ctx.get(dut.load),
        "tuner_start": sum(ctx.get(p.start) << t for t, p in enumerate(ports)),
    }
    for key in ("load_kp", "load_ki", "load_kd"):
        out[key] = _unpack(ctx.get(getattr(dut, key).as_value()), b, nb)
    for key in ("channel", "block", "init_kp", "init_ki", "init_kd"):
        out["tuner_" + key] = [ctx.get(getattr(p, key)) for p in ports]
    assert nt > 1
    return out


class RandomSystem:
    """Random assigns, comparator bits and ticks, and T :class:`PortTuner`; checks the
    T-tuner rules every cycle and records each QUEUED spell's length."""

    def __init__(self, n, nb, nt, gain_bits, seed, latency, p_tick=0.5):
        self.rng = r = random.Random(seed)
        self.n, self.nb, self.nt, self.mask = n, nb, nt, (1 << gain_bits) - 1
        self.p_tick = p_tick
        self.tuners = [PortTuner(t, r, self.mask, latency) for t in range(nt)]
        self.oob = [0] * nb
        self.cur = [[r.randrange(self.mask + 1) for _ in range(3)] for _ in range(nb)]
        self.serving = {}          # block -> tuner index, from its start to its done
        self.entered, self.started = [], []
        self.queued_since, self.waits = {}, []
        self.prev = None
        self.loads = 0
        self.parallel = 0          # cycles with two or more blocks TUNING

    def check(self, c, out):
        sts = out["state"]
        tuning = [i for i, s in enumerate(sts) if s is TUNING]
        assert len(tuning) <= self.nt
        self.parallel += len(tuning) >= 2
        for t, tuner in enumerate(self.tuners):
            if (out["tuner_start"] >> t) & 1:
                blk = out["tuner_block"][t]
                assert sts[blk] is TUNING
                assert blk not in self.serving, f"cycle {c}: block {blk} on two tuners"
                self.serving[blk] = t
                self.started.append(blk)
        assert bin(out["tuner_start"]).count("1") <= 1, "one grant per cycle"
        for i in range(self.nb):
            if (out["load"] >> i) & 1:
                t = self.serving[i]
                res = self.tuners[t].jobs[-1][4]
                got = (out["load_kp"][i], out["load_ki"][i], out["load_kd"][i])
                assert got == res[:3] and res[3] == 1, (c, i, got, res)
                self.loads += 1
            if sts[i] is QUEUED:
                self.queued_since.setdefault(i, c)
            elif i in self.queued_since:
                self.waits.append(c - self.queued_since.pop(i))
            if self.prev is not None and self.prev[i] is TUNING and sts[i] is not TUNING:
                self.serving.pop(i)
        if self.prev is not None:
            self.entered.extend(i for i in range(self.nb)
                                if sts[i] is QUEUED and self.prev[i] is not QUEUED)
        self.prev = list(sts)

    def __call__(self, c, out):
        r, nb = self.rng, self.nb
        self.check(c, out)
        busy = done = improved = 0
        kp, ki, kd = [0] * self.nt, [0] * self.nt, [0] * self.nt
        for t, tuner in enumerate(self.tuners):
            b, d, codes, imp = tuner.drive()
            busy |= b << t
            done |= d << t
            improved |= imp << t
            kp[t], ki[t], kd[t] = codes
        for tuner in self.tuners:
            tuner.observe(c, out, True)
        assign, channel = 0, [0] * nb
        for b in range(nb):
            if out["state"][b] is IDLE and r.random() < 0.3:
                assign |= 1 << b
                channel[b] = r.randrange(self.n)
            if self.oob[b]:
                if r.random() < 0.02:
                    self.oob[b] = 0
            elif r.random() < 0.1:
                self.oob[b] = 1
            if r.random() < 0.02:
                self.cur[b] = [r.randrange(self.mask + 1) for _ in range(3)]
        tick = sum(1 << b for b in range(nb) if r.random() < self.p_tick)
        return dict(assign=assign, channel=channel, tick=tick,
                    out_of_band=sum(self.oob[b] << b for b in range(nb)),
                    cur_kp=[k[0] for k in self.cur], cur_ki=[k[1] for k in self.cur],
                    cur_kd=[k[2] for k in self.cur],
                    busy=busy, done=done, kp=kp, ki=ki, kd=kd, improved=improved)


def simulate(params, system, cycles):
    """RTL and model side by side for ``cycles`` cycles, all outputs equal every cycle (the
    one-tuner harness of ``tests/test_control_box.py`` with the T-port reader)."""
    return simulate_one_box(params, system, cycles, read=_read)


@pytest.mark.parametrize("cfg", [(3, 2, 2, 4, 3, 1, 31), (8, 4, 2, 5, 2, 2, 32),
                                 (16, 4, 3, 4, 2, 3, 33), (5, 3, 3, 3, 1, 2, 34)],
                         ids=lambda cfg: f"N{cfg[0]}M{cfg[1]}T{cfg[2]}")
def test_random_rtl_matches_model(cfg):
    n, nb, nt, t_o, settle, retunes, seed = cfg
    system = RandomSystem(n, nb, nt, 4, seed, latency=(1, 12))
    simulate({"channels": n, "pid_blocks": nb, "gain_bits": 4, "t_o": t_o, "settle": settle,
              "max_retunes": retunes, "tuners": nt}, system, 3000)
    # FIFO order across tuners: blocks start in the order they entered QUEUED
    assert system.started == system.entered[:len(system.started)]
    assert system.loads > 0 and system.parallel > 0
    assert all(t.jobs for t in system.tuners), "every tuner served a block"


@settings(max_examples=40, deadline=None)
@given(n=st.integers(2, 16), data=st.data(), seed=st.integers(0, 2**32 - 1),
       latency=st.integers(1, 12))
def test_model_queue_bound_with_t_tuners(n, data, seed, latency):
    """A QUEUED block starts within queue_bound(M, L, T) cycles, whatever the stimulus."""
    nb = data.draw(st.integers(2, n))
    nt = data.draw(st.integers(2, nb))
    t_o = data.draw(st.integers(1, 6))
    model = ControlBoxModel(n, nb, 4, t_o, data.draw(st.integers(1, t_o)),
                            data.draw(st.integers(1, 4)), tuners=nt)
    system = RandomSystem(n, nb, nt, 4, seed, latency=latency, p_tick=0.9)
    out = model.outputs()
    for c in range(1500):
        out = model.step(**system(c, out))
    bound = queue_bound(nb, latency, nt)
    assert max(system.waits, default=0) <= bound, (max(system.waits), bound)
    assert system.started == system.entered[:len(system.started)]


def test_queue_bound_reduces_to_one_tuner_and_shrinks_with_t():
    assert queue_bound(4, 10, 1) == 1 + 3 * 12
    assert [queue_bound(4, 10, t) for t in (1, 2, 3, 4)] == [37, 14, 15, 4]
    # T = M: no block ever waits for another's tune, only for the one-grant-per-cycle order
    assert queue_bound(6, 1000, 6) == 6


def test_simultaneous_timeouts_go_to_the_free_tuners_in_index_order():
    """Blocks 0..2 time out in the same cycle with two tuners: block 0 starts on tuner 0 one
    cycle later, block 1 on tuner 1 the cycle after (one grant a cycle), block 2 when tuner 0
    is free again (done at start + L, free two cycles after its start's L, as with T = 1)."""
    model = ControlBoxModel(3, 3, 4, t_o=2, settle=2, max_retunes=3, tuners=2)
    lat = 5
    system = RandomSystem(3, 3, 2, 4, 0, latency=lat)
    out = model.outputs()
    starts = []
    for c in range(40):
        inp = dict(assign=0b111 if c == 0 else 0, channel=[0, 1, 2], tick=0b111,
                   out_of_band=0b111, busy=0, done=0, kp=[0, 0], ki=[0, 0], kd=[0, 0],
                   improved=0)
        for t, tuner in enumerate(system.tuners):
            b, d, codes, imp = tuner.drive()
            inp["busy"] |= b << t
            inp["done"] |= d << t
            inp["improved"] |= imp << t
            inp["kp"][t], inp["ki"][t], inp["kd"][t] = codes
        for t in range(2):
            if (out["tuner_start"] >> t) & 1:
                starts.append((c, t, out["tuner_block"][t]))
        for tuner in system.tuners:
            tuner.observe(c, out, True)
        out = model.step(**inp)
    # assign at 0 (ACTIVE from 1), ticks 1 and 2: timeout at the second tick, QUEUED from 3;
    # grants at 3 and 4, starts at 4 and 5; tuner 0's done at 4 + 5 = 9, free at 10, grant 10
    assert starts[:3] == [(4, 0, 0), (5, 1, 1), (11, 0, 2)]


def test_two_dones_in_one_cycle_load_each_block_its_own_codes():
    model = ControlBoxModel(2, 2, 4, t_o=1, settle=1, max_retunes=3, tuners=2)
    base = dict(channel=[0, 1], tick=0b11, out_of_band=0b11, kp=[0, 0], ki=[0, 0],
                kd=[0, 0])
    model.step(assign=0b11, busy=0, done=0, improved=0, **base)     # ACTIVE
    model.step(assign=0, busy=0, done=0, improved=0, **base)        # timeout -> QUEUED
    model.step(assign=0, busy=0, done=0, improved=0, **base)        # grant block 0 (tuner 0)
    model.step(assign=0, busy=0b01, done=0, improved=0, **base)     # grant block 1 (tuner 1)
    assert model.state == [TUNING, TUNING] and model.owner == [0, 1]
    out = model.step(assign=0, busy=0b11, done=0b11, improved=0b11,
                     **dict(base, kp=[3, 9], ki=[4, 10], kd=[5, 11]))
    assert out["load"] == 0b11
    assert (out["load_kp"], out["load_ki"], out["load_kd"]) == ([3, 9], [4, 10], [5, 11])
    assert out["state"] == [ACTIVE, ACTIVE]


def test_done_on_a_tuner_without_a_block_is_ignored():
    model = ControlBoxModel(2, 2, 4, t_o=1, settle=1, max_retunes=3, tuners=2)
    out = model.step(assign=0, busy=0, done=0b10, improved=0b10, kp=[0, 7], ki=[0, 7],
                     kd=[0, 7])
    assert out["load"] == 0 and out["state"] == [IDLE, IDLE]


@pytest.mark.parametrize("cls", [ControlBox, ControlBoxModel])
@pytest.mark.parametrize("tuners, exc, msg", [
    (0, ValueError, "tuners must be an integer in 1..pid_blocks (1..2), not 0"),
    (3, ValueError, "tuners must be an integer in 1..pid_blocks (1..2), not 3"),
    (True, TypeError, "tuners must be an integer in 1..pid_blocks (1..2), not True"),
])
def test_bad_tuners(cls, tuners, exc, msg):
    with pytest.raises(exc) as info:
        cls(channels=3, pid_blocks=2, tuners=tuners)
    assert str(info.value) == f"{cls.__name__} {msg}"


def test_verilog_has_one_port_per_tuner():
    text = verilog.convert(ControlBox(channels=4, pid_blocks=3, tuners=2), name="cb")
    for t in (0, 1):
        assert f"tuner__{t}__start" in text and f"tuner__{t}__done" in text
    assert "tuner__2__start" not in text


def test_one_tuner_verilog_has_no_tuner_array():
    text = verilog.convert(ControlBox(channels=4, pid_blocks=3), name="cb")
    assert "tuner__start" in text and "tuner__0__start" not in text
