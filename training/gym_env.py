"""Gymnasium front ends of the planning MDP (:mod:`training.env`), for Stable-Baselines3 or your own agents.

* :class:`MotionPlanningEnv` - one episode at a time, the standard :class:`gymnasium.Env` API.
* :class:`MotionPlanningVectorEnv` - ``N`` episodes stepped together as one batched
  :class:`~training.env.BatchEnv` step, with autoreset (a :class:`gymnasium.vector.VectorEnv`).

Both run on :class:`~training.env.BatchEnv` (the single env is a batch of one), so single and
batched stepping share one code path: same rewards, classes, truncation and step caps (the
episodes' state: :mod:`training.gym_episodes`).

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
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from hybridmp.robot import RobotModel
from hybridmp.scenarios import Query, Workspace
from training.env import CLASS_NAMES, BatchEnv, EnvConfig
from training.gym_episodes import _CLASS_NAMES, QUERY_CHUNK, _Episodes

ENV_ID = "hybridmp/MotionPlanning-v0"
"""Gymnasium id registered by :func:`register_envs`."""


def register_envs() -> None:
    """Register :data:`ENV_ID` with gymnasium (safe to call more than once).

    ``gymnasium.make(ENV_ID, **kwargs)`` builds a :class:`MotionPlanningEnv`,
    ``gymnasium.make_vec(ENV_ID, num_envs=N, vectorization_mode="vector_entry_point", **kwargs)``
    a :class:`MotionPlanningVectorEnv`. The step cap is the env's own (no ``TimeLimit`` wrapper).
    """
    if ENV_ID in gymnasium.registry:
        return
    gymnasium.register(ENV_ID, entry_point=MotionPlanningEnv, vector_entry_point=MotionPlanningVectorEnv)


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
