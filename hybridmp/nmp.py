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

from dataclasses import dataclass

import numpy as np

from .mdp import MDPConfig, goal_reached, next_joints, observation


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

    def __call__(self, obs: np.ndarray, embedding: np.ndarray | None = None) -> np.ndarray:
        x = (np.asarray(obs, float) - self.offset) / self.scale
        if self.image:
            if embedding is None:
                raise ValueError("an image policy needs the workspace embedding")
            x = np.concatenate([x, embedding], axis=-1)
        for i, (w, b) in enumerate(zip(self.weights, self.biases)):
            x = x @ w + b
            if i < len(self.weights) - 1:
                x = np.where(x > 0, x, np.expm1(np.minimum(x, 0.0)))
        out = np.tanh(x)
        return out / np.maximum(np.linalg.norm(out, axis=-1, keepdims=True), 1e-6)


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
            max_steps: int | np.ndarray = 200, embedding: np.ndarray | None = None) -> Rollout:
    """Roll the actor out from ``starts`` ``(N, dof)`` toward end-effector goals ``goals``
    ``(N, task_dim)`` (m).

    ``actor``: a :class:`NumpyActor` or any callable ``(obs, embedding) -> directions``;
    ``max_steps``: one cap or ``(N,)`` caps; ``embedding``: ``(N, E)`` image embeddings for image
    policies. A start already within the tolerance takes no step.
    """
    mdp = mdp or MDPConfig()
    q = np.array(starts, float, ndmin=2)
    goals = np.array(goals, float, ndmin=2)
    n = len(q)
    caps = np.broadcast_to(np.asarray(max_steps, int), (n,)).copy()
    horizon = int(caps.max()) if n else 0
    paths = np.empty((n, horizon + 1, robot.dof))
    paths[:, 0] = q
    steps = np.zeros(n, int)
    reached = goal_reached(robot.task_position(q), goals, mdp.goal_tolerance) if n else np.zeros(0, bool)
    active = ~reached & (caps > 0)
    for t in range(horizon):
        rows = np.flatnonzero(active)
        if len(rows) == 0:
            paths[:, t + 1:] = paths[:, t: t + 1]
            break
        emb = embedding[rows] if embedding is not None else None
        d = actor(observation(q[rows], goals[rows]), emb)
        q_new, _ = next_joints(q[rows], d, robot.lower, robot.upper, mdp.step_size)
        q[rows] = q_new
        paths[:, t + 1] = q
        steps[rows] += 1
        hit = goal_reached(robot.task_position(q_new), goals[rows], mdp.goal_tolerance)
        reached[rows] = hit
        active[rows] = ~hit & (steps[rows] < caps[rows])
    return Rollout(paths, steps, reached)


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


__all__ = ["NumpyActor", "Rollout", "certify", "rollout"]
