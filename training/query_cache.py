"""The files of query sets: the cache of built sets, its chunk files, and the shipped sets.

Cache. :func:`training.queries.load_or_build` stores a set as one ``.npz`` named
(:func:`cache_path`) from a hash of the config (all fields but ``workers``), the robot (name,
settings and URDF sha256) and :data:`FORMAT_VERSION`; the file holds a JSON metadata record
(:func:`metadata`) checked on load (:func:`load`; plus the build's counts). Chunks are written
as ``<name>.partNNN.npz`` (via ``.tmp`` + ``os.replace``, never read half-written); an
interrupted build resumes from the valid chunks. :func:`write_npz` and :func:`read_npz` are the
npz I/O of these files (also used by :mod:`training.transitions`).

Shipped sets. Small copies of the simple and hard test and validation sets ship with the
package (:data:`SHIPPED_DIR`, ``training/data/``, see its README): :func:`export_shipped` writes
them (no expert paths, compressed), :func:`load_shipped` reads them without planning anything,
checking the robot record, and :func:`shipped_info` returns their metadata record.

Every public name here is importable from :mod:`training.queries` too.
"""

from __future__ import annotations

import hashlib
import json
import os
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np

from hybridmp.robot import RobotModel, resolve_robot, robot_record
from hybridmp.scenarios import SCENARIOS, SPLITS

from .query_set import (
    _ARRAYS,
    _COUNTS,
    QueryConfig,
    QuerySet,
    QuerySplit,
    _split_stats,
    _split_workspaces,
)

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
_SHIPPED_ARRAYS = _ARRAYS[:5]


class QueryCacheError(ValueError):
    """A cache file is corrupt, truncated, or was made for another config, robot or version."""


class ShippedSetMissingError(QueryCacheError, FileNotFoundError):
    """No shipped query set for a scenario (e.g. vision): both a :class:`QueryCacheError` and a
    ``FileNotFoundError``, so callers that fall back to drawing queries can catch either."""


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


# ---------------------------------------------------------------------------------- chunk files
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
    """The shipped ``test`` or ``validation`` queries of ``scenario`` (simple, hard, vision), without
    planning: starts, goals, goal configurations, workspaces and expert step counts (no expert
    paths: :attr:`QuerySplit.has_paths` is False).

    Raises:
        ShippedSetMissingError (a ``QueryCacheError`` and a ``FileNotFoundError``): no shipped
            set for ``scenario``.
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


__all__ = [
    "FORMAT_VERSION",
    "SHIPPED_DIR",
    "SHIPPED_SPLITS",
    "QueryCacheError",
    "ShippedSetMissingError",
    "cache_path",
    "export_shipped",
    "load",
    "load_shipped",
    "metadata",
    "read_npz",
    "shipped_info",
    "shipped_path",
    "write_npz",
]
