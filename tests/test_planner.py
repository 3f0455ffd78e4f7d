import re

import numpy as np
import pytest
import trimesh

import hybridmp as hm
from hybridmp.collision import interpolate
from hybridmp.ompl_planner import OMPLOptions
from hybridmp.scenarios import fixed_workspace, sample_queries


@pytest.fixture(scope="module")
def planner():
    return hm.Planner(robot="widowx", seed=0, policy=None)


HARD = fixed_workspace("hard").obstacles


def _check_success(planner, res, start, goal, obstacles):
    assert res.success and res.source == "ompl" and res.reason == ""
    assert res.path.ndim == 2 and res.path.shape[1] == 4
    assert np.array_equal(res.path[0], start)
    world = planner.world(obstacles)
    assert world.path_is_valid(res.path)
    for a, b in zip(res.path[:-1], res.path[1:]):
        assert np.all(world.is_valid_batch(interpolate(a, b, 0.0005)))
    if isinstance(goal, hm.EndEffectorGoal):
        assert goal.distance(planner.robot.task_position(res.path[-1])) <= goal.tolerance
    else:
        assert np.array_equal(res.path[-1], goal)
    assert res.time_total > 0 and res.state_checks > 0 and res.motion_checks > 0


def test_plan_joint_goal(planner):
    q = sample_queries(planner.world(HARD), 1, np.random.default_rng(0))[0]
    res = planner.plan(q.start, q.goal_config, HARD, timeout=5.0)
    _check_success(planner, res, q.start, q.goal_config, HARD)
    assert np.array_equal(res.goal_config, q.goal_config)
    dense = res.interpolated(0.025)
    assert np.all(np.linalg.norm(np.diff(dense, axis=0), axis=1) <= 0.025 + 1e-12)
    assert res.length > 0


def test_plan_end_effector_goal(planner):
    q = sample_queries(planner.world(HARD), 1, np.random.default_rng(1))[0]
    goal = hm.EndEffectorGoal(tuple(q.goal))
    res = planner.plan(q.start, goal, HARD, timeout=5.0)
    _check_success(planner, res, q.start, goal, HARD)


def test_plan_with_mesh_obstacle(planner):
    mesh = trimesh.creation.box(extents=(0.1, 0.1, 0.05))
    mesh.apply_translation((0.15, 0.0, 0.38))
    q = sample_queries(planner.world([mesh]), 1, np.random.default_rng(3))[0]
    start, goal = q.start, q.goal_config
    res = planner.plan(start, goal, [mesh], timeout=5.0)
    _check_success(planner, res, start, goal, [mesh])


def test_start_already_at_goal(planner):
    q = np.zeros(4)
    goal = hm.EndEffectorGoal(tuple(planner.robot.task_position(q)))
    res = planner.plan(q, goal, [], timeout=1.0)
    assert res.success and res.source == "trivial" and res.path.shape == (1, 4)


def test_no_path_in_time_is_a_failed_result():
    # RRT with no goal bias and a 1 mm range cannot hit an exact joint goal 5 rad away in 0.2 s.
    slow = hm.Planner(robot="widowx", ompl=OMPLOptions(planner="rrt", goal_bias=0.0, range=0.001), policy=None)
    start, goal = np.array([0.43, -0.72, -1.6, -2.53]), np.array([-1.53, -0.05, -1.11, 2.47])
    res = slow.plan(start, goal, HARD, timeout=0.2)
    assert not res.success and res.source == "none"
    assert res.reason.startswith("no collision-free path found within the time limit")
    assert "rad (joint space) from the goal configuration" in res.reason and "Approximate" not in res.reason
    assert res.extra["ompl_status"] == "Approximate solution" and res.extra["planner"] == "rrt"
    assert res.extra["closest_distance"] > 1.0  # 1 mm steps for 0.2 s get nowhere near 5 rad
    assert res.path.shape == (0, 4) and res.goal_config is None
    assert 0.15 < res.time_total < 2.0


# ---------------------------------------------------------------------------- bad input
def test_bad_start_shape(planner):
    with pytest.raises(hm.InvalidConfigurationError, match="shape"):
        planner.plan(np.zeros(3), np.zeros(4), [])
    with pytest.raises(hm.InvalidConfigurationError, match="shape"):
        planner.plan(np.zeros((1, 4)), np.zeros(4), [])


def test_nan_and_inf(planner):
    with pytest.raises(hm.InvalidConfigurationError, match="NaN"):
        planner.plan([0.0, np.nan, 0.0, 0.0], np.zeros(4), [])
    with pytest.raises(hm.InvalidConfigurationError, match="inf"):
        planner.plan(np.zeros(4), [0.0, 0.0, np.inf, 0.0], [])
    with pytest.raises(hm.InvalidConfigurationError, match="NaN"):
        hm.EndEffectorGoal((np.nan, 0.2))


def test_outside_joint_limits(planner):
    with pytest.raises(hm.JointLimitError, match="joint_2"):
        planner.plan([2.0, 0.0, 0.0, 0.0], np.zeros(4), [])
    with pytest.raises(hm.JointLimitError, match="goal"):
        planner.plan(np.zeros(4), [0.0, 0.0, 0.0, 3.0], [])


def test_start_or_goal_in_collision(planner):
    q = np.zeros(4)
    block = [hm.Box(center=planner.robot.ee_position(q), size=(0.05, 0.05, 0.05))]
    other = np.array([1.0, -0.5, 0.3, 0.0])
    with pytest.raises(hm.CollisionError, match="start"):
        planner.plan(q, other, block)
    with pytest.raises(hm.CollisionError, match="goal"):
        planner.plan(other, q, block)
    folded = np.array([1.571, 1.571, 1.745, 0.0])  # the arm folds into its own base
    assert not planner.world([]).is_valid(folded)
    with pytest.raises(hm.CollisionError):
        planner.plan(folded, q, [])


def test_end_effector_goal_in_collision(planner):
    goal_point = planner.robot.task_position(np.zeros(4))
    block = [hm.Box(center=(goal_point[0], 0.0, goal_point[1]), size=(0.2, 0.3, 0.2))]
    with pytest.raises(hm.CollisionError, match="reachable only"):
        planner.plan(np.array([-1.0, 0.0, 0.0, 0.0]), hm.EndEffectorGoal(tuple(goal_point)), block)


def test_unreachable_end_effector_goal(planner):
    with pytest.raises(hm.UnreachableGoalError):
        planner.plan(np.zeros(4), hm.EndEffectorGoal((1.5, 0.2)), [])
    with pytest.raises(hm.InvalidConfigurationError, match=r"shape \(2,\)"):
        planner.plan(np.zeros(4), hm.EndEffectorGoal((0.1, 0.0, 0.2)), [])


def test_bad_goal_tolerance():
    with pytest.raises(hm.InvalidOptionError):
        hm.EndEffectorGoal((0.2, 0.2), tolerance=0.0)
    with pytest.raises(hm.InvalidOptionError):
        hm.EndEffectorGoal((0.2, 0.2), tolerance=-1.0)


def test_degenerate_boxes(planner):
    with pytest.raises(hm.InvalidObstacleError):
        planner.plan(np.zeros(4), np.ones(4) * 0.1, [hm.Box(center=(0, 0, 0.5), size=(0, 0.1, 0.1))])
    with pytest.raises(hm.InvalidObstacleError):
        planner.plan(np.zeros(4), np.ones(4) * 0.1, [{"center": (0, 0, 0.5)}])


def test_unknown_robot():
    with pytest.raises(hm.UnknownRobotError, match="bundled"):
        hm.Planner(robot="kuka")
    with pytest.raises(hm.UnknownRobotError, match="not found"):
        hm.Planner(robot="/nonexistent/robot.urdf")


def test_non_positive_timeout(planner):
    for t in (0.0, -1.0, float("nan"), float("inf"), "soon"):
        with pytest.raises(hm.InvalidOptionError, match="timeout"):
            planner.plan(np.zeros(4), np.ones(4) * 0.1, [], timeout=t)


def test_all_errors_share_one_base():
    for exc in (hm.InvalidConfigurationError, hm.JointLimitError, hm.CollisionError, hm.UnreachableGoalError,
                hm.InvalidObstacleError, hm.InvalidOptionError, hm.UnknownRobotError):
        assert issubclass(exc, hm.HybridMPError) and issubclass(exc, ValueError)


def test_planar2_robot():
    planner = hm.Planner(robot="planar2")
    assert planner.robot.dof == 2
    res = planner.plan(np.array([-1.0, 0.5]), np.array([1.0, -0.5]), [hm.Box((0.0, 0.0, 0.5), (0.05, 0.1, 0.05))],
                       timeout=2.0)
    assert res.success
    assert planner.world([hm.Box((0.0, 0.0, 0.5), (0.05, 0.1, 0.05))]).path_is_valid(res.path)


def test_custom_urdf_path():
    from hybridmp.robot import bundled_robot_path

    planner = hm.Planner(robot=bundled_robot_path("widowx/widowx.urdf"), fixed_joints={"joint_1": 0.0},
                         ee_link="wrist_2_link", ee_offset=(-0.02, 0, 0.035), task_axes=(0, 2))
    assert planner.robot.dof == 4
    np.testing.assert_allclose(planner.robot.task_position(np.zeros(4)),
                               hm.Planner("widowx").robot.task_position(np.zeros(4)))


# ---------------------------------------------------------------------------- reproducibility
@pytest.mark.parametrize(("name", "kind"), [("rrtconnect", "end_effector"), ("rrt", "joint")])
def test_same_seed_same_path(name, kind):
    q = sample_queries(hm.Planner("widowx").world(HARD), 1, np.random.default_rng(7))[0]
    goal = q.goal_config if kind == "joint" else hm.EndEffectorGoal(tuple(q.goal))
    first = hm.Planner("widowx", ompl=OMPLOptions(planner=name), seed=3, policy=None)
    before = first.plan(q.start, goal, HARD, timeout=10.0)
    assert before.success
    # another planner with the same seed, after another query: the same path; then the first again
    other = hm.Planner("widowx", ompl=OMPLOptions(planner=name), seed=3, policy=None)
    other.plan(q.start, np.zeros(4), [], timeout=5.0)
    for planner in (other, first):
        res = planner.plan(q.start, goal, HARD, timeout=10.0)
        assert res.success
        np.testing.assert_array_equal(res.path, before.path)


def test_other_seeds_other_paths():
    q = sample_queries(hm.Planner("widowx").world(HARD), 1, np.random.default_rng(7))[0]
    lengths = {round(hm.Planner("widowx", seed=s, policy=None).plan(q.start, q.goal_config, HARD, timeout=10.0).length, 9)
               for s in range(3)}
    assert len(lengths) > 1


def test_bad_seed():
    for seed in (-1, 1.5, "0", True):
        with pytest.raises(hm.InvalidOptionError, match="seed"):
            hm.Planner("planar2", seed=seed)


# ---------------------------------------------------------------------------- options
def test_option_objects_are_checked_at_construction():
    assert hm.Planner("planar2", ompl="rrt").ompl_options == hm.OMPLOptions(planner="rrt")
    assert hm.OMPLOptions is OMPLOptions and hm.IKOptions().seeds > 0
    with pytest.raises(hm.InvalidOptionError, match="unknown OMPL planner 'astar'"):
        hm.Planner("planar2", ompl="astar")
    with pytest.raises(hm.InvalidOptionError, match="ompl must be an OMPLOptions or a planner name"):
        hm.Planner("planar2", ompl={"planner": "rrt"})
    with pytest.raises(hm.InvalidOptionError, match="ik must be an IKOptions"):
        hm.Planner("planar2", ik=hm.OMPLOptions())
    for bad in ({"seeds": 0}, {"iterations": 2.5}, {"damping": -1.0}, {"residual": float("nan")}):
        with pytest.raises(hm.InvalidOptionError, match="IKOptions"):
            hm.IKOptions(**bad)
    for bad in ({"range": "far"}, {"goal_bias": 2.0}, {"simplify": "yes"}, {"max_simplify_time": -1.0},
                {"goal_samples": 0}):
        with pytest.raises(hm.InvalidOptionError):
            hm.OMPLOptions(**bad)


def test_planner_name_shorthand_plans():
    planner = hm.Planner("planar2", ompl="rrt")
    res = planner.plan(np.array([-1.0, 0.5]), np.array([1.0, -0.5]), [], timeout=2.0)
    assert res.success and res.extra["planner"] == "rrt"


# ---------------------------------------------------------------------------- error messages
def test_collision_errors_say_what_collides(planner):
    q = np.zeros(4)
    block = [hm.Box(center=(1.0, 0.0, 1.0), size=(0.05, 0.05, 0.05)),
             hm.Box(center=planner.robot.ee_position(q), size=(0.05, 0.05, 0.05))]
    with pytest.raises(hm.CollisionError, match=r"start configuration .* link 'wrist_2_link' hits obstacle 1 \(box") as exc:
        planner.plan(q, np.array([1.0, -0.5, 0.3, 0.0]), block)
    assert [(c.link, c.obstacle) for c in exc.value.contacts] == [("wrist_2_link", 1)]
    folded = np.array([1.571, 1.571, 1.745, 0.0])  # the arm folds into its own base
    with pytest.raises(hm.CollisionError, match=r"goal configuration .* links 'arm_base_link' and 'forearm_link'"):
        planner.plan(np.array([1.0, -0.5, 0.3, 0.0]), folded, [])
    goal_point = planner.robot.task_position(q)
    wall = [hm.Box(center=(goal_point[0], 0.0, goal_point[1]), size=(0.2, 0.3, 0.2))]
    with pytest.raises(hm.CollisionError, match=r"reachable only by .* hits obstacle 0 \(box at"):
        planner.plan(np.array([-1.0, 0.0, 0.0, 0.0]), hm.EndEffectorGoal(tuple(goal_point)), wall)


def test_bad_tolerance_is_an_option_error():
    for tol in (-1, 0.0, float("nan"), "small"):
        with pytest.raises(hm.InvalidOptionError, match="tolerance"):
            hm.Planner("planar2", tolerance=tol)


def test_widowx_joint_1_needs_fixed_joints_to_be_freed():
    five = ["joint_1", "joint_2", "joint_3", "joint_4", "joint_5"]
    with pytest.raises(hm.UnknownRobotError, match=r"holds joint_1=0 fixed by default.*fixed_joints=\{\}"):
        hm.Planner("widowx", active_joints=five)
    assert hm.Planner("widowx", active_joints=five, fixed_joints={}).robot.dof == 5
    with pytest.raises(hm.JointLimitError, match="joint_1"):
        hm.Planner("widowx", fixed_joints={"joint_1": 3.0})


def test_failure_reason_for_an_end_effector_goal():
    slow = hm.Planner(robot="widowx", ompl=OMPLOptions(planner="rrt", goal_bias=0.0, range=0.001), policy=None)
    start = np.array([0.43, -0.72, -1.6, -2.53])
    goal = hm.EndEffectorGoal(tuple(slow.robot.task_position(np.array([-1.53, -0.05, -1.11, 2.47]))))
    res = slow.plan(start, goal, HARD, timeout=1.0)  # 0.3 s once left no search time under load
    assert not res.success and res.source == "none"
    match = re.search(r"the closest it got was the end effector ([0-9.e-]+) m from the goal point", res.reason)
    assert match, res.reason
    assert float(match.group(1)) == pytest.approx(res.extra["closest_distance"], rel=1e-2)
    assert res.extra["closest_distance"] > goal.tolerance


def test_the_last_world_is_reused_for_the_same_obstacles(planner):
    first = planner.world(HARD)
    assert planner.world(list(HARD)) is first  # equal boxes: the same FCL world
    other = planner.world(HARD[:2])
    assert other is not first and len(other.obstacles) == 2
    assert planner.world(HARD) is not first  # one world is kept, the last
