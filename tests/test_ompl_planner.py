import numpy as np
import pytest

from hybridmp.collision import CollisionWorld, interpolate
from hybridmp.errors import InvalidOptionError
from hybridmp.goals import EndEffectorGoal
from hybridmp.ik import solve_ik
from hybridmp.ompl_planner import PLANNERS, OMPLOptions, OMPLPlanner
from hybridmp.scenarios import fixed_workspace, sample_queries, vision_split, vision_workspaces


def _dense_ok(world, path):
    return all(np.all(world.is_valid_batch(interpolate(a, b, 0.0005))) for a, b in zip(path[:-1], path[1:]))


@pytest.mark.parametrize("name", sorted(PLANNERS))
def test_every_planner_finds_a_valid_path(simple_world, name):
    rng = np.random.default_rng(1)
    q = sample_queries(simple_world, 1, rng)[0]
    # RRT* and BIT* keep improving until the timeout: give them a short one
    timeout = 2.0 if name in ("rrtstar", "bitstar") else 5.0
    res = OMPLPlanner(simple_world, options=OMPLOptions(planner=name)).plan(q.start, q.goal_config, timeout=timeout)
    assert res.success, res.status
    assert np.array_equal(res.path[0], q.start) and np.array_equal(res.path[-1], q.goal_config)
    assert _dense_ok(simple_world, res.path)


def test_unknown_planner():
    with pytest.raises(InvalidOptionError, match="unknown OMPL planner"):
        OMPLOptions(planner="astar")


def test_end_effector_goal_region(hard_world):
    robot = hard_world.robot
    rng = np.random.default_rng(2)
    q = sample_queries(hard_world, 1, rng)[0]
    goal = EndEffectorGoal(tuple(q.goal), tolerance=0.04)
    sols = solve_ik(robot, q.goal, rng)
    sols = sols[hard_world.is_valid_batch(sols)]
    assert len(sols) > 0
    res = OMPLPlanner(hard_world).plan(q.start, goal, timeout=5.0, goal_configs=sols)
    assert res.success, res.status
    assert goal.distance(robot.task_position(res.path[-1])) <= 0.04


def _queries(world_factory, n, seed):
    rng = np.random.default_rng(seed)
    out = []
    for world, k in world_factory:
        out += [(world, q) for q in sample_queries(world, k, rng, reachable=True)]
    return out[:n]


def test_many_ompl_paths_pass_an_independent_dense_recheck(widowx):
    # 100 hard + 100 vision queries; every success must survive dense 0.0005-rad sampling,
    # stay in the joint limits, start at the start and end at the goal.
    hard = CollisionWorld(widowx, fixed_workspace("hard").obstacles)
    _, test = vision_split(vision_workspaces(robot=widowx, seed=0))
    vision = [(CollisionWorld(widowx, ws.obstacles), 1) for ws in test[:100]]
    cases = _queries([(hard, 100)], 100, 11) + _queries(vision, 100, 12)
    assert len(cases) == 200
    successes = 0
    for world, q in cases:
        res = OMPLPlanner(world, options=OMPLOptions(max_simplify_time=0.1)).plan(q.start, q.goal_config, timeout=2.0)
        if not res.success:
            continue
        successes += 1
        path = res.path
        assert np.array_equal(path[0], q.start) and np.array_equal(path[-1], q.goal_config)
        assert np.all(widowx.within_limits(path))
        assert _dense_ok(world, path)
    assert successes >= 180, successes
