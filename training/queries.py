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

Cache. :func:`load_or_build` reads a set from a cache folder, or builds it there (one ``.npz``
per config and robot, resumable chunk files). CLI::

    python -m training.queries --scenario hard --cache /work/cache/queries
    python -m training.queries --scenario hard --seed 0 --workers 1 --cache DIR --ship training/data

This module generates the sets (the tasks, the worker, :func:`build`, :func:`load_or_build`, the
CLI). The data classes (:class:`QueryConfig`, :class:`QuerySplit`, :class:`QuerySet`) are in
:mod:`training.query_set`; the files (cache names and metadata, npz I/O, :func:`load`, chunk
files, and the shipped sets: :func:`shipped_path`, :func:`export_shipped`,
:func:`shipped_info`, :func:`load_shipped`) in :mod:`training.query_cache`. Their names are
importable from here.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import sys
import time
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from functools import lru_cache
from typing import Any

import numpy as np

from hybridmp._cli import HelpFormatter
from hybridmp.robot import BUNDLED_ROBOTS, RobotModel, resolve_robot, robot_record  # noqa: F401 - re-exported
from hybridmp.scenarios import QUERY_METHODS, SCENARIOS, SPLITS
from hybridmp.scenarios import VISION_HELD_OUT_WORKSPACES as VISION_HELD_OUT  # noqa: F401 - re-exported
from hybridmp.scenarios import VISION_TRAIN_WORKSPACES as VISION_TRAIN  # noqa: F401 - re-exported

from .query_cache import (
    FORMAT_VERSION,
    SHIPPED_DIR,
    SHIPPED_SPLITS,
    QueryCacheError,
    ShippedSetMissingError,
    _chunk_meta,
    _chunk_path,
    _read_chunk,
    _robot_from_spec,
    _robot_from_spec_cached,
    _robot_spec,
    _split_arrays,
    _tmp,
    cache_path,
    export_shipped,
    load,
    load_shipped,
    metadata,
    read_npz,  # noqa: F401 - re-exported (training.transitions, tests)
    shipped_info,
    shipped_path,
    write_npz,
)
from .query_set import _COUNTS, QueryConfig, QuerySet, QuerySplit, _split_stats, _split_workspaces

log = logging.getLogger(__name__)

WORKSPACE_FAILURES = 3
"""Vision: consecutive infeasible pairs in one workspace after which the query slot moves to
another random workspace of its split (uniform pairs in a cluttered workspace often lie in
different free-space components, and each such pair costs the whole expert budget)."""


# ---------------------------------------------------------------------------------- tasks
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
