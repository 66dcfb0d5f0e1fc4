"""The functional coverage campaign: the invariant runs' random stimulus, with a collector.

:func:`run_campaign` runs the drivers of :mod:`tb.verif.core_runs` under their invariant
monitors, as ``tests/test_invariants.py`` does, each with a :class:`~tb.verif.coverage.
CoreCoverage` attached, and returns the merged hits:

1. *random configurations* (:func:`random_params`, :func:`random_plan`: the distributions of the
   hypothesis strategies in ``tests/test_invariants.py``, drawn from a seeded
   :class:`random.Random` so that the figures are reproducible): 1..16 channels, 1..4 blocks,
   every timing, ``fault_retry``, synchronisers; bursts, disturbances that never clear,
   chattering comparators, background bursts, reset pulses. Most run on the bit-exact
   :class:`~hdl.core.SwarmPidCoreModel` (cheap); the first few on the RTL in lockstep with it;
2. *an off-chip tuner that is not reset with the chip* (``tuner_resets=False``, on the RTL in
   lockstep with the model), as ``tests/test_invariants.py`` does in a directed test: the
   random stimulus with a resetting tuner never shows the chip a ``done`` for a tune it has
   forgotten, so ``tuner.done_ignored`` needs these runs;
3. *the PSO tuner's options* on the RTL (:func:`~tb.verif.core_runs.run_pso`, every candidate
   checked against :class:`~hdl.pso_tuner.PsoTunerModel`): a plain swarm, ``skip_unmoved`` with
   a stall stop, a memo with a budget, the local phase (:data:`PSO_VARIANTS`).

The draws reach every bin of :data:`~tb.verif.coverage.BINS` at the default size
(``make coverage`` lists any bin a change of the design or of the stimulus leaves unhit).
"""

import random
import time
from dataclasses import dataclass, field

from hdl.landscapes import Bowl

from tb.verif.core_runs import run_external, run_model, run_pso
from tb.verif.coverage import CoreCoverage
from tb.verif.disturbances import DisturbancePlan, plan_masks

__all__ = ["random_params", "random_plan", "PSO_VARIANTS", "CampaignRun", "Campaign",
           "run_campaign"]

#: PSO tuner options, one RTL run each: name -> PsoTuner parameters.
PSO_VARIANTS = {
    "plain": dict(particles=4, iterations=3, skip_unmoved=False, stall_iterations=0),
    "skip_stall": dict(particles=4, iterations=8, skip_unmoved=True, stall_iterations=1,
                       v_max=0.5),
    "memo_budget": dict(particles=3, iterations=12, skip_unmoved=False, memo_bits=6,
                        eval_budget=14, v_max=0.5),
    "local": dict(particles=3, iterations=4, skip_unmoved=True, memo_bits=6, eval_budget=30,
                  swarm_budget=8, local_dirs=6, local_steps=2, local_ties=True),
}


def random_params(rng):
    """Core parameters drawn as ``tests/test_invariants.py``'s ``core_params`` strategy."""
    n = rng.randint(1, 16)
    m = rng.randint(1, min(n, 4))
    b = rng.randint(2, 8)
    t_o = rng.randint(1, 24)
    top = (1 << b) - 1
    div = rng.choice([1, 1, 2, 3]) if rng.random() < 0.5 else \
        tuple(rng.randint(1, 4) for _ in range(n))
    return dict(channels=n, pid_blocks=m, gain_bits=b, t_o=t_o, settle=rng.randint(1, t_o),
                max_retunes=rng.randint(1, 3), sample_div=div,
                initial_gains=[tuple(rng.randint(0, top) for _ in range(3)) for _ in range(n)],
                fault_retry=rng.choice([0, 0, 1, 2, 7, 40]),
                input_sync=rng.choice([0, 0, 2, 3]))


def random_plan(rng, channels, cycles, resets=True):
    """A :class:`DisturbancePlan` drawn as ``tests/test_invariants.py``'s ``plans``."""
    def ch():
        return rng.randrange(channels)

    def t():
        return rng.randrange(cycles)

    return DisturbancePlan(
        bursts=[(ch(), t(), rng.randint(1, 400)) for _ in range(rng.randint(0, 25))],
        stuck=[(ch(), t()) for _ in range(rng.randint(0, 3))],
        chatter=[(ch(), t(), rng.randint(1, 500), rng.uniform(0.05, 0.6))
                 for _ in range(rng.randint(0, 3))],
        background=None if rng.random() < 0.5 else (rng.uniform(0.0005, 0.02),
                                                     rng.uniform(0.003, 0.2)),
        resets=[(t(), rng.randint(1, 3)) for _ in range(rng.randint(0, 4))] if resets else [],
        seed=rng.randrange(1 << 16))


def _latency(rng):
    return rng.randint(1, 30) if rng.random() < 0.5 else (rng.randint(1, 10),
                                                          rng.randint(10, 40))


@dataclass
class CampaignRun:
    """One run of the campaign: what ran, on what, for how long."""

    name: str
    engine: str          # "rtl+model", "model" or "rtl (pso)"
    cycles: int
    seconds: float
    params: dict = field(repr=False, default_factory=dict)


@dataclass
class Campaign:
    """The merged coverage of a campaign and its runs."""

    coverage: CoreCoverage
    runs: list

    @property
    def cycles(self):
        return sum(r.cycles for r in self.runs)

    @property
    def seconds(self):
        return sum(r.seconds for r in self.runs)


def _external(cov, runs, rng, name, cycles, on_rtl, offchip=False):
    params = random_params(rng)
    oob, rst = plan_masks(random_plan(rng, params["channels"], cycles), params["channels"],
                          cycles)
    latency, seed, p_improved = _latency(rng), rng.randrange(1000), rng.random()
    one = CoreCoverage()
    t0 = time.perf_counter()
    if offchip:
        # the tuner answers tunes across the chip's resets; the bounds assume it does not
        run_external(params, oob, rst, latency=latency, seed=seed, p_improved=p_improved,
                     tuner_resets=False, check_bounds=False, coverage=one)
    elif on_rtl:
        run_external(params, oob, rst, latency=latency, seed=seed, p_improved=p_improved,
                     coverage=one)
    else:
        run_model(params, oob, rst, latency=latency, seed=seed, p_improved=p_improved,
                  coverage=one)
    runs.append(CampaignRun(name, "rtl+model" if on_rtl or offchip else "model", cycles,
                            time.perf_counter() - t0, params))
    cov.merge(one)


def _pso(cov, runs, rng, name, pso, cycles):
    params = dict(channels=3, pid_blocks=2, t_o=6, settle=2, max_retunes=2,
                  initial_gains=[(3, 3, 3), (8, 8, 8), (12, 1, 5)])
    tables = [Bowl(4, center=tuple(rng.randrange(16) for _ in range(3))).table
              for _ in range(3)]
    # one channel stuck (tuned max_retunes times, then faulted), bursts on the others
    plan = DisturbancePlan(stuck=[(rng.randrange(3), rng.randrange(40))],
                           bursts=[(rng.randrange(3), rng.randrange(cycles), rng.randint(20, 400))
                                   for _ in range(6)],
                           resets=[(rng.randrange(cycles // 2, cycles), 1)],
                           seed=rng.randrange(1 << 16))
    oob, rst = plan_masks(plan, 3, cycles)
    one = CoreCoverage()
    t0 = time.perf_counter()
    run_pso(params, dict(pso, seed=rng.randrange(1, 65536)),
            lambda c, k: int(tables[c][k]), oob, rst, latency=rng.randint(1, 6), coverage=one)
    runs.append(CampaignRun(f"pso {name}", "rtl (pso)", cycles, time.perf_counter() - t0,
                            dict(params, pso=pso)))
    cov.merge(one)


def run_campaign(seed=2024, random_runs=60, rtl_runs=6, offchip_runs=3, cycles=2000,
                 pso_cycles=2500, pso_variants=None):
    """Run the campaign (module docstring) and return its :class:`Campaign`.

    Parameters
    ----------
    seed : int
        Seed of every draw.
    random_runs, rtl_runs : int
        Random configurations, of which the first ``rtl_runs`` on the RTL (in lockstep with
        the model), the others on the model alone.
    offchip_runs : int
        Random configurations with an off-chip tuner that is not reset (on the RTL).
    cycles, pso_cycles : int
        Cycles per random run and per PSO run.
    pso_variants : iterable of str, optional
        Keys of :data:`PSO_VARIANTS` to run (default all).

    Returns
    -------
    Campaign
    """
    rng = random.Random(seed)
    cov, runs = CoreCoverage(), []
    for k in range(random_runs):
        _external(cov, runs, rng, f"random {k}", cycles, k < rtl_runs)
    for k in range(offchip_runs):
        _external(cov, runs, rng, f"off-chip tuner {k}", cycles, True, offchip=True)
    for name in (PSO_VARIANTS if pso_variants is None else pso_variants):
        _pso(cov, runs, rng, name, PSO_VARIANTS[name], pso_cycles)
    return Campaign(cov, runs)
