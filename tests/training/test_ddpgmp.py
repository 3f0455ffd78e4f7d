"""The DDPG-MP trainer: pure updates, HER, experts, smoke runs, resume."""

from __future__ import annotations

import copy
import dataclasses
import json
import time
from pathlib import Path

import numpy as np
import pytest
import torch
from torch import nn

from hybridmp.mdp import COLLISION, FREE, GOAL, MDPConfig, next_joints, rewards
from hybridmp.networks import Actor, Critic, NetworkConfig, observation_scaling
from training.agent import (
    Agent,
    batch_tensors,
    collision_risk,
    critic_loss,
    ddpg_actor_loss,
    demo_bc_loss,
    model_based_actor_loss,
    replace_rows,
    soft_update,
)
from training.ddpgmp import Config, Trainer
from training.env import step_transitions
from training.expert_pool import expert_job
from training.experts import Transitions
from training.replay import ReplayBuffer, her_future

TINY = NetworkConfig(actor_hidden=(8, 8), critic_obs_hidden=(8,), critic_hidden=(8,))


class SmoothModel(nn.Module):
    """A small smooth stand-in for r~/p~ with the TransitionModel interface (float64)."""

    def __init__(self, dof: int, task_dim: int) -> None:
        super().__init__()
        g = torch.Generator().manual_seed(3)
        self.cls = nn.Linear(2 * dof + task_dim, 3).double()
        self.rew = nn.Linear(3, 1).double()
        with torch.no_grad():
            for p in list(self.cls.parameters()) + list(self.rew.parameters()):
                p.copy_(torch.randn(p.shape, generator=g, dtype=torch.float64))

    def forward(self, goals, joints, action, fields=None, index=None):
        logits = self.cls(torch.cat([goals, joints, action], dim=1))
        return logits, self.rew(torch.softmax(logits, 1))[:, 0] + (action ** 2).sum(1)


def _nets(robot, dtype=torch.float64):
    off, scale = observation_scaling(robot)
    torch.manual_seed(0)
    actor, critic = Actor(off, scale, robot.dof, TINY).to(dtype), Critic(off, scale, robot.dof, TINY).to(dtype)
    return actor, critic


def _batch(robot, n=16, dtype=torch.float64, seed=0):
    rng = np.random.default_rng(seed)
    q = robot.random_configurations(n, rng)
    q[:3] = robot.upper - 1e-3  # rows at the joint limits: the step's clip is part of f
    goals = robot.task_position(robot.random_configurations(n, rng))
    t = lambda x: torch.as_tensor(x, dtype=dtype)
    obs = np.concatenate([q, goals], 1)
    return {"obs": t(obs), "joints": t(q), "goals": t(goals), "workspace": torch.zeros(n, dtype=torch.long)}


def _directional_check(loss_fn, params, seed=0, eps=1e-6):
    """Autograd's directional derivative of ``loss_fn()`` along a random direction vs central differences."""
    g = torch.Generator().manual_seed(seed)
    vs = [torch.randn(p.shape, generator=g, dtype=p.dtype) for p in params]
    for p in params:
        p.grad = None
    loss_fn().backward(inputs=params)
    auto = sum((p.grad * v).sum() for p, v in zip(params, vs)).item()
    with torch.no_grad():
        for p, v in zip(params, vs):
            p.add_(eps * v)
        up = loss_fn().item()
        for p, v in zip(params, vs):
            p.sub_(2 * eps * v)
        down = loss_fn().item()
        for p, v in zip(params, vs):
            p.add_(eps * v)
    return auto, (up - down) / (2 * eps)


def test_model_based_actor_gradient_matches_finite_differences(widowx):
    actor, critic = _nets(widowx)
    model = SmoothModel(widowx.dof, widowx.task_dim)
    b = _batch(widowx)
    lo, hi = torch.tensor(widowx.lower), torch.tensor(widowx.upper)

    def loss():
        return model_based_actor_loss(actor, critic, model, b, gamma=0.99, preact_l2=1.0, lower=lo, upper=hi,
                                      step_size=0.025)

    auto, fd = _directional_check(loss, list(actor.parameters()))
    assert abs(auto - fd) <= 1e-6 * max(1.0, abs(fd)), (auto, fd)
    # every path carries gradient: cutting r~, p~ or the step f changes it
    for cut in ("reward", "p_free", "step"):
        m2 = copy.deepcopy(model)
        if cut == "reward":
            m2.rew.weight.data.zero_()
        elif cut == "p_free":
            m2.cls.weight.data.mul_(3.0)
        step = 0.0 if cut == "step" else 0.025  # f(s, a) = s: no gradient through the step

        def loss2(m2=m2, step=step):
            return model_based_actor_loss(actor, critic, m2, b, gamma=0.99, preact_l2=1.0, lower=lo, upper=hi,
                                          step_size=step)

        auto2, fd2 = _directional_check(loss2, list(actor.parameters()))
        assert abs(auto2 - fd2) <= 1e-6 * max(1.0, abs(fd2))
        assert abs(auto2 - auto) > 1e-6, cut


def test_model_based_actor_gradient_through_the_real_reward_model(widowx):
    from training.reward_model import load

    model = load("training/weights/reward_hard.pt")
    for p in model.parameters():
        p.requires_grad_(False)
    actor, critic = _nets(widowx, torch.float32)
    b = _batch(widowx, n=64, dtype=torch.float32, seed=1)
    lo, hi = torch.tensor(widowx.lower, dtype=torch.float32), torch.tensor(widowx.upper, dtype=torch.float32)

    def loss():
        return model_based_actor_loss(actor, critic, model, b, gamma=0.99, preact_l2=0.0, lower=lo, upper=hi,
                                      step_size=0.025)

    auto, fd = _directional_check(loss, list(actor.parameters()), eps=1e-2)
    assert abs(auto - fd) <= 0.05 * abs(fd) + 1e-4, (auto, fd)


def test_collision_risk_ranks_the_states_where_the_actor_steps_into_an_obstacle(widowx, hard_world):
    """--risk-focus ranks replay states by the real reward model's collision probability on the
    actor's own step; the top-ranked states really collide more often under the true step."""
    from training.reward_model import load

    model = load("training/weights/reward_hard.pt")
    actor, _ = _nets(widowx, torch.float32)
    cand = _batch(widowx, n=64, dtype=torch.float32, seed=3)
    risk = collision_risk(actor, model, cand, chunk=24)  # chunks: the same as one pass
    torch.testing.assert_close(risk, collision_risk(actor, model, cand))
    with torch.no_grad():
        a, _ = actor(cand["obs"])
        logits, _ = model(cand["goals"], cand["joints"], a)
    torch.testing.assert_close(risk, torch.softmax(logits, 1)[:, COLLISION])
    top = torch.topk(risk, 8).indices.numpy()
    q0 = cand["joints"].double().numpy()
    q_next, _ = next_joints(q0, a.double().numpy(), widowx.lower, widowx.upper, 0.025)
    ok = hard_world.is_motion_valid_batch(q0, q_next)
    assert (~ok[top]).mean() >= 0.75 > (~ok).mean(), ((~ok[top]).mean(), (~ok).mean())  # 1.0 and 0.375


def test_replace_rows_keeps_the_head_of_the_batch(widowx):
    batch, extra = _batch(widowx, n=16, seed=1), _batch(widowx, n=4, seed=2)
    merged = replace_rows(batch, extra)
    assert set(merged) == set(batch)
    for k in batch:
        torch.testing.assert_close(merged[k], torch.cat([batch[k][:12], extra[k]]))
    with pytest.raises(ValueError, match="do not fit"):
        replace_rows(extra, batch)


def test_risk_focus_run_draws_part_of_the_actor_batch_from_the_riskiest_states(tmp_path, widowx):
    trainer = Trainer(Config(scenario="hard", smoke=True, risk_focus=0.25, risk_scan=500, risk_keep=16,
                             run_dir=tmp_path / "run", progress=False, expert_workers=0))
    trainer.run()
    assert trainer.risk_pool is not None and len(trainer.risk_pool) == 16
    # the pool was ranked by the actor of its cycle, which later updates moved: rank again with the
    # final actor so the comparison below reads one actor (the buffer's contents depend on what
    # the in-process expert found within its wall-clock budget, so they vary with the machine's load)
    trainer.scan_risk()
    pool = trainer.risk_pool
    assert pool is not None and len(pool) == 16 and pool.max() < len(trainer.buffer)
    rows = batch_tensors(trainer.buffer.rows(pool), torch.device("cpu"))
    risk = collision_risk(trainer.agent.actor, trainer.model, rows).numpy()
    other = collision_risk(trainer.agent.actor, trainer.model,
                           batch_tensors(trainer.buffer.sample(500, np.random.default_rng(0)), torch.device("cpu")))
    assert np.median(risk) >= np.quantile(other.numpy(), 0.9)
    import csv

    with open(tmp_path / "run" / "metrics.csv") as f:
        names = {r["name"] for r in csv.DictReader(f)}
    assert {"charts/risk_share", "charts/risk_pool_p"} <= names


def test_demo_bc_loss_clones_only_where_the_critic_prefers_the_demonstration(widowx):
    actor, critic = _nets(widowx)
    b = _batch(widowx, n=32, seed=3)
    with torch.no_grad():
        mine, _ = actor(b["obs"])
    # a perfect copy: loss 0 with and without the filter (the filter keeps no row: Q ties)
    loss, kept = demo_bc_loss(actor, critic, {**b, "actions": mine}, q_filter=False)
    assert loss.item() < 1e-12 and kept.item() == 1.0
    g = torch.Generator().manual_seed(4)
    demo = nn.functional.normalize(torch.randn(32, 4, generator=g, dtype=torch.float64), dim=1)
    b = {**b, "actions": demo}
    dist = 1 - nn.functional.cosine_similarity(mine, demo, dim=-1)
    with torch.no_grad():
        better = (critic(b["obs"], demo) > critic(b["obs"], mine)).double()
    assert 0 < better.mean().item() < 1  # the filter has rows to keep and rows to drop here
    loss, kept = demo_bc_loss(actor, critic, b)
    torch.testing.assert_close(loss, (better * dist).mean())
    torch.testing.assert_close(kept, better.mean())
    torch.testing.assert_close(demo_bc_loss(actor, critic, b, q_filter=False)[0], dist.mean())
    # gradients reach the actor only, and a step on it alone brings it closer to the kept rows
    actor.zero_grad()
    critic.zero_grad()
    loss.backward()
    assert all(p.grad is None or not p.grad.any() for p in critic.parameters())
    opt = torch.optim.SGD(actor.parameters(), lr=0.05)
    opt.step()
    with torch.no_grad():
        after, _ = actor(b["obs"])
    kept_rows = better.bool()
    assert (1 - nn.functional.cosine_similarity(after, demo, dim=-1))[kept_rows].mean() < dist[kept_rows].mean()


def test_demo_bc_run_flags_the_demonstrations_and_clones_them(tmp_path, widowx):
    trainer = Trainer(Config(scenario="hard", smoke=True, demo_bc=1.0, demo_bc_batch=16, run_dir=tmp_path / "run",
                             progress=False, expert_workers=0))
    trainer.run()
    flags = trainer.buffer.data["demo"][: len(trainer.buffer)]
    assert trainer.counters.demos > 0 and 0 < flags.sum() < len(flags)
    # the flagged rows are the demonstrations': each starts at a state and walks in 0.025-rad steps to the goal
    demo_rows = trainer.buffer.rows(trainer.buffer.demo_rows())
    assert (demo_rows["classes"] == GOAL).sum() == trainer.counters.demos
    import csv

    with open(tmp_path / "run" / "metrics.csv") as f:
        rows = [r for r in csv.DictReader(f) if r["name"] in ("losses/demo_bc", "charts/demo_bc_kept")]
    assert {r["name"] for r in rows} == {"losses/demo_bc", "charts/demo_bc_kept"}
    assert all(0 <= float(r["value"]) <= (2 if r["name"] == "losses/demo_bc" else 1) for r in rows)
    # the flag survives a checkpoint, and a buffer state without it (older checkpoints) loads unflagged
    again = ReplayBuffer.from_state(trainer.buffer.state(), widowx.dof, widowx.task_dim)
    np.testing.assert_array_equal(again.data["demo"][: len(again)], flags)
    old = {k: v for k, v in trainer.buffer.state().items() if k != "demo"}
    assert not ReplayBuffer.from_state(old, widowx.dof, widowx.task_dim).data["demo"].any()
    with pytest.raises(ValueError, match="demo_bc needs expert demonstrations"):
        Config(variant="ddpg", demo_bc=1.0)


def test_a_shielded_run_explores_through_the_planners_shield(tmp_path, widowx):
    """``--shield``: the stored exploration steps are the shielded ones (shielding them again
    changes next to nothing), and the run's tests roll out through the shield too."""
    from hybridmp.shield import shield_for

    trainer = Trainer(Config(scenario="hard", smoke=True, shield=1e-3, run_dir=tmp_path / "run", progress=False,
                             expert_workers=0))
    episodes, q, _ = trainer.collect()
    world = trainer.setup.worlds[0]
    shield = shield_for(world, 1e-3)
    joints = np.concatenate([e.joints for e in episodes])
    actions = np.ascontiguousarray(np.concatenate([e.actions for e in episodes]), np.float64)
    again = actions / np.linalg.norm(actions, axis=1, keepdims=True)
    changed = shield.apply(joints, again, step_size=trainer.mdp.step_size)
    assert len(joints) > 50 and changed <= 0.05 * len(joints)
    assert " --shield 0.001" in Config.command_of(trainer.config.to_json())
    from training.evaluate import evaluate_actor

    ev, split = trainer.test(trainer.test_set), trainer.test_set
    ref = evaluate_actor(trainer.agent.actor, trainer.setup.worlds, split.starts, split.goals, workspace=split.workspace,
                         expert_steps=split.expert_steps, mdp=trainer.mdp, shield=1e-3)
    np.testing.assert_array_equal(ev.solved, ref.solved)
    for bad in (-0.001, 0.05):
        with pytest.raises(ValueError, match="shield must be 0"):
            Config(scenario="hard", shield=bad)


def test_plain_actor_and_critic_losses(widowx):
    actor, critic = _nets(widowx)
    t_actor, t_critic = copy.deepcopy(actor), copy.deepcopy(critic)
    b = _batch(widowx, n=8)
    b.update(next_obs=b["obs"] + 0.01, actions=torch.nn.functional.normalize(torch.ones(8, 4, dtype=torch.float64)),
             rewards=torch.full((8,), -0.01, dtype=torch.float64),
             free=torch.tensor([1.0, 0, 1, 1, 0, 1, 1, 1], dtype=torch.float64))
    with torch.no_grad():
        a_next, _ = t_actor(b["next_obs"])
        y = b["rewards"] + 0.99 * b["free"] * t_critic(b["next_obs"], a_next)
        expected = ((critic(b["obs"], b["actions"]) - y) ** 2).mean()
    assert torch.allclose(critic_loss(critic, t_actor, t_critic, b, 0.99, 0.0), expected)
    reg = sum((m.weight ** 2).sum() for m in critic.modules() if isinstance(m, nn.Linear))
    assert torch.allclose(critic_loss(critic, t_actor, t_critic, b, 0.99, 1e-3), expected + 1e-3 * reg)
    a, pre = actor(b["obs"])
    assert torch.allclose(ddpg_actor_loss(actor, critic, b, 0.5), -critic(b["obs"], a).mean() + 0.5 * (pre ** 2).mean())
    assert torch.allclose(a.norm(dim=1), torch.ones(8, dtype=torch.float64))


def test_soft_update_moves_targets_by_tau(widowx):
    actor, _ = _nets(widowx)
    target = copy.deepcopy(actor)
    with torch.no_grad():
        for p in actor.parameters():
            p.add_(1.0)
    before = [p.clone() for p in target.parameters()]
    soft_update(target, actor, 0.05)
    for t, b0, s in zip(target.parameters(), before, actor.parameters()):
        assert torch.allclose(t, 0.05 * s + 0.95 * b0)


def _episode(robot, world, rng, steps=12):
    q = np.array([0.0, 0.0, 0.0, 0.0])
    goal = np.array([0.3, 0.2])
    rows = []
    mdp = MDPConfig()
    for _ in range(steps):
        d = rng.normal(size=4)
        d /= np.linalg.norm(d)
        nxt, cls, rew, _ = step_transitions(world, q[None], d[None], goal[None], mdp)
        rows.append((q, d, rew[0], nxt[0], cls[0]))
        if cls[0] != FREE:
            break
        q = nxt[0]
    j, a, r, nj, c = (np.asarray(x) for x in zip(*rows))
    return Transitions(j, a, r, nj, c, np.repeat(goal[None], len(rows), 0), np.zeros(len(rows), int))


def test_her_future_relabels_goals_classes_and_rewards(widowx, hard_world):
    rng = np.random.default_rng(1)
    ep = _episode(widowx, hard_world, rng)
    ep.classes[-1] = COLLISION  # the last step collides: it must stay a collision
    ep.rewards[-1] = -1.0
    mdp = MDPConfig()
    her = her_future(ep, widowx, mdp, 4, np.random.default_rng(0))
    assert len(her) == 4 * (len(ep) - 1)  # the final collision has no later reached state
    reached = widowx.task_position(ep.next_joints[ep.classes != COLLISION])
    # every new goal is a point the episode reached, at or after the relabelled step
    for row in range(len(her)):
        t = int(np.flatnonzero((ep.joints == her.joints[row]).all(1))[0])
        later = widowx.task_position(ep.next_joints[t:][ep.classes[t:] != COLLISION])
        assert np.min(np.linalg.norm(later - her.goals[row], axis=1)) < 1e-12
        assert np.min(np.linalg.norm(reached - her.goals[row], axis=1)) < 1e-12
        d = np.linalg.norm(widowx.task_position(her.next_joints[row]) - her.goals[row])
        want = COLLISION if ep.classes[t] == COLLISION else (GOAL if d <= 0.04 else FREE)
        assert her.classes[row] == want
    raw = her.joints + 0.025 * her.actions
    trunc = np.linalg.norm(raw - np.clip(raw, widowx.lower, widowx.upper), axis=1)
    np.testing.assert_allclose(her.rewards, rewards(her.classes, trunc, mdp))
    assert (her.classes == GOAL).any()  # relabelling with the step's own point always reaches


def test_her_future_relabels_goal_joints_rows_with_the_reached_joints(widowx, hard_world):
    ep = _episode(widowx, hard_world, np.random.default_rng(1))
    wide = Transitions(ep.joints, ep.actions, ep.rewards, ep.next_joints, ep.classes,
                       np.concatenate([ep.goals, np.repeat(ep.next_joints[-1:], len(ep), 0)], 1), ep.workspace)
    narrow = her_future(ep, widowx, MDPConfig(), 4, np.random.default_rng(0))
    her = her_future(wide, widowx, MDPConfig(), 4, np.random.default_rng(0))
    assert her.goals.shape == (len(narrow), widowx.task_dim + widowx.dof)
    np.testing.assert_array_equal(her.goals[:, :2], narrow.goals)  # the same draws, the same points
    np.testing.assert_array_equal(her.classes, narrow.classes)
    np.testing.assert_allclose(widowx.task_position(her.goals[:, 2:]), her.goals[:, :2], atol=1e-12)


def test_goal_joints_smoke_run_stores_points_with_their_joints(tmp_path, widowx):
    from hybridmp.networks import load_policy

    trainer = Trainer(Config(scenario="hard", smoke=True, goal_joints=True, run_dir=tmp_path / "run", progress=False,
                             expert_workers=0))
    result = trainer.run()
    assert result["episodes"] == 48 and result["demos"] > 0
    g = trainer.buffer.state()["goals"].astype(float)
    assert g.shape[1] == widowx.task_dim + widowx.dof
    # every stored row (episodes and demonstrations) carries a goal point and joints that reach it
    np.testing.assert_allclose(widowx.task_position(g[:, 2:]), g[:, :2], atol=1e-5)
    pol = load_policy(tmp_path / "run" / "best_policy.pt")
    assert pol.network.goal_joints and pol.actor.obs_dim == 2 * widowx.dof + widowx.task_dim
    assert " --goal-joints" in pol.info["command"] and pol.info["command"].endswith("--smoke")


def test_replay_buffer_ring_and_state_round_trip(widowx, hard_world):
    ep = _episode(widowx, hard_world, np.random.default_rng(2), steps=10)
    buf = ReplayBuffer(25, 4, 2)
    for _ in range(3):
        buf.add(ep)
    assert len(buf) == 25 and buf.added == 3 * len(ep)
    again = ReplayBuffer.from_state(buf.state(), 4, 2)
    for k in buf.data:
        np.testing.assert_array_equal(np.sort(buf.data[k][: len(buf)], axis=0), np.sort(again.data[k][: len(again)], axis=0))
    b = buf.sample(7, np.random.default_rng(0))
    assert b["joints"].shape == (7, 4) and set(b) >= {"rewards", "classes", "next_joints"}


def test_expert_demonstrations_carry_true_rewards(widowx, hard_world):
    rng = np.random.default_rng(5)
    from hybridmp.scenarios import sample_queries

    q = sample_queries(hard_world, 1, rng, challenging=True)[0]
    job = {"scenario": "hard", "robot": "widowx", "workspace": 0, "start": q.start, "goal": q.goal, "timeout": 5.0,
           "seed": 11, "mdp": {"max_steps": 200}}
    tr = expert_job(job)
    assert tr is not None and len(tr) > 3
    assert tr.classes[-1] == GOAL and (tr.classes[:-1] == FREE).all()
    np.testing.assert_allclose(np.linalg.norm(tr.actions, axis=1), 1.0)
    nxt, cls, rew, _ = step_transitions(hard_world, tr.joints, tr.actions, tr.goals, MDPConfig())
    np.testing.assert_array_equal(cls, tr.classes)
    np.testing.assert_allclose(rew, tr.rewards)
    np.testing.assert_allclose(nxt, tr.next_joints)
    again = expert_job(job)  # seeded by the job: the same demonstration
    np.testing.assert_allclose(again.joints, tr.joints)


def test_rescue_jobs_plan_from_the_failure_states_after_the_starts(tmp_path, hard_world):
    trainer = Trainer(Config(scenario="hard", smoke=True, rescue=True, rescue_back=3,
                             run_dir=tmp_path / "run", progress=False, expert_workers=0))
    trainer.config = dataclasses.replace(trainer.config, expert_limit=8)  # (a smoke run caps it at 2)
    episodes, q, success = trainer.collect()
    failed = np.zeros(len(success), bool)
    failed[:3] = True  # three failed episodes (whatever happened): 3 jobs from the start, then rescues
    from training.experts import rescue_start

    rescues = [rescue_start(episodes[i], 3) for i in range(3)]
    jobs = trainer.expert_jobs(q, ~failed, episodes)
    expected = [q.starts[i] for i in range(3)] + [r for r in rescues if r is not None]
    assert len(jobs) == len(expected) > 3
    for job, start in zip(jobs, expected):
        np.testing.assert_array_equal(job["start"], start)
    assert len(trainer.expert_jobs(q, ~failed)) == 3  # without the episodes: the paper's jobs only
    trainer.config = dataclasses.replace(trainer.config, expert_limit=4)
    assert len(trainer.expert_jobs(q, ~failed, episodes)) == 4  # the limit holds, starts first
    demos = [(job, expert_job({**job, "timeout": 2.0})) for job in jobs[3:]]  # real ones (OMPL may fail one)
    demos = [(job, tr) for job, tr in demos if tr is not None]
    assert demos
    for job, tr in demos:  # each from its failure state to the goal
        np.testing.assert_array_equal(tr.joints[0], job["start"])
        assert tr.classes[-1] == GOAL and (tr.classes[:-1] == FREE).all()
    with pytest.raises(ValueError, match="rescue needs expert demonstrations"):
        Config(variant="ddpg", rescue=True)
    with pytest.raises(ValueError, match="rescue_back must be"):
        Config(rescue_back=-1)


def test_planned_queries_come_with_their_demonstrations_and_are_reproducible(tmp_path):
    """``--planned-queries``: every kept query has an expert demonstration from its start to
    GOAL in its own workspace; the job's draws depend on its seed alone; the trainer's episodes run on
    those queries and a failed one's demonstration is the planned path."""
    from training.expert_pool import planned_draws, planned_queries_job

    trainer = Trainer(Config(scenario="vision", smoke=True, planned_queries=True, run_dir=tmp_path / "run",
                             progress=False, expert_workers=0))
    job = trainer.planned_job(0)
    assert job["seed"] == trainer.planned_job(0)["seed"] != trainer.planned_job(1)["seed"]
    out = planned_queries_job(job)
    m = len(out["starts"])
    assert 0 < m <= 16 and out["drawn"] >= m and len(out["demos"]) == m
    for i, tr in enumerate(out["demos"]):
        np.testing.assert_array_equal(tr.joints[0], out["starts"][i])
        assert tr.classes[-1] == GOAL and (tr.classes[:-1] == FREE).all()
        assert (tr.workspace == out["workspace"][i]).all() and np.allclose(tr.goals, out["goals"][i])
        assert out["workspace"][i] in trainer.setup.train_pool
    # the draws depend on the seed alone (which of them OMPL solves in 0.5 s also on the load)
    draws = planned_draws(trainer.setup, job["seed"])
    seq = [next(draws) for _ in range(out["drawn"])]
    for i, at in enumerate(out["index"]):
        np.testing.assert_array_equal(out["starts"][i], seq[at][0])
        np.testing.assert_array_equal(out["goals"][i], seq[at][1])
        assert out["workspace"][i] == seq[at][3]
    assert len(set(out["index"])) == m and out["index"].max() < out["drawn"]
    q = trainer.planned_queries(out)
    assert len(q.starts) == 16
    np.testing.assert_array_equal(q.starts[:m], out["starts"])  # the planned ones first, then top-up draws
    trainer.config = dataclasses.replace(trainer.config, episodes=32)
    result = trainer.run()
    k = trainer.counters
    assert result["episodes"] == 32 and k.planned_drawn >= k.planned_kept > 0 and k.demos > 0
    assert "charts/planned_share" in (tmp_path / "run" / "metrics.csv").read_text()
    # a baseline without experts trains on the same planned queries and never sees their paths
    base = Trainer(Config(scenario="vision", variant="ddpg", smoke=True, planned_queries=True, episodes=16,
                          run_dir=tmp_path / "ddpg", progress=False, expert_workers=0))
    base.run()
    kb = base.counters
    assert kb.episodes == 16 and kb.planned_drawn >= kb.planned_kept > 0 and kb.demos == 0
    assert len(base.buffer) == kb.transitions  # the episodes' own rows, no demonstration rows


@pytest.mark.parametrize("scenario", ["simple", "hard", "vision"])
def test_smoke_run_end_to_end(tmp_path, scenario):
    from hybridmp.networks import load_policy

    t0 = time.perf_counter()
    result = Trainer(Config(scenario=scenario, smoke=True, run_dir=tmp_path / "run", progress=False,
                            expert_workers=0)).run()
    assert result["episodes"] == 48 and result["updates"] > 0
    assert 0.0 <= result["validation"]["success"] <= 1.0
    for name in ("metrics.csv", "curve.png", "checkpoint.pt", "best_policy.pt", "config.json", "result.json"):
        assert (tmp_path / "run" / name).exists(), name
    pol = load_policy(tmp_path / "run" / "best_policy.pt")
    assert pol.scenario == scenario and pol.robot["name"] == "widowx"
    assert "validation" in pol.info
    csv_text = (tmp_path / "run" / "metrics.csv").read_text()
    assert "losses/critic" in csv_text and "eval/test_success" in csv_text and "charts/train_success" in csv_text
    assert "eval/test_success_average" in csv_text and pol.info["weights"] in ("actor", "average")
    assert time.perf_counter() - t0 < 300  # a generous bound against runaway loops, not a benchmark


def test_resumed_run_continues_where_the_checkpoint_left_off(tmp_path):
    """Stop after 2 cycles, resume to 3: the same counters, replay contents and weights as 3 in one go."""
    base = {"scenario": "hard", "variant": "ddpgmp-her", "smoke": True, "progress": False}
    Trainer(Config(**base, episodes=32, run_dir=tmp_path / "a")).run()
    resumed = Trainer(Config(**base, episodes=48, run_dir=tmp_path / "a", resume=True))
    r1 = resumed.run()
    record = json.loads((tmp_path / "a" / "config.json").read_text())  # resumed with a changed budget: recorded
    assert record["config"]["episodes"] == 48 and record["resumed_at_episode"] == 32
    assert record["previous"]["config"]["episodes"] == 32 and "previous" not in record["previous"]
    straight = Trainer(Config(**base, episodes=48, run_dir=tmp_path / "b"))
    r2 = straight.run()
    assert r1["episodes"] == r2["episodes"] == 48 and r1["updates"] == r2["updates"]
    s1, s2 = resumed.buffer.state(), straight.buffer.state()
    for k in ("joints", "actions", "rewards", "next_joints", "classes", "goals"):
        np.testing.assert_array_equal(s1[k], s2[k])
    for p1, p2 in zip(resumed.agent.actor.parameters(), straight.agent.actor.parameters()):
        torch.testing.assert_close(p1, p2)
    with pytest.raises(FileExistsError):
        Trainer(Config(**base, run_dir=tmp_path / "b")).run()
    with pytest.raises(ValueError, match="another config.*pass the checkpoint's settings: --variant ddpgmp-her"):
        Trainer(Config(**{**base, "variant": "ddpg"}, run_dir=tmp_path / "b", resume=True)).run()
    # the episode cap and the learning rates may change on resume (here shorter: smoke caps it at 40)
    longer = Trainer(Config(**base, episodes=48, max_steps=30, actor_lr=1e-4, run_dir=tmp_path / "b", resume=True))
    longer.load_checkpoint()
    assert longer.counters.episodes == 48 and longer.mdp.max_steps == 30
    assert longer.agent.actor_opt.param_groups[0]["lr"] == 1e-4  # the new rate, not the checkpoint's
    assert longer.agent.critic_opt.param_groups[0]["lr"] == 1e-3
    # so may HER (here switched off for a HER variant)
    no_her = Trainer(Config(**base, episodes=48, hindsight=False, run_dir=tmp_path / "b", resume=True))
    no_her.load_checkpoint()
    assert not no_her.config.her and no_her.config.label == "ddpgmp-her without HER"


def test_hindsight_adds_her_to_ddpgmp_with_its_experts(tmp_path, widowx):
    from hybridmp.networks import load_policy

    c = Config(scenario="hard", variant="ddpgmp", hindsight=True)
    assert c.model_based and c.experts and c.her and c.label == "ddpgmp + HER"
    assert c.resolved().run_dir.name == "hard-ddpgmp-withher-s0" and c.resolved().random_action_prob == 0.02
    assert not Config(variant="ddpgmp").her and Config(variant="ddpgmp").label == "ddpgmp"
    trainer = Trainer(Config(scenario="hard", variant="ddpgmp", hindsight=True, smoke=True, run_dir=tmp_path / "run",
                             progress=False, expert_workers=0))
    result = trainer.run()
    assert result["demos"] > 0
    # every exploration step is stored once and relabelled (up to) k = 4 times
    assert trainer.buffer.size > 3 * trainer.counters.transitions
    command = load_policy(tmp_path / "run" / "best_policy.pt").info["command"]
    assert " --hindsight True " in command and command.endswith("--expert-workers 0 --smoke")
    # the IL-versus-RL figure's x: the demonstrations consumed by each test, cumulative
    from training.il_figure import ddpgmp_curve

    xs = [d for d, _, _ in ddpgmp_curve(tmp_path / "run")["points"]]
    assert xs == sorted(xs) and xs[-1] == result["demos"] and len(set(xs)) > 1


def test_the_weight_average_follows_the_actor_at_its_rate(widowx):
    import copy

    cfg = Config(scenario="hard", smoke=True, policy_average=0.25).resolved()
    agent = Agent.create(widowx, cfg, torch.device("cpu"))
    before = copy.deepcopy(agent.average_actor.state_dict())
    with torch.no_grad():
        for p in agent.actor.parameters():
            p.add_(1.0)
    soft_update(agent.average_actor, agent.actor, cfg.policy_average)
    for k, v in agent.average_actor.state_dict().items():
        if v.dtype.is_floating_point and k not in ("obs_offset", "obs_scale"):
            torch.testing.assert_close(v, before[k] + 0.25)
    state = agent.state_dict()
    assert "average_actor" in state
    del state["average_actor"]  # a checkpoint from before the average: it restarts at the actor
    agent.load_state_dict(state)
    for a, b in zip(agent.average_actor.parameters(), agent.actor.parameters()):
        torch.testing.assert_close(a, b)


def test_slow_average_starts_at_the_average_on_resume_and_is_tested(tmp_path):
    base = {"scenario": "hard", "smoke": True, "progress": False, "expert_workers": 0, "run_dir": tmp_path / "run"}
    Trainer(Config(**base, episodes=16)).run()
    resumed = Trainer(Config(**base, episodes=32, slow_average=0.5, resume=True))
    resumed.load_checkpoint()  # a checkpoint without the slow average: it starts at the weight average
    for a, b in zip(resumed.agent.slow_actor.parameters(), resumed.agent.average_actor.parameters()):
        torch.testing.assert_close(a, b)
    start = [p.clone() for p in resumed.agent.slow_actor.parameters()]
    resumed.update()  # one update: slow = 0.5 * (slow + the updated actor)
    for s, s0, a in zip(resumed.agent.slow_actor.parameters(), start, resumed.agent.actor.parameters()):
        torch.testing.assert_close(s, 0.5 * (s0 + a))
    Trainer(Config(**base, episodes=32, slow_average=0.5, resume=True)).run()
    import csv

    with open(tmp_path / "run" / "metrics.csv") as f:
        slow = [float(r["value"]) for r in csv.DictReader(f) if r["name"] == "eval/test_success_slow_average"]
    assert len(slow) >= 1 and all(0 <= v <= 1 for v in slow)
    with pytest.raises(ValueError, match="slow_average must be in"):
        Config(slow_average=1.5)


def test_bad_input_is_rejected_clearly(tmp_path):
    with pytest.raises(ValueError, match="unknown scenario"):
        Config(scenario="maze")
    with pytest.raises(ValueError, match="unknown variant"):
        Config(variant="ppo")
    with pytest.raises(ValueError, match="risk_focus needs the reward model"):
        Config(variant="ddpg", risk_focus=0.25)
    with pytest.raises(ValueError, match="risk_focus must be in"):
        Config(risk_focus=1.5)
    with pytest.raises(ValueError, match="risk_focus must be in"):
        Config(risk_focus=0.25, risk_keep=0)
    with pytest.raises(ValueError, match="shipped weights"):
        Trainer(Config(smoke=True, run_dir=Path_weights()))
    with pytest.raises(ValueError, match="scenario 'simple'.*scenario 'hard'"):
        Trainer(Config(scenario="hard", smoke=True, run_dir=tmp_path / "r",
                       reward_model="training/weights/reward_simple.pt"))


def Path_weights():
    from training.paths import PACKAGE_WEIGHTS

    return PACKAGE_WEIGHTS / "run"


def test_batch_tensors_layout(widowx, hard_world):
    ep = _episode(widowx, hard_world, np.random.default_rng(3))
    buf = ReplayBuffer(100, 4, 2)
    buf.add(ep)
    b = batch_tensors(buf.sample(5, np.random.default_rng(0)), torch.device("cpu"))
    assert b["obs"].shape == (5, 6) and torch.equal(b["obs"][:, :4], b["joints"]) and torch.equal(b["obs"][:, 4:], b["goals"])
    assert torch.equal(b["free"], (torch.as_tensor(buf.sample(5, np.random.default_rng(0))["classes"]) == FREE).float())


def test_a_killed_trainer_leaves_no_expert_worker_behind(tmp_path):
    import os
    import signal
    import subprocess
    import sys

    proc = subprocess.Popen([sys.executable, "-m", "training.ddpgmp", "--scenario", "simple", "--smoke",
                             "--episodes", "100000", "--run-dir", str(tmp_path / "run"), "--no-progress"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.time() + 300  # the first checkpoint: ~25 s on an idle machine
        children: list[int] = []
        while time.time() < deadline and not (children and (tmp_path / "run" / "checkpoint.pt").exists()):
            time.sleep(0.5)
            out = subprocess.run(["ps", "-o", "pid=", "--ppid", str(proc.pid)], capture_output=True, text=True,
                                 check=False)
            children = [int(x) for x in out.stdout.split()]
        assert children, "the trainer started no expert worker"
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
        deadline = time.time() + 60  # a worker still importing (spawn) on a loaded machine exits after it
        alive = children
        while alive and time.time() < deadline:
            time.sleep(0.5)
            alive = [c for c in children if os.path.exists(f"/proc/{c}") and
                     "zombie" not in Path(f"/proc/{c}/status").read_text().lower()]
        assert not alive, f"expert workers {alive} outlived the trainer: " + "; ".join(
            Path(f"/proc/{c}/cmdline").read_text().replace("\0", " ")[:120] + " " +
            Path(f"/proc/{c}/status").read_text().split("\n")[2] for c in alive if os.path.exists(f"/proc/{c}"))
        # the run left a checkpoint that a resumed run accepts
        assert (tmp_path / "run" / "checkpoint.pt").exists()
        r = Trainer(Config(scenario="simple", smoke=True, run_dir=tmp_path / "run", resume=True, progress=False,
                           episodes=1, expert_workers=0)).run()
        assert r["episodes"] > 0
    finally:
        if proc.poll() is None:
            proc.kill()
