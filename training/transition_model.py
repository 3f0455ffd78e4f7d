"""The reward / transition model of DDPG-MP as a network: ``p~`` (free / goal / collision logits
over :class:`training.features.TransitionFeatures`) and ``r~`` (:class:`RewardHead`), with the
paper's image encoder for vision. Pretrained and loaded by :mod:`training.reward_model`."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from hybridmp.image_features import signed_distance_field
from hybridmp.robot import RobotModel
from hybridmp.scenarios import VISION_WORKSPACE_SEED, check_scenario, fixed_workspace

from .env import FREE, EnvConfig
from .features import TransitionFeatures


@dataclass(frozen=True)
class RewardModelConfig:
    """Settings of the reward/transition model pretraining."""

    scenario: str = "hard"
    """Scenario: simple, hard or vision."""
    robot: str = "widowx"
    """Bundled robot name."""
    transitions: int = 1_000_000
    """Training transitions to collect."""
    holdout: int = 200_000
    """Held-out transitions for the reported metrics (vision: half from unseen test workspaces)."""
    near_goal_fraction: float = 0.5
    """Share of transitions whose goal is drawn near the next end-effector point."""
    near_goal_radius: float = 0.08
    """Radius (m) of that neighbourhood."""
    near_contact_fraction: float = 0.5
    """Share of start configurations drawn close to contact, where collisions happen: valid
    configurations with a colliding configuration within ``near_contact`` rad in a random
    direction. The rest are uniform over valid configurations."""
    near_contact: float = 0.05
    """Joint-space radius (rad, L2) of that contact probe."""
    hidden: int = 100
    """Width of the classifier's hidden layers."""
    layers: int = 4
    """Number of hidden layers."""
    fk_features: bool = True
    """Add differentiable forward-kinematics features to the inputs."""
    embed_dim: int = 64
    """Vision only: width of the image embedding fed to the classifier (projected from the
    encoder's 512)."""
    encoder: str = "joint"
    """Vision only: ``joint`` trains the paper's conv encoder with the classifier; ``none`` drops it."""
    image_features: bool = True
    """Add the workspace image's signed distance field read at points covering the arm
    (per-primitive minimum at the next and the mid-step joints; see hybridmp.image_features)."""
    self_features: bool = True
    """Add the signed distances of the self-collision primitive pairs (sections in the task plane)."""
    outline_spacing: float = 0.01
    """Spacing (m) of the points covering each primitive's section."""
    sharpness: float = 0.002
    """Width (m) of the smooth steps ``tanh(d / sharpness)`` added at the contact and goal boundaries."""
    lr: float = 1e-3
    """Adam learning rate (initial)."""
    lr_final: float = 0.03
    """Final learning rate as a fraction of ``lr`` (cosine decay over the updates; 1 keeps it constant)."""
    weight_decay: float = 1e-4
    """L2 weight decay."""
    grad_clip: float = 5.0
    """Gradient-norm clip."""
    batch_size: int = 0
    """Batch size (0: 10,000 for simple/hard, 2,000 for vision, as in the paper)."""
    steps: int = 6000
    """Classifier updates."""
    reward_steps: int = 1500
    """Reward-head updates (classifier frozen)."""
    workspaces_per_batch: int = 64
    """Vision only: distinct workspaces per batch (bounds the encoder's cost per update)."""
    seed: int = 0
    """Seed of every generator used (the experiment seed: not the vision workspaces)."""
    workspace_seed: int = VISION_WORKSPACE_SEED
    """Vision only: seed of the workspace family (the query sets' family by default)."""
    log_every: int = 500
    """Progress lines every this many updates."""

    def __post_init__(self) -> None:
        check_scenario(self.scenario)
        if self.encoder not in ("joint", "none"):
            raise ValueError(f"unknown encoder {self.encoder!r}; choose 'joint' or 'none'")
        if not 0 < self.lr_final <= 1:
            raise ValueError(f"lr_final must be in (0, 1], got {self.lr_final}")

    @property
    def effective_batch(self) -> int:
        return self.batch_size or (2000 if self.scenario == "vision" else 10_000)


class ImageEncoder(nn.Module):
    """The paper's visual component: conv 32@8x8/4, conv 64@4x4/2, two FC 512, ReLU."""

    def __init__(self, shape: tuple[int, int] = (55, 111)) -> None:
        super().__init__()
        self.conv = nn.Sequential(nn.Conv2d(1, 32, 8, 4), nn.ReLU(), nn.Conv2d(32, 64, 4, 2), nn.ReLU(), nn.Flatten())
        with torch.no_grad():
            flat = self.conv(torch.zeros(1, 1, *shape)).shape[1]
        self.fc = nn.Sequential(nn.Linear(flat, 512), nn.ReLU(), nn.Linear(512, 512), nn.ReLU())

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        """``(B, 55, 111)`` images -> ``(B, 512)`` features."""
        return self.fc(self.conv(images[:, None]))


class RewardHead(nn.Module):
    """``r~`` = class probabilities . class rewards + weight * truncated length (the authors' form).

    Linear over the three class probabilities (no bias) plus a learned weight on the joint-limit
    truncation, so it can represent the true reward exactly; initialised at the MDP's own values
    (``-0.01, 1, -1`` and ``-limit_penalty / step_size`` per rad) and fitted by MSE."""

    def __init__(self, mdp: EnvConfig) -> None:
        super().__init__()
        self.class_rewards = nn.Parameter(torch.tensor(mdp.class_rewards, dtype=torch.float32))
        self.limit_weight = nn.Parameter(torch.tensor(-mdp.penalty_per_rad, dtype=torch.float32))

    def forward(self, probs: torch.Tensor, truncated: torch.Tensor) -> torch.Tensor:
        """``probs`` ``(N, 3)``, ``truncated`` ``(N,)`` rad -> predicted rewards ``(N,)``."""
        return probs @ self.class_rewards + self.limit_weight * truncated


def _zero_subnormal_parameters(module: nn.Module, incompatible_keys=None) -> None:
    """Set subnormal parameters (nonzero, below the dtype's smallest normal number) to 0.

    Weight decay leaves the weights of near-constant input columns at ~1e-40: they add nothing
    representable to the outputs, but every CPU matrix product that reads them runs several times
    slower (subnormal arithmetic), the first layer's forward and backward included. Applied after
    every ``load_state_dict`` (a state-dict post hook)."""
    with torch.no_grad():
        for p in module.parameters():
            if p.is_floating_point():
                p.masked_fill_(p.abs() < torch.finfo(p.dtype).tiny, 0.0)


class TransitionModel(nn.Module):
    """``p~`` (class logits) and ``r~`` (reward) of a transition ``(goal, c_t, a_t[, image])``."""

    def __init__(self, robot: RobotModel, config: RewardModelConfig) -> None:
        super().__init__()
        self.register_load_state_dict_post_hook(_zero_subnormal_parameters)
        self.robot = robot
        self.config = config
        self.vision = config.scenario == "vision"
        self.featurizer = TransitionFeatures(robot, fk=config.fk_features, field=config.image_features,
                                             self_distance=config.self_features, spacing=config.outline_spacing,
                                             sharpness=config.sharpness, goal_tolerance=EnvConfig().goal_tolerance)
        self.image_features = config.image_features
        if self.image_features and not self.vision:  # the scenario's one fixed workspace: its field lives here
            image = fixed_workspace(config.scenario).image()
            self.register_buffer("fixed_field", torch.as_tensor(signed_distance_field(image))[None])
        n_in = self.featurizer.n_out
        self.register_buffer("mean", torch.zeros(n_in))
        self.register_buffer("std", torch.ones(n_in))
        self.n_in = n_in
        self.use_encoder = self.vision and config.encoder != "none"
        if self.use_encoder:
            self.encoder = ImageEncoder()
            self.project = nn.Sequential(nn.Linear(512, config.embed_dim), nn.ELU())
            n_net = n_in + config.embed_dim
        else:
            n_net = n_in
        layers: list[nn.Module] = []
        width = n_net
        for _ in range(config.layers):
            layers += [nn.Linear(width, config.hidden), nn.ELU()]
            width = config.hidden
        layers.append(nn.Linear(width, 3))
        self.classifier = nn.Sequential(*layers)
        self.step_size = float(EnvConfig().step_size)
        self.reward_head = RewardHead(EnvConfig())
        self.trunc_column = robot.task_dim + 3 * robot.dof  # raw feature: the truncated length (rad)

    def features(self, goal: torch.Tensor, joints: torch.Tensor, action: torch.Tensor,
                 fields: torch.Tensor | None = None, index: torch.Tensor | None = None) -> torch.Tensor:
        """Raw (unnormalised) input features ``(N, n_in)`` (:class:`training.features.TransitionFeatures`);
        ``action`` ``(N, dof)`` are unit directions (the one action convention, :mod:`hybridmp.mdp`;
        the features see the scaled step); differentiable in ``action``. With ``image_features`` also pass ``fields`` ``(K, 55, 111)``
        (:func:`image_fields` of the workspaces' images) and ``index`` ``(N,)``: each row's field
        (vision only: simple and hard models hold their fixed workspace's field)."""
        if self.image_features and not self.vision:
            fields, index = self.fixed_field, torch.zeros(len(goal), dtype=torch.long, device=goal.device)
        return self.featurizer(goal, joints, self.step_size * action, fields, index)

    def workspace_fields(self, images: np.ndarray) -> torch.Tensor | None:
        """The ``fields`` argument of :meth:`features` for workspaces with these images
        ``(K, 55, 111)``: their signed distance fields (vision), or None (not needed)."""
        return image_fields(images) if self.vision and self.image_features else None

    def embed(self, images: torch.Tensor) -> torch.Tensor:
        """Vision: ``(B, 55, 111)`` -> ``(B, embed_dim)`` image embeddings."""
        return self.project(self.encoder(images))

    def forward(self, goal, joints, action, embedding=None, fields=None, index=None) -> tuple[torch.Tensor, torch.Tensor]:
        """Class logits ``(N, 3)`` (free, goal, collision) and predicted reward ``(N,)``."""
        x = (self.features(goal, joints, action, fields, index) - self.mean) / self.std
        return self.forward_features(x, embedding)

    def forward_features(self, x: torch.Tensor, embedding=None) -> tuple[torch.Tensor, torch.Tensor]:
        """Logits and reward from normalised features ``x`` ``(N, n_in)`` (see :meth:`features`)."""
        if self.use_encoder:
            x = torch.cat([x, embedding], dim=1)
        logits = self.classifier(x)
        probs = torch.softmax(logits, dim=1)
        trunc = x[:, self.trunc_column] * self.std[self.trunc_column] + self.mean[self.trunc_column]
        return logits, self.reward_head(probs, trunc)

    def p_free(self, goal, joints, action, embedding=None, fields=None, index=None) -> torch.Tensor:
        """``p~``: probability that the transition is free (the episode goes on)."""
        logits, _ = self.forward(goal, joints, action, embedding, fields, index)
        return torch.softmax(logits, dim=1)[:, FREE]


def image_fields(images: np.ndarray) -> torch.Tensor:
    """Signed distance fields ``(K, H, W)`` (m) of occupancy images ``(K, H, W)``."""
    return torch.as_tensor(np.stack([signed_distance_field(im) for im in images]))


__all__ = ["ImageEncoder", "RewardHead", "RewardModelConfig", "TransitionModel", "image_fields"]
