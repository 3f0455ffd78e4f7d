"""The arm's field minima (the ``"sdf-local"`` view): torch and numpy agree, the gradient is the
finite differences', the numbers bound the real clearance, and an sdf-local network checks its
inputs."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from hybridmp.arm_features import LOCAL_CLIP, ArmFieldMinima, ArmFieldMinimaNumpy, arm_field_minima
from hybridmp.collision import CollisionWorld
from hybridmp.image_features import signed_distance_field
from hybridmp.networks import Actor, NetworkConfig, observation_scaling, view_inputs
from hybridmp.nmp import NumpyActor, rollout, rollout_one
from hybridmp.robot import resolve_robot
from hybridmp.scenarios import VISION_WORKSPACE_SEED, vision_workspaces


@pytest.fixture(scope="module")
def robot():
    return resolve_robot("widowx")


@pytest.fixture(scope="module")
def workspaces(robot):
    return vision_workspaces(6, robot=robot, seed=VISION_WORKSPACE_SEED)


def _metres(scaled: np.ndarray) -> np.ndarray:
    lo, hi = LOCAL_CLIP
    return (np.asarray(scaled) + 1.0) / 2.0 * (hi - lo) + lo


def test_torch_and_numpy_minima_agree_and_the_gradient_is_finite_differences(robot, workspaces):
    rng = np.random.default_rng(0)
    fields = np.stack([signed_distance_field(w.image()) for w in workspaces])
    q = robot.random_configurations(300, rng)
    idx = rng.integers(len(fields), size=len(q))
    torch_m = ArmFieldMinima(robot)
    got = torch_m(torch.as_tensor(q, dtype=torch.float32), torch.as_tensor(fields[idx])).numpy()
    ref = ArmFieldMinimaNumpy(robot)(q, fields[idx].reshape(len(q), -1), fields.shape[1:])
    assert got.shape == (300, torch_m.n_primitives) == ref.shape
    np.testing.assert_allclose(got, ref, atol=2e-5)
    assert -1.0 <= ref.min() < ref.max() <= 1.0 and 0.05 < (ref < 1.0).mean() < 0.99  # not all saturated
    # the per-workspace helper, and rows read in place from an embedding (grid first)
    np.testing.assert_array_equal(arm_field_minima(robot, q[:5], fields[2]), ArmFieldMinimaNumpy(robot)(
        q[:5], np.repeat(fields[2].reshape(1, -1), 5, 0), fields.shape[1:]))
    rows = torch.cat([torch.zeros(len(q), 3), torch.as_tensor(fields[idx].reshape(len(q), -1))], dim=1)
    in_place = torch_m(torch.as_tensor(q, dtype=torch.float32), rows, shape=fields.shape[1:], column=3).numpy()
    np.testing.assert_array_equal(in_place, got)
    # gradient against central differences (float64), away from saturation and from ties
    m64 = ArmFieldMinima(robot).double()
    f = torch.as_tensor(fields[idx[:40]], dtype=torch.float64)
    x = torch.as_tensor(q[:40], dtype=torch.float64).requires_grad_()
    y = m64(x, f)
    checked = 0
    for i in range(40):
        k = int(torch.argmin(y[i]))
        if not -0.95 < float(y[i, k].detach()) < 0.95:
            continue
        (g,) = torch.autograd.grad(y[i, k], x, retain_graph=True)
        for j in range(robot.dof):
            h = 1e-6
            xp, xm = x.detach().clone(), x.detach().clone()
            xp[i, j] += h
            xm[i, j] -= h
            fd = (m64(xp, f)[i, k] - m64(xm, f)[i, k]) / (2 * h)
            assert abs(float(fd) - float(g[i, j])) < 1e-4 * max(1.0, abs(float(fd)))
        checked += 1
    assert checked >= 5


def test_the_minima_bound_the_arms_real_clearance(robot, workspaces):
    """A configuration colliding with an obstacle has a link minimum near 0; one clear of every
    obstacle grown by 4 cm has every minimum >= 4 cm minus the image's pixel error."""
    from hybridmp.geometry import Box

    rng = np.random.default_rng(1)
    minima = ArmFieldMinimaNumpy(robot)
    empty = CollisionWorld(robot, backend="compiled")
    grow = 0.04
    hits = clear = 0
    for w in workspaces[:4]:
        world = empty.with_obstacles(w.obstacles)
        # each box grown by ``grow`` along its own axes contains every point within ``grow`` of it
        grown = empty.with_obstacles([Box(o.center, tuple(np.add(o.size, 2 * grow)), o.rpy) for o in w.obstacles])
        field = signed_distance_field(w.image())
        q = robot.random_configurations(3000, rng)
        q = q[empty.is_valid_batch(q)]  # no self-collision
        d = _metres(minima(q, np.repeat(field.reshape(1, -1), len(q), 0), field.shape)).min(axis=1)
        hit, far = ~world.is_valid_batch(q), grown.is_valid_batch(q)
        assert d[hit].max() <= 0.025  # 2 cm point spacing + a pixel
        assert d[far].min() >= grow - 0.011  # a pixel of the field
        hits, clear = hits + int(hit.sum()), clear + int(far.sum())
    assert hits > 50 and clear > 50


@pytest.fixture(scope="module")
def local_actor(robot):
    net = NetworkConfig(image=True, view="sdf-local", local_robot="widowx",
                        local_primitives=ArmFieldMinimaNumpy(robot).n_primitives)
    off, sc = observation_scaling(robot)
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(3)
        return Actor(off, sc, robot.dof, net, robot=robot).eval()


def test_an_sdf_local_network_checks_its_rows_and_numpy_matches_torch(robot, workspaces, local_actor):
    net = local_actor.config
    imgs = np.stack([w.image() for w in workspaces]).astype(np.float32)
    v = view_inputs(net, imgs)
    assert v.shape == (6, 242 + 55 * 111) and net.feature_width == 242 + net.local_primitives
    with pytest.raises(ValueError, match=r"expected occupancy images \(B, 55, 111\)"):
        view_inputs(net, imgs[:, :50])
    rng = np.random.default_rng(2)
    q = robot.random_configurations(64, rng)
    obs = np.concatenate([q, robot.task_position(robot.random_configurations(64, rng))], 1).astype(np.float32)
    emb = v[rng.integers(6, size=64)]
    with pytest.raises(ValueError, match="sdf-local network takes embeddings"):
        local_actor(torch.as_tensor(obs), torch.as_tensor(emb[:, :242]))
    with torch.no_grad():
        d, _ = local_actor(torch.as_tensor(obs), torch.as_tensor(emb))
    np.testing.assert_allclose(NumpyActor(local_actor)(obs, emb), d.numpy(), atol=1e-5)


def test_an_sdf_local_rollout_is_the_same_one_at_a_time_and_batched(robot, workspaces, local_actor):
    w = workspaces[0]
    world = CollisionWorld(robot).with_obstacles(w.obstacles)
    emb = view_inputs(local_actor.config, w.image()[None])
    na = NumpyActor(local_actor)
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
