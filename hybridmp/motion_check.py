"""The certified motion check: conservative advancement over straight joint-space segments.

A segment ``q0 -> q1`` is accepted only if every configuration on it keeps the world's
``tolerance`` of clearance. For each pair (robot primitive vs obstacle, or two non-adjacent
links) a probe at parameter ``s`` with distance lower bound ``d`` frees
``[s - (d - tol)/M, s + (d - tol)/M]`` (probes closer than ``2 tol`` reject the segment),
where ``M`` bounds how far any point of the pair can move per unit of ``s`` (joint travel times
the largest distance from each joint axis to the primitive). Probes are placed level by level
until ``[0, 1]`` is covered; every level is one batched numpy computation, and cheap lower
bounds decide which pairs need an FCL distance at all (branch and bound).

:class:`WorldGroup` checks rows that live in different worlds (vision workspaces) in one batch.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np

from .errors import InvalidConfigurationError, InvalidObstacleError

if TYPE_CHECKING:
    from .collision import CollisionWorld

log = logging.getLogger("hybridmp.collision")


def certify_segments(world, q0: np.ndarray, q1: np.ndarray, group: ObstacleGroup | None = None,
                 row_group: np.ndarray | None = None) -> np.ndarray:
    """Certify segments by covering ``s in [0, 1]`` with provably free intervals.

    Each probe at parameter ``s`` with pair clearances ``d_k`` frees ``[s - r, s + r]``,
    ``r = min_k (d_k - tolerance) / rate_k``; uncovered remainders get a probe at their midpoint, level by
    level, every level's probes batched through numpy. A probe with ``d_k < 2 tolerance``
    rejects its segment. ``group``/``row_group`` give each row its own obstacle set (one
    batched check across several workspaces, see :class:`WorldGroup`).
    """
    n = q0.shape[0]
    if group is None:
        group, row_group = world._group, np.zeros(n, int)
    n_ro = group.n_obstacles * world.n_primitives
    world.counter.motion_checks += n
    lim = world.robot
    valid = lim.within_limits(q0) & lim.within_limits(q1)
    valid = np.atleast_1d(valid).copy()
    dq = q1 - q0
    adq = np.abs(dq)
    # Metres of motion per unit of segment parameter: robot-obstacle pairs, then self pairs.
    rate = np.concatenate([adq @ group.rate(world._rate).T, adq @ world._sp_rate.T], axis=1)  # (n, pairs)
    moving = rate > 0
    tol = world.tolerance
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
        if probes > world.max_motion_iterations * n:
            log.debug("motion check gave up after %d probes; rejecting", probes)
            valid[seg] = False
            break
        keep = valid[seg]
        seg, lo, hi = seg[keep], lo[keep], hi[keep]
        if not len(seg):
            break
        mid = 0.5 * (lo + hi)
        probes += len(seg)
        world.counter.motion_iterations += len(seg)
        rots, centers = world.primitive_poses(q0[seg] + mid[:, None] * dq[seg])
        g_seg = row_group[seg]
        lb = np.concatenate([group.lower_bounds(centers, world._prim_radius, g_seg).reshape(len(seg), -1),
                             world._self_lower_bounds(rots, centers)], axis=1)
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
                    if world._group_distance(group, g_seg[p], n_ro, k, rots[p], centers[p], lb[p, k]) < tol:
                        valid[i] = False
                        break
                if not valid[i]:
                    continue
            # Branch and bound: lower bounds (lb <= d) prune the exact FCL distances.
            best = np.inf
            for k in order[p]:
                if ratio_lb[p, k] >= best:
                    break
                d = world._group_distance(group, g_seg[p], n_ro, k, rots[p], centers[p], lb[p, k])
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


class WorldGroup:
    """Several collision worlds of one robot (e.g. vision workspaces) checked in one batch.

    Args:
        worlds: worlds made from one another with :meth:`CollisionWorld.with_obstacles` (same
            robot, self-collision pairs and tolerance).
    """

    def __init__(self, worlds: Sequence[CollisionWorld]) -> None:
        worlds = list(worlds)
        if not worlds:
            raise InvalidObstacleError("WorldGroup needs at least one world")
        base = worlds[0]
        for w in worlds[1:]:
            if w.robot is not base.robot or w._self_pairs != base._self_pairs or w.tolerance != base.tolerance:
                raise InvalidObstacleError("WorldGroup worlds must share one robot, self pairs and tolerance "
                                           "(build them with CollisionWorld.with_obstacles)")
        self.worlds = worlds
        self._group = ObstacleGroup([w._obstacles for w in worlds])

    def __len__(self) -> int:
        return len(self.worlds)

    def is_motion_valid_batch(self, world_index: np.ndarray, q0: np.ndarray, q1: np.ndarray) -> np.ndarray:
        """Certified checks of segments ``q0 -> q1`` ``(N, dof)``, row ``i`` in world
        ``world_index[i]``; same result as each world's :meth:`CollisionWorld.is_motion_valid_batch`."""
        base = self.worlds[0]
        q0 = base.robot.check_configuration(q0, "q0", batch=True)
        q1 = base.robot.check_configuration(q1, "q1", batch=True)
        world_index = np.asarray(world_index, int).reshape(-1)
        if q0.shape != q1.shape or len(world_index) != len(q0):
            raise InvalidConfigurationError("q0, q1 and world_index must describe the same number of segments")
        if np.any(world_index < 0) or np.any(world_index >= len(self.worlds)):
            raise InvalidConfigurationError(f"world_index must be in [0, {len(self.worlds)})")
        return certify_segments(base, q0, q1, self._group, world_index)
