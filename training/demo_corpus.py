"""Expert demonstrations for imitation learning: planned in parallel, cached on disk, reused.

A *corpus* is the first ``n`` successful expert demonstrations of a scenario's training queries,
drawn the authors' way (:meth:`training.scenario.Setup.draw`) and planned by the DDPG-MP expert
(:func:`training.expert_pool.expert_job`: OMPL RRTConnect, the path resampled into the MDP's
0.025-rad steps and walked with the environment's own step, kept only when the walk ends in
GOAL). Queries come in chunks of :attr:`CorpusConfig.chunk`; chunk ``k`` draws and plans with
seeds from ``(seed, k)`` alone, so a corpus does not depend on how many processes plan it, and
a larger corpus extends a smaller one (its first ``n`` demonstrations are the same).

Each chunk is one ``.npz`` under ``<cache>/<key>/`` (``key``: a hash of the config, the robot
record and :data:`FORMAT_VERSION`), written atomically; a second run with the same settings
plans nothing, and an interrupted build resumes from the chunks it wrote.

    corpus = load_or_plan(CorpusConfig(scenario="simple"), 5000, cache_dir="runs/demos", workers=2)
    corpus.joints, corpus.actions, corpus.goals   # (T, dof), (T, dof) unit directions, (T, task_dim)
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hybridmp.mdp import MDPConfig
from hybridmp.robot import resolve_robot, robot_record
from hybridmp.scenarios import VISION_SIZE

from .query_cache import read_npz, write_npz

log = logging.getLogger("training.demo_corpus")

FORMAT_VERSION = 2
"""Version of the chunk format and of how a chunk is drawn and planned (2: whole transitions)."""
_ARRAYS = ("joints", "actions", "goals", "workspace", "demo", "rewards", "next_joints", "classes")


@dataclass(frozen=True)
class CorpusConfig:
    """What a corpus is made of (every field is part of the cache key)."""

    scenario: str = "simple"
    """Workspace family of the queries."""
    robot: str = "widowx"
    """Bundled robot name."""
    seed: int = 0
    """Seed of the query draws and of the planner."""
    timeout: float = 2.0
    """OMPL budget per demonstration (s)."""
    chunk: int = 250
    """Queries drawn and planned per chunk file."""
    goal_joints: bool = False
    """Rows carry the goal's joints after its point (goal-joints policies)."""
    vision_size: int = VISION_SIZE
    """Workspaces of the vision family (smoke runs use a few)."""
    max_steps: int = 200
    """The MDP's step cap (part of the MDP settings the walk uses)."""


@dataclass
class Corpus:
    """Demonstrations as state-action rows: ``joints (T, dof)``, ``actions (T, dof)`` (unit
    joint directions), ``goals (T, goal_dim)``, ``workspace (T,)``, ``demo (T,)`` (which
    demonstration each row belongs to, 0..n-1), and the environment's answer to each step:
    ``rewards (T,)``, ``next_joints (T, dof)``, ``classes (T,)``."""

    joints: np.ndarray
    actions: np.ndarray
    goals: np.ndarray
    workspace: np.ndarray
    demo: np.ndarray
    rewards: np.ndarray
    next_joints: np.ndarray
    classes: np.ndarray
    n_demos: int
    """Demonstrations in the corpus."""
    drawn: int
    """Queries drawn to get them (the rest had no path within the budget or a failed walk)."""
    plan_seconds: float
    """Planning time of the chunks used (summed over processes; 0 for chunks from the cache)."""
    planned_chunks: int
    """Chunks planned by this call (0: all came from the cache)."""

    def __len__(self) -> int:
        return len(self.joints)

    def transitions(self):
        """The rows as :class:`training.experts.Transitions` (e.g. for a replay buffer)."""
        from .experts import Transitions

        return Transitions(self.joints, self.actions, self.rewards, self.next_joints, self.classes, self.goals,
                           self.workspace)


def cache_dir_for(config: CorpusConfig, cache_dir: str | os.PathLike) -> Path:
    """The folder of ``config``'s chunks under ``cache_dir``."""
    rec = robot_record(resolve_robot(config.robot))
    blob = json.dumps({"config": dataclasses.asdict(config), "robot": rec, "version": FORMAT_VERSION}, sort_keys=True)
    key = hashlib.sha256(blob.encode()).hexdigest()[:16]
    return Path(cache_dir) / f"demos-{config.scenario}-s{config.seed}-{key}"


def plan_chunk(job: dict) -> dict:
    """Draw and plan chunk ``job["index"]`` of ``job["config"]`` (in a worker or here); its
    arrays and counts."""
    from .expert_pool import _setup, expert_job

    config = CorpusConfig(**job["config"])
    t0 = time.perf_counter()
    base = {"scenario": config.scenario, "robot": config.robot, "vision_size": config.vision_size}
    setup = _setup(base)
    rng = np.random.default_rng(np.random.SeedSequence([config.seed, 0xD3E0, job["index"]]))
    q = setup.draw(config.chunk, rng)
    mdp = dataclasses.asdict(MDPConfig(max_steps=config.max_steps))
    rows = []
    for i in range(config.chunk):
        tr = expert_job({**base, "workspace": int(q.workspace[i]), "start": q.starts[i], "goal": q.goals[i],
                         "timeout": config.timeout, "goal_config": q.goal_configs[i] if config.goal_joints else None,
                         "seed": int(rng.integers(1, 2**31)), "mdp": mdp})
        if tr is not None:
            rows.append(tr)
    dof = setup.robot.dof
    gdim = setup.robot.task_dim + (dof if config.goal_joints else 0)
    cat = lambda name, width: (np.concatenate([getattr(t, name) for t in rows]) if rows
                               else np.zeros((0, width) if width else 0))
    return {"joints": cat("joints", dof), "actions": cat("actions", dof), "goals": cat("goals", gdim),
            "workspace": cat("workspace", 0).astype(np.int64), "rewards": cat("rewards", 0),
            "next_joints": cat("next_joints", dof), "classes": cat("classes", 0).astype(np.int64),
            "demo": np.concatenate([np.full(len(t), k) for k, t in enumerate(rows)]) if rows else np.zeros(0, np.int64),
            "kept": len(rows), "drawn": config.chunk, "seconds": time.perf_counter() - t0}


def _chunk_path(folder: Path, index: int) -> Path:
    return folder / f"chunk{index:05d}.npz"


def _read(path: Path, config: CorpusConfig) -> dict | None:
    try:
        meta, arrays = read_npz(path)
    except Exception:  # noqa: BLE001 - a corrupt chunk is planned again
        log.warning("unreadable demonstration chunk %s: planning it again", path)
        return None
    if meta.get("config") != dataclasses.asdict(config) or meta.get("version") != FORMAT_VERSION:
        log.warning("demonstration chunk %s was made with other settings: planning it again", path)
        return None
    return {**arrays, "kept": int(meta["kept"]), "drawn": int(meta["drawn"]), "seconds": float(meta["seconds"]),
            "cached": True}


def load_or_plan(config: CorpusConfig, n: int, *, cache_dir: str | os.PathLike, workers: int = 1,
                 progress: bool = False) -> Corpus:
    """The first ``n`` demonstrations of ``config``'s corpus, from the cache where chunks exist,
    planning the missing chunks (``workers`` processes; 0 or 1: in this process)."""
    if n < 1:
        raise ValueError(f"n must be >= 1 demonstrations, got {n}")
    folder = cache_dir_for(config, cache_dir)
    folder.mkdir(parents=True, exist_ok=True)
    chunks: list[dict] = []
    kept = 0
    index = 0
    pool = None
    bar = None
    if progress:
        try:
            from tqdm import tqdm

            bar = tqdm(total=n, unit="demo", desc=f"demonstrations ({config.scenario})", dynamic_ncols=True)
        except ImportError:
            bar = None
    planned = 0
    try:
        while kept < n:
            # the next few chunks, from the cache or planned (in parallel)
            batch = list(range(index, index + max(workers, 1)))
            found = {i: _read(_chunk_path(folder, i), config) if _chunk_path(folder, i).exists() else None
                     for i in batch}
            missing = [i for i in batch if found[i] is None]
            if missing:
                jobs = [{"config": dataclasses.asdict(config), "index": i} for i in missing]
                if workers > 1:
                    if pool is None:
                        from .expert_pool import expert_pool

                        pool = expert_pool(workers)
                    results = list(pool.map(plan_chunk, jobs))
                else:
                    results = [plan_chunk(j) for j in jobs]
                for i, res in zip(missing, results):
                    meta = {"config": dataclasses.asdict(config), "version": FORMAT_VERSION, "kept": res["kept"],
                            "drawn": res["drawn"], "seconds": res["seconds"]}
                    write_npz(_chunk_path(folder, i), meta, {k: res[k] for k in _ARRAYS})
                    found[i] = res
                    planned += 1
            for i in batch:
                chunks.append(found[i])
                kept += found[i]["kept"]
                if bar is not None:
                    bar.update(min(kept, n) - bar.n)
                if kept >= n:
                    break
            index += len(batch)
            if kept == 0 and index >= 8:
                raise RuntimeError(f"no demonstration planned in {index} chunks of {config.chunk} queries: "
                                   f"is the expert budget ({config.timeout} s) too small?")
    finally:
        if bar is not None:
            bar.close()
        if pool is not None:
            pool.shutdown()
    return _assemble(chunks, n, planned)


def _assemble(chunks: list[dict], n: int, planned: int) -> Corpus:
    parts = {k: [] for k in _ARRAYS}
    offset = drawn = 0
    seconds = 0.0
    for c in chunks:
        take = min(c["kept"], n - offset)
        if take <= 0:
            break
        rows = c["demo"] < take
        for k in _ARRAYS:
            if k != "demo":
                parts[k].append(c[k][rows])
        parts["demo"].append(c["demo"][rows] + offset)
        offset += take
        # a chunk cut short counts only the draws up to its last kept demonstration: approximately
        drawn += c["drawn"] if take == c["kept"] else int(round(c["drawn"] * take / max(c["kept"], 1)))
        seconds += 0.0 if c.get("cached") else c["seconds"]
    arr = {k: np.concatenate(v) for k, v in parts.items()}
    return Corpus(arr["joints"], arr["actions"], arr["goals"], arr["workspace"].astype(np.int64),
                  arr["demo"].astype(np.int64), arr["rewards"], arr["next_joints"], arr["classes"].astype(np.int64),
                  offset, drawn, seconds, planned)


__all__ = ["FORMAT_VERSION", "Corpus", "CorpusConfig", "cache_dir_for", "load_or_plan", "plan_chunk"]
