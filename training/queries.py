"""Query sets of the paper's scenarios, each query with an OMPL expert path, cached on disk.

A query set has three splits — ``train``, ``test`` and ``validation`` — of challenging queries
drawn the authors' way (:func:`hybridmp.scenarios.draw_uniform_queries`, ``method="uniform"``):
start and goal configurations independent and uniform within the joint limits, both valid,
both end-effector points at z > 0, an obstacle centre between them. A drawn pair is kept only
when the OMPL expert (:func:`training.experts.expert_path`, to the goal configuration's
end-effector point) plans it within ``expert_timeout`` seconds (the budget) and the path's
stepped walk (:func:`training.experts.score_path`) ends in GOAL; otherwise it counts as
*infeasible* and another pair is drawn. The set records, per split, how many pairs were drawn
and how many were infeasible, and the median start-goal end-effector distance
(:meth:`QuerySet.summary`). ``method="tree"`` keeps the older sampler (goal from a random tree
grown from the start). For ``vision``, train queries use workspaces 0..799 and test and
validation queries only workspaces 800..999 (each split cycles through a seeded permutation of
its workspaces); the workspace family comes from ``workspace_seed``, never from ``seed``.

Training does not need pre-planned queries (the trainer draws fresh ones with
:func:`hybridmp.scenarios.draw_uniform_queries`), so ``n_train`` defaults to 0. Small copies of
the simple and hard test and validation sets ship with the package (``training/data/``, see its
README): :func:`load_shipped` reads them without planning anything.

Generation runs in worker processes (``spawn`` context, one fresh process per chunk of
queries). OMPL and FCL objects are not picklable, so a worker receives plain data (the robot's
URDF path and settings, the chunk's obstacle boxes) and builds its collision worlds itself.

Reproducibility. Every chunk draws from a numpy Generator seeded by ``(seed, split, chunk)``
and, being a fresh process, seeds OMPL's process-global generator (``ompl.util.RNG.setSeed``)
from the same seed before creating any planner. The same :class:`QueryConfig` therefore gives
the same queries *and* the same expert paths, independently of ``workers``. The one caveat is
OMPL's time limit: a search that hits its budget (``expert_timeout``) stops at a
timing-dependent point (path simplification is work-bounded, not clock-bounded). Simple's
experts finish well within it; hard's uniform pairs take about 1 s to plan (several seconds on
a loaded machine), so on a heavily loaded machine a hard search can run out of budget, which
makes its pair infeasible (changing the counts and, through the redraw, the later queries of
its chunk). The shipped sets' ``expert_steps`` come from an earlier, clock-limited
simplification (see ``training/data/README.md``).

Cache. :func:`load_or_build` stores a set as one ``.npz`` named from a hash of the config (all
fields but ``workers``), the robot (name, settings and URDF sha256) and :data:`FORMAT_VERSION`;
the file holds a JSON metadata record checked on load (plus the build's counts). Chunks are
written as ``<name>.partNNN.npz`` (via ``.tmp`` + ``os.replace``, never read half-written); an
interrupted build resumes from the valid chunks. CLI::

    python -m training.queries --scenario hard --cache /work/cache/queries
    python -m training.queries --scenario hard --seed 0 --workers 1 --cache DIR --ship training/data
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
from hybridmp.robot import BUNDLED_ROBOTS, RobotModel, resolve_robot, robot_record  # noqa: F401 - re-exported
from hybridmp.scenarios import QUERY_METHODS, SCENARIOS, SPLITS, check_split, split_workspaces
from hybridmp.scenarios import VISION_HELD_OUT_WORKSPACES as VISION_HELD_OUT  # noqa: F401 - re-exported
from hybridmp.scenarios import VISION_TRAIN_WORKSPACES as VISION_TRAIN  # noqa: F401 - re-exported

log = logging.getLogger(__name__)

FORMAT_VERSION = 2
"""Version of the cache format and of the generation procedure: bump it when either changes
(a changed query sampler or expert in hybridmp/training gives other queries for the same config).
2: queries drawn the authors' way (``method``), infeasible counts recorded, ``n_train`` 0."""
SHIPPED_DIR = Path(__file__).resolve().parent / "data"
"""Folder of the shipped query sets (:func:`load_shipped`)."""
SHIPPED_SPLITS = ("test", "validation")
"""Splits kept in a shipped file."""
_KIND = "hybridmp.training.queries"
_SHIPPED_KIND = "hybridmp.training.queries.shipped"
_ARRAYS = ("starts", "goals", "goal_configs", "workspace", "expert_steps", "path_points", "path_offsets")
_SHIPPED_ARRAYS = _ARRAYS[:5]
WORKSPACE_FAILURES = 3
"""Vision: consecutive infeasible pairs in one workspace after which the query slot moves to
another random workspace of its split (uniform pairs in a cluttered workspace often lie in
different free-space components, and each such pair costs the whole expert budget)."""
_COUNTS = ("drawn", "infeasible", "no_path", "walk_failed", "workspace_switches")
"""Per-chunk build counts: pairs handed to the expert, pairs it failed (no path within the
budget, or a path whose stepped walk does not end in GOAL), and (vision) workspaces given up
for having no challenging query or :data:`WORKSPACE_FAILURES` infeasible pairs in a row."""


class QueryCacheError(ValueError):
    """A cache file is corrupt, truncated, or was made for another config, robot or version."""


class ShippedSetMissingError(QueryCacheError, FileNotFoundError):
    """No shipped query set for a scenario (e.g. vision): both a :class:`QueryCacheError` and a
    ``FileNotFoundError``, so callers that fall back to drawing queries can catch either."""


@dataclass(frozen=True)
class QueryConfig:
    """What query set to make (every field but ``workers`` determines the result)."""

    scenario: str
    """``"simple"``, ``"hard"`` or ``"vision"``."""
    seed: int = 0
    """Seed of the queries and of the experts' random choices."""
    n_train: int = 0
    """Number of train queries (0: the trainer draws fresh queries itself)."""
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
    method: str = "uniform"
    """Query sampler (:func:`hybridmp.scenarios.sample_queries`): ``"uniform"`` (the authors'
    independent uniform start and goal) or ``"tree"`` (goal from a random tree grown from the start)."""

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
        if self.method not in QUERY_METHODS:
            raise ValueError(f"unknown query method {self.method!r}; choose one of {', '.join(QUERY_METHODS)}")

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
    return check_split(split)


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

    @property
    def has_paths(self) -> bool:
        """False for a split read without its expert paths (:func:`load_shipped`)."""
        return len(self) == 0 or bool(self.path_offsets[-1] > 0)

    def expert_path(self, i: int) -> np.ndarray:
        """The OMPL waypoints ``(K, dof)`` of query ``i`` (see :func:`training.experts.resample_path`)."""
        if not -len(self) <= i < len(self):
            raise IndexError(f"query {i} out of range for {len(self)} queries")
        if not self.has_paths:
            raise ValueError("this split holds no expert paths (a shipped set: its expert_steps are stored, "
                             "its paths are not; build the set with training.queries for them)")
        i = i % len(self)
        return self.path_points[self.path_offsets[i]: self.path_offsets[i + 1]]

    def queries(self) -> list:
        """The queries as :class:`hybridmp.scenarios.Query` objects (with no expert information)."""
        from hybridmp.scenarios import Query

        return [Query(self.starts[i].copy(), self.goal_configs[i].copy(), self.goals[i].copy(),
                      int(self.workspace[i])) for i in range(len(self))]

    def ee_distances(self, robot: str | RobotModel = "widowx") -> np.ndarray:
        """``(N,)`` start-goal end-effector distances (m, in task space)."""
        robot = resolve_robot(robot)
        if len(self) == 0:
            return np.empty(0)
        return np.linalg.norm(robot.task_position(self.starts) - self.goals, axis=1)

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
    stats: dict = field(default_factory=dict, compare=False)
    """Per split: the build's counts (pairs ``drawn`` and handed to the expert, ``infeasible``
    ones: ``no_path`` within the budget or ``walk_failed``; ``workspace_switches``) and the
    ``median_ee_distance`` (m) of the kept queries; ``expert_timeout``: the budget (s)."""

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
        """Counts, mean expert steps, infeasible pairs and median end-effector distance per split."""
        out: dict[str, Any] = {"scenario": self.config.scenario, "robot": self.robot["name"],
                               "method": self.config.method,
                               "expert_timeout": self.stats.get("expert_timeout", self.config.expert_timeout)}
        for s in SPLITS:
            sp = self.split(s)
            st = self.stats.get(s, {})
            out[s] = {"queries": len(sp),
                      "mean_expert_steps": float(sp.expert_steps.mean()) if len(sp) else float("nan"),
                      "mean_waypoints": float(np.diff(sp.path_offsets).mean()) if len(sp) else float("nan"),
                      **{k: st.get(k) for k in (*_COUNTS, "median_ee_distance")}}
        return out


def _split_stats(sp: QuerySplit, robot: RobotModel, counts: dict | None) -> dict[str, Any]:
    d = sp.ee_distances(robot)
    out: dict[str, Any] = {k: int((counts or {}).get(k, 0)) for k in _COUNTS} if counts is not None else {}
    out["median_ee_distance"] = float(np.median(d)) if len(d) else None
    return out


# ---------------------------------------------------------------------------------- robot record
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
def write_npz(path: Path, meta: dict, arrays: dict[str, np.ndarray], *, compressed: bool = False) -> None:
    """Write ``arrays`` and the JSON record ``meta`` to ``path`` via a temporary file and a rename."""
    tmp = _tmp(path)
    with open(tmp, "wb") as f:
        (np.savez_compressed if compressed else np.savez)(f, meta=np.array(json.dumps(meta, sort_keys=True)),
                                                          **arrays)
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
    found = meta.get("stats") if isinstance(meta.get("stats"), dict) else {}
    stats = {"expert_timeout": config.expert_timeout,
             **{s: {**(found.get(s) or {}), **_split_stats(splits[s], robot, None)} for s in SPLITS}}
    return QuerySet(config, robot_record(robot), **splits, from_cache=True, path=path,
                    build_info={"chunks_reused": 0, "chunks_built": 0, "seconds": 0.0}, stats=stats)


# ---------------------------------------------------------------------------------- tasks
def _split_workspaces(config: QueryConfig, split: str) -> range:
    return split_workspaces(config.scenario, split)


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
def _vision_workspaces(workspace_seed: int, spec_json: str):
    from hybridmp.scenarios import scenario_workspaces

    return scenario_workspaces("vision", robot=_robot_from_spec_cached(spec_json), workspace_seed=workspace_seed)


def _workspace_list(config: QueryConfig, spec: dict):
    """The scenario's workspaces (vision: the family of ``config.workspace_seed``, never ``seed``)."""
    from hybridmp.scenarios import scenario_workspaces

    if config.scenario == "vision":
        return _vision_workspaces(config.workspace_seed, json.dumps(spec, sort_keys=True))
    return scenario_workspaces(config.scenario)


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
    counts = dict.fromkeys(_COUNTS, 0)
    for w in job["workspace"]:
        failures_here = 0  # consecutive infeasible pairs in workspace w
        for _ in range(config.max_redraws):
            draws += 1
            if len(pool) > 1 and failures_here >= WORKSPACE_FAILURES:
                counts["workspace_switches"] += 1  # pairs here keep failing (split free space): another workspace
                w = int(rng.integers(pool.start, pool.stop))
                failures_here = 0
            if w not in workspaces:  # a fallback workspace not shipped with the job
                workspaces[w] = _workspace_list(config, job["robot"])[w]
            if w not in worlds:
                worlds[w] = base.with_obstacles(workspaces[w].obstacles)
            world = worlds[w]
            try:
                q = sample_queries(world, 1, rng, method=config.method, workspace=w,
                                   max_tries=200_000 if len(pool) == 1 else 20_000)[0]
            except InvalidOptionError:
                if len(pool) == 1:
                    raise
                counts["workspace_switches"] += 1
                w = int(rng.integers(pool.start, pool.stop))  # no challenging query here: another workspace
                failures_here = 0
                continue
            counts["drawn"] += 1
            path = expert_path(world, q.start, q.goal, env, timeout=config.expert_timeout, rng=rng)
            if path is None:
                counts["infeasible"] += 1
                counts["no_path"] += 1
                failures_here += 1
                continue
            tr = score_path(world, path, q.goal, env, workspace=w)
            if len(tr) == 0 or tr.classes[-1] != GOAL:
                counts["infeasible"] += 1
                counts["walk_failed"] += 1
                failures_here += 1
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
        "counts": counts,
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


def _read_chunk(path: Path, config: QueryConfig, robot: RobotModel, task: dict) -> tuple[QuerySplit, dict]:
    """A chunk file's queries and build counts."""
    meta, arrays = read_npz(path)
    diff = _differences(meta, _chunk_meta(config, robot, task))
    if diff:
        raise QueryCacheError(f"chunk file {path} was made for something else: " + "; ".join(diff))
    counts = meta.get("counts")
    if not isinstance(counts, dict) or any(not isinstance(counts.get(k), int) for k in _COUNTS):
        raise QueryCacheError(f"chunk file {path} lacks its build counts")
    sp = _split_from_arrays(arrays, "chunk", len(task["workspace"]), robot, path,
                            _split_workspaces(config, task["split"]))
    return sp, {k: counts[k] for k in _COUNTS}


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
    chunk_counts: dict[int, dict] = {}
    if final is not None:
        for task in tasks:
            p = _chunk_path(final, task["index"])
            if p.is_file():
                try:
                    done[task["index"]], chunk_counts[task["index"]] = _read_chunk(p, config, robot, task)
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
        counts = {k: int(v) for k, v in out.pop("counts").items()}
        sp = QuerySplit(**out)
        if final is not None:
            write_npz(_chunk_path(final, index), {**_chunk_meta(config, robot, task), "counts": counts},
                      _split_arrays(sp, "chunk"))
        done[index] = sp
        chunk_counts[index] = counts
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
    stats: dict[str, Any] = {"expert_timeout": config.expert_timeout}
    for s in SPLITS:
        total = dict.fromkeys(_COUNTS, 0)
        for t in tasks:
            if t["split"] == s:
                for key in _COUNTS:
                    total[key] += chunk_counts[t["index"]][key]
        stats[s] = _split_stats(splits[s], robot, total)
    qs = QuerySet(config, robot_record(robot), **splits, path=final,
                  build_info={"chunks_reused": reused, "chunks_built": len(todo), "draws": draws,
                              "seconds": time.perf_counter() - t0}, stats=stats)
    if final is not None:
        arrays = {}
        for s in SPLITS:
            arrays.update(_split_arrays(qs.split(s), s))
        write_npz(final, {**metadata(config, robot), "stats": stats}, arrays)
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


# ---------------------------------------------------------------------------------- shipped sets
def shipped_path(scenario: str, directory: str | os.PathLike | None = None) -> Path:
    """The shipped file of ``scenario`` (``queries-<scenario>.npz`` in ``directory``, default
    :data:`SHIPPED_DIR`)."""
    if scenario not in SCENARIOS:
        raise ValueError(f"unknown scenario {scenario!r}; choose one of {', '.join(SCENARIOS)}")
    return Path(SHIPPED_DIR if directory is None else directory) / f"queries-{scenario}.npz"


def export_shipped(qs: QuerySet, directory: str | os.PathLike = SHIPPED_DIR, *, command: str = "") -> Path:
    """Write the test and validation splits of ``qs`` (no expert paths) as a small compressed
    npz for :func:`load_shipped`, with the set's config, robot record, counts and ``command``
    (how it was built) in its metadata record. Returns the file's path."""
    path = shipped_path(qs.config.scenario, directory)
    path.parent.mkdir(parents=True, exist_ok=True)
    arrays: dict[str, np.ndarray] = {}
    for s in SHIPPED_SPLITS:
        sp = qs.split(s)
        arrays.update({f"{s}__{n}": getattr(sp, n) for n in _SHIPPED_ARRAYS})
    meta = {"kind": _SHIPPED_KIND, "format_version": FORMAT_VERSION, "config": qs.config.key(),
            "robot": qs.robot, "stats": {k: v for k, v in qs.stats.items() if k not in ("train",)},
            "command": command}
    write_npz(path, meta, arrays, compressed=True)
    return path


def shipped_info(scenario: str, *, directory: str | os.PathLike | None = None) -> dict[str, Any]:
    """The metadata record of a shipped file: ``config``, ``robot``, ``stats`` (budget,
    infeasible counts, median end-effector distances), ``command``, ``format_version``."""
    path = shipped_path(scenario, directory)
    if not path.is_file():
        raise ShippedSetMissingError(f"no shipped query set for {scenario!r} ({path} does not exist)")
    meta, _ = read_npz(path)
    if meta.get("kind") != _SHIPPED_KIND:
        raise QueryCacheError(f"{path} is not a shipped query set (kind {meta.get('kind')!r})")
    return meta


def load_shipped(scenario: str, split: str, *, robot: str | RobotModel = "widowx",
                 directory: str | os.PathLike | None = None) -> QuerySplit:
    """The shipped ``test`` or ``validation`` queries of ``scenario`` (simple, hard), without
    planning: starts, goals, goal configurations, workspaces and expert step counts (no expert
    paths: :attr:`QuerySplit.has_paths` is False).

    Raises:
        ShippedSetMissingError (a ``QueryCacheError`` and a ``FileNotFoundError``): no shipped
            set for ``scenario`` (vision has none).
        QueryCacheError (a ``ValueError``): a corrupt file, or one made for another robot (name,
            settings or URDF content: rebuild it, see ``training/data/README.md``).
    """
    if split not in SHIPPED_SPLITS:
        raise ValueError(f"shipped sets hold the splits {', '.join(SHIPPED_SPLITS)}, not {split!r}")
    path = shipped_path(scenario, directory)
    robot = resolve_robot(robot)
    meta = shipped_info(scenario, directory=directory)
    _, arrays = read_npz(path)
    want = robot_record(robot)
    found = meta.get("robot") or {}
    diff = [f"robot {k} {found.get(k)!r} != {want[k]!r}" for k in want if found.get(k) != want[k]]
    if diff:
        raise QueryCacheError(f"shipped query set {path} was made for another robot: " + "; ".join(diff))
    try:
        starts, goals, goal_configs, workspace, steps = (arrays[f"{split}__{n}"] for n in _SHIPPED_ARRAYS)
    except KeyError as exc:
        raise QueryCacheError(f"shipped query set {path} lacks array {exc}") from None
    n = len(starts)
    dof = robot.dof
    shapes = {"starts": (starts, (n, dof)), "goals": (goals, (n, robot.task_dim)),
              "goal_configs": (goal_configs, (n, dof)), "workspace": (workspace, (n,)), "expert_steps": (steps, (n,))}
    bad = [f"{k} has shape {a.shape}, expected {shape}" for k, (a, shape) in shapes.items() if a.shape != shape]
    if bad:
        raise QueryCacheError(f"shipped query set {path}, split {split}: " + "; ".join(bad))
    return QuerySplit(starts.astype(float), goals.astype(float), goal_configs.astype(float),
                      workspace.astype(np.int64), steps.astype(np.int64), np.empty((0, dof)), np.zeros(n + 1, np.int64))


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
                    help="seed of the vision workspace family (independent of --seed)")
    ap.add_argument("--method", choices=QUERY_METHODS, default=d.method,
                    help="query sampler: the authors' independent uniform pairs, or a goal from a random tree")
    ap.add_argument("--robot", default="widowx", help="bundled robot name or URDF path")
    ap.add_argument("--cache", default="cache", help="cache folder")
    ap.add_argument("--no-rebuild", action="store_true", help="fail on a mismatching or corrupt cache file")
    ap.add_argument("--keep-chunks", action="store_true", help="keep the chunk files after the final file")
    ap.add_argument("--ship", default=None, metavar="DIR",
                    help="also write the test and validation splits (no paths) to DIR/queries-<scenario>.npz")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    try:
        config = QueryConfig(args.scenario, seed=args.seed, n_train=args.n_train, n_test=args.n_test,
                             n_validation=args.n_validation, expert_timeout=args.expert_timeout,
                             workers=args.workers, chunk_size=args.chunk_size,
                             workspace_seed=args.workspace_seed, method=args.method)
    except ValueError as exc:
        ap.error(str(exc))
    t0 = time.perf_counter()
    qs = load_or_build(config, args.cache, robot=args.robot, rebuild=not args.no_rebuild,
                       keep_chunks=args.keep_chunks)
    s = qs.summary()
    print(f"{'read' if qs.from_cache else 'built'} {qs.path} in {time.perf_counter() - t0:.1f} s "
          f"({s['robot']}, {s['scenario']}, method {s['method']}, expert budget {s['expert_timeout']:g} s)")
    for split in SPLITS:
        t = s[split]
        line = (f"  {split:<10} {t['queries']:>6} queries, mean expert steps {t['mean_expert_steps']:.1f}, "
                f"mean waypoints {t['mean_waypoints']:.1f}")
        if t["queries"]:
            line += f", median EE distance {t['median_ee_distance']:.3f} m"
        if t["drawn"] is not None:
            line += f"; {t['drawn']} pairs drawn, {t['infeasible']} infeasible"
        print(line)
    if args.ship is not None:
        command = "python -m training.queries " + " ".join(sys.argv[1:] if argv is None else argv)
        print(f"  shipped {export_shipped(qs, args.ship, command=command)}")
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
    "SHIPPED_DIR",
    "SHIPPED_SPLITS",
    "SPLITS",
    "QueryCacheError",
    "QueryConfig",
    "QuerySet",
    "QuerySplit",
    "ShippedSetMissingError",
    "build",
    "cache_path",
    "export_shipped",
    "load",
    "load_or_build",
    "load_shipped",
    "metadata",
    "resolve_robot",
    "robot_record",
    "shipped_info",
    "shipped_path",
]
