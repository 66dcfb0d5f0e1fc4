# amaranth: UnusedElaboratable=no
"""SwarmPidCore with ``live_experiment``: the test step and settle guard around every online
plant experiment (hdl/live_experiment.py), wired between the PSO tuner and the accumulator.

A synthetic plant answers the core: when ``test_offset`` rises on the tuned channel its
comparator goes out of band for a number of ticks (a step response through the band), then
quiet; at ``measure_start`` the testbench plays a sensor bit stream whose count is the
candidate's fitness. The tests check what is on the switches in each phase, where and when the
test offset is, the guard lengths against the documented rule, that the tuner's result is
``PsoTunerModel``'s on the same fitness (the live experiment only adds latency), the sticky
``comparator_stuck`` flag, and that the dip confuses neither the control box nor the
allocator.
"""

import random

import pytest
from amaranth.hdl import Shape
from amaranth.sim import Simulator

from hdl.control_box import BlockState
from hdl.core import SwarmPidCore
from hdl.landscapes import Bowl
from hdl.live_experiment import Phase
from hdl.pso_tuner import PsoTunerModel
from hdl.verilog import to_verilog

PSO = dict(particles=4, iterations=3, seed=11)
WINDOW = 6
LIVE = dict(guard_ticks=3, guard_timeout=40, trip_ticks=5)
INIT = (2, 3, 4)
CHANNEL = 1

# the validation tests leave cores whose blocks were never elaborated
pytestmark = pytest.mark.filterwarnings("ignore::amaranth.hdl.UnusedElaboratable")


def _fitness(codes):
    """A bowl folded into what a window of WINDOW ticks can count."""
    return min(WINDOW, abs(codes[0] - 9) + abs(codes[1] - 5) // 3 + abs(codes[2] - 12) // 4)


def _run(comparator, *, live=LIVE, pid_blocks=1, cycles=6000, fitness=_fitness, seed=0,
         confirm_fitness=None, small_fitness=None):
    """Disturb channel CHANNEL until the tune is over; answer the test steps with
    ``comparator(experiment, tick_of_guard, rng) -> out_of_band`` and each window with a bit
    stream counting ``fitness(codes)`` of the codes on the switches when it opens (a
    confirmation's windows: ``confirm_fitness(codes)``, default ``fitness``; with
    ``small_fitness`` the core runs ``two_step`` and a small step's window counts
    ``small_fitness(codes)``). Returns a per-cycle trace and the requests.

    The plain core (``input_sync=0, switch_regs=False``): the synthetic plant answers the
    switch outputs in the cycle they change and the guards' lengths are checked tick for tick
    against the plain logic's rule. The chip's options run the live experiment through the
    bridge (``tests/test_scenarios.py``, ``tests/test_bridge_live.py``) and are in the Verilog
    below."""
    core = SwarmPidCore(channels=3, pid_blocks=pid_blocks, t_o=5, settle=2, max_retunes=1,
                        pso=PSO, initial_gains=[(0, 0, 0), INIT, (0, 0, 0)], window=WINDOW,
                        live_experiment=live, two_step=small_fitness is not None,
                        input_sync=0, switch_regs=False)
    trace, requests = [], []
    rng = random.Random(seed)

    async def bench(ctx):
        disturbed = True
        bits = []
        experiment, guard_tick, was_busy = -1, 0, False
        for cycle in range(cycles):
            if ctx.get(core.eval_start):
                codes = (ctx.get(core.cand_kp), ctx.get(core.cand_ki), ctx.get(core.cand_kd))
                requests.append(codes)
                experiment += 1
                guard_tick = 0
            offset = ctx.get(core.test_offset)
            phase = ctx.get(core.experiment_phase)
            # the synthetic plant: the tuned channel's comparator answers the test step
            oob = 0
            if offset >> CHANNEL & 1:
                oob = int(comparator(experiment, guard_tick, rng))
                guard_tick += 1
            elif disturbed and phase is Phase.IDLE and not ctx.get(core.tuner_busy):
                oob = 1                                  # the disturbance before the tune
            ctx.set(core.out_of_band, oob << CHANNEL)
            if ctx.get(core.measure_start):
                # the window's first counted sample is the next tick
                shown = (ctx.get(core.kp[0]), ctx.get(core.ki[0]), ctx.get(core.kd[0]))
                confirming = "confirm_active" in core.signature.members and \
                    ctx.get(core.confirm_active)
                value = (confirm_fitness or fitness)(shown) if confirming else fitness(shown)
                if small_fitness is not None and ctx.get(core.small_step):
                    value = small_fitness(shown)
                bits = [1] * value + [0] * (WINDOW - value)
                ctx.set(core.err_bit, 0)
            else:
                ctx.set(core.err_bit, bits.pop(0) if bits else 0)
            row = {name: ctx.get(getattr(core, name)) for name in (
                "eval_start", "measure_start", "test_offset", "experiment_phase",
                "guard_timed_out", "comparator_stuck", "tuner_busy", "faulted", "busy",
                "improved")}
            if "confirm_active" in core.signature.members:
                row.update({name: ctx.get(getattr(core, name)) for name in (
                    "confirm_active", "confirm_start_fitness", "confirm_result_fitness")})
            if small_fitness is not None:
                row["small_step"] = ctx.get(core.small_step)
            row.update(cycle=cycle, oob=oob, state=[ctx.get(core.state[j])
                                                    for j in range(pid_blocks)],
                       select=[ctx.get(core.select[j]) for j in range(pid_blocks)],
                       tuning=ctx.get(core.tuning),
                       switches=[(ctx.get(core.kp[j]), ctx.get(core.ki[j]),
                                  ctx.get(core.kd[j])) for j in range(pid_blocks)],
                       cand=(ctx.get(core.cand_kp), ctx.get(core.cand_ki),
                             ctx.get(core.cand_kd)),
                       store=(ctx.get(core.store_kp[CHANNEL]), ctx.get(core.store_ki[CHANNEL]),
                              ctx.get(core.store_kd[CHANNEL])),
                       result=(ctx.get(core.result_kp), ctx.get(core.result_ki),
                               ctx.get(core.result_kd)),
                       best=ctx.get(core.best_fitness), init=ctx.get(core.init_fitness))
            trace.append(row)
            busy = row["tuner_busy"]
            if was_busy and not busy:
                disturbed = False
            was_busy = busy
            await ctx.tick()

    sim = Simulator(core)
    sim.add_clock(1e-6)
    sim.add_testbench(bench)
    sim.run()
    return trace, requests


def _healthy(trip_for):
    """A comparator that is out of band for ``trip_for(experiment)`` ticks of the step."""
    return lambda exp, k, rng: k < trip_for(exp)


def _guards(trace):
    """``[(first GUARD cycle, ticks, timed_out)]`` per experiment (one tick per cycle)."""
    out, start = [], None
    for r in trace:
        if r["experiment_phase"] is Phase.GUARD and start is None:
            start = r["cycle"]
        elif r["experiment_phase"] is not Phase.GUARD and start is not None:
            out.append((start, r["cycle"] - start, r["guard_timed_out"]))
            start = None
    return out


def test_guard_shows_the_incumbent_and_measure_the_candidate_with_the_offset_in_guard():
    trip_for = [1, 4, 2, 7, 3]
    trace, requests = _run(_healthy(lambda e: trip_for[e % 5]))
    tuning = [r for r in trace if r["tuning"]]
    assert tuning and requests
    for r in trace:
        phase = r["experiment_phase"]
        # the offset: exactly in GUARD, on the tuned channel only
        assert r["test_offset"] == (1 << CHANNEL if phase is Phase.GUARD else 0)
        if r["tuning"] and phase is Phase.MEASURE:
            assert r["switches"][0] == r["cand"]
        elif r["tuning"]:
            assert r["switches"][0] == INIT          # GUARD, and between experiments
        # the window opens in the first MEASURE cycle
        assert r["measure_start"] == (phase is Phase.MEASURE
                                      and trace[r["cycle"] - 1]["experiment_phase"]
                                      is Phase.GUARD)
    starts = [r["cycle"] for r in trace if r["eval_start"]]
    measures = [r["cycle"] for r in trace if r["measure_start"]]
    guards = _guards(trace)
    assert len(starts) == len(measures) == len(guards) == len(requests)
    for k, (s, (g0, ticks, timed_out)) in enumerate(zip(starts, guards)):
        assert g0 == s + 1 and measures[k] == g0 + ticks
        # tripped for trip_for ticks, then guard_ticks quiet ones: settled, not timed out
        assert ticks == trip_for[k % 5] + LIVE["guard_ticks"] and not timed_out
        # the candidate's codes are on the switches in the cycle the window opens
        assert trace[measures[k]]["switches"][0] == requests[k]


def test_tune_result_equals_the_tuner_model_on_the_same_fitness():
    rng_trip = random.Random(3)
    trips = [rng_trip.randint(1, 12) for _ in range(200)]
    trace, requests = _run(_healthy(lambda e: trips[e]))
    want = PsoTunerModel(gain_bits=4, channels=3, **PSO).run(_fitness, INIT)
    assert requests == list(want.requests)
    end = next(r for r in trace[1:] if not r["tuner_busy"] and trace[r["cycle"] - 1]["tuner_busy"])
    assert end["result"] == want.codes and end["best"] == want.fitness
    assert end["init"] == want.init_fitness
    assert trace[-1]["store"] == (want.codes if want.improved else INIT)


def test_live_experiment_only_adds_latency_on_a_second_landscape():
    bowl = Bowl(4, center=(9, 5, 12))

    def fitness(codes):
        return min(WINDOW, int(bowl(codes)) // 2000)

    trace, requests = _run(_healthy(lambda e: 2), fitness=fitness)
    want = PsoTunerModel(gain_bits=4, channels=3, **PSO).run(fitness, INIT)
    assert requests == list(want.requests)
    assert trace[-1]["store"] == (want.codes if want.improved else INIT)


def _expected_guards(requests, timed_out):
    """The guard codes ``guard_codes="best"`` documents, per experiment: the stored codes for
    the first; then the best valid answer so far among codes with Ki > 0 (ties keep the
    older), or, after a time-out emptied it, the candidate itself."""
    out, best = [], None
    for k, codes in enumerate(requests):
        out.append(INIT if k == 0 else best[1] if best else codes)
        fit = _fitness(codes)
        if timed_out[k]:
            best = None
        elif codes[1] > 0 and (best is None or fit < best[0]):
            best = (fit, codes)
    return out


def test_best_guard_register_holds_the_best_integrating_codes_and_drops_on_a_time_out():
    # experiments 4 and 9 never settle (comparator high: time-out), the others trip briefly
    trace, requests = _run(lambda e, k, rng: e in (4, 9) or k < 2,
                           live=dict(LIVE, guard_codes="best"), cycles=8000)
    guards = _guards(trace)
    assert len(guards) == len(requests) > 10
    timed_out = [bool(t) for _, _, t in guards]
    assert [k for k, t in enumerate(timed_out) if t] == [4, 9]
    want = _expected_guards(requests, timed_out)
    assert len(set(want)) > 3                 # the register really moves in this run
    for k, (g0, ticks, _) in enumerate(guards):
        seen = {tuple(r["switches"][0]) for r in trace[g0:g0 + ticks]}
        assert seen == {want[k]}, k
        assert trace[g0 + ticks]["switches"][0] == requests[k]   # MEASURE: the candidate
    # between experiments and after the tune: the stored codes, as with "incumbent"
    for r in trace:
        if r["tuning"] and r["experiment_phase"] is Phase.IDLE:
            assert r["switches"][0] == r["store"]
    # the guard only changes what holds the loop: the same requests and result
    want_tune = PsoTunerModel(gain_bits=4, channels=3, **PSO).run(_fitness, INIT)
    assert requests == list(want_tune.requests)


@pytest.mark.parametrize("confirm_fitness, install", [
    (None, True),                                  # re-measured as before: confirmed
    (lambda codes: 0 if codes == INIT else WINDOW, False),   # the start re-measures best
])
def test_confirmation_remeasures_start_and_result_before_installing(confirm_fitness, install):
    live = dict(LIVE, guard_codes="best", confirm=True)
    trace, requests = _run(lambda e, k, rng: k < 2, live=live, confirm_fitness=confirm_fitness)
    want = PsoTunerModel(gain_bits=4, channels=3, **PSO).run(_fitness, INIT)
    assert want.improved and requests == list(want.requests)
    guards = _guards(trace)
    # the tune's experiments, then two more: the start codes, then the result
    assert len(guards) == len(requests) + 2
    measured = [tuple(trace[g0 + t]["switches"][0]) for g0, t, _ in guards]
    assert measured[:-2] == requests and measured[-2:] == [INIT, want.codes]
    confirming = [r for r in trace if r["confirm_active"]]
    assert confirming and all(r["tuner_busy"] and r["tuning"] for r in confirming)
    end = next(r for r in trace[1:] if not r["tuner_busy"] and trace[r["cycle"] - 1]["tuner_busy"])
    last = trace[end["cycle"] - 1]
    f = confirm_fitness or _fitness
    assert (last["confirm_start_fitness"], last["confirm_result_fitness"]) == (
        f(INIT), f(want.codes))
    assert bool(last["improved"]) is install
    assert trace[-1]["store"] == (want.codes if install else INIT)
    # the guard register holds the confirmation's guards, and the tuner heard no answer
    assert end["result"] == want.codes and end["best"] == want.fitness


def _small(codes):
    """The small step's count: a second bowl, so the sum's optimum is not the large step's."""
    return min(WINDOW, abs(codes[0] - 4) // 2 + abs(codes[2] - 6) // 2)


def test_two_step_runs_each_evaluation_as_two_guarded_test_steps_answered_with_the_sum():
    trips = [1, 3, 2, 5]
    trace, requests = _run(_healthy(lambda e: trips[e % 4]), small_fitness=_small,
                           live=dict(LIVE, guard_codes="best"), cycles=9000)

    def total(c):
        return min(_fitness(c) + _small(c), 0xFFFF)

    want = PsoTunerModel(gain_bits=4, channels=3, **PSO).run(total, INIT)
    # eval_start once per experiment: every candidate twice in a row, as the tuner asked
    assert requests[0::2] == list(want.requests) == requests[1::2]
    end = next(r for r in trace[1:] if not r["tuner_busy"] and trace[r["cycle"] - 1]["tuner_busy"])
    assert end["result"] == want.codes and end["best"] == want.fitness
    assert want.codes != PsoTunerModel(gain_bits=4, channels=3, **PSO).run(_fitness, INIT).codes
    guards = _guards(trace)
    assert len(guards) == len(requests)
    for k, (g0, ticks, timed_out) in enumerate(guards):
        # each experiment is a settled guard of its own trip, the second one the small step
        assert ticks == trips[k % 4] + LIVE["guard_ticks"] and not timed_out
        part = trace[g0:g0 + ticks + 1]
        assert {r["small_step"] for r in part} == {k % 2}
        # both experiments of an evaluation are guarded by the same codes
        if k % 2:
            prev0, prev_t, _ = guards[k - 1]
            assert trace[g0]["switches"] == trace[prev0]["switches"]
    # the guard register follows the best sum, not either part: the documented rule on
    # the evaluations' answers
    evals = requests[0::2]
    exp = []
    best = None
    for k, codes in enumerate(evals):
        exp.append(INIT if k == 0 else best[1] if best else codes)
        f = total(codes)
        if codes[1] > 0 and (best is None or f < best[0]):
            best = (f, codes)
    assert [tuple(trace[g0]["switches"][0]) for g0, _, _ in guards[0::2]] == exp
    assert trace[-1]["store"] == (want.codes if want.improved else INIT)


@pytest.mark.parametrize("confirm", [False, True])
def test_small_guard_shift_lengthens_the_small_steps_guards_only(confirm):
    # small_guard_shift 1: the small step's guard waits 2 x guard_ticks quiet ticks; the
    # confirmation's guards are its own (4 x), the small ones among them
    trips = [1, 3, 2, 5]
    live = dict(LIVE, guard_codes="best", small_guard_shift=1, confirm=confirm)
    trace, requests = _run(_healthy(lambda e: trips[e % 4]), small_fitness=_small, live=live,
                           cycles=12000)
    want = PsoTunerModel(gain_bits=4, channels=3, **PSO).run(
        lambda c: min(_fitness(c) + _small(c), 0xFFFF), INIT)
    assert want.improved
    guards = _guards(trace)
    n_tune = 2 * len(want.requests)
    assert requests[:n_tune:2] == list(want.requests)
    assert len(guards) == n_tune + (4 if confirm else 0)
    for k, (g0, ticks, timed_out) in enumerate(guards):
        scale = 4 if k >= n_tune else 2 if k % 2 else 1
        assert {r["small_step"] for r in trace[g0:g0 + ticks + 1]} == {k % 2}
        assert (ticks, timed_out) == (trips[k % 4] + LIVE["guard_ticks"] * scale, 0), k
    core = SwarmPidCore(live_experiment=live, two_step=True)
    assert core.live_experiment["small_guard_shift"] == 1


@pytest.mark.parametrize("shifts,confirm", [((0, 1, 0), False), ((0, 2, 0), True),
                                            ((1, 0, 2), True)])
def test_channel_guard_shifts_lengthen_the_tuned_channels_guards(shifts, confirm):
    # the tuned channel's (CHANNEL's) shift scales every one of its guards, the
    # confirmation's on top of their own 4 x; another channel's shift changes nothing; the
    # tune is the tuner model's (only latency added)
    trips = [1, 3, 2, 5, 4]
    live = dict(LIVE, confirm=confirm, channel_guard_shifts=shifts)
    trace, requests = _run(_healthy(lambda e: trips[e % 5]), live=live, cycles=16000)
    want = PsoTunerModel(gain_bits=4, channels=3, **PSO).run(_fitness, INIT)
    assert requests[:len(want.requests)] == list(want.requests)
    guards = _guards(trace)
    n_tune = len(want.requests)
    assert len(guards) == n_tune + (2 if confirm and want.improved else 0)
    scale = 1 << shifts[CHANNEL]
    for k, (g0, ticks, timed_out) in enumerate(guards[:n_tune]):
        assert (ticks, timed_out) == (trips[k % 5] + LIVE["guard_ticks"] * scale, 0), k
    # the confirmation's steps start no tuner experiment (the synthetic comparator's trip
    # count is not reset for them): their quiet run alone is checked
    for g0, ticks, timed_out in guards[n_tune:]:
        assert 0 <= ticks - LIVE["guard_ticks"] * 4 * scale <= max(trips) and not timed_out
    assert trace[-1]["store"] == (want.codes if want.improved else INIT)
    core = SwarmPidCore(live_experiment=live)
    assert core.live_experiment["channel_guard_shifts"] == shifts


def test_channel_guard_shift_times_out_later_on_its_channel_only():
    # a comparator that never settles: the tuned channel's guards time out at
    # guard_timeout << shift
    trace, _ = _run(lambda e, k, rng: True, live=dict(LIVE, channel_guard_shifts=(0, 2, 0)),
                    cycles=3000)
    guards = _guards(trace)
    assert guards and all((t, out) == (LIVE["guard_timeout"] << 2, 1) for _, t, out in guards)


def test_two_step_time_out_in_either_experiment_answers_the_worst():
    # evaluation 1: its first experiment never settles; evaluation 3: its second one
    bad = {2, 7}
    trace, requests = _run(lambda e, k, rng: e in bad or k < 2, small_fitness=_small,
                           live=dict(LIVE, invalidate_timeouts=True), cycles=12000)
    assert [k for k, (_, _, t) in enumerate(_guards(trace)) if t] == sorted(bad)
    evals = requests[0::2]
    answer = {}
    for k, codes in enumerate(evals):
        answer.setdefault(codes, 0xFFFF if k in (1, 3) else min(_fitness(codes) + _small(codes),
                                                                0xFFFF))
    model = PsoTunerModel(gain_bits=4, channels=3, **PSO)
    assert evals == list(model.run(lambda c: answer[c] if c in answer else
                                   _fitness(c) + _small(c), INIT).requests)


def test_two_step_confirmation_remeasures_both_steps():
    live = dict(LIVE, guard_codes="best", confirm=True)
    trace, requests = _run(lambda e, k, rng: k < 2, live=live, small_fitness=_small,
                           cycles=9000)

    def total(c):
        return _fitness(c) + _small(c)

    want = PsoTunerModel(gain_bits=4, channels=3, **PSO).run(total, INIT)
    assert want.improved
    # the tune's experiments, then the start codes' two and the result's two
    measured = [tuple(trace[g0 + t]["switches"][0]) for g0, t, _ in _guards(trace)]
    assert len(measured) == len(requests) == 2 * len(want.requests) + 4
    assert measured[:-4][0::2] == list(want.requests) == measured[:-4][1::2]
    assert measured[-4:] == [INIT, INIT, want.codes, want.codes]
    end = next(r for r in trace[1:] if not r["tuner_busy"] and trace[r["cycle"] - 1]["tuner_busy"])
    last = trace[end["cycle"] - 1]
    assert (last["confirm_start_fitness"], last["confirm_result_fitness"]) == (
        total(INIT), total(want.codes))
    assert last["improved"] and trace[-1]["store"] == want.codes


def test_stuck_comparator_is_flagged_per_channel_until_a_later_step_trips_it():
    # experiments 0..2: the comparator never trips (stuck low) -> stuck verdict, guard of
    # max(guard_ticks, trip_ticks) ticks; from experiment 3 on it trips again -> cleared
    trace, requests = _run(lambda e, k, rng: e >= 3 and k < 2)
    guards = _guards(trace)
    trip, g = LIVE["trip_ticks"], LIVE["guard_ticks"]
    assert [t for _, t, _ in guards[:3]] == [max(g, trip)] * 3
    assert all(t == 2 + g for _, t, _ in guards[3:])
    first_guard = guards[0][0]
    flags = [(r["cycle"], r["comparator_stuck"]) for r in trace]
    assert all(f == 0 for c, f in flags if c < first_guard + trip)
    set_at = next(c for c, f in flags if f)
    assert set_at == first_guard + trip + 1      # the verdict at the trip_ticks-th tick
    assert {f for c, f in flags if set_at <= c < guards[3][0]} == {1 << CHANNEL}
    # cleared by the first trip of experiment 3 (its first guard tick), then stays clear
    cleared = next(c for c, f in flags if c > set_at and f == 0)
    assert cleared == guards[3][0] + 1
    assert all(f == 0 for c, f in flags if c >= cleared)


def test_invalidated_time_outs_answer_the_tuner_with_the_worst_fitness():
    # experiments 2 and 5 never settle: with invalidate_timeouts their answers are all ones,
    # so the tuner runs as its model does on that fitness (and not as on the raw counts)
    bad = {2, 5}

    def comparator(e, k, rng):
        return e in bad or k < 2

    trace, requests = _run(comparator, cycles=8000, live=dict(LIVE, invalidate_timeouts=True))
    assert [k for k, (_, _, t) in enumerate(_guards(trace)) if t] == sorted(bad)
    answer = {}
    for k, codes in enumerate(requests):
        answer.setdefault(codes, 0xFFFF if k in bad else _fitness(codes))
    model = PsoTunerModel(gain_bits=4, channels=3, **PSO)
    assert requests == list(model.run(lambda c: answer.get(c, _fitness(c)), INIT).requests)
    _, raw = _run(comparator, cycles=8000)
    assert raw != requests


def test_comparator_stuck_high_times_the_guard_out():
    trace, requests = _run(lambda e, k, rng: e != 1, cycles=5000)
    guards = _guards(trace)
    assert guards[0][1:] == (LIVE["guard_timeout"], 1)
    # quiet: no trip, judged stuck at trip_ticks, which also ends the guard
    assert guards[1][1:] == (max(LIVE["guard_ticks"], LIVE["trip_ticks"]), 0)
    assert all(g[1:] == (LIVE["guard_timeout"], 1) for g in guards[2:])
    assert requests == list(PsoTunerModel(gain_bits=4, channels=3, **PSO)
                            .run(_fitness, INIT).requests)


def test_the_dip_confuses_neither_the_control_box_nor_the_allocator():
    # two blocks: the tuned channel's comparator is high during every guard, yet no second
    # block is assigned to it, the tuning block stays TUNING, nothing is faulted, and after
    # the tune the block is ACTIVE (t_o from 0) with the offset off
    trace, _ = _run(lambda e, k, rng: k < 10 or rng.random() < 0.1, pid_blocks=2, seed=4)
    tuning = [r for r in trace if r["tuning"]]
    assert any(r["oob"] for r in tuning)
    first, last = tuning[0]["cycle"], tuning[-1]["cycle"]
    for r in trace[first:last + 1]:
        assert r["state"][0] is BlockState.TUNING and r["state"][1] is BlockState.IDLE
        assert r["select"] == [1 << CHANNEL, 0] and r["faulted"] == 0
    after = trace[last + 1]
    assert after["state"][0] is BlockState.ACTIVE and after["test_offset"] == 0
    assert all(r["select"][1] == 0 for r in trace)


@pytest.mark.parametrize("kwargs, exc, message", [
    (dict(tuner="external", live_experiment={}), ValueError,
     "SwarmPidCore live_experiment needs tuner='pso' and fitness='accumulator', not "
     "tuner='external', fitness='accumulator'"),
    (dict(fitness="external", live_experiment={}), ValueError,
     "SwarmPidCore live_experiment needs tuner='pso' and fitness='accumulator', not "
     "tuner='pso', fitness='external'"),
    (dict(live_experiment=16), TypeError,
     "SwarmPidCore live_experiment must be None or a dict of LiveExperiment parameters "
     "(guard_ticks, guard_timeout, trip_ticks, guard_codes, confirm, invalidate_timeouts, "
     "small_guard_shift, channel_guard_shifts), not 16"),
    (dict(live_experiment=dict(fitness_bits=8)), ValueError,
     "SwarmPidCore live_experiment must not set 'fitness_bits': it follows the core's own "
     "parameter"),
    (dict(live_experiment=dict(window=8)), ValueError,
     "SwarmPidCore live_experiment has no parameter 'window' (it takes guard_ticks, "
     "guard_timeout, trip_ticks, guard_codes, confirm, invalidate_timeouts, "
     "small_guard_shift, channel_guard_shifts)"),
    (dict(live_experiment=dict(channel_guard_shifts=(0, 1))), ValueError,
     "SwarmPidCore live_experiment channel_guard_shifts must be None or a sequence of 3 "
     "integers in 0..4 (one per channel), not 2 of them"),
    (dict(live_experiment=dict(channel_guard_shifts="010")), TypeError,
     "SwarmPidCore live_experiment channel_guard_shifts must be None or a sequence of 3 "
     "integers in 0..4 (one per channel), not '010'"),
    (dict(live_experiment=dict(channel_guard_shifts=(0, 7, 0))), ValueError,
     "SwarmPidCore live_experiment channel_guard_shifts[1] must be an integer in 0..4, not 7"),
    (dict(live_experiment=dict(guard_timeout=1 << 22, confirm=True,
                               channel_guard_shifts=(0, 1, 0))), ValueError,
     "LiveExperiment guard_timeout << (longest shift + max(channel_shifts)) must be at most "
     "16777216, not 33554432"),
    (dict(live_experiment=dict(small_guard_shift=5)), ValueError,
     "SwarmPidCore live_experiment small_guard_shift must be an integer in 0..4, not 5"),
    (dict(live_experiment=dict(small_guard_shift=1)), ValueError,
     "SwarmPidCore live_experiment small_guard_shift needs two_step (it lengthens the small "
     "step's guards)"),
    (dict(live_experiment=dict(confirm=1)), TypeError,
     "SwarmPidCore live_experiment confirm must be a bool, not 1"),
    (dict(live_experiment=dict(guard_codes="newest")), ValueError,
     "SwarmPidCore live_experiment guard_codes must be one of incumbent, best, not 'newest'"),
    (dict(live_experiment=dict(guard_ticks=0)), ValueError,
     "LiveExperiment guard_ticks must be an integer in 1..65535, not 0"),
    (dict(live_experiment=dict(guard_ticks=8, guard_timeout=4)), ValueError,
     "LiveExperiment guard_timeout must be an integer in guard_ticks..16777216 "
     "(8..16777216), not 4"),
])
def test_live_experiment_parameter_validation(kwargs, exc, message):
    with pytest.raises(exc) as info:
        SwarmPidCore(**kwargs)
    assert str(info.value) == message


def members_of(core):
    return core.signature.members


def test_ports_and_parameters():
    off = SwarmPidCore()
    assert off.live_experiment is None
    for name in ("test_offset", "experiment_phase", "guard_timed_out", "comparator_stuck",
                 "measure_start"):
        assert name not in off.signature.members
    on = SwarmPidCore(channels=4, live_experiment=dict(guard_ticks=5))
    assert on.live_experiment == dict(guard_ticks=5, guard_timeout=4096, trip_ticks=64,
                                      guard_codes="incumbent", confirm=False,
                                      invalidate_timeouts=False, small_guard_shift=0,
                                      channel_guard_shifts=(0, 0, 0, 0))
    assert "confirm_active" not in members_of(on)
    conf = SwarmPidCore(live_experiment=dict(confirm=True))
    assert conf.live_experiment["confirm"] is True
    assert {"confirm_active", "confirm_start_fitness", "confirm_result_fitness"} <= \
        set(members_of(conf))
    members = on.signature.members
    width = {name: Shape.cast(members[name].shape).width for name in members}
    assert width["test_offset"] == width["comparator_stuck"] == 4
    assert members["experiment_phase"].shape is Phase
    assert width["measure_start"] == width["guard_timed_out"] == 1


@pytest.mark.parametrize("params", [dict(channels=1, pid_blocks=1, gain_bits=2),
                                    dict(channels=3, pid_blocks=1),
                                    dict(channels=4, pid_blocks=2, gain_bits=8)],
                         ids=["n1m1b2", "n3m1b4", "n4m2b8"])
@pytest.mark.parametrize("policy", ["incumbent", "best", "chip"])
def test_verilog_with_the_live_experiment_compiles_with_icarus(params, policy, iverilog_compile):
    chip = dict(guard_codes="best", confirm=True, invalidate_timeouts=True)
    extra = chip if policy == "chip" else dict(guard_codes=policy)
    text = to_verilog(SwarmPidCore(live_experiment=dict(guard_ticks=4, guard_timeout=100,
                                                        trip_ticks=8, **extra), **params))
    assert ("guard_valid" in text) == (policy != "incumbent")
    assert ("confirm_state" in text) == (policy == "chip")
    assert "test_offset" in text and "measure_start" in text
    iverilog_compile(text, top="swarmpid_core")


def test_verilog_command_live_options(tmp_path, capsys):
    from tb.app.cli import main
    on, off = tmp_path / "on.v", tmp_path / "off.v"
    assert main(["verilog", "-o", str(off)]) == 0
    assert main(["verilog", "-o", str(on), "--live-guard", "16", "--live-timeout", "256",
                 "--live-trip", "8"]) == 0
    assert "test_offset" in on.read_text() and "test_offset" not in off.read_text()
    # the command's default puts 2-flop synchronisers on the comparator inputs and drives
    # the switches from flip-flops (below its header comment, which lists the parameters)
    def body(text):
        lines = text.splitlines(keepends=True)
        return "".join(lines[next(i for i, line in enumerate(lines)
                                  if not line.startswith("//")):])
    assert body(on.read_text()) == body(to_verilog(SwarmPidCore(
        live_experiment=dict(guard_ticks=16, guard_timeout=256, trip_ticks=8), input_sync=2,
        switch_regs=True), name="swarmpid_core"))
    assert "guard_ticks" in on.read_text().split("/* Generated by Yosys")[0]
    best = tmp_path / "best.v"
    assert main(["verilog", "-o", str(best), "--live-guard", "16",
                 "--live-guard-codes", "best"]) == 0
    assert "guard_valid" in best.read_text() and "guard_valid" not in on.read_text()
    chip = tmp_path / "chip.v"
    assert main(["verilog", "-o", str(chip), "--live-guard", "200", "--live-timeout", "2000",
                 "--live-guard-codes", "best", "--live-confirm", "--live-invalidate"]) == 0
    assert body(chip.read_text()) == body(to_verilog(SwarmPidCore(live_experiment=dict(
        guard_ticks=200, guard_timeout=2000, guard_codes="best", confirm=True,
        invalidate_timeouts=True), input_sync=2, switch_regs=True), name="swarmpid_core"))
    # a guard length per channel: the latched shift is in the Verilog only when one is > 0
    shifted = tmp_path / "shifted.v"
    assert main(["verilog", "-o", str(shifted), "--live-guard", "200", "--live-timeout", "2000",
                 "--live-channel-shifts", "0,1,0"]) == 0
    assert body(shifted.read_text()) == body(to_verilog(SwarmPidCore(live_experiment=dict(
        guard_ticks=200, guard_timeout=2000, channel_guard_shifts=(0, 1, 0)), input_sync=2,
        switch_regs=True), name="swarmpid_core"))
    assert "channel_guard_shift" in shifted.read_text()
    assert "channel_guard_shift" not in chip.read_text()
    capsys.readouterr()
    for argv, message in [
            (["--live-timeout", "256"], "--live-timeout needs --live-guard"),
            (["--live-trip", "0"], "--live-trip needs --live-guard"),
            (["--live-guard-codes", "best"], "--live-guard-codes needs --live-guard"),
            (["--live-confirm"], "--live-confirm needs --live-guard"),
            (["--live-channel-shifts", "0,1,0"], "--live-channel-shifts needs --live-guard"),
            (["--live-guard", "8", "--live-channel-shifts", "0;1;0"],
             "--live-channel-shifts must be comma-separated integers in 0..4, one per channel, "
             "not '0;1;0'"),
            (["--live-guard", "8", "--live-channel-shifts", "0,1"],
             "SwarmPidCore live_experiment channel_guard_shifts must be None or a sequence of 3 "
             "integers in 0..4 (one per channel), not 2 of them"),
            (["--live-guard", "0"],
             "LiveExperiment guard_ticks must be an integer in 1..65535, not 0"),
            (["--live-guard", "8", "--tuner", "external"],
             "SwarmPidCore live_experiment needs tuner='pso' and fitness='accumulator', not "
             "tuner='external', fitness='accumulator'")]:
        assert main(["verilog", "-o", str(tmp_path / "x.v"), *argv]) == 2
        assert capsys.readouterr().err == f"swarmpid verilog: error: {message}\n"
