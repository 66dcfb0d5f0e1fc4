# amaranth: UnusedElaboratable=no
"""FitnessAccumulator: counts of synthetic pulse streams, timing, saturation, RTL vs model."""

import random

import numpy as np
import pytest
from amaranth.back import verilog
from amaranth.sim import Simulator

from hdl.fitness_accumulator import (FitnessAccumulator, FitnessAccumulatorModel,
                                     late_tick_weights, weighted_error_count, window_fitness)
from hdl.pso_tuner import PsoTuner


def _run(dut, stimulus):
    """Drive ``stimulus`` (list of dicts of input values, one per cycle); return per-cycle
    ``(valid, fitness, busy)`` as seen in each cycle."""
    seen = []
    sim = Simulator(dut)
    sim.add_clock(1e-6)

    async def bench(ctx):
        for inputs in stimulus:
            for name in ("start", "sample", "err_bit", "ovs_bit"):
                ctx.set(getattr(dut, name), inputs.get(name, 0))
            seen.append((ctx.get(dut.valid), ctx.get(dut.fitness), ctx.get(dut.busy)))
            await ctx.tick()

    sim.add_testbench(bench)
    sim.run()
    return seen


def _window_stimulus(err_bits, ovs_bits, gap, rng):
    """start, then one sample per (1 + random gap) cycles carrying the given bits; the bits on
    the clocks between samples are random garbage (they must not be counted)."""
    stim = [dict(start=1, sample=1, err_bit=1, ovs_bit=1)]     # a sample in the start cycle
    for e, o in zip(err_bits, ovs_bits):
        for _ in range(rng.randint(0, gap)):
            stim.append(dict(err_bit=rng.randint(0, 1), ovs_bit=rng.randint(0, 1)))
        stim.append(dict(sample=1, err_bit=e, ovs_bit=o))
    stim += [dict(sample=1, err_bit=1, ovs_bit=1)] * 3        # after the window: ignored
    return stim


@pytest.mark.parametrize("window,n_err,n_ovs,beta,alpha,gap", [
    (1, 1, 0, 0, 0, 0),
    (16, 5, 9, 0, 0, 0),
    (64, 40, 7, 0, 0, 3),
    (100, 100, 100, 1, 2, 2),
    (37, 0, 0, 0, 0, 1),
    (50, 13, 22, 3, 0, 4),
])
def test_known_counts(window, n_err, n_ovs, beta, alpha, gap):
    rng = random.Random(window)
    err = [1] * n_err + [0] * (window - n_err)
    ovs = [1] * n_ovs + [0] * (window - n_ovs)
    rng.shuffle(err)
    rng.shuffle(ovs)
    dut = FitnessAccumulator(window=window, beta_shift=beta, alpha_shift=alpha)
    stim = _window_stimulus(err, ovs, gap, rng)
    seen = _run(dut, stim)
    valids = [i for i, (v, f, b) in enumerate(seen) if v]
    assert len(valids) == 1
    want = (n_err << beta) + (n_ovs << alpha)
    assert seen[valids[0]][1] == want
    assert dut.model().evaluate(err, ovs) == want
    # valid comes the cycle after the window-th sample after start; busy fell with it; the
    # fitness holds afterwards.
    samples = [i for i in range(1, len(stim)) if stim[i].get("sample")]
    assert valids[0] == samples[window - 1] + 1
    assert all(b for v, f, b in seen[1:valids[0]]) and not seen[valids[0]][2]
    assert all(f == want for v, f, b in seen[valids[0]:])


@pytest.mark.parametrize("window,gap", [(8, 0), (37, 2), (250, 1), (1, 0), (3, 1)])
def test_late_weights_count_the_window_tail_more(window, gap):
    rng = random.Random(window + 100)
    err = [rng.randint(0, 1) for _ in range(window)]
    ovs = [rng.randint(0, 1) for _ in range(window)]
    dut = FitnessAccumulator(window=window, beta_shift=1, late_weights=True, fitness_bits=20)
    seen = _run(dut, _window_stimulus(err, ovs, gap, rng))
    # independent reference: tick i (0-based) weighs 1, 2 from W // 2, 4 from 3W // 4
    weights = [1 if i < window // 2 else 2 if i < (3 * window) // 4 else 4
               for i in range(window)]
    want = (sum(w * e for w, e in zip(weights, err)) << 1) + sum(ovs)
    assert [f for v, f, b in seen if v] == [want]
    assert dut.model().evaluate(err, ovs) == want
    assert late_tick_weights(window).tolist() == weights
    assert int(weighted_error_count(np.array(err), late_weights=True)) == \
        sum(w * e for w, e in zip(weights, err))


def test_late_weights_all_ones_and_saturation():
    window = 100
    dut = FitnessAccumulator(window=window, late_weights=True)
    seen = _run(dut, _window_stimulus([1] * window, [0] * window, 0, random.Random(3)))
    assert [f for v, f, b in seen if v] == [50 + 2 * 25 + 4 * 25]
    assert dut.err_count.shape().width >= (200).bit_length()
    small = FitnessAccumulator(window=window, late_weights=True, fitness_bits=7)
    seen = _run(small, _window_stimulus([1] * window, [0] * window, 0, random.Random(3)))
    assert [f for v, f, b in seen if v] == [127]


def test_equal_weights_by_default():
    dut = FitnessAccumulator(window=8)
    assert (dut.beta_shift, dut.alpha_shift) == (0, 0)
    seen = _run(dut, _window_stimulus([1, 0] * 4, [1, 1, 1, 0] * 2, 0, random.Random(0)))
    assert [f for v, f, b in seen if v] == [4 + 6]


@pytest.mark.parametrize("fitness_bits,beta,alpha", [(8, 0, 0), (8, 4, 4), (4, 0, 1), (1, 0, 0)])
def test_saturates_never_wraps(fitness_bits, beta, alpha):
    window = 300
    dut = FitnessAccumulator(window=window, beta_shift=beta, alpha_shift=alpha,
                             fitness_bits=fitness_bits)
    seen = _run(dut, _window_stimulus([1] * window, [1] * window, 0, random.Random(1)))
    assert [f for v, f, b in seen if v] == [(1 << fitness_bits) - 1]
    # One below the top stays exact.
    top = (1 << fitness_bits) - 1
    assert window_fitness(top - 1, 0, fitness_bits=fitness_bits) == top - 1


def test_restart_mid_window_and_back_to_back():
    dut = FitnessAccumulator(window=4)
    stim = [dict(start=1)] + [dict(sample=1, err_bit=1)] * 2          # aborted window
    stim += [dict(start=1, sample=1, err_bit=1)]                      # restart (not counted)
    stim += [dict(sample=1, ovs_bit=1)] * 4                           # window 1: F = 4
    stim += [dict(start=1)] + [dict(sample=1, err_bit=1, ovs_bit=1)] * 4 + [{}]  # F = 8
    seen = _run(dut, stim)
    assert [f for v, f, b in seen if v] == [4, 8]


@pytest.mark.parametrize("window,beta,alpha,bits,p_sample,late", [
    (1, 0, 0, 16, 1.0, False), (5, 1, 0, 6, 0.5, False), (23, 0, 2, 16, 0.2, False),
    (9, 3, 3, 5, 0.7, False), (23, 3, 0, 16, 0.4, True), (4, 0, 0, 6, 0.8, True)])
def test_rtl_matches_model_random_stimulus(window, beta, alpha, bits, p_sample, late):
    rng = random.Random(window * 7 + bits)
    stim = []
    for _ in range(max(1500, int(30 * window / p_sample))):
        # Starts rare enough that most windows complete, frequent enough that some restart.
        p_start = min(0.05, p_sample / (1.5 * window))
        stim.append(dict(start=int(rng.random() < p_start), sample=int(rng.random() < p_sample),
                         err_bit=rng.randint(0, 1), ovs_bit=rng.randint(0, 1)))
    dut = FitnessAccumulator(window=window, beta_shift=beta, alpha_shift=alpha, fitness_bits=bits,
                             late_weights=late)
    seen = _run(dut, stim)
    model = dut.model()
    want = []
    for inputs in stim:
        busy = model.busy
        valid, fitness = model.step(**inputs)
        want.append((valid, fitness, busy))
    assert seen == want
    assert sum(v for v, f, b in seen) > 5


def test_window_fitness_vectorised():
    e = np.array([0, 10, 60000])
    o = np.array([0, 3, 60000])
    assert list(window_fitness(e, o)) == [0, 13, 65535]
    assert list(window_fitness(e, o, beta_shift=1, fitness_bits=20)) == [0, 23, 180000]


def test_drives_the_tuner_in_a_closed_loop():
    # Tuner -> accumulator -> tuner, with a synthetic "plant": the error stream of a candidate
    # has (kp + ki + kd) ones per window of 16 samples, a sample every 3rd clock. The tuner's
    # candidates and result must equal its model's with the same fitness function.
    from amaranth.hdl import Module
    tuner = PsoTuner(particles=3, iterations=3, seed=4, fitness_bits=16)
    acc = FitnessAccumulator(window=16)
    m = Module()
    m.submodules.tuner, m.submodules.acc = tuner, acc
    m.d.comb += [acc.start.eq(tuner.eval_start), tuner.fitness_valid.eq(acc.valid),
                 tuner.fitness.eq(acc.fitness)]
    fitness = lambda c: min(16, c[0] + c[1] + c[2])     # noqa: E731
    want = tuner.model().run(fitness, (9, 9, 9))
    got = {}
    sim = Simulator(m)
    sim.add_clock(1e-6)

    async def bench(ctx):
        ctx.set(tuner.port.init_kp, 9)
        ctx.set(tuner.port.init_ki, 9)
        ctx.set(tuner.port.init_kd, 9)
        ctx.set(tuner.port.start, 1)
        await ctx.tick()
        ctx.set(tuner.port.start, 0)
        clock, k, requests = 0, 0, []
        while not ctx.get(tuner.port.done):
            if ctx.get(tuner.eval_start):
                codes = (ctx.get(tuner.cand_kp), ctx.get(tuner.cand_ki), ctx.get(tuner.cand_kd))
                requests.append(codes)
                ones, k = fitness(codes), 0
            sample = clock % 3 == 0
            ctx.set(acc.sample, sample)
            ctx.set(acc.err_bit, sample and k < ones if requests else 0)
            k += sample
            await ctx.tick()
            clock += 1
        got["codes"] = (ctx.get(tuner.port.kp), ctx.get(tuner.port.ki), ctx.get(tuner.port.kd))
        got["requests"] = requests

    sim.add_testbench(bench)
    sim.run()
    assert got["requests"] == want.requests and got["codes"] == want.codes


@pytest.mark.parametrize("kwargs,exc,msg", [
    (dict(window=0), ValueError,
     "FitnessAccumulator window must be an integer in 1..1048576, not 0"),
    (dict(window="8"), TypeError,
     "FitnessAccumulator window must be an integer in 1..1048576, not '8'"),
    (dict(beta_shift=17), ValueError,
     "FitnessAccumulator beta_shift must be an integer in 0..16, not 17"),
    (dict(alpha_shift=-1), ValueError,
     "FitnessAccumulator alpha_shift must be an integer in 0..16, not -1"),
    (dict(fitness_bits=0), ValueError,
     "FitnessAccumulator fitness_bits must be an integer in 1..32, not 0"),
    (dict(late_weights=1), TypeError, "FitnessAccumulator late_weights must be a bool, not 1"),
])
def test_parameter_validation(kwargs, exc, msg):
    with pytest.raises(exc) as info:
        FitnessAccumulator(**kwargs)
    assert str(info.value) == msg
    with pytest.raises(exc) as info:
        FitnessAccumulatorModel(**kwargs)
    assert str(info.value) == msg.replace("FitnessAccumulator ", "FitnessAccumulatorModel ")


def test_verilog_conversion_smoke():
    text = verilog.convert(FitnessAccumulator(window=1000, beta_shift=1), name="fitness_acc")
    assert "module fitness_acc" in text and "ovs_bit" in text and "valid" in text
