"""The op-amp PID circuit, each stage on its own rails, as a closed loop's controller.

:class:`~analog_models.closed_loop.BatchedController` runs the circuit's ideal 2-state
:meth:`~analog_models.pid_circuit.PidCircuit.state_space` with only the summer's output and the
integrator capacitor limited. In the circuit every op-amp has rails: at high codes the P stage
sits on its rail for 10-15 ms of a motor step and the D stage for several ms, so the sum the
summer sees is not the linear one (closed-loop motor step at (15, 15, 15): overshoot 6.21 % in
SPICE, 5.44 % with the linear model, 6.38 % with the stage-saturating
:class:`~analog_models.pid_circuit.PidSimulator`). :class:`CircuitController` hands
:class:`~analog_models.closed_loop.ClosedLoop` the :class:`PidSimulator` step instead: each
stage clipped to the rails, the integrator's soft wind-up, the derivative capacitor's recharge
through ``Rs' + Rd`` while the D stage is railed, and slew.

>>> import numpy as np
>>> from analog_models.pid_circuit import PidCircuit
>>> c = PidCircuit.design_for_ranges(10.0, 100.0, 0.01, 4)
>>> ctrl = CircuitController(c, [[15, 15, 15], [1, 1, 1]])
>>> ctrl.batch, ctrl.n_states
(2, 2)
>>> ctrl.equilibrium_state(0.5).shape
(2, 2)
"""

import numpy as np

from .pid_circuit import PidCircuit
from .validation import format_value as _fmt

__all__ = ["CircuitController"]


class CircuitController:
    """A batch of code triples of one :class:`PidCircuit`, time-stepped with stage saturation.

    Parameters
    ----------
    circuit : PidCircuit
    codes : array_like of int, shape (3,) or (batch, 3)
    input_gain : float
        Gain of the error in front of the block, in (0, 8] (1.0: the circuit as designed; the
        stressed experiment's larger loop gain). The gained error is clipped to the rails, as
        the error amplifier's output would be.

    Attributes
    ----------
    circuit : PidCircuit
    codes : numpy.ndarray, shape (batch, 3)
    input_gain : float
    u_min, u_max : float
        The rails (V relative to ``V_MID``).

    Raises
    ------
    TypeError
        If ``circuit`` is not a :class:`PidCircuit`.
    ValueError
        For bad ``codes`` or an ``input_gain`` outside (0, 8].
    """

    #: The states, as in the ideal state space: integrator and derivative capacitor voltages.
    n_states = 2

    def __init__(self, circuit, codes, *, input_gain=1.0):
        if not isinstance(circuit, PidCircuit):
            raise TypeError(f"CircuitController circuit must be a PidCircuit, not "
                            f"{_fmt(circuit)}")
        g = input_gain
        if isinstance(g, bool) or not isinstance(g, (int, float)) or not 0 < g <= 8:
            raise ValueError(f"CircuitController input_gain must be a number in (0, 8], not "
                             f"{_fmt(g)}")
        self.circuit = circuit
        self.codes = circuit.code_parameters(codes)["codes"]
        self.input_gain = float(g)
        self.u_min, self.u_max = circuit.rails

    @property
    def batch(self):
        return self.codes.shape[0]

    def take(self, index):
        """Sub-batch (``index``: int, slice or index array)."""
        idx = np.atleast_1d(np.arange(self.batch)[index])
        return CircuitController(self.circuit, self.codes[idx], input_gain=self.input_gain)

    def equilibrium_state(self, u0):
        """``[v_ci, v_cd]`` (batch, 2) that hold the output at ``u0`` with ``e = 0``.

        The derivative capacitor settles at ``-vos_d`` (no current through ``Rs'``); the summer
        output rises one for one with ``v_ci`` while no stage is railed, so the integrator is
        charged by the difference between ``u0`` and the output at ``v_ci = 0``, within the
        integrator stage's rails.
        """
        c = self.circuit
        vos_d = c.offsets[2]
        base = c.initial_state(self.codes, v_ci=0.0, v_cd=-vos_d).v_out[:, 3]
        lo, hi = c.rails
        vos_i = c.offsets[1]
        v_ci = np.clip(np.broadcast_to(np.asarray(u0, float), (self.batch,)) - base,
                       vos_i - hi, vos_i - lo)
        return np.stack([v_ci, np.full(self.batch, -vos_d)], axis=1)

    def stepper(self, dt, state=None):
        """A :class:`CircuitStepper` at step ``dt`` from ``state`` ((batch, 2) capacitor
        voltages; default discharged), its op-amp outputs quiescent for ``e = 0``."""
        if state is None:
            state = np.zeros((self.batch, 2))
        state = np.broadcast_to(np.asarray(state, float), (self.batch, 2))
        st = self.circuit.initial_state(self.codes, v_ci=state[:, 0], v_cd=state[:, 1])
        return CircuitStepper(self.circuit.simulator(self.codes, dt, state=st),
                              self.input_gain)


class CircuitStepper:
    """One running :class:`CircuitController` (made by :meth:`CircuitController.stepper`)."""

    def __init__(self, sim, input_gain):
        self._sim = sim
        self._gain = input_gain

    def step(self, e):
        """``u_k`` (batch,) for the error ``e_k`` (batch,), then advance one step."""
        # the simulator's unchecked step: the loop hands it finite float arrays of the batch
        self._sim._step(e * self._gain if self._gain != 1.0 else e)
        return self._sim._u

    def states(self):
        """``[v_ci, v_cd]`` (batch, 2) now."""
        st = self._sim.state
        return np.stack([st.v_ci, st.v_cd], axis=1)

    @property
    def state(self):
        """The full :class:`~analog_models.pid_circuit.PidState` now."""
        return self._sim.state

