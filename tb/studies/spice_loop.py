"""The PID block closed around a channel's plant in ngspice, against the project's loops.

:func:`loop_netlist` is the netlist of :func:`tb.studies.spice.pid_block_lines` driven by an
error amplifier (``e = clip(v_ref - v_meas)`` to the op-amp rails, as ``PidSimulator``'s
``clip_input``), the averaged PWM driver (``v_act = clip(gain u + offset, v_min, v_max)``,
:class:`~analog_models.closed_loop.LinearActuator`) and the plant as its equivalent circuit:

* motor (and the gyro's geared motor, with ``k_t``, ``k_e`` times the gear ratio and the
  axis's inertia and friction): armature ``R`` and ``L`` in series with the back-EMF
  ``k_e w`` (a voltage source); the speed ``w`` (rad/s) is a node voltage, inertia ``J`` a
  capacitor, viscous friction a conductance ``b``, the torque ``k_t i`` a current-controlled
  current source, the load torque a current source;
* tachometer F/V: the charge pump's averaged current ``q p |w| / 2 pi`` into its load
  resistor and filter capacitor, returned to the 0 V supply rail (node ``vss`` at -2.5 V from
  ``V_MID``);
* rate gyro: its first-order filter at the gyro's bandwidth, ``offset + sensitivity w_f``;
* heated block: the heater power ``V^2 / R`` (or ``V_s |V| / R`` with a PWM supply) as a
  current into the heat capacity (a capacitor, node voltage = temperature in C), the thermal
  resistance to the ambient (a voltage source); the AD22100's die-temperature lag, then its
  transfer;
* every sensor clipped to its output swing, then the AFE buffer's.

The loop starts where :meth:`analog_models.closed_loop.ClosedLoop.step` starts it: the plant
in equilibrium at ``v_initial``, the integrator holding the actuator value, the reference
stepping to ``v_final`` (:data:`STEP_DELAY` into the SPICE run).

:func:`loop_check` runs it and compares overshoot, 2 % settling time and final value with
(a) the fitness loop's model (:class:`~analog_models.closed_loop.ClosedLoop` with the ideal
2-state :meth:`~analog_models.pid_circuit.PidCircuit.state_space`, what
:class:`tb.bridge.evaluation.Evaluator` runs) and (b) :class:`PidSimulator` (stage
saturation, soft wind-up, slew) in a loop with the same ZOH plant.
"""

from __future__ import annotations

import math

import numpy as np

from analog_models.circuit_controller import CircuitController
from analog_models.closed_loop import BatchedController, step_metrics
from analog_models.opamp import V_MID
from tb.bridge.evaluation import channel_preset, circuit_for
from tb.studies.spice import analysis_lines, pid_block_lines, run_ngspice


def _f(x):
    return f"{float(x):.10g}"

__all__ = ["loop_netlist", "pid_simulator_loop", "closed_loop_model", "loop_check",
           "loop_summary", "STEP_DELAY"]


#: the reference steps this late in the SPICE run (s), and the comparison shifts SPICE's time
#: by it: a step 1 ns after a ``uic`` start made the thermal loop's first Newton steps fail
#: ("timestep too small")
STEP_DELAY = 10e-6


def _initial(channel, circuit):
    plant = channel.plant
    op = plant.operating_point(output=channel.v_initial)
    u0 = float(channel.actuator.inverse(op.actuator))
    return op, u0


def _motor_lines(motor, i0, w0, kt, ke, inertia, friction, load):
    """Armature (R, L, back-EMF ``ke w``) driven from node ``ma``; rotor speed node ``w``."""
    return [
        "* armature: R, L, back-EMF k_e w",
        f"RM ma mb {_f(motor.resistance)}",
        f"LM mb mc {_f(motor.inductance)} ic={_f(i0)}",
        f"EEMF mc 0 w 0 {_f(ke)}",
        "* rotor: node w = speed (rad/s); J a capacitor, b a conductance, k_t i a CCCS",
        f"CJ w 0 {_f(inertia)} ic={_f(w0)}",
        f"RB w 0 {_f(1.0 / friction)}",
        f"FT 0 w EEMF {_f(kt)}",
        f"ILOAD w 0 {_f(load)}"]


def _plant_lines(channel, op):
    """The channel's plant and sensor from the actuator node ``ma`` to the raw sensor voltage
    node ``vs`` (from ``V_MID``), as equivalent circuits."""
    plant, sensor = channel.plant.plant, channel.plant.sensor
    x = [float(v) for v in op.x]
    if channel.name == "motor":
        k_pump = sensor.charge_per_pulse * sensor.pulses_per_rev / (2.0 * math.pi)
        return _motor_lines(plant, x[0], x[1], plant.torque_constant,
                            plant.back_emf_constant, plant.inertia, plant.viscous_friction,
                            plant.load_torque) + [
            "* tachometer F/V: charge pump current q p |w| / 2 pi into R_load || C_filter,",
            "* returned to the 0 V rail (node vss)",
            f"Vss vss 0 {_f(-V_MID)}",
            f"Bpump vss vt I = {_f(k_pump)}*abs(v(w))",
            f"RL vt vss {_f(sensor.load_resistance)}",
            f"CF vt vss {_f(sensor.filter_capacitance)} ic={_f(x[2])}",
            f"Bvs vs 0 V = v(vt) - v(vss) - {_f(V_MID)}"]
    if channel.name == "gyro":
        m, n = plant.motor, plant.gear_ratio
        wc = 2.0 * math.pi * sensor.bandwidth
        return _motor_lines(m, x[0], x[1], n * m.torque_constant, n * m.back_emf_constant,
                            plant.inertia, plant.friction, plant.disturbance_torque) + [
            "* rate gyro: first-order filter at its bandwidth (R 1 MOhm, C 1/(wc R))",
            "RG w wf 1e6", f"CG wf 0 {_f(1.0 / (wc * 1e6))} ic={_f(x[2])}",
            f"Bvs vs 0 V = {_f(sensor.offset)} + {_f(sensor.sensitivity)}*v(wf) - {_f(V_MID)}"]
    if channel.name == "thermal":
        rh = plant.heater_resistance
        heat = (f"v(ma)*v(ma)/{_f(rh)}" if plant.pwm_supply is None
                else f"{_f(plant.pwm_supply)}*abs(v(ma))/{_f(rh)}")
        tau = sensor.time_constant
        return [
            "* heated block: node tb = temperature (C); heater power P a current into the",
            "* heat capacity (a capacitor), thermal resistance to the ambient (a source)",
            f"Bheat 0 tb I = {heat}",
            f"CTH tb 0 {_f(plant.heat_capacity)} ic={_f(x[0])}",
            f"RTH tb amb {_f(plant.thermal_resistance)}",
            f"VAMB amb 0 {_f(plant.ambient)}",
            "* AD22100: die temperature lag (R 1 MOhm, C tau / R), then its transfer",
            "RDIE tb td 1e6", f"CDIE td 0 {_f(tau / 1e6)} ic={_f(x[1])}",
            f"Bvs vs 0 V = {_f(sensor.linear_model().y0)} + {_f(sensor.sensitivity)}*v(td) - "
            f"{_f(V_MID)}"]
    raise ValueError(f"no equivalent circuit for channel {channel.name!r}")


def loop_netlist(channel_name, codes, *, output=None, t_step=None, circuit=None):
    """The channel's loop in ngspice (module docstring); writes ``time v_meas u`` to
    ``output`` on the channel's sample grid when given."""
    ch = channel_preset(channel_name)
    c = circuit_for(ch) if circuit is None else circuit
    afe, act, sensor = ch.plant.afe, ch.actuator, ch.plant.sensor
    op, u0 = _initial(ch, c)
    dt = ch.dt if t_step is None else t_step
    t_stop = ch.window + STEP_DELAY
    lo, hi = c.rails
    s_lo, s_hi = sensor.output_range
    r0, r1 = ch.v_initial - V_MID, ch.v_final - V_MID
    lines = [f"* swarmpid {ch.name} loop, codes {','.join(str(int(x)) for x in codes)}",
             "* node 0 is V_MID (2.5 V absolute)",
             f"Vref ref 0 PWL(0 {_f(r0)} {_f(STEP_DELAY)} {_f(r0)} {_f(STEP_DELAY + 1e-9)} "
             f"{_f(r1)} {_f(t_stop)} {_f(r1)})",
             "* error amplifier, clipped to the rails as PidSimulator's clip_input",
             f"Be e 0 V = max(min(v(ref)-v(vm), {_f(hi)}), {_f(lo)})"]
    lines += pid_block_lines(c, codes, v_ci=u0)
    lines += [
        "* averaged PWM driver: v_act = clip(gain u + offset, v_min, v_max)",
        f"Bact ma 0 V = max(min({_f(act.gain)}*v(u)+{_f(act.offset)}, {_f(act.v_max)}), "
        f"{_f(act.v_min)})"]
    lines += _plant_lines(ch, op)
    a = f"v(vs)+{_f(V_MID)}"
    lines += [
        "* sensor output swing, AFE buffer swing; v_meas from V_MID",
        f"Bm vm 0 V = max(min({_f(afe.gain)}*max(min({a}, {_f(s_hi)}), {_f(s_lo)})"
        f"+{_f(afe.offset)}, {_f(afe.v_max)}), {_f(afe.v_min)}) - {_f(V_MID)}",
        # the op-amps start at their equilibrium outputs (e = 0, integrator holding u0)
        f".ic v(xi.x)={_f(-u0)} v(xs.x)={_f(u0)}"]
    lines += analysis_lines(dt, t_stop, output, "v(vm) v(u)")
    return "\n".join(lines) + "\n"


def pid_simulator_loop(channel, circuit, codes, *, dt=None):
    """``v_meas`` (V, absolute) of the step experiment with :class:`PidSimulator` as the
    controller and the channel's ZOH plant (:meth:`Plant.discretise`), sampled every ``dt``."""
    dt = channel.dt if dt is None else dt
    n = int(round(channel.window / dt))
    plant = channel.plant
    md = plant.discretise(dt)
    op, u0 = _initial(channel, circuit)
    w = plant.nominal_disturbance()
    xi = md.lift(op.x, op.p)
    sim = circuit.simulator(codes, dt, state=circuit.initial_state(codes, v_ci=u0))
    v_out = np.empty(n)
    const = md.Ed @ w + md.gd
    for k in range(n):
        y = md.Cd @ xi + md.Fd @ w + md.y0
        v = float(plant.output_map(np.float64(y)))
        u = float(sim.step(channel.v_final - v)[0])
        a = float(channel.actuator.apply(u))
        xi = md.Ad @ xi + md.Bd * float(plant.input_map(a)) + const
        v_out[k] = v
    return v_out


def closed_loop_model(channel, circuit, codes, controller="circuit"):
    """``v_meas`` of a fitness loop's model: :class:`ClosedLoop` with the ideal 2-state
    state space and its hard integrator clamp (``controller="circuit"``, what
    :class:`Evaluator` runs by default), or with every stage on its rails
    (``"saturating"``: :class:`~analog_models.circuit_controller.CircuitController`)."""
    if controller == "saturating":
        ctrl = CircuitController(circuit, np.atleast_2d(codes))
    else:
        ctrl = BatchedController.from_state_space(circuit.state_space(codes), circuit.rails,
                                                  *circuit.state_limits())
    return channel.step_response(ctrl).v_meas[0]


def _figures(t, v, channel):
    m = step_metrics(t, v[None, :], channel.v_final, channel.v_initial)
    return {"overshoot": float(m["overshoot"][0]), "settling_time": float(m["settling_time"][0]),
            "final": float(v[-1])}


def loop_check(channel_name, codes, *, circuit=None):
    """Overshoot (%), 2 % settling time (s) and final ``v_meas`` (V) of the channel's step
    experiment: SPICE, ``ClosedLoop`` (ideal state space; and with every stage on its rails)
    and ``PidSimulator`` in a loop.

    Returns
    -------
    dict of str to dict
        ``{"spice": ..., "closed_loop": ..., "saturating": ..., "pid_simulator": ...}``, each
        with
        ``overshoot``, ``settling_time`` (``inf``: not within 2 % by the window's end),
        ``final``; the two models also with ``max_dv``, the largest ``|v_meas - v_spice|``
        (V) on the channel's sample grid. ``circuit``: the PID circuit (default
        ``circuit_for`` of the channel).
    """
    ch = channel_preset(channel_name)
    c = circuit_for(ch) if circuit is None else circuit
    name = "loop_out.txt"
    data = run_ngspice(loop_netlist(channel_name, codes, output=name, circuit=c), name)
    n = ch.n_steps
    t = np.arange(n) * ch.dt
    v_spice = np.interp(t + STEP_DELAY, data[:, 0], data[:, 1]) + V_MID
    v_cl = closed_loop_model(ch, c, codes)
    v_sat = closed_loop_model(ch, c, codes, controller="saturating")
    v_ps = pid_simulator_loop(ch, c, codes)
    out = {"spice": _figures(t, v_spice, ch), "closed_loop": _figures(t, v_cl, ch),
           "saturating": _figures(t, v_sat, ch), "pid_simulator": _figures(t, v_ps, ch)}
    for key, v in (("closed_loop", v_cl), ("saturating", v_sat), ("pid_simulator", v_ps)):
        out[key]["max_dv"] = float(np.max(np.abs(v - v_spice)))
    return out


def loop_summary(channel_name, codes, result):
    """Lines for the command line: the three loops' figures and the model-SPICE differences."""
    c = ",".join(str(int(x)) for x in codes)
    lines = [f"{channel_name} codes {c}, step {channel_preset(channel_name).v_initial:g} -> "
             f"{channel_preset(channel_name).v_final:g} V:"]
    for key, label in (("spice", "SPICE"), ("closed_loop", "ClosedLoop (fitness)"),
                       ("saturating", "ClosedLoop (saturating)"),
                       ("pid_simulator", "PidSimulator loop")):
        m = result[key]
        extra = (f", max |dv_meas - SPICE| {m['max_dv'] * 1e3:.3g} mV" if "max_dv" in m
                 else "")
        lines.append(f"  {label:22s} overshoot {m['overshoot']:.3f} %, 2 % settling "
                     f"{m['settling_time']:.4g} s, final {m['final']:.5f} V{extra}")
    return lines
