"""Fault injection and component mismatch for the mixed-signal bridge (reliability studies).

Nothing here changes the chip or its models: faults are testbench-side replacements of parts of
a channel's analog path, and mismatch is a differently drawn :class:`~analog_models.pid_circuit.
PidCircuit` behind the same :class:`~tb.bridge.evaluation.Evaluator` interface.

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

A fault is scheduled like a plant disturbance, as a bridge :class:`~tb.bridge.mixed_signal.Event` whose
``scenario`` is the :class:`Fault`: ``Event(tick, channel, Fault("comparator_high"))``. The
bridge wakes at the event and calls the channel's ``set_scenario`` with it, which
:class:`FaultyChannel` intercepts. Plant disturbances (named scenarios, dicts) pass through.

:meth:`MixedSignalBridge.run` builds its :class:`~tb.bridge.analog_channel.AnalogChannel` objects
itself at the start of every run; :func:`run_with_channels` runs a bridge with
:class:`FaultyChannel` (or another class) through its ``channel_factory`` argument (for an
older bridge without it, by swapping the class :mod:`tb.bridge.mixed_signal` instantiates during the run).

Plants that go unstable
-----------------------
:func:`unstable_channel` is the plant ``1/(s + 1)^3`` (ultimate gain 8) with the default gain
ranges of :func:`tb.studies.tuning.tf_channel` (top Kp code = 2 x Ziegler-Nichols = 1.2 Ku): 577 of the
4096 candidates make the linear loop unstable, and the loop then runs into the PID's rails.

Component mismatch (:class:`MismatchedEvaluator`)
-------------------------------------------------
One Monte Carlo sample is one chip: the unit elements of the two resistor banks (Kp's R2, Ki's
Ri) get a relative sigma ``r_sigma``, those of the capacitor bank (Kd's Cd) ``c_sigma``, and the
four op-amps (P, I, D, summer) input offsets drawn from N(0, ``offset_sigma``). The
:class:`~tb.bridge.evaluation.Evaluator` closed loop uses the linear state space of the PID circuit,
which leaves offsets out; :class:`OffsetController` adds them exactly (for ideal op-amps inside
the rails, the equations of :class:`~analog_models.pid_circuit.PidSimulator`)::

    dv_ci/dt = Ki e - k_int vos_i                     (k_int = Ki / alpha)
    dv_cd/dt = (e - vos_d - v_cd) / tau_d
    u = (Kp + N) e + v_ci - N v_cd + u_os,
    u_os = (3 + G_d) vos_s - (1 + Kp) vos_p - vos_i - G_d (1 + N_d) vos_d

as a constant third state (held at 1 by its state limits). The integrator sees the error
through the divider ``alpha``, so its offset acts like an error of ``vos_i / alpha``: integral
action drives the loop towards ``e = vos_i / alpha`` instead of 0 (until the integrator
saturates at its rail).
"""

import contextlib
import copy
import inspect
from dataclasses import dataclass, field

import numpy as np

from analog_models.banks import SwitchedCapacitorBank
from analog_models.closed_loop import BatchedController
from tb.bridge.analog_channel import AnalogChannel, _hold_controller as _hold
from tb.bridge.evaluation import Evaluator, circuit_for

__all__ = ["Fault", "FAULT_KINDS", "FaultyChannel", "run_with_channels", "unstable_channel",
           "OffsetController", "MismatchedEvaluator", "draw_chip", "MISMATCH", "nominal_design",
           "mismatch_sample", "monte_carlo", "summarize"]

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
        hold = _hold(self.channel.rails)
        res = healthy.simulate(hold, self.v_ref, 1, x0=self.x, p_prev=self.p_prev,
                               controller_state=np.array([[self.u]]), store=("v_meas",))
        return float(res.v_meas[0, 0])


def _run_accepts_factory(bridge):
    try:
        return "channel_factory" in inspect.signature(bridge.run).parameters
    except (TypeError, ValueError):
        return False


def run_with_channels(bridge, channel_class=FaultyChannel, **run_kwargs):
    """``bridge.run(**run_kwargs)`` with the analog channels built as ``channel_class``.

    ``channel_class(evaluator)`` must return an :class:`~tb.bridge.analog_channel.AnalogChannel`.
    :meth:`MixedSignalBridge.run` takes it as its ``channel_factory``; a bridge without that
    hook gets the name ``AnalogChannel`` in :mod:`tb.bridge.mixed_signal` replaced during the run.
    """
    if _run_accepts_factory(bridge):
        return bridge.run(channel_factory=channel_class, **run_kwargs)
    import tb.bridge.mixed_signal as bridge_module
    with _patched(bridge_module, "AnalogChannel", channel_class):
        return bridge.run(**run_kwargs)


@contextlib.contextmanager
def _patched(module, name, value):
    old = getattr(module, name)
    setattr(module, name, value)
    try:
        yield
    finally:
        setattr(module, name, old)


def unstable_channel():
    """``1/(s + 1)^3`` as a channel (:func:`tb.studies.tuning.tf_channel` rules: step 0 -> 1, window
    12 s, Kp up to 9.6 = 1.2 x the ultimate gain 8, Ki up to 3.2 /s, Kd up to 4.35 s)."""
    from tb.studies.tuning import tf_channel
    return tf_channel([1.0], [1.0, 3.0, 3.0, 1.0], name="lag3")


# ------------------------------------------------------------------------------------------
# Component mismatch

class OffsetController(BatchedController):
    """The ideal-op-amp PID circuit with op-amp offsets: a third, constant state (see the
    module docstring). ``equilibrium_state`` keeps that state at 1 and charges the integrator
    so that ``u = u0`` at ``e = 0`` (the D capacitor at its offset equilibrium)."""

    def __init__(self, A, B, C, D, u_min, u_max, x_min, x_max, v_cd_rest):
        super().__init__(A, B, C, D, u_min, u_max, x_min, x_max)
        self.v_cd_rest = np.asarray(v_cd_rest, float)

    def equilibrium_state(self, u0):
        b = self.batch
        u0 = np.broadcast_to(np.asarray(u0, float), (b,))
        x = np.zeros((b, 3))
        x[:, 1] = self.v_cd_rest
        x[:, 2] = 1.0
        # u = C0 v_ci + C1 v_cd + C2 (C0 = 1) at e = 0
        x[:, 0] = (u0 - self.C[:, 1] * x[:, 1] - self.C[:, 2]) / self.C[:, 0]
        return np.clip(x, self.x_min, self.x_max)


def _offset_controllers(circuit, codes):
    """:class:`OffsetController` for ``codes`` (b, 3) on ``circuit`` (ideal op-amps)."""
    A, B, C, D = circuit.state_space(codes)
    p = circuit._params(codes)
    vos_p, vos_i, vos_d, vos_s = circuit.offsets
    gd = circuit.derivative_summer_gain
    has_d = p["has_d"]
    tau = np.where(has_d, p["tau_d"], 1.0)
    n_d = p["n_hf"]
    b = A.shape[0]
    A3 = np.zeros((b, 3, 3))
    A3[:, :2, :2] = A
    A3[:, 0, 2] = -p["k_int"] * vos_i
    A3[:, 1, 2] = np.where(has_d, -vos_d / tau, 0.0)
    B3 = np.zeros((b, 3, 1))
    B3[:, :2] = B
    C3 = np.zeros((b, 1, 3))
    C3[:, :, :2] = C
    C3[:, 0, 2] = ((3.0 + gd) * vos_s - (1.0 + p["kp"]) * vos_p - vos_i
                   - gd * (1.0 + n_d) * vos_d)
    lo, hi = circuit.state_limits()
    x_min = np.concatenate([lo, [1.0]])
    x_max = np.concatenate([hi, [1.0]])
    return OffsetController(A3, B3, C3, D, circuit.rails[0], circuit.rails[1], x_min, x_max,
                            np.where(has_d, -vos_d, 0.0))


@dataclass
class MismatchedEvaluator(Evaluator):
    """An :class:`~tb.bridge.evaluation.Evaluator` whose PID circuit is one Monte Carlo chip.

    Extra parameters (besides those of :class:`Evaluator`)
    ------------------------------------------------------
    r_sigma : float
        Relative sigma of every unit resistor of the Kp and Ki banks (0..0.2).
    c_sigma : float
        Relative sigma of every unit capacitor of the Kd bank (0..0.2).
    offsets : sequence of 4 float, optional
        Input offsets (V) of the P, I, D and summer op-amps. Default: drawn from
        N(0, ``offset_sigma``) with ``seed``.
    offset_sigma : float
        Sigma of the drawn offsets (V).
    seed : int or tuple of int
        Seed of this chip's draws (banks and offsets), anything
        :func:`numpy.random.default_rng` takes.

    With every sigma 0 and no offsets it is exactly :class:`Evaluator`.
    """

    r_sigma: float = 0.0
    c_sigma: float = 0.0
    offsets: object = None
    offset_sigma: float = 0.0
    seed: int = 0
    drawn: dict = field(default=None, init=False, repr=False)

    def __post_init__(self):
        super().__post_init__()
        if self.controller != "circuit":
            raise ValueError("MismatchedEvaluator needs controller='circuit'")
        rng = np.random.default_rng(self.seed)
        g_circuit, g_cap, g_off = rng.spawn(3)
        if self.offsets is None:
            offsets = g_off.normal(0.0, self.offset_sigma, 4) if self.offset_sigma else [0.0] * 4
        else:
            offsets = self.offsets
        offsets = np.clip(np.asarray(offsets, float), -0.1, 0.1)
        circuit = circuit_for(self.channel, self.gain_bits, mismatch_sigma=self.r_sigma,
                              rng=g_circuit, offsets=offsets)
        nominal_cd = circuit.cd_bank
        circuit.cd_bank = SwitchedCapacitorBank(
            self.gain_bits, nominal_cd.unit, r_switch=circuit.r_switch,
            mismatch_sigma=self.c_sigma, rng=g_cap)
        self.circuit = circuit
        self.drawn = {"offsets": offsets.tolist()}

    @property
    def has_offsets(self):
        return bool(np.any(self.circuit.offsets != 0.0))

    def controllers(self, codes):
        codes = np.atleast_2d(np.asarray(codes, dtype=int))
        if not self.has_offsets:
            return super().controllers(codes)
        return _offset_controllers(self.circuit, codes)

    def equivalent_error_offset(self):
        """``vos_i / alpha``: the error the integrator holds the loop at (V)."""
        return float(self.circuit.offsets[1] / self.circuit.integrator_attenuation)


def draw_chip(names, seed, r_sigma=0.05, c_sigma=0.10, offset_sigma=2e-3, window_ticks=250):
    """One Monte Carlo chip: a :class:`MismatchedEvaluator` per channel name.

    Each channel's PID block is a separate instance (its own seed), as the paper's chip has one
    PID circuit per block and a channel is served by whichever block is free.
    """
    return [MismatchedEvaluator(name, window_ticks=window_ticks, r_sigma=r_sigma,
                                c_sigma=c_sigma, offset_sigma=offset_sigma,
                                seed=(int(seed), i))
            for i, name in enumerate(names)]


# ------------------------------------------------------------------------------------------
# Monte Carlo over mismatch, with and without retuning

#: The study's default spread: 5 % unit resistors, 10 % unit capacitors, 2 mV op-amp offsets.
MISMATCH = dict(r_sigma=0.05, c_sigma=0.10, offset_sigma=2e-3)


def nominal_design(name, window_ticks=250):
    """The codes a nominal (mismatch-free) chip settles on for channel ``name``: the
    exhaustive optimum of its replica fitness table, and that table."""
    from analog_models.channels import all_codes
    ev = Evaluator(name, window_ticks=window_ticks)
    table = ev.table()
    best = tuple(int(c) for c in all_codes(ev.gain_bits)[int(np.argmin(table))])
    return best, ev


def _loop_figures(ev, codes, long_windows):
    """Step experiment of ``codes`` (list of triples) on ``ev``'s circuit, run for
    ``long_windows`` windows: per code, IAE and final error of the first window (the chip's
    step experiment), the error at the end, whether the loop is stable (bounded, its output
    moving by less than the comparator band over the last window) and whether it ended inside
    the band (10 % of the step)."""
    ch = ev.channel
    n = ch.n_steps
    ctrl = ev.controllers(np.array(codes))
    res = ev.loop.step(ctrl, ch.v_final, n * long_windows, v_initial=ch.v_initial,
                       store=("v_meas", "e", "u"))
    band = 0.1 * abs(ch.v_final - ch.v_initial)
    lo, hi = ev.circuit.rails
    out = []
    for k in range(len(codes)):
        vm, e, u = res.v_meas[k], res.e[k], res.u[k]
        finite = bool(np.all(np.isfinite(vm)) and np.all(np.isfinite(u)))
        last = vm[-n:]
        out.append({
            "iae": float(np.abs(e[:n]).sum() * ch.dt),
            "final_error": float(e[n - 1]),
            "long_error": float(e[-1]),
            "long_ptp": float(last.max() - last.min()),
            "railed": bool(u[-1] >= hi - 1e-9 or u[-1] <= lo + 1e-9),
            "finite": finite,
            # bounded and quiet over the last window (no growing or sustained oscillation)
            "stable": finite and float(last.max() - last.min()) < band,
            # and settled inside the comparator band (what the chip would call "not disturbed")
            "in_band": finite and abs(float(e[-1])) < band,
        })
    return out


def mismatch_sample(name, seed, design_codes, *, r_sigma=0.05, c_sigma=0.10, offset_sigma=2e-3,
                    window_ticks=250, pso=None, long_windows=5, index=0):
    """One Monte Carlo chip for channel ``name``: the nominal design's codes on the mismatched
    circuit ("without retuning"), and the PSO tuner re-optimising on that circuit's replica
    fitness table from those codes ("with retuning", do-no-harm baseline = the design codes).

    Returns a dict: ``channel``, ``seed``, ``offsets`` (V), ``design``/``retuned``/``optimum``
    codes and fitness, and :func:`_loop_figures` of the design and retuned codes.
    """
    from analog_models.channels import all_codes
    from hdl.pso_tuner import PsoTunerModel, pso_preset
    ev = MismatchedEvaluator(name, window_ticks=window_ticks, r_sigma=r_sigma, c_sigma=c_sigma,
                             offset_sigma=offset_sigma, seed=(int(seed), int(index)))
    table = ev.table()
    b = ev.gain_bits
    params = pso_preset("paper-skip", seed=1) if pso is None else dict(pso)
    result = PsoTunerModel(gain_bits=b, **params).run(table.reshape((1 << b,) * 3),
                                                      tuple(design_codes))
    opt = tuple(int(c) for c in all_codes(b)[int(np.argmin(table))])
    figs = _loop_figures(ev, [tuple(design_codes), result.codes], long_windows)
    return {
        "channel": name, "seed": int(seed), "offsets": ev.drawn["offsets"],
        "equivalent_offset": ev.equivalent_error_offset(),
        "design": tuple(design_codes), "retuned": result.codes, "optimum": opt,
        "f_design": int(table[ev.index(np.array(design_codes))]),
        "f_retuned": int(result.fitness), "f_optimum": int(table.min()),
        "improved": bool(result.improved), "evals": int(result.evals_actual),
        "without": figs[0], "with": figs[1],
    }


def monte_carlo(names=("motor", "thermal", "gyro"), samples=200, first_seed=0, jobs=1,
                **kwargs):
    """:func:`mismatch_sample` for ``samples`` chips and every channel; ``jobs`` processes.

    Returns ``(designs, rows)``: per channel the nominal design (codes, fitness, IAE), and one
    row per (chip, channel).
    """
    designs = {}
    for i, name in enumerate(names):
        codes, ev = nominal_design(name, kwargs.get("window_ticks", 250))
        fig = _loop_figures(ev, [codes], kwargs.get("long_windows", 5))[0]
        designs[name] = {"codes": codes, "fitness": int(ev.lookup(np.array(codes))),
                         "iae": fig["iae"], "band": 0.1 * abs(ev.channel.v_final
                                                              - ev.channel.v_initial)}
    tasks = [(name, first_seed + s, designs[name]["codes"], i)
             for s in range(samples) for i, name in enumerate(names)]
    if jobs > 1:
        import multiprocessing
        with multiprocessing.get_context("fork").Pool(jobs) as pool:
            rows = pool.starmap(_sample_task, [(t, kwargs) for t in tasks])
    else:
        rows = [_sample_task(t, kwargs) for t in tasks]
    return designs, rows


def _sample_task(task, kwargs):
    name, seed, codes, index = task
    return mismatch_sample(name, seed, codes, index=index, **kwargs)


def summarize(designs, rows):
    """Per channel: spread (min / median / 95th percentile / max) of IAE relative to the
    nominal design's nominal IAE, with and without retuning; how many chips ended unstable or
    outside the band, the largest error after ``long_windows`` windows, and the fitness."""
    out = {}
    for name, d in designs.items():
        rs = [r for r in rows if r["channel"] == name]
        if not rs:
            continue
        entry = {"samples": len(rs), "design": d["codes"], "iae_nominal": d["iae"]}
        for key in ("without", "with"):
            rel = np.array([r[key]["iae"] / d["iae"] for r in rs])
            entry[key] = {
                "iae_rel": [float(np.min(rel)), float(np.median(rel)),
                            float(np.percentile(rel, 95)), float(np.max(rel))],
                "unstable": sum(not r[key]["stable"] for r in rs),
                "out_of_band": sum(not r[key]["in_band"] for r in rs),
                "long_error_max": float(max(abs(r[key]["long_error"]) for r in rs)),
                "railed": sum(r[key]["railed"] for r in rs),
            }
        f = np.array([[r["f_design"], r["f_retuned"], r["f_optimum"]] for r in rs], float)
        entry["fitness"] = {"design": [float(f[:, 0].min()), float(np.median(f[:, 0])),
                                       float(f[:, 0].max())],
                            "retuned": [float(f[:, 1].min()), float(np.median(f[:, 1])),
                                        float(f[:, 1].max())],
                            "quality_median": float(np.median(f[:, 2] / np.maximum(f[:, 1], 1))),
                            "improved": sum(r["improved"] for r in rs),
                            "worse_than_design": int(np.sum(f[:, 1] > f[:, 0]))}
        out[name] = entry
    return out
