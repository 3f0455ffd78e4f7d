"""OMPL wrapper: sampling-based planning in joint space on a :class:`CollisionWorld`.

State validity and motion validity both go through the same collision world; motions use its
certified check (no tunnelling between samples). End-effector goals become an OMPL
``GoalSampleableRegion`` fed by batched IK solutions.

OMPL's random number generator is process-global (an OMPL design); time-limited searches are
not bit-reproducible, but every path returned is re-validated before it is reported.
"""

from __future__ import annotations

import atexit
import logging
import os
import time
from dataclasses import dataclass, field

import numpy as np
from ompl import base as ob
from ompl import geometric as og
from ompl import util as ou

from .collision import CollisionWorld
from .errors import InvalidOptionError
from .goals import EndEffectorGoal

log = logging.getLogger(__name__)

PLANNERS = {
    "rrtconnect": og.RRTConnect,
    "rrt": og.RRT,
    "rrtstar": og.RRTstar,
    "prm": og.PRM,
    "bitstar": og.BITstar,
}
"""Selectable OMPL planners by name."""

ou.setLogLevel(ou.LOG_WARN)


def _silence_nanobind_leak_report() -> None:
    # nanobind reports objects still alive at interpreter shutdown on stderr; OMPL's bindings
    # keep some alive by design, so the report is noise. Set HYBRIDMP_SHOW_LEAKS=1 to see it.
    if os.environ.get("HYBRIDMP_SHOW_LEAKS"):
        return
    try:
        import sys

        sys.stderr.flush()
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, 2)
    except OSError:  # pragma: no cover
        pass


atexit.register(_silence_nanobind_leak_report)


@dataclass(frozen=True)
class OMPLOptions:
    """Settings of :class:`OMPLPlanner`."""

    planner: str = "rrtconnect"
    """One of ``rrtconnect``, ``rrt``, ``rrtstar``, ``prm``, ``bitstar``."""
    range: float | None = None
    """Largest tree extension (rad, joint-space L2); None keeps OMPL's default."""
    goal_bias: float = 0.05
    """Probability of sampling the goal (RRT, RRT*)."""
    simplify: bool = True
    """Shorten and smooth the solution with OMPL's path simplifier."""
    max_simplify_time: float = 0.5
    """Upper bound on simplification time (s); also capped by the remaining timeout."""
    goal_samples: int = 32
    """IK solutions kept in the goal region's pool for end-effector goals."""

    def __post_init__(self) -> None:
        if self.planner not in PLANNERS:
            raise InvalidOptionError(f"unknown OMPL planner {self.planner!r}; choose from {sorted(PLANNERS)}")
        if self.range is not None and not self.range > 0:
            raise InvalidOptionError(f"range must be positive, got {self.range}")
        if not 0.0 <= self.goal_bias <= 1.0:
            raise InvalidOptionError(f"goal_bias must be in [0, 1], got {self.goal_bias}")


@dataclass
class OMPLResult:
    """Outcome of one OMPL query."""

    success: bool
    """True if an exact, re-validated solution was found."""
    path: np.ndarray
    """``(T, dof)`` waypoints, joint units (empty ``(0, dof)`` on failure)."""
    status: str
    """OMPL's planner status, or the reason the path was rejected."""
    solve_time: float = 0.0
    """Seconds spent in the OMPL planner."""
    simplify_time: float = 0.0
    """Seconds spent simplifying."""
    validate_time: float = 0.0
    """Seconds spent re-validating the returned path."""
    extra: dict = field(default_factory=dict)


def _to_array(state, dof: int) -> np.ndarray:
    return np.array([state[i] for i in range(dof)])


class _CertifiedMotionValidator(ob.MotionValidator):
    def __init__(self, si, world: CollisionWorld) -> None:
        super().__init__(si)
        self._world = world
        self._dof = world.robot.dof

    def checkMotion(self, s1, s2) -> bool:  # noqa: N802 - OMPL's name
        return self._world._motion_valid(_to_array(s1, self._dof), _to_array(s2, self._dof))


class _TaskGoalRegion(ob.GoalSampleableRegion):
    def __init__(self, si, world: CollisionWorld, goal: EndEffectorGoal, pool: np.ndarray) -> None:
        super().__init__(si)
        self.setThreshold(goal.tolerance)
        self._robot = world.robot
        self._dof = world.robot.dof
        self._target = np.asarray(goal.position)
        self._pool = pool
        self._next = 0

    def distanceGoal(self, state) -> float:  # noqa: N802
        q = _to_array(state, self._dof)
        return float(np.linalg.norm(self._robot.task_position(q) - self._target))

    def sampleGoal(self, state) -> None:  # noqa: N802
        q = self._pool[self._next % len(self._pool)]
        self._next += 1
        for i in range(self._dof):
            state[i] = float(q[i])

    def maxSampleCount(self) -> int:  # noqa: N802
        return len(self._pool)


class OMPLPlanner:
    """Plan joint-space paths with OMPL on a collision world.

    Args:
        world: the robot and obstacles.
        options: planner settings (``OMPLOptions()`` by default).
    """

    def __init__(self, world: CollisionWorld, *, options: OMPLOptions | None = None) -> None:
        self.world = world
        self.options = options or OMPLOptions()
        robot = world.robot
        self._space = ob.RealVectorStateSpace(robot.dof)
        bounds = ob.RealVectorBounds(robot.dof)
        for i in range(robot.dof):
            bounds.setLow(i, float(robot.lower[i]))
            bounds.setHigh(i, float(robot.upper[i]))
        self._space.setBounds(bounds)

    def plan(
        self,
        start: np.ndarray,
        goal: np.ndarray | EndEffectorGoal,
        *,
        timeout: float,
        goal_configs: np.ndarray | None = None,
    ) -> OMPLResult:
        """Plan from ``start`` ``(dof,)`` to a joint goal ``(dof,)`` or an end-effector goal.

        Inputs are assumed checked (see :class:`hybridmp.Planner`); for an
        :class:`EndEffectorGoal`, ``goal_configs`` ``(K, dof)`` are valid IK solutions that feed
        the goal region. ``timeout`` (s) bounds solving plus simplification.
        """
        world, robot, opt = self.world, self.world.robot, self.options
        dof = robot.dof
        t0 = time.perf_counter()
        si = ob.SpaceInformation(self._space)
        si.setStateValidityChecker(lambda s: world._valid_one(_to_array(s, dof)))
        validator = _CertifiedMotionValidator(si, world)
        si.setMotionValidator(validator)
        si.setup()
        ss = og.SimpleSetup(si)
        start_state = si.allocState()
        for i in range(dof):
            start_state[i] = float(start[i])
        ss.setStartState(start_state)
        if isinstance(goal, EndEffectorGoal):
            if goal_configs is None or len(goal_configs) == 0:
                raise InvalidOptionError("an end-effector goal needs goal_configs (valid IK solutions)")
            goal_obj = _TaskGoalRegion(si, world, goal, np.asarray(goal_configs, float))
            ss.setGoal(goal_obj)
        else:
            goal_state = si.allocState()
            for i in range(dof):
                goal_state[i] = float(goal[i])
            ss.setGoalState(goal_state, 1e-9)
            goal_obj = None
        planner = PLANNERS[opt.planner](si)
        if opt.range is not None and hasattr(planner, "setRange"):
            planner.setRange(opt.range)
        if hasattr(planner, "setGoalBias"):
            planner.setGoalBias(opt.goal_bias)
        ss.setPlanner(planner)
        ss.setup()
        status = ss.solve(float(timeout))
        solve_time = time.perf_counter() - t0
        exact = ss.haveExactSolutionPath()
        if not exact:
            return OMPLResult(False, np.empty((0, dof)), str(status) if str(status) != "Exact solution" else "no exact solution",
                              solve_time=solve_time)
        simplify_time = 0.0
        if opt.simplify:
            budget = min(opt.max_simplify_time, max(float(timeout) - solve_time, 0.0))
            if budget > 0:
                ts = time.perf_counter()
                ss.simplifySolution(budget)
                simplify_time = time.perf_counter() - ts
        sol = ss.getSolutionPath()
        path = np.array([_to_array(sol.getState(i), dof) for i in range(sol.getStateCount())])
        path[0] = start  # OMPL copies the start state; make the first waypoint bit-identical
        if not isinstance(goal, EndEffectorGoal):
            path[-1] = goal
        tv = time.perf_counter()
        reason = self._revalidate(path, start, goal)
        validate_time = time.perf_counter() - tv
        # keep the Python-side objects alive until OMPL is done with them
        del goal_obj, validator
        if reason:
            log.error("OMPL returned a path that failed re-validation: %s", reason)
            return OMPLResult(False, np.empty((0, dof)), reason, solve_time, simplify_time, validate_time)
        return OMPLResult(True, path, str(status), solve_time, simplify_time, validate_time)

    def _revalidate(self, path: np.ndarray, start: np.ndarray, goal) -> str:
        world = self.world
        if not np.array_equal(path[0], start):
            return "path does not start at the start configuration"
        if isinstance(goal, EndEffectorGoal):
            if goal.distance(world.robot.task_position(path[-1])) > goal.tolerance:
                return "path does not end within the goal tolerance"
        elif not np.array_equal(path[-1], goal):
            return "path does not end at the goal configuration"
        if not np.all(world.robot.within_limits(path)):
            return "path leaves the joint limits"
        bad = world.first_invalid_segment(path)
        if bad >= 0:
            return f"segment {bad} of the path fails the certified motion check"
        return ""
