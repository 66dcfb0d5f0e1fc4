"""Display text of what VCD files hold: value tokens (:func:`format_value`), names and
messages safe for a terminal (:func:`printable`), integers of any size in decimal
(:func:`int_to_decimal`).

Everything here is text in, text out (no file access), for :mod:`tb.io.vcd_read` and the
``swarmpid waves`` command.
"""

import re

__all__ = ["format_value", "printable", "int_to_decimal"]


def printable(text):
    """``text`` with its non-printable characters (terminal escape sequences, other control
    characters, bidirectional overrides, ...) written as ``\\x1b``, ``\\u202e``: what a VCD puts in
    names and values is shown, never obeyed by the terminal."""
    if text.isprintable():
        return text
    return "".join(c if c.isprintable() else _escape_char(c) for c in text)


def _escape_char(c):
    o = ord(c)
    return f"\\x{o:02x}" if o < 0x100 else f"\\u{o:04x}" if o < 0x10000 else f"\\U{o:08x}"


_INT_CHUNK = 10 ** 4000


def int_to_decimal(n):
    """``str(n)`` for an int of any size (Python refuses more than 4300 digits by default;
    this converts 4000 digits at a time, so time stays bounded for the sizes read here)."""
    base = _INT_CHUNK
    if -base < n < base:
        return str(n)
    sign, n = ("-", -n) if n < 0 else ("", n)
    parts = []
    while n >= base:
        n, r = divmod(n, base)
        parts.append(f"{r:04000d}")
    return sign + str(n) + "".join(reversed(parts))


_STRING_ESCAPE_RE = re.compile(r"\\(x[0-9a-fA-F]{2}|[tnr\\])")


def _unescape(m):
    """Undo pyvcd's ``\\x20`` and ``\\\\``; control characters stay escaped (one line per row)."""
    code = m.group(1)
    if code[0] == "x":
        ch = chr(int(code[1:], 16))
        return ch if ch.isprintable() else m.group(0)
    return "\\" if code == "\\" else m.group(0)


def format_value(var, token, radix="dec"):
    """Display text of a value token of ``var``.

    Reals: 6 significant digits; strings: as stored, with pyvcd's ``\\x20`` (space) and
    ``\\\\`` escapes undone; bit vectors: ``radix`` ``dec`` (unsigned),
    ``hex`` (with a ``0x`` prefix: ``0x1f``) or ``bin``; a value with x/z bits is shown as
    ``x``/``z`` when all bits are, else in binary (``hex``: per nibble, mixed nibbles as
    ``X``/``Z``, ``0x1X``). ``None`` (before the first
    change) -> ``"-"``.
    """
    if token is None:
        return "-"
    c = token[0]
    if c in "rR":
        return f"{float(token[1:]):.6g}"
    if c in "sS":
        # pyvcd escapes \t \n \r, space (\x20) and backslash in string values; any raw
        # control character left is escaped for the terminal
        return printable(_STRING_ESCAPE_RE.sub(_unescape, token[1:])) or '""'
    bits = (token[1:] if c in "bB" else token).lower()
    width = max(getattr(var, "size", 1), len(bits))
    used = set(bits)
    if used <= _BITS01:
        if width == 1 or radix == "bin":
            return bits.rjust(width, "0")
        # any width (Python's str(int) stops at 4300 digits; a 65536-bit vector has 19729)
        return "0x" + format(int(bits, 2), "x") if radix == "hex" else \
            int_to_decimal(int(bits, 2))
    pad = bits[0] if bits[0] in "xz" else "0"
    if len(used) == 1 and pad == bits[0]:
        return pad                   # all x or all z (without padding a wide vector first)
    bits = bits.rjust(width, pad)
    if len(set(bits)) == 1:
        return bits[0]
    if radix == "hex":
        bits = bits.rjust(-(-len(bits) // 4) * 4, "0")
        return "0x" + "".join(map(_hex_nibble, _NIBBLE_RE.findall(bits)))
    return bits


_BITS01 = frozenset("01")
_NIBBLE_RE = re.compile(r"....", re.DOTALL)
_NIBBLES = {}


def _hex_nibble(nib):
    """One hex digit of four bits: ``0``-``f``, ``x``/``z`` when all four are, else ``X``
    (``Z`` for z mixed with 0/1)."""
    out = _NIBBLES.get(nib)
    if out is None:
        if set(nib) <= _BITS01:
            out = format(int(nib, 2), "x")
        elif len(set(nib)) == 1:
            out = nib[0]
        else:
            out = "Z" if "z" in nib and "x" not in nib else "X"
        _NIBBLES[nib] = out          # at most 9^4 nibbles of the 9 value characters
    return out
