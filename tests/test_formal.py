"""Formal proofs (SymbiYosys, k-induction) of the allocator, the control box and the core.

Default run: every property set proven at 3x1 and 4x2, its covers reached (the proof is not
vacuous), and every mutant of :mod:`tb.verif.mutants` caught with a counterexample (the proofs
can fail). 16x4 is under ``-m slow`` (``make formal`` runs it too). Skipped when
``yowasp-sby`` or the Yices solver is missing.
"""

import collections

import pytest
from amaranth.back import rtlil

from tb.app.cli import main
from tb.verif.formal import PROPERTY_SETS, build, cover, prove
from tb.verif.mutants import MUTANTS, caught, run_mutant
from tb.verif.sby import check_names, tools_missing

needs_tools = pytest.mark.skipif(tools_missing() is not None,
                                 reason=tools_missing() or "formal tools present")

SMALL = [(3, 1), (4, 2)]


@needs_tools
@pytest.mark.parametrize("size", SMALL, ids=lambda s: f"{s[0]}x{s[1]}")
@pytest.mark.parametrize("set_name", list(PROPERTY_SETS))
def test_properties_proven_and_covered(set_name, size, tmp_path):
    result = prove(set_name, *size, root=tmp_path)
    assert result.status == "PASS", (result.status, result.failed, result.workdir)
    reached = cover(set_name, *size, root=tmp_path)
    assert reached.status == "PASS", ("covers not reached", reached.failed, reached.workdir)


@needs_tools
@pytest.mark.parametrize("mutant", MUTANTS, ids=lambda mu: mu.name)
def test_mutant_fails_with_a_counterexample(mutant, tmp_path):
    result = run_mutant(mutant, root=tmp_path)
    assert caught(mutant, result), (result.status, result.failed, result.workdir)
    assert result.counterexample is not None and result.counterexample.stat().st_size > 0


@pytest.mark.parametrize("set_name", list(PROPERTY_SETS))
def test_property_names_are_unique(set_name):
    # a failure is reported by its Assert message: two properties with one name would be
    # indistinguishable in the result
    names = check_names(rtlil.convert(build(set_name, 4, 2), name="top"))
    counts = collections.Counter(names.values())
    assert names and not [n for n, c in counts.items() if c > 1]


@pytest.mark.parametrize("argv", [["formal", "--size", "3y1"], ["formal", "--size", "2x3"],
                                  ["formal", "--set", "nonsense"]])
def test_bad_cli_input_is_one_line_and_exit_2(argv, capsys):
    try:
        status = main(argv)
    except SystemExit as exc:       # argparse's own errors (a bad --set choice) exit here
        status = exc.code
    err = capsys.readouterr().err
    assert status == 2 and err.count("\n") == 1 and "error" in err, (status, err)


@needs_tools
@pytest.mark.slow
@pytest.mark.parametrize("set_name", list(PROPERTY_SETS))
def test_properties_proven_at_16x4(set_name, tmp_path):
    result = prove(set_name, 16, 4, root=tmp_path)
    assert result.status == "PASS", (result.status, result.failed, result.workdir)
    reached = cover(set_name, 16, 4, root=tmp_path)
    assert reached.status == "PASS", ("covers not reached", reached.failed, reached.workdir)
