"""Help formatting and progress shared by the command-line scripts of the checkout (examples,
benchmarks, training): every option's help line ends with its default."""

from __future__ import annotations

import argparse
import logging
import sys
import time
from collections.abc import Iterator, Sequence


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


def progress(items: Sequence, desc: str, log: logging.Logger, *, every: int | None = None) -> Iterator:
    """Iterate ``items`` showing progress on stderr: a tqdm bar if tqdm is installed, else a log
    line every ``every`` items (default: every tenth of them) and at the end."""
    try:
        from tqdm import tqdm
    except ImportError:  # pragma: no cover - tqdm comes with the [train] and [dev] extras
        tqdm = None
    if tqdm is not None:
        yield from tqdm(items, desc=desc, unit="query", file=sys.stderr, leave=False)
        return
    t0, step = time.perf_counter(), every or max(len(items) // 10, 1)
    for i, item in enumerate(items):
        yield item
        if (i + 1) % step == 0 or i + 1 == len(items):
            log.info("%s: %d/%d queries, %.0f s", desc, i + 1, len(items), time.perf_counter() - t0)
