"""Transition-model features on the real WidowX (training.features)."""

from __future__ import annotations

import numpy as np
import torch

from hybridmp.collision import CollisionWorld
from training.features import TransitionFeatures


def test_self_distances_agree_with_fcl(widowx):
    feats = TransitionFeatures(widowx, fk=False, self_distance=True)
    world = CollisionWorld(widowx)  # no obstacles: only self-collision
    assert feats.n_pairs == world.n_self_pairs
    q = widowx.random_configurations(3000, np.random.default_rng(4))
    d = feats.self_distances(torch.as_tensor(q)).numpy().min(axis=1)
    valid = world.is_valid_batch(q)
    assert 100 < (~valid).sum() < 2900
    assert np.all(d[~valid] < 0)  # every self-collision FCL finds reads as an overlap
    assert np.all(d[valid] > -1e-4)  # and no overlap deeper than FCL's contact tolerance where it finds none
    clearance = np.array([world.clearance(x) for x in q[valid][:200]])
    # exact for planar sections; the projection of the rolled last box may read a few mm closer
    assert np.all(d[valid][:200] <= clearance + 1e-6)
    assert np.median(clearance - d[valid][:200]) < 1e-6 and np.max(clearance - d[valid][:200]) < 0.006


def test_features_are_differentiable_and_sized(widowx):
    feats = TransitionFeatures(widowx, fk=True, field=True, self_distance=True)
    fields = torch.linspace(-0.1, 0.3, 55 * 111).reshape(1, 55, 111)
    action = torch.full((4, 4), 0.0125, requires_grad=True)
    x = feats(torch.zeros(4, 2), torch.zeros(4, 4), action, fields, torch.zeros(4, dtype=torch.long))
    assert x.shape == (4, feats.n_out) and torch.isfinite(x).all()
    x.sum().backward()
    assert torch.isfinite(action.grad).all() and action.grad.abs().sum() > 0
