"""The generalisation report's families and queries: every workspace fits the image window,
every kept query is plannable, and only image policies are measured."""

from __future__ import annotations

import numpy as np
import pytest

from hybridmp.collision import CollisionWorld
from hybridmp.networks import shipped_policy_path
from hybridmp.policy import unrenderable
from hybridmp.robot import resolve_robot
from training.ood import VARIANTS, OODConfig, measure, plan_queries, variant_workspaces
from training.scenario import Setup


@pytest.fixture(scope="module")
def robot():
    return resolve_robot("widowx")


def test_every_variant_fits_the_image_window(robot):
    config = OODConfig(workspaces=12)
    for index, (name, options) in enumerate(VARIANTS.items()):
        ws, _ = variant_workspaces(config, index, robot)
        assert len(ws) == 12 and all(not unrenderable(w.obstacles) for w in ws), name
        if "box_counts" in options:
            assert min(len(w.obstacles) for w in ws) >= 6
    again, _ = variant_workspaces(config, 1, robot)
    assert [w.params for w in again] == [w.params for w in variant_workspaces(config, 1, robot)[0]]


def test_kept_queries_are_plannable_with_their_step_caps(robot):
    config = OODConfig(workspaces=3, queries=4, timeout=0.5)
    ws, _ = variant_workspaces(config, 2, robot)
    base = CollisionWorld(robot)
    worlds = [base.with_obstacles(w.obstacles) for w in ws]
    setup = Setup("vision", robot, worlds, np.stack([w.image() for w in ws]), np.arange(3), np.arange(3))
    q = plan_queries(config, 2, setup, np.random.default_rng(0))
    assert len(q["starts"]) == 4 and int(q["drawn"]) >= 4
    assert (q["expert_steps"] > 0).all()
    for s, w in zip(q["starts"], q["workspace"]):
        assert worlds[w].is_valid(s)


def test_only_image_policies_and_known_variants_are_measured(tmp_path):
    with pytest.raises(ValueError, match="not an image policy"):
        measure(shipped_policy_path("hard"), OODConfig(workspaces=2, queries=2), out=tmp_path)
    with pytest.raises(ValueError, match=r"variants \[9, -1\] do not exist"):
        measure(shipped_policy_path("hard"), OODConfig(workspaces=2, queries=2), out=tmp_path, variants=[0, 9, -1])
