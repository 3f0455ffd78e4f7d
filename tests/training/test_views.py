"""The vision views (``--view sdf-grid``, ``sdf-local``, ``box-local``): the rows the planner computes from a
user's boxes are the ones the trainer computed for the same workspace, and a trained view policy
plans from hybridmp alone."""

from __future__ import annotations

import numpy as np
import pytest
import torch

import hybridmp as hm
from hybridmp.arm_boxes import obstacle_rows
from hybridmp.image_features import sdf_grid_view, signed_distance_field
from hybridmp.networks import Actor, NetworkConfig, PolicyFileError, load_policy, view_inputs
from hybridmp.policy import load as load_policy_for_planning
from hybridmp.robot import resolve_robot
from hybridmp.scenarios import occupancy_image
from training.ddpgmp import Config, Trainer


@pytest.fixture(scope="module", params=["sdf-grid", "sdf-local", "box-local"])
def view_run(request, tmp_path_factory):
    d = tmp_path_factory.mktemp("view") / "run"
    trainer = Trainer(Config(scenario="vision", smoke=True, view=request.param, run_dir=d, progress=False,
                             expert_workers=0))
    trainer.run()
    return trainer, d


def test_the_planner_computes_the_trainers_view_from_the_boxes(view_run):
    trainer, d = view_run
    view = trainer.agent.actor.config.view
    width = 11 * 22 + {"sdf-local": 55 * 111, "box-local": 8 * 7}.get(view, 0)
    assert trainer.images_t.shape == (20, width)
    ws = trainer.setup.worlds
    policy = load_policy_for_planning(d / "best_policy.pt", resolve_robot("widowx"))
    for w in (0, 7, 19):
        from_boxes = policy.embedding(ws[w].obstacles)[0]  # what Planner does with a user's boxes
        np.testing.assert_array_equal(from_boxes, trainer.net_images[w].astype(float))
        from_boxes[:] = 0.0  # the policy keeps recent embeddings: a caller's copy, not the cache
        np.testing.assert_array_equal(policy.embedding(list(ws[w].obstacles))[0], trainer.net_images[w].astype(float))
        np.testing.assert_array_equal(trainer.net_images[w][:242], sdf_grid_view(occupancy_image(ws[w].obstacles)))
        if view == "sdf-local":
            np.testing.assert_array_equal(trainer.net_images[w][242:],
                                          signed_distance_field(occupancy_image(ws[w].obstacles)).ravel())
        if view == "box-local":
            np.testing.assert_array_equal(trainer.net_images[w][242:], obstacle_rows(ws[w].obstacles, 8))


def test_a_view_policy_plans_from_hybridmp_alone(view_run):
    trainer, d = view_run
    pol = load_policy(d / "best_policy.pt")
    assert pol.network.view == trainer.config.view and not any(True for _ in pol.actor.encoder.parameters())
    planner = hm.Planner("widowx", policy=d / "best_policy.pt")
    boxes = [hm.Box((0.3, 0.0, 0.12), (0.05, 0.02, 0.08)), hm.Box((-0.25, 0.0, 0.2), (0.06, 0.02, 0.06))]
    res = planner.plan(np.zeros(4), hm.EndEffectorGoal((0.2, 0.3)), boxes, timeout=5.0)
    assert res.success and "nmp_steps" in res.extra  # the policy ran (OMPL may finish the path)


def test_a_box_local_policy_says_which_obstacles_it_cannot_read(view_run):
    trainer, d = view_run
    if trainer.config.view != "box-local":
        pytest.skip("the box-local view only")
    import trimesh

    from hybridmp.policy import UnrenderableObstacles

    policy = load_policy_for_planning(d / "best_policy.pt", resolve_robot("widowx"))
    nine = [hm.Box((-0.4 + 0.09 * i, 0.0, 0.45), (0.02, 0.02, 0.02)) for i in range(9)]
    with pytest.raises(UnrenderableObstacles, match="9 boxes, and the box-local view reads at most 8"):
        policy.embedding(nine)
    box = trimesh.creation.box((0.05, 0.02, 0.05))
    box.apply_translation((0.3, 0.0, 0.15))
    mesh = hm.MeshObstacle(box)
    with pytest.raises(UnrenderableObstacles, match="obstacle 0 is a MeshObstacle"):
        policy.embedding([mesh])
    # the planner says why and plans with OMPL alone (no other policy that can read them)
    planner = hm.Planner("widowx", policy=d / "best_policy.pt")
    res = planner.plan(np.zeros(4), hm.EndEffectorGoal((0.2, 0.3)), nine, timeout=5.0)
    assert res.success and res.source == "ompl" and "reads at most 8" in res.extra["policy_note"]


def test_the_view_has_the_documented_range_and_rejects_bad_input():
    img = occupancy_image([hm.Box((0.0, 0.0, 0.25), (0.1, 0.02, 0.1))])
    v = sdf_grid_view(img)
    assert v.shape == (242,) and v.dtype == np.float32 and -1.0 <= v.min() < -0.9 and v.max() == 1.0
    with pytest.raises(ValueError, match="does not fit"):
        sdf_grid_view(img, grid=(100, 22))
    config = NetworkConfig(image=True, view="sdf-grid")
    actor = Actor(np.zeros(6, np.float32), np.ones(6, np.float32), 4, config)
    with pytest.raises(ValueError, match="precomputed views"):
        actor.embed(torch.as_tensor(img[None]))  # an image, not its view
    assert view_inputs(config, img[None]).shape == (1, 242)
    with pytest.raises(PolicyFileError, match="unknown image view"):
        NetworkConfig(image=True, view="pixels")


def test_a_frozen_encoder_view_is_computed_once_from_the_pretrained_file(tmp_path):
    from hybridmp.networks import frozen_encoder_view
    from training.view_pretrain import field_target, train

    info = train(40, epochs=1, batch=16, out=tmp_path / "enc", family_check=False)
    path = tmp_path / "enc" / "view_encoder.pt"
    assert info["workspaces"] == 40 and np.isfinite(info["validation_mse"])
    img = occupancy_image([hm.Box((0.0, 0.0, 0.25), (0.1, 0.02, 0.1))])
    t = field_target(img)
    assert t.shape == (22 * 44,) and -1.0 <= t.min() < t.max() <= 1.0
    trainer = Trainer(Config(scenario="vision", smoke=True, view="frozen-encoder", view_encoder=path,
                             run_dir=tmp_path / "run-smoke", progress=False, expert_workers=0))
    views, sha = frozen_encoder_view(trainer.setup.images, path)
    assert views.shape == (20, 512) and trainer.agent.actor.config.view_encoder_sha == sha
    np.testing.assert_array_equal(trainer.net_images, views)  # one table, computed once
    assert not any(True for _ in trainer.agent.actor.encoder.parameters())  # nothing of it trains
    other = tmp_path / "other"
    train(40, epochs=1, batch=16, seed=1, out=other, family_check=False)
    with pytest.raises(PolicyFileError, match="trained on encoder"):
        view_inputs(trainer.agent.actor.config, trainer.setup.images[:2], encoder=other / "view_encoder.pt")
    with pytest.raises(PolicyFileError, match="no pretrained view encoder"):
        view_inputs(trainer.agent.actor.config, trainer.setup.images[:2], encoder=tmp_path / "missing.pt")
    result = trainer.run()
    assert result["episodes"] == 48
