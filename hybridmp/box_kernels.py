"""Compiled plane-rectangle distances between the arm and obstacle boxes, and the clearance shield.

Numba kernels shared by the ``"box-local"`` view (:mod:`hybridmp.arm_boxes`) and every compiled
rollout loop (:mod:`hybridmp.numba_mlp`, :mod:`hybridmp.arm_features`, :mod:`hybridmp.arm_boxes`):
they depend only on the collision core's forward kinematics, so every loop can call them.

- :func:`rect_distance_scalar`: the signed distance of two task-plane rectangles;
- :func:`box_distances_into`: each moving primitive's signed distance (m) to its nearest box
  (the ``"box-local"`` view);
- :func:`arm_distances_into`: those and the distances of the arm's self pairs (the shield's);
- :func:`shield_into`: the clearance shield (:mod:`hybridmp.shield`), which turns a policy's
  direction away from the boxes and links it would touch.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .collision_kernels import H_LINKS, H_PRIMS, primitive_poses_into

SLOT = 7
"""Numbers per obstacle slot: ``[cx, cz, ux, uz, hu, hw, present]``."""

ABSENT = 1.0e3
"""Metres: the distance reported for a primitive when there is no box (beyond any clip)."""

FD_STEP = 1e-5
"""Radians: the finite-difference step of the shield's clearance gradient."""

_F, _I, _RATES = np.zeros(0), np.zeros(0, np.int64), np.zeros((0, 0))
_RATES.flags.writeable = False  # as a shield's (read-only, cached) rates: the same numba type, one compilation
NO_SHIELD = (_F, _I, _I, np.zeros((0, 3)), np.zeros((0, 3, 3)), np.zeros((0, 3)), _I, _I, _I, _I, _RATES,
             np.zeros(SLOT), 0, 0, 2, 1.0, 0.0, 0)
"""The compiled rollouts' shield argument for "no shield": no geometry and no iterations (the
same types as :attr:`hybridmp.shield.Shield.kernel_args`)."""


@njit(cache=True, error_model="numpy")
def rect_distance_scalar(a, b):  # pragma: no cover - compiled
    """:func:`hybridmp.arm_boxes.rectangle_distance` of two rectangles ``[cx, cz, ux, uz, hu, hw]``
    (float64)."""
    return rect_distance_below(a, b, np.inf)


@njit(cache=True, error_model="numpy")
def rect_distance_below(a, b, cutoff):  # pragma: no cover - compiled
    """:func:`rect_distance_scalar` where it is at most ``cutoff`` (m); above, possibly only a
    lower bound above ``cutoff`` (the largest gap along the four separating axes, which the
    distance is at least)."""
    dx, dz = b[0] - a[0], b[1] - a[1]
    C = a[2] * b[2] + a[3] * b[3]
    S = a[2] * b[3] - a[3] * b[2]
    aC, aS = abs(C), abs(S)
    d_ua, d_wa = dx * a[2] + dz * a[3], dz * a[2] - dx * a[3]
    d_ub, d_wb = dx * b[2] + dz * b[3], dz * b[2] - dx * b[3]
    gap = max(abs(d_ua) - a[4] - b[4] * aC - b[5] * aS, abs(d_wa) - a[5] - b[4] * aS - b[5] * aC,
              abs(d_ub) - b[4] - a[4] * aC - a[5] * aS, abs(d_wb) - b[5] - a[4] * aS - a[5] * aC)
    if gap <= 0.0 or gap > cutoff:
        return gap
    best = np.inf
    for su in (-1.0, 1.0):  # A's corners in B's frame
        for sw in (-1.0, 1.0):
            x = abs(-d_ub + su * a[4] * C + sw * a[5] * S) - b[4]
            z = abs(-d_wb - su * a[4] * S + sw * a[5] * C) - b[5]
            best = min(best, math.sqrt(max(x, 0.0) ** 2 + max(z, 0.0) ** 2 + 1e-18))
    for su in (-1.0, 1.0):  # B's corners in A's frame
        for sw in (-1.0, 1.0):
            x = abs(d_ua + su * b[4] * C - sw * b[5] * S) - a[4]
            z = abs(d_wa + su * b[4] * S + sw * b[5] * C) - a[5]
            best = min(best, math.sqrt(max(x, 0.0) ** 2 + max(z, 0.0) ** 2 + 1e-18))
    return best


@njit(cache=True, error_model="numpy")
def section_rectangle_into(Tl, sec_t, sec_axes, sec_half, a, ti, tj, rect):  # pragma: no cover - compiled
    """The task-plane rectangle ``[cx, cz, ux, uz, hu, hw]`` (into ``rect``) of a primitive of
    centre ``sec_t`` ``(3,)``, local axes ``sec_axes`` ``(3, 3)`` (rows) and half sizes
    ``sec_half`` ``(3,)`` in the link frame ``Tl`` ``(4, 4)``, ``u`` along its local axis ``a``
    (as :meth:`hybridmp.arm_boxes.ArmBoxMinima.rectangles`)."""
    cx = Tl[ti, 0] * sec_t[0] + Tl[ti, 1] * sec_t[1] + Tl[ti, 2] * sec_t[2] + Tl[ti, 3]
    cz = Tl[tj, 0] * sec_t[0] + Tl[tj, 1] * sec_t[1] + Tl[tj, 2] * sec_t[2] + Tl[tj, 3]
    ux = Tl[ti, 0] * sec_axes[a, 0] + Tl[ti, 1] * sec_axes[a, 1] + Tl[ti, 2] * sec_axes[a, 2]
    uz = Tl[tj, 0] * sec_axes[a, 0] + Tl[tj, 1] * sec_axes[a, 1] + Tl[tj, 2] * sec_axes[a, 2]
    norm = math.sqrt(ux * ux + uz * uz + 1e-12)
    ux, uz = ux / norm, uz / norm
    hu = 0.0
    hw = 0.0
    for k in range(3):
        ex = Tl[ti, 0] * sec_axes[k, 0] + Tl[ti, 1] * sec_axes[k, 1] + Tl[ti, 2] * sec_axes[k, 2]
        ez = Tl[tj, 0] * sec_axes[k, 0] + Tl[tj, 1] * sec_axes[k, 1] + Tl[tj, 2] * sec_axes[k, 2]
        hu += sec_half[k] * abs(ex * ux + ez * uz)
        hw += sec_half[k] * abs(ez * ux - ex * uz)
    rect[0], rect[1], rect[2], rect[3], rect[4], rect[5] = cx, cz, ux, uz, hu, hw


@njit(cache=True, error_model="numpy")
def _nearest_box(rect, slots, K, cutoff):  # pragma: no cover - compiled
    """The smallest :func:`rect_distance_below` of ``rect`` to the present boxes of ``slots``
    (``(K * SLOT,)``; :data:`ABSENT` without any)."""
    best = ABSENT
    for m in range(K):
        if slots[m * SLOT + 6] > 0.5:
            d = rect_distance_below(rect, slots[m * SLOT: m * SLOT + 6], cutoff)
            if d < best:
                best = d
    return best


@njit(cache=True, error_model="numpy")
def box_distances_into(q, ft, it, T, M, R, t, links, sec_t, sec_axes, sec_half, sec_axis, slots, K, ti, tj,
                       rect, out):  # pragma: no cover - compiled
    """Each moving primitive's signed distance (m) to its nearest present box of ``slots``
    (``(K * SLOT,)``), at joints ``q``, into ``out`` ``(P,)`` (:data:`ABSENT` without boxes):
    the collision core's link frames (:func:`hybridmp.collision_kernels.primitive_poses_into`,
    into ``T``), each primitive's task-plane rectangle (:func:`section_rectangle_into`) and
    :func:`rect_distance_scalar`."""
    primitive_poses_into(q, ft, it, T, M, R, t)
    for p in range(links.shape[0]):
        section_rectangle_into(T[links[p]], sec_t[p], sec_axes[p], sec_half[p], sec_axis[p], ti, tj, rect)
        out[p] = _nearest_box(rect, slots, K, np.inf)


@njit(cache=True, error_model="numpy")
def arm_distances_into(q, ft, it, T, M, R, t, links, sec_t, sec_axes, sec_half, sec_axis, moving, pair_a, pair_b,
                       slots, K, ti, tj, cutoff, rects, out):  # pragma: no cover - compiled
    """The shield's clearances (m) at joints ``q``, into ``out`` ``(P + pairs,)``: each moving
    section ``moving[p]`` to its nearest box (:data:`ABSENT` without boxes), then each self pair
    ``(pair_a[k], pair_b[k])`` of sections, all as task-plane rectangles (``rects`` ``(S, 6)``:
    every section's, the arm's base included). Exact up to ``cutoff``; a clearance above it may
    be reported as a lower bound above it (:func:`rect_distance_below`)."""
    primitive_poses_into(q, ft, it, T, M, R, t)
    for s in range(links.shape[0]):
        section_rectangle_into(T[links[s]], sec_t[s], sec_axes[s], sec_half[s], sec_axis[s], ti, tj, rects[s])
    P = moving.shape[0]
    for p in range(P):
        out[p] = _nearest_box(rects[moving[p]], slots, K, cutoff)
    for k in range(pair_a.shape[0]):
        out[P + k] = rect_distance_below(rects[pair_a[k]], rects[pair_b[k]], cutoff)


@njit(cache=True)
def shield_scratch(shield, dof):  # pragma: no cover - compiled
    """Work arrays of :func:`shield_into` for ``shield`` (the tuple of
    :attr:`hybridmp.shield.Shield.kernel_args`) and ``dof`` joints."""
    L = NP = S = H = 0
    if shield[17] > 0:  # "no shield" carries no geometry
        it = shield[1]
        L, NP, S = it[H_LINKS], it[H_PRIMS], shield[2].shape[0]
        H = shield[7].shape[0] + shield[8].shape[0]
    return (np.empty((L, 4, 4)), np.empty((4, 4)), np.empty((NP, 3, 3)), np.empty((NP, 3)), np.empty((S, 6)),
            np.empty(H), np.empty(H), np.empty(H), np.empty((H, dof)), np.empty(dof), np.empty(dof), np.empty(dof),
            np.empty(dof), np.empty(H), np.zeros(1, np.int64))


@njit(cache=True, error_model="numpy")
def shield_into(q, d, step_size, lower, upper, shield, work):  # pragma: no cover - compiled
    """The clearance shield: turn the unit direction ``d`` ``(dof,)`` in place so that the step
    from joints ``q`` (``q + step_size d``, clipped to ``[lower, upper]``) keeps every clearance
    of :func:`arm_distances_into` (each moving primitive to the boxes, each self pair) at least
    ``margin`` at its end and its midpoint, as far as ``iterations`` corrections can. Where every
    clearance at ``q`` exceeds ``activation``, or exceeds the margin by more than the step can
    shrink it (``rates`` ``(H, dof)``: m per radian of each joint, the certified motion check's
    bounds), it does nothing; the clearances need not even be evaluated when the last ones this
    ``work`` evaluated (at another state of the same rollout) bound them well enough. Each correction adds, for each
    clearance short of the margin, the multiple of its gradient (finite differences at ``q``,
    joints at a limit held) that a linear model says lifts it to twice the margin, then
    renormalises ``d``. Returns whether ``d`` changed. ``shield``: the tuple of
    :attr:`hybridmp.shield.Shield.kernel_args`; ``work``: :func:`shield_scratch`."""
    (ft, it, links, sec_t, sec_axes, sec_half, sec_axis, moving, pair_a, pair_b, rates, slots, K, ti, tj, margin,
     activation, iterations) = shield
    if iterations == 0:
        return False
    T, M, R, t, rects, h, hh, hm, J, qn, qm, g, q_ref, h_ref, have_ref = work
    dof = q.shape[0]
    H = h.shape[0]
    if have_ref[0]:
        # The clearances are Lipschitz in the joints (``rates``): from the last exact ones at
        # ``q_ref``, each is at least h_ref - rates |q - q_ref| now, and the step takes off at
        # most step_size rates |d|. If that keeps them all above the margin, so would the
        # exact ones, and nothing changes: skip the evaluation.
        safe = True
        for p in range(H):
            reach = 0.0
            for j in range(dof):
                reach += rates[p, j] * (abs(q[j] - q_ref[j]) + step_size * abs(d[j]))
            if h_ref[p] - reach <= margin:
                safe = False
                break
        if safe:
            return False
    arm_distances_into(q, ft, it, T, M, R, t, links, sec_t, sec_axes, sec_half, sec_axis, moving, pair_a, pair_b,
                       slots, K, ti, tj, activation, rects, h)
    for j in range(dof):
        q_ref[j] = q[j]
    for p in range(H):
        h_ref[p] = h[p]
    have_ref[0] = 1
    lowest = ABSENT
    safe = True  # no clearance can shrink below the margin in this step (each moves at most its rate)
    for p in range(H):
        lowest = min(lowest, h[p])
        if safe:
            reach = 0.0
            for j in range(dof):
                reach += rates[p, j] * abs(d[j])
            safe = h[p] - step_size * reach > margin
    if lowest > activation or safe:
        return False
    gradient = False
    changed = False
    for _ in range(iterations):
        for j in range(dof):
            qn[j] = min(max(q[j] + step_size * d[j], lower[j]), upper[j])
            qm[j] = 0.5 * (q[j] + qn[j])
        arm_distances_into(qn, ft, it, T, M, R, t, links, sec_t, sec_axes, sec_half, sec_axis, moving, pair_a,
                           pair_b, slots, K, ti, tj, activation, rects, hh)
        arm_distances_into(qm, ft, it, T, M, R, t, links, sec_t, sec_axes, sec_half, sec_axis, moving, pair_a,
                           pair_b, slots, K, ti, tj, activation, rects, hm)
        short = False
        for p in range(H):
            hh[p] = min(hh[p], hm[p])
            short = short or hh[p] < margin
        if not short:
            break
        if not gradient:  # exact clearances at q and its neighbours (no circle bounds)
            arm_distances_into(q, ft, it, T, M, R, t, links, sec_t, sec_axes, sec_half, sec_axis, moving, pair_a,
                               pair_b, slots, K, ti, tj, ABSENT, rects, h)
            for j in range(dof):
                for k in range(dof):
                    qm[k] = q[k]
                qm[j] += FD_STEP
                arm_distances_into(qm, ft, it, T, M, R, t, links, sec_t, sec_axes, sec_half, sec_axis, moving, pair_a,
                                   pair_b, slots, K, ti, tj, ABSENT, rects, hm)
                for p in range(H):
                    J[p, j] = (hm[p] - h[p]) / FD_STEP
            gradient = True
        changed = True
        for p in range(H):
            if hh[p] >= margin:
                continue
            gg = 0.0
            for j in range(dof):
                gj = J[p, j]
                if (q[j] >= upper[j] - 1e-9 and gj > 0.0) or (q[j] <= lower[j] + 1e-9 and gj < 0.0):
                    gj = 0.0  # a joint at its limit cannot move that way
                g[j] = gj
                gg += gj * gj
            if gg < 1e-12:
                continue
            c = (2.0 * margin - hh[p]) / (step_size * gg)
            for j in range(dof):
                d[j] += c * g[j]
        norm = 0.0
        for j in range(dof):
            norm += d[j] * d[j]
        norm = math.sqrt(norm)
        if norm > 0.0:
            for j in range(dof):
                d[j] /= norm
    return changed


@njit(cache=True)
def shield_rows(Q, D, step_size, lower, upper, shield):  # pragma: no cover - compiled
    """:func:`shield_into` for each row of joints ``Q`` ``(N, dof)`` and unit directions ``D``
    ``(N, dof)`` (in place); returns how many rows changed."""
    work = shield_scratch(shield, Q.shape[1])
    changed = 0
    for r in range(Q.shape[0]):
        if shield_into(Q[r], D[r], step_size, lower, upper, shield, work):
            changed += 1
    return changed
