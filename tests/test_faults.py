# amaranth: UnusedElaboratable=no
"""Faults on the mixed-signal bridge (issue 8): what the chip does with each.

Every test runs the RTL core (on-chip PSO tuner, fitness accumulator) closed around the analog
channels, with a fault injected by :class:`tb.studies.faults.FaultyChannel` through a bridge event.
Bridge parameters are the scenario defaults with a small swarm (P = 4, I = 3, W = 50 ticks), so
1 t.e. = 200 ticks, t_o = 600 ticks, max_retunes = 2, and a tune lasts at most
L = 905 ticks (:func:`tb.verif.bounds.pso_latency_bound`); a block then holds one channel at
most H = 3616 ticks and a disturbed channel waits at most D = 7235 ticks (N = 3, M = 1). (The
tuner's pipelined multiplier added 60 ticks to L; before it 845, 3496, 6995.)
"""

import control
import numpy as np
import pytest

from analog_models.channels import all_codes
from tb.app import scenarios
from tb.bridge.mixed_signal import Event, MixedSignalBridge
from tb.bridge.evaluation import Evaluator
from tb.studies.faults import Fault, FaultyChannel, run_with_channels, unstable_channel
from tb.verif.bounds import (accumulator_latency, hold_bound, pso_latency_bound,
                            service_bound)

# a bridge builds its core in __init__; the tests that only read its parameters leave it unused
pytestmark = pytest.mark.filterwarnings("ignore::amaranth.hdl.UnusedElaboratable")

PSO = dict(particles=4, iterations=3, seed=5)
WINDOW = 50
NAMES = ("motor", "thermal", "gyro")
OVERLOAD = {"load_torque": 4.0e-3}     # beyond what the 6 V drive holds at 5000 rpm


#: The fault runs' live experiment: the bridge's first protocol (16 quiet ticks in the
#: disturbance band, the stored codes holding every guard, a time-out of one window, no
#: confirmation). The
#: faults, not the guard, are under test here, and with the default guard (2000-tick time-outs)
#: a faulty channel's tune would outlast these runs; the default is what
#: test_online_tune_never_worsens_the_replica_fitness and tests/test_bridge_live.py check.
SHORT_GUARD = {"guard_ticks": 16, "guard_timeout": WINDOW, "guard_codes": "incumbent",
               "guard_band": None, "confirm": False, "invalidate_timeouts": False}


def _bridge(channels=NAMES, mode="online", pso=PSO, gains=None, **extra):
    # The mask policy itself is under test: no retry unless a test asks for one (or passes
    # fault_retry=None, the core's default retry after 4 x t_o). The plain core (no
    # synchronisers, unregistered switches): the bounds above and the service timings below
    # are the plain logic's (the chip's options add input_sync + 1 ticks to every answer).
    extra.setdefault("fault_retry", 0.0)
    extra.setdefault("input_sync", 0)
    extra.setdefault("switch_regs", False)
    params = dict(scenarios.DEFAULTS)
    if mode == "online":
        params["live_experiment"] = SHORT_GUARD
    params.update(pso=pso, window=WINDOW, **extra)
    gains = gains or [scenarios.SLUGGISH] * len(channels)
    return MixedSignalBridge(channels=channels, mode=mode, initial_gains=gains, **params)


def _bounds(bridge):
    p = bridge.pso_params
    latency = pso_latency_bound(p["particles"], p["iterations"], accumulator_latency(WINDOW))
    n = len(bridge.names)
    return (latency, hold_bound(bridge.t_o_ticks, 2, 1, latency),
            service_bound(n, 1, bridge.t_o_ticks, 2, latency))


def _served(run, channel):
    """Ticks of the digital records where ``channel`` is on the block."""
    return [d["tick"] for d in run.digital if d["select"][0] >> channel & 1]


def _first_served_after(run, channel, tick):
    return next((t for t in _served(run, channel) if t >= tick), None)


def _first_out_of_band(run, channel, tick):
    """First tick at or after ``tick`` at which the core saw ``channel``'s comparator high."""
    return next(t for t, oob, _ in run.stimulus if oob is not None and t >= tick
                and oob >> channel & 1)


def _faulted_at(run, channel):
    return next((d["tick"] for d in run.digital if d["faulted"] >> channel & 1), None)


def _analog_ok(run, bridge):
    for i, samples in enumerate(run.analog):
        if not samples:
            continue
        a = np.array([s[1:] for s in samples])
        assert np.all(np.isfinite(a)), bridge.names[i]
        lo, hi = bridge.evaluators[i].circuit.rails
        assert np.all(a[:, 2] >= lo - 1e-9) and np.all(a[:, 2] <= hi + 1e-9)


def test_the_bounds_quoted_above():
    b = _bridge()
    assert b.time_equivalent == 200 and b.t_o_ticks == 600
    assert _bounds(b) == (905, 3616, 7235)


def test_fault_injection_is_transparent_without_a_fault():
    te = _bridge().time_equivalent
    events = [Event(2 * te, 0, "load"), Event(4 * te, 0, None)]
    plain = _bridge().run(events, duration=8 * te)
    faulty = run_with_channels(_bridge(), FaultyChannel, events=events, duration=8 * te)
    assert faulty.digital == plain.digital and faulty.analog == plain.analog
    assert faulty.stimulus == plain.stimulus
    with pytest.raises(ValueError, match="Fault kind must be one of"):
        Fault("stuck")
    with pytest.raises(ValueError, match="Fault value must be a voltage"):
        Fault("sensor_open", 7.0)


# --------------------------------------------------------------------------------------------
# disturbance comparators


def test_comparator_stuck_high_is_tuned_twice_then_flagged_and_the_others_are_served():
    # What the chip does without its live experiment: the motor looks disturbed for ever. It
    # is served, its t_o expires, it is tuned max_retunes = 2 times (the loop is fine, so every
    # candidate measures 0 and nothing beats the old codes: no change), then released with the
    # fault flag, and masked for as long as the comparator stays high. Meanwhile the thermal
    # channel waits, within D. The price of the mask: a real load on the motor later goes
    # unhandled.
    b = _bridge(live_experiment=None)
    te = b.time_equivalent
    latency, hold, wait = _bounds(b)
    events = [Event(2 * te, 0, Fault("comparator_high")), Event(3 * te, 1, "draught"),
              Event(40 * te, 0, "load")]
    run = run_with_channels(b, FaultyChannel, events=events, duration=60 * te)
    _analog_ok(run, b)
    motor = [t for t in run.tunes if t["channel"] == 0]
    assert len(motor) == 2
    assert all(not t["improved"] and t["init_fitness"] == t["best_fitness"] == 0 for t in motor)
    assert all(t["end"] - t["start"] <= latency for t in run.tunes)
    fault = _faulted_at(run, 0)
    served = _served(run, 0)
    assert served[0] - 2 * te <= 2 and fault is not None
    assert fault - served[0] <= hold
    assert max(served) < fault                       # never served again
    assert all(d["faulted"] & 1 for d in run.digital if d["tick"] >= fault)
    assert run.digital[-1]["store"][0] == scenarios.SLUGGISH
    # the thermal channel got the block when the motor let it go, within D
    thermal = _first_served_after(run, 1, 3 * te)
    assert fault < thermal <= 3 * te + wait
    assert any(t["channel"] == 1 and t["improved"] for t in run.tunes)
    # the masked motor's later load is not handled: its error stays outside the band
    m = b.analog[0]
    assert abs(m.v_meas - m.v_ref) > m.band


def test_comparator_stuck_high_under_the_live_experiment_times_out_every_guard():
    # With the live experiment a comparator stuck high never lets a guard see a quiet loop:
    # every guard of the motor's tunes ends on its timeout (guard_timed_out), which is how a
    # stuck-high comparator shows itself. The experiments still measure a real step response
    # (the sensors are not the comparator), so a tune may install better codes; the channel is
    # still given up after max_retunes tunes and masked, and each tune is bounded by the
    # plain tuner latency plus one full guard per experiment.
    b = _bridge()
    te = b.time_equivalent
    latency, _, _ = _bounds(b)
    timeout = b.live_experiment["guard_timeout"]
    events = [Event(2 * te, 0, Fault("comparator_high"))]
    run = run_with_channels(b, FaultyChannel, events=events, duration=40 * te)
    _analog_ok(run, b)
    motor = [t for t in run.tunes if t["channel"] == 0]
    assert len(motor) == 2
    for t in motor:
        assert t["guard_timeouts"] == t["evals_actual"] > 0
        assert t["guard_ticks"] >= t["evals_actual"] * timeout
        assert t["end"] - t["start"] <= latency + t["evals_actual"] * (timeout + 2)
    fault = _faulted_at(run, 0)
    assert fault is not None and fault > motor[-1]["end"] - 2
    assert all(d["faulted"] & 1 for d in run.digital if d["tick"] >= fault)


def test_comparator_stuck_low_hides_a_disturbance_and_nobody_notices():
    # What the chip does: nothing. With only a window comparator the chip cannot tell a quiet
    # channel from a blind one: the motor's load is never served, never tuned, and no fault is
    # flagged, while the other channels work normally.
    b = _bridge()
    te = b.time_equivalent
    events = [Event(2 * te, 0, Fault("comparator_low")), Event(3 * te, 0, "load"),
              Event(3 * te, 2, "drag")]
    run = run_with_channels(b, FaultyChannel, events=events, duration=25 * te)
    _analog_ok(run, b)
    assert _served(run, 0) == [] and all(t["channel"] != 0 for t in run.tunes)
    assert all(d["faulted"] == 0 for d in run.digital)
    m = b.analog[0]
    assert m.v_meas < m.v_ref - 10 * m.band          # the motor has slowed down a lot
    fired = _first_out_of_band(run, 2, 3 * te)
    assert _first_served_after(run, 2, fired) - fired <= 2
    g = b.analog[2]
    assert abs(g.v_meas - g.v_ref) < g.band


def test_comparator_failing_low_while_served_releases_the_block_early():
    # The motor is served for a load; its comparator fails low 40 ticks later: the control box
    # counts quiet ticks and releases the block after `settle` of them (tier 1), with the
    # error still outside the band.
    b = _bridge()
    te = b.time_equivalent
    settle = scenarios.DEFAULTS["settle"]
    events = [Event(2 * te, 0, "load"), Event(2 * te + 40, 0, Fault("comparator_low"))]
    run = run_with_channels(b, FaultyChannel, events=events, duration=8 * te)
    served = _served(run, 0)
    release = next(d["tick"] for d in run.digital if d["tick"] > served[0]
                   and d["select"][0] == 0)
    assert 2 * te + 40 + settle - 1 <= release <= 2 * te + 40 + settle + 2
    assert run.tunes == []
    m = b.analog[0]
    assert abs(m.true_v_meas() - m.v_ref) > m.band


# --------------------------------------------------------------------------------------------
# an open sensor


@pytest.mark.parametrize("volts", [0.0, 5.0])
def test_open_sensor_is_tuned_without_harm_flagged_and_left_at_the_rail(volts):
    # v_meas sticks at 0 V (or 5 V): the error is the whole reference, the PID output goes to
    # the rail, every candidate measures the same (the |e| stream saturates: W counts; at 5 V
    # the output also sits above the reference for the whole upward test step, so the
    # overshoot stream saturates too: 2 W), so the tuner keeps the codes; after max_retunes
    # tunings the channel is flagged and released.
    # The PWM driver then holds the last control voltage - at the rail: the motor runs at full
    # drive (0 V) or is switched off (5 V) while the chip reports the fault.
    b = _bridge()
    te = b.time_equivalent
    events = [Event(2 * te, 0, Fault("sensor_open", volts))]
    run = run_with_channels(b, FaultyChannel, events=events, duration=30 * te)
    _analog_ok(run, b)
    motor = [t for t in run.tunes if t["channel"] == 0]
    assert len(motor) == 2 and not any(t["improved"] for t in motor)
    saturated = WINDOW if volts == 0.0 else 2 * WINDOW
    assert all(t["init_fitness"] == t["best_fitness"] == saturated for t in motor)
    assert _faulted_at(run, 0) is not None and run.digital[-1]["select"] == [0]
    assert run.digital[-1]["store"] == [scenarios.SLUGGISH] * 3
    m = b.analog[0]
    lo, hi = b.evaluators[0].circuit.rails
    assert m.v_meas == volts
    if volts == 0.0:
        assert m.u == pytest.approx(hi)
        assert m.true_v_meas() > m.v_ref + 2 * m.band        # running away
    else:
        assert m.u == pytest.approx(lo)
        assert m.true_v_meas() < m.v_ref - 10 * m.band       # stopped
    for i in (1, 2):
        assert _served(run, i) == []


# --------------------------------------------------------------------------------------------
# candidates that make the loop unstable


def _lag3():
    """1/(s+1)^3: ultimate gain 8; the tf rules put the top Kp code at 2 x ZN = 1.2 Ku."""
    return unstable_channel()


#: growth rate (1/s) up to which a loop counts as stable: with Ki code 0 the integrator's
#: capacitor is a decoupled state with a pole at exactly 0 (it holds its charge)
STABLE = 1e-9


def _growth_rates(channel, ev, codes):
    """Largest real part of the linear closed loop's poles, per candidate (1/s)."""
    lm = channel.plant.linear_model()
    A, B, C = lm.A, lm.B, lm.C
    Ac, Bc, Cc, Dc = ev.circuit.state_space(codes)
    n, nc, nb = A.shape[0], Ac.shape[1], len(codes)
    acl = np.zeros((nb, n + nc, n + nc))
    acl[:, :n, :n] = A[None] - Dc[:, 0, 0][:, None, None] * np.outer(B, C)[None]
    acl[:, :n, n:] = B[None, :, None] * Cc[:, 0, None, :]
    acl[:, n:, :n] = -Bc[:, :, 0][:, :, None] * C[None, None, :]
    acl[:, n:, n:] = Ac
    return np.linalg.eigvals(acl).real.max(axis=1)


def test_unstable_candidates_saturate_stay_finite_and_score_badly():
    ch = _lag3()
    ev = Evaluator(ch, window_ticks=WINDOW)
    codes = all_codes(4)
    rate = _growth_rates(ch, ev, codes)
    unstable = rate > STABLE
    assert 400 < unstable.sum() < 1000          # 577 of 4096
    res = ch.step_response(ev.controllers(codes), loop=ev.loop, store=("v_meas", "e", "u"))
    lo, hi = ev.circuit.rails
    assert np.all(np.isfinite(res.v_meas)) and np.all(np.isfinite(res.u))
    assert res.u.min() >= lo and res.u.max() <= hi
    assert np.all(np.abs(res.v_meas) <= hi)     # |K_dc| = 1: the output stays within the rails
    # every unstable candidate drives the PID output into a rail within the window
    assert np.all(np.abs(res.u[unstable]).max(axis=1) >= hi - 1e-9)
    table = ev.table()
    best = table.min()
    assert table[unstable].min() >= 2 * best
    fast = rate > 0.1                            # e-folds in less than a tenth of the window
    assert table[fast].min() > np.median(table[~unstable])
    # the tuner never ends on an unstable candidate, and never harms
    from hdl.pso_tuner import PsoTunerModel, pso_preset
    for seed in range(1, 11):
        r = PsoTunerModel(**pso_preset("paper-skip", particles=10, iterations=10, seed=seed)).run(
            table.reshape(16, 16, 16), (2, 0, 0))
        assert rate[ev.index(np.array(r.codes))] <= STABLE
        assert r.fitness <= table[ev.index(np.array((2, 0, 0)))]


def _doubled():
    return {"system": control.tf([2.0], [1.0, 3.0, 3.0, 1.0])}


@pytest.mark.parametrize("seed", [1, 3])
def test_unstable_candidates_in_the_live_loop(seed):
    # Online tune after the plant's gain doubles (P-only codes leave a steady error): some of
    # the candidates tried on the live loop are unstable on the new plant. The loop rails,
    # nothing becomes NaN, the tune ends, the installed codes are stable and the channel is
    # back in its band.
    ch = _lag3()
    b = _bridge(channels=(ch,), pso=dict(PSO, seed=seed), gains=[(2, 0, 0)])
    te = b.time_equivalent
    run = b.run([Event(2 * te, 0, _doubled())], duration=40 * te)
    _analog_ok(run, b)
    evd = Evaluator(ch, window_ticks=WINDOW, scenario=_doubled())
    codes = all_codes(4)
    rate = _growth_rates(evd.channel, evd, codes)
    tried = [c[4] for c in run.candidates if c[5]]
    assert any(rate[evd.index(np.array(c))] > STABLE for c in tried)
    u = np.array([s[3] for s in run.analog[0]])
    assert u.max() == pytest.approx(evd.circuit.rails[1])     # a rail was hit
    assert len(run.tunes) == 1 and run.tunes[0]["improved"]
    assert rate[evd.index(np.array(run.tunes[0]["result_codes"]))] <= STABLE
    a = b.analog[0]
    assert abs(a.v_meas - a.v_ref) < a.band and run.digital[-1]["faulted"] == 0


def test_replica_tune_of_the_unstable_plant_improves_the_replica_fitness():
    ch = _lag3()
    b = _bridge(channels=(ch,), mode="replica", gains=[(2, 0, 0)])
    te = b.time_equivalent
    run = b.run([Event(2 * te, 0, _doubled())], duration=40 * te)
    evd = Evaluator(ch, window_ticks=WINDOW, scenario=_doubled())
    t = run.tunes[0]
    assert t["improved"]
    assert evd.lookup(np.array(t["result_codes"])) < evd.lookup(np.array(t["init_codes"]))
    assert _growth_rates(evd.channel, evd, np.array([t["result_codes"]]))[0] <= STABLE


@pytest.mark.parametrize("seed, live", [
    (3, "default"), (4, "default"),
    pytest.param(3, None, marks=pytest.mark.xfail(
        strict=True, reason="online evaluation without the live experiment: do-no-harm holds "
        "only for the live measurement. The baseline is measured first, while the error is "
        "large; later candidates run on a settled loop and measure ~0, so any of them 'beats' "
        "it. Motor, load, seed 3: replica fitness 10 -> 48 (IAE 0.021 -> 0.038 V s).")),
], ids=["live_experiment-3", "live_experiment-4", "no_live_experiment"])
def test_online_tune_never_worsens_the_replica_fitness(seed, live):
    # With the live experiment (the bridge's online default: 200 quiet ticks in a 1 % rest band,
    # the guard register holding the loop with the best integrating codes so far) every
    # candidate answers the same test step from near rest. Seed 3 ends on (7, 3, 8), replica
    # fitness 10 -> 4; seed 4 on (5, 4, 3), 10 -> 10. (The first protocol, 16 quiet ticks in
    # the 10 % band under the stored codes, ended seed 4 on (1, 4, 1): 10 -> 12.)
    res = scenarios.sustained(mode="online", pso=dict(PSO, seed=seed), window=WINDOW,
                              live_experiment=live)
    ev = Evaluator("motor", window_ticks=WINDOW, scenario="load")
    assert res.run.tunes
    for t in res.run.tunes:
        assert t["best_fitness"] < t["init_fitness"]          # what the chip measured: true
        assert ev.lookup(np.array(t["result_codes"])) <= ev.lookup(np.array(t["init_codes"]))


# --------------------------------------------------------------------------------------------
# a disturbance that never clears


def test_a_disturbance_that_never_clears_is_given_up_and_does_not_starve_the_others():
    # Policy (hdl/control_box.py): after max_retunes tunings that do not bring the error back,
    # the block releases the channel with the fault flag; the core masks the channel until
    # its comparator is quiet on a tick. Here the motor is overloaded beyond what its drive
    # can hold; the thermal and gyro channels, disturbed while the motor holds the only block,
    # are served within D (thermal: tuned; gyro: the PID alone brings it back).
    b = _bridge(mode="replica")
    te = b.time_equivalent
    latency, hold, wait = _bounds(b)
    events = [Event(2 * te, 0, OVERLOAD), Event(3 * te, 1, "draught"), Event(4 * te, 2, "drag")]
    run = run_with_channels(b, FaultyChannel, events=events, duration=40 * te)
    _analog_ok(run, b)
    motor = [t for t in run.tunes if t["channel"] == 0]
    assert len(motor) == 2 and not any(t["improved"] for t in motor)
    fault = _faulted_at(run, 0)
    first = _served(run, 0)[0]
    assert fault is not None and fault - first <= hold
    assert not [t for t in _served(run, 0) if t > fault]
    for ch, when in ((1, 3 * te), (2, 4 * te)):
        fired = _first_out_of_band(run, ch, when)
        served = _first_served_after(run, ch, fired)
        assert served is not None and served - fired <= wait
    assert any(t["channel"] == 1 and t["improved"] for t in run.tunes)
    for a in b.analog[1:]:
        assert abs(a.v_meas - a.v_ref) < a.band
    m = b.analog[0]
    assert m.v_meas < m.v_ref - m.band and m.u == pytest.approx(b.evaluators[0].circuit.rails[1])


def test_the_default_retry_serves_a_broken_channel_again_and_never_starves_the_others():
    # The core's default retry (4 x t_o) on a channel that stays broken: the motor's comparator
    # stuck high. It is given up, retried 4 t_o later, tuned max_retunes times and given up
    # again, cycle after cycle: that is what a retry costs the shared block. A retried channel
    # requests like any other, so the thermal channel (disturbed in the motor's first cycle)
    # and the gyro (in its second, after the retry) are each served within D.
    b = _bridge(live_experiment=None, fault_retry=None)
    te = b.time_equivalent
    latency, hold, wait = _bounds(b)
    retry = b.core.fault_retry
    assert retry == 4 * b.t_o_ticks
    events = [Event(2 * te, 0, Fault("comparator_high")), Event(3 * te, 1, "draught"),
              Event(35 * te, 2, "drag")]
    run = run_with_channels(b, FaultyChannel, events=events, duration=75 * te)
    _analog_ok(run, b)
    rises = [d["tick"] for prev, d in zip(run.digital, run.digital[1:])
             if d["faulted"] & 1 and not prev["faulted"] & 1]
    assert len(rises) >= 2, rises
    for fault, next_fault in zip(rises, rises[1:]):
        again = _first_served_after(run, 0, fault + 1)
        # unmasked on the retry-th tick, then served as soon as the allocator can
        assert retry <= again - fault <= retry + wait
        assert next_fault - again <= hold
    assert len([t for t in run.tunes if t["channel"] == 0]) >= 2 * len(rises)
    for ch, when in ((1, 3 * te), (2, 35 * te)):
        fired = _first_out_of_band(run, ch, when)
        served = _first_served_after(run, ch, fired)
        assert served is not None and served - fired <= wait
    # the gyro's request fell while the retried motor held the block: it had to wait
    assert _first_served_after(run, 0, rises[0] + 1) < 35 * te < rises[1]
    assert any(t["channel"] == 1 and t["improved"] for t in run.tunes)


@pytest.mark.xfail(strict=True, reason="without fault_retry a channel given up is masked until "
                   "its comparator is quiet, but the PWM driver holds the control voltage the "
                   "failed attempt left (the +rail for the overloaded motor): when the overload "
                   "goes the motor over-speeds (3.29 V for 2.5 V), the comparator never goes "
                   "quiet and the channel is never served again")
def test_without_fault_retry_a_channel_given_up_is_never_served_again():
    _given_up_then_recovers(0.0)


def test_with_fault_retry_a_channel_given_up_is_served_again_once_its_plant_recovers():
    _given_up_then_recovers(5.0)


def test_by_default_a_channel_given_up_is_served_again_once_its_plant_recovers():
    b = _given_up_then_recovers(None)
    assert b.core.fault_retry == 4 * b.t_o_ticks


def _given_up_then_recovers(retry):
    b = _bridge(mode="replica", fault_retry=retry)
    te = b.time_equivalent
    events = [Event(2 * te, 0, OVERLOAD), Event(30 * te, 0, None)]
    run = run_with_channels(b, FaultyChannel, events=events, duration=50 * te)
    fault = _faulted_at(run, 0)
    assert fault is not None
    assert [t for t in _served(run, 0) if t > 30 * te], "never served again"
    m = b.analog[0]
    assert abs(m.v_meas - m.v_ref) < m.band
    return b


def test_a_fault_retry_below_one_tick_is_one_tick_not_never():
    for retry, ticks in ((1e-4, 1), (0, 0)):
        b = _bridge(fault_retry=retry)
        assert b.core_params["fault_retry"] == ticks
        b.discard()
