"""The :class:`Planner` façade: checks the query, plans, re-validates, reports a :class:`PlanResult`."""

from __future__ import annotations

import logging
import math
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from .collision import DEFAULT_TOLERANCE, CollisionWorld, interpolate
from .errors import (
    CollisionError,
    InvalidConfigurationError,
    InvalidOptionError,
    JointLimitError,
    UnreachableGoalError,
)
from .geometry import Obstacle, as_obstacles
from .goals import EndEffectorGoal
from .ik import IKOptions, goal_configurations, solve_ik
from .ompl_planner import OMPLOptions, OMPLPlanner, ompl_seed
from .robot import RobotModel, resolve_robot

log = logging.getLogger(__name__)

SOURCES = ("ompl", "nmp", "trivial", "none")


@dataclass
class PlanResult:
    """Outcome of :meth:`Planner.plan`.

    A successful path is certified collision-free along every segment (continuously, with
    :attr:`CollisionWorld.tolerance` clearance), stays within the joint limits, starts exactly
    at the start and ends at the goal configuration or within the end-effector goal tolerance.
    """

    success: bool
    """True if :attr:`path` solves the query."""
    path: np.ndarray
    """``(T, dof)`` joint-space waypoints (rad); ``(0, dof)`` on failure."""
    source: str
    """Who produced the path: ``"ompl"`` (an OMPL planner), ``"nmp"`` (the neural planner, not
    yet in this version), ``"trivial"`` (the start already satisfies the goal: a one-waypoint
    path) or ``"none"`` (failure)."""
    reason: str = ""
    """Why planning failed, in plain words (empty on success), e.g. ``"no collision-free path
    found within the time limit (4.9 s of search); the closest it got was the end effector
    0.12 m from the goal point (OMPL rrtconnect, timeout 5 s)"``."""
    time_total: float = 0.0
    """Wall-clock seconds of the whole call."""
    time_nmp: float = 0.0
    """Seconds spent in the neural planner (0 when not used)."""
    time_ompl: float = 0.0
    """Seconds spent in OMPL (solve + simplify)."""
    time_validation: float = 0.0
    """Seconds spent checking inputs, solving IK and re-validating the path."""
    state_checks: int = 0
    """Configurations collision-checked during the call."""
    motion_checks: int = 0
    """Segments checked by the certified motion check during the call."""
    narrowphase_checks: int = 0
    """Primitive pairs handed to FCL during the call."""
    goal_config: np.ndarray | None = None
    """The final configuration ``(dof,)`` of a successful path."""
    extra: dict = field(default_factory=dict)
    """Backend details: ``"planner"`` (the OMPL planner's name), ``"ompl_status"`` (OMPL's own
    status, e.g. ``"Exact solution"``, ``"Approximate solution"``, ``"Timeout"``) and, on
    failure, ``"closest_distance"`` (how near an approximate solution came: metres from the
    goal point for an end-effector goal, rad from the goal configuration otherwise; None when
    OMPL had none)."""

    @property
    def length(self) -> float:
        """Joint-space length of the path (rad, sum of segment L2 norms)."""
        if len(self.path) < 2:
            return 0.0
        return float(np.linalg.norm(np.diff(self.path, axis=0), axis=1).sum())

    def interpolated(self, resolution: float = 0.025) -> np.ndarray:
        """The path resampled so consecutive points are at most ``resolution`` apart (rad)."""
        if not resolution > 0:
            raise InvalidOptionError(f"resolution must be positive, got {resolution}")
        if len(self.path) < 2:
            return self.path.copy()
        pieces = [interpolate(a, b, resolution)[:-1] for a, b in zip(self.path[:-1], self.path[1:])]
        return np.vstack(pieces + [self.path[-1:]])


def _ompl_options(ompl) -> OMPLOptions:
    if ompl is None:
        return OMPLOptions()
    if isinstance(ompl, str):
        return OMPLOptions(planner=ompl)
    if not isinstance(ompl, OMPLOptions):
        raise InvalidOptionError(f"ompl must be an OMPLOptions or a planner name, got {type(ompl).__name__} {ompl!r}")
    return ompl


class Planner:
    """Plan collision-free joint-space paths for one robot.

    Args:
        robot: a bundled robot name (``"widowx"``, ``"planar2"``), a URDF path, or a
            :class:`RobotModel`.
        active_joints, fixed_joints, ee_link, ee_offset, task_axes: robot options (see
            :class:`RobotModel`); for a bundled name they override its defaults.
        ompl: OMPL settings: an :class:`OMPLOptions`, or a planner name as a shorthand
            (``"rrtconnect"``, ``"rrt"``, ``"rrtstar"``, ``"prm"``, ``"bitstar"``).
        ik: IK settings for end-effector goals (:class:`IKOptions`).
        self_collision: test non-adjacent robot links against each other.
        tolerance: clearance (m) the certified motion check demands (> 0).
        seed: a non-negative integer; every :meth:`plan` call seeds the IK generator and OMPL's
            process-wide generator from it, so the same seed, robot, options and inputs give
            the same path whatever was planned before (see :meth:`plan` for the exceptions).

    Example:
        >>> planner = Planner(robot="widowx")
        >>> result = planner.plan(start, EndEffectorGoal((0.2, 0.3)), [Box((0.1, 0, 0.3), (0.05, 0.02, 0.05))])
    """

    def __init__(
        self,
        robot: str | Path | RobotModel = "widowx",
        *,
        active_joints: Sequence[str] | None = None,
        fixed_joints: Mapping[str, float] | None = None,
        ee_link: str | None = None,
        ee_offset: Sequence[float] | None = None,
        task_axes: Sequence[int] | None = None,
        ompl: OMPLOptions | str | None = None,
        ik: IKOptions | None = None,
        self_collision: bool = True,
        tolerance: float = DEFAULT_TOLERANCE,
        seed: int = 0,
    ) -> None:
        self.robot = resolve_robot(robot, active_joints=active_joints, fixed_joints=fixed_joints,
                                   ee_link=ee_link, ee_offset=ee_offset, task_axes=task_axes)
        self.ompl_options = _ompl_options(ompl)
        if ik is None:
            ik = IKOptions()
        elif not isinstance(ik, IKOptions):
            raise InvalidOptionError(f"ik must be an IKOptions, got {type(ik).__name__} {ik!r}")
        self.ik_options = ik
        self._base_world = CollisionWorld(self.robot, (), self_collision=self_collision, tolerance=tolerance)
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
            raise InvalidOptionError(f"seed must be a non-negative integer, got {seed!r}")
        self.seed = int(seed)

    def world(self, obstacles: Sequence[Obstacle] | None = None) -> CollisionWorld:
        """A :class:`CollisionWorld` of this planner's robot with ``obstacles``."""
        return self._base_world.with_obstacles(as_obstacles(obstacles))

    # ------------------------------------------------------------------ checks
    def check_configuration(self, world: CollisionWorld, q, what: str = "start") -> np.ndarray:
        """Validate one configuration: shape, finiteness, joint limits, collisions."""
        q = self.robot.check_configuration(q, what)
        if not self.robot.within_limits(q):
            bad = [f"{n}={v:.4f} not in [{lo:.4f}, {hi:.4f}]"
                   for n, v, lo, hi in zip(self.robot.joint_names, q, self.robot.lower, self.robot.upper)
                   if not lo <= v <= hi]
            raise JointLimitError(f"{what} configuration is outside the joint limits: {', '.join(bad)}")
        if not world.is_valid(q):
            contacts = world.contacts(q)
            raise CollisionError(f"{what} configuration {np.round(q, 4).tolist()} is in collision: "
                                 f"{'; '.join(map(str, contacts)) or 'touching'}", contacts)
        return q

    def goal_configurations(self, world: CollisionWorld, goal: EndEffectorGoal, *,
                            near: np.ndarray | None = None) -> np.ndarray:
        """Valid (collision-free) IK solutions ``(K, dof)`` inside the goal region, nearest to
        ``near`` (the start; joint-space L2) first when given. IK starts from random seeds drawn
        from a generator seeded with :attr:`seed`.

        Raises:
            UnreachableGoalError: no configuration within the joint limits reaches the goal.
            CollisionError: the goal is reachable only through colliding configurations.
        """
        target = np.asarray(goal.position)
        if target.shape != (self.robot.task_dim,):
            raise InvalidConfigurationError(
                f"end-effector goal position must have shape ({self.robot.task_dim},) for {self.robot.name} "
                f"(task axes {self.robot.task_axes}), got {target.shape}")
        valid, reached = goal_configurations(world, goal, np.random.default_rng(self.seed), options=self.ik_options,
                                             max_count=self.ompl_options.goal_samples, near=near)
        if not reached:
            raise UnreachableGoalError(
                f"no configuration within the joint limits of {self.robot.name} puts the end effector at "
                f"{np.round(target, 4).tolist()} (task axes {self.robot.task_axes})")
        if len(valid) == 0:
            raise CollisionError(f"the end-effector goal {np.round(target, 4).tolist()} is reachable only by "
                                 f"configurations in collision ({self._blocked_goal_summary(world, target)})")
        return valid

    def _blocked_goal_summary(self, world: CollisionWorld, target: np.ndarray) -> str:
        """What the IK solutions of a blocked goal collide with, most frequent first."""
        sols = solve_ik(self.robot, target, np.random.default_rng(self.seed), options=self.ik_options)[:16]
        counts = Counter(str(c) for q in sols for c in world.contacts(q))
        if not counts:
            return "every solution found is in collision"
        top = [f"{text} in {n} of {len(sols)}" for text, n in counts.most_common(3)]
        return "of the IK solutions checked: " + "; ".join(top)

    # ------------------------------------------------------------------ planning
    def plan(
        self,
        start: np.ndarray,
        goal: np.ndarray | EndEffectorGoal,
        obstacles: Sequence[Obstacle] | None = None,
        *,
        timeout: float = 5.0,
    ) -> PlanResult:
        """Plan from ``start`` to ``goal`` among ``obstacles``.

        Args:
            start: start configuration ``(dof,)``, rad.
            goal: a goal configuration ``(dof,)`` or an :class:`EndEffectorGoal`.
            obstacles: :class:`Box`, :class:`MeshObstacle` or ``trimesh.Trimesh`` objects.
            timeout: seconds the planner may search (> 0).

        Returns:
            A :class:`PlanResult`; ``success=False`` with a ``reason`` when no path was found
            in time.

        Reproducibility: each call reseeds IK and OMPL from :attr:`seed` (OMPL's generator is
        process-wide, so a call reseeds it for the whole process). A search that stops because
        it found a path (RRTConnect, RRT) returns the same path for the same seed and inputs.
        Neither the search nor the single simplification pass looks at the clock, so a loaded
        machine gives the same path, only later. Not reproducible: RRT* and BIT* (they improve
        their path until the timeout, so the result depends on the machine's speed), PRM (its
        solution is noticed by a second thread), a search that hits the timeout, extra
        simplification time (:attr:`OMPLOptions.max_simplify_time`), plans made from several
        threads at once, and timings.

        Raises:
            InvalidConfigurationError, JointLimitError, CollisionError, UnreachableGoalError,
            InvalidObstacleError, InvalidOptionError: for bad input (all :class:`HybridMPError`).
        """
        t0 = time.perf_counter()
        try:
            timeout = float(timeout)
        except (TypeError, ValueError):
            raise InvalidOptionError(f"timeout must be a number of seconds, got {timeout!r}") from None
        if not (math.isfinite(timeout) and timeout > 0):
            raise InvalidOptionError(f"timeout must be positive and finite, got {timeout}")
        world = self.world(obstacles)
        before = world.counter.snapshot()
        q0 = self.check_configuration(world, start, "start")
        goal_configs = None
        if isinstance(goal, EndEffectorGoal):
            goal_configs = self.goal_configurations(world, goal, near=q0)
            at_goal = goal.distance(self.robot.task_position(q0)) <= goal.tolerance
        else:
            goal = self.check_configuration(world, goal, "goal")
            at_goal = np.array_equal(q0, goal)
        t_checked = time.perf_counter()
        if at_goal:
            return self._result(world, before, t0, True, q0[None], "trivial", time_validation=t_checked - t0)
        remaining = timeout - (t_checked - t0)
        if remaining <= 0:
            return self._result(world, before, t0, False, None, "none",
                                reason=f"the {timeout:g} s timeout was used up by the input checks and IK "
                                       "before the search could start",
                                time_validation=t_checked - t0)
        ompl = OMPLPlanner(world, options=self.ompl_options)
        res = ompl.plan(q0, goal, timeout=remaining, goal_configs=goal_configs, seed=ompl_seed(self.seed))
        extra = {"ompl_status": res.status, "planner": self.ompl_options.planner}
        if not res.success:
            extra["closest_distance"] = res.closest
            reason = f"{res.reason} (OMPL {self.ompl_options.planner}, timeout {timeout:g} s)"
            return self._result(world, before, t0, False, None, "none", reason=reason,
                                time_ompl=res.solve_time + res.simplify_time,
                                time_validation=t_checked - t0 + res.validate_time, extra=extra)
        return self._result(world, before, t0, True, res.path, "ompl",
                            time_ompl=res.solve_time + res.simplify_time,
                            time_validation=t_checked - t0 + res.validate_time, extra=extra)

    def _result(self, world, before, t0, success, path, source, *, reason="", time_ompl=0.0,
                time_validation=0.0, extra=None) -> PlanResult:
        counts = world.counter.since(before)
        dof = self.robot.dof
        path = np.empty((0, dof)) if path is None else np.asarray(path, float)
        return PlanResult(
            success=success, path=path, source=source, reason=reason,
            time_total=time.perf_counter() - t0, time_ompl=time_ompl, time_validation=time_validation,
            state_checks=counts.state_checks, motion_checks=counts.motion_checks,
            narrowphase_checks=counts.narrowphase, goal_config=path[-1].copy() if success else None,
            extra=extra or {},
        )

    def __repr__(self) -> str:
        return (f"Planner(robot={self.robot.name!r}, dof={self.robot.dof}, ompl={self.ompl_options.planner!r}, "
                f"seed={self.seed})")
