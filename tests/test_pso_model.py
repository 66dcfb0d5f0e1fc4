# amaranth: UnusedElaboratable=no
"""PsoTunerModel: documented arithmetic, invariants, options, do-no-harm, and measured quality.

The RTL equals this model (tests/test_pso_tuner.py); this file checks that the model does what
the documentation says and measures how good the search is against the exhaustive optimum.
"""

import itertools

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from hdl.exhaustive_search import exhaustive_search
from hdl.landscapes import Bowl, RandomTable, standard_landscapes
from hdl.lfsr import LfsrModel
from hdl.pso_tuner import (CYCLES_DONE, CYCLES_INIT_PARTICLE, CYCLES_LOCAL_SKIP,
                           CYCLES_LOCAL_SLOT, CYCLES_LOCAL_START, CYCLES_SKIPPED_PARTICLE,
                           CYCLES_UPDATE_PARTICLE, LOCAL_DIRECTIONS, PsoConfig, PsoTunerModel,
                           pso_preset)


def _mulr(a, b):
    return (a * b + 128) >> 8


# ---------------------------------------------------------------------------------------------
# Fixed point, exactly as documented


def test_quantisation_of_parameters():
    cfg = PsoConfig("X", w=0.7, c1=1.5, c2=4, v_max=None, gain_bits=4, frac_bits=8)
    assert (cfg.w_q, cfg.c1_q, cfg.c2_q) == (179, 384, 1024)
    assert cfg.v_max == 3.75 and cfg.v_max_q == 960          # default: a quarter of 0..15
    assert cfg.x_max_q == 15 << 8
    assert PsoConfig("X", v_max=0.0001).v_max_q == 1         # never a zero clamp
    assert PsoConfig("X", gain_bits=2, frac_bits=1, v_max=3).v_max_q == 6


def _reference_first_update(cfg, init, answers):
    """Iterations 0 and 1 written straight from the module docstring, with an explicit LFSR."""
    B, F, P = cfg.gain_bits, cfg.frac_bits, cfg.particles
    lfsr = LfsrModel(16, cfg.seed)
    half = 1 << (F - 1)
    rnd = lambda x: (x + half) >> F                           # noqa: E731
    xs, vs, pbs, pbfs = [], [], [], []
    it = iter(answers)
    gb, gbf = None, None
    for p in range(P):
        x, v = [], []
        for d in range(3):
            s = lfsr.state
            lfsr.step()
            lfsr.step()
            x.append((init[d] if p == 0 else s & ((1 << B) - 1)) << F)
            v.append(_mulr(cfg.v_max_q, 2 * (s >> 8) - 256))
        code = tuple(rnd(c) for c in x)
        f = next(it)
        if p == 0 or f < gbf:
            gb, gbf = code, f
        xs.append(x)
        vs.append(v)
        pbs.append(code)
        pbfs.append(f)
    for p in range(P):
        for d in range(3):
            states = [lfsr.state] + [lfsr.step() for _ in range(6)]
            r1, r2 = states[0] & 255, states[2] >> 8
            x, v = xs[p][d], vs[p][d]
            t1 = _mulr(_mulr(r1, cfg.c1_q), (pbs[p][d] << F) - x)
            t2 = _mulr(_mulr(r2, cfg.c2_q), (gb[d] << F) - x)
            t0 = _mulr(v, cfg.w_q)
            v = max(-cfg.v_max_q, min(cfg.v_max_q, t0 + t1 + t2))
            xs[p][d] = max(0, min(cfg.x_max_q, x + v))
            vs[p][d] = v
        code = tuple(rnd(c) for c in xs[p])
        f = next(it)
        if f < pbfs[p]:
            pbs[p], pbfs[p] = code, f
        if f < gbf:
            gb, gbf = code, f
    return [(tuple(xs[p]), tuple(vs[p]), pbs[p], pbfs[p]) for p in range(P)]


@pytest.mark.parametrize("kwargs", [
    dict(particles=5, seed=1),
    dict(particles=4, seed=4242, gain_bits=6, frac_bits=3, w=1.2, c1=0.5, c2=3.0, v_max=20),
    dict(particles=3, seed=9, gain_bits=2, w=1.99, c1=4, c2=4, v_max=3),
])
def test_update_matches_documented_formulas(kwargs):
    land = RandomTable(kwargs.get("gain_bits", 4), seed=3)
    model = PsoTunerModel(iterations=2, **kwargs)
    res = model.run(land, (1, 2, 3), trace=True)
    answers = [land(c) for c in res.requests]
    assert res.trace[-1] == _reference_first_update(model.config, (1, 2, 3), answers)


def test_lfsr_schedule_and_continuity():
    model = PsoTunerModel(particles=4, iterations=5, seed=77)
    land = Bowl(4, seed=1)
    first = model.run(land, (0, 0, 0))
    ref = LfsrModel(16, 77)
    ref.sequence(4 * 3 * 2 + 4 * 4 * 3 * 6)        # 2 steps/dim initialising, 6 updating
    assert model.lfsr_state == ref.state
    second = model.run(land, (0, 0, 0))
    assert second.requests != first.requests       # a second tune draws fresh numbers
    model.reset()
    assert model.run(land, (0, 0, 0)).requests == first.requests


# ---------------------------------------------------------------------------------------------
# Invariants


@settings(max_examples=60, deadline=None)
@given(P=st.integers(1, 8), I=st.integers(1, 10), B=st.integers(2, 5),
       seed=st.integers(1, 65535), land_seed=st.integers(0, 1000), skip=st.booleans(),
       stall=st.integers(0, 4), init=st.tuples(*[st.integers(0, 31)] * 3),
       flat=st.booleans())
def test_invariants(P, I, B, seed, land_seed, skip, stall, init, flat):
    top = (1 << B) - 1
    init = tuple(c & top for c in init)
    table = RandomTable(B, seed=land_seed, fitness_bits=6 if flat else 16).table
    model = PsoTunerModel(particles=P, iterations=I, gain_bits=B, seed=seed,
                          skip_unmoved=skip, stall_iterations=stall)
    res = model.run(table, init)
    f = lambda c: int(table[c])                   # noqa: E731
    # The baseline is evaluated first; do no harm.
    assert res.requests[0] == init and res.init_fitness == f(init)
    assert res.fitness <= res.init_fitness
    assert res.improved == (res.fitness < res.init_fitness)
    if not res.improved:
        assert res.codes == init
    # The result is the first request reaching the minimum (strict compares, ties keep older).
    values = [f(c) for c in res.requests]
    assert res.fitness == min(values) == f(res.codes)
    assert res.codes == res.requests[values.index(min(values))]
    # Counters and records.
    assert res.evals_nominal == P * res.iterations_run
    assert res.evals_actual == len(res.requests) == sum(map(sum, res.evaluated))
    assert len(res.history) == len(res.evaluated) == res.iterations_run
    assert all(len(h) == P for h in res.history)
    assert all(0 <= c <= top for h in res.history for codes in h for c in codes)
    assert all(res.evaluated[0])
    assert res.best_history == sorted(res.best_history, reverse=True)
    assert res.best_history[-1] == res.fitness and res.best_codes_history[-1] == res.codes
    assert res.iterations_run == I or (res.stopped_early and stall > 0)
    if res.stopped_early:
        tail = res.best_history[-stall - 1:]
        assert len(set(tail)) == 1
    skipped = res.evals_nominal - res.evals_actual
    assert res.cycles == (CYCLES_INIT_PARTICLE * P + CYCLES_DONE
                          + CYCLES_UPDATE_PARTICLE * (P * (res.iterations_run - 1) - skipped)
                          + CYCLES_SKIPPED_PARTICLE * skipped)
    if not skip:
        assert skipped == 0


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_skip_unmoved_changes_only_the_count(seed):
    land = standard_landscapes(4, seed)["deceptive"]
    off = PsoTunerModel(particles=20, iterations=30, seed=seed).run(land, (7, 7, 7))
    on = PsoTunerModel(particles=20, iterations=30, seed=seed, skip_unmoved=True).run(
        land, (7, 7, 7))
    assert on.history == off.history and on.codes == off.codes
    assert on.evals_nominal == off.evals_nominal == 600
    assert on.evals_actual < off.evals_actual
    # A skipped particle is exactly one whose code did not move since its last evaluation.
    for it in range(1, on.iterations_run):
        for p in range(20):
            assert on.evaluated[it][p] == (on.history[it][p] != on.history[it - 1][p])


def test_stall_stops_early():
    land = Bowl(4, center=(5, 5, 5))
    res = PsoTunerModel(particles=10, iterations=50, seed=3, stall_iterations=4).run(
        land, (0, 0, 0))
    assert res.stopped_early and res.iterations_run < 50
    assert res.evals_nominal == 10 * res.iterations_run
    assert res.best_history[-5:] == [res.fitness] * 5
    assert res.codes == (5, 5, 5)


@settings(max_examples=60, deadline=None)
@given(P=st.integers(1, 8), I=st.integers(1, 10), B=st.integers(2, 4),
       seed=st.integers(1, 65535), land_seed=st.integers(0, 1000), skip=st.booleans(),
       stall=st.integers(0, 3), memo=st.integers(1, 12), init=st.tuples(*[st.integers(0, 15)] * 3))
def test_memo_changes_only_the_experiments(P, I, B, seed, land_seed, skip, stall, memo, init):
    # With a repeatable fitness the memo's answers are the values a new experiment would give,
    # so the whole search is the same; only the experiments change. Full memo: no code twice.
    memo = min(memo, 3 * B)
    top = (1 << B) - 1
    init = tuple(c & top for c in init)
    table = RandomTable(B, seed=land_seed, fitness_bits=6).table
    kw = dict(particles=P, iterations=I, gain_bits=B, seed=seed, skip_unmoved=skip,
              stall_iterations=stall)
    plain = PsoTunerModel(**kw).run(table, init)
    res = PsoTunerModel(**kw, memo_bits=memo).run(table, init)
    for key in ("codes", "fitness", "init_fitness", "history", "best_history", "iterations_run",
                "stopped_early", "evals_nominal", "cycles"):
        assert getattr(res, key) == getattr(plain, key), key
    assert res.evals_actual + res.memo_hits == plain.evals_actual
    assert res.evals_actual == len(res.requests) == sum(map(sum, res.evaluated))
    assert set(res.requests) == set(plain.requests)
    if memo == 3 * B:
        assert len(set(res.requests)) == len(res.requests)


@settings(max_examples=60, deadline=None)
@given(P=st.integers(1, 8), I=st.integers(1, 10), seed=st.integers(1, 65535),
       land_seed=st.integers(0, 1000), skip=st.booleans(), memo=st.sampled_from([0, 5, 12]),
       budget_share=st.floats(0.01, 1.2))
def test_budget_caps_the_experiments(P, I, seed, land_seed, skip, memo, budget_share):
    # The same search, cut after the budget-th experiment: its requests are a prefix of the
    # unbudgeted run's and the result is the best of that prefix (first of equals).
    table = RandomTable(4, seed=land_seed).table
    kw = dict(particles=P, iterations=I, seed=seed, skip_unmoved=skip, memo_bits=memo)
    plain = PsoTunerModel(**kw).run(table, (3, 3, 3))
    budget = max(1, int(budget_share * plain.evals_actual))
    res = PsoTunerModel(**kw, eval_budget=budget).run(table, (3, 3, 3))
    assert res.evals_actual == min(budget, plain.evals_actual)
    assert res.requests == plain.requests[:res.evals_actual]
    values = [int(table[c]) for c in res.requests]
    assert res.fitness == min(values) and res.codes == res.requests[values.index(min(values))]
    flat = [c for it in res.history for c in it]
    assert flat == [c for it in plain.history for c in it][:len(flat)]
    if budget > plain.evals_actual:
        assert res.history == plain.history and res.stopped_early == plain.stopped_early
    elif res.evals_nominal < plain.evals_nominal:
        # (at budget == experiments, only skipped slots may be left out)
        assert res.stopped_early
        assert res.evaluated[-1][-1]      # the stop follows the particle that spent the budget
    else:
        assert budget == plain.evals_actual and res.history == plain.history


def test_memo_and_budget_parameters():
    assert PsoConfig("X", gain_bits=4, memo_bits="auto").memo_bits == 10
    assert PsoConfig("X", gain_bits=3, memo_bits="auto").memo_bits == 9
    assert PsoConfig("X", gain_bits=8, memo_bits="auto").memo_bits == 10
    assert PsoConfig("X").memo_bits == 0 and PsoConfig("X").eval_budget == 0
    for kwargs, exc, msg in [
        (dict(gain_bits=4, memo_bits=13), ValueError,
         "X memo_bits must be an integer in 0..12, not 13"),
        (dict(gain_bits=8, memo_bits=17), ValueError,
         "X memo_bits must be an integer in 0..16, not 17"),
        (dict(memo_bits="full"), TypeError, "X memo_bits must be an integer in 0..12, not 'full'"),
        (dict(eval_budget=-1), ValueError, "X eval_budget must be an integer in 0..65535, not -1"),
        (dict(eval_budget=1.5), TypeError,
         "X eval_budget must be an integer in 0..65535, not 1.5"),
    ]:
        with pytest.raises(exc) as info:
            PsoConfig("X", **kwargs)
        assert str(info.value) == msg


def test_saturation_in_the_trace():
    model = PsoTunerModel(particles=8, iterations=10, seed=5, w=1.99, c1=4, c2=4, v_max=15)
    cfg = model.config
    res = model.run(Bowl(4, center=(15, 0, 15)), (7, 7, 7), trace=True)
    xs = [x for it in res.trace for (x3, v3, pb, pbf) in it for x in x3]
    vs = [v for it in res.trace for (x3, v3, pb, pbf) in it for v in v3]
    assert 0 == min(xs) and max(xs) == cfg.x_max_q
    assert -cfg.v_max_q == min(vs) and max(vs) == cfg.v_max_q
    assert res.codes == (15, 0, 15)


# ---------------------------------------------------------------------------------------------
# Local phase (issue 13): a pattern search from the swarm's best


def _neighbourhood(n_dirs):
    """The directions of ``local_dirs = n_dirs``, built here independently of the module: the
    26 neighbour offsets in {-1, 0, 1}^3, the axis ones (6), those that change at most two
    codes (18), or all (26)."""
    offsets = [v for v in itertools.product((-1, 0, 1), repeat=3) if any(v)]
    most = {6: 1, 18: 2, 26: 3}[n_dirs]
    return [v for v in offsets if sum(map(abs, v)) <= most]


def _better_neighbours(table, codes, n_dirs, steps):
    """Codes at ``step * v`` (step 1..steps, v a direction) from ``codes`` with a strictly lower
    fitness: none when ``codes`` is a local optimum of that neighbourhood."""
    top = table.shape[0] - 1
    f = table[codes]
    out = []
    for step in range(1, steps + 1):
        for v in _neighbourhood(n_dirs):
            n = tuple(c + step * d for c, d in zip(codes, v))
            if all(0 <= c <= top for c in n) and table[n] < f:
                out.append(n)
    return out


@settings(max_examples=80, deadline=None)
@given(P=st.integers(1, 8), I=st.integers(1, 8), B=st.integers(2, 4),
       seed=st.integers(1, 65535), land_seed=st.integers(0, 1000), skip=st.booleans(),
       stall=st.integers(0, 3), memo=st.sampled_from([0, 4, "auto", 12]),
       budget=st.integers(1, 160), dirs=st.sampled_from([6, 18, 26]), steps=st.integers(1, 3),
       ties=st.booleans(), swarm_share=st.floats(0, 1.1),
       init=st.tuples(*[st.integers(0, 15)] * 3), flat=st.booleans())
def test_local_phase_properties(P, I, B, seed, land_seed, skip, stall, memo, budget, dirs,
                                steps, ties, swarm_share, init, flat):
    top = (1 << B) - 1
    init = tuple(c & top for c in init)
    memo = min(memo, 3 * B) if memo != "auto" else memo
    ties = ties and memo != 0
    steps = min(steps, top)
    table = RandomTable(B, seed=land_seed, fitness_bits=4 if flat else 16).table
    swarm_budget = int(swarm_share * budget)
    kw = dict(particles=P, iterations=I, gain_bits=B, seed=seed, skip_unmoved=skip,
              stall_iterations=stall, memo_bits=memo)
    res = PsoTunerModel(**kw, eval_budget=budget, local_dirs=dirs, local_steps=steps,
                        local_ties=ties, swarm_budget=swarm_budget).run(table, init)
    f = lambda c: int(table[c])                   # noqa: E731
    values = [f(c) for c in res.requests]
    # Never worse than the start codes; the result is the best code measured.
    assert res.requests[0] == init and res.init_fitness == f(init)
    assert res.fitness == f(res.codes) == min(values) <= res.init_fitness
    assert res.improved == (res.fitness < res.init_fitness)
    if not ties:
        # Strict moves only: the first code reaching the best, the init codes if none beat them.
        assert res.codes == res.requests[values.index(min(values))]
        if not res.improved:
            assert res.codes == init
    # Within the budget; a local optimum of the neighbourhood unless the budget ran out.
    assert res.evals_actual <= budget
    if res.evals_actual < budget:
        assert _better_neighbours(table, res.codes, dirs, steps) == []
    # The swarm phase is the swarm without the local phase, cut at the swarm's limit.
    limit = min(budget, swarm_budget or budget)
    swarm = PsoTunerModel(**kw, eval_budget=limit).run(table, init)
    n = len(swarm.history)
    assert res.history[:n] == swarm.history and res.requests[:swarm.evals_actual] == \
        swarm.requests
    # The local phase is one more row of the records, when there was budget left for it.
    has_local = swarm.evals_actual < budget
    assert res.iterations_run == len(res.history) == n + has_local
    assert res.evals_nominal == sum(map(len, res.history))
    assert res.evals_actual == len(res.requests) == sum(map(sum, res.evaluated))
    assert res.best_history == sorted(res.best_history, reverse=True)
    assert res.best_history[-1] == res.fitness and res.best_codes_history[-1] == res.codes
    if has_local:
        assert all(0 <= c <= top for codes in res.history[-1] for c in codes)


@pytest.mark.parametrize("ties", [False, True])
def test_local_phase_scans_the_neighbours_in_order(ties):
    # On a flat table nothing is ever better: the swarm keeps the init codes and the local phase
    # tries their neighbours direction by direction, step size by step size. Without ties that
    # is one scan and the end; with ties it walks onto every equal code it had to measure, so
    # only the budget stops it.
    table = np.full((16, 16, 16), 7)
    init = (0, 5, 15)
    kw = dict(particles=2, iterations=2, seed=3, memo_bits=12, eval_budget=120, local_dirs=26,
              local_steps=2, local_ties=ties)
    res = PsoTunerModel(**kw).run(table, init)
    assert res.fitness == res.init_fitness == 7 and not res.improved
    local = res.history[-1]
    if not ties:
        want = [tuple(c + s * v for c, v in zip(init, vec)) for s in (1, 2)
                for vec in LOCAL_DIRECTIONS]
        want = [c for c in want if all(0 <= x <= 15 for x in c)]
        assert local == want and res.codes == init
        assert res.evals_actual < 120
        # Cycles: the swarm's, then 1 to begin, 3 per neighbour tried, 1 per one out of range.
        swarm = PsoTunerModel(**dict(kw, local_dirs=0, local_steps=1, local_ties=False)).run(
            table, init)
        assert res.cycles == (swarm.cycles + CYCLES_LOCAL_START + CYCLES_LOCAL_SLOT * len(local)
                              + CYCLES_LOCAL_SKIP * (2 * 26 - len(local)))
    else:
        assert res.evals_actual == 120 and len(set(res.requests)) == 120
        # Every move is onto a code measured just then: the walk never revisits.
        assert res.codes != init


def test_local_phase_descends_a_bowl_to_its_minimum():
    # One particle, one iteration, far from the centre: the swarm does nothing, the local
    # phase walks downhill along the axes to the minimum (a convex bowl has no other).
    bowl = Bowl(4, center=(11, 2, 9))
    res = PsoTunerModel(particles=1, iterations=1, eval_budget=100, local_dirs=6).run(
        bowl, (0, 15, 0))
    assert res.codes == (11, 2, 9) and res.improved and res.evals_actual < 100
    # Without a memo a revisit is an experiment; with one it is free.
    memo = PsoTunerModel(particles=1, iterations=1, eval_budget=100, local_dirs=6,
                         memo_bits=12).run(bowl, (0, 15, 0))
    assert memo.codes == res.codes and memo.history == res.history
    assert memo.evals_actual < res.evals_actual and memo.memo_hits > 0


def test_local_phase_parameters():
    cfg = PsoConfig("X", eval_budget=100, local_dirs=26, local_steps=3, swarm_budget=60,
                    memo_bits=10, local_ties=True)
    assert (cfg.local_dirs, cfg.local_steps, cfg.local_ties, cfg.swarm_budget) == \
        (26, 3, True, 60)
    assert cfg.swarm_limit == 60 and PsoConfig("X", eval_budget=100).swarm_limit == 100
    assert PsoConfig("X", particles=2, iterations=2, eval_budget=100).swarm_limit == 0
    assert PsoConfig("X").max_slots == 2500
    assert PsoConfig("X", particles=2, iterations=3, eval_budget=10, local_dirs=6,
                     local_steps=2).max_slots == 6 + 11 * 13
    for kwargs, exc, msg in [
        (dict(local_dirs=8, eval_budget=9), ValueError,
         "X local_dirs must be one of 0, 6, 18, 26, not 8"),
        (dict(local_dirs=True), TypeError, "X local_dirs must be one of 0, 6, 18, 26, not True"),
        (dict(local_dirs=6), ValueError,
         "X local_dirs needs an eval_budget (the local phase stops at a local optimum or when "
         "the budget is spent)"),
        (dict(local_dirs=6, eval_budget=9, local_ties=True), ValueError,
         "X local_ties needs a fitness memo (memo_bits > 0): a move onto an equal fitness is "
         "allowed only onto a code not measured before"),
        (dict(local_steps=2), ValueError, "X local_steps needs the local phase (local_dirs > 0)"),
        (dict(swarm_budget=5), ValueError,
         "X swarm_budget needs the local phase (local_dirs > 0)"),
        (dict(local_ties=True), ValueError, "X local_ties needs the local phase (local_dirs > 0)"),
        (dict(local_dirs=6, eval_budget=9, local_steps=16), ValueError,
         "X local_steps must be an integer in 1..15, not 16"),
        (dict(local_dirs=6, eval_budget=9, local_ties=1), TypeError,
         "X local_ties must be a bool, not 1"),
        (dict(local_dirs=6, eval_budget=9, swarm_budget=-1), ValueError,
         "X swarm_budget must be an integer in 0..65535, not -1"),
    ]:
        with pytest.raises(exc) as info:
            PsoConfig("X", **kwargs)
        assert str(info.value) == msg


# ---------------------------------------------------------------------------------------------
# Do no harm, ties, API


@pytest.mark.parametrize("kind", ["bowl", "random", "deceptive"])
def test_do_no_harm_with_optimal_init(kind):
    land = standard_landscapes(4, 7)[kind]
    best = exhaustive_search(land, 4)
    res = PsoTunerModel.from_preset("paper", seed=9).run(land, best.codes)
    assert res.improved is False and res.codes == best.codes
    assert res.fitness == res.init_fitness == best.fitness


def test_ties_keep_the_older_best():
    # Two optimal codes of equal fitness: whichever the swarm evaluated first stays.
    g = np.indices((16, 16, 16))
    d2a = ((g - 3) ** 2).sum(axis=0)
    d2b = ((g - 12) ** 2).sum(axis=0)
    table = 10 + 50 * np.minimum(d2a, d2b)          # two basins, minima (3,3,3), (12,12,12)
    found = set()
    for seed in range(1, 11):
        res = PsoTunerModel(particles=30, iterations=20, seed=seed).run(table, (8, 8, 8))
        first = next(c for c in res.requests if table[c] == 10)
        assert res.codes == first and res.fitness == 10
        found.add(first)
    assert found == {(3, 3, 3), (12, 12, 12)}      # both occur: the tie-break is exercised
    # And the baseline wins a tie with anything found later.
    table[8, 8, 8] = 10
    res = PsoTunerModel(particles=30, iterations=20, seed=11).run(table, (8, 8, 8))
    assert res.codes == (8, 8, 8) and res.improved is False


def test_run_accepts_callable_table_and_landscape():
    land = Bowl(4, seed=4)
    kw = dict(particles=6, iterations=6, seed=99)
    a = PsoTunerModel(**kw).run(land, (1, 1, 1))
    b = PsoTunerModel(**kw).run(land.table, (1, 1, 1))
    c = PsoTunerModel(**kw).run(lambda codes: int(land.table[codes]), (1, 1, 1))
    assert a.requests == b.requests == c.requests and a.codes == b.codes == c.codes


def test_generator_api_matches_run():
    land = Bowl(4, seed=5)
    want = PsoTunerModel(particles=4, iterations=4, seed=6).run(land, (2, 3, 4))
    gen = PsoTunerModel(particles=4, iterations=4, seed=6).tune((2, 3, 4))
    seen = []
    try:
        codes = next(gen)
        while True:
            seen.append(codes)
            codes = gen.send(land(codes))
    except StopIteration as stop:
        got = stop.value
    assert seen == want.requests and got.codes == want.codes


@pytest.mark.parametrize("kwargs,exc,msg", [
    (dict(particles=0), ValueError, "PsoTunerModel particles must be an integer in 1..64, not 0"),
    (dict(iterations="5"), TypeError,
     "PsoTunerModel iterations must be an integer in 1..255, not '5'"),
    (dict(v_max=4, gain_bits=2), ValueError,
     "PsoTunerModel v_max must be a number in (0, 3], not 4"),
    (dict(skip_unmoved=None), TypeError, "PsoTunerModel skip_unmoved must be a bool, not None"),
])
def test_model_parameter_validation(kwargs, exc, msg):
    with pytest.raises(exc) as info:
        PsoTunerModel(**kwargs)
    assert str(info.value) == msg


@pytest.mark.parametrize("init,exc", [((1, 2), TypeError), ((1, 2, 16), ValueError),
                                      ((1, 2, 3.0), TypeError), (5, TypeError)])
def test_model_init_codes_validation(init, exc):
    with pytest.raises(exc, match=r"PsoTunerModel init_codes must be 3 integers in 0\.\.15"):
        PsoTunerModel(particles=2, iterations=2).run(lambda c: 1, init)


@pytest.mark.parametrize("value,exc", [(-1, ValueError), (1 << 16, ValueError),
                                       (1.5, TypeError)])
def test_model_fitness_validation(value, exc):
    with pytest.raises(exc, match=r"PsoTunerModel fitness must be an integer in 0\.\.65535"):
        PsoTunerModel(particles=2, iterations=2).run(lambda c: value, (0, 0, 0))


# ---------------------------------------------------------------------------------------------
# Quality over 100 seeds (measured floors)

#: Hits of the exact optimum out of 100 seeds, and mean plant experiments per tune, measured
#: with this model (deterministic: seeds 1..100, landscapes of `standard_landscapes(4, seed)`,
#: init codes from numpy seed 1000 + seed). The floors are these measurements.
MEASURED = {
    "paper": {"bowl": (100, 2500), "random": (18, 2500), "deceptive": (86, 2500)},
    "paper-skip": {"bowl": (100, 668), "random": (14, 776), "deceptive": (86, 732)},
    # Tuned for the three channels, not for these landscapes: the 150-experiment budget and the
    # small swarm cost hits on the structureless and the deceptive landscape.
    "fast": {"bowl": (96, 136.2), "random": (3, 150), "deceptive": (47, 140.7)},
    # Issue 13's preset with the local phase (chosen on a plant family, not on these).
    "field": {"bowl": (100, 126.1), "random": (2, 138.6), "deceptive": (57, 137.8)},
}


def _hit_rates(preset, n=100):
    hits, evals = {}, {}
    for s in range(1, n + 1):
        init = tuple(int(c) for c in np.random.default_rng(1000 + s).integers(0, 16, 3))
        for name, land in standard_landscapes(4, s).items():
            opt = exhaustive_search(land, 4)
            res = PsoTunerModel.from_preset(preset, seed=s).run(land, init)
            hits[name] = hits.get(name, 0) + (res.fitness == opt.fitness)
            evals[name] = evals.get(name, 0) + res.evals_actual
    return hits, {k: v / n for k, v in evals.items()}


@pytest.mark.parametrize("preset", ["paper", "paper-skip", "fast", "field"])
def test_hit_rate_over_100_seeds(preset):
    hits, evals = _hit_rates(preset)
    for name in ("bowl", "random", "deceptive"):
        print(f"{preset:10s} {name:9s}: optimum found {hits[name]:3d}/100, "
              f"{evals[name]:7.1f} plant experiments per tune")
    for name, (floor, mean_evals) in MEASURED[preset].items():
        assert hits[name] >= floor, name
        assert evals[name] <= mean_evals + 0.5, name
    assert PsoConfig("X", **pso_preset(preset)).particles == \
        {"fast": 14, "field": 16}.get(preset, 50)
