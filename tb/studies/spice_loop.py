"""The PID block closed around the motor channel's plant in ngspice, against the project's loops.

:func:`motor_loop_netlist` is the netlist of :func:`tb.studies.spice.pid_block_lines` driven by
an error amplifier (``e = clip(v_ref - v_meas)`` to the op-amp rails, as ``PidSimulator``'s
``clip_input``), the averaged PWM driver (``v_act = clip(2.4 u, 0, 6 V)``,
:class:`~analog_models.closed_loop.LinearActuator`) and the plant as its equivalent circuit:

* motor armature: ``R`` and ``L`` in series with the back-EMF ``k_e w`` (a voltage source);
* rotor: the speed ``w`` (rad/s) is a node voltage; inertia ``J`` is a capacitor, viscous
  friction a conductance ``b``, the torque ``k_t i`` a current-controlled current source,
  the load torque a current source;
* tachometer F/V: the charge pump's averaged current ``q p |w| / 2 pi`` into its load
  resistor and filter capacitor, returned to the 0 V supply rail (node ``vss`` at -2.5 V from
  ``V_MID``), clipped to 0..5 V, then the unity AFE buffer's swing.

The loop starts where :meth:`analog_models.closed_loop.ClosedLoop.step` starts it: the plant
in equilibrium at ``v_initial``, the integrator holding the actuator value, the reference
stepping to ``v_final`` at ``t = 0``.

:func:`motor_loop_check` runs it and compares overshoot, 2 % settling time and final value
with (a) the fitness loop's model (:class:`~analog_models.closed_loop.ClosedLoop` with the
ideal 2-state :meth:`~analog_models.pid_circuit.PidCircuit.state_space`, what
:class:`tb.bridge.evaluation.Evaluator` runs) and (b) :class:`PidSimulator` (stage
saturation, soft wind-up, slew) in a loop with the same ZOH plant.
"""

from __future__ import annotations

import math

import numpy as np

from analog_models.closed_loop import BatchedController, step_metrics
from analog_models.opamp import V_MID
from tb.bridge.evaluation import channel_preset, circuit_for
from tb.studies.spice import OPTIONS, pid_block_lines, run_ngspice


def _f(x):
    return f"{float(x):.10g}"

__all__ = ["motor_loop_netlist", "pid_simulator_loop", "closed_loop_model", "motor_loop_check"]


def _initial(channel, circuit):
    plant = channel.plant
    op = plant.operating_point(output=channel.v_initial)
    u0 = float(channel.actuator.inverse(op.actuator))
    return op, u0


def motor_loop_netlist(codes, *, output=None, t_step=None, channel=None, circuit=None):
    """The motor channel's loop in ngspice (module docstring); writes ``time v_meas u`` to
    ``output`` on the channel's sample grid when given."""
    ch = channel_preset("motor") if channel is None else channel
    c = circuit_for(ch) if circuit is None else circuit
    motor, tach, afe = ch.plant.plant, ch.plant.sensor, ch.plant.afe
    act = ch.actuator
    op, u0 = _initial(ch, c)
    i0, w0, vt0 = (float(x) for x in op.x)
    dt = ch.dt if t_step is None else t_step
    t_stop = ch.window
    lo, hi = c.rails
    k_pump = tach.charge_per_pulse * tach.pulses_per_rev / (2.0 * math.pi)
    r0, r1 = ch.v_initial - V_MID, ch.v_final - V_MID
    lines = [f"* swarmpid motor loop, codes {','.join(str(int(x)) for x in codes)}",
             "* node 0 is V_MID (2.5 V absolute)",
             f"Vref ref 0 PWL(0 {_f(r0)} 1e-9 {_f(r1)} {_f(t_stop)} {_f(r1)})",
             f"Be e 0 V = max(min(v(ref)-v(vm), {_f(hi)}), {_f(lo)})"]
    lines += pid_block_lines(c, codes, v_ci=u0)
    lines += [
        "* averaged PWM driver: v_act = clip(gain u + offset, v_min, v_max)",
        f"Bact ma 0 V = max(min({_f(act.gain)}*v(u)+{_f(act.offset)}, {_f(act.v_max)}), "
        f"{_f(act.v_min)})",
        "* motor armature: R, L, back-EMF k_e w",
        f"RM ma mb {_f(motor.resistance)}",
        f"LM mb mc {_f(motor.inductance)} ic={_f(i0)}",
        f"EEMF mc 0 w 0 {_f(motor.back_emf_constant)}",
        "* rotor: node w = speed (rad/s); J a capacitor, b a conductance, k_t i a CCCS",
        f"CJ w 0 {_f(motor.inertia)} ic={_f(w0)}",
        f"RB w 0 {_f(1.0 / motor.viscous_friction)}",
        f"FT 0 w EEMF {_f(motor.torque_constant)}",
        f"ILOAD w 0 {_f(motor.load_torque)}",
        "* tachometer F/V: charge pump current q p |w| / 2 pi into R_load || C_filter",
        f"Vss vss 0 {_f(-V_MID)}",
        f"Bpump vss vt I = {_f(k_pump)}*abs(v(w))",
        f"RL vt vss {_f(tach.load_resistance)}",
        f"CF vt vss {_f(tach.filter_capacitance)} ic={_f(vt0)}",
        "* sensor clip 0..supply, AFE unity buffer swing; v_meas from V_MID",
        f"Bm vm 0 V = max(min({_f(afe.gain)}*max(min(v(vt)-v(vss), {_f(tach.supply)}), 0)"
        f"+{_f(afe.offset)}, {_f(afe.v_max)}), {_f(afe.v_min)}) - {_f(V_MID)}",
        # the op-amps start at their equilibrium outputs (e = 0, integrator holding u0)
        f".ic v(xi.x)={_f(-u0)} v(xs.x)={_f(u0)}",
        OPTIONS,
        f".tran {_f(dt)} {_f(t_stop)} 0 {_f(dt)} uic"]
    if output is None:
        lines.append(".print tran v(vm) v(u)")
    else:
        lines += [".control", "set wr_singlescale", "run", "linearize v(vm) v(u)",
                  f"wrdata {output} v(vm) v(u)", "quit", ".endc"]
    lines.append(".end")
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


def closed_loop_model(channel, circuit, codes):
    """``v_meas`` of the fitness loop's model: :class:`ClosedLoop` with the ideal 2-state
    state space and its hard integrator clamp (what :class:`Evaluator` runs)."""
    ctrl = BatchedController.from_state_space(circuit.state_space(codes), circuit.rails,
                                              *circuit.state_limits())
    return channel.step_response(ctrl).v_meas[0]


def _figures(t, v, channel):
    m = step_metrics(t, v[None, :], channel.v_final, channel.v_initial)
    return {"overshoot": float(m["overshoot"][0]), "settling_time": float(m["settling_time"][0]),
            "final": float(v[-1])}


def motor_loop_check(codes):
    """Overshoot (%), 2 % settling time (s) and final ``v_meas`` (V) of the motor's step
    experiment: SPICE, ``ClosedLoop`` (ideal state space) and ``PidSimulator`` in a loop.

    Returns
    -------
    dict of str to dict
        ``{"spice": ..., "closed_loop": ..., "pid_simulator": ...}``, each with
        ``overshoot``, ``settling_time``, ``final``.
    """
    ch = channel_preset("motor")
    c = circuit_for(ch)
    name = "loop_out.txt"
    data = run_ngspice(motor_loop_netlist(codes, output=name, channel=ch, circuit=c), name)
    n = ch.n_steps
    t = np.arange(n) * ch.dt
    v_spice = np.interp(t, data[:, 0], data[:, 1]) + V_MID
    return {"spice": _figures(t, v_spice, ch),
            "closed_loop": _figures(t, closed_loop_model(ch, c, codes), ch),
            "pid_simulator": _figures(t, pid_simulator_loop(ch, c, codes), ch)}
