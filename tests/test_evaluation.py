"""The replica evaluation: the chip's fitness from 1-bit sensor counts on the step experiment."""

import numpy as np
import pytest

from analog_models.channels import all_codes
from hdl.exhaustive_search import exhaustive_search
from tb.bridge.evaluation import Evaluator


@pytest.fixture(scope="module")
def motor():
    return Evaluator("motor")


def test_fitness_is_the_sum_of_the_two_sensor_counts(motor):
    codes = np.array([[6, 6, 6], [15, 0, 0], [0, 0, 0]])
    err, ovs = motor.counts(codes)
    assert np.array_equal(motor.fitness(codes), err + ovs)
    # all codes 0 (only the switches' on-resistance is left in the P bank) hardly moves the
    # loop: |e| stays near the full step, so the error count approaches one per tick
    assert err[2] > 0.9 * motor.window_ticks
    assert err[0] < 0.2 * motor.window_ticks  # the grid optimum of analog_models.channels


def test_error_count_tracks_the_iae_of_the_response(motor):
    # delta-sigma count ~ sum(|e|)/FS over the ticks: compare with the sampled error itself
    codes = np.array([[6, 6, 6], [3, 2, 1]])
    res = motor.step_response(codes)
    d, w = motor.decimation, motor.window_ticks
    expected = np.abs(res.e[:, d - 1:d * w:d]).clip(0, motor.err_sensor.full_scale).sum(-1) \
        / motor.err_sensor.full_scale
    err, _ = motor.counts(codes)
    assert np.all(np.abs(err - expected) <= 1.0)


def test_table_matches_per_candidate_evaluation_and_the_exhaustive_search(motor):
    table = motor.table()
    assert table.shape == (4096,)
    rng = np.random.default_rng(0)
    sample = all_codes(4)[rng.choice(4096, 20, replace=False)]
    assert np.array_equal(motor.lookup(sample), motor.fitness(sample))
    result = exhaustive_search(lambda c: motor.lookup(c), 4)
    assert motor.lookup(result.codes) == table.min()


def test_bad_parameters_are_rejected_with_clear_messages():
    with pytest.raises(ValueError, match="unknown plant 'boiler'"):
        Evaluator("boiler")
    with pytest.raises(ValueError, match="gain bits must be an integer in 2..8, not 9"):
        Evaluator("motor", gain_bits=9)
    with pytest.raises(ValueError, match="window must be an integer in 1..2000 ticks, not 0"):
        Evaluator("motor", window_ticks=0)
