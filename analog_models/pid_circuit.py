"""The op-amp PID controller of the paper's Fig. 3, with its switched R/C banks.

Topology (all four op-amps inverting, non-inverting inputs at ``V_MID``; voltages below are
relative to ``V_MID``; ``e = v_ref - v_meas``):

* **P stage** -- input resistor ``R1`` (fixed), feedback ``R2`` = :class:`SwitchedResistorBank`
  (series bank): ``v_p = -(R2/R1) e``.
* **I stage** -- input resistor ``Ri`` = :class:`SwitchedConductanceBank` (parallel bank, code 0
  = open), feedback capacitor ``Ci`` (fixed): ``v_i = -(1/(Ri Ci)) int e dt``. Optionally the
  integrator is fed through a fixed resistive divider of ratio ``alpha`` (chosen when the wanted
  ``Ki`` is too small for on-chip R and C: ``1/(10 MOhm * 100 pF) = 1000 /s``); its Thevenin
  resistance is in series with ``Ri`` and is included in ``Ki``.
* **D stage** -- input network: series resistor ``Rs`` (fixed) then ``Cd`` =
  :class:`SwitchedCapacitorBank` (code 0 = no capacitor), feedback ``Rd`` (fixed):
  ``v_d = -Rd Cd s / (1 + s Rs' Cd) e`` with ``Rs' = Rs + R_eq,switch``. ``Rs`` is the series
  resistor every practical differentiator needs (it bounds the high-frequency gain at
  ``Rd/Rs'`` and keeps the op-amp stable); it puts a **pole at ``1/(Rs' Cd) = N/Kd``** with
  ``N = G_d Rd/Rs'``, i.e. the textbook filtered derivative ``Kd s / (1 + s Kd/N)``.
* **Summer** -- the paper's fourth inverting op-amp; equal input and feedback resistors
  ``R_sum`` for P and I (unity gain) and ``R_sum / G_d`` for D (``G_d = 1`` unless a large Kd
  needs it), so ``u = -(v_p + v_i + G_d v_d)`` restores the sign.

Hence ``u = Kp e + Ki int e dt + Kd de/dt`` with ``Kp = R2/R1`` (V/V), ``Ki = alpha/(Ri' Ci)``
(1/s) and ``Kd = G_d Rd Cd`` (s), every gain linear in its code (docs/architecture.md: gain = code x
LSB, code 0 switches the term off -- exactly for I and D; for P code 0 leaves the bypass-switch
residual ``B R_on / R1``).

Interfaces for the closed-loop simulation
-----------------------------------------
* :meth:`PidCircuit.state_space` -- linear model ``e -> u`` batched over candidate codes:
  ``A (batch, n, n)``, ``B (batch, n, 1)``, ``C (batch, 1, n)``, ``D (batch, 1, 1)``. With ideal
  op-amps ``n = 2``, states ``x = [v_ci, v_cd]`` (the two capacitor voltages, V). With
  ``opamp_dynamics=True`` ``n = 6``, states ``[v_p, v_i, v_ci, v_d, v_cd, u]``, each of the four
  op-amps a single-pole amplifier with finite ``A0`` and ``GBW`` (meant for steps well below
  1/GBW); ``finite_gain=True`` gives the 2-state model with finite ``A0`` only (lossy
  integrator, gain errors), the fast op-amp states eliminated.
* :attr:`PidCircuit.rails` -- ``(u_min, u_max)`` of ``u`` relative to ``V_MID`` (V).
* :meth:`PidCircuit.state_limits` -- ``(x_min, x_max)`` for a hard-clamp approximation of the
  ideal model's states: the integrator output is ``-v_ci``, so ``v_ci`` in
  ``[-u_max, -u_min]``; ``v_cd`` unlimited. (The simulator's soft wind-up lets ``v_ci`` exceed
  this by at most ``|alpha e|``.)
* :meth:`PidCircuit.simulator` / :meth:`PidCircuit.simulate` -- time stepping with the real
  limits (rails, integrator saturation with the physical soft wind-up, slew), same states and
  sign conventions as the ideal state space; in the linear region it equals the ZOH
  discretisation of :meth:`state_space` exactly.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from .switched_capacitor_resistor import SwitchedCapacitorResistor
from .banks import (IC_CAPACITOR_RANGE, IC_RESISTOR_RANGE, SwitchedCapacitorBank,
                    SwitchedConductanceBank, SwitchedResistorBank)
from .opamp import OpAmp
from .validation import (check_codes as _check_codes, check_dt as _check_dt,
                         check_int as _check_int, check_real as _check_real,
                         float_array as _as_float_array, format_value as _fmt,
                         make_rng as _make_rng)

__all__ = ["PidCircuit", "PidGains", "PidState", "PidResponse", "PidSimulator"]


class PidGains(NamedTuple):
    """Physical PID gains, each an array over the batch of codes."""

    kp: np.ndarray  #: proportional gain (V/V)
    ki: np.ndarray  #: integral gain (1/s)
    kd: np.ndarray  #: derivative gain (s)


class PidState(NamedTuple):
    """State of the time-stepping PID circuit (arrays over the batch).

    ``v_ci`` is the integrator capacitor voltage ``v_minus - v_i`` (V); ``v_cd`` the derivative
    capacitor voltage (V, node between ``Rs`` and ``Cd`` minus the op-amp's inverting input);
    ``v_out`` (batch, 4) the op-amp outputs ``[v_p, v_i, v_d, u]`` at the previous sample, the
    reference of the slew limit. ``v_ci`` and ``v_cd`` are also the states of the ideal
    :meth:`PidCircuit.state_space`.
    """

    v_ci: np.ndarray
    v_cd: np.ndarray
    v_out: np.ndarray


class PidResponse(NamedTuple):
    """Sampled outputs (batch, T), V relative to ``V_MID``."""

    u: np.ndarray    #: controller output (summer)
    v_p: np.ndarray  #: proportional stage output (= -Kp e in the linear range)
    v_i: np.ndarray  #: integral stage output
    v_d: np.ndarray  #: derivative stage output


def _pwa_advance(z, dt, lo, hi, a, c):
    """Advance ``dz/dt = a_r z + c_r`` exactly over ``dt`` for a 3-region piecewise-affine flow.

    Regions: 0 (``z < lo``), 1 (``lo <= z <= hi``), 2 (``z > hi``); ``a``, ``c`` have shape
    (3, n) with ``a <= 0``. The vector field is continuous at the boundaries (the circuits
    guarantee it), so the trajectory is monotone inside a region and crosses at most two
    boundaries per step; each crossing time is solved in closed form.
    """
    n = z.shape[0]
    z = np.array(z, dtype=float)
    cols = np.arange(n)
    v_lin = a[1] * z + c[1]
    tol = 1e-12 * (1.0 + abs(hi - lo))
    r = np.where(z > hi, 2, np.where(z < lo, 0, 1))
    at_hi = np.abs(z - hi) <= tol
    at_lo = (np.abs(z - lo) <= tol) & ~at_hi
    r = np.where(at_hi, np.where(v_lin > 0, 2, 1), r)
    r = np.where(at_lo, np.where(v_lin < 0, 0, 1), r)
    z = np.where(at_hi, hi, np.where(at_lo, lo, z))
    t_rem = np.full(n, float(dt))
    idx = cols
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        for _ in range(4):
            if idx.size == 0:
                break
            ri = r[idx]
            zi = z[idx]
            ti = t_rem[idx]
            ai = a[ri, idx]
            ci = c[ri, idx]
            v0 = ai * zi + ci
            zb = np.where(ri == 2, hi, np.where(ri == 0, lo, np.where(v0 > 0, hi, lo)))
            towards = np.where(ri == 2, v0 < 0, np.where(ri == 0, v0 > 0, v0 != 0))
            lin = ai == 0.0
            t_lin = (zb - zi) / ci
            zstar = -ci / ai
            ratio = (zb - zstar) / (zi - zstar)
            t_exp = np.log(ratio) / ai
            t_hit = np.where(lin, t_lin, np.where((ratio > 0) & (ratio <= 1), t_exp, np.inf))
            t_hit = np.where(towards & np.isfinite(t_hit) & (t_hit >= 0), t_hit, np.inf)
            tau = np.minimum(ti, t_hit)
            z_new = np.where(lin, zi + ci * tau, zstar + (zi - zstar) * np.exp(ai * tau))
            hit = t_hit <= ti
            z_new = np.where(hit, zb, z_new)
            r_new = np.where(hit, np.where(ri == 1, np.where(zb == hi, 2, 0), 1), ri)
            z[idx] = z_new
            r[idx] = r_new
            t_rem[idx] = ti - tau
            idx = idx[hit & (ti - tau > 0)]
    return z


def _four_per_stage(name, values, default, limit, unit):
    """One value per stage (P, I, D, summer) as a float array, ``default`` each when None;
    each finite and within ``+-limit``."""
    if values is None:
        values = [default] * 4
    try:
        out = np.asarray(values, dtype=float)
    except (TypeError, ValueError):
        raise TypeError(f"PidCircuit {name} must be 4 real numbers, not {_fmt(values)}") from None
    if out.shape != (4,) or not np.all(np.isfinite(out)) or np.any(np.abs(out) > limit):
        raise ValueError(f"PidCircuit {name} must be 4 finite values within +-{limit:g} "
                         f"{unit}, not {_fmt(values)}")
    return out


class PidCircuit:
    """Op-amp PID of Fig. 3 with B-bit switched banks for Kp, Ki, Kd.

    The defaults give a generic channel with ``Kp = 0..15`` (LSB 1 V/V), ``Ki = 0..~150 /s``
    (LSB ~10 /s) and ``Kd = 0..15 ms`` (LSB 1 ms); per-channel ranges come from
    :meth:`design_for_ranges`.

    Parameters
    ----------
    gain_bits : int
        Code width B of each bank, 2..8. Default 4 (paper: "bit-tunable ... to the precision of
        4 bits").
    r1 : float
        P-stage input resistor (ohm). Default 100 kOhm (chosen: loads the error amplifier by
        <= 25 uA).
    r2_unit : float
        Unit resistor of the P feedback bank (ohm). Default 100 kOhm (-> Kp LSB = 1).
    ri_unit : float
        Unit resistor of the I input bank (ohm). Default 10 MOhm (largest chosen on-chip value).
    ci : float
        Integrator capacitor (F). Default 100 pF (chosen: ~0.05 mm^2 of MIM at 2 fF/um^2).
    integrator_attenuation : float
        Ratio ``alpha`` of the divider feeding the integrator, (0, 1]; 1 = no divider.
        Default 0.01 (-> Ki LSB ~ 10 /s with the defaults above).
    attenuator_resistance : float
        Total resistance of that divider (ohm); its Thevenin resistance
        ``alpha (1-alpha) attenuator_resistance`` is in series with ``Ri``. Default 100 kOhm.
    rd : float
        D-stage feedback resistor (ohm). Default 10 MOhm.
    cd_unit : float
        Unit capacitor of the D input bank (F). Default 100 pF (-> Kd LSB = 1 ms).
    rs : float
        D-stage series input resistor (ohm). Default 1 MOhm (-> ``N = Rd/Rs = 10``, chosen: the
        usual 8..20 range of the filtered derivative, Astrom & Hagglund).
    derivative_summer_gain : float
        Gain ``G_d`` of the summer for the D input (its input resistor is ``r_sum / G_d``),
        1..1000. Default 1. Used when the wanted ``Kd`` needs more than 10 MOhm x 1.5 nF: the
        D stage then works at a lower level and the summer amplifies it (``Kd = G_d Rd Cd``);
        the D stage's DC gain is 0 (``Cd`` blocks DC), so only the summer's own offset sees the
        larger noise gain ``3 + G_d``.
    r_sum : float
        Summer feedback resistor and P/I input resistors (ohm), equal so the summer has gain -1
        for those inputs. Default 100 kOhm.
    r_switch : float
        On-resistance of each bank switch (ohm). Default 500 ohm (see
        :class:`SwitchedResistorBank`).
    opamp : OpAmp, optional
        Op-amp model of all four stages. Default :class:`OpAmp` () (OPA333-class).
    offsets : sequence of 4 float, optional
        Input offsets (V) of the P, I, D and summer op-amps; default ``opamp.offset`` each.
    bias_currents : sequence of 4 float, optional
        Currents (A) into the inverting inputs of the P, I, D and summer op-amps (their
        non-inverting inputs sit at ``V_MID``, where a bias current does nothing); default
        ``opamp.input_bias_current`` each. Any other constant current into one of those
        nodes (a switch's junction leakage, a switched-capacitor resistor's charge injection)
        adds to it. Where each acts: :class:`PidSimulator`.
    switched_capacitor_clock : float, optional
        Build every one of ``ri_unit``, ``rd``, ``rs`` above 10 MOhm (the poly resistor's
        limit) as a :class:`~analog_models.switched_capacitor_resistor.
        SwitchedCapacitorResistor` at this clock (Hz), the way a chip builds GOhm resistances.
        They are time-stepped as their averaged resistance (the same element values); their
        error currents (switch leakage, charge injection) add to the I and D stages' node
        currents (:attr:`node_currents`), and :meth:`realism_problems` checks them instead of
        the resistor range. Default None: ideal resistors whatever their value.
    mismatch_sigma : float
        Unit-element mismatch of the three banks (relative sigma, 0..0.2). Default 0.
    resistor_process, capacitor_process : float
        Global process factors multiplying every resistor / capacitor of the circuit (the
        absolute-value corner; on-chip poly resistors vary ~+-20 %, MIM caps ~+-10 %, while
        ratios match). Default 1.0. Kp (a ratio) is insensitive; Ki and Kd scale.
    seed : int, optional
        Seed of the mismatch draw (default 0 when ``rng`` is None too).
    rng : numpy.random.Generator, optional
        Generator for the mismatch draw; three children are spawned, one per bank.

    Attributes
    ----------
    gain_bits, max_code : int
    r2_bank : SwitchedResistorBank
    ri_bank : SwitchedConductanceBank
    cd_bank : SwitchedCapacitorBank
    r1, ci, rd, rs, r_sum, integrator_attenuation, attenuator_thevenin : float
        Component values after the process factors (ohm, F).
    derivative_hf_gain : float
        Nominal ``N = G_d rd / (rs + r_switch/max_code)`` at the top code (high-frequency gain of
        the derivative term as seen at ``u``; the pole is at ``N / Kd``).
    derivative_summer_gain : float
        ``G_d`` (see Parameters).
    resistor_process, capacitor_process, mismatch_sigma : float
    opamp : OpAmp
    offsets : numpy.ndarray, shape (4,)
    bias_currents : numpy.ndarray, shape (4,)
    switched_capacitors : dict of str to SwitchedCapacitorResistor
        The elements built as switched-capacitor resistors (empty without
        ``switched_capacitor_clock``).
    node_currents : numpy.ndarray, shape (4,)
        The constant currents out of each stage's inverting-input node (A): the bias currents
        plus the switched-capacitor resistors' error currents (the Ri bank's at the I stage,
        ``Rd``'s at the D stage). What :class:`PidSimulator` and the SPICE netlist use.
    rails : tuple of float
        ``(u_min, u_max)`` relative to ``V_MID`` (V) -- the op-amp output swing,
        (-2.45, 2.45) V by default. Every stage output is limited to it.
    lsb : PidGains
        Nominal gain per code step (top-code value / max_code, no mismatch).
    gain_max : PidGains
        Nominal gains at the top code.

    Raises
    ------
    TypeError
        Wrong argument types (non-real, non-integer ``gain_bits``, ``opamp`` not an
        :class:`OpAmp`, ``rng`` not a Generator).
    ValueError
        Values out of range (non-positive components, ``gain_bits`` outside 2..8,
        ``integrator_attenuation`` outside (0, 1], ``offsets`` not 4 finite values within
        +-0.1 V, ``bias_currents`` not 4 finite values within +-1 uA, process factors outside [0.5, 2]).
    """

    def __init__(self, gain_bits=4, *, r1=100e3, r2_unit=100e3, ri_unit=10e6, ci=100e-12,
                 integrator_attenuation=0.01, attenuator_resistance=100e3, rd=10e6,
                 cd_unit=100e-12, rs=1e6, derivative_summer_gain=1.0, r_sum=100e3,
                 r_switch=500.0, opamp=None,
                 offsets=None, mismatch_sigma=0.0, resistor_process=1.0, capacitor_process=1.0,
                 seed=None, rng=None, bias_currents=None, switched_capacitor_clock=None):
        o = "PidCircuit"
        self.gain_bits = _check_int(o, "gain_bits", gain_bits, minimum=2, maximum=8)
        self.max_code = (1 << self.gain_bits) - 1
        pos = dict(minimum=0.0, min_open=True)
        kr = _check_real(o, "resistor_process", resistor_process, minimum=0.5, maximum=2.0)
        kc = _check_real(o, "capacitor_process", capacitor_process, minimum=0.5, maximum=2.0)
        self.resistor_process, self.capacitor_process = kr, kc
        self.r1 = kr * _check_real(o, "r1", r1, **pos)
        r2_unit = kr * _check_real(o, "r2_unit", r2_unit, **pos)
        ri_unit = kr * _check_real(o, "ri_unit", ri_unit, **pos)
        self.ci = kc * _check_real(o, "ci", ci, **pos)
        self.integrator_attenuation = _check_real(o, "integrator_attenuation",
                                                  integrator_attenuation, minimum=0.0,
                                                  maximum=1.0, min_open=True)
        self.attenuator_resistance = kr * _check_real(o, "attenuator_resistance",
                                                      attenuator_resistance, **pos)
        a = self.integrator_attenuation
        self.attenuator_thevenin = a * (1.0 - a) * self.attenuator_resistance
        self.rd = kr * _check_real(o, "rd", rd, **pos)
        cd_unit = kc * _check_real(o, "cd_unit", cd_unit, **pos)
        self.rs = kr * _check_real(o, "rs", rs, **pos)
        self.r_sum = kr * _check_real(o, "r_sum", r_sum, **pos)
        self.derivative_summer_gain = _check_real(o, "derivative_summer_gain",
                                                  derivative_summer_gain, minimum=1.0,
                                                  maximum=1000.0)
        self.r_switch = _check_real(o, "r_switch", r_switch, minimum=0.0)
        if opamp is None:
            opamp = OpAmp()
        if not isinstance(opamp, OpAmp):
            raise TypeError(f"PidCircuit opamp must be an OpAmp, not {_fmt(opamp)}")
        self.opamp = opamp
        self.offsets = _four_per_stage("offsets", offsets, opamp.offset, 0.1, "V")
        self.bias_currents = _four_per_stage("bias_currents", bias_currents,
                                             opamp.input_bias_current, 1e-6, "A")
        sigma = _check_real(o, "mismatch_sigma", mismatch_sigma, minimum=0.0, maximum=0.2)
        self.mismatch_sigma = sigma
        gen = _make_rng(o, seed, rng)
        g_p, g_i, g_d = gen.spawn(3)
        b = self.gain_bits
        self.r2_bank = SwitchedResistorBank(b, r2_unit, r_switch=self.r_switch,
                                            mismatch_sigma=sigma, rng=g_p)
        self.ri_bank = SwitchedConductanceBank(b, ri_unit, r_switch=self.r_switch,
                                               mismatch_sigma=sigma, rng=g_i)
        self.cd_bank = SwitchedCapacitorBank(b, cd_unit, r_switch=self.r_switch,
                                             mismatch_sigma=sigma, rng=g_d)
        self.rails = tuple(float(x) for x in opamp.rails)
        m = self.max_code
        rs_top = self.rs + self.r_switch / m
        self.derivative_hf_gain = self.derivative_summer_gain * self.rd / rs_top
        kp_max = m * r2_unit / self.r1
        g_top = m / (ri_unit + self.r_switch)
        ki_max = a * g_top / (1.0 + g_top * self.attenuator_thevenin) / self.ci
        kd_max = self.derivative_summer_gain * self.rd * m * cd_unit
        self.gain_max = PidGains(kp_max, ki_max, kd_max)
        self.lsb = PidGains(kp_max / m, ki_max / m, kd_max / m)
        # placeholder pole (rad/s) for the unused derivative state when Cd = 0 (code 0)
        self._tau_placeholder = (self.rs + self.r_switch) * cd_unit
        self.switched_capacitors = {}
        self.switched_capacitor_clock = None
        if switched_capacitor_clock is not None:
            f_sc = _check_real(o, "switched_capacitor_clock", switched_capacitor_clock,
                               minimum=0.0, min_open=True)
            self.switched_capacitor_clock = f_sc
            # the Ri bank: one cell per unit, each with its switch junction on the node
            for name, value, switches in (("ri_unit", ri_unit, m), ("rd", self.rd, 2),
                                          ("rs", self.rs, 2)):
                if value > IC_RESISTOR_RANGE[1]:
                    self.switched_capacitors[name] = SwitchedCapacitorResistor(
                        value, f_sc, switches=switches)
        node = self.bias_currents.copy()
        sc = self.switched_capacitors
        if "ri_unit" in sc:
            # every cell's junction leaks; every cell injects (worst case: all switched in)
            ri = sc["ri_unit"]
            node[1] += ri.switches * ri.switch_leakage + m * ri.injected_charge * ri.clock
        if "rd" in sc:
            node[2] += sc["rd"].error_current
        self.node_currents = node

    # ------------------------------------------------------------------ design helper
    @classmethod
    def design_for_ranges(cls, kp_max, ki_max, kd_max, gain_bits=4, *, derivative_hf_gain=10.0,
                          r_switch=500.0, max_resistance=None, min_integrator_capacitance=None,
                          **kwargs):
        """Choose unit R/C values so that the top code of each bank gives the wanted maximum.

        Rules (all values are then checked against :data:`IC_RESISTOR_RANGE` =
        1 kOhm..10 MOhm and :data:`IC_CAPACITOR_RANGE` = 0.1 pF..1 nF):

        * P: ``r2_unit = 100 kOhm`` and ``r1 = max_code r2_unit / kp_max``; if ``r1`` falls
          outside 10 kOhm..10 MOhm it is pinned to the nearer bound and ``r2_unit`` follows.
          ``r2_unit >= 10 r_switch`` is required (bypass-switch error <= 10 % of an LSB at
          code 0).
        * I: the first ``(alpha, ci)`` -- in the order alpha in (1, 0.1, 0.01, 1e-3) x
          ci in (100, 10, 1) pF, then ci = 1 nF with alpha in (1, 0.1, 0.01, 1e-3), then
          alpha = 1e-4 (smallest capacitor area first, big attenuation last) -- for which
          ``ri_unit = max_code (alpha/(ci ki_max) - R_th) - r_switch`` lies in 1 kOhm..10 MOhm
          and the top-code input resistance is >= 10 kOhm (load on the error amplifier), and
          whose top-code time constant ``R_top Ci`` is at least 100 / (2 pi GBW): a
          finite-GBW op-amp integrates ``alpha e`` less the input ``(dv/dt) / (2 pi GBW)`` it
          needs to ramp, a Ki lower by ``1 / (1 + 1 / (2 pi GBW R Ci))`` (2.1 % with
          ``alpha = 1e-3``, ``Ci`` = 100 pF, ``R`` = 208 kOhm, measured in SPICE), which the
          quasi-static op-amps of :class:`PidSimulator` leave out; the rule keeps it <= 1 %.
          ``alpha < 1`` only when needed: it multiplies the integrator's input-referred offset
          by ``1/alpha`` (2 uV typical OPA333 offset -> 2 mV at ``alpha = 1e-3``). The slowest
          realisable top code is ``Ki_max = 1e-4 * max_code / (1 nF * 10 MOhm) = 0.15 /s``
          (B = 4); below that an on-chip integrator needs switched-capacitor or MOS
          pseudo-resistors (not modelled).
        * D: the first of ``G_d in (1, 10, 100)`` x ``cd_unit in (1, 10, 100, 0.1) pF``
          giving ``rd = kd_max / (G_d max_code cd_unit)`` and
          ``rs = kd_max / (N max_code cd_unit) - r_switch/max_code`` both in
          1 kOhm..10 MOhm, so the top-code pole is ``N / kd_max`` exactly. The largest
          realisable ``Kd_max`` is ``N * 10 MOhm * max_code * 100 pF`` (0.15 s for N = 10,
          B = 4): the derivative pole ``Kd/N`` is itself an on-chip RC.

        Parameters
        ----------
        kp_max : float
            Kp at the top code (V/V), > 0.
        ki_max : float
            Ki at the top code (1/s), > 0.
        kd_max : float
            Kd at the top code (s), > 0.
        gain_bits : int
            Code width, 2..8.
        derivative_hf_gain : float
            ``N = G_d Rd / Rs'`` (high-frequency gain of the derivative term; the derivative
            pole is at ``N / Kd``), 2..100. Default 10.
        r_switch : float
            Bank switch on-resistance (ohm).
        max_resistance : float, optional
            Upper bound (ohm) used instead of 10 MOhm, e.g. ``10e9`` to allow MOS
            pseudo-resistors or switched-capacitor resistors for a slow (thermal) channel.
            Values above 10 MOhm are then reported by :meth:`realism_problems` -- they are not
            plain poly resistors -- unless ``switched_capacitor_clock`` (a constructor
            keyword) builds them as switched-capacitor resistors.
        min_integrator_capacitance : float, optional
            Skip the ``(alpha, ci)`` candidates with ``ci`` below it (F). A larger ``Ci`` needs
            a smaller ``Ri`` for the same ``Ki``, and the static error a constant node current
            leaves is ``I / (Ki Ci)`` whatever ``alpha``: the slow channel's switched-capacitor
            design takes 1 nF for that.
        **kwargs
            Passed to the constructor (``opamp``, ``offsets``, ``mismatch_sigma``, ``seed``,
            ``rng``, ``r_sum``, ``attenuator_resistance``, process factors). Component keywords
            chosen here may not be given (TypeError).

        Returns
        -------
        PidCircuit

        Raises
        ------
        TypeError, ValueError
            Bad arguments, or a range that cannot be realised with on-chip components
            (message ``"PidCircuit <k>_max must be realisable ..., not <value>"``).
        """
        o = "PidCircuit"
        bits = _check_int(o, "gain_bits", gain_bits, minimum=2, maximum=8)
        kp_max = _check_real(o, "kp_max", kp_max, minimum=0.0, min_open=True)
        ki_max = _check_real(o, "ki_max", ki_max, minimum=0.0, min_open=True)
        kd_max = _check_real(o, "kd_max", kd_max, minimum=0.0, min_open=True)
        n_hf = _check_real(o, "derivative_hf_gain", derivative_hf_gain, minimum=2.0,
                           maximum=100.0)
        r_switch = _check_real(o, "r_switch", r_switch, minimum=0.0)
        for key in ("r1", "r2_unit", "ri_unit", "ci", "integrator_attenuation", "rd",
                    "cd_unit", "rs", "derivative_summer_gain"):
            if key in kwargs:
                raise TypeError(f"PidCircuit design_for_ranges got component keyword {key!r}; "
                                f"it is chosen by the design")
        m = (1 << bits) - 1
        r_lo, r_hi = IC_RESISTOR_RANGE
        if max_resistance is not None:
            r_hi = _check_real(o, "max_resistance", max_resistance, minimum=IC_RESISTOR_RANGE[1])
        c_lo, _ = IC_CAPACITOR_RANGE

        # P stage
        r2u = 100e3
        r1 = m * r2u / kp_max
        if r1 > r_hi or r1 < 10e3:
            r1 = min(max(r1, 10e3), r_hi)
            r2u = kp_max * r1 / m
        if not (r_lo <= r2u <= r_hi and r2u >= 10 * r_switch):
            raise ValueError(f"PidCircuit kp_max must be realisable with on-chip resistors "
                             f"({r_lo:g}..{r_hi:g} ohm, unit >= 10 r_switch), not "
                             f"{_fmt(kp_max)}")

        # I stage
        r_att = kwargs.get("attenuator_resistance", 100e3)
        chosen = None
        small_c = (100e-12, 10e-12, 1e-12)
        candidates = ([(a, c) for a in (1.0, 0.1, 0.01, 1e-3) for c in small_c]
                      + [(a, 1e-9) for a in (1.0, 0.1, 0.01, 1e-3)]
                      + [(1e-4, c) for c in small_c + (1e-9,)])
        if min_integrator_capacitance is not None:
            c_min = _check_real(o, "min_integrator_capacitance", min_integrator_capacitance,
                                minimum=0.0, min_open=True)
            candidates = [(a, c) for a, c in candidates if c >= c_min]
        opamp = kwargs.get("opamp") or OpAmp()
        tau_min = 100.0 / (2.0 * math.pi * opamp.gbw) if isinstance(opamp, OpAmp) else 0.0
        # R_top Ci = alpha / Ki_max whatever Ci: where the ladder above misses the GBW rule,
        # the half-decade attenuations between its steps may meet it; where nothing does, the
        # first design meeting the other rules is taken and realism_problems() names it
        between = [(a, c) for a in (0.3, 0.03, 3e-3, 3e-4) for c in small_c + (1e-9,)
                   if min_integrator_capacitance is None or c >= min_integrator_capacitance]
        for pool, t_min in ((candidates, tau_min), (between, tau_min), (candidates, 0.0),
                            (between, 0.0)):
            for alpha, ci in pool:
                r_th = alpha * (1.0 - alpha) * r_att
                riu = m * (alpha / (ci * ki_max) - r_th) - r_switch
                r_top = (riu + r_switch) / m + r_th
                if r_lo <= riu <= r_hi and r_top >= 10e3 and r_top * ci >= t_min:
                    chosen = (alpha, ci, riu)
                    break
            if chosen:
                break
        if chosen is None:
            raise ValueError(f"PidCircuit ki_max must be realisable with on-chip components "
                             f"(unit R {r_lo:g}..{r_hi:g} ohm, Ci 1e-12..1e-09 F, "
                             f"alpha >= 0.0001), not {_fmt(ki_max)}")
        alpha, ci, riu = chosen

        # D stage: Kd = G_d Rd Cd_top, tau = Rs' Cd_top = Kd / N
        chosen = None
        for gd in (1.0, 10.0, 100.0):
            for cdu in (1e-12, 10e-12, 100e-12, 0.1e-12):
                c_top = m * cdu
                rd = kd_max / (gd * c_top)
                rs = kd_max / (n_hf * c_top) - r_switch / m
                if r_lo <= rd <= r_hi and r_lo <= rs <= r_hi:
                    chosen = (gd, rd, cdu, rs)
                    break
            if chosen:
                break
        if chosen is None:
            raise ValueError(f"PidCircuit kd_max must be realisable with on-chip components "
                             f"(Rd, Rs {r_lo:g}..{r_hi:g} ohm, unit Cd 1e-13..1e-10 F, "
                             f"G_d <= 100), not {_fmt(kd_max)}")
        gd, rd, cdu, rs = chosen
        return cls(bits, r1=r1, r2_unit=r2u, ri_unit=riu, ci=ci, integrator_attenuation=alpha,
                   rd=rd, cd_unit=cdu, rs=rs, derivative_summer_gain=gd, r_switch=r_switch,
                   **kwargs)

    def components(self):
        """Component values (after process factors) as a dict, ohm and farad."""
        return {
            "r1": self.r1, "r2_unit": self.r2_bank.unit, "ri_unit": self.ri_bank.unit,
            "ci": self.ci, "integrator_attenuation": self.integrator_attenuation,
            "attenuator_thevenin": self.attenuator_thevenin, "rd": self.rd,
            "cd_unit": self.cd_bank.unit, "rs": self.rs,
            "derivative_summer_gain": self.derivative_summer_gain, "r_sum": self.r_sum,
            "r_switch": self.r_switch,
        }

    def realism_problems(self):
        """List of components outside the on-chip ranges (empty list = IC-realistic).

        A resistor built as a switched-capacitor resistor (``switched_capacitor_clock``) is
        checked as one instead: its sampling capacitor, its clock, and the clock against the
        fastest pole it sets (the integrator's at the top Ki code, ``Ci Ri_unit / max_code``;
        the derivative pole at Kd code 1, ``Rs' Cd_unit``, for ``Rs`` and ``Rd``). An
        integrator faster than ``100 / (2 pi GBW)`` at the top code is named too: its Ki is
        more than 1 % below the model's (see :meth:`design_for_ranges`)."""
        r_lo, r_hi = IC_RESISTOR_RANGE
        c_lo, c_hi = IC_CAPACITOR_RANGE
        out = []
        fastest = {"ri_unit": self.ci * (self.ri_bank.unit + self.r_switch) / self.max_code,
                   "rd": (self.rs + self.r_switch) * self.cd_bank.unit}
        fastest["rs"] = fastest["rd"]
        for name in ("r1", "r2_unit", "ri_unit", "rd", "rs", "r_sum"):
            v = self.components()[name]
            if name in self.switched_capacitors:
                out += self.switched_capacitors[name].realism_problems(fastest[name], name)
            elif not r_lo <= v <= r_hi:
                out.append(f"{name} = {v:g} ohm outside {r_lo:g}..{r_hi:g}")
        for name in ("ci", "cd_unit"):
            v = self.components()[name]
            if not c_lo <= v <= c_hi:
                out.append(f"{name} = {v:g} F outside {c_lo:g}..{c_hi:g}")
        tau = self.ci * ((self.ri_bank.unit + self.r_switch) / self.max_code
                         + self.attenuator_thevenin)
        w_t = self.opamp.omega_t
        if tau * w_t < 100.0:
            out.append(f"integrator R_top Ci = {tau:.3g} s under 100 / (2 pi GBW): Ki "
                       f"{100.0 / (1.0 + tau * w_t):.2g} % low at the top code (not modelled)")
        return out

    # ------------------------------------------------------------------ per-code quantities
    def _codes(self, codes):
        c = _check_codes("PidCircuit", codes, self.gain_bits)
        if c.ndim == 1:
            c = c[None, :]
        if c.ndim != 2 or c.shape[-1] != 3:
            raise ValueError(f"PidCircuit codes must have shape (3,) or (batch, 3), not "
                             f"{np.shape(codes)}")
        return c

    def code_parameters(self, codes):
        """The circuit's element values and derived parameters for each code triple.

        Parameters
        ----------
        codes : array_like of int, shape (3,) or (batch, 3)
            ``[kp_code, ki_code, kd_code]`` rows.

        Returns
        -------
        dict of str to ndarray
            ``codes`` (the codes as (batch, 3) ints) and, each of shape (batch,): ``r2``
            (Ohm), ``kp`` (V/V), ``k_int`` (integrator capacitor rate before the divider,
            1/s), ``ki`` (1/s), ``cd`` (F), ``rs_tot`` (Ohm, D input resistance with the
            switches), ``has_d`` (bool), ``kd`` (s), ``n_hf`` (the D stage's own
            high-frequency gain), ``n_u`` (that gain at ``u``), ``tau_d`` (s, the derivative
            filter) and ``tau_d_sat`` (s, with the D op-amp at a rail).
        """
        c = self._codes(codes)
        kpc, kic, kdc = c[:, 0], c[:, 1], c[:, 2]
        r2 = self.r2_bank.resistance(kpc)
        g = self.ri_bank.conductance(kic)
        g_tot = g / (1.0 + g * self.attenuator_thevenin)
        cd = self.cd_bank.capacitance(kdc)
        rs_tot = self.rs + self.cd_bank.series_resistance(kdc)
        has_d = cd > 0
        return {
            "codes": c,
            "r2": r2,
            "kp": r2 / self.r1,
            "k_int": g_tot / self.ci,                # integrator cap rate (1/s)
            "ki": self.integrator_attenuation * g_tot / self.ci,
            "cd": cd,
            "rs_tot": rs_tot,
            "has_d": has_d,
            "kd": self.derivative_summer_gain * self.rd * cd,
            "n_hf": np.where(has_d, self.rd / rs_tot, 0.0),               # D stage's own N
            "n_u": np.where(has_d, self.derivative_summer_gain * self.rd / rs_tot, 0.0),
            "tau_d": rs_tot * cd,
            "tau_d_sat": (rs_tot + self.rd) * cd,
        }

    def gains(self, codes):
        """Physical gains for each code triple, with switch resistances and mismatch.

        Parameters
        ----------
        codes : array_like of int, shape (3,) or (batch, 3)
            ``[kp_code, ki_code, kd_code]`` rows.

        Returns
        -------
        PidGains
            ``kp`` (V/V), ``ki`` (1/s), ``kd`` (s), each of shape (batch,).
        """
        p = self.code_parameters(codes)
        return PidGains(p["kp"], p["ki"], p["kd"])

    def nominal_gains(self, codes):
        """Ideal linear mapping ``code x lsb`` (what the digital side assumes), (batch,) each."""
        c = self._codes(codes).astype(float)
        return PidGains(c[:, 0] * self.lsb.kp, c[:, 1] * self.lsb.ki, c[:, 2] * self.lsb.kd)

    def derivative_time_constant(self, codes):
        """``tau_d = Rs' Cd`` (s) of the derivative pole, (batch,); 0 for kd code 0."""
        return self.code_parameters(codes)["tau_d"]

    # ------------------------------------------------------------------ linear model
    def state_space(self, codes, *, opamp_dynamics=False, finite_gain=False):
        """Linear state-space model ``e -> u`` for a batch of code triples.

        Parameters
        ----------
        codes : array_like of int, shape (3,) or (batch, 3)
        opamp_dynamics : bool
            False (default): ideal op-amps; ``n = 2``, ``x = [v_ci, v_cd]``::

                dv_ci/dt = Ki e                      u = v_ci - N v_cd + (Kp + N) e
                dv_cd/dt = (e - v_cd) / tau_d

            i.e. ``U(s) = (Kp + Ki/s + Kd s / (1 + s tau_d)) E(s)``, ``N = Kd/tau_d``
            (``= G_d Rd/Rs'``). For kd
            code 0 the derivative state is decoupled (zero input and output columns) with a
            harmless stable placeholder pole.

            True: each op-amp is ``A0 omega_p / (s + omega_p)``; ``n = 6``,
            ``x = [v_p, v_i, v_ci, v_d, v_cd, u]``, ``D = 0``. This adds the integrator's
            finite-gain leak (DC gain ``alpha A0``) and the stage bandwidths (~GBW / noise
            gain, poles >= ~2e4 rad/s). Use it with steps ``dt`` well below 1/GBW: with a
            longer ZOH step the strictly proper model delays ``u`` by one sample, an artefact
            of the sampling, not of the circuit.
        finite_gain : bool
            With ``opamp_dynamics=False``: keep the finite ``A0`` but not the bandwidth -- the
            6-state model with its four fast op-amp states eliminated (singular perturbation,
            ``d x_fast/dt = 0``). ``n = 2``, same states as the ideal model; adds the lossy
            integrator and the finite-gain errors, keeps the feedthrough ``D``.

        Returns
        -------
        A : numpy.ndarray, shape (batch, n, n)
        B : numpy.ndarray, shape (batch, n, 1)
        C : numpy.ndarray, shape (batch, 1, n)
        D : numpy.ndarray, shape (batch, 1, 1)

        Offsets and all non-linear limits (rails, slew) are not part of the linear model; use
        :meth:`simulator` for them.
        """
        if finite_gain and not opamp_dynamics:
            A, B, C, _ = self.state_space(codes, opamp_dynamics=True)
            fast, slow = [0, 1, 3, 5], [2, 4]
            a_ff = A[:, fast][:, :, fast]
            rhs = np.concatenate([A[:, fast][:, :, slow], B[:, fast]], axis=2)
            x_f = -np.linalg.solve(a_ff, rhs)           # fast states per (x_slow, e)
            a_sf = A[:, slow][:, :, fast]
            A_r = A[:, slow][:, :, slow] + a_sf @ x_f[:, :, :2]
            B_r = B[:, slow] + a_sf @ x_f[:, :, 2:]
            cu = C[:, :, fast]
            return A_r, B_r, cu @ x_f[:, :, :2], cu @ x_f[:, :, 2:]
        p = self.code_parameters(codes)
        nb = p["kp"].shape[0]
        has_d = p["has_d"]
        tau = np.where(has_d, p["tau_d"], self._tau_placeholder)
        if not opamp_dynamics:
            A = np.zeros((nb, 2, 2))
            B = np.zeros((nb, 2, 1))
            C = np.zeros((nb, 1, 2))
            D = np.zeros((nb, 1, 1))
            A[:, 1, 1] = -1.0 / tau
            B[:, 0, 0] = p["ki"]
            B[:, 1, 0] = np.where(has_d, 1.0 / tau, 0.0)
            C[:, 0, 0] = 1.0
            C[:, 0, 1] = -p["n_u"]
            D[:, 0, 0] = p["kp"] + p["n_u"]
            return A, B, C, D

        a0, wp = self.opamp.a0, self.opamp.omega_p
        A = np.zeros((nb, 6, 6))
        B = np.zeros((nb, 6, 1))
        C = np.zeros((nb, 1, 6))
        D = np.zeros((nb, 1, 1))
        # P stage: v_minus = beta v_p + (1 - beta) e
        beta = self.r1 / (self.r1 + p["r2"])
        A[:, 0, 0] = -wp * (a0 * beta + 1.0)
        B[:, 0, 0] = -wp * a0 * (1.0 - beta)
        # I stage: v_minus = v_i + v_ci ; dv_ci/dt = k (alpha e - v_minus)
        k = p["k_int"]
        A[:, 1, 1] = -wp * (a0 + 1.0)
        A[:, 1, 2] = -wp * a0
        A[:, 2, 1] = -k
        A[:, 2, 2] = -k
        B[:, 2, 0] = k * self.integrator_attenuation
        # D stage: i = (e - v_cd - v_d)/(Rs'+Rd), v_minus = v_d + Rd i, dv_cd/dt = i/Cd
        sig = p["rs_tot"] + self.rd
        w_d = np.where(has_d, 1.0, 0.0)
        cd_safe = np.where(has_d, p["cd"], 1.0)
        A[:, 3, 3] = -wp * (a0 * np.where(has_d, p["rs_tot"] / sig, 1.0) + 1.0)
        A[:, 3, 4] = wp * a0 * w_d * self.rd / sig
        B[:, 3, 0] = -wp * a0 * w_d * self.rd / sig
        A[:, 4, 4] = np.where(has_d, -1.0 / (sig * cd_safe), -1.0 / tau)
        A[:, 4, 3] = -w_d / (sig * cd_safe)
        B[:, 4, 0] = w_d / (sig * cd_safe)
        # summer: v_minus = (v_p + v_i + G_d v_d + u) / (3 + G_d)
        gd = self.derivative_summer_gain
        A[:, 5, [0, 1]] = -wp * a0 / (3.0 + gd)
        A[:, 5, 3] = -wp * a0 * gd / (3.0 + gd)
        A[:, 5, 5] = -wp * (a0 / (3.0 + gd) + 1.0)
        C[:, 0, 5] = 1.0
        return A, B, C, D

    def state_limits(self, *, opamp_dynamics=False):
        """``(x_min, x_max)`` for clamping the states of :meth:`state_space` (hard limits).

        Ideal model (shape (2,) each): the integrator stage's output is ``vos_i - v_ci``, so
        clamping ``v_ci`` to ``[vos_i - u_max, vos_i - u_min]`` is the hard anti-windup
        approximation of its rail; ``v_cd`` is not limited. With ``opamp_dynamics`` (shape
        (6,)): the four op-amp outputs ``v_p, v_i, v_d, u`` are clamped to :attr:`rails` and
        ``v_ci`` as above (with a step much longer than the op-amp time constants, clamping
        only ``v_i`` would let the capacitor wind up without bound, because the linear update
        restores the virtual ground within the step).
        """
        lo, hi = self.rails
        vos_i = self.offsets[1]
        if not opamp_dynamics:
            return (np.array([vos_i - hi, -np.inf]), np.array([vos_i - lo, np.inf]))
        return (np.array([lo, lo, vos_i - hi, lo, -np.inf, lo]),
                np.array([hi, hi, vos_i - lo, hi, np.inf, hi]))

    # ------------------------------------------------------------------ time stepping
    def initial_state(self, codes, *, v_ci=0.0, v_cd=0.0):
        """Quiescent state for ``e = 0`` with the given capacitor voltages (broadcast)."""
        p = self.code_parameters(codes)
        return PidSimulator._initial(self, p, v_ci, v_cd)

    def simulator(self, codes, dt, *, state=None, clip_input=True):
        """A :class:`PidSimulator` for fixed codes and step ``dt``."""
        return PidSimulator(self, codes, dt, state=state, clip_input=clip_input)

    def simulate(self, e, dt, codes, *, state=None, clip_input=True, return_state=False):
        """Time-step the circuit over a whole error waveform.

        Parameters
        ----------
        e : array_like, shape (T,) or (batch, T)
            Error samples ``v_ref - v_meas`` (V), held over each step (ZOH).
        dt : float
            Step (s).
        codes : array_like of int, shape (3,) or (batch, 3)
        state : PidState, optional
            Start state; default :meth:`initial_state` (capacitors discharged).
        clip_input : bool
            Clip ``e`` to :attr:`rails` first (default): on chip ``e`` is made by an op-amp too.
        return_state : bool
            Also return the state after the last step.

        Returns
        -------
        PidResponse or (PidResponse, PidState)
        """
        sim = self.simulator(codes, dt, state=state, clip_input=clip_input)
        resp = sim.run(e)
        return (resp, sim.state) if return_state else resp


class PidSimulator:
    """Time-stepping PID circuit with rails, integrator saturation and slew (fixed codes).

    Step rules, for sample ``k`` (input ``e_k`` held over ``[t_k, t_k + dt)``):

    1. ``e_k`` is clipped to the rails (if ``clip_input``).
    2. Quasi-static op-amps (infinite GBW; the stages' closed-loop bandwidths GBW / noise gain
       are >= ~3 kHz, far above the loops) -- each stage output target is the ideal-op-amp
       value with offsets, clipped to the rails: ``v_p = clip(vos_p (1 + Kp) - Kp e)``;
       ``v_i = clip(vos_i - v_ci)``; ``v_d = clip(vos_d - N_d (e - v_cd - vos_d))`` with the
       D stage's own ``N_d = Rd/Rs'`` (``v_d = vos_d`` for kd code 0).
    3. Slew: each output moves from its previous sample by at most ``slew_rate * dt``.
    4. Summer: ``u = clip((3 + G_d) vos_s - (v_p + v_i + G_d v_d))`` from the slewed stage
       outputs, then slewed. ``u_k`` and the stage outputs are the samples at ``t_k``.
    5. Capacitor states advance exactly over ``dt`` (closed-form piecewise-exponential solution,
       boundary crossings solved in closed form). While a stage output is inside the rails the
       op-amp holds its inverting input at ``vos``: ``dv_ci/dt = (alpha e - vos_i)/(Ri' Ci)``
       and ``dv_cd/dt = (e - vos_d - v_cd)/(Rs' Cd)``. When the output sits at a rail the
       feedback is broken and the inverting input is released: the integrator capacitor then
       charges as ``dv_ci/dt = (alpha e - v_rail - v_ci)/(Ri' Ci)`` -- it stops once the
       inverting input reaches the (attenuated) input, so the wind-up beyond the rail is
       bounded by ``|alpha e|`` (the real op-amp integrator's soft wind-up, not the unbounded
       wind-up of a digital integrator) -- and the derivative capacitor charges through
       ``Rs' + Rd``: ``dv_cd/dt = (e - v_rail - v_cd)/((Rs'+Rd) Cd)``.

    Bias currents ``I_b`` (:attr:`PidCircuit.node_currents`: each op-amp's inverting-input
    bias current, plus the error currents of switched-capacitor resistors on that node) add ``I_b R2`` to ``v_p``, ``I_b Rd`` to ``v_d`` and ``I_b R_sum`` to ``u`` (the
    current flows through the feedback resistor), and take ``I_b / Ci`` from the integrator
    capacitor's rate, railed or not: ``dv_ci/dt = (alpha e - vos_i)/(Ri' Ci) - I_b/Ci`` (at
    ki code 0 the capacitor then ramps at ``I_b / Ci`` until its stage rails -- the model has
    no reset switch across ``Ci``). While the D stage is railed its capacitor charges towards
    ``e + I_b Rd - v_rail``.

    The slewed outputs do not feed back into the capacitor currents (slewing is ~15 us for a
    full swing, negligible at the loops' time scales). Without saturation or slewing, the
    outputs equal the ZOH discretisation of the ideal :meth:`PidCircuit.state_space` exactly
    (``u_k = C x_k + D e_k``, ``x_{k+1} = Ad x_k + Bd e_k``, offsets zero).

    Parameters
    ----------
    circuit : PidCircuit
    codes : array_like of int, shape (3,) or (batch, 3)
    dt : float
        Step (s).
    state : PidState, optional
        Start state (default: :meth:`PidCircuit.initial_state`).
    clip_input : bool
        Clip the error input to the rails.

    Attributes
    ----------
    circuit : PidCircuit
    dt : float
    batch : int
    state : PidState
        Current state (after the last step).

    Raises
    ------
    TypeError, ValueError
        Bad ``codes``, ``dt`` or ``state`` shape.
    """

    def __init__(self, circuit, codes, dt, *, state=None, clip_input=True):
        if not isinstance(circuit, PidCircuit):
            raise TypeError(f"PidSimulator circuit must be a PidCircuit, not {_fmt(circuit)}")
        self.circuit = circuit
        self.dt = dt = _check_dt("PidSimulator", dt)
        self.clip_input = bool(clip_input)
        self._p = p = circuit.code_parameters(codes)
        self.batch = p["kp"].shape[0]
        vos_p, vos_i, vos_d, vos_s = circuit.offsets
        ib_p, ib_i, ib_d, ib_s = circuit.node_currents
        has_d = p["has_d"]
        tau = np.where(has_d, p["tau_d"], 1.0)
        # per-code constants of the step (a zero bias current adds exactly 0.0 to each)
        self._kp = p["kp"]
        self._c0_p = vos_p * (1.0 + p["kp"]) + ib_p * p["r2"]
        self._k = p["k_int"]
        self._k_dt = p["k_int"] * dt
        self._ib_ci = ib_i / circuit.ci
        self._ib_dt = ib_i * dt / circuit.ci
        self._n = p["n_hf"]
        self._rd_ib = ib_d * circuit.rd
        self._h0_d = vos_d * (1.0 + p["n_hf"]) + self._rd_ib
        gd = circuit.derivative_summer_gain
        self._k3 = (3.0 + gd) * vos_s + ib_s * circuit.r_sum
        self._has_d = has_d
        self._phi_d = np.where(has_d, np.exp(-dt / tau), 1.0)
        self._tau = tau
        self._tau_s = np.where(has_d, p["tau_d_sat"], 1.0)
        # a step that slews further than rail to rail never binds: skip the clamps (exact)
        lo, hi = circuit.rails
        self._slew_binds = circuit.opamp.slew_rate * dt < hi - lo
        self.reset(state)

    @staticmethod
    def _initial(circuit, p, v_ci, v_cd):
        nb = p["kp"].shape[0]
        v_ci = np.broadcast_to(np.asarray(v_ci, dtype=float), (nb,)).copy()
        v_cd = np.broadcast_to(np.asarray(v_cd, dtype=float), (nb,)).copy()
        lo, hi = circuit.rails
        vos_p, vos_i, vos_d, vos_s = circuit.offsets
        ib_p, _, ib_d, ib_s = circuit.node_currents
        vp = np.clip(vos_p * (1.0 + p["kp"]) + ib_p * p["r2"], lo, hi)
        vi = np.clip(vos_i - v_ci, lo, hi)
        vd = np.clip(np.where(p["has_d"], vos_d + p["n_hf"] * (v_cd + vos_d), vos_d)
                     + ib_d * circuit.rd, lo, hi)
        gd = circuit.derivative_summer_gain
        u = np.clip((3.0 + gd) * vos_s + ib_s * circuit.r_sum - (vp + vi + gd * vd), lo, hi)
        return PidState(v_ci, v_cd, np.stack([vp, vi, vd, u], axis=-1))

    def _check_state(self, state):
        if not isinstance(state, PidState):
            raise TypeError(f"PidSimulator state must be a PidState, not {_fmt(state)}")
        nb = self.batch
        try:
            v_ci = np.broadcast_to(np.asarray(state.v_ci, dtype=float), (nb,)).copy()
            v_cd = np.broadcast_to(np.asarray(state.v_cd, dtype=float), (nb,)).copy()
            v_out = np.broadcast_to(np.asarray(state.v_out, dtype=float), (nb, 4)).copy()
        except ValueError:
            raise ValueError(f"PidSimulator state must broadcast to batch {nb}, not shapes "
                             f"{[np.shape(x) for x in state]}") from None
        if not (np.all(np.isfinite(v_ci)) and np.all(np.isfinite(v_cd))
                and np.all(np.isfinite(v_out))):
            raise ValueError("PidSimulator state must be finite, not "
                             f"{_fmt(np.concatenate([v_ci, v_cd]))}")
        return PidState(v_ci, v_cd, v_out)

    @property
    def state(self):
        """Current :class:`PidState` (a copy)."""
        return PidState(self._v_ci.copy(), self._v_cd.copy(),
                        np.stack([self._vp, self._vi, self._vd, self._u], axis=-1))

    def reset(self, state=None):
        """Back to the quiescent state (capacitors discharged), or to ``state``."""
        st = self._initial(self.circuit, self._p, 0.0, 0.0) if state is None else \
            self._check_state(state)
        self._v_ci = st.v_ci.copy()
        self._v_cd = st.v_cd.copy()
        self._vp, self._vi, self._vd, self._u = (st.v_out[:, j].copy() for j in range(4))

    def step(self, e):
        """One step with input ``e`` (scalar or (batch,)); returns ``u_k`` (batch,).

        The returned output is the sample at the start of the step (it depends on ``e`` through
        the proportional and derivative feedthrough); the state then advances by ``dt``.
        """
        e = np.broadcast_to(_as_float_array("PidSimulator", "e", e), (self.batch,))
        self._step(e)
        return self._u.copy()

    def run(self, e):
        """Run over ``e`` of shape (T,) or (batch, T); returns a :class:`PidResponse`."""
        e = _as_float_array("PidSimulator", "e", e)
        if e.ndim == 1:
            e = e[None, :]
        if e.ndim != 2 or e.shape[0] not in (1, self.batch):
            raise ValueError(f"PidSimulator e must have shape (T,) or ({self.batch}, T), not "
                             f"{e.shape}")
        e = np.ascontiguousarray(np.broadcast_to(e, (self.batch, e.shape[1])).T)
        n_t = e.shape[0]
        out = np.empty((4, n_t, self.batch))
        for k in range(n_t):
            self._step(e[k])
            out[0, k] = self._u
            out[1, k] = self._vp
            out[2, k] = self._vi
            out[3, k] = self._vd
        out = out.transpose(0, 2, 1)
        return PidResponse(out[0], out[1], out[2], out[3])

    def _step(self, e):
        c = self.circuit
        dt = self.dt
        lo, hi = c.rails
        vos_p, vos_i, vos_d, vos_s = c.offsets
        if self.clip_input:
            e = np.minimum(np.maximum(e, lo), hi)
        v_ci, v_cd = self._v_ci, self._v_cd
        slew = c.opamp.slew_rate * dt

        # 1-4: stage outputs (quasi-static ideal op-amps with offsets), rails, slew, summer
        tgt_p = np.minimum(np.maximum(self._c0_p - self._kp * e, lo), hi)
        z_i = vos_i - v_ci
        tgt_i = np.minimum(np.maximum(z_i, lo), hi)
        h_d = self._h0_d - self._n * e
        z_d = self._n * v_cd + h_d          # = vos_d where Cd = 0 (n = 0)
        tgt_d = np.minimum(np.maximum(z_d, lo), hi)
        # slew: move towards the target by at most slew*dt (exactly the target when reachable)
        gd = c.derivative_summer_gain
        if self._slew_binds:
            vp = np.minimum(np.maximum(tgt_p, self._vp - slew), self._vp + slew)
            vi = np.minimum(np.maximum(tgt_i, self._vi - slew), self._vi + slew)
            vd = np.minimum(np.maximum(tgt_d, self._vd - slew), self._vd + slew)
            tgt_u = np.minimum(np.maximum(self._k3 - (vp + vi + gd * vd), lo), hi)
            u = np.minimum(np.maximum(tgt_u, self._u - slew), self._u + slew)
        else:
            vp, vi, vd = tgt_p, tgt_i, tgt_d
            u = np.minimum(np.maximum(self._k3 - (vp + vi + gd * vd), lo), hi)
        self._vp, self._vi, self._vd, self._u = vp, vi, vd, u

        # 5: integrator capacitor. Fast path: output inside the rails at both ends of the step
        # (the linear-mode path is monotone, so it stayed inside); else the exact PWA solution.
        ae = c.integrator_attenuation * e
        v_ci_new = v_ci + self._k_dt * (ae - vos_i) - self._ib_dt
        z_end = vos_i - v_ci_new
        bad = ~((z_i > lo) & (z_i < hi) & (z_end >= lo) & (z_end <= hi))
        if bad.any():
            v_ci_new[bad] = self.railed_integrator(bad, z_i[bad], ae[bad])

        # 5: derivative capacitor (only where Cd > 0), z = N v_cd + h_d
        tgt = e - vos_d
        v_cd_new = tgt + (v_cd - tgt) * self._phi_d   # phi = 1 (frozen) where Cd = 0
        z_end = self._n * v_cd_new + h_d
        bad = self._has_d & ~((z_d > lo) & (z_d < hi) & (z_end >= lo) & (z_end <= hi))
        if bad.any():
            v_cd_new[bad] = self.railed_derivative(bad, z_d[bad], e[bad], h_d[bad])
        self._v_ci, self._v_cd = v_ci_new, v_cd_new

    def railed_integrator(self, index, z_i, ae):
        """The integrator capacitor's voltage after one step in which its stage output is on a
        rail at the start or the end (exact piecewise-affine solution, boundary crossings
        included).

        Parameters
        ----------
        index : index array or boolean mask
            The batch members.
        z_i : numpy.ndarray
            Their unclipped integrator outputs ``vos_i - v_ci`` at the start of the step.
        ae : numpy.ndarray
            Their attenuated inputs ``alpha e`` (``e`` as the step sees it, clipped).

        Returns
        -------
        numpy.ndarray
            ``v_ci`` at the end of the step.
        """
        lo, hi = self.circuit.rails
        vos_i = self.circuit.offsets[1]
        k = self._k[index]
        ib = self._ib_ci
        a_x = np.stack([-k, np.zeros_like(k), -k])
        b_x = np.stack([k * (ae - lo) - ib, k * (ae - vos_i) - ib, k * (ae - hi) - ib])
        c_z = -(a_x * vos_i + b_x)
        return vos_i - _pwa_advance(z_i, self.dt, lo, hi, a_x, c_z)

    def railed_derivative(self, index, z_d, e, h_d):
        """The derivative capacitor's voltage after one step in which the D stage's output is
        on a rail at the start or the end (it then charges through ``Rs' + Rd``); as
        :meth:`railed_integrator`, with ``z_d = N v_cd + h_d`` the D stage's unclipped output
        and ``h_d = vos_d (1 + N) - N e`` (``index`` only members with ``Cd > 0``)."""
        lo, hi = self.circuit.rails
        vos_d = self.circuit.offsets[2]
        tau, tau_s, g = self._tau[index], self._tau_s[index], self._n[index]
        a_x = np.stack([-1.0 / tau_s, -1.0 / tau, -1.0 / tau_s])
        e_r = e + self._rd_ib           # railed: the bias current flows through Rs' and Rd
        b_x = np.stack([(e_r - lo) / tau_s, (e - vos_d) / tau, (e_r - hi) / tau_s])
        c_z = g * b_x - a_x * h_d
        return (_pwa_advance(z_d, self.dt, lo, hi, a_x, c_z) - h_d) / g

    @property
    def slew_binds(self):
        """Whether the op-amps' slew can bind in one step (``slew_rate x dt`` under the rail
        span): then the stage outputs are states of their own, else the capacitor voltages
        are the whole state (the step skips the slew clamps, exactly)."""
        return self._slew_binds

    def step_constants(self, index=0):
        """The per-code constants of one batch member's step, as floats (for a scalar copy of
        the step that must give the same floats): ``c0_p = vos_p (1 + Kp) + I_b,p R2``,
        ``kp``, ``h0_d = vos_d (1 + N) + I_b,d Rd``, ``n`` (the D stage's ``N``), ``k_dt``
        (the integrator's ``dt / (Ri' Ci)``), ``ib_dt`` (its bias current's ``I_b,i dt /
        Ci``), ``k3`` (the summer's ``(3 + G_d) vos_s + I_b,s R_sum``), ``phi_d`` (the
        derivative capacitor's ``exp(-dt / tau_d)``, 1 where ``Cd = 0``) and ``has_d``."""
        return {"c0_p": float(self._c0_p[index]), "kp": float(self._kp[index]),
                "h0_d": float(self._h0_d[index]), "n": float(self._n[index]),
                "k_dt": float(self._k_dt[index]), "ib_dt": float(self._ib_dt),
                "k3": float(self._k3), "phi_d": float(self._phi_d[index]),
                "has_d": bool(self._has_d[index])}
