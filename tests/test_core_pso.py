# amaranth: UnusedElaboratable=no
"""SwarmPidCore with its on-chip PSO tuner: the whole 2-tier path against the tuner's model."""

import pytest
from amaranth.sim import Simulator

from hdl.control_box import BlockState
from hdl.core import SwarmPidCore
from hdl.landscapes import Bowl, Deceptive
from hdl.pso_tuner import PsoTunerModel

PSO = dict(particles=4, iterations=3, seed=11)


def _tune_once(fitness_fn, *, fitness_mode, window=6, latency=3, init=(2, 3, 4), pso=PSO,
               late_weights=False, ones_last=False, small_fn=None, stress_fn=None):
    """Disturb channel 1 until the tuner has finished; answer every evaluation with
    ``fitness_fn(codes)`` (accumulator: that many error bits, at the window's start, or at its
    end with ``ones_last``; with ``small_fn`` a two-step core, whose small-step experiments get
    ``small_fn(codes)`` bits; with ``stress_fn`` too a stressed core, whose stressed
    experiments get ``stress_fn(codes)``). Return (candidates requested, final store of channel
    1, trace).

    The plain core (``input_sync=0, switch_regs=False``): the bits are played from the cycle
    of ``eval_start``, as the plain accumulator samples them (the chip's delayed strobes are
    tested beside the plain core in tests/test_core_input_sync.py / test_core_switch_regs.py,
    and through the bridge)."""
    core = SwarmPidCore(channels=3, pid_blocks=1, t_o=5, settle=2, max_retunes=1, pso=pso,
                        initial_gains=[(0, 0, 0), init, (0, 0, 0)], fitness=fitness_mode,
                        window=window, late_weights=late_weights, two_step=small_fn is not None,
                        stress_step=stress_fn is not None, input_sync=0, switch_regs=False)
    seen = {"requests": [], "on_switches": [], "done_cycle": None, "states": []}

    async def bench(ctx):
        ctx.set(core.out_of_band, 0b010)
        pending = None   # cycles until the fitness answer (external), or the window's bits
        bits = []
        was_busy = False
        for cycle in range(4000):
            if ctx.get(core.eval_start):
                codes = (ctx.get(core.cand_kp), ctx.get(core.cand_ki), ctx.get(core.cand_kd))
                small = small_fn is not None and ctx.get(core.small_step)
                stress = stress_fn is not None and ctx.get(core.stress_step)
                if stress:
                    seen.setdefault("stress_requests", []).append(codes)
                elif small:
                    seen.setdefault("small_requests", []).append(codes)
                else:
                    seen["requests"].append(codes)
                value = int((stress_fn if stress else small_fn if small else fitness_fn)(codes))
                if fitness_mode == "external":
                    pending = (latency, value)
                else:
                    # a pulse stream whose count over the window is `value` (<= window)
                    bits = [1] * value + [0] * (window - value)
                    if ones_last:
                        bits.reverse()
            if ctx.get(core.tuning):
                seen["on_switches"].append((ctx.get(core.kp[0]), ctx.get(core.ki[0]),
                                            ctx.get(core.kd[0])) ==
                                           (ctx.get(core.cand_kp), ctx.get(core.cand_ki),
                                            ctx.get(core.cand_kd)))
            if fitness_mode == "external":
                ctx.set(core.fitness_valid, 0)
                if pending is not None:
                    left, value = pending
                    if left == 0:
                        ctx.set(core.fitness_valid, 1)
                        ctx.set(core.fitness, value)
                        pending = None
                    else:
                        pending = (left - 1, value)
            else:
                # the accumulator samples on ticks (every cycle here); feed the next bit
                ctx.set(core.err_bit, bits.pop(0) if bits and not ctx.get(core.eval_start)
                        else 0)
            busy = ctx.get(core.tuner_busy)
            if was_busy and not busy:
                seen["done_cycle"] = cycle
                ctx.set(core.out_of_band, 0)   # the disturbance has been dealt with
            was_busy = busy
            seen["states"].append(ctx.get(core.state[0]))
            await ctx.tick()
        seen["store"] = (ctx.get(core.store_kp[1]), ctx.get(core.store_ki[1]),
                         ctx.get(core.store_kd[1]))
        seen["select"] = ctx.get(core.select[0])
        seen["evals_actual"] = ctx.get(core.evals_actual)
        seen["best_fitness"] = ctx.get(core.best_fitness)

    sim = Simulator(core)
    sim.add_clock(1e-6)
    sim.add_testbench(bench)
    sim.run()
    return seen


@pytest.mark.parametrize("landscape", [Bowl(4, center=(9, 5, 12)), Deceptive(4)],
                         ids=["bowl", "deceptive"])
def test_core_tunes_with_the_same_candidates_as_the_tuner_model(landscape):
    seen = _tune_once(landscape, fitness_mode="external")
    model = PsoTunerModel(gain_bits=4, channels=3, **PSO)
    want = model.run(landscape, (2, 3, 4))
    assert seen["done_cycle"] is not None, "the tuner never finished"
    assert seen["requests"] == list(want.requests)
    assert seen["evals_actual"] == want.evals_actual
    # online evaluation: while tuning, the block's switches show the candidate codes
    assert seen["on_switches"] and all(seen["on_switches"])
    # the result beat the channel's codes, so it was installed in the channel's store
    assert want.improved
    assert seen["store"] == want.codes
    assert BlockState.TUNING in seen["states"]
    assert seen["select"] == 0   # released once the disturbance cleared


def test_fitness_accumulator_path_counts_the_sensor_bits():
    window = 6

    def fitness(codes):
        # a bowl folded into what a window of 6 ticks can count
        return min(window, abs(codes[0] - 9) + abs(codes[1] - 5) // 3 + abs(codes[2] - 12) // 4)

    seen = _tune_once(fitness, fitness_mode="accumulator", window=window)
    want = PsoTunerModel(gain_bits=4, channels=3, **PSO).run(fitness, (2, 3, 4))
    assert seen["requests"] == list(want.requests)
    assert seen["store"] == (want.codes if want.improved else (2, 3, 4))


def test_late_weights_reach_the_tuner():
    """With ``late_weights`` the core's accumulator weighs the window's tail: the tuner sees
    the weighted counts (independent reference: weights 1, 2, 4 by quarter)."""
    window = 8
    weights = [1, 1, 1, 1, 2, 2, 4, 4]

    def ones(codes):
        return min(window, abs(codes[0] - 9) + abs(codes[1] - 5) // 3 + abs(codes[2] - 12) // 4)

    def weighted(codes):
        n = ones(codes)
        return sum(weights[window - n:]) if n else 0      # the n ones sit at the window's end

    seen = _tune_once(ones, fitness_mode="accumulator", window=window, late_weights=True,
                      ones_last=True)
    want = PsoTunerModel(gain_bits=4, channels=3, **PSO).run(weighted, (2, 3, 4))
    plain = PsoTunerModel(gain_bits=4, channels=3, **PSO).run(ones, (2, 3, 4))
    assert seen["requests"] == list(want.requests)
    # a monotone re-weighting of this landscape keeps the search; the answers differ
    assert seen["best_fitness"] == want.fitness != plain.fitness


def test_two_step_core_answers_with_both_experiments():
    """``two_step``: every evaluation is the large and then the small experiment with the same
    codes; the tuner sees the sum (reference: the tuner model on the summed landscape)."""
    window = 6

    def large(codes):
        return min(window, abs(codes[0] - 9) + abs(codes[2] - 12) // 4)

    def small(codes):
        return min(window, abs(codes[1] - 5) // 2 + (codes[0] > 11))

    seen = _tune_once(large, fitness_mode="accumulator", window=window, small_fn=small)
    want = PsoTunerModel(gain_bits=4, channels=3, **PSO).run(
        lambda c: large(c) + small(c), (2, 3, 4))
    assert seen["requests"] == list(want.requests) == seen["small_requests"]
    assert seen["best_fitness"] == want.fitness
    assert seen["store"] == (want.codes if want.improved else (2, 3, 4))


def test_stressed_core_answers_with_all_three_experiments():
    """``stress_step``: every evaluation is the large, the small and the stressed small
    experiment with the same codes, in that order; the tuner sees the sum (reference: the tuner
    model on the summed landscape)."""
    window = 6

    def large(codes):
        return min(window, abs(codes[0] - 9) + abs(codes[2] - 12) // 4)

    def small(codes):
        return min(window, abs(codes[1] - 5) // 2 + (codes[0] > 11))

    def stressed(codes):
        return min(window, abs(codes[0] - 6) // 2)

    seen = _tune_once(large, fitness_mode="accumulator", window=window, small_fn=small,
                      stress_fn=stressed)
    want = PsoTunerModel(gain_bits=4, channels=3, **PSO).run(
        lambda c: large(c) + small(c) + stressed(c), (2, 3, 4))
    two = PsoTunerModel(gain_bits=4, channels=3, **PSO).run(
        lambda c: large(c) + small(c), (2, 3, 4))
    assert seen["requests"] == list(want.requests) == seen["small_requests"] \
        == seen["stress_requests"]
    assert list(want.requests) != list(two.requests)     # the third term changes the search
    assert seen["best_fitness"] == want.fitness
    assert seen["store"] == (want.codes if want.improved else (2, 3, 4))


def test_stress_step_needs_two_step():
    with pytest.raises(ValueError) as info:
        SwarmPidCore(stress_step=True)
    assert str(info.value) == ("SwarmPidCore stress_step needs two_step (the stress experiment "
                               "is the small step at the stressed gain)")
    with pytest.raises(TypeError) as info:
        SwarmPidCore(two_step=True, stress_step=1)
    assert str(info.value) == "SwarmPidCore stress_step must be a bool, not 1"


def test_do_no_harm_keeps_codes_that_are_already_best():
    # the channel's codes are the bowl's minimum: nothing strictly better exists
    bowl = Bowl(4, center=(2, 3, 4))
    seen = _tune_once(bowl, fitness_mode="external")
    assert seen["requests"][0] == (2, 3, 4)  # the baseline is measured first
    assert seen["store"] == (2, 3, 4)


def test_core_tunes_with_the_local_phase_like_the_tuner_model():
    # The tuner with its local phase (issue 13) inside the core: the same requests as the
    # model, the local phase ran (one more iteration row), and its improvement was installed.
    pso = dict(particles=3, iterations=2, seed=5, memo_bits=7, eval_budget=40, local_dirs=18,
               local_steps=2, local_ties=True, swarm_budget=5)
    bowl = Bowl(4, center=(9, 5, 12))
    seen = _tune_once(bowl, fitness_mode="external", pso=pso)
    want = PsoTunerModel(gain_bits=4, channels=3, **pso).run(bowl, (2, 3, 4))
    assert seen["done_cycle"] is not None, "the tuner never finished"
    assert len(want.history) == want.iterations_run == 3 and len(want.history[-1]) > 0
    assert seen["requests"] == list(want.requests)
    assert seen["evals_actual"] == want.evals_actual
    assert want.improved and seen["store"] == want.codes == (9, 5, 12)
