"""The README's Python snippets run as written (every name they use is defined in them)."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
BLOCKS = re.findall(r"```python\n(.*?)```", (ROOT / "README.md").read_text(), flags=re.DOTALL)


def test_readme_has_its_snippets():
    assert len(BLOCKS) >= 3


@pytest.mark.parametrize("code", BLOCKS, ids=[f"block{i}" for i in range(len(BLOCKS))])
def test_readme_snippet_runs(code, monkeypatch, capsys):
    monkeypatch.chdir(ROOT)
    exec(compile(code, "README.md", "exec"), {"__name__": "readme"})  # noqa: S102 - the README is ours
    assert capsys.readouterr().out.strip()  # each snippet prints what it shows


def test_the_api_example_shows_the_neural_path(monkeypatch, capsys):
    code = next(b for b in BLOCKS if "planner.plan(start, goal, obstacles" in b)
    monkeypatch.chdir(ROOT)
    exec(compile(code, "README.md", "exec"), {"__name__": "readme"})  # noqa: S102
    lines = capsys.readouterr().out.splitlines()
    assert lines[0] == "True" and lines[2] == "nmp"  # what the comments say it prints


def test_a_training_script_runs_from_the_root_as_documented(tmp_path):
    import os
    import subprocess
    import sys

    code = next(b for b in BLOCKS if "from training." in b)
    script = tmp_path / "elsewhere" / "my_script.py"
    script.parent.mkdir()
    script.write_text(code)
    env = {**os.environ, "PYTHONPATH": "."}
    out = subprocess.run([sys.executable, str(script)], cwd=ROOT, env=env, capture_output=True, text=True,
                         timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.strip()
