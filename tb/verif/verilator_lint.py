"""Verilator's lint of the generated Verilog: ``verilator --lint-only -Wall``, parsed.

:func:`lint` returns the messages as :class:`LintMessage` s (with the Verilog module each one
points into); :func:`lint_report` summarises them, explaining the codes that Amaranth's Verilog
(Yosys ``write_verilog``) produces whatever the design (:data:`GENERATOR_LINT`) and listing
every other message for review. ``python -m tb.verif.cross_sim lint`` prints the report for the
core.
"""

import re
import subprocess
import tempfile
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

from hdl.verilog import to_verilog

from tb.verif.simulators import CrossSimError, sim_environment, verilator_exe

__all__ = ["LintMessage", "lint", "GENERATOR_LINT", "lint_report"]


@dataclass(frozen=True)
class LintMessage:
    """One Verilator lint message."""

    severity: str      # "Warning" or "Error"
    code: str          # WIDTHTRUNC, CASEINCOMPLETE, UNUSEDSIGNAL...
    line: int
    message: str
    source: str        # the Verilog line it points at
    module: str = ""   # the Verilog module that line is in


_LINT_RE = re.compile(r"^%(Warning|Error)(?:-([A-Z0-9_]+))?: [^:]*:(\d+):(?:\d+:)? ?(.*)$")


def lint(component, name="swarmpid_core", flags=("-Wall",)):
    """``verilator --lint-only`` on ``to_verilog(component)``; the messages it prints.

    Returns
    -------
    list of LintMessage
    """
    exe = verilator_exe()
    if exe is None:
        raise CrossSimError("lint needs verilator")
    text = to_verilog(component, name=name)
    lines = text.splitlines()
    with tempfile.TemporaryDirectory() as d:
        src = Path(d) / f"{name}.v"
        src.write_text(text)
        with sim_environment("verilator"):
            p = subprocess.run([exe, "--lint-only", *flags, "--top-module", name, str(src)],
                               capture_output=True, text=True, timeout=300)
    module_at, current = [], ""
    for ln in lines:
        if ln.startswith("module "):
            current = ln.split()[1].split("(")[0]
        module_at.append(current)
    out = []
    for raw in (p.stderr + p.stdout).splitlines():
        m = _LINT_RE.match(raw)
        if m:
            ln = int(m.group(3))
            ok = 0 < ln <= len(lines)
            out.append(LintMessage(m.group(1), m.group(2) or "", ln, m.group(4).strip(),
                                   lines[ln - 1].strip() if ok else "",
                                   module_at[ln - 1] if ok else ""))
    return out


#: Verilator lint codes that Amaranth's Verilog (Yosys ``write_verilog``) produces whatever
#: the design, with the reason.
GENERATOR_LINT = {
    "DECLFILENAME": "submodules are written into one file, named <top>.<path>",
    "PROCASSINIT": "registers carry their reset value as a declaration initialiser too",
    "CASEINCOMPLETE": "casez without default for Switch/If trees (the default assignment "
                      "comes before the case, so nothing latches)",
    "WIDTHEXPAND": "operands are printed at their own width (minimal constants, "
                   "comparisons with narrower constants), relying on Verilog's extension",
    "WIDTHTRUNC": "bit_select/shift and == 0 (as !x) are printed as wider expressions and "
                  "truncated by the assignment",
    "UNUSEDSIGNAL": "debug aliases of ports and view fields (name$N, x[k], port__*) and "
                    "widened temporaries ($N) whose upper bits the design drops",
}


def lint_report(component, name="swarmpid_core"):
    """Text summary of :func:`lint`: counts per code, what the generator explains, and every
    message whose code is not a known generator artefact (those need a look)."""
    msgs = lint(component, name)
    counts = Counter(m.code for m in msgs)
    lines = [f"verilator --lint-only -Wall on {name}: {len(msgs)} messages"]
    for code, n in counts.most_common():
        why = GENERATOR_LINT.get(code, "NOT a known generator pattern: review")
        lines.append(f"  {code:15s} {n:4d}  {why}")
    for m in msgs:
        if m.code not in GENERATOR_LINT:
            lines.append(f"  line {m.line} ({m.module}): %{m.severity}-{m.code}: "
                         f"{m.message}\n      {m.source}")
    named = {}
    for m in msgs:
        if m.code == "UNUSEDSIGNAL":
            sig = re.search(r"'([^']+)'", m.message)
            sig = sig.group(1) if sig else "?"
            if not re.fullmatch(r"\$\d+|.*\$\d+(\[\d+\])?|.*[\[.].*", sig):
                named.setdefault(m.module, []).append(sig)
    if named:
        lines.append("  named signals reported unused (not $N temporaries or view-field "
                     "aliases), per module:")
        lines.extend(f"    {mod}: {', '.join(sigs)}" for mod, sigs in named.items())
    return "\n".join(lines)
