"""A closed loop of one controller stepped sample by sample on Python floats.

:meth:`ClosedLoop.simulate <analog_models.closed_loop.ClosedLoop.simulate>` is written for
batches: on a batch of one each numpy operation costs ~1 us, and the live experiments of
``tb/studies/live_loop.py`` and the bridge's live channels run one loop for millions of samples.
:class:`ScalarLoop` is the same recursion (the same maps, clips and order of operations) as
straight-line Python compiled for one controller's matrices, for the linear
:class:`~analog_models.closed_loop.BatchedController` and the stage-saturating
:class:`~analog_models.circuit_controller.CircuitController` alike; it agrees with
``ClosedLoop.simulate`` to rounding (~1e-15 V; ``tests/test_live_loop.py``,
``tests/test_saturating_fitness.py``) at ~6x its speed.
"""

import math

import numpy as np

from .afe import Afe
from .circuit_controller import CircuitController
from .closed_loop import LinearActuator, Plant, SensedPlant, Sensor
from .thermal import ThermalPlant

__all__ = ["ScalarLoop", "python_maps"]


def python_maps(loop):
    """Pure-Python ``(output_map, actuator, input_map)`` of ``loop`` when its maps are the
    library's plain ones (sensor clip, AFE, linear actuator, identity or heater input), checked
    to give the very same floats as the numpy maps on probe points; else None. (A numpy ufunc
    on one float costs ~1 us: these maps are most of a scalar sample's time.)"""
    plant, a = loop.plant, loop.actuator
    if type(plant).output_map is not SensedPlant.output_map or \
            type(plant).input_map is not SensedPlant.input_map or \
            type(a).apply is not LinearActuator.apply:
        return None
    sensor, afe, inner = plant.sensor, plant.afe, plant.plant
    if sensor is not None and type(sensor).output_map is not Sensor.output_map:
        return None
    if afe is not None and type(afe).apply is not Afe.apply:
        return None
    s_lo, s_hi = (-math.inf, math.inf) if sensor is None else map(float, sensor.output_range)
    a_g, a_o, a_lo, a_hi = (float(afe.gain), float(afe.offset), float(afe.v_min),
                            float(afe.v_max)) if afe is not None else (1.0, 0.0, -math.inf,
                                                                       math.inf)
    g, o, lo, hi = float(a.gain), float(a.offset), float(a.v_min), float(a.v_max)

    def out_map(y):
        y = min(max(y, s_lo), s_hi)
        return min(max(a_g * y + a_o, a_lo), a_hi) if afe is not None else y

    def act(u):
        return min(max(g * u + o, lo), hi)

    if type(inner).input_map is Plant.input_map:
        def in_map(v):
            return v
    elif type(inner).input_map is ThermalPlant.input_map and inner.pwm_supply is None:
        r = float(inner.heater_resistance)

        def in_map(v):
            return v * v / r
    else:
        return None
    probe = np.concatenate([np.linspace(-12.0, 12.0, 481), [0.0, 1e-3, -1e-3, 2.5]])
    for fast, ref in ((out_map, plant.output_map), (act, a.apply), (in_map, plant.input_map)):
        want = np.asarray(ref(probe), dtype=float)
        if not np.array_equal(np.array([fast(float(x)) for x in probe]), want):
            return None
    return out_map, act, in_map


class ScalarLoop:
    """One controller's closed loop stepped sample by sample on Python floats.

    The recursion of :meth:`ClosedLoop.simulate` for a batch of one (same order of the maps,
    rails, state limits and state guard), on the lifted plant state ``X`` (plant states and
    delay line) and the controller state ``Xc``. The controller is a
    :class:`~analog_models.closed_loop.BatchedController` (linear, ``u`` and states clipped) or
    a :class:`CircuitController` without binding slew (the
    :class:`~analog_models.pid_circuit.PidSimulator` step: every stage on its rails, the
    capacitors' railed segments solved by the simulator's own piecewise-affine solution).
    """

    def __init__(self, loop, controller):
        md = loop.model
        self.loop = loop
        a = loop.actuator
        # the maps ClosedLoop uses (numpy, on one float), or their pure-Python equals
        self.out_map, self.in_map = loop.plant.output_map, loop.plant.input_map
        self.act = a.apply if hasattr(a, "apply") else a.averaged if hasattr(a, "averaged") \
            else a
        fast = python_maps(loop)
        if fast is not None:
            self.out_map, self.act, self.in_map = fast
        else:
            om, ac, im = self.out_map, self.act, self.in_map
            self.out_map = lambda y: float(om(y))
            self.act = lambda u: float(ac(u))
            self.in_map = lambda v: float(im(v))
        self._fn = None
        self.N, self.n = md.n_states, md.n_plant
        w = loop.plant.nominal_disturbance()
        self.c_state = [float(c) for c in md.Ed @ w + md.gd]
        self.c_out = float(md.Fd @ w + md.y0)
        self.Ad = [[float(a) for a in row] for row in md.Ad]
        self.Bd = [float(b) for b in md.Bd]
        self.Cd = [float(c) for c in md.Cd]
        self.g = float(loop.state_guard)
        self.circuit = None
        if isinstance(controller, CircuitController):
            self._circuit_constants(controller, loop.dt)
            return
        Acd, Bcd = controller.discretise(loop.dt)
        self.nc = nc = controller.n_states
        self.Acd = [[float(Acd[0, i, j]) for j in range(nc)] for i in range(nc)]
        self.Bcd = [float(b) for b in Bcd[0]]
        self.Cc = [float(c) for c in controller.C[0]]
        self.Dc = float(controller.D[0])
        self.umin, self.umax = float(controller.u_min[0]), float(controller.u_max[0])
        g = loop.state_guard
        self.xmin = [float(v) for v in np.clip(controller.x_min[0], -g, g)]
        self.xmax = [float(v) for v in np.clip(controller.x_max[0], -g, g)]

    def _circuit_constants(self, controller, dt):
        """The per-code constants of :class:`~analog_models.pid_circuit.PidSimulator`'s step
        for a batch-1 :class:`CircuitController` (the same floats, so the same results)."""
        if controller.batch != 1:
            raise ValueError(f"ScalarLoop controller must be a batch of 1, not "
                             f"{controller.batch}")
        sim = controller.circuit.simulator(controller.codes, dt)
        if sim.slew_binds:
            # the stage outputs would be states of their own; ClosedLoop.simulate has them
            raise ValueError(f"ScalarLoop cannot step a circuit whose slew binds (slew_rate x "
                             f"dt under the rail span at dt = {dt:g} s)")
        c = controller.circuit
        lo, hi = c.rails
        _, vos_i, vos_d, _ = c.offsets
        gd = c.derivative_summer_gain
        kc = sim.step_constants(0)
        self.nc = 2
        self.circuit = sim
        self.k = {"GAIN": controller.input_gain, "LO": lo, "HI": hi, "C0P": kc["c0_p"],
                  "KP": kc["kp"], "VOSI": vos_i, "VOSD": vos_d, "H0D": kc["h0_d"],
                  "NN": kc["n"], "GD": gd, "K3": kc["k3"],
                  "ATT": c.integrator_attenuation, "KDT": kc["k_dt"], "IBDT": kc["ib_dt"],
                  "PHI": kc["phi_d"]}
        self.has_d = kc["has_d"]
        one = np.zeros(1, dtype=int)

        def railed_i(z_i, ae):
            return float(sim.railed_integrator(one, np.array([z_i]), np.array([ae]))[0])

        def railed_d(z_d, e, h_d):
            return float(sim.railed_derivative(one, np.array([z_d]), np.array([e]),
                                               np.array([h_d]))[0])

        self.railed = (railed_i, railed_d)

    def _circuit_lines(self, const):
        """PidSimulator's step (no slew) on floats: ``u`` from ``e``, then ``c0, c1`` (the
        integrator and derivative capacitor voltages) advanced; same operations, same order."""
        for name, value in self.k.items():
            const(name, value)
        lines = ["g = e * GAIN" if self.k["GAIN"] != 1.0 else "g = e",
                 "g = _min(_max(g, LO), HI)",
                 "vp = _min(_max(C0P - KP * g, LO), HI)",
                 "zi = VOSI - c0",
                 "vi = _min(_max(zi, LO), HI)",
                 "hd = H0D - NN * g",
                 "zd = NN * c1 + hd",
                 "vd = _min(_max(zd, LO), HI)",
                 "u = _min(_max(K3 - (vp + vi + GD * vd), LO), HI)",
                 "ae = ATT * g",
                 "n0 = c0 + KDT * (ae - VOSI) - IBDT",
                 "ze = VOSI - n0",
                 "if not (LO < zi < HI and LO <= ze <= HI): n0 = railed_i(zi, ae)",
                 "tg = g - VOSD",
                 "n1 = tg + (c1 - tg) * PHI"]
        if self.has_d:
            lines += ["ze = NN * n1 + hd",
                      "if not (LO < zd < HI and LO <= ze <= HI): n1 = railed_d(zd, g, hd)"]
        return lines + ["c0, c1 = n0, n1"]

    def _compile(self):
        """The sample loop as straight-line Python for these matrices (zero terms dropped:
        adding ``0.0 * x`` changes no float), the constants bound as default arguments."""
        N, nc = self.N, self.nc
        k = {}

        def const(name, value):
            k[name] = float(value)
            return name

        def dot(terms, start):
            parts = [start] + [f"{const(c, a)} * {x}" for c, a, x in terms if a != 0.0]
            return " + ".join(parts)

        xs = [f"x{i}" for i in range(N)]
        cs = [f"c{i}" for i in range(nc)]
        body = [
            f"y = {dot([(f'CD{i}', self.Cd[i], xs[i]) for i in range(N)], '0.0')}",
            f"v = out_map(y + {const('COUT', self.c_out)})",
            "e = ref - v",
        ]
        if self.circuit is not None:
            body += self._circuit_lines(const)
        else:
            dc = const("DC", self.Dc)
            body += [
                f"u = {dot([(f'CC{i}', self.Cc[i], cs[i]) for i in range(nc)], dc + ' * e')}",
                f"u = _min(_max(u, {const('UMIN', self.umin)}), {const('UMAX', self.umax)})"]
            for i in range(nc):
                expr = dot([(f"AC{i}_{j}", self.Acd[i][j], cs[j]) for j in range(nc)],
                           f"{const(f'BC{i}', self.Bcd[i])} * e")
                body.append(f"n{i} = _min(_max({expr}, {const(f'XMIN{i}', self.xmin[i])}), "
                            f"{const(f'XMAX{i}', self.xmax[i])})")
            if nc:
                body.append(f"{', '.join(cs)} = {', '.join(f'n{i}' for i in range(nc))}")
        body.append("p = in_map(act(u))")
        const("G", self.g)
        const("NG", -self.g)
        for i in range(N):
            expr = dot([(f"AD{i}_{j}", self.Ad[i][j], xs[j]) for j in range(N)], "0.0")
            expr += f" + {const(f'BD{i}', self.Bd[i])} * p + {const(f'CS{i}', self.c_state[i])}"
            body.append(f"t{i} = _min(_max({expr}, NG), G)")
        # (one state: "x0 = t0"; a trailing comma would unpack a float)
        body.append(f"{', '.join(xs)} = {', '.join(f't{i}' for i in range(N))}")
        body.append("vs[k] = v; es[k] = e; us[k] = u")
        state = xs + cs
        args = ", ".join(state + ["ref", "n", "out_map", "act", "in_map", "vs", "es", "us"]
                         + [f"{name}={name}" for name in k] + ["_min=min", "_max=max"]
                         + (["railed_i=railed_i", "railed_d=railed_d"] if self.circuit
                            is not None else []))
        src = (f"def run({args}):\n    for k in range(n):\n"
               + "".join(f"        {line}\n" for line in body)
               + f"    return ({', '.join(state)}{',' if len(state) == 1 else ''})\n")
        ns = dict(k)
        if self.circuit is not None:
            ns["railed_i"], ns["railed_d"] = self.railed
        exec(compile(src, "<ScalarLoop>", "exec"), ns)   # noqa: S102
        return ns["run"]

    def run(self, X, Xc, ref, n_steps):
        """``n_steps`` samples at reference ``ref`` from ``(X, Xc)``: ``(v, e, u, X, Xc)``
        (three float arrays of ``n_steps`` samples, the final states as lists)."""
        if self._fn is None:
            self._fn = self._compile()
        vs, es, us = [0.0] * n_steps, [0.0] * n_steps, [0.0] * n_steps
        state = self._fn(*[float(x) for x in X], *[float(x) for x in Xc], float(ref),
                         n_steps, self.out_map, self.act, self.in_map, vs, es, us)
        return (np.array(vs), np.array(es), np.array(us), list(state[:self.N]),
                list(state[self.N:]))
