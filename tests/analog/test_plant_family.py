"""plant_family: a seeded, stratified fit/test family of plants the chip's tf: rules accept."""

import dataclasses
import doctest
import re

import numpy as np
import pytest

import analog_models.plant_family as plant_family_module
from analog_models.plant_family import HALVES, K_RANGE, KINDS, T_RANGE, FamilyPlant, \
    plant_family

FAMILY = plant_family()


def _by_kind(fam):
    out = {k: [] for k in KINDS}
    for p in fam:
        out[p.kind].append(p)
    return out


def _zeta(pole):
    return -pole.real / abs(pole)


def test_default_size_and_names():
    assert len(FAMILY) == 48
    assert [p.name for p in FAMILY][:2] == ["lag1-01", "lag1-02"]
    assert len({p.name for p in FAMILY}) == 48
    for p in FAMILY:
        assert re.fullmatch(rf"{p.kind}-\d\d", p.name)
        assert p.kind in KINDS and p.half in HALVES
    assert all(len(members) == 6 for members in _by_kind(FAMILY).values())


def test_deterministic_for_a_seed():
    assert plant_family(seed=7, size=20) == plant_family(seed=7, size=20)
    assert plant_family() == FAMILY


def test_different_seeds_differ():
    specs = [[p.spec for p in plant_family(seed=s)] for s in (1, 2, 2026)]
    assert specs[0] != specs[1] != specs[2] != specs[0]
    halves = [[p.half for p in plant_family(seed=s)] for s in range(1, 6)]
    assert len({tuple(h) for h in halves}) > 1


@pytest.mark.parametrize("seed, size", [(2026, 48), (1, 16), (3, 17), (4, 41), (5, 100)])
def test_halves_stratified_disjoint_and_whole(seed, size):
    fam = plant_family(seed=seed, size=size)
    assert len(fam) == size
    fit = {p.name for p in fam if p.half == "fit"}
    test = {p.name for p in fam if p.half == "test"}
    assert not fit & test
    assert fit | test == {p.name for p in fam}
    assert abs(len(fit) - len(test)) <= 1
    for kind, members in _by_kind(fam).items():
        n_fit = sum(p.half == "fit" for p in members)
        n_test = len(members) - n_fit
        assert n_fit >= 1 and n_test >= 1, kind
        assert abs(n_fit - n_test) <= 1, kind


def test_stable_except_the_integrator():
    for p in FAMILY:
        poles = p.poles()
        if p.kind == "integ":
            at_zero = np.abs(poles) < 1e-12
            assert at_zero.sum() == 1, p
            assert np.all(poles[~at_zero].real < 0), p
        else:
            assert np.all(poles.real < 0), p


def test_orders_and_zeros():
    orders = {"lag1": {1}, "lag2": {2}, "lag34": {3, 4}, "delay": {1, 2}, "complex": {2, 3},
              "light": {2}, "rhpz": {2, 3}, "integ": {2}}
    for p in FAMILY:
        assert p.order in orders[p.kind], p
        if p.kind == "rhpz":
            zeros = p.zeros()
            assert len(zeros) == 1 and zeros[0].real > 0, p
        else:
            assert len(p.num) == 1, p


def test_rhp_zero_members_keep_a_positive_dc_gain():
    for p in _by_kind(FAMILY)["rhpz"]:
        assert p.dc_gain() > 0 and p.num[0] < 0, p


@pytest.mark.parametrize("kind, lo, hi", [("light", 0.05, 0.25), ("complex", 0.3, 0.7)])
def test_damping_ratio_in_range(kind, lo, hi):
    for p in _by_kind(FAMILY)[kind]:
        pair = [r for r in p.poles() if abs(r.imag) > 1e-9 * abs(r)]
        assert len(pair) == 2, p
        for r in pair:
            assert lo - 1e-4 <= _zeta(r) <= hi + 1e-4, p


def test_lightly_damped_across_seeds():
    for seed in range(10):
        for p in _by_kind(plant_family(seed=seed, size=16))["light"]:
            assert all(0.05 - 1e-4 <= _zeta(r) <= 0.25 + 1e-4 for r in p.poles()), p


def test_delay_only_on_the_delay_kind_and_dominant():
    for p in FAMILY:
        if p.kind == "delay":
            t_sum = sum(1.0 / abs(r.real) for r in p.poles())
            assert 1.0 - 1e-4 <= p.delay / t_sum <= 4.0 + 1e-4, p
        else:
            assert p.delay == 0.0, p


def test_time_constants_and_gains_in_range_and_spread():
    for kind, members in _by_kind(FAMILY).items():
        slowest = []
        for p in members:
            poles = [r for r in p.poles() if abs(r) > 0]
            t_main = max(1.0 / abs(r) for r in poles)
            # equal poles split by the 6-digit rounding (a 4-fold root moves ~3 %)
            assert T_RANGE[0] * 0.95 <= t_main <= T_RANGE[1] * 1.05, p
            slowest.append(t_main)
            gain = p.num[-1] / p.den[-2] if p.kind == "integ" else p.dc_gain()
            assert K_RANGE[0] * (1 - 1e-5) <= gain <= K_RANGE[1] * (1 + 1e-5), p
        assert max(slowest) / min(slowest) > 1e3, kind


def test_spec_round_trips_through_parse_tf():
    from tb.studies.tuning import parse_tf
    for seed in (2026, 11):
        for p in plant_family(seed=seed):
            assert parse_tf(p.spec) == (list(p.num), list(p.den), p.delay), p
            assert ("delay=" in p.spec) == (p.delay > 0)


@pytest.mark.parametrize("plant", FAMILY, ids=lambda p: p.name)
def test_every_spec_builds_a_channel(plant):
    from tb.studies.tuning import parse_plant
    ch = parse_plant(plant.spec)
    assert ch.v_final > 0
    assert ch.ranges.kp > 0 and ch.ranges.ki > 0 and ch.ranges.kd > 0


def test_frozen():
    with pytest.raises(dataclasses.FrozenInstanceError):
        FAMILY[0].half = "test"
    assert isinstance(FAMILY[0], FamilyPlant)
    assert len(set(FAMILY)) == 48


@pytest.mark.parametrize("size", [15, 0, -3, 16.0, "48", True, None])
def test_bad_size(size):
    msg = f"plant_family size must be an integer >= 16, not {size!r}"
    with pytest.raises(ValueError, match=f"^{re.escape(msg)}$"):
        plant_family(size=size)


@pytest.mark.parametrize("seed", [-1, 1.5, "1", True, None])
def test_bad_seed(seed):
    msg = f"plant_family seed must be an integer >= 0, not {seed!r}"
    with pytest.raises(ValueError, match=f"^{re.escape(msg)}$"):
        plant_family(seed=seed)


def test_numpy_integers_accepted():
    assert plant_family(seed=np.int64(2026), size=np.int32(48)) == FAMILY


def test_docstring_examples():
    res = doctest.testmod(plant_family_module, verbose=False)
    assert res.attempted > 0 and res.failed == 0
