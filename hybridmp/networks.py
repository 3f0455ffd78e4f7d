"""The DDPG-MP networks and the policy checkpoint format.

- :func:`mlp`: fully connected ELU layers.
- :class:`ImageEncoder`: the paper's visual component (conv 32@8x8/4, conv 64@4x4/2, FC 512,
  FC 512, ReLU) for the 55x111 workspace image.
- :class:`Actor`: 4x200 ELU, tanh output normalised to a unit joint direction (the paper's actor).
- :class:`Critic`: 3x400 ELU over the observation, the action concatenated, 4x400 ELU, linear.
- :func:`save_policy` / :func:`load_policy`: a policy file that loads with
  ``torch.load(weights_only=True)`` (tensors and plain data only) and records the network
  settings, the MDP settings, the robot record (name, settings, URDF sha256) and how it was made.

Observations are ``[joints (dof), goal (task_dim)]`` rows (:func:`hybridmp.mdp.observation`),
or ``[joints, goal point, goal joints (dof)]`` with :attr:`NetworkConfig.goal_joints`,
normalised inside the networks by fixed offsets and scales (buffers, saved with the weights).
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from .errors import HybridMPError

POLICY_FORMAT = "hybridmp.policy/1"
"""Format tag of policy files written by :func:`save_policy`."""
WEIGHTS_DIR = Path(__file__).resolve().parent / "weights"
"""Where the shipped policies live (``policy_<name>.pt`` with a model card ``policy_<name>.md``)."""


class PolicyFileError(HybridMPError):
    """A policy file is missing, corrupt, of another format, or made for another robot."""


@dataclass(frozen=True)
class NetworkConfig:
    """Sizes of the actor and critic (the paper's by default)."""

    actor_hidden: tuple[int, ...] = (200, 200, 200, 200)
    """Actor hidden layers (ELU)."""
    critic_obs_hidden: tuple[int, ...] = (400, 400, 400)
    """Critic layers over the observation, before the action joins."""
    critic_hidden: tuple[int, ...] = (400, 400, 400, 400)
    """Critic layers after the action is concatenated."""
    image: bool = False
    """Feed the workspace image through :class:`ImageEncoder` (vision)."""
    image_shape: tuple[int, int] = (55, 111)
    """Rows and columns of the workspace image."""
    embed_dim: int = 512
    """Width of the image embedding (the encoder's last FC layer; ``view="encoder"`` only)."""
    view: str = "encoder"
    """What the networks read of the image: ``"encoder"`` (the paper's conv encoder, trained end
    to end), ``"sdf-grid"`` (:func:`hybridmp.image_features.sdf_grid_view`, a fixed vector of
    ``view_grid`` cells computed once per workspace; no learned encoder), ``"sdf-local"`` (the
    grid view plus the field's minimum over each moving link at the current joints,
    :mod:`hybridmp.arm_features`), ``"box-local"`` (the grid view plus each moving link's exact
    signed distance to the nearest obstacle box in the plane, :mod:`hybridmp.arm_boxes`: boxes
    only, at most ``local_boxes``) or ``"frozen-encoder"`` (the 512 features of an encoder
    pretrained once and frozen, :func:`frozen_encoder_view`)."""
    view_grid: tuple[int, int] = (11, 22)
    """Cells of the ``"sdf-grid"`` / ``"sdf-local"`` grid view (rows over z, columns over x)."""
    local_robot: str = ""
    """``"sdf-local"``, ``"box-local"``: the bundled robot whose links the local minima cover (its name)."""
    local_primitives: int = 0
    """``"sdf-local"``, ``"box-local"``: how many moving primitives (local minima) the networks read."""
    local_boxes: int = 0
    """``"box-local"``: obstacle slots of the embedding (the most boxes the policy sees)."""
    view_encoder_sha: str = ""
    """``"frozen-encoder"``: sha256 of the pretrained encoder's weights the views come from
    (:func:`frozen_encoder_view`; another encoder is refused)."""
    goal_joints: bool = False
    """Observations carry the goal's joints after its end-effector point:
    ``[joints, goal point, goal joints]`` (the authors' code; the paper's text: the point only)."""

    def __post_init__(self) -> None:
        if self.view not in VIEWS:
            raise PolicyFileError(f"unknown image view {self.view!r}; known: {', '.join(VIEWS)}")
        if self.image and self.view == "box-local" and self.local_boxes < 1:
            raise PolicyFileError(f"a box-local network needs local_boxes >= 1, got {self.local_boxes}")

    @property
    def grid_width(self) -> int:
        """Cells of the grid view."""
        return int(self.view_grid[0] * self.view_grid[1])

    @property
    def embedding_width(self) -> int:
        """Width of an embedding row, what :meth:`Actor.embed` returns per workspace (0 without
        an image); ``"sdf-local"``: the grid view, then the flattened ``image_shape`` field."""
        if not self.image:
            return 0
        if self.view in ("encoder", "frozen-encoder"):
            return self.embed_dim
        if self.view in LOCAL_VIEWS:
            return self.grid_width + int(np.prod(self.local_shape))
        return self.grid_width

    @property
    def local_shape(self) -> tuple[int, int]:
        """The shape of what follows the grid view in a local view's embedding: the field
        ``image_shape`` (``"sdf-local"``) or ``(local_boxes, SLOT)`` obstacle slots
        (``"box-local"``)."""
        if self.view == "box-local":
            from .arm_boxes import SLOT

            return (int(self.local_boxes), SLOT)
        return tuple(int(v) for v in self.image_shape)

    @property
    def feature_width(self) -> int:
        """Width of what the networks' first layer reads besides the observation."""
        if self.view in LOCAL_VIEWS and self.image:
            return self.grid_width + self.local_primitives
        return self.embedding_width

    def to_dict(self) -> dict[str, Any]:
        return {k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(self).items()}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> NetworkConfig:
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = set(d) - names
        if unknown:
            raise PolicyFileError(f"unknown network settings {sorted(unknown)}")
        return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in d.items()})


def mlp(sizes: list[int], *, out_activation: bool = False) -> nn.Sequential:
    """Linear layers ``sizes[0] -> ... -> sizes[-1]`` with ELU between them (and after the last
    one if ``out_activation``)."""
    layers: list[nn.Module] = []
    for i in range(len(sizes) - 1):
        layers.append(nn.Linear(sizes[i], sizes[i + 1]))
        if i < len(sizes) - 2 or out_activation:
            layers.append(nn.ELU())
    return nn.Sequential(*layers)


class ImageEncoder(nn.Module):
    """The paper's visual component: conv 32@8x8/4, conv 64@4x4/2, two FC 512, ReLU."""

    def __init__(self, shape: tuple[int, int] = (55, 111), out: int = 512) -> None:
        super().__init__()
        self.conv = nn.Sequential(nn.Conv2d(1, 32, 8, 4), nn.ReLU(), nn.Conv2d(32, 64, 4, 2), nn.ReLU(), nn.Flatten())
        with torch.no_grad():
            flat = self.conv(torch.zeros(1, 1, *shape)).shape[1]
        self.fc = nn.Sequential(nn.Linear(flat, 512), nn.ReLU(), nn.Linear(512, out), nn.ReLU())

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        """``(B, H, W)`` images -> ``(B, out)`` features."""
        return self.fc(self.conv(images[:, None]))


VIEWS = ("encoder", "sdf-grid", "sdf-local", "box-local", "frozen-encoder")
"""The image views a network can read (:attr:`NetworkConfig.view`)."""

LOCAL_VIEWS = ("sdf-local", "box-local")
"""Views with per-link minima at the current joints after the grid view."""


class FixedView(nn.Module):
    """A view computed outside the network (``"sdf-grid"``): :meth:`forward` passes the
    precomputed ``(B, E)`` views through, checking their width (see :func:`view_inputs`)."""

    def __init__(self, width: int) -> None:
        super().__init__()
        self.width = width

    def forward(self, views: torch.Tensor) -> torch.Tensor:
        if views.ndim != 2 or views.shape[1] != self.width:
            raise ValueError(f"a fixed-view network takes precomputed views (B, {self.width}) (view_inputs), got "
                             f"shape {tuple(views.shape)}")
        return views


FROZEN_ENCODER = WEIGHTS_DIR / "view_encoder.pt"
"""The shipped pretrained encoder of the ``"frozen-encoder"`` view (when it ships)."""


@lru_cache(maxsize=4)
def _frozen_encoder(path: str):
    import hashlib

    p = Path(path)
    if not p.is_file():
        raise PolicyFileError(f"no pretrained view encoder at {p} (python -m training.view_pretrain makes one)")
    blob = torch.load(p, map_location="cpu", weights_only=True)
    if not isinstance(blob, dict) or blob.get("format") != "hybridmp.view_encoder/1":
        raise PolicyFileError(f"{p} is not a hybridmp.view_encoder/1 file")
    enc = ImageEncoder(tuple(blob["shape"]), int(blob["width"]))
    enc.load_state_dict({k: v.float() for k, v in blob["state_dict"].items()})
    enc.eval().requires_grad_(False)
    h = hashlib.sha256()
    for k, v in sorted(blob["state_dict"].items()):
        h.update(k.encode())
        h.update(v.detach().cpu().contiguous().numpy().tobytes())
    return enc, h.hexdigest()


def frozen_encoder_view(images: np.ndarray, path=None) -> tuple[np.ndarray, str]:
    """The frozen pretrained encoder's features ``(B, 512)`` (float32) of occupancy images
    ``(B, H, W)``, and the sha256 of its weights; ``path`` default :data:`FROZEN_ENCODER`."""
    enc, sha = _frozen_encoder(str(path or FROZEN_ENCODER))
    x = torch.as_tensor(np.asarray(images, np.float32))
    with torch.no_grad():
        out = torch.cat([enc(x[i:i + 256]) for i in range(0, len(x), 256)]) if len(x) else \
            torch.zeros(0, enc.fc[-2].out_features)
    return out.numpy(), sha


def frozen_encoder_sha(path=None) -> str:
    """The sha256 of the frozen pretrained encoder's weights at ``path`` (default
    :data:`FROZEN_ENCODER`): what a ``"frozen-encoder"`` network records."""
    return _frozen_encoder(str(path or FROZEN_ENCODER))[1]


def view_inputs(config: NetworkConfig, images: np.ndarray, *, encoder: str | os.PathLike | None = None,
                obstacles: Sequence[Sequence] | None = None) -> np.ndarray:
    """What :meth:`Actor.embed` takes for the workspaces of ``images`` ``(B, H, W)``: the images
    themselves (``view="encoder"``), or their precomputed views ``(B, E)`` (``"sdf-grid"``;
    ``"sdf-local"``: the grid view, then the flattened signed distance field, from which the
    networks read the arm's local minima at each row's joints; ``"box-local"``: the grid view,
    then the obstacle slots of each workspace's boxes ``obstacles`` (``B`` lists of
    :class:`hybridmp.geometry.Box`, required; :func:`hybridmp.arm_boxes.obstacle_rows`);
    ``"frozen-encoder"``: the frozen pretrained encoder's features, from ``encoder``, default
    the shipped one)."""
    images = np.asarray(images, np.float32)
    if config.view == "box-local":
        if obstacles is None:
            raise ValueError("the box-local view needs each workspace's boxes (obstacles=)")
        obstacles = list(obstacles)
        if len(obstacles) != len(images):
            raise ValueError(f"{len(images)} images but {len(obstacles)} obstacle lists")
    if config.view == "encoder":
        return images
    if config.view == "frozen-encoder":
        views, sha = frozen_encoder_view(images, encoder)
        if config.view_encoder_sha and sha != config.view_encoder_sha:
            raise PolicyFileError(f"the frozen-encoder network was trained on encoder {config.view_encoder_sha[:12]}, "
                                  f"but {encoder or 'the shipped encoder'} is {sha[:12]}")
        return views
    if images.ndim != 3 or tuple(images.shape[1:]) != tuple(config.image_shape):
        raise ValueError(f"expected occupancy images (B, {config.image_shape[0]}, {config.image_shape[1]}), got "
                         f"shape {images.shape}")
    from .image_features import sdf_grid_view, signed_distance_field

    def row(k: int, img: np.ndarray) -> np.ndarray:
        sdf = signed_distance_field(img)  # once: the grid view pools it, "sdf-local" appends it
        grid = sdf_grid_view(img, grid=tuple(config.view_grid), sdf=sdf)
        if config.view == "sdf-local":
            return np.concatenate([grid, sdf.ravel()]).astype(np.float32)
        if config.view == "box-local":
            from .arm_boxes import obstacle_rows

            return np.concatenate([grid, obstacle_rows(obstacles[k], config.local_boxes)]).astype(np.float32)
        return grid

    return np.stack([row(k, img) for k, img in enumerate(images)]) if len(images) else \
        np.zeros((0, config.embedding_width), np.float32)


class _Normalised(nn.Module):
    """Holds the observation offset and scale (buffers) and, for vision, an image encoder."""

    def __init__(self, obs_offset: np.ndarray, obs_scale: np.ndarray, config: NetworkConfig, dof: int,
                 robot=None) -> None:
        super().__init__()
        self.register_buffer("obs_offset", torch.as_tensor(np.asarray(obs_offset, np.float32)))
        self.register_buffer("obs_scale", torch.as_tensor(np.asarray(obs_scale, np.float32)))
        self.obs_dim = len(obs_offset)
        self.config = config
        if not config.image:
            self.encoder = None
        elif config.view == "encoder":
            self.encoder = ImageEncoder(config.image_shape, config.embed_dim)
        else:
            self.encoder = FixedView(config.embedding_width)
        self.dof = dof
        self.local = None
        if config.image and config.view in LOCAL_VIEWS:
            from .robot import resolve_robot

            if robot is None:
                if not config.local_robot:
                    raise PolicyFileError(f"a {config.view} network needs its robot (NetworkConfig.local_robot)")
                robot = resolve_robot(config.local_robot)
            if config.view == "box-local":
                from .arm_boxes import ArmBoxMinima

                self.local = ArmBoxMinima(robot)
            else:
                from .arm_features import ArmFieldMinima

                self.local = ArmFieldMinima(robot)
            if self.local.n_primitives != config.local_primitives:
                raise PolicyFileError(f"the {config.view} network reads {config.local_primitives} link minima, but "
                                      f"robot {robot.name!r} has {self.local.n_primitives} moving primitives")

    def embed(self, images: torch.Tensor) -> torch.Tensor:
        """Vision: ``(B, H, W)`` images (``view="encoder"``) or precomputed views ``(B, E)``
        (``"sdf-grid"``; see :func:`view_inputs`) -> ``(B, embedding_width)`` embeddings."""
        if self.encoder is None:
            raise ValueError("this network takes no image")
        return self.encoder(images)

    def _input(self, obs: torch.Tensor, embedding: torch.Tensor | None) -> torch.Tensor:
        x = (obs - self.obs_offset) / self.obs_scale
        if self.encoder is not None:
            if embedding is None:
                raise ValueError("an image network needs the workspace embedding (see embed())")
            if self.local is not None:
                g = self.config.grid_width
                if embedding.ndim != 2 or embedding.shape[1] != self.config.embedding_width:
                    raise ValueError(f"a {self.config.view} network takes embeddings (B, "
                                     f"{self.config.embedding_width}), got shape {tuple(embedding.shape)}")
                minima = self.local(obs[:, : self.dof], embedding, shape=self.config.local_shape,
                                    column=g).to(x.dtype)
                embedding = torch.cat([embedding[:, :g], minima], dim=-1)
            x = torch.cat([x, embedding], dim=-1)
        return x

    @property
    def input_dim(self) -> int:
        return self.obs_dim + self.config.feature_width


class Actor(_Normalised):
    """``pi(s)``: observation ``(N, obs_dim)`` (+ embedding) -> unit joint direction ``(N, dof)``.

    4x200 ELU, tanh, then normalised to unit L2 norm. :meth:`forward` also returns the tanh
    pre-activation (the paper regularises it with L2 1.0)."""

    def __init__(self, obs_offset: np.ndarray, obs_scale: np.ndarray, dof: int,
                 config: NetworkConfig | None = None, *, robot=None) -> None:
        config = config or NetworkConfig()
        super().__init__(obs_offset, obs_scale, config, dof, robot)
        self.body = mlp([self.input_dim, *config.actor_hidden, dof])

    def forward(self, obs: torch.Tensor, embedding: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """Unit directions ``(N, dof)`` and the pre-activations ``(N, dof)``."""
        pre = self.body(self._input(obs, embedding))
        out = torch.tanh(pre)
        return out / torch.linalg.vector_norm(out, dim=-1, keepdim=True).clamp_min(1e-6), pre


class Critic(_Normalised):
    """``Q(s, a)``: 3x400 ELU over the observation, the action concatenated, 4x400 ELU, linear."""

    def __init__(self, obs_offset: np.ndarray, obs_scale: np.ndarray, dof: int,
                 config: NetworkConfig | None = None, *, robot=None) -> None:
        config = config or NetworkConfig()
        super().__init__(obs_offset, obs_scale, config, dof, robot)
        self.obs_body = mlp([self.input_dim, *config.critic_obs_hidden], out_activation=True)
        self.head = mlp([config.critic_obs_hidden[-1] + dof, *config.critic_hidden, 1])

    def forward(self, obs: torch.Tensor, action: torch.Tensor, embedding: torch.Tensor | None = None) -> torch.Tensor:
        """Q-values ``(N,)`` of unit actions ``(N, dof)`` in observations ``(N, obs_dim)``."""
        h = self.obs_body(self._input(obs, embedding))
        return self.head(torch.cat([h, action], dim=-1))[:, 0]


def observation_scaling(robot, *, goal_joints: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Fixed offset and scale ``(dof + task_dim [+ dof],)`` of observation rows for ``robot``:
    joints (and goal joints) mapped to [-1, 1] by their limits, goal points by the mean and
    spread of the end-effector point over 4,096 fixed-seed random configurations."""
    lower, upper = np.asarray(robot.lower, float), np.asarray(robot.upper, float)
    q = robot.random_configurations(4096, np.random.default_rng(0))
    ee = robot.task_position(q)
    j_off, j_scale = (lower + upper) / 2, np.maximum((upper - lower) / 2, 1e-6)
    offset = np.concatenate([j_off, ee.mean(0)] + ([j_off] if goal_joints else []))
    scale = np.concatenate([j_scale, np.maximum(ee.std(0), 1e-6)] + ([j_scale] if goal_joints else []))
    return offset.astype(np.float32), scale.astype(np.float32)


# ----------------------------------------------------------------------------- policy files
@dataclass
class PolicyFile:
    """A loaded policy: the actor and what the file records about it."""

    actor: Actor
    """The actor network (eval mode, on the CPU)."""
    network: NetworkConfig
    """Its sizes."""
    mdp: dict[str, Any]
    """The MDP settings it was trained with (:class:`hybridmp.mdp.MDPConfig` fields)."""
    robot: dict[str, Any]
    """The robot record: name, URDF sha256, active/fixed joints, end effector, task axes."""
    scenario: str
    """The scenario it was trained on (``simple``, ``hard``, ``vision`` or another name)."""
    workspace: list[dict[str, Any]] | None
    """For fixed-workspace policies, the obstacles it was trained with (box records), else None."""
    info: dict[str, Any] = field(default_factory=dict)
    """How it was made and how well it does (command, seed, episodes, success, ...)."""
    path: Path | None = None
    """Where it was loaded from."""


def save_atomically(obj: Any, path: str | os.PathLike) -> Path:
    """``torch.save(obj)`` to ``path`` through a temporary file beside it, then renamed: a reader
    never sees a half-written file, and a crash leaves the previous file whole."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    torch.save(obj, tmp)
    os.replace(tmp, path)
    return path


def save_policy(path: str | os.PathLike, actor: Actor, *, mdp: dict[str, Any], robot: dict[str, Any],
                scenario: str, workspace: list[dict[str, Any]] | None = None,
                info: dict[str, Any] | None = None) -> Path:
    """Write a policy file (temporary file, then renamed). Every value but the weights must be
    plain data (str, int, float, bool, None, lists, dicts) so the file loads with
    ``weights_only=True``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    blob = {
        "format": POLICY_FORMAT,
        "network": actor.config.to_dict(),
        "dof": int(actor.dof),
        "obs_dim": int(actor.obs_dim),
        "state_dict": {k: v.detach().cpu().clone() for k, v in actor.state_dict().items()},
        "mdp": dict(mdp),
        "robot": dict(robot),
        "scenario": str(scenario),
        "workspace": workspace,
        "info": dict(info or {}),
    }
    return save_atomically(blob, path)


def shipped_policies() -> list[str]:
    """Names of the policies shipped in the package (``policy_<name>.pt``)."""
    return sorted(p.stem[len("policy_"):] for p in WEIGHTS_DIR.glob("policy_*.pt"))


def shipped_policy_path(name: str) -> Path:
    """Path of the shipped policy ``name`` (e.g. ``"hard"``); :class:`PolicyFileError` if none."""
    path = WEIGHTS_DIR / f"policy_{name}.pt"
    if not path.is_file():
        raise PolicyFileError(f"no shipped policy {name!r}; shipped: {shipped_policies() or 'none'}")
    return path


def check_robot_record(trained: dict[str, Any], robot: dict[str, Any], what: str) -> None:
    """Raise :class:`PolicyFileError` naming both sides unless the policy's robot record
    ``trained`` matches the robot's (name, URDF hash, joints, end effector, task axes)."""
    mismatch = [f"{k}: policy {trained.get(k)!r} vs robot {v!r}" for k, v in robot.items() if trained.get(k) != v]
    if mismatch:
        raise PolicyFileError(f"{what} was trained for robot {trained.get('name')!r}, not this "
                              f"robot {robot.get('name')!r}: " + "; ".join(mismatch))


def load_policy(path: str | os.PathLike, *, robot_record: dict[str, Any] | None = None, robot=None) -> PolicyFile:
    """Load a policy file written by :func:`save_policy`.

    With ``robot_record`` (see :func:`hybridmp.robot.robot_record`), the file's robot must match
    it (name, URDF hash, joints, end effector). ``robot``: the :class:`hybridmp.robot.RobotModel`
    an ``"sdf-local"`` network reads its links from (default: the bundled robot it names). Raises :class:`PolicyFileError` naming what is
    wrong: a missing or corrupt file, another format, or another robot.
    """
    path = Path(path)
    if not path.is_file():
        raise PolicyFileError(f"policy file {path} does not exist")
    try:
        blob = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch's own text advises unsafe loading: say what is wrong instead
        import pickle

        if isinstance(exc, pickle.UnpicklingError) and "weights only" in str(exc).lower():
            why = ("it holds Python objects that a policy file never contains (it was not written by "
                   "hybridmp.networks.save_policy); policy files are read as plain tensors and never run code")
        elif isinstance(exc, (pickle.UnpicklingError, EOFError, RuntimeError, OSError, ValueError)):
            why = "it is not a torch file, or a truncated or corrupt one"
        else:
            why = f"reading it failed ({type(exc).__name__})"
        raise PolicyFileError(f"{path} is not a readable policy file: {why}") from None
    if not isinstance(blob, dict) or blob.get("format") != POLICY_FORMAT:
        got = blob.get("format") if isinstance(blob, dict) else type(blob).__name__
        raise PolicyFileError(f"{path} is not a {POLICY_FORMAT} policy file (format: {got!r})")
    if robot_record is not None:
        check_robot_record(blob["robot"], robot_record, str(path))
    network = NetworkConfig.from_dict(blob["network"])
    sd = blob["state_dict"]
    actor = Actor(np.zeros(blob["obs_dim"], np.float32), np.ones(blob["obs_dim"], np.float32), blob["dof"], network,
                  robot=robot)
    try:
        actor.load_state_dict(sd)
    except RuntimeError as exc:
        raise PolicyFileError(f"{path}: weights do not fit the recorded network: {exc}") from exc
    actor.eval()
    return PolicyFile(actor, network, blob["mdp"], blob["robot"], blob["scenario"], blob["workspace"],
                      blob["info"], path)


__all__ = [
    "POLICY_FORMAT",
    "VIEWS",
    "FROZEN_ENCODER",
    "FixedView",
    "frozen_encoder_sha",
    "frozen_encoder_view",
    "view_inputs",
    "Actor",
    "Critic",
    "ImageEncoder",
    "NetworkConfig",
    "PolicyFile",
    "PolicyFileError",
    "check_robot_record",
    "load_policy",
    "mlp",
    "observation_scaling",
    "save_policy",
]
