"""Imitation baselines (``python -m training.imitation``): the cosine loss, BC learning its
corpus, DAgger labelling the policy's own states, the demonstration cache, smoke runs of both
methods whose policies plan in hybridmp, and resuming."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch

import hybridmp as hm
from hybridmp.mdp import observation
from hybridmp.nmp import NumpyActor, certify, rollout
from hybridmp.scenarios import fixed_workspace
from training.demo_corpus import CorpusConfig, load_or_plan
from training.il_figure import imitation_point, paper_lines, plot, run_record, table
from training.queries import load_shipped
from training.imitation import (
    ImitationConfig,
    ImitationTrainer,
    bc_step,
    cosine_loss,
    main,
    visited_states,
)

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    return tmp_path_factory.mktemp("demos")


def test_the_loss_is_the_cosine_distance_of_the_directions():
    rng = np.random.default_rng(0)
    a = torch.as_tensor(rng.normal(size=(64, 4)))
    unit = a / a.norm(dim=1, keepdim=True)
    assert float(cosine_loss(unit, 3.0 * a)) == pytest.approx(0.0, abs=1e-12)  # a perfect copy (any length)
    assert float(cosine_loss(unit, -a)) == pytest.approx(2.0, abs=1e-12)
    b = torch.as_tensor(rng.normal(size=(64, 4)))
    expected = np.mean([1 - float(x @ y) / float(x.norm() * y.norm()) for x, y in zip(a, b)])
    assert float(cosine_loss(a, b)) == pytest.approx(expected, rel=1e-9)


def test_the_corpus_is_cached_and_extends_a_smaller_one(cache):
    config = CorpusConfig(scenario="simple", chunk=6)
    t0 = time.perf_counter()
    small = load_or_plan(config, 4, cache_dir=cache, workers=0)
    assert small.n_demos == 4 and small.planned_chunks >= 1 and small.drawn >= 4
    assert set(np.unique(small.demo)) == {0, 1, 2, 3}
    np.testing.assert_allclose(np.linalg.norm(small.actions, axis=1), 1.0, atol=1e-9)
    # each demonstration walks from a start toward its goal, one 0.025-rad step per row
    steps = np.linalg.norm(small.joints[1:] - small.joints[:-1], axis=1)[small.demo[1:] == small.demo[:-1]]
    assert np.all(steps <= 0.025 + 1e-9)
    again = load_or_plan(config, 4, cache_dir=cache, workers=0)
    assert again.planned_chunks == 0  # a second run plans nothing
    np.testing.assert_array_equal(again.joints, small.joints)
    bigger = load_or_plan(config, 9, cache_dir=cache, workers=0)
    n_small = len(small)
    np.testing.assert_array_equal(bigger.joints[:n_small], small.joints)  # the first 4 are the same
    assert bigger.n_demos == 9 and time.perf_counter() - t0 < 240
    with pytest.raises(ValueError, match="n must be >= 1"):
        load_or_plan(config, 0, cache_dir=cache)


def test_bc_drives_the_loss_on_a_tiny_corpus_down(cache):
    corpus = load_or_plan(CorpusConfig(scenario="simple", chunk=6), 4, cache_dir=cache, workers=0)
    trainer = ImitationTrainer(ImitationConfig(scenario="simple", smoke=True, run_dir=cache / "bc-run-smoke",
                                               progress=False, lr=1e-3))
    obs = torch.as_tensor(observation(corpus.joints, corpus.goals), dtype=torch.float32)
    target = torch.as_tensor(corpus.actions, dtype=torch.float32)
    first = [bc_step(trainer.actor, trainer.opt, obs, target, None, 5.0) for _ in range(3)][0]
    for _ in range(300):
        last = bc_step(trainer.actor, trainer.opt, obs, target, None, 5.0)
    assert last < 0.3 * first and last < 0.1


def test_a_dagger_round_labels_the_policys_own_states(cache):
    trainer = ImitationTrainer(ImitationConfig(method="dagger", scenario="simple", smoke=True, cache_dir=cache,
                                               run_dir=cache / "dagger-run-smoke", progress=False))
    q = trainer.setup.draw(12, np.random.default_rng(3))
    result = rollout(NumpyActor(trainer.actor), trainer.robot, q.starts, q.goals, mdp=trainer.mdp, max_steps=60)
    first = certify(trainer.setup.worlds, result, world_index=q.workspace)
    failed = ~(result.reached & (first < 0))
    assert failed.any()
    last = visited_states(result, first, which="failed-last", last=5)
    rows = [i for i, _ in last]
    assert set(rows) <= set(np.flatnonzero(failed)) and all(rows.count(i) <= 5 for i in rows)
    world = trainer.setup.worlds[0]
    assert all(world.is_valid(s) for _, s in last)  # never the colliding state
    visited = visited_states(result, first, which="visited", last=5)
    assert len(visited) > len(last)
    picked = last[:4]
    new = trainer.label_states(q, picked, None)
    assert trainer.counters.label_attempts == 4 and trainer.counters.labels >= 1 and len(new) > 0
    # every label is an expert plan from one of the policy's states: its first row is that state
    found = sum(any(np.array_equal(row, s) for row in new.joints) for _, s in picked)
    assert found == trainer.counters.labels
    before = len(trainer.labels)
    trainer.corpus = load_or_plan(trainer.corpus_config, 4, cache_dir=cache, workers=0)
    stats = trainer.dagger_round(None)
    assert len(trainer.labels) > before and stats["charts/labels"] == trainer.counters.labels
    assert trainer.counters.rollouts == 8


@pytest.mark.parametrize("method", ["bc", "dagger"])
def test_smoke_run_end_to_end_and_the_policy_plans_in_hybridmp(tmp_path, cache, method):
    run = tmp_path / f"{method}-smoke"
    result = main(["--method", method, "--scenario", "simple", "--smoke", "--run-dir", str(run), "--cache-dir",
                   str(cache), "--no-progress"])
    assert result["epochs"] == 3 and result["demos"] == 40 and 0.0 <= result["validation"]["success"] <= 1.0
    assert (result["labels"] > 0) == (method == "dagger")
    for name in ("metrics.csv", "curve.png", "checkpoint.pt", "best_policy.pt", "config.json", "result.json"):
        assert (run / name).exists(), name
    text = (run / "metrics.csv").read_text()
    assert text.startswith("epoch,wall_s,name,value") and "losses/train" in text and "eval/test_success" in text
    json.loads((run / "result.json").read_text(), parse_constant=lambda c: pytest.fail(f"non-JSON {c}"))
    planner = hm.Planner("widowx", policy=run / "best_policy.pt")
    sp = load_shipped("simple", "test")
    res = planner.plan(sp.starts[0], hm.EndEffectorGoal(tuple(sp.goals[0])), fixed_workspace("simple").obstacles,
                       timeout=5.0)
    assert res.success and "nmp_steps" in res.extra  # the imitation policy ran (OMPL may finish the path)
    np.testing.assert_array_equal(res.path[0], sp.starts[0])
    # the IL-versus-RL figure reads the run: its validation against the demonstrations it learnt from
    point = imitation_point(run)
    assert point["success"] == result["validation"]["success"] and point["measure"] == "validation"
    assert point["demonstrations"] == 40 + result["labels"] and (point["labels"] > 0) == (method == "dagger")
    assert point["label_attempts"] == result["label_attempts"] >= result["labels"]
    assert point["variant"] == ("bc" if method == "bc" else "dagger (failed-last, every 1 epoch, <= 6 labels a round, "
                                                          "40-demonstration seed)")
    assert point["family"] == ("bc" if method == "bc" else "dagger failed-last 40")
    assert f"| {point['variant']} | {point['demonstrations']:,} | {point['success']:.3f} | validation |" in table([point], [])
    assert "| DDPG-MP shipped | 4,081 | 0.993 | validation |" in table([point], [], [(4081, 0.993, "DDPG-MP shipped")])
    plot([point], [], tmp_path / "il.png", extra=[(4081, 0.993, "DDPG-MP shipped")])
    assert (tmp_path / "il.png").stat().st_size > 10_000
    # the paper's lines are its simple figure's: a figure of another scenario has none
    assert [v for _, v, _ in paper_lines("simple")] == [0.78, 0.80, 0.994] and paper_lines("vision") == []
    # the record committed for the figure gives the same point without the run directory
    kept = tmp_path / "records" / f"{run.name}.json"
    kept.parent.mkdir()
    kept.write_text(json.dumps(run_record(run)))
    assert {**imitation_point(kept), "run": None} == {**point, "run": None}
    assert run_record(run)["command"].startswith(f"python -m training.imitation --method {method} --scenario simple")
    (tmp_path / "other.json").write_text(json.dumps({"config": {}}))
    with pytest.raises(ValueError, match="imitation_record"):
        imitation_point(tmp_path / "other.json")
    # a run still going (no result.json yet): its best test so far, marked as such
    (run / "result.json").unlink()
    with pytest.raises(FileNotFoundError, match="finished"):
        run_record(run)  # an unfinished run is not recorded
    going = imitation_point(run)
    assert going["measure"] == "best test (unfinished)" and going["success"] == max(
        float(line.split(",")[3]) for line in (run / "metrics.csv").read_text().splitlines()
        if ",eval/test_success," in line)
    assert "best test (unfinished)" in table([going], [])


def test_resuming_continues_the_same_run(tmp_path, cache):
    base = ["--method", "bc", "--scenario", "simple", "--smoke", "--cache-dir", str(cache), "--no-progress"]
    main(base + ["--run-dir", str(tmp_path / "once-smoke"), "--epochs", "3"])
    main(base + ["--run-dir", str(tmp_path / "twice-smoke"), "--epochs", "2"])
    with pytest.raises(FileExistsError, match="already holds a run"):
        main(base + ["--run-dir", str(tmp_path / "twice-smoke"), "--epochs", "3"])
    out = main(base + ["--run-dir", str(tmp_path / "twice-smoke"), "--epochs", "3", "--resume"])
    assert out["epochs"] == 3
    a = torch.load(tmp_path / "once-smoke" / "checkpoint.pt", weights_only=False)
    b = torch.load(tmp_path / "twice-smoke" / "checkpoint.pt", weights_only=False)
    for k in a["actor"]:
        torch.testing.assert_close(a["actor"][k], b["actor"][k], rtol=0, atol=0)
    assert a["counters"]["updates"] == b["counters"]["updates"]


def test_sigterm_writes_a_checkpoint_and_the_run_resumes(tmp_path, cache):
    run = tmp_path / "term-smoke"
    cmd = [sys.executable, "-m", "training.imitation", "--method", "bc", "--scenario", "simple", "--smoke",
           "--epochs", "400", "--test-every", "1000", "--run-dir", str(run), "--cache-dir", str(cache),
           "--no-progress"]
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 120
    while not (run / "metrics.csv").exists() and time.time() < deadline:
        time.sleep(0.2)
    time.sleep(1.0)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 143, err[-2000:]
    assert "--resume" in err and "Traceback" not in err
    result = json.loads((run / "result.json").read_text())
    assert result["interrupted"] == "SIGTERM" and 0 < result["epochs"] < 400
    done = main(["--method", "bc", "--scenario", "simple", "--smoke", "--epochs", str(result["epochs"] + 1),
                 "--test-every", "1000", "--run-dir", str(run), "--cache-dir", str(cache), "--no-progress", "--resume"])
    assert done["epochs"] == result["epochs"] + 1


def test_bad_settings_are_refused():
    with pytest.raises(ValueError, match="demos must be >= 1"):
        ImitationConfig(demos=0)
    with pytest.raises(ValueError, match="lr, grad_clip and expert_timeout must be > 0"):
        ImitationConfig(lr=0.0)
    with pytest.raises(ValueError, match="inside the shipped weights"):
        ImitationTrainer(ImitationConfig(run_dir=ROOT / "hybridmp" / "weights" / "x", smoke=True))


def test_help_is_written_for_users():
    out = subprocess.run([sys.executable, "-m", "training.imitation", "--help"], cwd=ROOT, capture_output=True,
                         text=True, check=True, env={**os.environ, "COLUMNS": "200", "PYTHONPATH": str(ROOT)}).stdout
    assert out.startswith("usage: python -m training.imitation")
    assert "Train the DDPG-MP actor by imitation" in out and "readable top to bottom" not in out
    for option in ("--method", "--demos", "--dagger-states", "--cache-dir", "--resume", "--smoke"):
        assert option in out, option
    assert "the last dagger_last of each failed episode" in out.replace("``", "")


def test_a_bc_policy_warm_starts_ddpgmp(tmp_path, cache):
    """``training.ddpgmp --warm-start``: the actor starts as the imitation policy, the corpus's
    demonstrations (whole transitions, true rewards) fill the replay buffer first, and the
    critic is warmed up on them before the actor's first update."""
    from hybridmp.networks import load_policy
    from training.ddpgmp import Config, Trainer

    main(["--method", "bc", "--scenario", "simple", "--smoke", "--run-dir", str(tmp_path / "bc-smoke"),
          "--cache-dir", str(cache), "--no-progress"])
    policy = tmp_path / "bc-smoke" / "best_policy.pt"
    trainer = Trainer(Config(scenario="simple", smoke=True, warm_start=policy, warm_start_demos=40,
                             demo_cache=cache, run_dir=tmp_path / "rl-smoke", progress=False, expert_workers=0))
    critic_before = {k: v.clone() for k, v in trainer.agent.critic.state_dict().items()}
    trainer.warm_start()
    ref = load_policy(policy).actor.state_dict()
    for net in (trainer.agent.actor, trainer.agent.target_actor, trainer.agent.average_actor):
        for k, v in net.state_dict().items():
            torch.testing.assert_close(v, ref[k], rtol=0, atol=0)
    corpus = load_or_plan(trainer_corpus_config(trainer), 40, cache_dir=cache, workers=0)
    assert len(trainer.buffer) == len(corpus) and trainer.counters.demos == 40
    assert set(np.unique(trainer.buffer.rows(np.arange(len(trainer.buffer)))["classes"])) >= {0, 1}  # free, goal
    changed = any(not torch.equal(v, critic_before[k]) for k, v in trainer.agent.critic.state_dict().items())
    assert changed  # the critic learned before any actor update
    # --warm-start-actor-delay: critic-only updates first; --warm-start-anchor: the actor is held
    # near the imitation policy (distance 0 while they agree), with a weight decaying to 0
    from training.agent import anchor_loss, batch_tensors

    held = Trainer(Config(scenario="simple", smoke=True, warm_start=policy, warm_start_demos=40,
                          warm_start_actor_delay=2, warm_start_anchor=2.0, warm_start_anchor_updates=4,
                          demo_cache=cache, run_dir=tmp_path / "rl-held-smoke", progress=False, expert_workers=0))
    held.warm_start()
    b = batch_tensors(held.buffer.sample(16, np.random.default_rng(0)), held.device)
    assert anchor_loss(held.agent.actor, held.anchor_actor(), b).item() < 1e-6
    for _ in range(2):
        assert held.update()["losses/actor"] == 0.0
    for k, v in held.agent.actor.state_dict().items():
        torch.testing.assert_close(v, ref[k], rtol=0, atol=0)  # not yet moved
    assert held.anchor_weight() == 2.0
    held.update()
    assert held.anchor_weight() == 1.5 and any(not torch.equal(v, ref[k]) for k, v in held.agent.actor.state_dict().items())
    for _ in range(4):
        held.update()
    assert held.anchor_weight() == 0.0
    with pytest.raises(ValueError, match="need --warm-start"):
        Config(warm_start_anchor=1.0)
    with pytest.raises(ValueError, match="warm_start_demos needs --warm-start"):
        Config(warm_start_demos=10)
    with pytest.raises(ValueError, match="warm_start_timeout must be positive"):
        Config(warm_start=policy, warm_start_demos=10, warm_start_timeout=0.0)


def trainer_corpus_config(trainer) -> CorpusConfig:
    c = trainer.config
    return CorpusConfig(scenario=c.scenario, robot=c.robot, seed=c.seed, timeout=c.expert_timeout,
                        goal_joints=c.goal_joints, vision_size=trainer.vision_size, max_steps=c.max_steps, chunk=20)
