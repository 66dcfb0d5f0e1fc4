"""The architecture study's files (``sweep_architecture.csv``, ``sweep_architecture_runs.csv``,
``sweep_architecture.png``) and its text table."""

from tb.studies.sweep_outputs import csv_text, write_csvs_and_figures

__all__ = ["architecture_csv_texts", "architecture_figure", "architecture_text",
           "recommendation_lines", "write_architecture_outputs"]


def architecture_csv_texts(result):
    """``{file name: CSV text}`` of a :func:`tb.studies.architecture.run_architecture`
    result."""
    return {"sweep_architecture.csv": csv_text(result["summary"]),
            "sweep_architecture_runs.csv": csv_text(result["rows"])}


def _label(s):
    return f"N{s['channels']} M{s['pid_blocks']} T{s['tuners']}"


def _header(result):
    chip, sc = result["chip"], result["scaled"]
    return (f"architecture study: preset {chip['preset']}, a tune L = {chip['latency']} cycles "
            f"= {chip['latency'] / chip['te']:.1f} t.e., t_o = {chip['t_o'] / chip['te']:.0f} "
            f"t.e. (1 t.e. = {chip['te']} ticks, 1 tick a cycle); run at 1/{sc['scale']} of "
            f"these times on the core's model with abstract channels")


def architecture_text(result):
    """The summary as a table: per configuration and scenario the waits against the bound D,
    the time out of band, the tuners' use and the resources."""
    lines = [_header(result),
             "waits in t.e.: median / p95 / max over the runs; D = the derived bound; out of "
             "band: mean / worst channel's share of the run (random scenario) and the mean "
             "time a disturbance keeps its channel out of band (t.e.)",
             f"{'N':>3} {'M':>2} {'T':>2} {'scenario':<13} {'runs':>4} {'wait med':>8} "
             f"{'p95':>7} {'max':>8} {'D':>8} {'max/D':>6} {'oob mean':>8} {'oob max':>7} "
             f"{'oob/dist':>8} {'tuners':>6} {'LUT4':>6} {'RAM40':>5}"]
    for s in sorted(result["summary"], key=lambda s: (s["channels"], s["pid_blocks"],
                                                      s["tuners"], s["scenario"])):
        lut = s.get("lut4")
        lines.append(
            f"{s['channels']:>3} {s['pid_blocks']:>2} {s['tuners']:>2} {s['scenario']:<13} "
            f"{s['runs']:>4} {s['wait_median_te']:>8.2f} {s['wait_p95_te']:>7.2f} "
            f"{s['wait_max_te']:>8.2f} {s['bound_te']:>8.2f} {s['wait_max_over_bound']:>6.3f} "
            + (f"{s['oob_fraction_mean']:>8.3f} {s['oob_fraction_max']:>7.3f} "
               if s["scenario"] == "random" else f"{'-':>8} {'-':>7} ")
            + (f"{s['oob_per_disturbance_te']:>8.2f} " if s["oob_per_disturbance_te"]
               is not None else f"{'-':>8} ")
            + f"{s['tuner_utilisation']:>6.2f} {lut if lut is not None else '-':>6} "
            f"{s.get('ram40', '-'):>5}")
    lines += recommendation_lines(result)
    over = [s for s in result["summary"] if s["wait_max_over_bound"] > 1]
    lines.append("every measured wait within its bound D" if not over else
                 f"WAITS ABOVE THE BOUND in {len(over)} configurations: "
                 + ", ".join(_label(s) + " " + s["scenario"] for s in over))
    errors = sorted({s["synth_error"] for s in result["summary"] if "synth_error" in s})
    if errors:
        lines.append("no resources: " + "; ".join(errors))
    return "\n".join(lines)


def recommendation_lines(result):
    """Per N, the cheapest configuration (fewest LUT4, else fewest blocks + tuners) whose
    random-scenario p95 wait is at most one ``t_o``, and the cheapest whose worst case
    (simultaneous disturbances) keeps every wait within 10 ``t_o``."""
    t_o = result["chip"]["t_o"] / result["chip"]["te"]
    rows = [s for s in result["summary"]]
    by = {(s["channels"], s["pid_blocks"], s["tuners"], s["scenario"]): s for s in rows}

    def cost(n, m, t):
        lut = by.get((n, m, t, "random"), {}).get("lut4")
        return (lut if lut is not None else float("inf"), m + t, m, t)

    out = []
    for n in sorted({s["channels"] for s in rows}):
        confs = sorted({(m, t) for (nn, m, t, _) in by if nn == n}, key=lambda c: cost(n, *c))
        parts = []
        for scen, key, limit, what in (("random", "wait_p95_te", t_o, f"p95 wait <= t_o "
                                        f"({t_o:g} t.e.) under random disturbances"),
                                       ("simultaneous", "wait_max_te", 10 * t_o,
                                        f"every wait <= 10 t_o when all are disturbed at once")):
            ok = [c for c in confs if (n, *c, scen) in by and by[(n, *c, scen)][key] <= limit]
            if not any((n, *c, scen) in by for c in confs):
                continue
            if ok:
                m, t = ok[0]
                lut = by[(n, m, t, scen)].get("lut4")
                parts.append(f"{what}: M={m}, T={t}" + (f" ({lut} LUT4)" if lut else ""))
            else:
                parts.append(f"{what}: no configuration run meets it")
        if parts:
            out.append(f"N={n}: " + "; ".join(parts))
    return out


def architecture_figure(plt, result):
    """Four panels over the configurations: the worst wait against D (stubborn and
    simultaneous), the random scenario's p95 and max waits, its out-of-band share, LUT4."""
    summary = result["summary"]
    confs = sorted({(s["channels"], s["pid_blocks"], s["tuners"]) for s in summary})
    x = list(range(len(confs)))
    labels = [f"N{n} M{m} T{t}" for n, m, t in confs]
    by = {(s["channels"], s["pid_blocks"], s["tuners"], s["scenario"]): s for s in summary}
    fig, axes = plt.subplots(2, 2, figsize=(13, 8.5), squeeze=False)
    (a, b), (c, d) = axes

    def series(scenario, key):
        return [by[(n, m, t, scenario)][key] if (n, m, t, scenario) in by else float("nan")
                for n, m, t in confs]

    bound = [next((s["bound_te"] for s in summary if (s["channels"], s["pid_blocks"],
                                                     s["tuners"]) == conf), float("nan"))
             for conf in confs]
    a.plot(x, bound, "k_", markersize=18, mew=2, label="derived bound D")
    for scenario, marker in (("stubborn", "v"), ("simultaneous", "o"), ("staggered", "s")):
        if any((n, m, t, scenario) in by for n, m, t in confs):
            a.plot(x, series(scenario, "wait_max_te"), marker, label=f"max wait, {scenario}")
    a.set_yscale("log")
    a.set_ylabel("wait for a PID block (t.e.)")
    a.set_title("longest wait against the bound")
    runs = {s["runs"] for s in summary if s["scenario"] == "random"}
    if any((n, m, t, "random") in by for n, m, t in confs):
        b.plot(x, series("random", "wait_p95_te"), "o", label="p95")
        b.plot(x, series("random", "wait_max_te"), "^", label="max")
        b.plot(x, series("random", "wait_median_te"), ".", label="median")
        b.set_yscale("symlog", linthresh=0.1)
        c.bar(x, series("random", "oob_fraction_mean"), color="C0", label="mean channel")
        c.plot(x, series("random", "oob_fraction_max"), "r_", markersize=14, mew=2,
               label="worst channel")
        c.set_ylim(0, 1)
    seeds = f"{max(runs)} seeds" if runs else "no runs"
    b.set_ylabel("wait (t.e.)")
    b.set_title(f"random disturbances: waits ({seeds})")
    c.set_ylabel("share of the run out of band")
    c.set_title(f"random disturbances: time out of band ({seeds})")
    first = {(s["channels"], s["pid_blocks"], s["tuners"]): s for s in summary}
    luts = [first[conf].get("lut4") for conf in confs]
    built = [first[conf].get("lut4_built") for conf in confs]
    if any(v is not None for v in luts):
        d.bar(x, [v or 0 for v in luts], color="C2", label="core + T tuner units (sum)")
        d.plot([i for i, v in zip(x, built) if v], [v for v in built if v], "k_",
               markersize=14, mew=2, label="built core, T = 1")
        d.axhline(5280, color="gray", ls=":", label="iCE40 UP5K (5280)")
        d.axhline(7680, color="gray", ls="--", label="iCE40 HX8K (7680)")
    else:
        d.text(0.5, 0.5, "no synthesis (--no-synth or no Yosys)", ha="center",
               transform=d.transAxes)
    d.set_ylabel("LUT4")
    d.set_title("iCE40 logic (Yosys synth_ice40)")
    for ax in (a, b, c, d):
        ax.set_xticks(x)
        ax.set_xticklabels(labels, rotation=60, ha="right", fontsize=8)
        ax.grid(alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=8)
    fig.suptitle(_header(result), fontsize=9)
    fig.tight_layout()
    return fig


def write_architecture_outputs(result, out_dir, *, plots=True):
    """Write the CSVs (and the figure) atomically into ``out_dir``; return the paths."""
    def draw(plt):
        yield "sweep_architecture.png", architecture_figure(plt, result)
    return write_csvs_and_figures(out_dir, architecture_csv_texts(result),
                                  draw if plots else None)
