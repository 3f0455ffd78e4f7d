"""Compiled (numba) kernels of :mod:`training.features`, on a CPU: the self distances and the
field's search.

The signed distance of every self-collision pair of rectangles (8 corner distances and 4
separating-axis gaps per pair, of which only the active one is differentiated) is the costliest
group of the transition features in torch: dozens of small elementwise operations over
``(pairs, configurations)`` forward and as many backward. Here it is a few loop nests, forward
(:func:`self_distances`, which also keeps each section's box and rectangle and each pair's
case) and backward (:func:`self_distances_grad`, straight to the task-plane transforms), in
float64 whatever the inputs' dtype, with the same definitions as the torch functions in
:mod:`training.feature_geometry` (``_rectangles``, ``_pair_cases``, ``_pair_distance_grad``,
``_rectangles_grad``), which stay the path for other devices. The configurations go in chunks
of 64 through loops without branches (both cases computed, the active one kept), each reading
one flat scratch array and writing another at fixed rows, which LLVM vectorises: forward 0.8 ms
and backward 1.1 ms for 1,024 configurations and 28 pairs, against 2.0 and 1.6 ms for the same
arithmetic one configuration at a time. ``tests/training/test_features.py`` holds both paths to
the reference features; ``python benchmarks/features.py`` times them side by side.

The field's search (:func:`outline_argmin`, no autograd: which outline point of each primitive
is lowest) replaces the torch path's point products, ``grid_sample`` and segment minima: one
pass per point over the configurations, in float32 (1.4-1.7 ms instead of ~4.2 for the next
and mid-step joints of 512 transitions; a scalar loop per configuration, with or without
pruning blocks of points by the field's Lipschitz bound, was slower than torch). On a plateau
(equal field values, e.g. a field without obstacles) it takes the first point, as the torch
path would if ``grid_sample``'s bilinear weights summed to exactly 1: where values tie to float
precision the two paths can choose different points of equal value.

Arrays keep :mod:`training.features`' batch-last layout: task-plane transforms ``Tt``
``(L, 2, 4, C)``. Nothing is compiled with ``fastmath``.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

# ---------------------------------------------------------------------- self distances
# The configurations go in chunks of _CH; within a chunk every loop reads one flat scratch array
# and writes another, with rows at fixed offsets (row r of a chunk at r * _CH): LLVM can then
# tell the rows apart and vectorise the loops (rows of a larger array at run-time offsets would
# need more run-time alias checks than it allows).
_CH = 64


@njit(cache=True, error_model="numpy")
def _section_chunk(X, Y, n, t0, t1, t2, e, h0, h1, h2):  # pragma: no cover - compiled
    """One section over ``n`` configurations: from the task-plane rows of its link's transforms
    ``X`` (rows ``4 i + j``: row ``i`` (x, z), column ``j``) to ``Y`` rows 0-7 its box (centre
    x, z; the three projected local axes' x, z), 8-13 its rectangle (centre, unit axis u, half
    extents along u and v), 14 the local axis used for u, 15 its projected length. ``t`` the
    section's centre, ``e`` ``(3, 3)`` its local axes (rows) in the link's frame, ``h`` the
    box's half extents (m)."""
    for c in range(n):
        cx = X[0 * _CH + c] * t0 + X[1 * _CH + c] * t1 + X[2 * _CH + c] * t2 + X[3 * _CH + c]
        cz = X[4 * _CH + c] * t0 + X[5 * _CH + c] * t1 + X[6 * _CH + c] * t2 + X[7 * _CH + c]
        x0 = X[0 * _CH + c] * e[0, 0] + X[1 * _CH + c] * e[0, 1] + X[2 * _CH + c] * e[0, 2]
        z0 = X[4 * _CH + c] * e[0, 0] + X[5 * _CH + c] * e[0, 1] + X[6 * _CH + c] * e[0, 2]
        x1 = X[0 * _CH + c] * e[1, 0] + X[1 * _CH + c] * e[1, 1] + X[2 * _CH + c] * e[1, 2]
        z1 = X[4 * _CH + c] * e[1, 0] + X[5 * _CH + c] * e[1, 1] + X[6 * _CH + c] * e[1, 2]
        x2 = X[0 * _CH + c] * e[2, 0] + X[1 * _CH + c] * e[2, 1] + X[2 * _CH + c] * e[2, 2]
        z2 = X[4 * _CH + c] * e[2, 0] + X[5 * _CH + c] * e[2, 1] + X[6 * _CH + c] * e[2, 2]
        q0, q1, q2 = x0 * x0 + z0 * z0, x1 * x1 + z1 * z1, x2 * x2 + z2 * z2
        k = 1.0 if q1 > q0 else 0.0  # the longest projection, the first on ties
        longest = max(q1, q0)
        ux, uz = (x1, z1) if q1 > q0 else (x0, z0)
        k = 2.0 if q2 > longest else k
        ux, uz = (x2, z2) if q2 > longest else (ux, uz)
        longest = max(q2, longest)
        norm = math.sqrt(longest)
        u0, u1 = ux / norm, uz / norm
        Y[0 * _CH + c], Y[1 * _CH + c] = cx, cz
        Y[2 * _CH + c], Y[3 * _CH + c], Y[4 * _CH + c] = x0, z0, x1
        Y[5 * _CH + c], Y[6 * _CH + c], Y[7 * _CH + c] = z1, x2, z2
        Y[8 * _CH + c], Y[9 * _CH + c], Y[10 * _CH + c], Y[11 * _CH + c] = cx, cz, u0, u1
        Y[12 * _CH + c] = abs(x0 * u0 + z0 * u1) * h0 + abs(x1 * u0 + z1 * u1) * h1 + abs(x2 * u0 + z2 * u1) * h2
        Y[13 * _CH + c] = abs(z0 * u0 - x0 * u1) * h0 + abs(z1 * u0 - x1 * u1) * h1 + abs(z2 * u0 - x2 * u1) * h2
        Y[14 * _CH + c], Y[15 * _CH + c] = k, norm


@njit(cache=True, error_model="numpy")
def _rect(X, r, c):  # pragma: no cover - compiled
    """The rectangle at rows ``r ... r + 5`` of the chunk ``X`` at configuration ``c``: centre,
    unit axis u, half extents along u and v = u turned by +90 degrees (a 6-tuple)."""
    return (X[r * _CH + c], X[(r + 1) * _CH + c], X[(r + 2) * _CH + c], X[(r + 3) * _CH + c],
            X[(r + 4) * _CH + c], X[(r + 5) * _CH + c])


@njit(cache=True, error_model="numpy")
def _corner_excess(P, Q, s1, s2):  # pragma: no cover - compiled
    """Corner ``(s1, s2)`` of rectangle ``P`` (a :func:`_rect` tuple) relative to rectangle
    ``Q``'s centre ``(p0, p1)``, in ``Q``'s frame ``(lx, lz)``, its excess beyond ``Q`` along both
    axes ``(ex, ez)`` and that excess clamped at 0 (+1e-12, as the features were trained with)
    ``(ox, oz)``; also the corner's offsets ``a, b`` along P's axes."""
    a, b = s1 * P[4], s2 * P[5]
    p0 = P[0] - Q[0] + a * P[2] - b * P[3]
    p1 = P[1] - Q[1] + a * P[3] + b * P[2]
    lx = p0 * Q[2] + p1 * Q[3]
    lz = p1 * Q[2] - p0 * Q[3]
    ex, ez = abs(lx) - Q[4], abs(lz) - Q[5]
    return a, b, p0, p1, lx, lz, ex, ez, max(ex, 0.0) + 1e-12, max(ez, 0.0) + 1e-12


@njit(cache=True, error_model="numpy")
def _nearer(best, k, P, Q, s1, s2, corner):  # pragma: no cover - compiled
    """The running nearest corner ``(best, k)`` (squared excess, case) updated with corner
    ``(s1, s2)`` of ``P`` against ``Q``, case ``corner`` (the first stays on ties)."""
    ox, oz = _corner_excess(P, Q, s1, s2)[8:]
    d = ox * ox + oz * oz
    return min(d, best), (corner if d < best else k)


@njit(cache=True, error_model="numpy")
def _pair_chunk(X, value, case, n):  # pragma: no cover - compiled
    """Signed distance ``value`` and case ``case`` (see :func:`self_distances`) over ``n``
    configurations of rectangles A (rows 0-5 of ``X``) and B (rows 6-11)."""
    for c in range(n):
        co = X[2 * _CH + c] * X[8 * _CH + c] + X[3 * _CH + c] * X[9 * _CH + c]
        si = X[2 * _CH + c] * X[9 * _CH + c] - X[3 * _CH + c] * X[8 * _CH + c]
        d0, d1 = X[6 * _CH + c] - X[0 * _CH + c], X[7 * _CH + c] - X[1 * _CH + c]
        pa = d0 * X[2 * _CH + c] + d1 * X[3 * _CH + c]
        qa = d1 * X[2 * _CH + c] - d0 * X[3 * _CH + c]
        pb = pa * co + qa * si
        qb = qa * co - pa * si
        ac, as_ = abs(co), abs(si)
        hau, hav, hbu, hbv = X[4 * _CH + c], X[5 * _CH + c], X[10 * _CH + c], X[11 * _CH + c]
        gap, axis = abs(pa) - hau - hbu * ac - hbv * as_, 0
        g = abs(qa) - hav - hbu * as_ - hbv * ac
        axis = 1 if g > gap else axis
        gap = max(g, gap)
        g = abs(pb) - hbu - hau * ac - hav * as_
        axis = 2 if g > gap else axis
        gap = max(g, gap)
        g = abs(qb) - hbv - hau * as_ - hav * ac
        axis = 3 if g > gap else axis
        gap = max(g, gap)
        A, B = _rect(X, 0, c), _rect(X, 6, c)
        best, k = np.inf, 4  # the nearest corner, the first on ties: A's against B, then B's against A
        best, k = _nearer(best, k, A, B, 1.0, 1.0, 4)
        best, k = _nearer(best, k, A, B, 1.0, -1.0, 5)
        best, k = _nearer(best, k, A, B, -1.0, 1.0, 6)
        best, k = _nearer(best, k, A, B, -1.0, -1.0, 7)
        best, k = _nearer(best, k, B, A, 1.0, 1.0, 8)
        best, k = _nearer(best, k, B, A, 1.0, -1.0, 9)
        best, k = _nearer(best, k, B, A, -1.0, 1.0, 10)
        best, k = _nearer(best, k, B, A, -1.0, -1.0, 11)
        apart = gap >= 0.0
        value[c] = math.sqrt(best) if apart else gap
        case[c] = k if apart else axis


@njit(cache=True, error_model="numpy")
def self_distances(Tt, sec_links, sec_t, sec_axes, half, pair_a, pair_b):  # pragma: no cover - compiled
    """Signed distances ``(M, C)`` (m) of the section pairs ``pair_a[m]``, ``pair_b[m]`` at the
    task-plane transforms ``Tt`` ``(L, 2, 4, C)``: section ``s`` on link ``sec_links[s]``, its
    centre ``sec_t[s]`` and local axes ``sec_axes[s]`` (rows) in the link's frame, its box's half
    extents ``half[s]`` ``(3,)``. The nearest corner's distance to the other rectangle where they
    are apart, the separating-axis gap (minus the penetration depth) where they overlap.

    Also returns what :func:`self_distances_grad` needs: per section ``(S, 16, C)`` its box (the
    centre and the task-plane projections of the 3 local axes, x and z each), its rectangle
    (centre, unit axis u: the projected local axis longest in the plane, the first on ties,
    half extents along u and v = u turned by +90 degrees), the local axis used for u and its
    projected length; and each pair's case ``(M, C)``: 0-3 the overlapping pair's separating
    axis (A's u, A's v, B's u, B's v: the largest gap, the first on ties), 4-7 A's and 8-11 B's
    corner (signs ``(+, +), (+, -), (-, +), (-, -)`` along u and v) nearest the other
    rectangle when they are apart."""
    C, S, M = Tt.shape[3], len(sec_links), len(pair_a)
    sections = np.empty((S, 16, C))
    dist = np.empty((M, C))
    cases = np.empty((M, C), np.int64)
    X = np.empty(16 * _CH)
    Y = np.empty(16 * _CH)
    value = np.empty(_CH)
    case = np.empty(_CH, np.int64)
    for c0 in range(0, C, _CH):
        n = min(_CH, C - c0)
        for s in range(S):
            link = sec_links[s]
            for r in range(8):
                row = Tt[link, r // 4, r % 4]
                for c in range(n):
                    X[r * _CH + c] = row[c0 + c]
            _section_chunk(X, Y, n, sec_t[s, 0], sec_t[s, 1], sec_t[s, 2], sec_axes[s], half[s, 0], half[s, 1], half[s, 2])
            for r in range(16):
                out = sections[s, r]
                for c in range(n):
                    out[c0 + c] = Y[r * _CH + c]
        for m in range(M):
            for i, s in ((0, pair_a[m]), (6, pair_b[m])):
                for r in range(6):
                    row = sections[s, 8 + r]
                    for c in range(n):
                        X[(i + r) * _CH + c] = row[c0 + c]
            _pair_chunk(X, value, case, n)
            for c in range(n):
                dist[m, c0 + c] = value[c]
                cases[m, c0 + c] = case[c]
    return dist, sections, cases


@njit(cache=True, error_model="numpy")
def _pair_grad_chunk(X, Y, n):  # pragma: no cover - compiled
    """The derivative of one pair's signed distance w.r.t. its rectangles, over ``n``
    configurations: ``X`` rows 0-5 rectangle A, 6-11 B, 12 the case, 13 the upstream gradient;
    ``Y`` rows 0-5 w.r.t. A's rows, 6-11 B's. The derivative of the active case (the chosen
    corner or separating axis: the gradient of a minimum is the gradient at its argmin); both
    cases are computed and the active one kept, so that the loop has no branches (and every
    read is at a fixed row: no row chosen at run time)."""
    for c in range(n):
        k, g = X[12 * _CH + c], X[13 * _CH + c]
        A, B = _rect(X, 0, c), _rect(X, 6, c)
        # apart: corner (s1, s2) of P (A for cases 4-7) against Q
        pa_ = k < 8.0
        P, Q = (A, B) if pa_ else (B, A)
        corner = k - 4.0 if pa_ else k - 8.0  # 0-3 (meaningless when overlapping)
        s1 = 1.0 if corner < 2.0 else -1.0
        s2 = 1.0 if corner == 0.0 or corner == 2.0 else -1.0
        a, b, p0, p1, lx, lz, ex, ez, ox, oz = _corner_excess(P, Q, s1, s2)
        P2, P3, Q2, Q3 = P[2], P[3], Q[2], Q[3]
        scale = g / math.sqrt(ox * ox + oz * oz)
        gox = ox * scale if ex >= 0.0 else 0.0
        goz = oz * scale if ez >= 0.0 else 0.0
        glx = gox if lx > 0.0 else (-gox if lx < 0.0 else 0.0)
        glz = goz if lz > 0.0 else (-goz if lz < 0.0 else 0.0)
        gp0 = glx * Q2 - glz * Q3
        gp1 = glx * Q3 + glz * Q2
        cp0, cp1, cp2, cp3 = gp0, gp1, a * gp0 + b * gp1, a * gp1 - b * gp0
        cp4, cp5 = s1 * (gp0 * P2 + gp1 * P3), s2 * (gp1 * P2 - gp0 * P3)
        cq0, cq1, cq2, cq3 = -gp0, -gp1, glx * p0 + glz * p1, glx * p1 - glz * p0
        cq4, cq5 = -gox, -goz
        # overlapping: the gap along axis e (u or v) of P (A for cases 0-1) against Q
        pa2 = k < 2.0
        P, Q = (A, B) if pa2 else (B, A)
        P0, P1, P2, P3 = P[0], P[1], P[2], P[3]
        Q0, Q1, Q2, Q3, Q4, Q5 = Q
        first = k == 0.0 or k == 2.0
        e0, e1 = (P2, P3) if first else (-P3, P2)
        w0, w1 = Q0 - P0, Q1 - P1
        wd = w0 * e0 + w1 * e1
        st = g if wd > 0.0 else (-g if wd < 0.0 else 0.0)
        a1 = Q2 * e0 + Q3 * e1
        a2 = Q2 * e1 - Q3 * e0
        k1 = Q4 * g if a1 > 0.0 else (-Q4 * g if a1 < 0.0 else 0.0)
        k2 = Q5 * g if a2 > 0.0 else (-Q5 * g if a2 < 0.0 else 0.0)
        ge0 = st * w0 - k1 * Q2 + k2 * Q3  # d/de
        ge1 = st * w1 - k1 * Q3 - k2 * Q2
        dp0, dp1 = -st * e0, -st * e1
        dp2, dp3 = (ge0, ge1) if first else (ge1, -ge0)
        dp4, dp5 = (-g, 0.0) if first else (0.0, -g)
        dq0, dq1, dq2, dq3 = st * e0, st * e1, -(k1 * e0 + k2 * e1), k2 * e0 - k1 * e1
        dq4, dq5 = -abs(a1) * g, -abs(a2) * g
        # the active case, to A and B
        apart = k >= 4.0
        to_a = pa_ if apart else pa2
        vp, vq = (cp0, cq0) if apart else (dp0, dq0)
        Y[0 * _CH + c], Y[6 * _CH + c] = (vp, vq) if to_a else (vq, vp)
        vp, vq = (cp1, cq1) if apart else (dp1, dq1)
        Y[1 * _CH + c], Y[7 * _CH + c] = (vp, vq) if to_a else (vq, vp)
        vp, vq = (cp2, cq2) if apart else (dp2, dq2)
        Y[2 * _CH + c], Y[8 * _CH + c] = (vp, vq) if to_a else (vq, vp)
        vp, vq = (cp3, cq3) if apart else (dp3, dq3)
        Y[3 * _CH + c], Y[9 * _CH + c] = (vp, vq) if to_a else (vq, vp)
        vp, vq = (cp4, cq4) if apart else (dp4, dq4)
        Y[4 * _CH + c], Y[10 * _CH + c] = (vp, vq) if to_a else (vq, vp)
        vp, vq = (cp5, cq5) if apart else (dp5, dq5)
        Y[5 * _CH + c], Y[11 * _CH + c] = (vp, vq) if to_a else (vq, vp)


@njit(cache=True, error_model="numpy")
def _section_grad_chunk(X, Y, n, t0, t1, t2, e, h0, h1, h2):  # pragma: no cover - compiled
    """One section's derivative, from its rectangle's to its link's transform rows, over ``n``
    configurations: ``X`` rows 0-15 the section's state (:func:`_section_chunk`), 16-21 the
    derivative w.r.t. its rectangle's rows; ``Y`` rows ``4 i + j`` w.r.t. the transform's row
    ``i``, column ``j``."""
    for c in range(n):
        u0, u1 = X[10 * _CH + c], X[11 * _CH + c]
        gx, gz, gu0, gu1 = X[16 * _CH + c], X[17 * _CH + c], X[18 * _CH + c], X[19 * _CH + c]
        g4, g5 = X[20 * _CH + c], X[21 * _CH + c]
        ax0, az0, ax1, az1 = X[2 * _CH + c], X[3 * _CH + c], X[4 * _CH + c], X[5 * _CH + c]
        ax2, az2 = X[6 * _CH + c], X[7 * _CH + c]
        k, norm = X[14 * _CH + c], X[15 * _CH + c]
        d0, d1, d2 = ax0 * u0 + az0 * u1, ax1 * u0 + az1 * u1, ax2 * u0 + az2 * u1
        f0, f1, f2 = az0 * u0 - ax0 * u1, az1 * u0 - ax1 * u1, az2 * u0 - ax2 * u1
        su0 = (h0 * g4 if d0 > 0.0 else (-h0 * g4 if d0 < 0.0 else 0.0))
        su1 = (h1 * g4 if d1 > 0.0 else (-h1 * g4 if d1 < 0.0 else 0.0))
        su2 = (h2 * g4 if d2 > 0.0 else (-h2 * g4 if d2 < 0.0 else 0.0))
        sv0 = (h0 * g5 if f0 > 0.0 else (-h0 * g5 if f0 < 0.0 else 0.0))
        sv1 = (h1 * g5 if f1 > 0.0 else (-h1 * g5 if f1 < 0.0 else 0.0))
        sv2 = (h2 * g5 if f2 > 0.0 else (-h2 * g5 if f2 < 0.0 else 0.0))
        gu0 += su0 * ax0 + sv0 * az0 + su1 * ax1 + sv1 * az1 + su2 * ax2 + sv2 * az2
        gu1 += su0 * az0 - sv0 * ax0 + su1 * az1 - sv1 * ax1 + su2 * az2 - sv2 * ax2
        radial = gu0 * u0 + gu1 * u1
        nx, nz = (gu0 - radial * u0) / norm, (gu1 - radial * u1) / norm
        b0x = su0 * u0 - sv0 * u1 + (nx if k == 0.0 else 0.0)
        b0z = su0 * u1 + sv0 * u0 + (nz if k == 0.0 else 0.0)
        b1x = su1 * u0 - sv1 * u1 + (nx if k == 1.0 else 0.0)
        b1z = su1 * u1 + sv1 * u0 + (nz if k == 1.0 else 0.0)
        b2x = su2 * u0 - sv2 * u1 + (nx if k == 2.0 else 0.0)
        b2z = su2 * u1 + sv2 * u0 + (nz if k == 2.0 else 0.0)
        Y[0 * _CH + c] = gx * t0 + b0x * e[0, 0] + b1x * e[1, 0] + b2x * e[2, 0]
        Y[1 * _CH + c] = gx * t1 + b0x * e[0, 1] + b1x * e[1, 1] + b2x * e[2, 1]
        Y[2 * _CH + c] = gx * t2 + b0x * e[0, 2] + b1x * e[1, 2] + b2x * e[2, 2]
        Y[3 * _CH + c] = gx
        Y[4 * _CH + c] = gz * t0 + b0z * e[0, 0] + b1z * e[1, 0] + b2z * e[2, 0]
        Y[5 * _CH + c] = gz * t1 + b0z * e[0, 1] + b1z * e[1, 1] + b2z * e[2, 1]
        Y[6 * _CH + c] = gz * t2 + b0z * e[0, 2] + b1z * e[1, 2] + b2z * e[2, 2]
        Y[7 * _CH + c] = gz


@njit(cache=True, error_model="numpy")
def self_distances_grad(grad, L, sec_links, sec_t, sec_axes, half, pair_a, pair_b,
                        sections, cases):  # pragma: no cover - compiled
    """Gradient ``(L, 2, 4, C)`` w.r.t. the transforms of :func:`self_distances` for the
    upstream gradient ``grad`` ``(M, C)`` (``L`` links; the rest: :func:`self_distances`' inputs
    and state), through the rectangles and the boxes."""
    S, C, M = len(sec_links), grad.shape[1], len(pair_a)
    out = np.zeros((L, 2, 4, C))
    G = np.empty((S, 6, _CH))  # one chunk's derivative w.r.t. the rectangles
    X = np.empty(22 * _CH)
    Y = np.empty(12 * _CH)
    for c0 in range(0, C, _CH):
        n = min(_CH, C - c0)
        G[:] = 0.0
        for m in range(M):
            for i, s in ((0, pair_a[m]), (6, pair_b[m])):
                for r in range(6):
                    row = sections[s, 8 + r]
                    for c in range(n):
                        X[(i + r) * _CH + c] = row[c0 + c]
            for c in range(n):
                X[12 * _CH + c] = cases[m, c0 + c]
                X[13 * _CH + c] = grad[m, c0 + c]
            _pair_grad_chunk(X, Y, n)
            for i, s in ((0, pair_a[m]), (6, pair_b[m])):
                for r in range(6):
                    acc = G[s, r]
                    for c in range(n):
                        acc[c] += Y[(i + r) * _CH + c]
        for s in range(S):
            for r in range(16):
                row = sections[s, r]
                for c in range(n):
                    X[r * _CH + c] = row[c0 + c]
            for r in range(6):
                for c in range(n):
                    X[(16 + r) * _CH + c] = G[s, r, c]
            _section_grad_chunk(X, Y, n, sec_t[s, 0], sec_t[s, 1], sec_t[s, 2], sec_axes[s], half[s, 0], half[s, 1], half[s, 2])
            link = sec_links[s]
            for r in range(8):
                acc = out[link, r // 4, r % 4]
                for c in range(n):
                    acc[c0 + c] += Y[r * _CH + c]
    return out


# ---------------------------------------------------------------------- field search


_CHF = 128  # configurations per chunk of the field search


@njit(cache=True, error_model="numpy")
def outline_argmin(Tt, fields, rows, local, links, seg_ptr, x0, z1, dx, dz):  # pragma: no cover - compiled
    """For each configuration and primitive, the outline point where the field is lowest (the
    first such point on ties): indices ``(n_prims, C)`` (int32) into the points ``local``
    ``(P, 3)`` (m, in the frames of links ``links`` ``(P,)``), primitive ``p`` owning points
    ``seg_ptr[p] ... seg_ptr[p + 1] - 1``, at task-plane transforms ``Tt`` ``(L, 2, 4, C)``, in
    the fields ``fields[rows[c]]`` ``(K, H, W)`` (the images span x from ``x0`` and z down from
    ``z1``, pixels ``dx`` wide and ``dz`` high, m): the bilinear lookup of
    :func:`hybridmp.image_features.sample_field` (the border read beyond the image) at every point.

    In float32, with the configurations as the inner loop, in chunks of 128 (their link
    transforms and running minima stay in the L1 cache): the pixel coordinates, then the four
    pixel reads and the interpolation, then the running minimum, each one pass over the chunk
    (the first and the last vectorise; the reads cannot). Non-finite transforms read the
    field's first pixel and get each primitive's first point, never a read outside the field;
    ``rows`` must index ``fields`` (the caller checks)."""
    L, C = Tt.shape[0], Tt.shape[3]
    _, H, W = fields.shape
    flat = fields.reshape(-1)
    # world (x, z) -> (column, row) = (x - x0) / dx - 0.5, (z1 - z) / dz - 0.5, per link and configuration
    A = np.empty((L, 2, 4, _CHF), np.float32)
    ox, oz = np.float32(-x0 / dx - 0.5), np.float32(z1 / dz - 0.5)
    sx, sz = np.float32(1.0 / dx), np.float32(-1.0 / dz)
    n_prims = len(seg_ptr) - 1
    out = np.zeros((n_prims, C), np.int32)
    base = np.empty(_CHF, np.int32)
    best = np.empty(_CHF, np.float32)
    value = np.empty(_CHF, np.float32)
    at = np.empty(_CHF, np.int32)
    fcol = np.empty(_CHF, np.float32)
    frow = np.empty(_CHF, np.float32)
    idx = np.empty(_CHF, np.int32)
    cmax, rmax = np.float32(W - 1), np.float32(H - 1)
    c_last, r_last, w = np.int32(W - 2), np.int32(H - 2), np.int32(W)
    zero = np.float32(0.0)
    for s0 in range(0, C, _CHF):
        n = min(_CHF, C - s0)
        for m in range(L):
            for j in range(4):
                for c in range(n):
                    A[m, 0, j, c] = Tt[m, 0, j, s0 + c] * sx
                    A[m, 1, j, c] = Tt[m, 1, j, s0 + c] * sz
            for c in range(n):
                A[m, 0, 3, c] += ox
                A[m, 1, 3, c] += oz
        for c in range(n):
            base[c] = rows[s0 + c] * (H * W)
        for p in range(n_prims):
            best[:] = np.inf
            idx[:] = np.int32(seg_ptr[p])  # (a configuration whose values are all NaN gets the first point)
            for k in range(seg_ptr[p], seg_ptr[p + 1]):
                m = links[k]
                p0, p1, p2 = np.float32(local[k, 0]), np.float32(local[k, 1]), np.float32(local[k, 2])
                a0, a1, a2, a3 = A[m, 0, 0], A[m, 0, 1], A[m, 0, 2], A[m, 0, 3]
                b0, b1, b2, b3 = A[m, 1, 0], A[m, 1, 1], A[m, 1, 2], A[m, 1, 3]
                for c in range(n):
                    col = a0[c] * p0 + a1[c] * p1 + a2[c] * p2 + a3[c]
                    row = b0[c] * p0 + b1[c] * p1 + b2[c] * p2 + b3[c]
                    col = min(col if col > zero else zero, cmax)  # noqa: FURB136 (NaN -> 0: no read outside the field)
                    row = min(row if row > zero else zero, rmax)  # noqa: FURB136
                    c0 = min(np.int32(col), c_last)  # (col >= 0: truncation is floor)
                    r0 = min(np.int32(row), r_last)
                    fcol[c] = col - np.float32(c0)
                    frow[c] = row - np.float32(r0)
                    at[c] = base[c] + r0 * w + c0
                for c in range(n):
                    i = at[c]
                    top = flat[i] + (flat[i + 1] - flat[i]) * fcol[c]
                    bottom = flat[i + w] + (flat[i + w + 1] - flat[i + w]) * fcol[c]
                    value[c] = top + (bottom - top) * frow[c]
                kk = np.int32(k)
                for c in range(n):
                    lower = value[c] < best[c]
                    best[c] = min(value[c], best[c])
                    idx[c] = kk if lower else idx[c]
            for c in range(n):
                out[p, s0 + c] = idx[c]
    return out


__all__ = ["outline_argmin", "self_distances", "self_distances_grad"]
