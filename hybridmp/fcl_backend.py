"""The FCL path of a collision world: python-fcl's narrow phase on the robot's primitives and
the world's obstacles, behind a numpy broad phase.

:class:`FCLBackend` answers what :class:`hybridmp.collision.CollisionWorld` asks of FCL: every
check of a world with a mesh obstacle (or ``backend="fcl"``), the rare pair the compiled core
leaves undecided, the colliding pairs (:meth:`FCLBackend.contacts`), the exact clearance, and
the pair distances of the numpy certifier (:func:`hybridmp.motion_check.certify_segments`). Its
FCL objects are built on first use: a world on the compiled core seldom needs them.

Containment: FCL's primitives (boxes, cylinders, spheres) report a shape inside another as a
collision; mesh-based shapes see only surfaces, so where one is involved the pair is also
tested for one shape holding the other (a probe point inside it).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import fcl
import numpy as np

from .collision_geometry import build_obstacle
from .collision_tables import PairTable
from .contacts import CheckCounter, Contact, describe_obstacle
from .geometry import Box, Obstacle
from .motion_check import ObstacleGroup, certify_segments, self_lower_bounds
from .robot import RobotModel

Poses = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]
"""Configurations ``(N, dof)`` (or ``(dof,)``) -> primitive rotations ``(N, P, 3, 3)`` and
centres ``(N, P, 3)`` (:meth:`hybridmp.collision.CollisionWorld.primitive_poses`)."""


class FCLBackend:
    """FCL checks of one robot's primitives against one set of obstacles.

    Args:
        robot: the robot (joint limits for the certifier; link names for contacts).
        primitives: the robot's primitives (:func:`hybridmp.collision_geometry.build_robot_primitives`).
        own_primitives: use ``primitives``' FCL objects directly (the world that built them);
            False: copy them on first use (FCL objects are posed in place, so worlds sharing
            the robot's primitives each pose their own copies).
        self_pairs: primitive index pairs tested for self-collision.
        table: the robot's pair table (bounding radii, motion rates).
        obstacles: the world's obstacles.
        poses: the world's forward kinematics of the primitives (see :data:`Poses`).
        counter: the world's counter (narrow-phase calls are counted there).
    """

    def __init__(self, robot: RobotModel, primitives: list, *, own_primitives: bool,
                 self_pairs: Sequence[tuple[int, int]], table: PairTable, obstacles: tuple[Obstacle, ...],
                 poses: Poses, counter: CheckCounter) -> None:
        self.robot = robot
        self.self_pairs = list(self_pairs)
        self.table = table
        self.obstacles = obstacles
        self.poses = poses
        self.counter = counter
        self._source = primitives
        self._own = primitives if own_primitives else None
        self._geoms: list | None = None
        self._group: ObstacleGroup | None = None
        self._creq = fcl.CollisionRequest()
        self._dreq = fcl.DistanceRequest()

    # ------------------------------------------------------------------ FCL objects
    @property
    def geoms(self) -> list:
        """FCL objects of the obstacles (built, and so checked, on first use)."""
        if self._geoms is None:
            self._geoms = [build_obstacle(o) for o in self.obstacles]
        return self._geoms

    @property
    def group(self) -> ObstacleGroup:
        """The obstacles as the certifier's one-world :class:`ObstacleGroup`."""
        if self._group is None:
            self._group = ObstacleGroup([self.geoms])
        return self._group

    @property
    def primitives(self) -> list:
        """The robot primitives with this backend's own FCL objects."""
        if self._own is None:
            self._own = [p.copy() for p in self._source]
        return self._own

    # ------------------------------------------------------------------ bounds
    def obstacle_lower_bounds(self, centers: np.ndarray) -> np.ndarray:
        """Lower bounds ``(N, P, O)`` on the distance between each primitive and each obstacle."""
        return self.group.lower_bounds(centers, self.table.prim_radius)

    def self_sphere_bounds(self, centers: np.ndarray) -> np.ndarray:
        """Cheapest lower bounds ``(N, S)`` for self pairs: centre distance minus both radii."""
        t = self.table
        diff = centers[..., t.self_a, :] - centers[..., t.self_b, :]
        radii = t.prim_radius[t.self_a] + t.prim_radius[t.self_b]
        return np.sqrt(np.einsum("...k,...k->...", diff, diff)) - radii

    def self_lower_bounds(self, rots: np.ndarray, centers: np.ndarray) -> np.ndarray:
        """Lower bounds ``(N, S)`` on the distance between the primitives of each self pair."""
        return self_lower_bounds(self.table, rots, centers)

    # ------------------------------------------------------------------ narrow phase
    def collide_obstacle(self, pi: int, R: np.ndarray, t: np.ndarray, o) -> bool:
        """Exact collision test of robot primitive ``pi`` at ``(R, t)`` against obstacle object ``o``."""
        self.counter.narrowphase += 1
        p = self.primitives[pi]
        p.obj.setRotation(R)
        p.obj.setTranslation(t)
        if fcl.collide(p.obj, o.obj, self._creq, fcl.CollisionResult()) > 0:
            return True
        if p.kind == "mesh" or not isinstance(o.source, Box):
            return o.contains(t) or p.contains(o.probe, R, t)
        return False

    def collide_self(self, a: int, Ra: np.ndarray, ta: np.ndarray, b: int, Rb: np.ndarray, tb: np.ndarray) -> bool:
        """Exact collision test of two robot primitives."""
        self.counter.narrowphase += 1
        pa, pb = self.primitives[a], self.primitives[b]
        pa.obj.setRotation(Ra)
        pa.obj.setTranslation(ta)
        pb.obj.setRotation(Rb)
        pb.obj.setTranslation(tb)
        if fcl.collide(pa.obj, pb.obj, self._creq, fcl.CollisionResult()) > 0:
            return True
        if pa.kind == "mesh" or pb.kind == "mesh":
            return pa.contains(tb, Ra, ta) or pb.contains(ta, Rb, tb)
        return False

    def distance_obstacle(self, pi: int, R: np.ndarray, t: np.ndarray, o, lb: float) -> float:
        """Lower bound (exact for boxes) on the distance of primitive ``pi`` to obstacle object
        ``o``; 0.0 when they touch. ``lb`` is the cheap bound (containment is impossible when > 0)."""
        self.counter.narrowphase += 1
        p = self.primitives[pi]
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

    def distance_self(self, a: int, Ra: np.ndarray, ta: np.ndarray, b: int, Rb: np.ndarray, tb: np.ndarray,
                      lb: float) -> float:
        """Lower bound on the distance between two robot primitives; 0.0 when they touch."""
        self.counter.narrowphase += 1
        pa, pb = self.primitives[a], self.primitives[b]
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

    def pair_distance(self, group: ObstacleGroup, g: int, n_ro: int, k: int, rots: np.ndarray,
                      centers: np.ndarray, lb: float) -> float:
        """Distance lower bound of pair ``k`` (robot-obstacle pairs first, ``n_ro`` of them,
        then the self pairs) for a row whose obstacles are ``group``'s set ``g``."""
        if k < n_ro:
            pi, oi = divmod(k, group.n_obstacles)
            if oi >= len(group.geoms[g]):  # padding of a world with fewer obstacles
                return np.inf
            return self.distance_obstacle(pi, rots[pi], centers[pi], group.geoms[g][oi], lb)
        a, b = self.self_pairs[k - n_ro]
        return self.distance_self(a, rots[a], centers[a], b, rots[b], centers[b], lb)

    # ------------------------------------------------------------------ checks
    def free(self, q: np.ndarray) -> np.ndarray:
        """Collision-freeness ``(N,)`` of configurations ``(N, dof)`` (joint limits not checked)."""
        n = q.shape[0]
        rots, centers = self.poses(q)
        free = np.ones(n, bool)
        geoms = self.geoms
        cand_o = zip(*np.nonzero(self.obstacle_lower_bounds(centers) <= 0.0)) if geoms else ()
        # FCL's collide is cheap: the sphere bound is enough to pick the self pairs to test
        cand_s = zip(*np.nonzero(self.self_sphere_bounds(centers) <= 0.0)) if self.self_pairs else ()
        for ci, pi, oi in cand_o:
            if free[ci] and self.collide_obstacle(pi, rots[ci, pi], centers[ci, pi], geoms[oi]):
                free[ci] = False
        for ci, si in cand_s:
            if not free[ci]:
                continue
            a, b = self.self_pairs[si]
            if self.collide_self(a, rots[ci, a], centers[ci, a], b, rots[ci, b], centers[ci, b]):
                free[ci] = False
        return free

    def contacts(self, q: np.ndarray) -> list[Contact]:
        """Every colliding pair at a checked configuration ``q`` ``(dof,)``: each robot link with
        each obstacle it touches, then each pair of links that touch."""
        rots, centers = self.poses(q)
        names = self.robot.link_names
        prims = self.primitives
        found: list[Contact] = []
        seen: set[tuple] = set()
        if self.geoms:
            lb = self.obstacle_lower_bounds(centers[None])[0]
            for pi, oi in zip(*np.nonzero(lb <= 0.0)):
                key = ("o", prims[pi].link, int(oi))
                if key not in seen and self.collide_obstacle(pi, rots[pi], centers[pi], self.geoms[oi]):
                    seen.add(key)
                    found.append(Contact(names[key[1]], obstacle=int(oi),
                                         obstacle_description=describe_obstacle(self.obstacles[oi])))
        if self.self_pairs:
            for si in np.flatnonzero(self.self_sphere_bounds(centers[None])[0] <= 0.0):
                a, b = self.self_pairs[si]
                key = ("s", prims[a].link, prims[b].link)
                if key not in seen and self.collide_self(a, rots[a], centers[a], b, rots[b], centers[b]):
                    seen.add(key)
                    found.append(Contact(names[key[1]], other_link=names[key[2]]))
        return found

    def clearance(self, q: np.ndarray) -> float:
        """Smallest distance (m) between the robot and any obstacle or self-pair partner at a
        checked configuration ``q`` ``(dof,)``; 0.0 when in collision. Pairs are measured in
        order of their cheap lower bounds, stopping once no bound can beat the best so far."""
        rots, centers = self.poses(q)
        lb_o = self.obstacle_lower_bounds(centers).reshape(-1)
        lb_s = self.self_lower_bounds(rots, centers)
        n_ro = len(lb_o)
        best = np.inf
        for lb, k in sorted([(lb, k) for k, lb in enumerate(lb_o)] + [(lb, n_ro + k) for k, lb in enumerate(lb_s)]):
            if lb >= best:
                break
            best = min(best, self.pair_distance(self.group, 0, n_ro, k, rots, centers, lb))
        return float(best)

    def certify(self, q0: np.ndarray, q1: np.ndarray, group: ObstacleGroup, row_group: np.ndarray, *,
                tolerance: float, max_probes: int) -> np.ndarray:
        """The certified motion check ``(N,)`` of segments ``q0 -> q1`` ``(N, dof)``, row ``i``
        among ``group``'s obstacle set ``row_group[i]`` (:func:`hybridmp.motion_check.certify_segments`)."""
        n_ro = group.n_obstacles * len(self._source)

        def distance(g, k, rots, centers, lb):
            return self.pair_distance(group, g, n_ro, k, rots, centers, lb)

        return certify_segments(self.table, q0, q1, lower=self.robot.lower, upper=self.robot.upper,
                                poses=self.poses, group=group, row_group=row_group, distance=distance,
                                tolerance=tolerance, max_probes=max_probes, counter=self.counter)

    def clearance_lower_bounds(self, q: np.ndarray) -> np.ndarray:
        """Cheap lower bounds ``(N,)`` on the clearance of configurations ``(N, dof)`` (m), from
        bounding spheres and boxes only (no narrow phase); <= 0 where contact is possible."""
        rots, centers = self.poses(q)
        lb = np.full(len(q), np.inf)
        if self.geoms:
            lb = np.minimum(lb, self.obstacle_lower_bounds(centers).reshape(len(q), -1).min(axis=1))
        if self.self_pairs:
            lb = np.minimum(lb, self.self_lower_bounds(rots, centers).min(axis=1))
        return lb


__all__ = ["FCLBackend"]
