#!/usr/bin/env python3
"""Check that a URDF's collision primitives enclose the robot's link meshes.

Usage:
    python robots/check_enclosure.py URDF MESH_DIR [--samples N] [--tol T]

MESH_DIR holds one ``<link_name>.stl`` per link, each in its own link frame (metres).
For every link that has collision geometry and a mesh, the script reports

* ``max_out``: the largest distance by which any mesh vertex or dense surface sample
  (N per mesh, default 20000) lies outside the union of the link's primitives;
* ``certified``: how many mesh triangles are proven to lie inside the union.  A triangle
  whose three vertices lie in one common primitive is inside it (primitives are convex);
  triangles that straddle primitives are split 4-way at their edge midpoints, recursively,
  until every piece has that property (or a depth limit is hit);
* ``vol_ratio``: union volume of the primitives (Monte Carlo, fixed seed) / mesh volume.

Exit status 1 if any link has ``max_out`` > tol (default 1e-9) or an uncertified
triangle; 0 otherwise.  Only box, cylinder (axis = local z, centred on its origin) and
sphere collision geometry is supported; any other geometry is an error (exit 2).
"""
import argparse
import os
import sys

import numpy as np
import trimesh
import yourdfpy


# ----------------------------------------------------------------------------- primitives
def load_primitives(link):
    """List of (kind, T_link_prim 4x4, params) for a yourdfpy Link."""
    prims = []
    for c in link.collisions:
        T = np.eye(4) if c.origin is None else np.asarray(c.origin, dtype=float)
        g = c.geometry
        if g.box is not None:
            prims.append(("box", T, np.asarray(g.box.size, dtype=float) / 2.0))
        elif g.cylinder is not None:
            prims.append(("cylinder", T, (float(g.cylinder.radius), float(g.cylinder.length) / 2.0)))
        elif g.sphere is not None:
            prims.append(("sphere", T, float(g.sphere.radius)))
        else:
            raise ValueError("link %s: unsupported collision geometry (only box/cylinder/sphere)" % link.name)
    return prims


def to_local(T, pts):
    """Points (n,3) in link frame -> primitive frame."""
    R, t = T[:3, :3], T[:3, 3]
    return (pts - t) @ R


def outside_distance(prim, pts):
    """Euclidean distance of each point outside one primitive (0 inside)."""
    kind, T, p = prim
    q = to_local(T, pts)
    if kind == "box":
        ex = np.maximum(np.abs(q) - p, 0.0)
        return np.linalg.norm(ex, axis=1)
    if kind == "cylinder":
        r, hl = p
        radial = np.maximum(np.hypot(q[:, 0], q[:, 1]) - r, 0.0)
        axial = np.maximum(np.abs(q[:, 2]) - hl, 0.0)
        return np.hypot(radial, axial)
    if kind == "sphere":
        return np.maximum(np.linalg.norm(q, axis=1) - p, 0.0)
    raise ValueError(kind)


def union_outside_distance(prims, pts):
    """Distance outside the union: min over primitives (an upper bound of the true
    distance to the union, and exactly 0 iff the point is inside some primitive)."""
    return np.min(np.stack([outside_distance(pr, pts) for pr in prims]), axis=0)


def prim_aabb(prim):
    kind, T, p = prim
    R, t = T[:3, :3], T[:3, 3]
    if kind == "box":
        ext = np.abs(R) @ p
    elif kind == "cylinder":
        r, hl = p
        a = R[:, 2]
        ext = np.abs(a) * hl + r * np.sqrt(np.maximum(1.0 - a * a, 0.0))
    else:
        ext = np.full(3, p)
    return t - ext, t + ext


def prim_volume(prim):
    kind, _, p = prim
    if kind == "box":
        return 8.0 * np.prod(p)
    if kind == "cylinder":
        return np.pi * p[0] ** 2 * 2.0 * p[1]
    return 4.0 / 3.0 * np.pi * p ** 3


def union_volume(prims, n=2_000_000, seed=0, chunk=250_000):
    if len(prims) == 1:
        return prim_volume(prims[0])
    boxes = [prim_aabb(p) for p in prims]
    lo = np.min([b[0] for b in boxes], axis=0)
    hi = np.max([b[1] for b in boxes], axis=0)
    rng = np.random.default_rng(seed)
    inside = 0
    for start in range(0, n, chunk):
        m = min(chunk, n - start)
        x = lo + rng.random((m, 3)) * (hi - lo)
        inside += int(np.count_nonzero(union_outside_distance(prims, x) <= 0.0))
    return inside / n * float(np.prod(hi - lo))


# ----------------------------------------------------------------------------- certification
def uncertified_count(prims, tris, tol, max_depth=16):
    """Number of input triangles (n,3,3) that could NOT be proven inside the union.

    A (sub)triangle is proven inside if its three corners lie in one common primitive
    (within tol): primitives are convex.  Otherwise it is split 4-way at its edge
    midpoints and the pieces are retried, up to max_depth levels.  A piece with a corner
    outside every primitive fails its triangle at once.
    """
    cur, cur_ids = np.asarray(tris, dtype=float), np.arange(len(tris))
    failed = set()
    for depth in range(max_depth + 1):
        if len(cur) == 0:
            break
        corners = cur.reshape(-1, 3)
        common = np.zeros(len(cur), dtype=bool)
        for pr in prims:
            common |= np.all(outside_distance(pr, corners).reshape(-1, 3) <= tol, axis=1)
        outside = np.any(union_outside_distance(prims, corners).reshape(-1, 3) > tol, axis=1)
        failed.update(cur_ids[outside].tolist())
        todo = ~common & ~outside & ~np.isin(cur_ids, list(failed))
        cur, cur_ids = cur[todo], cur_ids[todo]
        if len(cur) == 0 or depth == max_depth:
            break
        a, b, c = cur[:, 0], cur[:, 1], cur[:, 2]
        ab, bc, ca = (a + b) / 2, (b + c) / 2, (c + a) / 2
        cur = np.concatenate([np.stack(s, axis=1) for s in
                              ((a, ab, ca), (ab, b, bc), (ca, bc, c), (ab, bc, ca))])
        cur_ids = np.tile(cur_ids, 4)
    failed.update(cur_ids.tolist())
    return len(failed)


# ----------------------------------------------------------------------------- main
def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("urdf")
    ap.add_argument("mesh_dir")
    ap.add_argument("--samples", type=int, default=20000, help="surface samples per mesh")
    ap.add_argument("--tol", type=float, default=1e-9, help="allowed outside distance (m)")
    args = ap.parse_args(argv)

    robot = yourdfpy.URDF.load(args.urdf, load_meshes=False, build_scene_graph=False)
    print("robot %s: %s" % (robot.robot.name, args.urdf))
    print("%-20s %5s %12s %12s %12s %10s %10s" % (
        "link", "prims", "max_out[m]", "mesh_vol", "union_vol", "vol_ratio", "certified"))
    failed = False
    checked = 0
    for name in robot.link_map:
        link = robot.link_map[name]
        try:
            prims = load_primitives(link)
        except ValueError as e:
            print("ERROR: %s" % e)
            return 2
        mesh_path = os.path.join(args.mesh_dir, name + ".stl")
        has_mesh = os.path.isfile(mesh_path)
        if not prims:
            print("%-20s %5d   (no collision geometry%s)" % (
                name, 0, "; mesh present, not checked" if has_mesh else ""))
            continue
        if not has_mesh:
            print("%-20s %5d   (no mesh %s, not checked)" % (name, len(prims), mesh_path))
            continue
        mesh = trimesh.load(mesh_path, force="mesh")
        samples, _ = trimesh.sample.sample_surface(mesh, args.samples, seed=0)
        pts = np.vstack([mesh.vertices, samples])
        max_out = float(union_outside_distance(prims, pts).max())
        n_bad = uncertified_count(prims, mesh.triangles, args.tol)
        mvol = float(abs(mesh.volume))
        uvol = union_volume(prims)
        ratio = uvol / mvol if mvol > 0 else float("inf")
        ok = max_out <= args.tol and n_bad == 0
        failed |= not ok
        checked += 1
        print("%-20s %5d %12.3e %12.4e %12.4e %10.3f %5d/%-5d%s%s" % (
            name, len(prims), max_out, mvol, uvol, ratio, len(mesh.faces) - n_bad, len(mesh.faces),
            "" if mesh.is_watertight else " (mesh not watertight: volume approximate)",
            "" if ok else "  <-- FAIL"))
    if checked == 0:
        print("FAIL: no link could be checked")
        return 1
    print("FAIL" if failed else "OK: every checked mesh lies inside its link's collision primitives "
          "(tol %g m)" % args.tol)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
