"""DDPG-MP (Jurgenson & Tamar), readable top to bottom: the training loop and main.

    python -m training.ddpgmp --scenario hard                 # DDPG-MP on the hard workspace
    python -m training.ddpgmp --scenario simple --variant ddpg
    python -m training.ddpgmp --scenario hard --resume        # continue a killed run
    python -m training.ddpgmp --scenario vision --smoke       # a minute, end to end

Algorithm (paper, appendix "DDPG-MP Algorithm"): each cycle collects 16 exploration episodes on
fresh training queries; failed episodes get an OMPL expert demonstration (at most 8 per cycle),
scored with the true reward; then 40 updates on batches of 512 from the replay buffer:

* critic: ``y = r + gamma * [free] * Q'(s', pi'(s'))`` (targets), MSE, L2 1e-7 on its weights;
* actor, model-based (Eq. ``ddpg-mp-actor-update``): maximise
  ``r~(s, pi(s)) + gamma * p~(s, pi(s)) * Q(f(s, pi(s)), pi(f(s, pi(s))))`` with the known
  dynamics ``f`` (the MDP step) and the pretrained reward / transition models ``r~``, ``p~``
  (:mod:`training.reward_model`); plain DDPG maximises ``Q(s, pi(s))``; both with L2 1.0 on the
  tanh pre-activation;
* targets: ``theta' <- tau * theta + (1 - tau) * theta'`` with ``tau = 0.05``.

(The config, every field documented, is :class:`Config` in :mod:`training.ddpgmp_config`; the
updates are pure functions in :mod:`training.agent`; the scenario's worlds and queries in
:mod:`training.scenario`; demonstrations planned in worker processes in
:mod:`training.expert_pool`; metrics, curve and progress bar in :mod:`training.run_log`.)

Variants: ``ddpgmp`` (model-based actor + experts, exploration p=0.02, sigma=0.005),
``ddpgmp-noexpert`` and ``ddpgmp-her`` (model-based actor, DDPG exploration p=0.2, sigma=0.05,
the latter with HER 'future'), ``ddpg`` and ``ddpg-her``.

Every ``test_every`` cycles the greedy policy is tested on the 200 test queries; the best test
policy is kept (``best_policy.pt``, the hybridmp policy format) and validated at the end on the
1000 validation queries. A run directory holds ``metrics.csv``, TensorBoard events, ``curve.png``,
``checkpoint.pt`` (everything to resume, replay buffer included, written atomically) and
``config.json``.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from torch import nn

from hybridmp.mdp import GOAL, MDPConfig, observation
from hybridmp.networks import Actor, load_policy, save_policy, view_inputs
from hybridmp.robot import robot_record
from hybridmp.scenarios import VISION_SIZE

from .agent import (
    Agent,
    anchor_loss,
    batch_tensors,
    collision_risk,
    critic_loss,
    ddpg_actor_loss,
    demo_bc_loss,
    embed_rows,
    explore,
    frozen_encoder_path,
    model_based_actor_loss,
    replace_rows,
    soft_update,
)
from .ddpgmp_config import Config
from .env import BatchEnv
from .evaluate import evaluate_actor, goal_rows
from .expert_pool import expert_job, expert_pool, planned_queries_job, share_setup
from .experts import Transitions, rescue_start
from .replay import ReplayBuffer, her_future
from . import checkpoint_io as checkpoints
from .run_control import StopRequest, check_run_dir, cli_main, json_safe, refuse_package_dir, resume_command, stop_pool
from .run_log import MetricsLog, progress_bar
from .scenario import QuerySplitData, Setup, workspace_records

log = logging.getLogger("training.ddpgmp")
SMOKE_VISION_SIZE = 20
"""Workspaces of the vision family a smoke run uses (16 train, 4 held out)."""

# ================================================================================ the trainer
@dataclass
class Counters:
    cycle: int = 0
    episodes: int = 0
    updates: int = 0
    transitions: int = 0
    demos: int = 0
    demo_failures: int = 0
    planned_drawn: int = 0
    """``--planned-queries``: training queries drawn and planned in all ..."""
    planned_kept: int = 0
    """... and those the expert solved (the episodes' queries)."""
    wall: float = 0.0
    best_test: float = -1.0
    best_episode: int = 0
    test_set: str = ""
    """Fingerprint of the test queries the best score was measured on."""
    history: list = field(default_factory=list)


class Trainer:
    """One DDPG-MP run: :meth:`run` trains until the episode or time budget, or the target."""

    def __init__(self, config: Config) -> None:
        self.config = config = config.resolved()
        self.run_dir = Path(config.run_dir)
        refuse_package_dir(self.run_dir)
        torch.set_num_threads(config.threads)
        self.device = torch.device(config.device)
        if self.device.type == "cuda" and not torch.cuda.is_available():
            raise ValueError("--device cuda but no CUDA device is available")
        check_run_dir(config)  # before a minute of preparation, not after it
        self.vision_size = SMOKE_VISION_SIZE if config.smoke else VISION_SIZE
        t_prep = time.perf_counter()
        log.info("preparing %s: %s", config.scenario, "workspaces, occupancy images, collision worlds and queries"
                 if config.scenario == "vision" else "collision world and queries")
        self.setup = Setup.create(config.scenario, robot=config.robot, vision_size=self.vision_size)
        share_setup(self.setup, self.vision_size)  # demonstrations planned in this process reuse it
        self.robot = self.setup.robot
        self.mdp = MDPConfig(max_steps=config.max_steps)
        self.env = BatchEnv(self.setup.worlds, self.mdp)
        self.agent = Agent.create(self.robot, config, self.device)
        self.goal_dim = self.robot.task_dim + (self.robot.dof if config.goal_joints else 0)
        """Width of the goal rows the networks read (and the replay buffer stores)."""
        self.buffer = ReplayBuffer(config.replay_size, self.robot.dof, self.goal_dim)
        seeds = np.random.SeedSequence(config.seed).spawn(3)
        self.rng_env, self.rng_batch, self.rng_expert = (np.random.default_rng(s) for s in seeds)
        self.counters = Counters()
        # What the networks' embed() takes per workspace: the images, or their fixed views
        # (computed once here; the replay buffer stores workspace indices, never images).
        self.net_images = view_inputs(self.agent.actor.config, self.setup.images, encoder=frozen_encoder_path(config),
                                      obstacles=[w.obstacles for w in self.setup.worlds]) \
            if config.scenario == "vision" else None
        self.images_t = torch.as_tensor(self.net_images, device=self.device) if self.net_images is not None else None
        self.model = self.fields = None
        self.risk_pool: np.ndarray | None = None
        """Replay rows of this cycle's riskiest states (``--risk-focus``), else None."""
        self.demo_pool: np.ndarray | None = None
        """``--demo-bc``: the replay rows of expert demonstrations this cycle (buffer row indices)."""
        if config.model_based and config.transition_model == "exact":
            from .box_model import for_setup

            self.model = for_setup(self.setup, self.mdp).to(self.device)
        elif config.model_based:  # (imported here: the plain variants and --help need no reward model)
            from .reward_model import load_for_training

            self.model, self.fields = load_for_training(Path(config.reward_model), scenario=config.scenario,
                                                        robot=self.robot, images=self.setup.images, device=self.device)
        self.lower = torch.tensor(self.robot.lower, dtype=torch.float32, device=self.device)
        self.upper = torch.tensor(self.robot.upper, dtype=torch.float32, device=self.device)
        self.test_set = self.setup.queries("test", config.test_queries)
        self.metrics = MetricsLog(self.run_dir)
        self.learning_starts = 0
        log.info("prepared in %.0f s", time.perf_counter() - t_prep)

    # ------------------------------------------------------------------ exploration
    def collect(self, q: QuerySplitData | None = None) -> tuple[list[Transitions], QuerySplitData, np.ndarray]:
        """Run one cycle of exploration episodes (on ``q``, default fresh draws); their
        transitions, queries and successes."""
        c = self.config
        q = q if q is not None else self.setup.draw(c.episodes_per_cycle, self.rng_env)
        env = self.env
        obs = env.reset(q.starts, q.goals, workspace=q.workspace)
        goals = goal_rows(self.agent.actor, q.goals, q.goal_configs)
        rows: list[list[tuple]] = [[] for _ in range(env.n)]
        emb = None
        if self.agent.actor.encoder is not None:
            with torch.no_grad():
                emb = embed_rows(self.agent.actor, self.images_t, torch.as_tensor(q.workspace, device=self.device))
        while not env.done.all():
            with torch.no_grad():
                o = torch.as_tensor(observation(obs["joints"], goals), device=self.device)
                d, _ = self.agent.actor(o, emb)
            actions = explore(d.cpu().double().numpy(), c.random_action_prob, c.noise_std, self.rng_env)
            if c.shield > 0:
                self._shield(obs["joints"], actions, q.workspace, ~env.done)
            before = obs["joints"]
            obs, rew, _term, _trunc, info = env.step(actions)
            for i in np.flatnonzero(info["active"]):
                rows[i].append((before[i], actions[i], rew[i], info["next_joints"][i], info["classes"][i]))
        episodes = [self._transitions(r, goals[i], q.workspace[i]) for i, r in enumerate(rows)]
        success = np.array([len(e) > 0 and e.classes[-1] == GOAL for e in episodes])
        return episodes, q, success

    def _shield(self, joints: np.ndarray, actions: np.ndarray, workspace: np.ndarray, active: np.ndarray) -> None:
        """``--shield``: the unit ``actions`` ``(N, dof)`` of the ``active`` rows through each row's
        workspace's clearance shield (:func:`hybridmp.shield.shield_for`), in place."""
        from hybridmp.shield import shield_for

        for w in np.unique(workspace[active]):
            rows = np.flatnonzero(active & (workspace == w))
            shield = shield_for(self.setup.worlds[int(w)], self.config.shield)
            if shield is not None:
                a = np.ascontiguousarray(actions[rows], np.float64)
                shield.apply(joints[rows], a, step_size=self.mdp.step_size)
                actions[rows] = a

    def _transitions(self, rows: list[tuple], goal: np.ndarray, w: int) -> Transitions:
        if not rows:
            return Transitions.empty(self.robot.dof, self.goal_dim)
        j, a, r, nj, cl = (np.asarray(x) for x in zip(*rows))
        return Transitions(j, a, r, nj, cl, np.repeat(goal[None], len(rows), 0), np.full(len(rows), w))

    def expert_jobs(self, q: QuerySplitData, success: np.ndarray,
                    episodes: list[Transitions] | None = None, *, planned: int = 0) -> list[dict]:
        """Planning jobs for (at most ``expert_limit``) failed episodes, each with its own seeds
        (so a demonstration does not depend on which process plans it, or when): from the
        query's start (not for the first ``planned`` queries, whose demonstrations exist), then
        (``rescue``, given the cycle's ``episodes``) from where each went wrong."""
        c = self.config
        failed = np.flatnonzero(~success)
        starts = [(i, q.starts[i]) for i in failed if i >= planned]
        if c.rescue and episodes is not None:
            starts += [(i, s) for i in failed if (s := rescue_start(episodes[i], c.rescue_back)) is not None]
        jobs = []
        for i, start in starts[: c.expert_limit]:
            seed = int(self.rng_expert.integers(1, 2**31))
            jobs.append({"scenario": c.scenario, "robot": c.robot, "vision_size": self.vision_size,
                         "workspace": int(q.workspace[i]),
                         "start": np.array(start, float), "goal": q.goals[i], "timeout": c.expert_timeout,
                         "goal_config": q.goal_configs[i] if c.goal_joints else None,
                         "seed": seed, "mdp": dataclasses.asdict(self.mdp)})
        return jobs

    def planned_job(self, cycle: int) -> dict:
        """The ``--planned-queries`` job of cycle ``cycle`` (its seed from the run's seed and the
        cycle alone, whichever process plans it and when)."""
        c = self.config
        seed = int(np.random.SeedSequence([c.seed, 0x9E3779B9, cycle]).generate_state(1)[0])
        return {"scenario": c.scenario, "robot": c.robot, "vision_size": self.vision_size, "n": c.episodes_per_cycle,
                "max_draws": c.planned_max_draws, "timeout": c.planned_timeout, "goal_joints": c.goal_joints,
                "seed": seed, "mdp": dataclasses.asdict(self.mdp)}

    def planned_queries(self, planned: dict) -> QuerySplitData:
        """A cycle's queries: the planned ones first, topped up with fresh draws if too few were."""
        c = self.config
        m = len(planned["starts"])
        q = QuerySplitData(planned["starts"], planned["goals"], planned["workspace"], np.zeros(m, int),
                           planned["goal_configs"])
        if m >= c.episodes_per_cycle:
            return q
        log.debug("only %d of %d queries planned in %d draws: topped up with unplanned draws", m,
                  c.episodes_per_cycle, planned["drawn"])
        extra = self.setup.draw(c.episodes_per_cycle - m, self.rng_env)
        return QuerySplitData(*(np.concatenate([getattr(q, f.name), getattr(extra, f.name)])
                                for f in dataclasses.fields(QuerySplitData)))

    def demonstrations(self, q: QuerySplitData, success: np.ndarray) -> list[Transitions]:
        """Expert demonstrations for the failed episodes, planned here (blocking)."""
        return self._finish([expert_job(j) for j in self.expert_jobs(q, success)])

    def _finish(self, results: list[Transitions | None]) -> list[Transitions]:
        out = [r for r in results if r is not None]
        self.counters.demo_failures += len(results) - len(out)
        self.counters.demos += len(out)
        return out

    # ------------------------------------------------------------------ updates
    def update(self) -> dict[str, float]:
        """One critic, actor and target update on a batch from the replay buffer (critic and
        target critic only during ``warm_start_actor_delay``)."""
        c, ag = self.config, self.agent
        b, lc = self.critic_step()
        if c.warm_start is not None and self.counters.updates < c.warm_start_actor_delay:
            soft_update(ag.target_critic, ag.critic, c.tau)
            self.counters.updates += 1
            return {"losses/critic": lc.item(), "losses/actor": 0.0}
        if self.risk_pool is not None:
            m = min(len(self.risk_pool), max(1, round(c.risk_focus * c.batch_size)))
            pick = self.risk_pool[self.rng_batch.integers(len(self.risk_pool), size=m)]
            b = replace_rows(b, batch_tensors(self.buffer.rows(pick), self.device))
        if c.model_based:
            la = model_based_actor_loss(ag.actor, ag.critic, self.model, b, gamma=c.gamma,
                                        preact_l2=c.actor_preact_l2, lower=self.lower, upper=self.upper,
                                        step_size=self.mdp.step_size, images=self.images_t, fields=self.fields)
        else:
            la = ddpg_actor_loss(ag.actor, ag.critic, b, c.actor_preact_l2, self.images_t)
        weight = self.anchor_weight()
        if weight > 0:
            la = la + weight * anchor_loss(ag.actor, self.anchor_actor(), b, self.images_t)
        extra = {}
        if c.demo_bc > 0 and self.demo_pool is not None and len(self.demo_pool):
            pick = self.demo_pool[self.rng_batch.integers(len(self.demo_pool), size=c.demo_bc_batch)]
            lb, kept = demo_bc_loss(ag.actor, ag.critic, batch_tensors(self.buffer.rows(pick), self.device),
                                    self.images_t, q_filter=c.demo_bc_filter)
            la = la + c.demo_bc * lb
            extra = {"losses/demo_bc": lb.item(), "charts/demo_bc_kept": kept.item()}
        ag.actor_opt.zero_grad()
        la.backward(inputs=list(ag.actor.parameters()))
        nn.utils.clip_grad_norm_(ag.actor.parameters(), c.grad_clip)
        ag.actor_opt.step()
        soft_update(ag.target_actor, ag.actor, c.tau)
        soft_update(ag.target_critic, ag.critic, c.tau)
        if c.policy_average > 0:
            soft_update(ag.average_actor, ag.actor, c.policy_average)
        if c.slow_average > 0:
            soft_update(ag.slow_actor, ag.actor, c.slow_average)
        self.counters.updates += 1
        return {"losses/critic": lc.item(), "losses/actor": la.item(), **extra}

    def warm_start(self) -> None:
        """``--warm-start``: the actor (targets, averages) from a policy file; with
        ``warm_start_demos``, the corpus's demonstrations into the replay buffer and critic-only
        updates on them."""
        c, ag = self.config, self.agent
        pol = load_policy(c.warm_start, robot=self.robot)
        if pol.network != ag.actor.config or pol.actor.obs_dim != ag.actor.obs_dim:
            raise ValueError(f"--warm-start {c.warm_start}: its network ({pol.network}) is not this run's "
                             f"({ag.actor.config})")
        for net in (ag.actor, ag.target_actor, ag.average_actor, ag.slow_actor):
            net.load_state_dict(pol.actor.state_dict())
        log.info("warm start: the actor from %s (%s)", c.warm_start, pol.info.get("command", "?"))
        if not c.warm_start_demos:
            return
        from .demo_corpus import CorpusConfig, load_or_plan

        timeout = c.expert_timeout if c.warm_start_timeout is None else c.warm_start_timeout
        corpus = load_or_plan(CorpusConfig(scenario=c.scenario, robot=c.robot, seed=c.seed, timeout=timeout,
                                           goal_joints=c.goal_joints, vision_size=self.vision_size,
                                           max_steps=c.max_steps, chunk=20 if c.smoke else 250),
                              c.warm_start_demos, cache_dir=c.demo_cache, workers=max(c.expert_workers, 1))
        self.buffer.add(corpus.transitions(), demo=True)
        self.counters.demos += corpus.n_demos
        t0 = time.perf_counter()
        for _ in range(c.warm_start_critic):
            self.critic_step()
            soft_update(ag.target_critic, ag.critic, c.tau)
        log.info("warm start: %d demonstrations (%d transitions) in the replay buffer, %d critic updates in %.0f s",
                 corpus.n_demos, len(corpus), c.warm_start_critic, time.perf_counter() - t0)

    def anchor_weight(self) -> float:
        """``--warm-start-anchor`` at this update: decaying linearly to 0 over
        ``warm_start_anchor_updates`` actor updates (after ``warm_start_actor_delay``)."""
        c = self.config
        if c.warm_start is None or c.warm_start_anchor <= 0:
            return 0.0
        done = max(self.counters.updates - c.warm_start_actor_delay, 0)
        return c.warm_start_anchor * max(1.0 - done / c.warm_start_anchor_updates, 0.0)

    def anchor_actor(self) -> Actor:
        """The frozen imitation policy of ``--warm-start`` (loaded once, also after ``--resume``)."""
        if getattr(self, "_anchor", None) is None:
            pol = load_policy(self.config.warm_start, robot=self.robot)
            self._anchor = pol.actor.to(self.device).eval()
            for p in self._anchor.parameters():
                p.requires_grad_(False)
        return self._anchor

    def critic_step(self) -> tuple[dict, torch.Tensor]:
        """One critic update on a fresh batch from the replay buffer: the batch and its loss."""
        c, ag = self.config, self.agent
        b = batch_tensors(self.buffer.sample(c.batch_size, self.rng_batch), self.device)
        lc = critic_loss(ag.critic, ag.target_actor, ag.target_critic, b, c.gamma, c.critic_l2, self.images_t)
        ag.critic_opt.zero_grad()
        lc.backward()
        nn.utils.clip_grad_norm_(ag.critic.parameters(), c.grad_clip)
        ag.critic_opt.step()
        return b, lc

    def scan_risk(self) -> dict[str, float]:
        """``--risk-focus``: rank ``risk_scan`` replay states by ``collision_risk`` and keep the
        ``risk_keep`` riskiest as this cycle's pool (``self.risk_pool``, buffer row indices)."""
        c = self.config
        idx = self.rng_batch.integers(len(self.buffer), size=min(c.risk_scan, len(self.buffer)))
        risk = collision_risk(self.agent.actor, self.model, batch_tensors(self.buffer.rows(idx), self.device),
                              images=self.images_t, fields=self.fields).cpu().numpy()
        top = np.argsort(-risk, kind="stable")[: c.risk_keep]
        self.risk_pool = idx[top]
        return {"charts/risk_share": float((risk > 0.5).mean()), "charts/risk_pool_p": float(risk[top].mean())}

    # ------------------------------------------------------------------ testing
    def test(self, split: QuerySplitData, actor: Actor | None = None):
        actor = actor or self.agent.actor
        actor.eval()
        ev = evaluate_actor(actor.to("cpu") if self.device.type != "cpu" else actor, self.setup.worlds, split.starts,
                            split.goals, workspace=split.workspace, expert_steps=split.expert_steps, mdp=self.mdp,
                            images=self.net_images, goal_configs=split.goal_configs,
                            shield=self.config.shield or None)
        actor.to(self.device).train()
        return ev

    def write_config(self, *, resumed_at: int | None = None, previous: dict | None = None) -> None:
        """``run_dir/config.json``: the config and the command (and, for a run directory first made
        by ``--resume`` from a copied checkpoint or resumed with changed settings, the episode it
        resumed at; the record it replaces under ``"previous"``)."""
        record = {"config": self.config.to_json(), "command": " ".join(sys.argv)}
        if resumed_at is not None:
            record["resumed_at_episode"] = resumed_at
        if previous is not None:
            record["previous"] = previous
        (self.run_dir / "config.json").write_text(json.dumps(record, indent=1))

    # ------------------------------------------------------------------ the loop
    def run(self) -> dict:
        """Train until the episode budget, the wall-time limit, the target or a stop signal
        (SIGINT / SIGTERM: a checkpoint, then ``result["interrupted"]``)."""
        c = self.config
        if c.resume:
            self.load_checkpoint()
            recorded = self.run_dir / "config.json"
            if not recorded.exists():  # e.g. a compact checkpoint copied to a new folder
                self.write_config(resumed_at=self.counters.episodes)
            else:  # resumed with changed settings (--demo-bc, --rescue, ...): the record says so
                before = json.loads(recorded.read_text())
                now = json.loads(json.dumps(self.config.to_json()))
                if {**before.get("config", {}), "resume": True} != {**now, "resume": True}:
                    self.write_config(resumed_at=self.counters.episodes, previous=before)
        else:
            self.run_dir.mkdir(parents=True, exist_ok=True)
            self.write_config()
            if c.warm_start is not None:
                self.warm_start()
        k = self.counters
        k.test_set = checkpoints.fingerprint(self.test_set)
        bar = progress_bar(c, k.episodes)
        t_start = time.perf_counter() - k.wall
        last_checkpoint = time.perf_counter()
        stop = ""
        pool = expert_pool(c.expert_workers) if (c.experts or c.planned_queries) and c.expert_workers > 0 else None
        pending: list = []
        train_success: list[float] = []
        postfix: dict[str, str] = {}
        planned_next = None  # --planned-queries: the next cycle's job, planning in a worker
        with StopRequest() as signals:
            while not stop:
                times = {}
                t_cycle = t0 = time.perf_counter()
                planned, q = None, None
                if c.planned_queries:
                    planned = planned_next.result() if planned_next is not None else \
                        planned_queries_job(self.planned_job(k.cycle))
                    planned_next = pool.submit(planned_queries_job, self.planned_job(k.cycle + 1)) \
                        if pool is not None else None
                    q = self.planned_queries(planned)
                    k.planned_drawn += planned["drawn"]
                    k.planned_kept += len(planned["starts"])
                times["planned_queries"] = time.perf_counter() - t0
                t0 = time.perf_counter()
                episodes, q, success = self.collect(q)
                times["env"] = time.perf_counter() - t0
                t0 = time.perf_counter()
                n_planned = 0 if planned is None else len(planned["starts"])
                jobs = self.expert_jobs(q, success, episodes, planned=n_planned) if c.experts else []
                demos = []
                if planned is not None and c.experts:  # the failed planned queries' demonstrations: planned already
                    failed = [i for i in np.flatnonzero(~success) if i < n_planned][: c.expert_limit]
                    demos = self._finish([planned["demos"][i] for i in failed])
                    jobs = jobs[: max(c.expert_limit - len(demos), 0)]
                if pool is None:
                    demos += self._finish([expert_job(j) for j in jobs if not signals.requested])
                times["experts"] = time.perf_counter() - t0
                for e in episodes:
                    self.buffer.add(e)
                    if c.her:
                        self.buffer.add(her_future(e, self.robot, self.mdp, c.her_k, self.rng_env))
                for d in demos:
                    self.buffer.add(d, demo=True)
                if pool is not None and not signals.requested:
                    pending.append(pool.map(expert_job, jobs) if jobs else iter(()))
                k.cycle += 1
                k.episodes += len(episodes)
                k.transitions += sum(len(e) for e in episodes)
                t0 = time.perf_counter()
                losses = {}
                if len(self.buffer) >= max(c.batch_size, self.learning_starts):
                    risk = self.scan_risk() if c.risk_focus > 0 else {}
                    self.demo_pool = self.buffer.demo_rows() if c.demo_bc > 0 else None
                    for _ in range(c.updates_per_cycle):
                        if signals.requested:
                            break
                        losses = self.update()
                    losses.update(risk)
                times["updates"] = time.perf_counter() - t0
                t0 = time.perf_counter()
                flush = k.cycle % c.test_every == 0 or k.episodes >= c.episodes
                while pending and (len(pending) > 1 or flush) and not signals.requested:
                    late = self._finish(list(pending.pop(0)))  # the previous cycle's demonstrations
                    for d in late:
                        self.buffer.add(d, demo=True)
                    demos = demos + late
                times["expert_wait"] = time.perf_counter() - t0
                k.wall = time.perf_counter() - t_start
                if signals.requested:
                    stop = f"interrupted by {signals.name}"
                    break
                train_success = (train_success + [float(success.mean())])[-10:]
                scalars = {**losses, "charts/train_success": float(success.mean()), "charts/demos": len(demos),
                           "charts/demos_total": k.demos,
                           "charts/expert_jobs": len(jobs),
                           **({"charts/planned_share": n_planned / max(planned["drawn"], 1)} if planned else {}),
                           "charts/buffer": len(self.buffer), "charts/updates": k.updates,
                           **{f"time/{n}": v for n, v in times.items()}}
                if k.cycle % c.test_every == 0 or k.episodes >= c.episodes:
                    best = self._test_and_keep(scalars)
                    if best >= c.target_success:
                        stop = f"test success {best:.3f} reached the target {c.target_success}"
                    self.save_checkpoint()
                    last_checkpoint = time.perf_counter()
                    self.metrics.curve(k.history, c)
                    postfix.update(test=f"{k.history[-1]['test_success']:.3f}", best=f"{k.best_test:.3f}")
                elif c.checkpoint_every > 0 and time.perf_counter() - last_checkpoint >= c.checkpoint_every:
                    self.save_checkpoint()  # the wall-clock checkpoint: a kill loses at most this interval
                    last_checkpoint = time.perf_counter()
                self.metrics.scalars(k.episodes, k.wall, scalars)
                if bar is not None:
                    postfix.update(train=f"{np.mean(train_success):.2f}", demos=str(k.demos))
                    if losses:
                        postfix.update(critic=f"{losses['losses/critic']:.3g}", actor=f"{losses['losses/actor']:.3g}")
                    bar.set_postfix(postfix, refresh=False)
                    bar.update(len(episodes))
                cycle_time = time.perf_counter() - t_cycle
                if k.episodes >= c.episodes:
                    stop = stop or f"{k.episodes} episodes"
                elif c.max_wall_time and k.wall + cycle_time > c.max_wall_time:
                    # stop before the limit rather than a cycle after it
                    stop = stop or (f"wall time: {k.wall:.0f} s trained, another cycle (~{cycle_time:.0f} s) "
                                    f"would pass --max-wall-time {c.max_wall_time:g} s")
            if bar is not None:
                bar.close()
            stop_pool(pool, now=signals.requested)
            checkpoint = self.save_checkpoint()
            result = {"stopped": stop, "episodes": k.episodes, "updates": k.updates, "wall": k.wall,
                      "best_test": k.best_test if k.best_test >= 0 else None,
                      "best_episode": k.best_episode if k.best_test >= 0 else None, "demos": k.demos}
            if signals.requested:
                result["interrupted"] = signals.name
                log.warning("interrupted by %s: checkpoint written to %s; continue with:\n  %s", signals.name,
                            checkpoint, resume_command())
            elif k.episodes >= c.episodes or "target" in stop:
                result["validation"] = self.validate()
        (self.run_dir / "result.json").write_text(json.dumps(json_safe(result), indent=1, allow_nan=False))
        self.metrics.close()
        log.info("stopped: %s", stop)
        return result

    def _test_and_keep(self, scalars: dict) -> float:
        """Test the actor (and its averages), log it, keep the best as ``best_policy.pt``; the
        best success of this test."""
        c, k = self.config, self.counters
        ev = self.test(self.test_set)
        scalars.update({"eval/test_success": ev.success, "eval/test_collided": ev.collided})
        best, best_actor, which = ev.success, self.agent.actor, "actor"
        entry = {"episodes": k.episodes, "wall": k.wall, "test_success": ev.success}
        for name, rate, actor in (("average", c.policy_average, self.agent.average_actor),
                                  ("slow_average", c.slow_average, self.agent.slow_actor)):
            if rate > 0:
                avg_success = self.test(self.test_set, actor).success
                scalars[f"eval/test_success_{name}"] = entry[f"test_success_{name}"] = avg_success
                if avg_success > best:
                    best, best_actor, which = avg_success, actor, name.replace("_", " ")
        k.history.append(entry)
        if best > k.best_test:
            k.best_test, k.best_episode = best, k.episodes
            self.save_policy(self.run_dir / "best_policy.pt", best, best_actor, which)
        log.info("cycle %d  episodes %d  test %.3f (average %s%s, best %.3f)  wall %.0f s", k.cycle,
                 k.episodes, ev.success, f"{entry['test_success_average']:.3f}" if c.policy_average > 0 else "-",
                 f", slow {entry['test_success_slow_average']:.3f}" if c.slow_average > 0 else "",
                 k.best_test, k.wall)
        return best

    def validate(self) -> dict:
        """The best test policy on the validation queries."""
        pol = load_policy(self.run_dir / "best_policy.pt")
        split = self.setup.queries("validation", self.config.validation_queries)
        ev = self.test(split, pol.actor.to(self.device))
        self.metrics.scalars(self.counters.episodes, self.counters.wall, {"eval/validation_success": ev.success})
        out = ev.summary()
        info = dict(pol.info, validation=out)
        save_policy(self.run_dir / "best_policy.pt", pol.actor.cpu(), mdp=pol.mdp, robot=pol.robot,
                    scenario=pol.scenario, workspace=pol.workspace, info=info)
        log.info("validation success of the best test policy: %.4f on %d queries", ev.success, ev.n)
        return out

    # ------------------------------------------------------------------ files
    def save_policy(self, path: Path, test_success: float, actor: Actor | None = None, which: str = "actor") -> None:
        c, k = self.config, self.counters
        actor = actor or self.agent.actor
        ws = workspace_records(c.scenario)
        record = c.to_json()
        info = {"command": Config.command_of(record),
                "config": record, "episodes": k.episodes, "updates": k.updates, "wall_s": round(k.wall, 1),
                "test_success": test_success, "test_queries": len(self.test_set.starts), "weights": which,
                "machine": f"{os.cpu_count()} CPU cores, torch {torch.__version__}, {c.threads} thread(s)"}
        save_policy(path, _cpu_copy(actor), mdp=dataclasses.asdict(self.mdp), robot=robot_record(self.robot),
                    scenario=c.scenario, workspace=ws, info=info)

    def save_checkpoint(self, *, replay: bool = True) -> Path:
        """Everything to resume (atomic); ``replay=False``: without the replay buffer."""
        return checkpoints.save(self, replay=replay)

    def load_checkpoint(self, path: Path | None = None) -> None:
        """Continue from ``path`` (default: the run's ``checkpoint.pt``, else ``compact.pt``)."""
        checkpoints.load(self, path)


# ================================================================================ helpers
def _cpu_copy(actor: Actor) -> Actor:
    import copy

    return copy.deepcopy(actor).cpu()


DESCRIPTION = " ".join("""Train a motion-planning policy for the WidowX arm with DDPG-MP (Jurgenson & Tamar), or
one of its ablations, on the paper's simple or hard workspace or on the vision family of random workspaces. The
run directory receives the metrics (metrics.csv, TensorBoard, curve.png), checkpoints (at each test and every
--checkpoint-every seconds) and the best test policy (best_policy.pt, which hybridmp.Planner loads). Ctrl-C or
SIGTERM writes a checkpoint and prints the command that resumes the run.""".split())


def main(argv: list[str] | None = None) -> dict:
    return cli_main(Config, Trainer, "python -m training.ddpgmp", DESCRIPTION, argv)


if __name__ == "__main__":
    main()
