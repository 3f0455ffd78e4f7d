"""Query sets of the paper's scenarios, each query with an OMPL expert path, cached on disk.

A query set has three splits — ``train``, ``test`` and ``validation`` — of challenging queries
(:func:`hybridmp.scenarios.sample_queries` with ``reachable=True``: an obstacle centre lies
between start and goal and a path is known to exist), each with an OMPL expert path whose
stepped walk (:func:`training.experts.score_path`) reaches the goal; queries whose expert fails
are discarded and redrawn. For ``vision``, train queries use workspaces 0..799 and test and
validation queries only workspaces 800..999 (each split cycles through a seeded permutation of
its workspaces).

Generation runs in worker processes (``spawn`` context, one fresh process per chunk of
queries). OMPL and FCL objects are not picklable, so a worker receives plain data (the robot's
URDF path and settings, the chunk's obstacle boxes) and builds its collision worlds itself.

Reproducibility. Every chunk draws from a numpy Generator seeded by ``(seed, split, chunk)``
and, being a fresh process, seeds OMPL's process-global generator (``ompl.util.RNG.setSeed``)
from the same seed before creating any planner. The same :class:`QueryConfig` therefore gives
the same queries *and* the same expert paths, independently of ``workers``. The one caveat is
OMPL's time limits: a search or a path simplification that hits its time budget
(``expert_timeout``; simplification at most 0.5 s) stops at a timing-dependent point, so on a
heavily loaded machine an expert path (and, through redraws, later queries of its chunk) can
differ. In practice searches take well under a second of the 5 s budget.

Cache. :func:`load_or_build` stores a set as one ``.npz`` named from a hash of the config (all
fields but ``workers``), the robot (name, settings and URDF sha256) and :data:`FORMAT_VERSION`;
the file holds a JSON metadata record checked on load. Chunks are written as
``<name>.partNNN.npz`` (via ``.tmp`` + ``os.replace``, never read half-written); an interrupted
build resumes from the valid chunks. CLI::

    python -m training.queries --scenario hard --n-train 2000 --cache cache/
"""

from __future__ import annotations

import argparse
import hashlib
import json
import logging
import os
import sys
import time
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import dataclass, field, fields
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np

from hybridmp._cli import HelpFormatter
from hybridmp.robot import BUNDLED_ROBOTS, RobotModel

log = logging.getLogger(__name__)

FORMAT_VERSION = 1
"""Version of the cache format and of the generation procedure: bump it when either changes
(a changed query sampler or expert in hybridmp/training gives other queries for the same config)."""
SCENARIOS = ("simple", "hard", "vision")
"""Scenario names."""
SPLITS = ("train", "test", "validation")
"""Split names, in generation order."""
VISION_TRAIN = range(800)
"""Vision workspaces of the train split."""
VISION_HELD_OUT = range(800, 1000)
"""Vision workspaces of the test and validation splits."""
_KIND = "hybridmp.training.queries"
_ARRAYS = ("starts", "goals", "goal_configs", "workspace", "expert_steps", "path_points", "path_offsets")


class QueryCacheError(ValueError):
    """A cache file is corrupt, truncated, or was made for another config, robot or version."""


@dataclass(frozen=True)
class QueryConfig:
    """What query set to make (every field but ``workers`` determines the result)."""

    scenario: str
    """``"simple"``, ``"hard"`` or ``"vision"``."""
    seed: int = 0
    """Seed of the queries and of the experts' random choices."""
    n_train: int = 2000
    """Number of train queries."""
    n_test: int = 200
    """Number of test queries."""
    n_validation: int = 1000
    """Number of validation queries."""
    expert_timeout: float = 5.0
    """OMPL time limit per expert path, IK included (s)."""
    workers: int = 2
    """Worker processes (0: generate in this process; does not change the result)."""
    step_size: float = 0.025
    """Environment step length (rad, joint-space L2) used to count and check expert steps."""
    goal_tolerance: float = 0.04
    """End-effector distance (m) that counts as reaching the goal."""
    chunk_size: int = 50
    """Queries per worker task and per resumable chunk file."""
    workspace_seed: int = 0
    """Seed of the vision workspace family (:func:`hybridmp.scenarios.vision_workspaces`)."""
    max_redraws: int = 50
    """Draws per query slot before the build gives up (a query whose expert fails is redrawn)."""

    def __post_init__(self) -> None:
        if self.scenario not in SCENARIOS:
            raise ValueError(f"unknown scenario {self.scenario!r}; choose one of {', '.join(SCENARIOS)}")
        for name in ("n_train", "n_test", "n_validation", "workers"):
            v = getattr(self, name)
            if not isinstance(v, (int, np.integer)) or v < 0:
                raise ValueError(f"{name} must be a non-negative integer, got {v!r}")
        if not self.expert_timeout > 0:
            raise ValueError(f"expert_timeout must be positive, got {self.expert_timeout}")
        if not self.step_size > 0 or not self.goal_tolerance > 0:
            raise ValueError("step_size and goal_tolerance must be positive")
        if self.chunk_size < 1 or self.max_redraws < 1:
            raise ValueError("chunk_size and max_redraws must be at least 1")

    def count(self, split: str) -> int:
        """Number of queries of ``split``."""
        return int(getattr(self, f"n_{_check_split(split)}"))

    def key(self) -> dict[str, Any]:
        """The fields that determine the query set (all but ``workers``), JSON-ready."""
        return {f.name: getattr(self, f.name) for f in fields(self) if f.name != "workers"}

    def env_config(self):
        """The :class:`training.env.EnvConfig` with this config's step size and tolerance."""
        from .env import EnvConfig

        return EnvConfig(step_size=self.step_size, goal_tolerance=self.goal_tolerance)


def _check_split(split: str) -> str:
    if split not in SPLITS:
        raise ValueError(f"unknown split {split!r}; choose one of {', '.join(SPLITS)}")
    return split


@dataclass
class QuerySplit:
    """The queries of one split, with their expert paths (ragged, stored flat)."""

    starts: np.ndarray
    """``(N, dof)`` start joints (rad)."""
    goals: np.ndarray
    """``(N, task_dim)`` goal points (m)."""
    goal_configs: np.ndarray
    """``(N, dof)`` a valid configuration whose end-effector point is exactly the goal."""
    workspace: np.ndarray
    """``(N,)`` index into the scenario's workspace list (0 for simple/hard)."""
    expert_steps: np.ndarray
    """``(N,)`` steps of ``step_size`` of the resampled expert path (``len(resample_path) - 1``)."""
    path_points: np.ndarray
    """``(P, dof)`` the OMPL waypoints of every expert path, one after another."""
    path_offsets: np.ndarray
    """``(N + 1,)`` path ``i`` is ``path_points[path_offsets[i]:path_offsets[i + 1]]``."""

    def __len__(self) -> int:
        return len(self.starts)

    def expert_path(self, i: int) -> np.ndarray:
        """The OMPL waypoints ``(K, dof)`` of query ``i`` (see :func:`training.experts.resample_path`)."""
        if not -len(self) <= i < len(self):
            raise IndexError(f"query {i} out of range for {len(self)} queries")
        i = i % len(self)
        return self.path_points[self.path_offsets[i]: self.path_offsets[i + 1]]

    @classmethod
    def empty(cls, dof: int, task_dim: int) -> QuerySplit:
        return cls(np.empty((0, dof)), np.empty((0, task_dim)), np.empty((0, dof)), np.empty(0, np.int64),
                   np.empty(0, np.int64), np.empty((0, dof)), np.zeros(1, np.int64))

    @classmethod
    def concatenate(cls, parts: list[QuerySplit], dof: int, task_dim: int) -> QuerySplit:
        if not parts:
            return cls.empty(dof, task_dim)
        offsets = [np.zeros(1, np.int64)]
        base = 0
        for p in parts:
            offsets.append(p.path_offsets[1:] + base)
            base += len(p.path_points)
        return cls(*(np.concatenate([getattr(p, n) for p in parts]) for n in _ARRAYS[:-2]),
                   np.concatenate([p.path_points for p in parts]), np.concatenate(offsets))

    def equals(self, other: QuerySplit) -> bool:
        """Bitwise equality of every array."""
        return all(np.array_equal(getattr(self, n), getattr(other, n)) for n in _ARRAYS)


@dataclass
class QuerySet:
    """The train, test and validation queries of one scenario."""

    config: QueryConfig
    robot: dict
    """Robot record: name, URDF sha256 and kinematic settings."""
    train: QuerySplit
    test: QuerySplit
    validation: QuerySplit
    from_cache: bool = field(default=False, compare=False)
    """True if this set was read from a complete cache file (no generation)."""
    path: Path | None = field(default=None, compare=False)
    """The cache file, if any."""
    build_info: dict = field(default_factory=dict, compare=False)
    """How it was made: chunks reused from disk / generated, seconds."""

    def split(self, name: str) -> QuerySplit:
        """The :class:`QuerySplit` named ``name``."""
        return getattr(self, _check_split(name))

    def expert_path(self, split: str, i: int) -> np.ndarray:
        """The OMPL waypoints ``(K, dof)`` of query ``i`` of ``split``."""
        return self.split(split).expert_path(i)

    def equals(self, other: QuerySet) -> bool:
        """Same config key, robot and bitwise-equal arrays in every split."""
        return (self.config.key() == other.config.key() and self.robot == other.robot
                and all(self.split(s).equals(other.split(s)) for s in SPLITS))

    def summary(self) -> dict[str, Any]:
        """Counts and mean expert steps per split."""
        out: dict[str, Any] = {"scenario": self.config.scenario, "robot": self.robot["name"]}
        for s in SPLITS:
            sp = self.split(s)
            out[s] = {"queries": len(sp),
                      "mean_expert_steps": float(sp.expert_steps.mean()) if len(sp) else float("nan"),
                      "mean_waypoints": float(np.diff(sp.path_offsets).mean()) if len(sp) else float("nan")}
        return out


# ---------------------------------------------------------------------------------- robot record
def resolve_robot(robot: str | os.PathLike | RobotModel) -> RobotModel:
    """A bundled robot name, a URDF path (default settings) or a :class:`RobotModel`."""
    if isinstance(robot, RobotModel):
        return robot
    if isinstance(robot, str) and robot in BUNDLED_ROBOTS:
        return RobotModel.from_name(robot)
    return RobotModel(Path(robot))


def robot_record(robot: RobotModel) -> dict[str, Any]:
    """What identifies a robot in a cache: name, URDF content hash and kinematic settings."""
    return {
        "name": robot.name,
        "urdf_sha256": hashlib.sha256(Path(robot.urdf_path).read_bytes()).hexdigest(),
        "active_joints": list(robot.joint_names),
        "fixed_joints": {k: float(v) for k, v in sorted(robot.fixed_joint_values.items())},
        "ee_link": robot.ee_link,
        "ee_offset": [float(v) for v in robot.ee_offset],
        "task_axes": list(robot.task_axes),
    }


def _robot_spec(robot: RobotModel) -> dict[str, Any]:
    return {**robot_record(robot), "urdf": str(robot.urdf_path)}


@lru_cache(maxsize=4)
def _robot_from_spec_cached(spec_json: str) -> RobotModel:
    spec = json.loads(spec_json)
    return RobotModel(spec["urdf"], active_joints=spec["active_joints"], fixed_joints=spec["fixed_joints"],
                      ee_link=spec["ee_link"], ee_offset=spec["ee_offset"], task_axes=spec["task_axes"],
                      name=spec["name"])


def _robot_from_spec(spec: dict) -> RobotModel:
    robot = _robot_from_spec_cached(json.dumps(spec, sort_keys=True))
    record = robot_record(robot)
    want = {k: spec[k] for k in record}
    if record != want:
        raise RuntimeError(f"robot rebuilt in the worker differs from the parent's: {record} != {want}")
    return robot


# ---------------------------------------------------------------------------------- metadata / names
def metadata(config: QueryConfig, robot: RobotModel) -> dict[str, Any]:
    """The JSON metadata record of a cache file."""
    return {"kind": _KIND, "format_version": FORMAT_VERSION, "config": config.key(),
            "robot": robot_record(robot)}


def cache_path(config: QueryConfig, cache_dir: str | os.PathLike, robot: str | RobotModel = "widowx") -> Path:
    """The cache file of ``config`` for ``robot`` in ``cache_dir``."""
    meta = metadata(config, resolve_robot(robot))
    digest = hashlib.sha256(json.dumps(meta, sort_keys=True).encode()).hexdigest()[:16]
    return Path(cache_dir) / f"queries-{config.scenario}-{digest}.npz"


def _chunk_path(final: Path, index: int) -> Path:
    return final.with_name(f"{final.stem}.part{index:03d}.npz")


def _tmp(path: Path) -> Path:
    return path.with_name(path.name + ".tmp")


def _differences(found: dict, expected: dict) -> list[str]:
    out = []
    if found.get("kind") != expected["kind"]:
        out.append(f"kind {found.get('kind')!r} != {expected['kind']!r}")
    if found.get("format_version") != expected["format_version"]:
        out.append(f"format version {found.get('format_version')!r} != {expected['format_version']!r}")
    fr, er = found.get("robot") or {}, expected["robot"]
    for k in er:
        if fr.get(k) != er[k]:
            out.append(f"robot {k} {fr.get(k)!r} != {er[k]!r}")
    fc, ec = found.get("config") or {}, expected["config"]
    for k in sorted(set(fc) | set(ec)):
        if fc.get(k) != ec.get(k):
            out.append(f"config {k} {fc.get(k)!r} != {ec.get(k)!r}")
    for k in sorted(set(expected) - {"kind", "format_version", "robot", "config"}):
        if found.get(k) != expected[k]:
            out.append(f"{k} {found.get(k)!r} != {expected[k]!r}")
    return out


# ---------------------------------------------------------------------------------- npz i/o
def write_npz(path: Path, meta: dict, arrays: dict[str, np.ndarray]) -> None:
    """Write ``arrays`` and the JSON record ``meta`` to ``path`` via a temporary file and a rename."""
    tmp = _tmp(path)
    with open(tmp, "wb") as f:
        np.savez(f, meta=np.array(json.dumps(meta, sort_keys=True)), **arrays)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def read_npz(path: Path) -> tuple[dict, dict[str, np.ndarray]]:
    """The metadata record and arrays of a file from :func:`write_npz` (QueryCacheError if corrupt)."""
    try:
        with np.load(path, allow_pickle=False) as z:
            meta = json.loads(str(z["meta"][()]))
            arrays = {k: np.array(z[k]) for k in z.files if k != "meta"}
    except Exception as exc:  # zipfile.BadZipFile, CRC errors, EOFError, ValueError, KeyError, ...
        raise QueryCacheError(f"cache file {path} is corrupt or truncated ({type(exc).__name__}: {exc})") from exc
    if not isinstance(meta, dict):
        raise QueryCacheError(f"cache file {path} has no metadata record")
    return meta, arrays


def _split_arrays(split: QuerySplit, prefix: str) -> dict[str, np.ndarray]:
    return {f"{prefix}__{n}": getattr(split, n) for n in _ARRAYS}


def _split_from_arrays(arrays: dict, prefix: str, n: int, robot: RobotModel, where: Path,
                       workspaces: range | None) -> QuerySplit:
    try:
        sp = QuerySplit(*(arrays[f"{prefix}__{k}"] for k in _ARRAYS))
    except KeyError as exc:
        raise QueryCacheError(f"cache file {where} lacks array {exc}") from None
    dof, k = robot.dof, robot.task_dim
    problems = []
    shapes = {"starts": (n, dof), "goals": (n, k), "goal_configs": (n, dof), "workspace": (n,),
              "expert_steps": (n,), "path_offsets": (n + 1,)}
    for name, shape in shapes.items():
        if getattr(sp, name).shape != shape:
            problems.append(f"{name} has shape {getattr(sp, name).shape}, expected {shape}")
    if not problems:
        off = sp.path_offsets
        if sp.path_points.ndim != 2 or sp.path_points.shape[1] != dof:
            problems.append(f"path_points has shape {sp.path_points.shape}")
        elif off[0] != 0 or off[-1] != len(sp.path_points) or np.any(np.diff(off) < 1):
            problems.append("path_offsets do not index path_points")
        elif not all(np.all(np.isfinite(getattr(sp, a))) for a in ("starts", "goals", "goal_configs", "path_points")):
            problems.append("non-finite values")
        elif n and np.any(sp.expert_steps < 1):
            problems.append("expert_steps must be >= 1")
        elif workspaces is not None and n and (sp.workspace.min() < workspaces.start
                                               or sp.workspace.max() >= workspaces.stop):
            problems.append(f"workspace indices outside {workspaces.start}..{workspaces.stop - 1}")
    if problems:
        raise QueryCacheError(f"cache file {where}, split {prefix}: " + "; ".join(problems))
    return sp


def load(path: str | os.PathLike, config: QueryConfig, *, robot: str | RobotModel = "widowx") -> QuerySet:
    """Read and validate a cache file made for ``config`` and ``robot``.

    Raises:
        QueryCacheError (a ``ValueError``): the file is missing, corrupt or truncated, or its
            metadata (format version, robot name/URDF/settings, config) do not match.
    """
    path = Path(path)
    robot = resolve_robot(robot)
    if not path.is_file():
        raise QueryCacheError(f"cache file {path} does not exist")
    meta, arrays = read_npz(path)
    expected = metadata(config, robot)
    diff = _differences(meta, expected)
    if diff:
        raise QueryCacheError(f"cache file {path} was made for something else: " + "; ".join(diff))
    splits = {s: _split_from_arrays(arrays, s, config.count(s), robot, path, _split_workspaces(config, s))
              for s in SPLITS}
    return QuerySet(config, robot_record(robot), **splits, from_cache=True, path=path,
                    build_info={"chunks_reused": 0, "chunks_built": 0, "seconds": 0.0})


# ---------------------------------------------------------------------------------- tasks
def _split_workspaces(config: QueryConfig, split: str) -> range | None:
    if config.scenario != "vision":
        return range(1)
    return VISION_TRAIN if split == "train" else VISION_HELD_OUT


def _assign_workspaces(config: QueryConfig, split: str) -> np.ndarray:
    """Workspace of every query slot of ``split``: cycles of seeded permutations."""
    n = config.count(split)
    pool = _split_workspaces(config, split)
    if len(pool) == 1:
        return np.full(n, pool.start, np.int64)
    rng = np.random.default_rng(np.random.SeedSequence(config.seed, spawn_key=(SPLITS.index(split), 1 << 20)))
    reps = -(-n // len(pool))
    return np.concatenate([rng.permutation(np.arange(pool.start, pool.stop)) for _ in range(reps)])[:n] \
        if n else np.empty(0, np.int64)


def _tasks(config: QueryConfig) -> list[dict]:
    tasks = []
    for split in SPLITS:
        ws = _assign_workspaces(config, split)
        for c, lo in enumerate(range(0, len(ws), config.chunk_size)):
            tasks.append({"index": len(tasks), "split": split, "chunk": c,
                          "workspace": ws[lo: lo + config.chunk_size].tolist()})
    return tasks


@lru_cache(maxsize=2)
def _vision_workspaces(seed: int, spec_json: str):
    from hybridmp.scenarios import vision_workspaces

    return vision_workspaces(seed=seed, robot=_robot_from_spec_cached(spec_json))


def _workspace_list(config: QueryConfig, spec: dict):
    from hybridmp.scenarios import fixed_workspace

    if config.scenario == "vision":
        return _vision_workspaces(config.workspace_seed, json.dumps(spec, sort_keys=True))
    return [fixed_workspace(config.scenario)]


def _chunk_seeds(config: QueryConfig, split: str, chunk: int) -> tuple[np.random.SeedSequence, int]:
    ss = np.random.SeedSequence(config.seed, spawn_key=(SPLITS.index(split), chunk))
    np_ss, ompl_ss = ss.spawn(2)
    ompl_seed = int(ompl_ss.generate_state(1, np.uint32)[0]) or 1
    return np_ss, ompl_seed


def _run_chunk(job: dict) -> dict:
    """Worker: generate the queries of one chunk. Plain data in, plain arrays out."""
    from .experts import seed_ompl

    seed_ompl(job["ompl_seed"])
    from hybridmp.collision import CollisionWorld
    from hybridmp.errors import InvalidOptionError
    from hybridmp.scenarios import sample_queries

    from .env import GOAL
    from .experts import expert_path, resample_path, score_path

    config = QueryConfig(**job["config"], workers=0)
    env = config.env_config()
    robot = _robot_from_spec(job["robot"])
    base = CollisionWorld(robot)
    rng = np.random.default_rng(job["np_seed"])
    workspaces = job["workspaces"]  # index -> Workspace
    worlds: dict[int, CollisionWorld] = {}
    pool = _split_workspaces(config, job["split"])
    rows: dict[str, list] = {k: [] for k in ("starts", "goals", "goal_configs", "workspace", "expert_steps")}
    paths = []
    draws = 0
    for w in job["workspace"]:
        for _ in range(config.max_redraws):
            draws += 1
            if w not in workspaces:  # a fallback workspace not shipped with the job
                workspaces[w] = _workspace_list(config, job["robot"])[w]
            if w not in worlds:
                worlds[w] = base.with_obstacles(workspaces[w].obstacles)
            world = worlds[w]
            try:
                q = sample_queries(world, 1, rng, reachable=True, workspace=w,
                                   max_tries=200_000 if len(pool) == 1 else 20_000)[0]
            except InvalidOptionError:
                if len(pool) == 1:
                    raise
                w = int(rng.integers(pool.start, pool.stop))  # no challenging query here: another workspace
                continue
            path = expert_path(world, q.start, q.goal, env, timeout=config.expert_timeout, rng=rng)
            if path is None:
                continue
            tr = score_path(world, path, q.goal, env, workspace=w)
            if len(tr) == 0 or tr.classes[-1] != GOAL:
                continue
            rows["starts"].append(q.start)
            rows["goals"].append(q.goal)
            rows["goal_configs"].append(q.goal_config)
            rows["workspace"].append(w)
            rows["expert_steps"].append(len(resample_path(path, env.step_size)) - 1)
            paths.append(path)
            break
        else:
            raise RuntimeError(f"{config.scenario} {job['split']} chunk {job['chunk']}: no query with a working "
                               f"expert path in {config.max_redraws} draws (workspace {w})")
    dof, k = robot.dof, robot.task_dim
    lengths = [len(p) for p in paths]
    return {
        "starts": np.asarray(rows["starts"], float).reshape(-1, dof),
        "goals": np.asarray(rows["goals"], float).reshape(-1, k),
        "goal_configs": np.asarray(rows["goal_configs"], float).reshape(-1, dof),
        "workspace": np.asarray(rows["workspace"], np.int64),
        "expert_steps": np.asarray(rows["expert_steps"], np.int64),
        "path_points": np.concatenate(paths).reshape(-1, dof) if paths else np.empty((0, dof)),
        "path_offsets": np.concatenate([[0], np.cumsum(lengths)]).astype(np.int64),
        "draws": draws,
    }


def _job(config: QueryConfig, task: dict, spec: dict, workspace_list) -> dict:
    np_ss, ompl_seed = _chunk_seeds(config, task["split"], task["chunk"])
    key = config.key()
    return {**task, "config": key, "robot": spec, "np_seed": np_ss, "ompl_seed": ompl_seed,
            "workspaces": {w: workspace_list[w] for w in sorted(set(task["workspace"]))}}


def _chunk_meta(config: QueryConfig, robot: RobotModel, task: dict) -> dict:
    return {**metadata(config, robot),
            "chunk": {"index": task["index"], "split": task["split"], "chunk": task["chunk"],
                      "count": len(task["workspace"])}}


def _read_chunk(path: Path, config: QueryConfig, robot: RobotModel, task: dict) -> QuerySplit:
    meta, arrays = read_npz(path)
    diff = _differences(meta, _chunk_meta(config, robot, task))
    if diff:
        raise QueryCacheError(f"chunk file {path} was made for something else: " + "; ".join(diff))
    sp = _split_from_arrays(arrays, "chunk", len(task["workspace"]), robot, path,
                            _split_workspaces(config, task["split"]))
    return sp


def build(
    config: QueryConfig,
    *,
    robot: str | RobotModel = "widowx",
    cache_dir: str | os.PathLike | None = None,
    keep_chunks: bool = False,
    progress: bool = True,
) -> QuerySet:
    """Generate the query set of ``config`` (see the module docstring).

    With ``cache_dir``, completed chunks are saved as they finish and valid chunks already there
    are reused (resuming an interrupted build); the final file is written and, unless
    ``keep_chunks``, the chunk files removed. A worker error is raised after the chunks that did
    finish are saved.
    """
    from tqdm import tqdm

    t0 = time.perf_counter()
    robot = resolve_robot(robot)
    spec = _robot_spec(robot)
    final = cache_path(config, cache_dir, robot) if cache_dir is not None else None
    if final is not None:
        final.parent.mkdir(parents=True, exist_ok=True)
    tasks = _tasks(config)
    done: dict[int, QuerySplit] = {}
    if final is not None:
        for task in tasks:
            p = _chunk_path(final, task["index"])
            if p.is_file():
                try:
                    done[task["index"]] = _read_chunk(p, config, robot, task)
                except QueryCacheError as exc:
                    log.warning("regenerating chunk %d: %s", task["index"], exc)
    reused = len(done)
    todo = [t for t in tasks if t["index"] not in done]
    workspace_list = _workspace_list(config, spec) if todo else []
    bar = tqdm(total=sum(len(t["workspace"]) for t in tasks), initial=sum(len(done[i]) for i in done),
               desc=f"{config.scenario} queries", unit="query", file=sys.stderr, disable=not progress,
               dynamic_ncols=True)
    by_index = {t["index"]: t for t in tasks}
    draws = 0

    def finish(index: int, out: dict) -> None:
        nonlocal draws
        task = by_index[index]
        draws += int(out.pop("draws"))
        sp = QuerySplit(**out)
        if final is not None:
            write_npz(_chunk_path(final, index), _chunk_meta(config, robot, task), _split_arrays(sp, "chunk"))
        done[index] = sp
        bar.update(len(sp))

    errors: list[BaseException] = []
    try:
        if config.workers == 0:
            for task in todo:
                finish(task["index"], _run_chunk(_job(config, task, spec, workspace_list)))
        elif todo:
            import multiprocessing as mp

            ctx = mp.get_context("spawn")
            with ProcessPoolExecutor(max_workers=min(config.workers, len(todo)), mp_context=ctx,
                                     max_tasks_per_child=1) as ex:
                pending = {ex.submit(_run_chunk, _job(config, t, spec, workspace_list)): t["index"] for t in todo}
                while pending:
                    finished, _ = wait(pending, return_when=FIRST_COMPLETED)
                    for fut in finished:
                        index = pending.pop(fut)
                        if fut.cancelled():
                            continue
                        try:
                            finish(index, fut.result())
                        except Exception as exc:  # noqa: BLE001 - keep the other chunks, raise at the end
                            if not errors:
                                for other in pending:
                                    other.cancel()
                            errors.append(exc)
                            log.error("chunk %d failed: %s", index, exc)
    finally:
        bar.close()
    if errors:
        raise errors[0]
    dof, k = robot.dof, robot.task_dim
    splits = {s: QuerySplit.concatenate([done[t["index"]] for t in tasks if t["split"] == s], dof, k)
              for s in SPLITS}
    qs = QuerySet(config, robot_record(robot), **splits, path=final,
                  build_info={"chunks_reused": reused, "chunks_built": len(todo), "draws": draws,
                              "seconds": time.perf_counter() - t0})
    if final is not None:
        arrays = {}
        for s in SPLITS:
            arrays.update(_split_arrays(qs.split(s), s))
        write_npz(final, metadata(config, robot), arrays)
        if not keep_chunks:
            for task in tasks:
                for p in (_chunk_path(final, task["index"]), _tmp(_chunk_path(final, task["index"]))):
                    p.unlink(missing_ok=True)
    return qs


def load_or_build(
    config: QueryConfig,
    cache_dir: str | os.PathLike,
    *,
    robot: str | RobotModel = "widowx",
    rebuild: bool = True,
    keep_chunks: bool = False,
    progress: bool = True,
) -> QuerySet:
    """The query set of ``config``, read from ``cache_dir`` or generated and saved there.

    A missing file is built (resuming from chunk files of an interrupted build). A file that is
    corrupt, truncated or made for another config, robot or format version is rebuilt with a
    logged warning, or, with ``rebuild=False``, rejected with :class:`QueryCacheError` (a
    ``ValueError``) naming the mismatch.
    """
    robot = resolve_robot(robot)
    path = cache_path(config, cache_dir, robot)
    if path.exists():
        try:
            return load(path, config, robot=robot)
        except QueryCacheError as exc:
            if not rebuild:
                raise
            log.warning("rebuilding the query cache: %s", exc)
    return build(config, robot=robot, cache_dir=cache_dir, keep_chunks=keep_chunks, progress=progress)


# ---------------------------------------------------------------------------------- CLI
def main(argv: list[str] | None = None) -> int:
    d = QueryConfig("hard")
    ap = argparse.ArgumentParser(prog="python -m training.queries", description=__doc__.split("\n\n")[0],
                                 formatter_class=HelpFormatter)
    ap.add_argument("--scenario", required=True, choices=SCENARIOS, help="which workspaces the queries are in")
    ap.add_argument("--seed", type=int, default=d.seed, help="seed of the queries and of the experts' random choices")
    ap.add_argument("--n-train", type=int, default=d.n_train, help="number of train queries")
    ap.add_argument("--n-test", type=int, default=d.n_test, help="number of test queries")
    ap.add_argument("--n-validation", type=int, default=d.n_validation, help="number of validation queries")
    ap.add_argument("--expert-timeout", type=float, default=d.expert_timeout,
                    help="OMPL time limit per expert path, IK included (s)")
    ap.add_argument("--workers", type=int, default=d.workers,
                    help="worker processes (0: generate in this process; does not change the result)")
    ap.add_argument("--chunk-size", type=int, default=d.chunk_size,
                    help="queries per worker task and per resumable chunk file")
    ap.add_argument("--workspace-seed", type=int, default=d.workspace_seed,
                    help="seed of the vision workspace family")
    ap.add_argument("--robot", default="widowx", help="bundled robot name or URDF path")
    ap.add_argument("--cache", default="cache", help="cache folder")
    ap.add_argument("--no-rebuild", action="store_true", help="fail on a mismatching or corrupt cache file")
    ap.add_argument("--keep-chunks", action="store_true", help="keep the chunk files after the final file")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    try:
        config = QueryConfig(args.scenario, seed=args.seed, n_train=args.n_train, n_test=args.n_test,
                             n_validation=args.n_validation, expert_timeout=args.expert_timeout,
                             workers=args.workers, chunk_size=args.chunk_size,
                             workspace_seed=args.workspace_seed)
    except ValueError as exc:
        ap.error(str(exc))
    t0 = time.perf_counter()
    qs = load_or_build(config, args.cache, robot=args.robot, rebuild=not args.no_rebuild,
                       keep_chunks=args.keep_chunks)
    s = qs.summary()
    print(f"{'read' if qs.from_cache else 'built'} {qs.path} in {time.perf_counter() - t0:.1f} s "
          f"({s['robot']}, {s['scenario']})")
    for split in SPLITS:
        print(f"  {split:<10} {s[split]['queries']:>6} queries, mean expert steps "
              f"{s[split]['mean_expert_steps']:.1f}, mean waypoints {s[split]['mean_waypoints']:.1f}")
    if not qs.from_cache:
        b = qs.build_info
        print(f"  chunks: {b['chunks_built']} generated, {b['chunks_reused']} resumed; {b['draws']} draws")
    return 0


if __name__ == "__main__":
    # Run the importable module's main, so worker processes unpickle training.queries._run_chunk.
    import importlib

    sys.exit(importlib.import_module("training.queries").main())


__all__ = [
    "FORMAT_VERSION",
    "SCENARIOS",
    "SPLITS",
    "QueryCacheError",
    "QueryConfig",
    "QuerySet",
    "QuerySplit",
    "build",
    "cache_path",
    "load",
    "load_or_build",
    "metadata",
    "resolve_robot",
    "robot_record",
]
