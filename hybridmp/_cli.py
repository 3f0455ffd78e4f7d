"""Help formatting shared by the command-line scripts of the checkout (examples, benchmarks,
training): every option's help line ends with its default."""

from __future__ import annotations

import argparse


class HelpFormatter(argparse.RawDescriptionHelpFormatter):
    """Keeps the description as written and appends ``(default: ...)`` to each option's help,
    except where a default says nothing (None, a flag's own off state: False for a store_true
    flag, True for a store_false one, a required option) or the help already names it."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        default = action.default
        if ("%(default)" in text or "default:" in text or action.required or default is None
                or default is False or default is argparse.SUPPRESS or not action.option_strings
                or isinstance(action, argparse._StoreFalseAction)):
            return text
        if isinstance(default, (list, tuple)):
            shown = " ".join(str(v) for v in default)
        else:
            shown = str(default)
        return f"{text} (default: {shown.replace('%', '%%')})"
