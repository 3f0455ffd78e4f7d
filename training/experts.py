"""The OMPL expert of DDPG-MP: planned paths turned into scored MDP transitions.

When an exploration episode fails, the paper plans the same query with a sampling-based planner
and adds the path, cut into environment steps, to the replay buffer as demonstrations (at most
8 per 16-episode cycle). Here:

* :func:`expert_path` plans start -> end-effector goal with OMPL (goal configurations from IK,
  collision-filtered, as :meth:`hybridmp.Planner.goal_configurations` does);
* :func:`resample_path` cuts the joint path into points exactly ``step`` apart (L2 chord) that
  lie on the path;
* :func:`score_path` walks those points with :func:`training.env.step_transitions` — the
  environment's own step function, so every stored transition (reward, class, next joints) is
  exactly what the environment would return for that action;
* :func:`demonstration` / :func:`demonstrations` combine them for failed episodes.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, fields

import numpy as np

from hybridmp.collision import CollisionWorld
from hybridmp.goals import EndEffectorGoal
from hybridmp.ik import IKOptions
from hybridmp.ik import goal_configurations as ik_goal_configurations
from hybridmp.ompl_planner import OMPLOptions, OMPLPlanner, seed_ompl  # seed_ompl: re-exported

from .env import COLLISION, FREE, GOAL, EnvConfig, step_transitions

__all__ = [
    "Transitions",
    "demonstration",
    "demonstrations",
    "expert_path",
    "goal_configurations",
    "resample_path",
    "score_path",
    "seed_ompl",
]


@dataclass
class Transitions:
    """A batch of ``T`` MDP transitions (one row per environment step)."""

    joints: np.ndarray
    """``(T, dof)`` joints before the step (rad)."""
    actions: np.ndarray
    """``(T, dof)`` unit-norm joint directions (what the actor outputs; the environment rescales
    them to :attr:`EnvConfig.step_size`)."""
    rewards: np.ndarray
    """``(T,)`` rewards as returned by :func:`step_transitions` (the true reward)."""
    next_joints: np.ndarray
    """``(T, dof)`` joints the step led to (for a collision: the colliding target)."""
    classes: np.ndarray
    """``(T,)`` int transition classes (FREE / GOAL / COLLISION)."""
    goals: np.ndarray
    """``(T, task_dim)`` goal points (m); for goal-joints training ``(T, task_dim + dof)``: the
    point, then the goal's joints."""
    workspace: np.ndarray
    """``(T,)`` int workspace index of each row."""

    def __post_init__(self) -> None:
        self.joints = np.asarray(self.joints, float)
        self.actions = np.asarray(self.actions, float)
        self.rewards = np.asarray(self.rewards, float).reshape(-1)
        self.next_joints = np.asarray(self.next_joints, float)
        self.classes = np.asarray(self.classes, np.int64).reshape(-1)
        self.goals = np.asarray(self.goals, float)
        self.workspace = np.asarray(self.workspace, np.int64).reshape(-1)
        n = len(self.rewards)
        for f in fields(self):
            arr = getattr(self, f.name)
            if len(arr) != n:
                raise ValueError(f"Transitions.{f.name} has {len(arr)} rows, expected {n}")
        for name in ("joints", "actions", "next_joints", "goals"):
            if getattr(self, name).ndim != 2:
                raise ValueError(f"Transitions.{name} must be 2-D, got shape {getattr(self, name).shape}")
        if self.actions.shape != self.joints.shape or self.next_joints.shape != self.joints.shape:
            raise ValueError("Transitions.joints, actions and next_joints must have the same shape")

    def __len__(self) -> int:
        return len(self.rewards)

    @property
    def dof(self) -> int:
        return self.joints.shape[1]

    @property
    def terminal(self) -> np.ndarray:
        """``(T,)`` bool: the step ended its episode (goal or collision)."""
        return self.classes != FREE

    @classmethod
    def empty(cls, dof: int, task_dim: int) -> Transitions:
        """Zero transitions of the given dimensions."""
        z = np.empty((0, dof))
        return cls(z, z.copy(), np.empty(0), z.copy(), np.empty(0, np.int64),
                   np.empty((0, task_dim)), np.empty(0, np.int64))

    @classmethod
    def concatenate(cls, items: Sequence[Transitions], *, dof: int | None = None,
                    task_dim: int | None = None) -> Transitions:
        """Rows of ``items`` one after another; with no items, ``dof`` and ``task_dim`` give the
        dimensions of the empty result."""
        items = list(items)
        if not items:
            if dof is None or task_dim is None:
                raise ValueError("concatenate of no Transitions needs dof and task_dim")
            return cls.empty(dof, task_dim)
        return cls(**{f.name: np.concatenate([getattr(t, f.name) for t in items]) for f in fields(cls)})


def resample_path(path: np.ndarray, step: float = 0.025) -> np.ndarray:
    """Points ``(M, dof)`` on the piecewise-linear joint path ``path`` ``(K, dof)``.

    The first point is ``path[0]``; each next point is the first point further along the path
    whose L2 distance to the previous one is exactly ``step`` (so one environment step of length
    ``step`` goes from each point to the next). Within a segment the points lie on that segment,
    whose motion the planner certified; across a corner the chord between two points cuts the
    corner slightly (by at most ``step`` times the half-angle's sine), which is why
    :func:`score_path` checks every step again. The last point is ``path[-1]`` unless it is
    already the last point found; the final gap is ``<= step``.
    """
    if not step > 0:
        raise ValueError(f"step must be positive, got {step}")
    path = np.asarray(path, float)
    if path.ndim != 2 or len(path) == 0:
        raise ValueError(f"path must have shape (K, dof) with K >= 1, got {path.shape}")
    if not np.all(np.isfinite(path)):
        raise ValueError("path contains NaN or inf")
    out = [path[0].copy()]
    p = path[0]
    seg, t = 0, 0.0  # current point is path[seg] + t * (path[seg + 1] - path[seg])
    step2 = step * step
    eps = 1e-12
    while seg < len(path) - 1:
        a, b = path[seg], path[seg + 1]
        d = b - a
        dd = float(d @ d)
        if dd <= eps * eps:
            seg, t = seg + 1, 0.0
            continue
        # first s >= t on this segment with |a + s d - p| = step (p is inside the sphere at s = t)
        r = a - p
        bq = float(d @ r)
        cq = float(r @ r) - step2
        disc = bq * bq - dd * cq
        s = (-bq + math.sqrt(max(disc, 0.0))) / dd
        if s <= 1.0 + 1e-12 and s >= t - 1e-12:  # (a point on the segment's end up to rounding is its end)
            q = a + s * d if s < 1.0 else b.copy()
            out.append(q)
            p, t = q, min(s, 1.0)
        else:
            seg, t = seg + 1, 0.0
    end = path[-1]
    if len(out) > 1 and np.linalg.norm(end - out[-1]) <= 1e-9 * max(1.0, step):
        out[-1] = end.copy()  # the last step landed on the end (up to rounding)
    elif not np.array_equal(end, out[-1]):
        out.append(end.copy())
    return np.asarray(out)


def score_path(
    world: CollisionWorld,
    path: np.ndarray,
    goal_point: np.ndarray,
    config: EnvConfig,
    *,
    workspace: int = 0,
) -> Transitions:
    """Walk ``path`` ``(K, dof)`` in environment steps and score each with the environment.

    The path is resampled (:func:`resample_path`, ``config.step_size``); each transition's action
    is the unit direction from the current joints to the next resampled point, stepped by
    :func:`step_transitions` (a unit direction; the step reproduces the full chord exactly). The
    walk stops at the first non-FREE transition. The final, shorter gap still gets a full-length
    step in its direction (it may overshoot the path's end slightly; its reward is whatever the
    environment gives, e.g. with a joint-limit truncation penalty). Returns the transitions with
    their true rewards (empty if the path is a single point).
    """
    robot = world.robot
    goal = np.asarray(goal_point, float).reshape(1, robot.task_dim)
    pts = resample_path(path, config.step_size)
    rows: dict[str, list] = {k: [] for k in ("joints", "actions", "rewards", "next_joints", "classes")}
    q = pts[0].copy()
    for k in range(1, len(pts)):
        d = pts[k] - q
        n = float(np.linalg.norm(d))
        if n <= 1e-12:
            continue
        a = d / n
        q_next, cls, rew, _ = step_transitions(world, q[None], a[None], goal, config)
        rows["joints"].append(q)
        rows["actions"].append(a)
        rows["rewards"].append(float(rew[0]))
        rows["next_joints"].append(q_next[0])
        rows["classes"].append(int(cls[0]))
        if cls[0] != FREE:
            break
        q = q_next[0]
    t = len(rows["rewards"])
    if t == 0:
        return Transitions.empty(robot.dof, robot.task_dim)
    return Transitions(np.asarray(rows["joints"]), np.asarray(rows["actions"]), np.asarray(rows["rewards"]),
                       np.asarray(rows["next_joints"]), np.asarray(rows["classes"]),
                       np.repeat(goal, t, axis=0), np.full(t, int(workspace)))


def goal_configurations(world: CollisionWorld, goal: EndEffectorGoal, rng: np.random.Generator,
                        *, planner_options: OMPLOptions | None = None,
                        ik_options: IKOptions | None = None) -> np.ndarray | None:
    """Valid IK solutions ``(K, dof)`` for ``goal``, or None when the goal is unreachable or
    blocked.

    :func:`hybridmp.ik.goal_configurations` (the procedure :class:`hybridmp.Planner` uses),
    drawing from ``rng``; at most ``planner_options.goal_samples``.
    """
    valid, _reached = ik_goal_configurations(world, goal, rng, options=ik_options,
                                             max_count=(planner_options or OMPLOptions()).goal_samples)
    return valid if len(valid) else None



def expert_path(
    world: CollisionWorld,
    start: np.ndarray,
    goal_point: np.ndarray,
    config: EnvConfig,
    *,
    timeout: float = 5.0,
    rng: np.random.Generator,
    planner_options: OMPLOptions | None = None,
    goal_config: np.ndarray | None = None,
) -> np.ndarray | None:
    """An OMPL path ``(K, dof)`` from ``start`` to within ``config.goal_tolerance`` of the
    end-effector point ``goal_point``, or None (invalid start, start already at the goal, goal
    unreachable, or no path within ``timeout`` seconds, IK included). With ``goal_config``
    ``(dof,)`` (a valid configuration at the goal point), the path ends exactly there (no IK).

    The path is re-validated by :class:`OMPLPlanner` (certified segments, joint limits); its
    first waypoint is ``start`` bit for bit.
    """
    t0 = time.perf_counter()
    robot = world.robot
    start = np.asarray(start, float)
    if start.shape != (robot.dof,) or not np.all(np.isfinite(start)):
        raise ValueError(f"start must be a finite ({robot.dof},) configuration, got shape {start.shape}")
    goal = EndEffectorGoal(tuple(np.asarray(goal_point, float).reshape(-1)), config.goal_tolerance)
    if not robot.within_limits(start) or not world.is_valid(start):
        return None
    if goal.distance(robot.task_position(start)) <= goal.tolerance:
        return None
    options = planner_options or OMPLOptions()
    if goal_config is not None:
        res = OMPLPlanner(world, options=options).plan(start, np.asarray(goal_config, float), timeout=float(timeout))
        return res.path if res.success else None
    configs = goal_configurations(world, goal, rng, planner_options=options)
    if configs is None:
        return None
    remaining = float(timeout) - (time.perf_counter() - t0)
    if remaining <= 0:
        return None
    res = OMPLPlanner(world, options=options).plan(start, goal, timeout=remaining, goal_configs=configs)
    return res.path if res.success else None


def demonstration(
    world: CollisionWorld,
    start: np.ndarray,
    goal_point: np.ndarray,
    config: EnvConfig,
    *,
    timeout: float = 5.0,
    rng: np.random.Generator,
    planner_options: OMPLOptions | None = None,
    workspace: int = 0,
    goal_config: np.ndarray | None = None,
) -> Transitions | None:
    """The paper's expert for a failed episode: an OMPL path from ``start`` to the goal, scored
    step by step (:func:`score_path`). None when OMPL finds no path or the scored walk does not
    end with a GOAL transition (e.g. a corner chord or the final overshoot collides).
    ``goal_config``: plan to this goal configuration (see :func:`expert_path`); the
    transitions' goals stay the end-effector point."""
    path = expert_path(world, start, goal_point, config, timeout=timeout, rng=rng,
                       planner_options=planner_options, goal_config=goal_config)
    if path is None:
        return None
    tr = score_path(world, path, goal_point, config, workspace=workspace)
    if len(tr) == 0 or tr.classes[-1] != GOAL:
        return None
    return tr


def demonstrations(
    worlds: CollisionWorld | Sequence[CollisionWorld],
    starts: np.ndarray,
    goals: np.ndarray,
    config: EnvConfig,
    *,
    workspace: np.ndarray | None = None,
    limit: int = 8,
    timeout: float = 5.0,
    rng: np.random.Generator,
    planner_options: OMPLOptions | None = None,
) -> Transitions:
    """Demonstrations for the failed episodes of a cycle, concatenated.

    Args:
        worlds: one collision world, or the list indexed by ``workspace`` (vision).
        starts: ``(N, dof)`` start joints of the failed episodes, in order.
        goals: ``(N, task_dim)`` their goal points.
        workspace: ``(N,)`` their workspace indices (default all 0).
        limit: at most this many episodes (the first ``limit``) are planned — the paper's cap of
            8 per 16-episode cycle; episodes whose expert fails contribute nothing.
        timeout: OMPL time per episode (s).
        rng: seeds IK.

    Returns:
        The transitions of every successful demonstration (possibly none).
    """
    if isinstance(worlds, CollisionWorld):
        worlds = [worlds]
    worlds = list(worlds)
    robot = worlds[0].robot
    starts = np.asarray(starts, float).reshape(-1, robot.dof)
    goals = np.asarray(goals, float).reshape(len(starts), robot.task_dim)
    index = np.zeros(len(starts), int) if workspace is None else np.asarray(workspace, int).reshape(-1)
    if len(index) != len(starts):
        raise ValueError(f"workspace has {len(index)} entries for {len(starts)} episodes")
    if limit < 0:
        raise ValueError(f"limit must be >= 0, got {limit}")
    out = []
    for i in range(min(limit, len(starts))):
        w = int(index[i])
        if not 0 <= w < len(worlds):
            raise ValueError(f"workspace index {w} not in [0, {len(worlds)})")
        tr = demonstration(worlds[w], starts[i], goals[i], config, timeout=timeout, rng=rng,
                           planner_options=planner_options, workspace=w)
        if tr is not None:
            out.append(tr)
    return Transitions.concatenate(out, dof=robot.dof, task_dim=robot.task_dim)


def rescue_start(episode: Transitions, back: int) -> np.ndarray | None:
    """Where a rescue demonstration of a failed ``episode`` starts ``(dof,)``: ``back`` steps
    before its colliding step, or its last state when it ran out of steps; None for an empty
    episode or a collision within ``back`` steps of the start (the demonstration from the start
    covers it)."""
    if len(episode) == 0:
        return None
    if episode.classes[-1] == COLLISION:
        t = len(episode) - 1 - back
        return episode.joints[t].copy() if t > 0 else None
    return episode.next_joints[-1].copy()
