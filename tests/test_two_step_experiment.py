# amaranth: UnusedElaboratable=no
"""TwoStepExperiment: RTL against its model, and with a real accumulator against the counts."""

import random

import pytest
from amaranth.hdl import Module
from amaranth.sim import Simulator

from hdl.fitness_accumulator import FitnessAccumulator
from hdl.two_step_experiment import TwoStepExperiment, TwoStepExperimentModel, TwoStepState

OUTS = ("acc_start", "small", "stress", "valid", "fitness", "busy")


def _run(dut, stimulus):
    seen = []
    sim = Simulator(dut)
    sim.add_clock(1e-6)

    async def bench(ctx):
        for inputs in stimulus:
            for name in ("start", "acc_valid", "acc_fitness"):
                ctx.set(getattr(dut, name), inputs.get(name, 0))
            seen.append({k: ctx.get(getattr(dut, k)) for k in OUTS})
            await ctx.tick()

    sim.add_testbench(bench)
    sim.run()
    return seen


@pytest.mark.parametrize("stress", [False, True])
@pytest.mark.parametrize("bits,seed", [(16, 1), (5, 2), (1, 3)])
def test_rtl_matches_model_random_stimulus(bits, seed, stress):
    rng = random.Random(seed)
    stim = [dict(start=int(rng.random() < 0.2), acc_valid=int(rng.random() < 0.3),
                 acc_fitness=rng.randrange(1 << bits)) for _ in range(3000)]
    dut = TwoStepExperiment(fitness_bits=bits, stress=stress)
    seen = _run(dut, stim)
    model = dut.model()
    want = [model.step(**s) for s in stim]
    assert seen == want
    assert sum(o["valid"] for o in seen) > 50
    # three experiment starts per answer with stress, two without (the last evaluation may be
    # unanswered when the stimulus ends)
    k = 3 if stress else 2
    starts = sum(o["acc_start"] for o in seen)
    answers = sum(o["valid"] for o in seen)
    assert answers * k <= starts <= answers * k + k
    assert any(o["stress"] for o in seen) == stress


def _two_windows(err_first, err_second, window, err_third=None):
    """Tuner side: one eval_start; analog side: plays ``err_first`` in the first window,
    ``err_second`` while ``small`` is high (and ``err_third`` while ``stress`` is: a stressed
    block). Returns the trace."""
    m = Module()
    m.submodules.two = two = TwoStepExperiment(fitness_bits=16, stress=err_third is not None)
    m.submodules.acc = acc = FitnessAccumulator(window=window)
    m.d.comb += [acc.start.eq(two.acc_start), two.acc_valid.eq(acc.valid),
                 two.acc_fitness.eq(acc.fitness), acc.sample.eq(1)]
    trace = []
    sim = Simulator(m)
    sim.add_clock(1e-6)

    async def bench(ctx):
        ctx.set(two.start, 1)
        bits, pos = [], 0
        for cycle in range(6 * window + 10):
            # the accumulator counts from the cycle after its start: bit k in the k-th
            busy = ctx.get(acc.busy) and not ctx.get(two.acc_start)
            ctx.set(acc.err_bit, bits[pos] if busy and pos < len(bits) else 0)
            if busy:
                pos += 1
            if ctx.get(two.acc_start):
                bits, pos = (err_third if ctx.get(two.stress) else
                             err_second if ctx.get(two.small) else err_first), 0
            trace.append({"acc_start": ctx.get(two.acc_start), "small": ctx.get(two.small),
                          "stress": ctx.get(two.stress),
                          "valid": ctx.get(two.valid), "fitness": ctx.get(two.fitness),
                          "acc_busy": ctx.get(acc.busy), "state": ctx.get(two.state)})
            await ctx.tick()
            ctx.set(two.start, 0)

    sim.add_testbench(bench)
    sim.run()
    return trace


def test_with_an_accumulator_the_answer_is_the_two_windows_counts():
    window = 10
    first = [1, 1, 1, 0, 1, 0, 0, 1, 0, 0]           # 5 ones
    second = [0, 1, 0, 1, 0, 1, 0, 1, 1, 1]          # 6 ones
    trace = _two_windows(first, second, window)
    starts = [i for i, t in enumerate(trace) if t["acc_start"]]
    valids = [i for i, t in enumerate(trace) if t["valid"]]
    assert len(starts) == 2 and len(valids) == 1
    assert trace[valids[0]]["fitness"] == 11
    assert not trace[starts[0]]["small"] and trace[starts[1]]["small"]
    # small covers exactly the second experiment: from its start to the answer
    assert [i for i, t in enumerate(trace) if t["small"]] == list(range(starts[1],
                                                                         valids[0] + 1))
    assert trace[valids[0] + 1]["state"] == TwoStepState.IDLE
    assert all(t["fitness"] == 11 for t in trace[valids[0]:])       # held


def test_with_stress_the_answer_is_the_three_windows_counts():
    window = 10
    first = [1, 1, 1, 0, 1, 0, 0, 1, 0, 0]           # 5 ones
    second = [0, 1, 0, 1, 0, 1, 0, 1, 1, 1]          # 6 ones
    third = [1, 1, 1, 1, 1, 1, 1, 0, 0, 0]           # 7 ones
    trace = _two_windows(first, second, window, err_third=third)
    starts = [i for i, t in enumerate(trace) if t["acc_start"]]
    valids = [i for i, t in enumerate(trace) if t["valid"]]
    assert len(starts) == 3 and len(valids) == 1
    assert trace[valids[0]]["fitness"] == 18
    assert [(trace[i]["small"], trace[i]["stress"]) for i in starts] == [(0, 0), (1, 0), (1, 1)]
    # small from the second start to the answer, stress from the third start to the answer
    assert [i for i, t in enumerate(trace) if t["small"]] == list(range(starts[1],
                                                                         valids[0] + 1))
    assert [i for i, t in enumerate(trace) if t["stress"]] == list(range(starts[2],
                                                                          valids[0] + 1))
    assert trace[valids[0] + 1]["state"] == TwoStepState.IDLE
    assert all(t["fitness"] == 18 for t in trace[valids[0]:])       # held


def test_stress_sum_saturates_and_the_next_evaluation_starts_clean():
    model = TwoStepExperimentModel(fitness_bits=4, stress=True)
    model.step(start=1)
    model.step(acc_valid=1, acc_fitness=9)
    model.step()
    assert model.step(acc_valid=1, acc_fitness=5)["valid"] == 0       # 14: the stress round
    model.step()
    out = model.step(acc_valid=1, acc_fitness=3)
    assert out["valid"] == 1 and out["fitness"] == 15 and out["stress"] == 1
    # the next evaluation is three experiments again, from a clean sum
    assert model.step(start=1)["stress"] == 0
    model.step(acc_valid=1, acc_fitness=1)
    model.step()
    model.step(acc_valid=1, acc_fitness=2)
    model.step()
    assert model.step(acc_valid=1, acc_fitness=4) == {
        "acc_start": 0, "small": 1, "stress": 1, "valid": 1, "fitness": 7, "busy": 1}


def test_the_sum_saturates():
    model = TwoStepExperimentModel(fitness_bits=4)
    model.step(start=1)
    model.step(acc_valid=1, acc_fitness=12)
    model.step()
    out = model.step(acc_valid=1, acc_fitness=9)
    assert out["valid"] == 1 and out["fitness"] == 15


@pytest.mark.parametrize("cls", [TwoStepExperiment, TwoStepExperimentModel])
def test_parameter_validation(cls):
    with pytest.raises(ValueError) as info:
        cls(fitness_bits=0)
    assert str(info.value) == f"{cls.__name__} fitness_bits must be an integer in 1..32, not 0"
    with pytest.raises(TypeError) as info:
        cls(fitness_bits="8")
    assert str(info.value) == f"{cls.__name__} fitness_bits must be an integer in 1..32, not '8'"
    with pytest.raises(TypeError) as info:
        cls(stress=1)
    assert str(info.value) == f"{cls.__name__} stress must be a bool, not 1"
