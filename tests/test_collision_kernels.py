"""The compiled collision core against FCL, on the real WidowX and on a robot with every
primitive kind. ``HYBRIDMP_AUDIT_SCALE`` multiplies the sample counts (``benchmarks/soundness.py``
runs the full-size study: a million configurations, 100,000 near-contact segments)."""

from __future__ import annotations

import os

import numpy as np
import pytest
import trimesh

from hybridmp import collision_kernels as ck
from hybridmp.collision import CollisionWorld, WorldGroup
from hybridmp.collision_audit import audit
from hybridmp.errors import InvalidConfigurationError, InvalidObstacleError, InvalidOptionError
from hybridmp.geometry import Box, MeshObstacle
from hybridmp.robot import RobotModel
from hybridmp.scenarios import fixed_workspace, vision_workspaces

SCALE = float(os.environ.get("HYBRIDMP_AUDIT_SCALE", "1"))


def _n(base: int) -> int:
    return max(int(base * SCALE), 1)


def test_primitive_poses_match_numpy_kinematics(hard_world, rng):
    q = hard_world.robot.random_configurations(200, rng)
    R, t = ck.primitive_poses_batch(q, hard_world.pair_table.ft, hard_world.pair_table.it)
    R2, t2 = hard_world.primitive_poses(q)
    np.testing.assert_allclose(R, R2, atol=1e-12)
    np.testing.assert_allclose(t, t2, atol=1e-12)


@pytest.mark.parametrize("name", ["simple", "hard"])
def test_compiled_agrees_with_fcl_on_the_paper_workspaces(widowx, name):
    world = CollisionWorld(widowx, fixed_workspace(name).obstacles)
    assert world.backend == "compiled"
    report = audit(world, states=_n(40_000), segments=_n(3_000), rng=np.random.default_rng(7))
    assert report.state_disagreements == 0
    assert report.unexplained_disagreements == 0 and report.unsound == 0, report
    # Near contact the compiled check is not more conservative than FCL's (true cylinders).
    assert report.compiled_accepted >= 0.97 * report.fcl_accepted
    assert report.compiled_accepted > 0.03 * report.segments  # the draw has grazing segments


def test_compiled_agrees_with_fcl_in_50_vision_workspaces(widowx):
    spaces = vision_workspaces(robot=widowx)[:50]
    base = CollisionWorld(widowx)
    rng = np.random.default_rng(11)
    disagreements = unexplained = unsound = accepted = 0
    for ws in spaces:
        report = audit(base.with_obstacles(ws.obstacles), states=_n(1_000), segments=_n(60), rng=rng,
                       boundary_states=_n(40))
        disagreements += report.state_disagreements
        unexplained += report.unexplained_disagreements
        unsound += report.unsound
        accepted += report.compiled_accepted
    assert disagreements == 0 and unexplained == 0 and unsound == 0
    assert accepted > 0


def _write_mixed_robot(tmp_path) -> RobotModel:
    """A 3-joint arm whose links are a cylinder, a sphere, a box and a convex mesh."""
    mesh = trimesh.creation.icosphere(subdivisions=1, radius=0.03)
    mesh.apply_scale((1.0, 0.6, 1.4))
    mesh.export(tmp_path / "tip.stl")
    urdf = f"""<?xml version="1.0"?>
<robot name="mixed">
  <link name="base"><collision><origin xyz="0 0 0.02"/><geometry><cylinder radius="0.08" length="0.04"/></geometry></collision></link>
  <link name="upper"><collision><origin xyz="0 0 0.1"/><geometry><cylinder radius="0.02" length="0.2"/></geometry></collision>
    <collision><origin xyz="0 0 0.2"/><geometry><sphere radius="0.03"/></geometry></collision></link>
  <link name="fore"><collision><origin xyz="0 0 0.08"/><geometry><box size="0.03 0.03 0.16"/></geometry></collision></link>
  <link name="tip"><collision><origin xyz="0 0 0.04"/><geometry><mesh filename="{tmp_path / 'tip.stl'}"/></geometry></collision></link>
  <joint name="j1" type="revolute"><parent link="base"/><child link="upper"/><origin xyz="0 0 0.05"/>
    <axis xyz="0 1 0"/><limit lower="-2.5" upper="2.5" effort="1" velocity="1"/></joint>
  <joint name="j2" type="revolute"><parent link="upper"/><child link="fore"/><origin xyz="0 0 0.2"/>
    <axis xyz="0 1 0"/><limit lower="-2.8" upper="2.8" effort="1" velocity="1"/></joint>
  <joint name="j3" type="revolute"><parent link="fore"/><child link="tip"/><origin xyz="0 0 0.16"/>
    <axis xyz="1 0 0"/><limit lower="-2.8" upper="2.8" effort="1" velocity="1"/></joint>
</robot>"""
    path = tmp_path / "mixed.urdf"
    path.write_text(urdf)
    return RobotModel(path)


def test_every_primitive_kind_agrees_with_fcl(tmp_path):
    robot = _write_mixed_robot(tmp_path)
    boxes = [Box(center=(0.15, 0.0, 0.25), size=(0.08, 0.3, 0.05), rpy=(0.0, 0.4, 0.0)),
             Box(center=(-0.12, 0.05, 0.1), size=(0.05, 0.05, 0.2), rpy=(0.3, 0.0, 0.2))]
    world = CollisionWorld(robot, boxes)
    kinds = {g["kind"] for g in world.primitive_geometry()}
    assert kinds == {"box", "cylinder", "sphere", "mesh"}
    report = audit(world, states=_n(20_000), segments=_n(2_000), rng=np.random.default_rng(3))
    # Curved pairs: GJK reports contact within the tolerance (each such case is checked).
    assert report.state_disagreements <= 1e-3 * report.states
    assert report.unexplained_disagreements == 0 and report.unsound == 0, report
    assert report.compiled_accepted >= 0.97 * report.fcl_accepted


def test_mesh_obstacles_use_fcl(widowx):
    box = trimesh.creation.box(extents=(0.1, 0.1, 0.1))
    box.apply_translation((0.2, 0.0, 0.3))
    world = CollisionWorld(widowx, [MeshObstacle(box)])
    assert world.backend == "fcl"
    assert world.with_obstacles(fixed_workspace("hard").obstacles).backend == "compiled"
    with pytest.raises(InvalidObstacleError, match="box obstacles only"):
        CollisionWorld(widowx, [MeshObstacle(box)], backend="compiled")
    with pytest.raises(InvalidOptionError, match="backend"):
        CollisionWorld(widowx, backend="gpu")
    # The mesh world still answers like a box world with the same box.
    same = CollisionWorld(widowx, [Box(center=(0.2, 0.0, 0.3), size=(0.1, 0.1, 0.1))])
    q = widowx.random_configurations(500, np.random.default_rng(0))
    np.testing.assert_array_equal(world.is_valid_batch(q), same.is_valid_batch(q))


def test_bad_input_keeps_its_errors(hard_world):
    nan = np.array([0.0, np.nan, 0.0, 0.0])
    for call in (lambda: hard_world.is_valid(nan), lambda: hard_world.is_valid_batch(nan[None]),
                 lambda: hard_world.is_motion_valid(np.zeros(4), nan),
                 lambda: hard_world.is_motion_valid_batch(np.zeros((1, 4)), nan[None])):
        with pytest.raises(InvalidConfigurationError, match="NaN"):
            call()
    with pytest.raises(InvalidConfigurationError, match="shape"):
        hard_world.is_valid(np.zeros(3))
    with pytest.raises(InvalidConfigurationError, match="shape"):
        hard_world.is_motion_valid(np.zeros(4), np.zeros(5))
    beyond = np.array([0.0, 3.0, 0.0, 0.0])
    assert not hard_world.is_valid(beyond)
    assert not hard_world.is_motion_valid(np.zeros(4), beyond)
    assert hard_world.is_valid([0, 0, 0, 0])  # lists and ints are converted


def test_world_group_matches_each_world(widowx, rng):
    spaces = vision_workspaces(robot=widowx)[:6]
    base = CollisionWorld(widowx)
    worlds = [base.with_obstacles(ws.obstacles) for ws in spaces]
    group = WorldGroup(worlds)
    q0 = widowx.random_configurations(600, rng)
    q1 = np.clip(q0 + rng.normal(scale=0.2, size=q0.shape), widowx.lower, widowx.upper)
    idx = rng.integers(0, len(worlds), 600)
    got = group.is_motion_valid_batch(idx, q0, q1)
    want = np.array([worlds[i].is_motion_valid(a, b) for i, a, b in zip(idx, q0, q1)])
    np.testing.assert_array_equal(got, want)
    fcl_group = WorldGroup([w.with_backend("fcl") for w in worlds])
    assert (fcl_group.is_motion_valid_batch(idx, q0, q1) == got).mean() > 0.99
    assert 0.1 < got.mean() < 0.95


def test_counter_counts_compiled_work(hard_world, rng):
    world = hard_world.with_obstacles(hard_world.obstacles)
    q = world.robot.random_configurations(50, rng)
    world.is_valid_batch(q)
    world.is_valid(q[0])
    world.is_motion_valid_batch(q[:10], q[10:20])
    c = world.counter
    assert c.state_checks == 51 and c.motion_checks == 10
    assert c.motion_iterations >= 1 and c.narrowphase >= 1


def test_the_backend_follows_the_environment_when_left_out(widowx, monkeypatch):
    boxes = fixed_workspace("hard").obstacles
    monkeypatch.setenv("HYBRIDMP_COLLISION_BACKEND", "fcl")
    assert CollisionWorld(widowx, boxes).backend == "fcl"
    assert CollisionWorld(widowx, boxes, backend="compiled").backend == "compiled"  # an argument wins
    monkeypatch.setenv("HYBRIDMP_COLLISION_BACKEND", "cuda")
    with pytest.raises(InvalidOptionError, match="backend"):
        CollisionWorld(widowx, boxes)


def test_planner_plans_on_either_backend(widowx):
    import hybridmp as hm

    ws = fixed_workspace("hard")
    start = np.array([0.5693929210795694, -0.6540034252118089, -0.351141950182444, -0.08784361061409074])
    goal = hm.EndEffectorGoal((-0.2093853771586882, 0.34598238160352196))  # hard test query 0
    paths = {}
    for backend in ("compiled", "fcl"):
        planner = hm.Planner("widowx", policy=None, collision_backend=backend)
        res = planner.plan(start, goal, ws.obstacles, timeout=10.0)
        assert res.success, res.reason
        assert planner.world(ws.obstacles).backend == backend
        paths[backend] = res.path
    # Each path passes the other backend's certified check too.
    for backend, path in paths.items():
        other = "fcl" if backend == "compiled" else "compiled"
        world = CollisionWorld(widowx, ws.obstacles, backend=other)
        assert world.path_is_valid(path)
