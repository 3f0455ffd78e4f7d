"""Distil several vision policies into one network by DAgger on freshly generated workspaces,
readable top to bottom.

    python -m training.distill                      # the shipped DDPG-MP vision policies -> one network
    python -m training.distill --smoke              # a minute, end to end

Why: the shipped DDPG-MP vision policies (``vision_ddpgmp``, ``vision_alt1..3``: snapshots and
forks of one run) fail on different queries. Alone each solves 0.83-0.91 of the 1000 vision validation
queries through the planner's clearance shield, the four together 0.971. This trainer teaches
one student network (initialised from the first teacher) what the four know, on workspaces
none of them trained on. The shipped ``vision`` policy is such a network (its model card gives
the command, and the digests of its teachers' networks):

* **Workspaces.** Each round draws ``workspaces_per_round`` new workspaces of the paper's family
  (:func:`hybridmp.scenarios.vision_workspaces`, a seed per round from ``seed``: never the
  800 training workspaces, never the held-out 800..999, checked), and ``queries_per_round``
  challenging queries among them drawn the authors' way (no planning).
* **Teacher paths.** The teachers roll out in turn on each query as the planner rolls them out
  (through the shield, :mod:`hybridmp.shield`, ``shield`` metres, with the direction
  ``smoothing``); the first certified success labels the query:
  its path's steps become ``(state, direction)`` rows. A query no teacher solves (~45 % of
  uniform draws have no path within seconds) teaches nothing and costs only rollouts.
* **DAgger.** The student rolls out (the same way) on the queries a teacher solved; at
  ``dagger_states`` states of each failed rollout, evenly spaced from its start to where it
  failed, the teachers roll out again and the first success labels that state's path.
* **Update.** ``steps_per_round`` Adam steps of the paper's imitation loss (the cosine distance
  between the student's direction and the label's, :func:`training.imitation.bc_step`) on
  batches drawn from every row so far (at most ``max_rows``, the oldest dropped).

Every ``test_every`` rounds the student is tested on the 200 vision test queries rolled out the
same way (the best is kept as ``best_policy.pt``, the ``hybridmp.policy/1`` format), and at the
end validated on the 1000 validation queries as the planner rolls it out, through the shield
alone, and with its own directions. The run directory (never
inside the package) holds ``metrics.csv`` (``round, wall_s, name, value``: ``losses/bc``,
``charts/teacher_solved``, ``charts/student_fresh`` (the student's success on the round's
teacher-solved queries in workspaces it never saw, before the round's update),
``eval/test_success``, ...), TensorBoard events, ``curve.png``, ``config.json`` and
``checkpoint.pt`` (network, optimiser, counters, generators and the rows: ``--resume``
continues it). Ctrl-C or SIGTERM writes a checkpoint.
"""

from __future__ import annotations

import copy
import dataclasses
import hashlib
import json
import logging
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from hybridmp.mdp import MDPConfig, observation
from hybridmp.networks import Actor, load_policy, save_atomically, save_policy, shipped_policy_path, view_inputs
from hybridmp.nmp import Rollout, certify, shortcut
from hybridmp.robot import robot_record
from hybridmp.scenarios import vision_workspaces
from hybridmp.shield import DEFAULT_MARGIN

from .agent import embed_rows
from .evaluate import SMOOTHING, evaluate_actor, policy_rollout
from .imitation import bc_step
from .run_control import (StopRequest, check_run_dir, cli_main, config_command, json_safe, refuse_other_config,
                          resume_command)
from .run_log import MetricsLog, optional_bar
from .scenario import QuerySplitData, Setup

log = logging.getLogger("training.distill")

SHIPPED_TEACHERS = ("vision_ddpgmp", "vision_alt3", "vision_alt2", "vision_alt1")
"""The shipped DDPG-MP vision policies, best validated through the shield first (``vision`` itself
is the network this trainer made from them)."""


@dataclass(frozen=True)
class DistillConfig:
    """Policy distillation settings (DAgger with policy teachers on generated workspaces)."""

    teachers: tuple[str, ...] = SHIPPED_TEACHERS
    """Teacher policies (shipped names or policy files), tried in this order: the first success labels a state."""
    student: str | None = None
    """Policy file (or shipped name) the student starts from (None: the first teacher's network and view)."""
    seed: int = 0
    """Seed of the workspaces, queries and batches."""
    rounds: int = 30
    """Rounds of fresh workspaces, labels and updates."""
    workspaces_per_round: int = 300
    """New workspaces drawn each round."""
    queries_per_round: int = 1500
    """Queries drawn among them each round (uniform challenging pairs, no planning)."""
    dagger_states: int = 10
    """States labelled per failed student rollout (evenly spaced from its start to where it failed)."""
    steps_per_round: int = 1500
    """Gradient steps per round."""
    batch_size: int = 512
    """Rows per gradient step."""
    lr: float = 1e-4
    """Adam learning rate (the paper's imitation setting)."""
    grad_clip: float = 5.0
    """Gradient-norm clip."""
    max_rows: int = 3_000_000
    """Most rows kept (the oldest are dropped first)."""
    shield: float = DEFAULT_MARGIN
    """Clearance shield margin (m) of every rollout, the planner's default (0: the policies' own directions)."""
    smoothing: float = 0.8
    """Direction smoothing of every rollout (``HybridOptions.smoothing``, the planner's default; 0: none)."""
    max_steps: int = 400
    """Step cap of the training rollouts (the planner's)."""
    dagger_cap: float = 0.0
    """Cap the student's DAgger rollouts at this many times the steps of the query's label path
    (the solving teacher's; rounded up, at most ``max_steps``), so that a slow success is a failure and gets labels, as the
    authors' step caps (1.5x the expert's steps) count it (0: ``max_steps`` alone)."""
    shortcut_labels: bool = False
    """Label with each teacher path shortcut (:func:`hybridmp.nmp.shortcut`: certified straight
    jumps) and walked again in the MDP's steps, instead of the path as the teacher rolled it."""
    test_every: int = 2
    """Test (and keep the best) every this many rounds."""
    test_queries: int = 200
    """Test queries (the first ones of the vision test split)."""
    validation_queries: int = 1000
    """Validation queries for the best test policy at the end."""
    run_dir: Path | None = None
    """Run directory (default ``runs/distill-vision-s<seed>[-smoke]``); never inside the package."""
    max_wall_time: float = 0.0
    """Stop after this many seconds (0: no limit); resumable."""
    resume: bool = False
    """Continue the run in ``run_dir`` from its checkpoint."""
    threads: int = 1
    """Torch CPU threads."""
    progress: bool = True
    """Show a progress bar."""
    smoke: bool = False
    """Tiny budget for CI: 2 rounds of 4 workspaces, 24 queries, 5 steps, 8 test and validation queries."""

    def __post_init__(self) -> None:
        if not self.teachers:
            raise ValueError("distillation needs at least one teacher")
        for name in ("rounds", "workspaces_per_round", "queries_per_round", "dagger_states", "steps_per_round",
                     "batch_size", "max_rows", "max_steps", "test_every", "test_queries", "validation_queries",
                     "threads"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if not self.lr > 0 or not self.grad_clip > 0:
            raise ValueError(f"lr and grad_clip must be > 0, got {self.lr} and {self.grad_clip}")
        from hybridmp.shield import MAX_MARGIN

        if not 0 <= self.shield <= MAX_MARGIN:
            raise ValueError(f"shield must be in [0, {MAX_MARGIN}] m, got {self.shield}")
        if not (self.dagger_cap == 0 or self.dagger_cap >= 1):
            raise ValueError(f"dagger_cap must be 0 (off) or >= 1, got {self.dagger_cap}")
        if not self.max_wall_time >= 0:
            raise ValueError("max_wall_time must be >= 0")
        if not 0 <= self.smoothing < 1:
            raise ValueError(f"smoothing must be in [0, 1), got {self.smoothing}")

    def resolved(self) -> DistillConfig:
        c = dataclasses.replace(self, teachers=tuple(self.teachers), run_dir=self.run_dir or Path("runs") / (
            f"distill-vision-s{self.seed}{'-smoke' if self.smoke else ''}"))
        if self.smoke:
            c = dataclasses.replace(c, rounds=min(c.rounds, 2), workspaces_per_round=min(c.workspaces_per_round, 4),
                                    queries_per_round=min(c.queries_per_round, 24), steps_per_round=min(
                                        c.steps_per_round, 5), batch_size=min(c.batch_size, 64), dagger_states=min(
                                        c.dagger_states, 3), test_every=1, test_queries=min(c.test_queries, 8),
                                    validation_queries=min(c.validation_queries, 8), max_steps=min(c.max_steps, 150))
        return c

    def to_json(self) -> dict:
        return {k: str(v) if isinstance(v, Path) else list(v) if isinstance(v, tuple) else v
                for k, v in dataclasses.asdict(self).items()}

    @staticmethod
    def command_of(record: dict) -> str:
        """The ``python -m training.distill`` command that makes a run's config from its JSON record."""
        base = DistillConfig(smoke=bool(record.get("smoke"))).resolved()
        return config_command("training.distill", record, base, first=("seed",))


_FORKS = ("lr", "shortcut_labels", "dagger_cap")
"""Training settings a resumed run may change: a fork, logged at the resume and recorded per
round in ``metrics.csv`` as ``charts/<name>``."""
_RESUMABLE = {"resume", "run_dir", "threads", "progress", "max_wall_time", "rounds", "test_queries",
              "validation_queries", "test_every", *_FORKS}
"""Settings that may change when a run is resumed."""


# ================================================================================ pure parts
@dataclass
class Rows:
    """``(state, direction)`` rows: ``joints (T, dof)``, ``goals (T, task_dim)``, ``actions (T, dof)``
    unit directions, ``workspace (T,)`` indices into the run's view table (float32 storage)."""

    joints: np.ndarray
    goals: np.ndarray
    actions: np.ndarray
    workspace: np.ndarray

    @classmethod
    def empty(cls, dof: int, task_dim: int) -> Rows:
        return cls(np.zeros((0, dof), np.float32), np.zeros((0, task_dim), np.float32),
                   np.zeros((0, dof), np.float32), np.zeros(0, np.int64))

    def __len__(self) -> int:
        return len(self.joints)

    def extend(self, other: Rows, *, keep: int) -> Rows:
        """These rows then ``other``'s, the last ``keep`` of them."""
        return Rows(*(np.concatenate([getattr(self, f.name), getattr(other, f.name)])[-keep:]
                      for f in dataclasses.fields(Rows)))


def path_rows(paths: list[np.ndarray | None], goals: np.ndarray, workspace: np.ndarray, *, dof: int) -> Rows:
    """Rows of the labelled paths: each step's start state and unit direction (steps that did
    not move, e.g. clipped at a joint limit, are left out); ``None`` paths give none."""
    J, G, A, W = [], [], [], []
    for i, p in enumerate(paths):
        if p is None or len(p) < 2:
            continue
        d = np.diff(p, axis=0)
        norm = np.linalg.norm(d, axis=1)
        moved = norm > 1e-9
        J.append(p[:-1][moved])
        A.append(d[moved] / norm[moved, None])
        G.append(np.repeat(goals[i: i + 1], moved.sum(), 0))
        W.append(np.full(moved.sum(), workspace[i], np.int64))
    if not J:
        return Rows.empty(dof, goals.shape[1] if goals.ndim == 2 else 2)
    return Rows(np.concatenate(J).astype(np.float32), np.concatenate(G).astype(np.float32),
                np.concatenate(A).astype(np.float32), np.concatenate(W))


def walk(path: np.ndarray, step: float) -> np.ndarray:
    """``path`` ``(T, dof)`` walked in steps of ``step`` (rad) along its straight segments: each
    segment's points ``a + k step u`` and its end (a shorter last step). The walk lies on the
    segments, so a certified path walks certified; consecutive duplicate points are dropped."""
    out = [path[:1]]
    for a, b in zip(path[:-1], path[1:]):
        d = b - a
        length = float(np.linalg.norm(d))
        if length <= 1e-12:
            continue
        k = np.arange(1, int(np.ceil(length / step - 1e-9)))
        out.append(a + np.outer(k * step, d / length))
        out.append(b[None])
    return np.concatenate(out)


def shortened_paths(worlds: list, workspace: np.ndarray, paths: list[np.ndarray | None], step: float
                    ) -> list[np.ndarray | None]:
    """Each certified path shortcut in its world (:func:`hybridmp.nmp.shortcut`) and walked in
    ``step`` (rad) steps (:func:`walk`); ``None`` stays ``None``."""
    return [None if p is None else walk(shortcut(worlds[int(w)], p), step) for p, w in zip(paths, workspace)]


def student_caps(caps: np.ndarray, label_paths: list[np.ndarray], dagger_cap: float) -> np.ndarray:
    """Step caps ``(n,)`` of the student's DAgger rollouts: ``caps``, or with ``dagger_cap`` > 0
    at most ``ceil(dagger_cap x`` the label path's steps``)`` (the authors' caps are 1.5x the
    expert's steps)."""
    if dagger_cap <= 0:
        return caps
    taught = np.array([len(p) - 1 for p in label_paths], int)
    return np.minimum(caps, np.ceil(dagger_cap * taught - 1e-9).astype(int))


def failure_states(result: Rollout, first_invalid: np.ndarray, count: int) -> list[tuple[int, np.ndarray]]:
    """``(row, joints)`` of ``count`` states evenly spaced along each failed rollout, from its
    start to its last valid state (a collided rollout's states end before the colliding
    segment)."""
    out = []
    for i in range(len(result.steps)):
        if result.reached[i] and first_invalid[i] < 0:
            continue
        end = int(result.steps[i]) if first_invalid[i] < 0 else int(first_invalid[i])
        for k in np.unique(np.linspace(0, end, count).round().astype(int)):
            out.append((i, result.paths[i, k].copy()))
    return out


@dataclass
class Teacher:
    """A teacher policy and how to show it a workspace."""

    name: str
    actor: Actor

    def embeddings(self, images: np.ndarray, obstacles: list) -> np.ndarray | None:
        if not self.actor.config.image:
            return None
        v = view_inputs(self.actor.config, images, obstacles=obstacles)
        with torch.no_grad():
            return self.actor.embed(torch.as_tensor(v)).double().numpy()


def first_success(teachers: list[Teacher], embeddings: list, worlds: list, workspace: np.ndarray,
                  starts: np.ndarray, goals: np.ndarray, *, mdp: MDPConfig, caps: np.ndarray,
                  shield: float, smoothing: float = 0.0) -> tuple[list[np.ndarray | None], np.ndarray]:
    """Each query's path by the first teacher (in order) whose rollout reaches the goal and
    certifies, with ``embeddings[t]`` the teacher's per-workspace embeddings (indexed by
    ``workspace``, local to ``worlds``); and which teacher solved it (-1: none)."""
    n = len(starts)
    paths: list[np.ndarray | None] = [None] * n
    who = np.full(n, -1)
    left = np.arange(n)
    for t, (teacher, emb) in enumerate(zip(teachers, embeddings)):
        if len(left) == 0:
            break
        ws = workspace[left]
        res = policy_rollout(teacher.actor, worlds, ws, starts[left], goals[left], mdp=mdp, caps=caps[left],
                             embedding=None if emb is None else emb[ws], shield=shield or None,
                             smoothing=smoothing)
        first = certify(worlds, res, world_index=ws)
        ok = res.reached & (first < 0)
        for k in np.flatnonzero(ok):
            paths[left[k]] = res.path(k)
            who[left[k]] = t
        left = left[~ok]
    return paths, who


def network_digest(actor: torch.nn.Module) -> str:
    """SHA-256 of a network's parameters and buffers (names, shapes, dtypes and values, in name
    order): the same for the same network whatever else its file records."""
    h = hashlib.sha256()
    for name, t in sorted(actor.state_dict().items()):
        t = t.detach().cpu().contiguous()
        h.update(f"{name}:{tuple(t.shape)}:{t.dtype};".encode())
        h.update(t.numpy().tobytes())
    return h.hexdigest()


# ================================================================================ the trainer
@dataclass
class Counters:
    round: int = 0
    updates: int = 0
    wall: float = 0.0
    workspaces: int = 0
    queries: int = 0
    teacher_solved: int = 0
    dagger_labels: int = 0
    best_test: float = -1.0
    best_round: int = 0
    history: list = field(default_factory=list)


class DistillTrainer:
    """One distillation run: :meth:`run` trains for ``rounds`` (or the wall-time limit)."""

    def __init__(self, config: DistillConfig) -> None:
        self.config = c = config.resolved()
        self.run_dir = Path(c.run_dir)
        check_run_dir(c)  # (it refuses the package's weights too)
        torch.set_num_threads(c.threads)
        self.base = Setup.create("vision")
        self.robot = self.base.robot
        self.teachers = [Teacher(n, _load(n, self.robot).actor) for n in c.teachers]
        self.teacher_sha256 = {t.name: network_digest(t.actor) for t in self.teachers}
        """Each teacher network's digest, recorded in the student's file (shipped names can change)."""
        start = _load(c.student or c.teachers[0], self.robot)
        for t in self.teachers:
            if t.actor.obs_dim != start.actor.obs_dim or t.actor.dof != start.actor.dof:
                raise ValueError(f"teacher {t.name!r} reads other observations than the student")
        self.start = start
        self.mdp = MDPConfig(**start.mdp)
        self.student: Actor = copy.deepcopy(start.actor).train()
        self.opt = torch.optim.Adam(self.student.parameters(), lr=c.lr)
        seeds = np.random.SeedSequence([c.seed, 0xD157]).spawn(2)
        self.rng_draw, self.rng_batch = (np.random.default_rng(s) for s in seeds)
        base_obstacles = [list(w.obstacles) for w in self.base.worlds]
        self.paper_spaces = {tuple(w.obstacles) for w in self.base.worlds}
        """The paper's 1000 workspaces (800 training, 200 held out): never generated here."""
        self.base_views = view_inputs(self.student.config, self.base.images, obstacles=base_obstacles)
        self.views = np.zeros((0, self.base_views.shape[1]), np.float32)
        """The student's view of every generated workspace so far (rows index it)."""
        self.rows = Rows.empty(self.robot.dof, self.robot.task_dim)
        self.counters = Counters()
        self.test_set = self.base.queries("test", c.test_queries)
        self.metrics = MetricsLog(self.run_dir, x="round")
        self._signals = None

    # ------------------------------------------------------------------ one round
    def workspaces(self, r: int):
        """Round ``r``'s new workspaces (their own seed; none of the paper's 1000)."""
        seed = int(np.random.SeedSequence([self.config.seed, 0xD157, r]).generate_state(1)[0])
        spaces = vision_workspaces(self.config.workspaces_per_round, seed=seed, robot=self.robot, name=f"distill{r}")
        clash = [w.name for w in spaces if tuple(w.obstacles) in self.paper_spaces]
        if clash:
            raise RuntimeError(f"generated workspaces equal to the paper's: {clash}")
        return spaces

    def round(self, r: int) -> dict[str, float]:
        c, k = self.config, self.counters
        t0 = time.perf_counter()
        spaces = self.workspaces(r)
        worlds = [self.base.worlds[0].with_obstacles(w.obstacles) for w in spaces]
        images = np.stack([w.image() for w in spaces]).astype(np.float32)
        obstacles = [list(w.obstacles) for w in spaces]
        offset = len(self.views)
        self.views = np.concatenate([self.views, view_inputs(self.student.config, images, obstacles=obstacles)])
        embeddings = [t.embeddings(images, obstacles) for t in self.teachers]
        local = Setup("vision", self.robot, worlds, images, np.arange(len(worlds)), np.arange(0))
        q: QuerySplitData = local.draw(c.queries_per_round, self.rng_draw)
        caps = np.full(len(q.starts), c.max_steps)
        paths, who = first_success(self.teachers, embeddings, worlds, q.workspace, q.starts, q.goals, mdp=self.mdp,
                                   caps=caps, shield=c.shield, smoothing=c.smoothing)
        solved = np.flatnonzero(who >= 0)
        if c.shortcut_labels:
            paths = shortened_paths(worlds, q.workspace, paths, self.mdp.step_size)
        new = path_rows(paths, q.goals, q.workspace + offset, dof=self.robot.dof)
        t1 = time.perf_counter()
        # the student where a teacher showed the way
        self.student.eval()
        with torch.no_grad():
            emb = embed_rows(self.student, torch.as_tensor(self.views), torch.as_tensor(q.workspace[solved] + offset))
        res = policy_rollout(self.student, worlds, q.workspace[solved], q.starts[solved], q.goals[solved],
                             mdp=self.mdp, caps=student_caps(caps[solved], [paths[i] for i in solved], c.dagger_cap), embedding=None if emb is None else emb.double().numpy(),
                             shield=c.shield or None, smoothing=c.smoothing)
        first = certify(worlds, res, world_index=q.workspace[solved])
        ok = res.reached & (first < 0)
        self.student.train()
        states = failure_states(res, first, c.dagger_states)
        labelled = 0
        if states:
            rows = solved[[i for i, _ in states]]
            s = np.array([x for _, x in states])
            lpaths, lwho = first_success(self.teachers, embeddings, worlds, q.workspace[rows], s, q.goals[rows],
                                         mdp=self.mdp, caps=np.full(len(s), c.max_steps), shield=c.shield,
                                         smoothing=c.smoothing)
            labelled = int((lwho >= 0).sum())
            if c.shortcut_labels:
                lpaths = shortened_paths(worlds, q.workspace[rows], lpaths, self.mdp.step_size)
            new = new.extend(path_rows(lpaths, q.goals[rows], q.workspace[rows] + offset, dof=self.robot.dof),
                             keep=c.max_rows)
        self.rows = self.rows.extend(new, keep=c.max_rows)
        t2 = time.perf_counter()
        loss = self.update(c.steps_per_round)
        k.workspaces += len(spaces)
        k.queries += len(q.starts)
        k.teacher_solved += len(solved)
        k.dagger_labels += labelled
        by = np.bincount(who[who >= 0], minlength=len(self.teachers))
        return {"losses/bc": loss, "charts/teacher_solved": len(solved) / len(q.starts),
                **{f"charts/{name}": float(getattr(c, name)) for name in _FORKS},
                "charts/student_fresh": float(ok.mean()) if len(ok) else float("nan"),
                "charts/dagger_states": len(states), "charts/dagger_labelled": labelled, "charts/rows": len(self.rows),
                **{f"charts/solved_by_{t.name}": int(b) for t, b in zip(self.teachers, by)},
                "time/teachers": t1 - t0, "time/dagger": t2 - t1, "time/update": time.perf_counter() - t2}

    def update(self, steps: int) -> float:
        """``steps`` Adam steps on batches drawn from every row; the mean loss."""
        c = self.config
        views = torch.as_tensor(self.views)
        losses = []
        for _ in range(steps):
            if self._signals is not None and self._signals.requested:
                break
            b = self.rng_batch.integers(len(self.rows), size=c.batch_size)
            obs = torch.as_tensor(observation(self.rows.joints[b], self.rows.goals[b]), dtype=torch.float32)
            emb = embed_rows(self.student, views, torch.as_tensor(self.rows.workspace[b]))
            losses.append(bc_step(self.student, self.opt, obs, torch.as_tensor(self.rows.actions[b]), emb, c.grad_clip))
            self.counters.updates += 1
        return float(np.mean(losses)) if losses else float("nan")

    # ------------------------------------------------------------------ testing
    def evaluate(self, split: QuerySplitData, actor: Actor | None = None, *, shield: float | None = None,
                 smoothing: float | None = None):
        """Success on ``split`` (the authors' step caps) rolled out as the run's rollouts are
        (its shield and smoothing), or with the ``shield`` margin and ``smoothing`` given (0: none)."""
        actor = actor or self.student
        actor.eval()
        ev = evaluate_actor(actor, self.base.worlds, split.starts, split.goals, workspace=split.workspace,
                            expert_steps=split.expert_steps, mdp=self.mdp, images=self.base_views,
                            shield=(self.config.shield or None) if shield is None else (shield or None),
                            smoothing=self.config.smoothing if smoothing is None else smoothing)
        self.student.train()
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
        if k.round == 0 and k.best_test < 0:
            ev = self.evaluate(self.test_set)
            k.history.append({"round": 0, "wall": 0.0, "test_success": ev.success})
            self.metrics.scalars(0, 0.0, {"eval/test_success": ev.success, "eval/test_collided": ev.collided})
            log.info("the starting network: test %.3f", ev.success)
        bar = optional_bar(c.progress, total=c.rounds, initial=k.round, unit="round", desc="vision/distill")
        t_start = time.perf_counter() - k.wall
        stop = ""
        with StopRequest() as signals:
            self._signals = signals
            while k.round < c.rounds and not stop:
                scalars = self.round(k.round)
                k.round += 1
                k.wall = time.perf_counter() - t_start
                if k.round % c.test_every == 0 or k.round == c.rounds:
                    ev = self.evaluate(self.test_set)
                    scalars.update({"eval/test_success": ev.success, "eval/test_collided": ev.collided})
                    k.history.append({"round": k.round, "wall": k.wall, "test_success": ev.success})
                    if ev.success > k.best_test:
                        k.best_test, k.best_round = ev.success, k.round
                        self.save_policy(self.run_dir / "best_policy.pt", ev.success)
                    log.info("round %d  test %.3f (best %.3f at round %d)  fresh %.3f  wall %.0f s", k.round,
                             ev.success, k.best_test, k.best_round, scalars["charts/student_fresh"], k.wall)
                    self.metrics.curve(k.history, title=f"vision / distilled from {len(self.teachers)} policies / "
                                       f"seed {c.seed}", test_queries=len(self.test_set.starts), x="round")
                self.metrics.scalars(k.round, k.wall, scalars)
                self.save_checkpoint()
                if bar is not None:
                    bar.set_postfix({"loss": f"{scalars['losses/bc']:.4f}", "best": f"{k.best_test:.3f}"}, refresh=False)
                    bar.update(1)
                if signals.requested:
                    stop = f"interrupted by {signals.name}"
                elif c.max_wall_time and k.wall >= c.max_wall_time and k.round < c.rounds:
                    stop = f"wall time: {k.wall:.0f} s trained (--max-wall-time {c.max_wall_time:g} s)"
            if bar is not None:
                bar.close()
            stop = stop or f"{k.round} rounds"
            result = {"stopped": stop, "rounds": k.round, "updates": k.updates, "wall": k.wall,
                      "workspaces": k.workspaces, "queries": k.queries, "teacher_solved": k.teacher_solved,
                      "dagger_labels": k.dagger_labels, "rows": len(self.rows),
                      "best_test": k.best_test if k.best_test >= 0 else None,
                      "best_round": k.best_round if k.best_test >= 0 else None}
            if signals.requested:
                result["interrupted"] = signals.name
                log.warning("interrupted by %s: checkpoint written; continue with:\n  %s", signals.name,
                            resume_command(module="training.distill"))
            elif k.round >= c.rounds and k.best_test >= 0:
                result["validation"] = self.validate()
        (self.run_dir / "result.json").write_text(json.dumps(json_safe(result), indent=1, allow_nan=False))
        self.metrics.close()
        log.info("stopped: %s", stop)
        return result

    def validate(self) -> dict:
        """The best test policy on the validation queries: as the planner rolls it out (shield
        and smoothing), through the shield alone, and with its own directions (recorded in its
        file as ``validation_planner``, ``validation_shield`` and ``validation``)."""
        pol = load_policy(self.run_dir / "best_policy.pt", robot=self.robot)
        split = self.base.queries("validation", self.config.validation_queries)
        margin = self.config.shield or DEFAULT_MARGIN
        planner = self.evaluate(split, pol.actor, shield=margin, smoothing=SMOOTHING).summary()
        with_shield = self.evaluate(split, pol.actor, shield=margin, smoothing=0.0).summary()
        own = self.evaluate(split, pol.actor, shield=0.0, smoothing=0.0).summary()
        self.metrics.scalars(self.counters.round, self.counters.wall, {
            "eval/validation_success_planner": planner["success"],
            "eval/validation_success_shield": with_shield["success"], "eval/validation_success": own["success"]})
        save_policy(self.run_dir / "best_policy.pt", pol.actor, mdp=pol.mdp, robot=pol.robot, scenario=pol.scenario,
                    workspace=pol.workspace, info=dict(pol.info, validation=own, validation_shield=with_shield,
                                                       validation_planner=planner))
        log.info("validation of the best test policy: %.4f as the planner rolls it out, %.4f through the shield, "
                 "%.4f alone (%d queries)", planner["success"], with_shield["success"], own["success"], own["n"])
        return {"planner": planner, "shield": with_shield, "own": own}

    # ------------------------------------------------------------------ files
    def save_policy(self, path: Path, test_success: float) -> None:
        c, k = self.config, self.counters
        record = c.to_json()
        info = {"command": DistillConfig.command_of(record), "config": record, "method": "distill",
                "teachers": list(c.teachers), "rounds": k.round, "updates": k.updates, "wall_s": round(k.wall, 1),
                "workspaces": k.workspaces, "test_success": test_success, "test_queries": len(self.test_set.starts),
                "test_shield": c.shield, "started_from": str(c.student or c.teachers[0]),
                "teacher_sha256": self.teacher_sha256,
                "machine": f"{os.cpu_count()} CPU cores, torch {torch.__version__}, {c.threads} thread(s)"}
        save_policy(path, copy.deepcopy(self.student).cpu().eval(), mdp=dataclasses.asdict(self.mdp),
                    robot=robot_record(self.robot), scenario="vision", workspace=None, info=info)

    def save_checkpoint(self) -> Path:
        """``checkpoint.pt`` (everything, the rows too) and ``compact.pt`` (network, optimiser,
        counters and generators: a few MB to keep; resuming from it starts with no rows)."""
        blob = {"config": self.config.to_json(), "student": self.student.state_dict(), "opt": self.opt.state_dict(),
                "counters": dataclasses.asdict(self.counters),
                "rng": {n: getattr(self, n).bit_generator.state for n in ("rng_draw", "rng_batch")}}
        for name, payload in (("compact.pt", blob), ("checkpoint.pt", dict(blob, rows=dataclasses.asdict(self.rows),
                                                                                 views=self.views))):
            path = save_atomically(payload, self.run_dir / name)
        return path

    def load_checkpoint(self) -> None:
        """From ``checkpoint.pt``, else from ``compact.pt`` (then with no rows: the next rounds
        label their own)."""
        path = self.run_dir / "checkpoint.pt"
        if not path.exists():
            path = self.run_dir / "compact.pt"
        blob = torch.load(path, map_location="cpu", weights_only=False)
        refuse_other_config(path, blob["config"], self.config, _RESUMABLE)
        self.student.load_state_dict(blob["student"])
        self.opt.load_state_dict(blob["opt"])
        for group in self.opt.param_groups:  # (the optimiser's state carries the lr it was saved with)
            group["lr"] = self.config.lr
        for name in _FORKS:
            was = blob["config"].get(name, getattr(DistillConfig, name))
            if was != getattr(self.config, name):
                log.warning("resumed with %s %r (the checkpoint's run had %r): a fork", name,
                            getattr(self.config, name), was)
        self.counters = Counters(**blob["counters"])
        for n, st in blob["rng"].items():
            getattr(self, n).bit_generator.state = st
        if "rows" in blob:
            self.rows = Rows(**blob["rows"])
            self.views = blob["views"]
        log.info("resumed %s at round %d (%d rows)", path, self.counters.round, len(self.rows))


def _load(spec: str, robot):
    path = Path(spec)
    if not path.suffix:
        path = shipped_policy_path(spec)
    return load_policy(path, robot=robot)


DESCRIPTION = " ".join("""Distil the shipped vision policies into one network: DAgger with the policies as teachers
(through the planner's clearance shield) on freshly generated workspaces of the paper's family, the paper's imitation
loss. The run directory receives metrics.csv, TensorBoard events, curve.png, checkpoints and the best test policy
(best_policy.pt, which hybridmp.Planner and training.ship take). Ctrl-C or SIGTERM writes a checkpoint and prints the
command that resumes the run.""".split())


def main(argv: list[str] | None = None) -> dict:
    return cli_main(DistillConfig, DistillTrainer, "python -m training.distill", DESCRIPTION, argv)


if __name__ == "__main__":
    main()
