"""Imitation baselines for neural motion planning, readable top to bottom: behavioural cloning
and DAgger on the DDPG-MP actor (the paper's IL-versus-RL question).

    python -m training.imitation --method bc --scenario simple --demos 5000
    python -m training.imitation --method dagger --scenario simple --demos 14000
    python -m training.imitation --method bc --scenario simple --smoke          # a minute, end to end

The paper's settings (appendix "Training Imitation Learning Agents"): the same actor network as
the RL agents (:class:`hybridmp.networks.Actor`; vision: the chosen view), trained for 100 epochs
whatever the corpus size, Adam with learning rate 1e-4, gradient clip 5.0, the cosine distance
between the actor's direction and the demonstrated one as the loss (:func:`training.agent.cosine_loss`).

* **BC**: a corpus of ``--demos`` expert demonstrations (:mod:`training.demo_corpus`: OMPL
  paths of the scenario's training queries, resampled into the MDP's 0.025-rad steps, planned
  in parallel and cached on disk), every step a ``(state, direction)`` row.
* **DAgger**: BC on the seed corpus, then after every ``dagger_every`` epochs the current policy
  is rolled out on ``dagger_rollouts`` fresh training queries and the expert plans from the
  states it visited (:func:`label_states`); each plan's steps join the data set. Which states:
  ``failed-last`` (the paper's relaxed variant: the last ``dagger_last`` states of each failed
  episode) or ``visited`` (states of every episode, failed or not, sampled up to
  ``dagger_labels`` per round: closer to DAgger proper, which labels them all).

Every ``test_every`` epochs the actor is tested on the 200 test queries (the same rollout and
certified check as :mod:`training.evaluate`); the best test policy is kept as ``best_policy.pt``
(the ``hybridmp.policy/1`` format: :mod:`training.evaluate`, :mod:`training.ship` and
:class:`hybridmp.Planner` take it) and validated on the 1000 validation queries at the end. A run
directory (never inside the package) holds ``metrics.csv`` (``epoch, wall_s, name, value``:
``losses/train``, ``eval/test_success``, ``charts/demos``, ``charts/labels``, ...), TensorBoard
events, ``curve.png``, ``checkpoint.pt`` (written at each test and every ``checkpoint_every``
seconds; DAgger's labels included, the corpus reloads from its cache) and ``config.json``.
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
from typing import Literal

import numpy as np
import torch
from torch import nn

from hybridmp.mdp import MDPConfig, observation
from hybridmp.networks import Actor, load_policy, observation_scaling, save_atomically, save_policy, view_inputs
from hybridmp.nmp import NumpyActor, certify, rollout
from hybridmp.robot import robot_record
from hybridmp.scenarios import VISION_SIZE

from .agent import cosine_loss, embed_rows, frozen_encoder_path, network_config
from .demo_corpus import Corpus, CorpusConfig, load_or_plan
from .evaluate import evaluate_actor, goal_rows
from .expert_pool import expert_job, expert_pool, share_setup
from .run_control import (StopRequest, check_run_dir, cli_main, config_command, json_safe, refuse_other_config,
                          resume_command, stop_pool)
from .run_log import MetricsLog, optional_bar
from .scenario import QuerySplitData, Setup, workspace_records

log = logging.getLogger("training.imitation")
SMOKE_VISION_SIZE = 20


@dataclass(frozen=True)
class ImitationConfig:
    """Behavioural cloning / DAgger settings (the paper's values by default)."""

    method: Literal["bc", "dagger"] = "bc"
    """Behavioural cloning on a fixed corpus, or DAgger (the corpus, then expert labels at the policy's own states)."""
    scenario: Literal["simple", "hard", "vision"] = "simple"
    """Workspace family to train on."""
    demos: int = 5000
    """Expert demonstrations in the corpus (DAgger: its seed corpus; the paper seeded DAgger with 14K)."""
    seed: int = 0
    """Seed of the corpus, the network, the batches and DAgger's rollouts and labels."""
    robot: str = "widowx"
    """Bundled robot name."""
    run_dir: Path | None = None
    """Run directory (default ``runs/imitation-<scenario>-<method>-<demos>-s<seed>[-smoke]``); never inside the package."""
    cache_dir: Path = Path("runs/demos")
    """Where demonstration corpora are cached (reused by every run with the same corpus settings)."""
    epochs: int = 100
    """Training epochs over the data set (the paper: 100 whatever its size)."""
    batch_size: int = 512
    """Rows per gradient step."""
    lr: float = 1e-4
    """Adam learning rate."""
    grad_clip: float = 5.0
    """Gradient-norm clip."""
    expert_timeout: float = 2.0
    """OMPL budget per demonstration and per DAgger label (s)."""
    workers: int = 1
    """Processes planning demonstrations and labels (0 or 1: in this process)."""
    dagger_every: int = 1
    """DAgger: roll out and label after every this many epochs (the paper: every epoch)."""
    dagger_rollouts: int = 500
    """DAgger: fresh training queries the policy is rolled out on per round (the paper: 500)."""
    dagger_states: Literal["failed-last", "visited"] = "failed-last"
    """DAgger: which visited states the expert labels: the last ``dagger_last`` of each failed episode (the paper's), or states of every episode up to ``dagger_labels``."""
    dagger_last: int = 5
    """DAgger ``failed-last``: states labelled per failed episode (the paper: 5)."""
    dagger_labels: int = 500
    """DAgger: at most this many expert labels (plans) per round."""
    view: Literal["encoder", "sdf-grid", "sdf-local", "box-local", "frozen-encoder"] | None = None
    """Vision: what the actor reads of the workspace image (as ``training.ddpgmp --view``; None: ``sdf-local``, DDPG-MP's choice on vision)."""
    view_encoder: Path | None = None
    """``--view frozen-encoder``: the pretrained encoder file (as ``training.ddpgmp --view-encoder``)."""
    goal_joints: bool = False
    """Also feed the goal's joints to the actor (as ``training.ddpgmp --goal-joints``)."""
    test_every: int = 5
    """Test (and checkpoint) every this many epochs."""
    test_queries: int = 200
    """Test queries (the first ones of the test split)."""
    validation_queries: int = 1000
    """Validation queries for the best test policy at the end."""
    max_wall_time: float = 0.0
    """Stop after this many seconds of training (0: no limit); resumable."""
    checkpoint_every: float = 300.0
    """Also write a checkpoint whenever this many seconds have passed since the last one."""
    resume: bool = False
    """Continue the run in ``run_dir`` from its checkpoint."""
    threads: int = 1
    """Torch CPU threads."""
    progress: bool = True
    """Show a progress bar."""
    smoke: bool = False
    """Tiny budget for CI: 40 demonstrations, 3 epochs and a test after each (unless ``--epochs`` / ``--test-every`` are given), small DAgger rounds, 8 test queries."""

    def __post_init__(self) -> None:
        for name in ("demos", "epochs", "batch_size", "dagger_every", "dagger_rollouts", "dagger_last",
                     "dagger_labels", "test_every", "test_queries", "threads"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if not self.lr > 0 or not self.grad_clip > 0 or not self.expert_timeout > 0:
            raise ValueError(f"lr, grad_clip and expert_timeout must be > 0, got {self.lr}, {self.grad_clip} and "
                             f"{self.expert_timeout}")
        if self.workers < 0 or not self.checkpoint_every >= 0 or not self.max_wall_time >= 0:
            raise ValueError("workers, checkpoint_every and max_wall_time must be >= 0")

    def resolved(self) -> ImitationConfig:
        # (simple and hard read no image: their runs have always recorded "sdf-local")
        c = dataclasses.replace(self, view=self.view or "sdf-local",
                                run_dir=self.run_dir or Path("runs") / (
            f"imitation-{self.scenario}-{self.method}-{self.demos}-s{self.seed}{'-smoke' if self.smoke else ''}"))
        if self.smoke:
            c = dataclasses.replace(c, demos=min(c.demos, 40), epochs=3 if c.epochs == 100 else c.epochs,
                                    test_every=min(c.test_every, 1) if c.test_every == 5 else c.test_every, test_queries=8,
                                    validation_queries=8, dagger_rollouts=min(c.dagger_rollouts, 8),
                                    dagger_labels=min(c.dagger_labels, 6), expert_timeout=min(c.expert_timeout, 1.0))
        return c

    def to_json(self) -> dict:
        return {k: str(v) if isinstance(v, Path) else v for k, v in dataclasses.asdict(self).items()}

    @staticmethod
    def command_of(record: dict) -> str:
        """The ``python -m training.imitation`` command that makes a run's config from its JSON
        record (:meth:`to_json`; :func:`training.run_control.config_command`)."""
        base = ImitationConfig(scenario=record["scenario"], method=record["method"],
                               smoke=bool(record.get("smoke"))).resolved()
        return config_command("training.imitation", record, base, first=("method", "scenario", "demos", "seed"))


_RESUMABLE = {"resume", "run_dir", "threads", "progress", "max_wall_time", "checkpoint_every", "workers",
              "test_queries", "validation_queries", "epochs", "cache_dir"}
"""Settings that may change when a run is resumed."""


# ================================================================================ pure parts
def bc_step(actor: Actor, opt: torch.optim.Optimizer, obs: torch.Tensor, targets: torch.Tensor,
            embedding: torch.Tensor | None, grad_clip: float) -> float:
    """One gradient step of the cosine loss; returns the loss before the step."""
    d, _ = actor(obs, embedding)
    loss = cosine_loss(d, targets)
    opt.zero_grad()
    loss.backward()
    nn.utils.clip_grad_norm_(actor.parameters(), grad_clip)
    opt.step()
    return float(loss.item())


@dataclass
class Dataset:
    """``(state, direction)`` rows: ``joints (T, dof)``, ``goals (T, goal_dim)``, ``actions (T, dof)``,
    ``workspace (T,)``."""

    joints: np.ndarray
    goals: np.ndarray
    actions: np.ndarray
    workspace: np.ndarray

    @classmethod
    def empty(cls, dof: int, goal_dim: int) -> Dataset:
        return cls(np.zeros((0, dof)), np.zeros((0, goal_dim)), np.zeros((0, dof)), np.zeros(0, np.int64))

    @classmethod
    def of_corpus(cls, corpus: Corpus) -> Dataset:
        return cls(corpus.joints, corpus.goals, corpus.actions, corpus.workspace)

    def __len__(self) -> int:
        return len(self.joints)

    def extend(self, other: Dataset) -> Dataset:
        return Dataset(*(np.concatenate([getattr(self, f.name), getattr(other, f.name)])
                         for f in dataclasses.fields(Dataset)))


def visited_states(result, first_invalid: np.ndarray, *, which: str, last: int) -> list[tuple[int, np.ndarray]]:
    """States a rolled-out policy visited that an expert may label, as ``(query row, joints)``:
    every state of the certified prefix but the last (goal) point (``which="visited"``), or, for
    failed rollouts only, the last ``last`` states before the failure (``"failed-last"``). A
    failed rollout's states end at the start of its first invalid segment (the collision state
    itself is never labelled: no plan starts there)."""
    out = []
    for i in range(len(result.steps)):
        solved = bool(result.reached[i]) and first_invalid[i] < 0
        end = int(result.steps[i]) if first_invalid[i] < 0 else int(first_invalid[i])
        states = result.paths[i, : end + 1]  # valid states (the last one too, on a failure)
        if solved:
            states = states[:-1]  # the goal point needs no label
        if which == "failed-last":
            if solved:
                continue
            states = states[-last:]
        out += [(i, s) for s in states]
    return out


# ================================================================================ the trainer
@dataclass
class Counters:
    epoch: int = 0
    updates: int = 0
    wall: float = 0.0
    labels: int = 0
    """DAgger: expert labels (plans from visited states) that succeeded."""
    label_attempts: int = 0
    rollouts: int = 0
    """DAgger: rollouts of the policy on training queries."""
    best_test: float = -1.0
    best_epoch: int = 0
    history: list = field(default_factory=list)


class ImitationTrainer:
    """One BC or DAgger run: :meth:`run` trains for ``epochs`` (or the wall-time limit)."""

    def __init__(self, config: ImitationConfig) -> None:
        self.config = config = config.resolved()
        self.run_dir = Path(config.run_dir)
        check_run_dir(config)  # (it refuses the package's weights too)
        torch.set_num_threads(config.threads)
        self.vision_size = SMOKE_VISION_SIZE if config.smoke else VISION_SIZE
        self.setup = Setup.create(config.scenario, robot=config.robot, vision_size=self.vision_size)
        share_setup(self.setup, self.vision_size)
        self.robot = robot = self.setup.robot
        self.mdp = MDPConfig()
        offset, scale = observation_scaling(robot, goal_joints=config.goal_joints)
        net = network_config(robot, config)
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(config.seed)
            self.actor = Actor(offset, scale, robot.dof, net, robot=robot)
        self.opt = torch.optim.Adam(self.actor.parameters(), lr=config.lr)
        seeds = np.random.SeedSequence([config.seed, 0x1A]).spawn(2)
        self.rng_batch, self.rng_dagger = (np.random.default_rng(s) for s in seeds)
        self.net_images = view_inputs(net, self.setup.images, encoder=frozen_encoder_path(config),
                                      obstacles=[w.obstacles for w in self.setup.worlds]) \
            if config.scenario == "vision" else None
        self.images_t = torch.as_tensor(self.net_images) if self.net_images is not None else None
        self.corpus_config = CorpusConfig(scenario=config.scenario, robot=config.robot, seed=config.seed,
                                          timeout=config.expert_timeout, goal_joints=config.goal_joints,
                                          vision_size=self.vision_size, chunk=20 if config.smoke else 250)
        self.test_set = self.setup.queries("test", config.test_queries)
        self.labels = Dataset.empty(robot.dof, robot.task_dim + (robot.dof if config.goal_joints else 0))
        self.counters = Counters()
        self.metrics = MetricsLog(self.run_dir, x="epoch")
        self.corpus: Corpus | None = None

    # ------------------------------------------------------------------ data
    def load_corpus(self) -> Corpus:
        c = self.config
        t0 = time.perf_counter()
        corpus = load_or_plan(self.corpus_config, c.demos, cache_dir=c.cache_dir, workers=c.workers,
                              progress=c.progress)
        took = time.perf_counter() - t0
        if corpus.planned_chunks:
            log.info("planned %d chunks for %d demonstrations (%d rows) in %.0f s: %.0f demonstrations per hour of "
                     "planning per process", corpus.planned_chunks, corpus.n_demos, len(corpus), took,
                     corpus.n_demos / max(corpus.plan_seconds, 1e-9) * 3600)
        else:
            log.info("%d demonstrations (%d rows) from the cache in %.1f s: nothing planned", corpus.n_demos,
                     len(corpus), took)
        return corpus

    def dataset(self) -> Dataset:
        return Dataset.of_corpus(self.corpus).extend(self.labels)

    def _emb(self, workspace: np.ndarray) -> torch.Tensor | None:
        if self.images_t is None:
            return None
        return embed_rows(self.actor, self.images_t, torch.as_tensor(workspace, dtype=torch.long))

    def epoch(self, data: Dataset, signals) -> float:
        """One pass over ``data`` in shuffled batches; the mean loss."""
        c = self.config
        order = self.rng_batch.permutation(len(data))
        losses = []
        self.actor.train()
        for i in range(0, len(order), c.batch_size):
            if signals.requested:
                break
            rows = order[i: i + c.batch_size]
            obs = torch.as_tensor(observation(data.joints[rows], data.goals[rows]), dtype=torch.float32)
            target = torch.as_tensor(data.actions[rows], dtype=torch.float32)
            losses.append(bc_step(self.actor, self.opt, obs, target, self._emb(data.workspace[rows]), c.grad_clip))
            self.counters.updates += 1
        return float(np.mean(losses)) if losses else float("nan")

    def dagger_round(self, pool) -> dict[str, float]:
        """Roll the policy out on fresh training queries and add expert labels at its states."""
        c = self.config
        q = self.setup.draw(c.dagger_rollouts, self.rng_dagger)
        goals = goal_rows(self.actor, q.goals, q.goal_configs)
        emb = None
        if self.images_t is not None:
            with torch.no_grad():
                emb = self._emb(q.workspace).double().numpy()
        self.actor.eval()
        result = rollout(NumpyActor(self.actor), self.robot, q.starts, goals, mdp=self.mdp,
                         max_steps=self.mdp.max_steps, embedding=emb)
        first = certify(self.setup.worlds, result, world_index=q.workspace)
        self.counters.rollouts += len(q.starts)
        states = visited_states(result, first, which=c.dagger_states, last=c.dagger_last)
        if len(states) > c.dagger_labels:
            pick = np.sort(self.rng_dagger.choice(len(states), c.dagger_labels, replace=False))
            states = [states[k] for k in pick]
        new = self.label_states(q, states, pool)
        self.labels = self.labels.extend(new)
        solved = result.reached & (first < 0)
        return {"charts/rollout_success": float(solved.mean()), "charts/label_states": len(states),
                "charts/labels": self.counters.labels}

    def label_states(self, q: QuerySplitData, states: list[tuple[int, np.ndarray]], pool) -> Dataset:
        """Expert plans from each ``(query row, joints)`` state to its query's goal: their steps as
        rows (a plan's first row is the visited state with the expert's direction there)."""
        c = self.config
        jobs = [{"scenario": c.scenario, "robot": c.robot, "vision_size": self.vision_size,
                 "workspace": int(q.workspace[i]), "start": np.array(s, float), "goal": q.goals[i],
                 "timeout": c.expert_timeout, "goal_config": q.goal_configs[i] if c.goal_joints else None,
                 "seed": int(self.rng_dagger.integers(1, 2**31)), "mdp": dataclasses.asdict(self.mdp)}
                for i, s in states]
        results = list(pool.map(expert_job, jobs)) if pool is not None else [expert_job(j) for j in jobs]
        done = [r for r in results if r is not None]
        self.counters.label_attempts += len(jobs)
        self.counters.labels += len(done)
        if not done:
            return Dataset.empty(self.robot.dof, self.labels.goals.shape[1])
        return Dataset(np.concatenate([r.joints for r in done]), np.concatenate([r.goals for r in done]),
                       np.concatenate([r.actions for r in done]), np.concatenate([r.workspace for r in done]))

    # ------------------------------------------------------------------ testing
    def test(self, split: QuerySplitData, actor: Actor | None = None):
        actor = actor or self.actor
        actor.eval()
        ev = evaluate_actor(actor, self.setup.worlds, split.starts, split.goals, workspace=split.workspace,
                            expert_steps=split.expert_steps, mdp=self.mdp, images=self.net_images,
                            goal_configs=split.goal_configs)
        actor.train()
        return ev

    # ------------------------------------------------------------------ the loop
    def run(self) -> dict:
        c = self.config
        if c.resume:
            self.load_checkpoint()
        else:
            self.run_dir.mkdir(parents=True, exist_ok=True)
            (self.run_dir / "config.json").write_text(json.dumps(
                {"config": c.to_json(), "command": " ".join(sys.argv)}, indent=1))
        k = self.counters
        self.corpus = self.load_corpus()
        bar = optional_bar(c.progress, total=c.epochs, initial=k.epoch, unit="epoch",
                           desc=f"{c.scenario}/{c.method}")
        t_start = time.perf_counter() - k.wall
        last_checkpoint = time.perf_counter()
        stop = ""
        pool = expert_pool(c.workers) if c.method == "dagger" and c.workers > 1 else None
        with StopRequest() as signals:
            while k.epoch < c.epochs and not stop:
                t0 = time.perf_counter()
                data = self.dataset()
                loss = self.epoch(data, signals)
                if signals.requested:
                    stop = f"interrupted by {signals.name}"
                    break
                k.epoch += 1
                scalars = {"losses/train": loss, "charts/rows": len(data), "charts/demos": self.corpus.n_demos,
                           "time/epoch": time.perf_counter() - t0}
                if c.method == "dagger" and k.epoch % c.dagger_every == 0 and k.epoch < c.epochs:
                    t1 = time.perf_counter()
                    scalars.update(self.dagger_round(pool))
                    scalars["time/dagger"] = time.perf_counter() - t1
                k.wall = time.perf_counter() - t_start
                if k.epoch % c.test_every == 0 or k.epoch == c.epochs:
                    self._test_and_keep(scalars)
                    self.save_checkpoint()
                    last_checkpoint = time.perf_counter()
                    self.metrics.curve(k.history, title=f"{c.scenario} / {c.method} / {c.demos} demonstrations / seed "
                                       f"{c.seed}", test_queries=len(self.test_set.starts), x="epoch")
                elif c.checkpoint_every > 0 and time.perf_counter() - last_checkpoint >= c.checkpoint_every:
                    self.save_checkpoint()
                    last_checkpoint = time.perf_counter()
                self.metrics.scalars(k.epoch, k.wall, scalars)
                if bar is not None:
                    bar.set_postfix({"loss": f"{loss:.4f}", "best": f"{k.best_test:.3f}",
                                     **({"labels": k.labels} if c.method == "dagger" else {})}, refresh=False)
                    bar.update(1)
                if c.max_wall_time and k.wall >= c.max_wall_time and k.epoch < c.epochs:
                    stop = f"wall time: {k.wall:.0f} s trained (--max-wall-time {c.max_wall_time:g} s)"
            if bar is not None:
                bar.close()
            stop_pool(pool, now=signals.requested)
            checkpoint = self.save_checkpoint()
            stop = stop or f"{k.epoch} epochs"
            result = {"stopped": stop, "method": c.method, "scenario": c.scenario, "demos": self.corpus.n_demos,
                      "demo_queries_drawn": self.corpus.drawn, "labels": k.labels, "label_attempts": k.label_attempts,
                      "rollouts": k.rollouts, "epochs": k.epoch, "updates": k.updates, "wall": k.wall,
                      "best_test": k.best_test if k.best_test >= 0 else None,
                      "best_epoch": k.best_epoch if k.best_test >= 0 else None}
            if signals.requested:
                result["interrupted"] = signals.name
                log.warning("interrupted by %s: checkpoint written to %s; continue with:\n  %s", signals.name,
                            checkpoint, resume_command(module="training.imitation"))
            elif k.epoch >= c.epochs:
                result["validation"] = self.validate()
        (self.run_dir / "result.json").write_text(json.dumps(json_safe(result), indent=1, allow_nan=False))
        self.metrics.close()
        log.info("stopped: %s", stop)
        return result

    def _test_and_keep(self, scalars: dict) -> None:
        k = self.counters
        ev = self.test(self.test_set)
        scalars.update({"eval/test_success": ev.success, "eval/test_collided": ev.collided})
        k.history.append({"epoch": k.epoch, "wall": k.wall, "test_success": ev.success,
                          "demos": self.corpus.n_demos + k.labels})
        if ev.success > k.best_test:
            k.best_test, k.best_epoch = ev.success, k.epoch
            self.save_policy(self.run_dir / "best_policy.pt", ev.success)
        log.info("epoch %d  test %.3f (best %.3f at epoch %d)  wall %.0f s", k.epoch, ev.success, k.best_test,
                 k.best_epoch, k.wall)

    def validate(self) -> dict:
        pol = load_policy(self.run_dir / "best_policy.pt", robot=self.robot)
        split = self.setup.queries("validation", self.config.validation_queries)
        ev = self.test(split, pol.actor)
        out = ev.summary()
        self.metrics.scalars(self.counters.epoch, self.counters.wall, {"eval/validation_success": ev.success})
        save_policy(self.run_dir / "best_policy.pt", pol.actor, mdp=pol.mdp, robot=pol.robot, scenario=pol.scenario,
                    workspace=pol.workspace, info=dict(pol.info, validation=out))
        log.info("validation success of the best test policy: %.4f on %d queries", ev.success, ev.n)
        return out

    # ------------------------------------------------------------------ files
    def save_policy(self, path: Path, test_success: float) -> None:
        c, k = self.config, self.counters
        import copy

        record = c.to_json()
        info = {"command": ImitationConfig.command_of(record), "config": record, "method": c.method, "epochs": k.epoch,
                "updates": k.updates, "wall_s": round(k.wall, 1), "demos": self.corpus.n_demos, "labels": k.labels,
                "test_success": test_success, "test_queries": len(self.test_set.starts),
                "machine": f"{os.cpu_count()} CPU cores, torch {torch.__version__}, {c.threads} thread(s)"}
        save_policy(path, copy.deepcopy(self.actor).cpu(), mdp=dataclasses.asdict(self.mdp),
                    robot=robot_record(self.robot), scenario=c.scenario, workspace=workspace_records(c.scenario),
                    info=info)

    def save_checkpoint(self) -> Path:
        k = self.counters
        blob = {"config": self.config.to_json(), "actor": self.actor.state_dict(), "opt": self.opt.state_dict(),
                "counters": dataclasses.asdict(k),
                "rng": {n: getattr(self, n).bit_generator.state for n in ("rng_batch", "rng_dagger")},
                "labels": dataclasses.asdict(self.labels)}
        return save_atomically(blob, self.run_dir / "checkpoint.pt")

    def load_checkpoint(self) -> None:
        path = self.run_dir / "checkpoint.pt"
        blob = torch.load(path, map_location="cpu", weights_only=False)
        refuse_other_config(path, blob["config"], self.config, _RESUMABLE)
        self.actor.load_state_dict(blob["actor"])
        self.opt.load_state_dict(blob["opt"])
        self.counters = Counters(**blob["counters"])
        for n, st in blob["rng"].items():
            getattr(self, n).bit_generator.state = st
        self.labels = Dataset(**blob["labels"])
        log.info("resumed %s at epoch %d (%d updates, %d labels)", path, self.counters.epoch, self.counters.updates,
                 self.counters.labels)


DESCRIPTION = " ".join("""Train the DDPG-MP actor by imitation: behavioural cloning on a corpus of OMPL expert
demonstrations, or DAgger (the corpus, then expert labels at the states the policy itself visits), with the paper's
settings (cosine loss, Adam 1e-4, gradient clip 5, 100 epochs). Demonstrations are planned in parallel and cached
(--cache-dir). The run directory receives metrics.csv, TensorBoard events, curve.png, checkpoints and the best test
policy (best_policy.pt, which hybridmp.Planner loads). Ctrl-C or SIGTERM writes a checkpoint and prints the command
that resumes the run.""".split())


def main(argv: list[str] | None = None) -> dict:
    return cli_main(ImitationConfig, ImitationTrainer, "python -m training.imitation", DESCRIPTION, argv)


if __name__ == "__main__":
    main()
