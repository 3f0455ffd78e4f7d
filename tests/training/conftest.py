"""Fixtures shared by the training tests: one real smoke run of the trainer."""

from __future__ import annotations

import pytest

from training.ddpgmp import Config, Trainer


@pytest.fixture(scope="session")
def smoke_hard_run(tmp_path_factory):
    """A finished 32-episode smoke run on hard (no expert worker): its run directory. Tests copy
    what they change."""
    d = tmp_path_factory.mktemp("smoke_hard") / "run"
    Trainer(Config(scenario="hard", smoke=True, episodes=32, run_dir=d, progress=False, expert_workers=0)).run()
    return d
