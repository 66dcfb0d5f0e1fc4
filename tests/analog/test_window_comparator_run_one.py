"""WindowComparator.run_one, the live loop's one-sample path, against the vectorised run."""

import numpy as np
import pytest

from analog_models.comparator import WindowComparator


@pytest.mark.parametrize("dt", [1e-3, 1e-6])      # no delay sample / four of them
def test_window_comparator_run_one_equals_run_sample_by_sample(dt):
    """The live loop's scalar path: a random walk across both thresholds gives the same bits
    and states as the vectorised run, one sample at a time and in one call; a NaN the same
    error."""
    comp = WindowComparator(0.05, hysteresis=0.01, offset_upper=0.002, offset_lower=-0.001)
    rng = np.random.default_rng(7)
    v = np.cumsum(rng.normal(0, 0.02, 400))
    want = comp.run(v[None, :], np.zeros((1, v.size)), dt, state=comp.initial_state((1,), dt))
    state = comp.initial_state((1,), dt)
    got = []
    for x in v:
        bit, state = comp.run_one(x, 0.0, dt, state)
        got.append(bit)
    assert got == list(want[0]) and any(got) and not all(got)
    ref_state = comp.run(v[None, :], np.zeros((1, v.size)), dt,
                         state=comp.initial_state((1,), dt), return_state=True)[1]
    for a, b in ((state.upper, ref_state.upper), (state.lower, ref_state.lower)):
        assert np.array_equal(a.level, b.level) and np.array_equal(a.pipeline, b.pipeline)
    with pytest.raises(ValueError, match="WindowComparator v_meas must be finite"):
        comp.run_one(float("nan"), 0.0, dt, state)
