"""The certified motion check: conservative advancement over straight joint-space segments.

A segment ``q0 -> q1`` is accepted only if every configuration on it keeps the world's
``tolerance`` of clearance. For each pair (robot primitive vs obstacle, or two non-adjacent
links) a probe at parameter ``s`` with distance lower bound ``d`` frees
``[s - (d - tol)/M, s + (d - tol)/M]`` (probes closer than ``2 tol`` reject the segment),
where ``M`` bounds how far any point of the pair can move per unit of ``s`` (joint travel times
the largest distance from each joint axis to the primitive). Probes are placed level by level
until ``[0, 1]`` is covered; every level is one batched numpy computation, and cheap lower
bounds decide which pairs need an FCL distance at all (branch and bound).

This is the numpy path, used for worlds with mesh obstacles (FCL distances); box worlds go
through the compiled core (:mod:`hybridmp.collision_kernels`), which runs the same algorithm.
Both read the robot's pairs from an explicit :class:`~hybridmp.collision_tables.PairTable`.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from .collision_tables import PairTable
    from .contacts import CheckCounter

log = logging.getLogger("hybridmp.collision")


def self_lower_bounds(table: PairTable, rots: np.ndarray, centers: np.ndarray) -> np.ndarray:
    """Lower bounds ``(N, S)`` on the distance between the primitives of each self pair: the
    larger of (each centre's distance to the other's bounding box) minus its radius.
    ``rots`` ``(N, P, 3, 3)`` and ``centers`` ``(N, P, 3)`` are the primitives' world poses."""
    a, b = table.self_a, table.self_b
    diff = centers[..., b, :] - centers[..., a, :]  # (N, S, 3)
    in_a = np.matmul(diff[..., None, :], rots[..., a, :, :])[..., 0, :]
    in_b = np.matmul(-diff[..., None, :], rots[..., b, :, :])[..., 0, :]
    ea = np.maximum(np.abs(in_a) - table.prim_half[a], 0.0)
    eb = np.maximum(np.abs(in_b) - table.prim_half[b], 0.0)
    lb_a = np.sqrt(np.einsum("...k,...k->...", ea, ea)) - table.prim_radius[b]
    lb_b = np.sqrt(np.einsum("...k,...k->...", eb, eb)) - table.prim_radius[a]
    return np.maximum(lb_a, lb_b)


def certify_segments(table: PairTable, q0: np.ndarray, q1: np.ndarray, *, lower: np.ndarray,
                     upper: np.ndarray, poses: Callable, group: ObstacleGroup, row_group: np.ndarray,
                     distance: Callable, tolerance: float, max_probes: int, counter: CheckCounter) -> np.ndarray:
    """Certify segments ``q0 -> q1`` ``(n, dof)`` by covering ``s in [0, 1]`` with provably
    free intervals (the numpy path, with FCL distances; the compiled core does the same in
    :func:`hybridmp.collision_kernels.certify_batch`).

    Each probe at parameter ``s`` with pair clearances ``d_k`` frees ``[s - r, s + r]``,
    ``r = min_k (d_k - tolerance) / rate_k``; uncovered remainders get a probe at their midpoint,
    level by level, every level's probes batched through numpy. A probe with
    ``d_k < 2 tolerance`` rejects its segment.

    Args:
        table: the robot's pairs and motion rates.
        lower, upper: joint limits ``(dof,)``; a segment with an end outside them is rejected.
        poses: ``q (K, dof) -> (rots (K, P, 3, 3), centers (K, P, 3))``.
        group: the obstacle sets; row ``i`` uses set ``row_group[i]``.
        distance: ``(set, pair k, rots (P, 3, 3), centers (P, 3), cheap bound) -> float``, a
            lower bound on pair ``k``'s distance (0.0 when touching).
        max_probes: probes per segment after which the check gives up and rejects.
    """
    n = q0.shape[0]
    counter.motion_checks += n
    valid = np.all((q0 >= lower) & (q0 <= upper) & (q1 >= lower) & (q1 <= upper), axis=1)
    dq = q1 - q0
    adq = np.abs(dq)
    # Metres of motion per unit of segment parameter: robot-obstacle pairs, then self pairs.
    rate = np.concatenate([adq @ group.rate(table.prim_rate).T, adq @ table.self_rate.T], axis=1)  # (n, pairs)
    moving = rate > 0
    tol = tolerance
    # First level: the midpoints of a few equal pieces, more for longer motions.
    pieces = np.clip(np.ceil(rate.max(axis=1, initial=0.0) / 0.05), 1, 32).astype(int)
    rows = np.flatnonzero(valid)
    count = pieces[rows]
    seg = np.repeat(rows, count)
    per = np.repeat(count, count)
    offset = np.arange(len(seg)) - np.repeat(np.cumsum(count) - count, count)
    lo, hi = offset / per, (offset + 1) / per
    hi[offset + 1 == per] = 1.0  # exact ends
    static_checked = np.zeros(n, bool)
    probes = 0
    while len(seg):
        if probes > max_probes * n:
            log.debug("motion check gave up after %d probes; rejecting", probes)
            valid[seg] = False
            break
        keep = valid[seg]
        seg, lo, hi = seg[keep], lo[keep], hi[keep]
        if not len(seg):
            break
        mid = 0.5 * (lo + hi)
        probes += len(seg)
        counter.motion_iterations += len(seg)
        rots, centers = poses(q0[seg] + mid[:, None] * dq[seg])
        g_seg = row_group[seg]
        lb = np.concatenate([group.lower_bounds(centers, table.prim_radius, g_seg).reshape(len(seg), -1),
                             self_lower_bounds(table, rots, centers)], axis=1)
        r_seg, m_seg = rate[seg], moving[seg]
        with np.errstate(over="ignore"):  # a vanishing rate gives +inf: that pair never limits
            ratio_lb = np.maximum(lb - tol, 0.0) / np.where(m_seg, r_seg, 1.0)
        ratio_lb[~m_seg] = np.inf
        order = np.argsort(ratio_lb, axis=1)
        radius = np.full(len(seg), np.inf)
        for p in range(len(seg)):
            i = seg[p]
            if not valid[i]:
                continue
            if not static_checked[i]:
                # Pairs that never move relative to each other: test once per segment.
                static_checked[i] = True
                for k in np.flatnonzero(~m_seg[p] & (lb[p] < tol)):
                    if distance(g_seg[p], k, rots[p], centers[p], lb[p, k]) < tol:
                        valid[i] = False
                        break
                if not valid[i]:
                    continue
            # Branch and bound: lower bounds (lb <= d) prune the exact FCL distances.
            best = np.inf
            for k in order[p]:
                if ratio_lb[p, k] >= best:
                    break
                d = distance(g_seg[p], k, rots[p], centers[p], lb[p, k])
                if d < 2.0 * tol:  # too close to certify tol everywhere with progress
                    valid[i] = False
                    break
                best = min(best, (d - tol) / r_seg[p, k])
            radius[p] = best
        # Remainders not covered by [mid - r, mid + r].
        left_hi, right_lo = mid - radius, mid + radius
        has_left, has_right = left_hi > lo, right_lo < hi
        seg = np.concatenate([seg[has_left], seg[has_right]])
        lo, hi = np.concatenate([lo[has_left], right_lo[has_right]]), np.concatenate([left_hi[has_left], hi[has_right]])
    return valid


class ObstacleGroup:
    """Obstacle sets of several worlds padded to one count, for batched lower bounds."""

    def __init__(self, sets: list[list]) -> None:
        self.geoms = sets
        self.n_obstacles = max((len(g) for g in sets), default=0)
        shape = (len(sets), self.n_obstacles)
        self.center = np.full((*shape, 3), 1e9)  # padding: far away, never near the robot
        self.R = np.tile(np.eye(3), (*shape, 1, 1))
        self.half = np.zeros((*shape, 3))
        for w, geoms in enumerate(sets):
            for o, g in enumerate(geoms):
                self.center[w, o], self.R[w, o], self.half[w, o] = g.center, g.R, g.half

    def rate(self, prim_rate: np.ndarray) -> np.ndarray:
        """Motion rates ``(P * O, dof)`` of the robot-obstacle pairs (primitive-major)."""
        return np.repeat(prim_rate, self.n_obstacles, axis=0)

    def lower_bounds(self, centers: np.ndarray, radius: np.ndarray, rows: np.ndarray | None = None) -> np.ndarray:
        """Lower bounds ``(..., P, O)`` on primitive-obstacle distances: each primitive centre's
        distance to the obstacle's box minus the primitive's bounding ``radius`` ``(P,)``.

        ``centers`` is ``(..., P, 3)``; without ``rows`` every configuration uses set 0, with
        ``rows`` ``(K,)`` configuration ``k`` of ``centers (K, P, 3)`` uses set ``rows[k]``.
        """
        if rows is None:
            c, R, h = self.center[0], self.R[0], self.half[0]
        else:
            c, R, h = self.center[rows][:, None], self.R[rows][:, None], self.half[rows][:, None]
        d = centers[..., :, None, :] - c  # (..., P, O, 3)
        local = np.matmul(d[..., None, :], R)[..., 0, :]
        excess = np.maximum(np.abs(local) - h, 0.0)
        return np.sqrt(np.einsum("...k,...k->...", excess, excess)) - radius[:, None]
