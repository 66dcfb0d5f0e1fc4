# amaranth: UnusedElaboratable=no
"""The architecture study: measured waits against the derived bound (reached where the bound
is exact), what more tuners buy, the chip's timing, the command line."""

import csv
import os
import subprocess
import sys

import pytest

from hdl.allocator import waiting_bound
from hdl.pso_tuner import CYCLES_INIT_PARTICLE, CYCLES_UPDATE_PARTICLE
from tb.studies.architecture import (ArchitectureConfig, chip_timing, configurations,
                                     scaled_timing, simulate)

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
#: small times, so that every run takes well under a second
TIMING = {"scale": 1, "t_o": 12, "settle": 2, "max_retunes": 2, "latency": 40, "te": 4.0}


def _hold(n_blocks, t_o, r, lat, tuners=1):
    """H by hand for the stubborn channel: assign cycle, R + 1 spells of t_o ticks, R tunes of
    L + 1 cycles each after a QUEUED wait q, the release cycle."""
    q = 1 if n_blocks == tuners else None
    assert q is not None
    return 2 + (r + 1) * t_o + r * (q + lat + 1)


@pytest.mark.parametrize("n", [2, 3, 5])
def test_one_block_stubborn_channels_reach_the_bound_exactly(n):
    """M = 1: every channel holds the block for H and is given up; the last one served waits
    for the N - 1 others: (N - 1)(H + 1) + 1 cycles, the bound's worst case."""
    r = simulate(n, 1, 1, "stubborn", 1, TIMING)
    h = _hold(1, 12, 2, 40)
    assert max(r["waits"]) == (n - 1) * (h + 1) + 1 == r["bound"]
    assert r["faults"] == n and r["tunes"] == 2 * n


def test_as_many_blocks_and_tuners_as_channels_wait_one_cycle():
    r = simulate(4, 4, 4, "stubborn", 1, TIMING)
    assert max(r["waits"]) == 1 == r["bound"] == waiting_bound(4, 4, 1)


@pytest.mark.parametrize("n, m, t", [(4, 2, 1), (4, 2, 2), (6, 3, 2), (6, 3, 3), (8, 4, 2)])
@pytest.mark.parametrize("scenario", ["simultaneous", "staggered", "random", "stubborn"])
def test_waits_stay_within_the_bound(n, m, t, scenario):
    r = simulate(n, m, t, scenario, 3, TIMING, interval=5.0, duration=60.0)
    assert r["waits"], "the scenario made channels wait"
    assert max(r["waits"]) <= r["bound"]
    assert r["unfinished"] == 0 or scenario == "stubborn"


def test_sustained_disturbances_take_one_tune_each_and_a_second_tuner_halves_the_wait():
    one = simulate(8, 2, 1, "simultaneous", 1, TIMING)
    two = simulate(8, 2, 2, "simultaneous", 1, TIMING)
    assert one["tunes"] == two["tunes"] == 8 and one["faults"] == two["faults"] == 0
    # with one tuner the second block's channel queues behind the first's tune
    assert max(two["waits"]) < max(one["waits"])
    assert sum(two["episode_oob"]) < sum(one["episode_oob"])


def test_chip_timing_of_the_paper_preset():
    c = chip_timing("paper")
    p, i, w = 50, 50, 250
    assert c["te"] == p * w and c["t_o"] == 3 * p * w
    # every one of the P I experiments is one window (W ticks + the valid cycle)
    assert c["latency"] == CYCLES_INIT_PARTICLE * p + CYCLES_UPDATE_PARTICLE * p * (i - 1) + \
        1 + p * i * (w + 1)
    s = scaled_timing(c)
    assert abs(s["t_o"] - 150) <= 1 and s["scale"] == 250
    assert s["latency"] == round(c["latency"] / 250)


def test_configurations_skip_what_no_core_can_be():
    cfg = ArchitectureConfig(channels=(2, 4), pid_blocks=(1, 4), tuners=(1, 2))
    assert configurations(cfg) == [(2, 1, 1), (4, 1, 1), (4, 4, 1), (4, 4, 2)]


def _sweep(*args, tmp_path):
    return subprocess.run([sys.executable, "-m", "tb.app.cli", "sweep", *args, "--out",
                           str(tmp_path / "out"), "--quiet", "--jobs", "1"],
                          capture_output=True, text=True, cwd=ROOT, timeout=600)


def test_cli_writes_the_table_csv_and_figure(tmp_path):
    proc = _sweep("--study", "architecture", "--no-synth", "--channels", "3", "--pid-blocks",
                  "1,2", "--tuners", "1,2", "--seeds", "1", tmp_path=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert "every measured wait within its bound D" in proc.stdout
    out = tmp_path / "out"
    assert sorted(p for p in os.listdir(out) if not p.startswith(".")) == ["sweep_architecture.csv", "sweep_architecture.png",
                                       "sweep_architecture_runs.csv"]
    with open(out / "sweep_architecture.csv") as f:
        rows = list(csv.DictReader(f))
    # (3,1,1), (3,2,1), (3,2,2) x four scenarios
    assert len(rows) == 12
    for r in rows:
        assert float(r["wait_max_te"]) <= float(r["bound_te"]) + 1e-9
        assert int(r["chip_bound_cycles"]) > 0
    stubborn = [r for r in rows if r["scenario"] == "stubborn" and r["pid_blocks"] == "1"]
    assert float(stubborn[0]["wait_max_over_bound"]) == 1.0


@pytest.mark.parametrize("args, message", [
    (["--study", "architecture", "--channels", "17"],
     "--channels must be integers in 1..16, not 17"),
    (["--study", "architecture", "--channels", "2", "--pid-blocks", "4"],
     "no configuration of --channels, --pid-blocks, --tuners has M <= N and T <= M"),
    (["--study", "particles", "--tuners", "2"],
     "--tuners is an option of the architecture study, which --study does not include"),
])
def test_cli_bad_options(tmp_path, args, message):
    proc = _sweep(*args, tmp_path=tmp_path)
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines() == [f"swarmpid sweep: error: {message}"]
    assert not (tmp_path / "out").exists() or not os.listdir(tmp_path / "out")


def test_results_are_identical_in_process_on_a_pool_and_on_dask():
    from tb.studies.architecture import run_architecture
    from tb.studies.architecture_outputs import architecture_csv_texts
    from tb.studies.executors import execute
    cfg = ArchitectureConfig(channels=(3,), pid_blocks=(1, 2), tuners=(1, 2), seeds=2,
                             synth=False)

    def run(**kw):
        return architecture_csv_texts(run_architecture(
            cfg, lambda fn, tasks, label="": execute(fn, tasks, label=label, **kw)))

    want = run(jobs=1)
    assert run(jobs=2) == want
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster:
        assert run(scheduler=cluster.scheduler_address) == want


def test_the_recommendation_is_the_cheapest_configuration_that_meets_the_target():
    from tb.studies.architecture_outputs import recommendation_lines
    chip = {"t_o": 300, "te": 100}          # t_o = 3 t.e.

    def row(m, t, scenario, p95, worst, lut):
        return {"channels": 8, "pid_blocks": m, "tuners": t, "scenario": scenario,
                "wait_p95_te": p95, "wait_max_te": worst, "lut4": lut}
    summary = [row(1, 1, "random", 9.0, 20.0, 1000), row(2, 1, "random", 2.5, 9.0, 1500),
               row(2, 2, "random", 1.0, 5.0, 2600), row(4, 1, "random", 0.02, 3.0, 2400),
               row(1, 1, "simultaneous", 0, 200.0, 1000), row(2, 1, "simultaneous", 0, 40.0, 1500),
               row(2, 2, "simultaneous", 0, 29.0, 2600), row(4, 1, "simultaneous", 0, 31.0, 2400)]
    line, = recommendation_lines({"summary": summary, "chip": chip})
    assert line == ("N=8: p95 wait <= t_o (3 t.e.) under random disturbances: M=2, T=1 (1500 "
                    "LUT4); every wait <= 10 t_o when all are disturbed at once: M=2, T=2 "
                    "(2600 LUT4)")
