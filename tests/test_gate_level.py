# amaranth: UnusedElaboratable=no
"""Gate-level simulation (tb/studies/gate_level.py): the cross-simulation testbenches on the
``synth_ice40`` netlists of the core, the allocator and the control box, with Yosys' iCE40
cell models, under Icarus Verilog. Their transaction streams must equal the RTL's on
Amaranth's simulator, transaction for transaction."""

import re

import pytest

from tb.studies.gate_level import gate_level_cross_sim
from tb.verif.cross_sim import Job
from tb.verif.testbenches import run_amaranth
from tb.verif.transactions import assert_same_stream

JOBS = [Job("core_momentary"), Job("core_sustained"), Job("core_contention"),
        Job("core_stuck", max_retunes=1), Job("core_random", seed=11, cycles=800),
        Job("allocator_random"), Job("control_box_two_tier")]


@pytest.mark.slow
def test_netlist_streams_equal_the_rtl_on_icarus(need_simulator):
    need_simulator("icarus")
    x = gate_level_cross_sim("icarus", JOBS)
    # the designs really are netlists of iCE40 cells, not the RTL
    for text in x.bundle.texts:
        assert "SB_LUT4" in text and "always" not in text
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
