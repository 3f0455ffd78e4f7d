"""Reward and transition models of DDPG-MP (paper appendix "Reward Models"), pretrained once.

``p~`` classifies a transition ``(w, c_t, a_t)`` as free / goal / collision (3-way softmax over a
4x100 ELU network, trained with cross-entropy on batches over-sampled to equal class shares);
``r~`` is linear over the network's inputs and the class probabilities, trained with MSE.
Both are smooth in the action, so the DDPG-MP actor update can differentiate through them.

Inputs. The network sees the goal ``g``, the joints ``c_t``, the scaled action ``a_t`` (the
0.025-rad step), the truncated next joints ``c_{t+1} = clip(c_t + a_t)``, the truncated length
(the limit penalty's argument) and — with ``fk_features`` (default) — forward-kinematics
features computed differentiably in torch: the XZ origins of every link at ``c_{t+1}``, the
end-effector offset ``FK(c_{t+1}) - g`` and its norm. The goal class is a sharp threshold on
that norm, which a 4x100 MLP struggles to learn from raw joints. For vision the context adds an
embedding of the occupancy image from the paper's conv encoder, trained jointly here and then
frozen (its per-workspace embeddings can be cached).

Data: random single-step transitions from random valid configurations with random directions
(the authors used 1M); goals are random valid end-effector points, and a share
(``near_goal_fraction``) is drawn close to the arm's next end-effector point so the goal class
is not vanishingly rare. Labels come from the environment's true step (certified motion check).

    python -m training.reward_model --scenario {simple,hard,vision} [--transitions 1000000]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import nn

from hybridmp.collision import CollisionWorld
from hybridmp.robot import RobotModel
from hybridmp.scenarios import fixed_workspace, vision_split, vision_workspaces

from .env import CLASS_NAMES, COLLISION, FREE, GOAL, EnvConfig, step_transitions

log = logging.getLogger("training.reward_model")

SCENARIOS = ("simple", "hard", "vision")
WEIGHTS_DIR = Path(__file__).resolve().parent / "weights"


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
    """Share of start configurations drawn close to contact (the world's cheap clearance lower
    bound below ``near_contact``), where collisions happen; the rest are uniform."""
    near_contact: float = 0.03
    """Clearance (m) that counts as close to contact."""
    hidden: int = 100
    """Width of the classifier's hidden layers."""
    layers: int = 4
    """Number of hidden layers."""
    fk_features: bool = True
    """Add differentiable forward-kinematics features to the inputs."""
    embed_dim: int = 64
    """Vision only: width of the image embedding fed to the classifier (projected from the
    encoder's 512)."""
    lr: float = 1e-3
    """Adam learning rate."""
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
    """Seed of every generator used."""
    log_every: int = 500
    """Progress lines every this many updates."""

    def __post_init__(self) -> None:
        if self.scenario not in SCENARIOS:
            raise ValueError(f"unknown scenario {self.scenario!r}; choose from {SCENARIOS}")

    @property
    def effective_batch(self) -> int:
        return self.batch_size or (2000 if self.scenario == "vision" else 10_000)


# ---------------------------------------------------------------------------- data
def _world_list(robot: RobotModel, scenario: str, seed: int) -> tuple[list[CollisionWorld], np.ndarray | None, int]:
    """Worlds, vision images (or None) and the number of training workspaces."""
    base = CollisionWorld(robot)
    if scenario == "vision":
        ws = vision_workspaces(robot=robot, seed=seed)
        train, _ = vision_split(ws)
        images = np.stack([w.image() for w in ws]).astype(np.float32)
        return [base.with_obstacles(w.obstacles) for w in ws], images, len(train)
    return [base.with_obstacles(fixed_workspace(scenario).obstacles)], None, 1


def collect_transitions(
    worlds: list[CollisionWorld],
    workspace_ids: np.ndarray,
    n: int,
    rng: np.random.Generator,
    *,
    env: EnvConfig,
    near_goal_fraction: float,
    near_goal_radius: float,
    near_contact_fraction: float = 0.0,
    near_contact: float = 0.03,
) -> dict[str, np.ndarray]:
    """``n`` random single-step transitions spread evenly over ``workspace_ids``.

    Returns arrays ``joints (n, dof)``, ``actions (n, dof)`` (scaled 0.025 steps), ``goals
    (n, task_dim)``, ``classes (n,)``, ``rewards (n,)``, ``workspace (n,)``.
    """
    robot = worlds[0].robot
    per = np.full(len(workspace_ids), n // len(workspace_ids))
    per[: n - per.sum()] += 1
    out: dict[str, list] = {k: [] for k in ("joints", "actions", "goals", "classes", "rewards", "workspace")}
    chunks = []
    for w, k in zip(workspace_ids, per):  # at most 20k transitions per call bounds the memory
        while k > 0:
            chunks.append((w, min(k, 20_000)))
            k -= 20_000
    for w, k in chunks:
        if k == 0:
            continue
        world = worlds[w]
        starts = _valid_samples(world, 2 * k, rng)
        q, goal_q = starts[:k], starts[k:]
        n_near = int(round(near_contact_fraction * k))
        if n_near:
            q[:n_near] = _near_contact_samples(world, n_near, rng, near_contact)
        d = rng.normal(size=q.shape)
        a = env.step_size * d / np.linalg.norm(d, axis=1, keepdims=True)
        goals = robot.task_position(goal_q)
        near = rng.random(k) < near_goal_fraction
        if near.any():
            nxt = robot.task_position(np.clip(q[near] + a[near], robot.lower, robot.upper))
            ang = rng.uniform(0, 2 * np.pi, near.sum())
            rad = near_goal_radius * np.sqrt(rng.random(near.sum()))
            goals[near] = nxt + rad[:, None] * np.stack([np.cos(ang), np.sin(ang)], axis=1)[:, : robot.task_dim]
        _, cls, rew, _ = step_transitions(world, q, a, goals, env, normalize=False)
        for key, val in (("joints", q), ("actions", a), ("goals", goals), ("classes", cls), ("rewards", rew),
                         ("workspace", np.full(k, w))):
            out[key].append(val)
    return {k: np.concatenate(v) for k, v in out.items()}


def _near_contact_samples(world: CollisionWorld, n: int, rng: np.random.Generator, near: float) -> np.ndarray:
    """Valid configurations whose cheap clearance lower bound is below ``near`` (m)."""
    got: list[np.ndarray] = []
    count = 0
    for _ in range(10_000):
        q = _valid_samples(world, min(4 * (n - count) + 16, 20_000), rng)
        q = q[world.clearance_lower_bound_batch(q) < near]
        got.append(q)
        count += len(q)
        if count >= n:
            return np.concatenate(got)[:n]
    raise RuntimeError("could not find configurations close to contact")


def _valid_samples(world: CollisionWorld, n: int, rng: np.random.Generator) -> np.ndarray:
    robot = world.robot
    got: list[np.ndarray] = []
    count = 0
    for _ in range(100_000):
        q = robot.random_configurations(min(max(2 * (n - count), 64), 20_000), rng)
        q = q[world.is_valid_batch(q)]
        got.append(q)
        count += len(q)
        if count >= n:
            return np.concatenate(got)[:n]
    raise RuntimeError("workspace has almost no valid configurations")


# ---------------------------------------------------------------------------- model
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


def _primitive_points(robot: RobotModel) -> tuple[np.ndarray, np.ndarray]:
    """Link index and link-frame position of three points per moving collision primitive: its
    centre and the two ends of its longest axis (features that expose the arm's shape)."""
    world = CollisionWorld(robot)
    moving = {robot.link_names[i] for i in range(len(robot.link_names)) if robot.link_ancestor_joints(i)}
    links, pts = [], []
    for g in world.primitive_geometry():
        if g["link"] not in moving:
            continue
        if g["kind"] == "box":
            axis = int(np.argmax(g["size"]))
            half = 0.5 * g["size"][axis]
        elif g["kind"] == "cylinder":
            axis, half = 2, 0.5 * g["length"]
        else:
            axis, half = 2, 0.0
        e = g["R"][:, axis] * half
        li = robot.link_index(g["link"])
        for p in (g["t"], g["t"] + e, g["t"] - e):
            links.append(li)
            pts.append(p)
    return np.array(links, int), np.array(pts, float)


class TransitionModel(nn.Module):
    """``p~`` (class logits) and ``r~`` (reward) of a transition ``(goal, c_t, a_t[, image])``."""

    def __init__(self, robot: RobotModel, config: RewardModelConfig) -> None:
        super().__init__()
        self.robot = robot
        self.fk_features = config.fk_features
        self.vision = config.scenario == "vision"
        dof, k = robot.dof, robot.task_dim
        n_in = k + 3 * dof + 1
        self._points = _primitive_points(robot) if config.fk_features else None
        if self.fk_features:
            n_in += k * len(robot.link_names) + k * len(self._points[0]) + k + 1
        self.register_buffer("lower", torch.tensor(robot.lower, dtype=torch.float32))
        self.register_buffer("upper", torch.tensor(robot.upper, dtype=torch.float32))
        self.register_buffer("mean", torch.zeros(n_in))
        self.register_buffer("std", torch.ones(n_in))
        self.n_in = n_in
        if self.vision:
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
        self.reward_head = nn.Linear(n_net + 3, 1)

    def features(self, goal: torch.Tensor, joints: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """Raw (unnormalised) input features ``(N, n_in)``; differentiable in ``action``."""
        raw = joints + action
        nxt = torch.maximum(torch.minimum(raw, self.upper), self.lower)
        trunc = torch.linalg.vector_norm(raw - nxt + 1e-12, dim=1, keepdim=True)
        parts = [goal, joints, action, nxt, trunc]
        if self.fk_features:
            axes = list(self.robot.task_axes)
            R, t = self.robot.link_frames_torch(nxt.double())
            links, local = self._points
            pts = t[:, links] + torch.einsum("nkij,kj->nki", R[:, links], torch.as_tensor(local, dtype=R.dtype))
            ee = self.robot.task_position_torch(nxt.double()).float()
            off = ee - goal
            parts += [t[:, :, axes].float().flatten(1), pts[:, :, axes].float().flatten(1), off,
                      torch.linalg.vector_norm(off + 1e-12, dim=1, keepdim=True)]
        return torch.cat(parts, dim=1)

    def embed(self, images: torch.Tensor) -> torch.Tensor:
        """Vision: ``(B, 55, 111)`` -> ``(B, embed_dim)`` image embeddings."""
        return self.project(self.encoder(images))

    def forward(self, goal, joints, action, embedding=None) -> tuple[torch.Tensor, torch.Tensor]:
        """Class logits ``(N, 3)`` (free, goal, collision) and predicted reward ``(N,)``."""
        return self.forward_features((self.features(goal, joints, action) - self.mean) / self.std, embedding)

    def forward_features(self, x: torch.Tensor, embedding=None) -> tuple[torch.Tensor, torch.Tensor]:
        """Logits and reward from normalised features ``x`` ``(N, n_in)`` (see :meth:`features`)."""
        if self.vision:
            x = torch.cat([x, embedding], dim=1)
        logits = self.classifier(x)
        probs = torch.softmax(logits, dim=1)
        reward = self.reward_head(torch.cat([x, probs], dim=1))[:, 0]
        return logits, reward

    def p_free(self, goal, joints, action, embedding=None) -> torch.Tensor:
        """``p~``: probability that the transition is free (the episode goes on)."""
        logits, _ = self.forward(goal, joints, action, embedding)
        return torch.softmax(logits, dim=1)[:, FREE]


# ---------------------------------------------------------------------------- training
def _tensors(data: dict[str, np.ndarray]) -> dict[str, torch.Tensor]:
    return {k: torch.as_tensor(v, dtype=torch.long if k in ("classes", "workspace") else torch.float32)
            for k, v in data.items()}


def _balanced_batch(by_class: list[np.ndarray], size: int, rng: np.random.Generator) -> np.ndarray:
    per = size // len(by_class)
    return np.concatenate([c[rng.integers(len(c), size=per)] for c in by_class if len(c)])


def _vision_batch(data, by_class_ws, size, k_ws, train_ws, rng, balanced: bool):
    """Indices for a batch drawn from ``k_ws`` random training workspaces."""
    chosen = rng.choice(train_ws, size=min(k_ws, len(train_ws)), replace=False)
    per_ws = max(size // len(chosen), 3)
    idx = []
    for w in chosen:
        classes = by_class_ws[w]
        if balanced:
            present = [c for c in classes if len(c)]
            per = max(per_ws // len(present), 1)
            idx += [c[rng.integers(len(c), size=per)] for c in present]
        else:
            allw = np.concatenate(classes)
            idx.append(allw[rng.integers(len(allw), size=per_ws)])
    return np.concatenate(idx)


def _forward_batch(model, X, T, idx, images_t):
    emb = None
    if model.vision:
        ws = T["workspace"][idx]
        uniq, inv = torch.unique(ws, return_inverse=True)
        emb = model.embed(images_t[uniq])[inv]
    return model.forward_features(X[idx], emb)


def _normalised_features(model: "TransitionModel", T: dict, chunk: int = 50_000) -> torch.Tensor:
    with torch.no_grad():
        parts = [model.features(T["goals"][i:i + chunk], T["joints"][i:i + chunk], T["actions"][i:i + chunk])
                 for i in range(0, len(T["classes"]), chunk)]
        return (torch.cat(parts) - model.mean) / model.std


def evaluate(model: TransitionModel, data: dict[str, np.ndarray], images: np.ndarray | None = None,
             *, chunk: int = 20000) -> dict:
    """Per-class precision/recall, accuracy and reward MSE on ``data`` (natural class mix)."""
    model.eval()
    T = _tensors(data)
    images_t = torch.as_tensor(images) if images is not None else None
    preds, rewards = [], []
    with torch.no_grad():
        X = _normalised_features(model, T)
        emb_all = None
        if model.vision:
            emb_all = torch.cat([model.embed(images_t[i: i + 256]) for i in range(0, len(images_t), 256)])
        for i in range(0, len(T["classes"]), chunk):
            sl = slice(i, i + chunk)
            emb = emb_all[T["workspace"][sl]] if model.vision else None
            logits, rew = model.forward_features(X[sl], emb)
            preds.append(logits.argmax(1))
            rewards.append(rew)
    pred = torch.cat(preds).numpy()
    rew = torch.cat(rewards).numpy()
    true = data["classes"]
    out: dict = {"n": int(len(true)), "accuracy": float((pred == true).mean()),
                 "reward_mse": float(np.mean((rew - data["rewards"]) ** 2))}
    confusion = np.zeros((3, 3), int)
    np.add.at(confusion, (true, pred), 1)
    out["confusion"] = confusion.tolist()
    for c, name in enumerate(CLASS_NAMES):
        tp = confusion[c, c]
        out[f"{name}_count"] = int(confusion[c].sum())
        out[f"{name}_recall"] = float(tp / max(confusion[c].sum(), 1))
        out[f"{name}_precision"] = float(tp / max(confusion[:, c].sum(), 1))
    model.train()
    return out


def train(config: RewardModelConfig, *, out_dir: Path | None = None) -> tuple[TransitionModel, dict]:
    """Collect data, train ``p~`` then ``r~``, evaluate on held-out data, save weights + metrics."""
    t0 = time.perf_counter()
    rng = np.random.default_rng(config.seed)
    robot = RobotModel.from_name(config.robot)
    env = EnvConfig()
    worlds, images, n_train_ws = _world_list(robot, config.scenario, config.seed)
    train_ws = np.arange(n_train_ws)
    log.info("collecting %d training transitions (%s, %d workspaces)", config.transitions, config.scenario,
             n_train_ws)
    kw = dict(env=env, near_goal_fraction=config.near_goal_fraction, near_goal_radius=config.near_goal_radius,
              near_contact_fraction=config.near_contact_fraction, near_contact=config.near_contact)
    data = collect_transitions(worlds, train_ws, config.transitions, rng, **kw)
    holdout = {"train_workspaces": collect_transitions(worlds, train_ws, config.holdout // (2 if images is not None else 1),
                                                       rng, **kw)}
    if images is not None:
        holdout["unseen_workspaces"] = collect_transitions(worlds, np.arange(n_train_ws, len(worlds)),
                                                           config.holdout // 2, rng, **kw)
    counts = np.bincount(data["classes"], minlength=3)
    log.info("collected in %.0f s; class counts free/goal/collision = %s", time.perf_counter() - t0, counts.tolist())

    with torch.random.fork_rng():  # seeded initialisation without touching the global generator
        torch.manual_seed(config.seed)
        model = TransitionModel(robot, config)
    T = _tensors(data)
    with torch.no_grad():
        f = torch.cat([model.features(T["goals"][i:i + 50_000], T["joints"][i:i + 50_000],
                                      T["actions"][i:i + 50_000]) for i in range(0, len(T["classes"]), 50_000)])
        model.mean.copy_(f.mean(0))
        model.std.copy_(f.std(0).clamp_min(1e-6))
        X = (f - model.mean) / model.std
        del f
    images_t = torch.as_tensor(images) if images is not None else None
    by_class = [np.flatnonzero(data["classes"] == c) for c in (FREE, GOAL, COLLISION)]
    by_class_ws = None
    if model.vision:
        by_class_ws = {w: [np.flatnonzero((data["workspace"] == w) & (data["classes"] == c)) for c in range(3)]
                       for w in train_ws}

    def batch(balanced: bool) -> np.ndarray:
        if model.vision:
            return _vision_batch(data, by_class_ws, config.effective_batch, config.workspaces_per_batch, train_ws,
                                 rng, balanced)
        if balanced:
            return _balanced_batch(by_class, config.effective_batch, rng)
        return rng.integers(len(data["classes"]), size=config.effective_batch)

    cls_params = [p for n, p in model.named_parameters() if not n.startswith("reward_head")]
    opt = torch.optim.Adam(cls_params, lr=config.lr, weight_decay=config.weight_decay)
    ce = nn.CrossEntropyLoss()
    history = []
    for step in range(1, config.steps + 1):
        idx = batch(True)
        logits, _ = _forward_batch(model, X, T, idx, images_t)
        loss = ce(logits, T["classes"][idx])
        opt.zero_grad()
        loss.backward()
        nn.utils.clip_grad_norm_(cls_params, config.grad_clip)
        opt.step()
        if step % config.log_every == 0 or step == config.steps:
            acc = (logits.argmax(1) == T["classes"][idx]).float().mean().item()
            history.append({"step": step, "losses/classifier": loss.item(), "charts/balanced_accuracy": acc})
            log.info("classifier step %d/%d  loss %.4f  balanced acc %.4f  (%.0f s)", step, config.steps,
                     loss.item(), acc, time.perf_counter() - t0)
    for p in cls_params:
        p.requires_grad_(False)
    opt_r = torch.optim.Adam(model.reward_head.parameters(), lr=config.lr, weight_decay=config.weight_decay)
    for step in range(1, config.reward_steps + 1):
        idx = batch(True)
        _, rew = _forward_batch(model, X, T, idx, images_t)
        loss = ((rew - T["rewards"][idx]) ** 2).mean()
        opt_r.zero_grad()
        loss.backward()
        nn.utils.clip_grad_norm_(model.reward_head.parameters(), config.grad_clip)
        opt_r.step()
        if step % config.log_every == 0 or step == config.reward_steps:
            history.append({"step": config.steps + step, "losses/reward_mse": loss.item()})
            log.info("reward step %d/%d  mse %.5f", step, config.reward_steps, loss.item())
    for p in cls_params:
        p.requires_grad_(True)
    metrics = {name: evaluate(model, d, images) for name, d in holdout.items()}
    metrics["train_class_counts"] = counts.tolist()
    metrics["seconds"] = time.perf_counter() - t0
    for name, m in metrics.items():
        if isinstance(m, dict):
            log.info("eval/%s: recall free %.4f goal %.4f collision %.4f | precision free %.4f goal %.4f "
                     "collision %.4f | reward mse %.5f", name, m["free_recall"], m["goal_recall"],
                     m["collision_recall"], m["free_precision"], m["goal_precision"], m["collision_precision"],
                     m["reward_mse"])
    if out_dir is not None:
        save(model, config, metrics, history, out_dir)
    return model, metrics


def save(model: TransitionModel, config: RewardModelConfig, metrics: dict, history: list, out_dir: Path) -> Path:
    """Write ``reward_<scenario>.pt`` (weights + config + metrics) and a JSON metrics file."""
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / f"reward_{config.scenario}.pt"
    tmp = path.with_suffix(".pt.tmp")
    torch.save({"state_dict": model.state_dict(), "config": dataclasses.asdict(config), "metrics": metrics,
                "robot_urdf": model.robot.urdf_path.name}, tmp)
    tmp.replace(path)
    (out_dir / f"reward_{config.scenario}.json").write_text(
        json.dumps({"config": dataclasses.asdict(config), "metrics": metrics, "history": history}, indent=1))
    log.info("saved %s", path)
    return path


def load(path: str | Path) -> TransitionModel:
    """Load a model saved by :func:`save` (raises ValueError on a file of another kind)."""
    blob = torch.load(path, map_location="cpu", weights_only=False)
    if not isinstance(blob, dict) or "state_dict" not in blob or "config" not in blob:
        raise ValueError(f"{path} is not a hybridmp reward-model file")
    config = RewardModelConfig(**blob["config"])
    model = TransitionModel(RobotModel.from_name(config.robot), config)
    model.load_state_dict(blob["state_dict"])
    model.eval()
    return model


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description="Pretrain the DDPG-MP reward/transition model.")
    ap.add_argument("--scenario", choices=SCENARIOS, default="hard")
    ap.add_argument("--transitions", type=int, default=RewardModelConfig.transitions)
    ap.add_argument("--holdout", type=int, default=RewardModelConfig.holdout)
    ap.add_argument("--steps", type=int, default=RewardModelConfig.steps)
    ap.add_argument("--reward-steps", type=int, default=RewardModelConfig.reward_steps)
    ap.add_argument("--batch-size", type=int, default=0)
    ap.add_argument("--no-fk-features", action="store_true")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=WEIGHTS_DIR)
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(message)s", datefmt="%H:%M:%S")
    config = RewardModelConfig(scenario=args.scenario, transitions=args.transitions, holdout=args.holdout,
                               steps=args.steps, reward_steps=args.reward_steps, batch_size=args.batch_size,
                               fk_features=not args.no_fk_features, seed=args.seed)
    _, metrics = train(config, out_dir=args.out)
    print(json.dumps({k: v for k, v in metrics.items()}, indent=1))


if __name__ == "__main__":
    main()
