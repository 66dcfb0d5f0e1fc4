"""The ports of the generated ``swarmpid_core`` as a table (``docs/ports.md``).

:func:`ports_markdown` builds the table from the signature of :class:`~hdl.core.SwarmPidCore`
itself, elaborated in several configurations (the ports that options add), with each width
written as a function of N (channels), M (PID blocks) and B (gain bits) and checked against a
second size, and each meaning taken from the class's docstring. ``tests/test_ports_doc.py``
compares ``docs/ports.md`` with it, so the document cannot drift from the RTL; regenerate it
with ``python -m hdl.port_table > docs/ports.md``.
"""

import enum
import math
import re

from amaranth.hdl import Elaboratable, Shape
from amaranth.lib import data, wiring

from .core import SwarmPidCore
from .signatures import tuner_port_signature

__all__ = ["port_rows", "ports_markdown"]

#: the sizes the widths are read at (distinct primes and products) and the one they are checked at
_SIZE = dict(channels=7, pid_blocks=3, gain_bits=5)
_CHECK = dict(channels=6, pid_blocks=2, gain_bits=7)

#: (when the ports are there, the SwarmPidCore options that add them)
CONFIGS = (
    ("default", {}),
    ("`fitness=\"external\"`", {"fitness": "external"}),
    ("`two_step=True`", {"two_step": True}),
    ("`stress_step=True`", {"two_step": True, "stress_step": True}),
    ("`live_experiment=...`", {"live_experiment": {"guard_ticks": 200}}),
    ("`live_experiment={..., \"confirm\": True}`",
     {"live_experiment": {"guard_ticks": 200, "confirm": True}}),
    ("`tuner=\"external\"`", {"tuner": "external"}),
)

#: meanings the class docstring does not give one by one
_EXTRA = {
    "clk": "The core clock (Amaranth's `sync` domain); every strobe below lasts one cycle.",
    "rst": "Synchronous reset, active high.",
    "confirm_active": "The final confirmation (start and result re-measured) is running.",
    "confirm_start_fitness": "The confirmation's measurement of the start codes.",
    "confirm_result_fitness": "The confirmation's measurement of the tuner's result.",
}


def _doc_meanings():
    """``{member: meaning}`` from the ``Attributes`` section of SwarmPidCore's docstring."""
    doc = SwarmPidCore.__doc__
    section = doc[doc.index("Attributes\n"):]
    section = section[:section.index("Raises\n")] if "Raises\n" in section else section
    out = {}
    for m in re.finditer(r"^    (\w[\w, ]*) : [^\n]*\n((?:        [^\n]*\n)+)", section, re.M):
        text = " ".join(m.group(2).split())
        text = re.sub(r":\w+:`~?(?:[\w.]*\.)?(\w+)`", r"\1", text).replace("``", "`")
        for name in m.group(1).split(","):
            out[name.strip()] = text
    return out


def _width(shape):
    """The width in bits of a member's shape."""
    if isinstance(shape, data.ArrayLayout):
        return _width(shape.elem_shape) * shape.length
    return Shape.cast(shape).width


def _symbol(value, size):
    names = {size["channels"]: "N", size["pid_blocks"]: "M", size["gain_bits"]: "B"}
    return names.get(value, str(value))


def _formula(shape, size):
    """A member's width as text in N, M, B (read at ``size``)."""
    if isinstance(shape, range):
        return "clog2(N)" if shape.stop == max(size["channels"], 2) else str(_width(shape))
    if isinstance(shape, type) and issubclass(shape, enum.Enum):
        return f"{_width(shape)} ({shape.__name__})"
    if isinstance(shape, data.ArrayLayout):
        return f"{_formula(shape.elem_shape, size)} x {_symbol(shape.length, size)}"
    return _symbol(_width(shape), size)


def _evaluate(formula, size):
    n, m, b = size["channels"], size["pid_blocks"], size["gain_bits"]
    expr = re.sub(r" \(\w+\)", "", formula).replace("clog2(N)", str(Shape.cast(
        range(max(n, 2))).width))
    return eval(expr.replace(" x ", "*"), {}, {"N": n, "M": m, "B": b})  # noqa: S307


def _flatten(members, prefix=""):
    for name, member in members.items():
        if member.is_signature:
            for sub, flow, shape in _flatten(member.signature.members, f"{prefix}{name}__"):
                yield sub, flow if member.flow == wiring.Out else flow.flip(), shape
        else:
            yield f"{prefix}{name}", member.flow, member.shape


def _members(**options):
    """The flattened signature members of a SwarmPidCore built with ``options``: ``{port:
    (flow, shape)}``. The core is built for its signature only, never elaborated; it and its
    blocks are marked used so that Amaranth does not warn ``created but never used`` (there is
    no public switch for that but the per-file linter comment, which would have to be in
    hdl/core.py)."""
    core = SwarmPidCore(**options)
    members = {p: (f, s) for p, f, s in _flatten(core.signature.members)}
    todo, seen = [core], set()
    while todo:
        obj = todo.pop()
        if id(obj) in seen:
            continue
        seen.add(id(obj))
        obj._MustUse__used = True
        todo += [v for v in vars(obj).values() if isinstance(v, Elaboratable)]
    return members


def port_rows():
    """``[(port, direction, width formula, present when, meaning), ...]`` of the Verilog top
    module, in signature order, ``clk`` and ``rst`` first.

    Raises
    ------
    AssertionError
        If a width formula read at one size does not give the width at another.
    """
    meanings = _doc_meanings()
    rows = [("clk", "input", "1", "always", _EXTRA["clk"]),
            ("rst", "input", "1", "always", _EXTRA["rst"])]
    seen = set()
    for when, options in CONFIGS:
        a = _members(**_SIZE, **options)
        b = _members(**_CHECK, **options)
        for port, (flow, shape) in a.items():
            if port in seen:
                continue
            seen.add(port)
            formula = _formula(shape, _SIZE)
            got = _width(b[port][1])
            assert _evaluate(formula, _CHECK) == got, (port, formula, got)
            name = port.split("__")[-1] if port.startswith("tuner__") else port
            meaning = f"The tuner port's `{name}` (the handshake above)." \
                if port.startswith("tuner__") else meanings.get(port) or _EXTRA.get(port, "")
            rows.append((port, "input" if flow == wiring.In else "output", formula, when,
                         meaning))
    return rows


_HEAD = """# Ports of `swarmpid_core`

The top module that `swarmpid verilog` writes (`hdl/core.py`, `SwarmPidCore`). Generated from
the core's signature by `python -m hdl.port_table > docs/ports.md`; `tests/test_ports_doc.py`
fails when this file and the RTL differ.

Widths are in N (channels, `--channels`), M (PID blocks, `--pid-blocks`) and B (gain bits,
`--gain-bits`); `clog2(N)` is the bits of a channel number (at least 1); `W x K` is a packed
array of K elements of W bits, element 0 in the low bits (`select` holds every block's one-hot
vector, `kp` every block's Kp code). Other widths are fixed (`fitness_bits` = 16, the
counters of the default presets). Names of members of the tuner port are flattened with `__`.
"default" is the core `swarmpid verilog` writes without options (`tuner="pso"`,
`fitness="accumulator"`): `fitness="external"` replaces `err_bit`/`ovs_bit` by
`fitness_valid`/`fitness`, and `tuner="external"` replaces every port from `err_bit` to
`improved` by the tuner port.
Inputs from the analog side (`out_of_band`, `err_bit`, `ovs_bit`) are asynchronous
comparator outputs: with `--input-sync K` (default K = 2, the command's and the class's) they
pass K flip-flops first; with `--switch-regs` (the default) every output to an analog switch
(`select`, `kp`/`ki`/`kd`, `test_offset`, `small_step`) comes from a flip-flop, one cycle
later. Neither changes a port.

## Handshakes and timing

* **Strobes** (`eval_start`, `cand_strobe`, `measure_start`, `tick`, and `tuner__start`,
  `tuner__done`) are high for exactly one clock cycle.
* **Plant experiment** (`tuner="pso"`): `eval_start` pulses when a candidate's experiment
  begins, with the codes on `cand_kp/ki/kd` (shown on block m's switches while `tuning[m]`);
  with `fitness="accumulator"` the core counts `err_bit`/`ovs_bit` itself over its window;
  with `fitness="external"` the analog side answers with `fitness` and a one-cycle
  `fitness_valid`, any number of cycles later. With the live experiment `test_offset[n]` is
  high during the guard and `measure_start` pulses in the first cycle of the measured window.
* **Tuner port** (`tuner="external"`, directions as seen from the core):
"""


def ports_markdown():
    """The text of ``docs/ports.md``."""
    doc = tuner_port_signature.__doc__
    protocol = doc[doc.index("1. "):doc.index("Parameters")].rstrip()
    protocol = "\n".join("  " + line.strip() if re.match(r"\s*\d\.", line) else
                         "     " + line.strip() for line in protocol.splitlines() if line.strip())
    protocol = protocol.replace("``", "`")
    lines = [_HEAD + protocol + "\n", "## Ports\n",
             "| port | direction | width | present when | meaning |",
             "|---|---|---|---|---|"]
    for port, flow, width, when, meaning in port_rows():
        meaning = meaning.replace("|", "\\|")          # a | inside a cell ends it
        lines.append(f"| `{port}` | {flow} | {width} | {when} | {meaning} |")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    print(ports_markdown(), end="")
