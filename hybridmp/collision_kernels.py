"""The compiled collision core: forward kinematics, state checks and certified motion checks
in numba, for a robot's convex primitives against box obstacles.

Everything here is a plain function on flat arrays (built by :mod:`hybridmp.collision_tables`);
the pairwise distance bounds (support functions, GJK, box overlap) are in
:mod:`hybridmp.convex_distance`. One call costs a few microseconds: no Python objects and no numpy temporaries per check.

Soundness rests on two facts, neither of which depends on the search that finds a direction:

* **Separation along any unit axis is a lower bound on the distance.** For convex ``A`` and
  ``B`` and a unit ``n``, ``dist(A, B) >= min_{a, b} n . (a - b)``, computed exactly from the
  shapes' support functions (boxes, true cylinders, spheres and vertex hulls). GJK only chooses
  good axes; the bound it returns is that separation, valid whatever GJK did.
* **A point of the Minkowski difference is an upper bound.** GJK's closest point is a convex
  combination of support points of ``A - B``, so its norm bounds the distance from above; 0 when
  the origin lies in a (non-degenerate) simplex of such points.

State checks use the separating-axis test (15 axes, exact) for box pairs and GJK's bounds for
the other convex pairs; a pair whose bounds cannot decide within the iteration cap is reported
as undecided (code 2) and the caller settles it with FCL. A pair GJK finds within ``tol`` of
contact is reported as colliding (a conservative difference of at most ``tol`` metres).

The motion check is the conservative advancement of :mod:`hybridmp.motion_check` with GJK's lower
bound as the distance: a probe at ``s`` frees ``[s - r, s + r]``, ``r = min_k (d_k - tol)/M_k``,
a probe with a moving pair closer than ``2 tol`` rejects the segment.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from .convex_distance import BOX, boxes_overlap, gjk_bounds, point_box_distance, point_obb_distance

# State-check codes.
FREE, COLLIDES, UNDECIDED, OUT_OF_LIMITS, NOT_FINITE = 0, 1, 2, 3, 4

# Integer table header: sizes, then offsets into the integer table (I_*) and into the float
# table (F_*). Written by hybridmp.collision_tables.pack_robot.
H_DOF, H_JOINTS, H_LINKS, H_PRIMS, H_SELF, H_VERTS = 0, 1, 2, 3, 4, 5
I_JKIND, I_JIDX, I_JPARENT, I_JCHILD, I_PKIND, I_PLINK, I_SPA, I_SPB, I_PVOFF, I_PVCNT = range(6, 16)
F_A, F_B, F_C, F_D, F_JMULT, F_JOFF, F_PLOCAL, F_PDIMS, F_PRADIUS, F_PHALF, F_PRATE, F_SPRATE, \
    F_LOWER, F_UPPER, F_VERTS = range(16, 31)
HEADER = 32

# Obstacle rows: centre (3), rotation (9, row-major), half extents (3).
OB_WIDTH = 15


# ---------------------------------------------------------------------------- kinematics
@njit(cache=True)
def _mat4_mul(X, Y, out):
    for i in range(4):
        for j in range(4):
            out[i, j] = X[i, 0] * Y[0, j] + X[i, 1] * Y[1, j] + X[i, 2] * Y[2, j] + X[i, 3] * Y[3, j]


@njit(cache=True)
def primitive_poses_into(q, ft, it, T, M, R_out, t_out):
    """World rotations ``R_out (P, 3, 3)`` and centres ``t_out (P, 3)`` of the primitives at
    configuration ``q (dof,)``; ``T (L, 4, 4)`` and ``M (4, 4)`` are scratch."""
    J, P = it[H_JOINTS], it[H_PRIMS]
    A = ft[it[F_A]:it[F_A] + 16 * J].reshape((J, 4, 4))
    B = ft[it[F_B]:it[F_B] + 16 * J].reshape((J, 4, 4))
    C = ft[it[F_C]:it[F_C] + 16 * J].reshape((J, 4, 4))
    D = ft[it[F_D]:it[F_D] + 16 * J].reshape((J, 4, 4))
    loc = ft[it[F_PLOCAL]:it[F_PLOCAL] + 16 * P].reshape((P, 4, 4))
    for i in range(4):
        for j in range(4):
            T[0, i, j] = 1.0 if i == j else 0.0
    for j in range(J):
        kind = it[it[I_JKIND] + j]
        idx = it[it[I_JIDX] + j]
        val = ft[it[F_JOFF] + j]
        if idx >= 0:
            val += ft[it[F_JMULT] + j] * q[idx]
        if kind == 1:  # revolute: A + sin B + (1 - cos) C
            s, c1 = np.sin(val), 1.0 - np.cos(val)
            for a in range(4):
                for b in range(4):
                    M[a, b] = A[j, a, b] + s * B[j, a, b] + c1 * C[j, a, b]
        elif kind == 2:  # prismatic: A + travel D
            for a in range(4):
                for b in range(4):
                    M[a, b] = A[j, a, b] + val * D[j, a, b]
        else:
            for a in range(4):
                for b in range(4):
                    M[a, b] = A[j, a, b]
        _mat4_mul(T[it[it[I_JPARENT] + j]], M, T[it[it[I_JCHILD] + j]])
    for p in range(P):
        Tl = T[it[it[I_PLINK] + p]]
        for a in range(3):
            for b in range(3):
                R_out[p, a, b] = Tl[a, 0] * loc[p, 0, b] + Tl[a, 1] * loc[p, 1, b] + Tl[a, 2] * loc[p, 2, b]
            t_out[p, a] = Tl[a, 0] * loc[p, 0, 3] + Tl[a, 1] * loc[p, 1, 3] + Tl[a, 2] * loc[p, 2, 3] + Tl[a, 3]


@njit(cache=True)
def primitive_poses_batch(Q, ft, it):
    """Primitive poses ``(N, P, 3, 3)``, ``(N, P, 3)`` for configurations ``Q (N, dof)``."""
    n, P, L = Q.shape[0], it[H_PRIMS], it[H_LINKS]
    R = np.empty((n, P, 3, 3))
    t = np.empty((n, P, 3))
    T = np.empty((L, 4, 4))
    M = np.empty((4, 4))
    for i in range(n):
        primitive_poses_into(Q[i], ft, it, T, M, R[i], t[i])
    return R, t


# ---------------------------------------------------------------------------- tables
@njit(cache=True)
def _obstacle_pose(ob, o, R, t, h):
    for a in range(3):
        t[a] = ob[o, a]
        h[a] = ob[o, 12 + a]
        for b in range(3):
            R[a, b] = ob[o, 3 + 3 * a + b]


@njit(cache=True)
def _within_limits(q, ft, it):
    dof = it[H_DOF]
    for j in range(dof):
        x = q[j]
        if not (x >= ft[it[F_LOWER] + j] and x <= ft[it[F_UPPER] + j]):
            return False
    return True


@njit(cache=True)
def all_finite(q):
    """True if every entry of ``q (n,)`` is finite."""
    return _all_finite(q)


@njit(cache=True)
def _all_finite(q):
    for j in range(q.shape[0]):
        if not np.isfinite(q[j]):
            return False
    return True


# ---------------------------------------------------------------------------- state check
@njit(cache=True)
def _state_code(q, ft, it, ob, n_ob, tol, check_limits, T, M, R, t, Ro, to, ho, counts):
    if not _all_finite(q):
        return NOT_FINITE
    if check_limits and not _within_limits(q, ft, it):
        return OUT_OF_LIMITS
    P, S = it[H_PRIMS], it[H_SELF]
    primitive_poses_into(q, ft, it, T, M, R, t)
    dims = ft[it[F_PDIMS]:it[F_PDIMS] + 3 * P].reshape((P, 3))
    radius = ft[it[F_PRADIUS]:it[F_PRADIUS] + P]
    verts = ft[it[F_VERTS]:it[F_VERTS] + 3 * it[H_VERTS]].reshape((it[H_VERTS], 3))
    undecided = False
    for p in range(P):
        kind = it[it[I_PKIND] + p]
        for o in range(n_ob):
            if point_box_distance(t[p, 0], t[p, 1], t[p, 2], ob, o) - radius[p] > 0.0:
                continue
            counts[3] += 1
            _obstacle_pose(ob, o, Ro, to, ho)
            if kind == BOX:
                if boxes_overlap(R[p], t[p], dims[p], Ro, to, ho):
                    return COLLIDES
            else:
                vo = it[it[I_PVOFF] + p]
                vp = verts[vo:vo + it[it[I_PVCNT] + p]]
                lb, ub = gjk_bounds(kind, dims[p], R[p], t[p], vp, BOX, ho, Ro, to, vp, 1e-300, tol)
                if ub <= tol:
                    return COLLIDES
                if not lb > 0.0:
                    undecided = True
    for s in range(S):
        a, b = it[it[I_SPA] + s], it[it[I_SPB] + s]
        dx, dy, dz = t[a, 0] - t[b, 0], t[a, 1] - t[b, 1], t[a, 2] - t[b, 2]
        if np.sqrt(dx * dx + dy * dy + dz * dz) - radius[a] - radius[b] > 0.0:
            continue
        counts[3] += 1
        ka, kb = it[it[I_PKIND] + a], it[it[I_PKIND] + b]
        if ka == BOX and kb == BOX:
            if boxes_overlap(R[a], t[a], dims[a], R[b], t[b], dims[b]):
                return COLLIDES
        else:
            oa, ob_ = it[it[I_PVOFF] + a], it[it[I_PVOFF] + b]
            va = verts[oa:oa + it[it[I_PVCNT] + a]]
            vb = verts[ob_:ob_ + it[it[I_PVCNT] + b]]
            lb, ub = gjk_bounds(ka, dims[a], R[a], t[a], va, kb, dims[b], R[b], t[b], vb, 1e-300, tol)
            if ub <= tol:
                return COLLIDES
            if not lb > 0.0:
                undecided = True
    return UNDECIDED if undecided else FREE


@njit(cache=True)
def state_code(q, ft, it, ob, n_ob, tol, check_limits, counts):
    """One configuration ``q (dof,)`` against obstacle rows ``ob[:n_ob]``: FREE, COLLIDES,
    UNDECIDED (settle with FCL), OUT_OF_LIMITS or NOT_FINITE. ``counts`` (int64 (4,)):
    state checks, motion checks, motion probes, narrow-phase pairs, incremented in place."""
    P, L = it[H_PRIMS], it[H_LINKS]
    counts[0] += 1
    return _state_code(q, ft, it, ob, n_ob, tol, check_limits, np.empty((L, 4, 4)), np.empty((4, 4)),
                       np.empty((P, 3, 3)), np.empty((P, 3)), np.empty((3, 3)), np.empty(3), np.empty(3), counts)


@njit(cache=True)
def state_codes(Q, ft, it, obs, n_obs, groups, tol, check_limits, counts):
    """:func:`state_code` for each row of ``Q (N, dof)``; row ``i`` uses obstacle set
    ``obs[groups[i], :n_obs[groups[i]]]`` of ``obs (W, O, 15)``. Returns int8 codes ``(N,)``."""
    n, P, L = Q.shape[0], it[H_PRIMS], it[H_LINKS]
    out = np.empty(n, np.int8)
    T, M = np.empty((L, 4, 4)), np.empty((4, 4))
    R, t = np.empty((P, 3, 3)), np.empty((P, 3))
    Ro, to, ho = np.empty((3, 3)), np.empty(3), np.empty(3)
    counts[0] += n
    for i in range(n):
        g = groups[i]
        out[i] = _state_code(Q[i], ft, it, obs[g], n_obs[g], tol, check_limits, T, M, R, t, Ro, to, ho, counts)
    return out


# ---------------------------------------------------------------------------- motion check
@njit(cache=True)
def _pair_lower_bound(k, n_ob, ft, it, ob, R, t, dims, verts, Ro, to, ho, stop_lb):
    """A proven lower bound on the distance of pair ``k`` (robot-obstacle pairs first,
    primitive-major, then self pairs) at the poses ``R``, ``t``."""
    P = it[H_PRIMS]
    if k < P * n_ob:
        p, o = k // n_ob, k % n_ob
        _obstacle_pose(ob, o, Ro, to, ho)
        vo = it[it[I_PVOFF] + p]
        vp = verts[vo:vo + it[it[I_PVCNT] + p]]
        return gjk_bounds(it[it[I_PKIND] + p], dims[p], R[p], t[p], vp, BOX, ho, Ro, to, vp, stop_lb, -1.0)[0]
    s = k - P * n_ob
    a, b = it[it[I_SPA] + s], it[it[I_SPB] + s]
    oa, ob_ = it[it[I_PVOFF] + a], it[it[I_PVOFF] + b]
    va = verts[oa:oa + it[it[I_PVCNT] + a]]
    vb = verts[ob_:ob_ + it[it[I_PVCNT] + b]]
    return gjk_bounds(it[it[I_PKIND] + a], dims[a], R[a], t[a], va, it[it[I_PKIND] + b], dims[b], R[b], t[b],
                      vb, stop_lb, -1.0)[0]


@njit(cache=True)
def _certify(q0, q1, ft, it, ob, n_ob, tol, max_probes, counts, T, M, R, t, Ro, to, ho, q, rate, lbs,
             ratio, used):
    if not (_all_finite(q0) and _all_finite(q1) and _within_limits(q0, ft, it) and _within_limits(q1, ft, it)):
        return False
    dof, P, S = it[H_DOF], it[H_PRIMS], it[H_SELF]
    K = P * n_ob + S
    dims = ft[it[F_PDIMS]:it[F_PDIMS] + 3 * P].reshape((P, 3))
    radius = ft[it[F_PRADIUS]:it[F_PRADIUS] + P]
    half = ft[it[F_PHALF]:it[F_PHALF] + 3 * P].reshape((P, 3))
    prate = ft[it[F_PRATE]:it[F_PRATE] + P * dof].reshape((P, dof))
    sprate = ft[it[F_SPRATE]:it[F_SPRATE] + S * dof].reshape((S, dof))
    verts = ft[it[F_VERTS]:it[F_VERTS] + 3 * it[H_VERTS]].reshape((it[H_VERTS], 3))
    # Metres of motion per unit of segment parameter, per pair.
    top = 0.0
    for p in range(P):
        r = 0.0
        for j in range(dof):
            r += abs(q1[j] - q0[j]) * prate[p, j]
        for o in range(n_ob):
            rate[p * n_ob + o] = r
        if n_ob > 0 and r > top:
            top = r
    for s in range(S):
        r = 0.0
        for j in range(dof):
            r += abs(q1[j] - q0[j]) * sprate[s, j]
        rate[P * n_ob + s] = r
        if r > top:
            top = r
    pieces = int(np.ceil(top / 0.05))
    pieces = min(max(pieces, 1), 32)
    cap = 64
    qlo = np.empty(cap)
    qhi = np.empty(cap)
    head, tail = 0, 0
    for i in range(pieces):
        qlo[tail] = i / pieces
        qhi[tail] = 1.0 if i == pieces - 1 else (i + 1) / pieces
        tail += 1
    static_checked = False
    probes = 0
    while head < tail:
        if probes >= max_probes:
            counts[2] += probes
            return False
        lo, hi = qlo[head % cap], qhi[head % cap]
        head += 1
        mid = 0.5 * (lo + hi)
        probes += 1
        for j in range(dof):
            q[j] = q0[j] + mid * (q1[j] - q0[j])
        primitive_poses_into(q, ft, it, T, M, R, t)
        # Cheap bounds: primitive centre to the box (or the other primitive's box) minus radius.
        for p in range(P):
            for o in range(n_ob):
                k = p * n_ob + o
                lbs[k] = point_box_distance(t[p, 0], t[p, 1], t[p, 2], ob, o) - radius[p]
        for s in range(S):
            a, b = it[it[I_SPA] + s], it[it[I_SPB] + s]
            la = point_obb_distance(t[b, 0], t[b, 1], t[b, 2], R[a], t[a], half[a]) - radius[b]
            lb_ = point_obb_distance(t[a, 0], t[a, 1], t[a, 2], R[b], t[b], half[b]) - radius[a]
            lbs[P * n_ob + s] = max(la, lb_)
        for k in range(K):
            used[k] = False
            ratio[k] = max(lbs[k] - tol, 0.0) / rate[k] if rate[k] > 0.0 else np.inf
        if not static_checked:
            # Pairs that never move relative to each other: tested once per segment.
            static_checked = True
            for k in range(K):
                if rate[k] == 0.0 and lbs[k] < tol:
                    counts[3] += 1
                    if _pair_lower_bound(k, n_ob, ft, it, ob, R, t, dims, verts, Ro, to, ho, tol) < tol:
                        counts[2] += probes
                        return False
        # Branch and bound over the pairs, nearest (in time) first.
        best = np.inf
        while True:
            kb = -1
            rb = np.inf
            for k in range(K):
                if not used[k] and ratio[k] < rb:
                    rb = ratio[k]
                    kb = k
            if kb < 0 or rb >= best:
                break
            used[kb] = True
            counts[3] += 1
            # GJK may stop once this pair no longer limits the step.
            stop = best * rate[kb] + tol if best < np.inf else np.inf
            d = _pair_lower_bound(kb, n_ob, ft, it, ob, R, t, dims, verts, Ro, to, ho, stop)
            if d < 2.0 * tol:
                counts[2] += probes
                return False
            r = (d - tol) / rate[kb]
            if r < best:
                best = r
        left_hi, right_lo = mid - best, mid + best
        need = (1 if left_hi > lo else 0) + (1 if right_lo < hi else 0)
        if tail - head + need > cap:  # grow the ring buffer
            n_live = tail - head
            nlo, nhi = np.empty(2 * cap), np.empty(2 * cap)
            for i in range(n_live):
                nlo[i], nhi[i] = qlo[(head + i) % cap], qhi[(head + i) % cap]
            qlo, qhi, cap, head, tail = nlo, nhi, 2 * cap, 0, n_live
        if left_hi > lo:
            qlo[tail % cap], qhi[tail % cap] = lo, left_hi
            tail += 1
        if right_lo < hi:
            qlo[tail % cap], qhi[tail % cap] = right_lo, hi
            tail += 1
    counts[2] += probes
    return True


@njit(cache=True)
def certify_one(q0, q1, ft, it, ob, n_ob, tol, max_probes, counts):
    """Certified check of the segment ``q0 -> q1`` (each ``(dof,)``) against ``ob[:n_ob]``:
    True only if both ends are finite and within the limits and every configuration on it
    keeps ``tol`` metres of clearance. Gives up (False) after ``max_probes`` probes."""
    P, L, S, dof = it[H_PRIMS], it[H_LINKS], it[H_SELF], it[H_DOF]
    K = P * n_ob + S
    counts[1] += 1
    return _certify(q0, q1, ft, it, ob, n_ob, tol, max_probes, counts, np.empty((L, 4, 4)), np.empty((4, 4)),
                    np.empty((P, 3, 3)), np.empty((P, 3)), np.empty((3, 3)), np.empty(3), np.empty(3),
                    np.empty(dof), np.empty(K), np.empty(K), np.empty(K), np.empty(K, np.bool_))


@njit(cache=True)
def certify_batch(Q0, Q1, ft, it, obs, n_obs, groups, tol, max_probes, counts):
    """:func:`certify_one` for each row of ``Q0``, ``Q1`` ``(N, dof)``; row ``i`` in obstacle
    set ``groups[i]`` of ``obs (W, O, 15)``. Returns ``(N,)`` bool."""
    n, P, L, S, dof = Q0.shape[0], it[H_PRIMS], it[H_LINKS], it[H_SELF], it[H_DOF]
    K = P * obs.shape[1] + S
    out = np.empty(n, np.bool_)
    T, M = np.empty((L, 4, 4)), np.empty((4, 4))
    R, t = np.empty((P, 3, 3)), np.empty((P, 3))
    Ro, to, ho = np.empty((3, 3)), np.empty(3), np.empty(3)
    q = np.empty(dof)
    rate, lbs, ratio, used = np.empty(K), np.empty(K), np.empty(K), np.empty(K, np.bool_)
    counts[1] += n
    for i in range(n):
        g = groups[i]
        out[i] = _certify(Q0[i], Q1[i], ft, it, obs[g], n_obs[g], tol, max_probes, counts, T, M, R, t, Ro, to,
                          ho, q, rate, lbs, ratio, used)
    return out


@njit(cache=True)
def clearance_lower_bounds(Q, ft, it, ob, n_ob):
    """Cheap lower bounds ``(N,)`` on the clearance (m) at each row of ``Q`` from bounding
    spheres and boxes only; <= 0 where contact is possible."""
    n, P, S, L = Q.shape[0], it[H_PRIMS], it[H_SELF], it[H_LINKS]
    radius = ft[it[F_PRADIUS]:it[F_PRADIUS] + P]
    half = ft[it[F_PHALF]:it[F_PHALF] + 3 * P].reshape((P, 3))
    T, M = np.empty((L, 4, 4)), np.empty((4, 4))
    R, t = np.empty((P, 3, 3)), np.empty((P, 3))
    out = np.empty(n)
    for i in range(n):
        primitive_poses_into(Q[i], ft, it, T, M, R, t)
        best = np.inf
        for p in range(P):
            for o in range(n_ob):
                best = min(best, point_box_distance(t[p, 0], t[p, 1], t[p, 2], ob, o) - radius[p])
        for s in range(S):
            a, b = it[it[I_SPA] + s], it[it[I_SPB] + s]
            la = point_obb_distance(t[b, 0], t[b, 1], t[b, 2], R[a], t[a], half[a]) - radius[b]
            lb_ = point_obb_distance(t[a, 0], t[a, 1], t[a, 2], R[b], t[b], half[b]) - radius[a]
            best = min(best, max(la, lb_))
        out[i] = best
    return out
