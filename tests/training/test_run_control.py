"""Runs a user can trust: wall-clock checkpoints that survive a kill, SIGINT / SIGTERM that
write a checkpoint and exit, smoke runs in their own directory, early run-directory checks,
real JSON, the wall-time limit, the command line's help."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from training.ddpgmp import Config, Trainer
from training.ddpgmp_config import _RESUMABLE
from training.run_control import check_run_dir, config_command, json_safe, resume_command

ROOT = Path(__file__).resolve().parents[2]
# A small real run that tests rarely (never within these tests): only the wall clock checkpoints.
TINY = ["--scenario", "simple", "--episodes", "100000", "--test-every", "1000", "--batch-size", "64",
        "--updates-per-cycle", "2", "--replay-size", "20000", "--test-queries", "8", "--max-steps", "40",
        "--no-progress"]


def _start(run_dir: Path, *extra: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "training.ddpgmp", *TINY, "--run-dir", str(run_dir), *extra],
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _wait_for(path: Path, proc: subprocess.Popen, timeout: float = 300.0) -> None:
    deadline = time.time() + timeout
    while not path.exists():
        assert proc.poll() is None, proc.communicate()[1][-2000:]
        assert time.time() < deadline, f"{path} did not appear within {timeout} s"
        time.sleep(0.2)


def test_a_killed_run_resumes_from_its_wall_clock_checkpoint(tmp_path):
    run = tmp_path / "run"
    proc = _start(run, "--checkpoint-every", "1", "--expert-workers", "0")
    try:
        _wait_for(run / "checkpoint.pt", proc)
        time.sleep(3.0)  # a few more cycles: a later checkpoint replaces the first
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
    finally:
        if proc.poll() is None:
            proc.kill()
    blob = torch.load(run / "checkpoint.pt", weights_only=False)
    k = blob["counters"]
    assert k["cycle"] >= 1 and k["history"] == []  # written by the clock: no test has run
    assert blob["config"]["checkpoint_every"] == 1.0
    config = Config(scenario="simple", episodes=k["episodes"] + 16, test_every=1000, batch_size=64,
                    updates_per_cycle=2, replay_size=20000, test_queries=8, max_steps=40, progress=False,
                    run_dir=run, resume=True, checkpoint_every=1.0, expert_workers=0)
    result = Trainer(config).run()
    assert result["episodes"] == k["episodes"] + 16  # continued from the checkpoint, one more cycle


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_a_stop_signal_writes_a_checkpoint_and_exits(tmp_path, sig):
    run = tmp_path / "run"
    proc = _start(run, "--checkpoint-every", "0", "--expert-workers", "1")
    try:
        _wait_for(run / "metrics.csv", proc)  # the first cycle is done
        time.sleep(1.0)
        sent = time.time()
        os.kill(proc.pid, sig)
        out, err = proc.communicate(timeout=60)
        took = time.time() - sent
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 128 + sig.value, err[-2000:]
    assert took < 20, took
    checkpoint = run / "checkpoint.pt"
    assert checkpoint.exists() and checkpoint.stat().st_mtime >= sent - 0.5
    assert "--resume" in err and str(checkpoint) in err
    assert "leaked" not in err and "Traceback" not in err, err[-2000:]
    result = json.loads((run / "result.json").read_text())
    assert result["interrupted"] == sig.name and result["best_test"] is None
    # and the run it wrote resumes
    r = Trainer(Config(scenario="simple", episodes=result["episodes"] + 16, test_every=1000, batch_size=64,
                       updates_per_cycle=2, replay_size=20000, test_queries=8, max_steps=40, progress=False,
                       run_dir=run, resume=True, expert_workers=0)).run()
    assert r["episodes"] == result["episodes"] + 16


def test_smoke_runs_keep_to_their_own_directories(tmp_path):
    assert Config(scenario="vision", smoke=True).resolved().run_dir == Path("runs/vision-ddpgmp-s0-smoke")
    assert Config(scenario="vision").resolved().run_dir == Path("runs/vision-ddpgmp-s0")
    real = tmp_path / "real"
    real.mkdir()
    (real / "config.json").write_text(json.dumps({"config": {"smoke": False}}))
    with pytest.raises(FileExistsError, match="smoke run never shares"):
        check_run_dir(Config(smoke=True, run_dir=real).resolved())
    (real / "config.json").write_text(json.dumps({"config": {"smoke": True}}))
    with pytest.raises(FileExistsError, match="smoke run never shares"):
        check_run_dir(Config(run_dir=real).resolved())


def test_run_directory_mistakes_are_reported_before_any_preparation(tmp_path):
    t0 = time.perf_counter()
    with pytest.raises(FileNotFoundError, match="no checkpoint"):
        Trainer(Config(scenario="vision", resume=True, run_dir=tmp_path / "empty"))
    (tmp_path / "busy").mkdir()
    (tmp_path / "busy" / "checkpoint.pt").write_bytes(b"")
    with pytest.raises(FileExistsError, match="already holds a run"):
        Trainer(Config(scenario="vision", run_dir=tmp_path / "busy"))
    assert time.perf_counter() - t0 < 5.0  # (building the vision scenario takes tens of seconds)


def test_result_json_is_strict_json_and_the_wall_limit_stops_before_it(tmp_path):
    assert json_safe({"a": float("nan"), "b": [1.0, float("inf")], "c": "x"}) == {"a": None, "b": [1.0, None], "c": "x"}
    result = Trainer(Config(scenario="simple", smoke=True, run_dir=tmp_path / "run", progress=False,
                            expert_workers=0, episodes=48, max_wall_time=0.5)).run()
    assert "max-wall-time" in result["stopped"]
    text = (tmp_path / "run" / "result.json").read_text()
    json.loads(text, parse_constant=lambda c: pytest.fail(f"{c} in result.json"))


def test_resume_command_repeats_the_arguments_with_resume():
    assert resume_command(["--scenario", "vision", "--run-dir", "runs/my run"]) == \
        "python -m training.ddpgmp --scenario vision --run-dir 'runs/my run' --resume"
    assert resume_command(["--resume", "--seed", "1"]).count("--resume") == 1


def test_vision_defaults_are_the_studys_choice_and_optional_flags_parse():
    """``python -m training.ddpgmp --scenario vision`` trains the representation study's winner
    (grid view, exact p~, planned queries); simple and hard keep theirs; explicit settings win;
    ``--planned-queries`` / ``--no-planned-queries`` read as flags (their default None means
    the scenario's choice)."""
    import tyro

    from training.imitation import ImitationConfig
    from training.run_control import optional_bool_flags

    def cli(*args):
        return tyro.cli(Config, args=optional_bool_flags(Config, list(args))).resolved()

    v = cli("--scenario", "vision")
    assert (v.view, v.transition_model, v.planned_queries) == ("sdf-local", "exact", True)
    for scenario in ("simple", "hard"):
        h = cli("--scenario", scenario)
        assert (h.transition_model, h.planned_queries) == ("learned", False)
    assert cli("--scenario", "vision", "--no-planned-queries", "--view", "encoder").planned_queries is False
    assert cli("--scenario", "hard", "--planned-queries", "--seed", "2").planned_queries is True
    assert cli("--scenario", "hard", "--planned-queries").planned_queries is True
    assert cli("--hindsight", "--seed", "1").her and not cli("--no-hindsight", "--variant", "ddpgmp-her").her
    assert cli("--scenario", "vision", "--transition-model", "learned").transition_model == "learned"
    assert ImitationConfig(scenario="vision").resolved().view == "sdf-local"
    assert Config.command_of(v.to_json()) == "python -m training.ddpgmp --scenario vision --variant ddpgmp --seed 0"


def test_a_checkpoint_of_another_config_is_refused_with_the_flags_that_resume_it():
    from training.imitation import _RESUMABLE as IMITATION_RESUMABLE
    from training.imitation import ImitationConfig
    from training.run_control import refuse_other_config

    now = Config(scenario="vision").resolved()
    recorded = {**now.to_json(), "goal_joints": True, "view": "encoder", "episodes": 5}  # episodes may change
    with pytest.raises(ValueError, match=r"goal_joints: checkpoint True vs now False.*settings: --goal-joints --view "
                                         r"encoder\)$"):
        refuse_other_config("ck.pt", recorded, now, _RESUMABLE)
    refuse_other_config("ck.pt", {**now.to_json(), "episodes": 5}, now, _RESUMABLE)  # nothing else differs
    il = ImitationConfig(scenario="vision").resolved()
    with pytest.raises(ValueError, match="settings: --view sdf-grid"):
        refuse_other_config("ck.pt", {**il.to_json(), "view": "sdf-grid"}, il, IMITATION_RESUMABLE)


@pytest.mark.parametrize("kind", ["ddpgmp", "imitation"])
def test_the_recorded_command_makes_the_same_config(kind):
    """A shipped policy's model card gives the command that made it: read back by the CLI, it is
    the run's config in every field that changes what the run computes."""
    import dataclasses
    import shlex

    import tyro

    from training.imitation import ImitationConfig

    if kind == "ddpgmp":
        cfg = Config(scenario="vision", view="sdf-grid", transition_model="exact", planned_queries=True, seed=3,
                     episodes=8000, hindsight=True, warm_start=Path("/runs/bc/best_policy.pt"), warm_start_demos=100,
                     warm_start_timeout=0.5, goal_joints=False, run_dir=Path("/tmp/somewhere"), threads=2).resolved()
        base, first, module = Config(scenario="vision", variant=cfg.variant).resolved(), ("scenario", "variant", "seed"), "training.ddpgmp"
    else:
        cfg = ImitationConfig(method="dagger", scenario="hard", demos=14000, seed=2, dagger_states="visited",
                              expert_timeout=0.5, goal_joints=True).resolved()
        base, first, module = ImitationConfig(scenario="hard", method="dagger").resolved(), ("method", "scenario", "demos", "seed"), "training.imitation"
    bookkeeping = {"run_dir", "resume", "progress", "threads", "checkpoint_every", "cache_dir", "demo_cache",
                   "workers", "smoke"}  # where a run writes and how fast: nothing else may be left out
    record = json.loads(json.dumps(cfg.to_json()))  # as runs store it (paths as strings, lists)
    for source in (cfg, record):
        cmd = config_command(module, source, base, first=first)
        assert cmd.startswith(f"python -m {module} --{first[0]} ") and "--run-dir" not in cmd and "--threads" not in cmd
        back = tyro.cli(type(cfg), args=shlex.split(cmd)[3:]).resolved()
        differ = [f.name for f in dataclasses.fields(cfg)
                  if f.name not in bookkeeping and getattr(cfg, f.name) != getattr(back, f.name)]
        assert differ == []
        assert "--episodes 8000 " in cmd if kind == "ddpgmp" else "--dagger-states visited" in cmd
    if kind == "ddpgmp":
        assert "--expert-workers 0" in config_command(module, dataclasses.replace(cfg, expert_workers=0), base)
        # the package's own reward model, recorded by another checkout: still the default
        moved = dict(record, reward_model="/elsewhere/training/weights/reward_vision.pt")
        assert "--reward-model" not in config_command(module, moved, base)


def test_help_is_written_for_users():
    out = subprocess.run([sys.executable, "-m", "training.ddpgmp", "--help"], cwd=ROOT, capture_output=True,
                         text=True, check=True, env={**os.environ, "COLUMNS": "200"}).stdout
    assert out.startswith("usage: python -m training.ddpgmp")
    # option texts wrap at the terminal's width, not where the source's lines broke
    assert "an expert's demonstration plans to it) to actor and critic" in out
    assert "Train a motion-planning policy" in out and "readable top to bottom" not in out
    assert "--checkpoint-every" in out
