"""The episode state behind :mod:`training.gym_env`'s single and vector envs: ``N`` episodes on
one :class:`~training.env.BatchEnv`, their queries (drawn a few at a time per workspace, or from
a fixed list), the checks of ``reset`` options and actions, and the observations."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from gymnasium import spaces

from hybridmp.robot import RobotModel, resolve_robot
from hybridmp.scenarios import (
    IMAGE_SHAPE,
    SCENARIOS,
    VISION_TRAIN_WORKSPACES,
    Query,
    Workspace,
    sample_queries,
    scenario_workspaces,
)
from training.env import CLASS_NAMES, BatchEnv, EnvConfig

QUERY_CHUNK = 8
"""Queries drawn per call of :func:`~hybridmp.scenarios.sample_queries` (one workspace)."""

_OPTION_KEYS = frozenset({"start", "goal", "workspace", "expert_steps"})
_CLASS_NAMES = np.array(CLASS_NAMES, dtype=object)


def task_bounds(robot: RobotModel) -> tuple[np.ndarray, np.ndarray]:
    """Task-space box ``(low, high)`` holding every reachable end-effector point.

    The extremes of 20,000 seeded random configurations, padded by 0.1 m and rounded outward to
    0.1 m (for the WidowX: x in [-0.5, 0.5], z in [-0.3, 0.7]).
    """
    q = robot.random_configurations(20_000, np.random.default_rng(0))
    p = robot.task_position(q)
    low = np.floor((p.min(axis=0) - 0.1) * 10.0 - 1e-9) / 10.0
    high = np.ceil((p.max(axis=0) + 0.1) * 10.0 + 1e-9) / 10.0
    return low, high


def state_space(robot: RobotModel) -> spaces.Box:
    """The flat ``concat(goal, joints)`` float32 observation space of ``robot``."""
    t_lo, t_hi = task_bounds(robot)
    low = np.concatenate([t_lo, robot.lower]).astype(np.float32)
    high = np.concatenate([t_hi, robot.upper]).astype(np.float32)
    return spaces.Box(low, high, dtype=np.float32)


class _Episodes:
    """What the two front ends share: workspaces, the :class:`BatchEnv`, query drawing,
    option checks and observations."""

    def __init__(self, n: int, scenario: str, robot: str | RobotModel, config: EnvConfig | None,
                 workspaces: Sequence[Workspace] | None, queries: Sequence[Query] | None,
                 image: bool, reachable: bool, challenging: bool) -> None:
        if scenario not in SCENARIOS:
            raise ValueError(f"unknown scenario {scenario!r}; choose one of {SCENARIOS}")
        robot = resolve_robot(robot) if isinstance(robot, str) else robot
        if not isinstance(robot, RobotModel):
            raise TypeError(f"robot must be a bundled robot name or a RobotModel, got {type(robot).__name__}")
        if workspaces is None:
            workspaces = scenario_workspaces(scenario, robot=robot)
            if scenario == "vision":
                workspaces = workspaces[: len(VISION_TRAIN_WORKSPACES)]
        workspaces = list(workspaces)
        if not workspaces:
            raise ValueError("workspaces must not be empty")
        self.scenario = scenario
        self.robot = robot
        self.workspaces = workspaces
        self.image = bool(image)
        self.reachable = bool(reachable)
        self.challenging = bool(challenging)
        self.batch = BatchEnv.from_workspaces(robot, workspaces, config)
        self.config = self.batch.config
        if self.image:
            # Drawn lazily, the first time a workspace is used (about 20 ms each).
            self.batch.images = np.zeros((len(workspaces), *IMAGE_SHAPE), np.float32)
            self._have_image = np.zeros(len(workspaces), bool)
        self.queries = None if queries is None else list(queries)
        if self.queries is not None:
            if not self.queries:
                raise ValueError("queries must not be empty")
            for k, q in enumerate(self.queries):
                if not 0 <= int(q.workspace) < len(workspaces):
                    raise ValueError(f"queries[{k}].workspace = {q.workspace} is not in [0, {len(workspaces)})")
        self._pool: dict[int, list[Query]] = {}
        self.n = int(n)
        self.state_space = state_space(robot)
        if self.image:
            self.observation_space: spaces.Space = spaces.Dict({
                "state": self.state_space,
                "image": spaces.Box(0.0, 1.0, IMAGE_SHAPE, dtype=np.float32),
            })
        else:
            self.observation_space = self.state_space
        self.action_space = spaces.Box(-1.0, 1.0, (robot.dof,), dtype=np.float32)
        self.started = np.zeros(self.n, bool)

    # ------------------------------------------------------------------ queries
    def clear_pool(self) -> None:
        self._pool.clear()

    def _pooled(self, w: int, rng: np.random.Generator) -> Query:
        pool = self._pool.get(w)
        if not pool:
            pool = sample_queries(self.batch.worlds[w], QUERY_CHUNK, rng, challenging=self.challenging,
                                  reachable=self.reachable, workspace=w)
            pool.reverse()
            self._pool[w] = pool
        return pool.pop()

    def prefill_queries(self, per_workspace: int, rng: np.random.Generator) -> None:
        if self.queries is not None:
            return
        for w in range(len(self.workspaces)):
            pool = self._pool.setdefault(w, [])
            if len(pool) < per_workspace:
                more = sample_queries(self.batch.worlds[w], per_workspace - len(pool), rng,
                                      challenging=self.challenging, reachable=self.reachable, workspace=w)
                pool[:0] = more[::-1]

    def draw(self, count: int, rng: np.random.Generator, workspace: np.ndarray | None = None):
        """``count`` queries: starts, goals, workspaces, expert steps (list, None = no expert)."""
        if self.queries is not None:
            if workspace is not None:
                raise ValueError("options['workspace'] alone does not apply when the env draws from fixed queries")
            picked = [self.queries[int(k)] for k in rng.integers(len(self.queries), size=count)]
        else:
            if workspace is None:
                workspace = rng.integers(len(self.workspaces), size=count) if len(self.workspaces) > 1 \
                    else np.zeros(count, int)
            picked = [self._pooled(int(w), rng) for w in workspace]
        starts = np.array([q.start for q in picked], float).reshape(count, self.robot.dof)
        goals = np.array([q.goal for q in picked], float).reshape(count, self.robot.task_dim)
        ws = np.array([q.workspace for q in picked], int)
        expert = [getattr(q, "expert_steps", None) for q in picked]
        return starts, goals, ws, expert

    def check_options(self, options: dict, count: int):
        """Validate reset options for ``count`` rows; returns ``(starts, goals, ws, expert)``
        with None for what the options leave to be drawn."""
        unknown = set(options) - _OPTION_KEYS
        if unknown:
            raise ValueError(f"unknown reset options {sorted(unknown)}; known: {sorted(_OPTION_KEYS)}")
        has_start, has_goal = "start" in options, "goal" in options
        if has_start != has_goal:
            raise ValueError("reset options 'start' and 'goal' go together")
        robot = self.robot
        ws = None
        if options.get("workspace") is not None:
            ws = np.asarray(options["workspace"])
            if not np.issubdtype(ws.dtype, np.integer):
                raise ValueError(f"options['workspace'] must be integer, got {options['workspace']!r}")
            ws = np.broadcast_to(ws, (count,)).astype(int)
            if np.any(ws < 0) or np.any(ws >= len(self.workspaces)):
                raise ValueError(f"options['workspace'] must be in [0, {len(self.workspaces)}), got {ws.tolist()}")
        expert = None
        if options.get("expert_steps") is not None:
            e = np.broadcast_to(np.asarray(options["expert_steps"]), (count,))
            if not np.issubdtype(e.dtype, np.integer):
                raise ValueError(f"options['expert_steps'] must be integer, got {options['expert_steps']!r}")
            expert = [int(x) for x in e]
        if not has_start:
            return None, None, ws, expert
        starts = np.asarray(options["start"], float)
        if starts.size != count * robot.dof:
            raise ValueError(f"options['start'] must be {count} configuration(s) of {robot.dof} joints, "
                             f"got shape {starts.shape}")
        starts = robot.check_configuration(starts.reshape(count, robot.dof), "options['start']", batch=True)
        goals = np.asarray(options["goal"], float)
        if goals.size != count * robot.task_dim or not np.all(np.isfinite(goals)):
            raise ValueError(f"options['goal'] must be {count} finite point(s) of dimension {robot.task_dim}, "
                             f"got {options['goal']!r}")
        goals = goals.reshape(count, robot.task_dim)
        t_lo, t_hi = self.state_space.low[: robot.task_dim], self.state_space.high[: robot.task_dim]
        if np.any(goals < t_lo) or np.any(goals > t_hi):
            raise ValueError(f"options['goal'] lies outside the task-space bounds {t_lo.tolist()}..{t_hi.tolist()}")
        ws_ = np.zeros(count, int) if ws is None else ws
        if len(self.workspaces) > 1 and ws is None:
            raise ValueError("options['workspace'] is needed with 'start' when there are several workspaces")
        for i in range(count):
            world = self.batch.worlds[ws_[i]]
            if not robot.within_limits(starts[i]):
                raise ValueError(f"options['start'] {starts[i].tolist()} is outside the joint limits")
            if not world.is_valid(starts[i]):
                raise ValueError(f"options['start'] {starts[i].tolist()} is in collision")
        return starts, goals, ws_, expert

    # ------------------------------------------------------------------ episodes
    def start_rows(self, rows: np.ndarray, starts, goals, ws, expert) -> None:
        """(Re)start the episodes of ``rows`` (the other rows carry on)."""
        b = self.batch
        if b.n != self.n:  # first start: size the batch, every row idle until started
            b.resize(self.n)
        b.reset_rows(rows, starts, goals, workspace=ws, expert_steps=expert)
        self.started[rows] = True
        if self.image:
            for w in np.unique(ws):
                if not self._have_image[w]:
                    b.images[w] = self.workspaces[w].image()
                    self._have_image[w] = True

    def reset_rows(self, rows: np.ndarray, rng: np.random.Generator, options: dict | None = None) -> None:
        count = len(rows)
        starts = goals = ws = expert = None
        if options:
            starts, goals, ws, expert = self.check_options(options, count)
        if starts is None:
            starts, goals, ws_drawn, expert_drawn = self.draw(count, rng, ws)
            ws = ws_drawn
            expert = expert if expert is not None else expert_drawn
        if expert is None:
            expert = [None] * count
        self.start_rows(np.asarray(rows, int), starts, goals, ws, expert)

    def precompute_images(self) -> None:
        if self.image:
            for w in range(len(self.workspaces)):
                if not self._have_image[w]:
                    self.batch.images[w] = self.workspaces[w].image()
                    self._have_image[w] = True

    def observation(self, rows=slice(None)):
        b = self.batch
        state = np.concatenate([b.goals[rows], b.q[rows]], axis=-1).astype(np.float32)
        if not self.image:
            return state
        return {"state": state, "image": np.array(b.images[b.workspace[rows]])}

    def check_actions(self, actions, shape: tuple[int, ...]) -> np.ndarray:
        try:
            a = np.asarray(actions, dtype=float)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"actions must be numeric, got {actions!r}") from exc
        if a.shape != shape:
            raise ValueError(f"action must have shape {shape}, got {a.shape}")
        if not np.all(np.isfinite(a)):
            raise ValueError(f"action contains NaN or inf: {a.tolist()}")
        return a
