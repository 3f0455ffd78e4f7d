"""The hybrid planner: the shipped policy first, certified, OMPL only when needed."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import torch

import hybridmp as hm
from hybridmp.collision import interpolate
from hybridmp.hybrid import HybridOptions, neural_attempts
from hybridmp.mdp import MDPConfig
from hybridmp.networks import (
    Actor,
    NetworkConfig,
    PolicyFileError,
    observation_scaling,
    save_policy,
)
from hybridmp.policy import choose
from hybridmp.robot import resolve_robot, robot_record
from hybridmp.scenarios import fixed_workspace

DATA = Path(__file__).resolve().parents[1] / "training" / "data"
SIMPLE = fixed_workspace("simple").obstacles
HARD = fixed_workspace("hard").obstacles


def _test_queries(scenario: str, n: int, split: str = "test"):
    z = np.load(DATA / f"queries-{scenario}.npz", allow_pickle=False)
    return z[f"{split}__starts"][:n], z[f"{split}__goals"][:n], z[f"{split}__goal_configs"][:n]


@pytest.fixture(scope="module")
def planner():
    return hm.Planner("widowx", seed=0)


@pytest.fixture(scope="module")
def simple_queries(planner):
    """Simple test queries split by whether the shipped simple policy alone solves them."""
    # (it solves nearly all: tests that need a failing rollout block its path with a box)
    starts, goals, configs = _test_queries("simple", 30)
    solved, unsolved = [], []
    for s, g, c in zip(starts, goals, configs):
        res = planner.plan(s, hm.EndEffectorGoal(tuple(g)), SIMPLE, timeout=10.0)
        (solved if res.source == "nmp" else unsolved).append((s, g, c))
    assert len(solved) >= 20, "the shipped simple policy should solve most simple test queries"
    return solved, unsolved


def assert_valid(planner, res, start, goal, obstacles):
    """Success, exact start, goal reached, joint limits, certified and densely collision-free."""
    assert res.success, res.reason
    world = planner.world(obstacles)
    assert np.array_equal(res.path[0], start)
    assert np.all(planner.robot.within_limits(res.path))
    assert np.all(world.is_motion_valid_batch(res.path[:-1], res.path[1:]))
    for a, b in zip(res.path[:-1], res.path[1:]):
        assert np.all(world.is_valid_batch(interpolate(a, b, 0.002)))
    if isinstance(goal, hm.EndEffectorGoal):
        assert goal.distance(planner.robot.task_position(res.path[-1])) <= goal.tolerance
    else:
        assert np.array_equal(res.path[-1], goal)


# ------------------------------------------------------------------------------------- nmp
def test_a_query_the_policy_solves_never_calls_ompl(planner, simple_queries):
    s, g, _ = simple_queries[0][0]
    goal = hm.EndEffectorGoal(tuple(g))
    res = planner.plan(s, goal, SIMPLE)
    assert res.source == "nmp" and res.ompl_calls == 0 and res.time_ompl == 0.0
    assert res.extra["policy"] == "simple" and "policy_note" not in res.extra
    assert res.extra["nmp_reached"] and res.extra["nmp_first_invalid"] == -1
    assert res.motion_checks >= len(res.path) - 1 and res.time_nmp > 0
    assert_valid(planner, res, s, goal, SIMPLE)


def _chosen(res) -> str:
    """The policy the planner chose (the first to roll out; a second opinion may have found the path)."""
    return res.extra.get("policies_tried", [res.extra["policy"]])[0]


def test_the_policy_for_the_workspace_is_chosen(planner):
    start = np.zeros(4)
    goal = hm.EndEffectorGoal(tuple(planner.robot.task_position(np.array([0.3, 0.2, 0.1, 0.0]))))
    assert _chosen(planner.plan(start, goal, HARD)) == "hard"
    assert _chosen(planner.plan(start, goal, list(reversed(SIMPLE)))) == "simple"
    other = planner.plan(start, goal, [hm.Box((0.3, 0.0, 0.4), (0.05, 0.05, 0.05))])  # a user's own box
    assert _chosen(other) == "vision" and "policy_note" not in other.extra  # the image policy sees it
    assert other.extra["policy"] in [p.name for p in planner.policies if p.image]
    unseen = planner.plan(start, goal, [hm.Box((0.0, 0.3, 0.3), (0.05, 0.05, 0.05))])  # off the arm's plane
    assert unseen.extra["policy"] == "simple" and "cannot see" in unseen.extra["policy_note"]
    assert hm.Planner("widowx", policy=None).plan(start, goal, HARD).extra["policy"] is None
    assert hm.Planner("planar2").policies == []


def test_joint_goal_reaches_the_exact_configuration(planner, simple_queries):
    for s, _g, c in simple_queries[0][:3]:
        res = planner.plan(s, c, SIMPLE)
        assert res.source in ("nmp", "nmp+ompl"), res.source
        assert_valid(planner, res, s, c, SIMPLE)


def test_shortcut_gives_a_shorter_certified_path(simple_queries):
    s, g, _ = simple_queries[0][1]
    goal = hm.EndEffectorGoal(tuple(g))
    dense = hm.Planner("widowx").plan(s, goal, SIMPLE)
    short_planner = hm.Planner("widowx", hybrid=HybridOptions(shortcut=True))
    short = short_planner.plan(s, goal, SIMPLE)
    assert dense.source == short.source == "nmp"
    assert len(short.path) < len(dense.path) and short.length <= dense.length + 1e-9
    assert_valid(short_planner, short, s, goal, SIMPLE)


# -------------------------------------------------------------------------------- handover
def _blocked(planner, s, g):
    """The simple obstacles plus a small box on the policy's own path (its middle waypoint)."""
    path = planner.plan(s, hm.EndEffectorGoal(tuple(g)), SIMPLE).path
    world = planner.world(SIMPLE)
    for k in range(len(path) // 2, len(path) - 5):
        p = planner.robot.ee_position(path[k])
        box = hm.Box(tuple(p), (0.02, 0.05, 0.02))
        if world.with_obstacles([*SIMPLE, box]).is_valid(s):
            return [*SIMPLE, box]
    pytest.skip("no blocking box found")


@pytest.mark.parametrize("handover", ["join", "start", "perturb", "perturb-join", "bridge"])
def test_a_blocked_policy_path_gives_a_valid_ompl_or_joined_path(planner, simple_queries, handover):
    s, g, _ = simple_queries[0][2]
    obstacles = _blocked(planner, s, g)
    goal = hm.EndEffectorGoal(tuple(g))
    hp = hm.Planner("widowx", policy="simple", hybrid=HybridOptions(handover=handover, shield=False))
    res = hp.plan(s, goal, obstacles, timeout=20.0)
    assert res.extra["nmp_first_invalid"] >= 0 and res.extra["handover"] == handover
    assert res.source in ("ompl", "nmp+ompl", "nmp")
    assert res.source == "nmp" or res.ompl_calls >= 1
    assert "another workspace" in res.extra["policy_note"]
    assert_valid(hp, res, s, goal, obstacles)


def test_joined_paths_are_continuous_and_certified_at_the_seam(planner, simple_queries):
    s, g, _ = simple_queries[0][2]
    obstacles = _blocked(planner, s, g)
    goal = hm.EndEffectorGoal(tuple(g))
    dense = hm.Planner("widowx", policy="simple", hybrid=HybridOptions(handover="join", shortcut_prefix=False, shield=False))
    res = dense.plan(s, goal, obstacles, timeout=20.0)
    assert res.source == "nmp+ompl", res.source
    k = res.extra["join_step"]
    assert 0 < k <= res.extra["nmp_first_invalid"] - HybridOptions().backoff
    # the neural prefix (the policy's own 0.025-rad steps up to the seam), then OMPL's path
    alone = dense.plan(s, goal, SIMPLE)  # the same rollout, unblocked
    np.testing.assert_array_equal(res.path[: k + 1], alone.path[: k + 1])
    world = dense.world(obstacles)
    seam = res.path[k - 1: k + 2]
    assert np.all(world.is_motion_valid_batch(seam[:-1], seam[1:]))
    assert_valid(dense, res, s, goal, obstacles)
    # the same policy (auto would pick the image policy, which may plan around the box itself)
    joining = hm.Planner("widowx", seed=0, policy="simple", hybrid=HybridOptions(handover="join", shield=False))
    short = joining.plan(s, goal, obstacles, timeout=20.0)  # by default with the prefix shortcut
    assert short.source == "nmp+ompl" and len(short.path) < len(res.path)
    assert_valid(joining, short, s, goal, obstacles)


def test_bridges_go_around_where_the_rollout_collides(planner, simple_queries):
    """``"bridge"``: the policy's own path up to a few steps before the box, an OMPL bridge
    around it, then the policy's path again (or a bridge to the goal); certified throughout."""
    s, g, _ = simple_queries[0][2]
    obstacles = _blocked(planner, s, g)
    goal = hm.EndEffectorGoal(tuple(g))
    opts = HybridOptions(handover="bridge", shortcut_prefix=False, shield=False)
    bridging = hm.Planner("widowx", seed=0, policy="simple", hybrid=opts)
    res = bridging.plan(s, goal, obstacles, timeout=20.0)
    assert res.source == "nmp+ompl", (res.source, res.reason)
    assert res.extra["handover"] == "bridge" and 1 <= res.extra["bridges"] <= opts.max_bridges
    assert res.ompl_calls == res.extra["bridges"]
    k = res.extra["nmp_first_invalid"] - opts.backoff
    assert k > 0
    alone = bridging.plan(s, goal, SIMPLE)  # the same rollout, unblocked
    np.testing.assert_array_equal(res.path[: k + 1], alone.path[: k + 1])
    assert_valid(bridging, res, s, goal, obstacles)
    # joint goals end at the exact configuration
    cfg = bridging.plan(s, goal, obstacles, timeout=20.0).path[-1]
    joint = bridging.plan(s, cfg, obstacles, timeout=20.0)
    assert joint.source in ("nmp+ompl", "ompl", "nmp")
    assert_valid(bridging, joint, s, cfg, obstacles)


@pytest.mark.parametrize("field, value", [("bridge_timeout", 0.0), ("bridge_timeout", -1.0),
                                          ("bridge_timeout", float("nan")), ("max_bridges", 0),
                                          ("max_bridges", 1.5), ("handover", "bridges")])
def test_bad_bridge_options_raise(field, value):
    with pytest.raises(hm.InvalidOptionError, match=field if field != "handover" else "unknown handover"):
        HybridOptions(**{field: value})


# ------------------------------------------------------------------------------- plan_many
@pytest.mark.parametrize("scenario", ["simple", "hard"])
def test_plan_many_agrees_with_plan(scenario):
    # Bridges get 2 s here, not the default 0.1 s: a seeded bridge that needs tens of
    # milliseconds then finishes whatever the machine's load, so plan and plan_many take the same
    # branch (with 0.1 s, one loaded CI run saw plan_many's bridge succeed and plan's time out).
    planner = hm.Planner("widowx", seed=0, hybrid=HybridOptions(bridge_timeout=2.0))
    starts, points, configs = _test_queries(scenario, 1000, "validation") if scenario == "hard" else \
        _test_queries(scenario, 60)
    obstacles = fixed_workspace(scenario).obstacles
    if scenario == "hard":  # 3 queries the policy fails (OMPL takes over) and 3 it solves
        world = planner.world(obstacles)
        policy = choose(planner.policies, obstacles)
        att = neural_attempts(policy, world, starts, points, np.full(len(starts), 0.04), planner.hybrid, None)
        failed = [i for i, a in enumerate(att) if not a.success][:3]
        assert len(failed) == 3, "the hard policy (validation success 0.98) should fail some of the 1000 queries"
        keep = failed + [i for i, a in enumerate(att) if a.success][:3]
    else:
        keep = list(range(6))
    starts, points, configs = starts[keep], points[keep], configs[keep]
    goals = [hm.EndEffectorGoal(tuple(g)) for g in points[:-1]] + [configs[-1]]  # one joint goal too
    starts = np.vstack([starts, configs[:1]])  # and a trivial query: already at its goal configuration
    goals.append(configs[0])
    many = planner.plan_many(starts, goals, obstacles, timeout=30.0)
    assert len(many) == len(starts) and many[-1].source == "trivial"
    if scenario == "hard":  # the hard policy fails some of them: OMPL runs for those only
        assert any(m.ompl_calls for m in many)
    for s, goal, m in zip(starts, goals, many):
        one = planner.plan(s, goal, obstacles, timeout=30.0)
        assert (m.success, m.source, m.ompl_calls, m.reason) == (one.success, one.source, one.ompl_calls, one.reason)
        np.testing.assert_array_equal(m.path, one.path)
        assert m.extra == one.extra
        assert min(m.time_nmp, m.time_ompl, m.time_validation) >= 0
        assert m.time_total >= m.time_nmp + m.time_ompl
        if m.source != "trivial":
            assert m.motion_checks > 0 and m.time_nmp > 0
            assert_valid(planner, m, s, goal, obstacles)


def test_plan_many_shares_add_up(planner):
    starts, points, _ = _test_queries("simple", 5)
    goals = [hm.EndEffectorGoal(tuple(g)) for g in points]
    world = planner.world(SIMPLE)
    before = world.counter.snapshot()
    many = planner.plan_many(starts, goals, SIMPLE)
    spent = world.counter.since(before)
    assert all(m.source == "nmp" for m in many)
    assert sum(m.motion_checks for m in many) == spent.motion_checks
    assert sum(m.state_checks for m in many) == spent.state_checks


def test_plan_many_checks_every_query_first(planner):
    starts = np.zeros((2, 4))
    with pytest.raises(hm.JointLimitError, match="query 1"):
        planner.plan_many(starts, [np.zeros(4), np.full(4, 9.0)], SIMPLE)
    with pytest.raises(hm.InvalidConfigurationError, match="2 starts but 1 goals"):
        planner.plan_many(starts, [np.zeros(4)], SIMPLE)
    with pytest.raises(hm.UnreachableGoalError, match="query 1: no configuration"):
        planner.plan_many(starts, [np.array([0.3, 0.2, 0.1, 0.0]), hm.EndEffectorGoal((1.5, 0.2))], SIMPLE)


def test_a_policy_object_is_checked_against_the_robot(planner):
    simple = planner.policies[0]
    five = dict(active_joints=["joint_1", "joint_2", "joint_3", "joint_4", "joint_5"], fixed_joints={})
    with pytest.raises(PolicyFileError, match="trained for robot"):
        hm.Planner("widowx", policy=simple, **five)
    auto = hm.Planner("widowx", **five)  # no shipped policy for the 5-joint arm: OMPL alone, and it says so
    assert auto.policies == []
    res = auto.plan(np.zeros(5), np.array([0.0, 0.3, 0.2, 0.1, 0.0]), [])
    assert res.success and res.extra["policy"] is None and "no shipped policy" in res.extra["policy_note"]


def test_a_mesh_changed_in_place_is_seen(planner):
    import trimesh

    mesh = trimesh.creation.box(extents=(0.05, 0.05, 0.05))
    mesh.apply_translation((0.4, 0.0, 0.45))
    obstacle = hm.MeshObstacle(mesh)
    q = np.zeros(4)
    assert planner.world([obstacle]).is_valid(q)
    mesh.apply_translation(np.r_[planner.robot.ee_position(q)] - (0.4, 0.0, 0.45))  # onto the end effector
    assert not planner.world([obstacle]).is_valid(q)
    with pytest.raises(hm.CollisionError):
        planner.plan(q, np.array([0.3, 0.2, 0.1, 0.0]), [obstacle])


# ------------------------------------------------------------------------------- bad input
def _save(path, robot, *, image=False, scenario="test", workspace=None, goal_joints=False, scaling_joints=None):
    off, scale = observation_scaling(robot, goal_joints=goal_joints if scaling_joints is None else scaling_joints)
    actor = Actor(off, scale, robot.dof, NetworkConfig(image=image, embed_dim=16, goal_joints=goal_joints))
    torch.manual_seed(0)
    return save_policy(path, actor, mdp=dataclasses.asdict(MDPConfig()),
                       robot=robot_record(robot), scenario=scenario, workspace=workspace)


def test_policy_for_another_robot_is_refused(tmp_path):
    path = _save(tmp_path / "planar.pt", resolve_robot("planar2"))
    with pytest.raises(PolicyFileError, match="planar2.*widowx|widowx.*planar2"):
        hm.Planner("widowx", policy=path)


def test_corrupt_or_missing_policy_file(tmp_path):
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a policy")
    with pytest.raises(PolicyFileError, match="bad.pt"):
        hm.Planner("widowx", policy=bad)
    with pytest.raises(PolicyFileError, match="does not exist"):
        hm.Planner("widowx", policy=tmp_path / "missing.pt")
    with pytest.raises(PolicyFileError, match="no shipped policy 'cluttered'"):
        hm.Planner("widowx", policy="cluttered")
    with pytest.raises(hm.InvalidOptionError, match="policy must be"):
        hm.Planner("widowx", policy=3)
    with pytest.raises(hm.InvalidOptionError, match="handover"):
        HybridOptions(handover="teleport")
    with pytest.raises(hm.InvalidOptionError, match="hybrid must be"):
        hm.Planner("widowx", hybrid={"handover": "join"})


def test_obstacles_an_image_policy_cannot_see_fall_back_to_ompl(tmp_path):
    widowx = resolve_robot("widowx")
    path = _save(tmp_path / "image.pt", widowx, image=True, scenario="vision")
    planner = hm.Planner("widowx", policy=path)
    start, goal = np.zeros(4), np.array([0.4, 0.3, -0.2, 0.1])
    outside = [hm.Box((0.0, 0.3, 0.3), (0.05, 0.05, 0.05))]  # off the arm's plane
    res = planner.plan(start, goal, outside)
    assert res.success and res.source == "ompl" and res.reason == ""  # reason is for failures
    assert "cannot see" in res.extra["policy_note"] and "plane" in res.extra["policy_note"]
    seen = planner.plan(start, goal, [hm.Box((0.3, 0.0, 0.4), (0.05, 0.05, 0.05))])
    assert seen.success and seen.reason == "" and "nmp_steps" in seen.extra
    assert "cannot see" not in seen.extra.get("policy_note", "")
    # with a fixed-workspace policy among the candidates, that one tries instead of OMPL alone
    both = hm.Planner("widowx", policy=[path, "simple"])
    assert [p.name for p in both.policies] == ["image", "simple"]
    res = both.plan(start, goal, outside)
    assert res.success and res.extra["policy"] == "simple" and "nmp_steps" in res.extra
    assert "cannot see" in res.extra["policy_note"] and "'simple'" in res.extra["policy_note"]
    assert both.plan(start, goal, [hm.Box((0.3, 0.0, 0.4), (0.05, 0.05, 0.05))]).extra["policy"] == "image"
    for bad in ([], [None], ["auto"], [[path]]):
        with pytest.raises(hm.InvalidOptionError, match="policy"):
            hm.Planner("widowx", policy=bad)


def test_a_timeout_shorter_than_the_rollout_gives_an_honest_result(planner, simple_queries):
    s, g, _ = simple_queries[0][0]
    goal = hm.EndEffectorGoal(tuple(g))
    solved = planner.plan(s, goal, SIMPLE, timeout=1e-6)
    assert solved.success and solved.source == "nmp" and solved.extra["over_time"]
    assert_valid(planner, solved, s, goal, SIMPLE)
    obstacles = _blocked(planner, s, g)  # blocks the simple policy's path
    failed = hm.Planner("widowx", policy="simple", seed=0, hybrid=HybridOptions(shield=False)).plan(
        s, goal, obstacles, timeout=1e-6)  # (the shield would steer the rollout around the box)
    assert not failed.success and failed.source == "none" and "no time left" in failed.reason
    assert failed.ompl_calls == 0 and failed.extra["nmp_first_invalid"] >= 0


def test_goals_the_policy_cannot_reach_raise_as_without_it(planner):
    """The policy tries first; the bad goal is then reported as pure OMPL reports it."""
    with pytest.raises(hm.UnreachableGoalError):
        planner.plan(np.zeros(4), hm.EndEffectorGoal((1.5, 0.2)), [])
    goal_point = planner.robot.task_position(np.zeros(4))
    block = [hm.Box(center=(goal_point[0], 0.0, goal_point[1]), size=(0.2, 0.3, 0.2))]
    with pytest.raises(hm.CollisionError, match="reachable only"):
        planner.plan(np.array([-1.0, 0.0, 0.0, 0.0]), hm.EndEffectorGoal(tuple(goal_point)), block)
    with pytest.raises(hm.InvalidConfigurationError, match=r"shape \(2,\)"):
        planner.plan(np.zeros(4), hm.EndEffectorGoal((0.1, 0.0, 0.2)), [])


@pytest.mark.parametrize("handover", ["join", "start", "perturb", "perturb-join", "bridge"])
def test_a_joint_goal_the_start_already_reaches_in_task_space_goes_to_ompl(handover):
    """The start's end-effector point is within the policy's tolerance of the goal's: the
    rollout takes no step, so OMPL plans from the start (perturbed rollouts used to recurse)."""
    planner = hm.Planner("widowx", hybrid=HybridOptions(handover=handover))
    start = np.array([0.3, 0.2, 0.1, 0.0])
    goal = start + np.array([0.0, 0.0, 0.0, 0.5])  # the wrist roll barely moves the end-effector point
    res = planner.plan(start, goal, [])
    assert res.source == "ompl" and res.extra["nmp_steps"] == 0 and res.extra["handover"] == "start"
    assert_valid(planner, res, start, goal, [])


class _Recorder:
    """The policy's actor, recording the goal columns of every observation it is given."""

    def __init__(self, actor, dof: int) -> None:
        self.actor, self.image, self.dof, self.seen = actor, actor.image, dof, []

    def __call__(self, obs, embedding=None):
        self.seen.append(np.array(obs[:, self.dof:], float))
        return self.actor(obs, embedding)


def test_a_goal_joints_policy_reads_the_goal_configuration(tmp_path):
    """Goal rows [point, joints]: a joint goal's own joints; an end-effector goal's valid IK
    solution nearest the start; the same rows from plan_many."""
    from hybridmp.policy import load

    widowx = resolve_robot("widowx")
    pol = load(_save(tmp_path / "gj.pt", widowx, goal_joints=True), widowx)
    assert pol.goal_joints and pol.actor.weights[0].shape[0] == 2 * widowx.dof + widowx.task_dim
    rec = _Recorder(pol.actor, widowx.dof)
    planner = hm.Planner("widowx", policy=dataclasses.replace(pol, actor=rec))
    start, goal_q = np.zeros(4), np.array([0.4, 0.3, -0.2, 0.1])
    point = widowx.task_position(goal_q)
    planner.plan(start, goal_q, [], timeout=2.0)
    np.testing.assert_allclose(rec.seen[0][0], np.concatenate([point, goal_q]), atol=1e-6)  # float32 rows
    ee = hm.EndEffectorGoal(tuple(point), 0.04)
    ik = planner.goal_configurations(planner.world([]), ee, near=start)[0]
    rec.seen.clear()
    planner.plan(start, ee, [], timeout=2.0)
    np.testing.assert_allclose(rec.seen[0][0], np.concatenate([point, ik]), atol=1e-6)
    assert np.linalg.norm(widowx.task_position(ik) - point) <= 0.04
    rec.seen.clear()
    planner.plan_many(np.array([start, start]), [goal_q, ee], [], timeout=2.0)
    np.testing.assert_allclose(rec.seen[0], [np.concatenate([point, goal_q]), np.concatenate([point, ik])], atol=1e-6)


@pytest.mark.parametrize("handover", ["start", "bridge"])
def test_ik_runs_once_per_query_for_a_goal_joints_policy(tmp_path, monkeypatch, handover):
    """An end-effector goal and a goal-joints policy: the IK that gives the policy its goal row
    also gives OMPL its goal states (the same solutions as a fresh call), not solved twice
    (``"bridge"``: nor for a bridge to the goal)."""
    import hybridmp.query as query_module
    from hybridmp.policy import load

    widowx = resolve_robot("widowx")
    pol = load(_save(tmp_path / "gj.pt", widowx, goal_joints=True), widowx)  # untrained: it hands over
    planner = hm.Planner("widowx", policy=pol, hybrid=HybridOptions(handover=handover))
    start = np.zeros(4)
    ee = hm.EndEffectorGoal(tuple(widowx.task_position(np.array([0.4, 0.3, -0.2, 0.1]))), 0.04)
    fresh = planner.goal_configurations(planner.world([]), ee, near=start)
    calls = []
    real = query_module.goal_configurations
    monkeypatch.setattr(query_module, "goal_configurations", lambda *a, **k: calls.append(1) or real(*a, **k))
    res = planner.plan(start, ee, [], timeout=5.0)
    assert res.success and len(calls) == 1
    assert res.source == ("ompl" if handover == "start" else "nmp+ompl"), res.source
    assert np.linalg.norm(widowx.task_position(res.path[-1]) - np.asarray(ee.position)) <= 0.04
    if handover == "start" or res.extra["nmp_reached"] is False:  # the path ends at an OMPL goal state
        assert any(np.allclose(res.path[-1], q) for q in fresh)  # the same solutions


def test_a_policy_file_whose_inputs_do_not_fit_is_refused(tmp_path):
    widowx = resolve_robot("widowx")
    path = _save(tmp_path / "odd.pt", widowx, goal_joints=True, scaling_joints=False)
    with pytest.raises(PolicyFileError, match="reads 6 observation values.*have 10"):
        hm.Planner("widowx", policy=path)


# ------------------------------------------------------------------------- second opinions
@pytest.fixture(scope="module")
def vision_rescues(planner):
    """Vision validation queries whose shipped vision policy fails and a shipped alternate
    (``vision_alt*``) solves: ``(start, goal point, workspace obstacles)``."""
    from hybridmp.hybrid import neural_attempt
    from hybridmp.scenarios import vision_workspaces

    z = np.load(DATA / "queries-vision.npz", allow_pickle=False)
    spaces = vision_workspaces()
    primary = choose(planner.policies, spaces[800].obstacles)
    alternates = [p for p in planner.policies if p.image and p is not primary]
    assert primary.name == "vision" and alternates, "the package ships vision alternates"
    found = []
    for s, g, w in zip(z["validation__starts"][:200], z["validation__goals"][:200], z["validation__workspace"][:200]):
        obstacles = spaces[int(w)].obstacles
        world = planner.world(obstacles)
        if neural_attempt(primary, world, s, g, 0.04, planner.hybrid, primary.embedding(obstacles)).success:
            continue
        if any(neural_attempt(a, world, s, g, 0.04, planner.hybrid, a.embedding(obstacles)).success
               for a in alternates[: planner.hybrid.alternates]):
            found.append((s, g, obstacles))
        if len(found) == 3:
            break
    assert found, "the alternates should solve some of the queries the vision policy fails (union 0.83 vs 0.77)"
    return found


def test_a_second_opinion_rescues_a_failed_rollout(planner, vision_rescues):
    alone = hm.Planner("widowx", seed=0, hybrid=HybridOptions(alternates=0))
    for s, g, obstacles in vision_rescues:
        goal = hm.EndEffectorGoal(tuple(g))
        res = planner.plan(s, goal, obstacles, timeout=10.0)
        assert res.source == "nmp" and res.ompl_calls == 0
        tried = res.extra["policies_tried"]
        assert tried[0] == "vision" and res.extra["policy"] == tried[-1] != "vision"
        assert_valid(planner, res, s, goal, obstacles)
        first = alone.plan(s, goal, obstacles, timeout=10.0)  # without second opinions: OMPL's turn
        assert first.source != "nmp" and first.extra["policy"] == "vision" and "policies_tried" not in first.extra


def test_plan_many_asks_the_same_second_opinions(planner, vision_rescues):
    # the rescued query among the other shipped (planned, so plannable) queries of its workspace,
    # and that workspace's test queries
    from hybridmp.scenarios import vision_workspaces

    s0, g0, obstacles = vision_rescues[0]
    z = np.load(DATA / "queries-vision.npz", allow_pickle=False)
    spaces = vision_workspaces()
    w0 = next(int(w) for w in np.unique(z["validation__workspace"]) if spaces[int(w)].obstacles == obstacles)
    starts, goal_points = [s0], [g0]
    for split in ("validation", "test"):
        for s, g, w in zip(z[f"{split}__starts"], z[f"{split}__goals"], z[f"{split}__workspace"]):
            if int(w) == w0 and not np.array_equal(s, s0) and len(starts) < 8:
                starts.append(s)
                goal_points.append(g)
    assert len(starts) >= 2
    starts = np.vstack(starts)
    goals = [hm.EndEffectorGoal(tuple(g)) for g in goal_points]
    many = planner.plan_many(starts, goals, obstacles, timeout=30.0)
    assert many[0].source == "nmp" and len(many[0].extra["policies_tried"]) > 1
    for s, goal, m in zip(starts, goals, many):
        one = planner.plan(s, goal, obstacles, timeout=30.0)
        assert (m.success, m.source, m.ompl_calls) == (one.success, one.source, one.ompl_calls)
        np.testing.assert_array_equal(m.path, one.path)
        assert m.extra == one.extra
        assert_valid(planner, m, s, goal, obstacles)


def test_second_opinions_come_from_policies_that_know_the_obstacles(planner):
    from hybridmp.policy import able

    names = [p.name for p in able(planner.policies, HARD)]
    assert names[0] == "hard" and "simple" not in names  # exact first, then the image policies
    assert all(p.image for p in able(planner.policies, HARD)[1:])
    assert "simple" not in [p.name for p in able(planner.policies, [hm.Box((0.2, 0, 0.2), (0.05, 0.02, 0.05))])]
    with pytest.raises(hm.InvalidOptionError, match="alternates"):
        HybridOptions(alternates=-1)


# --------------------------------------------------------------- roots of the OMPL search
@pytest.fixture(scope="module")
def vision_failures(planner):
    """Vision validation queries where the shipped vision policy and its alternates all fail:
    ``(start, goal point, workspace obstacles)``."""
    from hybridmp.hybrid import neural_attempt
    from hybridmp.scenarios import vision_workspaces

    z = np.load(DATA / "queries-vision.npz", allow_pickle=False)
    spaces = vision_workspaces()
    tried = [p for p in planner.policies if p.image][: 1 + planner.hybrid.alternates]
    found = []
    for s, g, w in zip(z["validation__starts"][:300], z["validation__goals"][:300], z["validation__workspace"][:300]):
        obstacles = spaces[int(w)].obstacles
        world = planner.world(obstacles)
        if not any(neural_attempt(p, world, s, g, 0.04, planner.hybrid, p.embedding(obstacles)).success for p in tried):
            found.append((s, g, obstacles))
        if len(found) == 6:
            break
    assert len(found) == 6, "the vision policies fail some validation queries together (union ~0.87)"
    return found


def test_the_search_from_the_start_also_grows_from_the_failed_rollouts(vision_failures):
    with_roots = hm.Planner("widowx", seed=0, hybrid=HybridOptions(handover="start", leaves=0))
    without = hm.Planner("widowx", seed=0, hybrid=HybridOptions(handover="start", roots=0, leaves=0))
    rooted = 0
    for s, g, obstacles in vision_failures:
        goal = hm.EndEffectorGoal(tuple(g))
        res = with_roots.plan(s, goal, obstacles, timeout=10.0)
        assert_valid(with_roots, res, s, goal, obstacles)
        plain = without.plan(s, goal, obstacles, timeout=10.0)
        assert plain.source == "ompl" and "ompl_root" not in plain.extra
        if res.source == "ompl":
            assert "ompl_root" not in res.extra
            continue
        rooted += 1
        root = res.extra["ompl_root"]
        assert res.source == "nmp+ompl" and root["policy"] in res.extra["policies_tried"] and root["step"] > 0
        # the seam: the rollout's waypoint at that step is on the path, bit for bit
        policy = next(p for p in with_roots.policies if p.name == root["policy"])
        from hybridmp.hybrid import neural_attempt

        world = with_roots.world(obstacles)
        attempt = neural_attempt(policy, world, s, g, 0.04, with_roots.hybrid, policy.embedding(obstacles))
        assert root["step"] <= attempt.first_invalid or attempt.first_invalid < 0
        assert (res.path == attempt.path[root["step"]]).all(axis=1).any()
        many = with_roots.plan_many(s[None], [goal], obstacles, timeout=10.0)[0]
        np.testing.assert_array_equal(many.path, res.path)
        assert many.extra["ompl_root"] == root
    assert rooted >= 2, "most of these searches should connect from a rollout's waypoint"
    with pytest.raises(hm.InvalidOptionError, match="roots"):
        HybridOptions(roots=-1)


def test_the_search_from_the_start_may_end_on_a_rollouts_certified_tail(planner):
    """leaves: the from-start search also ends at waypoints of the failed rollouts' certified
    tails (continued past their collisions to the goal); such a path is joined to that tail,
    certified and in the goal, and plan_many gives the same."""
    from hybridmp.hybrid import Handover, neural_attempt
    from hybridmp.result import Run
    from hybridmp.scenarios import vision_workspaces

    with_leaves = hm.Planner("widowx", seed=0, hybrid=HybridOptions(handover="start", roots=0, shield=False))
    without = hm.Planner("widowx", seed=0, hybrid=HybridOptions(handover="start", roots=0, leaves=0, shield=False))
    z = np.load(DATA / "queries-vision.npz", allow_pickle=False)
    spaces = vision_workspaces()
    tried = [p for p in planner.policies if p.image][: 1 + planner.hybrid.alternates]
    leafed = handed = 0
    for s, g, w in zip(z["validation__starts"][:300], z["validation__goals"][:300], z["validation__workspace"][:300]):
        obstacles = spaces[int(w)].obstacles
        world = with_leaves.world(obstacles)
        if any(neural_attempt(p, world, s, g, 0.04, with_leaves.hybrid, p.embedding(obstacles)).success for p in tried):
            continue
        handed += 1
        goal = hm.EndEffectorGoal(tuple(g))
        res = with_leaves.plan(s, goal, obstacles, timeout=10.0)
        assert_valid(with_leaves, res, s, goal, obstacles)
        if "ompl_leaf" not in res.extra:
            assert res.source == "ompl"
            continue
        leafed += 1
        leaf = res.extra["ompl_leaf"]
        assert res.source == "nmp+ompl" and leaf["policy"] in res.extra["policies_tried"] and leaf["step"] > 0
        assert "ompl_leaf" not in without.plan(s, goal, obstacles, timeout=10.0).extra
        # the seam: the continued rollout's waypoint at that step is on the path, bit for bit, and
        # every segment of that rollout after it is certified
        policy = next(p for p in with_leaves.policies if p.name == leaf["policy"])
        emb = policy.embedding(obstacles)
        attempt = neural_attempt(policy, world, s, g, 0.04, with_leaves.hybrid, emb)
        handover = Handover(with_leaves.robot, with_leaves.hybrid, with_leaves.ompl_options, with_leaves.ik_options, 0)
        path, reached, seg_ok, _ = handover.continued(Run(world, 0.0, 10.0), policy, emb, g, 0.04, attempt)
        assert reached and seg_ok[leaf["step"]:].all() and not seg_ok[: leaf["step"]].all()
        assert (res.path == path[leaf["step"]]).all(axis=1).any()
        many = with_leaves.plan_many(s[None], [goal], obstacles, timeout=10.0)[0]
        np.testing.assert_array_equal(many.path, res.path)
        assert many.extra["ompl_leaf"] == leaf
        if leafed == 2:
            break
    assert leafed == 2, f"{handed} searches from the start and only {leafed} ended on a rollout's tail"
    with pytest.raises(hm.InvalidOptionError, match="leaves"):
        HybridOptions(leaves=-1)


def test_a_rollout_continued_past_its_collision_is_the_batched_one(planner, vision_failures):
    # the "bridge" handover continues the vision policy's rollout compiled (nmp.extend)
    from hybridmp.nmp import extend, rollout

    policy = next(p for p in planner.policies if p.name == "vision")
    for s, g, obstacles in vision_failures:
        emb = policy.embedding(obstacles)
        batch = rollout(policy.actor, planner.robot, s[None], g[None], mdp=policy.mdp, max_steps=400,
                        embedding=emb, tolerance=np.array([0.04]))
        path, reached = extend(policy.actor, planner.robot, s, g, tolerance=0.04, step_size=policy.mdp.step_size,
                               max_steps=400, embedding=emb)
        assert reached == bool(batch.reached[0])
        np.testing.assert_array_equal(path, batch.path(0))


def test_a_local_view_rollout_stops_at_the_same_step_as_the_batched_one(planner):
    """The compiled local-view steps stop at goal candidates (their own forward kinematics,
    with a margin) and only candidates are tested exactly: the single rollout ends at the same
    first step within the goal as the batched one, which tests every step, for solved and
    failed queries, in both local views."""
    from hybridmp.nmp import extend, rollout
    from hybridmp.policy import load
    from hybridmp.scenarios import vision_workspaces

    policy = next(p for p in planner.policies if p.name == "vision")
    z = np.load(DATA / "queries-vision.npz", allow_pickle=False)
    spaces = vision_workspaces()
    reached = 0
    for pol in (policy, _box_view_copy(policy, planner.robot, load)):
        for s, g, w in zip(z["validation__starts"][:25], z["validation__goals"][:25], z["validation__workspace"][:25]):
            emb = pol.embedding(spaces[int(w)].obstacles)
            batch = rollout(pol.actor, planner.robot, s[None], g[None], mdp=pol.mdp, max_steps=400, embedding=emb,
                            tolerance=np.array([0.04]))
            path, hit = extend(pol.actor, planner.robot, s, g, tolerance=0.04, step_size=pol.mdp.step_size,
                               max_steps=400, embedding=emb)
            assert hit == bool(batch.reached[0])
            np.testing.assert_array_equal(path, batch.path(0))
            reached += hit
    assert reached >= 30  # most of the 50 rollouts reach the goal


def _box_view_copy(policy, robot, load):
    """The shipped vision policy's weights read through the box-local view (a policy file in a
    temporary folder: the same networks, the view changed)."""
    import tempfile

    blob = torch.load(policy.path, map_location="cpu", weights_only=True)
    if blob["network"]["view"] == "box-local":
        return policy
    blob["network"] = {**blob["network"], "view": "box-local", "local_boxes": 8}
    path = Path(tempfile.mkdtemp()) / "vision_box.pt"
    torch.save(blob, path)
    return load(str(path), robot)
