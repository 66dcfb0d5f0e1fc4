"""Random stimulus for the core's invariant runs: comparator disturbances and reset pulses.

A :class:`DisturbancePlan` describes what the N comparators (``out_of_band``) do and when the
chip is reset; :func:`plan_masks` turns it into one mask and one reset flag per cycle, the
input of :func:`tb.verif.core_runs.run_external` and its siblings. ``tests/test_invariants.py``
draws plans with hypothesis.
"""

import random
from dataclasses import dataclass, field

__all__ = ["DisturbancePlan", "plan_masks"]


@dataclass
class DisturbancePlan:
    """A disturbance sequence for the N comparators (out_of_band), and reset pulses.

    Attributes
    ----------
    bursts : list of (channel, start, length)
        Disturbances that clear after ``length`` cycles.
    stuck : list of (channel, start)
        Disturbances that never clear.
    chatter : list of (channel, start, length, p)
        A comparator that toggles at random (probability ``p`` per cycle) for a while.
    background : (p_on, p_off) or None
        Random bursts on every channel: off -> on with ``p_on`` per cycle, on -> off with
        ``p_off``.
    resets : list of (cycle, length)
        Reset pulses.
    seed : int
        Seed of the random parts.
    """

    bursts: list = field(default_factory=list)
    stuck: list = field(default_factory=list)
    chatter: list = field(default_factory=list)
    background: tuple = None
    resets: list = field(default_factory=list)
    seed: int = 0


def plan_masks(plan, channels, cycles):
    """``(out_of_band per cycle, reset per cycle)`` lists for ``plan``."""
    rng = random.Random(plan.seed)
    full = (1 << channels) - 1
    masks = [0] * cycles
    if plan.background is not None:
        p_on, p_off = plan.background
        state = 0
        for t in range(cycles):
            for c in range(channels):
                if (state >> c) & 1:
                    if rng.random() < p_off:
                        state &= ~(1 << c)
                elif rng.random() < p_on:
                    state |= 1 << c
            masks[t] = state
    for c, start, length in plan.bursts:
        for t in range(max(0, start), min(cycles, start + length)):
            masks[t] |= 1 << (c % channels)
    for c, start in plan.stuck:
        for t in range(max(0, start), cycles):
            masks[t] |= 1 << (c % channels)
    for c, start, length, p in plan.chatter:
        bit = 1 << (c % channels)
        for t in range(max(0, start), min(cycles, start + length)):
            if rng.random() < p:
                masks[t] ^= bit
    resets = [False] * cycles
    for start, length in plan.resets:
        for t in range(max(0, start), min(cycles, start + length)):
            resets[t] = True
    return [x & full for x in masks], resets
