"""Collision world on python-fcl: robot links from the URDF collision tags plus obstacles.

State checks use FCL's collision test after a numpy broad phase (bounding spheres of the robot's
primitives against each obstacle's exact box distance), so only pairs that may touch reach FCL.

Motion checks are *certified*: :meth:`CollisionWorld.is_motion_valid` accepts a straight
joint-space segment only if every configuration on it (not just samples) keeps at least
``tolerance`` metres of clearance. It uses conservative advancement: at a configuration with
clearance ``d`` to some pair, no point of the robot can move by more than ``d`` before the
segment parameter advances by ``d / M``, where ``M`` bounds how far any point of the pair moves
per unit of the segment (sum over joints of the joint's travel times the largest distance from
the joint axis to the primitive). Each step is therefore provably free (the algorithm lives in
:mod:`hybridmp.motion_check`; distances come from :mod:`hybridmp.collision_geometry`).
"""

from __future__ import annotations

import logging
from collections.abc import Sequence

import fcl
import numpy as np

from .collision_geometry import build_obstacle, build_robot_primitives
from .contacts import CheckCounter, Contact, describe_obstacle
from .errors import InvalidConfigurationError, InvalidOptionError
from .geometry import Box, Obstacle, as_obstacles
from .motion_check import ObstacleGroup, WorldGroup, certify_segments  # noqa: F401 - WorldGroup re-exported
from .robot import RobotModel

log = logging.getLogger(__name__)

DEFAULT_TOLERANCE = 1e-5
"""Clearance (metres) below which the certified motion check reports a collision."""

MAX_MOTION_ITERATIONS = 20_000
"""Advancement steps after which a motion check gives up and rejects the segment."""


class CollisionWorld:
    """A robot and a fixed set of obstacles, with state, clearance and motion checks.

    Args:
        robot: the robot model (its URDF collision tags give the link geometry).
        obstacles: :class:`~hybridmp.Box`, :class:`~hybridmp.MeshObstacle` or ``trimesh.Trimesh``
            objects, world frame.
        self_collision: also test pairs of robot links that are neither rigidly joined nor
            adjacent (one joint apart).
        tolerance: clearance in metres below which a motion is rejected.
        disabled_pairs: extra link-name pairs excluded from self-collision.

    Raises:
        InvalidObstacleError: an obstacle is degenerate or of an unknown type.
    """

    def __init__(
        self,
        robot: RobotModel,
        obstacles: Sequence[Obstacle] | None = None,
        *,
        self_collision: bool = True,
        tolerance: float = DEFAULT_TOLERANCE,
        disabled_pairs: Sequence[tuple[str, str]] = (),
    ) -> None:
        ok = isinstance(tolerance, (int, float, np.integer, np.floating)) and not isinstance(tolerance, bool)
        if not (ok and np.isfinite(tolerance) and tolerance > 0):
            raise InvalidOptionError(f"tolerance (the clearance the motion check demands, m) must be a positive "
                                     f"number, got {tolerance!r}")
        self.robot = robot
        self.tolerance = float(tolerance)
        self.max_motion_iterations = MAX_MOTION_ITERATIONS
        self.counter = CheckCounter()
        self._creq = fcl.CollisionRequest()
        self._dreq = fcl.DistanceRequest()
        self._primitives = build_robot_primitives(robot)
        self.obstacles: tuple[Obstacle, ...] = as_obstacles(obstacles)
        self._obstacles = [build_obstacle(o) for o in self.obstacles]
        self._self_pairs = self._build_self_pairs(self_collision, disabled_pairs)
        self._prepare_arrays()

    # ------------------------------------------------------------------ construction
    def _build_self_pairs(self, enabled: bool, disabled: Sequence[tuple[str, str]]) -> list[tuple[int, int]]:
        if not enabled:
            return []
        robot = self.robot
        group = robot.rigid_groups()
        # Rigid bodies one joint apart are adjacent: their geometry touches by design.
        adjacent = set()
        for parent, child, _active, _t in robot.joint_origins():
            a, b = group[parent], group[child]
            if a != b:
                adjacent.add((min(a, b), max(a, b)))
        skip = set()
        for a, b in disabled:
            ia, ib = robot.link_index(a), robot.link_index(b)
            skip.add((min(ia, ib), max(ia, ib)))
        pairs = []
        for i, p in enumerate(self._primitives):
            for j in range(i + 1, len(self._primitives)):
                q = self._primitives[j]
                ga, gb = group[p.link], group[q.link]
                if ga == gb or (min(ga, gb), max(ga, gb)) in adjacent:
                    continue
                if (min(p.link, q.link), max(p.link, q.link)) in skip:
                    continue
                pairs.append((i, j))
        return pairs

    def _prepare_arrays(self) -> None:
        robot = self.robot
        P = len(self._primitives)
        self._prim_link = np.array([p.link for p in self._primitives])
        self._prim_local_t = np.array([p.local_t for p in self._primitives])
        self._prim_local_R = np.array([p.local_R for p in self._primitives])
        self._prim_local = np.zeros((P, 4, 4))
        self._prim_local[:, :3, :3] = self._prim_local_R
        self._prim_local[:, :3, 3] = self._prim_local_t
        self._prim_local[:, 3, 3] = 1.0
        self._prim_radius = np.array([p.radius for p in self._primitives])
        self._prim_half = np.array([p.half_extents for p in self._primitives])
        # Motion bound: rate[p, j] >= distance from joint j's axis to any point of primitive p.
        dof = robot.dof
        rate = np.zeros((P, dof))
        moves = np.zeros((P, dof), bool)
        origins = robot.joint_origins()
        child_of = {child: k for k, (_p, child, _a, _t) in enumerate(origins)}
        travel = np.maximum(np.abs(robot.lower), np.abs(robot.upper))
        for pi, prim in enumerate(self._primitives):
            # Walk from the primitive's link to the root, accumulating the lever arm.
            arm = float(np.linalg.norm(prim.local_t)) + prim.radius
            link = prim.link
            while link in child_of:
                parent, _child, active, t = origins[child_of[link]]
                joint = robot._joints[child_of[link]]
                if active >= 0:
                    if joint.kind == "revolute":
                        rate[pi, active] = arm
                    else:  # prismatic: every point moves at unit speed; the arm grows by the travel
                        rate[pi, active] = 1.0
                        arm += travel[active]
                    moves[pi, active] = True
                elif joint.kind == "prismatic":  # a held prismatic joint still offsets the child
                    arm += abs(joint.value)
                arm += float(np.linalg.norm(t))
                link = parent
        self._rate = rate
        # Robot-obstacle pairs are flattened primitive-major: pair k = (k // O, k % O).
        self._group = ObstacleGroup([self._obstacles])
        # Self pairs and their relative-motion rate: joints shared by both links move them rigidly.
        sp = np.array(self._self_pairs, int).reshape(-1, 2)
        self._sp_a, self._sp_b = sp[:, 0], sp[:, 1]
        ma, mb = moves[self._sp_a], moves[self._sp_b]
        self._sp_rate = rate[self._sp_a] * (ma & ~mb) + rate[self._sp_b] * (mb & ~ma)
        self._sp_radius = self._prim_radius[self._sp_a] + self._prim_radius[self._sp_b]

    # ------------------------------------------------------------------ geometry helpers
    @property
    def n_primitives(self) -> int:
        """Number of collision primitives on the robot."""
        return len(self._primitives)

    @property
    def n_self_pairs(self) -> int:
        """Number of primitive pairs tested for self-collision."""
        return len(self._self_pairs)

    @property
    def self_pairs(self) -> list[tuple[int, int]]:
        """Primitive index pairs tested for self-collision (indices as in :meth:`primitive_geometry`)."""
        return list(self._self_pairs)

    def primitive_poses(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """World rotations ``(N, P, 3, 3)`` and centres ``(N, P, 3)`` of the robot primitives
        (``(P, 3, 3)`` and ``(P, 3)`` for a single ``(dof,)`` configuration)."""
        T = self.robot.link_matrices(q)[..., self._prim_link, :, :] @ self._prim_local
        return T[..., :3, :3], T[..., :3, 3]

    def primitive_geometry(self) -> list[dict]:
        """Each robot primitive as a dict: ``link`` (name), ``kind`` ("box", "cylinder",
        "sphere" or "mesh"), its pose in the link frame (``R`` ``(3, 3)``, ``t`` ``(3,)``;
        ``t`` is the primitive's centre) and its sizes (``size``; ``radius``, ``length``;
        ``vertices``, ``faces`` centred on ``t``), metres. Same order as :meth:`primitive_poses`."""
        return [{"link": self.robot.link_names[p.link], "kind": p.kind, "R": p.local_R, "t": p.local_t, **p.dims}
                for p in self._primitives]

    def _obstacle_lower_bounds(self, centers: np.ndarray) -> np.ndarray:
        """Lower bounds ``(N, P, O)`` on the distance between each primitive and each obstacle."""
        return self._group.lower_bounds(centers, self._prim_radius)

    def _self_sphere_bounds(self, centers: np.ndarray) -> np.ndarray:
        """Cheapest lower bounds ``(N, S)`` for self pairs: centre distance minus both radii."""
        diff = centers[..., self._sp_a, :] - centers[..., self._sp_b, :]
        return np.sqrt(np.einsum("...k,...k->...", diff, diff)) - self._sp_radius

    def _self_lower_bounds(self, rots: np.ndarray, centers: np.ndarray) -> np.ndarray:
        """Lower bounds ``(N, S)`` on the distance between the primitives of each self pair:
        the larger of (each centre's distance to the other's bounding box) minus its radius."""
        a, b = self._sp_a, self._sp_b
        diff = centers[..., b, :] - centers[..., a, :]  # (N, S, 3)
        in_a = np.matmul(diff[..., None, :], rots[..., a, :, :])[..., 0, :]
        in_b = np.matmul(-diff[..., None, :], rots[..., b, :, :])[..., 0, :]
        ea = np.maximum(np.abs(in_a) - self._prim_half[a], 0.0)
        eb = np.maximum(np.abs(in_b) - self._prim_half[b], 0.0)
        lb_a = np.sqrt(np.einsum("...k,...k->...", ea, ea)) - self._prim_radius[b]
        lb_b = np.sqrt(np.einsum("...k,...k->...", eb, eb)) - self._prim_radius[a]
        return np.maximum(lb_a, lb_b)

    def _collide_geom(self, pi: int, R: np.ndarray, t: np.ndarray, o) -> bool:
        """Exact collision test of robot primitive ``pi`` at ``(R, t)`` against obstacle ``o``."""
        self.counter.narrowphase += 1
        p = self._primitives[pi]
        p.obj.setRotation(R)
        p.obj.setTranslation(t)
        if fcl.collide(p.obj, o.obj, self._creq, fcl.CollisionResult()) > 0:
            return True
        # FCL primitives detect containment themselves; mesh-based shapes only see surfaces
        if p.kind == "mesh" or not isinstance(o.source, Box):
            return o.contains(t) or p.contains(o.probe, R, t)
        return False

    def _collide_ss(self, a: int, Ra: np.ndarray, ta: np.ndarray, b: int, Rb: np.ndarray, tb: np.ndarray) -> bool:
        """Exact collision test of two robot primitives."""
        self.counter.narrowphase += 1
        pa, pb = self._primitives[a], self._primitives[b]
        pa.obj.setRotation(Ra)
        pa.obj.setTranslation(ta)
        pb.obj.setRotation(Rb)
        pb.obj.setTranslation(tb)
        if fcl.collide(pa.obj, pb.obj, self._creq, fcl.CollisionResult()) > 0:
            return True
        if pa.kind == "mesh" or pb.kind == "mesh":
            return pa.contains(tb, Ra, ta) or pb.contains(ta, Rb, tb)
        return False

    def _distance_geom(self, pi: int, R: np.ndarray, t: np.ndarray, o, lb: float) -> float:
        """Lower bound (exact for boxes) on the distance of primitive ``pi`` to obstacle ``o``;
        0.0 when they touch. ``lb`` is the cheap bound (containment is impossible when > 0)."""
        self.counter.narrowphase += 1
        p = self._primitives[pi]
        p.dist_obj.setRotation(R)
        p.dist_obj.setTranslation(t)
        d = fcl.distance(p.dist_obj, o.dist_obj, self._dreq, fcl.DistanceResult())
        if d <= 0.0:
            return 0.0
        # Surfaces apart: the shapes are disjoint unless one holds the other, which needs the
        # bounding spheres to overlap. Test against the enclosing polytope the distance used.
        if lb <= 0.0 and (o.contains(t) or p.contains(o.probe, R, t)):
            return 0.0
        return float(d)

    def _distance_ss(self, a: int, Ra: np.ndarray, ta: np.ndarray, b: int, Rb: np.ndarray, tb: np.ndarray,
                     lb: float) -> float:
        """Lower bound on the distance between two robot primitives; 0.0 when they touch."""
        self.counter.narrowphase += 1
        pa, pb = self._primitives[a], self._primitives[b]
        pa.dist_obj.setRotation(Ra)
        pa.dist_obj.setTranslation(ta)
        pb.dist_obj.setRotation(Rb)
        pb.dist_obj.setTranslation(tb)
        d = fcl.distance(pa.dist_obj, pb.dist_obj, self._dreq, fcl.DistanceResult())
        if d <= 0.0:
            return 0.0
        if lb <= 0.0 and (pa.contains(tb, Ra, ta) or pb.contains(ta, Rb, tb)):
            return 0.0
        return float(d)

    # ------------------------------------------------------------------ state checks
    def is_valid(self, q: np.ndarray) -> bool:
        """True if configuration ``q`` ``(dof,)`` is within the joint limits and collision-free."""
        q = self.robot.check_configuration(q)
        return self._valid_one(q)

    def _valid_one(self, q: np.ndarray) -> bool:
        if (q < self.robot.lower).any() or (q > self.robot.upper).any():
            return False
        return bool(self._collision_free(q[None])[0])

    def is_valid_batch(self, q: np.ndarray) -> np.ndarray:
        """Validity ``(N,)`` of configurations ``q`` ``(N, dof)`` (limits and collisions)."""
        q = self.robot.check_configuration(q, batch=True)
        return self._valid_batch(q)

    def in_collision_batch(self, q: np.ndarray) -> np.ndarray:
        """Collision flags ``(N,)`` for configurations ``(N, dof)``, ignoring joint limits."""
        q = self.robot.check_configuration(q, batch=True)
        return ~self._collision_free(q)

    def _valid_batch(self, q: np.ndarray) -> np.ndarray:
        ok = np.all((q >= self.robot.lower) & (q <= self.robot.upper), axis=1)
        if ok.any():
            ok[ok] = self._collision_free(q[ok])
        return ok

    def _collision_free(self, q: np.ndarray) -> np.ndarray:
        n = q.shape[0]
        self.counter.state_checks += n
        rots, centers = self.primitive_poses(q)
        free = np.ones(n, bool)
        cand_o = zip(*np.nonzero(self._obstacle_lower_bounds(centers) <= 0.0)) if self._obstacles else ()
        # FCL's collide is cheap: the sphere bound is enough to pick the self pairs to test
        cand_s = zip(*np.nonzero(self._self_sphere_bounds(centers) <= 0.0)) if self._self_pairs else ()
        for ci, pi, oi in cand_o:
            if free[ci] and self._collide_geom(pi, rots[ci, pi], centers[ci, pi], self._obstacles[oi]):
                free[ci] = False
        for ci, si in cand_s:
            if not free[ci]:
                continue
            a, b = self._self_pairs[si]
            if self._collide_ss(a, rots[ci, a], centers[ci, a], b, rots[ci, b], centers[ci, b]):
                free[ci] = False
        return free

    def contacts(self, q: np.ndarray) -> list[Contact]:
        """Every colliding pair at configuration ``q`` ``(dof,)`` (empty when it is
        collision-free; joint limits are not checked): each robot link with each obstacle it
        touches, then each pair of links that touch."""
        q = self.robot.check_configuration(q)
        rots, centers = self.primitive_poses(q)
        names = self.robot.link_names
        found: list[Contact] = []
        seen: set[tuple] = set()
        if self._obstacles:
            lb = self._obstacle_lower_bounds(centers[None])[0]
            for pi, oi in zip(*np.nonzero(lb <= 0.0)):
                key = ("o", self._primitives[pi].link, int(oi))
                if key not in seen and self._collide_geom(pi, rots[pi], centers[pi], self._obstacles[oi]):
                    seen.add(key)
                    found.append(Contact(names[key[1]], obstacle=int(oi),
                                         obstacle_description=describe_obstacle(self.obstacles[oi])))
        if self._self_pairs:
            for si in np.flatnonzero(self._self_sphere_bounds(centers[None])[0] <= 0.0):
                a, b = self._self_pairs[si]
                key = ("s", self._primitives[a].link, self._primitives[b].link)
                if key not in seen and self._collide_ss(a, rots[a], centers[a], b, rots[b], centers[b]):
                    seen.add(key)
                    found.append(Contact(names[key[1]], other_link=names[key[2]]))
        return found

    def clearance(self, q: np.ndarray) -> float:
        """Smallest distance (metres) between the robot and any obstacle or non-adjacent link
        of itself at ``q`` ``(dof,)``; 0.0 when in collision."""
        q = self.robot.check_configuration(q)
        rots, centers = self.primitive_poses(q)
        lb_o = self._obstacle_lower_bounds(centers).reshape(-1)
        lb_s = self._self_lower_bounds(rots, centers)
        d_o, d_s = self._exact_min(rots, centers, lb_o, lb_s)
        return float(min(d_o.min(initial=np.inf), d_s.min(initial=np.inf)))

    def _exact_min(self, rots, centers, lb_o, lb_s):
        d_o, d_s = np.maximum(lb_o, 0.0), np.maximum(lb_s, 0.0)
        best = np.inf
        items = [(lb, 0, k) for k, lb in enumerate(lb_o)] + [(lb, 1, k) for k, lb in enumerate(lb_s)]
        items.sort()
        for lb, which, k in items:
            if lb >= best:
                break
            n_ro = len(lb_o)
            if which == 0:
                d = d_o[k] = self._group_distance(self._group, 0, n_ro, k, rots, centers, lb)
            else:
                d = d_s[k] = self._group_distance(self._group, 0, n_ro, n_ro + k, rots, centers, lb)
            best = min(best, d)
        return d_o, d_s

    # ------------------------------------------------------------------ motion checks
    def is_motion_valid(self, q0: np.ndarray, q1: np.ndarray) -> bool:
        """Certified check of the straight joint-space segment ``q0 -> q1`` (each ``(dof,)``).

        True only if both ends are within the joint limits and every configuration on the
        segment keeps at least :attr:`tolerance` metres of clearance.
        """
        q0 = self.robot.check_configuration(q0, "q0")
        q1 = self.robot.check_configuration(q1, "q1")
        return self._motion_valid(q0, q1)

    def is_motion_valid_batch(self, q0: np.ndarray, q1: np.ndarray) -> np.ndarray:
        """Certified check of ``N`` segments at once: ``q0``, ``q1`` ``(N, dof)`` -> ``(N,)`` bool."""
        q0 = self.robot.check_configuration(q0, "q0", batch=True)
        q1 = self.robot.check_configuration(q1, "q1", batch=True)
        if q0.shape != q1.shape:
            raise InvalidConfigurationError(f"q0 and q1 must have the same shape, got {q0.shape} and {q1.shape}")
        return self._motions_valid(q0, q1)

    def _motion_valid(self, q0: np.ndarray, q1: np.ndarray) -> bool:
        return bool(self._motions_valid(q0[None], q1[None])[0])

    def _motions_valid(self, q0: np.ndarray, q1: np.ndarray, group=None, row_group=None) -> np.ndarray:
        return certify_segments(self, q0, q1, group, row_group)

    def clearance_lower_bound_batch(self, q: np.ndarray) -> np.ndarray:
        """Cheap lower bounds ``(N,)`` on :meth:`clearance` for ``(N, dof)`` configurations (m),
        from bounding spheres and boxes only (no FCL); <= 0 where contact is possible."""
        q = self.robot.check_configuration(q, batch=True)
        rots, centers = self.primitive_poses(q)
        lb = np.full(len(q), np.inf)
        if self._obstacles:
            lb = np.minimum(lb, self._obstacle_lower_bounds(centers).reshape(len(q), -1).min(axis=1))
        if self._self_pairs:
            lb = np.minimum(lb, self._self_lower_bounds(rots, centers).min(axis=1))
        return lb

    def _group_distance(self, group: ObstacleGroup, g: int, n_ro: int, k: int, rots: np.ndarray,
                        centers: np.ndarray, lb: float) -> float:
        """Distance lower bound of pair ``k`` for a row whose obstacles are ``group``'s set ``g``."""
        if k < n_ro:
            pi, oi = divmod(k, group.n_obstacles)
            if oi >= len(group.geoms[g]):  # padding of a world with fewer obstacles
                return np.inf
            return self._distance_geom(pi, rots[pi], centers[pi], group.geoms[g][oi], lb)
        a, b = self._self_pairs[k - n_ro]
        return self._distance_ss(a, rots[a], centers[a], b, rots[b], centers[b], lb)

    def is_motion_valid_sampled(self, q0: np.ndarray, q1: np.ndarray, resolution: float = 0.001) -> bool:
        """Baseline motion check: state checks at joint-space spacing ``resolution`` (L2, rad).

        Misses collisions between samples; use :meth:`is_motion_valid` for a guarantee.
        """
        q0 = self.robot.check_configuration(q0, "q0")
        q1 = self.robot.check_configuration(q1, "q1")
        return bool(np.all(self._valid_batch(interpolate(q0, q1, resolution))))

    def path_is_valid(self, path: np.ndarray, *, certified: bool = True, resolution: float = 0.0005) -> bool:
        """Check every segment of a ``(T, dof)`` waypoint path.

        With ``certified=True`` each segment goes through :meth:`is_motion_valid`; otherwise
        it is sampled densely at ``resolution`` (an independent re-check).
        """
        path = self.robot.check_configuration(path, "path", batch=True)
        if len(path) == 1:
            return bool(self._valid_batch(path)[0])
        for a, b in zip(path[:-1], path[1:]):
            ok = self._motion_valid(a, b) if certified else bool(np.all(self._valid_batch(interpolate(a, b, resolution))))
            if not ok:
                return False
        return True

    def first_invalid_segment(self, path: np.ndarray) -> int:
        """Index of the first segment of ``path`` ``(T, dof)`` that fails the certified check,
        or -1 if all pass."""
        path = self.robot.check_configuration(path, "path", batch=True)
        for i, (a, b) in enumerate(zip(path[:-1], path[1:])):
            if not self._motion_valid(a, b):
                return i
        return -1

    def with_obstacles(self, obstacles: Sequence[Obstacle] | None) -> CollisionWorld:
        """A new world with the same robot and settings but other obstacles."""
        world = CollisionWorld.__new__(CollisionWorld)
        world.__dict__.update(self.__dict__)
        world.counter = CheckCounter()
        world.obstacles = as_obstacles(obstacles)
        world._obstacles = [build_obstacle(o) for o in world.obstacles]
        world._primitives = [p.copy() for p in self._primitives]
        world._prepare_arrays()
        return world


def interpolate(q0: np.ndarray, q1: np.ndarray, resolution: float) -> np.ndarray:
    """Points ``(K, dof)`` from ``q0`` to ``q1`` inclusive, spaced at most ``resolution`` apart (L2)."""
    length = float(np.linalg.norm(q1 - q0))
    k = max(int(np.ceil(length / resolution)), 1)
    s = np.linspace(0.0, 1.0, k + 1)[:, None]
    return q0 + s * (q1 - q0)

