"""Gymnasium front ends of the planning MDP (:mod:`training.env`), for Stable-Baselines3 or your own agents.

* :class:`MotionPlanningEnv` - one episode at a time, the standard :class:`gymnasium.Env` API.
* :class:`MotionPlanningVectorEnv` - ``N`` episodes stepped together as one batched
  :class:`~training.env.BatchEnv` step, with autoreset (a :class:`gymnasium.vector.VectorEnv`).

Both run on :class:`~training.env.BatchEnv` (the single env is a batch of one), so single and
batched stepping share one code path: same rewards, classes, truncation and step caps.

Observation. ``concat(goal (task_dim,), joints (dof,))`` as a float32 :class:`~gymnasium.spaces.Box`
(6 numbers for the WidowX) bounded by the robot's reach and joint limits. With ``image=True``
(meant for the vision scenario) a :class:`~gymnasium.spaces.Dict` ``{"state": Box, "image":
Box(0, 1, (55, 111))}`` adds the workspace's occupancy image.

Action. A joint-space direction, :class:`~gymnasium.spaces.Box` ``(-1, 1, (dof,))``; the
environment rescales it to :attr:`~training.env.EnvConfig.step_size` (L2), so only its direction
matters (any finite vector is accepted; a zero action does not move). Wrong shapes, NaN and inf
raise :class:`ValueError`.

Queries. :meth:`MotionPlanningEnv.reset` picks a workspace uniformly (vision) and draws a
challenging query with :func:`hybridmp.scenarios.sample_queries` (by default the authors' way:
independent uniform valid start and goal, z > 0) from the env's own generator
(``self.np_random``), so ``reset(seed=s)`` is reproducible. Queries are drawn a few at a time
per workspace and handed out in order (a seeded reset starts afresh). Pass ``queries=`` to
draw from a fixed list instead, or ``options={"start", "goal", "workspace", "expert_steps"}``
to set one episode.

Rendering. ``MotionPlanningEnv(render_mode="rgb_array")``: :meth:`~MotionPlanningEnv.render`
returns the scene in the XZ plane (:func:`hybridmp.viz.draw_scene`: obstacles, goal disc, start,
the end-effector trace of the episode so far and the arm) as a ``(352, 640, 3)`` uint8 array.

Use ``register_envs()`` once, then ``gymnasium.make("hybridmp/MotionPlanning-v0",
scenario="vision", image=True)`` or ``gymnasium.make_vec("hybridmp/MotionPlanning-v0",
num_envs=64, vectorization_mode="vector_entry_point")``.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, ClassVar

import gymnasium
import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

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

ENV_ID = "hybridmp/MotionPlanning-v0"
"""Gymnasium id registered by :func:`register_envs`."""

QUERY_CHUNK = 8
"""Queries drawn per call of :func:`~hybridmp.scenarios.sample_queries` (one workspace)."""

_OPTION_KEYS = frozenset({"start", "goal", "workspace", "expert_steps"})
_CLASS_NAMES = np.array(CLASS_NAMES, dtype=object)


def register_envs() -> None:
    """Register :data:`ENV_ID` with gymnasium (safe to call more than once).

    ``gymnasium.make(ENV_ID, **kwargs)`` builds a :class:`MotionPlanningEnv`,
    ``gymnasium.make_vec(ENV_ID, num_envs=N, vectorization_mode="vector_entry_point", **kwargs)``
    a :class:`MotionPlanningVectorEnv`. The step cap is the env's own (no ``TimeLimit`` wrapper).
    """
    if ENV_ID in gymnasium.registry:
        return
    gymnasium.register(ENV_ID, entry_point=MotionPlanningEnv, vector_entry_point=MotionPlanningVectorEnv)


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


class _EpisodesView:
    """Accessors shared by the single and the vector env (both hold ``self._ep``)."""

    _ep: _Episodes

    @property
    def robot(self) -> RobotModel:
        return self._ep.robot

    @property
    def config(self) -> EnvConfig:
        return self._ep.config

    @property
    def workspaces(self) -> list[Workspace]:
        return self._ep.workspaces

    @property
    def batch(self) -> BatchEnv:
        """The underlying :class:`BatchEnv` (one row per episode: 1 or ``num_envs``)."""
        return self._ep.batch

    def precompute_images(self) -> None:
        """Draw every workspace's occupancy image now (otherwise at each workspace's first use)."""
        self._ep.precompute_images()

    def prefill_queries(self, per_workspace: int = QUERY_CHUNK) -> None:
        """Draw ``per_workspace`` queries ahead for every workspace (from ``self.np_random``),
        so that the next resets take them instead of sampling. Resets otherwise sample
        :data:`QUERY_CHUNK` at a time, at a workspace's first use and whenever its queries run
        out; a seeded reset discards what was drawn ahead."""
        self._ep.prefill_queries(int(per_workspace), self.np_random)


class MotionPlanningEnv(_EpisodesView, gymnasium.Env):
    """The paper's planning MDP for one episode at a time.

    Args:
        scenario: ``"simple"``, ``"hard"`` (the fixed workspaces) or ``"vision"`` (by default the
            800 training workspaces of :func:`~hybridmp.scenarios.vision_workspaces`).
        robot: a bundled robot name or a :class:`~hybridmp.robot.RobotModel`.
        config: MDP settings (the paper's by default).
        seed: seeds the env's generator, so even an unseeded first ``reset()`` is reproducible.
        workspaces: the workspaces to use instead of the scenario's.
        queries: fixed :class:`~hybridmp.scenarios.Query` objects to draw from uniformly instead
            of sampling (``query.workspace`` indexes ``workspaces``; an ``expert_steps``
            attribute, if any, sets the step cap).
        image: add the occupancy image to the observation (a ``Dict`` space).
        reachable: sample queries whose goal is known to be reachable
            (``sample_queries(reachable=True)``; much slower, about 0.1 s a query).
        challenging: sample the paper's challenging queries (an obstacle between start and goal).
        render_mode: None (no rendering) or ``"rgb_array"`` (:meth:`render` returns a picture).

    ``reset(seed=None, options=None)``: ``options`` may hold ``"start"`` ``(dof,)`` with
    ``"goal"`` ``(task_dim,)``, ``"workspace"`` (int; alone: draw a query in that workspace) and
    ``"expert_steps"`` (step cap ``ceil(1.5 * expert_steps)``; default
    :attr:`~training.env.EnvConfig.max_steps`). Returns ``obs, info`` with ``info["workspace"]``
    and ``info["step_cap"]``.

    ``step(action)`` returns ``obs, reward, terminated, truncated, info``; ``info["class"]`` is
    ``"free"``, ``"goal"`` or ``"collision"``, ``info["transition_class"]`` the same as
    :data:`~training.env.FREE`/``GOAL``/``COLLISION``, ``info["limit_truncation"]`` the rad of
    motion cut at the joint limits, ``info["next_joints"]`` the joints the step led to (for a
    collision the arm stays put; this is the colliding target). ``terminated`` on goal or
    collision; ``truncated`` at the step cap. Stepping a finished episode raises RuntimeError.
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array"], "render_fps": 15}

    def __init__(self, scenario: str = "hard", *, robot: str | RobotModel = "widowx",
                 config: EnvConfig | None = None, seed: int | None = None,
                 workspaces: Sequence[Workspace] | None = None, queries: Sequence[Query] | None = None,
                 image: bool = False, reachable: bool = False, challenging: bool = True,
                 render_mode: str | None = None) -> None:
        super().__init__()
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be None or one of {self.metadata['render_modes']}, got {render_mode!r}")
        self.render_mode = render_mode
        self._trajectory: list[np.ndarray] = []
        self._ep = _Episodes(1, scenario, robot, config, workspaces, queries, image, reachable, challenging)
        self.observation_space = self._ep.observation_space
        self.action_space = self._ep.action_space
        if seed is not None:
            self._np_random, self._np_random_seed = seeding.np_random(seed)
            self.action_space.seed(seed)
        self._finished = True

    # ------------------------------------------------------------------ accessors
    @property
    def joints(self) -> np.ndarray:
        """Current joints ``(dof,)`` (float64)."""
        return self._ep.batch.q[0].copy()

    @property
    def goal(self) -> np.ndarray:
        """Current goal point ``(task_dim,)`` (float64)."""
        return self._ep.batch.goals[0].copy()

    # ------------------------------------------------------------------ gymnasium API
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        if seed is not None:
            self._ep.clear_pool()
        self._ep.reset_rows(np.array([0]), self.np_random, options)
        self._finished = False
        b = self._ep.batch
        self._trajectory = [b.q[0].copy()]
        return self._ep.observation(0), {"workspace": int(b.workspace[0]), "step_cap": int(b.cap[0])}

    def step(self, action):
        if not self._ep.started[0]:
            raise RuntimeError("call reset() before step()")
        if self._finished:
            raise RuntimeError("the episode has ended (terminated or truncated); call reset()")
        a = self._ep.check_actions(action, self.action_space.shape)
        _obs, rew, term, trunc, binfo = self._ep.batch.step(a[None])
        self._finished = bool(term[0] or trunc[0])
        self._trajectory.append(self._ep.batch.q[0].copy())
        cls = int(binfo["classes"][0])
        info = {"class": CLASS_NAMES[cls], "transition_class": cls,
                "limit_truncation": float(binfo["limit_truncation"][0]),
                "next_joints": binfo["next_joints"][0].copy(),
                "workspace": int(self._ep.batch.workspace[0])}
        return self._ep.observation(0), float(rew[0]), bool(term[0]), bool(trunc[0]), info

    def render(self) -> np.ndarray | None:
        """The current scene as an ``(H, W, 3)`` uint8 RGB array (``render_mode="rgb_array"``;
        640 x 352 pixels): obstacles, the goal disc, the start, the end-effector trace so far
        and the arm. None without a render mode (gymnasium's convention)."""
        if self.render_mode is None:
            gymnasium.logger.warn("render() called without a render_mode; pass render_mode='rgb_array'")
            return None
        if not self._trajectory:
            raise RuntimeError("call reset() before render()")
        from hybridmp.goals import EndEffectorGoal
        from hybridmp.viz import GIF_DPI, draw_scene

        b = self._ep.batch
        world = b.worlds[int(b.workspace[0])]
        path = np.array(self._trajectory)
        goal = EndEffectorGoal(tuple(b.goals[0]), tolerance=self.config.goal_tolerance)
        fig = draw_scene(world, q=b.q[0], path=path if len(path) > 1 else None, start=path[0], goal=goal,
                         ghosts=0, dpi=GIF_DPI, title=f"step {len(path) - 1}")
        fig.canvas.draw()
        return np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()


class MotionPlanningVectorEnv(_EpisodesView, VectorEnv):
    """``num_envs`` episodes of the planning MDP in one :class:`~training.env.BatchEnv`.

    One :meth:`step` is one batched MDP step (one certified motion check call per workspace in
    the batch). Arguments as :class:`MotionPlanningEnv`, plus:

    Args:
        num_envs: episodes in the batch.
        autoreset_mode: gymnasium 1.x's :class:`~gymnasium.vector.AutoresetMode`, also in
            ``metadata["autoreset_mode"]``. ``NEXT_STEP`` (default, as gymnasium's own vector
            envs): a sub-env that finished is reset by the *next* ``step``, whose action for it
            is ignored and which returns its first observation with reward 0 and
            ``terminated = truncated = False``. ``SAME_STEP``: it is reset in the step that
            finished it; the returned observation is the new episode's, the last one is in
            ``info["final_obs"]`` (object array, set where ``info["_final_obs"]``) and its
            info in ``info["final_info"]``. ``DISABLED``: finished sub-envs stay idle (reward
            0, not moving) until ``reset(options={"reset_mask": mask})``.

    ``reset(seed=None, options=None)``: ``options`` as the single env's, with leading
    dimension ``num_envs`` (``"start"`` ``(N, dof)``, ``"goal"`` ``(N, task_dim)``,
    ``"workspace"`` ``(N,)`` or a scalar, ``"expert_steps"``) and optionally ``"reset_mask"``
    ``(N,)`` bool: reset only those sub-envs (the options then give their rows in full ``N``
    arrays; the others keep going).

    ``step`` info (each key with a ``_key`` mask of the sub-envs it applies to, gymnasium's
    vector convention): ``"transition_class"`` and ``"class"`` (names), ``"limit_truncation"``
    and ``"next_joints"`` for the sub-envs that took a transition; ``"workspace"`` and
    ``"step_cap"`` for all.
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": [], "autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(self, num_envs: int, scenario: str = "hard", *, robot: str | RobotModel = "widowx",
                 config: EnvConfig | None = None, seed: int | None = None,
                 workspaces: Sequence[Workspace] | None = None, queries: Sequence[Query] | None = None,
                 image: bool = False, reachable: bool = False, challenging: bool = True,
                 autoreset_mode: str | AutoresetMode = AutoresetMode.NEXT_STEP) -> None:
        if int(num_envs) < 1:
            raise ValueError(f"num_envs must be positive, got {num_envs}")
        self.num_envs = int(num_envs)
        self.autoreset_mode = (autoreset_mode if isinstance(autoreset_mode, AutoresetMode)
                               else AutoresetMode(autoreset_mode))
        self.metadata = {**type(self).metadata, "autoreset_mode": self.autoreset_mode}
        self._ep = _Episodes(self.num_envs, scenario, robot, config, workspaces, queries, image,
                             reachable, challenging)
        self.single_observation_space = self._ep.observation_space
        self.single_action_space = self._ep.action_space
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        if seed is not None:
            self._np_random, self._np_random_seed = seeding.np_random(seed)
            self.action_space.seed(seed)
        self._autoreset = np.zeros(self.num_envs, bool)

    def _common_info(self, info: dict) -> dict:
        b = self._ep.batch
        info["workspace"], info["_workspace"] = b.workspace.copy(), np.ones(self.num_envs, bool)
        info["step_cap"], info["_step_cap"] = b.cap.copy(), np.ones(self.num_envs, bool)
        return info

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        if seed is not None:
            self._ep.clear_pool()
        options = dict(options or {})
        mask = options.pop("reset_mask", None)
        if mask is None:
            rows = np.arange(self.num_envs)
        else:
            mask = np.asarray(mask)
            if mask.shape != (self.num_envs,) or mask.dtype != bool:
                raise ValueError(f"options['reset_mask'] must be a bool array of shape ({self.num_envs},)")
            if not self._ep.started.all() and not mask.all():
                raise ValueError("the first reset must reset every sub-env")
            rows = np.flatnonzero(mask)
            for key in ("start", "goal", "workspace", "expert_steps"):
                v = options.get(key)
                if v is not None and np.ndim(v) >= 1 and len(v) == self.num_envs:
                    options[key] = np.asarray(v)[rows]
        if len(rows):
            self._ep.reset_rows(rows, self.np_random, options)
        self._autoreset[rows] = False
        return self._ep.observation(), self._common_info({})

    def step(self, actions):
        ep = self._ep
        if not ep.started.all():
            raise RuntimeError("call reset() before step()")
        a = ep.check_actions(actions, self.action_space.shape)
        pending = self._autoreset.copy() if self.autoreset_mode == AutoresetMode.NEXT_STEP else None
        _obs, rew, term, trunc, binfo = ep.batch.step(a)
        stepped = binfo["active"].copy()
        info: dict[str, Any] = {}
        cls = binfo["classes"]
        info["transition_class"], info["_transition_class"] = cls, stepped
        info["class"], info["_class"] = _CLASS_NAMES[cls], stepped.copy()
        info["limit_truncation"], info["_limit_truncation"] = binfo["limit_truncation"], stepped.copy()
        info["next_joints"], info["_next_joints"] = binfo["next_joints"], stepped.copy()
        done = term | trunc
        if self.autoreset_mode == AutoresetMode.NEXT_STEP:
            if pending.any():
                ep.reset_rows(np.flatnonzero(pending), self.np_random)
            self._autoreset = done
        elif self.autoreset_mode == AutoresetMode.SAME_STEP and done.any():
            rows = np.flatnonzero(done)
            final = ep.observation()
            final_obs = np.full(self.num_envs, None, dtype=object)
            for i in rows:
                final_obs[i] = final[i] if not ep.image else {k: v[i] for k, v in final.items()}
            final_info = self._common_info({k: v.copy() for k, v in info.items()})
            for k in [k for k in final_info if k.startswith("_")]:
                final_info[k] = final_info[k] & done  # only the finished sub-envs have a final info
            info["final_obs"], info["_final_obs"] = final_obs, done.copy()
            info["final_info"], info["_final_info"] = final_info, done.copy()
            ep.reset_rows(rows, self.np_random)
        return ep.observation(), rew, term, trunc, self._common_info(info)
