"""Pretrain the frozen image encoder of the ``frozen-encoder`` vision view, once.

The paper's conv encoder (:class:`hybridmp.networks.ImageEncoder`: conv 32@8x8/4, conv 64@4x4/2,
FC 512, FC 512) is trained to regress the workspace's signed distance field, average-pooled to a
coarse grid and clipped (a *distance-field regressor*), through a linear head, on many workspaces
generated the vision family's way with another seed (not the 1000 of the family: none of the
800 training or 200 held-out workspaces is among them). The head is dropped and the encoder is
frozen: DDPG-MP then reads its 512 features per workspace, computed once
(:func:`hybridmp.networks.view_inputs`), and the planner computes the same from a user's boxes.

    python -m training.view_pretrain --workspaces 20000 --out runs/view_encoder
    cp runs/view_encoder/view_encoder.pt hybridmp/weights/      # ship it (a deliberate copy)
"""

from __future__ import annotations

import argparse
import json
import logging
import time
from pathlib import Path

import numpy as np
import torch
from torch import nn

from hybridmp._cli import HelpFormatter
from hybridmp.image_features import signed_distance_field
from hybridmp.networks import ImageEncoder
from hybridmp.scenarios import IMAGE_SHAPE, VISION_WORKSPACE_SEED, vision_workspaces

log = logging.getLogger("training.view_pretrain")
TARGET_GRID = (22, 44)
"""Cells of the regressed field (about 2.3 cm square)."""
TARGET_CLIP = (-0.05, 0.25)
"""Signed distances (m) the target saturates at (scaled to [-1, 1])."""
PRETRAIN_SEED = 20_261_221
"""Seed of the pretraining workspaces (the vision family's generator, another seed)."""


def field_target(image: np.ndarray, grid: tuple[int, int] = TARGET_GRID) -> np.ndarray:
    """The regression target of one image: its signed distance field average-pooled over
    ``grid`` cells, clipped to :data:`TARGET_CLIP` and scaled to [-1, 1] (float32, flattened)."""
    sdf = signed_distance_field(image)
    r = np.linspace(0, sdf.shape[0], grid[0] + 1).round().astype(int)
    c = np.linspace(0, sdf.shape[1], grid[1] + 1).round().astype(int)
    cells = np.array([[sdf[r[i]:r[i + 1], c[j]:c[j + 1]].mean() for j in range(grid[1])] for i in range(grid[0])])
    lo, hi = TARGET_CLIP
    return (2 * (np.clip(cells, lo, hi) - lo) / (hi - lo) - 1).astype(np.float32).ravel()


def make_data(n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    from hybridmp.robot import resolve_robot

    ws = vision_workspaces(n, seed=seed, robot=resolve_robot("widowx"))
    images = np.stack([w.image() for w in ws]).astype(np.float32)
    targets = np.stack([field_target(img) for img in images])
    return images, targets


def train(n: int = 20_000, *, epochs: int = 30, batch: int = 256, lr: float = 1e-3, seed: int = 0,
          out: Path = Path("runs/view_encoder"), threads: int = 1, family_check: bool = True) -> dict:
    """Pretrain the encoder on ``n`` generated workspaces; write ``view_encoder.pt`` (weights in
    float16) and ``view_encoder.json`` to ``out``; ``family_check``: also report the MSE on the
    family's held-out workspaces 800-999 (never trained on)."""
    torch.set_num_threads(threads)
    t0 = time.perf_counter()
    images, targets = make_data(n, PRETRAIN_SEED + seed)
    if family_check:  # the family's held-out workspaces: reported, never trained on
        held_images, held_targets = make_data(1000, VISION_WORKSPACE_SEED)
        held_images, held_targets = held_images[800:], held_targets[800:]
    log.info("made %d pretraining workspaces in %.0f s", n, time.perf_counter() - t0)
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        encoder = ImageEncoder(IMAGE_SHAPE, 512)
        head = nn.Linear(512, targets.shape[1])
    params = list(encoder.parameters()) + list(head.parameters())
    opt = torch.optim.Adam(params, lr=lr)
    rng = np.random.default_rng(seed)
    X, Y = torch.as_tensor(images), torch.as_tensor(targets)
    split = int(0.95 * n)
    history = []

    def mse(imgs, tg) -> float:
        with torch.no_grad():
            return float(np.mean([((head(encoder(imgs[i:i + 500])) - tg[i:i + 500]) ** 2).mean().item()
                                  for i in range(0, len(imgs), 500)]))
    for epoch in range(epochs):
        order = rng.permutation(split)
        for i in range(0, split, batch):
            rows = order[i:i + batch]
            loss = ((head(encoder(X[rows])) - Y[rows]) ** 2).mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
        val = mse(X[split:], Y[split:])
        history.append({"epoch": epoch + 1, "validation_mse": val, "wall": time.perf_counter() - t0})
        log.info("epoch %d  validation MSE %.5f  (%.0f s)", epoch + 1, val, time.perf_counter() - t0)
    held = mse(torch.as_tensor(held_images), torch.as_tensor(held_targets)) if family_check else None
    out.mkdir(parents=True, exist_ok=True)
    info = {"command": f"python -m training.view_pretrain --workspaces {n} --epochs {epochs} --seed {seed}",
            "workspaces": n, "workspace_seed": PRETRAIN_SEED + seed, "target_grid": list(TARGET_GRID),
            "target_clip": list(TARGET_CLIP), "validation_mse": history[-1]["validation_mse"],
            "family_heldout_mse": held, "wall_s": time.perf_counter() - t0, "history": history}
    torch.save({"format": "hybridmp.view_encoder/1", "state_dict": {k: v.half() for k, v in encoder.state_dict().items()}, "shape": list(IMAGE_SHAPE),
                "width": 512, "info": info}, out / "view_encoder.pt")
    (out / "view_encoder.json").write_text(json.dumps(info, indent=1))
    log.info("held-out family workspaces (800-999) MSE %s; wrote %s", held, out / "view_encoder.pt")
    return info


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(prog="python -m training.view_pretrain", description=__doc__.split("\n\n")[0],
                                 formatter_class=HelpFormatter)
    ap.add_argument("--workspaces", type=int, default=20_000, help="pretraining workspaces to generate")
    ap.add_argument("--epochs", type=int, default=30, help="passes over them")
    ap.add_argument("--seed", type=int, default=0, help="seed of the network, batches and (offset) workspaces")
    ap.add_argument("--out", type=Path, default=Path("runs/view_encoder"), help="output folder (never the package)")
    ap.add_argument("--threads", type=int, default=1, help="torch CPU threads")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s", datefmt="%H:%M:%S")
    return train(args.workspaces, epochs=args.epochs, seed=args.seed, out=args.out, threads=args.threads)


if __name__ == "__main__":
    main()
