"""Prove the digital core's safety properties with SymbiYosys (k-induction), check that the
proofs are not vacuous (covers) and that they catch broken variants (mutants).

Examples::

    swarmpid formal                                  # every set at 3x1, 4x2 and 16x4
    swarmpid formal --set allocator --size 3x1 --size 4x2
    swarmpid formal --no-mutants --no-covers

Prints one row per run: property set, size, mode, depth, status, seconds. The property sets
are documented in :mod:`tb.verif.formal`, the mutants in :mod:`tb.verif.mutants`. Work folders
(logs, counterexample traces) go under ``build/formal/``. Exit status 0 when every proof and
cover passed and every mutant failed as it must, 1 otherwise.
"""

from tb.app.errors import UsageError
from tb.verif.formal import FORMAL_ROOT, PROPERTY_SETS, SIZES, cover, prove
from tb.verif.mutants import MUTANTS, caught, run_mutant
from tb.verif.sby import tool_versions, tools_missing

__all__ = ["add_arguments", "parse_size", "run"]


def parse_size(text):
    """``"4x2"`` -> ``(4, 2)`` (channels x PID blocks); UsageError on anything else."""
    parts = text.lower().split("x")
    if len(parts) != 2 or not all(p.isdigit() for p in parts):
        raise UsageError(f"--size must look like 4x2 (channels x PID blocks), not {text!r}")
    n, m = int(parts[0]), int(parts[1])
    if not 1 <= m <= n <= 16:
        raise UsageError(f"--size {text}: need 1 <= PID blocks <= channels <= 16")
    return n, m


def add_arguments(parser):
    parser.add_argument("--set", dest="sets", action="append", choices=tuple(PROPERTY_SETS),
                        help="property set to prove (repeatable; default: all)")
    parser.add_argument("--size", dest="sizes", action="append", metavar="NxM",
                        help="size channels x PID blocks (repeatable; default: "
                             f"{', '.join(f'{n}x{m}' for n, m in SIZES)})")
    parser.add_argument("--no-covers", action="store_true",
                        help="skip the cover runs (non-vacuity)")
    parser.add_argument("--no-mutants", action="store_true",
                        help="skip the mutants that must fail")


def _row(cells, widths):
    return "  ".join(str(c).ljust(w) for c, w in zip(cells, widths))


def run(args):
    """Run the proofs; return the exit status."""
    sizes = [parse_size(s) for s in args.sizes] if args.sizes else list(SIZES)
    sets = args.sets or list(PROPERTY_SETS)
    reason = tools_missing()
    if reason:
        raise UsageError(reason)
    for tool, version in tool_versions().items():
        print(f"# {tool}: {version}")
    widths = (12, 6, 7, 6, 8, 8, 0)
    print(_row(("set", "size", "mode", "depth", "status", "seconds", "note"), widths),
          flush=True)
    ok = True
    for name in sets:
        for n, m in sizes:
            runs = [("prove", prove)] + ([] if args.no_covers else [("cover", cover)])
            for mode, fn in runs:
                r = fn(name, n, m, root=FORMAL_ROOT)
                note = ", ".join(r.failed) if r.failed else ""
                ok &= r.passed
                print(_row((name, f"{n}x{m}", mode, r.depth, r.status, f"{r.seconds:.1f}",
                            note), widths), flush=True)
    if not args.no_mutants:
        for mu in MUTANTS:
            if mu.property_set not in sets:
                continue
            r = run_mutant(mu)
            good = caught(mu, r)
            ok &= good
            verdict = "caught" if good else "NOT CAUGHT"
            note = f"mutant {mu.name}: {verdict} ({', '.join(r.failed) or 'nothing failed'})"
            print(_row((mu.property_set, "{}x{}".format(*mu.size), "bmc", r.depth, r.status,
                        f"{r.seconds:.1f}", note), widths), flush=True)
    return 0 if ok else 1
