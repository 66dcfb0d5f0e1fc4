"""The sweep's files: ``sweep_<study>.csv``, ``sweep_<study>_runs.csv`` and ``sweep_<study>.png``
(and, for the family study, ``sweep_family_kinds.csv``)."""

import csv
import io
import math
import os

import numpy as np

from tb.io.atomic import atomic_path, atomic_write

__all__ = ["csv_text", "csv_texts", "write_outputs", "write_csvs_and_figures", "study_figure",
           "seeds_text"]


def _csv_text(rows):
    if not rows:
        return ""
    fields = list(rows[0])
    for r in rows[1:]:
        for k in r:
            if k not in fields:
                fields.append(k)
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=fields, lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({k: _fmt_csv(r.get(k)) for k in fields})
    return buf.getvalue()


#: The CSV text of a list of row dicts (the union of their keys as columns, in order).
csv_text = _csv_text


def _fmt_csv(v):
    if v is None:
        return ""
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(round(v, 10))
    return v


def csv_texts(result):
    """``{file name: CSV text}`` of a :func:`tb.studies.sweep.run_sweep` result
    (deterministic)."""
    out = {}
    for study in result["summary"]:
        out[f"sweep_{study}.csv"] = _csv_text(result["summary"][study])
        out[f"sweep_{study}_runs.csv"] = _csv_text(result["runs"][study])
    if "family_kinds" in result:
        out["sweep_family_kinds.csv"] = _csv_text(result["family_kinds"])
    return out


def write_csvs_and_figures(out_dir, texts, draw=None):
    """Write ``texts`` (``{file name: CSV text}``) and, with ``draw``, the figures it yields
    (``draw(plt)`` -> ``(file name, Figure)`` pairs, PNG at 110 dpi) into ``out_dir``, each
    atomically; return the paths."""
    os.makedirs(out_dir, exist_ok=True)
    paths = []
    for name, text in texts.items():
        path = os.path.join(out_dir, name)
        with atomic_write(path) as f:
            f.write(text)
        paths.append(path)
    if draw is not None:
        # matplotlib takes ~1 s to import and only the plots need it
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
        for name, fig in draw(plt):
            path = os.path.join(out_dir, name)
            with atomic_path(path) as tmp:
                fig.savefig(tmp, format="png", dpi=110)
            plt.close(fig)
            paths.append(path)
    return paths


def write_outputs(result, out_dir, *, plots=True):
    """Write the CSV files (and PNG plots) of a :func:`tb.studies.sweep.run_sweep` result into
    ``out_dir`` atomically; returns the paths."""
    def draw(plt):
        for study in result["summary"]:
            fig = _plot(plt, study, result)
            if fig is not None:
                yield f"sweep_{study}.png", fig
    return write_csvs_and_figures(out_dir, csv_texts(result), draw if plots else None)


# --------------------------------------------------------------------------- plots
def _per_plant_lines(plt, rows, plants, x_key, xlabel, panels, extra=0):
    """One panel per ``(y_key, ylabel)`` of ``panels``, a line per plant over ``x_key``, and
    ``extra`` empty panels after them; returns ``(fig, axes)``."""
    n = len(panels) + extra
    fig, axes = plt.subplots(1, n, figsize=(4.7 * n, 4), squeeze=False)
    axes = axes[0]
    for plant in plants:
        rs = sorted([r for r in rows if r["plant"] == plant], key=lambda r: r[x_key])
        x = [r[x_key] for r in rs]
        for ax, (key, _) in zip(axes, panels):
            ax.plot(x, [r[key] for r in rs], "o-", label=plant)
    for ax, (key, label) in zip(axes, panels):
        ax.set_xlabel(xlabel)
        ax.set_ylabel(label)
        if key == "hit_rate":
            _rate_axis(ax)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    return fig, axes


def _rate_axis(ax):
    """A rate's axis: 0 to 1 whatever the data (a constant 1.0 is not a range of its own)."""
    ax.set_ylim(0, 1.05)
    ax.set_yticks(np.linspace(0, 1, 6))


def seeds_text(rows, runs=None):
    """How many seeds (tuner runs) each point of a plot stands for: ``"20 seeds per
    configuration"``, ``"10-20 seeds ..."``, or for one run ``"seed 1"``."""
    counts = sorted({int(r["seeds"]) for r in rows if r.get("seeds")})
    if counts:
        n = f"{counts[0]}" if len(counts) == 1 else f"{counts[0]}-{counts[-1]}"
        return f"{n} seed{'s' if counts[-1] != 1 else ''} per configuration"
    seeds = sorted({r["seed"] for r in (runs or rows) if "seed" in r})
    return f"seed {', '.join(str(x) for x in seeds)}" if seeds else "seeds: unknown"


def _plot_convergence(plt, rows, plants, result):
    runs = result["runs"]["convergence"]
    fig, axes = plt.subplots(len(plants), 3, figsize=(12, 3 * len(plants)), squeeze=False)
    for i, plant in enumerate(plants):
        rs = [r for r in runs if r["plant"] == plant]
        for j, k in enumerate(("kp", "ki", "kd")):
            ax = axes[i][j]
            ax.scatter([r["iteration"] for r in rs], [r[k] for r in rs], s=6, alpha=0.4,
                       label="particles")
            its = sorted({r["iteration"] for r in rs})
            gb = {r["iteration"]: r[f"gbest_{k}"] for r in rs}
            ax.plot(its, [gb[t] for t in its], "r-", lw=1.5, label="global best")
            ax.set_title(f"{plant}: {k} code")
            ax.set_xlabel("iteration (time equivalents)")
            _integer_axes(ax)
            if i == 0 and j == 0:
                ax.legend(fontsize=7)
    fig.suptitle("Swarm convergence (paper Fig. 4): candidate codes per iteration, "
                 f"one tuner run per plant ({seeds_text([], runs)})")
    return fig


def _integer_axes(ax):
    from matplotlib.ticker import MaxNLocator
    ax.xaxis.set_major_locator(MaxNLocator(integer=True, min_n_ticks=1))
    ax.yaxis.set_major_locator(MaxNLocator(integer=True, min_n_ticks=1))


def _plot_particles(plt, rows, plants, result):
    fig, _ = _per_plant_lines(plt, rows, plants, "particles", "particles", [
        ("convergence_iteration_median", "iterations to final best (median)"),
        ("evals_to_best_median", "evaluations to final best (median)"),
        ("hit_rate", "exact-optimum hit rate")])
    fig.suptitle(f"Convergence time vs number of particles (paper Fig. 5; {seeds_text(rows)})")
    return fig


def _plot_iterations(plt, rows, plants, result):
    fig, _ = _per_plant_lines(plt, rows, plants, "iterations", "iterations", [
        ("hit_rate", "exact-optimum hit rate"),
        ("quality_p95", "F/F_opt, 95th percentile"),
        ("evals_distinct_median", "distinct evaluations (median)")])
    fig.suptitle(f"Hit rate, quality and tuning cost vs PSO iterations ({seeds_text(rows)})")
    return fig


def _plot_bits(plt, rows, plants, result):
    has_lut = any(r.get("lut4") for r in rows)
    fig, axes = plt.subplots(1, 4 if has_lut else 3, figsize=(18 if has_lut else 14, 4))
    for plant in plants:
        rs = sorted([r for r in rows if r["plant"] == plant and
                     r["optimum_fitness"] is not None], key=lambda r: r["bits"])
        if not rs:
            continue
        x = [r["bits"] for r in rs]
        f4 = next((r["optimum_fitness"] for r in rs if r["bits"] == 4), None) or 1
        axes[0].plot(x, [r["optimum_fitness"] / f4 for r in rs], "o-", label=f"{plant} optimum")
        axes[0].plot(x, [r["fitness_median"] / f4 for r in rs], "x--",
                     label=f"{plant} tuner (median)")
        iae4 = next((r["ties_iae_min"] for r in rs if r["bits"] == 4), None) or 1
        axes[1].plot(x, [r["ties_iae_min"] / iae4 for r in rs], "o-", label=plant)
        axes[2].plot(x, [r["evals_distinct_median"] for r in rs], "o-", label=plant)
    axes[0].set_ylabel("best fitness / optimum at 4 bits")
    axes[1].set_ylabel("lowest IAE among the optimal codes / at 4 bits")
    axes[2].set_ylabel("tuner: distinct evaluations (median)")
    if has_lut:
        lut = {}
        for r in rows:
            if r.get("lut4"):
                lut[r["bits"]] = (r["lut4"], r["ff"])
        bs = sorted(lut)
        axes[3].plot(bs, [lut[b][0] for b in bs], "o-", label="LUT4")
        axes[3].plot(bs, [lut[b][1] for b in bs], "s--", label="flip-flops")
        axes[3].set_ylabel("iCE40 cells of the digital core")
    for ax in axes:
        ax.set_xlabel("gain bits B")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.suptitle("Best fitness, tuning cost" + (" and LUT count" if has_lut else "")
                 + f" vs gain bits (tuner: {seeds_text(rows)})")
    return fig


def _plot_memo(plt, rows, plants, result):
    panels = [("evals_actual_median", "plant experiments per tune (median)"),
              ("hit_rate", "exact-optimum hit rate")]
    ram = {r["memo_bits"]: r["ram40"] for r in rows if r.get("ram40") is not None}
    fig, axes = _per_plant_lines(plt, rows, plants, "memo_bits",
                                 "memo index bits (0 = no memo; 2**k entries)", panels,
                                 extra=1 if ram else 0)
    for plant in plants:
        last = max((r for r in rows if r["plant"] == plant), key=lambda r: r["memo_bits"])
        axes[0].axhline(last["evals_distinct_median"], color="gray", lw=0.8, ls=":")
    axes[0].set_ylim(bottom=0)          # from zero: the saving is a share of the whole
    if ram:
        ks = sorted(ram)
        axes[2].plot(ks, [ram[k] for k in ks], "o-", label="RAM40 (4 kbit)")
        axes[2].set_ylabel("iCE40 RAM blocks of the digital core")
        axes[2].set_ylim(bottom=0)
        axes[2].set_xlabel("memo index bits")
        axes[2].grid(alpha=0.3)
        axes[2].legend(fontsize=8)
    fig.suptitle(f"Tuning cost vs fitness-memo size (dotted: distinct codes; "
                 f"{seeds_text(rows)})")
    return fig


def _plot_presets(plt, rows, plants, result):
    """Hit rate (0-1), distinct codes measured and plant experiments per tune (log axis: the
    ``paper`` preset's 2500 beside the others' tens), a bar per preset, values written on
    the bars."""
    presets = list(dict.fromkeys(r["preset"] for r in rows))
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.3))
    width = 0.8 / len(presets)
    keys = ("hit_rate", "evals_distinct_median", "evals_actual_median")
    for k, name in enumerate(presets):
        rs = {r["plant"]: r for r in rows if r["preset"] == name}
        x = np.arange(len(plants)) + k * width
        for ax, key in zip(axes, keys):
            vals = [rs[p][key] if p in rs else np.nan for p in plants]
            bars = ax.bar(x, vals, width, label=name, color=f"C{k}")
            if key != "hit_rate":
                ax.bar_label(bars, labels=[f"{v:.0f}" if v == v else "" for v in vals],
                             fontsize=7, padding=1)
    labels = ("exact-optimum hit rate", "distinct codes measured (median)",
              "plant experiments per tune (median, log)")
    for ax, lab in zip(axes, labels):
        ax.set_xticks(np.arange(len(plants)) + 0.4 - width / 2)
        ax.set_xticklabels(plants)
        ax.set_ylabel(lab)
        ax.grid(alpha=0.3, axis="y")
    # headroom above the tallest bar and its label, where the legend covers nothing
    tallest = max((b.get_height() for b in axes[1].patches if b.get_height() == b.get_height()),
                  default=1.0)
    axes[1].set_ylim(0, tallest * 1.45)
    axes[1].legend(fontsize=8, loc="upper left", ncol=2)
    _rate_axis(axes[0])
    axes[2].set_yscale("log")
    axes[2].set_ylim(10, axes[2].get_ylim()[1] * 2)     # room for the bars' labels
    fig.suptitle(f"Tuner presets: hit rate and tuning cost ({seeds_text(rows)})")
    return fig


def _plot_family(plt, rows, plants, result):
    """Hit rate per plant, bars grouped by kind (a bar per preset; n/r = not realisable),
    and the spread of F/F_opt over the seeds (min..max line, median dot)."""
    presets = list(dict.fromkeys(r["preset"] for r in rows))
    names = list(dict.fromkeys(r["plant"] for r in rows))
    kind_of = {r["plant"]: r["kind"] for r in rows}
    half_of = {r["plant"]: r["half"] for r in rows}
    x, pos, kinds = {}, 0.0, []
    for name in names:                       # a gap between kinds
        if kinds and kinds[-1][0] != kind_of[name]:
            pos += 0.8
        if not kinds or kinds[-1][0] != kind_of[name]:
            kinds.append([kind_of[name], pos, pos])
        x[name] = pos
        kinds[-1][2] = pos
        pos += 1.0
    runs = result["runs"]["family"]
    fig, axes = plt.subplots(2, 1, figsize=(max(8.0, 0.38 * pos + 2), 7.5), sharex=True)
    width = 0.8 / len(presets)
    both = len(set(half_of.values())) > 1
    for k, name in enumerate(presets):
        rs = {r["plant"]: r for r in rows if r["preset"] == name}
        xs = [x[p] - 0.4 + (k + 0.5) * width for p in names]
        color = f"C{k}"
        axes[0].bar(xs, [0.0 if rs[p]["status"] != "ok" else rs[p]["hit_rate"] for p in names],
                    width, color=color, label=name)
        if both:
            for xi, p in zip(xs, names):
                if half_of[p] == "fit" and rs[p]["status"] == "ok":
                    axes[0].bar(xi, rs[p]["hit_rate"], width, color="none", hatch="//",
                                edgecolor="white", lw=0)
        for xi, p in zip(xs, names):
            if rs[p]["status"] != "ok":
                axes[0].text(xi, 0.02, "n/r", rotation=90, ha="center", va="bottom",
                             fontsize=7)
                continue
            q = [r["quality"] for r in runs if r["plant"] == p and r["preset"] == name]
            axes[1].plot([xi, xi], [min(q), max(q)], "-", color=color, lw=1.2)
            axes[1].plot(xi, np.median(q), "o", color=color, ms=3.5)
    axes[0].set_ylabel("exact-optimum hit rate")
    _rate_axis(axes[0])
    axes[1].set_ylabel("F / F_opt (seeds: min..max, median)")
    axes[1].axhline(1.0, color="gray", lw=0.8, ls=":")
    for ax in axes:
        ax.grid(alpha=0.3, axis="y")
        for _, lo, hi in kinds[1:]:
            ax.axvline(lo - 0.9, color="gray", lw=0.6)
    axes[0].legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.005, 1.0))
    axes[1].set_xticks([x[p] for p in names])
    axes[1].set_xticklabels([p + (" (fit)" if both and half_of[p] == "fit" else "")
                             for p in names], rotation=90, fontsize=7)
    for kind, lo, hi in kinds:
        axes[0].text((lo + hi) / 2, 1.06, kind, ha="center", va="bottom", fontsize=8,
                     transform=axes[0].get_xaxis_transform())
    fc = result.get("family_config", {})
    halves = "both halves, hatched = fit" if both else f"{fc.get('half')} half"
    fig.suptitle(f"Plant family (seed {fc.get('seed')}, size {fc.get('size')}, {halves}): "
                 f"tuner vs the exhaustive optimum ({seeds_text(rows)})", y=0.995)
    return fig


_PLOTS = {"family": _plot_family, "convergence": _plot_convergence, "particles": _plot_particles,
          "iterations": _plot_iterations, "bits": _plot_bits, "memo": _plot_memo,
          "presets": _plot_presets}


def study_figure(study, result):
    """The matplotlib ``Figure`` of ``study`` in a :func:`tb.studies.sweep.run_sweep` result
    (Agg backend), or None (no rows, or a study without a plot)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return _plot(plt, study, result)


def _plot(plt, study, result):
    """The study's figure, or None (no rows, or a study without a plot)."""
    rows = result["summary"][study]
    if not rows or study not in _PLOTS:
        return None
    plants = list(dict.fromkeys(r["plant"] for r in rows))
    fig = _PLOTS[study](plt, rows, plants, result)
    fig.tight_layout()
    return fig
