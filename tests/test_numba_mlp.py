"""hybridmp.numba_mlp: the compiled actor and policy steps, against torch and the step-by-step loop."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from hybridmp.collision import CollisionWorld
from hybridmp.mdp import next_joints, observation
from hybridmp.networks import Actor, NetworkConfig, observation_scaling
from hybridmp.nmp import NumpyActor, rollout, rollout_one
from hybridmp.numba_mlp import PackedMLP, advance, forward_rows


def _actor(robot, *, seed=0, config=None):
    config = config or NetworkConfig(actor_hidden=(24, 17, 9))
    off, scale = observation_scaling(robot)
    torch.manual_seed(seed)
    return Actor(off, scale, robot.dof, config).eval()


def test_a_row_does_not_depend_on_its_batch(widowx, rng):
    actor = NumpyActor(_actor(widowx))
    obs = np.concatenate([widowx.random_configurations(33, rng), rng.uniform(-0.3, 0.4, (33, 2))], 1)
    full = actor(obs)
    for i in (0, 5, 32):
        np.testing.assert_array_equal(actor(obs[i: i + 1]), full[i: i + 1])  # alone
        np.testing.assert_array_equal(actor(obs[i:])[0], full[i])  # in another batch
    with torch.no_grad():
        ref, _ = _actor(widowx)(torch.as_tensor(obs, dtype=torch.float32))
    np.testing.assert_allclose(full, ref.numpy(), atol=1e-5)  # odd widths, three hidden layers


def test_the_paper_sized_actor_matches_torch(widowx, rng):
    net = _actor(widowx, config=NetworkConfig())  # 4x200
    obs = np.concatenate([widowx.random_configurations(20, rng), rng.uniform(-0.3, 0.4, (20, 2))], 1)
    with torch.no_grad():
        ref, _ = net(torch.as_tensor(obs, dtype=torch.float32))
    np.testing.assert_allclose(NumpyActor(net)(obs), ref.numpy(), atol=1e-5)


def test_advance_is_the_mdp_step_of_the_actor(widowx, rng):
    actor = NumpyActor(_actor(widowx, seed=2))
    start = widowx.random_configurations(1, rng)[0]
    goal = np.array([0.21, 0.33])
    path = np.zeros((31, widowx.dof))
    path[0] = start
    fixed, off, scale = actor.step_inputs(goal)
    assert advance(actor.mlp, path, 0, 10, fixed, offset=off, scale=scale, lower=widowx.lower,
                   upper=widowx.upper, step_size=0.025) == 10
    assert advance(actor.mlp, path, 10, 20, fixed, offset=off, scale=scale, lower=widowx.lower,
                   upper=widowx.upper, step_size=0.025) == 30
    q = start[None]
    for t in range(30):  # the reference: observation rows (float32), the actor, the MDP step
        q, _ = next_joints(q, actor(observation(q, goal[None])), widowx.lower, widowx.upper, 0.025)
        # Not bit-equal: the reference's numpy step may round differently by an ulp on some
        # CPUs (seen on an AMD EPYC); the compiled code agrees with itself exactly elsewhere.
        np.testing.assert_allclose(path[t + 1], q[0], rtol=0, atol=1e-12)
        q = path[t + 1][None]  # follow the compiled path so an ulp cannot compound
    with pytest.raises(ValueError, match="do not fit"):
        advance(actor.mlp, path, 25, 6, fixed, offset=off, scale=scale, lower=widowx.lower, upper=widowx.upper,
                step_size=0.025)


def test_image_policy_steps_scale_the_observation_not_the_embedding(widowx, rng):
    config = NetworkConfig(actor_hidden=(16, 16), image=True, embed_dim=8)
    actor = NumpyActor(_actor(widowx, seed=4, config=config))
    assert actor.image and actor.mlp.n_in == widowx.dof + 2 + 8
    world = CollisionWorld(widowx)
    starts = widowx.random_configurations(40, rng)
    starts = starts[world.is_valid_batch(starts)][:4]
    goals = rng.uniform(-0.3, 0.4, (4, 2))
    emb = rng.normal(size=(1, 8))
    batch = rollout(actor, widowx, starts, goals, max_steps=25, embedding=np.repeat(emb, 4, axis=0))
    whole = [_same_prefix(rollout_one(actor, world, starts[i], goals[i], tolerance=0.04, max_steps=25, chunk=7,
                                      embedding=emb[0]), batch.path(i)) for i in range(4)]
    assert any(whole)
    with pytest.raises(ValueError, match="embedding"):
        actor(observation(starts, goals))


def _same_prefix(attempt, path):
    """rollout_one's path is the batched one, cut at the chunk of a rejected segment; True
    where it is the whole of it."""
    np.testing.assert_array_equal(attempt.path, path[: len(attempt.path)])
    assert attempt.first_invalid >= 0 or len(attempt.path) == len(path)
    return len(attempt.path) == len(path)


class _Wrapped:
    """Any callable actor (not a NumpyActor): rollout_one steps it in Python."""

    def __init__(self, actor, unit: bool) -> None:
        self.actor, self.unit = actor, unit

    def __call__(self, obs, embedding=None):
        return self.actor(obs, embedding)


def test_compiled_and_step_by_step_rollouts_agree(widowx, rng):
    """A NumpyActor runs compiled in rollout_one; any other callable runs the Python loop; both
    give the batched rollout's paths bit for bit."""
    actor = NumpyActor(_actor(widowx, seed=5))
    world = CollisionWorld(widowx)
    starts = widowx.random_configurations(40, rng)
    starts, goals = starts[world.is_valid_batch(starts)][:5], rng.uniform(-0.3, 0.4, (5, 2))
    for wrapped in (actor, _Wrapped(actor, unit=True), _Wrapped(actor, unit=False)):
        batch = rollout(wrapped, widowx, starts, goals, max_steps=60)
        whole = []
        for i in range(5):
            one = rollout_one(wrapped, world, starts[i], goals[i], tolerance=0.04, max_steps=60, chunk=9)
            whole.append(_same_prefix(one, batch.path(i)))
            assert one.reached == batch.reached[i] or one.first_invalid >= 0
        assert sum(whole) >= 2


def test_pack_refuses_layers_that_do_not_chain():
    w = [np.zeros((3, 4)), np.zeros((5, 2))]
    with pytest.raises(ValueError, match="layer 1"):
        PackedMLP.pack(w, [np.zeros(4), np.zeros(2)])
    with pytest.raises(ValueError, match="one bias"):
        PackedMLP.pack(w[:1], [])
    rng = np.random.default_rng(0)
    w, b = [rng.normal(size=(3, 4)), rng.normal(size=(4, 2))], [rng.normal(size=4), rng.normal(size=2)]
    for (w1, b1), w0, b0 in zip(PackedMLP.pack(w, b).layers(), w, b, strict=True):  # unpacks what it packed
        np.testing.assert_array_equal(w1, w0)
        np.testing.assert_array_equal(b1, b0)
    mlp = PackedMLP.pack([np.zeros((3, 4))], [np.zeros(4)])
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        forward_rows(mlp, np.zeros((2, 5)))


def test_a_folded_first_layer_is_the_plain_one_summed_in_another_order(rng):
    """``lead`` / ``tail``: the fixed middle inputs go through the first layer once
    (``first_base``), each step adds the joints and the trailing features: the same function to
    rounding, and the step path and the batched rows sum in the same order (bit for bit)."""
    from hybridmp.numba_mlp import first_base

    w = [rng.normal(size=(9, 16)), rng.normal(size=(16, 12)), rng.normal(size=(12, 3))]
    b = [rng.normal(size=16), rng.normal(size=12), rng.normal(size=3)]
    plain, folded = PackedMLP.pack(w, b), PackedMLP.pack(w, b, lead=3, tail=2)
    assert not plain.folded and folded.folded and (folded.lead, folded.tail) == (3, 2)
    x = rng.normal(size=(50, 9))
    np.testing.assert_allclose(forward_rows(folded, x), forward_rows(plain, x), rtol=0, atol=1e-12)
    assert first_base(plain, x[0, 3:7]).shape == (0,)  # a plain MLP sums everything at each step
    np.testing.assert_allclose(first_base(folded, x[0, 3:7]), b[0] + x[0, 3:7] @ w[0][3:7], atol=1e-12)
    one_layer = PackedMLP.pack(w[:1], b[:1], lead=3, tail=2)  # the first layer is also the last
    np.testing.assert_allclose(forward_rows(one_layer, x), forward_rows(PackedMLP.pack(w[:1], b[:1]), x), atol=1e-12)
    with pytest.raises(ValueError, match="expected 4 fixed inputs, got 3"):
        first_base(folded, x[0, :3])
    with pytest.raises(ValueError, match="lead 7 and tail 3 do not fit 9 inputs"):
        PackedMLP.pack(w, b, lead=7, tail=3)
    with pytest.raises(ValueError, match="per-step features"):
        advance(folded, np.zeros((5, 3)), 0, 2, np.zeros(4), offset=np.zeros(3), scale=np.ones(3),
                lower=-np.ones(3), upper=np.ones(3), step_size=0.025)


def test_an_image_policy_is_folded_and_its_steps_are_its_rows(widowx, rng):
    """An image actor sums goal and view once per rollout: each compiled step is the MDP step of
    the batched forward pass of that step's row (bit for bit through ``rollout``, see
    test_image_policy_steps_scale_the_observation_not_the_embedding; here to an ulp of numpy's
    step)."""
    config = NetworkConfig(actor_hidden=(16, 16), image=True, embed_dim=8)
    actor = NumpyActor(_actor(widowx, seed=6, config=config))
    assert (actor.mlp.lead, actor.mlp.tail) == (widowx.dof, 0)
    goal, emb = np.array([0.2, 0.3]), rng.normal(size=8)
    path = np.zeros((11, widowx.dof))
    path[0] = widowx.random_configurations(1, rng)[0]
    fixed, off, scale = actor.step_inputs(goal, emb)
    advance(actor.mlp, path, 0, 10, fixed, offset=off, scale=scale, lower=widowx.lower, upper=widowx.upper,
            step_size=0.025)
    d = actor(observation(path[:-1], np.repeat(goal[None], 10, 0)), np.repeat(emb[None], 10, 0))
    np.testing.assert_allclose(path[1:], np.clip(path[:-1] + 0.025 * d, widowx.lower, widowx.upper), rtol=0,
                               atol=1e-12)


def test_float32_weights_are_packed_narrow_and_give_the_same_bits(widowx, rng):
    """A torch actor's weights are float32 values: packed as float32 (half the bytes a step
    streams) they give the float64 packing's directions and paths bit for bit; weights that
    are not (the joint scaling folded into a plain actor's first layer) stay float64."""
    config = NetworkConfig(actor_hidden=(16, 16), image=True, embed_dim=8)
    actor = NumpyActor(_actor(widowx, seed=7, config=config))
    assert actor.mlp.weights.dtype == np.float32
    wide = PackedMLP(actor.mlp.weights.astype(np.float64), actor.mlp.biases, actor.mlp.shapes, actor.mlp.width,
                     actor.mlp.lead, actor.mlp.tail)
    x = rng.normal(size=(20, actor.mlp.n_in))
    np.testing.assert_array_equal(forward_rows(actor.mlp, x), forward_rows(wide, x))
    goal, emb = np.array([0.2, 0.3]), rng.normal(size=8)
    fixed, off, scale = actor.step_inputs(goal, emb)
    paths = []
    for mlp in (actor.mlp, wide):
        path = np.zeros((31, widowx.dof))
        path[0] = widowx.random_configurations(1, np.random.default_rng(3))[0]
        advance(mlp, path, 0, 30, fixed, offset=off, scale=scale, lower=widowx.lower, upper=widowx.upper,
                step_size=0.025)
        paths.append(path)
    np.testing.assert_array_equal(paths[0], paths[1])
    plain = NumpyActor(_actor(widowx, seed=7))
    assert plain.mlp.weights.dtype == np.float64  # w / scale is no float32 value
