"""``make coverage``: the coverage report of the core, written by one command.

``python -m tb.app.coverage_report [--out build/coverage]`` (what ``make coverage`` runs)

1. runs the functional coverage campaign (:func:`tb.verif.coverage_campaign.run_campaign`:
   the invariant runs' random stimulus with a :class:`~tb.verif.coverage.CoreCoverage`);
2. runs the Verilator half of the cross-simulation tests (``tests/test_cross_sim.py`` and
   ``tests/test_bridge_cross_sim.py``, ``-k verilator``) under pytest, as the default suite
   does, with ``SWARMPID_VERILATOR_COVERAGE`` set: every Verilator model is a coverage build and
   every run leaves its ``coverage.dat`` (:mod:`tb.verif.simulators`); the tests must pass;
3. merges the data with ``verilator_coverage`` (``merged.dat``, lcov ``coverage.info``,
   annotated sources in ``annotated/``) and sums the core's modules
   (:func:`tb.verif.verilator_coverage.summarise`);
4. writes ``report.md`` in the output folder (bins table, unhit bins, line and toggle
   coverage per submodule, every uncovered line, the signals that never toggled, tool versions,
   times) and prints a summary.

Exit status 0 when the report is written (whatever the figures), 1 if the cross-simulation
tests failed, 2 on a usage error.
"""

import argparse
import os
import platform
import shutil
import subprocess
import sys
import time
from pathlib import Path

from tb.verif import verilator_coverage as vcov
from tb.verif.coverage import BINS
from tb.verif.coverage_campaign import run_campaign
from tb.verif.simulators import COVERAGE_ENV, REPO, simulator_missing, simulator_version

__all__ = ["CROSS_SIM_TESTS", "main", "run_verilator_tests", "verilator_summary",
           "render_report"]

#: The cross-simulation tests whose Verilator runs are measured.
CROSS_SIM_TESTS = ("tests/test_cross_sim.py", "tests/test_bridge_cross_sim.py")
#: Uncovered toggled signals listed per submodule in the report (the rest are counted).
MAX_SIGNALS = 12


def run_verilator_tests(dat_dir, jobs=0, tests=CROSS_SIM_TESTS, select="verilator"):
    """Run ``tests`` (``-k select``) under pytest with coverage collected into ``dat_dir``.

    Returns
    -------
    (int, float)
        pytest's exit status and the wall time.
    """
    env = dict(os.environ, **{COVERAGE_ENV: str(Path(dat_dir).resolve())})
    cmd = [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", *tests,
           "-k", select]
    # "-n 0" rather than leaving xdist out: the project's addopts pass "--dist", which only
    # xdist knows
    cmd += ["-n", str(jobs)]
    t0 = time.perf_counter()
    status = subprocess.run(cmd, cwd=REPO, env=env).returncode
    return status, time.perf_counter() - t0


def verilator_summary(dat_dir, out_dir):
    """Merge the ``.dat`` files of ``dat_dir`` with ``verilator_coverage`` and sum the core.

    Writes ``merged.dat``, ``coverage.info`` and ``annotated/`` into ``out_dir``.

    Returns
    -------
    tb.verif.verilator_coverage.Summary
    """
    dats = sorted(Path(dat_dir).glob("*.dat"))
    if not dats:
        raise FileNotFoundError(f"no coverage data in {dat_dir}")
    merged = vcov.merge(dats, Path(out_dir) / "merged.dat")
    vcov.write_info(merged, Path(out_dir) / "coverage.info")
    shutil.rmtree(Path(out_dir) / "annotated", ignore_errors=True)
    vcov.annotate(merged, Path(out_dir) / "annotated")
    return vcov.summarise(vcov.read_dat(merged))


def _tool_versions():
    import amaranth
    import cocotb
    out = {"python": platform.python_version(), "amaranth": amaranth.__version__,
           "cocotb": cocotb.__version__}
    if simulator_missing("verilator") is None:
        out["verilator (simulation)"] = simulator_version("verilator")
    tool = vcov.coverage_tool()
    if tool:
        text = subprocess.run([tool, "--version"], capture_output=True, text=True).stdout
        out["verilator_coverage"] = text.strip() or "?"
    return out


def _functional_md(campaign):
    rep = campaign.coverage.report()
    lines = ["## Functional coverage bins", "",
             f"**{rep.hit}/{rep.total} bins hit ({rep.percent:.1f} %)** in "
             f"{len(campaign.runs)} runs, {campaign.cycles} cycles, {campaign.seconds:.0f} s "
             f"(`tb/verif/coverage_campaign.py`: "
             + ", ".join(f"{n} {e}" for e, n in _engines(campaign).items()) + ").", ""]
    lines.append("Unhit: " + (", ".join(f"`{k}`" for k in rep.unhit) if rep.unhit
                              else "none."))
    lines += ["", "| bin | what | hits |", "|---|---|---:|"]
    for b in BINS:
        n = rep.counts[b.key]
        lines.append(f"| `{b.key}` | {b.description} | {n if n else '**0**'} |")
    return lines


def _engines(campaign):
    out = {}
    for r in campaign.runs:
        out[r.engine] = out.get(r.engine, 0) + 1
    return out


def _verilator_md(s, test_seconds):
    lines = ["## Verilator line and toggle coverage of the core", "",
             f"Under the Verilator cross-simulation tests ({', '.join(CROSS_SIM_TESTS)}, "
             f"`-k verilator`, " + (f"{test_seconds:.0f} s with the coverage builds"
                                    if test_seconds is not None else "data of an earlier run")
             + "): "
             f"{s.configurations} core configurations (distinct Verilog), every module of "
             f"each. Line = Verilator's block and branch points, toggle = each bit 0->1 and "
             f"1->0. {s.excluded} points of the generator's comb triggers (never taken on "
             f"two-state Verilator) are not counted (`tb/verif/verilator_coverage.py`).", "",
             f"**line {s.line}, toggle {s.toggle}**", "",
             "| submodule | line | toggle |", "|---|---:|---:|"]
    for g, t in s.groups.items():
        lines.append(f"| {g} | {t['line']} | {t['toggle']} |")
    lines += [f"| **core** | **{s.line}** | **{s.toggle}** |", "",
              "Per configuration (the cross-simulation bundle's cores have the external tuner "
              "port, the bridge's the PSO tuner):", "",
              "| configuration | line | toggle |", "|---|---:|---:|"]
    for label, t in s.designs.items():
        lines.append(f"| {label} | {t['line']} | {t['toggle']} |")
    lines += ["", f"### Uncovered line and branch points ({s.line.total - s.line.hit})", "",
              "Grouped by submodule, point and Verilog text; `points`: how many, `configs`: in "
              "how many configurations; `where`: the first, in the collected sources "
              "(`build/coverage/dat/`; annotated copies in `build/coverage/annotated/`).", "",
              "| submodule | point | Verilog | points | configs | where |",
              "|---|---|---|---:|---:|---|"]
    for u in s.uncovered:
        src = u.source.replace("|", "\\|")
        lines.append(f"| {u.group} | {u.kind} {u.comment} | `{src}` | {u.points} | "
                     f"{u.configurations} | {u.where} |")
    lines += ["", "### Signals with a bit that never toggled both ways", ""]
    for g, names in s.untoggled.items():
        shown = ", ".join(f"`{n}`" for n in names[:MAX_SIGNALS])
        more = f" and {len(names) - MAX_SIGNALS} more" if len(names) > MAX_SIGNALS else ""
        lines.append(f"- {g} ({len(names)}): {shown}{more}")
    return lines


def render_report(campaign, summary, test_seconds, versions, wall):
    """The Markdown report (``campaign`` or ``summary`` may be ``None``: skipped)."""
    lines = ["# Coverage report of the core", "",
             f"Written by `make coverage` (`python -m tb.app.coverage_report`) in {wall:.0f} s.",
             ""]
    if campaign is not None:
        lines += _functional_md(campaign) + [""]
    if summary is not None:
        lines += _verilator_md(summary, test_seconds) + [""]
    lines += ["## Tools", ""] + [f"- {k}: {v}" for k, v in versions.items()]
    return "\n".join(lines) + "\n"


def main(argv=None):
    """``python -m tb.app.coverage_report`` (module docstring)."""
    ap = argparse.ArgumentParser(prog="python -m tb.app.coverage_report",
                                 description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(REPO / "build" / "coverage"),
                    help="output folder (default build/coverage)")
    ap.add_argument("--jobs", type=int, default=0,
                    help="pytest-xdist workers for the cross-simulation tests (0: none)")
    ap.add_argument("--no-functional", action="store_true", help="skip the bins campaign")
    ap.add_argument("--no-verilator", action="store_true",
                    help="skip the Verilator coverage (no simulator runs)")
    ap.add_argument("--reuse-data", action="store_true",
                    help="summarise the coverage data already in OUT/dat instead of running "
                         "the cross-simulation tests")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    campaign = summary = None
    test_seconds, status = None, 0
    if not args.no_functional:
        campaign = run_campaign()
        print(campaign.coverage.report())
    if not args.no_verilator:
        dat_dir = out / "dat"
        if not args.reuse_data:
            shutil.rmtree(dat_dir, ignore_errors=True)
            status, test_seconds = run_verilator_tests(dat_dir, args.jobs)
            if status and not any(dat_dir.glob("*.dat")):
                print(f"the cross-simulation tests failed before writing coverage data "
                      f"(pytest exit status {status})", file=sys.stderr)
                return 1
        summary = verilator_summary(dat_dir, out)
        print(f"Verilator coverage of the core: line {summary.line}, toggle {summary.toggle}")
    report = render_report(campaign, summary, test_seconds, _tool_versions(),
                           time.perf_counter() - t0)
    (out / "report.md").write_text(report)
    print(f"report: {out / 'report.md'} ({time.perf_counter() - t0:.0f} s)")
    if status:
        print(f"the cross-simulation tests failed (pytest exit status {status})",
              file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
