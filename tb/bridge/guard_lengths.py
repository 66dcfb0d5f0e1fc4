"""Per-channel guard lengths of the live experiment (issue 13).

The live experiment's settle guard counts quiet ticks of the tuned channel's own sample clock.
One count does not suit every plant: the thermal channel's loop, after the guard that suits the
motor and the gyroscope (200 quiet ticks), is still 0.5-1.6 mV short of rest, inside its 3.4 mV
guard band where the comparator cannot see it, and its late-weighted counts (an error bit late
in a small or stress window weighs 16-32) read that residual as a different candidate. The
core therefore takes a factor per channel (``SwarmPidCore(live_experiment=
{"channel_guard_shifts": ...})``), and the model's live loop the same factor per plant.

400 quiet ticks (time-out 4000) for the thermal channel were chosen on seeds 1..10 (preset
``field``, objective ``small-late3-x2``, ``benchmarks/bench_live_tuning.py``) and give 0.90 /
0.90 / 1.00 of its live tunes within 1.10 of the optimum from reset / (15,15,15) / random
starts on seeds 21..40, against 0.75 / 0.60 / 0.50 with 200, at ~1.5x the plant time.
"""

__all__ = ["CHANNEL_GUARD_SHIFTS", "channel_guard_shifts"]

#: Channel presets whose guards are ``2 ** shift`` times longer, quiet ticks and time-out;
#: every other channel (``tf:`` plants included) 0.
CHANNEL_GUARD_SHIFTS = {"thermal": 1}


def channel_guard_shifts(channels):
    """The ``channel_guard_shifts`` of ``channels``: preset names, or channel objects (built
    channels are not presets: 0).

    >>> channel_guard_shifts(("motor", "thermal", "gyro"))
    (0, 1, 0)
    """
    return tuple(CHANNEL_GUARD_SHIFTS.get(c, 0) if isinstance(c, str) else 0 for c in channels)
