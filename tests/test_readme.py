"""The README's cheap figures against what the code says: the version, the default windows, the
``tf:`` examples, the "Command line" block (parsed, not run), the repository paths it names and
resource counts ``swarmpid verilog --report`` prints (the slower ones under ``-m slow``).
"""

import inspect
import re
import shlex
from pathlib import Path

import pytest

from tb.app.cli import build_parser, main

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text()
#: the README without its fenced code blocks (their backquotes pair differently)
PROSE = re.sub(r"```.*?```", "", README, flags=re.S)
REPO_DIRS = ("tb", "hdl", "docs", "benchmarks", "examples")


def command_block():
    """The command lines of the README's "Command line" block, as argument lists after
    ``swarmpid`` (comments dropped)."""
    section = README.split("## Command line", 1)[1]
    block = re.search(r"```sh\n(.*?)```", section, re.S).group(1)
    lines = [line for line in block.splitlines() if line.strip()]
    assert all(line.startswith(".venv/bin/swarmpid") for line in lines), lines
    return [shlex.split(line, comments=True)[1:] for line in lines]


def repo_paths(text):
    """Every backquoted path under one of :data:`REPO_DIRS` (its first word)."""
    return sorted({m.split()[0] for m in re.findall(r"`([^`]+)`", text)
                   if m.split() and m.split()[0].split("/")[0] in REPO_DIRS
                   and "/" in m.split()[0]})


def test_readme_states_the_version_the_command_prints(capsys):
    with pytest.raises(SystemExit):
        main(["--version"])
    printed = capsys.readouterr().out.strip()
    assert f".venv/bin/swarmpid --version                        # {printed}\n" in README


def test_readme_states_the_default_windows():
    from tb.app import scenarios
    from tb.bridge.mixed_signal import MixedSignalBridge
    m = re.search(r"the bridge's and the demo's (\d+)-tick fitness window; `swarmpid verilog "
                  r"--window`\s+defaults to (\d+) ticks", README)
    assert m, "the README says which window is which"
    bridge, verilog = int(m.group(1)), int(m.group(2))
    assert inspect.signature(MixedSignalBridge).parameters["window"].default == bridge
    assert scenarios.DEFAULTS["window"] == bridge
    assert build_parser().parse_args(["verilog"]).window == verilog
    # a time equivalent is particles x window ticks: "2500 in the demo's 10 x 10 swarm"
    m = re.search(r"\((\d+) in the demo's (\d+) x (\d+) swarm\)", README)
    pso = scenarios.DEFAULTS["pso"]
    assert (int(m.group(2)), int(m.group(3))) == (pso["particles"], pso["iterations"])
    assert int(m.group(1)) == pso["particles"] * bridge


def test_readme_tf_examples_parse():
    from tb.app.commands.options import plant_list
    from tb.studies.plants import parse_plant
    examples = sorted({m for m in re.findall(r"`(tf:[^`]+)`", PROSE) if "NUM" not in m})
    assert examples == ["tf:0.01;0.005,0.06,0.1001", "tf:1;1,3,3,1", "tf:2;10,1;delay=0.5"]
    for spec in examples:
        parse_plant(spec)
    assert plant_list("motor,tf:1;1,3,3,1,gyro") == ("motor", "tf:1;1,3,3,1", "gyro")
    assert "`'motor,tf:1;1,3,3,1,gyro'` is three plants" in " ".join(PROSE.split())


@pytest.mark.parametrize("argv", command_block(), ids=" ".join)
def test_readme_command_lines_parse(argv, capsys):
    parser = build_parser()
    if "--help" in argv or "--version" in argv:
        with pytest.raises(SystemExit) as info:
            parser.parse_args(argv)
        assert info.value.code == 0
        return
    args = parser.parse_args(argv)
    assert args.command == argv[0]
    for word in argv:           # a repository file it names exists
        if word.split("/")[0] in REPO_DIRS and "/" in word:
            assert (ROOT / word).exists(), word
    if isinstance(getattr(args, "plant", None), str):      # spice's --plant is a flag
        from tb.studies.plants import parse_plant
        parse_plant(args.plant)


def test_readme_command_block_is_the_one_expected():
    # the block is found and read whole (a README edit that breaks the fence fails here)
    argvs = command_block()
    assert len(argvs) >= 20
    assert ["tune", "--plant", "tf:0.01;0.005,0.06,0.1001", "--json"] in argvs


def test_readme_repo_paths_exist():
    paths = repo_paths(PROSE)
    assert "tb/bridge/mixed_signal.py" in paths and "benchmarks/bench_live_tuning.py" in paths
    assert [p for p in paths if not (ROOT / p).exists()] == []


def test_repo_path_finder_catches_a_missing_one():
    assert repo_paths("see `tb/no_such.py --x 1` and `hdl/`, not `--out/x` or `tb`") == \
        ["hdl/", "tb/no_such.py"]


def _report(argv, capsys):
    """``(LUT4, RAM40)`` that ``swarmpid verilog --report ARGV`` prints."""
    capsys.readouterr()
    assert main(["verilog", "--report", *argv]) == 0
    out = capsys.readouterr().out
    lut = int(re.search(r"^\s*LUT4\s+(\d+)$", out, re.M).group(1))
    ram = int(re.search(r"^\s*RAM40 \(4 kbit\)\s+(\d+)$", out, re.M).group(1))
    return lut, ram


#: README sentences with resource counts (whitespace collapsed), and the ``--report``
#: arguments of each count, in the order the sentence gives them (LUT4, or LUT4 and RAM40)
_LIVE = ["--live-guard", "200", "--live-timeout", "2000", "--live-trip", "8",
         "--live-guard-codes", "best", "--live-confirm", "--live-invalidate"]
RESOURCE_CLAIMS = [
    pytest.param(r"`fast` costs (\d+) LUT4 and (\d+) RAM40 for the whole 3-channel core against the "
     r"paper preset's (\d+) LUT4 and (\d+) RAM40 \(`swarmpid verilog --report --no-switch-regs`",
     [(["--preset", "fast", "--no-switch-regs"], 2), (["--no-switch-regs"], 2)], id="presets"),
    # the registered switches' -dff synthesis: ~35 s a report
    pytest.param(r"(\d+) against (\d+) LUT4 for the chip's live core",
                 [(_LIVE + ["--live-channel-shifts", "0,1,0"], 1), (_LIVE, 1)],
                 id="guard-shifts", marks=pytest.mark.slow),
]


@pytest.mark.parametrize("pattern,reports", RESOURCE_CLAIMS)
def test_readme_resource_counts_are_what_report_prints(pattern, reports, capsys):
    text = " ".join(README.split())
    m = re.search(pattern, text)
    assert m, pattern
    said = [int(g) for g in m.groups()]
    got = []
    for argv, n in reports:
        got += list(_report(argv, capsys))[:n]
    assert said == got
