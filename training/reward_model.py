"""Reward and transition models of DDPG-MP (paper appendix "Reward Models"), pretrained once.

``p~`` classifies a transition ``(w, c_t, a_t)`` as free / goal / collision (3-way softmax over a
4x100 ELU network, trained with cross-entropy on batches over-sampled to equal class shares);
``r~`` is linear over the network's inputs and the class probabilities, trained with MSE.
Both are smooth in the action, so the DDPG-MP actor update can differentiate through them.
The network is :class:`training.transition_model.TransitionModel`; this module collects the data,
trains, evaluates, saves and loads it.

Inputs (:class:`training.features.TransitionFeatures`): the goal ``g``, the joints ``c_t``, the
scaled action ``a_t`` (the 0.025-rad step), the truncated next joints ``c_{t+1}``, the truncated
length (the limit penalty's argument), forward-kinematics points of the arm at ``c_{t+1}`` and
the end-effector offset to ``g`` (the goal class is a sharp threshold on its norm, which a 4x100
MLP struggles to learn from raw joints), the workspace image's signed distance field read over
the arm (per primitive, at ``c_{t+1}`` and mid-step) and the signed distances of the
self-collision pairs. All are differentiable in the action. Simple and hard models hold their
fixed workspace's field; vision models take each row's field and, with ``encoder="joint"``, an
embedding of the image from the paper's conv encoder, trained jointly here (then frozen: its
per-workspace embeddings can be cached).

Data: random single-step transitions (the authors used 1M) from valid configurations, half of
them close to contact (a collision within 0.05 rad in a random direction), with random
directions; goals are random valid end-effector points, a share (``near_goal_fraction``) drawn
close to the arm's next end-effector point so the goal class is not vanishingly rare. Labels
come from the environment's true step (certified motion check).

    python -m training.reward_model --scenario {simple,hard,vision} [--transitions 1000000] [--out DIR]

A run writes to its run directory (``runs/reward_<scenario>/`` under the current directory by
default), never into ``training/weights/``: shipping a model there is a deliberate copy.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import time
from pathlib import Path

import numpy as np
import torch
from torch import nn

from hybridmp._cli import HelpFormatter
from hybridmp.networks import save_atomically
from hybridmp.robot import RobotModel, resolve_robot
from hybridmp.scenarios import SCENARIOS, VISION_WORKSPACE_SEED

from .env import CLASS_NAMES, COLLISION, FREE, GOAL, EnvConfig
from .paths import WEIGHTS_DIR
from .transition_model import (  # noqa: F401 - re-exported
    ImageEncoder, RewardHead, RewardModelConfig, TransitionModel, image_fields)
from .transitions import collect_transitions, load_data, save_data, world_list

log = logging.getLogger("training.reward_model")


def default_out_dir(scenario: str) -> Path:
    """A run's default output folder: ``runs/reward_<scenario>/``, relative to the current directory."""
    return Path("runs") / f"reward_{scenario}"


def _inside(path: Path, folder: Path) -> bool:
    return path.resolve().is_relative_to(folder.resolve())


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
    if model.use_encoder:
        ws = T["workspace"][idx]
        uniq, inv = torch.unique(ws, return_inverse=True)
        emb = model.embed(images_t[uniq])[inv]
    return model.forward_features(X[idx], emb)


def _raw_features(model: TransitionModel, T: dict, fields: torch.Tensor | None, chunk: int = 20_000) -> torch.Tensor:
    with torch.no_grad():
        return torch.cat([model.features(T["goals"][i:i + chunk], T["joints"][i:i + chunk], T["actions"][i:i + chunk],
                                         fields, T["workspace"][i:i + chunk])
                          for i in range(0, len(T["classes"]), chunk)])


def _normalised_features(model: TransitionModel, T: dict, fields: torch.Tensor | None) -> torch.Tensor:
    return (_raw_features(model, T, fields) - model.mean) / model.std


def evaluate(model: TransitionModel, data: dict[str, np.ndarray], images: np.ndarray | None = None,
             *, chunk: int = 20000) -> dict:
    """Per-class precision/recall, accuracy and reward MSE on ``data`` (natural class mix)."""
    model.eval()
    T = _tensors(data)
    images_t = torch.as_tensor(images) if images is not None else None
    fields = model.workspace_fields(images)
    preds, rewards = [], []
    with torch.no_grad():
        X = _normalised_features(model, T, fields)
        emb_all = None
        if model.use_encoder:
            emb_all = torch.cat([model.embed(images_t[i: i + 256]) for i in range(0, len(images_t), 256)])
        for i in range(0, len(T["classes"]), chunk):
            sl = slice(i, i + chunk)
            emb = emb_all[T["workspace"][sl]] if model.use_encoder else None
            logits, rew = model.forward_features(X[sl], emb)
            preds.append(logits.argmax(1))
            rewards.append(rew)
    pred = torch.cat(preds).numpy()
    rew = torch.cat(rewards).numpy()
    true = data["classes"]
    out: dict = {"n": len(true), "accuracy": float((pred == true).mean()),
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


def _collect_holdout(worlds: list, n_train_ws: int, n: int, rng: np.random.Generator, kw: dict) -> dict:
    """Held-out transitions by name: ``train_workspaces`` (all ``n`` for one fixed workspace;
    vision: half) and, for vision, ``unseen_workspaces`` from the test workspaces (the other half)."""
    if len(worlds) == n_train_ws:
        return {"train_workspaces": collect_transitions(worlds, np.arange(n_train_ws), n, rng, **kw)}
    return {"train_workspaces": collect_transitions(worlds, np.arange(n_train_ws), n // 2, rng, **kw),
            "unseen_workspaces": collect_transitions(worlds, np.arange(n_train_ws, len(worlds)), n // 2, rng, **kw)}


def _collection_settings(config: RewardModelConfig, near_contact_fraction: float | None = None) -> dict:
    """Keyword arguments of :func:`collect_transitions` for ``config`` (optionally another
    share of near-contact starts)."""
    if near_contact_fraction is None:
        near_contact_fraction = config.near_contact_fraction
    return {"env": EnvConfig(), "near_goal_fraction": config.near_goal_fraction,
            "near_goal_radius": config.near_goal_radius, "near_contact_fraction": near_contact_fraction,
            "near_contact": config.near_contact}


def scenario_worlds(config: RewardModelConfig, robot: RobotModel):
    """Worlds, images and the number of training workspaces of ``config``'s scenario
    (:func:`training.transitions.world_list`); vision: the family of ``config.workspace_seed``,
    whatever the experiment ``seed``."""
    return world_list(robot, config.scenario, workspace_seed=config.workspace_seed)


def train(config: RewardModelConfig, *, out_dir: Path | None = None,
          data_cache: Path | None = None) -> tuple[TransitionModel, dict]:
    """Collect data (or load it from ``data_cache``), train ``p~`` then ``r~``, evaluate on
    held-out data, save weights + metrics to ``out_dir``."""
    t0 = time.perf_counter()
    rng = np.random.default_rng(config.seed)
    robot = resolve_robot(config.robot)
    worlds, images, n_train_ws = scenario_worlds(config, robot)
    train_ws = np.arange(n_train_ws)
    log.info("collecting %d training transitions (%s, %d workspaces)", config.transitions, config.scenario,
             n_train_ws)
    kw = _collection_settings(config)
    cached = load_data(data_cache, config, robot) if data_cache is not None else None
    if cached is not None:
        data, holdout = cached
        log.info("loaded the transitions from %s", data_cache)
    else:
        data = collect_transitions(worlds, train_ws, config.transitions, rng, **kw)
        holdout = _collect_holdout(worlds, n_train_ws, config.holdout, rng, kw)
        if data_cache is not None:
            save_data(data_cache, config, robot, data, holdout)
    counts = np.bincount(data["classes"], minlength=3)
    log.info("collected in %.0f s; class counts free/goal/collision = %s", time.perf_counter() - t0, counts.tolist())

    with torch.random.fork_rng():  # seeded initialisation without touching the global generator
        torch.manual_seed(config.seed)
        model = TransitionModel(robot, config)
    T = _tensors(data)
    fields = model.workspace_fields(images)
    with torch.no_grad():
        f = _raw_features(model, T, fields)
        model.mean.copy_(f.mean(0))
        model.std.copy_(f.std(0).clamp_min(1e-6))
        X = (f - model.mean) / model.std
        del f
    images_t = torch.as_tensor(images) if images is not None else None
    rng = np.random.default_rng([config.seed, 1])  # batches: the same whether the data was collected or loaded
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
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, config.steps, eta_min=config.lr * config.lr_final)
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
        sched.step()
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
    save_atomically({"state_dict": model.state_dict(), "config": dataclasses.asdict(config), "metrics": metrics,
                     "robot_urdf": model.robot.urdf_path.name}, path)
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
    model = TransitionModel(resolve_robot(config.robot), config)
    state = dict(blob["state_dict"])
    if "reward_head.bias" in state:  # an older r~ (linear over every feature): use the exact head
        log.warning("%s has an older reward head (linear over all features); using the authors' form "
                    "(class rewards + limit weight) at the MDP's values", path)
        state.pop("reward_head.bias")
        state.pop("reward_head.weight")
        state.update({f"reward_head.{k}": v for k, v in model.reward_head.state_dict().items()})
    model.load_state_dict(state)
    model.eval()
    return model


def load_for_training(path: Path, *, scenario: str, robot: RobotModel, images: np.ndarray | None,
                      device: torch.device) -> tuple[TransitionModel, torch.Tensor | None]:
    """The frozen reward / transition model at ``path`` for a DDPG-MP run on ``scenario`` with
    ``robot``, on ``device``, and its workspace fields for ``images`` (None without images).

    Raises:
        FileNotFoundError: no file at ``path`` (says how to train one).
        ValueError: a model of another scenario, robot or URDF (naming both sides).
    """
    if not path.exists():
        raise FileNotFoundError(f"reward model {path} not found (train one with python -m training.reward_model "
                                f"--scenario {scenario})")
    model = load(path)
    mc = model.config
    if mc.scenario != scenario or mc.robot != robot.name:
        raise ValueError(f"reward model {path} was trained for scenario {mc.scenario!r} and robot {mc.robot!r}, "
                         f"but this run is scenario {scenario!r} with robot {robot.name!r}")
    if Path(model.robot.urdf_path).read_bytes() != Path(robot.urdf_path).read_bytes():
        raise ValueError(f"reward model {path} was made with URDF {model.robot.urdf_path}, which differs from "
                         f"this run's {robot.urdf_path}")
    model = model.to(device).eval()
    for p in model.parameters():
        p.requires_grad_(False)
    fields = model.workspace_fields(images)
    return model, (fields.to(device) if fields is not None else None)


def evaluate_saved(path: str | Path, *, n: int = 200_000, seed: int = 1,
                   near_contact_fraction: float | None = None) -> dict:
    """Metrics of saved weights on ``n`` fresh held-out transitions drawn with ``seed`` (and the
    training's sampler, or another share of near-contact starts). Vision: half from training
    workspaces, half from the unseen test workspaces."""
    model = load(path)
    config = model.config
    kw = _collection_settings(config, near_contact_fraction)
    worlds, images, n_train_ws = scenario_worlds(config, model.robot)
    held = _collect_holdout(worlds, n_train_ws, n, np.random.default_rng(seed), kw)
    return {"near_contact_fraction": kw["near_contact_fraction"], "seed": seed,
            **{name: evaluate(model, d, images) for name, d in held.items()}}


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(prog="python -m training.reward_model",
                                 description="Pretrain the DDPG-MP reward/transition model.",
                                 formatter_class=HelpFormatter)
    ap.add_argument("--scenario", choices=SCENARIOS, default="hard", help="workspaces the transitions come from")
    ap.add_argument("--transitions", type=int, default=RewardModelConfig.transitions,
                    help="training transitions to collect")
    ap.add_argument("--holdout", type=int, default=RewardModelConfig.holdout,
                    help="held-out transitions for the reported metrics")
    ap.add_argument("--steps", type=int, default=RewardModelConfig.steps, help="classifier updates")
    ap.add_argument("--reward-steps", type=int, default=RewardModelConfig.reward_steps,
                    help="reward-head updates (classifier frozen)")
    ap.add_argument("--batch-size", type=int, default=0,
                    help="batch size (0: 10,000 for simple/hard, 2,000 for vision)")
    ap.add_argument("--no-fk-features", action="store_true", help="no forward-kinematics features")
    ap.add_argument("--encoder", choices=("joint", "none"), default=RewardModelConfig.encoder,
                    help="vision: train the paper's conv encoder jointly, or drop it")
    ap.add_argument("--no-image-features", action="store_true",
                    help="no features of the workspace image's signed distance field read at the arm")
    ap.add_argument("--no-self-features", action="store_true",
                    help="no signed distances of the self-collision pairs")
    ap.add_argument("--near-contact-fraction", type=float, default=RewardModelConfig.near_contact_fraction,
                    help="share of start configurations drawn close to contact")
    ap.add_argument("--seed", type=int, default=0, help="seed of every generator used")
    ap.add_argument("--workspace-seed", type=int, default=VISION_WORKSPACE_SEED,
                    help="vision: seed of the workspace family (independent of --seed)")
    ap.add_argument("--out", type=Path, default=None, metavar="DIR",
                    help="run directory for reward_<scenario>.pt/.json (default: runs/reward_<scenario>/ in the "
                         "current directory); training/weights/ is refused: ship a model by copying its files")
    ap.add_argument("--data-cache", type=Path, default=None,
                    help="folder for the collected transitions (reused by runs with the same collection settings)")
    ap.add_argument("--evaluate", type=Path, default=None, metavar="WEIGHTS",
                    help="only evaluate saved weights on fresh held-out transitions (--seed, --holdout, "
                         "--near-contact-fraction pick them)")
    args = ap.parse_args(argv)
    out = args.out if args.out is not None else default_out_dir(args.scenario)
    if args.evaluate is None and _inside(out, WEIGHTS_DIR):
        ap.error(f"--out {out} is inside the shipped weights ({WEIGHTS_DIR}); train into a run directory "
                 "and copy the files there deliberately")
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(message)s", datefmt="%H:%M:%S")
    if args.evaluate is not None:
        print(json.dumps(evaluate_saved(args.evaluate, n=args.holdout, seed=args.seed,
                                        near_contact_fraction=args.near_contact_fraction), indent=1))
        return
    config = RewardModelConfig(scenario=args.scenario, transitions=args.transitions, holdout=args.holdout,
                               steps=args.steps, reward_steps=args.reward_steps, batch_size=args.batch_size,
                               fk_features=not args.no_fk_features, encoder=args.encoder,
                               image_features=not args.no_image_features, self_features=not args.no_self_features,
                               near_contact_fraction=args.near_contact_fraction, seed=args.seed,
                               workspace_seed=args.workspace_seed)
    _, metrics = train(config, out_dir=out, data_cache=args.data_cache)
    print(json.dumps({k: v for k, v in metrics.items()}, indent=1))


if __name__ == "__main__":
    main()
