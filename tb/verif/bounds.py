"""The bounds the core's run-time monitor checks: service, hold and queue times, tuner latency.

With N channels, M blocks, the control box's ``t_o`` (ticks), ``max_retunes`` R, sample divider
d (clock cycles per tick, the largest of the channels) and a tuner that answers ``done`` exactly
L cycles after ``start`` (at most L), in cycles (derivation in :func:`hold_bound`)::

    Q = 1 + (M - 1)(L + 2)                          QUEUED cycles of one block, at most
      (T tuners: 1 + ceil((M - T)/T)(L + 2) + (T - 1), :func:`queue_bound`)
    H = 2 + (R + 1) t_o d + R (Q + L + 1)           cycles a block holds one channel, at most
    D = waiting_bound(N, M, H)                      cycles a requesting channel waits, at most
      = (H + 1) ceil((N - 1)/M) + [(N - 1) % M == 0]     (M < N)

For the on-chip PSO tuner, L is at most ``13 P + 30 P (I - 1) + 1 + P I E`` with E the cycles
from an ``eval_start`` to its ``fitness_valid`` (:func:`pso_latency_bound`); with the fitness
accumulator (window W ticks) ``E <= W d + 1`` (:func:`accumulator_latency`).

:class:`~tb.verif.invariants.CoreMonitor` checks D, H and Q every cycle
(``tests/test_invariants.py`` also shows them reached).
"""

from hdl.allocator import waiting_bound
from hdl.pso_tuner import CYCLES_INIT_PARTICLE, CYCLES_UPDATE_PARTICLE

__all__ = ["queue_bound", "hold_bound", "service_bound", "pso_latency_bound",
           "accumulator_latency"]


def queue_bound(pid_blocks, tuner_latency, tuners=1):
    """Q: the longest a block stays QUEUED (cycles): ``1 + (M - 1)(L + 2)`` with one tuner.

    One tuner serves the FIFO in order; each block ahead costs at most one tune of L cycles
    plus the two cycles between a ``done`` and the next ``start`` (the block leaves TUNING in
    the cycle after ``done``, the next grant is in that cycle and ``start`` one later). Exact
    for T = 1 (reached).

    With T tuners (:class:`~hdl.control_box.ControlBox` ``tuners``), ``1 + ceil((M - T)/T)
    (L + 2) + (T - 1)``: of the M - 1 other blocks, T - 1 can hold tuners without delaying a
    block at all, the others are served T at a time, each round one tuner period L + 2 long;
    the control box grants one block per cycle, so tuners that come free in the same cycle
    cost up to T - 1 cycles more. For T > 1 an upper bound: ``tests/test_control_box_tuners.py``
    checks that no run exceeds it and reports the largest wait seen.
    """
    m, t, l2 = pid_blocks, tuners, tuner_latency + 2
    if t == 1:
        return 1 + (m - 1) * l2
    return 1 + -(-(m - t) // t) * l2 + (t - 1)


def hold_bound(t_o, max_retunes, pid_blocks, tuner_latency, sample_div=1, tuners=1):
    """H: the longest a block holds one channel (cycles its ``busy`` is high, assign to
    release inclusive).

    Derivation (cycle a = the allocator's ``assign``; the control box is still IDLE in it)::

        1                    the assign cycle
      + (R + 1) * t_o * d    R + 1 ACTIVE spells of at most t_o ticks each (the t_o-th tick
                             of a spell comes at most t_o * d cycles after it began)
      + R * Q                R waits in QUEUED
      + R * (L + 1)          R spells of TUNING: from the cycle of ``start`` to ``done``
      + 1                    the release cycle (IDLE with ``release``; ``busy`` still high)

    The last ACTIVE spell ends with the fault release (the channel never settled); a settled
    channel is released earlier. It is reached exactly for M = 1, d = 1 by a channel that never
    settles (``tests/test_invariants.py``).
    """
    q = queue_bound(pid_blocks, tuner_latency, tuners)
    return 2 + (max_retunes + 1) * t_o * sample_div + max_retunes * (q + tuner_latency + 1)


def service_bound(channels, pid_blocks, t_o, max_retunes, tuner_latency, sample_div=1,
                  tuners=1):
    """D: the longest a requesting channel waits for a block (cycles), the allocator's
    :func:`~hdl.allocator.waiting_bound` with the control box's hold time
    :func:`hold_bound` (with T tuners, the hold time's queue waits are T-tuner ones)."""
    h = hold_bound(t_o, max_retunes, pid_blocks, tuner_latency, sample_div, tuners)
    return waiting_bound(channels, pid_blocks, h)


def pso_latency_bound(particles, iterations, eval_latency, memo_bits=0, eval_budget=0,
                      local_dirs=0, local_steps=1):
    """Longest ``start`` -> ``done`` time L (cycles) of the on-chip PSO tuner.

    ``13 P + 30 P (I - 1) + 1 + X E + S``: 13 cycles per particle of iteration 0, 30 per
    particle update, one ``done`` cycle (the tuner's own cycles, :attr:`PsoResult.cycles` with
    every slot evaluated), plus ``E = eval_latency`` cycles from each ``eval_start`` to its
    ``fitness_valid`` for ``X = P I`` experiments (``min(P I, eval_budget)`` with a budget), plus
    ``S = 2**memo_bits`` for the memo's invalidation sweep when there is a memo (an upper bound:
    the sweep overlaps the baseline). ``skip_unmoved``, ``stall_iterations``, memo hits and the
    budget only shorten a tune. With the fitness accumulator, ``E <= W d + 1``
    (:func:`accumulator_latency`). Measured equal on the RTL without memo and budget
    (``tests/test_invariants.py``).

    The local phase (``local_dirs`` > 0, which needs a budget) adds 1 cycle to begin and 3 per
    neighbour tried, at most ``(eval_budget + 1) (local_dirs local_steps + 1)`` of them
    (:attr:`~hdl.pso_tuner.PsoConfig.max_slots`: every move costs an experiment), and the
    experiments are then bounded by ``eval_budget`` alone (the swarm's share may be cut short by
    ``swarm_budget`` and the rest spent locally). The coverage campaign's local-phase runs
    (:mod:`tb.verif.coverage_campaign`) found the swarm-only bound one cycle short there.
    """
    p, i = particles, iterations
    experiments = p * i if not eval_budget else min(p * i, eval_budget)
    sweep = (1 << memo_bits) if memo_bits else 0
    local = 0
    if local_dirs:
        experiments = eval_budget
        local = 1 + 3 * (eval_budget + 1) * (local_dirs * local_steps + 1)
    return (CYCLES_INIT_PARTICLE * p + CYCLES_UPDATE_PARTICLE * p * (i - 1) + 1 + local
            + experiments * eval_latency + sweep)


def accumulator_latency(window, sample_div=1):
    """Longest ``eval_start`` -> ``fitness_valid`` time of the fitness accumulator: the window
    opens in the next cycle and counts W ticks, d cycles apart, the last one at most ``W d``
    cycles after ``eval_start``; ``valid`` follows in the next cycle. Exact for d = 1."""
    return window * sample_div + 1
