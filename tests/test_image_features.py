"""Signed distance fields of occupancy images, read at the arm (hybridmp.image_features)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from hybridmp.collision import CollisionWorld
from hybridmp.geometry import Box, rpy_to_matrix
from hybridmp.image_features import arm_outline_points, sample_field, signed_distance_field
from hybridmp.scenarios import IMAGE_SHAPE, vision_workspaces

PIXEL = 1.0 / 111  # metres per pixel column (rows: 0.5 / 55)


@pytest.fixture(scope="module")
def workspaces(widowx):
    return vision_workspaces(6, robot=widowx, seed=3)


def _true_signed_distance(boxes: list[Box], xz: np.ndarray) -> np.ndarray:
    """Exact XZ signed distance to the union of pitch-rotated boxes (exact outside the union;
    inside, the deepest box's value)."""
    out = np.full(len(xz), np.inf)
    p = np.stack([xz[:, 0], np.zeros(len(xz)), xz[:, 1]], axis=1)
    for b in boxes:
        local = (p - np.asarray(b.center)) @ rpy_to_matrix(b.rpy)
        q = np.abs(local[:, [0, 2]]) - 0.5 * np.asarray(b.size)[[0, 2]]
        sd = np.linalg.norm(np.maximum(q, 0), axis=1) + np.minimum(q.max(axis=1), 0)
        out = np.minimum(out, sd)
    return out


def test_field_matches_exact_distances(workspaces, rng):
    xz = np.stack([rng.uniform(-0.5, 0.5, 20_000), rng.uniform(0.0, 0.5, 20_000)], axis=1)
    fields = torch.as_tensor(np.stack([signed_distance_field(w.image()) for w in workspaces]))
    errors, worst_in = [], -np.inf
    for k, w in enumerate(workspaces):
        got = sample_field(fields, torch.full((len(xz),), k), torch.as_tensor(xz, dtype=torch.float32)[:, None])[:, 0]
        got = got.numpy()
        true = _true_signed_distance(list(w.obstacles), xz)
        outside = true > 0
        errors.append(got[outside] - true[outside])
        worst_in = max(worst_in, got[~outside].max())
        # far from every obstacle the sign is always right
        assert np.all(got[true > 2 * PIXEL] > 0)
        assert np.all(got[true < -2 * PIXEL] < 0)
    errors = np.concatenate(errors)
    # pixel quantisation only: within a pixel of the exact distance, and unbiased
    assert np.abs(errors).max() < PIXEL
    assert abs(np.median(errors)) < 0.1 * PIXEL
    assert worst_in < PIXEL  # inside an obstacle the field never reads clear by a pixel


def _scipy_field(image: np.ndarray) -> np.ndarray:
    """The field as it was first written: scipy's exact Euclidean distance transform."""
    from scipy.ndimage import distance_transform_edt

    dz, dx = 0.5 / image.shape[0], 1.0 / image.shape[1]
    occupied = image > 0.5
    half = 0.5 * min(dz, dx)
    outside = distance_transform_edt(~occupied, sampling=(dz, dx)) - half
    inside = distance_transform_edt(occupied, sampling=(dz, dx)) - half
    return np.where(occupied, -inside, outside).astype(np.float32)


def test_the_compiled_field_is_scipys_bit_for_bit(rng):
    """Training computed every shipped vision policy's view with scipy's transform: the
    compiled one must give the same float32 values (the family's images, sparse to dense random
    ones, other shapes and thin strips)."""
    images = [w.image() for w in vision_workspaces(40, seed=11)]
    images += [(rng.random(IMAGE_SHAPE) < p).astype(float) for p in (0.001, 0.01, 0.1, 0.5, 0.9, 0.995) for _ in range(5)]
    images += [(rng.random(shape) < 0.15).astype(float) for shape in ((7, 9), (30, 17), (1, 40), (40, 1), (2, 2))
               for _ in range(6)]
    checked = 0
    for image in images:
        if (image > 0.5).any() and not (image > 0.5).all():
            np.testing.assert_array_equal(signed_distance_field(image), _scipy_field(image))
            checked += 1
    assert checked > 90


def test_field_of_empty_and_full_images():
    assert (signed_distance_field(np.zeros(IMAGE_SHAPE)) > 1.0).all()
    assert (signed_distance_field(np.ones(IMAGE_SHAPE)) < -1.0).all()
    with pytest.raises(ValueError, match="occupancy image"):
        signed_distance_field(np.zeros(5))


def test_sample_field_gradient_matches_finite_differences(workspaces, rng):
    fields = torch.as_tensor(np.stack([signed_distance_field(w.image()) for w in workspaces[:2]])).double()
    pts = torch.tensor(rng.uniform([-0.4, 0.05], [0.4, 0.45], size=(50, 1, 2)), requires_grad=True)
    idx = torch.as_tensor(rng.integers(2, size=50))
    sample_field(fields, idx, pts).sum().backward()
    h = 1e-5
    for axis in (0, 1):
        e = torch.zeros_like(pts)
        e[..., axis] = h
        fd = (sample_field(fields, idx, pts + e) - sample_field(fields, idx, pts - e))[:, 0] / (2 * h)
        # bilinear interpolation is smooth inside a cell; points on a cell edge are rare at random
        close = (fd - pts.grad[:, 0, axis]).abs() < 1e-4
        assert close.float().mean() > 0.95


def test_outline_points_lie_inside_their_primitives_and_reach_their_corners(widowx):
    links, local, prim = arm_outline_points(widowx, spacing=0.01)
    geo = [g for g in CollisionWorld(widowx).primitive_geometry() if widowx.link_ancestor_joints(widowx.link_index(g["link"]))]
    assert prim.max() + 1 == len(geo)
    for k, g in enumerate(geo):
        mine = local[prim == k]
        assert (links[prim == k] == widowx.link_index(g["link"])).all()
        rel = (mine - g["t"]) @ np.asarray(g["R"])
        half = 0.5 * np.asarray(g["size"]) if g["kind"] == "box" else None
        if half is not None:
            assert np.all(np.abs(rel) <= half + 1e-12)
            # the section's four corners are among the points, and neighbours are <= spacing apart
            assert np.isclose(np.abs(rel[:, [0, 2]]).max(axis=0), half[[0, 2]]).all()
            gap = np.linalg.norm(rel[:, None] - rel[None], axis=2) + np.eye(len(rel)) * 9
            assert gap.min(axis=1).max() <= 0.01 + 1e-12
    with pytest.raises(ValueError, match="spacing"):
        arm_outline_points(widowx, spacing=0.0)
