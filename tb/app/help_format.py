"""How ``swarmpid ... --help`` shows text: defaults that say something, no reST markup.

The commands' descriptions and epilogs come from their module docstrings, which are written in
reStructuredText for the API documentation (````--json````, ``:mod:`tb.io.vcd_read```); the
terminal gets them as plain text (``--json``, ``tb.io.vcd_read``). An option's default is shown
as ``(default: X)`` only when it is a value: not for an option that is unset by default
(``None``) nor for a flag that is off (``False``); an ``--x/--no-x`` option's as the one in
effect (``(default: --x)``).
"""

import argparse
import re

__all__ = ["HelpFormatter", "RawEpilogHelpFormatter", "plain_text"]

# :role:`~a.b.C` -> C, :role:`text <target>` -> text, :role:`a.b` -> a.b
_ROLE_RE = re.compile(r":[a-z]+(?::[a-z]+)?:`(~?)([^`<]*?)\s*(?:<[^`>]*>)?`")
_LITERAL_RE = re.compile(r"``(.+?)``", re.S)


def _role(m):
    text = m.group(2)
    return text.rsplit(".", 1)[-1] if m.group(1) else text


def plain_text(text):
    """``text`` without reST inline markup: roles and double-backquoted literals unwrapped.

    >>> plain_text("as (``--json``) one object; :class:`~tb.io.vcd_read.VcdFile`")
    'as (--json) one object; VcdFile'
    """
    return _LITERAL_RE.sub(r"\1", _ROLE_RE.sub(_role, text))


def _says_nothing(action):
    return action.default is None or (action.default is False and action.nargs == 0)


class HelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """Defaults shown when they are values (not ``None``, not an off flag); text without
    reST markup."""

    def _get_help_string(self, action):
        if _says_nothing(action):
            return action.help
        if isinstance(action, argparse.BooleanOptionalAction) and \
                isinstance(action.default, bool) and "%(default)" not in (action.help or ""):
            # the option that is in effect, not True/False
            on, off = action.option_strings[:2]
            return f"{action.help} (default: {on if action.default else off})"
        if isinstance(action.default, (tuple, list)) and "%(default)" not in (action.help or ""):
            # a list option's default as the user would type it, not as a Python tuple
            return f"{action.help} (default: {','.join(str(v) for v in action.default)})"
        return super()._get_help_string(action)

    def _format_text(self, text):
        return super()._format_text(plain_text(text))

    def _expand_help(self, action):
        return plain_text(super()._expand_help(action))


class RawEpilogHelpFormatter(argparse.RawDescriptionHelpFormatter, HelpFormatter):
    """:class:`HelpFormatter` keeping the description's and epilog's line breaks (tables)."""
