"""Component mismatch for the mixed-signal bridge: Monte Carlo chips (reliability studies).

Nothing here changes the chip or its models: mismatch is a differently drawn
:class:`~analog_models.pid_circuit.PidCircuit` behind the same
:class:`~tb.bridge.evaluation.Evaluator` interface. Fault injection, the other reliability
study, is :mod:`tb.studies.faults`; the study's script is ``benchmarks/bench_mismatch.py``.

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

import multiprocessing
from dataclasses import dataclass, field

import numpy as np

from analog_models.banks import SwitchedCapacitorBank
from analog_models.channels import all_codes
from analog_models.closed_loop import BatchedController
from hdl.pso_tuner import PsoTunerModel, pso_preset
from tb.bridge.evaluation import Evaluator, circuit_for

__all__ = ["OffsetController", "MismatchedEvaluator", "draw_chip", "MISMATCH", "nominal_design",
           "mismatch_sample", "monte_carlo", "summarize"]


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
    p = circuit.code_parameters(codes)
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
