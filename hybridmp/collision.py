"""Collision world on python-fcl: robot links from the URDF collision tags plus obstacles.

State checks use FCL's collision test after a numpy broad phase (bounding spheres of the robot's
primitives against each obstacle's exact box distance), so only pairs that may touch reach FCL.

Motion checks are *certified*: :meth:`CollisionWorld.is_motion_valid` accepts a straight
joint-space segment only if every configuration on it (not just samples) keeps at least
``tolerance`` metres of clearance. It uses conservative advancement: at a configuration with
clearance ``d`` to some pair, no point of the robot can move by more than ``d`` before the
segment parameter advances by ``d / M``, where ``M`` bounds how far any point of the pair moves
per unit of the segment (sum over joints of the joint's travel times the largest distance from
the joint axis to the primitive). Each step is therefore provably free.

Two backends give the same answers: worlds whose obstacles are all boxes use the compiled core
(:mod:`hybridmp.collision_kernels`: separating axes and GJK in numba, a few microseconds a
check); a world with a mesh obstacle uses FCL (:mod:`hybridmp.fcl_backend` on the shapes of
:mod:`hybridmp.collision_geometry`) and the numpy certifier of :mod:`hybridmp.motion_check`.
``backend="fcl"`` forces the FCL path (the reference the tests compare against).
"""

from __future__ import annotations

import logging
import os
from collections.abc import Sequence

import numpy as np

from . import collision_kernels as ck
from .collision_geometry import build_robot_primitives
from .collision_tables import PairTable, build_pair_table, obstacle_rows, stack_obstacle_rows
from .contacts import CheckCounter, Contact
from .errors import InvalidConfigurationError, InvalidObstacleError, InvalidOptionError
from .fcl_backend import FCLBackend
from .geometry import Obstacle, as_obstacles
from .motion_check import ObstacleGroup
from .robot import RobotModel

log = logging.getLogger(__name__)

DEFAULT_TOLERANCE = 1e-5
"""Clearance (metres) below which the certified motion check reports a collision."""

MAX_MOTION_ITERATIONS = 20_000
"""Advancement steps after which a motion check gives up and rejects the segment."""

BACKENDS = ("auto", "compiled", "fcl")
"""``auto``: the compiled core when every obstacle is a box, else FCL."""

BACKEND_ENV = "HYBRIDMP_COLLISION_BACKEND"
"""Environment variable read when ``backend`` is left out (e.g. ``fcl`` to time a whole trainer
or planner run on the FCL path for a before/after comparison); unset means ``auto``."""

_warm = [False]


def _warm_up(world: CollisionWorld) -> None:
    """Load (or, the first time after an install, compile) the compiled core's entry points
    once per process, saying so when it takes a while."""
    if _warm[0]:
        return
    import time

    t0 = time.perf_counter()
    q = np.ascontiguousarray(0.5 * (world.robot.lower + world.robot.upper))
    counts = np.zeros(4, np.int64)
    ft, it = world.pair_table.ft, world.pair_table.it
    ck.state_code(q, ft, it, world._ob, world._n_ob, world.tolerance, True, counts)
    ck.state_codes(q[None], ft, it, world._ob_sets, world._ob_counts, np.zeros(1, np.int64), world.tolerance,
                   True, counts)
    ck.certify_one(q, q, ft, it, world._ob, world._n_ob, world.tolerance, 10, counts)
    ck.certify_batch(q[None], q[None], ft, it, world._ob_sets, world._ob_counts, np.zeros(1, np.int64),
                     world.tolerance, 10, counts)
    ck.all_finite(q)
    _warm[0] = True
    took = time.perf_counter() - t0
    if took > 2.0:
        log.info("compiled the collision core in %.0f s (numba; cached for later runs)", took)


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
        backend: ``"auto"`` (the compiled core when every obstacle is a box, else FCL),
            ``"compiled"`` (refuses mesh obstacles) or ``"fcl"`` (python-fcl for every check).
            Left out: the :data:`BACKEND_ENV` environment variable, else ``"auto"``.

    Raises:
        InvalidObstacleError: an obstacle is degenerate or of an unknown type, or
            ``backend="compiled"`` with a mesh obstacle.
        InvalidOptionError: a bad ``tolerance`` or ``backend``.
    """

    def __init__(
        self,
        robot: RobotModel,
        obstacles: Sequence[Obstacle] | None = None,
        *,
        self_collision: bool = True,
        tolerance: float = DEFAULT_TOLERANCE,
        disabled_pairs: Sequence[tuple[str, str]] = (),
        backend: str | None = None,
    ) -> None:
        if backend is None:
            backend = os.environ.get(BACKEND_ENV, "auto")
        if backend not in BACKENDS:
            raise InvalidOptionError(f"backend must be one of {BACKENDS}, got {backend!r}")
        ok = isinstance(tolerance, (int, float, np.integer, np.floating)) and not isinstance(tolerance, bool)
        if not (ok and np.isfinite(tolerance) and tolerance > 0):
            raise InvalidOptionError(f"tolerance (the clearance the motion check demands, m) must be a positive "
                                     f"number, got {tolerance!r}")
        self.robot = robot
        self.tolerance = float(tolerance)
        self.max_motion_iterations = MAX_MOTION_ITERATIONS
        self.counter = CheckCounter()
        self._backend_choice = backend
        self._prim_source = build_robot_primitives(robot)
        self._owns_primitives = True  # worlds made from this one copy its FCL objects
        self._self_pairs = self._build_self_pairs(self_collision, disabled_pairs)
        self._prepare_arrays()
        self._set_obstacles(obstacles)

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
        prims = self._prim_source
        for i, p in enumerate(prims):
            for j in range(i + 1, len(prims)):
                q = prims[j]
                ga, gb = group[p.link], group[q.link]
                if ga == gb or (min(ga, gb), max(ga, gb)) in adjacent:
                    continue
                if (min(p.link, q.link), max(p.link, q.link)) in skip:
                    continue
                pairs.append((i, j))
        return pairs

    def _prepare_arrays(self) -> None:
        robot = self.robot
        prims = self._prim_source
        P = len(prims)
        self._prim_link = np.array([p.link for p in prims])
        self._prim_local_t = np.array([p.local_t for p in prims])
        self._prim_local_R = np.array([p.local_R for p in prims])
        self._prim_local = np.zeros((P, 4, 4))
        self._prim_local[:, :3, :3] = self._prim_local_R
        self._prim_local[:, :3, 3] = self._prim_local_t
        self._prim_local[:, 3, 3] = 1.0
        # Motion rates, self pairs and the compiled core's tables (shared by with_obstacles).
        self._table = build_pair_table(robot, prims, self._self_pairs)

    def _set_obstacles(self, obstacles: Sequence[Obstacle] | None) -> None:
        self.obstacles: tuple[Obstacle, ...] = as_obstacles(obstacles)
        # FCL objects are built on first use: a compiled world needs them only for contacts,
        # clearance and the rare pair the compiled core leaves undecided.
        self._fcl = FCLBackend(self.robot, self._prim_source, own_primitives=self._owns_primitives,
                               self_pairs=self._self_pairs, table=self._table, obstacles=self.obstacles,
                               poses=self.primitive_poses, counter=self.counter)
        rows = obstacle_rows(self.obstacles) if self._backend_choice != "fcl" else None
        if self._backend_choice == "compiled" and rows is None:
            raise InvalidObstacleError("backend='compiled' handles box obstacles only; this world has a mesh "
                                       "obstacle (use backend='auto' or 'fcl')")
        self._compiled = rows is not None
        if self._compiled:
            self._ob_sets, self._ob_counts = stack_obstacle_rows([rows])
            self._ob = self._ob_sets[0]
            self._n_ob = int(self._ob_counts[0])
            _warm_up(self)
        else:
            self._fcl.geoms  # noqa: B018 - build (and so check) the FCL objects now

    # ------------------------------------------------------------------ geometry helpers
    @property
    def backend(self) -> str:
        """``"compiled"`` or ``"fcl"``: which path this world's checks take."""
        return "compiled" if self._compiled else "fcl"

    @property
    def pair_table(self) -> PairTable:
        """The robot's pairs and motion rates (shared by worlds made with :meth:`with_obstacles`)."""
        return self._table

    @property
    def n_primitives(self) -> int:
        """Number of collision primitives on the robot."""
        return len(self._prim_source)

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
                for p in self._prim_source]

    # ------------------------------------------------------------------ state checks
    def _as_config(self, q, what: str = "configuration") -> np.ndarray:
        """``q`` as a ``(dof,)`` float array; plain float arrays of the right shape pass without
        a copy (the compiled core itself rejects NaN and inf)."""
        if type(q) is np.ndarray and q.dtype == np.float64 and q.shape == (self.robot.dof,):
            return q
        return self.robot.check_configuration(q, what)

    def _checked_finite(self, q, what: str) -> np.ndarray:
        q = self._as_config(q, what)
        if not ck.all_finite(q):
            self.robot.check_configuration(q, what)  # raises with the standard message
        return q

    def is_valid(self, q: np.ndarray) -> bool:
        """True if configuration ``q`` ``(dof,)`` is within the joint limits and collision-free.

        Raises:
            InvalidConfigurationError: ``q`` has the wrong shape or holds NaN or inf.
        """
        if not self._compiled:
            return self._valid_one(self.robot.check_configuration(q))
        q = self._as_config(q)
        code = ck.state_code(q, self._table.ft, self._table.it, self._ob, self._n_ob, self.tolerance, True,
                             self.counter.counts)
        if code == ck.NOT_FINITE:
            self.robot.check_configuration(q)  # raises with the standard message
        return code == ck.FREE or (code == ck.UNDECIDED and bool(self._fcl.free(q[None])[0]))

    def state_validator(self):
        """A function ``q (dof,) float64 array -> bool`` for a search's inner loop: the same
        answer as :meth:`is_valid` without its input checks (``q`` must be a finite float array
        of shape ``(dof,)``; the caller owns that)."""
        if not self._compiled:
            return self._valid_one
        ft, it, ob, n_ob, tol, counts = (self._table.ft, self._table.it, self._ob, self._n_ob, self.tolerance,
                                         self.counter.counts)
        fcl_free, code_of, free, undecided = self._fcl.free, ck.state_code, ck.FREE, ck.UNDECIDED

        def valid(q: np.ndarray) -> bool:
            code = code_of(q, ft, it, ob, n_ob, tol, True, counts)
            return code == free or (code == undecided and bool(fcl_free(q[None])[0]))

        return valid

    def motion_validator(self):
        """A function ``(q0, q1) -> bool`` (``(dof,)`` float arrays) for a search's inner loop:
        :meth:`is_motion_valid` without its input checks."""
        if not self._compiled:
            return self._motion_valid
        ft, it, ob, n_ob, tol = self._table.ft, self._table.it, self._ob, self._n_ob, self.tolerance
        counts, certify, cap = self.counter.counts, ck.certify_one, self.max_motion_iterations

        def valid(q0: np.ndarray, q1: np.ndarray) -> bool:
            return certify(q0, q1, ft, it, ob, n_ob, tol, cap, counts)

        return valid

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
        if self._compiled:
            return self._compiled_free(q, check_limits=True)
        ok = np.all((q >= self.robot.lower) & (q <= self.robot.upper), axis=1)
        if ok.any():
            ok[ok] = self._collision_free(q[ok])
        return ok

    def _compiled_free(self, q: np.ndarray, *, check_limits: bool) -> np.ndarray:
        codes = ck.state_codes(q, self._table.ft, self._table.it, self._ob_sets, self._ob_counts,
                               np.zeros(len(q), np.int64), self.tolerance, check_limits, self.counter.counts)
        free = codes == ck.FREE
        undecided = np.flatnonzero(codes == ck.UNDECIDED)
        if len(undecided):
            free[undecided] = self._fcl.free(q[undecided])
        return free

    def _collision_free(self, q: np.ndarray) -> np.ndarray:
        if self._compiled:
            return self._compiled_free(q, check_limits=False)
        self.counter.state_checks += q.shape[0]
        return self._fcl.free(q)

    def contacts(self, q: np.ndarray) -> list[Contact]:
        """Every colliding pair at configuration ``q`` ``(dof,)`` (empty when it is
        collision-free; joint limits are not checked): each robot link with each obstacle it
        touches, then each pair of links that touch."""
        return self._fcl.contacts(self.robot.check_configuration(q))

    def clearance(self, q: np.ndarray) -> float:
        """Smallest distance (metres) between the robot and any obstacle or non-adjacent link
        of itself at ``q`` ``(dof,)``; 0.0 when in collision."""
        return self._fcl.clearance(self.robot.check_configuration(q))

    # ------------------------------------------------------------------ motion checks
    def is_motion_valid(self, q0: np.ndarray, q1: np.ndarray) -> bool:
        """Certified check of the straight joint-space segment ``q0 -> q1`` (each ``(dof,)``).

        True only if both ends are within the joint limits and every configuration on the
        segment keeps at least :attr:`tolerance` metres of clearance.
        """
        return self._motion_valid(self._checked_finite(q0, "q0"), self._checked_finite(q1, "q1"))

    def is_motion_valid_batch(self, q0: np.ndarray, q1: np.ndarray) -> np.ndarray:
        """Certified check of ``N`` segments at once: ``q0``, ``q1`` ``(N, dof)`` -> ``(N,)`` bool."""
        q0 = self.robot.check_configuration(q0, "q0", batch=True)
        q1 = self.robot.check_configuration(q1, "q1", batch=True)
        if q0.shape != q1.shape:
            raise InvalidConfigurationError(f"q0 and q1 must have the same shape, got {q0.shape} and {q1.shape}")
        return self._motions_valid(q0, q1)

    def _motion_valid(self, q0: np.ndarray, q1: np.ndarray) -> bool:
        if self._compiled:
            return ck.certify_one(q0, q1, self._table.ft, self._table.it, self._ob, self._n_ob, self.tolerance,
                                  self.max_motion_iterations, self.counter.counts)
        return bool(self._motions_valid(q0[None], q1[None])[0])

    def _motions_valid(self, q0: np.ndarray, q1: np.ndarray) -> np.ndarray:
        if self._compiled:
            return ck.certify_batch(q0, q1, self._table.ft, self._table.it, self._ob_sets, self._ob_counts,
                                    np.zeros(len(q0), np.int64), self.tolerance, self.max_motion_iterations,
                                    self.counter.counts)
        return self._fcl_certify(q0, q1, self._fcl.group, np.zeros(len(q0), int))

    def _fcl_certify(self, q0: np.ndarray, q1: np.ndarray, group: ObstacleGroup, row_group: np.ndarray) -> np.ndarray:
        return self._fcl.certify(q0, q1, group, row_group, tolerance=self.tolerance,
                                 max_probes=self.max_motion_iterations)

    def clearance_lower_bound_batch(self, q: np.ndarray) -> np.ndarray:
        """Cheap lower bounds ``(N,)`` on :meth:`clearance` for ``(N, dof)`` configurations (m),
        from bounding spheres and boxes only (no FCL); <= 0 where contact is possible."""
        q = self.robot.check_configuration(q, batch=True)
        if self._compiled:
            return ck.clearance_lower_bounds(q, self._table.ft, self._table.it, self._ob, self._n_ob)
        return self._fcl.clearance_lower_bounds(q)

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
        return self._derived(obstacles, self._backend_choice)

    def with_backend(self, backend: str) -> CollisionWorld:
        """A new world with the same robot, obstacles and settings on another backend
        (``"auto"``, ``"compiled"`` or ``"fcl"``)."""
        if backend not in BACKENDS:
            raise InvalidOptionError(f"backend must be one of {BACKENDS}, got {backend!r}")
        return self._derived(self.obstacles, backend)

    def _derived(self, obstacles: Sequence[Obstacle] | None, backend: str) -> CollisionWorld:
        """A world sharing this one's robot tables, with its own counter, FCL objects and obstacles."""
        world = CollisionWorld.__new__(CollisionWorld)
        world.__dict__.update(self.__dict__)
        world.counter = CheckCounter()
        world._backend_choice = backend
        world._owns_primitives = False
        world._set_obstacles(obstacles)
        return world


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
            if w.robot is not base.robot or w.pair_table is not base.pair_table or w.tolerance != base.tolerance:
                raise InvalidObstacleError("WorldGroup worlds must share one robot, self pairs and tolerance "
                                           "(build them with CollisionWorld.with_obstacles)")
        self.worlds = worlds
        self._compiled = all(w.backend == "compiled" for w in worlds)
        if self._compiled:
            self._ob_sets, self._ob_counts = stack_obstacle_rows([obstacle_rows(w.obstacles) for w in worlds])
        else:
            self._group = ObstacleGroup([w._fcl.geoms for w in worlds])

    def __len__(self) -> int:
        return len(self.worlds)

    def is_motion_valid_batch(self, world_index: np.ndarray, q0: np.ndarray, q1: np.ndarray) -> np.ndarray:
        """Certified checks of segments ``q0 -> q1`` ``(N, dof)``, row ``i`` in world
        ``world_index[i]``; same result as each world's :meth:`CollisionWorld.is_motion_valid_batch`."""
        base = self.worlds[0]
        q0 = base.robot.check_configuration(q0, "q0", batch=True)
        q1 = base.robot.check_configuration(q1, "q1", batch=True)
        world_index = np.asarray(world_index, np.int64).reshape(-1)
        if q0.shape != q1.shape or len(world_index) != len(q0):
            raise InvalidConfigurationError("q0, q1 and world_index must describe the same number of segments")
        if np.any(world_index < 0) or np.any(world_index >= len(self.worlds)):
            raise InvalidConfigurationError(f"world_index must be in [0, {len(self.worlds)})")
        if self._compiled:
            return ck.certify_batch(q0, q1, base.pair_table.ft, base.pair_table.it, self._ob_sets, self._ob_counts,
                                    world_index, base.tolerance, base.max_motion_iterations, base.counter.counts)
        return base._fcl_certify(q0, q1, self._group, world_index)


def interpolate(q0: np.ndarray, q1: np.ndarray, resolution: float) -> np.ndarray:
    """Points ``(K, dof)`` from ``q0`` to ``q1`` inclusive, spaced at most ``resolution`` apart (L2)."""
    length = float(np.linalg.norm(q1 - q0))
    k = max(int(np.ceil(length / resolution)), 1)
    s = np.linspace(0.0, 1.0, k + 1)[:, None]
    return q0 + s * (q1 - q0)

