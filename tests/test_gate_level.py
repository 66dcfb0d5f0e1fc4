# amaranth: UnusedElaboratable=no
"""Gate-level simulation (tb/studies/gate_level.py): the cross-simulation testbenches on the
``synth_ice40`` netlists of the core, the allocator, the control box and the PSO tuner (its
particle RAM and fitness memo as SB_RAM40_4K block RAMs), with Yosys' iCE40 cell models, under
Icarus Verilog. Their transaction streams must equal the RTL's on Amaranth's simulator,
transaction for transaction."""

import re

import pytest

import tb.verif.pso_testbench  # noqa: F401  (registers the pso_tune testbench)
from hdl.landscapes import Bowl
from hdl.pso_tuner import PsoTunerModel
from tb.studies.gate_level import gate_level_cross_sim
from tb.verif.cross_sim import Job
from tb.verif.testbenches import run_amaranth
from tb.verif.transactions import assert_same_stream

JOBS = [Job("core_momentary"), Job("core_sustained"), Job("core_contention"),
        Job("core_stuck", max_retunes=1), Job("core_random", seed=11, cycles=800),
        Job("allocator_random"), Job("control_box_two_tier"),
        # two tuner ports (issue 18): six channels, three blocks
        Job("core_tuners"),
        # the tuner alone: 4 x 3 (its state in flip-flops), and 14 particles with the 1024-entry
        # fitness memo and a budget (particle RAM and memo in block RAMs)
        Job("pso_tune"), Job("pso_tune", particles=14, iterations=3, memo_bits=10,
                             eval_budget=30, seed=5)]


@pytest.mark.slow
def test_netlist_streams_equal_the_rtl_on_icarus(need_simulator):
    need_simulator("icarus")
    x = gate_level_cross_sim("icarus", JOBS)
    # the designs really are netlists of iCE40 cells, not the RTL
    for text in x.bundle.texts:
        assert "SB_LUT4" in text and "always" not in text
    assert any("SB_RAM40_4K" in text for text in x.bundle.texts)
    results = x.run()
    for job in JOBS:
        assert_same_stream(run_amaranth(job.testbench, **job.kwargs), results[job].unwrap(),
                           "amaranth", "icarus gate-level")


@pytest.mark.slow
def test_a_broken_netlist_is_caught(need_simulator):
    """Every LUT's truth table complemented in the allocator's netlist: the scoreboard stops
    the run in its first cycle, so the comparison above does look at the netlist."""
    need_simulator("icarus")
    job = Job("allocator_random")
    x = gate_level_cross_sim("icarus", [job])
    x.verilog = re.sub(r"\.LUT_INIT\(16'h([0-9a-fA-F]{4})\)",
                       lambda m: f".LUT_INIT(16'h{~int(m.group(1), 16) & 0xffff:04x})",
                       x.verilog)
    result = x.run()[job]
    assert not result.ok and "ScoreboardError" in result.error


@pytest.mark.parametrize("kwargs", [{}, dict(particles=14, iterations=3, memo_bits=10,
                                               eval_budget=30, seed=5)])
def test_pso_testbench_stream_is_the_tuner_models_tune(kwargs):
    # what the gate-level comparison compares: every request the bit-exact model makes on
    # the same bowl, in order, and its result
    stream = run_amaranth("pso_tune", **kwargs)
    p = dict(particles=4, iterations=3, seed=7, memo_bits=0, eval_budget=0, **kwargs) \
        if not kwargs else kwargs
    model = PsoTunerModel(gain_bits=4, channels=3, skip_unmoved=True, **p).run(
        Bowl(4, center=(9, 5, 12)), (2, 3, 4))
    assert [tuple(t.fields["codes"]) for t in stream if t.kind == "request"] == \
        list(model.requests)
    done, = [t for t in stream if t.kind == "done"]
    assert tuple(done.fields["codes"]) == model.codes and done.fields["best"] == model.fitness
