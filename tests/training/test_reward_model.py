import numpy as np
import pytest
import torch

from training.env import COLLISION, FREE, GOAL
from training.reward_model import RewardModelConfig, load, train


@pytest.fixture(scope="module")
def small_model(tmp_path_factory):
    out = tmp_path_factory.mktemp("rm")
    config = RewardModelConfig(scenario="hard", transitions=6000, holdout=2000, steps=60, reward_steps=20,
                               batch_size=600, log_every=1000)
    model, metrics = train(config, out_dir=out)
    return model, metrics, out


def test_training_entry_point_smoke(small_model):
    model, metrics, out = small_model
    m = metrics["train_workspaces"]
    assert m["n"] == 2000
    assert sum(m[f"{c}_count"] for c in ("free", "goal", "collision")) == 2000
    assert m["goal_count"] > 0 and m["collision_count"] > 0  # the sampler produces every class
    assert 0.0 <= m["free_precision"] <= 1.0 and m["reward_mse"] >= 0.0
    assert (out / "reward_hard.pt").exists() and (out / "reward_hard.json").exists()
    again = load(out / "reward_hard.pt")
    x = torch.tensor([[0.2, 0.25]]), torch.zeros(1, 4), torch.full((1, 4), 0.0125)
    torch.testing.assert_close(again(*x)[0], model(*x)[0])


def test_p_free_is_differentiable_in_the_action(small_model):
    model = small_model[0]
    action = torch.full((5, 4), 0.0125, requires_grad=True)
    p = model.p_free(torch.full((5, 2), 0.2), torch.zeros(5, 4), action)
    p.sum().backward()
    assert action.grad is not None and torch.isfinite(action.grad).all() and action.grad.abs().sum() > 0


def test_classes_are_ordered_free_goal_collision():
    assert (FREE, GOAL, COLLISION) == (0, 1, 2)


def test_load_rejects_other_files(tmp_path):
    bad = tmp_path / "x.pt"
    torch.save({"weights": np.zeros(3)}, bad)
    with pytest.raises(ValueError, match="not a hybridmp reward-model file"):
        load(bad)


def test_unknown_scenario():
    with pytest.raises(ValueError, match="unknown scenario"):
        RewardModelConfig(scenario="maze")
