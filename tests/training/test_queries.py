"""Query sets with OMPL experts: splits, reproducibility, the cache and resuming.

Real WidowX, real OMPL, real FCL, real worker processes (no mocks); small sets.
"""

from __future__ import annotations

import logging
import os
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from hybridmp.collision import CollisionWorld
from hybridmp.robot import RobotModel
from hybridmp.scenarios import Workspace, fixed_workspace, is_challenging, vision_workspaces
from training import queries as Q
from training import query_cache
from training.env import GOAL
from training.experts import resample_path, score_path
from training.queries import (
    QueryCacheError,
    QueryConfig,
    build,
    cache_path,
    load,
    load_or_build,
    load_shipped,
    shipped_info,
    shipped_path,
)

ROOT = Path(__file__).resolve().parents[2]
SMALL = {"n_train": 3, "n_test": 1, "n_validation": 1, "chunk_size": 3}
TINY = {"n_train": 1, "n_test": 1, "n_validation": 1, "chunk_size": 1, "workers": 0}


@pytest.fixture(scope="module")
def robot() -> RobotModel:
    return RobotModel.from_name("widowx")


@pytest.fixture(scope="module")
def hard_cache(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("hard-cache")


@pytest.fixture(scope="module")
def hard_set(hard_cache):
    """Built by two worker processes and cached."""
    return load_or_build(QueryConfig("hard", seed=3, workers=2, **SMALL), hard_cache, progress=False)


def _check_split(sp, world_of, robot, config):
    env = config.env_config()
    for i in range(len(sp)):
        world = world_of(int(sp.workspace[i]))
        path = sp.expert_path(i)
        assert np.array_equal(path[0], sp.starts[i])
        assert np.linalg.norm(robot.task_position(path[-1]) - sp.goals[i]) <= config.goal_tolerance
        assert world.first_invalid_segment(path) == -1
        assert sp.expert_steps[i] == len(resample_path(path, config.step_size)) - 1
        tr = score_path(world, path, sp.goals[i], env, workspace=int(sp.workspace[i]))
        assert tr.classes[-1] == GOAL
        np.testing.assert_allclose(robot.task_position(sp.goal_configs[i]), sp.goals[i], atol=1e-12)
        assert world.is_valid(sp.starts[i]) and world.is_valid(sp.goal_configs[i])
        centers = Workspace("w", world.obstacles).obstacle_centers
        assert is_challenging(robot.task_position(sp.starts[i]), sp.goals[i], centers)
        if config.method == "uniform":  # the authors' rule: both end-effector points above the floor
            assert robot.ee_position(sp.starts[i])[2] > 0 and robot.ee_position(sp.goal_configs[i])[2] > 0


def test_hard_set_contents(hard_set, robot):
    cfg = hard_set.config
    world = CollisionWorld(robot, fixed_workspace("hard").obstacles)
    assert not hard_set.from_cache and hard_set.build_info["chunks_built"] == 3
    for split, n in (("train", 3), ("test", 1), ("validation", 1)):
        sp = hard_set.split(split)
        assert len(sp) == n
        assert sp.starts.shape == (n, 4) and sp.goals.shape == (n, 2) and sp.goal_configs.shape == (n, 4)
        assert sp.path_offsets.shape == (n + 1,) and sp.path_offsets[-1] == len(sp.path_points)
        assert np.all(sp.workspace == 0)
        _check_split(sp, lambda w: world, robot, cfg)
    assert np.array_equal(hard_set.expert_path("train", 1), hard_set.train.expert_path(1))
    assert np.array_equal(hard_set.expert_path("train", -1), hard_set.train.expert_path(2))
    with pytest.raises(IndexError):
        hard_set.expert_path("train", 3)
    with pytest.raises(ValueError, match="train, test, validation"):
        hard_set.split("dev")
    # all queries distinct
    starts = np.concatenate([hard_set.split(s).starts for s in Q.SPLITS])
    assert len(np.unique(starts, axis=0)) == len(starts)


def test_second_load_reads_the_file(hard_set, hard_cache):
    t0 = time.perf_counter()
    again = load_or_build(QueryConfig("hard", seed=3, workers=2, **SMALL), hard_cache, progress=False)
    assert again.from_cache and again.path == hard_set.path
    assert time.perf_counter() - t0 < 2.0
    assert again.equals(hard_set)
    assert sorted(p.name for p in hard_cache.iterdir()) == [hard_set.path.name]  # chunks cleaned up


def test_same_seed_same_queries_any_workers(hard_set):
    """In-process generation (workers=0) reproduces the 2-worker build bit for bit, expert paths
    included. Simple: its expert searches and path simplifications finish well within their time
    limits even on a loaded machine (hard's simplification can use its whole 0.5 s, see the
    module docstring); for hard the queries themselves must agree."""
    cfg = QueryConfig("simple", seed=3, workers=2, **SMALL)
    two = build(cfg, progress=False)
    again = build(replace(cfg, workers=0), progress=False)
    assert again.path is None and again.equals(two)
    hard = build(QueryConfig("hard", seed=3, workers=0, **SMALL), progress=False)
    if any(hard.stats[s]["no_path"] != hard_set.stats[s]["no_path"] for s in Q.SPLITS):
        # a search that hits its time budget is not reproducible (the module docstring): on a
        # machine loaded by other jobs one build dropped a pair the other kept
        pytest.skip(f"an expert search hit its {hard.config.expert_timeout} s budget in one build only: "
                    f"no_path {[hard.stats[s]['no_path'] for s in Q.SPLITS]} vs "
                    f"{[hard_set.stats[s]['no_path'] for s in Q.SPLITS]}")
    for s in Q.SPLITS:
        for name in ("starts", "goals", "goal_configs", "workspace"):
            assert np.array_equal(getattr(hard.split(s), name), getattr(hard_set.split(s), name))
    other = build(QueryConfig("hard", seed=4, workers=0, n_train=1, n_test=0, n_validation=0), progress=False)
    assert not np.array_equal(other.train.starts, hard_set.train.starts[:1])


def test_unknown_scenario_raises():
    with pytest.raises(ValueError, match="simple, hard, vision"):
        QueryConfig("maze")
    with pytest.raises(ValueError):
        QueryConfig("hard", n_train=-1)
    with pytest.raises(ValueError):
        QueryConfig("hard", expert_timeout=0)


def test_defaults():
    cfg = QueryConfig("hard")
    assert cfg.n_train == 0 and cfg.n_test == 200 and cfg.n_validation == 1000  # the trainer draws its own
    assert cfg.method == "uniform" and cfg.workspace_seed == 0 and Q.FORMAT_VERSION == 2
    assert cache_path(cfg, "c") != cache_path(replace(cfg, method="tree"), "c")
    with pytest.raises(ValueError, match="query method"):
        QueryConfig("hard", method="grid")


def test_vision_workspace_assignment():
    cfg = QueryConfig("vision", seed=1, n_train=2000)
    train = Q._assign_workspaces(cfg, "train")
    test = Q._assign_workspaces(cfg, "test")
    val = Q._assign_workspaces(cfg, "validation")
    assert len(train) == 2000 and len(test) == 200 and len(val) == 1000
    assert train.min() >= 0 and train.max() <= 799
    counts = np.bincount(train, minlength=800)
    assert counts.min() == 2 and counts.max() == 3  # cycles through every train workspace
    assert sorted(test.tolist()) == list(range(800, 1000))
    assert val.min() >= 800 and val.max() <= 999
    assert np.array_equal(train, Q._assign_workspaces(QueryConfig("vision", seed=1, n_train=2000), "train"))


def test_vision_splits_respect_the_workspace_split(robot):
    cfg = QueryConfig("vision", seed=2, n_train=1, n_test=1, n_validation=1, chunk_size=1, workers=2,
                      expert_timeout=2.0)
    qs = build(cfg, progress=False)
    assert qs.train.workspace.max() < 800
    assert qs.test.workspace.min() >= 800 and qs.validation.workspace.min() >= 800
    ws = Q._workspace_list(cfg, Q._robot_spec(robot))  # the family the build used (cached)
    assert len(ws) == 1000
    base = CollisionWorld(robot)
    worlds = {}

    def world_of(w):
        if w not in worlds:
            worlds[w] = base.with_obstacles(ws[w].obstacles)
        return worlds[w]

    for s in Q.SPLITS:
        _check_split(qs.split(s), world_of, robot, cfg)


def test_vision_family_comes_from_workspace_seed_not_seed(robot):
    """Any experiment seed gives the workspace_seed's family (the one the shipped sets and the
    reward model use); only workspace_seed changes it."""
    from hybridmp.scenarios import vision_workspaces

    spec = Q._robot_spec(robot)
    first = [w.params for w in vision_workspaces(4, seed=0, robot=robot)]
    for seed in (0, 7):
        ws = Q._workspace_list(QueryConfig("vision", seed=seed), spec)
        assert [w.params for w in ws[:4]] == first
    assert [w.params for w in vision_workspaces(4, seed=7, robot=robot)] != first
    assert Q._job(QueryConfig("vision", seed=7), {"index": 0, "split": "test", "chunk": 0, "workspace": [800]},
                  spec, ws)["workspaces"][800].params == ws[800].params


# ------------------------------------------------------------------ budget and infeasible pairs
def test_build_records_budget_and_infeasible_counts(tmp_path, robot):
    """Every drawn pair is kept or counted infeasible; the counts, the budget and the median
    end-effector distance are recorded in the file and survive a reload and a resume. (Steps of
    0.25 rad make the stepped walk of some expert paths fail: infeasible pairs, deterministically.)"""
    cfg = QueryConfig("simple", seed=1, n_test=3, n_validation=1, chunk_size=2, workers=0, step_size=0.25,
                      expert_timeout=4.0)
    qs = load_or_build(cfg, tmp_path, keep_chunks=True, progress=False)
    st = qs.stats
    assert st["expert_timeout"] == 4.0
    total_infeasible = 0
    for s, n in (("test", 3), ("validation", 1)):
        c = st[s]
        assert c["drawn"] == n + c["infeasible"] and c["infeasible"] == c["no_path"] + c["walk_failed"]
        assert c["median_ee_distance"] == pytest.approx(np.median(qs.split(s).ee_distances(robot)))
        total_infeasible += c["infeasible"]
    assert total_infeasible >= 1
    assert st["train"]["drawn"] == 0 and st["train"]["median_ee_distance"] is None
    summary = qs.summary()
    assert summary["expert_timeout"] == 4.0 and summary["method"] == "uniform"
    assert summary["test"]["infeasible"] == st["test"]["infeasible"]
    meta, _ = Q.read_npz(qs.path)
    assert meta["stats"] == json_round_trip(st)
    again = load_or_build(cfg, tmp_path, rebuild=False, progress=False)
    assert again.from_cache and again.stats == st
    qs.path.unlink()  # resume from the chunk files: their counts come back too
    resumed = load_or_build(cfg, tmp_path, progress=False)
    assert resumed.build_info["chunks_reused"] == 3 and resumed.stats == st and resumed.equals(qs)


def json_round_trip(obj):
    import json

    return json.loads(json.dumps(obj))


def test_tree_method_is_still_available(robot):
    cfg = QueryConfig("hard", seed=2, n_test=1, n_validation=0, chunk_size=1, workers=0, method="tree")
    qs = build(cfg, progress=False)
    world = CollisionWorld(robot, fixed_workspace("hard").obstacles)
    _check_split(qs.test, lambda w: world, robot, cfg)
    assert qs.summary()["method"] == "tree"


# ------------------------------------------------------------------ shipped sets
@pytest.mark.parametrize("scenario", ["simple", "hard", "vision"])
def test_shipped_sets(scenario, robot):
    info = shipped_info(scenario)
    assert shipped_path(scenario).stat().st_size < 200_000
    cfg = QueryConfig(**info["config"])
    assert cfg.seed == 0 and cfg.method == "uniform" and cfg.scenario == scenario
    assert f"--scenario {scenario}" in info["command"] and "--seed 0" in info["command"]
    assert info["robot"] == Q.robot_record(robot) and info["stats"]["expert_timeout"] == cfg.expert_timeout
    if scenario == "vision":  # the 200 held-out workspaces of the family, never trained on
        spaces = vision_workspaces(robot=robot)
        base = CollisionWorld(robot)
        worlds = {w: base.with_obstacles(spaces[w].obstacles) for w in range(800, 1000)}
    else:
        spaces, worlds = [fixed_workspace(scenario)], {0: CollisionWorld(robot, fixed_workspace(scenario).obstacles)}
    for split, n in (("test", 200), ("validation", 1000)):
        sp = load_shipped(scenario, split)
        c = info["stats"][split]
        assert len(sp) == n == cfg.count(split) and c["drawn"] == n + c["infeasible"]
        assert set(np.unique(sp.workspace)) <= set(worlds)
        for w in np.unique(sp.workspace):
            rows = sp.workspace == w
            world = worlds[w]
            assert np.all(world.is_valid_batch(sp.starts[rows])) and np.all(world.is_valid_batch(sp.goal_configs[rows]))
            centers = Workspace("w", world.obstacles).obstacle_centers
            st = robot.task_position(sp.starts[rows])
            assert all(is_challenging(a, b, centers) for a, b in zip(st, sp.goals[rows]))
        np.testing.assert_allclose(robot.task_position(sp.goal_configs), sp.goals, atol=1e-12)
        assert np.all(robot.ee_position(sp.starts)[:, 2] > 0) and np.all(robot.ee_position(sp.goal_configs)[:, 2] > 0)
        assert np.all(sp.expert_steps >= 1)  # every query was planned and its stepped walk reached the goal
        assert c["median_ee_distance"] == pytest.approx(np.median(sp.ee_distances(robot)))
        assert not sp.has_paths and len(sp.queries()) == n
        with pytest.raises(ValueError, match="no expert paths"):
            sp.expert_path(0)
    if scenario == "simple":  # the shipped set is what the code builds: its first test query, regenerated
        task = {"index": 0, "split": "test", "chunk": 0, "workspace": [0]}
        out = Q._run_chunk(Q._job(cfg, task, Q._robot_spec(robot), Q._workspace_list(cfg, Q._robot_spec(robot))))
        first = load_shipped(scenario, "test")
        assert np.array_equal(out["starts"][0], first.starts[0]) and np.array_equal(out["goals"][0], first.goals[0])
        # expert_steps are not compared: the shipped sets were planned with OMPL's earlier, clock-limited
        # path simplification; the planner now simplifies in one full pass (see training/data/README.md)


def test_shipped_set_of_another_robot_is_rejected(tmp_path):
    with pytest.raises(QueryCacheError, match="robot name 'widowx' != 'planar2'"):
        load_shipped("hard", "test", robot="planar2")
    with pytest.raises(ValueError, match="test, validation"):
        load_shipped("hard", "train")
    with pytest.raises(QueryCacheError, match="no shipped query set"):  # callers fall back to drawing
        load_shipped("hard", "test", directory=tmp_path)


# ------------------------------------------------------------------ cache validation
@pytest.fixture(scope="module")
def tiny_built(tmp_path_factory):
    cfg = QueryConfig("simple", seed=5, **TINY)
    return cfg, load_or_build(cfg, tmp_path_factory.mktemp("tiny"), progress=False)


@pytest.fixture()
def tiny(tiny_built, tmp_path):
    """A fresh cache folder holding the tiny set's file."""
    cfg, qs = tiny_built
    shutil.copy(qs.path, tmp_path / qs.path.name)
    again = load_or_build(cfg, tmp_path, rebuild=False, progress=False)
    assert again.from_cache and again.equals(qs)
    return cfg, again, tmp_path


def test_cache_of_another_config_is_detected(tiny, caplog):
    cfg, qs, cache = tiny
    other = replace(cfg, n_test=0)
    assert cache_path(other, cache) != qs.path
    shutil.copy(qs.path, cache_path(other, cache))
    with pytest.raises(ValueError, match="config n_test 1 != 0"):
        load_or_build(other, cache, rebuild=False, progress=False)
    with caplog.at_level(logging.WARNING, logger="training.queries"):
        rebuilt = load_or_build(other, cache, progress=False)
    assert "rebuilding the query cache" in caplog.text and "n_test" in caplog.text
    assert not rebuilt.from_cache and len(rebuilt.test) == 0 and len(rebuilt.train) == 1
    assert load_or_build(other, cache, rebuild=False, progress=False).from_cache
    hard = QueryConfig("hard", seed=5, **TINY)
    shutil.copy(qs.path, cache_path(hard, cache))
    with pytest.raises(ValueError, match="config scenario 'simple' != 'hard'"):
        load(cache_path(hard, cache), hard)


@pytest.mark.parametrize("damage", ["truncate", "flip", "garbage"])
def test_corrupt_cache_is_detected(tiny, caplog, damage):
    cfg, qs, cache = tiny
    data = qs.path.read_bytes()
    if damage == "truncate":
        qs.path.write_bytes(data[: len(data) // 2])
    elif damage == "flip":
        i = data.index(b"train__starts.npy") + 200  # inside the stored array bytes
        qs.path.write_bytes(data[:i] + bytes([data[i] ^ 0xFF]) + data[i + 1:])
    else:
        qs.path.write_bytes(b"not a zip file at all")
    with pytest.raises(ValueError, match="corrupt or truncated"):
        load_or_build(cfg, cache, rebuild=False, progress=False)
    if damage != "truncate":
        return
    with caplog.at_level(logging.WARNING, logger="training.queries"):
        rebuilt = load_or_build(cfg, cache, progress=False)
    assert "corrupt or truncated" in caplog.text
    assert not rebuilt.from_cache and rebuilt.equals(qs)
    assert load_or_build(cfg, cache, progress=False).from_cache


def test_cache_of_another_robot_is_detected(tiny, tmp_path, robot):
    cfg, qs, cache = tiny
    urdf = tmp_path / "widowx_edited.urdf"
    text = Path(robot.urdf_path).read_text()
    assert 'upper="1.571"' in text
    urdf.write_text(text.replace('upper="1.571"', 'upper="1.5"', 1))
    spec = Q.BUNDLED_ROBOTS["widowx"]
    edited = RobotModel(urdf, fixed_joints=dict(spec.fixed_joints), ee_link=spec.ee_link,
                        ee_offset=spec.ee_offset, task_axes=spec.task_axes, name="widowx")
    target = cache_path(cfg, cache, edited)
    assert target != qs.path
    shutil.copy(qs.path, target)
    with pytest.raises(ValueError, match="robot urdf_sha256"):
        load_or_build(cfg, cache, robot=edited, rebuild=False, progress=False)
    planar = cache_path(cfg, cache, "planar2")
    shutil.copy(qs.path, planar)
    with pytest.raises(QueryCacheError, match="robot name 'widowx' != 'planar2'"):
        load_or_build(cfg, cache, robot="planar2", rebuild=False, progress=False)


def test_cache_of_another_format_version_is_detected(tiny, monkeypatch):
    cfg, qs, cache = tiny
    monkeypatch.setattr(query_cache, "FORMAT_VERSION", query_cache.FORMAT_VERSION + 1)  # read by metadata()
    target = cache_path(cfg, cache)
    assert target != qs.path
    shutil.copy(qs.path, target)
    with pytest.raises(ValueError, match="format version"):
        load_or_build(cfg, cache, rebuild=False, progress=False)


# ------------------------------------------------------------------ resuming
def test_build_resumes_from_chunks(tmp_path, caplog):
    cfg = QueryConfig("simple", seed=6, n_train=2, n_test=1, n_validation=1, chunk_size=1, workers=0)
    first = load_or_build(cfg, tmp_path, keep_chunks=True, progress=False)
    final = first.path
    parts = sorted(tmp_path.glob(f"{final.stem}.part*.npz"))
    assert len(parts) == 4
    final.unlink()  # interrupted before the final file ...
    parts[1].unlink()  # ... and before chunk 1
    parts[2].write_bytes(parts[2].read_bytes()[:100])  # a damaged chunk
    (tmp_path / (parts[3].name + ".tmp")).write_bytes(b"half-written")  # a stray tmp: never read
    with caplog.at_level(logging.WARNING, logger="training.queries"):
        resumed = load_or_build(cfg, tmp_path, keep_chunks=True, progress=False)
    assert "regenerating chunk 2" in caplog.text
    assert resumed.build_info["chunks_reused"] == 2 and resumed.build_info["chunks_built"] == 2
    assert resumed.equals(first)
    # a chunk made for another config is not taken
    other = QueryConfig("simple", seed=7, n_train=1, n_test=0, n_validation=0, chunk_size=1, workers=0)
    build(other, cache_dir=tmp_path, keep_chunks=True, progress=False)
    other_final = cache_path(other, tmp_path)
    shutil.copy(other_final.with_name(f"{other_final.stem}.part000.npz"), parts[0])
    final.unlink()
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="training.queries"):
        third = load_or_build(cfg, tmp_path, progress=False)
    assert "config seed 7 != 6" in caplog.text
    assert third.build_info["chunks_built"] == 1 and third.equals(first)
    assert not list(tmp_path.glob(f"{final.stem}.part*"))  # chunks and tmp files removed


def test_killed_build_resumes(tmp_path):
    """Kill the CLI (and its workers) mid-build; the next build picks up its chunks. (Simple: its
    experts finish far within their budget, so the rebuilt reference does not depend on the load.)"""
    cfg = QueryConfig("simple", seed=8, n_train=3, n_test=1, n_validation=0, chunk_size=1, workers=1)
    final = cache_path(cfg, tmp_path)
    env = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    cmd = [sys.executable, "-m", "training.queries", "--scenario", "simple", "--seed", "8", "--n-train", "3",
           "--n-test", "1", "--n-validation", "0", "--chunk-size", "1", "--workers", "1", "--cache", str(tmp_path)]
    proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)
    try:
        deadline = time.monotonic() + 40
        while time.monotonic() < deadline and not list(tmp_path.glob(f"{final.stem}.part*.npz")):
            assert proc.poll() is None, "the CLI exited early"
            time.sleep(0.05)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    chunks = list(tmp_path.glob(f"{final.stem}.part*.npz"))
    assert chunks and not final.exists()
    resumed = load_or_build(replace(cfg, workers=0), tmp_path, progress=False)
    assert resumed.build_info["chunks_reused"] >= 1
    reference = build(replace(cfg, workers=0), progress=False)
    assert resumed.equals(reference)


def test_cli_summary(tmp_path, capsys):
    rc = Q.main(["--scenario", "simple", "--n-train", "1", "--n-test", "1", "--n-validation", "0",
                 "--workers", "0", "--cache", str(tmp_path)])
    out = capsys.readouterr().out
    assert rc == 0 and "built" in out and "mean expert steps" in out and "train" in out
    assert "expert budget 5 s" in out and "1 pairs drawn" in out and "median EE distance" in out
    Q.main(["--scenario", "simple", "--n-train", "1", "--n-test", "1", "--n-validation", "0",
            "--workers", "0", "--cache", str(tmp_path)])
    assert "read" in capsys.readouterr().out
    with pytest.raises(SystemExit):
        Q.main(["--scenario", "maze", "--cache", str(tmp_path)])
