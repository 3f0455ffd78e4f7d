"""The exact-geometry p~ / r~ (``--transition-model exact``): its distances are the collision
core's, its gradients are finite differences', and on unseen workspaces it finds the collisions
without crying wolf on free steps."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from hybridmp import convex_distance as cd
from hybridmp.geometry import rpy_to_matrix
from hybridmp.image_features import primitive_sections
from hybridmp.robot import resolve_robot
from hybridmp.scenarios import VISION_WORKSPACE_SEED, vision_workspaces
from training.box_model import BoxGeometryModel, for_setup
from training.ddpgmp import Config, Trainer
from training.env import COLLISION, FREE, EnvConfig
from training.scenario import Setup
from training.transitions import collect_transitions


@pytest.fixture(scope="module")
def robot():
    return resolve_robot("widowx")


@pytest.fixture(scope="module")
def held_out(robot):
    return vision_workspaces(1000, robot=robot, seed=VISION_WORKSPACE_SEED)[800:830]


def _gjk(R_a, t_a, half_a, R_b, t_b, half_b) -> tuple[float, float]:
    v = np.zeros((1, 3))
    return cd.gjk_bounds(cd.BOX, half_a, R_a, t_a, v, cd.BOX, half_b, R_b, t_b, v, np.inf, -np.inf)


def test_the_distances_are_the_collision_cores(robot, held_out):
    model = BoxGeometryModel(robot, [list(w.obstacles) for w in held_out]).double()
    sections = primitive_sections(robot, moving_only=False)
    rng = np.random.default_rng(0)
    q = robot.random_configurations(150, rng)
    ws = rng.integers(len(held_out), size=len(q))
    d_ob, d_self = model.distances(torch.as_tensor(q), torch.as_tensor(ws))
    T = robot.link_matrices(q)
    planar_checked = overlaps = 0
    for i in range(len(q)):
        for p, j in enumerate(model.moving.tolist()):
            s = sections[j]
            Tl = T[i, s["link"]]
            R, t = Tl[:3, :3] @ s["axes3"].T, Tl[:3, :3] @ s["t"] + Tl[:3, 3]
            for k, box in enumerate(held_out[ws[i]].obstacles):
                lb, ub = _gjk(R, t, s["half3"], rpy_to_matrix(box.rpy), np.asarray(box.center), np.asarray(box.size) / 2)
                ours = float(d_ob[i, p, k])
                if ub <= 0:  # touching or overlapping: ours says so
                    assert ours <= 1e-9
                    overlaps += 1
                elif s["planar"]:
                    assert ub - lb < 1e-7 and abs(ours - ub) < 1e-5  # exact
                    planar_checked += 1
                else:
                    assert ours <= ub + 1e-6  # the wrist's projection: a lower bound
    assert planar_checked > 2000 and overlaps > 20
    assert d_self.shape[1] == len(model.pair_a) > 0


def test_the_nearest_pair_shortcut_is_the_full_minimum(robot, held_out):
    """clearance finds each row's nearest pair compiled and differentiates only that pair: its
    values and gradients are the minimum over every pair's distance, differentiated in full."""
    model = BoxGeometryModel(robot, [list(w.obstacles) for w in held_out]).double()
    rng = np.random.default_rng(3)
    q = torch.as_tensor(robot.random_configurations(400, rng), dtype=torch.float64).requires_grad_()
    ws = torch.as_tensor(rng.integers(len(held_out), size=400))
    fast = model.clearance(q, ws)
    (g_fast,) = torch.autograd.grad(fast.sum(), q)
    d_ob, d_self = model.distances(q, ws)
    full = torch.cat([d_ob.flatten(1), d_self], 1)
    (g_full,) = torch.autograd.grad(full.amin(1).sum(), q)
    torch.testing.assert_close(fast, full.amin(1), rtol=0, atol=1e-12)
    torch.testing.assert_close(g_fast, g_full, rtol=0, atol=1e-9)
    best = full.argmin(1)
    assert (best < d_ob[0].numel()).any() and (best >= d_ob[0].numel()).any()  # both kinds of pair win somewhere
    torch.testing.assert_close(model._nearest_pairs_torch(model.arm_rectangles(q.detach()),
                                                          model.obstacles.double()[ws], ws), best)


def test_no_obstacle_means_self_pairs_only_and_nothing_means_infinitely_clear(robot):
    model = BoxGeometryModel(robot, [[]]).double()
    q = torch.as_tensor(robot.random_configurations(50, np.random.default_rng(4)))
    ws = torch.zeros(50, dtype=torch.long)
    d_ob, d_self = model.distances(q, ws)
    assert torch.isinf(d_ob).all()
    torch.testing.assert_close(model.clearance(q, ws), d_self.amin(1), rtol=0, atol=1e-12)
    model.pair_a, model.pair_b = model.pair_a[:0], model.pair_b[:0]  # a robot without self pairs
    assert torch.isinf(model.clearance(q, ws)).all()
    logits, _ = model(torch.zeros(50, robot.task_dim, dtype=torch.float64), q,
                      torch.nn.functional.normalize(torch.ones(50, robot.dof, dtype=torch.float64), dim=1), index=ws)
    assert (logits[:, COLLISION].exp() < 1e-9).all()  # never a collision


def test_the_gradient_is_finite_differences(robot, held_out):
    model = BoxGeometryModel(robot, [list(w.obstacles) for w in held_out]).double()
    rng = np.random.default_rng(1)
    q = torch.as_tensor(robot.random_configurations(30, rng), dtype=torch.float64).requires_grad_()
    ws = torch.as_tensor(rng.integers(len(held_out), size=30))
    d = model.clearance(q, ws)
    (g,) = torch.autograd.grad(d.sum(), q)
    h = 1e-6
    checked = 0
    for i in range(30):
        for j in range(robot.dof):
            qp, qm = q.detach().clone(), q.detach().clone()
            qp[i, j] += h
            qm[i, j] -= h
            fd = float(model.clearance(qp[i:i + 1], ws[i:i + 1]) - model.clearance(qm[i:i + 1], ws[i:i + 1])) / (2 * h)
            # the minimum switches pairs at ties: skip the rare kink (one-sided slopes differ)
            fp = float(model.clearance(qp[i:i + 1], ws[i:i + 1]) - d[i].detach()) / h
            if abs(fp - fd) > 1e-3:
                continue
            assert abs(fd - float(g[i, j])) < 1e-4 * max(1.0, abs(fd))
            checked += 1
    assert checked > 100


def test_p_tilde_finds_the_collisions_of_unseen_workspaces(robot):
    setup = Setup.create("vision")
    model = for_setup(setup)
    data = collect_transitions(setup.worlds, np.arange(800, 1000), 6000, np.random.default_rng(11), env=EnvConfig(),
                               near_goal_fraction=0.5, near_goal_radius=0.08, near_contact_fraction=0.5,
                               near_contact=0.05)
    f = lambda k: torch.as_tensor(data[k], dtype=torch.float32)
    with torch.no_grad():
        logits, r = model(f("goals"), f("joints"), f("actions"), index=torch.as_tensor(data["workspace"]))
    pred, true = logits.argmax(1).numpy(), data["classes"]
    col_recall = ((pred == COLLISION) & (true == COLLISION)).sum() / (true == COLLISION).sum()
    free_precision = ((pred == FREE) & (true == FREE)).sum() / (pred == FREE).sum()
    assert (true == COLLISION).sum() > 500
    assert col_recall >= 0.95 and free_precision >= 0.99  # the targets (measured 0.984 / 0.997)
    # r~ is the true reward where the step is clear of contact by more than a few sharpness widths
    q, a = f("joints"), f("actions")
    q_next = torch.clamp(q + 0.025 * a, torch.tensor(np.array(robot.lower), dtype=torch.float32),
                         torch.tensor(np.array(robot.upper), dtype=torch.float32))
    ws = torch.as_tensor(data["workspace"])
    with torch.no_grad():
        d = torch.minimum(model.clearance(0.5 * (q + q_next), ws), model.clearance(q_next, ws)).numpy()
        ee = model.kinematics.task_position(q_next).numpy()
    near_goal_edge = np.abs(np.linalg.norm(ee - data["goals"], axis=1) - model.mdp.goal_tolerance) < 0.01
    clear = (np.abs(d) > 0.03) & ~near_goal_edge
    assert clear.sum() > 1000
    assert np.abs(r.numpy()[clear] - data["rewards"][clear]).max() < 0.01


def test_a_run_trains_with_it(tmp_path):
    trainer = Trainer(Config(scenario="hard", smoke=True, transition_model="exact", run_dir=tmp_path / "run",
                             progress=False, expert_workers=0))
    assert isinstance(trainer.model, BoxGeometryModel) and trainer.fields is None
    result = trainer.run()
    assert result["episodes"] == 48 and result["updates"] > 0
