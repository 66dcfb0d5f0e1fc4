"""Fast exact propagation of one closed loop while it behaves affinely.

The live loop of a channel in the mixed-signal bridge is one candidate (batch 1), stepped
thousands of samples at a time with :meth:`~analog_models.closed_loop.ClosedLoop.simulate`,
whose per-sample cost is a few dozen tiny numpy operations (~26 us). Most of the time none of the
loop's nonlinearities is active: the PID output is inside its rails, the integrator inside its
limits, the actuator and the sensor maps on their linear stretches. Then the sampled loop is an
affine recursion ``z_(k+1) = M z_k + q`` of the stacked plant and controller state ``z``, and a
block of ``J`` samples is one matrix product with the precomputed ``[M^0 .. M^(J-1)]``.

:class:`AffineLoopStepper` propagates a block that way, then *checks* it: every sample of the
block is pushed through the real maps (actuator, plant input map, sensor / front-end output map)
and the rails and state limits; when the affine prediction differs from what the nonlinear step
would have computed by more than ``tol`` anywhere in the block (a rail hit, a clip, a curved map
such as a heater's ``V^2/R``), the block is redone with ``ClosedLoop.simulate``, exactly.
The accepted blocks agree with the step-by-step loop to rounding (~1e-13 V, tested against it);
the check, not an assumption about the channel, decides which path runs.
"""

import numpy as np

from .closed_loop import BatchedController, ClosedLoop, LoopResult

__all__ = ["AffineLoopStepper"]


class AffineLoopStepper:
    """Propagate one controller's closed loop in affine blocks, falling back to exact steps.

    Parameters
    ----------
    loop : ClosedLoop
    controller : BatchedController
        One candidate (batch 1).
    v_ref : float
        The constant reference of the runs.
    block : int
        Samples per affine block J (the precomputed powers of ``M``).
    tol : float
        Largest accepted difference between a block's affine prediction and the nonlinear maps
        evaluated on it: in volts on the output map, relative to ``1 + |p|`` on the plant input
        ``p``. The default 1e-12 admits rounding only, so a curved map (even nearly straight
        over a block) is stepped exactly.

    Attributes
    ----------
    affine_samples, exact_samples : int
        Samples propagated each way so far (for benchmarks and tests).

    Raises
    ------
    TypeError, ValueError
        For a wrong loop or controller, a batch other than 1, or a bad ``block``/``tol``.

    Examples
    --------
    >>> from analog_models.closed_loop import ideal_pid
    >>> from analog_models.channels import gyro_channel
    >>> ch = gyro_channel()
    >>> loop = ch.closed_loop()
    >>> stepper = AffineLoopStepper(loop, ideal_pid(2.0, 50.0, 0.0, 1e-3), ch.v_final)
    >>> op = loop.plant.operating_point(output=ch.v_initial)
    >>> res = stepper.simulate(3000, op.x, float(op.p), [[0.0, 0.0]])
    >>> stepper.affine_samples > stepper.exact_samples
    True
    """

    def __init__(self, loop, controller, v_ref, *, block=64, tol=1e-12):
        cls = "AffineLoopStepper"
        if not isinstance(loop, ClosedLoop):
            raise TypeError(f"{cls} loop must be a ClosedLoop, not {loop!r}")
        if not isinstance(controller, BatchedController):
            raise TypeError(f"{cls} controller must be a BatchedController, not {controller!r}")
        if controller.batch != 1:
            raise ValueError(f"{cls} controller must hold one candidate, not {controller.batch}")
        if isinstance(block, bool) or not isinstance(block, (int, np.integer)) or block < 1:
            raise ValueError(f"{cls} block must be a positive integer, not {block!r}")
        if not (isinstance(tol, (int, float)) and tol > 0):
            raise ValueError(f"{cls} tol must be a positive number, not {tol!r}")
        self.loop, self.controller = loop, controller
        self.v_ref = float(v_ref)
        self.block = int(block)
        self.tol = float(tol)
        md = loop.model
        # A longer delay line than one held input cannot be restarted from (x, p_prev).
        self.usable = md.n_states - md.n_plant <= 1
        self.affine_samples = 0
        self.exact_samples = 0
        Acd, Bcd = controller.discretise(loop.dt)
        self._Acd, self._Bcd = Acd[0], Bcd[0]
        self._Cc, self._Dc = controller.C[0], float(controller.D[0])
        self._umin, self._umax = float(controller.u_min[0]), float(controller.u_max[0])
        self._xmin, self._xmax = controller.x_min[0], controller.x_max[0]
        w = loop.plant.nominal_disturbance()
        self._c_state = md.Ed @ w + md.gd
        self._c_out = float(md.Fd @ w + md.y0)
        self._lin = None            # (slopes, matrices) of the current linearisation
        self._backoff = self._wait = 0

    # -- the affine model -------------------------------------------------------------------

    def _slope(self, f, x):
        h = 1e-2 * (1.0 + abs(x))
        f0, f1 = (float(np.asarray(f(np.array([v])), float).reshape(-1)[0]) for v in (x, x + h))
        a = (f1 - f0) / h
        return a, f0 - a * x

    def _drive(self, u):
        return self.loop.plant.input_map(self.loop._act(u))

    def _linearise(self, y, u):
        """Affine fits of the output map at ``y`` and of input_map(actuator(.)) at ``u``, and
        the block matrices of the loop they make."""
        md = self.loop.model
        ao, bo = self._slope(self.loop.plant.output_map, y)
        ki, k0 = self._slope(self._drive, u)
        N, nc = md.n_states, self._Acd.shape[0]
        nz = N + nc
        r = self.v_ref
        Cd = md.Cd
        # e = He z + he, u = Hu z + hu, v = Hv z + hv
        He = np.zeros(nz)
        He[:N] = -ao * Cd
        he = r - ao * self._c_out - bo
        Hu = self._Dc * He
        Hu[N:] += self._Cc
        hu = self._Dc * he
        Hv = -He
        hv = ao * self._c_out + bo
        M = np.zeros((nz, nz))
        M[:N, :N] = md.Ad
        M[N:, N:] = self._Acd
        M[:N] += ki * np.outer(md.Bd, Hu)
        M[N:] += np.outer(self._Bcd, He)
        q = np.zeros(nz)
        q[:N] = md.Bd * (ki * hu + k0) + self._c_state
        q[N:] = self._Bcd * he
        J = self.block
        P = np.empty((J + 1, nz, nz))
        S = np.empty((J + 1, nz))
        P[0] = np.eye(nz)
        S[0] = 0.0
        for k in range(J):
            P[k + 1] = M @ P[k]
            S[k + 1] = M @ S[k] + q
        H = np.stack([Hv, He, Hu])                      # (3, nz)
        h = np.array([hv, he, hu])
        self._lin = dict(ao=ao, bo=bo, ki=ki, k0=k0, P=P, S=S, H=H, h=h, N=N)

    def _affine_block(self, z, n):
        """``n <= block`` samples from ``z``: (outputs (3, n), z after, ok)."""
        L = self._lin
        Z = L["P"][:n + 1] @ z + L["S"][:n + 1]          # z_0 .. z_n
        out = Z[:n] @ L["H"].T + L["h"]                  # (n, 3): v, e, u
        v, u = out[:, 0], out[:, 2]
        N = L["N"]
        tol = self.tol
        # min/max instead of any(comparison): one reduction, no temporary, the same answer
        # (a NaN compares false both ways and is caught by the finiteness check below)
        if u.min() < self._umin or u.max() > self._umax:
            return None, None, False
        xc = Z[1:, N:]
        if np.any(xc.min(axis=0) < self._xmin) or np.any(xc.max(axis=0) > self._xmax):
            return None, None, False
        g = self.loop.state_guard
        # the exact loop clips every state, the controller's too, to +-state_guard
        if np.abs(Z[1:]).max() > g or not np.isfinite(out).all():
            return None, None, False
        md = self.loop.model
        y = Z[:n, :N] @ md.Cd + self._c_out
        # written as "not <=" so that a NaN from a map fails the check too
        if not np.max(np.abs(self.loop.plant.output_map(y) - v)) <= tol:
            return None, None, False
        p = self._drive(u)
        if not np.max(np.abs(p - (L["ki"] * u + L["k0"]))) <= tol * (1.0 + np.max(np.abs(p))):
            return None, None, False
        return out.T, Z[n], True

    # -- running ------------------------------------------------------------------------------

    def simulate(self, n_steps, x0, p_prev, controller_state):
        """As ``loop.simulate(controller, v_ref, n_steps, x0=x0, p_prev=p_prev,
        controller_state=controller_state, store=("v_meas", "e", "u"))``, faster.

        Returns
        -------
        LoopResult
        """
        loop, md = self.loop, self.loop.model
        n_steps = int(n_steps)
        N, n = md.n_states, md.n_plant
        X = md.lift(np.asarray(x0, float).reshape(1, n), np.asarray([p_prev], float))[0]
        Xc = np.asarray(controller_state, float).reshape(-1).copy()
        outs = np.empty((3, n_steps))
        k = 0
        # After a failed block, exact blocks before the next attempt: doubles on every failure
        # in a row, up to 64, and carries over to the next call (a curved map fails for ever:
        # then attempts are rare); back to none on a success (a rail hit in a transient is
        # over after a while).
        backoff, wait = self._backoff, self._wait
        while k < n_steps:
            trying = self.usable and wait == 0
            m = min(self.block, n_steps - k)
            blocks_left = -(-(n_steps - k) // self.block)
            if not trying and (not self.usable or wait >= blocks_left):
                m = n_steps - k             # no attempt left in this call: one exact run
            ok = False
            if trying:
                if self._lin is None:
                    y = float(md.Cd @ X + self._c_out)
                    e = self.v_ref - float(np.asarray(loop.plant.output_map(np.array([y])))[0])
                    u = float(np.clip(self._Dc * e + self._Cc @ Xc, self._umin, self._umax))
                    self._linearise(y, u)
                blk, z, ok = self._affine_block(np.concatenate([X, Xc]), m)
            if ok:
                outs[:, k:k + m] = blk
                X, Xc = z[:N], z[N:]
                self.affine_samples += m
                backoff = 0
            else:
                if trying:
                    backoff = min(max(1, 2 * backoff), 64)
                    wait = backoff
                else:
                    wait = max(0, wait - -(-m // self.block))
                # Exact steps for this block; the next block is linearised afresh where it
                # starts (a curved map or a clip may have moved on).
                pp = X[n] if N > n else p_prev
                res = loop.simulate(self.controller, self.v_ref, m, x0=X[:n], p_prev=pp,
                                    controller_state=Xc[None, :], store=("v_meas", "e", "u"))
                outs[0, k:k + m], outs[1, k:k + m], outs[2, k:k + m] = (
                    res.v_meas[0], res.e[0], res.u[0])
                X, Xc = res.x_final[0], res.xc_final[0]
                self.exact_samples += m
                self._lin = None
            k += m
        self._backoff, self._wait = backoff, wait
        t = np.arange(n_steps) * loop.dt
        return LoopResult(t, np.full(n_steps, self.v_ref), outs[0][None], outs[1][None],
                          outs[2][None], None, X[None].copy(), Xc[None].copy())
