"""Direction smoothing (``HybridOptions.smoothing``): each step's direction blended with the
previous step's, the same in the compiled step loops (carried across chunks) as in the batched
rollout, and refused outside [0, 1)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import hybridmp as hm
from hybridmp.hybrid import HybridOptions
from hybridmp.mdp import normalize
from hybridmp.nmp import rollout, rollout_one
from hybridmp.numba_mlp import blend_rows, remember_rows, smoothing_memory
from hybridmp.policy import load
from hybridmp.scenarios import vision_workspaces
from hybridmp.shield import shield_for

DATA = Path(__file__).resolve().parents[1] / "training" / "data"


@pytest.fixture(scope="module")
def planner():
    return hm.Planner("widowx", seed=0)


def test_the_blend_is_the_normalised_weighted_sum_of_this_and_the_last_direction(rng):
    d = normalize(rng.normal(size=(50, 4)))
    prev = normalize(rng.normal(size=(50, 4)))
    memory = np.repeat(smoothing_memory(4, 0.8)[None], 50, 0)
    first = d.copy()
    blend_rows(first, memory)
    np.testing.assert_array_equal(first, d)  # nothing to blend with yet
    remember_rows(prev, memory)
    blended = d.copy()
    blend_rows(blended, memory)
    np.testing.assert_allclose(blended, normalize(0.2 * d + 0.8 * prev), rtol=0, atol=1e-15)
    off = np.repeat(smoothing_memory(4, 0.0)[None], 50, 0)
    remember_rows(prev, off)
    same = d.copy()
    blend_rows(same, off)
    np.testing.assert_array_equal(same, d)
    with pytest.raises(ValueError, match=r"\[0, 1\)"):
        smoothing_memory(4, 1.0)


@pytest.mark.parametrize("name", ["vision", "vision_alt1", "simple"])
def test_one_chunked_compiled_rollout_equals_the_batched_one_with_smoothing(planner, name):
    """The three compiled step loops (box-local, sdf-local, no image) carry the previous
    direction across their chunks and early goal stops: the batched rollout's path bit for bit."""
    z = np.load(DATA / "queries-vision.npz", allow_pickle=False)
    starts, goals, ws = z["validation__starts"][:60], z["validation__goals"][:60], z["validation__workspace"][:60]
    spaces = vision_workspaces()
    pol = load(name, planner.robot)
    changed = full = 0
    for w in np.unique(ws):
        rows = np.flatnonzero(ws == w)
        obstacles = spaces[int(w)].obstacles
        world = planner.world(obstacles)
        shield = shield_for(world)
        emb = np.asarray(pol.embedding(obstacles), float).reshape(1, -1) if pol.image else None
        many = None if emb is None else np.repeat(emb, len(rows), 0)
        batch = rollout(pol.actor, planner.robot, starts[rows], goals[rows], mdp=pol.mdp, max_steps=300,
                        embedding=many, shield=shield, smoothing=0.8)
        plain = rollout(pol.actor, planner.robot, starts[rows], goals[rows], mdp=pol.mdp, max_steps=300,
                        embedding=many, shield=shield)
        assert np.array_equal(plain.paths, rollout(pol.actor, planner.robot, starts[rows], goals[rows], mdp=pol.mdp,
                                                   max_steps=300, embedding=many, shield=shield,
                                                   smoothing=0.0).paths)
        for k, i in enumerate(rows):
            one = rollout_one(pol.actor, world, starts[i], goals[i], tolerance=pol.mdp.goal_tolerance,
                              step_size=pol.mdp.step_size, max_steps=300, chunk=7, embedding=emb, shield=shield,
                              smoothing=0.8)
            np.testing.assert_array_equal(one.path, batch.path(k)[: len(one.path)])
            full += len(one.path) == len(batch.path(k))
            changed += not np.array_equal(batch.path(k), plain.path(k))
    assert changed > 0.8 * len(starts) and full > 0.9 * len(starts)


def test_the_planner_smooths_by_default_and_refuses_other_weights(planner):
    assert HybridOptions().smoothing == 0.8
    z = np.load(DATA / "queries-vision.npz", allow_pickle=False)
    start, goal = z["validation__starts"][3], hm.EndEffectorGoal(tuple(z["validation__goals"][3]))
    obstacles = vision_workspaces()[int(z["validation__workspace"][3])].obstacles
    smooth = planner.plan(start, goal, obstacles)
    raw = hm.Planner("widowx", seed=0, hybrid=HybridOptions(smoothing=0.0)).plan(start, goal, obstacles)
    assert smooth.success and raw.success and not np.array_equal(smooth.path, raw.path)
    world = planner.world(obstacles)
    assert world.is_motion_valid_batch(smooth.path[:-1], smooth.path[1:]).all()
    for bad in (-0.1, 1.0, 1.5, True, "0.5", float("nan")):
        with pytest.raises(hm.InvalidOptionError, match="smoothing"):
            HybridOptions(smoothing=bad)
