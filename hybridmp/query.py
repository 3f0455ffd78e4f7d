"""Checking a planning query: start and goal configurations, end-effector goals and their valid IK
solutions, timeouts. Plain functions the :class:`hybridmp.Planner` façade calls."""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass

import numpy as np

from .collision import CollisionWorld
from .errors import (
    CollisionError,
    HybridMPError,
    InvalidConfigurationError,
    InvalidOptionError,
    JointLimitError,
    UnreachableGoalError,
)
from .goals import EndEffectorGoal
from .ik import IKOptions, goal_configurations, solve_ik
from .policy import Policy
from .robot import RobotModel


@dataclass
class Query:
    """A checked query."""

    start: np.ndarray
    goal: np.ndarray | EndEffectorGoal
    goal_config: np.ndarray | None
    """The goal configuration (joint goals), else None."""
    target: np.ndarray
    """The end-effector point the policy steers to (m)."""
    tolerance: float | None
    """Its radius (end-effector goals); None: the policy's own (joint goals)."""
    at_goal: bool
    policy_goal: np.ndarray | None = None
    """The goal row the policy reads (set by the planner before the rollout)."""
    ik: tuple[np.ndarray, bool] | None = None
    """End-effector goals: every valid IK solution and whether any reached the goal, once
    computed (:func:`valid_goal_configurations`)."""

    def radius(self, policy: Policy) -> float:
        return self.tolerance if self.tolerance is not None else policy.mdp.goal_tolerance


def check_configuration(robot: RobotModel, world: CollisionWorld, q, what: str = "start") -> np.ndarray:
    """``q`` as a float array ``(dof,)`` once its shape, finiteness, joint limits and collisions
    are checked.

    Raises:
        InvalidConfigurationError, JointLimitError, CollisionError (naming ``what``).
    """
    q = robot.check_configuration(q, what)
    if not robot.within_limits(q):
        bad = [f"{n}={v:.4f} not in [{lo:.4f}, {hi:.4f}]"
               for n, v, lo, hi in zip(robot.joint_names, q, robot.lower, robot.upper) if not lo <= v <= hi]
        raise JointLimitError(f"{what} configuration is outside the joint limits: {', '.join(bad)}")
    if not world.is_valid(q):
        contacts = world.contacts(q)
        raise CollisionError(f"{what} configuration {np.round(q, 4).tolist()} is in collision: "
                             f"{'; '.join(map(str, contacts)) or 'touching'}", contacts)
    return q


def _check_goal_position(robot: RobotModel, goal: EndEffectorGoal) -> np.ndarray:
    target = np.asarray(goal.position)
    if target.shape != (robot.task_dim,):
        raise InvalidConfigurationError(
            f"end-effector goal position must have shape ({robot.task_dim},) for {robot.name} "
            f"(task axes {robot.task_axes}), got {target.shape}")
    return target


def check_query(robot: RobotModel, world: CollisionWorld, start, goal) -> Query:
    """The checked :class:`Query` of ``start`` and ``goal`` (a configuration or an
    :class:`EndEffectorGoal`); raises as :func:`check_configuration` does."""
    q0 = check_configuration(robot, world, start, "start")
    if not isinstance(goal, EndEffectorGoal) and robot.task_dim != robot.dof:
        shape = np.shape(goal) if isinstance(goal, (list, tuple, np.ndarray)) else None
        if shape == (robot.task_dim,):
            axes = "".join("xyz"[a] for a in robot.task_axes)
            raise InvalidConfigurationError(
                f"goal has {robot.task_dim} numbers but a goal configuration of {robot.name} has {robot.dof} "
                f"(joints {list(robot.joint_names)}); a point goal for the end effector is "
                f"EndEffectorGoal(({', '.join(axes)}))")
    if isinstance(goal, EndEffectorGoal):
        target = _check_goal_position(robot, goal)
        at_goal = bool(goal.distance(robot.task_position(q0)) <= goal.tolerance)
        return Query(q0, goal, None, target, goal.tolerance, at_goal)
    g = check_configuration(robot, world, goal, "goal")
    return Query(q0, g, g, robot.task_position(g), None, bool(np.array_equal(q0, g)))


def valid_goal_configurations(robot: RobotModel, world: CollisionWorld, goal: EndEffectorGoal, *,
                              seed: int, ik_options: IKOptions, count: int, near: np.ndarray | None = None,
                              query: Query | None = None) -> np.ndarray:
    """At most ``count`` valid (collision-free) IK solutions ``(K, dof)`` inside the goal region,
    nearest to ``near`` (joint-space L2) first when given. IK starts from random seeds drawn
    from a generator seeded with ``seed``; with ``query`` it runs once per query (kept on it).

    Raises:
        UnreachableGoalError: no configuration within the joint limits reaches the goal.
        CollisionError: the goal is reachable only through colliding configurations.
    """
    target = _check_goal_position(robot, goal)
    if query is not None and query.ik is not None:  # a query's IK runs once (policy goal, then OMPL)
        valid, reached = query.ik
    else:
        valid, reached = goal_configurations(world, goal, np.random.default_rng(seed), options=ik_options,
                                             max_count=None)
        if query is not None:
            query.ik = (valid, reached)
    if not reached:
        raise UnreachableGoalError(
            f"no configuration within the joint limits of {robot.name} puts the end effector at "
            f"{np.round(target, 4).tolist()} (task axes {robot.task_axes})")
    if len(valid) == 0:
        raise CollisionError(f"the end-effector goal {np.round(target, 4).tolist()} is reachable only by "
                             f"configurations in collision "
                             f"({blocked_goal_summary(robot, world, target, seed=seed, ik_options=ik_options)})")
    if near is not None:  # (the order and choice hybridmp.ik.goal_configurations makes with near)
        valid = valid[np.argsort(np.linalg.norm(valid - np.asarray(near, float), axis=1), kind="stable")]
    return valid[:count]


def blocked_goal_summary(robot: RobotModel, world: CollisionWorld, target: np.ndarray, *, seed: int,
                         ik_options: IKOptions) -> str:
    """What the IK solutions of a blocked goal collide with, most frequent first."""
    sols = solve_ik(robot, target, np.random.default_rng(seed), options=ik_options)[:16]
    counts = Counter(str(c) for q in sols for c in world.contacts(q))
    if not counts:
        return "every solution found is in collision"
    top = [f"{text} in {n} of {len(sols)}" for text, n in counts.most_common(3)]
    return "of the IK solutions checked: " + "; ".join(top)


def indexed(exc: HybridMPError, i: int) -> HybridMPError:
    """The same error, its message prefixed with the query's index (``plan_many``)."""
    out = type(exc)(f"query {i}: {exc}", *exc.args[1:])
    out.__dict__.update(exc.__dict__)
    return out


def check_timeout(timeout) -> float:
    """``timeout`` as positive finite seconds, else :class:`InvalidOptionError`."""
    if isinstance(timeout, bool) or not isinstance(timeout, (int, float, np.integer, np.floating)):
        raise InvalidOptionError(f"timeout must be a number of seconds, got {type(timeout).__name__} {timeout!r}")
    timeout = float(timeout)
    if not (math.isfinite(timeout) and timeout > 0):
        raise InvalidOptionError(f"timeout must be positive and finite, got {timeout}")
    return timeout
