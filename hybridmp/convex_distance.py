"""Distance bounds between convex primitives, for the compiled collision core
(:mod:`hybridmp.collision_kernels`): support functions of boxes, true cylinders, spheres and
vertex hulls; GJK returning a proven lower and an upper bound on their distance; point-to-box
distances and the exact separating-axis overlap test of two oriented boxes.

Soundness does not depend on GJK's search: separation along any unit axis, computed exactly
from the support functions, bounds the distance from below, and a point of the Minkowski
difference bounds it from above (see :mod:`hybridmp.collision_kernels`). Plain numba
functions on small arrays: no Python objects per call.
"""

from __future__ import annotations

import numpy as np
from numba import njit

# Primitive kinds (robot side; obstacles are always boxes here).
BOX, CYLINDER, SPHERE, HULL = 0, 1, 2, 3

GJK_ITERATIONS = 40
"""Iteration cap of one GJK query (boxes converge in a handful)."""

GJK_REL_EPS = 1e-6
"""GJK stops once its upper and lower bounds agree to this fraction (or 1e-9 m)."""

# ---------------------------------------------------------------------------- support functions
@njit(cache=True)
def _support(kind, dims, R, t, verts, dx, dy, dz):
    """The point of a primitive (kind, dims, pose ``R``, ``t``) furthest along ``(dx, dy, dz)``."""
    lx = R[0, 0] * dx + R[1, 0] * dy + R[2, 0] * dz
    ly = R[0, 1] * dx + R[1, 1] * dy + R[2, 1] * dz
    lz = R[0, 2] * dx + R[1, 2] * dy + R[2, 2] * dz
    if kind == BOX:
        px = dims[0] if lx >= 0.0 else -dims[0]
        py = dims[1] if ly >= 0.0 else -dims[1]
        pz = dims[2] if lz >= 0.0 else -dims[2]
    elif kind == CYLINDER:  # axis local z; dims = (radius, half length)
        rho = np.sqrt(lx * lx + ly * ly)
        if rho > 0.0:
            px, py = dims[0] * lx / rho, dims[0] * ly / rho
        else:
            px, py = 0.0, 0.0
        pz = dims[1] if lz >= 0.0 else -dims[1]
    elif kind == SPHERE:
        n = np.sqrt(lx * lx + ly * ly + lz * lz)
        if n > 0.0:
            px, py, pz = dims[0] * lx / n, dims[0] * ly / n, dims[0] * lz / n
        else:
            px, py, pz = 0.0, 0.0, 0.0
    else:  # vertex hull
        best = -np.inf
        px, py, pz = 0.0, 0.0, 0.0
        for k in range(verts.shape[0]):
            v = verts[k, 0] * lx + verts[k, 1] * ly + verts[k, 2] * lz
            if v > best:
                best = v
                px, py, pz = verts[k, 0], verts[k, 1], verts[k, 2]
    return (R[0, 0] * px + R[0, 1] * py + R[0, 2] * pz + t[0],
            R[1, 0] * px + R[1, 1] * py + R[1, 2] * pz + t[1],
            R[2, 0] * px + R[2, 1] * py + R[2, 2] * pz + t[2])


# ---------------------------------------------------------------------------- GJK
@njit(cache=True)
def _dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


@njit(cache=True)
def _closest_segment(W, i, j, out_v, keep):
    """Closest point to the origin on segment ``W[i] W[j]``; ``keep`` gets the vertices used."""
    ab0, ab1, ab2 = W[j, 0] - W[i, 0], W[j, 1] - W[i, 1], W[j, 2] - W[i, 2]
    den = ab0 * ab0 + ab1 * ab1 + ab2 * ab2
    t = 0.0
    if den > 0.0:
        t = -(W[i, 0] * ab0 + W[i, 1] * ab1 + W[i, 2] * ab2) / den
    if t <= 0.0:
        out_v[0], out_v[1], out_v[2] = W[i, 0], W[i, 1], W[i, 2]
        keep[0], keep[1] = i, -1
    elif t >= 1.0:
        out_v[0], out_v[1], out_v[2] = W[j, 0], W[j, 1], W[j, 2]
        keep[0], keep[1] = j, -1
    else:
        out_v[0], out_v[1], out_v[2] = W[i, 0] + t * ab0, W[i, 1] + t * ab1, W[i, 2] + t * ab2
        keep[0], keep[1], keep[2] = i, j, -1


@njit(cache=True)
def _closest_triangle(W, ia, ib, ic, out_v, keep):
    """Closest point to the origin on triangle ``W[ia] W[ib] W[ic]`` (Voronoi regions)."""
    ax, ay, az = W[ia, 0], W[ia, 1], W[ia, 2]
    abx, aby, abz = W[ib, 0] - ax, W[ib, 1] - ay, W[ib, 2] - az
    acx, acy, acz = W[ic, 0] - ax, W[ic, 1] - ay, W[ic, 2] - az
    d1 = -(abx * ax + aby * ay + abz * az)
    d2 = -(acx * ax + acy * ay + acz * az)
    if d1 <= 0.0 and d2 <= 0.0:
        out_v[0], out_v[1], out_v[2] = ax, ay, az
        keep[0], keep[1] = ia, -1
        return
    bx, by, bz = W[ib, 0], W[ib, 1], W[ib, 2]
    d3 = -(abx * bx + aby * by + abz * bz)
    d4 = -(acx * bx + acy * by + acz * bz)
    if d3 >= 0.0 and d4 <= d3:
        out_v[0], out_v[1], out_v[2] = bx, by, bz
        keep[0], keep[1] = ib, -1
        return
    vc = d1 * d4 - d3 * d2
    if vc <= 0.0 and d1 >= 0.0 and d3 <= 0.0:
        _closest_segment(W, ia, ib, out_v, keep)
        return
    cx, cy, cz = W[ic, 0], W[ic, 1], W[ic, 2]
    d5 = -(abx * cx + aby * cy + abz * cz)
    d6 = -(acx * cx + acy * cy + acz * cz)
    if d6 >= 0.0 and d5 <= d6:
        out_v[0], out_v[1], out_v[2] = cx, cy, cz
        keep[0], keep[1] = ic, -1
        return
    vb = d5 * d2 - d1 * d6
    if vb <= 0.0 and d2 >= 0.0 and d6 <= 0.0:
        _closest_segment(W, ia, ic, out_v, keep)
        return
    va = d3 * d6 - d5 * d4
    if va <= 0.0 and (d4 - d3) >= 0.0 and (d5 - d6) >= 0.0:
        _closest_segment(W, ib, ic, out_v, keep)
        return
    den = va + vb + vc
    if not den > 1e-300:  # degenerate (collinear): the nearest of its edges
        _closest_segment(W, ia, ib, out_v, keep)
        best = out_v[0] ** 2 + out_v[1] ** 2 + out_v[2] ** 2
        k0, k1, k2 = keep[0], keep[1], keep[2]
        vx, vy, vz = out_v[0], out_v[1], out_v[2]
        for e in range(2):
            x, y = (ia, ic) if e == 0 else (ib, ic)
            _closest_segment(W, x, y, out_v, keep)
            d = out_v[0] ** 2 + out_v[1] ** 2 + out_v[2] ** 2
            if d < best:
                best, vx, vy, vz, k0, k1, k2 = d, out_v[0], out_v[1], out_v[2], keep[0], keep[1], keep[2]
        out_v[0], out_v[1], out_v[2] = vx, vy, vz
        keep[0], keep[1], keep[2] = k0, k1, k2
        return
    v = vb / den
    w = vc / den
    out_v[0] = ax + v * abx + w * acx
    out_v[1] = ay + v * aby + w * acy
    out_v[2] = az + v * abz + w * acz
    keep[0], keep[1], keep[2], keep[3] = ia, ib, ic, -1


@njit(cache=True)
def _face_outside(W, x, y, z, o):
    """True if the origin is beyond the plane of face ``x y z`` of a tetrahedron (opposite
    vertex ``o``), or the tetrahedron is flat there."""
    ax, ay, az = W[x, 0], W[x, 1], W[x, 2]
    ux, uy, uz = W[y, 0] - ax, W[y, 1] - ay, W[y, 2] - az
    vx, vy, vz = W[z, 0] - ax, W[z, 1] - ay, W[z, 2] - az
    n0, n1, n2 = uy * vz - uz * vy, uz * vx - ux * vz, ux * vy - uy * vx
    sp = -(ax * n0 + ay * n1 + az * n2)
    dx, dy, dz = W[o, 0] - ax, W[o, 1] - ay, W[o, 2] - az
    sd = dx * n0 + dy * n1 + dz * n2
    scale = np.sqrt(n0 * n0 + n1 * n1 + n2 * n2) * (abs(dx) + abs(dy) + abs(dz))
    return abs(sd) <= 1e-14 * scale or sp * sd < 0.0


@njit(cache=True)
def _closest_simplex(W, n, out_v, keep):
    """Closest point ``out_v`` to the origin on the simplex ``W[:n]``; the vertices it needs go
    to ``keep`` (ended by -1). Returns True when the origin lies inside a non-degenerate
    tetrahedron (``out_v`` = 0)."""
    if n == 1:
        out_v[0], out_v[1], out_v[2] = W[0, 0], W[0, 1], W[0, 2]
        keep[0], keep[1] = 0, -1
        return False
    if n == 2:
        _closest_segment(W, 0, 1, out_v, keep)
        return False
    if n == 3:
        _closest_triangle(W, 0, 1, 2, out_v, keep)
        return False
    # Tetrahedron: the origin is inside unless it lies beyond one of the faces.
    best = np.inf
    vx = vy = vz = 0.0
    k0 = k1 = k2 = k3 = -1
    outside_any = False
    for f in range(4):
        if f == 0:
            x, y, z, o = 0, 1, 2, 3
        elif f == 1:
            x, y, z, o = 0, 2, 3, 1
        elif f == 2:
            x, y, z, o = 0, 3, 1, 2
        else:
            x, y, z, o = 1, 3, 2, 0
        if _face_outside(W, x, y, z, o):
            outside_any = True
            _closest_triangle(W, x, y, z, out_v, keep)
            d = out_v[0] ** 2 + out_v[1] ** 2 + out_v[2] ** 2
            if d < best:
                best, vx, vy, vz = d, out_v[0], out_v[1], out_v[2]
                k0, k1, k2, k3 = keep[0], keep[1], keep[2], keep[3]
    if not outside_any:
        out_v[0], out_v[1], out_v[2] = 0.0, 0.0, 0.0
        keep[0], keep[1], keep[2], keep[3] = 0, 1, 2, 3
        return True
    out_v[0], out_v[1], out_v[2] = vx, vy, vz
    keep[0], keep[1], keep[2], keep[3] = k0, k1, k2, k3
    return False


@njit(cache=True)
def gjk_bounds(ka, da, Ra, ta, va, kb, db, Rb, tb, vb, stop_lb, stop_ub):
    """Lower and upper bounds ``(lb, ub)`` on the distance between two convex primitives.

    ``k*`` kind, ``d*`` dims, ``R*``/``t*`` world pose, ``v*`` hull vertices (primitive frame;
    unused for other kinds). ``lb`` is a proven separation (<= 0 when the shapes may touch),
    ``ub`` the norm of a point of ``A - B`` (0 when the origin is inside a simplex). Stops early
    once ``lb >= stop_lb`` or ``ub <= stop_ub``.
    """
    W = np.empty((4, 3))
    W2 = np.empty((4, 3))
    v = np.empty(3)
    keep = np.empty(4, np.int64)
    v[0], v[1], v[2] = ta[0] - tb[0], ta[1] - tb[1], ta[2] - tb[2]
    if v[0] == 0.0 and v[1] == 0.0 and v[2] == 0.0:
        v[0] = 1e-12
    n = 0
    lb = -np.inf
    ub = np.sqrt(_dot(v, v))
    for _ in range(GJK_ITERATIONS):
        vn = np.sqrt(_dot(v, v))
        if vn <= 0.0:
            return min(lb, 0.0), 0.0
        ax, ay, az = _support(ka, da, Ra, ta, va, -v[0], -v[1], -v[2])
        bx, by, bz = _support(kb, db, Rb, tb, vb, v[0], v[1], v[2])
        wx, wy, wz = ax - bx, ay - by, az - bz
        sep = (v[0] * wx + v[1] * wy + v[2] * wz) / vn
        if sep > lb:
            lb = sep
        if lb >= stop_lb or ub <= stop_ub:
            break
        if ub - lb <= max(GJK_REL_EPS * ub, 1e-9):
            break
        # Add w unless it is already a vertex (no progress possible).
        dup = False
        for k in range(n):
            if W[k, 0] == wx and W[k, 1] == wy and W[k, 2] == wz:
                dup = True
        if dup:
            break
        W[n, 0], W[n, 1], W[n, 2] = wx, wy, wz
        n += 1
        inside = _closest_simplex(W, n, v, keep)
        if inside:
            return min(lb, 0.0), 0.0
        m = 0
        for k in range(4):
            if keep[k] < 0:
                break
            W2[m] = W[keep[k]]
            m += 1
        for k in range(m):
            W[k] = W2[k]
        n = m
        vn2 = np.sqrt(_dot(v, v))
        if vn2 < ub:
            ub = vn2
    return lb, ub


# ---------------------------------------------------------------------------- boxes
@njit(cache=True)
def point_box_distance(px, py, pz, ob, o):
    """Distance from a point to obstacle box ``o`` (0 inside)."""
    dx, dy, dz = px - ob[o, 0], py - ob[o, 1], pz - ob[o, 2]
    s = 0.0
    for a in range(3):
        loc = dx * ob[o, 3 + 3 * 0 + a] + dy * ob[o, 3 + 3 * 1 + a] + dz * ob[o, 3 + 3 * 2 + a]
        e = abs(loc) - ob[o, 12 + a]
        if e > 0.0:
            s += e * e
    return np.sqrt(s)


@njit(cache=True)
def point_obb_distance(px, py, pz, R, t, h):
    dx, dy, dz = px - t[0], py - t[1], pz - t[2]
    s = 0.0
    for a in range(3):
        loc = dx * R[0, a] + dy * R[1, a] + dz * R[2, a]
        e = abs(loc) - h[a]
        if e > 0.0:
            s += e * e
    return np.sqrt(s)


@njit(cache=True)
def boxes_overlap(Ra, ta, ha, Rb, tb, hb):
    """Exact overlap test of two oriented boxes (15 separating axes; touching counts)."""
    Rm = np.empty((3, 3))
    Am = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            Rm[i, j] = Ra[0, i] * Rb[0, j] + Ra[1, i] * Rb[1, j] + Ra[2, i] * Rb[2, j]
            Am[i, j] = abs(Rm[i, j]) + 1e-12
    d0, d1, d2 = tb[0] - ta[0], tb[1] - ta[1], tb[2] - ta[2]
    T0 = d0 * Ra[0, 0] + d1 * Ra[1, 0] + d2 * Ra[2, 0]
    T1 = d0 * Ra[0, 1] + d1 * Ra[1, 1] + d2 * Ra[2, 1]
    T2 = d0 * Ra[0, 2] + d1 * Ra[1, 2] + d2 * Ra[2, 2]
    T = (T0, T1, T2)
    for i in range(3):
        if abs(T[i]) > ha[i] + hb[0] * Am[i, 0] + hb[1] * Am[i, 1] + hb[2] * Am[i, 2]:
            return False
    for j in range(3):
        if abs(T0 * Rm[0, j] + T1 * Rm[1, j] + T2 * Rm[2, j]) > \
                ha[0] * Am[0, j] + ha[1] * Am[1, j] + ha[2] * Am[2, j] + hb[j]:
            return False
    for i in range(3):
        i1, i2 = (i + 1) % 3, (i + 2) % 3
        for j in range(3):
            j1, j2 = (j + 1) % 3, (j + 2) % 3
            ra = ha[i1] * Am[i2, j] + ha[i2] * Am[i1, j]
            rb = hb[j1] * Am[i, j2] + hb[j2] * Am[i, j1]
            if abs(T[i2] * Rm[i1, j] - T[i1] * Rm[i2, j]) > ra + rb:
                return False
    return True
