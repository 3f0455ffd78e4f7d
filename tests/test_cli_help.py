"""Every command-line script documents each option and shows its default in --help."""

from __future__ import annotations

import argparse
import importlib
import re
import runpy
from pathlib import Path

import pytest

from hybridmp._cli import HelpFormatter

ROOT = Path(__file__).resolve().parents[1]


class _Captured(Exception):
    pass


def _parser(monkeypatch, target: str) -> argparse.ArgumentParser:
    """The parser a script's main() builds (captured at parse_args, before it does anything)."""
    seen: list[argparse.ArgumentParser] = []

    def capture(self, *args, **kwargs):
        seen.append(self)
        raise _Captured

    monkeypatch.setattr(argparse.ArgumentParser, "parse_args", capture)
    if target.endswith(".py"):
        main = runpy.run_path(str(ROOT / target), run_name="cli_help_test")["main"]
    else:
        main = importlib.import_module(target).main
    with pytest.raises(_Captured):
        main()
    return seen[0]


@pytest.mark.parametrize("target", ["training.reward_model", "training.queries", "training.evaluate", "training.ship",
                                    "benchmarks/ompl.py", "benchmarks/collision.py", "benchmarks/env.py",
                                    "benchmarks/ddpgmp.py", "benchmarks/hybrid_options.py", "examples/quickstart.py", "examples/compare_rrt.py",
                                    "examples/own_boxes.py",
                                    "training.ablations"])
def test_help_names_every_option_and_its_default(monkeypatch, target):
    parser = _parser(monkeypatch, target)
    assert issubclass(parser.formatter_class, (HelpFormatter, argparse.ArgumentDefaultsHelpFormatter))
    text = " ".join(parser.format_help().split())
    for action in parser._actions:
        if isinstance(action, argparse._HelpAction):
            continue
        assert action.help and action.help.strip(), f"{target}: {action.option_strings} has no help"
        meaningful = (action.default not in (None, False) and not action.required
                      and not isinstance(action, argparse._StoreFalseAction))
        if meaningful:
            shown = {str(action.default), " ".join(map(str, action.default))
                     if isinstance(action.default, (list, tuple)) else str(action.default)}
            assert any(f"(default: {v})" in text for v in shown) or "default:" in action.help, \
                (target, action.option_strings)


def test_formatter_leaves_out_defaults_that_say_nothing():
    ap = argparse.ArgumentParser(formatter_class=HelpFormatter)
    ap.add_argument("--flag", action="store_true", help="a flag")
    ap.add_argument("--no-bar", dest="bar", action="store_false", help="no bar")
    ap.add_argument("--path", default=None, help="a path")
    ap.add_argument("--n", type=int, default=3, help="a count")
    ap.add_argument("--names", nargs="+", default=["a", "b"], help="names")
    ap.add_argument("--share", default="5%", help="a share")
    text = " ".join(ap.format_help().split())
    assert "a flag --no-bar" in text and "no bar --path" in text and "a path --n" in text
    assert "a count (default: 3)" in text and "names (default: a b)" in text and "a share (default: 5%)" in text


def test_ompl_benchmark_reports_progress():
    import subprocess
    import sys

    proc = subprocess.run([sys.executable, "benchmarks/ompl.py", "--n", "2", "--timeout", "0.5",
                           "--planners", "rrtconnect", "--scenarios", "hard"], cwd=ROOT, capture_output=True,
                          text=True, timeout=300, check=True)
    assert "hard: sampling 2 reachable queries" in proc.stderr
    assert re.search(r"hard rrtconnect auto: +\d+%.*\d/2 ", proc.stderr)  # the progress bar
    assert proc.stdout.splitlines()[-1].startswith("hard     rrtconnect")
