"""TuneConfirmation: the two back-to-back re-measurements before a live tune installs.

The RTL is checked against its cycle model under random stimulus, and the model (and with it
the RTL) against the documented protocol: a ``done`` without improvement passes at once; one
with improvement is held, the start codes and then the result are measured, and the control
box hears ``improved`` only for a strict improvement of two guards that did not time out.
"""

import random

import pytest
from amaranth.sim import Simulator

from hdl.tune_confirmation import ConfirmState, TuneConfirmation, TuneConfirmationModel

# the validation test leaves blocks that were never elaborated
pytestmark = pytest.mark.filterwarnings("ignore::amaranth.hdl.UnusedElaboratable")

INPUTS = ("tuner_busy", "tuner_done", "tuner_improved", "valid", "fitness", "timed_out")
OUTPUTS = ("busy", "done", "improved", "active", "start", "start_fitness", "result_fitness",
           "checked")


def _random_inputs(rng, n):
    """Per cycle: a tuner that is busy for a while, then done (improved or not), and the live
    experiment answering a few cycles after each start, now and then timed out."""
    seq, busy_left, answer_in = [], 0, None
    for _ in range(n):
        cyc = {"tuner_busy": 0, "tuner_done": 0, "tuner_improved": 0, "valid": 0,
               "fitness": rng.randrange(64), "timed_out": int(rng.random() < 0.2),
               "tuner_codes": tuple(rng.randrange(16) for _ in range(3)),
               "init_codes": (3, 4, 5)}
        if busy_left > 0:
            busy_left -= 1
            cyc["tuner_busy"] = 1
            if busy_left == 0:
                cyc["tuner_done"] = 1
                cyc["tuner_improved"] = int(rng.random() < 0.7)
        elif rng.random() < 0.1:
            busy_left = rng.randrange(1, 6)
        cyc["valid"] = int(rng.random() < 0.3)
        seq.append(cyc)
    return seq


def _simulate(seq):
    dut = TuneConfirmation(gain_bits=4, fitness_bits=6)
    got = []

    async def bench(ctx):
        for cyc in seq:
            for name in INPUTS:
                ctx.set(getattr(dut, name), cyc[name])
            for k, name in enumerate(("kp", "ki", "kd")):
                ctx.set(getattr(dut, f"tuner_{name}"), cyc["tuner_codes"][k])
                ctx.set(getattr(dut, f"init_{name}"), cyc["init_codes"][k])
            row = {name: ctx.get(getattr(dut, name)) for name in OUTPUTS}
            row["codes_out"] = tuple(ctx.get(getattr(dut, k)) for k in ("kp", "ki", "kd"))
            row["codes"] = tuple(ctx.get(getattr(dut, f"codes_{k}")) for k in ("kp", "ki", "kd"))
            got.append(row)
            await ctx.tick()

    sim = Simulator(dut)
    sim.add_clock(1e-6)
    sim.add_testbench(bench)
    sim.run()
    return got


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_rtl_equals_the_model_under_random_stimulus(seed):
    seq = _random_inputs(random.Random(seed), 600)
    model = TuneConfirmationModel(gain_bits=4, fitness_bits=6)
    want = [model.step(**cyc) for cyc in seq]
    got = _simulate(seq)
    assert sum(w["done"] for w in want) > 10 and sum(w["improved"] for w in want) > 2
    for k, (g, w) in enumerate(zip(got, want)):
        assert g == {key: w[key] for key in g}, k


def _check(start, result, start_to=0, result_to=0):
    """Drive one held ``done`` through the model; return (outputs per cycle, the last, model)."""
    m = TuneConfirmationModel(gain_bits=4, fitness_bits=8)
    trace = [m.step(tuner_busy=1, tuner_done=1, tuner_improved=1, tuner_codes=(9, 8, 7),
                    init_codes=(1, 2, 3))]
    answers = iter([(start, start_to), (result, result_to)])
    for _ in range(40):
        out = m.step(init_codes=(1, 2, 3))
        trace.append(out)
        if out["done"]:
            break
        if out["start"]:
            fit, to = next(answers)
            # the experiment answers three cycles after its start
            for _ in range(2):
                trace.append(m.step(init_codes=(1, 2, 3)))
            trace.append(m.step(init_codes=(1, 2, 3), valid=1, fitness=fit, timed_out=to))
    return trace, trace[-1], m


@pytest.mark.parametrize("start, result, start_to, result_to, install", [
    (20, 12, 0, 0, 1),        # strictly better: installed
    (12, 12, 0, 0, 0),        # a tie keeps the start codes
    (12, 20, 0, 0, 0),        # worse on re-measurement: kept
    (20, 12, 1, 0, 0),        # the start's guard timed out: no like-for-like pair
    (20, 12, 0, 1, 0),        # the result's guard timed out
])
def test_installs_only_a_strict_valid_improvement(start, result, start_to, result_to, install):
    trace, last, m = _check(start, result, start_to, result_to)
    assert last["done"] == 1 and last["improved"] == install
    after = m.step()                          # held until the next done, as the tuner's flag
    assert not after["busy"] and after["improved"] == install and after["checked"] == 1
    assert last["codes_out"] == (9, 8, 7)
    # busy throughout, and the control box hears nothing before the end
    assert all(t["busy"] for t in trace) and sum(t["done"] for t in trace) == 1
    starts = [k for k, t in enumerate(trace) if t["start"]]
    assert len(starts) == 2
    # the start codes first, then the result, each shown while its experiment runs
    assert trace[starts[0]]["codes"] == (1, 2, 3) and trace[starts[1]]["codes"] == (9, 8, 7)
    assert all(t["active"] for t in trace[:-1]) and not last["active"]
    assert (last["start_fitness"], last["result_fitness"]) == (start, result)


def test_done_without_improvement_passes_through_at_once():
    m = TuneConfirmationModel()
    out = m.step(tuner_busy=1, tuner_done=1, tuner_improved=0, tuner_codes=(4, 4, 4))
    assert out["done"] and not out["improved"] and not out["active"]
    assert out["codes_out"] == (4, 4, 4) and m.state is ConfirmState.IDLE
    assert m.step()["busy"] == 0


@pytest.mark.parametrize("cls", [TuneConfirmation, TuneConfirmationModel])
def test_parameter_validation(cls):
    with pytest.raises(ValueError, match=rf"^{cls.__name__} gain_bits must be an integer in "
                                         r"1\.\.16, not 0$"):
        cls(gain_bits=0)
    with pytest.raises(ValueError, match=rf"^{cls.__name__} fitness_bits must be an integer in "
                                         r"1\.\.32, not 33$"):
        cls(fitness_bits=33)
