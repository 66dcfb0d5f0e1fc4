"""Where a tune's fitness comes from: the replica experiment (a table or blocks on demand) or
the live loop (online modes).

``replica``
    :class:`tb.bridge.evaluation.Evaluator` (:func:`make_evaluator`): every candidate runs the
    same step experiment from the same state, either read from the full ``2**(3B)`` table or
    simulated on demand in aligned 8x8x8 blocks (:class:`BlockFitness`).
``online``
    :class:`tb.studies.live_loop.LiveLoopExperiment`: the chip's live experiment (a guard
    brings the loop near rest below the set point, then the candidate answers the test step).
``online-square``
    :class:`OnlineEvaluator`: the candidates are applied to one live loop one after another,
    each starting from the state the previous one left, under a square-wave reference (the
    online mode before issue 13, kept for comparison).
"""

import numpy as np

from analog_models.delta_sigma import OvershootState
from hdl.fitness_accumulator import window_fitness
from tb.bridge.evaluation import Evaluator
from tb.studies.objectives import parse_objective
from tb.studies.plants import parse_plant

__all__ = ["make_evaluator", "OnlineEvaluator", "BlockFitness", "code_grid", "physical_gains",
           "sensor_options", "sensor_record", "WINDOW_TICKS"]

#: Accumulator window in ticks (the Evaluator's default).
WINDOW_TICKS = 250


def make_evaluator(spec, *, gain_bits=4, kp_max=None, ki_max=None, kd_max=None, window=None,
                   scenario=None, controller="circuit", objective="paper", sensor=None,
                   parts="model"):
    """:class:`Evaluator` for a plant spec.

    Parameters
    ----------
    spec : str
        Plant spec (:func:`tb.studies.plants.parse_plant`).
    gain_bits : int
        2..8.
    kp_max, ki_max, kd_max, window : float, optional
        See :func:`tb.studies.plants.parse_plant`.
    scenario : str, optional
        A named disturbance of the channel.
    controller : {"circuit", "saturating", "ideal"}
        The op-amp PID circuit's linear model, the circuit with every stage on its rails, or
        the ideal PID (:class:`~tb.bridge.evaluation.Evaluator`).
    objective : str
        A fitness objective name (:func:`tb.studies.objectives.parse_objective`).
    parts : {"model", "chip"}
        The circuit's design (:class:`~tb.bridge.evaluation.Evaluator`).
    sensor : dict, optional
        Sensor effects in the experiment (:func:`sensor_options`): ``ripple`` (bool),
        ``noise_rms`` (V), ``noise_seed``; default none (the averaged sensor).

    Raises
    ------
    ValueError
        Bad bit count, plant, scenario or objective (one-line messages).
    """
    if isinstance(gain_bits, bool) or not isinstance(gain_bits, int) or \
            not 2 <= gain_bits <= 8:
        raise ValueError(f"gain bits must be an integer in 2..8, not {gain_bits!r}")
    ch = parse_plant(spec, kp_max=kp_max, ki_max=ki_max, kd_max=kd_max, window=window)
    if scenario is not None and isinstance(scenario, str) and scenario not in ch.scenarios:
        known = ", ".join(sorted(ch.scenarios)) or "none"
        raise ValueError(f"unknown scenario {scenario!r} for {ch.name}: known {known}")
    sensor = sensor_options(sensor)
    return Evaluator(ch, gain_bits=gain_bits, window_ticks=min(WINDOW_TICKS, ch.n_steps),
                     scenario=scenario, controller=controller, parts=parts,
                     **parse_objective(objective),
                     sensor_ripple=sensor["ripple"], sensor_noise=sensor["noise_rms"],
                     noise_seed=sensor["noise_seed"])


def sensor_options(sensor=None):
    """The sensor-effect options with defaults filled in: ``{"ripple": bool, "noise_rms":
    float (V), "noise_seed": int}``.

    Raises
    ------
    ValueError
        An unknown key, a negative or non-finite noise, a bad seed (one-line messages).
    """
    out = {"ripple": False, "noise_rms": 0.0, "noise_seed": 0}
    sensor = dict(sensor or {})
    unknown = set(sensor) - set(out)
    if unknown:
        raise ValueError(f"unknown sensor option {sorted(unknown)[0]!r}: known "
                         f"{', '.join(out)}")
    out.update(sensor)
    n, seed = out["noise_rms"], out["noise_seed"]
    if isinstance(n, bool) or not isinstance(n, (int, float)) or not 0 <= n < float("inf"):
        raise ValueError(f"sensor noise must be a finite number of volts >= 0, not {n!r}")
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ValueError(f"noise seed must be an integer >= 0, not {seed!r}")
    out["ripple"], out["noise_rms"] = bool(out["ripple"]), float(n)
    return out


def sensor_record(ev):
    """The JSON record of an evaluator's sensor effects: what was asked (``ripple``,
    ``noise_rms`` V, ``noise_seed``) and what the channel's sensor has (``effects``: class
    names; the tachometer alone has a ripple)."""
    return {"ripple": ev.sensor_ripple, "noise_rms": ev.sensor_noise,
            "noise_seed": ev.noise_seed, "effects": [type(fx).__name__ for fx in ev.effects]}


def code_grid(axes):
    """Every code triple of the box spanned by three code ranges, shape ``(n, 3)``, Kp-major.

    Parameters
    ----------
    axes : sequence of 3 array_like of int
        The codes of Kp, Ki and Kd.
    """
    return np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)


def physical_gains(evaluator, codes):
    """``(kp, ki, kd)`` the channel's PID realises at ``codes`` (V/V, 1/s, s), as floats.

    Parameters
    ----------
    evaluator : Evaluator
    codes : tuple of 3 int
    """
    return tuple(float(np.asarray(g).reshape(-1)[0])
                 for g in evaluator.gains(np.array([codes])))


class OnlineEvaluator:
    """Square-wave online fitness (``--mode online-square``): candidates applied to one live
    loop one after another.

    Issue 13: measurements depend on the state the previous candidate left, and the
    do-no-harm comparison compares windows taken from different states (from the thermal
    optimum it installs worse codes). :class:`tb.studies.live_loop.LiveLoopExperiment` is the
    ``online`` mode now.

    One evaluation is one period of a square-wave reference on the live loop: the reference
    steps to ``v_final`` for ``n_steps`` samples (the channel's window), then back to
    ``v_initial`` for another ``n_steps``, with the candidate's codes switched in at the start.
    Every candidate thus sees the same set-point pattern (up and down), but starts from the
    state the previous candidate left: plant state, the PID circuit's capacitor voltages and the
    delta-sigma integrators carry over (the first candidate starts like the replica experiment,
    at rest at ``v_initial``). The fitness is the accumulator's count over both half-periods
    (``2 * window_ticks`` ticks); the overshoot sensor's peak hold is reset at each reference
    step and its direction follows the step. (A constant set point would not do: once the loop
    has settled every candidate shows no error and looks the same.)

    Dead time: the plant's delay line is refilled with the last input at each reference step
    (the loop simulator takes a continuous state); exact for plants without dead time, like
    the three presets.

    Attributes
    ----------
    windows : int
        Evaluations run so far.
    trace : list of dict
        Per evaluation: ``codes``, ``fitness``, ``v_start`` (v_meas when the candidate was
        switched in), ``v_end``.
    """

    def __init__(self, evaluator):
        if evaluator.small_step is not None or evaluator.late_weights:
            raise ValueError("online-square mode counts the paper's fitness: no small_step "
                             "or late_weights")
        self.ev = evaluator
        ch = evaluator.channel
        self.loop = evaluator.loop
        op = ch.plant.operating_point(output=ch.v_initial)
        self.x = op.x
        self.p_prev = op.p
        self._u0 = self.loop.actuator_inverse(op.actuator)
        self.xc = None
        self.err_state = None
        self.ovs_state = None
        self.windows = 0
        self.trace = []
        act = ch.actuator
        self._act = act.apply if hasattr(act, "apply") else act.averaged

    def _half(self, ctrl, ref, start):
        ev, ch = self.ev, self.ev.channel
        direction = 1.0 if ref >= start else -1.0
        res = self.loop.simulate(ctrl, ref, ch.n_steps, x0=self.x[None, :],
                                 p_prev=np.array([self.p_prev]), controller_state=self.xc,
                                 store=("v_meas", "e", "u"))
        d, w = ev.decimation, ev.window_ticks
        vm = res.v_meas[:, d - 1:d * w:d]
        ee = res.e[:, d - 1:d * w:d]
        err_bits, self.err_state = ev.err_sensor.run(ee, state=self.err_state,
                                                     return_state=True)
        ost = None if self.ovs_state is None else OvershootState(
            np.zeros_like(self.ovs_state.held), self.ovs_state.modulator)
        ovs_bits, self.ovs_state = ev.ovs_sensor.run(vm, np.full_like(vm, ref),
                                                     np.array([direction]), state=ost,
                                                     return_state=True)
        self.x = res.x_final[0, :self.loop.model.n_plant].copy()
        self.p_prev = float(self.ev.channel.plant.input_map(self._act(res.u[:, -1]))[0])
        self.xc = res.xc_final.copy()
        return int(err_bits.sum()), int(ovs_bits.sum()), res

    def __call__(self, codes):
        ev, ch = self.ev, self.ev.channel
        codes = tuple(int(c) for c in codes)
        ctrl = ev.controllers(np.array([codes]))
        if self.xc is None:
            self.xc = ctrl.equilibrium_state(self._u0)
        e1, o1, r1 = self._half(ctrl, ch.v_final, ch.v_initial)
        e2, o2, r2 = self._half(ctrl, ch.v_initial, ch.v_final)
        fit = int(window_fitness(e1 + e2, o1 + o2, beta_shift=ev.beta_shift,
                                 alpha_shift=ev.alpha_shift, fitness_bits=ev.fitness_bits))
        self.trace.append({"codes": codes, "fitness": fit, "v_start": float(r1.v_meas[0, 0]),
                           "v_end": float(r2.v_meas[0, -1])})
        self.windows += 1
        return fit


class BlockFitness:
    """Replica fitness simulated on demand in aligned 8x8x8 blocks of codes and cached (one
    batch of 512 codes costs about as much as one code): for bit counts whose full table is
    too large (7 bits: 2.1 M codes).

    Callable on a code triple.

    Parameters
    ----------
    evaluator : Evaluator

    Attributes
    ----------
    blocks : int
        Blocks simulated so far.
    """

    BLOCK = 8

    def __init__(self, evaluator):
        self.ev = evaluator
        self.cache = {}
        self.blocks = 0

    def block(self, key):
        """The fitness array of the block with index triple ``key`` (codes // BLOCK)."""
        if key not in self.cache:
            bs = self.BLOCK
            n = 1 << self.ev.gain_bits
            axes = [np.arange(k * bs, min((k + 1) * bs, n)) for k in key]
            vals = self.ev.fitness(code_grid(axes)).reshape(tuple(len(a) for a in axes))
            self.cache[key] = vals
            self.blocks += 1
        return self.cache[key]

    def __call__(self, codes):
        bs = self.BLOCK
        key = tuple(int(c) // bs for c in codes)
        return int(self.block(key)[tuple(int(c) % bs for c in codes)])

    def box(self, lo, hi):
        """Fitness of every code in the box ``lo <= c < hi`` (per gain): ``(codes, fitness)``
        (not cached)."""
        codes = code_grid([np.arange(a, b) for a, b in zip(lo, hi)])
        return codes, self.ev.fitness(codes)
