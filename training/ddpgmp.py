"""DDPG-MP (Jurgenson & Tamar), readable top to bottom: config, pure updates, the loop, main.

    python -m training.ddpgmp --scenario hard                 # DDPG-MP on the hard workspace
    python -m training.ddpgmp --scenario simple --variant ddpg
    python -m training.ddpgmp --scenario hard --resume        # continue a killed run
    python -m training.ddpgmp --scenario vision --smoke       # a minute, end to end

Algorithm (paper, appendix "DDPG-MP Algorithm"): each cycle collects 16 exploration episodes on
fresh training queries; failed episodes get an OMPL expert demonstration (at most 8 per cycle),
scored with the true reward; then 40 updates on batches of 512 from the replay buffer:

* critic: ``y = r + gamma * [free] * Q'(s', pi'(s'))`` (targets), MSE, L2 1e-7 on its weights;
* actor, model-based (Eq. ``ddpg-mp-actor-update``): maximise
  ``r~(s, pi(s)) + gamma * p~(s, pi(s)) * Q(f(s, pi(s)), pi(f(s, pi(s))))`` with the known
  dynamics ``f`` (the MDP step) and the pretrained reward / transition models ``r~``, ``p~``
  (:mod:`training.reward_model`); plain DDPG maximises ``Q(s, pi(s))``; both with L2 1.0 on the
  tanh pre-activation;
* targets: ``theta' <- tau * theta + (1 - tau) * theta'`` with ``tau = 0.05``.

Variants: ``ddpgmp`` (model-based actor + experts, exploration p=0.02, sigma=0.005),
``ddpgmp-noexpert`` and ``ddpgmp-her`` (model-based actor, DDPG exploration p=0.2, sigma=0.05,
the latter with HER 'future'), ``ddpg`` and ``ddpg-her``.

Every ``test_every`` cycles the greedy policy is tested on the 200 test queries; the best test
policy is kept (``best_policy.pt``, the hybridmp policy format) and validated at the end on the
1000 validation queries. A run directory holds ``metrics.csv``, TensorBoard events, ``curve.png``,
``checkpoint.pt`` (everything to resume, replay buffer included, written atomically) and
``config.json``.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import logging
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np
import torch
from torch import nn

from hybridmp.collision import CollisionWorld
from hybridmp.errors import InvalidOptionError
from hybridmp.mdp import FREE, GOAL, MDPConfig, next_joints_torch, normalize, observation
from hybridmp.networks import (
    Actor,
    Critic,
    NetworkConfig,
    load_policy,
    observation_scaling,
    save_policy,
)
from hybridmp.robot import RobotModel, resolve_robot, robot_record
from hybridmp.scenarios import (
    SCENARIOS,
    VISION_WORKSPACE_SEED,
    draw_uniform_queries,
    fixed_workspace,
    vision_split,
    vision_workspaces,
)

from .env import BatchEnv
from .evaluate import evaluate_actor, goal_rows
from .experts import Transitions, demonstration, seed_ompl
from .replay import ReplayBuffer, her_future

log = logging.getLogger("training.ddpgmp")

VARIANTS = ("ddpgmp", "ddpgmp-noexpert", "ddpgmp-her", "ddpg", "ddpg-her")
WEIGHTS_DIR = Path(__file__).resolve().parent / "weights"
PACKAGE_WEIGHTS = Path(__file__).resolve().parent.parent / "hybridmp" / "weights"
# what each variant uses: model-based actor, expert demonstrations, HER
_VARIANT = {"ddpgmp": (True, True, False), "ddpgmp-noexpert": (True, False, False), "ddpgmp-her": (True, False, True),
            "ddpg": (False, False, False), "ddpg-her": (False, False, True)}
# settings that may change when a run is resumed
_RESUMABLE = {"refill", "episodes", "max_wall_time", "resume", "threads", "device", "progress", "target_success", "test_queries",
              "validation_queries", "expert_workers", "run_dir", "reward_model", "policy_average", "max_steps",
              "actor_lr", "critic_lr", "hindsight"}


@dataclass(frozen=True)
class Config:
    """DDPG-MP settings (the paper's values by default)."""

    scenario: Literal["simple", "hard", "vision"] = "hard"
    """Workspace family to train on."""
    variant: Literal["ddpgmp", "ddpgmp-noexpert", "ddpgmp-her", "ddpg", "ddpg-her"] = "ddpgmp"
    """Algorithm: DDPG-MP, its ablations without experts / with HER, or plain DDPG (+HER)."""
    seed: int = 0
    """Seed of every generator (networks, queries, exploration, batches, OMPL)."""
    robot: str = "widowx"
    """Bundled robot name."""
    run_dir: Path | None = None
    """Run directory (default ``runs/<scenario>-<variant>[-gj][-withher|-noher]-s<seed>``, ``-gj`` with ``goal_joints``, ``-withher`` / ``-noher`` with ``hindsight`` set); never the package's weights."""
    episodes: int = 20_000
    """Stop after this many exploration episodes."""
    max_wall_time: float = 0.0
    """Stop after this many seconds of training (0: no limit); resumable."""
    episodes_per_cycle: int = 16
    """Exploration episodes per cycle."""
    updates_per_cycle: int = 40
    """Gradient updates per cycle."""
    batch_size: int = 512
    """Transitions per update."""
    replay_size: int = 1_000_000
    """Replay buffer capacity."""
    gamma: float = 0.99
    """Discount."""
    tau: float = 0.05
    """Soft target update rate (theta' <- tau theta + (1 - tau) theta')."""
    actor_lr: float = 1e-3
    """Actor Adam learning rate (may change on ``--resume``, e.g. to fine-tune)."""
    critic_lr: float = 1e-3
    """Critic Adam learning rate (may change on ``--resume``)."""
    grad_clip: float = 1.0
    """Gradient-norm clip of both networks."""
    actor_preact_l2: float = 1.0
    """L2 coefficient on the actor's tanh pre-activation."""
    critic_l2: float = 1e-7
    """L2 coefficient on the critic's weights."""
    random_action_prob: float = -1.0
    """Probability of a uniformly random direction (-1: the variant's, 0.02 DDPG-MP / 0.2 otherwise)."""
    noise_std: float = -1.0
    """Gaussian noise on the unit direction (-1: the variant's, 0.005 DDPG-MP / 0.05 otherwise)."""
    her_k: int = -1
    """HER 'future' relabels per step (-1: 4, vision 1)."""
    hindsight: bool | None = None
    """HER 'future' relabelling of every episode (None: the variant's choice). True with
    ``ddpgmp``: experts and HER together, as the authors' code's configuration had it (the
    paper's text treats HER as an alternative to the experts). May change on ``--resume``."""
    expert_limit: int = 8
    """At most this many expert demonstrations per cycle (for failed episodes)."""
    expert_timeout: float = 2.0
    """OMPL budget per demonstration (s)."""
    expert_workers: int = 1
    """Processes planning the demonstrations while the updates run (0: plan in this process,
    between collection and updates). With workers, a cycle's demonstrations join the replay
    buffer after the next cycle's updates (one cycle later); the results do not depend on it."""
    refill: int = 100_000
    """After resuming from a checkpoint without its replay buffer (``compact.pt``), collect this
    many transitions before updating again (updates on a near-empty buffer undo training)."""
    max_steps: int = 200
    """Step cap of a training episode (fresh queries have no expert path to scale from); may change
    on ``--resume`` (a longer cap only lengthens later episodes; stored transitions stay valid)."""
    reward_model: Path | None = None
    """Reward/transition model file (default ``training/weights/reward_<scenario>.pt``)."""
    test_every: int = 25
    """Test (and checkpoint) every this many cycles."""
    goal_joints: bool = False
    """Also feed the goal's joints (the query's goal configuration; an expert's demonstration
    plans to it) to actor and critic, as the authors' code did (the paper's text: the goal
    point only). The reward model still reads the point."""
    policy_average: float = 0.005
    """Rate per update of an exponential moving average of the actor's weights, tested beside
    the actor (the better of the two can become the best policy; 0: the actor only)."""
    test_queries: int = 200
    """Test queries (the first ones of the test split)."""
    validation_queries: int = 1000
    """Validation queries for the best test policy at the end."""
    target_success: float = 1.0
    """Stop early once the test success reaches this."""
    resume: bool = False
    """Continue the run in ``run_dir`` from its checkpoint."""
    device: str = "cpu"
    """Torch device of the networks (``cpu`` or ``cuda``)."""
    threads: int = 1
    """Torch CPU threads."""
    progress: bool = True
    """Show a progress bar."""
    smoke: bool = False
    """Tiny budget for CI: a few cycles, small batches, 8 test queries."""

    def __post_init__(self) -> None:
        if self.scenario not in SCENARIOS:
            raise ValueError(f"unknown scenario {self.scenario!r}; choose one of {', '.join(SCENARIOS)}")
        if self.variant not in VARIANTS:
            raise ValueError(f"unknown variant {self.variant!r}; choose one of {', '.join(VARIANTS)}")
        for name in ("episodes", "episodes_per_cycle", "updates_per_cycle", "batch_size", "replay_size",
                     "test_every", "test_queries", "max_steps", "threads"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if not 0 < self.tau <= 1 or not 0 <= self.gamma < 1:
            raise ValueError("tau must be in (0, 1] and gamma in [0, 1)")

    # the variant's choices
    @property
    def model_based(self) -> bool:
        return _VARIANT[self.variant][0]

    @property
    def experts(self) -> bool:
        return _VARIANT[self.variant][1]

    @property
    def her(self) -> bool:
        return _VARIANT[self.variant][2] if self.hindsight is None else self.hindsight

    @property
    def label(self) -> str:
        """The variant with what was added to it (goal joints, HER)."""
        extra = [" + HER"] if self.hindsight and not _VARIANT[self.variant][2] else []
        extra += [" without HER"] if self.hindsight is False and _VARIANT[self.variant][2] else []
        return self.variant + "".join(extra) + (" + goal joints" if self.goal_joints else "")

    def resolved(self) -> Config:
        """The config with every 'variant default' filled in (and the smoke budget applied)."""
        mp_noise = self.variant == "ddpgmp"
        c = dataclasses.replace(
            self,
            random_action_prob=self.random_action_prob if self.random_action_prob >= 0 else (0.02 if mp_noise else 0.2),
            noise_std=self.noise_std if self.noise_std >= 0 else (0.005 if mp_noise else 0.05),
            her_k=self.her_k if self.her_k >= 0 else (1 if self.scenario == "vision" else 4),
            run_dir=self.run_dir or Path("runs") / f"{self.scenario}-{self.variant}{'-gj' if self.goal_joints else ''}"
                                                   f"{'' if self.hindsight is None else '-withher' if self.hindsight else '-noher'}"
                                                   f"-s{self.seed}",
            reward_model=self.reward_model or WEIGHTS_DIR / f"reward_{self.scenario}.pt")
        if self.smoke:
            c = dataclasses.replace(c, episodes=min(c.episodes, 48), updates_per_cycle=4, batch_size=64,
                                    replay_size=20_000, test_every=1, test_queries=8, validation_queries=8,
                                    expert_limit=2, expert_timeout=1.0, max_steps=min(c.max_steps, 40))
        return c

    def to_json(self) -> dict:
        return {k: str(v) if isinstance(v, Path) else v for k, v in dataclasses.asdict(self).items()}


# ================================================================================ the scenario
@dataclass
class QuerySplitData:
    """Queries of a split: ``starts (n, dof)``, ``goals (n, task_dim)``, ``workspace (n,)``,
    ``expert_steps (n,)`` (0: unknown), ``goal_configs (n, dof)`` (a valid configuration at
    each goal point)."""

    starts: np.ndarray
    goals: np.ndarray
    workspace: np.ndarray
    expert_steps: np.ndarray
    goal_configs: np.ndarray

    def head(self, n: int) -> QuerySplitData:
        return QuerySplitData(self.starts[:n], self.goals[:n], self.workspace[:n], self.expert_steps[:n],
                              self.goal_configs[:n])


@dataclass
class Setup:
    """The robot, the collision worlds and images of a scenario, and where its queries come from."""

    scenario: str
    robot: RobotModel
    worlds: list[CollisionWorld]
    images: np.ndarray
    train_pool: np.ndarray
    """Workspace indices that training draws from (vision: 0..799)."""
    held_out_pool: np.ndarray
    """Workspace indices of the test and validation queries (vision: 800..999)."""

    @classmethod
    def create(cls, scenario: str, *, robot: str = "widowx") -> Setup:
        rob = resolve_robot(robot)
        if scenario == "vision":
            ws = vision_workspaces(robot=rob, seed=VISION_WORKSPACE_SEED)
            train, _ = vision_split(ws)
            train_pool, held = np.arange(len(train)), np.arange(len(train), len(ws))
        else:
            ws = [fixed_workspace(scenario)]
            train_pool = held = np.zeros(1, int)
        base = CollisionWorld(rob)
        worlds = [base.with_obstacles(w.obstacles) for w in ws]
        images = np.stack([w.image() for w in ws]).astype(np.float32)
        return cls(scenario, rob, worlds, images, train_pool, held)

    def draw(self, n: int, rng: np.random.Generator, *, pool: np.ndarray | None = None) -> QuerySplitData:
        """``n`` fresh challenging queries drawn the authors' way
        (:func:`hybridmp.scenarios.draw_uniform_queries`: start and goal independent and uniform
        among valid configurations, end-effector points above the floor), no planning; vision
        rows in workspaces drawn uniformly from ``pool`` (default: the training workspaces)."""
        pool = self.train_pool if pool is None else pool
        ws = pool[rng.integers(len(pool), size=n)]
        starts, goals = np.empty((n, self.robot.dof)), np.empty((n, self.robot.task_dim))
        configs = np.empty((n, self.robot.dof))
        for w in np.unique(ws):
            rows = np.flatnonzero(ws == w)
            try:
                qs = draw_uniform_queries(self.worlds[w], len(rows), rng, workspace=int(w), max_tries=200_000)
            except InvalidOptionError:  # a workspace with (almost) no challenging pair: another one
                other = self.draw(len(rows), rng, pool=pool[pool != w])
                starts[rows], goals[rows], ws[rows] = other.starts, other.goals, other.workspace
                configs[rows] = other.goal_configs
                continue
            starts[rows] = [q.start for q in qs]
            goals[rows] = [q.goal for q in qs]
            configs[rows] = [q.goal_config for q in qs]
        return QuerySplitData(starts, goals, ws.astype(int), np.zeros(n, int), configs)

    def queries(self, split: str, n: int | None = None) -> QuerySplitData:
        """The fixed test or validation queries (the same for every run and seed)."""
        from . import queries as qmod

        if self.scenario in ("simple", "hard"):
            sp = qmod.load_shipped(self.scenario, split, robot=self.robot)
            data = QuerySplitData(sp.starts, sp.goals, np.asarray(sp.workspace, int), np.asarray(sp.expert_steps, int),
                                  sp.goal_configs)
            return data if n is None else data.head(n)
        rng = np.random.default_rng([7919, ("test", "validation").index(split)])
        count = n if n is not None else (200 if split == "test" else 1000)
        log.warning("no shipped %s %s queries: drawing %d without expert paths (episode cap: max_steps)",
                    self.scenario, split, count)
        return self.draw(count, rng, pool=self.held_out_pool)


# ================================================================================ pure updates
def embed_rows(net: nn.Module, images: torch.Tensor | None, workspace: torch.Tensor) -> torch.Tensor | None:
    """Image embeddings of each row's workspace (each distinct workspace encoded once)."""
    if net.encoder is None:
        return None
    uniq, inv = torch.unique(workspace, return_inverse=True)
    return net.embed(images[uniq])[inv]


def critic_loss(critic: Critic, target_actor: Actor, target_critic: Critic, batch: dict, gamma: float,
                l2: float, images: torch.Tensor | None = None) -> torch.Tensor:
    """TD loss: ``mean((r + gamma [free] Q'(s', pi'(s')) - Q(s, a))^2) + l2 * |W|^2``.

    ``batch``: tensors ``obs``, ``next_obs``, ``actions``, ``rewards``, ``free`` (1.0 where the
    transition did not end the episode), ``workspace``."""
    with torch.no_grad():
        a_next, _ = target_actor(batch["next_obs"], embed_rows(target_actor, images, batch["workspace"]))
        q_next = target_critic(batch["next_obs"], a_next, embed_rows(target_critic, images, batch["workspace"]))
        y = batch["rewards"] + gamma * batch["free"] * q_next
    q = critic(batch["obs"], batch["actions"], embed_rows(critic, images, batch["workspace"]))
    reg = sum((m.weight ** 2).sum() for m in critic.modules() if isinstance(m, nn.Linear))
    return ((q - y) ** 2).mean() + l2 * reg


def ddpg_actor_loss(actor: Actor, critic: Critic, batch: dict, preact_l2: float,
                    images: torch.Tensor | None = None) -> torch.Tensor:
    """Plain DDPG: ``-mean(Q(s, pi(s))) + preact_l2 * mean(pre^2)``."""
    a, pre = actor(batch["obs"], embed_rows(actor, images, batch["workspace"]))
    q = critic(batch["obs"], a, embed_rows(critic, images, batch["workspace"]))
    return -q.mean() + preact_l2 * (pre ** 2).mean()


def model_based_actor_loss(actor: Actor, critic: Critic, model: nn.Module, batch: dict, *, gamma: float,
                           preact_l2: float, lower: torch.Tensor, upper: torch.Tensor, step_size: float,
                           images: torch.Tensor | None = None, fields: torch.Tensor | None = None) -> torch.Tensor:
    """DDPG-MP (paper Eq. ``ddpg-mp-actor-update``), k = 1:
    ``-mean(r~(s, a) + gamma p~_free(s, a) Q(f(s, a), pi(f(s, a))))`` with ``a = pi(s)`` and the
    known step ``f``; gradients flow through ``f``, ``r~``, ``p~``, ``Q`` and ``pi`` at ``f(s, a)``.
    ``batch`` needs ``obs``, ``joints``, ``goals`` (points, or goal-joints rows), ``workspace``; ``model`` is the frozen
    :class:`training.reward_model.TransitionModel`."""
    a, pre = actor(batch["obs"], embed_rows(actor, images, batch["workspace"]))
    task_dim = actor.obs_dim - actor.dof * (2 if actor.config.goal_joints else 1)
    points = batch["goals"][:, :task_dim]  # a goal-joints row: the point, then the joints
    logits, r_tilde = model(points, batch["joints"], a, fields=fields, index=batch["workspace"])
    p_free = torch.softmax(logits, dim=1)[:, FREE]
    q_next, _ = next_joints_torch(batch["joints"], a, lower, upper, step_size)
    obs_next = torch.cat([q_next, batch["goals"]], dim=1)
    a_next, _ = actor(obs_next, embed_rows(actor, images, batch["workspace"]))
    q = critic(obs_next, a_next, embed_rows(critic, images, batch["workspace"]))
    return -(r_tilde + gamma * p_free * q).mean() + preact_l2 * (pre ** 2).mean()


@torch.no_grad()
def soft_update(target: nn.Module, source: nn.Module, tau: float) -> None:
    """``theta' <- tau * theta + (1 - tau) * theta'`` for every parameter (buffers copied)."""
    for t, s in zip(target.parameters(), source.parameters()):
        t.lerp_(s, tau)
    for t, s in zip(target.buffers(), source.buffers()):
        t.copy_(s)


def batch_tensors(rows: dict[str, np.ndarray], device: torch.device) -> dict[str, torch.Tensor]:
    """Replay rows -> the tensors the losses read (``obs``, ``next_obs``, ``free``, ...)."""
    f = lambda x: torch.as_tensor(np.asarray(x, np.float32), device=device)
    return {"obs": f(observation(rows["joints"], rows["goals"])),
            "next_obs": f(observation(rows["next_joints"], rows["goals"])),
            "joints": f(rows["joints"]), "goals": f(rows["goals"]), "actions": f(rows["actions"]),
            "rewards": f(rows["rewards"]), "free": f(rows["classes"] == FREE),
            "workspace": torch.as_tensor(rows["workspace"].astype(np.int64), device=device)}


# ================================================================================ the agent
@dataclass
class Agent:
    """Actor, critic, their targets and optimisers."""

    actor: Actor
    critic: Critic
    target_actor: Actor
    target_critic: Critic
    actor_opt: torch.optim.Optimizer
    critic_opt: torch.optim.Optimizer
    average_actor: Actor
    """Moving average of the actor's weights (``Config.policy_average``), for testing only."""

    @classmethod
    def create(cls, robot: RobotModel, config: Config, device: torch.device) -> Agent:
        offset, scale = observation_scaling(robot, goal_joints=config.goal_joints)
        net = NetworkConfig(image=config.scenario == "vision", goal_joints=config.goal_joints)
        with torch.random.fork_rng(devices=[]):  # seeded initialisation, global generator untouched
            torch.manual_seed(config.seed)
            actor, critic = Actor(offset, scale, robot.dof, net), Critic(offset, scale, robot.dof, net)
        actor, critic = actor.to(device), critic.to(device)
        t_actor, t_critic = Actor(offset, scale, robot.dof, net).to(device), Critic(offset, scale, robot.dof, net).to(device)
        t_actor.load_state_dict(actor.state_dict())
        t_critic.load_state_dict(critic.state_dict())
        avg = Actor(offset, scale, robot.dof, net).to(device)
        avg.load_state_dict(actor.state_dict())
        for p in list(t_actor.parameters()) + list(t_critic.parameters()) + list(avg.parameters()):
            p.requires_grad_(False)
        return cls(actor, critic, t_actor, t_critic, torch.optim.Adam(actor.parameters(), lr=config.actor_lr),
                   torch.optim.Adam(critic.parameters(), lr=config.critic_lr), avg)

    def state_dict(self) -> dict:
        return {k: getattr(self, k).state_dict() for k in
                ("actor", "critic", "target_actor", "target_critic", "actor_opt", "critic_opt", "average_actor")}

    def load_state_dict(self, state: dict) -> None:
        for k, v in state.items():
            getattr(self, k).load_state_dict(v)
        if "average_actor" not in state:  # a checkpoint from before the average: start it here
            self.average_actor.load_state_dict(self.actor.state_dict())


def explore(directions: np.ndarray, p_random: float, sigma: float, rng: np.random.Generator) -> np.ndarray:
    """The exploration policy: a uniformly random unit direction with probability ``p_random``,
    else the actor's direction plus Gaussian noise ``sigma``, renormalised."""
    noisy = directions + sigma * rng.normal(size=directions.shape)
    rand = rng.random(len(directions)) < p_random
    noisy[rand] = rng.normal(size=(int(rand.sum()), directions.shape[1]))
    return normalize(noisy)


# ================================================================================ the trainer
@dataclass
class Counters:
    cycle: int = 0
    episodes: int = 0
    updates: int = 0
    transitions: int = 0
    demos: int = 0
    demo_failures: int = 0
    wall: float = 0.0
    best_test: float = -1.0
    best_episode: int = 0
    test_set: str = ""
    """Fingerprint of the test queries the best score was measured on."""
    history: list = field(default_factory=list)


class Trainer:
    """One DDPG-MP run: :meth:`run` trains until the episode or time budget, or the target."""

    def __init__(self, config: Config) -> None:
        self.config = config = config.resolved()
        self.run_dir = Path(config.run_dir)
        _refuse_package_dir(self.run_dir)
        torch.set_num_threads(config.threads)
        self.device = torch.device(config.device)
        if self.device.type == "cuda" and not torch.cuda.is_available():
            raise ValueError("--device cuda but no CUDA device is available")
        self.setup = Setup.create(config.scenario, robot=config.robot)
        self.robot = self.setup.robot
        self.mdp = MDPConfig(max_steps=config.max_steps)
        self.env = BatchEnv(self.setup.worlds, self.mdp)
        self.agent = Agent.create(self.robot, config, self.device)
        self.goal_dim = self.robot.task_dim + (self.robot.dof if config.goal_joints else 0)
        """Width of the goal rows the networks read (and the replay buffer stores)."""
        self.buffer = ReplayBuffer(config.replay_size, self.robot.dof, self.goal_dim)
        seeds = np.random.SeedSequence(config.seed).spawn(3)
        self.rng_env, self.rng_batch, self.rng_expert = (np.random.default_rng(s) for s in seeds)
        self.counters = Counters()
        self.images_t = torch.as_tensor(self.setup.images, device=self.device) if config.scenario == "vision" else None
        self.model = self.fields = None
        if config.model_based:
            self.model, self.fields = _load_reward_model(Path(config.reward_model), config, self.robot, self.setup,
                                                         self.device)
        self.lower = torch.tensor(self.robot.lower, dtype=torch.float32, device=self.device)
        self.upper = torch.tensor(self.robot.upper, dtype=torch.float32, device=self.device)
        self.test_set = self.setup.queries("test", config.test_queries)
        self.metrics = MetricsLog(self.run_dir)
        self.learning_starts = 0

    # ------------------------------------------------------------------ exploration
    def collect(self) -> tuple[list[Transitions], QuerySplitData, np.ndarray]:
        """Run one cycle of exploration episodes; their transitions, queries and successes."""
        c = self.config
        q = self.setup.draw(c.episodes_per_cycle, self.rng_env)
        env = self.env
        obs = env.reset(q.starts, q.goals, workspace=q.workspace)
        goals = goal_rows(self.agent.actor, q.goals, q.goal_configs)
        rows: list[list[tuple]] = [[] for _ in range(env.n)]
        emb = None
        if self.agent.actor.encoder is not None:
            with torch.no_grad():
                emb = embed_rows(self.agent.actor, self.images_t, torch.as_tensor(q.workspace, device=self.device))
        while not env.done.all():
            with torch.no_grad():
                o = torch.as_tensor(observation(obs["joints"], goals), device=self.device)
                d, _ = self.agent.actor(o, emb)
            actions = explore(d.cpu().double().numpy(), c.random_action_prob, c.noise_std, self.rng_env)
            before = obs["joints"]
            obs, rew, _term, _trunc, info = env.step(actions)
            for i in np.flatnonzero(info["active"]):
                rows[i].append((before[i], actions[i], rew[i], info["next_joints"][i], info["classes"][i]))
        episodes = [self._transitions(r, goals[i], q.workspace[i]) for i, r in enumerate(rows)]
        success = np.array([len(e) > 0 and e.classes[-1] == GOAL for e in episodes])
        return episodes, q, success

    def _transitions(self, rows: list[tuple], goal: np.ndarray, w: int) -> Transitions:
        if not rows:
            return Transitions.empty(self.robot.dof, self.goal_dim)
        j, a, r, nj, cl = (np.asarray(x) for x in zip(*rows))
        return Transitions(j, a, r, nj, cl, np.repeat(goal[None], len(rows), 0), np.full(len(rows), w))

    def expert_jobs(self, q: QuerySplitData, success: np.ndarray) -> list[dict]:
        """Planning jobs for (at most ``expert_limit``) failed episodes, each with its own seeds
        (so a demonstration does not depend on which process plans it, or when)."""
        jobs = []
        for i in np.flatnonzero(~success)[: self.config.expert_limit]:
            seed = int(self.rng_expert.integers(1, 2**31))
            jobs.append({"scenario": self.config.scenario, "robot": self.config.robot, "workspace": int(q.workspace[i]),
                         "start": q.starts[i], "goal": q.goals[i], "timeout": self.config.expert_timeout,
                         "goal_config": q.goal_configs[i] if self.config.goal_joints else None,
                         "seed": seed, "mdp": dataclasses.asdict(self.mdp)})
        return jobs

    def demonstrations(self, q: QuerySplitData, success: np.ndarray) -> list[Transitions]:
        """Expert demonstrations for the failed episodes, planned here (blocking)."""
        return self._finish([_expert_job(j) for j in self.expert_jobs(q, success)])

    def _finish(self, results: list[Transitions | None]) -> list[Transitions]:
        out = [r for r in results if r is not None]
        self.counters.demo_failures += len(results) - len(out)
        self.counters.demos += len(out)
        return out

    # ------------------------------------------------------------------ updates
    def update(self) -> dict[str, float]:
        """One critic, actor and target update on a batch from the replay buffer."""
        c, ag = self.config, self.agent
        b = batch_tensors(self.buffer.sample(c.batch_size, self.rng_batch), self.device)
        lc = critic_loss(ag.critic, ag.target_actor, ag.target_critic, b, c.gamma, c.critic_l2, self.images_t)
        ag.critic_opt.zero_grad()
        lc.backward()
        nn.utils.clip_grad_norm_(ag.critic.parameters(), c.grad_clip)
        ag.critic_opt.step()
        if c.model_based:
            la = model_based_actor_loss(ag.actor, ag.critic, self.model, b, gamma=c.gamma,
                                        preact_l2=c.actor_preact_l2, lower=self.lower, upper=self.upper,
                                        step_size=self.mdp.step_size, images=self.images_t, fields=self.fields)
        else:
            la = ddpg_actor_loss(ag.actor, ag.critic, b, c.actor_preact_l2, self.images_t)
        ag.actor_opt.zero_grad()
        la.backward(inputs=list(ag.actor.parameters()))
        nn.utils.clip_grad_norm_(ag.actor.parameters(), c.grad_clip)
        ag.actor_opt.step()
        soft_update(ag.target_actor, ag.actor, c.tau)
        soft_update(ag.target_critic, ag.critic, c.tau)
        if c.policy_average > 0:
            soft_update(ag.average_actor, ag.actor, c.policy_average)
        self.counters.updates += 1
        return {"losses/critic": lc.item(), "losses/actor": la.item()}

    # ------------------------------------------------------------------ testing
    def test(self, split: QuerySplitData, actor: Actor | None = None):
        actor = actor or self.agent.actor
        actor.eval()
        ev = evaluate_actor(actor.to("cpu") if self.device.type != "cpu" else actor, self.setup.worlds, split.starts,
                            split.goals, workspace=split.workspace, expert_steps=split.expert_steps, mdp=self.mdp,
                            images=self.setup.images, goal_configs=split.goal_configs)
        actor.to(self.device).train()
        return ev

    # ------------------------------------------------------------------ the loop
    def run(self) -> dict:
        c = self.config
        if c.resume:
            self.load_checkpoint()
        else:
            if (self.run_dir / "checkpoint.pt").exists():
                raise FileExistsError(f"{self.run_dir} already holds a run: pass --resume to continue it, "
                                      "or choose another --run-dir")
            self.run_dir.mkdir(parents=True, exist_ok=True)
            (self.run_dir / "config.json").write_text(json.dumps(
                {"config": c.to_json(), "command": " ".join(sys.argv)}, indent=1))
        k = self.counters
        k.test_set = _fingerprint(self.test_set)
        bar = _progress(c, k.episodes)
        t_start = time.perf_counter() - k.wall
        stop = ""
        pool = _expert_pool(c) if c.experts and c.expert_workers > 0 else None
        pending: list = []
        while not stop:
            times = {}
            t0 = time.perf_counter()
            episodes, q, success = self.collect()
            times["env"] = time.perf_counter() - t0
            t0 = time.perf_counter()
            jobs = self.expert_jobs(q, success) if c.experts else []
            demos = self._finish([_expert_job(j) for j in jobs]) if pool is None else []
            times["experts"] = time.perf_counter() - t0
            for e in episodes:
                self.buffer.add(e)
                if c.her:
                    self.buffer.add(her_future(e, self.robot, self.mdp, c.her_k, self.rng_env))
            for d in demos:
                self.buffer.add(d)
            if pool is not None:
                pending.append(pool.map(_expert_job, jobs) if jobs else iter(()))
            k.cycle += 1
            k.episodes += len(episodes)
            k.transitions += sum(len(e) for e in episodes)
            t0 = time.perf_counter()
            losses = {}
            if len(self.buffer) >= max(c.batch_size, self.learning_starts):
                for _ in range(c.updates_per_cycle):
                    losses = self.update()
            times["updates"] = time.perf_counter() - t0
            t0 = time.perf_counter()
            flush = k.cycle % c.test_every == 0 or k.episodes >= c.episodes
            while pending and (len(pending) > 1 or flush):  # the previous cycle's demonstrations
                demos = self._finish(list(pending.pop(0)))
                for d in demos:
                    self.buffer.add(d)
            times["expert_wait"] = time.perf_counter() - t0
            k.wall = time.perf_counter() - t_start
            scalars = {**losses, "charts/train_success": float(success.mean()), "charts/demos": len(demos),
                       "charts/buffer": len(self.buffer), "charts/updates": k.updates,
                       **{f"time/{n}": v for n, v in times.items()}}
            if k.cycle % c.test_every == 0 or k.episodes >= c.episodes:
                ev = self.test(self.test_set)
                scalars.update({"eval/test_success": ev.success, "eval/test_collided": ev.collided})
                best, best_actor, which = ev.success, self.agent.actor, "actor"
                if c.policy_average > 0:
                    ev_avg = self.test(self.test_set, self.agent.average_actor)
                    scalars["eval/test_success_average"] = ev_avg.success
                    if ev_avg.success > best:
                        best, best_actor, which = ev_avg.success, self.agent.average_actor, "average"
                k.history.append({"episodes": k.episodes, "wall": k.wall, "test_success": ev.success,
                                  "test_success_average": scalars.get("eval/test_success_average")})
                if best > k.best_test:
                    k.best_test, k.best_episode = best, k.episodes
                    self.save_policy(self.run_dir / "best_policy.pt", best, best_actor, which)
                if best >= c.target_success:
                    stop = f"test success {best:.3f} ({which}) reached the target {c.target_success}"
                self.save_checkpoint()
                self.metrics.curve(k.history, c)
                if bar is not None:
                    bar.set_postfix(test=f"{ev.success:.3f}", best=f"{k.best_test:.3f}", demos=k.demos)
                log.info("cycle %d  episodes %d  test %.3f (average %s, best %.3f)  wall %.0f s", k.cycle, k.episodes,
                         ev.success, f"{scalars['eval/test_success_average']:.3f}" if c.policy_average > 0 else "-",
                         k.best_test, k.wall)
            self.metrics.scalars(k.episodes, k.wall, scalars)
            if bar is not None:
                bar.update(len(episodes))
            if k.episodes >= c.episodes:
                stop = stop or f"{k.episodes} episodes"
            elif c.max_wall_time and k.wall >= c.max_wall_time:
                stop = f"wall time {k.wall:.0f} s"
        if bar is not None:
            bar.close()
        if pool is not None:
            pool.shutdown(cancel_futures=True)
        self.save_checkpoint()
        result = {"stopped": stop, "episodes": k.episodes, "updates": k.updates, "wall": k.wall,
                  "best_test": k.best_test, "best_episode": k.best_episode, "demos": k.demos}
        if k.episodes >= c.episodes or "target" in stop:
            result["validation"] = self.validate()
        (self.run_dir / "result.json").write_text(json.dumps(result, indent=1))
        self.metrics.close()
        log.info("stopped: %s", stop)
        return result

    def validate(self) -> dict:
        """The best test policy on the validation queries."""
        pol = load_policy(self.run_dir / "best_policy.pt")
        split = self.setup.queries("validation", self.config.validation_queries)
        ev = self.test(split, pol.actor.to(self.device))
        self.metrics.scalars(self.counters.episodes, self.counters.wall, {"eval/validation_success": ev.success})
        out = ev.summary()
        info = dict(pol.info, validation=out)
        save_policy(self.run_dir / "best_policy.pt", pol.actor.cpu(), mdp=pol.mdp, robot=pol.robot,
                    scenario=pol.scenario, workspace=pol.workspace, info=info)
        log.info("validation success of the best test policy: %.4f on %d queries", ev.success, ev.n)
        return out

    # ------------------------------------------------------------------ files
    def save_policy(self, path: Path, test_success: float, actor: Actor | None = None, which: str = "actor") -> None:
        c, k = self.config, self.counters
        actor = actor or self.agent.actor
        ws = None if c.scenario == "vision" else [
            {"center": list(map(float, o.center)), "size": list(map(float, o.size)), "rpy": list(map(float, o.rpy))}
            for o in fixed_workspace(c.scenario).obstacles]
        info = {"command": f"python -m training.ddpgmp --scenario {c.scenario} --variant {c.variant} --seed {c.seed}"
                           + (" --goal-joints" if c.goal_joints else "")
                           + ("" if c.hindsight is None else f" --hindsight {c.hindsight}"),
                "config": c.to_json(), "episodes": k.episodes, "updates": k.updates, "wall_s": round(k.wall, 1),
                "test_success": test_success, "test_queries": len(self.test_set.starts), "weights": which,
                "machine": f"{os.cpu_count()} CPU cores, torch {torch.__version__}, {c.threads} thread(s)"}
        save_policy(path, _cpu_copy(actor), mdp=dataclasses.asdict(self.mdp), robot=robot_record(self.robot),
                    scenario=c.scenario, workspace=ws, info=info)

    def save_checkpoint(self, *, replay: bool = True) -> Path:
        """Everything to resume (atomic: a temporary file, then renamed)."""
        k = self.counters
        blob = {"config": self.config.to_json(), "agent": self.agent.state_dict(),
                "counters": dataclasses.asdict(k),
                "rng": {n: getattr(self, n).bit_generator.state for n in ("rng_env", "rng_batch", "rng_expert")},
                "replay": self.buffer.state() if replay else None}
        path = self.run_dir / ("checkpoint.pt" if replay else "compact.pt")
        tmp = path.with_name(path.name + ".tmp")
        torch.save(blob, tmp)
        os.replace(tmp, path)
        return path

    def load_checkpoint(self, path: Path | None = None) -> None:
        path = path or self.run_dir / "checkpoint.pt"
        if not path.exists():
            compact = self.run_dir / "compact.pt"
            if compact.exists():
                path = compact
            else:
                raise FileNotFoundError(f"--resume: no checkpoint in {self.run_dir}")
        blob = torch.load(path, map_location=self.device, weights_only=False)
        now = self.config.to_json()
        diff = [f"{n}: checkpoint {v!r} vs now {now[n]!r}" for n, v in blob["config"].items()
                if n not in _RESUMABLE and now.get(n) != v]
        if diff:
            raise ValueError(f"checkpoint {path} was made with another config: " + "; ".join(diff))
        changed = [f"{n} {v!r} -> {now[n]!r}" for n, v in blob["config"].items()
                   if n in _RESUMABLE and n not in ("resume", "run_dir") and now.get(n) != v]
        defaults = Config().to_json()
        changed += [f"{n} (new setting) -> {v!r}" for n, v in now.items()
                    if n not in blob["config"] and n in _RESUMABLE and v != defaults.get(n)]
        if changed:
            log.info("resuming with changed settings: %s", "; ".join(changed))
        self.agent.load_state_dict(blob["agent"])
        for opt, lr in ((self.agent.actor_opt, self.config.actor_lr), (self.agent.critic_opt, self.config.critic_lr)):
            for group in opt.param_groups:  # the optimiser state holds the old rate: today's applies
                group["lr"] = lr
        self.counters = Counters(**blob["counters"])
        for n, st in blob["rng"].items():
            getattr(self, n).bit_generator.state = st
        if blob["replay"] is not None:
            self.buffer = ReplayBuffer.from_state(blob["replay"], self.robot.dof, self.goal_dim)
        else:
            self.learning_starts = min(self.config.refill, self.config.replay_size)
            log.warning("%s has no replay buffer: %d transitions are collected before the updates resume", path,
                        self.learning_starts)
        if not (self.run_dir / "best_policy.pt").exists():  # e.g. a compact checkpoint copied to a new folder
            self.counters.best_test = -1.0
        if self.counters.test_set != _fingerprint(self.test_set):
            log.warning("the test queries differ from the checkpoint's: the best test score starts anew")
            self.counters.best_test, self.counters.test_set = -1.0, _fingerprint(self.test_set)
        log.info("resumed %s at cycle %d, %d episodes, %d updates", path, self.counters.cycle,
                 self.counters.episodes, self.counters.updates)


# ================================================================================ helpers
_WORKER_SETUP: dict = {}


def _expert_job(job: dict) -> Transitions | None:
    """Plan one demonstration (in a worker process or here): OMPL and numpy seeded by the job."""
    key = (job["scenario"], job["robot"])
    if key not in _WORKER_SETUP:
        _WORKER_SETUP.clear()
        _WORKER_SETUP[key] = Setup.create(job["scenario"], robot=job["robot"])
    setup = _WORKER_SETUP[key]
    seed_ompl(job["seed"])
    w = job["workspace"]
    gc = job.get("goal_config")
    tr = demonstration(setup.worlds[w], job["start"], job["goal"], MDPConfig(**job["mdp"]), timeout=job["timeout"],
                       rng=np.random.default_rng(job["seed"]), workspace=w, goal_config=gc)
    if tr is None or gc is None:
        return tr
    # goal-joints rows: the demonstration planned to the goal configuration, its rows carry it
    return dataclasses.replace(tr, goals=np.concatenate([tr.goals, np.repeat(np.asarray(gc, float)[None], len(tr), 0)], 1))


def _worker_init(parent: int) -> None:
    """Expert worker start-up: one torch thread, and exit as soon as the trainer is gone (a
    killed trainer must not leave planners running)."""
    import threading

    torch.set_num_threads(1)

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(1.0)
        os._exit(0)

    threading.Thread(target=watch, daemon=True, name="parent-watch").start()


def _expert_pool(config: Config):
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor

    return ProcessPoolExecutor(max_workers=config.expert_workers, mp_context=mp.get_context("spawn"),
                               initializer=_worker_init, initargs=(os.getpid(),))


def _fingerprint(q: QuerySplitData) -> str:
    import hashlib

    return hashlib.sha256(np.ascontiguousarray(np.concatenate([q.starts, q.goals], 1)).tobytes()).hexdigest()[:16]


def _cpu_copy(actor: Actor) -> Actor:
    import copy

    return copy.deepcopy(actor).cpu()


def _refuse_package_dir(run_dir: Path) -> None:
    r = run_dir.resolve()
    for d in (WEIGHTS_DIR, PACKAGE_WEIGHTS):
        if r == d.resolve() or d.resolve() in r.parents:
            raise ValueError(f"run directory {run_dir} is inside the shipped weights {d}: training never writes "
                             "there (copy a finished policy deliberately)")


def _load_reward_model(path: Path, config: Config, robot: RobotModel, setup: Setup, device: torch.device):
    from .reward_model import load as load_reward_model

    if not path.exists():
        raise FileNotFoundError(f"reward model {path} not found (train one with python -m training.reward_model "
                                f"--scenario {config.scenario})")
    model = load_reward_model(path)
    mc = model.config
    if mc.scenario != config.scenario or mc.robot != robot.name:
        raise ValueError(f"reward model {path} was trained for scenario {mc.scenario!r} and robot {mc.robot!r}, "
                         f"but this run is scenario {config.scenario!r} with robot {robot.name!r}")
    if Path(model.robot.urdf_path).read_bytes() != Path(robot.urdf_path).read_bytes():
        raise ValueError(f"reward model {path} was made with URDF {model.robot.urdf_path}, which differs from "
                         f"this run's {robot.urdf_path}")
    model = model.to(device).eval()
    for p in model.parameters():
        p.requires_grad_(False)
    fields = model.workspace_fields(setup.images)
    return model, (fields.to(device) if fields is not None else None)


def _progress(config: Config, start: int):
    if not config.progress:
        return None
    try:
        from tqdm import tqdm
    except ImportError:
        return None
    return tqdm(total=config.episodes, initial=start, unit="ep", desc=f"{config.scenario}/{config.variant}",
                dynamic_ncols=True)


class MetricsLog:
    """Scalars to ``metrics.csv`` (episodes, wall, name, value) and TensorBoard; ``curve.png``."""

    def __init__(self, run_dir: Path) -> None:
        self.run_dir = run_dir
        self.writer = None
        self._csv = None

    def _open(self) -> None:
        self.run_dir.mkdir(parents=True, exist_ok=True)
        path = self.run_dir / "metrics.csv"
        new = not path.exists()
        self._csv = path.open("a", newline="")
        self._rows = csv.writer(self._csv)
        if new:
            self._rows.writerow(["episodes", "wall_s", "name", "value"])
        try:
            from torch.utils.tensorboard import SummaryWriter

            self.writer = SummaryWriter(str(self.run_dir / "tb"))
        except ImportError:  # tensorboard is optional
            self.writer = None

    def scalars(self, episodes: int, wall: float, values: dict[str, float]) -> None:
        if self._csv is None:
            self._open()
        for name, v in values.items():
            self._rows.writerow([episodes, f"{wall:.1f}", name, f"{float(v):.6g}"])
            if self.writer is not None:
                self.writer.add_scalar(name, float(v), episodes)
        self._csv.flush()

    def curve(self, history: list[dict], config: Config) -> None:
        """``curve.png``: test success against episodes and against wall time."""
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        if not history:
            return
        ep = [h["episodes"] for h in history]
        wall = [h["wall"] / 60 for h in history]
        s = [h["test_success"] for h in history]
        fig, axes = plt.subplots(1, 2, figsize=(10, 3.6), sharey=True)
        avg = [h.get("test_success_average") for h in history]
        for ax, x, label in ((axes[0], ep, "episodes"), (axes[1], wall, "wall time (min)")):
            ax.plot(x, s, "-o", ms=3, label="actor")
            pts = [(xi, a) for xi, a in zip(x, avg) if a is not None]
            if pts:
                ax.plot(*zip(*pts), "-s", ms=3, alpha=0.8, label="weight average")
                ax.legend(loc="lower right", fontsize=8)
            ax.set_xlabel(label)
            ax.grid(alpha=0.3)
            ax.set_ylim(0, 1.02)
        axes[0].set_ylabel(f"test success ({config.test_queries} queries)")
        fig.suptitle(f"{config.scenario} / {config.variant} / seed {config.seed}")
        fig.tight_layout()
        tmp = self.run_dir / "curve.png.tmp.png"
        fig.savefig(tmp, dpi=90)
        plt.close(fig)
        os.replace(tmp, self.run_dir / "curve.png")

    def close(self) -> None:
        if self.writer is not None:
            self.writer.close()
        if self._csv is not None:
            self._csv.close()


def main(argv: list[str] | None = None) -> dict:
    import tyro

    config = tyro.cli(Config, args=argv, description=__doc__.split("\n\n")[0])
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s", datefmt="%H:%M:%S")
    result = Trainer(config).run()
    print(json.dumps(result, indent=1))
    return result


if __name__ == "__main__":
    main()
