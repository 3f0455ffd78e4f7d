import dataclasses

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


def test_vision_field_features_agree_with_fcl(widowx):
    """The signed distance read over the arm is below a pixel plus half the point spacing (the
    image's and the outline's resolution) where FCL finds an obstacle collision, and positive
    where FCL's clearance exceeds 2 cm."""
    from hybridmp.collision import CollisionWorld
    from hybridmp.scenarios import vision_workspaces
    from training.reward_model import TransitionModel, image_fields

    model = TransitionModel(widowx, RewardModelConfig(scenario="vision", encoder="none"))
    ws = vision_workspaces(4, robot=widowx, seed=5)
    fields = image_fields(np.stack([w.image() for w in ws]))
    free_robot = CollisionWorld(widowx)
    rng = np.random.default_rng(0)
    q = widowx.random_configurations(4000, rng)
    q = q[free_robot.is_valid_batch(q)]
    hits = clear = 0
    for k, w in enumerate(ws):
        world = CollisionWorld(widowx, w.obstacles)
        d = model.featurizer.field_minima(torch.as_tensor(q), fields, torch.full((len(q),), k))[:, -1].numpy()
        coll = world.in_collision_batch(q)
        assert d[coll].max() < 1.0 / 111 + 0.005
        assert np.median(d[coll]) < 0
        far = np.array([world.clearance(x) > 0.02 for x in q[~coll][:300]])
        assert d[~coll][:300][far].min() > 0
        hits, clear = hits + coll.sum(), clear + far.sum()
    assert hits > 20 and clear > 100


def test_vision_model_is_differentiable_in_the_action(widowx):
    from hybridmp.scenarios import vision_workspaces
    from training.reward_model import TransitionModel, image_fields

    model = TransitionModel(widowx, RewardModelConfig(scenario="vision", encoder="joint"))
    ws = vision_workspaces(2, robot=widowx, seed=5)
    images = np.stack([w.image() for w in ws])
    fields = image_fields(images)
    index = torch.tensor([0, 1, 1])
    emb = model.embed(torch.as_tensor(images))[index]
    action = torch.full((3, 4), 0.0125, requires_grad=True)
    model.p_free(torch.full((3, 2), 0.2), torch.zeros(3, 4), action, emb, fields, index).sum().backward()
    assert torch.isfinite(action.grad).all() and action.grad.abs().sum() > 0
    with pytest.raises(ValueError, match="field features need"):
        model.p_free(torch.full((3, 2), 0.2), torch.zeros(3, 4), action, emb)


def test_transition_cache_is_reused_and_rejected_when_stale(tmp_path, caplog):
    import logging

    from hybridmp.robot import RobotModel
    from training.transitions import data_path as _data_path

    config = RewardModelConfig(scenario="simple", transitions=3000, holdout=1000, steps=5, reward_steps=2,
                               batch_size=300, log_every=1000)
    _, first = train(config, data_cache=tmp_path)
    robot = RobotModel.from_name("widowx")
    path = _data_path(tmp_path, config, robot)
    assert path.exists() and not list(tmp_path.glob("*.tmp*"))
    with caplog.at_level(logging.INFO, logger="training.reward_model"):
        _, again = train(config, data_cache=tmp_path)
    assert "loaded the transitions" in caplog.text
    assert again["train_workspaces"]["confusion"] == first["train_workspaces"]["confusion"]
    # other collection settings use another file; a corrupt file is collected again, with a warning
    other = dataclasses.replace(config, seed=1)
    assert _data_path(tmp_path, other, robot) != path
    assert _data_path(tmp_path, config, RobotModel.from_name("planar2")) != path
    path.write_bytes(path.read_bytes()[:100])
    caplog.clear()
    with caplog.at_level(logging.INFO, logger="training.reward_model"):
        train(config, data_cache=tmp_path)
    assert "ignoring unreadable transition cache" in caplog.text
    assert "loaded the transitions" not in caplog.text


def test_near_contact_starts_are_valid_and_collide_more_often(widowx, hard_world):
    from training.env import EnvConfig, step_transitions
    from training.transitions import _near_contact_samples, _valid_samples

    rng = np.random.default_rng(2)
    near = _near_contact_samples(hard_world, 1500, rng, 0.05)
    uniform = _valid_samples(hard_world, 1500, rng)
    assert near.shape == (1500, 4) and hard_world.is_valid_batch(near).all()

    def collision_share(q):
        d = rng.normal(size=q.shape)
        a = 0.025 * d / np.linalg.norm(d, axis=1, keepdims=True)
        _, cls, _, _ = step_transitions(hard_world, q, a, np.zeros((len(q), 2)), EnvConfig())
        return (cls == COLLISION).mean()

    assert collision_share(near) > 3 * collision_share(uniform) and collision_share(near) > 0.1


@pytest.mark.parametrize("scenario", ["simple", "hard", "vision"])
def test_shipped_weights_load_with_their_config_and_metrics(scenario):
    import json

    from training.reward_model import WEIGHTS_DIR

    model = load(WEIGHTS_DIR / f"reward_{scenario}.pt")
    meta = json.loads((WEIGHTS_DIR / f"reward_{scenario}.json").read_text())
    assert meta["config"]["scenario"] == scenario and meta["config"]["seed"] == 0
    m = meta["metrics"]["unseen_workspaces" if scenario == "vision" else "train_workspaces"]
    assert m["n"] >= 50_000 and m["goal_recall"] > 0.9
    assert model.featurizer.n_out == model.n_in


def test_shipped_hard_model_classifies_fresh_transitions(widowx, hard_world):
    """The shipped hard model on 4,000 fresh transitions from the training sampler (seed 7)."""
    from training.env import EnvConfig
    from training.reward_model import WEIGHTS_DIR, evaluate
    from training.transitions import collect_transitions

    model = load(WEIGHTS_DIR / "reward_hard.pt")
    data = collect_transitions([hard_world], np.arange(1), 4000, np.random.default_rng(7), env=EnvConfig(),
                               near_goal_fraction=0.5, near_goal_radius=0.08, near_contact_fraction=0.5,
                               near_contact=0.05)
    m = evaluate(model, data)
    assert m["collision_count"] > 200 and m["goal_count"] > 200
    assert m["collision_recall"] > 0.9 and m["goal_recall"] > 0.9 and m["free_precision"] > 0.98


def test_loading_zeroes_subnormal_weights(widowx):
    """Weight decay leaves some first-layer weights at ~1e-40 (the shipped models have hundreds);
    they add nothing representable but make CPU matrix products several times slower."""
    from training.reward_model import WEIGHTS_DIR, TransitionModel

    tiny = torch.finfo(torch.float32).tiny
    model = load(WEIGHTS_DIR / "reward_hard.pt")
    for p in model.parameters():
        assert not ((p.abs() < tiny) & (p != 0)).any()
    fresh = TransitionModel(widowx, RewardModelConfig(scenario="hard"))
    state = fresh.state_dict()
    state["classifier.0.weight"][0, :3] = torch.tensor([1e-40, -3e-39, 0.5])
    fresh.load_state_dict(state)
    assert fresh.classifier[0].weight[0, :3].tolist() == [0.0, 0.0, 0.5]


# ---------------------------------------------------------------------------- where runs write
def _weights_state():
    from training.reward_model import WEIGHTS_DIR

    return {p.name: (p.stat().st_mtime_ns, p.stat().st_size) for p in WEIGHTS_DIR.iterdir()}


def test_default_output_is_a_run_directory_never_the_shipped_weights(tmp_path, monkeypatch):
    from pathlib import Path

    from training.reward_model import WEIGHTS_DIR, default_out_dir

    root = Path(__file__).resolve().parents[2]
    for cwd in (tmp_path, root, root / "training"):
        monkeypatch.chdir(cwd)
        for scenario in ("simple", "hard", "vision"):
            out = default_out_dir(scenario).resolve()
            assert out == cwd.resolve() / "runs" / f"reward_{scenario}"
            assert not out.is_relative_to(WEIGHTS_DIR.resolve())


def test_cli_trains_into_runs_and_refuses_the_weights_folder(tmp_path, monkeypatch):
    from training.reward_model import WEIGHTS_DIR, main

    before = _weights_state()
    tiny = ["--scenario", "hard", "--transitions", "600", "--holdout", "200", "--steps", "2",
            "--reward-steps", "1", "--batch-size", "100"]
    monkeypatch.chdir(tmp_path)
    main(tiny)
    assert (tmp_path / "runs" / "reward_hard" / "reward_hard.pt").is_file()
    assert (tmp_path / "runs" / "reward_hard" / "reward_hard.json").is_file()
    # an explicit --out into the shipped weights, or a default that would land there, is refused
    for cwd, extra in ((tmp_path, ["--out", str(WEIGHTS_DIR)]), (tmp_path, ["--out", str(WEIGHTS_DIR / "x")]),
                       (WEIGHTS_DIR, [])):
        monkeypatch.chdir(cwd)
        with pytest.raises(SystemExit):
            main(tiny + extra)
    assert _weights_state() == before
