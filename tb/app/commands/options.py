"""Argument types and options shared by the ``swarmpid`` commands.

An argument type turns one option's text into a value or raises
:class:`argparse.ArgumentTypeError`, which argparse reports as
``"argument --x: <message>"``; a ``require_*`` check runs after parsing and raises
:class:`~tb.app.errors.UsageError`. Both end as one line on stderr with exit status 2.

Integer lists have one grammar everywhere: comma-separated integers, each either a number or an
inclusive range ``LO..HI`` (``2,4,8``, ``2..8``, ``1,4..6``), at least one value. Two types read
it: :func:`int_list` (always a tuple) and :func:`int_or_int_list` (a lone integer stays a
scalar, for options where one value means "the same for all channels"); each keeps the
message that describes its option.
"""

import argparse

from hdl.core import DEFAULT_INPUT_SYNC, DEFAULT_SWITCH_REGS
from hdl.pso_tuner import AUTO_MEMO_BITS, PSO_PRESETS
from tb.app.errors import UsageError
from tb.bridge import backends
from tb.bridge.evaluation import CHANNEL_NAMES

__all__ = ["add_backend_argument", "add_memo_budget_arguments", "add_preset_argument",
           "code_triple", "int_list", "int_or_int_list", "memo_bits_arg", "plant_list",
           "preset_names", "require_at_least_one", "require_backend"]


# -- argument types ------------------------------------------------------------------------

def _parse_ints(text):
    """The integers of ``text`` in the list grammar above; ``ValueError`` if malformed."""
    out = []
    for part in text.split(","):
        part = part.strip()
        if ".." in part:
            lo, hi = part.split("..")
            out.extend(range(int(lo), int(hi) + 1))
        else:
            out.append(int(part))
    return out


def int_list(text):
    """argparse type: a list of integers (``2,4,8``, ``2..8``) as a tuple.

    Raises
    ------
    argparse.ArgumentTypeError
        ``"must be integers like 2,4,8 or 2..8, not '<text>'"``, or ``"must list at least one
        integer, ..."`` for an empty range such as ``8..2``.
    """
    try:
        values = _parse_ints(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be integers like 2,4,8 or 2..8, "
                                         f"not {text!r}") from None
    if not values:
        raise argparse.ArgumentTypeError(f"must list at least one integer, not {text!r}")
    return tuple(values)


def int_or_int_list(text):
    """argparse type: one integer (returned as ``int``) or a list of them (a tuple).

    Raises
    ------
    argparse.ArgumentTypeError
        ``"must be an integer or a comma-separated list of integers, not '<text>'"``.
    """
    try:
        values = _parse_ints(text)
    except ValueError:
        values = []
    if not values:
        raise argparse.ArgumentTypeError(f"must be an integer or a comma-separated list of "
                                         f"integers, not {text!r}")
    return values[0] if len(values) == 1 else tuple(values)


def code_triple(text):
    """argparse type: three comma-separated integers ``KP,KI,KD`` as a tuple.

    Raises
    ------
    argparse.ArgumentTypeError
        ``"must be three comma-separated integers KP,KI,KD, not '<text>'"``.
    """
    try:
        values = tuple(int(v) for v in text.split(","))
    except ValueError:
        values = ()
    if len(values) != 3:
        raise argparse.ArgumentTypeError(f"must be three comma-separated integers KP,KI,KD, "
                                         f"not {text!r}")
    return values


def _continues_tf(token):
    """Whether ``token`` (between commas) can be more of a ``tf:`` spec: numbers, the
    ``;`` between NUM and DEN, ``delay=SECONDS``."""
    for piece in token.split(";"):
        piece = piece.strip()
        if piece.startswith("delay="):
            piece = piece[len("delay="):]
        try:
            float(piece)
        except ValueError:
            return False
    return True


def plant_list(text):
    """argparse type: comma-separated plant specs as a tuple of strings.

    The commas inside a ``tf:`` spec's coefficient lists stay with it: after ``tf:`` every
    token that is a number (or ``;`` and ``delay=SECONDS``) belongs to that spec, and the next
    plant starts at a channel preset name or at ``tf:``. Anything else after a ``tf:`` spec is
    refused (a misspelt name would otherwise read as a coefficient). The specs themselves are
    checked later (:func:`tb.studies.tuning.parse_plant`).

    >>> plant_list("motor,tf:1;1,3,3,1,gyro")
    ('motor', 'tf:1;1,3,3,1', 'gyro')

    Raises
    ------
    argparse.ArgumentTypeError
        ``"'<token>' after '<tf spec>' is neither a coefficient nor a plant (motor, thermal,
        gyro or tf:...)"``.
    """
    out = []
    for part in text.split(","):
        tok = part.strip()
        if out and out[-1].startswith("tf:") and not (tok in CHANNEL_NAMES or
                                                      tok.startswith("tf:")):
            if not _continues_tf(tok):
                raise argparse.ArgumentTypeError(
                    f"{tok!r} after {out[-1]!r} is neither a coefficient nor a plant "
                    f"({', '.join(CHANNEL_NAMES)} or tf:NUM;DEN[;delay=SECONDS]); plants are "
                    f"separated by commas, and a tf: plant's coefficients run up to the next "
                    f"plant name or tf:")
            out[-1] += "," + tok
        elif tok:
            out.append(tok)
    return tuple(out)


def memo_bits_arg(text):
    """argparse type of ``--memo-bits``: an integer or ``auto``."""
    if text == "auto":
        return text
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be an integer or 'auto', not {text!r}") from None


# -- options -------------------------------------------------------------------------------

def preset_names():
    """The tuner preset names (:data:`hdl.pso_tuner.PSO_PRESETS`), sorted."""
    return sorted(PSO_PRESETS)


def add_preset_argument(parser, *, default, help):
    """``--preset NAME``: one of :func:`preset_names`, default ``default``."""
    parser.add_argument("--preset", choices=preset_names(), default=default, help=help)


def add_memo_budget_arguments(parser):
    """``--memo-bits`` and ``--eval-budget`` (``verilog`` and ``tune``); unset = the preset's."""
    parser.add_argument("--memo-bits", type=memo_bits_arg, metavar="K",
                        help="fitness memo of 2**K entries, so that no code is measured twice "
                             f"in a tune (0 = none, 'auto' = min(3 B, {AUTO_MEMO_BITS}))")
    parser.add_argument("--eval-budget", type=int, metavar="X",
                        help="stop a tune after X plant experiments (0 = no budget)")


def add_backend_argument(parser):
    """``--backend``: where the digital side of a bridge run runs (``demo``, ``scenario``)."""
    parser.add_argument("--backend", choices=backends.BACKENDS, default="amaranth",
                        help="where the digital side runs: Amaranth's simulator, or the "
                             "generated Verilog under cocotb on Icarus or Verilator")


# -- checks after parsing ------------------------------------------------------------------

def require_backend(name):
    """Raise :class:`UsageError` (``"--backend <name>: <what is missing>"``) unless the
    simulator behind backend ``name`` is installed; checked before minutes of simulation."""
    # looked up on the module at call time, so that a test can stand in for a simulator
    missing = backends.backend_missing(name)
    if missing:
        raise UsageError(f"--backend {name}: {missing}")


def require_at_least_one(args, names):
    """Raise :class:`UsageError` (``"--<name> must be >= 1, not <v>"``) if an option among
    ``names`` (unset, an integer or a tuple of them) holds a value below 1."""
    for name in names:
        value = getattr(args, name)
        if value is None:
            continue
        for v in value if isinstance(value, tuple) else (value,):
            if v < 1:
                raise UsageError(f"--{name} must be >= 1, not {v}")


def add_chip_arguments(parser):
    """``--input-sync K`` and ``--switch-regs/--no-switch-regs``, defaulting to the chip as
    taped out (:data:`hdl.core.DEFAULT_INPUT_SYNC`, :data:`hdl.core.DEFAULT_SWITCH_REGS`);
    ``parser`` may be an argument group."""
    parser.add_argument("--input-sync", type=int, default=DEFAULT_INPUT_SYNC, metavar="K",
                        help="K-flop synchronisers (2..4) on the comparator inputs out_of_band, "
                             "err_bit, ovs_bit; 0 = none (the plain logic)")
    parser.add_argument("--switch-regs", action=argparse.BooleanOptionalAction,
                        default=DEFAULT_SWITCH_REGS,
                        help="drive the analog switches (select, kp/ki/kd, test_offset, "
                             "small_step, stress_step) from flip-flops, free of glitches and of "
                             "one-cycle flashes of old codes (--no-switch-regs: from the "
                             "logic's nets)")
