"""Batched inverse kinematics for task-space end-effector goals.

Damped least squares on the task-space point (``robot.task_position``), run from many random
seeds at once, with the exact Jacobian of the forward kinematics; seeds that have converged
(or stalled) drop out of the iterations. For chains of revolute and fixed joints (the bundled
robots) the iterations run compiled, one seed at a time (:func:`_dls_seeds`, numba: about a
quarter of the numpy version's time, ~4 against ~17 ms a goal on the 2-core machine; the IK
behind every end-effector goal that OMPL plans to);
otherwise in batched numpy (``robot.task_jacobian``). Both take the same steps to rounding.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from numba import njit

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
    chain = _compiled_chain(robot)
    if chain is not None:
        q = np.ascontiguousarray(q)
        err = _dls_seeds(q, target, *chain, np.asarray(robot.lower, float), np.asarray(robot.upper, float),
                         int(opt.iterations), float(opt.damping), float(opt.max_step), float(opt.residual))
        return _distinct(q[err < opt.residual])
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
    return _distinct(q[err < opt.residual])


def _distinct(sol: np.ndarray) -> np.ndarray:
    """``sol`` without near-duplicates: a solution within 1e-3 rad (joint-space L2) of an earlier
    one, kept or not (seeds that converged to the same solution)."""
    if len(sol) == 0:
        return sol
    return sol[_first_of_kind(np.ascontiguousarray(sol, np.float64), 1e-3)]


@njit(cache=True)
def _first_of_kind(sol, radius):  # pragma: no cover - compiled
    """Per row, whether no earlier row lies within ``radius`` (the L2 norm summed in axis order,
    as numpy's ``norm`` of a short row)."""
    n, d = sol.shape
    keep = np.ones(n, np.bool_)
    for i in range(1, n):
        for j in range(i):
            acc = 0.0
            for k in range(d):
                x = sol[i, k] - sol[j, k]
                acc += x * x
            if np.sqrt(acc) <= radius:
                keep[i] = False
                break
    return keep


def _compiled_chain(robot: RobotModel):
    """The end-effector chain as flat arrays for :func:`_dls_seeds` (cached on the robot), or
    None for a chain the compiled iterations do not cover (prismatic joints)."""
    chain = robot.__dict__.get("_ik_chain", False)
    if chain is not False:
        return chain
    try:
        cols, A, B, C, active, const, rev, offset, axes = robot._build_ee_fast()
    except NotImplementedError:
        robot._ik_chain = None
        return None
    n = len(cols)
    axis = np.array([robot._joints[j].axis for j in cols], float).reshape(n, 3)
    # per chain column: the configuration entry that drives it (-1: none), its multiplier and offset
    idx, mult, off = np.full(n, -1, np.int64), np.zeros(n), np.zeros(n)
    idx[active[0]], mult[active[0]], off[active[0]] = active[1], active[2], active[3]
    off[const[0]] = const[1]
    robot._ik_chain = (np.ascontiguousarray(A, float), np.ascontiguousarray(B, float), np.ascontiguousarray(C, float),
                       np.asarray(rev, float), idx, mult, off, axis, np.asarray(offset, float),
                       np.asarray(axes, np.int64))
    return robot._ik_chain


@njit(cache=True)
def _dls_seeds(q, target, A, B, C, rev, idx, mult, off, axis, ee_off, axes, lower, upper, iterations, damping,
               max_step, residual):  # pragma: no cover - compiled
    """Damped least squares from every row of ``q`` ``(N, dof)`` in place (as the batched numpy
    iterations of :func:`solve_ik`: a seed stops once its task error is below ``residual`` or
    it improved by under 0.1 % in an iteration); returns each row's final task error (m)."""
    n_seeds, dof = q.shape
    n, k = A.shape[0], axes.shape[0]
    T = np.empty((4, 4))
    M = np.empty((4, 4))
    tmp = np.empty((4, 4))
    origins = np.empty((n, 3))
    waxes = np.empty((n, 3))
    p = np.empty(3)
    err = np.empty(k)
    J = np.empty((k, dof))
    G = np.empty((k, k + 1))
    dq = np.empty(dof)
    out = np.empty(n_seeds)
    for r in range(n_seeds):
        last = np.inf
        for it in range(iterations + 1):
            # forward kinematics of the chain, keeping each joint's world origin and axis
            for a in range(4):
                for b in range(4):
                    T[a, b] = 1.0 if a == b else 0.0
            for c in range(n):
                v = off[c] + (mult[c] * q[r, idx[c]] if idx[c] >= 0 else 0.0)
                ang = v * rev[c]
                s, c1 = np.sin(ang), 1.0 - np.cos(ang)
                for a in range(4):
                    for b in range(4):
                        M[a, b] = A[c, a, b] + s * B[c, a, b] + c1 * C[c, a, b]
                for a in range(4):
                    for b in range(4):
                        acc = 0.0
                        for m in range(4):
                            acc += T[a, m] * M[m, b]
                        tmp[a, b] = acc
                for a in range(4):
                    for b in range(4):
                        T[a, b] = tmp[a, b]
                for a in range(3):
                    origins[c, a] = T[a, 3]
                    waxes[c, a] = T[a, 0] * axis[c, 0] + T[a, 1] * axis[c, 1] + T[a, 2] * axis[c, 2]
            for a in range(3):
                p[a] = T[a, 0] * ee_off[0] + T[a, 1] * ee_off[1] + T[a, 2] * ee_off[2] + T[a, 3]
            e2 = 0.0
            for i in range(k):
                err[i] = target[i] - p[axes[i]]
                e2 += err[i] * err[i]
            if it == iterations or e2 < residual * residual or not e2 < last * (1 - 1e-3) ** 2:
                out[r] = np.sqrt(e2)
                break
            last = e2
            # the task Jacobian: a revolute joint moves the point by axis x (point - origin)
            for i in range(k):
                for j in range(dof):
                    J[i, j] = 0.0
            for c in range(n):
                if idx[c] < 0 or rev[c] == 0.0:
                    continue
                w0, w1, w2 = waxes[c, 0], waxes[c, 1], waxes[c, 2]
                d0, d1, d2 = p[0] - origins[c, 0], p[1] - origins[c, 1], p[2] - origins[c, 2]
                col = (w1 * d2 - w2 * d1, w2 * d0 - w0 * d2, w0 * d1 - w1 * d0)
                for i in range(k):
                    J[i, idx[c]] += mult[c] * col[axes[i]]
            # (J J^T + damping I) x = err by Gaussian elimination with partial pivoting, dq = J^T x
            for i in range(k):
                for j in range(k):
                    acc = 0.0
                    for m in range(dof):
                        acc += J[i, m] * J[j, m]
                    G[i, j] = acc + (damping if i == j else 0.0)
                G[i, k] = err[i]
            for c in range(k):
                piv = c
                for i in range(c + 1, k):
                    if abs(G[i, c]) > abs(G[piv, c]):
                        piv = i
                if piv != c:
                    for j in range(k + 1):
                        G[c, j], G[piv, j] = G[piv, j], G[c, j]
                for i in range(c + 1, k):
                    f = G[i, c] / G[c, c]
                    for j in range(c, k + 1):
                        G[i, j] -= f * G[c, j]
            for c in range(k - 1, -1, -1):
                acc = G[c, k]
                for j in range(c + 1, k):
                    acc -= G[c, j] * G[j, k]
                G[c, k] = acc / G[c, c]
            norm2 = 0.0
            for j in range(dof):
                acc = 0.0
                for i in range(k):
                    acc += J[i, j] * G[i, k]
                dq[j] = acc
                norm2 += acc * acc
            scale = min(1.0, max_step / max(np.sqrt(norm2), 1e-12))
            for j in range(dof):
                q[r, j] = min(max(q[r, j] + dq[j] * scale, lower[j]), upper[j])
    return out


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
