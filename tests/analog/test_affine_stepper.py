"""AffineLoopStepper against the exact step-by-step ClosedLoop.simulate.

The oracle is ``ClosedLoop.simulate`` (itself checked against closed forms in
``test_closed_loop.py``); stated tolerance: 1e-10 V on every sample of v_meas, e and u, 1e-10
relative on the final states, over consecutive calls as the bridge makes them.
"""

import numpy as np
import pytest

from analog_models.affine_stepper import AffineLoopStepper
from analog_models.channels import gyro_channel
from analog_models.closed_loop import ideal_pid
from tb.bridge.evaluation import Evaluator

TOL = 1e-10


def _compare(loop, ctl, v_ref, x0, p0, xc0, calls=3, n=1500, **kw):
    stepper = AffineLoopStepper(loop, ctl, v_ref, **kw)
    X, XC = np.asarray(x0, float), np.asarray(xc0, float).reshape(1, -1)
    for _ in range(calls):
        ref = loop.simulate(ctl, v_ref, n, x0=X, p_prev=p0, controller_state=XC)
        got = stepper.simulate(n, X, p0, XC)
        for name in ("v_meas", "e", "u"):
            assert np.max(np.abs(getattr(got, name) - getattr(ref, name))) < TOL, name
        scale = 1.0 + np.abs(ref.x_final)
        assert np.max(np.abs(got.x_final - ref.x_final) / scale) < TOL
        assert np.max(np.abs(got.xc_final - ref.xc_final) / (1 + np.abs(ref.xc_final))) < TOL
        X, XC = ref.x_final[0, :len(X)], ref.xc_final
    return stepper


@pytest.mark.parametrize("name", ["motor", "thermal", "gyro"])
@pytest.mark.parametrize("scenario", [None, "first"])
def test_channels_agree_with_the_exact_loop(name, scenario):
    ev = Evaluator(name)
    ch = ev.channel if scenario is None else ev.channel.disturbed(next(iter(ev.channel.scenarios)))
    loop = ch.closed_loop()
    op = loop.plant.operating_point(output=ch.v_initial)
    p0 = float(np.asarray(op.p).reshape(-1)[0])
    rng = np.random.default_rng(7)
    affine = exact = 0
    for _ in range(4):
        codes = tuple(int(c) for c in rng.integers(0, 16, 3))
        ctl = ev.controllers(np.array([codes]))
        xc0 = ctl.equilibrium_state(loop.actuator_inverse(op.actuator))
        st = _compare(loop, ctl, ch.v_final, op.x, p0, xc0)
        affine += st.affine_samples
        exact += st.exact_samples
    if name == "thermal":
        # the heater's V^2/R input map is curved: the check refuses every affine block
        assert affine == 0
    else:
        # the step transients hit the rails and the one-quadrant drive clips (exact steps);
        # most of the time the loop is affine
        assert affine > 2 * exact > 0


def test_an_affine_loop_runs_affine_blocks_only():
    ch = gyro_channel()
    loop = ch.closed_loop()
    op = loop.plant.operating_point(output=ch.v_final)
    ctl = ideal_pid(1.0, 20.0, 0.0, 1e-3)
    xc0 = ctl.equilibrium_state(loop.actuator_inverse(op.actuator))
    # start on the set point with a small offset: nothing saturates
    st = _compare(loop, ctl, ch.v_final + 0.01, op.x, float(op.p), xc0, calls=2, n=1000)
    assert st.exact_samples == 0 and st.affine_samples == 2000


def test_rail_hits_fall_back_to_exact_steps():
    ch = gyro_channel()
    loop = ch.closed_loop()
    op = loop.plant.operating_point(output=ch.v_initial)
    ctl = ideal_pid(200.0, 0.0, 0.0, 1e-3)          # bang-bang: u sits on a rail
    st = _compare(loop, ctl, ch.v_final, op.x, float(op.p), [[0.0, 0.0]], calls=1, n=640)
    assert st.exact_samples > 0


@pytest.mark.parametrize("kwargs,exc,msg", [
    (dict(block=0), ValueError, "AffineLoopStepper block must be a positive integer, not 0"),
    (dict(tol=-1.0), ValueError, "AffineLoopStepper tol must be a positive number, not -1.0"),
])
def test_parameter_validation(kwargs, exc, msg):
    ch = gyro_channel()
    with pytest.raises(exc) as info:
        AffineLoopStepper(ch.closed_loop(), ideal_pid(1.0, 1.0, 0.0, 1e-3), 3.0, **kwargs)
    assert str(info.value) == msg


def test_rejects_a_batch():
    ch = gyro_channel()
    with pytest.raises(ValueError, match="must hold one candidate, not 2"):
        AffineLoopStepper(ch.closed_loop(), ideal_pid([1.0, 2.0], 1.0, 0.0, 1e-3), 3.0)


def test_the_state_guard_also_clips_controller_states():
    # ClosedLoop.simulate clips every state to +-state_guard, the controller's too; a block
    # whose controller state crosses it is not affine (found by review).
    from analog_models.closed_loop import ClosedLoop, LinearActuator
    from analog_models.lti_plant import LtiPlant
    loop = ClosedLoop(LtiPlant(([1], [10.0, 1])), LinearActuator(gain=1.0), 1e-3, state_guard=2.0)
    ctl = ideal_pid(0.1, 0.0, 1e-4, 1e-3)        # the derivative filter heads to ~3 V > 2
    st = _compare(loop, ctl, 3.0, [0.0], 0.0, [[0.0, 0.0]], calls=1, n=640)
    assert st.exact_samples > 0
