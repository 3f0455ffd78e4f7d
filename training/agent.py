"""DDPG-MP's networks and their updates: pure loss functions, soft targets, the agent, exploration.

* critic: ``y = r + gamma * [free] * Q'(s', pi'(s'))`` (targets), MSE, L2 on its weights
  (:func:`critic_loss`);
* actor, model-based (paper Eq. ``ddpg-mp-actor-update``, :func:`model_based_actor_loss`):
  maximise ``r~(s, pi(s)) + gamma * p~(s, pi(s)) * Q(f(s, pi(s)), pi(f(s, pi(s))))`` with the
  known dynamics ``f`` and the pretrained reward / transition models; plain DDPG
  (:func:`ddpg_actor_loss`) maximises ``Q(s, pi(s))``; both with L2 on the tanh pre-activation;
* targets: ``theta' <- tau * theta + (1 - tau) * theta'`` (:func:`soft_update`).

The functions take networks and a batch of tensors (:func:`batch_tensors`) and return a loss,
so tests call them directly; :class:`Agent` holds the networks and optimisers;
:func:`explore` is the exploration policy. The loop that uses them is
:class:`training.ddpgmp.Trainer`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import torch
from torch import nn

from hybridmp.mdp import COLLISION, FREE, next_joints_torch, normalize, observation
from hybridmp.networks import Actor, Critic, FixedView, NetworkConfig, observation_scaling
from hybridmp.robot import RobotModel

from .paths import WEIGHTS_DIR

if TYPE_CHECKING:  # pragma: no cover
    from .ddpgmp_config import Config


def embed_rows(net: nn.Module, images: torch.Tensor | None, workspace: torch.Tensor) -> torch.Tensor | None:
    """Image embeddings of each row's workspace (each distinct workspace encoded once; a fixed
    view's rows are just gathered)."""
    if net.encoder is None:
        return None
    if isinstance(net.encoder, FixedView):
        return images[workspace]
    uniq, inv = torch.unique(workspace, return_inverse=True)
    return net.embed(images[uniq])[inv]


def _rows(images: torch.Tensor | None, workspace: torch.Tensor):
    """``net -> embed_rows(net, images, workspace)``, gathering a fixed view's rows only once
    for all the networks of a loss (they are the same rows for every network)."""
    fixed: list[torch.Tensor] = []

    def rows(net: nn.Module) -> torch.Tensor | None:
        if isinstance(net.encoder, FixedView):
            if not fixed:
                fixed.append(embed_rows(net, images, workspace))
            return fixed[0]
        return embed_rows(net, images, workspace)
    return rows


def goal_points(actor: Actor, goals: torch.Tensor) -> torch.Tensor:
    """The end-effector goal points ``(N, task_dim)`` of goal rows (a goal-joints row: the point,
    then the joints), which the reward model reads."""
    return goals[:, : actor.obs_dim - actor.dof * (2 if actor.config.goal_joints else 1)]


def critic_loss(critic: Critic, target_actor: Actor, target_critic: Critic, batch: dict, gamma: float,
                l2: float, images: torch.Tensor | None = None) -> torch.Tensor:
    """TD loss: ``mean((r + gamma [free] Q'(s', pi'(s')) - Q(s, a))^2) + l2 * |W|^2``.

    ``batch``: tensors ``obs``, ``next_obs``, ``actions``, ``rewards``, ``free`` (1.0 where the
    transition did not end the episode), ``workspace``."""
    rows = _rows(images, batch["workspace"])
    with torch.no_grad():
        a_next, _ = target_actor(batch["next_obs"], rows(target_actor))
        q_next = target_critic(batch["next_obs"], a_next, rows(target_critic))
        y = batch["rewards"] + gamma * batch["free"] * q_next
    q = critic(batch["obs"], batch["actions"], rows(critic))
    reg = sum((m.weight ** 2).sum() for m in critic.modules() if isinstance(m, nn.Linear))
    return ((q - y) ** 2).mean() + l2 * reg


def ddpg_actor_loss(actor: Actor, critic: Critic, batch: dict, preact_l2: float,
                    images: torch.Tensor | None = None) -> torch.Tensor:
    """Plain DDPG: ``-mean(Q(s, pi(s))) + preact_l2 * mean(pre^2)``."""
    rows = _rows(images, batch["workspace"])
    a, pre = actor(batch["obs"], rows(actor))
    q = critic(batch["obs"], a, rows(critic))
    return -q.mean() + preact_l2 * (pre ** 2).mean()


def model_based_actor_loss(actor: Actor, critic: Critic, model: nn.Module, batch: dict, *, gamma: float,
                           preact_l2: float, lower: torch.Tensor, upper: torch.Tensor, step_size: float,
                           images: torch.Tensor | None = None, fields: torch.Tensor | None = None) -> torch.Tensor:
    """DDPG-MP (paper Eq. ``ddpg-mp-actor-update``), k = 1:
    ``-mean(r~(s, a) + gamma p~_free(s, a) Q(f(s, a), pi(f(s, a))))`` with ``a = pi(s)`` and the
    known step ``f``; gradients flow through ``f``, ``r~``, ``p~``, ``Q`` and ``pi`` at ``f(s, a)``.
    ``batch`` needs ``obs``, ``joints``, ``goals`` (points, or goal-joints rows), ``workspace``; ``model`` is the frozen
    :class:`training.reward_model.TransitionModel`."""
    rows = _rows(images, batch["workspace"])
    a, pre = actor(batch["obs"], rows(actor))
    logits, r_tilde = model(goal_points(actor, batch["goals"]), batch["joints"], a, fields=fields,
                            index=batch["workspace"])
    p_free = torch.softmax(logits, dim=1)[:, FREE]
    q_next, _ = next_joints_torch(batch["joints"], a, lower, upper, step_size)
    obs_next = torch.cat([q_next, batch["goals"]], dim=1)
    a_next, _ = actor(obs_next, rows(actor))
    q = critic(obs_next, a_next, rows(critic))
    return -(r_tilde + gamma * p_free * q).mean() + preact_l2 * (pre ** 2).mean()


def cosine_distance(directions: torch.Tensor, targets: torch.Tensor) -> torch.Tensor:
    """``(B,)`` the cosine distance ``1 - cos(d, a*)`` of each row of ``directions`` ``(B, dof)``
    to ``targets`` ``(B, dof)`` (0 for the same direction, 2 for the opposite one)."""
    return 1.0 - nn.functional.cosine_similarity(directions, targets, dim=-1, eps=1e-8)


def cosine_loss(directions: torch.Tensor, targets: torch.Tensor) -> torch.Tensor:
    """The paper's imitation loss: the mean :func:`cosine_distance` between the actor's
    directions ``(B, dof)`` and the demonstrated ones ``(B, dof)`` (0 for a perfect copy, 2 for
    the opposite direction)."""
    return cosine_distance(directions, targets).mean()


def anchor_loss(actor: Actor, anchor: Actor, batch: dict, images: torch.Tensor | None = None) -> torch.Tensor:
    """``mean(1 - cos(pi(s), pi_0(s)))`` over the batch states: how far the actor's directions
    have moved from a frozen policy ``anchor`` (``--warm-start-anchor``: the imitation policy the
    run started from; 0 while they agree). Gradients reach the actor only."""
    rows = _rows(images, batch["workspace"])
    a, _ = actor(batch["obs"], rows(actor))
    with torch.no_grad():
        a0, _ = anchor(batch["obs"], rows(anchor))
    return cosine_loss(a, a0)


def demo_bc_loss(actor: Actor, critic: Critic, batch: dict, images: torch.Tensor | None = None, *,
                 q_filter: bool = True) -> tuple[torch.Tensor, torch.Tensor]:
    """Behavioural cloning on demonstration rows with the Q-filter of Nair et al. (2018),
    ``--demo-bc``: ``mean(m * (1 - cos(pi(s), a_demo)))`` over the batch (expert demonstrations'
    ``obs`` and ``actions``), where ``m`` is 1 where the critic rates the demonstrated direction
    above the actor's, ``Q(s, a_demo) > Q(s, pi(s))``, else 0 (always 1 without ``q_filter``): the
    actor copies the expert only where the critic does not know better. Returns the loss (0 for a
    perfect copy; gradients reach the actor only) and the share of rows the filter kept."""
    rows = _rows(images, batch["workspace"])
    a, _ = actor(batch["obs"], rows(actor))
    dist = cosine_distance(a, batch["actions"])
    if q_filter:
        with torch.no_grad():
            r = rows(critic)
            keep = (critic(batch["obs"], batch["actions"], r) > critic(batch["obs"], a.detach(), r)).to(dist.dtype)
    else:
        keep = torch.ones_like(dist)
    return (keep * dist).mean(), keep.mean()


@torch.no_grad()
def collision_risk(actor: Actor, model: nn.Module, batch: dict, *, images: torch.Tensor | None = None,
                   fields: torch.Tensor | None = None, chunk: int = 8192) -> torch.Tensor:
    """``(N,)`` the probability ``p~`` gives a collision on the actor's own step ``pi(s)`` from
    each state of ``batch`` (``obs``, ``joints``, ``goals``, ``workspace``), in chunks.

    ``--risk-focus`` ranks replay states by it: a policy collides in the few states next to an
    obstacle, a small share of a uniform batch, and the model flags most of those steps (p~'s
    collision probability > 0.5 on 83 % of the steps where the shipped hard policy collides on
    the validation queries, while 42 % of the directions there are free)."""
    n = len(batch["obs"])
    out = torch.empty(n, device=batch["obs"].device)
    points = goal_points(actor, batch["goals"])
    for i in range(0, n, chunk):
        sl = slice(i, i + chunk)
        ws = batch["workspace"][sl]
        a, _ = actor(batch["obs"][sl], embed_rows(actor, images, ws))
        logits, _ = model(points[sl], batch["joints"][sl], a, fields=fields, index=ws)
        out[sl] = torch.softmax(logits, dim=1)[:, COLLISION]
    return out


def replace_rows(batch: dict, extra: dict) -> dict:
    """``batch`` with its last ``len(extra)`` rows replaced by ``extra``'s (same fields)."""
    keep = len(batch["obs"]) - len(extra["obs"])
    if keep < 0:
        raise ValueError(f"{len(extra['obs'])} extra rows do not fit a batch of {len(batch['obs'])}")
    return {k: torch.cat([v[:keep], extra[k]]) for k, v in batch.items()}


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
    slow_actor: Actor
    """A second, slower moving average (``Config.slow_average``), for testing only."""

    @classmethod
    def create(cls, robot: RobotModel, config: Config, device: torch.device) -> Agent:
        offset, scale = observation_scaling(robot, goal_joints=config.goal_joints)
        net = network_config(robot, config)
        make_actor = lambda: Actor(offset, scale, robot.dof, net, robot=robot)
        make_critic = lambda: Critic(offset, scale, robot.dof, net, robot=robot)
        with torch.random.fork_rng(devices=[]):  # seeded initialisation, global generator untouched
            torch.manual_seed(config.seed)
            actor, critic = make_actor(), make_critic()
        actor, critic = actor.to(device), critic.to(device)
        t_actor, t_critic = make_actor().to(device), make_critic().to(device)
        t_actor.load_state_dict(actor.state_dict())
        t_critic.load_state_dict(critic.state_dict())
        avg, slow = make_actor().to(device), make_actor().to(device)
        avg.load_state_dict(actor.state_dict())
        slow.load_state_dict(actor.state_dict())
        for m in (t_actor, t_critic, avg, slow):
            m.requires_grad_(False)
        return cls(actor, critic, t_actor, t_critic, torch.optim.Adam(actor.parameters(), lr=config.actor_lr),
                   torch.optim.Adam(critic.parameters(), lr=config.critic_lr), avg, slow)

    def state_dict(self) -> dict:
        return {k: getattr(self, k).state_dict() for k in
                ("actor", "critic", "target_actor", "target_critic", "actor_opt", "critic_opt", "average_actor",
                 "slow_actor")}

    def load_state_dict(self, state: dict) -> None:
        for k, v in state.items():
            getattr(self, k).load_state_dict(v)
        if "average_actor" not in state:  # a checkpoint from before the average: start it here
            self.average_actor.load_state_dict(self.actor.state_dict())
        if "slow_actor" not in state:  # from before the slow average: it starts at the average
            self.slow_actor.load_state_dict(self.average_actor.state_dict())


def network_config(robot: RobotModel, config) -> NetworkConfig:
    """The networks' settings of a run (``config``: a DDPG-MP or imitation config): an image
    view only for vision, with what that view needs recorded (the local views' robot and its
    primitive count, the frozen encoder's sha256)."""
    vision = config.scenario == "vision"  # (the view means nothing without an image)
    extra = {}
    if vision and config.view == "sdf-local":
        from hybridmp.arm_features import ArmFieldMinimaNumpy

        extra = {"local_robot": robot.name, "local_primitives": ArmFieldMinimaNumpy(robot).n_primitives}
    elif vision and config.view == "box-local":
        from hybridmp.arm_boxes import DEFAULT_SLOTS, ArmBoxMinimaNumpy

        extra = {"local_robot": robot.name, "local_primitives": ArmBoxMinimaNumpy(robot).n_primitives,
                 "local_boxes": DEFAULT_SLOTS}
    elif vision and config.view == "frozen-encoder":
        from hybridmp.networks import frozen_encoder_sha

        extra = {"view_encoder_sha": frozen_encoder_sha(frozen_encoder_path(config))}
    return NetworkConfig(image=vision, goal_joints=config.goal_joints, view=config.view if vision else "encoder",
                         **extra)


def frozen_encoder_path(config):
    """The pretrained encoder file of a ``frozen-encoder`` run (DDPG-MP or imitation config)."""
    return config.view_encoder or WEIGHTS_DIR / "view_encoder.pt"


def explore(directions: np.ndarray, p_random: float, sigma: float, rng: np.random.Generator) -> np.ndarray:
    """The exploration policy: a uniformly random unit direction with probability ``p_random``,
    else the actor's direction plus Gaussian noise ``sigma``, renormalised."""
    noisy = directions + sigma * rng.normal(size=directions.shape)
    rand = rng.random(len(directions)) < p_random
    noisy[rand] = rng.normal(size=(int(rand.sum()), directions.shape[1]))
    return normalize(noisy)


__all__ = ["Agent", "anchor_loss", "batch_tensors", "collision_risk", "cosine_distance", "cosine_loss", "critic_loss", "ddpg_actor_loss",
           "demo_bc_loss", "embed_rows", "explore", "frozen_encoder_path", "goal_points", "model_based_actor_loss", "network_config", "replace_rows",
           "soft_update"]
