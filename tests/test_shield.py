"""The clearance shield (:mod:`hybridmp.shield`): far from the boxes it leaves a direction alone,
near them its steps keep the margin, one compiled rollout and the batched rollout give the same
shielded path for every kind of policy, it lifts the shipped vision policy's success on unseen
workspaces, it reads only the boxes that reach the arm's plane, and the planner reports it."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import hybridmp as hm
from hybridmp.box_kernels import NO_SHIELD
from hybridmp.hybrid import HybridOptions
from hybridmp.nmp import certify, rollout, rollout_one
from hybridmp.policy import load
from hybridmp.scenarios import vision_workspaces
from hybridmp.shield import ACTIVATION, Shield, shield_for

DATA = Path(__file__).resolve().parents[1] / "training" / "data"


@pytest.fixture(scope="module")
def planner():
    return hm.Planner("widowx", seed=0)


@pytest.fixture(scope="module")
def queries():
    z = np.load(DATA / "queries-vision.npz", allow_pickle=False)
    return z["validation__starts"], z["validation__goals"], z["validation__workspace"], z["validation__expert_steps"]


@pytest.fixture(scope="module")
def spaces():
    return vision_workspaces()


def _box_clearance(shield: Shield, q: np.ndarray) -> np.ndarray:
    """The smallest rectangle distance (m) of each row of joints to the shield's boxes."""
    from hybridmp.arm_boxes import ArmBoxMinimaNumpy, obstacle_rows
    from hybridmp.arm_features import LOCAL_CLIP

    rows = np.repeat(obstacle_rows(shield.boxes, len(shield.boxes))[None], len(q), 0).astype(float)
    scaled = ArmBoxMinimaNumpy(shield.robot)(q, rows, (len(shield.boxes), 7))
    lo, hi = LOCAL_CLIP
    return ((scaled + 1) / 2 * (hi - lo) + lo).min(1)


def test_far_from_the_boxes_nothing_changes_and_near_them_the_steps_keep_the_margin(planner, spaces):
    robot = planner.robot
    rng = np.random.default_rng(3)
    world = planner.world(spaces[810].obstacles)
    shield = Shield(robot, list(world.obstacles), self_pairs=[])  # the boxes alone (the self pairs: below)
    q = robot.random_configurations(20000, rng)
    q = q[world.is_valid_batch(q)]
    h = _box_clearance(shield, q)
    q = np.concatenate([q[h > ACTIVATION][:500], q[h <= ACTIVATION]])  # mostly states near the boxes
    h = _box_clearance(shield, q)
    # random directions, and towards the nearest box (down the clearance gradient) where it is near
    d = rng.standard_normal(q.shape)
    grad = np.stack([(_box_clearance(shield, q + 1e-6 * e) - h) / 1e-6 for e in np.eye(robot.dof)], 1)
    toward = (h < 0.01)
    d[toward] = -grad[toward] + 0.3 * np.linalg.norm(grad[toward], axis=1, keepdims=True) * d[toward]
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    step = 0.025
    end = np.clip(q + step * d, robot.lower, robot.upper)
    before = np.minimum(_box_clearance(shield, end), _box_clearance(shield, 0.5 * (q + end)))
    out = d.copy()
    changed = shield.apply(q, out, step_size=step)
    far = h > ACTIVATION
    assert far.any() and (~far).any()
    np.testing.assert_array_equal(out[far], d[far])  # bit for bit
    np.testing.assert_allclose(np.linalg.norm(out, axis=1), 1.0, atol=1e-12)
    assert changed == int((np.abs(out - d).max(1) > 0).sum()) > 0
    short = ~far & (before < shield.margin) & (h > shield.margin)  # steps that would come too close
    end = np.clip(q + step * out, robot.lower, robot.upper)
    after = np.minimum(_box_clearance(shield, end), _box_clearance(shield, 0.5 * (q + end)))
    assert short.sum() > 50
    kept = (after[short] >= shield.margin).mean()
    assert kept > 0.9, f"only {kept:.2f} of the shielded steps kept the margin"
    ok = ~far & (before >= shield.margin)  # a step that keeps the margin already is left alone
    np.testing.assert_array_equal(out[ok], d[ok])


def test_the_shield_keeps_the_arm_off_itself(planner):
    """With no obstacles the shield reads the self pairs the world tests: of the 0.025-rad steps
    from valid states towards random directions, far fewer end in self-collision."""
    robot = planner.robot
    rng = np.random.default_rng(5)
    world = planner.world([])
    shield = shield_for(world)
    assert shield.boxes == [] and len(shield.self_pairs) == world.n_self_pairs > 0
    q = robot.random_configurations(20000, rng)
    q = q[world.is_valid_batch(q)]
    d = rng.standard_normal(q.shape)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    # several steps the same way: from a valid state, the first that would collide
    plain, kept = q.copy(), q.copy()
    hit_plain = np.zeros(len(q), bool)
    hit_kept = np.zeros(len(q), bool)
    for _ in range(8):
        plain = np.clip(plain + 0.025 * d, robot.lower, robot.upper)
        hit_plain |= ~world.is_valid_batch(plain)
        out = d.copy()
        shield.apply(kept, out, step_size=0.025)
        kept = np.clip(kept + 0.025 * out, robot.lower, robot.upper)
        hit_kept |= ~world.is_valid_batch(kept)
    assert hit_plain.sum() > 200
    assert hit_kept.sum() < 0.2 * hit_plain.sum(), (hit_plain.sum(), hit_kept.sum())


@pytest.mark.parametrize("name", ["vision", "vision_alt1", "simple"])
def test_one_compiled_rollout_equals_the_batched_one_with_the_shield(planner, queries, spaces, name):
    """The three compiled step loops (box-local, sdf-local, no image) shield as the batched rollout."""
    starts, goals, ws, _ = queries
    pol = load(name, planner.robot)
    changed = 0
    for w in np.unique(ws[:100]):
        rows = np.flatnonzero(ws[:100] == w)
        obstacles = spaces[int(w)].obstacles
        world = planner.world(obstacles)
        shield = shield_for(world)
        emb = np.asarray(pol.embedding(obstacles), float).reshape(1, -1) if pol.image else None
        batch = rollout(pol.actor, planner.robot, starts[rows], goals[rows], mdp=pol.mdp, max_steps=300,
                        embedding=None if emb is None else np.repeat(emb, len(rows), 0), shield=shield)
        plain = rollout(pol.actor, planner.robot, starts[rows], goals[rows], mdp=pol.mdp, max_steps=300,
                        embedding=None if emb is None else np.repeat(emb, len(rows), 0))
        for k, i in enumerate(rows):
            one = rollout_one(pol.actor, world, starts[i], goals[i], tolerance=pol.mdp.goal_tolerance,
                              step_size=pol.mdp.step_size, max_steps=300, chunk=10**6, embedding=emb, shield=shield)
            np.testing.assert_array_equal(one.path, batch.path(k))
            changed += not np.array_equal(batch.path(k), plain.path(k))
    assert changed > 0  # the shield acted somewhere


def test_the_shield_lifts_the_vision_policy_on_unseen_workspaces(planner, queries, spaces):
    """The first 200 vision validation queries (workspaces 800-999), the authors' step caps:
    measured 0.78 without and 0.90 with the shield on the first 300, collisions 0.17 -> 0.01."""
    from hybridmp.mdp import MDPConfig

    starts, goals, ws, expert = queries
    n = 200
    pol = load("vision", planner.robot)
    mdp = MDPConfig(**{**pol.mdp.__dict__})
    caps = np.array([mdp.episode_cap(int(s)) for s in expert[:n]])
    solved = {False: np.zeros(n, bool), True: np.zeros(n, bool)}
    collided = {False: np.zeros(n, bool), True: np.zeros(n, bool)}
    for w in np.unique(ws[:n]):
        rows = np.flatnonzero(ws[:n] == w)
        obstacles = spaces[int(w)].obstacles
        world = planner.world(obstacles)
        emb = np.repeat(np.asarray(pol.embedding(obstacles), float).reshape(1, -1), len(rows), 0)
        for on in (False, True):
            res = rollout(pol.actor, planner.robot, starts[rows], goals[rows], mdp=mdp, max_steps=caps[rows],
                          embedding=emb, shield=shield_for(world) if on else None)
            first = certify(world, res)
            solved[on][rows] = res.reached & (first < 0)
            collided[on][rows] = first >= 0
    assert solved[True].mean() >= solved[False].mean() + 0.05, (solved[False].mean(), solved[True].mean())
    assert collided[True].mean() <= 0.5 * collided[False].mean()


def test_the_shield_reads_the_boxes_that_reach_the_arms_plane(planner):
    near = hm.Box((0.2, 0.0, 0.2), (0.05, 0.05, 0.05))
    edge = hm.Box((0.2, 0.05, 0.3), (0.05, 0.05, 0.05))  # reaches y = 0.025: within the arm's slab
    away = hm.Box((0.2, 0.4, 0.2), (0.05, 0.05, 0.05))  # beside the arm, out of its plane
    shield = shield_for(planner.world([near, edge, away]))
    assert shield.boxes == [near, edge] and "2 boxes" in repr(shield)
    assert shield_for(hm.Planner("widowx", policy=None, self_collision=False).world([near])).self_pairs == []
    world = planner.world([near])
    assert shield_for(world) is shield_for(world)
    assert shield_for(world, 2e-3).margin == 2e-3
    with pytest.raises(ValueError, match=r"margin must be in \(0, 0.01\]"):
        Shield(planner.robot, [near], margin=0.0)
    out = np.zeros((1, 4), np.float32)
    with pytest.raises(ValueError, match="float64 C-contiguous"):
        shield.apply(np.zeros((1, 4)), out, step_size=0.025)
    five = hm.Planner("widowx", active_joints=["joint_1", "joint_2", "joint_3", "joint_4", "joint_5"],
                      fixed_joints={})  # the base joint turns the arm out of the x-z plane
    assert shield_for(five.world([near])) is None
    with pytest.raises(ValueError, match=r"margin must be in \(0, 0.01\]"):
        Shield(planner.robot, [near], margin=0.05)  # beyond what the shield looks at: refused, not ignored
    with pytest.raises(ValueError, match=r"shape \(N, 4\)"):
        shield.apply(np.zeros((3, 4)), np.zeros((1, 4)), step_size=0.025)
    with pytest.raises(ValueError, match="this shield is for robot 'widowx'"):
        rollout(lambda o, e: np.ones((len(o), 2)), hm.Planner("planar2").robot, np.zeros((1, 2)),
                np.array([[0.1, 0.1]]), shield=shield)


def test_no_shield_has_the_shields_numba_types(planner, spaces):
    """One compiled signature per loop whether or not a rollout is shielded."""
    import numba

    args = shield_for(planner.world(spaces[800].obstacles)).kernel_args
    assert len(NO_SHIELD) == len(args)
    assert [numba.typeof(x) for x in NO_SHIELD] == [numba.typeof(x) for x in args]


def test_the_skips_change_no_direction(planner, spaces):
    """The Lipschitz-bound skip and the separating-axis cutoff only save work: with both
    disabled (rates that never rule anything out, every clearance exact) the shield turns every
    direction the same, bit for bit, on states near and far from the boxes."""
    from hybridmp.box_kernels import shield_rows

    robot = planner.robot
    rng = np.random.default_rng(2)
    for w in (805, 870, 930):
        args = shield_for(planner.world(spaces[w].obstacles)).kernel_args
        exact = list(args)
        exact[10] = np.full_like(args[10], 1e9)  # no step is ever known to be safe
        exact[16] = 1e3  # evaluate everywhere, every clearance exactly
        q = robot.random_configurations(3000, rng)
        d = rng.standard_normal(q.shape)
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        a, b = d.copy(), d.copy()
        shield_rows(q, a, 0.025, robot.lower, robot.upper, args)
        shield_rows(q, b, 0.025, robot.lower, robot.upper, tuple(exact))
        np.testing.assert_array_equal(a, b)
        assert (a != d).any(axis=1).sum() > 100


def test_the_planner_says_whether_its_rollouts_were_shielded(planner, queries, spaces):
    starts, goals, ws, _ = queries
    obstacles = spaces[int(ws[0])].obstacles
    goal = hm.EndEffectorGoal(tuple(goals[0]))
    on = planner.plan(starts[0], goal, obstacles)
    off = hm.Planner("widowx", seed=0, hybrid=HybridOptions(shield=False)).plan(starts[0], goal, obstacles)
    assert on.extra["shield"] is True and off.extra["shield"] is False
    world = planner.world(obstacles)
    assert on.success and np.array_equal(on.path[0], starts[0]) and planner.robot.within_limits(on.path).all()
    assert world.is_motion_valid_batch(on.path[:-1], on.path[1:]).all()
    assert goal.distance(planner.robot.task_position(on.path[-1])) <= goal.tolerance
    for bad in ({"shield": 1}, {"shield_margin": 0.0}, {"shield_margin": float("nan")}, {"shield_margin": 0.02}):
        with pytest.raises(hm.InvalidOptionError):
            HybridOptions(**bad)


def test_each_clearance_moves_no_faster_than_its_rate(planner, spaces):
    """The shield skips evaluations on the clearances' Lipschitz bounds (Shield.kernel_args'
    rates): over random joint steps every exact clearance changes by at most its bound."""
    from hybridmp.box_kernels import ABSENT, arm_distances_into, shield_scratch

    robot = planner.robot
    rng = np.random.default_rng(11)
    worst = 0.0
    for w in (800, 850, 900):
        args = shield_for(planner.world(spaces[w].obstacles)).kernel_args
        T, M, R, t, rects, h, *_ = shield_scratch(args, robot.dof)

        def clearances(q):
            out = np.empty(len(h))
            arm_distances_into(np.ascontiguousarray(q), args[0], args[1], T, M, R, t, *args[2:10], *args[11:15],
                               ABSENT, rects, out)
            return out

        q = robot.random_configurations(300, rng)
        dq = rng.normal(scale=0.05, size=q.shape)
        for a, b in zip(q, np.clip(q + dq, robot.lower, robot.upper)):
            ha, hb = clearances(a), clearances(b)
            bound = args[10] @ np.abs(b - a)
            present = ha < ABSENT
            worst = max(worst, float((np.abs(hb - ha)[present] - bound[present]).max()))
    assert worst <= 1e-12, worst
