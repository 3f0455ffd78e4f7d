"""OMPL wrapper: sampling-based planning in joint space on a :class:`CollisionWorld`.

State validity and motion validity both go through the same collision world; motions use its
certified check (no tunnelling between samples). An end-effector goal becomes OMPL
``GoalStates``: valid IK solutions, nearest the start first (see :attr:`OMPLOptions.goal_states`);
the path simplifier may then move the path's end to another IK solution that shortens it.

Threads. OMPL 2.x's Python bindings keep the GIL while a planner runs, and a Python callback
(state validity, motion check, a Python goal class) called from one of OMPL's worker threads
waits for it. PRM checks for solutions in a second thread while its main loop holds the GIL; if
that thread ever calls back into Python while it holds PRM's graph lock, both wait forever.
This module therefore gives OMPL goals that need no Python (``GoalState``/``GoalStates``) and
gives PRM exactly one goal state: its solution thread then only adds the goal milestone it
already has and searches the graph, all in C++. Planners that run Python callbacks in worker
threads (pRRT, pSBL, SPARS, CForest, AnytimePathShortening ...) are not offered.

Random numbers. OMPL's generator is process-global (an OMPL design): :func:`seed_ompl` reseeds
it, and :meth:`OMPLPlanner.plan` does so when given a ``seed``. A seeded search that ends by
finding a path (RRTConnect, RRT, PRM's graph is built in one thread but its solution is
noticed by another, so PRM is not) returns the same path every time, and so does the single
simplification (:attr:`OMPLOptions.simplify`); one that runs until its time limit (RRT*,
BIT*, a failed search, extra simplification time) depends on the machine's speed. Every path
returned is re-validated before it is reported.
"""

from __future__ import annotations

import atexit
import logging
import math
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

ANYTIME_PLANNERS = frozenset({"rrtstar", "bitstar"})
"""Planners that keep improving their path until the timeout (they use all of it)."""

WORKER_THREAD_PLANNERS = frozenset({"prm"})
"""Planners that run part of their search in an OMPL worker thread: they get one goal state."""

DEFAULT_GOAL_STATES = 4
"""Goal states the search gets for an end-effector goal by default (the IK solutions nearest
the start; PRM gets one)."""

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


def ompl_seed(seed: int) -> int:
    """The OMPL seed (in ``[1, 2**32)``) that :class:`hybridmp.Planner` derives from its ``seed``."""
    value = int(np.random.SeedSequence(int(seed)).generate_state(1, dtype=np.uint32)[0])
    return value or 1


def seed_ompl(seed: int) -> None:
    """Reseed OMPL's process-global random generator (``ompl.util.RNG.setSeed``).

    Every OMPL generator created afterwards (planners and samplers are created per query) draws
    its seed from this sequence, so the searches that follow are reproducible until the next
    reseed. OMPL logs an error when it is reseeded after sampling started; it still restarts
    its sequence, so the message is silenced here.

    Args:
        seed: in ``[1, 2**32)``.

    Raises:
        InvalidOptionError: ``seed`` is out of range.
    """
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or not 0 < int(seed) < 2**32:
        raise InvalidOptionError(f"OMPL seeds must be integers in [1, 2**32), got {seed!r}")
    level = ou.getLogLevel()
    ou.setLogLevel(ou.LOG_NONE)
    try:
        ou.RNG.setSeed(int(seed))
    finally:
        ou.setLogLevel(level)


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
    """Shorten and smooth the solution with OMPL's path simplifier (shortcuts, B-spline
    smoothing, vertex reduction and, for an end-effector goal, moving the end to another of the
    ``goal_samples`` IK solutions when that is shorter), until it stops improving the path or
    after a fixed amount of work (:data:`SIMPLIFY_WORK`), never against the clock: the result
    is reproducible for a given seed. Skipped when the search used up the whole timeout."""
    max_simplify_time: float = 0.0
    """Seconds of further simplification after that (also capped by the remaining timeout).
    0 (default) keeps paths reproducible; more makes them depend on the machine's speed."""
    goal_samples: int = 32
    """Valid IK solutions kept for an end-effector goal (the ones nearest the start)."""
    goal_states: int | None = None
    """How many of those IK solutions the search gets as goal states, nearest the start
    (joint-space L2) first; RRTConnect grows its goal tree from the nearest one first and adds
    the others as it goes, and the path ends at whichever it reaches. None (default):
    :data:`DEFAULT_GOAL_STATES`, and 1 for PRM, which takes exactly one (see the module
    docstring). 1 plans to the goal configuration nearest the start. Either way the simplifier
    may then move the end to another of the ``goal_samples`` solutions if that is shorter."""

    def __post_init__(self) -> None:
        if not isinstance(self.planner, str) or self.planner not in PLANNERS:
            raise InvalidOptionError(f"unknown OMPL planner {self.planner!r}; choose from {sorted(PLANNERS)}")
        if self.range is not None and not (_is_number(self.range) and self.range > 0):
            raise InvalidOptionError(f"range must be positive, got {self.range!r}")
        if not (_is_number(self.goal_bias) and 0.0 <= self.goal_bias <= 1.0):
            raise InvalidOptionError(f"goal_bias must be in [0, 1], got {self.goal_bias!r}")
        if not isinstance(self.simplify, (bool, np.bool_)):
            raise InvalidOptionError(f"simplify must be True or False, got {self.simplify!r}")
        if not (_is_number(self.max_simplify_time) and self.max_simplify_time >= 0):
            raise InvalidOptionError(f"max_simplify_time must be a non-negative number, got {self.max_simplify_time!r}")
        for name in ("goal_samples", "goal_states"):
            value = getattr(self, name)
            if value is None and name == "goal_states":
                continue
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
                raise InvalidOptionError(f"{name} must be a positive integer, got {value!r}")
        if self.goal_states is not None and self.goal_states > self.goal_samples:
            raise InvalidOptionError(f"goal_states ({self.goal_states}) cannot exceed goal_samples "
                                     f"({self.goal_samples})")
        if self.planner in WORKER_THREAD_PLANNERS and self.goal_states not in (None, 1):
            raise InvalidOptionError(
                f"{self.planner} takes one goal state (goal_states=1): it checks for solutions in an OMPL "
                "worker thread, which would deadlock calling back into Python for more goal states")


    @property
    def search_goal_states(self) -> int:
        """The number of goal states the search gets (``goal_states`` resolved)."""
        if self.goal_states is not None:
            return int(self.goal_states)
        return 1 if self.planner in WORKER_THREAD_PLANNERS else min(DEFAULT_GOAL_STATES, self.goal_samples)


def _is_number(value) -> bool:
    return (isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, bool)
            and math.isfinite(float(value)))


@dataclass
class OMPLResult:
    """Outcome of one OMPL query."""

    success: bool
    """True if an exact, re-validated solution was found."""
    path: np.ndarray
    """``(T, dof)`` waypoints, joint units (empty ``(0, dof)`` on failure)."""
    status: str
    """OMPL's planner status (``"Exact solution"``, ``"Approximate solution"``, ``"Timeout"``,
    ...), or the reason the path was rejected."""
    solve_time: float = 0.0
    """Seconds spent in the OMPL planner."""
    simplify_time: float = 0.0
    """Seconds spent simplifying."""
    validate_time: float = 0.0
    """Seconds spent re-validating the returned path."""
    extra: dict = field(default_factory=dict)
    reason: str = ""
    """Why it failed, in plain words (empty on success)."""
    closest: float | None = None
    """On an approximate solution: how close its end came to the goal (metres from the goal
    point for an end-effector goal, joint-space rad from the goal configuration otherwise)."""


def failure_reason(status: str, seconds: float, closest: float | None, end_effector: bool) -> str:
    """A failed OMPL search in plain words (``status`` is OMPL's; ``seconds`` its time limit)."""
    if status in ("Approximate solution", "Timeout", "no exact solution"):
        text = f"no collision-free path found within the time limit ({seconds:.3g} s of search)"
        if closest is not None:
            what = (f"the end effector {closest:.3g} m from the goal point" if end_effector
                    else f"{closest:.3g} rad (joint space) from the goal configuration")
            text += f"; the closest it got was {what}"
        return text
    return f"OMPL stopped without a path: {status}"


def _to_array(state, dof: int) -> np.ndarray:
    return np.array([state[i] for i in range(dof)])


class _CertifiedMotionValidator(ob.MotionValidator):
    """OMPL's motion validator on the world's certified check (no per-call input checks: OMPL's
    states are finite and within the bounds it was given)."""

    def __init__(self, si, world: CollisionWorld) -> None:
        super().__init__(si)
        self._valid = world.motion_validator()
        self._dof = world.robot.dof

    def checkMotion(self, s1, s2) -> bool:
        return self._valid(_to_array(s1, self._dof), _to_array(s2, self._dof))


SIMPLIFY_WORK = 2000
"""Checks of its stop condition after which the path simplifier stops: a bound on its work
that, unlike a time limit, does not depend on the machine's speed (it rarely binds)."""


def _work_budget(n: int):
    """An OMPL termination condition that turns true once it has been checked ``n`` times."""
    calls = [0]

    def done() -> bool:
        calls[0] += 1
        return calls[0] > n

    return ob.PlannerTerminationCondition(done)


def _nearest_first(configs: np.ndarray, start: np.ndarray) -> np.ndarray:
    """``configs`` ``(K, dof)`` sorted by joint-space distance to ``start`` (stable)."""
    order = np.argsort(np.linalg.norm(configs - start, axis=1), kind="stable")
    return configs[order]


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
        seed: int | None = None,
        roots: np.ndarray | None = None,
        leaves: np.ndarray | None = None,
    ) -> OMPLResult:
        """Plan from ``start`` ``(dof,)`` to a joint goal ``(dof,)`` or an end-effector goal.

        Inputs are assumed checked (see :class:`hybridmp.Planner`); for an
        :class:`EndEffectorGoal`, ``goal_configs`` ``(K, dof)`` are valid IK solutions: the
        :attr:`OMPLOptions.search_goal_states` nearest ``start`` become the search's goal
        states, the simplifier may move the end to any of them, and the path ends exactly at
        one of them. ``timeout`` (s) bounds solving plus simplification.
        ``seed`` (in ``[1, 2**32)``): reseed OMPL's process-wide generator first
        (:func:`seed_ompl`); None leaves it as it is. ``roots`` ``(R, dof)``: more start states
        of the search (valid configurations the caller has already joined to ``start`` by
        certified segments); the path then starts bit for bit at ``start`` or at one of them,
        and ``extra["root"]`` says which (0: ``start``, ``k``: ``roots[k - 1]``). ``leaves``
        ``(G, dof)``: more goal states (valid configurations the caller has already joined to
        the goal by certified segments); a path may then end bit for bit at one of them
        instead of at a goal configuration, and ``extra["leaf"]`` says which (0: none, ``k``:
        ``leaves[k - 1]``).
        """
        world, robot, opt = self.world, self.world.robot, self.options
        dof = robot.dof
        start = np.asarray(start, float)
        if seed is not None:
            seed_ompl(seed)  # before any OMPL object of this query draws its generator's seed
        t0 = time.perf_counter()
        si = ob.SpaceInformation(self._space)
        state_valid = world.state_validator()
        si.setStateValidityChecker(lambda s: state_valid(_to_array(s, dof)))
        validator = _CertifiedMotionValidator(si, world)
        si.setMotionValidator(validator)
        si.setup()
        ss = og.SimpleSetup(si)
        ss.setStartState(self._state(si, start))
        roots = np.zeros((0, dof)) if roots is None else np.asarray(roots, float).reshape(-1, dof)
        for q in roots:  # more roots of the start tree (each connected to ``start`` by the caller)
            ss.addStartState(self._state(si, q))
        every_start = np.vstack([start[None], roots])
        if isinstance(goal, EndEffectorGoal):
            if goal_configs is None or len(goal_configs) == 0:
                raise InvalidOptionError("an end-effector goal needs goal_configs (valid IK solutions)")
            every_goal = _nearest_first(np.asarray(goal_configs, float).reshape(-1, dof), start)
        else:
            every_goal = np.asarray(goal, float).reshape(1, dof)
        targets = every_goal[: opt.search_goal_states]
        leaves = np.zeros((0, dof)) if leaves is None else np.asarray(leaves, float).reshape(-1, dof)
        if len(leaves):  # more goal states of the search (each joined to the goal by the caller)
            targets = np.vstack([targets, leaves])
            every_goal = np.vstack([every_goal, leaves])
        # GoalState(s) are C++ goals: checking them needs no Python (see the module docstring).
        if len(targets) == 1:
            ss.setGoalState(self._state(si, targets[0]), 1e-9)
        else:
            ss.setGoal(self._goal_states(si, targets))
        planner = PLANNERS[opt.planner](si)
        if opt.range is not None and hasattr(planner, "setRange"):
            planner.setRange(opt.range)
        if hasattr(planner, "setGoalBias"):
            planner.setGoalBias(opt.goal_bias)
        ss.setPlanner(planner)
        ss.setup()
        status = ss.solve(float(timeout))
        solve_time = time.perf_counter() - t0
        if not ss.haveExactSolutionPath():
            status_text = str(status) if str(status) != "Exact solution" else "no exact solution"
            closest = None
            if ss.haveSolutionPath():  # an approximate path: how near did its end get?
                sol = ss.getSolutionPath()
                end = _to_array(sol.getState(sol.getStateCount() - 1), dof)
                closest = (float(goal.distance(robot.task_position(end))) if isinstance(goal, EndEffectorGoal)
                           else float(np.min(np.linalg.norm(targets - end, axis=1))))
            reason = failure_reason(status_text, float(timeout), closest, isinstance(goal, EndEffectorGoal))
            return OMPLResult(False, np.empty((0, dof)), status_text, solve_time=solve_time, reason=reason,
                              closest=closest)
        simplify_time = 0.0
        sol = ss.getSolutionPath()
        if opt.simplify and float(timeout) - solve_time > 0:
            ts = time.perf_counter()
            # First shorten the path to the goal it reached; then a simplifier that knows every
            # goal configuration may move the end to another IK solution when that is shorter
            # still (OMPL's findBetterGoal). Each runs until it stops improving the path or
            # after a fixed amount of work, never against the clock: the result is the same on
            # a slow machine.
            og.PathSimplifier(si).simplify(sol, _work_budget(SIMPLIFY_WORK), True)
            simplifier = og.PathSimplifier(si, self._goal_states(si, every_goal))
            if len(every_goal) > 1:
                simplifier.simplify(sol, _work_budget(SIMPLIFY_WORK), True)
            budget = min(opt.max_simplify_time, float(timeout) - (time.perf_counter() - t0))
            if budget > 0:
                simplifier.simplify(sol, budget, True)
            simplify_time = time.perf_counter() - ts
        path = np.array([_to_array(sol.getState(i), dof) for i in range(sol.getStateCount())])
        root = int(np.argmin(np.linalg.norm(every_start - path[0], axis=1)))
        path[0] = every_start[root]  # OMPL copies the start state; make the first waypoint bit-identical
        end = int(np.argmin(np.linalg.norm(every_goal - path[-1], axis=1)))
        path[-1] = every_goal[end]  # and the goal state it reached
        leaf = end - (len(every_goal) - len(leaves)) + 1 if end >= len(every_goal) - len(leaves) else 0
        tv = time.perf_counter()
        reason = self._revalidate(path, every_start[root], None if leaf else goal, every_goal)
        validate_time = time.perf_counter() - tv
        del validator  # keep the Python-side validator alive until OMPL is done with it
        if reason:
            log.error("OMPL returned a path that failed re-validation: %s", reason)
            return OMPLResult(False, np.empty((0, dof)), reason, solve_time, simplify_time, validate_time,
                              reason=f"the path OMPL found failed hybridmp's final check ({reason}); "
                                     "please report this as a bug")
        extra = {"root": root} if len(roots) else {}
        if len(leaves):
            extra["leaf"] = leaf
        return OMPLResult(True, path, str(status), solve_time, simplify_time, validate_time, extra=extra)

    def _goal_states(self, si, configs: np.ndarray):
        goal = ob.GoalStates(si)
        for q in configs:
            goal.addState(self._state(si, q))
        goal.setThreshold(1e-9)
        return goal

    @staticmethod
    def _state(si, q: np.ndarray):
        state = si.allocState()
        for i, v in enumerate(q):
            state[i] = float(v)
        return state

    def _revalidate(self, path: np.ndarray, start: np.ndarray, goal, targets: np.ndarray) -> str:
        world = self.world
        if not np.array_equal(path[0], start):
            return "path does not start at the start configuration"
        if isinstance(goal, EndEffectorGoal) and goal.distance(world.robot.task_position(path[-1])) > goal.tolerance:
            return "path does not end within the goal tolerance"
        if not any(np.array_equal(path[-1], q) for q in targets):
            return "path does not end at a goal configuration"
        if not np.all(world.robot.within_limits(path)):
            return "path leaves the joint limits"
        bad = world.first_invalid_segment(path)
        if bad >= 0:
            return f"segment {bad} of the path fails the certified motion check"
        return ""
