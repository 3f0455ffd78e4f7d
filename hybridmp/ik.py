"""Batched inverse kinematics for task-space end-effector goals.

Damped least squares on the task-space point (``robot.task_position``), run from many random
seeds at once in numpy, with the exact Jacobian of the batched forward kinematics
(``robot.task_jacobian``); seeds that have converged drop out of the iterations.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from .errors import InvalidOptionError
from .robot import RobotModel


@dataclass(frozen=True)
class IKOptions:
    """Settings of :func:`solve_ik`."""

    seeds: int = 256
    """Random start configurations tried at once."""
    iterations: int = 60
    """Damped-least-squares iterations."""
    damping: float = 1e-3
    """Levenberg damping (m^2) added to ``J J^T``."""
    max_step: float = 0.3
    """Largest joint change per iteration (L2, rad)."""
    residual: float = 1e-4
    """Task-space error (m) below which a seed counts as solved."""

    def __post_init__(self) -> None:
        for name in ("seeds", "iterations"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
                raise InvalidOptionError(f"IKOptions.{name} must be a positive integer, got {value!r}")
        for name in ("damping", "max_step", "residual"):
            value = getattr(self, name)
            ok = isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, bool)
            if not (ok and math.isfinite(value) and value > 0):
                raise InvalidOptionError(f"IKOptions.{name} must be a positive number, got {value!r}")


def solve_ik(
    robot: RobotModel,
    target: np.ndarray,
    rng: np.random.Generator,
    *,
    options: IKOptions | None = None,
    seeds: np.ndarray | None = None,
) -> np.ndarray:
    """Configurations whose end-effector point reaches ``target``.

    Args:
        robot: the robot model.
        target: task-space point ``(task_dim,)``, metres.
        rng: generator for the random seeds.
        options: solver settings.
        seeds: optional extra start configurations ``(K, dof)``.

    Returns:
        ``(M, dof)`` distinct solutions within the joint limits with task error below
        ``options.residual`` (``M`` may be 0).
    """
    opt = options or IKOptions()
    target = np.asarray(target, float)
    q = robot.random_configurations(opt.seeds, rng)
    if seeds is not None and len(seeds):
        q = np.vstack([np.asarray(seeds, float), q])
    k = robot.task_dim
    act = np.arange(len(q))  # seeds still iterating
    last = np.full(len(q), np.inf)  # their task error at the previous iteration (m^2)
    for _ in range(opt.iterations):
        p, J = robot.task_jacobian(q[act])  # (n, k), (n, k, dof)
        err = target - p
        e2 = np.einsum("nk,nk->n", err, err)
        # done, or stalled (pinned at the joint limits: under 0.1 % progress in an iteration)
        going = (e2 >= opt.residual**2) & (e2 < last[act] * (1 - 1e-3) ** 2)
        last[act] = e2
        act, err, J = act[going], err[going], J[going]
        if len(act) == 0:
            break
        JJt = J @ J.transpose(0, 2, 1) + opt.damping * np.eye(k)
        dq = (J.transpose(0, 2, 1) @ np.linalg.solve(JJt, err[..., None]))[..., 0]
        norm = np.linalg.norm(dq, axis=1, keepdims=True)
        dq *= np.minimum(1.0, opt.max_step / np.maximum(norm, 1e-12))
        q[act] = np.clip(q[act] + dq, robot.lower, robot.upper)
    err = np.linalg.norm(target - robot.task_position(q), axis=1)
    sol = q[err < opt.residual]
    if len(sol) == 0:
        return sol
    # Drop near-duplicates: a solution within 1e-3 rad of an earlier one (seeds that converged
    # to the same solution).
    close = np.linalg.norm(sol[:, None, :] - sol[None, :, :], axis=-1) <= 1e-3
    return sol[~np.tril(close, -1).any(axis=1)]


def goal_configurations(
    world,
    goal,
    rng: np.random.Generator,
    *,
    options: IKOptions | None = None,
    max_count: int | None = 32,
    near: np.ndarray | None = None,
) -> tuple[np.ndarray, bool]:
    """Collision-free IK solutions inside an end-effector goal region.

    Solves for the goal point itself; if every solution there is blocked, tries up to four
    random points inside the tolerance disk (part of it may be free).

    Args:
        world: a :class:`~hybridmp.collision.CollisionWorld` (robot and obstacles).
        goal: an :class:`~hybridmp.goals.EndEffectorGoal`.
        rng: generator for the IK seeds.
        options: IK settings.
        max_count: most solutions returned (None: all).
        near: a configuration ``(dof,)`` (the start): solutions are returned nearest to it
            first (joint-space L2), and the ``max_count`` nearest are kept. Default: in the
            order the seeds converged.

    Returns:
        ``(solutions (K, dof), reached)``: valid solutions (``K`` may be 0) and whether any
        configuration within the joint limits reached a target at all (False: unreachable).
    """
    robot = world.robot
    opt = options or IKOptions()
    target = np.asarray(goal.position, float)
    sols = solve_ik(robot, target, rng, options=opt)
    reached = len(sols) > 0
    valid = sols[world.is_valid_batch(sols)] if reached else sols
    for _ in range(4):
        if len(valid):
            break
        offset = rng.normal(size=target.shape)
        offset *= goal.tolerance * 0.9 * rng.uniform() ** (1 / target.size) / np.linalg.norm(offset)
        more = solve_ik(robot, target + offset, rng, options=replace(opt, seeds=64))
        reached = reached or len(more) > 0
        if len(more):
            valid = more[world.is_valid_batch(more)]
    if near is not None and len(valid):
        valid = valid[np.argsort(np.linalg.norm(valid - np.asarray(near, float), axis=1), kind="stable")]
    return valid[:max_count], reached
