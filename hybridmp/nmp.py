"""Neural motion planning: roll a trained actor out into candidate joint paths, then certify them.

:func:`rollout` steps ``N`` queries together: at each step the actor gives a unit direction for
every unfinished row, the joints move by the MDP step (:func:`hybridmp.mdp.next_joints`) and a
row stops when its end-effector point is within the goal tolerance or its step cap is reached.
The rollout is kinematic: collisions are decided afterwards by :func:`certify`, which runs the
certified motion check over every segment in one batch. Because the actor is deterministic and
does not see collisions, "the rollout reaches the goal and every segment up to it is
certified" is exactly the environment's success (goal before any collision, within the cap).

:class:`NumpyActor` evaluates the actor's MLP in numpy: at batch 1 a 4x200 MLP costs a few tens
of microseconds there, less than torch's per-call overhead.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .mdp import MDPConfig, goal_reached, normalize, observation


class NumpyActor:
    """The actor's forward pass in numpy (float64), from a :class:`hybridmp.networks.Actor`.

    Call with observation rows ``(N, obs_dim)`` (and, for image policies, embeddings
    ``(N, embed_dim)``) to get unit directions ``(N, dof)``.
    """

    def __init__(self, actor) -> None:
        import torch

        layers = [m for m in actor.body if isinstance(m, torch.nn.Linear)]
        self.weights = [m.weight.detach().cpu().double().numpy().T.copy() for m in layers]
        self.biases = [m.bias.detach().cpu().double().numpy().copy() for m in layers]
        self.offset = actor.obs_offset.detach().cpu().double().numpy()
        self.scale = actor.obs_scale.detach().cpu().double().numpy()
        self.image = actor.encoder is not None
        self.dof = actor.dof
        self.unit = True  # its directions have unit norm: the rollout need not normalise them again
        n = len(self.offset)  # ((x - offset) / scale) @ W0 + b0 = x @ W0' + b0'
        self._w0 = self.weights[0][:n] / self.scale[:, None]
        self._b0 = self.biases[0] - (self.offset / self.scale) @ self.weights[0][:n]

    def __call__(self, obs: np.ndarray, embedding: np.ndarray | None = None) -> np.ndarray:
        x = np.asarray(obs, float)
        if x.ndim == 2 and len(x) == 1:
            # One row goes through BLAS's matrix-vector kernel, which rounds differently from the
            # matrix-matrix one; a duplicated row makes a single rollout bit-identical to the
            # same row in a batch (Planner.plan and plan_many agree exactly).
            return self(np.repeat(x, 2, axis=0), None if embedding is None else np.repeat(embedding, 2, axis=0))[:1]
        if self.image:
            if embedding is None:
                raise ValueError("an image policy needs the workspace embedding")
            x = np.concatenate([(x - self.offset) / self.scale, embedding], axis=-1) @ self.weights[0]
            x += self.biases[0]
        else:  # the observation scaling is folded into the first layer
            x = x @ self._w0
            x += self._b0
        for w, b in zip(self.weights[1:], self.biases[1:]):
            np.maximum(x, np.expm1(np.minimum(x, 0.0)), out=x)  # ELU of the layer before
            x = x @ w
            x += b
        np.tanh(x, out=x)
        x /= np.maximum(np.sqrt(np.einsum("ij,ij->i", x, x))[:, None], 1e-6) if x.ndim == 2 else \
            max(float(np.sqrt(x @ x)), 1e-6)
        return x


@dataclass
class Rollout:
    """Candidate paths of ``N`` queries."""

    paths: np.ndarray
    """``(N, T + 1, dof)`` joints; row ``i`` is meaningful up to ``steps[i]`` (then repeated)."""
    steps: np.ndarray
    """``(N,)`` steps taken (the last one reached the goal if ``reached``)."""
    reached: np.ndarray
    """``(N,)`` bool: the end-effector point came within the goal tolerance."""

    def path(self, i: int) -> np.ndarray:
        """Joints ``(steps[i] + 1, dof)`` of query ``i``."""
        return self.paths[i, : self.steps[i] + 1]


def rollout(actor, robot, starts: np.ndarray, goals: np.ndarray, *, mdp: MDPConfig | None = None,
            max_steps: int | np.ndarray = 200, embedding: np.ndarray | None = None,
            tolerance: float | np.ndarray | None = None) -> Rollout:
    """Roll the actor out from ``starts`` ``(N, dof)`` toward end-effector goals ``goals``
    ``(N, task_dim)`` (m) (for a goal-joints policy, goal rows ``(N, task_dim + dof)``: the
    point, then the goal's joints; the goal test reads the point).

    ``actor``: a :class:`NumpyActor` or any callable ``(obs, embedding) -> directions``;
    ``max_steps``: one cap or ``(N,)`` caps; ``embedding``: ``(N, E)`` image embeddings for image
    policies; ``tolerance``: one goal radius or ``(N,)`` radii (m; default the MDP's). A start
    already within the tolerance takes no step.
    """
    mdp = mdp or MDPConfig()
    q = np.array(starts, float, ndmin=2)
    goals = np.array(goals, float, ndmin=2)
    n = len(q)
    caps = np.broadcast_to(np.asarray(max_steps, int), (n,)).copy()
    tol = np.broadcast_to(np.asarray(mdp.goal_tolerance if tolerance is None else tolerance, float), (n,))
    horizon = int(caps.max()) if n else 0
    paths = np.empty((n, horizon + 1, robot.dof))
    paths[:, 0] = q
    steps = np.zeros(n, int)
    points = goals[:, : robot.task_dim]
    reached = goal_reached(robot.task_position(q), points, tol) if n else np.zeros(0, bool)
    active = ~reached & (caps > 0)
    for t in range(horizon):
        rows = np.flatnonzero(active)
        if len(rows) == 0:
            paths[:, t + 1:] = paths[:, t: t + 1]
            break
        emb = embedding[rows] if embedding is not None else None
        d = actor(observation(q[rows], goals[rows]), emb)
        q_new = _step(q[rows], d, robot.lower, robot.upper, mdp.step_size, getattr(actor, "unit", False))
        q[rows] = q_new
        paths[:, t + 1] = q
        steps[rows] += 1
        hit = goal_reached(robot.task_position(q_new), points[rows], tol[rows])
        reached[rows] = hit
        active[rows] = ~hit & (steps[rows] < caps[rows])
    return Rollout(paths, steps, reached)


@dataclass
class Attempt:
    """One query's neural attempt: the rolled-out path and how far it is certified."""

    path: np.ndarray
    """``(T + 1, dof)`` joints from the start, 0.025-rad steps (the MDP's step size): the whole
    rollout, or up to the end of the chunk where the check found the first invalid segment."""
    reached: bool
    """The last point of :attr:`path` is within the goal tolerance."""
    first_invalid: int
    """Index of the first segment the certified motion check rejects (``-1``: every segment of
    :attr:`path` is certified; ``0`` with an invalid start)."""

    @property
    def success(self) -> bool:
        """The rollout reached the goal and every segment of it is certified."""
        return self.reached and self.first_invalid < 0

    @property
    def certified(self) -> np.ndarray:
        """The certified prefix ``(K, dof)``: every point up to the first invalid segment."""
        return self.path if self.first_invalid < 0 else self.path[: self.first_invalid + 1]


def rollout_one(actor, world, start: np.ndarray, goal: np.ndarray, *, tolerance: float, step_size: float = 0.025,
                max_steps: int = 200, chunk: int = 64, embedding: np.ndarray | None = None) -> Attempt:
    """Roll the actor out for one query and certify it as it goes.

    Every ``chunk`` steps the new segments are checked in one batch (certified motion check of
    ``world``); the rollout stops at the chunk with the first invalid segment, so a path that
    collides early costs only that far. ``start`` ``(dof,)`` must be valid (not re-checked);
    ``goal`` ``(task_dim,)`` an end-effector point (m) (a goal-joints policy: the point, then
    the goal's joints), ``tolerance`` its radius (m).
    """
    robot = world.robot
    lower, upper = robot.lower, robot.upper
    path = np.empty((max_steps + 1, robot.dof))
    path[0] = start
    goal = np.asarray(goal, float).reshape(1, -1)
    # Two identical rows: the actor's matrix-matrix products then round exactly as for the same
    # row inside a batch (see NumpyActor), without copying the row at every step.
    obs = np.empty((2, robot.dof + goal.shape[1]), np.float32)  # as :func:`observation`
    obs[:, robot.dof:] = goal[0]
    emb = None if embedding is None else np.repeat(np.asarray(embedding, float).reshape(1, -1), 2, axis=0)
    unit = getattr(actor, "unit", False)
    q = np.array(start, float).reshape(1, -1)
    # The end effector moves at most ``speed`` m per step: far from the goal, the goal test
    # (forward kinematics) can skip the steps that provably cannot reach it.
    speed = robot.ee_speed_bound() * step_size
    point = goal[0, : robot.task_dim]
    dist = float(np.linalg.norm(robot.task_point(q[0]) - point))
    reached = dist <= tolerance
    skip = _steps_out_of_reach(dist, tolerance, speed)
    t = checked = 0
    while not reached and t < max_steps:
        obs[:, : robot.dof] = q[0]
        d = actor(obs, emb)[:1]
        q = _step(q, d, lower, upper, step_size, unit)
        t += 1
        path[t] = q[0]
        if skip > 0:
            skip -= 1
        else:
            dist = float(np.linalg.norm(robot.task_point(q[0]) - point))
            reached = dist <= tolerance
            skip = _steps_out_of_reach(dist, tolerance, speed)
        if reached or t == max_steps or t - checked == chunk:
            ok = world.is_motion_valid_batch(path[checked:t], path[checked + 1: t + 1])
            if not ok.all():
                return Attempt(path[: t + 1].copy(), reached, checked + int(np.argmin(ok)))
            checked = t
    return Attempt(path[: t + 1].copy(), reached, -1)


def _step(q: np.ndarray, d: np.ndarray, lower: np.ndarray, upper: np.ndarray, step_size: float,
          unit: bool) -> np.ndarray:
    """:func:`hybridmp.mdp.next_joints` (the same arithmetic); ``unit``: ``d`` already holds unit
    directions (a :class:`NumpyActor`'s output), so they are not normalised a second time."""
    return np.clip(q + step_size * (d if unit else normalize(d)), lower, upper)


def _steps_out_of_reach(dist: float, tolerance: float, speed: float) -> int:
    """How many next steps certainly end outside the goal ball (each moves <= ``speed`` m)."""
    if speed <= 0:
        return 0
    return max(math.ceil((dist - tolerance) / speed) - 1, 0) if dist > tolerance else 0


def attempts(result: Rollout, first_invalid: np.ndarray) -> list[Attempt]:
    """The :class:`Attempt` of every row of a batched :func:`rollout` and its :func:`certify`."""
    return [Attempt(result.path(i).copy(), bool(result.reached[i]), int(first_invalid[i]))
            for i in range(len(result.steps))]


def shortcut(world, path: np.ndarray) -> np.ndarray:
    """A shorter path with the same ends: from each kept point, jump to the farthest later
    point whose straight segment the certified motion check accepts (trying the last point,
    then halving the jump). Every returned segment is certified; ``path`` ``(T, dof)`` must be
    certified segment by segment already (consecutive points are always a valid jump)."""
    path = np.asarray(path, float)
    if len(path) <= 2:
        return path.copy()
    keep = [0]
    i, last = 0, len(path) - 1
    while i < last:
        j = last
        while j > i + 1 and not world._motion_valid(path[i], path[j]):
            j = i + (j - i) // 2
        keep.append(j)
        i = j
    return path[keep]


def certify(worlds, result: Rollout, *, world_index: np.ndarray | None = None) -> np.ndarray:
    """First invalid segment of every rolled-out path ``(N,)`` (``-1``: all certified).

    ``worlds``: one :class:`hybridmp.collision.CollisionWorld`, or a list indexed by
    ``world_index`` ``(N,)``. Every segment of every path is checked in one batch per world with
    the certified motion check (a path's start must be valid; an invalid start reports 0)."""
    from .collision import CollisionWorld

    if isinstance(worlds, CollisionWorld):
        worlds, world_index = [worlds], np.zeros(len(result.steps), int)
    n = len(result.steps)
    first = np.full(n, -1)
    for w in np.unique(world_index) if n else []:
        rows = np.flatnonzero(world_index == w)
        seg_rows = np.repeat(rows, result.steps[rows])
        seg_t = np.concatenate([np.arange(result.steps[r]) for r in rows]) if len(seg_rows) else np.zeros(0, int)
        world = worlds[w]
        bad_start = ~world.is_valid_batch(result.paths[rows, 0])
        first[rows[bad_start]] = 0
        if len(seg_rows):
            ok = world.is_motion_valid_batch(result.paths[seg_rows, seg_t], result.paths[seg_rows, seg_t + 1])
            for r, t in zip(seg_rows[~ok], seg_t[~ok]):
                if first[r] < 0 or t < first[r]:
                    first[r] = t
    return first


__all__ = ["Attempt", "NumpyActor", "Rollout", "attempts", "certify", "rollout", "rollout_one", "shortcut"]
