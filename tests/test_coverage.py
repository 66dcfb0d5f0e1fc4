# amaranth: UnusedElaboratable=no
"""Coverage (issue 14): the functional bins and their collector, the Verilator coverage data
(collection, parsing, per-module sums) and the report, checked on hand-made traces, small runs
and fixtures. The full measurement is ``make coverage`` (``tb/app/coverage_report.py``); the
slow tests run it in part (the bins campaign reaching every bin, a real coverage build)."""

import random
import shutil

import pytest

from hdl.control_box import BlockState
from hdl.landscapes import Bowl
from hdl.pso_tuner import PsoTunerModel
from tb.app.coverage_report import render_report
from tb.verif import verilator_coverage as vcov
from tb.verif.bounds import service_bound
from tb.verif.core_runs import run_external, run_model
from tb.verif.coverage import BINS, CoreCoverage
from tb.verif.coverage_campaign import (PSO_VARIANTS, random_params, random_plan,
                                        run_campaign)
from tb.verif.disturbances import plan_masks
from tb.verif.simulators import build_key, collect_coverage

I, A, Q, T = BlockState.IDLE, BlockState.ACTIVE, BlockState.QUEUED, BlockState.TUNING

# --------------------------------------------------------------------------------------------
# functional bins


def _outs(select, state, faulted=0, tick=0, store=((1, 1, 1), (2, 2, 2))):
    """A core output dict (the fields the collector reads) for a hand-made trace."""
    return {"select": list(select), "state": list(state), "faulted": faulted, "tick": tick,
            "store_kp": [g[0] for g in store], "store_ki": [g[1] for g in store],
            "store_kd": [g[2] for g in store]}


def test_collector_counts_a_hand_made_trace():
    # Two channels, two blocks. Both channels request in cycle 0; both are granted in 1; block
    # 0 times out and is tuned (done without improvement), block 1 settles; block 0 times out
    # again, is tuned (improved) and is given up; channel 0 is flagged, then cleared by retry.
    done = {"done": 1, "improved": 0}
    done_imp = {"done": 1, "improved": 1}
    trace = [
        (_outs([0, 0], [I, I]), 0b11, None),
        (_outs([1, 2], [A, A]), 0b11, None),
        (_outs([1, 2], [Q, A]), 0b11, None),
        (_outs([1, 2], [T, A]), 0b01, None),
        (_outs([1, 2], [T, I]), 0b01, done),
        (_outs([1, 0], [A, I]), 0b01, None),
        (_outs([1, 0], [Q, I]), 0b01, None),
        (_outs([1, 0], [T, I]), 0b01, done_imp),
        (_outs([1, 0], [A, I]), 0b01, None),
        (_outs([1, 0], [A, I], store=((5, 5, 5), (2, 2, 2))), 0b01, None),
        (_outs([1, 0], [I, I], tick=1), 0b01, None),
        (_outs([0, 0], [I, I], faulted=0b01, tick=1), 0b01, None),
        (_outs([0, 0], [I, I], faulted=0b00, tick=1), 0b01, None),
    ]
    cov = CoreCoverage()
    for outs, oob, tin in trace:
        cov.observe(outs, oob, False, tin)
    c = cov.report().counts
    assert c["alloc.simultaneous_requests"] == 0      # already requesting in the first cycle
    assert c["alloc.simultaneous_grants"] == 1
    assert c["ctrl.IDLE_to_ACTIVE"] == 2
    assert c["ctrl.ACTIVE_to_QUEUED"] == 2 and c["ctrl.QUEUED_to_TUNING"] == 2
    assert c["ctrl.retune"] == 1
    assert c["ctrl.TUNING_to_ACTIVE_keep"] == 1 and c["ctrl.TUNING_to_ACTIVE_load"] == 1
    assert c["tuner.result_not_improved"] == 1 and c["tuner.result_improved"] == 1
    assert c["ctrl.ACTIVE_to_IDLE_settled"] == 1        # block 1's release
    assert c["ctrl.ACTIVE_to_IDLE_fault"] == 1 and c["fault.raised"] == 1
    assert c["fault.masked_request"] == 1                # channel 0 out of band while flagged
    # cleared on a tick with the comparator still out of band: the fault_retry path
    assert c["fault.cleared_retry"] == 1 and c["fault.cleared_quiet"] == 0
    assert c["ctrl.state_QUEUED"] == 2 and c["ctrl.state_TUNING"] == 3
    assert c["ctrl.reset_TUNING"] == 0 and c["alloc.oversubscribed"] == 0


def test_collector_bins_that_need_two_events_in_one_cycle():
    # Three channels, two blocks.
    cov = CoreCoverage()
    trace = [
        (_outs([0, 0], [I, I]), 0b000),
        (_outs([0, 0], [I, I]), 0b011),                   # two requests rise together
        (_outs([1, 2], [A, A]), 0b111),                   # two grants; channel 2 waits
        (_outs([1, 2], [Q, Q]), 0b111),                   # FIFO depth 2
        (_outs([1, 2], [T, Q]), 0b111),
        (_outs([1, 0], [T, I]), 0b111),                   # block 1 released, channel 2 waits
        (_outs([1, 4], [T, A]), 0b111),                   # ... and is granted at once
    ]
    for outs, oob in trace:
        cov.observe(outs, oob)
    cov.observe(_outs([1, 4], [T, A]), 0b111, reset=True)
    c = cov.report().counts
    assert c["alloc.simultaneous_requests"] == 1 and c["alloc.simultaneous_grants"] == 1
    assert c["alloc.oversubscribed"] == 6 and c["alloc.all_busy"] == 5
    assert c["ctrl.fifo_two_queued"] == 1 and c["ctrl.fifo_wait"] == 1
    assert c["alloc.release_while_waiting"] == 1 and c["alloc.regrant_after_release"] == 1
    assert c["ctrl.ACTIVE_to_IDLE_settled"] == 1 and c["alloc.rr_wrap"] == 0
    assert c["ctrl.reset_TUNING"] == 1 and c["ctrl.reset_ACTIVE"] == 1
    assert c["ctrl.reset_QUEUED"] == 0 and c["alloc.request_withdrawn"] == 0


def test_a_bin_whose_event_is_absent_is_reported_unhit():
    # A momentary pulse handled by the PID alone: nothing queues, nothing is tuned or faulted.
    params = dict(channels=3, pid_blocks=1, t_o=12, settle=3, max_retunes=2)
    oob = [0b010 if 6 <= t < 9 else 0 for t in range(60)]
    cov = CoreCoverage()
    run_model(params, oob, [False] * 60, coverage=cov)
    rep = cov.report()
    assert rep.total == len(BINS) and rep.hit < rep.total
    for key in ("ctrl.state_QUEUED", "ctrl.QUEUED_to_TUNING", "fault.raised",
                "tuner.pso_memo_hit", "alloc.oversubscribed"):
        assert key in rep.unhit
    for key in ("ctrl.IDLE_to_ACTIVE", "ctrl.ACTIVE_to_IDLE_settled", "alloc.all_busy"):
        assert key not in rep.unhit
    assert "unhit: ctrl.state_QUEUED" in str(rep)
    with pytest.raises(KeyError, match="no coverage bin 'ctrl.state_LOST'"):
        cov.hit("ctrl.state_LOST")


def test_fault_counts_agree_with_the_invariant_monitor():
    # Every channel stuck, one block: 15 channels are given up (the monitor's count, checked
    # against the bound in tests/test_invariants.py); the collector counts each of them.
    params = dict(channels=16, pid_blocks=1, t_o=12, settle=3, max_retunes=2)
    cycles = service_bound(16, 1, 12, 2, 9) + 30       # the last channel is still served
    cov = CoreCoverage()
    stats = run_model(params, [0xFFFF] * cycles, [False] * cycles, latency=9, coverage=cov)
    c = cov.report().counts
    assert stats.faults == 15 == c["fault.raised"] == c["ctrl.ACTIVE_to_IDLE_fault"]
    assert c["ctrl.QUEUED_to_TUNING"] == stats.tunes
    assert c["ctrl.retune"] == 15
    assert c["fault.masked_request"] > 0 and c["fault.cleared_quiet"] == 0


def test_rtl_and_model_hit_the_same_bins_on_a_random_configuration():
    rng = random.Random(5)
    params = random_params(rng)
    params.update(channels=4, pid_blocks=2, initial_gains=params["initial_gains"][:4],
                  sample_div=1)
    plan = random_plan(rng, 4, 600)
    oob, rst = plan_masks(plan, 4, 600)
    on_rtl, on_model = CoreCoverage(), CoreCoverage()
    run_external(params, oob, rst, latency=5, seed=3, coverage=on_rtl)
    run_model(params, oob, rst, latency=5, seed=3, coverage=on_model)
    assert on_rtl.counts == on_model.counts and sum(on_rtl.counts.values()) > 0


@pytest.mark.parametrize("tuner_resets", [True, False])
def test_done_ignored_needs_an_off_chip_tuner_that_outlives_a_reset(tuner_resets):
    # tests/test_invariants.py's directed case: channel 0 is tuned from cycle 7, the chip is
    # reset in cycle 20, the tuner answers in cycle 37. Only a tuner that is not reset with the
    # chip says done to a chip with no block TUNING.
    params = dict(channels=2, pid_blocks=1, t_o=4, settle=2, max_retunes=2,
                  initial_gains=[(1, 1, 1), (2, 2, 2)])
    oob = [1 if t <= 20 else 0 for t in range(120)]
    rst = [t == 20 for t in range(120)]
    cov = CoreCoverage()
    run_external(params, oob, rst, latency=30, p_improved=1.0, tuner_resets=tuner_resets,
                 check_bounds=False, coverage=cov)
    c = cov.report().counts
    assert c["tuner.done_ignored"] == (0 if tuner_resets else 1)
    assert c["ctrl.reset_TUNING"] == 1 and c["tuner.result_improved"] == 0


def test_merge_adds_hits():
    a, b = CoreCoverage(), CoreCoverage()
    a.hit("fault.raised")
    b.hit("fault.raised", 2)
    b.hit("alloc.rr_wrap")
    c = a.merge(b).report().counts
    assert c["fault.raised"] == 3 and c["alloc.rr_wrap"] == 1


@pytest.mark.parametrize("variant, swarm, local", [
    ("plain", "iterations", ""), ("skip_stall", "stall", ""), ("memo_budget", "budget", ""),
    ("local", "budget", "optimum")])
def test_pso_model_reports_why_a_tune_ended(variant, swarm, local):
    # The campaign's variants on a bowl with a flat floor (so the stall rule fires), from the
    # bowl's far corner. The reasons are what the coverage bins are made of.
    table = Bowl(4, center=(9, 5, 12)).table // 40
    res = PsoTunerModel(seed=77, **PSO_VARIANTS[variant]).run(table, (0, 0, 0))
    assert (res.swarm_stop, res.local_stop) == (swarm, local)
    assert res.stopped_early == (swarm != "iterations")
    cov = CoreCoverage()
    cov.tune(res)
    c = cov.report().counts
    assert c["tuner.pso_stall_stop"] == (swarm == "stall")
    assert c["tuner.pso_full_run"] == (swarm == "iterations")
    assert c["tuner.pso_local_phase"] == bool(local)


def test_small_campaign_runs_every_engine_and_the_local_phase_within_its_bound():
    # The local phase's tunes on the RTL, under the invariant monitor: the queue bound Q from
    # pso_latency_bound without the local phase's cycles was one cycle short here.
    c = run_campaign(seed=1, random_runs=3, rtl_runs=1, offchip_runs=1, cycles=300,
                     pso_cycles=900, pso_variants=["local"])
    assert [r.engine for r in c.runs] == ["rtl+model", "model", "model", "rtl+model",
                                          "rtl (pso)"]
    assert c.cycles == 4 * 300 + 900
    counts = c.coverage.report().counts
    assert counts["ctrl.state_TUNING"] > 0 and counts["tuner.pso_local_phase"] > 0


@pytest.mark.slow
def test_campaign_hits_every_bin():
    rep = run_campaign().coverage.report()
    assert rep.unhit == [], str(rep)


# --------------------------------------------------------------------------------------------
# Verilator coverage data

_SRC = """// wrapper
module swarmpid_xsim(clk);
  input clk;
endmodule
module {top}(clk, a);
  input clk;
  input a;
  always @* begin
    if (\\$auto$verilog_backend.cc:2542:dump_module$1 ) begin end
    if (a) begin
      b = 1;
    end
  end
endmodule
module \\{top}.control (clk);
  input clk;
endmodule
module xsim_d9_allocator(clk);
  input clk;
endmodule
"""


def _record(path, line, col, kind, module, comment, count):
    f = {"f": str(path), "l": line, "n": col, "t": kind, "page": f"v_{kind}/{module}",
         "o": comment, "h": "swarmpid_xsim.d0"}
    return "C '" + "".join(f"\x01{k}\x02{v}" for k, v in f.items()) + f"' {count}\n"


def _fixture(tmp_path, name, top, counts):
    """A source with one core (``top``) and one allocator, and a .dat with ``counts`` for the
    core's points (if-then, if-else, the trigger's then, a toggle pair, control's toggle) and
    the allocator's one point."""
    src = tmp_path / f"{name}.v"
    src.write_text(_SRC.format(top=top))
    pts = [(10, 5, "branch", top, "if"), (10, 6, "branch", top, "else"),
           (9, 5, "branch", top, "if"), (7, 9, "toggle", top, "a:0->1"),
           (7, 9, "toggle", top, "a:1->0"), (16, 9, "toggle", f"{top}.control", "clk:0->1"),
           (19, 9, "toggle", "xsim_d9_allocator", "clk:0->1")]
    dat = tmp_path / f"{name}.dat"
    dat.write_text("# SystemC::Coverage-3\n" + "".join(
        _record(src, *p, c) for p, c in zip(pts, counts)))
    return dat


def test_dat_reader_and_core_sums(tmp_path):
    dat = _fixture(tmp_path, "b1", "xsim_d0_core", [4, 0, 0, 3, 0, 1, 0])
    points = vcov.read_dat(dat)
    assert len(points) == 7
    assert points[0] == vcov.Point(str(tmp_path / "b1.v"), 10, 5, "branch", "xsim_d0_core",
                                   "if", 4)
    s = vcov.summarise(points)
    # the trigger line is excluded; the allocator is not part of the core
    assert s.excluded == 1 and s.configurations == 1
    assert (s.line.hit, s.line.total) == (1, 2)
    assert (s.toggle.hit, s.toggle.total) == (2, 3)
    assert set(s.groups) == {"top", "control"}
    assert str(s.groups["control"]["toggle"]) == "1/1 (100.0 %)"
    assert [(u.group, u.comment, u.source, u.points, u.configurations)
            for u in s.uncovered] == [("top", "else", "if (a) begin", 1, 1)]
    assert s.untoggled == {"top": ["a"]}


def test_trigger_register_toggles_are_excluded_and_names_demangled(tmp_path):
    src = tmp_path / "b.v"
    src.write_text(_SRC.format(top="xsim_d0_core"))
    trig = "__024auto__024verilog_backend__02ecc__03a2542__03adump_module__0241"
    assert vcov.demangle(trig) == "$auto$verilog_backend.cc:2542:dump_module$1"
    assert vcov.demangle("rd___05Fdata[3]") == "rd__data[3]"
    dat = tmp_path / "b.dat"
    dat.write_text(_record(src, 9, 9, "toggle", "xsim_d0_core", f"{trig}:0->1", 0)
                   + _record(src, 7, 9, "toggle", "xsim_d0_core", "rd___05Fdata[3]:1->0", 0))
    s = vcov.summarise(vcov.read_dat(dat))
    assert s.excluded == 1 and (s.toggle.hit, s.toggle.total) == (0, 1)
    assert s.untoggled == {"top": ["rd__data"]}


def test_equal_core_text_in_two_builds_is_one_design(tmp_path):
    # The same core under another top name in another build: the counts add up, the points
    # are not counted twice; the else arm covered there covers it.
    d1 = _fixture(tmp_path, "b1", "xsim_d0_core", [4, 0, 0, 3, 0, 1, 0])
    d2 = _fixture(tmp_path, "b2", "xsim_d3_core", [0, 2, 0, 0, 0, 0, 0])
    s = vcov.summarise(vcov.read_dat(d1) + vcov.read_dat(d2))
    assert s.configurations == 1
    assert (s.line.hit, s.line.total) == (2, 2) and s.uncovered == []
    # a core with different text is another configuration
    other = tmp_path / "b3.v"
    other.write_text(_SRC.format(top="swarmpid_bridge_core").replace("b = 1;", "b = 0;"))
    d3 = tmp_path / "b3.dat"
    d3.write_text(_record(other, 10, 5, "branch", "swarmpid_bridge_core", "if", 0))
    s = vcov.summarise(vcov.read_dat(d1) + vcov.read_dat(d3))
    assert s.configurations == 2 and (s.line.hit, s.line.total) == (1, 3)


def test_verilator_coverage_merges_the_fixture(tmp_path):
    if vcov.coverage_tool() is None:
        pytest.skip("verilator_coverage is not on PATH")
    d1 = _fixture(tmp_path, "b1", "xsim_d0_core", [4, 0, 0, 3, 0, 1, 0])
    d2 = _fixture(tmp_path, "b1again", "xsim_d0_core", [1, 0, 0, 0, 5, 0, 0])
    shutil.copyfile(tmp_path / "b1.v", tmp_path / "b1again.v")
    merged = vcov.merge([d1, d2], tmp_path / "merged.dat")
    s = vcov.summarise(vcov.read_dat(merged))
    assert (s.toggle.hit, s.toggle.total) == (3, 3)
    info = vcov.write_info(merged, tmp_path / "m.info").read_text()
    assert "SF:" in info and "DA:10," in info


def test_collect_coverage_moves_the_data_and_keeps_the_source(tmp_path):
    build_dir = tmp_path / "verilator-abc"
    run_dir = build_dir / "run_jobs-x"
    run_dir.mkdir(parents=True)
    (build_dir / "swarmpid_xsim.v").write_text("module swarmpid_xsim; endmodule\n")
    src = (build_dir / "swarmpid_xsim.v").resolve()
    (run_dir / "coverage.dat").write_text(_record(src, 1, 1, "line", "swarmpid_xsim",
                                                  "block", 1))
    dest = tmp_path / "dat"
    # not a coverage build: nothing is collected
    assert collect_coverage(build_dir, run_dir, dest) is None
    (build_dir / "COVERAGE").write_text("--coverage-line --coverage-toggle")
    got = collect_coverage(build_dir, run_dir, dest)
    assert got == dest / "verilator-abc-run_jobs-x.dat" and not (run_dir / "coverage.dat").exists()
    assert (dest / "verilator-abc.v").read_text() == src.read_text()
    assert vcov.read_dat(got)[0].file == str((dest / "verilator-abc.v").resolve())
    with pytest.raises(Exception, match="wrote no coverage.dat"):
        collect_coverage(build_dir, run_dir, dest)


def test_a_coverage_build_is_another_cached_model(need_simulator):
    need_simulator("verilator")
    assert build_key("verilator", "module m; endmodule") != \
        build_key("verilator", "module m; endmodule", coverage=True)


def test_report_lists_unhit_bins_and_uncovered_lines(tmp_path):
    cov = CoreCoverage()
    cov.hit("fault.raised")

    class FakeCampaign:
        coverage, runs, cycles, seconds = cov, [], 0, 0.0

    s = vcov.summarise(vcov.read_dat(_fixture(tmp_path, "b1", "xsim_d0_core",
                                              [4, 0, 0, 3, 0, 1, 0])))
    text = render_report(FakeCampaign(), s, 12.0, {"verilator": "5.048"}, 20.0)
    assert f"**1/{len(BINS)} bins hit" in text
    assert "| `fault.raised` | a channel flagged faulty | 1 |" in text
    assert "| `fault.cleared_quiet` | a flag cleared on a quiet tick of its channel | **0** |" \
        in text
    assert "**line 1/2 (50.0 %), toggle 2/3 (66.7 %)**" in text
    assert "| top | branch else | `if (a) begin` | 1 | 1 | b1.v:10 |" in text
    assert "| xsim_d0_core in b1.v | 1/2 (50.0 %) | 2/3 (66.7 %) |" in text
    assert "- verilator: 5.048" in text


@pytest.mark.slow
def test_a_real_coverage_build_counts_the_allocator(tmp_path, monkeypatch, need_simulator):
    need_simulator("verilator")
    from hdl.allocator import Allocator
    from tb.verif.cross_sim import probe_startup
    monkeypatch.setenv("SWARMPID_VERILATOR_COVERAGE", str(tmp_path))
    assert probe_startup("verilator", Allocator(channels=3, pid_blocks=2))["ok"]
    (dat,) = tmp_path.glob("*.dat")
    points = vcov.read_dat(dat)
    kinds = {p.kind for p in points}
    assert {"line", "branch", "toggle"} <= kinds
    s = vcov.summarise(points, top_re=__import__("re").compile(r"^xsim_d0_probe$"))
    assert 0 < s.line.hit < s.line.total and 0 < s.toggle.hit < s.toggle.total
