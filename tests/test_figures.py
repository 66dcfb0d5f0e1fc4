# amaranth: UnusedElaboratable=no
"""The demo's, the scenario runs' and the sweep's figures show what their runs did
(tb/app/figures.py, tb/studies/sweep_outputs.py), checked on the figures' artists (Agg)."""

import copy
import re

import numpy as np
import pytest

from tb.app import figures, scenarios
from tb.studies.sweep_outputs import seeds_text, study_figure

#: one pytest-xdist worker runs this module (--dist loadgroup, pyproject.toml), so that its
#: module-scoped runs are computed once per session, not once per worker
pytestmark = pytest.mark.xdist_group("test_figures")

SMALL = dict(pso=dict(particles=3, iterations=2, seed=5), window=30)


@pytest.fixture(scope="module")
def momentary():
    return scenarios.momentary(**SMALL)


@pytest.fixture(scope="module")
def sustained():
    """The live experiment (online) on a 3 x 2 swarm: ~3 s."""
    return scenarios.sustained(**SMALL)


def _by_gid(fig, gid):
    return [a for ax in fig.axes for a in ax.get_children() if a.get_gid() == gid]


def _yspan(patch):
    """The data y range of an ``axhspan`` rectangle."""
    return patch.get_y(), patch.get_y() + patch.get_height()


def _all_integers(values):
    return all(float(v).is_integer() for v in values)


def test_a_figure_is_written_and_the_same_run_gives_the_same_bytes(tmp_path, momentary):
    a = figures.write_figure(figures.momentary_figure(momentary), str(tmp_path / "m1.png"))
    b = figures.write_figure(figures.momentary_figure(momentary), str(tmp_path / "m2.png"))
    data = open(a, "rb").read()
    assert data.startswith(b"\x89PNG\r\n\x1a\n") and data == open(b, "rb").read()


@pytest.mark.slow
def test_the_demo_writes_its_five_figures(tmp_path, momentary, sustained):
    # ~5 s of savefig (the demo's own runs write them too: tests/test_bad_input.py)
    results = {"momentary": momentary, "sustained": sustained, "contention": momentary}
    paths = figures.draw_demo_figures(results, str(tmp_path))
    assert sorted(p.rsplit("/", 1)[1] for p in paths) == sorted(figures.DEMO_FIGURES)
    for p in paths:
        with open(p, "rb") as f:
            assert f.read(8) == b"\x89PNG\r\n\x1a\n"


def test_fig4_global_best_is_the_running_minimum_of_the_measured_fitness(sustained):
    tune = sustained.run.tunes[0]
    # independently: the experiments in order are the evaluated candidates (then the
    # confirmation's two); the global best after an iteration is the lowest so far
    cands = [c for c in sustained.run.candidates if c[1] == 0]
    fits = sustained.notes["fitness"][0]
    evaluated = [c for c in cands if c[5]]
    assert len(fits) == len(evaluated) + (2 if tune.get("confirmation") else 0)
    best, want = None, []
    for k in sorted({c[2] for c in cands}):
        for c, f in zip(evaluated, fits):
            if c[2] == k:
                best = f if best is None else min(best, f)
        want.append(best)
    fig = figures.swarm_figure(sustained)
    line, = _by_gid(fig, "gbest-fitness")
    assert list(line.get_ydata()) == want
    assert want[-1] == tune["best_fitness"]
    # the codes' global-best track ends on the tune's result; codes on integer ticks
    for k, key in enumerate(("kp", "ki", "kd")):
        track, = _by_gid(fig, f"gbest-{key}")
        assert track.get_ydata()[-1] == tune["result_codes"][k]
        assert _all_integers(track.axes.get_yticks()) and _all_integers(track.axes.get_xticks())
    assert "iteration-best" in {a.get_gid() for ax in fig.axes for a in ax.get_lines()}


def _block_spans(result):
    """``[(from, to)]`` ticks over which channel 0 held block 0, from the digital records."""
    out, start = [], None
    for d in result.run.digital:
        if d["select"][0] & 1 and start is None:
            start = d["tick"]
        elif not d["select"][0] & 1 and start is not None:
            out.append((start, d["tick"]))
            start = None
    return out + ([(start, result.run.ticks)] if start is not None else [])


def test_fig8_says_what_the_run_did_and_labels_every_panel(momentary):
    fig = figures.momentary_figure(momentary)
    title = fig.get_suptitle()
    # connected at tick 545 = 6 t.e. + 5 (1 t.e. = 90 ticks here): the plain core's 542 plus
    # 3 ticks, the chip's 2-flop synchroniser and select flip-flop (the plain core: t = 6.0)
    assert "connected at t = 6.1" in title and "tuner was not called" in title
    assert re.search(r"back in band at t = 8\.0\d after the pulse", title)
    assert "before t_o" in title and "handled by the PID alone" not in title
    # every connection of the block in the records is in the title (a release and a
    # reconnect after the pulse, when the recovery overshoots the band, included)
    te = momentary.te
    grants = _block_spans(momentary)
    if len(grants) > 1:
        assert "connected again at t = " + ", ".join(f"{a / te:.2f}" for a, _ in grants[1:]) \
            in title
        assert f"finally released at t = {grants[-1][1] / te:.2f}" in title
    else:
        assert "connected again" not in title
    ch = momentary.bridge.analog[0]
    band, = _by_gid(fig, "band")
    assert _yspan(band) == pytest.approx((ch.set_point - ch.band, ch.set_point + ch.band))
    legend = [t.get_text() for t in fig.axes[0].get_legend().get_texts()]
    assert any("load torque 2 mN m" in t for t in legend)
    assert all(ax.get_ylabel() for ax in fig.axes)


def test_fig8_names_a_release_and_a_reconnect(momentary):
    # the demo's default run releases the block just after the pulse and connects it again
    # for a moment (the recovery overshoots the band): here made so in a copy of the small
    # run's records, the title then names both connections and the final release
    res = copy.copy(momentary)
    res.run = copy.copy(momentary.run)
    te = res.te
    (a, b), = _block_spans(res)
    digital = res.run.digital
    k = max(i for i, d in enumerate(digital) if d["tick"] < b - 10)
    off = dict(digital[k], tick=b - 10, select=[0])
    on = dict(digital[k], tick=b - 5)
    res.run.digital = digital[:k + 1] + [off, on] + digital[k + 1:]
    title = figures.momentary_figure(res).get_suptitle()
    assert (f"connected at t = {a / te:.1f}, released at t = {(b - 10) / te:.2f} and "
            f"connected again at t = {(b - 5) / te:.2f}") in title
    assert f"finally released at t = {b / te:.2f}" in title


def test_fig9_marks_onset_band_install_and_the_tunes_fitness(sustained):
    fig = figures.sustained_figure(sustained)
    te = sustained.te
    onset = _by_gid(fig, "onset")
    assert onset and all(line.get_xdata()[0] == pytest.approx(2.0) for line in onset)
    installed = _by_gid(fig, "installed")
    store = next(d["tick"] for d in sustained.run.digital
                 if tuple(d["store"][0]) != scenarios.SLUGGISH)
    assert installed and installed[0].get_xdata()[0] == pytest.approx(store / te)
    assert _by_gid(fig, "band") and _by_gid(fig, "tuning")
    best, = _by_gid(fig, "best-so-far")
    tune = sustained.run.tunes[0]
    fits = sustained.notes["fitness"][0]
    n = len(fits) - 2
    # the tuner's best so far leaves out the experiments whose guard timed out (it was answered
    # the worst fitness for those); they are drawn apart, one cross each
    flags = tune["experiment_timed_out"]
    assert len(flags) == len(fits) and sum(flags) == tune["guard_timeouts"]
    want, low = [], np.inf
    for f, out in zip(fits[:n], flags[:n]):
        low = low if out else min(low, f)
        want.append(low)
    got = list(best.get_ydata())
    assert [None if np.isnan(g) else g for g in got] == [None if w == np.inf else w
                                                         for w in want]
    crosses = _by_gid(fig, "timed-out")
    assert sum(len(c.get_xdata()) for c in crosses) == sum(flags[:n])
    # nothing clipped: every axis label inside the figure
    fig.canvas.draw()
    box = fig.bbox
    for ax in fig.axes:
        for label in (ax.xaxis.label, ax.yaxis.label):
            if label.get_text():
                ext = label.get_window_extent()
                assert box.x0 <= ext.x0 and ext.x1 <= box.x1 and box.y0 <= ext.y0, label
    # no legend covers its panel's traces (it covered the error trace), and each is inside
    # the figure
    for ax in fig.axes:
        legend = ax.get_legend()
        if legend is not None:
            ext, panel = legend.get_window_extent(), ax.get_window_extent()
            assert ext.x0 >= panel.x1 and ext.x1 <= box.x1, (ext, panel)


def test_fig10_has_one_panel_per_code_and_the_tuning_span(sustained):
    fig = figures.gains_figure(sustained)
    for k in range(3):
        line, = _by_gid(fig, f"code-{k}")
        ax = line.axes
        assert _all_integers(ax.get_yticks())
        assert [a for a in ax.patches if a.get_gid() == "tuning"]
        assert ax.get_ylabel() == f"{figures.CODE_NAMES[k]} code"
    assert len({line.axes for k in range(3) for line in _by_gid(fig, f"code-{k}")}) == 3


def test_channels_figure_draws_each_band_and_who_holds_the_block(momentary):
    fig = figures.channels_figure(momentary, "test")
    bands = _by_gid(fig, "band")
    assert len(bands) == 3
    for band, ch in zip(bands, momentary.bridge.analog):
        assert _yspan(band) == pytest.approx((-ch.band, ch.band))
    holder, = _by_gid(fig, "holder-0")
    want = [d["select"][0].bit_length() - 1 for d in momentary.run.digital]
    assert list(holder.get_ydata()) == want + want[-1:]
    assert 0 in want and -1 in want           # the motor held it, and nobody did
    assert _by_gid(fig, "holds-block")
    # the motor's hold (198 of 1080 ticks) is wide enough to see: no label
    assert not _by_gid(fig, "short-hold")
    # a hold shorter than 2 % of the run is labelled with its length (a sliver otherwise):
    # the same run with the gyro given the block for 9 ticks at a time the block is free
    free = momentary.run.digital[-1]                 # the motor's release: nobody holds it
    assert not any(free["select"]) and free["tick"] + 200 < momentary.run.ticks
    grant = dict(free, tick=free["tick"] + 100, select=[0b100])
    back = dict(free, tick=free["tick"] + 109)
    digital = sorted(momentary.run.digital + [grant, back], key=lambda d: d["tick"])
    short = copy.copy(momentary)
    short.run = copy.copy(momentary.run)
    short.run.digital = digital
    fig = figures.channels_figure(short, "test")
    label, = _by_gid(fig, "short-hold")
    assert label.get_text() == f"held {9 / momentary.te:.2g} t.e." == "held 0.1 t.e."


# -- the sweep's plots ------------------------------------------------------------------

def _row(plant, **kw):
    return {"plant": plant, "seeds": 5, "hit_rate": 1.0, "evals_distinct_median": 120.0,
            "evals_actual_median": 150.0, **kw}


def test_sweep_plots_state_seeds_and_keep_rates_on_0_1():
    rows = [_row(p, preset=pr, evals_actual_median=2500.0 if pr == "paper" else 150.0)
            for p in ("gyro", "motor") for pr in ("fast", "paper")]
    fig = study_figure("presets", {"summary": {"presets": rows}, "runs": {"presets": []}})
    assert "5 seeds per configuration" in fig.get_suptitle()
    rate, distinct, experiments = fig.axes
    assert rate.get_ylim()[0] == 0 and 1 <= rate.get_ylim()[1] <= 1.05
    assert experiments.get_yscale() == "log"
    assert max(p.get_height() for p in experiments.patches) == 2500
    assert any(t.get_text() == "2500" for t in experiments.texts)      # written on the bar
    # the legend covers no bar and no value written on one (it covered paper's label)
    fig.canvas.draw()
    legend = distinct.get_legend().get_window_extent()
    for artist in list(distinct.patches) + list(distinct.texts):
        assert not legend.overlaps(artist.get_window_extent()), artist
    memo = [_row("gyro", memo_bits=b, evals_actual_median=100.0 - b) for b in (0, 4, 8)]
    fig = study_figure("memo", {"summary": {"memo": memo}, "runs": {"memo": []}})
    assert fig.axes[0].get_ylim()[0] == 0 and "5 seeds" in fig.get_suptitle()
    assert fig.axes[1].get_ylim() == (0, 1.05)
    part = [_row("gyro", particles=p, convergence_iteration_median=3.0,
                 evals_to_best_median=40.0) for p in (4, 8)]
    fig = study_figure("particles", {"summary": {"particles": part},
                                     "runs": {"particles": []}})
    assert fig.axes[2].get_ylim() == (0, 1.05) and "seeds" in fig.get_suptitle()
    assert seeds_text([{"seeds": 10}, {"seeds": 20}]) == "10-20 seeds per configuration"
    assert seeds_text([], [{"seed": 3}]) == "seed 3"


def test_fig4_shows_the_global_best_codes_replica_fitness(sustained):
    """The right axis: each iteration's global best scored by the chip's step experiment on
    a plant copy under the run's disturbance, computed here from a fresh Evaluator."""
    from tb.bridge.evaluation import Evaluator
    tune = sustained.run.tunes[0]
    ch = tune["channel"]
    scen = [e.scenario for e in sustained.events if e.channel == ch and e.tick <= tune["start"]]
    b = sustained.bridge
    ev = Evaluator(b.names[ch], window_ticks=b.window, scenario=scen[-1],
                   controller=b.controller, parts=b.parts)
    fig = figures.swarm_figure(sustained)
    line, = _by_gid(fig, "replica-gbest")
    want = ev.fitness(np.array([tune["result_codes"]]))[0]
    assert line.get_ydata()[-1] == want
    assert len(line.get_ydata()) == len(_by_gid(fig, "gbest-fitness")[0].get_ydata())
