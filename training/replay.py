"""Replay buffer and HER relabelling for DDPG-MP.

One transition record everywhere: :class:`training.experts.Transitions` (joints, unit action
directions, true rewards, next joints, classes, goals, workspace). The buffer is a ring of
preallocated numpy arrays (float32); :meth:`ReplayBuffer.state` / :meth:`ReplayBuffer.from_state`
give plain arrays for checkpoints.

:func:`her_future` is HER's ``future`` strategy: for every step of an episode, ``k`` copies with
the goal replaced by the end-effector point of a state reached later in the same episode (and,
for goal-joints rows, by its joints); the class (goal or free) and the reward are recomputed for
the new goal, collisions stay collisions.
"""

from __future__ import annotations

import numpy as np

from hybridmp.mdp import COLLISION, FREE, GOAL, MDPConfig, goal_reached, rewards

from .experts import Transitions

_FIELDS = {"joints": "dof", "actions": "dof", "next_joints": "dof", "goals": "task", "rewards": None,
           "classes": None, "workspace": None}
_DTYPES = {"classes": np.int8, "workspace": np.int32, "demo": np.bool_}
_FLAGS = ("demo",)
"""Per-row flags beside the transition fields: ``demo`` marks an expert demonstration's rows
(``--demo-bc``). Checkpoints written before a flag existed load with it False."""


class ReplayBuffer:
    """A ring buffer of at most ``capacity`` transitions."""

    def __init__(self, capacity: int, dof: int, task_dim: int) -> None:
        if capacity < 1:
            raise ValueError(f"capacity must be >= 1, got {capacity}")
        self.capacity, self.dof, self.task_dim = int(capacity), dof, task_dim
        self.data: dict[str, np.ndarray] = {}
        for name, width in _FIELDS.items():
            shape = (self.capacity,) if width is None else (self.capacity, dof if width == "dof" else task_dim)
            self.data[name] = np.zeros(shape, _DTYPES.get(name, np.float32))
        for name in _FLAGS:
            self.data[name] = np.zeros(self.capacity, _DTYPES[name])
        self.size = 0
        self.cursor = 0
        self.added = 0
        """Transitions added in all (also those overwritten since)."""

    def __len__(self) -> int:
        return self.size

    def add(self, tr: Transitions, *, demo: bool = False) -> None:
        """Append ``tr`` (overwriting the oldest rows once full); ``demo``: they are an expert
        demonstration's."""
        n = len(tr)
        if n == 0:
            return
        if n > self.capacity:
            tr = Transitions(**{k: getattr(tr, k)[-self.capacity:] for k in _FIELDS})
            n = self.capacity
        idx = (self.cursor + np.arange(n)) % self.capacity
        for name in _FIELDS:
            self.data[name][idx] = getattr(tr, name)
        self.data["demo"][idx] = demo
        self.cursor = int((self.cursor + n) % self.capacity)
        self.size = min(self.capacity, self.size + n)
        self.added += n

    def sample(self, batch: int, rng: np.random.Generator) -> dict[str, np.ndarray]:
        """``batch`` rows drawn uniformly with replacement (arrays by field name)."""
        if self.size == 0:
            raise ValueError("cannot sample from an empty replay buffer")
        return self.rows(rng.integers(self.size, size=batch))

    def rows(self, idx: np.ndarray) -> dict[str, np.ndarray]:
        """The rows ``idx`` (indices below ``len(self)``; arrays by field name)."""
        idx = np.asarray(idx)
        if len(idx) and (idx.min() < 0 or idx.max() >= self.size):
            raise IndexError(f"replay rows must be in [0, {self.size}), got [{idx.min()}, {idx.max()}]")
        return {name: arr[idx] for name, arr in self.data.items()}

    def demo_rows(self) -> np.ndarray:
        """Indices of the rows that are expert demonstrations' (``(M,)``, ascending)."""
        return np.flatnonzero(self.data["demo"][: self.size])

    def state(self) -> dict[str, np.ndarray | int]:
        """Plain arrays and counters (only the filled rows) for a checkpoint."""
        order = np.arange(self.size) if self.size < self.capacity else \
            (self.cursor + np.arange(self.capacity)) % self.capacity  # oldest first
        return {"capacity": self.capacity, "added": self.added,
                **{name: arr[order].copy() for name, arr in self.data.items()}}

    @classmethod
    def from_state(cls, state: dict, dof: int, task_dim: int) -> ReplayBuffer:
        buf = cls(int(state["capacity"]), dof, task_dim)
        n = len(state["rewards"])
        for name in _FIELDS:
            buf.data[name][:n] = state[name]
        for name in _FLAGS:
            if name in state:
                buf.data[name][:n] = state[name]
        buf.size = n
        buf.cursor = n % buf.capacity
        buf.added = int(state["added"])
        return buf


def sample_state(state: dict, n: int, rng: np.random.Generator) -> dict[str, np.ndarray | int]:
    """``n`` rows of a buffer's :meth:`ReplayBuffer.state` drawn uniformly without replacement
    (all of them when it has fewer), still oldest first, in the same format: a compact
    checkpoint's share of the buffer."""
    if n < 0:
        raise ValueError(f"n must be >= 0, got {n}")
    size = len(state["rewards"])
    keep = np.sort(rng.choice(size, size=min(n, size), replace=False))
    return {"capacity": state["capacity"], "added": len(keep),
            **{name: state[name][keep] for name in (*_FIELDS, *_FLAGS) if name in state}}


def her_future(episode: Transitions, robot, mdp: MDPConfig, k: int, rng: np.random.Generator) -> Transitions:
    """HER ``future`` relabelling of one episode's transitions (in time order).

    For each step ``t`` and each of ``k`` draws, a step ``t' >= t`` of the same episode whose
    move happened (not a collision) is picked uniformly, and its reached end-effector point
    becomes the goal. The class is recomputed (``GOAL`` if step ``t``'s next joints are within
    the tolerance of the new goal, else ``FREE``; collisions stay ``COLLISION``) and so is the
    reward (limit penalty included). Returns up to ``k * T`` transitions.
    """
    n = len(episode)
    moved = np.flatnonzero(episode.classes != COLLISION)
    width = episode.goals.shape[1]  # goal-joints rows (point, joints) are wider than task_dim
    if n == 0 or k <= 0 or len(moved) == 0:
        return Transitions.empty(robot.dof, width)
    t = np.repeat(np.arange(n), k)
    # future moved steps of each t: moved[j] >= t; pick one uniformly
    lo = np.searchsorted(moved, t)
    ok = lo < len(moved)
    t, lo = t[ok], lo[ok]
    pick = moved[lo + (rng.random(len(t)) * (len(moved) - lo)).astype(int)]
    achieved = robot.task_position(episode.next_joints[pick])
    truncated = _truncation(episode, t, robot, mdp)
    collided = episode.classes[t] == COLLISION
    hit = goal_reached(robot.task_position(episode.next_joints[t]), achieved, mdp.goal_tolerance)
    if width > robot.task_dim:  # the relabelled goal's joints: the state reached
        achieved = np.concatenate([achieved, episode.next_joints[pick]], axis=1)
    classes = np.where(collided, COLLISION, np.where(hit, GOAL, FREE))
    return Transitions(episode.joints[t], episode.actions[t], rewards(classes, truncated, mdp), episode.next_joints[t],
                       classes, achieved, episode.workspace[t])


def _truncation(episode: Transitions, t: np.ndarray, robot, mdp: MDPConfig) -> np.ndarray:
    raw = episode.joints[t] + mdp.step_size * episode.actions[t]
    return np.linalg.norm(raw - np.clip(raw, robot.lower, robot.upper), axis=1)


__all__ = ["ReplayBuffer", "her_future", "sample_state"]
