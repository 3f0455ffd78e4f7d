"""pyproject.toml describes what the wheel must carry, in the form setuptools accepts without warnings."""

from __future__ import annotations

from pathlib import Path

import pytest

tomllib = pytest.importorskip("tomllib")  # Python 3.11+

ROOT = Path(__file__).resolve().parents[1]
PROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())


def test_license_is_an_spdx_string_with_its_file():
    assert PROJECT["project"]["license"] == "BSD-3-Clause"
    assert PROJECT["project"]["license-files"] == ["LICENSE"]
    text = (ROOT / "LICENSE").read_text()
    assert "BSD 3-Clause License" in text and "hybridmp developers" in text
    assert PROJECT["project"]["urls"]


def test_every_bundled_robot_folder_is_a_listed_package_with_its_files():
    setup = PROJECT["tool"]["setuptools"]
    packages, data = setup["packages"], setup["package-data"]
    folders = [d for d in (ROOT / "robots").iterdir() if d.is_dir() and any(d.glob("*.urdf"))]
    assert {d.name for d in folders} >= {"widowx", "planar2"}
    for d in folders:
        name = f"hybridmp.robots.{d.name}"
        assert name in packages, name  # else setuptools warns and may drop it
        patterns = data[name]
        for f in d.iterdir():
            if f.is_file():
                assert any(f.match(p) for p in patterns), f
