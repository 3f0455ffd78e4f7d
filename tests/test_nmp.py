"""hybridmp.mdp, hybridmp.networks (policy files) and hybridmp.nmp (rollout + certification)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from hybridmp.collision import CollisionWorld
from hybridmp.geometry import Box
from hybridmp.mdp import (
    COLLISION,
    FREE,
    GOAL,
    MDPConfig,
    next_joints,
    next_joints_torch,
    normalize,
    rewards,
)
from hybridmp.networks import (
    Actor,
    NetworkConfig,
    PolicyFileError,
    load_policy,
    observation_scaling,
    save_policy,
)
from hybridmp.nmp import NumpyActor, Rollout, attempts, certify, extend, rollout, rollout_one, shortcut

SMALL = NetworkConfig(actor_hidden=(16, 16))


def _actor(robot, seed=0, config=SMALL):
    off, scale = observation_scaling(robot)
    torch.manual_seed(seed)
    return Actor(off, scale, robot.dof, config).eval()


def _record(robot):
    import hashlib

    return {"name": robot.name, "urdf_sha256": hashlib.sha256(robot.urdf_path.read_bytes()).hexdigest()}


def test_step_normalises_clips_and_penalises_in_steps(widowx):
    q = np.zeros((3, 4))
    q[1, 0] = widowx.upper[0] - 0.01
    d = np.array([[3.0, 0, 0, 0], [1.0, 0, 0, 0], [0, 0, 0, 0]])
    q1, trunc = next_joints(q, d, widowx.lower, widowx.upper, 0.025)
    np.testing.assert_allclose(q1[0], [0.025, 0, 0, 0])
    assert q1[1, 0] == widowx.upper[0] and trunc[1] == pytest.approx(0.015)
    np.testing.assert_array_equal(q1[2], q[2])  # a zero action does not move
    np.testing.assert_allclose(normalize(d)[0], [1, 0, 0, 0])
    r = rewards(np.array([FREE, GOAL, COLLISION]), np.array([0.0, 0.025, 0.0]), MDPConfig())
    np.testing.assert_allclose(r, [-0.01, 1.0 - 0.05, -1.0])  # 0.05 per step length truncated
    qt, tt = next_joints_torch(torch.tensor(q), torch.tensor(normalize(d)), torch.tensor(widowx.lower),
                               torch.tensor(widowx.upper), 0.025)
    np.testing.assert_allclose(qt.numpy(), q1)
    np.testing.assert_allclose(tt.numpy(), trunc, atol=1e-9)


def test_numpy_actor_matches_the_torch_actor(widowx, rng):
    actor = _actor(widowx)
    obs = np.concatenate([widowx.random_configurations(50, rng), rng.uniform(-0.3, 0.3, (50, 2))], 1)
    with torch.no_grad():
        ref, _ = actor(torch.as_tensor(obs, dtype=torch.float32))
    np.testing.assert_allclose(NumpyActor(actor)(obs), ref.numpy(), atol=1e-5)
    np.testing.assert_allclose(np.linalg.norm(NumpyActor(actor)(obs), axis=1), 1.0)


def test_rollout_steps_like_the_mdp_and_stops_at_the_goal(widowx, rng):
    actor = NumpyActor(_actor(widowx))
    starts = widowx.random_configurations(6, rng)
    # goal = where the policy's own 5th step lands: reached after exactly 5 steps
    probe = rollout(actor, widowx, starts, np.full((6, 2), 9.0), max_steps=5)
    goals = widowx.task_position(probe.paths[:, 5])
    res = rollout(actor, widowx, starts, goals, max_steps=50)
    assert res.reached.all() and (res.steps <= 5).all()
    for i in range(6):
        p = res.path(i)
        np.testing.assert_allclose(p, probe.paths[i, : len(p)])
        steps = np.linalg.norm(np.diff(p, axis=0), axis=1)
        assert np.all(steps <= 0.025 + 1e-12)
    capped = rollout(actor, widowx, starts, np.full((6, 2), 9.0), max_steps=np.array([0, 1, 2, 3, 4, 5]))
    np.testing.assert_array_equal(capped.steps, [0, 1, 2, 3, 4, 5])
    assert not capped.reached.any()


def test_certify_finds_the_first_blocked_segment(widowx):
    q0 = np.array([0.0, 0.0, 0.0, 0.0])
    path = q0 + np.outer(np.arange(41), [0.025, 0.0, 0.0, 0.0])[None]  # joint_2 sweeps 1 rad
    res = Rollout(path, np.array([40]), np.array([True]))
    free = CollisionWorld(widowx)
    assert certify(free, res)[0] == -1
    # a thin box the arm sweeps through between two waypoints
    mid = widowx.link_pose(path[0, 20], "forearm_link")[:3, 3]
    blocked = CollisionWorld(widowx, [Box(center=tuple(mid), size=(0.005, 0.2, 0.005))])
    first = certify(blocked, res)[0]
    assert 0 <= first <= 20
    assert not blocked.is_motion_valid(path[0, first], path[0, first + 1])
    assert all(blocked.is_motion_valid(path[0, t], path[0, t + 1]) for t in range(first))


def test_policy_file_round_trip_and_errors(widowx, planar2, tmp_path):
    actor = _actor(widowx, seed=3)
    path = save_policy(tmp_path / "p.pt", actor, mdp={"step_size": 0.025}, robot=_record(widowx), scenario="hard",
                       info={"seed": 3})
    blob = torch.load(path, weights_only=True)  # plain data and tensors only
    assert blob["format"] == "hybridmp.policy/1"
    pol = load_policy(path, robot_record=_record(widowx))
    obs = torch.zeros(2, 6)
    torch.testing.assert_close(pol.actor(obs)[0], actor(obs)[0])
    assert pol.scenario == "hard" and pol.info == {"seed": 3} and pol.network == SMALL
    with pytest.raises(PolicyFileError, match="trained for robot 'widowx'.*'planar2'"):
        load_policy(path, robot_record=_record(planar2))
    with pytest.raises(PolicyFileError, match="does not exist"):
        load_policy(tmp_path / "missing.pt")
    (tmp_path / "bad.pt").write_bytes(b"not a torch file")
    with pytest.raises(PolicyFileError, match="not a readable policy file"):
        load_policy(tmp_path / "bad.pt")
    torch.save({"format": "something/else"}, tmp_path / "other.pt")
    with pytest.raises(PolicyFileError, match="format"):
        load_policy(tmp_path / "other.pt")
    truncated = tmp_path / "trunc.pt"
    truncated.write_bytes(path.read_bytes()[:200])
    with pytest.raises(PolicyFileError):
        load_policy(truncated)


def test_single_rollout_is_the_batched_one_bit_for_bit(widowx, rng):
    """rollout_one (chunked certification, FK skipped out of reach) = rollout + certify."""
    actor = NumpyActor(_actor(widowx, seed=3))
    world = CollisionWorld(widowx, [Box((0.15, 0.0, 0.25), (0.05, 0.1, 0.05)), Box((-0.2, 0.0, 0.2), (0.1, 0.1, 0.05))])
    starts = widowx.random_configurations(40, rng)
    starts = starts[world.is_valid_batch(starts)][:12]
    goals = np.vstack([widowx.task_position(starts[::-1][:6]), rng.uniform(-0.3, 0.3, (len(starts) - 6, 2))])
    for tol in (0.04, 0.01, 1e-3):
        batch = attempts(res := rollout(actor, widowx, starts, goals, max_steps=120, tolerance=tol),
                         certify(world, res))
        kinds = {(b.reached, b.first_invalid >= 0) for b in batch}
        assert (True, False) in kinds and (False, True) in kinds, kinds  # goals reached and collisions, both
        _agree(actor, world, starts, goals, batch, tol)


def _agree(actor, world, starts, goals, batch, tol):
    for s, g, b in zip(starts, goals, batch):
        for chunk in (1, 7, 64):
            one = rollout_one(actor, world, s, g, tolerance=tol, max_steps=120, chunk=chunk)
            assert (one.reached, one.first_invalid) == (b.reached, b.first_invalid)
            np.testing.assert_array_equal(one.certified, b.certified)
            if b.first_invalid < 0:
                np.testing.assert_array_equal(one.path, b.path)
        path, reached = extend(actor, world.robot, s, g, tolerance=tol, max_steps=120)  # no checks: all of it
        assert reached == b.reached
        np.testing.assert_array_equal(path, b.path)


def test_task_point_and_speed_bound(widowx, planar2, rng):
    for robot in (widowx, planar2):
        q = robot.random_configurations(200, rng)
        np.testing.assert_array_equal(np.array([robot.task_point(x) for x in q]), robot.task_position(q))
        dq = rng.normal(size=q.shape)
        dq *= 0.025 / np.linalg.norm(dq, axis=1, keepdims=True)
        moved = np.linalg.norm(robot.task_position(q + dq) - robot.task_position(q), axis=1)
        assert np.all(moved <= robot.ee_speed_bound() * 0.025 + 1e-12)
        assert moved.max() > 0.5 * robot.ee_speed_bound() * 0.025  # and not uselessly loose


def test_shortcut_keeps_the_ends_and_certifies_every_jump(widowx):
    world = CollisionWorld(widowx, [Box((0.0, 0.0, 0.42), (0.3, 0.1, 0.02))])
    path = np.array([0.0, 0.0, 0.0, 0.0]) + np.outer(np.arange(60), [0.025, 0.0, 0.0, 0.0])
    path = np.vstack([path, path[-1] + np.outer(np.arange(1, 40), [0.0, 0.0, 0.025, 0.0])])
    assert np.all(world.is_motion_valid_batch(path[:-1], path[1:]))
    short = shortcut(world, path)
    assert np.array_equal(short[0], path[0]) and np.array_equal(short[-1], path[-1])
    assert 2 <= len(short) < len(path)
    assert np.all(world.is_motion_valid_batch(short[:-1], short[1:]))
