# amaranth: UnusedElaboratable=no
"""Bridge channels beyond the three presets (issue 18's N = 16): ``tf:`` plants and preset
copies under labels, a load at a ``tf:`` plant's input, plants that pickle for the Verilog
backends."""

import pickle

import numpy as np
import pytest

from analog_models.lti_plant import LtiPlant
from tb.app.scenario_file import load_scenario, run_scenario
from tb.bridge.mixed_signal import MixedSignalBridge, channel_names
from tb.studies.plants import parse_plant


def test_input_disturbance_is_a_load_at_the_plant_input():
    """First-order lag k / (tau s + 1): at rest y = k (u + d)."""
    plant = LtiPlant(([2.0], [0.5, 1.0]), input_disturbance=-0.3)
    op = plant.operating_point(actuator=1.0)
    assert op.y == pytest.approx(2.0 * (1.0 - 0.3), rel=1e-12)
    assert plant.with_params(input_disturbance=0.0).operating_point(actuator=1.0).y == \
        pytest.approx(2.0, rel=1e-12)
    with pytest.raises(ValueError, match="LtiPlant input_disturbance must be a finite number, "
                                         "not nan"):
        LtiPlant(([1.0], [1.0, 1.0]), input_disturbance=float("nan"))


def test_a_tf_plant_pickles_to_the_same_dynamics():
    ch = parse_plant("tf:1;1,3,3,1;delay=0.2")
    back = pickle.loads(pickle.dumps(ch.disturbed({"input_disturbance": -0.3})))
    a, b = ch.plant.linear_model(), back.plant.linear_model()
    for m in ("A", "B", "C", "E"):
        assert np.array_equal(getattr(a, m), getattr(b, m))
    assert back.plant.dead_time == 0.2 and back.plant.input_disturbance == -0.3


def test_channel_labels():
    lag = parse_plant("tf:1;1,2,1")
    from dataclasses import replace
    assert channel_names(("motor", replace(lag, name="lag2"))) == ("motor", "lag2")
    with pytest.raises(ValueError) as info:
        channel_names(("motor", lag.__class__(**{**lag.__dict__, "name": "tf:1;1,2,1"})))
    assert str(info.value) == ("MixedSignalBridge channels[1]: a built channel's name must be "
                               "1..32 letters, digits or '_' starting with a letter, not "
                               "'tf:1;1,2,1'")
    with pytest.raises(ValueError, match=r"channels\[1\]: 'motor' appears twice"):
        channel_names(("motor", replace(lag, name="motor")))


MIXED = '''
name = "mixed"
mode = "replica"
pid_blocks = 2
pso = { particles = 4, iterations = 4, seed = 3 }
window = 60
duration = 40
channels = ["motor", "lag=tf:1;1,3,3,1", "m2=motor"]
events = [
  { at = 1, channel = "lag", disturbance = { input_disturbance = -0.3 } },
  { at = 2, channel = "m2", disturbance = "load" },
]
'''


@pytest.fixture(scope="module")
def mixed_path(tmp_path_factory):
    path = tmp_path_factory.mktemp("mixed") / "mixed.toml"
    path.write_text(MIXED)
    return str(path)


@pytest.fixture(scope="module")
def mixed_run(mixed_path):
    spec = load_scenario(mixed_path)
    assert spec.built.names == ("motor", "lag", "m2")
    return run_scenario(spec)


def test_a_tf_channel_and_a_preset_copy_run_on_the_bridge(mixed_run):
    """A load at the lag's input takes it out of band; its replica tune installs better codes
    and it comes back; the copy of the motor is a channel of its own (its load leaves the
    first motor alone)."""
    res = mixed_run
    per = {c["channel"]: c for c in res.notes["channels"]}
    assert per["lag"]["tunes"] >= 1 and per["lag"]["improved_tunes"] >= 1
    assert per["lag"]["in_band"] and per["m2"]["in_band"]
    assert per["motor"]["tunes"] == 0 and per["motor"]["final_codes"] == [2, 0, 0]
    assert per["m2"]["tunes"] >= 1


def test_tf_channels_reach_icarus_and_run_the_same(mixed_path, mixed_run, need_simulator):
    """The built channels travel to the simulator process (pickled) and the Verilog run's
    records equal Amaranth's."""
    from tb.bridge.records import first_record_difference
    need_simulator("icarus")
    got = run_scenario(load_scenario(mixed_path), backend="icarus")
    diff = first_record_difference(mixed_run.run, got.run, "amaranth", "icarus")
    assert diff is None, diff
    assert [c["final_codes"] for c in got.notes["channels"]] == \
        [c["final_codes"] for c in mixed_run.notes["channels"]]


def test_bridge_rejects_a_built_channel_without_a_label():
    with pytest.raises(ValueError, match=r"channels\[0\]: a built channel's name"):
        MixedSignalBridge(channels=(parse_plant("tf:1;1,1"),), mode="replica")


@pytest.mark.slow
def test_the_sixteen_channel_example_runs_end_to_end():
    """examples/sixteen_channels.toml (~35 s): every channel but the dead-time plant ends in
    band; the dead-time plant is given up by the fault policy and retried."""
    import os
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    res = run_scenario(load_scenario(os.path.join(root, "examples", "sixteen_channels.toml")))
    per = {c["channel"]: c for c in res.notes["channels"]}
    assert len(per) == 16
    assert [n for n, c in per.items() if not c["in_band"]] == ["dead"]
    assert per["dead"]["faults_raised"] >= 1 and per["dead"]["retries"] >= 1
    assert sum(c["tunes"] for c in per.values()) >= 10
