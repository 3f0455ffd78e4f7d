"""Distance bounds of convex primitives (:mod:`hybridmp.convex_distance`) against FCL's exact
distances and dense surface samples."""

from __future__ import annotations

import fcl
import numpy as np

from hybridmp import convex_distance as cd
from hybridmp.collision_geometry import enclosing_polytope, mesh_bvh


def _rotation(rng) -> np.ndarray:
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    return q if np.linalg.det(q) > 0 else -q


def _box_mesh_distance(ha, Ra, ta, hb, Rb, tb) -> float:
    """Exact distance of two boxes (FCL mesh-mesh, exact for boxes) or 0 when they overlap."""
    objs = []
    for h, R, t in ((ha, Ra, ta), (hb, Rb, tb)):
        v, f, _ = enclosing_polytope("box", {"size": 2 * h})
        objs.append(fcl.CollisionObject(mesh_bvh(v, f), fcl.Transform(R, t)))
    boxes = [fcl.CollisionObject(fcl.Box(*(2 * h)), fcl.Transform(R, t)) for h, R, t in ((ha, Ra, ta), (hb, Rb, tb))]
    if fcl.collide(boxes[0], boxes[1], fcl.CollisionRequest(), fcl.CollisionResult()):
        return 0.0
    return fcl.distance(objs[0], objs[1], fcl.DistanceRequest(), fcl.DistanceResult())


def test_gjk_brackets_the_exact_box_distance(rng):
    empty = np.zeros((0, 3))
    gaps = []
    for _ in range(400):
        ha, hb = rng.uniform(0.01, 0.1, 3), rng.uniform(0.01, 0.1, 3)
        Ra, Rb = _rotation(rng), _rotation(rng)
        ta, tb = rng.uniform(-0.15, 0.15, 3), rng.uniform(-0.15, 0.15, 3)
        d = _box_mesh_distance(ha, Ra, ta, hb, Rb, tb)
        lb, ub = cd.gjk_bounds(cd.BOX, ha, Ra, ta, empty, cd.BOX, hb, Rb, tb, empty, np.inf, -1.0)
        assert lb <= d + 1e-9 and ub >= d - 1e-9, (lb, d, ub)
        overlap = cd.boxes_overlap(Ra, ta, ha, Rb, tb, hb)
        assert overlap == (d == 0.0)
        if d > 0:
            gaps.append(d - lb)
    assert len(gaps) > 50
    assert max(gaps) < 1e-6  # converged, not just a valid bound


def test_gjk_bounds_a_true_cylinder(rng):
    empty = np.zeros((0, 3))
    for _ in range(200):
        r, hz = rng.uniform(0.01, 0.1), rng.uniform(0.002, 0.1)
        Rc, tc = _rotation(rng), rng.uniform(-0.1, 0.1, 3)
        hb, Rb, tb = rng.uniform(0.01, 0.1, 3), _rotation(rng), rng.uniform(-0.2, 0.2, 3)
        lb, ub = cd.gjk_bounds(cd.CYLINDER, np.array([r, hz, 0.0]), Rc, tc, empty, cd.BOX, hb, Rb, tb, empty,
                               np.inf, -1.0)
        # Upper bound on the true distance: dense points of the cylinder's surface.
        ang = rng.uniform(0, 2 * np.pi, 4000)
        z = rng.uniform(-hz, hz, 4000)
        rad = np.where(rng.random(4000) < 0.5, r, r * np.sqrt(rng.random(4000)))
        z = np.where(rad < r, np.sign(z) * hz, z)
        pts = tc + np.c_[rad * np.cos(ang), rad * np.sin(ang), z] @ Rc.T
        loc = (pts - tb) @ Rb
        sampled = np.linalg.norm(np.maximum(np.abs(loc) - hb, 0.0), axis=1).min()
        # Lower bound on the true distance: the circumscribed prism FCL measures.
        v, f, _ = enclosing_polytope("cylinder", {"radius": r, "length": 2 * hz})
        vb, fb, _ = enclosing_polytope("box", {"size": 2 * hb})
        prism = fcl.distance(fcl.CollisionObject(mesh_bvh(v, f), fcl.Transform(Rc, tc)),
                             fcl.CollisionObject(mesh_bvh(vb, fb), fcl.Transform(Rb, tb)),
                             fcl.DistanceRequest(), fcl.DistanceResult())
        assert lb <= sampled + 1e-9, (lb, sampled)
        if prism > 0 and sampled > 0:  # (FCL's mesh distance misses containment)
            assert ub >= prism - 1e-9, (ub, prism)
        if prism > 1e-4 and sampled > 0:
            assert lb > 0.0  # a clear gap is proven
            assert ub - lb < 1e-3 * ub + 1e-9  # and measured
