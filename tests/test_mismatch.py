"""Component mismatch (issue 8): the Monte Carlo machinery, and a few chips of the study.

The study itself (>= 200 chips) is ``benchmarks/bench_mismatch.py`` (``-m slow`` there, or run
it as a script). One chip: unit elements of the Kp and Ki resistor banks with sigma 5 %, of the
Kd capacitor bank 10 %, the four op-amps' input offsets N(0, 2 mV); "without retuning" the
nominal design's codes run on it, "with retuning" the PSO re-optimises on its replica fitness
table starting from those codes.
"""

import numpy as np
import pytest

from analog_models.pid_circuit import PidCircuit
from tb.bridge.evaluation import Evaluator
from tb.studies.mismatch import MISMATCH, MismatchedEvaluator, monte_carlo, summarize

#: The IAE bound claimed with retuning: at most this times the nominal design's IAE on the
#: nominal circuit, in every sample (the 200-chip study's worst cases: see the benchmark).
IAE_BOUND = 1.5


def test_no_mismatch_is_exactly_the_evaluator():
    ev = Evaluator("gyro")
    mm = MismatchedEvaluator("gyro")
    assert np.array_equal(mm.table(), ev.table())


def test_offset_controller_matches_the_time_stepping_circuit():
    # The closed-loop study uses an augmented linear model for the op-amp offsets; inside the
    # rails it must equal PidCircuit's own time-stepping simulator with the same offsets.
    rng = np.random.default_rng(4)
    for name in ("motor", "thermal", "gyro"):
        mm = MismatchedEvaluator(name, offsets=[1.5e-3, -2e-3, 2.5e-3, -1e-3], r_sigma=0.05,
                                 c_sigma=0.1, seed=3)
        circuit = mm.circuit
        dt = mm.channel.dt
        codes = rng.integers(0, 16, size=(8, 3))
        codes[0] = (5, 0, 0)
        codes[1] = (3, 4, 0)
        t = np.arange(400)
        e = 2e-3 * np.sin(2 * np.pi * t / 97.0)[None, :] * np.ones((len(codes), 1))
        want = circuit.simulate(e, dt, codes).u
        ctrl = mm.controllers(codes)
        ad, bd = ctrl.discretise(dt)
        x = np.zeros((len(codes), 3))
        x[:, 2] = 1.0
        got = np.empty_like(want)
        for k in range(e.shape[1]):
            got[:, k] = np.einsum("bn,bn->b", ctrl.C, x) + ctrl.D * e[:, k]
            x = np.einsum("bij,bj->bi", ad, x) + bd * e[:, k][:, None]
        assert np.all(np.abs(want) < circuit.rails[1])           # stayed linear
        np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-9, err_msg=name)


def test_mismatch_draws_have_the_stated_spread():
    units_r, units_c, offs = [], [], []
    for seed in range(60):
        mm = MismatchedEvaluator("motor", seed=seed, **MISMATCH)
        c = mm.circuit
        units_r.append(c.r2_bank.unit_values / c.r2_bank.unit - 1)
        units_c.append(c.cd_bank.unit_values / c.cd_bank.unit - 1)
        offs.append(c.offsets)
    assert np.std(np.concatenate(units_r)) == pytest.approx(0.05, rel=0.15)
    assert np.std(np.concatenate(units_c)) == pytest.approx(0.10, rel=0.15)
    assert np.std(np.concatenate(offs)) == pytest.approx(2e-3, rel=0.2)
    assert isinstance(c, PidCircuit)


def test_a_few_chips_stay_stable_and_within_the_iae_bound_with_retuning():
    designs, rows = monte_carlo(samples=2, first_seed=1000, **MISMATCH)
    summary = summarize(designs, rows)
    for name, s in summary.items():
        assert s["with"]["unstable"] == 0 and s["with"]["out_of_band"] == 0, name
        assert s["with"]["iae_rel"][3] <= IAE_BOUND, name
        assert s["fitness"]["worse_than_design"] == 0, name       # do no harm
    # the chip-level figures behave as the study found: motor and gyro barely notice the
    # mismatch; the thermal channel's integrator (behind a 1:100 divider) turns 2 mV of
    # offset into ~0.2 V of error, which retuning removes by trading Ki for Kp
    for r in rows:
        if r["channel"] == "thermal":
            assert abs(r["equivalent_offset"]) == pytest.approx(abs(r["offsets"][1]) * 100)
            assert r["retuned"][1] <= 3
