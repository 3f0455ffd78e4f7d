"""The planning MDP (training/env.py) on the real WidowX and real FCL: hand-computed rewards,
classes, limit truncation and step caps; a step that tunnels through a thin box between its
ends; batched and single stepping agree."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hybridmp.collision import CollisionWorld, interpolate
from hybridmp.geometry import Box
from hybridmp.scenarios import Workspace, sample_queries, vision_workspaces
from training.env import (
    COLLISION,
    FREE,
    GOAL,
    BatchEnv,
    EnvConfig,
    episode_cap,
    normalize_actions,
    step_transitions,
)
from training.gym_env import MotionPlanningEnv

STEP = 0.025
FAR_GOAL = np.array([-0.45, -0.25])  # reachable box corner, far from every test configuration


def _roomy_config(world, rng, *, clearance=0.05, margin=0.1, fixed=None):
    """A valid configuration at least ``margin`` inside the joint limits with ``clearance``
    metres to everything (``fixed``: {joint index: value} overrides)."""
    robot = world.robot
    for _ in range(5000):
        q = rng.uniform(robot.lower + margin, robot.upper - margin)
        for j, v in (fixed or {}).items():
            q[j] = v
        if world.is_valid(q) and world.clearance(q) >= clearance:
            return q
    raise AssertionError("no roomy configuration found")


def _one_step(world, q0, action, goal, config=None):
    env = BatchEnv([world], config)
    env.reset(q0[None], goal[None])
    obs, rew, term, trunc, info = env.step(np.asarray(action, float)[None])
    return env, obs, rew[0], term[0], trunc[0], info


def test_free_step_moves_exactly_one_step_along_the_action(hard_world):
    robot = hard_world.robot
    q0 = _roomy_config(hard_world, np.random.default_rng(0))
    d = np.array([0.3, -1.2, 0.5, 2.0])
    env, obs, rew, term, trunc, info = _one_step(hard_world, q0, d, FAR_GOAL)
    q1 = env.q[0]
    assert np.linalg.norm(robot.task_position(q1) - FAR_GOAL) > 0.04
    assert info["classes"][0] == FREE
    assert rew == -0.01  # exactly: no limit penalty
    assert not term and not trunc
    assert info["limit_truncation"][0] == 0.0
    assert np.linalg.norm(q1 - q0) == pytest.approx(STEP, abs=1e-15)
    np.testing.assert_allclose((q1 - q0) / STEP, d / np.linalg.norm(d), rtol=0, atol=1e-12)
    np.testing.assert_array_equal(obs["joints"][0], q1)
    np.testing.assert_array_equal(obs["goal"][0], FAR_GOAL)


def test_only_the_direction_of_an_action_matters(hard_world):
    q0 = _roomy_config(hard_world, np.random.default_rng(1))
    d = np.array([-0.7, 0.1, 0.9, -0.4])
    q = [_one_step(hard_world, q0, s * d, FAR_GOAL)[0].q[0] for s in (1e-6, 1.0, 1e3)]
    np.testing.assert_allclose(q[0], q[1], rtol=0, atol=1e-15)
    np.testing.assert_allclose(q[2], q[1], rtol=0, atol=1e-15)
    assert np.linalg.norm(q[1] - q0) == pytest.approx(STEP, abs=1e-15)


def test_zero_action_stays_put_and_costs_a_free_step(hard_world):
    q0 = _roomy_config(hard_world, np.random.default_rng(2))
    env, _obs, rew, term, trunc, info = _one_step(hard_world, q0, np.zeros(4), FAR_GOAL)
    np.testing.assert_array_equal(env.q[0], q0)
    assert info["classes"][0] == FREE and rew == -0.01 and not term and not trunc
    assert info["limit_truncation"][0] == 0.0


def test_one_joint_past_its_limit_is_truncated_and_penalised(hard_world):
    robot = hard_world.robot
    upper = robot.upper[3]
    q0 = _roomy_config(hard_world, np.random.default_rng(3), clearance=0.03, fixed={3: upper - 0.01})
    env, _obs, rew, term, trunc, info = _one_step(hard_world, q0, [0.0, 0.0, 0.0, 1.0], FAR_GOAL)
    overshoot = 0.025 - 0.01  # the step wants upper + 0.015
    assert info["limit_truncation"][0] == pytest.approx(overshoot, abs=1e-12)
    assert rew == pytest.approx(-0.01 - 0.05 * overshoot / 0.025, abs=1e-12)  # the authors' rule: -0.04
    assert env.q[0, 3] == upper  # clipped exactly at the limit
    np.testing.assert_array_equal(env.q[0, :3], q0[:3])
    assert info["classes"][0] == FREE and not term and not trunc


def test_two_joints_past_their_limits(hard_world):
    robot = hard_world.robot
    lo2, hi3 = robot.lower[2], robot.upper[3]
    q0 = _roomy_config(hard_world, np.random.default_rng(4), clearance=0.03,
                       fixed={2: lo2 + 0.004, 3: hi3 - 0.01})
    # direction (0, 0, -0.6, 0.8): joint 2 moves -0.015 (0.011 past), joint 3 +0.02 (0.01 past)
    env, _obs, rew, _term, _trunc, info = _one_step(hard_world, q0, [0.0, 0.0, -3.0, 4.0], FAR_GOAL)
    overshoot = math.hypot(0.011, 0.01)
    assert info["limit_truncation"][0] == pytest.approx(overshoot, abs=1e-12)
    assert rew == pytest.approx(-0.01 - 0.05 * overshoot / 0.025, abs=1e-12)
    assert env.q[0, 2] == lo2 and env.q[0, 3] == hi3
    assert info["classes"][0] == FREE


def test_pushing_against_a_limit_does_not_move(hard_world):
    robot = hard_world.robot
    q0 = _roomy_config(hard_world, np.random.default_rng(5), clearance=0.03, fixed={0: robot.lower[0]})
    env, _obs, rew, _term, _trunc, info = _one_step(hard_world, q0, [-1.0, 0.0, 0.0, 0.0], FAR_GOAL)
    np.testing.assert_array_equal(env.q[0], q0)
    assert info["limit_truncation"][0] == pytest.approx(0.025, abs=1e-15)
    assert rew == pytest.approx(-0.01 - 0.05 * 0.025 / 0.025, abs=1e-12)


def _goal_near(robot, q0, q1, distance):
    """A goal ``distance`` beyond the step's end point, along the end effector's motion."""
    p0, p1 = robot.task_position(q0), robot.task_position(q1)
    u = (p1 - p0) / np.linalg.norm(p1 - p0)
    return p1 + distance * u


def test_step_ending_within_tolerance_reaches_the_goal(hard_world):
    robot = hard_world.robot
    q0 = _roomy_config(hard_world, np.random.default_rng(6))
    d = np.array([1.0, 0.5, -0.5, 0.2])
    q1 = q0 + normalize_actions(d[None], STEP)[0]
    goal = _goal_near(robot, q0, q1, 0.039)
    assert np.linalg.norm(robot.task_position(q0) - goal) > 0.04  # not reached before the step
    env, _obs, rew, term, trunc, info = _one_step(hard_world, q0, d, goal)
    assert info["classes"][0] == GOAL and rew == 1.0 and term and not trunc
    # the episode is over: a further step does nothing
    _obs, rew2, term2, trunc2, info2 = env.step(d[None])
    assert not info2["active"][0] and rew2[0] == 0.0 and not term2[0] and not trunc2[0]
    np.testing.assert_array_equal(env.q[0], q1)
    # 2 mm further away: a free step
    _env, _obs, rew, term, _trunc, info = _one_step(hard_world, q0, d, _goal_near(robot, q0, q1, 0.041))
    assert info["classes"][0] == FREE and rew == -0.01 and not term


def test_goal_step_against_a_limit_pays_the_penalty(hard_world):
    robot = hard_world.robot
    q0 = _roomy_config(hard_world, np.random.default_rng(7), clearance=0.03, fixed={3: robot.upper[3] - 0.01})
    q1 = q0.copy()
    q1[3] = robot.upper[3]
    goal = _goal_near(robot, q0, q1, 0.03)
    _env, _obs, rew, term, _trunc, info = _one_step(hard_world, q0, [0.0, 0.0, 0.0, 1.0], goal)
    assert info["classes"][0] == GOAL and term
    assert rew == pytest.approx(1.0 - 0.05 * 0.015 / 0.025, abs=1e-12)


def _corner_cube_cases(world, rng, *, cube=0.003, inset=0.001, at=(0.5, 0.5), prims=None, tries=6000):
    """Candidate (world with a small cube, q0, direction, q1) for a random 0.025-rad step: the
    cube sits ``inset`` inside a corner of a box primitive of the arm at a segment parameter
    drawn from ``at``."""
    robot = world.robot
    geo = world.primitive_geometry()
    boxes = prims or [i for i, g in enumerate(geo) if g["kind"] == "box"]
    signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], float)
    for _ in range(tries):
        q0 = rng.uniform(robot.lower + 0.05, robot.upper - 0.05)
        d = rng.normal(size=robot.dof)
        q1 = q0 + normalize_actions(d[None], STEP)[0]
        pi = boxes[rng.integers(len(boxes))]
        corner = signs[rng.integers(8)] * 0.5 * geo[pi]["size"]
        R, c = world.primitive_poses(q0 + rng.uniform(*at) * (q1 - q0))
        inward = -(R[pi] @ np.sign(corner))
        box = Box(center=c[pi] + R[pi] @ corner + inset * inward / np.linalg.norm(inward), size=(cube,) * 3)
        yield world.with_obstacles([box]), q0, d, q1


def _box_hit_at_end(world, rng, tries=4000):
    """A 0.025-rad step and a 3 mm cube that is clear of the arm at the start and hit at the end."""
    for w, q0, d, q1 in _corner_cube_cases(world, rng, at=(1.0, 1.0), tries=tries):
        if w.is_valid(q0) and not w.is_valid(q1):
            return w, q0, d, q1
    raise AssertionError("no end-hit case found")


def test_step_into_a_box_collides_and_does_not_move(widowx):
    world, q0, d, q1 = _box_hit_at_end(CollisionWorld(widowx), np.random.default_rng(8))
    env, obs, rew, term, trunc, info = _one_step(world, q0, d, FAR_GOAL)
    assert info["classes"][0] == COLLISION
    assert rew == -1.0 and term and not trunc
    np.testing.assert_array_equal(env.q[0], q0)  # the arm stays where it was
    np.testing.assert_array_equal(obs["joints"][0], q0)
    np.testing.assert_allclose(info["next_joints"][0], q1, rtol=0, atol=1e-15)  # the colliding target
    _obs, rew2, _term, _trunc, info2 = env.step(d[None])  # the episode is over
    assert not info2["active"][0] and rew2[0] == 0.0


def _thin_box_between_ends(world, rng, *, cube=0.003, inset=0.001, at=(0.5, 0.5), prims=None,
                           coarse=None, tries=6000):
    """A 0.025-rad step (as the env takes it) and a small cube that a corner of the arm clips
    between the step's two ends: free at both ends, hit in between (dense 0.0005-rad sampling
    collides). With ``coarse``, sampling at that spacing must also miss it."""
    for w, q0, d, q1 in _corner_cube_cases(world, rng, cube=cube, inset=inset, at=at, prims=prims, tries=tries):
        if not (w.is_valid(q0) and w.is_valid(q1)):
            continue
        if coarse is not None and not w.is_motion_valid_sampled(q0, q1, resolution=coarse):
            continue
        if not np.all(w.is_valid_batch(interpolate(q0, q1, 0.0005))):
            return w, q0, d, q1
    raise AssertionError("no tunnelling case found")


def _assert_step_collides(world, q0, d, q1):
    q_next, classes, rewards, truncated = step_transitions(world, q0[None], d[None], FAR_GOAL[None], EnvConfig())
    np.testing.assert_allclose(q_next[0], q1, rtol=0, atol=1e-15)
    assert truncated[0] == 0.0
    assert classes[0] == COLLISION and rewards[0] == -1.0
    # and through the batch env and the gymnasium env
    env, _obs, rew, term, _trunc, info = _one_step(world, q0, d, FAR_GOAL)
    assert info["classes"][0] == COLLISION and rew == -1.0 and term
    np.testing.assert_array_equal(env.q[0], q0)
    genv = MotionPlanningEnv("hard", workspaces=[Workspace("tunnel", world.obstacles)])
    genv.reset(seed=0, options={"start": q0, "goal": FAR_GOAL})
    _obs, grew, gterm, _gtrunc, ginfo = genv.step(d)
    assert ginfo["class"] == "collision" and ginfo["transition_class"] == COLLISION
    assert grew == -1.0 and gterm


def test_step_through_a_thin_box_between_its_ends_collides(widowx):
    # a 3 mm cube just inside a corner of the arm at the step's midpoint
    world, q0, d, q1 = _thin_box_between_ends(CollisionWorld(widowx), np.random.default_rng(3))
    assert world.is_motion_valid_sampled(q0, q1, resolution=0.05)  # checking the ends only tunnels
    _assert_step_collides(world, q0, d, q1)


def test_step_through_a_box_that_5_mrad_sampling_misses_collides(widowx):
    # a 0.5 mm cube clipped by a wrist corner somewhere off the midpoint: sampling the step
    # every 0.005 rad (six samples) misses it, the certified check must not
    base = CollisionWorld(widowx)
    wrist = [i for i, g in enumerate(base.primitive_geometry()) if g["kind"] == "box"][-3:]
    world, q0, d, q1 = _thin_box_between_ends(base, np.random.default_rng(3), cube=0.0005, inset=0.0001,
                                              at=(0.2, 0.8), prims=wrist, coarse=0.005)
    assert world.is_motion_valid_sampled(q0, q1, resolution=0.005)
    _assert_step_collides(world, q0, d, q1)


def _zero_steps_until_truncated(env, limit):
    first = np.zeros(env.n, int)
    for k in range(1, limit + 1):
        _obs, _rew, term, trunc, info = env.step(np.zeros((env.n, 4)))
        assert not term.any()
        assert np.all(info["classes"][info["active"]] == FREE)
        first[trunc & (first == 0)] = k
    return first


def test_step_cap_without_expert_path(hard_world):
    q0 = _roomy_config(hard_world, np.random.default_rng(9))
    env = BatchEnv([hard_world], EnvConfig(max_steps=5))
    env.reset(q0[None], FAR_GOAL[None])
    assert _zero_steps_until_truncated(env, 8).tolist() == [5]
    assert env.t[0] == 5 and env.done[0]


def test_step_cap_with_expert_paths_is_ceil_of_one_and_a_half_times(hard_world):
    q0 = _roomy_config(hard_world, np.random.default_rng(10))
    cfg = EnvConfig(max_steps=7)
    env = BatchEnv([hard_world], cfg)
    env.reset(np.tile(q0, (5, 1)), np.tile(FAR_GOAL, (5, 1)), expert_steps=[3, 4, 1, None, 0])
    # ceil(4.5) = 5, ceil(6) = 6, ceil(1.5) = 2, no expert -> max_steps, 0 steps -> max_steps
    assert env.cap.tolist() == [5, 6, 2, 7, 7]
    assert _zero_steps_until_truncated(env, 9).tolist() == [5, 6, 2, 7, 7]
    assert episode_cap(10, EnvConfig()) == 15 and episode_cap(7, EnvConfig()) == 11
    assert episode_cap(None, EnvConfig()) == 200


def test_gym_env_truncates_after_exactly_the_cap(hard_world):
    q0 = _roomy_config(hard_world, np.random.default_rng(11))
    env = MotionPlanningEnv("hard", config=EnvConfig(max_steps=4))
    for expert, cap in ((None, 4), (2, 3)):
        _obs, info = env.reset(seed=0, options={"start": q0, "goal": FAR_GOAL, "expert_steps": expert})
        assert info["step_cap"] == cap
        flags = [env.step(np.zeros(4))[3] for _ in range(cap)]
        assert flags == [False] * (cap - 1) + [True]
        assert all(type(f) is bool for f in flags)
        with pytest.raises(RuntimeError):
            env.step(np.zeros(4))


def _compare_batch_with_singles(worlds, queries, actions, goals, config, images=None):
    """Step ``queries`` as one batch and as one-row batches; every output must agree."""
    n, T = len(queries), len(actions)
    starts = np.array([q.start for q in queries])
    ws = np.array([q.workspace for q in queries])
    batch = BatchEnv(worlds, config, images=images)
    batch.reset(starts, goals, workspace=ws)
    singles = []
    for i in range(n):
        # a one-row env holding only this row's world
        e = BatchEnv([worlds[ws[i]]], config, images=None if images is None else images[ws[i]][None])
        e.reset(starts[i][None], goals[i][None])
        singles.append(e)
    seen = np.zeros(3, int)
    for t in range(T):
        obs, rew, term, trunc, info = batch.step(actions[t])
        for i, e in enumerate(singles):
            o1, r1, te1, tr1, in1 = e.step(actions[t][i][None])
            assert r1[0] == rew[i] and te1[0] == term[i] and tr1[0] == trunc[i], (t, i)
            assert in1["classes"][0] == info["classes"][i] and in1["active"][0] == info["active"][i]
            np.testing.assert_array_equal(o1["joints"][0], obs["joints"][i])
            if images is not None:
                np.testing.assert_array_equal(o1["image"][0], obs["image"][i])
        seen += np.bincount(info["classes"][info["active"]], minlength=3)
    return seen, batch


def _persistent_actions(rng, T, n):
    """Mostly straight walks (so arms reach obstacles, limits and themselves)."""
    base = rng.normal(size=(1, n, 4))
    return base + 0.3 * rng.normal(size=(T, n, 4))


def test_batched_and_single_stepping_agree_in_hard(hard_world, widowx):
    rng = np.random.default_rng(12)
    queries = sample_queries(hard_world, 32, rng)
    actions = _persistent_actions(rng, 40, 32)
    goals = np.array([q.goal for q in queries])
    starts = np.array([q.start for q in queries])
    # rows 0-5 reach a goal on their first step
    for i in range(6):
        q1 = np.clip(starts[i] + normalize_actions(actions[0, i][None], STEP)[0], widowx.lower, widowx.upper)
        goals[i] = widowx.task_position(q1)
    seen, batch = _compare_batch_with_singles([hard_world], queries, actions, goals, EnvConfig(max_steps=30))
    assert seen[FREE] > 0 and seen[GOAL] >= 6 and seen[COLLISION] > 0, seen
    assert batch.done.all() and (batch.t == 30).any()  # some were truncated at the cap


def test_batched_and_single_stepping_agree_across_vision_workspaces(widowx):
    rng = np.random.default_rng(13)
    workspaces = vision_workspaces(4, seed=2, robot=widowx)
    base = CollisionWorld(widowx)
    worlds = [base.with_obstacles(ws.obstacles) for ws in workspaces]
    images = np.stack([ws.image(supersample=2) for ws in workspaces])
    per = [sample_queries(worlds[w], 8, rng, workspace=w) for w in range(4)]
    queries = [per[i % 4][i // 4] for i in range(32)]  # interleaved: rows of every world mixed
    actions = _persistent_actions(rng, 40, 32)
    goals = np.array([q.goal for q in queries])
    seen, _batch = _compare_batch_with_singles(worlds, queries, actions, goals, EnvConfig(max_steps=30),
                                               images=images)
    assert seen[FREE] > 0 and seen[COLLISION] > 0, seen
    assert len({q.workspace for q in queries}) == 4


def test_reset_rejects_bad_starts_and_goals(widowx):
    import hybridmp as hm

    env = BatchEnv([CollisionWorld(widowx)])
    with pytest.raises(hm.JointLimitError):
        env.reset(np.array([[0.1, -0.2, 0.3, 3.0]]), np.array([[0.2, 0.25]]))
    with pytest.raises(hm.CollisionError):
        env.reset(np.array([[1.571, 1.571, 1.745, 0.0]]), np.array([[0.2, 0.25]]))  # folded into the base
    with pytest.raises(ValueError, match="NaN"):
        env.reset(np.zeros((1, 4)), np.array([[np.nan, 0.25]]))
    with pytest.raises(hm.InvalidConfigurationError):
        env.reset(np.zeros((1, 3)), np.array([[0.2, 0.25]]))
    with pytest.raises(ValueError, match="workspace"):
        env.reset(np.zeros((1, 4)), np.array([[0.2, 0.25]]), workspace=np.array([3]))


def test_step_transitions_with_a_list_of_one_world(widowx):
    world = CollisionWorld(widowx)
    q = np.zeros((2, 4))
    a = np.ones((2, 4))
    out_list = step_transitions([world], q, a, np.zeros((2, 2)), EnvConfig())
    out_world = step_transitions(world, q, a, np.zeros((2, 2)), EnvConfig())
    for x, y in zip(out_list, out_world):
        np.testing.assert_array_equal(x, y)
    with pytest.raises(ValueError, match="world_index"):
        step_transitions([world, world], q, a, np.zeros((2, 2)), EnvConfig())


def test_reset_rows_restarts_only_those_rows(widowx):
    env = BatchEnv([CollisionWorld(widowx)])
    env.reset(np.zeros((3, 4)), np.full((3, 2), 5.0))
    env.step(np.ones((3, 4)))
    moved = env.q.copy()
    env.reset_rows(np.array([1]), np.zeros((1, 4)), np.array([[0.1, 0.1]]))
    np.testing.assert_array_equal(env.q[[0, 2]], moved[[0, 2]])
    np.testing.assert_array_equal(env.q[1], np.zeros(4))
    assert env.t.tolist() == [1, 0, 1]
