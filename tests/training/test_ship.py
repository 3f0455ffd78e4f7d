"""training.ship: shipping a policy from a run, on a real smoke run of the trainer."""

from __future__ import annotations

import shutil

import pytest
import torch

from hybridmp.networks import load_policy
from training.ship import CHECKPOINT_WEIGHTS, model_card, policy_from_checkpoint


@pytest.fixture()
def run(smoke_hard_run, tmp_path):
    d = tmp_path / "run"
    shutil.copytree(smoke_hard_run, d)
    return d


def test_policy_from_checkpoint_is_the_checkpoints_network(run):
    out = policy_from_checkpoint(run, "slow-average")
    blob = torch.load(run / "checkpoint.pt", weights_only=False)
    pol = load_policy(out)
    assert out.name == f"checkpoint_slow-average_{blob['counters']['episodes']}.pt"
    for name, v in pol.actor.state_dict().items():
        torch.testing.assert_close(v, blob["agent"]["slow_actor"][name])
    info = pol.info
    assert info["episodes"] == blob["counters"]["episodes"] and info["updates"] == blob["counters"]["updates"]
    assert info["weights"] == "slow average" and info["config"] == blob["config"]
    assert info["test_queries"] == 200 and 0.0 <= info["test_success"] <= 1.0 and "validation" not in info
    card = model_card("x", info, pol.scenario)
    assert "written from | `" in card and "checkpoint.pt (slow-average)" in card and "| episodes | 32 |" in card


def test_policy_from_checkpoint_bad_input(run, tmp_path):
    with pytest.raises(ValueError, match="weights must be one of"):
        policy_from_checkpoint(run, "best")
    (run / "checkpoint.pt").unlink()
    with pytest.raises(FileNotFoundError, match="checkpoint.pt not found"):
        policy_from_checkpoint(run, "average")
    assert set(CHECKPOINT_WEIGHTS) == {"actor", "average", "slow-average"}
