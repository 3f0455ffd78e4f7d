"""Compact checkpoints (training.compact) on a real smoke run of the trainer."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
import torch

from training.compact import compact, main
from training.ddpgmp import Config, Trainer


@pytest.fixture(scope="module")
def run(smoke_hard_run):
    return smoke_hard_run


def test_compact_keeps_a_uniform_share_of_the_replay_and_resumes_from_it(run, tmp_path):
    full = torch.load(run / "checkpoint.pt", weights_only=False)
    n = len(full["replay"]["rewards"])
    out = compact(run / "checkpoint.pt", tmp_path / "new" / "compact.pt", keep_replay=100, seed=3)
    blob = torch.load(out, weights_only=False)
    assert blob["replay"] is None and len(blob["replay_sample"]["rewards"]) == 100 < n
    assert out.stat().st_size < (run / "checkpoint.pt").stat().st_size
    # the kept rows are rows of the buffer, in its order
    rows = {tuple(r) for r in np.asarray(full["replay"]["joints"])}
    assert all(tuple(r) in rows for r in blob["replay_sample"]["joints"])
    resumed = Trainer(Config(scenario="hard", smoke=True, episodes=48, run_dir=tmp_path / "new", progress=False,
                             expert_workers=0, refill=50, resume=True))
    resumed.load_checkpoint()
    assert len(resumed.buffer) == 100 and resumed.learning_starts == 150
    np.testing.assert_array_equal(resumed.buffer.rows(np.arange(100))["rewards"], blob["replay_sample"]["rewards"])
    for a, b in zip(resumed.agent.actor.state_dict().values(), full["agent"]["actor"].values()):
        torch.testing.assert_close(a, b)
    result = Trainer(Config(scenario="hard", smoke=True, episodes=48, run_dir=tmp_path / "new", progress=False,
                            expert_workers=0, refill=50, resume=True)).run()
    assert result["episodes"] == 48
    # the new folder gets the run's config (training.ablations reads it), with where it resumed
    record = json.loads((tmp_path / "new" / "config.json").read_text())
    assert record["config"]["refill"] == 50 and record["resumed_at_episode"] == blob["counters"]["episodes"]


def test_compact_without_rows_and_bad_input(run, tmp_path):
    shutil.copy(run / "checkpoint.pt", tmp_path / "checkpoint.pt")
    out = main([str(tmp_path), "--keep-replay", "0"])
    blob = torch.load(out, weights_only=False)
    assert out == tmp_path / "compact.pt" and blob["replay"] is None and blob["replay_sample"] is None
    with pytest.raises(ValueError, match="already compact"):
        compact(out, tmp_path / "again.pt")
    with pytest.raises(ValueError, match="would overwrite"):
        compact(tmp_path / "checkpoint.pt", tmp_path / "checkpoint.pt")
    with pytest.raises(FileNotFoundError, match="no checkpoint"):
        compact(tmp_path / "missing.pt", tmp_path / "x.pt")
    with pytest.raises(ValueError, match="keep_replay must be"):
        compact(tmp_path / "checkpoint.pt", tmp_path / "x.pt", keep_replay=-1)


def test_a_run_stopped_while_refilling_goes_on_refilling_after_resume(run, tmp_path):
    compact(run / "checkpoint.pt", tmp_path / "r" / "compact.pt", keep_replay=100, seed=3)
    before = torch.load(tmp_path / "r" / "compact.pt", weights_only=False)["counters"]
    cfg = dict(scenario="hard", smoke=True, run_dir=tmp_path / "r", progress=False, expert_workers=0, resume=True,
               refill=100_000)
    first = Trainer(Config(**cfg, episodes=before["episodes"] + 16))
    first.run()  # one cycle of the refill, then the episode budget: a full checkpoint mid-refill
    assert first.counters.updates == before["updates"] and len(first.buffer) < first.learning_starts == 20_000
    again = Trainer(Config(**cfg, episodes=before["episodes"] + 32))
    again.load_checkpoint()  # from checkpoint.pt now, with the buffer so far
    assert len(again.buffer) == len(first.buffer) and again.learning_starts == 20_000
    again.run()
    assert again.counters.updates == before["updates"]  # still refilling: no update on the small buffer


def test_a_local_view_checkpoint_forks_into_the_other_local_view(run, tmp_path):
    """The kept vision checkpoint (a local view) becomes a run of the other local view: same
    networks and counters, the view changed, its own best test forgotten; other views cannot
    be forked."""
    from pathlib import Path

    from training.compact import fork_view

    src = next((Path(__file__).resolve().parents[2] / "training" / "checkpoints").glob("vision-ddpgmp-*-local-s0.pt"))
    parent = torch.load(src, weights_only=False)
    before = parent["config"]["view"]
    other = "box-local" if before == "sdf-local" else "sdf-local"
    out = main(["--fork", str(src), "--view", other, "--out", str(tmp_path / "fork" / "compact.pt")])
    blob = torch.load(out, weights_only=False)
    assert blob["config"]["view"] == other and blob["forked"]["view"] == before
    assert blob["counters"]["best_test"] == -1.0 and blob["counters"]["episodes"] == parent["counters"]["episodes"]
    trainer = Trainer(Config(scenario="vision", view=other, run_dir=tmp_path / "fork", progress=False,
                             expert_workers=0, resume=True))
    trainer.load_checkpoint()
    assert trainer.agent.actor.config.view == other and trainer.counters.episodes == blob["counters"]["episodes"]
    for a, b in zip(trainer.agent.actor.state_dict().values(), parent["agent"]["actor"].values()):
        torch.testing.assert_close(a, b)
    with pytest.raises(ValueError, match="reads view 'encoder'"):
        fork_view(run / "checkpoint.pt", tmp_path / "x.pt", "box-local")
    with pytest.raises(ValueError, match="--view must be one of"):
        fork_view(src, tmp_path / "x.pt", "encoder")
