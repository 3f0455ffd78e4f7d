import json
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from hybridmp.collision import CollisionWorld, interpolate
from hybridmp.errors import InvalidOptionError
from hybridmp.goals import EndEffectorGoal
from hybridmp.ik import solve_ik
from hybridmp.ompl_planner import PLANNERS, OMPLOptions, OMPLPlanner
from hybridmp.scenarios import fixed_workspace, sample_queries, vision_workspaces


def _dense_ok(world, path):
    return all(np.all(world.is_valid_batch(interpolate(a, b, 0.0005))) for a, b in zip(path[:-1], path[1:]))


@pytest.mark.parametrize("name", sorted(PLANNERS))
def test_every_planner_finds_a_valid_path(simple_world, name):
    rng = np.random.default_rng(1)
    q = sample_queries(simple_world, 1, rng)[0]
    # RRT* and BIT* keep improving until the timeout (RRT* found nothing within 2 s once, on a
    # slow machine under load): the same 5 s for all
    timeout = 5.0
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
    # 30 hard + 60 vision queries (the suite's slowest test: 100 + 100 took ~150 s on a slow
    # machine, 60 + 60 170-280 s under load); every success must survive dense 0.0005-rad
    # sampling, stay in the joint limits, start at the start and end at the goal.
    hard = CollisionWorld(widowx, fixed_workspace("hard").obstacles)
    vision = [(CollisionWorld(widowx, ws.obstacles), 1) for ws in vision_workspaces(60, robot=widowx, seed=0)]
    cases = _queries([(hard, 30)], 30, 11) + _queries(vision, 60, 12)
    assert len(cases) == 90
    successes = 0
    for world, q in cases:
        res = OMPLPlanner(world).plan(q.start, q.goal_config, timeout=3.0)
        if not res.success:
            continue
        successes += 1
        path = res.path
        assert np.array_equal(path[0], q.start) and np.array_equal(path[-1], q.goal_config)
        assert np.all(widowx.within_limits(path))
        assert _dense_ok(world, path)
    assert successes >= 81, successes  # 90 %


# Every planner with a joint goal and an end-effector goal, in a child process with a hard
# wall-clock limit: a GIL deadlock between OMPL's worker threads and Python callbacks (PRM with
# an end-effector goal used to hang forever, deaf to Ctrl-C) fails the test instead of hanging
# the suite.
_EVERY_PLANNER = textwrap.dedent("""
    import json, sys, numpy as np
    import hybridmp as hm
    from hybridmp.ompl_planner import PLANNERS, OMPLOptions
    from hybridmp.scenarios import fixed_workspace, sample_queries
    obstacles = fixed_workspace("hard").obstacles
    for name in sorted(PLANNERS):
        planner = hm.Planner("widowx", ompl=OMPLOptions(planner=name), policy=None)
        queries = sample_queries(planner.world(obstacles), 3, np.random.default_rng(5))
        for kind in ("joint", "end_effector"):
            for q in queries if (name == "prm" and kind == "end_effector") else queries[:1]:
                goal = q.goal_config if kind == "joint" else hm.EndEffectorGoal(tuple(q.goal))
                print(f"start {name} {kind}", file=sys.stderr, flush=True)
                res = planner.plan(q.start, goal, obstacles, timeout=1.0)
                print(json.dumps({"planner": name, "goal": kind, "success": res.success,
                                  "time": res.time_total}), flush=True)
""")


def test_every_planner_returns_within_its_timeout_for_both_goal_kinds():
    root = Path(__file__).resolve().parents[1]
    try:
        proc = subprocess.run([sys.executable, "-c", _EVERY_PLANNER], cwd=root, capture_output=True,
                              text=True, timeout=240, check=False)
    except subprocess.TimeoutExpired as exc:
        started = (exc.stderr or b"").decode() if isinstance(exc.stderr, bytes) else (exc.stderr or "")
        pytest.fail(f"planning hung (killed after 240 s); last started: {started.strip().splitlines()[-1:]}")
    assert proc.returncode == 0, proc.stderr[-3000:]
    rows = [json.loads(line) for line in proc.stdout.splitlines()]
    assert {(r["planner"], r["goal"]) for r in rows} == {(n, k) for n in PLANNERS for k in ("joint", "end_effector")}
    assert sum(r["planner"] == "prm" and r["goal"] == "end_effector" for r in rows) == 3
    for r in rows:
        # the timeout bounds the search; IK, input checks and re-validation add a little
        assert r["time"] < 1.0 + 1.5, r


def test_prm_takes_one_goal_state():
    with pytest.raises(InvalidOptionError, match="one goal state"):
        OMPLOptions(planner="prm", goal_states=4)
    OMPLOptions(planner="rrtconnect", goal_states=4)
    with pytest.raises(InvalidOptionError, match="goal_states"):
        OMPLOptions(goal_states=0)
    with pytest.raises(InvalidOptionError, match="exceed"):
        OMPLOptions(goal_states=40, goal_samples=32)


def test_end_effector_goal_ends_at_the_goal_configuration_nearest_the_start(planar2):
    # planar2 reaches most points with two IK solutions (elbow up / down); with no obstacles the
    # path must end at the one nearest the start, whatever order IK found them in.
    world = CollisionWorld(planar2, [])
    rng = np.random.default_rng(4)
    checked = 0
    for _ in range(20):
        start, other = planar2.random_configurations(2, rng)
        if not (world.is_valid(start) and world.is_valid(other)):
            continue
        goal = EndEffectorGoal(tuple(planar2.task_position(other)), tolerance=0.01)
        sols = solve_ik(planar2, np.asarray(goal.position), rng)
        sols = sols[world.is_valid_batch(sols)]
        if len(sols) < 2:
            continue
        nearest = sols[np.argmin(np.linalg.norm(sols - start, axis=1))]
        for order in (sols, sols[::-1]):
            res = OMPLPlanner(world).plan(start, goal, timeout=2.0, goal_configs=order)
            assert res.success, res.status
            np.testing.assert_array_equal(res.path[-1], nearest)
        checked += 1
    assert checked >= 5


def test_seeded_plans_do_not_depend_on_the_machine_speed(hard_world):
    # The same seed gives the same path even when every motion check is slowed down (a loaded
    # machine): neither the search nor the simplification depends on the clock.
    q = sample_queries(hard_world, 1, np.random.default_rng(7))[0]
    goal = EndEffectorGoal(tuple(q.goal))
    configs = solve_ik(hard_world.robot, q.goal, np.random.default_rng(0))
    configs = configs[hard_world.is_valid_batch(configs)]
    fast = OMPLPlanner(hard_world).plan(q.start, goal, timeout=20.0, goal_configs=configs, seed=11)
    assert fast.success and fast.simplify_time > 0

    slow_world = hard_world.with_obstacles(hard_world.obstacles)
    check = slow_world.motion_validator()  # what OMPL's motion validator calls

    def slowly(q0, q1):
        time.sleep(2e-4)
        return check(q0, q1)

    slow_world.motion_validator = lambda: slowly
    slow = OMPLPlanner(slow_world).plan(q.start, goal, timeout=60.0, goal_configs=configs, seed=11)
    assert slow.success and slow.solve_time > fast.solve_time
    np.testing.assert_array_equal(slow.path, fast.path)


def test_extra_roots_grow_the_start_tree(hard_world):
    # a root next to the goal (a waypoint of a path found before): the search connects from it,
    # and the path starts bit for bit at that root
    rng = np.random.default_rng(5)
    q = sample_queries(hard_world, 1, rng, reachable=True)[0]
    planner = OMPLPlanner(hard_world)
    first = planner.plan(q.start, q.goal_config, timeout=5.0, seed=3)
    assert first.success and "root" not in first.extra
    roots = np.vstack([first.path[-2], first.path[len(first.path) // 2]])
    res = planner.plan(q.start, q.goal_config, timeout=5.0, seed=3, roots=roots)
    assert res.success, res.status
    assert res.extra["root"] in (1, 2)
    assert np.array_equal(res.path[0], roots[res.extra["root"] - 1]) and np.array_equal(res.path[-1], q.goal_config)
    assert _dense_ok(hard_world, res.path)


def test_extra_leaves_end_the_search_early(hard_world):
    # a leaf next to the start (a waypoint of a path found before, which that path joins to the
    # goal): the search may end there instead, and the path ends bit for bit at that leaf
    rng = np.random.default_rng(5)
    q = sample_queries(hard_world, 1, rng, reachable=True)[0]
    planner = OMPLPlanner(hard_world)
    first = planner.plan(q.start, q.goal_config, timeout=5.0, seed=3)
    leaves = np.vstack([first.path[1], first.path[len(first.path) // 2]])
    res = planner.plan(q.start, q.goal_config, timeout=5.0, seed=3, leaves=leaves)
    assert res.success, res.status
    assert res.extra["leaf"] in (0, 1, 2)
    end = q.goal_config if res.extra["leaf"] == 0 else leaves[res.extra["leaf"] - 1]
    assert np.array_equal(res.path[-1], end) and np.array_equal(res.path[0], q.start)
    assert _dense_ok(hard_world, res.path)
    assert "leaf" not in first.extra
