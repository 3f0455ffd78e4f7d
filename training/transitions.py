"""Random single-step transitions for the transition/reward model, and their on-disk cache.

:func:`collect_transitions` draws starts from valid configurations (a share of them close to
contact: a colliding configuration within ``near_contact`` rad in a random direction), random
0.025-rad directions and goals (a share near the next end-effector point), and labels each
transition with the environment's true step (certified motion check). The cache stores
collected arrays in one npz per collection setting and robot (``config`` is any object with the
fields of ``DATA_KEYS``), with the npz I/O of :mod:`training.query_cache` and the robot record of
:func:`hybridmp.robot.robot_record`.

The vision workspace family comes from its own ``workspace_seed`` (default 0, the family the
query sets use), never from the experiment's seed.
"""

from __future__ import annotations

import hashlib
import json
import logging
from pathlib import Path

import numpy as np

from hybridmp.collision import CollisionWorld
from hybridmp.robot import RobotModel, robot_record
from hybridmp.scenarios import VISION_TRAIN_WORKSPACES, VISION_WORKSPACE_SEED, scenario_workspaces

from .env import EnvConfig, step_transitions
from .query_cache import QueryCacheError, read_npz, write_npz

log = logging.getLogger("training.reward_model")


def world_list(robot: RobotModel, scenario: str, *,
               workspace_seed: int = VISION_WORKSPACE_SEED) -> tuple[list[CollisionWorld], np.ndarray, int]:
    """Worlds, their occupancy images ``(K, 55, 111)`` and the number of training workspaces
    (the first ones). Vision: the family of ``workspace_seed`` (keyword only, so an experiment
    seed cannot slip in by position; see :func:`hybridmp.scenarios.scenario_workspaces`)."""
    base = CollisionWorld(robot)
    ws = scenario_workspaces(scenario, robot=robot, workspace_seed=workspace_seed)
    n_train = len(VISION_TRAIN_WORKSPACES) if scenario == "vision" else 1
    images = np.stack([w.image() for w in ws]).astype(np.float32)
    return [base.with_obstacles(w.obstacles) for w in ws], images, n_train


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

    Returns arrays ``joints (n, dof)``, ``actions (n, dof)`` (unit directions), ``goals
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
        n_near = int(round(near_contact_fraction * k))  # noqa: RUF046 - k is a numpy integer: keep the explicit int
        if n_near:
            q[:n_near] = _near_contact_samples(world, n_near, rng, near_contact)
        d = rng.normal(size=q.shape)
        a = d / np.linalg.norm(d, axis=1, keepdims=True)  # unit directions (hybridmp.mdp)
        goals = robot.task_position(goal_q)
        near = rng.random(k) < near_goal_fraction
        if near.any():
            nxt = robot.task_position(np.clip(q[near] + env.step_size * a[near], robot.lower, robot.upper))
            ang = rng.uniform(0, 2 * np.pi, near.sum())
            rad = near_goal_radius * np.sqrt(rng.random(near.sum()))
            goals[near] = nxt + rad[:, None] * np.stack([np.cos(ang), np.sin(ang)], axis=1)[:, : robot.task_dim]
        _, cls, rew, _ = step_transitions(world, q, a, goals, env)
        for key, val in (("joints", q), ("actions", a), ("goals", goals), ("classes", cls), ("rewards", rew),
                         ("workspace", np.full(k, w))):
            out[key].append(val)
    return {k: np.concatenate(v) for k, v in out.items()}


def _near_contact_samples(world: CollisionWorld, n: int, rng: np.random.Generator, near: float) -> np.ndarray:
    """Valid configurations with a configuration in collision at most ``near`` rad away (L2)
    in a random direction: starts from which a step may hit something."""
    robot = world.robot
    got: list[np.ndarray] = []
    count = 0
    for _ in range(10_000):
        q = _valid_samples(world, min(4 * (n - count) + 16, 20_000), rng)
        d = rng.normal(size=q.shape)
        d *= (near * rng.random(len(q)) ** (1 / robot.dof) / np.linalg.norm(d, axis=1))[:, None]
        probe = q + d
        inside = np.all((probe >= robot.lower) & (probe <= robot.upper), axis=1)
        hit = inside.copy()
        hit[inside] = world.in_collision_batch(probe[inside])
        got.append(q[hit])
        count += int(hit.sum())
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


DATA_KEYS = ("scenario", "robot", "transitions", "holdout", "near_goal_fraction", "near_goal_radius",
             "near_contact_fraction", "near_contact", "seed", "workspace_seed")
"""The fields of a config that decide the collected transitions (and so name the cache file)."""
_KIND = "hybridmp.training.transitions"


def _metadata(config, robot: RobotModel) -> dict:
    return {"kind": _KIND, "settings": {k: getattr(config, k) for k in DATA_KEYS}, "robot": robot_record(robot),
            "actions": "unit directions", "limit_penalty": "per step"}


def data_path(cache: Path, config, robot: RobotModel) -> Path:
    """The cache file of ``config``'s collection settings for ``robot`` in ``cache``."""
    key = json.dumps(_metadata(config, robot), sort_keys=True)
    return Path(cache) / f"transitions_{config.scenario}_{hashlib.sha256(key.encode()).hexdigest()[:12]}.npz"


def save_data(cache: Path, config, robot: RobotModel, data: dict, holdout: dict) -> None:
    """Store the training and held-out transitions (written to a temporary file, then renamed)."""
    path = data_path(cache, config, robot)
    path.parent.mkdir(parents=True, exist_ok=True)
    arrays = {f"train/{k}": v for k, v in data.items()}
    for name, d in holdout.items():
        arrays.update({f"{name}/{k}": v for k, v in d.items()})
    write_npz(path, _metadata(config, robot), arrays)


def load_data(cache: Path, config, robot: RobotModel) -> tuple[dict, dict] | None:
    """Cached transitions for ``config``'s collection settings, or None (missing, corrupt or
    made with other settings or another robot: a warning says which)."""
    path = data_path(cache, config, robot)
    if not path.exists():
        return None
    try:
        meta, arrays = read_npz(path)
    except QueryCacheError as exc:
        log.warning("ignoring unreadable transition cache: %s", exc)
        return None
    if meta != json.loads(json.dumps(_metadata(config, robot))):
        log.warning("ignoring transition cache %s made with other settings or another robot", path)
        return None
    groups: dict[str, dict] = {}
    for k, v in arrays.items():
        g, name = k.split("/", 1)
        groups.setdefault(g, {})[name] = v
    data = groups.pop("train")
    return data, groups
