"""Fault injection for the mixed-signal bridge (reliability studies).

Nothing here changes the chip or its models: faults are testbench-side replacements of parts of
a channel's analog path. Component mismatch, the other reliability study, is
:mod:`tb.studies.mismatch`.

Faults (:class:`Fault`, applied by :class:`FaultyChannel`)
----------------------------------------------------------
``comparator_high`` / ``comparator_low``
    The channel's disturbance (window) comparator output is stuck at 1 / 0 from the fault's
    tick on; the loop itself is healthy.
``sensor_open``
    The sensor path opens: ``v_meas`` (the AFE output that the PID, the comparator and the 1-bit
    fitness sensors all see) sticks at ``value`` volts (0 V: pulled to ground, 5 V: pulled to
    the supply). The plant keeps running, driven by whatever the PID makes of the wrong
    measurement.
``clear``
    Remove every fault of the channel (the comparator and sensor are healthy again).

A fault is scheduled like a plant disturbance, as a bridge
:class:`~tb.bridge.mixed_signal.Event` whose ``scenario`` is the :class:`Fault`:
``Event(tick, channel, Fault("comparator_high"))``. The bridge wakes at the event and calls the
channel's ``set_scenario`` with it, which :class:`FaultyChannel` intercepts. Plant
disturbances (named scenarios, dicts) pass through.

:meth:`MixedSignalBridge.run` builds its :class:`~tb.bridge.analog_channel.AnalogChannel` objects
itself at the start of every run; :func:`run_with_channels` runs a bridge with
:class:`FaultyChannel` (or another class) through its ``channel_factory`` argument.

Plants that go unstable
-----------------------
:func:`unstable_channel` is the plant ``1/(s + 1)^3`` (ultimate gain 8) with the default gain
ranges of :func:`tb.studies.plants.tf_channel` (top Kp code = 2 x Ziegler-Nichols = 1.2 Ku):
577 of the 4096 candidates make the linear loop unstable, and the loop then runs into the PID's
rails.
"""

import copy
from dataclasses import dataclass

import numpy as np

from tb.bridge.analog_channel import AnalogChannel, hold_controller
from tb.studies.plants import tf_channel

__all__ = ["Fault", "FAULT_KINDS", "FaultyChannel", "run_with_channels", "unstable_channel"]

#: The fault kinds :class:`FaultyChannel` understands.
FAULT_KINDS = ("comparator_high", "comparator_low", "sensor_open", "clear")


@dataclass(frozen=True)
class Fault:
    """A fault of one channel's analog path (see the module docstring).

    Parameters
    ----------
    kind : str
        One of :data:`FAULT_KINDS`.
    value : float
        ``sensor_open``: the voltage ``v_meas`` sticks at (0..5 V). Ignored otherwise.
    """

    kind: str
    value: float = 0.0

    def __post_init__(self):
        if self.kind not in FAULT_KINDS:
            raise ValueError(f"Fault kind must be one of {', '.join(FAULT_KINDS)}, "
                             f"not {self.kind!r}")
        if self.kind == "sensor_open" and not 0.0 <= float(self.value) <= 5.0:
            raise ValueError(f"Fault value must be a voltage in 0..5 V, not {self.value!r}")


class _StuckOutputPlant:
    """A plant whose measured output reads ``value`` volts whatever the physics does."""

    def __init__(self, plant, value):
        self._plant = plant
        self._value = float(value)

    def output_map(self, y):
        return np.full(np.shape(y), self._value)

    def __getattr__(self, name):
        return getattr(self._plant, name)


class FaultyChannel(AnalogChannel):
    """An :class:`~tb.bridge.analog_channel.AnalogChannel` into which faults can be injected.

    Faults arrive through :meth:`set_scenario` (a bridge event) or :meth:`inject`. Without a
    fault it behaves exactly like its base class. The healthy comparator keeps running behind
    a stuck output (so "at rest" is judged on the real loop, as the base class does).

    Attributes
    ----------
    comparator_stuck : int or None
        The stuck comparator value, or None (healthy).
    sensor_stuck : float or None
        The voltage ``v_meas`` is stuck at, or None (healthy).
    history : list of (tick, Fault)
        Faults applied, with the tick of the channel when they were.
    """

    def __init__(self, evaluator, **kwargs):
        self.comparator_stuck = None
        self.sensor_stuck = None
        self.history = []
        super().__init__(evaluator, **kwargs)
        self._true_oob = self.out_of_band

    # -- faults ---------------------------------------------------------------------------------

    def inject(self, fault):
        """Apply ``fault`` (a :class:`Fault`) from now on."""
        if not isinstance(fault, Fault):
            raise TypeError(f"FaultyChannel fault must be a Fault, not {fault!r}")
        self.history.append((self.tick, fault))
        if self.comparator_stuck is not None:
            self.out_of_band = self._true_oob
        if fault.kind == "clear":
            self.comparator_stuck = None
            self.sensor_stuck = None
        elif fault.kind == "comparator_high":
            self.comparator_stuck = 1
        elif fault.kind == "comparator_low":
            self.comparator_stuck = 0
        else:
            self.sensor_stuck = float(fault.value)
        self.loop = self._loop_for(self.scenario)
        if self.sensor_stuck is not None:
            self.v_meas = self.sensor_stuck
        self._true_oob = self.out_of_band
        if self.comparator_stuck is not None:
            self.out_of_band = self.comparator_stuck
        self.at_rest = False

    def set_scenario(self, scenario):
        if isinstance(scenario, Fault):
            self.inject(scenario)
        else:
            super().set_scenario(scenario)

    def _loop_for(self, scenario):
        stuck = getattr(self, "sensor_stuck", None)
        if stuck is None:
            return super()._loop_for(scenario)
        key = ("sensor_open", stuck, repr(scenario))
        if key not in self._loops:
            loop = copy.copy(super()._loop_for(scenario))
            loop.plant = _StuckOutputPlant(loop.plant, stuck)
            self._loops[key] = loop
        return self._loops[key]

    def advance(self, ticks, record=None):
        stuck = self.comparator_stuck
        if stuck is not None:
            self.out_of_band = self._true_oob
        out = super().advance(ticks, record)
        if stuck is not None:
            self._true_oob = self.out_of_band
            self.out_of_band = stuck
            if out is not None:
                vm, e, u, oob = out
                out = (vm, e, u, np.full_like(oob, stuck))
        return out

    def true_v_meas(self):
        """What a healthy sensor would read now (the plant's real output), in V."""
        healthy = AnalogChannel._loop_for(self, self.scenario)
        hold = hold_controller(self.channel.rails)
        res = healthy.simulate(hold, self.v_ref, 1, x0=self.x, p_prev=self.p_prev,
                               controller_state=np.array([[self.u]]), store=("v_meas",))
        return float(res.v_meas[0, 0])


def run_with_channels(bridge, channel_class=FaultyChannel, **run_kwargs):
    """``bridge.run(**run_kwargs)`` with the analog channels built as ``channel_class``.

    Parameters
    ----------
    bridge : tb.bridge.mixed_signal.MixedSignalBridge
    channel_class : callable
        ``channel_class(evaluator)`` must return an
        :class:`~tb.bridge.analog_channel.AnalogChannel`; it is the run's ``channel_factory``.
    **run_kwargs
        The other arguments of :meth:`MixedSignalBridge.run`.

    Returns
    -------
    tb.bridge.mixed_signal.BridgeRun
    """
    return bridge.run(channel_factory=channel_class, **run_kwargs)


def unstable_channel():
    """``1/(s + 1)^3`` as a channel (:func:`tb.studies.plants.tf_channel` rules: step 0 -> 1, window
    12 s, Kp up to 9.6 = 1.2 x the ultimate gain 8, Ki up to 3.2 /s, Kd up to 4.35 s)."""
    return tf_channel([1.0], [1.0, 3.0, 3.0, 1.0], name="lag3")
