"""A DDPG-MP run's checkpoints: :func:`save` writes everything to resume (networks,
optimisers, counters, generators, the replay buffer unless ``replay=False``) atomically, and
:func:`load` continues from one, checking that the config agrees (settings in
``_RESUMABLE`` may change, and are logged when they do)."""

from __future__ import annotations

import dataclasses
import logging
from pathlib import Path
from typing import Any, Protocol

import torch

from hybridmp.networks import save_atomically

from .ddpgmp_config import _RESUMABLE, Config
from .replay import ReplayBuffer
from .run_control import refuse_other_config

log = logging.getLogger("training.ddpgmp")


class Checkpointed(Protocol):
    """What a checkpoint saves and restores of a trainer (:class:`training.ddpgmp.Trainer`)."""

    config: Config
    run_dir: Path
    device: Any
    robot: Any
    goal_dim: int
    agent: Any
    """:class:`training.agent.Agent`: networks, averages, optimisers."""
    counters: Any
    """The run's counters (a dataclass)."""
    buffer: ReplayBuffer
    learning_starts: int
    test_set: Any
    rng_env: Any
    rng_batch: Any
    rng_expert: Any


def save(self: Checkpointed, *, replay: bool = True) -> Path:
    """Everything to resume (atomic: a temporary file, then renamed)."""
    k = self.counters
    blob = {"config": self.config.to_json(), "agent": self.agent.state_dict(),
            "counters": dataclasses.asdict(k),
            "rng": {n: getattr(self, n).bit_generator.state for n in ("rng_env", "rng_batch", "rng_expert")},
            "replay": self.buffer.state() if replay else None,
            "learning_starts": self.learning_starts if replay else 0}
    return save_atomically(blob, self.run_dir / ("checkpoint.pt" if replay else "compact.pt"))

def load(self: Checkpointed, path: Path | None = None) -> None:
    path = path or self.run_dir / "checkpoint.pt"
    if not path.exists():
        compact = self.run_dir / "compact.pt"
        if compact.exists():
            path = compact
        else:
            raise FileNotFoundError(f"--resume: no checkpoint in {self.run_dir}")
    blob = torch.load(path, map_location=self.device, weights_only=False)
    refuse_other_config(path, blob["config"], self.config, _RESUMABLE)
    now = self.config.to_json()
    changed = [f"{n} {v!r} -> {now[n]!r}" for n, v in blob["config"].items()
               if n in _RESUMABLE and n not in ("resume", "run_dir") and now.get(n) != v]
    defaults = Config(scenario=self.config.scenario, variant=self.config.variant).resolved().to_json()
    changed += [f"{n} (new setting) -> {v!r}" for n, v in now.items()
                if n not in blob["config"] and n in _RESUMABLE and v != defaults.get(n)]
    if changed:
        log.info("resuming with changed settings: %s", "; ".join(changed))
    self.agent.load_state_dict(blob["agent"])
    if self.config.slow_average > 0 and not blob["config"].get("slow_average", 0.0):
        self.agent.slow_actor.load_state_dict(self.agent.average_actor.state_dict())  # it was not kept
    for opt, lr in ((self.agent.actor_opt, self.config.actor_lr), (self.agent.critic_opt, self.config.critic_lr)):
        for group in opt.param_groups:  # the optimiser state holds the old rate: today's applies
            group["lr"] = lr
    self.counters = type(self.counters)(**blob["counters"])
    for n, st in blob["rng"].items():
        getattr(self, n).bit_generator.state = st
    if blob["replay"] is not None:
        self.buffer = ReplayBuffer.from_state(blob["replay"], self.robot.dof, self.goal_dim)
        # a run resumed from a compact checkpoint and stopped again while refilling goes on refilling
        self.learning_starts = int(blob.get("learning_starts", 0))
        if len(self.buffer) < self.learning_starts:
            log.warning("%s was written while refilling the replay buffer: %d of %d transitions collected "
                        "before the updates resume", path, len(self.buffer), self.learning_starts)
    else:
        kept = blob.get("replay_sample")
        if kept is not None:  # a compact checkpoint's uniform share of the buffer
            self.buffer = ReplayBuffer.from_state({**kept, "capacity": self.config.replay_size},
                                                  self.robot.dof, self.goal_dim)
        self.learning_starts = min(len(self.buffer) + self.config.refill, self.config.replay_size)
        log.warning("%s has no full replay buffer (%d of its transitions kept): %d transitions in all are "
                    "collected before the updates resume", path, len(self.buffer), self.learning_starts)
    if not (self.run_dir / "best_policy.pt").exists():  # e.g. a compact checkpoint copied to a new folder
        self.counters.best_test = -1.0
    if self.counters.test_set != fingerprint(self.test_set):
        log.warning("the test queries differ from the checkpoint's: the best test score starts anew")
        self.counters.best_test, self.counters.test_set = -1.0, fingerprint(self.test_set)
    log.info("resumed %s at cycle %d, %d episodes, %d updates", path, self.counters.cycle,
             self.counters.episodes, self.counters.updates)


def fingerprint(q) -> str:
    """A short hash of a query split's starts and goals (a checkpoint's test set)."""
    import hashlib

    import numpy as np

    return hashlib.sha256(np.ascontiguousarray(np.concatenate([q.starts, q.goals], 1)).tobytes()).hexdigest()[:16]
