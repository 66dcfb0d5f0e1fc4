"""tb/studies/live_loop.py: the chip's live experiment (guard, then measured window) on one live
loop, against expectations that do not come from the code under test: the replica
:class:`~tb.bridge.evaluation.Evaluator` fitness, the batched ``ClosedLoop.simulate``, the
comparator stream the guard saw, and the protocol of :mod:`hdl.live_experiment`.
"""

import numpy as np
import pytest

from analog_models.comparator import WindowComparator
from tb.bridge.evaluation import Evaluator
from tb.studies.fitness_modes import make_evaluator
from tb.studies.live_confirmation import confirm
from tb.studies.live_loop import LiveLoopExperiment, check_guard_parameters
from tb.studies.tuner_runs import run_tuner, tuner_kwargs
from tb.studies.tuning import live_outcome, tune

#: one pytest-xdist worker runs this module (--dist loadgroup, pyproject.toml), so that its
#: module-scoped runs are computed once per session, not once per worker
pytestmark = pytest.mark.xdist_group("test_live_loop")

OPTIMA = {"motor": (6, 6, 6), "thermal": (2, 6, 2), "gyro": (5, 7, 5)}


@pytest.fixture(scope="module")
def evaluators():
    return {name: Evaluator(name) for name in OPTIMA}


def _step(ev):
    return abs(ev.channel.v_final - ev.channel.v_initial)


class _Recording:
    """A window comparator that records every bit it gives (or gives a constant)."""

    def __init__(self, inner, constant=None):
        self.inner, self.constant, self.bits = inner, constant, []

    def initial_state(self, shape=(), dt=None):
        return self.inner.initial_state(shape, dt)

    def run(self, v_meas, v_ref, dt, *, state=None, return_state=False):
        out, st = self.inner.run(v_meas, v_ref, dt, state=state, return_state=True)
        if self.constant is not None:
            out = np.full_like(out, bool(self.constant))
        self.bits.extend(int(b) for b in np.asarray(out).reshape(-1))
        return (out, st) if return_state else out


# ----------------------------------------------------------------------------- the measurement
@pytest.mark.parametrize("plant", sorted(OPTIMA))
def test_exact_rest_gives_exactly_the_replica_fitness(evaluators, plant):
    """A guard that ends at exact rest at v_initial (the loop put there, one quiet tick, no
    stuck check) makes the window the replica experiment: the same count, bit for bit."""
    ev = evaluators[plant]
    codes = [OPTIMA[plant], (3, 4, 5), (9, 1, 12), (15, 15, 15), (1, 0, 0)]
    want = ev.fitness(np.array(codes))
    live = LiveLoopExperiment(ev, guard_ticks=1, trip_ticks=0, incumbent=OPTIMA[plant])
    got = []
    for c in codes:
        live.rest_at(ev.channel.v_initial, OPTIMA[plant])
        rec = live.experiment(c)
        assert rec["guard_ticks"] == 1 and rec["valid"]
        assert rec["start_error"] == pytest.approx(0.0, abs=1e-12)
        got.append(rec["fitness"])
    assert got == [int(f) for f in want]


@pytest.mark.parametrize("plant", ["motor", "tf:2;0.5,1"])
def test_scalar_stepper_is_the_batched_loop_to_rounding(evaluators, plant):
    # the first-order plant has one state (the scalar stepper once unpacked it as a tuple)
    ev = evaluators["motor"] if plant == "motor" else make_evaluator(plant)
    runs = {}
    for stepper in ("scalar", "exact"):
        live = LiveLoopExperiment(ev, stepper=stepper)
        for c in [(15, 15, 15), (6, 6, 6), (2, 9, 14), (9, 1, 12)]:
            live(c)
        runs[stepper] = live.records
    for a, b in zip(runs["scalar"], runs["exact"]):
        for key in ("fitness", "count", "guard_ticks", "timed_out", "stuck", "guard_codes"):
            assert a[key] == b[key], key
        assert a["max_deviation"] == pytest.approx(b["max_deviation"], abs=1e-12)
        assert a["start_error"] == pytest.approx(b["start_error"], abs=1e-12)


# Tolerances measured for these guards (counts; the optimum counts 8): a guard that brings the
# loop near rest gives the replica count within one; the ordering effect is within one too.
NEAR_REST = dict(guard_ticks=400, guard_timeout=4000, trip_ticks=64, guard_codes="incumbent")


def test_settling_guard_gives_the_replica_fitness_within_one_count(evaluators):
    ev = evaluators["gyro"]
    codes = [(5, 7, 5), (8, 7, 9), (3, 5, 4), (6, 6, 6), (2, 6, 2), (12, 3, 7)]
    want = ev.fitness(np.array(codes))
    live = LiveLoopExperiment(ev, band=0.01 * _step(ev), incumbent=(5, 7, 5), **NEAR_REST)
    got = np.array([live(c) for c in codes])
    assert all(r["valid"] and abs(r["start_error"]) < 0.002 * _step(ev) for r in live.records)
    assert np.max(np.abs(got - want)) <= 1, (got, want)


def test_measurement_does_not_depend_on_the_previous_candidate(evaluators):
    """Same next candidate after a good and after a poor (slow, oscillating) previous one:
    the guard brings both to the same state, so the same fitness within one count."""
    ev = evaluators["gyro"]
    nxt = (8, 7, 9)
    out = []
    for prev in [(5, 7, 5), (1, 1, 15)]:
        live = LiveLoopExperiment(ev, band=0.01 * _step(ev), incumbent=(5, 7, 5), **NEAR_REST)
        live(prev)
        out.append((live(nxt), live.records[-2]["count"]))
    (f_good, c_good), (f_poor, c_poor) = out
    assert c_poor > 3 * c_good          # the two predecessors really are different
    assert abs(f_good - f_poor) <= 1


def test_guard_ends_after_guard_ticks_quiet_ticks_following_the_last_trip(evaluators):
    ev = evaluators["motor"]
    rec_comp = _Recording(WindowComparator(0.1 * _step(ev)))
    live = LiveLoopExperiment(ev, guard_ticks=16, trip_ticks=64, comparator=rec_comp,
                              incumbent=(6, 6, 6))
    rec = live.experiment((6, 6, 6))
    guard_bits = rec_comp.bits[:rec["guard_ticks"]]
    last_trip = max(i for i, b in enumerate(guard_bits) if b)
    assert guard_bits[0] == 1                       # the test step trips at once
    assert rec["guard_ticks"] == last_trip + 1 + 16
    assert not rec["timed_out"] and not rec["stuck"]
    assert live.protocol.guard_count == rec["guard_ticks"]
    assert rec["plant_s"] == pytest.approx((rec["guard_ticks"] + ev.window_ticks)
                                           * ev.tick_seconds)
    # the dip: down to within the band of the set point minus the step (where the guard
    # ended), and no further than a little beyond
    assert 0.9 * _step(ev) <= rec["max_deviation"] < 1.3 * _step(ev)


# ----------------------------------------------------------------------------- faults
def test_stuck_low_comparator_is_flagged_and_ends_the_guard_blind(evaluators):
    ev = evaluators["gyro"]
    dead = _Recording(WindowComparator(0.1 * _step(ev)), constant=0)
    live = LiveLoopExperiment(ev, guard_ticks=16, trip_ticks=40, comparator=dead)
    rec = live.experiment((5, 7, 5))
    assert rec["stuck"] and not rec["timed_out"] and rec["valid"]
    assert rec["guard_ticks"] == 40                  # max(guard_ticks, trip_ticks)
    live2 = LiveLoopExperiment(ev, guard_ticks=50, trip_ticks=40, comparator=dead)
    assert live2.experiment((5, 7, 5))["guard_ticks"] == 50
    assert live2.summary()["stuck"] == 1


def test_band_of_almost_zero_times_out_at_exactly_guard_timeout(evaluators):
    ev = evaluators["gyro"]
    live = LiveLoopExperiment(ev, guard_ticks=16, guard_timeout=300, trip_ticks=8,
                              comparator=WindowComparator(1e-9, hysteresis=0.0))
    rec = live.experiment((5, 7, 5))
    assert rec["timed_out"] and rec["guard_ticks"] == 300 and not rec["valid"]
    assert rec["fitness"] == (1 << ev.fitness_bits) - 1 and rec["count"] < 100
    assert live.summary()["timeouts"] == 1


def test_never_settling_incumbent_times_out_and_the_best_guard_moves_on(evaluators):
    """The reset codes cannot follow the test step: with the protocol's incumbent guard every
    experiment times out; with the best-so-far guard the next candidate guards itself, and
    once valid (with integral action) it guards the next ones."""
    ev = evaluators["gyro"]
    for policy in ("incumbent", "best"):
        live = LiveLoopExperiment(ev, guard_ticks=16, guard_timeout=250, guard_band=0.1,
                                  guard_codes=policy)
        for c in [(0, 0, 0), (6, 0, 9), (5, 7, 5), (8, 7, 9), (4, 6, 4)]:
            live(c)
        r = live.records
        assert r[0]["timed_out"] and r[0]["guard_ticks"] == 250
        assert r[0]["fitness"] == (1 << ev.fitness_bits) - 1
        if policy == "incumbent":
            assert all(x["timed_out"] and x["guard_codes"] == (0, 0, 0) for x in r)
            continue
        # (6, 0, 9) guards itself but, without Ki, is no guard for others
        assert [x["guard_codes"] for x in r[:3]] == [(0, 0, 0), (6, 0, 9), (5, 7, 5)]
        assert all(x["valid"] for x in r[1:])
        best = min((x for x in r[2:4]), key=lambda x: x["fitness"])["codes"]
        assert r[4]["guard_codes"] == best


def test_oscillating_incumbent_times_out(evaluators):
    """Integral action only, the largest Ki: a sustained oscillation across the band (its
    in-band runs are shorter than 16 ticks) never settles."""
    ev = evaluators["gyro"]
    rec_comp = _Recording(WindowComparator(0.1 * _step(ev)))
    live = LiveLoopExperiment(ev, guard_ticks=16, guard_timeout=600, incumbent=(0, 15, 0),
                              guard_codes="incumbent", comparator=rec_comp)
    rec = live.experiment((5, 7, 5))
    assert rec["timed_out"] and rec["guard_ticks"] == 600
    bits = rec_comp.bits[:600]
    assert sum(bits[-100:]) > 10 and 0 in bits[-100:]   # still crossing the band


# ----------------------------------------------------------------------------- do no harm
def test_confirmation_pairs_installs_only_a_strict_like_for_like_improvement(evaluators):
    ev = evaluators["gyro"]
    live = LiveLoopExperiment(ev, incumbent=(15, 15, 15), confirm="pairs")
    assert confirm(live, (15, 15, 15), (15, 15, 15))["install"] is False
    assert live.records == []                     # nothing to measure
    better = confirm(live, (15, 15, 15), (5, 7, 5))
    assert better["valid"] and better["install"]
    # measured under each side's guard, start first, back to back
    assert [(r["codes"], r["guard_codes"]) for r in better["records"]] == [
        ((15, 15, 15), (15, 15, 15)), ((5, 7, 5), (15, 15, 15)),
        ((15, 15, 15), (5, 7, 5)), ((5, 7, 5), (5, 7, 5))]
    assert all(p["proposed_fitness"] < p["start_fitness"] for p in better["pairs"])
    worse = confirm(live, (15, 15, 15), (1, 0, 0))
    assert not worse["install"]
    # a start that cannot guard (no Ki) is compared under the proposed codes' guard only
    reset = confirm(LiveLoopExperiment(ev, confirm="pairs"), (0, 0, 0), (5, 7, 5))
    assert [p["guard"] for p in reset["pairs"]] == [[5, 7, 5]] and reset["install"]
    # the protocol's incumbent policy confirms under the start's guard only
    inc = confirm(LiveLoopExperiment(ev, guard_codes="incumbent", confirm="pairs"),
                  (15, 15, 15), (5, 7, 5))
    assert [p["guard"] for p in inc["pairs"]] == [[15, 15, 15]]


def test_chip_confirmation_is_the_rtl_check(evaluators):
    # as hdl/tune_confirmation.py: start then result, each guarded as a tune experiment of
    # its codes would be (the guard register: the best integrating codes so far), which the
    # check does not load; install on a strict improvement with no guard timed out
    ev = evaluators["gyro"]
    live = LiveLoopExperiment(ev, incumbent=(15, 15, 15))
    assert live.confirm_mode == "chip"
    live.experiment((15, 15, 15))                 # the baseline: (15, 15, 15) guards next
    better = confirm(live, (15, 15, 15), (5, 7, 5))
    assert [(r["codes"], r["guard_codes"]) for r in better["records"]] == [
        ((15, 15, 15), (15, 15, 15)), ((5, 7, 5), (15, 15, 15))]
    assert better["install"] and live.best[1] == (15, 15, 15)   # not loaded by the check
    pair, = better["pairs"]
    assert pair["proposed_fitness"] < pair["start_fitness"]
    assert not confirm(live, (15, 15, 15), (1, 0, 0))["install"]
    # an emptied register (the reset start cannot settle its own guard): each guards itself;
    # (0, 0, 0)'s guard times out, so nothing is comparable and nothing is installed
    reset = LiveLoopExperiment(ev, guard_timeout=400)
    assert reset.experiment((0, 0, 0))["timed_out"] and reset.best is None
    r = confirm(reset, (0, 0, 0), (5, 7, 5))
    assert [x["guard_codes"] for x in r["records"]] == [(0, 0, 0), (5, 7, 5)]
    assert r["valid"] is False and r["install"] is False
    with pytest.raises(ValueError, match=r"^LiveLoopExperiment confirm must be one of chip, "
                                         r"pairs, not 'both'$"):
        LiveLoopExperiment(ev, confirm="both")


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_from_the_thermal_optimum_nothing_worse_is_installed(evaluators, seed):
    """Issue 13's case: from the thermal optimum the square-wave live loop installed worse
    codes and said improved. The tune as ``tune(mode="online")`` runs it (the fast preset,
    the default live experiment, the confirmation), judged by the replica table."""
    ev = evaluators["thermal"]
    table = ev.table().reshape(16, 16, 16)
    start = (2, 6, 2)
    assert table[start] == table.min()
    live = LiveLoopExperiment(ev)
    res = run_tuner(tuner_kwargs("fast", 4, seed), live, start)
    out = live_outcome(live, res, start)
    installed = tuple(out["codes"])
    assert table[installed] <= table[start], (installed, out)   # never worse codes
    if out["improved"]:                                          # a tie at most
        assert table[installed] == table[start]
    else:
        assert installed == start


def test_online_tune_record(capsys):
    rec = tune("gyro", mode="online", seed=2, init_codes=(15, 15, 15), exhaustive=True,
               overrides={"particles": 4, "iterations": 3})
    lv = rec["live"]
    assert rec["mode"] == "online" and rec["evaluations"]["actual"] == lv["tune_experiments"]
    conf = lv["confirmation"]
    assert lv["experiments"] == lv["tune_experiments"] + (2 * len(conf["pairs"]) if conf else 0)
    assert lv["improved_replica"] == (rec["replica_fitness"] < lv["init_replica_fitness"])
    assert rec["improved"] == (lv["confirmation"] is not None and
                               lv["confirmation"]["install"])
    assert rec["codes"] == (lv["proposed_codes"] if rec["improved"] else [15, 15, 15])
    assert lv["plant_time_s"] == pytest.approx(
        (lv["guard_ticks"]["total"] + lv["experiments"] * rec["window_ticks"]) * rec["tick_s"])
    assert lv["max_deviation_rel"] >= 0.9
    assert rec["exhaustive"]["quality"] == pytest.approx(
        rec["replica_fitness"] / rec["exhaustive"]["fitness"])


@pytest.mark.parametrize("objective, per, iterations", [("small-late3", 2, 3),
                                                        ("small-late3-x2", 3, 2)])
def test_online_tune_with_a_multi_experiment_objective(objective, per, iterations):
    """``tune --mode online --objective small-late3`` (two plant experiments per measured
    evaluation, the confirmation's too) and ``small-late3-x2`` (three: the stressed small step
    as well): plant time of every window, the result judged by the replica fitness of the
    same objective (and for the two-step one against its exhaustive optimum)."""
    two = per == 2
    rec = tune("gyro", mode="online", seed=2, init_codes=(15, 15, 15), exhaustive=two,
               objective=objective, overrides={"particles": 4, "iterations": iterations})
    lv = rec["live"]
    assert rec["objective"]["experiments_per_evaluation"] == per
    assert rec["objective"].get("stress_gain") == (None if two else 2.0)
    conf = lv["confirmation"]
    evaluations = lv["tune_experiments"] + (2 * len(conf["pairs"]) if conf else 0)
    assert lv["experiments"] == per * evaluations
    assert lv["plant_time_s"] == pytest.approx(
        (lv["guard_ticks"]["total"] + lv["experiments"] * rec["window_ticks"]) * rec["tick_s"])
    ev = make_evaluator("gyro", objective=objective)
    assert rec["replica_fitness"] == int(ev.fitness(np.array([rec["codes"]]))[0])
    if two:
        assert rec["exhaustive"]["fitness"] == int(ev.table().min())
        assert lv["improved_replica"] == (rec["replica_fitness"] < lv["init_replica_fitness"])


# ----------------------------------------------------------------------------- parameters
@pytest.mark.parametrize("kwargs,message", [
    (dict(guard_ticks=0), "guard_ticks must be an integer in 1..65535, not 0"),
    (dict(guard_ticks=2.5), "guard_ticks must be an integer in 1..65535, not 2.5"),
    (dict(guard_ticks=True), "guard_ticks must be an integer in 1..65535, not True"),
    (dict(guard_ticks=64, guard_timeout=10),
     "guard_timeout must be an integer in guard_ticks..16777216 (64..16777216), not 10"),
    (dict(trip_ticks=-1, guard_timeout=100),
     "trip_ticks must be an integer in 0..guard_timeout (0..100), not -1"),
    (dict(step_fraction=0), "step_fraction must be a number in (0, 1], not 0"),
    (dict(step_fraction=1.5), "step_fraction must be a number in (0, 1], not 1.5"),
    (dict(step_fraction=float("nan")), "step_fraction must be a number in (0, 1], not nan"),
    (dict(step_fraction="1"), "step_fraction must be a number in (0, 1], not '1'"),
])
def test_bad_parameters_are_one_line_errors(kwargs, message):
    args = dict(guard_ticks=16, guard_timeout=1000, trip_ticks=64, step_fraction=1.0)
    args.update(kwargs)
    with pytest.raises(ValueError) as exc:
        check_guard_parameters(**args)
    assert str(exc.value) == f"LiveLoopExperiment {message}"


def test_bad_policy_stepper_and_step_below_band(evaluators):
    ev = evaluators["gyro"]
    with pytest.raises(ValueError, match="guard_codes must be one of best, incumbent, "
                                         "not 'newest'"):
        LiveLoopExperiment(ev, guard_codes="newest")
    with pytest.raises(ValueError, match="stepper must be 'scalar' or 'exact', not 'rk4'"):
        LiveLoopExperiment(ev, stepper="rk4")
    with pytest.raises(ValueError, match=r"test step 0\.04 V \(step_fraction 0\.08\) must "
                                         r"exceed the comparator band 0\.05 V"):
        LiveLoopExperiment(ev, step_fraction=0.08, band=0.05)
    for gb in (0, 1, -0.5, "x"):
        with pytest.raises(ValueError, match=f"guard_band must be a number in \\(0, 1\\), "
                                             f"not {gb!r}"):
            LiveLoopExperiment(ev, guard_band=gb)
    # the default band: 1 % of the test step, but at least the comparator's hysteresis
    assert LiveLoopExperiment(ev).band == pytest.approx(0.005)
    assert LiveLoopExperiment(ev, step_fraction=0.2).band == pytest.approx(3.3e-3)


def test_smaller_test_step_scales_sensors_and_dip(evaluators):
    ev = evaluators["gyro"]
    live = LiveLoopExperiment(ev, step_fraction=0.5)
    assert live.delta == pytest.approx(0.5 * _step(ev))
    assert live.err_sensor.full_scale == pytest.approx(0.5 * _step(ev))
    assert live.ovs_sensor.full_scale == pytest.approx(0.125 * _step(ev))
    live((5, 7, 5))
    dev = live.records[0]["max_deviation"]
    assert 0.45 * _step(ev) <= dev < 0.6 * _step(ev)


# ----------------------------------------------------------------------------- two-step objective
@pytest.mark.parametrize("stress_gain, codes", [
    (None, [(6, 6, 6), (8, 7, 9), (3, 5, 4), (12, 3, 7)]),
    (2.0, [(6, 6, 6), (8, 7, 9), (12, 3, 7)])], ids=["pair", "triple"])
def test_live_evaluation_is_the_replica_experiments_from_a_long_guard(stress_gain, codes):
    """With the two-step objective every evaluation is two experiments under one guard
    policy: the test step from the guard's reference, then the same guard and a rise of the
    small step only; with a stress experiment (objective small-late3-x2) a third, the small
    step again after the same guard at the normal gain, the window with the PID block's input
    gain doubled. From near rest (a long guard) each window is the replica's experiment,
    count for count (measured tolerance: 1000 quiet ticks end within 2e-5 of the step of rest;
    400 are not enough for the small window, where one late error tick weighs 4 x 8 counts)."""
    ev = Evaluator("gyro", small_step=0.2, stress_gain=stress_gain, late_weights=True,
                   beta_shift=3)
    c = np.array(codes)
    extra = [ev.small.fitness(c)] + ([ev.stress.fitness(c)] if stress_gain else [])
    if stress_gain:
        assert not np.array_equal(extra[0], extra[1])   # the stress changes the counts
    want = [ev.fitness(c) - sum(extra)] + extra           # per experiment, in window order
    n = len(want)
    live = LiveLoopExperiment(ev, band=0.01 * _step(ev), guard_ticks=1000, guard_timeout=20000,
                              guard_codes="incumbent", incumbent=(5, 7, 5))
    for code in codes:
        live(code)
    recs = live.records
    assert [[p["count"] for p in r["parts"]] for r in recs] == \
        [[int(w[k]) for w in want] for k in range(len(codes))]
    assert [r["fitness"] for r in recs] == [int(f) for f in ev.fitness(c)]
    for r in recs:
        assert r["experiments"] == n and r["valid"] and r["guard_codes"] == (5, 7, 5)
        assert all(abs(p["start_error"]) < 1e-4 * _step(ev) for p in r["parts"])
        assert r["guard_ticks"] == sum(p["guard_ticks"] for p in r["parts"])
        assert r["plant_s"] == pytest.approx((r["guard_ticks"] + n * ev.window_ticks)
                                             * ev.tick_seconds)
    assert live.summary()["experiments"] == n * len(codes)
    # the small windows rise by 0.2 of the step from the guard's reference: the dip is the
    # test step in all, so the plant's largest deviation is that of the large experiment
    assert live.small_delta == pytest.approx(0.2 * live.delta)


@pytest.mark.parametrize("scale", [1, 4])
def test_small_guard_scale_lengthens_the_small_and_stress_guards_only(scale):
    # the same loop, guard codes and codes: the large step's guard is the same; the small
    # and stress steps' guards wait scale x guard_ticks quiet ticks (each guard is quiet
    # from its trip on, so it ends exactly that many ticks after its last out-of-band tick)
    ev = Evaluator("gyro", small_step=0.2, stress_gain=2.0, late_weights=True, beta_shift=3)
    comps = []

    def run(k):
        comp = _Recording(WindowComparator(0.01 * _step(ev)))
        comps.append(comp)
        live = LiveLoopExperiment(ev, guard_ticks=100, guard_timeout=5000, comparator=comp,
                                  guard_codes="incumbent", incumbent=(5, 7, 5),
                                  small_guard_scale=k)
        return live, live.experiment((8, 7, 9))

    (_, base), (live, rec) = run(1), run(scale)
    assert live.parameters()["small_guard_scale"] == scale
    assert rec["parts"][0]["guard_ticks"] == base["parts"][0]["guard_ticks"]
    bits = comps[1].bits
    pos = 0
    for p in rec["parts"]:
        guard = bits[pos:pos + p["guard_ticks"]]
        last_trip = max(i for i, b in enumerate(guard) if b)
        want = 100 * (1 if p is rec["parts"][0] else scale)
        assert not p["timed_out"] and p["guard_ticks"] - 1 - last_trip == want
        pos += p["guard_ticks"] + ev.window_ticks


def test_small_guard_scale_validation(evaluators):
    ev = evaluators["gyro"]
    for bad in (3, 0, 32, 2.0, True):
        with pytest.raises(ValueError, match=f"^LiveLoopExperiment small_guard_scale must be "
                                             f"one of 1, 2, 4, 8, 16, not {bad!r}$"):
            LiveLoopExperiment(ev, small_guard_scale=bad)
    with pytest.raises(ValueError, match="^LiveLoopExperiment guard_timeout x small_guard_scale "
                                         "must be at most 16777216, not 32000000$"):
        LiveLoopExperiment(ev, guard_timeout=2000000, small_guard_scale=16)


def test_two_step_time_out_in_either_experiment_answers_the_worst():
    ev = Evaluator("gyro", small_step=0.2, late_weights=True, beta_shift=3)

    class SecondGuardStuckHigh(_Recording):
        """Healthy until the second experiment's guard, then out of band for good."""

        def run(self, v_meas, v_ref, dt, *, state=None, return_state=False):
            if live.records or len(self.bits) > 600:
                self.constant = 1
            return super().run(v_meas, v_ref, dt, state=state, return_state=return_state)

    comp = SecondGuardStuckHigh(WindowComparator(0.01 * _step(ev)))
    live = LiveLoopExperiment(ev, guard_ticks=200, guard_timeout=700, comparator=comp,
                              guard_codes="incumbent", incumbent=(5, 7, 5),
                              small_guard_scale=2)
    rec = live.experiment((5, 7, 5))
    first, second = rec["parts"]
    # the small step's guard times out after small_guard_scale x guard_timeout
    assert not first["timed_out"] and second["timed_out"] and second["guard_ticks"] == 1400
    assert rec["timed_out"] and not rec["valid"] and rec["fitness"] == 0xFFFF
    assert rec["count"] == min(first["count"] + second["count"], 0xFFFF)
