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


def test_a_local_view_policy_ships_reading_the_other_view(tmp_path):
    """--view: the shipped DDPG-MP vision policy's networks, read through the box-local view, are shipped
    with their figures measured again and the original ones kept; other views are refused."""
    from pathlib import Path

    from training.ship import ship, with_view

    weights = Path(__file__).resolve().parents[2] / "hybridmp" / "weights"
    run = tmp_path / "run"
    run.mkdir()
    shutil.copy(weights / "policy_vision_ddpgmp.pt", run / "best_policy.pt")
    original = load_policy(run / "best_policy.pt")
    swapped_view = "box-local" if original.network.view == "sdf-local" else "sdf-local"
    out = ship(run, "v", dest=tmp_path / "dest", view=swapped_view)
    pol = load_policy(out)
    assert pol.network.view == swapped_view and (run / f"best_policy_{swapped_view}.pt").exists()
    for name, v in pol.actor.state_dict().items():
        torch.testing.assert_close(v, original.actor.state_dict()[name])
    swap = pol.info["view_swap"]
    assert swap["trained_view"] == original.network.view and swap["shipped_view"] == swapped_view
    assert swap["validation"] == original.info.get("validation")
    assert pol.info["test_queries"] == 200 and pol.info["validation"]["n"] == 1000  # measured again
    card = (tmp_path / "dest" / "policy_v.md").read_text()
    assert f"shipped reading `{swapped_view}`" in card and "view of the image in training" in card
    assert {"validation_shield", "validation_planner"} <= set(pol.info) and "as the planner rolls it out" in card
    with pytest.raises(ValueError, match="view must be one of"):
        with_view(run / "best_policy.pt", "encoder", tmp_path / "x.pt")
    with pytest.raises(ValueError, match="into the package's weights"):
        ship(weights / "policy_vision_ddpgmp.pt", "v", dest=weights, view=swapped_view)


def test_only_local_view_policies_swap_views(run, tmp_path):
    from training.ship import with_view

    with pytest.raises(ValueError, match="only sdf-local, box-local policies can swap views"):
        with_view(run / "best_policy.pt", "box-local", tmp_path / "x.pt")
