"""The paper's motion-planning MDP as a batched kinematic environment on hybridmp's collision world.

State ``s_t = (w, c_t)``: the context ``w`` (the goal point ``g``; for vision also the workspace's
occupancy image) and the joints ``c_t``. An action is a joint-space direction, rescaled to a step
of :attr:`EnvConfig.step_size` (L2, rad). Joint moves past a limit are truncated; the truncated
length in steps times :attr:`EnvConfig.limit_penalty` (0.05, the authors' value) is subtracted
from the reward. Each transition is
``free``, ``goal`` (end-effector point within :attr:`EnvConfig.goal_tolerance` of ``g``) or
``collision``, decided with the certified motion check (no tunnelling between samples);
rewards are -0.01 / +1 / -1. An episode ends on goal or collision, or is truncated at its step
cap: ``ceil(max_steps_factor * expert steps)`` when the query carries an expert path (the
authors' 1.5x), else :attr:`EnvConfig.max_steps`.

Everything is batched: ``N`` episodes step together, numpy arrays in and out.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from hybridmp.collision import CollisionWorld, WorldGroup
from hybridmp.errors import CollisionError, JointLimitError
from hybridmp.mdp import (
    CLASS_NAMES,
    COLLISION,
    FREE,
    GOAL,
    MDPConfig,
    goal_reached,
    next_joints,
    normalize,
    rewards,
)
from hybridmp.scenarios import Workspace

EnvConfig = MDPConfig
"""The environment's settings: :class:`hybridmp.mdp.MDPConfig` (one definition for the trainer
and the planner)."""


def normalize_actions(actions: np.ndarray, step_size: float) -> np.ndarray:
    """Steps ``(N, dof)`` of L2 length ``step_size`` along raw actions (zero actions stay zero)."""
    return step_size * normalize(actions)


def step_transitions(
    worlds: CollisionWorld | Sequence[CollisionWorld] | WorldGroup,
    q: np.ndarray,
    actions: np.ndarray,
    goals: np.ndarray,
    config: EnvConfig,
    *,
    world_index: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """One batched MDP step (a pure function of its inputs).

    Args:
        worlds: one collision world, or a list (or a :class:`WorldGroup`, checked in one
            batch) indexed by ``world_index`` (vision).
        q: ``(N, dof)`` current joints.
        actions: ``(N, dof)`` joint directions (the one action convention: unit directions;
            any non-zero vector is normalised, :func:`hybridmp.mdp.next_joints`).
        goals: ``(N, task_dim)`` goal points (m).
        config: environment settings.
        world_index: ``(N,)`` world of each row when ``worlds`` is a list.

    Returns:
        ``q_next (N, dof)`` (joints after truncation), ``classes (N,)`` (FREE/GOAL/COLLISION),
        ``rewards (N,)`` and ``truncated (N,)`` (rad of motion cut off at the limits).
    """
    group = None
    if isinstance(worlds, WorldGroup):
        group, worlds = worlds, worlds.worlds
    if isinstance(worlds, CollisionWorld):
        worlds, world_index = [worlds], np.zeros(len(q), int)
    elif world_index is None:
        if len(worlds) != 1:
            raise ValueError("world_index is required when several worlds are given")
        world_index = np.zeros(len(q), int)
    robot = worlds[0].robot
    q = np.asarray(q, float)
    q_next, truncated = next_joints(q, actions, robot.lower, robot.upper, config.step_size)
    if group is not None:
        valid = group.is_motion_valid_batch(world_index, q, q_next)
    else:
        valid = np.empty(len(q), bool)
        for w in np.unique(world_index):
            rows = np.flatnonzero(world_index == w)
            valid[rows] = worlds[w].is_motion_valid_batch(q[rows], q_next[rows])
    reached = goal_reached(robot.task_position(q_next), goals, config.goal_tolerance)
    classes = np.where(~valid, COLLISION, np.where(reached, GOAL, FREE))
    return q_next, classes, rewards(classes, truncated, config), truncated


def episode_cap(expert_steps: int | None, config: EnvConfig) -> int:
    """Step cap of an episode whose expert path has ``expert_steps`` steps (None: no expert)."""
    return config.episode_cap(expert_steps)


class BatchEnv:
    """``N`` episodes of the planning MDP stepping together.

    Args:
        worlds: collision worlds of the workspaces (one for simple/hard, many for vision).
        config: environment settings.
        images: optional ``(W, 55, 111)`` occupancy images of the workspaces (vision context).

    Use :meth:`reset` with the queries to start (start joints, goal points, workspace index and
    optional expert step counts), then :meth:`step` with ``(N, dof)`` actions.
    """

    def __init__(self, worlds: Sequence[CollisionWorld], config: EnvConfig | None = None,
                 *, images: np.ndarray | None = None) -> None:
        if not worlds:
            raise ValueError("BatchEnv needs at least one collision world")
        self.worlds = list(worlds)
        self.robot = self.worlds[0].robot
        try:  # one batched motion check across workspaces when the worlds allow it
            self._checker: WorldGroup | list[CollisionWorld] = WorldGroup(self.worlds)
        except ValueError:
            self._checker = self.worlds
        self.config = config or EnvConfig()
        self.images = images
        self.q = np.empty((0, self.robot.dof))
        self.goals = np.empty((0, self.robot.task_dim))
        self.workspace = np.empty(0, int)
        self.t = np.empty(0, int)
        self.cap = np.empty(0, int)
        self.done = np.empty(0, bool)

    @classmethod
    def from_workspaces(cls, robot, workspaces: Sequence[Workspace], config: EnvConfig | None = None,
                        *, with_images: bool = False) -> BatchEnv:
        base = CollisionWorld(robot)
        worlds = [base.with_obstacles(ws.obstacles) for ws in workspaces]
        images = np.stack([ws.image() for ws in workspaces]) if with_images else None
        return cls(worlds, config, images=images)

    @property
    def n(self) -> int:
        """Number of episodes in the batch."""
        return len(self.q)

    def reset(self, starts: np.ndarray, goals: np.ndarray, *, workspace: np.ndarray | None = None,
              expert_steps: np.ndarray | None = None) -> dict[str, np.ndarray]:
        """Start ``N`` episodes: ``starts (N, dof)``, ``goals (N, task_dim)``; returns the observation.

        Raises :class:`hybridmp.HybridMPError` subclasses for starts of the wrong shape, with
        NaN/inf, outside the joint limits or in collision, and ``ValueError`` for bad goals or
        workspace indices.
        """
        n = len(np.asarray(starts))
        self.resize(n)
        self.reset_rows(np.arange(n), starts, goals, workspace=workspace, expert_steps=expert_steps)
        return self.observation()

    def resize(self, n: int) -> None:
        """Make room for ``n`` episodes, all finished (idle) until :meth:`reset_rows` starts them."""
        k = self.robot.task_dim
        self.q = np.tile(0.5 * (self.robot.lower + self.robot.upper), (n, 1))
        self.goals = np.zeros((n, k))
        self.workspace = np.zeros(n, int)
        self.t = np.zeros(n, int)
        self.cap = np.full(n, self.config.max_steps)
        self.done = np.ones(n, bool)

    def reset_rows(self, rows: np.ndarray, starts: np.ndarray, goals: np.ndarray, *,
                   workspace: np.ndarray | None = None, expert_steps: np.ndarray | None = None) -> None:
        """(Re)start the episodes of ``rows`` (the other rows carry on)."""
        rows = np.asarray(rows, int).reshape(-1)
        starts = self.robot.check_configuration(starts, "starts", batch=True)
        if len(starts) != len(rows):
            raise ValueError(f"{len(rows)} rows but {len(starts)} starts")
        goals = np.asarray(goals, float)
        if goals.shape != (len(rows), self.robot.task_dim):
            raise ValueError(f"goals must have shape ({len(rows)}, {self.robot.task_dim}), got {goals.shape}")
        if not np.all(np.isfinite(goals)):
            raise ValueError("goals contain NaN or inf")
        ws = np.zeros(len(rows), int) if workspace is None else np.asarray(workspace, int).reshape(-1)
        if len(ws) != len(rows) or np.any(ws < 0) or np.any(ws >= len(self.worlds)):
            raise ValueError(f"workspace indices must be {len(rows)} integers in [0, {len(self.worlds)})")
        if not np.all(self.robot.within_limits(starts)):
            raise JointLimitError("some starts are outside the joint limits")
        for w in np.unique(ws):
            sel = ws == w
            if not np.all(self.worlds[w].is_valid_batch(starts[sel])):
                raise CollisionError(f"some starts are in collision in workspace {w}")
        steps = [None] * len(rows) if expert_steps is None else list(expert_steps)
        self.q[rows] = starts
        self.goals[rows] = goals
        self.workspace[rows] = ws
        self.cap[rows] = [episode_cap(s, self.config) for s in steps]
        self.t[rows] = 0
        self.done[rows] = False

    def observation(self) -> dict[str, np.ndarray]:
        """``{"joints": (N, dof), "goal": (N, task_dim)[, "image": (N, 55, 111)], "workspace": (N,)}``."""
        obs = {"joints": self.q.copy(), "goal": self.goals.copy(), "workspace": self.workspace.copy()}
        if self.images is not None:
            obs["image"] = self.images[self.workspace]
        return obs

    def step(self, actions: np.ndarray) -> tuple[dict, np.ndarray, np.ndarray, np.ndarray, dict]:
        """Advance every running episode by one step.

        Returns ``obs, rewards (N,), terminated (N,), truncated (N,), info`` where
        ``info["classes"]`` holds the transition classes, ``info["active"]`` the episodes that
        were still running (finished episodes do not move and get reward 0) and
        ``info["next_joints"]`` the joints each step led to (for a collision: the colliding
        target, while the episode's joints stay where they were).
        """
        actions = np.asarray(actions, float)
        if actions.shape != self.q.shape:
            raise ValueError(f"actions must have shape {self.q.shape}, got {actions.shape}")
        if not np.all(np.isfinite(actions)):
            raise ValueError("actions contain NaN or inf")
        active = ~self.done
        rewards = np.zeros(self.n)
        classes = np.full(self.n, FREE)
        terminated = np.zeros(self.n, bool)
        limit_cut = np.zeros(self.n)
        next_joints = self.q.copy()
        if active.any():
            rows = np.flatnonzero(active)
            q_next, cls, rew, cut = step_transitions(self._checker, self.q[rows], actions[rows], self.goals[rows],
                                                     self.config, world_index=self.workspace[rows])
            # a colliding step does not move the arm (the episode ends before it)
            moved = cls != COLLISION
            self.q[rows[moved]] = q_next[moved]
            rewards[rows], classes[rows], limit_cut[rows] = rew, cls, cut
            next_joints[rows] = q_next
            terminated[rows] = cls != FREE
            self.t[rows] += 1
        truncated = active & ~terminated & (self.t >= self.cap)
        self.done |= terminated | truncated
        info = {"classes": classes, "active": active, "limit_truncation": limit_cut,
                "next_joints": next_joints}
        return self.observation(), rewards, terminated, truncated, info


__all__ = ["CLASS_NAMES", "COLLISION", "FREE", "GOAL", "BatchEnv", "EnvConfig", "episode_cap", "normalize_actions",
           "step_transitions"]
