"""The shipped DDPG-MP policies: they load from hybridmp alone and solve shipped test queries."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from hybridmp.collision import CollisionWorld
from hybridmp.mdp import MDPConfig
from hybridmp.networks import WEIGHTS_DIR, load_policy, shipped_policies
from hybridmp.nmp import NumpyActor, certify, rollout
from hybridmp.robot import robot_record
from hybridmp.scenarios import fixed_workspace

DATA = Path(__file__).resolve().parents[1] / "training" / "data"
SHIPPED = ("simple", "hard")


def _queries(scenario: str, n: int):
    z = np.load(DATA / f"queries-{scenario}.npz", allow_pickle=False)
    return z["test__starts"][:n], z["test__goals"][:n], z["test__expert_steps"][:n]


def test_the_shipped_policies_have_model_cards():
    assert set(SHIPPED) | {"vision", "vision_ddpgmp"} <= set(shipped_policies())
    for name in shipped_policies():
        card = (WEIGHTS_DIR / f"policy_{name}.md").read_text()
        assert "command" in card and "validation success" in card and "seed" in card


def test_policies_load_without_the_training_package():
    code = ("import sys, hybridmp.networks as n\n"
            "p = [n.load_policy(n.shipped_policy_path(k)) for k in n.shipped_policies()]\n"
            "assert 'training' not in sys.modules, 'training was imported'\n"
            "print(len(p))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd="/", check=True)
    assert int(out.stdout.strip()) >= len(SHIPPED) + 1


@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_policy_solves_its_test_queries(name, widowx):
    pol = load_policy(WEIGHTS_DIR / f"policy_{name}.pt", robot_record=robot_record(widowx))
    assert pol.scenario == name
    mdp = MDPConfig(**pol.mdp)
    world = CollisionWorld(widowx, fixed_workspace(name).obstacles)
    starts, goals, expert_steps = _queries(name, 40)
    caps = [mdp.episode_cap(int(s)) for s in expert_steps]
    res = rollout(NumpyActor(pol.actor), widowx, starts, goals, mdp=mdp, max_steps=np.array(caps))
    solved = res.reached & (certify(world, res) < 0)
    recorded = pol.info["test_success"]
    # the first 40 of the 200 test queries: within a few queries of the recorded test success
    assert solved.mean() >= recorded - 0.15, (solved.mean(), recorded)
    for i in np.flatnonzero(solved):  # a solved path really is a valid plan
        p = res.path(i)
        assert np.array_equal(p[0], starts[i])
        assert np.linalg.norm(widowx.task_position(p[-1]) - goals[i]) <= mdp.goal_tolerance
        assert widowx.within_limits(p).all() and world.path_is_valid(p)
    assert json.loads(json.dumps(pol.info))  # plain data

def test_the_vision_policy_plans_among_unseen_boxes_from_hybridmp_alone(widowx):
    """The shipped image policy: loaded by hybridmp alone, it embeds each held-out workspace's
    boxes itself (as a user's boxes) and solves a share of the first 40 planned vision test
    queries (workspaces 800-999, never trained on) near its recorded test success; each solved
    path is a valid plan; and policy="auto" picks it for those boxes."""
    from hybridmp import EndEffectorGoal, Planner
    from hybridmp.policy import load
    from hybridmp.scenarios import VISION_WORKSPACE_SEED, vision_workspaces
    from hybridmp.shield import shield_for

    pol = load("vision", widowx)
    assert pol.image and pol.scenario == "vision" and pol.workspace is None
    z = np.load(DATA / "queries-vision.npz", allow_pickle=False)
    starts, goals = z["test__starts"][:40], z["test__goals"][:40]
    ws, steps = z["test__workspace"][:40], z["test__expert_steps"][:40]
    assert ((ws >= 800) & (ws < 1000)).all()
    family = vision_workspaces(1000, robot=widowx, seed=VISION_WORKSPACE_SEED)
    mdp = pol.mdp
    solved = np.zeros(40, bool)
    for i in range(40):
        boxes = family[int(ws[i])].obstacles
        world = CollisionWorld(widowx, boxes)
        # as its recorded test success was measured: through the shield when the file says so
        shield = shield_for(world, pol.info["test_shield"]) if pol.info.get("test_shield") else None
        res = rollout(pol.actor, widowx, starts[i:i + 1], goals[i:i + 1], mdp=mdp,
                      max_steps=np.array([mdp.episode_cap(int(steps[i]))]), embedding=pol.embedding(boxes),
                      shield=shield)
        solved[i] = bool(res.reached[0] and certify(world, res)[0] < 0)
        if solved[i]:
            p = res.path(0)
            assert np.array_equal(p[0], starts[i]) and widowx.within_limits(p).all() and world.path_is_valid(p)
            assert np.linalg.norm(widowx.task_position(p[-1]) - goals[i]) <= mdp.goal_tolerance
    recorded = pol.info["test_success"]
    assert solved.mean() >= recorded - 0.15, (solved.mean(), recorded)
    i = int(np.flatnonzero(solved)[0])
    res = Planner("widowx").plan(starts[i], EndEffectorGoal(tuple(goals[i])), family[int(ws[i])].obstacles)
    assert res.success and res.extra["policy"] == "vision" and res.source == "nmp"


def test_image_policies_render_each_workspace_once(widowx, monkeypatch):
    """The vision policy and its second opinions render the boxes' occupancy image once for all
    of them (whatever view each reads); policies with the same view get the same embedding, and
    every local view starts with the same grid view."""
    import hybridmp.scenarios as scenarios
    from hybridmp.policy import load
    from hybridmp.scenarios import vision_workspaces

    monkeypatch.setattr("hybridmp.policy._VIEWS", {})  # (earlier tests may have seen this workspace)
    monkeypatch.setattr("hybridmp.policy._IMAGES", {})
    images = []
    render = scenarios.occupancy_image
    monkeypatch.setattr(scenarios, "occupancy_image", lambda obs: images.append(obs) or render(obs))
    pols = [load(n, widowx) for n in ("vision", "vision_alt1", "vision_alt2")]
    boxes = vision_workspaces()[901].obstacles
    embeddings = [p.embedding(boxes) for p in pols]
    assert len(images) == 1
    views = [p.network.config.view for p in pols]
    for p, e in zip(pols[1:], embeddings[1:]):
        if p.network.config.view == views[0]:
            np.testing.assert_array_equal(e, embeddings[0])
        np.testing.assert_array_equal(e[0, :242], embeddings[0][0, :242])
    np.testing.assert_array_equal(embeddings[2], embeddings[1])  # the two second opinions: one view


def test_a_box_local_policy_is_not_able_for_meshes_and_another_image_policy_is(tmp_path):
    """able(): an image policy that reads boxes only is left out for a mesh (or too many boxes),
    so the next image policy (one that renders the mesh into its image) is chosen."""
    import torch
    import trimesh

    import hybridmp as hm
    from hybridmp.policy import able, choose, load
    from hybridmp.robot import resolve_robot

    robot = resolve_robot("widowx")
    vision = load("vision", robot)
    blob = torch.load(vision.path, map_location="cpu", weights_only=True)
    view = blob["network"]["view"]
    blob["network"] = {**blob["network"], "view": "sdf-local" if view == "box-local" else "box-local",
                       "local_boxes": 0 if view == "box-local" else 8}
    torch.save(blob, tmp_path / "other.pt")
    other = load(str(tmp_path / "other.pt"), robot)
    box_policy, field_policy = (vision, other) if view == "box-local" else (other, vision)
    boxes = [hm.Box((0.3, 0.0, 0.15), (0.05, 0.02, 0.05))]
    mesh = trimesh.creation.box((0.05, 0.02, 0.05))
    mesh.apply_translation((0.3, 0.0, 0.15))
    assert [p.name for p in able([box_policy, field_policy], boxes)] == [box_policy.name, field_policy.name]
    assert able([box_policy, field_policy], [hm.MeshObstacle(mesh)]) == [field_policy]
    assert choose([box_policy, field_policy], [hm.MeshObstacle(mesh)]) is field_policy
    nine = [hm.Box((-0.4 + 0.09 * i, 0.0, 0.45), (0.02, 0.02, 0.02)) for i in range(9)]
    assert able([box_policy, field_policy], nine) == [field_policy]


def test_auto_ranks_the_image_policies_by_their_measured_success(widowx):
    """``"auto"``'s candidates: the fixed-workspace policies, then the image policies best first
    by the validation success their files record, so the best one is chosen among a user's boxes
    and the second opinions roll out in that order."""
    from hybridmp.policy import choose, measured_success, shipped_for

    pols = shipped_for(widowx)
    image = [p for p in pols if p.image]
    assert len(image) >= 2 and all(not p.image for p in pols[: len(pols) - len(image)])
    scores = [measured_success(p) for p in image]
    assert scores == sorted(scores, reverse=True) and scores[0] > scores[-1] > 0.5
    assert choose(pols, fixed_workspace("hard").obstacles).name == "hard"
    assert choose(pols, [b for b in fixed_workspace("hard").obstacles][:2]) is image[0]


def test_save_atomically_replaces_whole_files_only(tmp_path, monkeypatch):
    """Policy files and training checkpoints are written through ``save_atomically``: the file
    appears whole, and a write that fails leaves the previous file as it was (and no stray
    temporary file is read as one)."""
    import torch

    from hybridmp.networks import save_atomically

    path = save_atomically({"a": torch.arange(3)}, tmp_path / "sub" / "x.pt")
    assert path == tmp_path / "sub" / "x.pt" and torch.load(path)["a"].tolist() == [0, 1, 2]

    def broken(obj, f):
        open(f, "wb").write(b"half")
        raise OSError("disk full")

    monkeypatch.setattr(torch, "save", broken)
    with pytest.raises(OSError, match="disk full"):
        save_atomically({"a": torch.arange(5)}, path)
    monkeypatch.undo()
    assert torch.load(path)["a"].tolist() == [0, 1, 2]
