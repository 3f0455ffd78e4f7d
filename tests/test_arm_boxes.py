"""The arm's exact box minima (the ``"box-local"`` view): torch and numpy agree, the gradient is
the finite differences', the distances are the collision world's where it matters, a box-local
network checks its inputs and rolls out the same path one at a time and batched, and a policy
refuses obstacles it cannot read with a clear reason."""

from __future__ import annotations

import numpy as np
import pytest
import torch

import hybridmp as hm
from hybridmp.arm_boxes import SLOT, ArmBoxMinima, ArmBoxMinimaNumpy, box_rectangle, obstacle_rows
from hybridmp.arm_features import LOCAL_CLIP, ArmFieldMinimaNumpy
from hybridmp.collision import CollisionWorld
from hybridmp.networks import Actor, NetworkConfig, observation_scaling, view_inputs
from hybridmp.nmp import NumpyActor, rollout, rollout_one
from hybridmp.robot import resolve_robot
from hybridmp.scenarios import VISION_WORKSPACE_SEED, vision_workspaces

K = 8


@pytest.fixture(scope="module")
def robot():
    return resolve_robot("widowx")


@pytest.fixture(scope="module")
def workspaces(robot):
    return vision_workspaces(6, robot=robot, seed=VISION_WORKSPACE_SEED)


def _metres(scaled: np.ndarray) -> np.ndarray:
    lo, hi = LOCAL_CLIP
    return (np.asarray(scaled) + 1.0) / 2.0 * (hi - lo) + lo


def test_obstacle_rows_hold_each_boxs_rectangle_then_empty_slots():
    a = hm.Box((0.1, 0.0, 0.2), (0.06, 0.02, 0.04))
    b = hm.Box((-0.2, 0.0, 0.3), (0.05, 0.02, 0.03), rpy=(0.0, 0.4, 0.0))
    rows = obstacle_rows([a, b], 3).reshape(3, SLOT)
    assert rows.dtype == np.float32
    np.testing.assert_allclose(rows[0], [0.1, 0.2, 1.0, 0.0, 0.03, 0.02, 1.0], atol=1e-7)
    assert rows[1, 6] == 1.0 and np.all(rows[2] == 0.0)
    # a box turned about y keeps its sides: u is its x axis in the plane, half sizes unchanged
    np.testing.assert_allclose(np.hypot(rows[1, 2], rows[1, 3]), 1.0, atol=1e-6)
    np.testing.assert_allclose(rows[1, 4:6], [0.025, 0.015], atol=1e-7)
    np.testing.assert_allclose(box_rectangle(b)[:2], [-0.2, 0.3])
    with pytest.raises(ValueError, match="2 boxes, and the box-local view reads at most 1"):
        obstacle_rows([a, b], 1)
    with pytest.raises(ValueError, match="obstacle 0 is a str, and the box-local view reads boxes only"):
        obstacle_rows(["box"], 2)


def test_torch_and_numpy_minima_agree_and_the_gradient_is_finite_differences(robot, workspaces):
    rng = np.random.default_rng(0)
    slots = np.stack([obstacle_rows(w.obstacles, K) for w in workspaces]).astype(np.float64)
    q = robot.random_configurations(400, rng)
    idx = rng.integers(len(slots), size=len(q))
    torch_m, numpy_m = ArmBoxMinima(robot), ArmBoxMinimaNumpy(robot)
    assert torch_m.n_primitives == numpy_m.n_primitives == ArmFieldMinimaNumpy(robot).n_primitives
    got = torch_m(torch.as_tensor(q, dtype=torch.float32), torch.as_tensor(slots[idx], dtype=torch.float32),
                  shape=(K, SLOT)).numpy()
    ref = numpy_m(q, slots[idx], (K, SLOT))
    assert got.shape == (400, torch_m.n_primitives) == ref.shape
    np.testing.assert_allclose(got, ref, atol=2e-6)
    assert -1.0 <= ref.min() < ref.max() <= 1.0 and 0.05 < (ref < 1.0).mean() < 0.99  # not all saturated
    # read in place from embedding rows (grid first)
    rows = torch.cat([torch.zeros(len(q), 5), torch.as_tensor(slots[idx], dtype=torch.float32)], dim=1)
    in_place = torch_m(torch.as_tensor(q, dtype=torch.float32), rows, shape=(K, SLOT), column=5).numpy()
    np.testing.assert_array_equal(in_place, got)
    # no boxes at all: every link is as clear as the view says anything can be
    empty = numpy_m(q[:3], np.zeros((3, K * SLOT)), (K, SLOT))
    assert np.all(empty == 1.0)
    # gradient against central differences (float64), away from saturation and from ties
    m64 = ArmBoxMinima(robot).double()
    s = torch.as_tensor(slots[idx[:60]], dtype=torch.float64)
    x = torch.as_tensor(q[:60], dtype=torch.float64).requires_grad_()
    y = m64(x, s, shape=(K, SLOT))
    checked = 0
    for i in range(60):
        k = int(torch.argmin(y[i]))
        if not -0.95 < float(y[i, k].detach()) < 0.95:
            continue
        (g,) = torch.autograd.grad(y[i, k], x, retain_graph=True)
        for j in range(robot.dof):
            h = 1e-6
            xp, xm = x.detach().clone(), x.detach().clone()
            xp[i, j] += h
            xm[i, j] -= h
            fd = (m64(xp, s, shape=(K, SLOT))[i, k] - m64(xm, s, shape=(K, SLOT))[i, k]) / (2 * h)
            assert abs(float(fd) - float(g[i, j])) < 1e-4 * max(1.0, abs(float(fd)))
        checked += 1
    assert checked >= 10


def test_the_distances_are_the_collision_worlds(robot, workspaces):
    """Every configuration the collision world finds touching an obstacle has a link at <= 0,
    and where the rectangles say the arm is clear by d (m), the world's clearance to the
    obstacles is d within 1e-5 m for most configurations and never under d by more than 1 mm
    (the rectangles bound the sections of the links that turn out of the plane)."""
    rng = np.random.default_rng(1)
    minima = ArmBoxMinimaNumpy(robot)
    m64 = ArmBoxMinima(robot).double()
    empty = CollisionWorld(robot, self_collision=False)
    hits, gaps = 0, []
    for w in workspaces[:4]:
        world = empty.with_obstacles(w.obstacles)
        q = robot.random_configurations(1000, rng)
        slots = np.repeat(obstacle_rows(w.obstacles, K)[None].astype(float), len(q), 0)
        d = _metres(minima(q, slots, (K, SLOT))).min(axis=1)
        hit = ~world.is_valid_batch(q)
        assert d[hit].max() <= 0.0
        hits += int(hit.sum())
        raw = m64.distances(torch.as_tensor(q), torch.as_tensor(slots).reshape(len(q), K, SLOT)).min(1).values.numpy()
        gaps += [world.clearance(q[i]) - raw[i] for i in np.flatnonzero((raw > 0) & (raw < LOCAL_CLIP[1]))[:100]]
    gaps = np.array(gaps)
    assert hits > 50 and len(gaps) > 200
    assert gaps.min() > -1e-3 and np.mean(np.abs(gaps) < 1e-5) > 0.9


@pytest.fixture(scope="module")
def box_actor(robot):
    net = NetworkConfig(image=True, view="box-local", local_robot="widowx",
                        local_primitives=ArmBoxMinimaNumpy(robot).n_primitives, local_boxes=K)
    off, sc = observation_scaling(robot)
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(3)
        return Actor(off, sc, robot.dof, net, robot=robot).eval()


def test_a_box_local_network_checks_its_rows_and_numpy_matches_torch(robot, workspaces, box_actor):
    net = box_actor.config
    imgs = np.stack([w.image() for w in workspaces]).astype(np.float32)
    v = view_inputs(net, imgs, obstacles=[w.obstacles for w in workspaces])
    assert v.shape == (6, 242 + K * SLOT) == (6, net.embedding_width) and net.feature_width == 242 + 7
    with pytest.raises(ValueError, match="needs each workspace's boxes"):
        view_inputs(net, imgs)
    with pytest.raises(ValueError, match="6 images but 2 obstacle lists"):
        view_inputs(net, imgs, obstacles=[w.obstacles for w in workspaces[:2]])
    with pytest.raises(hm.HybridMPError, match="local_boxes >= 1"):
        NetworkConfig(image=True, view="box-local", local_robot="widowx", local_primitives=7)
    rng = np.random.default_rng(2)
    q = robot.random_configurations(64, rng)
    obs = np.concatenate([q, robot.task_position(robot.random_configurations(64, rng))], 1).astype(np.float32)
    emb = v[rng.integers(6, size=64)]
    with pytest.raises(ValueError, match="box-local network takes embeddings"):
        box_actor(torch.as_tensor(obs), torch.as_tensor(emb[:, :242]))
    with torch.no_grad():
        d, _ = box_actor(torch.as_tensor(obs), torch.as_tensor(emb))
    np.testing.assert_allclose(NumpyActor(box_actor)(obs, emb), d.numpy(), atol=1e-5)


def test_a_box_local_rollout_is_the_same_one_at_a_time_and_batched(robot, workspaces, box_actor):
    w = workspaces[0]
    world = CollisionWorld(robot).with_obstacles(w.obstacles)
    emb = view_inputs(box_actor.config, w.image()[None], obstacles=[w.obstacles])
    na = NumpyActor(box_actor)
    rng = np.random.default_rng(4)
    starts = robot.random_configurations(20, rng)
    starts = starts[world.is_valid_batch(starts)][:3]
    goals = robot.task_position(robot.random_configurations(len(starts), rng))
    batched = rollout(na, robot, starts, goals, max_steps=30, embedding=np.repeat(emb, len(starts), 0),
                      tolerance=0.01)
    for i in range(len(starts)):
        one = rollout_one(na, world, starts[i], goals[i], tolerance=0.01, max_steps=30, embedding=emb)
        n = len(one.path)
        np.testing.assert_array_equal(one.path, batched.path(i)[:n])
