# amaranth: UnusedElaboratable=no
"""The paper's mixed-signal scenarios on the generated Verilog: the bridge's coupling loop on
Icarus Verilog and on Verilator (through cocotb, ``MixedSignalBridge.run(backend=...)``) gives
exactly the records of the Amaranth run.

Compared per run (:data:`tb.bridge.records.RECORDS`): the digital record (grants, control-box
states, codes on the switches, gain store, tuner busy, evaluations, comparator bits, faults),
the candidate sequence, the tunes (result codes, improved, fitness, evaluation counts), every
input the bridge gave the core with its cycle, the analog samples, the cycle count and the
number of analog wake-ups. A mismatch names the first differing record.

The scenarios use the small parameters of ``tests/test_scenarios.py``; one Verilog build per
simulator and core serves them (cached in ``sim_build/xsim``): the online scenarios run the core
with the live experiment (the bridge's online default: test offsets, guards woken tick by tick,
windows from ``measure_start``), ``sustained_online_plain`` the older online mode without it
(the same core as the replica runs). The default run takes each scenario on one of the two
simulators and the chip's configuration on both (:data:`DEFAULT_PAIRS`; ``momentary`` on Icarus
is the run of the VCD test); ``-m slow`` every pair.
A simulator is skipped only when it is absent (the ``need_simulator`` fixture of
``conftest.py``).
"""

import copy
import gc
import re

import pytest
import vcdvcd

from hdl.core import SwarmPidCore
from hdl.verilog import to_verilog
from tb.app import scenarios
from tb.bridge.mixed_signal import MixedSignalBridge
from tb.bridge.backends import bridge_source
from tb.bridge.records import RECORDS, first_record_difference
from tb.verif.cross_sim import SIMULATORS
from tb.studies.faults import FaultyChannel
from tb.bridge.harness_component import CORE_MODULE

SMALL = dict(pso=dict(particles=4, iterations=3, seed=5), window=50)

# The tests of rejected arguments leave a bridge whose core was never simulated.
pytestmark = pytest.mark.filterwarnings("ignore::amaranth.hdl.UnusedElaboratable")

#: name -> (scenario function, its arguments)
SCENARIOS = {
    "momentary": (scenarios.momentary, {}),
    "sustained_online": (scenarios.sustained, {"mode": "online"}),
    "sustained_online_plain": (scenarios.sustained, {"mode": "online", "live_experiment": None}),
    # a guard length of its own for the tuned channel (channel_guard_shifts: the motor's
    # guards twice as long, the latched channel shift in Verilog)
    "sustained_online_shift": (scenarios.sustained, {
        "mode": "online", "live_experiment": {"channel_guard_shifts": (1, 0, 0)}}),
    "sustained_replica": (scenarios.sustained, {"mode": "replica"}),
    # issue 14, the core as `swarmpid verilog` generates it: 2-flop synchronisers on the
    # comparator inputs (reset-less flops in Verilog) and registered switch controls (select,
    # codes and the test offset from flip-flops; the bit player a tick late), with the live
    # experiment and the accumulator's aligned window. (It replaces a synchronisers-only run:
    # tests/test_core_input_sync.py shows that one is the plain core with the latency.)
    # With issue 20's objective run by the live experiment: every evaluation two guarded test
    # steps (the second rising by the small step: the registered small_step output), late
    # weights, error x8; a smaller swarm, as each evaluation takes twice the plant time.
    "sustained_online_chip": (scenarios.sustained, {
        "mode": "online", "input_sync": 2, "switch_regs": True, "late_weights": True,
        "beta_shift": 3, "small_step": 0.2, "pso": dict(particles=3, iterations=2, seed=5)}),
    # issue 20's objective in Verilog: two experiments per evaluation, late weights, error x8
    "sustained_replica_late": (scenarios.sustained, {"mode": "replica", "late_weights": True,
                                                     "beta_shift": 3, "small_step": 0.2}),
    # the stressed core (objective small-late3-x2): three experiments per evaluation, the
    # third with the stress_step output high, the replica bits of the stressed small step
    "sustained_replica_stress": (scenarios.sustained, {
        "mode": "replica", "late_weights": True, "beta_shift": 3, "small_step": 0.2,
        "stress_gain": 2.0, "pso": dict(particles=3, iterations=2, seed=5)}),
    # The fast preset's RTL options in Verilog: a 512-entry memo (its sweep outlasts the
    # 50-tick baseline, so memo_wait runs), hits (24 experiments in 33 slots) and the budget.
    "sustained_replica_memo": (scenarios.sustained, {
        "mode": "replica", "preset": "fast",
        "pso": dict(particles=3, iterations=12, seed=5, skip_unmoved=False, eval_budget=24,
                    memo_bits=9, v_max=0.5)}),
}

_amaranth = {}


def _reference(name):
    """The Amaranth run of a scenario (once per pytest worker)."""
    if name not in _amaranth:
        func, kwargs = SCENARIOS[name]
        _amaranth[name] = func(**{**SMALL, **kwargs})
    return _amaranth[name]


#: The default run compares each scenario on one simulator and the chip's own configuration on
#: both; ``-m slow`` runs every scenario on every simulator (each pair is a 5-25 s simulation,
#: and the two simulators run the same generated Verilog). Verilator takes the chip's core only
#: (the live experiment, its two steps, synchronisers, registered switches): each further core
#: would be a Verilator build of its own (about a minute of C++ compilation on a fresh clone),
#: while Icarus builds in seconds. ``momentary`` on Icarus is compared, with every check of
#: :func:`_assert_same_run`, by ``test_icarus_vcd_has_the_amaranth_time_axis``.
DEFAULT_PAIRS = {("icarus", "sustained_online"), ("icarus", "sustained_online_plain"),
                 ("icarus", "sustained_online_shift"),
                 ("icarus", "sustained_replica"), ("icarus", "sustained_online_chip"),
                 ("verilator", "sustained_online_chip"), ("icarus", "sustained_replica_late"),
                 ("icarus", "sustained_replica_memo"), ("icarus", "sustained_replica_stress")}
#: the pairs the default run compares in another test
ELSEWHERE = {("icarus", "momentary")}


def _pairs():
    assert {n for _, n in DEFAULT_PAIRS | ELSEWHERE} == set(SCENARIOS)
    return [pytest.param(sim, name, id=f"{sim}-{name}",
                         marks=() if (sim, name) in DEFAULT_PAIRS else pytest.mark.slow)
            for sim in SIMULATORS for name in SCENARIOS]


@pytest.mark.parametrize("simulator, name", _pairs())
def test_scenario_records_equal_amaranth(simulator, name, need_simulator):
    need_simulator(simulator)
    func, kwargs = SCENARIOS[name]
    got = func(backend=simulator, **{**SMALL, **kwargs})
    _assert_same_run(_reference(name), got, simulator, name)


def _assert_same_run(ref, got, simulator, name):
    """``got`` (scenario ``name`` on ``simulator``) is the Amaranth run ``ref``, record for
    record, and did something worth comparing."""
    assert got.run.backend == simulator and ref.run.backend == "amaranth"
    diff = first_record_difference(ref.run, got.run, "amaranth", simulator)
    assert diff is None, diff
    # the scenario's own reading of the run, and the analog state it ends in, agree too
    assert got.notes == ref.notes
    assert [ch.v_meas for ch in got.bridge.analog] == [ch.v_meas for ch in ref.bridge.analog]
    # the runs did something worth comparing
    assert len(got.run.digital) > 3 and got.run.ticks > 2000
    if name != "momentary":
        assert got.run.tunes and got.run.candidates
        assert got.run.tunes[0]["improved"]
    if name in ("sustained_online", "sustained_online_chip", "sustained_online_shift"):
        # the live experiment ran: every evaluation (the tuner's and the confirmation's two)
        # a dip of the reference and a guard per experiment; the chip's two experiments
        # (released to the set point, then by the small step only, then back)
        tune = got.run.tunes[0]
        per = 2 if name == "sustained_online_chip" else 1
        assert tune["experiments"] == per * (tune["evals_actual"] + 2) and tune["confirmation"]
        assert len(got.run.references) == (2 if per == 1 else 5) * (tune["evals_actual"] + 2)
        # the motor's guards (at least guard_ticks each; twice that with its shift of 1)
        shift = got.bridge.live_experiment["channel_guard_shifts"][0]
        assert shift == (name == "sustained_online_shift")
        assert tune["guard_ticks"] >= tune["experiments"] * (
            got.bridge.live_experiment["guard_ticks"] << shift)
    else:
        assert got.run.references == []
    if name == "sustained_replica_memo":
        tune = got.run.tunes[0]
        assert tune["evals_actual"] == 24 < tune["evals_nominal"]


def test_a_difference_is_reported_at_the_first_differing_record():
    ref = _reference("momentary").run
    records = {k: copy.deepcopy(getattr(ref, k)) for k in RECORDS}
    assert first_record_difference(ref, records) is None
    # two differences: the earlier one (by tick) is named first, the other listed
    records["digital"][3]["state"] = ["QUEUED"]
    records["stimulus"][-1] = (records["stimulus"][-1][0], 7, None)
    msg = first_record_difference(ref, records, "amaranth", "icarus")
    tick = ref.digital[3]["tick"]
    assert msg.splitlines()[0] == f"first differing record: digital[3] (tick {tick})"
    assert "icarus: {'tick': %d" % tick in msg and "'QUEUED'" in msg
    assert msg.splitlines()[-1] == "  also differ: stimulus[%d]" % (len(ref.stimulus) - 1)
    # a record list that ends early, and a count
    records = {k: copy.deepcopy(getattr(ref, k)) for k in RECORDS}
    del records["digital"][5:]
    records["wakes"] += 1
    msg = first_record_difference(ref, records)
    assert msg.startswith(f"first differing record: digital[5] (tick {ref.digital[5]['tick']})")
    assert "<none: the record ends here>" in msg and msg.endswith("also differ: wakes")


def test_bridge_build_simulates_the_cores_own_verilog():
    b = MixedSignalBridge(**SMALL)
    text, bundle = bridge_source(b.core, b.window, "verilator")
    own = to_verilog(SwarmPidCore(**b.core_params), name=CORE_MODULE)
    assert own in text
    # the wrapper instantiates it once; the harness logic is the only other module
    assert len(re.findall(rf"^\s*{CORE_MODULE} core\b", text, re.M)) == 1
    ports = bundle.spec()["d0"]["ports"]
    assert ports["player"] == [2 * b.window, True]
    # the live experiment's outputs are ports too, and the digest watches two of them
    assert ports["test_offset"] == [3, False] and ports["measure_start"] == [1, False]
    plain = MixedSignalBridge(live_experiment=None, **SMALL)
    _, plain_bundle = bridge_source(plain.core, plain.window, "verilator")
    plain_ports = plain_bundle.spec()["d0"]["ports"]
    assert "test_offset" not in plain_ports
    assert ports["digest"][0] == plain_ports["digest"][0] + 3 + 1
    assert ports["digest"][1] is False and ports["cycle"] == [48, False]
    assert "err_bit" not in ports and "ovs_bit" not in ports


def test_channel_factory_builds_the_channels_on_amaranth_and_in_the_simulator(need_simulator):
    ref = _reference("momentary")
    got = scenarios.momentary(channel_factory=FaultyChannel, **SMALL)
    assert all(type(ch) is FaultyChannel for ch in got.bridge.analog)
    assert first_record_difference(ref.run, got.run) is None
    need_simulator("icarus")
    got = scenarios.momentary(backend="icarus", channel_factory=FaultyChannel, **SMALL)
    assert all(type(ch) is FaultyChannel for ch in got.bridge.analog)
    diff = first_record_difference(ref.run, got.run, "amaranth", "icarus")
    assert diff is None, diff


@pytest.mark.iverilog
def test_a_channel_factory_that_cannot_reach_the_simulator_is_rejected_before_the_build():
    b = MixedSignalBridge(**SMALL)
    with pytest.raises(ValueError, match=r"channel_factory and events must be picklable for "
                                         r"the icarus backend"):
        b.run(duration=10, backend="icarus", channel_factory=lambda ev: FaultyChannel(ev))
    del b
    gc.collect()        # its never-simulated core warns now, under this module's filter


def test_unknown_backend_is_rejected():
    b = MixedSignalBridge(**SMALL)
    with pytest.raises(ValueError, match=r"^MixedSignalBridge backend must be one of amaranth, "
                                         r"icarus, verilator, not 'modelsim'$"):
        b.run(duration=10, backend="modelsim")
    del b
    gc.collect()


@pytest.mark.iverilog
def test_icarus_vcd_has_the_amaranth_time_axis(tmp_path):
    ref = _reference("momentary")
    path = tmp_path / "momentary.vcd"
    got = scenarios.momentary(backend="icarus", vcd=str(path), **SMALL)
    # the pair (icarus, momentary) of test_scenario_records_equal_amaranth, with waves on
    _assert_same_run(ref, got, "icarus", "momentary")
    vcd = vcdvcd.VCDVCD(str(path))
    select = next(n for n in vcd.get_signals() if re.fullmatch(r"swarmpid_xsim\.d0\.select.*", n))
    period = got.bridge.clock_period
    scale = float(vcd.timescale["factor"])
    # select changes at the rising edge that ends the cycle before each recorded change: the
    # first grant and the release, on Amaranth's time axis (edge k at (k - 1/2) periods)
    changes = [(round(t * scale / period + 0.5), int(v, 2)) for t, v in vcd[select].tv]
    want = [(d["tick"], d["select"][0]) for d in ref.run.digital]
    want = [w for k, w in enumerate(want) if k == 0 or w[1] != want[k - 1][1]]
    assert changes[0] == (0, 0) or changes[0] == (1, 0)
    assert changes[1:] == want[1:]


def test_demo_backend_option_reaches_the_bridge(monkeypatch):
    import tb.app.demo
    from tb.app import cli
    seen = {}

    def fake_run_demo(out_dir, mode="online", overrides=None):
        seen.update(out=out_dir, overrides=overrides)
        return 0

    monkeypatch.setattr(tb.app.demo, "run_demo", fake_run_demo)
    monkeypatch.setattr("tb.bridge.backends.backend_missing", lambda backend: None)
    assert cli.main(["demo", "--backend", "verilator", "--out", "w", "--particles", "4"]) == 0
    assert seen["overrides"]["backend"] == "verilator"
    assert cli.main(["demo", "--out", "w"]) == 0
    assert "backend" not in seen["overrides"]
    # and a scenario hands it (and a channel factory) to MixedSignalBridge.run, not to the
    # constructor
    calls = []
    ref = _reference("momentary").run
    monkeypatch.setattr(MixedSignalBridge, "run",
                        lambda self, events, **kw: calls.append(kw) or ref)
    scenarios.momentary(backend="icarus", channel_factory=FaultyChannel, **SMALL)
    assert calls[0]["backend"] == "icarus" and calls[0]["channel_factory"] is FaultyChannel
    gc.collect()        # that bridge's core was never simulated


def test_demo_backend_that_is_missing_is_a_one_line_usage_error(monkeypatch, capsys):
    from tb.app import cli
    monkeypatch.setattr("tb.bridge.backends.backend_missing",
                        lambda backend: "iverilog is not on PATH")
    assert cli.main(["demo", "--backend", "icarus", "--out", "w"]) == 2
    err = capsys.readouterr().err
    assert err == "swarmpid demo: error: --backend icarus: iverilog is not on PATH\n"
