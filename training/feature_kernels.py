"""Compiled (numba) kernels of :mod:`training.features`, on a CPU: the self distances and the
field's search.

The signed distance of every self-collision pair of rectangles (8 corner distances and 4
separating-axis gaps per pair, of which only the active one is differentiated) is the costliest
group of the transition features in torch: dozens of small elementwise operations over
``(pairs, configurations)`` forward and as many backward. Here it is one loop nest over the
configurations, forward (:func:`self_distances`, which also keeps each pair's case and the
rectangles) and backward (:func:`self_distances_grad`, straight to the task-plane transforms),
in float64 whatever the inputs' dtype, with the same definitions as the torch functions in
:mod:`training.feature_geometry` (``_rectangles``, ``_pair_cases``, ``_pair_distance_grad``,
``_rectangles_grad``), which stay the path for other devices. ``tests/training/test_features.py``
holds both to the reference features; ``python benchmarks/features.py`` times them side by
side.

The field's search (:func:`outline_argmin`, no autograd: which outline point of each primitive
is lowest) replaces the torch path's point products, ``grid_sample`` and segment minima: one
pass per point over the configurations, in float32 (~1.7 ms instead of ~4.2 for the next and
mid-step joints of 512 transitions; a scalar loop per configuration, with or without pruning
blocks of points by the field's Lipschitz bound, was slower than torch).

Arrays keep :mod:`training.features`' batch-last layout: task-plane transforms ``Tt``
``(L, 2, 4, C)``. Nothing is compiled with ``fastmath``.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True)
def _section_boxes(Tt, c, sec_links, sec_t, sec_axes, box):  # pragma: no cover - compiled
    """Centre and the task-plane projections of the 3 local axes of every section at
    configuration ``c`` into ``box`` ``(S, 4, 2)`` (m), from ``Tt`` ``(L, 2, 4, C)``; section
    ``s`` is on link ``sec_links[s]`` with centre ``sec_t[s]`` and local axes ``sec_axes[s]``
    (rows) in its frame."""
    for s in range(len(sec_links)):
        link = sec_links[s]
        for i in range(2):
            r0, r1, r2 = Tt[link, i, 0, c], Tt[link, i, 1, c], Tt[link, i, 2, c]
            box[s, 0, i] = r0 * sec_t[s, 0] + r1 * sec_t[s, 1] + r2 * sec_t[s, 2] + Tt[link, i, 3, c]
            for j in range(3):
                box[s, 1 + j, i] = r0 * sec_axes[s, j, 0] + r1 * sec_axes[s, j, 1] + r2 * sec_axes[s, j, 2]


@njit(cache=True)
def _rectangle(box, half, s, R):  # pragma: no cover - compiled
    """Section ``s``'s rectangle into ``R[s]`` (6 numbers): centre, unit axis u (the projected
    local axis longest in the plane, the first on ties), half extents along u and v = u turned
    by +90 degrees; ``box`` ``(S, 4, 2)`` from :func:`_section_boxes`. Returns the local axis
    used for u and its projected length."""
    k = 0
    longest = -1.0
    for j in range(3):
        a0, a1 = box[s, 1 + j, 0], box[s, 1 + j, 1]
        sq = a0 * a0 + a1 * a1
        if sq > longest:
            longest, k = sq, j
    norm = math.sqrt(longest)
    u0, u1 = box[s, 1 + k, 0] / norm, box[s, 1 + k, 1] / norm
    hu = 0.0
    hv = 0.0
    for j in range(3):
        a0, a1 = box[s, 1 + j, 0], box[s, 1 + j, 1]
        hu += abs(a0 * u0 + a1 * u1) * half[s, j]
        hv += abs(a1 * u0 - a0 * u1) * half[s, j]
    R[s, 0], R[s, 1] = box[s, 0, 0], box[s, 0, 1]
    R[s, 2], R[s, 3], R[s, 4], R[s, 5] = u0, u1, hu, hv
    return k, norm


@njit(cache=True)
def _corner_excess(R, x, y, s1, s2):  # pragma: no cover - compiled
    """Corner ``(s1, s2)`` of rectangle ``R[x]`` relative to ``R[y]``'s centre ``(p0, p1)``, in
    ``R[y]``'s frame ``(lx, lz)``, and its clamped excess beyond ``R[y]`` along both axes
    (+1e-12, as the features were trained with)."""
    a, b = s1 * R[x, 4], s2 * R[x, 5]
    p0 = R[x, 0] - R[y, 0] + a * R[x, 2] - b * R[x, 3]
    p1 = R[x, 1] - R[y, 1] + a * R[x, 3] + b * R[x, 2]
    lx = p0 * R[y, 2] + p1 * R[y, 3]
    lz = p1 * R[y, 2] - p0 * R[y, 3]
    ox = max(abs(lx) - R[y, 4], 0.0) + 1e-12
    oz = max(abs(lz) - R[y, 5], 0.0) + 1e-12
    return p0, p1, lx, lz, ox, oz


@njit(cache=True)
def _pair_case(R, ia, ib):  # pragma: no cover - compiled
    """Signed distance of rectangles ``R[ia]``, ``R[ib]`` (rows of 6: centre, unit axis u, half
    extents along u and v) and its case: ``(value, case)`` with ``case`` 0-3 the overlapping
    pair's separating axis (A's u, A's v, B's u, B's v: the largest gap, the first on ties), 4-7
    A's corner and 8-11 B's corner nearest the other rectangle (signs ``_S1``, ``_S2``) when
    they are apart."""
    c = R[ia, 2] * R[ib, 2] + R[ia, 3] * R[ib, 3]
    s = R[ia, 2] * R[ib, 3] - R[ia, 3] * R[ib, 2]
    d0, d1 = R[ib, 0] - R[ia, 0], R[ib, 1] - R[ia, 1]
    pa = d0 * R[ia, 2] + d1 * R[ia, 3]
    qa = d1 * R[ia, 2] - d0 * R[ia, 3]
    pb = pa * c + qa * s
    qb = qa * c - pa * s
    ac, as_ = abs(c), abs(s)
    hau, hav, hbu, hbv = R[ia, 4], R[ia, 5], R[ib, 4], R[ib, 5]
    gap, axis = abs(pa) - hau - hbu * ac - hbv * as_, 0
    g = abs(qa) - hav - hbu * as_ - hbv * ac
    if g > gap:
        gap, axis = g, 1
    g = abs(pb) - hbu - hau * ac - hav * as_
    if g > gap:
        gap, axis = g, 2
    g = abs(qb) - hbv - hau * as_ - hav * ac
    if g > gap:
        gap, axis = g, 3
    if gap < 0.0:
        return gap, axis
    best = np.inf
    case = 4
    for k in range(8):
        x, y = (ia, ib) if k < 4 else (ib, ia)
        _, _, _, _, ox, oz = _corner_excess(R, x, y, _S1[k % 4], _S2[k % 4])
        d = ox * ox + oz * oz
        if d < best:
            best, case = d, 4 + k
    return math.sqrt(best), case


_S1 = np.array([1.0, 1.0, -1.0, -1.0])
_S2 = np.array([1.0, -1.0, 1.0, -1.0])


@njit(cache=True)
def self_distances(Tt, sec_links, sec_t, sec_axes, half, pair_a, pair_b):  # pragma: no cover - compiled
    """Signed distances ``(M, C)`` (m) of the section pairs ``pair_a[m]``, ``pair_b[m]`` at the
    task-plane transforms ``Tt`` ``(L, 2, 4, C)`` (sections as in :func:`_section_boxes`, box
    half extents ``half`` ``(S, 3)``): the nearest corner's distance to the other rectangle where
    they are apart, the separating-axis gap (minus the penetration depth) where they overlap.

    Also returns what :func:`self_distances_grad` needs: the boxes ``(C, S, 4, 2)``, rectangles
    ``(C, S, 6)``, each rectangle's u axis ``(C, S)`` and its projected length ``(C, S)``, and each
    pair's case ``(C, M)`` (see :func:`_pair_case`)."""
    C, S, M = Tt.shape[3], len(sec_links), len(pair_a)
    out = np.empty((M, C))
    boxes = np.empty((C, S, 4, 2))
    R = np.empty((C, S, 6))
    axis_k = np.empty((C, S), np.int64)
    norms = np.empty((C, S))
    cases = np.empty((C, M), np.int64)
    for c in range(C):
        _section_boxes(Tt, c, sec_links, sec_t, sec_axes, boxes[c])
        for s in range(S):
            axis_k[c, s], norms[c, s] = _rectangle(boxes[c], half, s, R[c])
        for m in range(M):
            out[m, c], cases[c, m] = _pair_case(R[c], pair_a[m], pair_b[m])
    return out, boxes, R, axis_k, norms, cases


@njit(cache=True)
def self_distances_grad(grad, L, sec_links, sec_t, sec_axes, half, pair_a, pair_b,
                        boxes, R, axis_k, norms, cases):  # pragma: no cover - compiled
    """Gradient ``(L, 2, 4, C)`` w.r.t. the transforms of :func:`self_distances` for the
    upstream gradient ``grad`` ``(M, C)`` (``L`` links; the rest: :func:`self_distances`' inputs
    and state): the derivative of the active case (the chosen corner or separating axis: the
    gradient of a minimum is the gradient at its argmin), through the rectangles and the boxes."""
    C, S, M = grad.shape[1], len(sec_links), len(pair_a)
    out = np.zeros((L, 2, 4, C))
    G = np.empty((S, 6))  # d/d(rectangle rows)
    gb = np.empty((S, 4, 2))  # d/d(boxes)
    for c in range(C):
        Rc = R[c]
        G[:] = 0.0
        for m in range(M):
            g = grad[m, c]
            if g == 0.0:
                continue
            ia, ib = pair_a[m], pair_b[m]
            case = cases[c, m]
            if case >= 4:  # apart: corner (s1, s2) of X against Y
                x, y = (ib, ia) if case >= 8 else (ia, ib)
                s1, s2 = _S1[(case - 4) % 4], _S2[(case - 4) % 4]
                p0, p1, lx, lz, ox, oz = _corner_excess(Rc, x, y, s1, s2)
                scale = g / math.sqrt(ox * ox + oz * oz)
                gox = ox * scale if abs(lx) - Rc[y, 4] >= 0.0 else 0.0
                goz = oz * scale if abs(lz) - Rc[y, 5] >= 0.0 else 0.0
                glx, glz = gox * np.sign(lx), goz * np.sign(lz)
                gp0 = glx * Rc[y, 2] - glz * Rc[y, 3]
                gp1 = glx * Rc[y, 3] + glz * Rc[y, 2]
                a, b = s1 * Rc[x, 4], s2 * Rc[x, 5]
                G[x, 0] += gp0
                G[x, 1] += gp1
                G[x, 2] += a * gp0 + b * gp1
                G[x, 3] += a * gp1 - b * gp0
                G[x, 4] += s1 * (gp0 * Rc[x, 2] + gp1 * Rc[x, 3])
                G[x, 5] += s2 * (gp1 * Rc[x, 2] - gp0 * Rc[x, 3])
                G[y, 0] -= gp0
                G[y, 1] -= gp1
                G[y, 2] += glx * p0 + glz * p1
                G[y, 3] += glx * p1 - glz * p0
                G[y, 4] -= gox
                G[y, 5] -= goz
            else:  # overlapping: the gap along axis e of X (its u or its v) against Y
                x, y = (ib, ia) if case >= 2 else (ia, ib)
                first = case % 2 == 0
                e0, e1 = (Rc[x, 2], Rc[x, 3]) if first else (-Rc[x, 3], Rc[x, 2])
                w0, w1 = Rc[y, 0] - Rc[x, 0], Rc[y, 1] - Rc[x, 1]
                st = np.sign(w0 * e0 + w1 * e1) * g
                a1 = Rc[y, 2] * e0 + Rc[y, 3] * e1
                a2 = Rc[y, 2] * e1 - Rc[y, 3] * e0
                k1 = np.sign(a1) * Rc[y, 4] * g
                k2 = np.sign(a2) * Rc[y, 5] * g
                ge0 = st * w0 - k1 * Rc[y, 2] + k2 * Rc[y, 3]  # d/de
                ge1 = st * w1 - k1 * Rc[y, 3] - k2 * Rc[y, 2]
                G[x, 0] -= st * e0
                G[x, 1] -= st * e1
                if first:
                    G[x, 2] += ge0
                    G[x, 3] += ge1
                    G[x, 4] -= g
                else:
                    G[x, 2] += ge1
                    G[x, 3] -= ge0
                    G[x, 5] -= g
                G[y, 0] += st * e0
                G[y, 1] += st * e1
                G[y, 2] -= k1 * e0 + k2 * e1
                G[y, 3] += k2 * e0 - k1 * e1
                G[y, 4] -= abs(a1) * g
                G[y, 5] -= abs(a2) * g
        for s in range(S):  # through the rectangles to the boxes
            u0, u1 = Rc[s, 2], Rc[s, 3]
            gb[s, 0, 0], gb[s, 0, 1] = G[s, 0], G[s, 1]
            gu0, gu1 = G[s, 2], G[s, 3]
            for j in range(3):
                a0, a1 = boxes[c, s, 1 + j, 0], boxes[c, s, 1 + j, 1]
                su = np.sign(a0 * u0 + a1 * u1) * half[s, j] * G[s, 4]
                sv = np.sign(a1 * u0 - a0 * u1) * half[s, j] * G[s, 5]
                gu0 += su * a0 + sv * a1
                gu1 += su * a1 - sv * a0
                gb[s, 1 + j, 0] = su * u0 - sv * u1
                gb[s, 1 + j, 1] = su * u1 + sv * u0
            radial = gu0 * u0 + gu1 * u1
            k = axis_k[c, s]
            gb[s, 1 + k, 0] += (gu0 - radial * u0) / norms[c, s]
            gb[s, 1 + k, 1] += (gu1 - radial * u1) / norms[c, s]
        for s in range(S):  # through the boxes to the transforms' rows
            link = sec_links[s]
            for i in range(2):
                gc = gb[s, 0, i]
                out[link, i, 3, c] += gc
                for col in range(3):
                    out[link, i, col, c] += (gc * sec_t[s, col] + gb[s, 1, i] * sec_axes[s, 0, col]
                                             + gb[s, 2, i] * sec_axes[s, 1, col] + gb[s, 3, i] * sec_axes[s, 2, col])
    return out


# ---------------------------------------------------------------------- field search


@njit(cache=True, error_model="numpy")
def outline_argmin(Tt, fields, rows, local, links, seg_ptr, x0, z1, dx, dz):  # pragma: no cover - compiled
    """For each configuration and primitive, the outline point where the field is lowest (the
    first such point on ties): indices ``(n_prims, C)`` (int32) into the points ``local``
    ``(P, 3)`` (m, in the frames of links ``links`` ``(P,)``), primitive ``p`` owning points
    ``seg_ptr[p] ... seg_ptr[p + 1] - 1``, at task-plane transforms ``Tt`` ``(L, 2, 4, C)``, in
    the fields ``fields[rows[c]]`` ``(K, H, W)`` (the images span x from ``x0`` and z down from
    ``z1``, pixels ``dx`` wide and ``dz`` high, m): the bilinear lookup of
    :func:`hybridmp.image_features.sample_field` (the border read beyond the image) at every point.

    In float32, with the configurations as the inner loop: the pixel coordinates, then the four
    pixel reads and the interpolation, then the running minimum, each one pass over the
    configurations (the first and the last vectorise; the reads cannot)."""
    L, C = Tt.shape[0], Tt.shape[3]
    _, H, W = fields.shape
    flat = fields.reshape(-1)
    # world (x, z) -> (column, row) = (x - x0) / dx - 0.5, (z1 - z) / dz - 0.5, per link and configuration
    A = np.empty((L, 2, 4, C), np.float32)
    ox, oz = np.float32(-x0 / dx - 0.5), np.float32(z1 / dz - 0.5)
    sx, sz = np.float32(1.0 / dx), np.float32(-1.0 / dz)
    for m in range(L):
        for j in range(4):
            for c in range(C):
                A[m, 0, j, c] = Tt[m, 0, j, c] * sx
                A[m, 1, j, c] = Tt[m, 1, j, c] * sz
        for c in range(C):
            A[m, 0, 3, c] += ox
            A[m, 1, 3, c] += oz
    base = (rows * (H * W)).astype(np.int32)
    n_prims = len(seg_ptr) - 1
    out = np.zeros((n_prims, C), np.int32)
    best = np.empty(C, np.float32)
    value = np.empty(C, np.float32)
    at = np.empty(C, np.int32)
    fcol = np.empty(C, np.float32)
    frow = np.empty(C, np.float32)
    cmax, rmax = np.float32(W - 1), np.float32(H - 1)
    c_last, r_last, w = np.int32(W - 2), np.int32(H - 2), np.int32(W)
    zero = np.float32(0.0)
    for p in range(n_prims):
        best[:] = np.inf
        o = out[p]
        for k in range(seg_ptr[p], seg_ptr[p + 1]):
            m = links[k]
            p0, p1, p2 = np.float32(local[k, 0]), np.float32(local[k, 1]), np.float32(local[k, 2])
            a0, a1, a2, a3 = A[m, 0, 0], A[m, 0, 1], A[m, 0, 2], A[m, 0, 3]
            b0, b1, b2, b3 = A[m, 1, 0], A[m, 1, 1], A[m, 1, 2], A[m, 1, 3]
            for c in range(C):
                col = min(max(a0[c] * p0 + a1[c] * p1 + a2[c] * p2 + a3[c], zero), cmax)
                row = min(max(b0[c] * p0 + b1[c] * p1 + b2[c] * p2 + b3[c], zero), rmax)
                c0 = min(np.int32(col), c_last)  # (col >= 0: truncation is floor)
                r0 = min(np.int32(row), r_last)
                fcol[c] = col - np.float32(c0)
                frow[c] = row - np.float32(r0)
                at[c] = base[c] + r0 * w + c0
            for c in range(C):
                i = at[c]
                top = flat[i] + (flat[i + 1] - flat[i]) * fcol[c]
                bottom = flat[i + w] + (flat[i + w + 1] - flat[i + w]) * fcol[c]
                value[c] = top + (bottom - top) * frow[c]
            kk = np.int32(k)
            for c in range(C):
                lower = value[c] < best[c]
                best[c] = min(value[c], best[c])
                o[c] = kk if lower else o[c]
    return out


__all__ = ["outline_argmin", "self_distances", "self_distances_grad"]
