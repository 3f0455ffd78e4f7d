"""The OMPL expert: path resampling, scoring with the environment's step, demonstrations.

Real WidowX, real OMPL, real FCL (no mocks).
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from hybridmp.collision import CollisionWorld
from hybridmp.scenarios import fixed_workspace, sample_queries
from training.env import COLLISION, FREE, GOAL, EnvConfig, step_transitions
from training.experts import (
    Transitions,
    demonstration,
    demonstrations,
    expert_path,
    resample_path,
    rescue_start,
    score_path,
    seed_ompl,
)

CFG = EnvConfig()


def _distance_to_polyline(points: np.ndarray, path: np.ndarray) -> np.ndarray:
    best = np.full(len(points), np.inf)
    for a, b in itertools.pairwise(path):
        d = b - a
        dd = float(d @ d)
        s = np.zeros(len(points)) if dd == 0 else np.clip((points - a) @ d / dd, 0.0, 1.0)
        best = np.minimum(best, np.linalg.norm(points - (a + s[:, None] * d), axis=1))
    return best


def _arc_position(points: np.ndarray, path: np.ndarray) -> np.ndarray:
    """Arc length along ``path`` of each point, matching each point to the first place at or
    after the previous point's where it lies on the path (so retracing paths work)."""
    seg = np.linalg.norm(np.diff(path, axis=0), axis=1)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    out = []
    k, s_min = 0, 0.0
    for p in points:
        while k < len(path) - 1:
            a, b = path[k], path[k + 1]
            d = b - a
            dd = float(d @ d)
            s = 0.0 if dd == 0 else float(np.clip((p - a) @ d / dd, s_min, 1.0))
            if np.linalg.norm(a + s * d - p) < 1e-9:
                out.append(cum[k] + s * seg[k])
                s_min = s
                break
            k, s_min = k + 1, 0.0
        else:
            raise AssertionError(f"point {p} is not on the path after the previous point")
    return np.asarray(out)


def _check_resampled(path: np.ndarray, step: float) -> np.ndarray:
    pts = resample_path(path, step)
    assert np.array_equal(pts[0], path[0])
    assert np.array_equal(pts[-1], path[-1])
    gaps = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    if len(gaps):
        np.testing.assert_allclose(gaps[:-1], step, rtol=0, atol=1e-9)
        assert gaps[-1] <= step + 1e-9 and (gaps[-1] > 0 or not np.any(gaps[:-1]))
    assert np.all(_distance_to_polyline(pts, path) < 1e-9)
    arc = _arc_position(pts, path)
    assert np.all(np.diff(arc)[:-1] > 0) and np.all(np.diff(arc) >= 0)
    np.testing.assert_allclose(arc[-1], np.linalg.norm(np.diff(path, axis=0), axis=1).sum(), atol=1e-9)
    return pts


def test_resample_straight_segment_spacing_and_endpoints():
    path = np.array([[0.0, 0.0, 0.0, 0.0], [0.1, 0.0, 0.0, 0.0]])
    pts = _check_resampled(path, 0.025)
    assert len(pts) == 5  # 0.1 / 0.025 steps, the end not duplicated
    np.testing.assert_allclose(pts[:, 0], [0, 0.025, 0.05, 0.075, 0.1], atol=1e-15)
    pts = _check_resampled(np.array([[0.0, 0, 0, 0], [0.11, 0, 0, 0]]), 0.025)
    assert len(pts) == 6 and pts[-1, 0] == 0.11  # final shorter gap of 0.01


def test_resample_corners_duplicates_and_single_point():
    path = np.array([[0.0, 0, 0, 0], [0.3, 0, 0, 0], [0.3, 0, 0, 0], [0.3, 0.2, 0.1, 0], [0.0, 0.2, 0.1, 0.4]])
    _check_resampled(path, 0.025)
    _check_resampled(path, 0.07)
    one = resample_path(path[:1])
    assert one.shape == (1, 4) and np.array_equal(one[0], path[0])
    with pytest.raises(ValueError):
        resample_path(path, 0.0)
    with pytest.raises(ValueError):
        resample_path(np.empty((0, 4)))


@settings(max_examples=60, deadline=None)
@given(st.lists(st.lists(st.floats(-2, 2), min_size=4, max_size=4), min_size=2, max_size=7),
       st.sampled_from([0.025, 0.05, 0.2]))
@example([[0.0, 0.25, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0], [0.0, 0.015625, 0.0, 0.0]], 0.025)  # a retraced corner
def test_resample_property(points, step):
    path = np.asarray(points, float)
    _check_resampled(path, step)


@pytest.fixture(scope="module")
def widowx_world():
    from hybridmp.robot import RobotModel

    robot = RobotModel.from_name("widowx")
    return CollisionWorld(robot, fixed_workspace("hard").obstacles)


@pytest.fixture(autouse=True)
def _seeded_ompl():
    seed_ompl(2024)  # OMPL's generator is process-global: seed it so every test is reproducible


@pytest.fixture(scope="module")
def queries(widowx_world):
    return sample_queries(widowx_world, 3, np.random.default_rng(7), reachable=True)


def _truncation(robot, joints, actions):
    raw = joints + actions * (CFG.step_size / np.linalg.norm(actions, axis=1, keepdims=True))
    return np.linalg.norm(raw - np.clip(raw, robot.lower, robot.upper), axis=1)


def test_score_path_on_ompl_path_ends_at_goal(widowx_world, queries):
    world, robot = widowx_world, widowx_world.robot
    q = queries[0]
    path = expert_path(world, q.start, q.goal, CFG, rng=np.random.default_rng(0))
    assert path is not None
    assert np.array_equal(path[0], q.start)
    tr = score_path(world, path, q.goal, CFG, workspace=3)
    assert len(tr) > 1
    assert tr.classes[-1] == GOAL and np.all(tr.classes[:-1] == FREE)
    trunc = _truncation(robot, tr.joints, tr.actions)
    expected = np.where(tr.classes == GOAL, 1.0, -0.01) - 0.05 * trunc
    np.testing.assert_array_equal(tr.rewards, expected)
    assert np.all((tr.rewards == -0.01) | (tr.rewards == 1.0) | (trunc > 0))
    # a walk along the path: starts at the start, chains, unit actions, full-length steps
    assert np.array_equal(tr.joints[0], q.start)
    np.testing.assert_array_equal(tr.joints[1:], tr.next_joints[:-1])
    np.testing.assert_allclose(np.linalg.norm(tr.actions, axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(tr.next_joints - tr.joints, axis=1)[trunc == 0], CFG.step_size,
                               atol=1e-12)
    assert np.all(_distance_to_polyline(tr.joints, path) < 1e-9)
    assert np.linalg.norm(robot.task_position(tr.next_joints[-1]) - q.goal) <= CFG.goal_tolerance
    assert tr.goals.shape == (len(tr), 2) and np.all(tr.goals == q.goal)
    assert np.all(tr.workspace == 3)
    # not more steps than the resampled path has
    assert len(tr) <= len(resample_path(path, CFG.step_size)) - 1


def test_score_path_stops_at_collision(widowx_world, queries):
    """A straight start->goal-config path through the obstacles stops at its first collision."""
    world = widowx_world
    for q in queries:
        path = np.stack([q.start, q.goal_config])
        if world.first_invalid_segment(path) == 0:
            tr = score_path(world, path, q.goal, CFG)
            assert tr.classes[-1] == COLLISION and np.all(tr.classes[:-1] == FREE)
            assert tr.rewards[-1] == pytest.approx(-1.0)
            return
    pytest.skip("no query with a colliding straight line")


def test_demonstration_replays_exactly(widowx_world, queries):
    world = widowx_world
    q = queries[1]
    tr = demonstration(world, q.start, q.goal, CFG, rng=np.random.default_rng(1), workspace=0)
    assert tr is not None and tr.classes[-1] == GOAL
    q_next, cls, rew, _ = step_transitions(world, tr.joints, tr.actions, tr.goals, CFG)
    np.testing.assert_array_equal(q_next, tr.next_joints)
    np.testing.assert_array_equal(cls, tr.classes)
    np.testing.assert_array_equal(rew, tr.rewards)
    # and row by row, as the environment steps one episode
    for k in (0, len(tr) // 2, len(tr) - 1):
        qn, c, r, _ = step_transitions([world], tr.joints[k:k + 1], tr.actions[k:k + 1], tr.goals[k:k + 1], CFG,
                                       world_index=np.zeros(1, int))
        assert np.array_equal(qn[0], tr.next_joints[k]) and c[0] == tr.classes[k] and r[0] == tr.rewards[k]


def test_demonstration_none_when_impossible(widowx_world, queries):
    world = widowx_world
    q = queries[0]
    rng = np.random.default_rng(2)
    assert demonstration(world, q.start, np.array([3.0, 3.0]), CFG, rng=rng, timeout=1.0) is None
    bad = None
    for c in world.robot.random_configurations(200, rng):
        if not world.is_valid(c):
            bad = c
            break
    assert bad is not None
    assert demonstration(world, bad, q.goal, CFG, rng=rng, timeout=1.0) is None
    # already at the goal: nothing to demonstrate
    assert demonstration(world, q.goal_config, q.goal, CFG, rng=rng, timeout=1.0) is None


def test_demonstrations_limit_and_workspaces(widowx_world, queries):
    robot = widowx_world.robot
    simple = CollisionWorld(robot, fixed_workspace("simple").obstacles)
    worlds = [simple, widowx_world]
    starts = np.stack([q.start for q in queries])
    goals = np.stack([q.goal for q in queries])
    # what the first two episodes give one by one, with the same generators (OMPL's and IK's);
    # a demonstration may fail (its scored 0.025-rad walk can cut a corner of the OMPL path)
    seed_ompl(2024)
    rng = np.random.default_rng(3)
    singles = [demonstration(widowx_world, starts[i], goals[i], CFG, timeout=30.0, rng=rng, workspace=1)
               for i in range(2)]
    singles = [t for t in singles if t is not None]
    assert singles  # at least one succeeds: the test checks something
    seed_ompl(2024)
    # a generous budget: RRTConnect stops at its first solution
    tr = demonstrations(worlds, starts, goals, CFG, workspace=np.array([1, 1, 0]), limit=2, timeout=30.0,
                        rng=np.random.default_rng(3))
    assert set(tr.workspace.tolist()) == {1}  # the third episode (workspace 0) is past the limit
    assert {tuple(g) for g in tr.goals} <= {tuple(goals[0]), tuple(goals[1])}
    assert int((tr.classes == GOAL).sum()) == len(singles)  # one GOAL per successful demonstration
    np.testing.assert_array_equal(tr.joints, np.concatenate([t.joints for t in singles]))
    assert np.array_equal(tr.joints[0], singles[0].joints[0])
    none = demonstrations(worlds, starts, goals, CFG, limit=0, rng=np.random.default_rng(3))
    assert len(none) == 0 and none.joints.shape == (0, robot.dof) and none.goals.shape == (0, robot.task_dim)


def test_transitions_container():
    a = Transitions(np.zeros((2, 4)), np.ones((2, 4)), np.zeros(2), np.zeros((2, 4)), [0, 1], np.zeros((2, 2)),
                    [5, 5])
    b = Transitions.empty(4, 2)
    c = Transitions.concatenate([a, b, a])
    assert len(c) == 4 and len(b) == 0 and c.classes.dtype == np.int64
    assert c.terminal.tolist() == [False, True, False, True]
    assert len(Transitions.concatenate([], dof=4, task_dim=2)) == 0
    with pytest.raises(ValueError):
        Transitions.concatenate([])
    with pytest.raises(ValueError):
        Transitions(np.zeros((2, 4)), np.ones((3, 4)), np.zeros(2), np.zeros((2, 4)), [0, 1], np.zeros((2, 2)),
                    [5, 5])


def test_rescue_start_is_where_the_episode_went_wrong(widowx):
    n = 10
    j = np.linspace(0, 0.2, n + 1)[:, None] * np.ones(widowx.dof)
    ep = Transitions(j[:-1], np.ones((n, widowx.dof)) / 2, np.full(n, -0.01), j[1:], np.full(n, FREE),
                     np.zeros((n, 2)), np.zeros(n))
    np.testing.assert_array_equal(rescue_start(ep, 5), j[-1])  # ran out of steps: its last state
    ep.classes[-1] = COLLISION
    np.testing.assert_array_equal(rescue_start(ep, 5), j[n - 1 - 5])  # 5 steps before the colliding one
    np.testing.assert_array_equal(rescue_start(ep, 0), j[n - 1])  # the state the colliding step left
    assert rescue_start(ep, 9) is None  # back at the start: the start's demonstration covers it
    assert rescue_start(Transitions.empty(widowx.dof, 2), 5) is None
