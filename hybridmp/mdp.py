"""The paper's motion-planning step, in one place for the trainer and the planner.

One action convention everywhere (replay buffer, experts, reward model, rollouts): an action is
a **unit joint-space direction** ``(dof,)``. The actor's raw output is turned into one by
:func:`normalize` (numpy) / :func:`normalize_torch`; the step then moves the joints by
``step_size`` along it (:func:`next_joints`), truncating joint moves past the limits. The
truncated length costs ``limit_penalty`` per step length (the authors' code:
``0.05 * |truncated| / 0.025``, i.e. 2 per radian). A transition is *free* (``free_reward``),
*goal* (end-effector point within ``goal_tolerance`` of the goal) or *collision*; collisions are
decided elsewhere (the certified motion check of :class:`hybridmp.collision.CollisionWorld`).

Observation layout of the actor and critic: ``[joints (dof), goal (task_dim)]`` per row
(:func:`observation`), plus, for image policies, an embedding of the workspace image.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

FREE, GOAL, COLLISION = 0, 1, 2
"""Transition classes."""
CLASS_NAMES = ("free", "goal", "collision")
"""Names of the transition classes, by index."""


@dataclass(frozen=True)
class MDPConfig:
    """Settings of the planning MDP (the paper's values by default)."""

    step_size: float = 0.025
    """L2 length of one joint-space step (rad)."""
    goal_tolerance: float = 0.04
    """End-effector distance to the goal (m) that counts as reached."""
    free_reward: float = -0.01
    """Reward of a free-space step (the paper's -epsilon)."""
    goal_reward: float = 1.0
    """Reward of a step that reaches the goal."""
    collision_reward: float = -1.0
    """Reward of a step that collides."""
    limit_penalty: float = 0.05
    """Penalty per *step length* of motion truncated at the joint limits (the authors' code:
    ``0.05 * |truncated| / step_size``)."""
    max_steps_factor: float = 1.5
    """Step cap as a multiple of the expert path's step count (the authors' rule)."""
    max_steps: int = 200
    """Step cap for queries without an expert path."""

    def __post_init__(self) -> None:
        if not self.step_size > 0 or not self.goal_tolerance > 0:
            raise ValueError("step_size and goal_tolerance must be positive")
        if self.max_steps < 1 or not self.max_steps_factor > 0:
            raise ValueError("max_steps and max_steps_factor must be positive")
        if self.limit_penalty < 0:
            raise ValueError(f"limit_penalty must be >= 0, got {self.limit_penalty}")

    @property
    def penalty_per_rad(self) -> float:
        """Reward lost per radian of truncated motion (``limit_penalty / step_size``)."""
        return self.limit_penalty / self.step_size

    @property
    def class_rewards(self) -> tuple[float, float, float]:
        """Rewards of the free, goal and collision classes (before the limit penalty)."""
        return (self.free_reward, self.goal_reward, self.collision_reward)

    def episode_cap(self, expert_steps: int | None) -> int:
        """Step cap of an episode whose expert path has ``expert_steps`` steps (None: no expert)."""
        if expert_steps is None or expert_steps <= 0:
            return self.max_steps
        return max(1, math.ceil(self.max_steps_factor * expert_steps))


# ------------------------------------------------------------------------------ numpy
def normalize(actions: np.ndarray) -> np.ndarray:
    """Unit directions ``(N, dof)`` of raw actions (zero rows stay zero)."""
    actions = np.asarray(actions, float)
    norm = np.linalg.norm(actions, axis=-1, keepdims=True)
    return np.where(norm > 1e-12, actions / np.maximum(norm, 1e-12), 0.0)


def next_joints(q: np.ndarray, directions: np.ndarray, lower: np.ndarray, upper: np.ndarray,
                step_size: float) -> tuple[np.ndarray, np.ndarray]:
    """Joints after one step and the truncated length.

    ``q`` ``(N, dof)`` rad, ``directions`` ``(N, dof)`` unit directions (normalised here again,
    so any non-zero vector works). Returns ``q_next (N, dof)`` (clipped to the limits) and
    ``truncated (N,)``: rad of motion cut off at the limits.
    """
    raw = np.asarray(q, float) + step_size * normalize(directions)
    q_next = np.clip(raw, lower, upper)
    return q_next, np.linalg.norm(raw - q_next, axis=-1)


def goal_reached(task_points: np.ndarray, goals: np.ndarray, tolerance: float) -> np.ndarray:
    """``(N,)`` bool: end-effector points ``(N, task_dim)`` within ``tolerance`` of ``goals``."""
    return np.linalg.norm(np.asarray(task_points) - np.asarray(goals), axis=-1) <= tolerance


def rewards(classes: np.ndarray, truncated: np.ndarray, config: MDPConfig) -> np.ndarray:
    """True rewards ``(N,)`` of transitions with ``classes`` and ``truncated`` lengths (rad)."""
    base = np.asarray(config.class_rewards, float)[np.asarray(classes, int)]
    return base - config.penalty_per_rad * np.asarray(truncated, float)


def observation(joints: np.ndarray, goals: np.ndarray) -> np.ndarray:
    """The actor's and critic's input rows ``[joints, goal]`` ``(N, dof + task_dim)`` (float32)."""
    return np.concatenate([np.asarray(joints, np.float32), np.asarray(goals, np.float32)], axis=-1)


# ------------------------------------------------------------------------------ torch
def normalize_torch(actions):
    """Torch version of :func:`normalize` (differentiable; zero rows stay ~zero)."""
    import torch

    return actions / torch.linalg.vector_norm(actions, dim=-1, keepdim=True).clamp_min(1e-12)


def next_joints_torch(q, directions, lower, upper, step_size: float):
    """Torch version of :func:`next_joints` (differentiable in ``directions`` almost everywhere).

    ``directions`` must already be unit directions. Returns ``(q_next, truncated)``."""
    import torch

    raw = q + step_size * directions
    q_next = torch.maximum(torch.minimum(raw, upper), lower)
    truncated = torch.linalg.vector_norm(raw - q_next + 1e-12, dim=-1)
    return q_next, truncated


def observation_torch(joints, goals):
    """Torch version of :func:`observation`."""
    import torch

    return torch.cat([joints, goals], dim=-1)


__all__ = [
    "CLASS_NAMES", "COLLISION", "FREE", "GOAL", "MDPConfig", "goal_reached", "next_joints",
    "next_joints_torch", "normalize", "normalize_torch", "observation", "observation_torch", "rewards",
]
