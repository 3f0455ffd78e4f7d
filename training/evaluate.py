"""Success of a policy on a query split, through :mod:`hybridmp.nmp` (the planner's own rollout).

A query succeeds when the deterministic rollout reaches the goal within its step cap (the
authors' ``ceil(1.5 x expert steps)`` when the query has an expert path, else
``MDPConfig.max_steps``) and every segment up to the goal passes the certified motion check:
exactly the environment's success (goal before any collision).

    python -m training.evaluate POLICY --scenario hard --split validation

re-evaluates a policy file (e.g. a shipped one, ``hybridmp/weights/policy_hard.pt``);

    python -m training.evaluate hybridmp/weights/policy_vision.pt hybridmp/weights/policy_vision_alt1.pt \
        hybridmp/weights/policy_vision_alt2.pt --split validation

evaluates each, then the share the first k solve together (the planner's second opinions).
``--shield`` rolls out through the planner's clearance shield (:mod:`hybridmp.shield`, on by
default in :class:`hybridmp.HybridOptions`) instead of the policy's own directions, and
``--smoothing`` with the planner's direction smoothing (``HybridOptions.smoothing``); the two
together are how the planner rolls a policy out. ``--planner-cap`` caps every rollout at the
planner's step cap (``HybridOptions.max_steps``) instead of the authors' rule.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import time
from dataclasses import dataclass

import numpy as np
import torch

from hybridmp.hybrid import HybridOptions
from hybridmp.mdp import MDPConfig
from hybridmp.nmp import NumpyActor, Rollout, certify, rollout
from hybridmp.shield import DEFAULT_MARGIN

SMOOTHING = HybridOptions().smoothing
"""The planner's default direction smoothing (``hybridmp.HybridOptions.smoothing``)."""

log = logging.getLogger("training.evaluate")


@dataclass
class Evaluation:
    """Outcome of a policy on ``n`` queries."""

    n: int
    """Number of queries."""
    success: float
    """Share of queries solved (goal reached, every segment certified)."""
    reached: float
    """Share whose rollout reached the goal (whether or not it collided on the way)."""
    collided: float
    """Share whose rollout hit an obstacle (or itself) before the goal or the cap."""
    mean_steps: float
    """Mean steps of the solved queries."""
    seconds: float
    """Wall time of the evaluation (rollout and certification)."""
    solved: np.ndarray
    """``(n,)`` bool per query."""

    def summary(self) -> dict:
        return {"n": self.n, "success": self.success, "reached": self.reached, "collided": self.collided,
                "mean_steps": self.mean_steps, "seconds": self.seconds}


def step_caps(expert_steps: np.ndarray | None, n: int, mdp: MDPConfig) -> np.ndarray:
    """Step cap of each query: ``mdp.episode_cap`` of its expert step count (or ``max_steps``)."""
    if expert_steps is None:
        return np.full(n, mdp.max_steps)
    return np.array([mdp.episode_cap(int(s) if s > 0 else None) for s in expert_steps])


def evaluate_actor(actor, worlds, starts: np.ndarray, goals: np.ndarray, *, workspace: np.ndarray | None = None,
                   expert_steps: np.ndarray | None = None, mdp: MDPConfig | None = None,
                   images: np.ndarray | None = None, goal_configs: np.ndarray | None = None,
                   shield: float | None = None, smoothing: float = 0.0) -> Evaluation:
    """Roll ``actor`` (a :class:`hybridmp.networks.Actor`) out on the queries and certify.

    ``worlds``: the collision worlds indexed by ``workspace`` ``(n,)``; ``images``: for an image
    policy, what its ``embed`` takes per workspace (:func:`hybridmp.networks.view_inputs`: the
    occupancy images ``(W, H, W')``, or their fixed views ``(W, E)``); ``goal_configs`` ``(n, dof)``: the
    queries' goal configurations, needed by a goal-joints actor (``config.goal_joints``);
    ``shield``: roll out through the planner's clearance shield with this margin (m;
    :mod:`hybridmp.shield`, one workspace at a time), None: the policy's own directions;
    ``smoothing``: the planner's direction smoothing (``HybridOptions.smoothing``; 0: none)."""
    goals = goal_rows(actor, goals, goal_configs)
    t0 = time.perf_counter()
    mdp = mdp or MDPConfig()
    worlds = list(worlds) if isinstance(worlds, (list, tuple)) else [worlds]
    n = len(starts)
    ws = np.zeros(n, int) if workspace is None else np.asarray(workspace, int)
    embedding = None
    if actor.encoder is not None:
        uniq, inv = np.unique(ws, return_inverse=True)
        with torch.no_grad():
            dev = actor.obs_offset.device
            emb = actor.embed(torch.as_tensor(images[uniq], dtype=torch.float32, device=dev)).cpu().double().numpy()
        embedding = emb[inv]
    caps = step_caps(expert_steps, n, mdp)
    result = policy_rollout(actor, worlds, ws, starts, goals, mdp=mdp, caps=caps, embedding=embedding, shield=shield,
                            smoothing=smoothing)
    first = certify(worlds, result, world_index=ws)
    # the env ends an episode at its first collision: a path that collides anywhere up to its last step failed
    collided = first >= 0
    solved = result.reached & ~collided
    steps = result.steps[solved]
    return Evaluation(n, float(solved.mean()) if n else 0.0, float(result.reached.mean()) if n else 0.0,
                      float(collided.mean()) if n else 0.0, float(steps.mean()) if len(steps) else float("nan"),
                      time.perf_counter() - t0, solved)


def policy_rollout(actor, worlds, ws: np.ndarray, starts: np.ndarray, goals: np.ndarray, *, mdp: MDPConfig,
                   caps: np.ndarray, embedding: np.ndarray | None, shield: float | None,
                   smoothing: float = 0.0) -> Rollout:
    """:func:`hybridmp.nmp.rollout` of ``actor`` (an :class:`hybridmp.networks.Actor`) on rows in
    the worlds ``worlds[ws]``: through each world's shield with margin ``shield`` (m; None: the
    policy's own directions), with the direction ``smoothing``."""
    if shield is None:
        return rollout(NumpyActor(actor), worlds[0].robot, starts, goals, mdp=mdp, max_steps=caps, embedding=embedding,
                       smoothing=smoothing)
    return _shielded_rollout(NumpyActor(actor), worlds, ws, starts, goals, mdp, caps, embedding, shield, smoothing)


def _shielded_rollout(actor, worlds, ws, starts, goals, mdp, caps, embedding, margin, smoothing=0.0) -> Rollout:
    """:func:`hybridmp.nmp.rollout` through each row's world's shield, one workspace at a time."""
    from hybridmp.shield import shield_for

    robot = worlds[0].robot
    n, horizon = len(starts), int(caps.max()) if len(caps) else 0
    paths = np.empty((n, horizon + 1, robot.dof))
    steps, reached = np.zeros(n, int), np.zeros(n, bool)
    for w in np.unique(ws):
        rows = np.flatnonzero(ws == w)
        part = rollout(actor, robot, starts[rows], goals[rows], mdp=mdp, max_steps=caps[rows],
                       embedding=None if embedding is None else embedding[rows], shield=shield_for(worlds[w], margin),
                       smoothing=smoothing)
        paths[rows] = part.paths[:, -1:].repeat(horizon + 1, 1)
        paths[rows, : part.paths.shape[1]] = part.paths
        steps[rows], reached[rows] = part.steps, part.reached
    return Rollout(paths, steps, reached)


def goal_rows(actor, goals: np.ndarray, goal_configs: np.ndarray | None) -> np.ndarray:
    """The goal rows ``actor`` reads: the points ``(n, task_dim)``, or for a goal-joints actor
    the points and the goal configurations side by side ``(n, task_dim + dof)``."""
    goals = np.asarray(goals, float)
    if not actor.config.goal_joints:
        return goals
    if goal_configs is None:
        raise ValueError("a goal-joints actor needs the queries' goal configurations")
    return np.concatenate([goals, np.asarray(goal_configs, float).reshape(len(goals), -1)], axis=1)


def evaluate_policy(pol, split: str, *, scenario: str | None = None, shield: float | None = None,
                    smoothing: float = 0.0, planner_cap: bool = False) -> Evaluation:
    """A loaded policy file (:class:`hybridmp.networks.PolicyFile`) on the fixed ``test`` or
    ``validation`` queries of ``scenario`` (default: the policy's own); ``shield``,
    ``smoothing``: as :func:`evaluate_actor`; ``planner_cap``: every rollout capped at the
    planner's step cap (``HybridOptions.max_steps``, 400) instead of the authors' 1.5x the
    expert's steps."""
    from hybridmp.networks import view_inputs

    from .scenario import Setup

    setup = Setup.create(scenario or pol.scenario, robot=pol.robot.get("name", "widowx"))
    q = setup.queries(split)
    mdp = MDPConfig(**pol.mdp)
    if planner_cap:
        mdp = dataclasses.replace(mdp, max_steps=HybridOptions().max_steps or mdp.max_steps)
    return evaluate_actor(pol.actor, setup.worlds, q.starts, q.goals, workspace=q.workspace,
                          expert_steps=None if planner_cap else q.expert_steps, mdp=mdp,
                          images=view_inputs(pol.actor.config, setup.images, obstacles=[w.obstacles for w in setup.worlds])
                          if pol.actor.config.image else None,
                          goal_configs=q.goal_configs, shield=shield, smoothing=smoothing)


def main(argv: list[str] | None = None) -> None:
    from hybridmp._cli import HelpFormatter
    from hybridmp.networks import load_policy

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=HelpFormatter)
    ap.add_argument("policy", nargs="+",
                    help="policy file(s) (hybridmp.policy format); with several, also the share of queries that "
                         "the first k of them solve together, k = 2.. (a query counts when any one's rollout "
                         "succeeds: the planner's second opinions, HybridOptions.alternates)")
    ap.add_argument("--scenario", choices=("simple", "hard", "vision"), default=None,
                    help="scenario of the queries (default: the first policy's own)")
    ap.add_argument("--split", choices=("test", "validation"), default="validation", help="query split")
    ap.add_argument("--shield", nargs="?", type=float, const=DEFAULT_MARGIN, default=None, metavar="MARGIN",
                    help="roll out through the planner's clearance shield (hybridmp.shield; the planner's default, "
                         "HybridOptions.shield), keeping MARGIN metres from the boxes (default "
                         f"{DEFAULT_MARGIN}); without it: the policy's own directions")
    ap.add_argument("--smoothing", nargs="?", type=float, const=SMOOTHING, default=0.0, metavar="S",
                    help="the planner's direction smoothing (HybridOptions.smoothing): each direction blended with "
                         f"the previous step's, weight S (default {SMOOTHING}); without it: none")
    ap.add_argument("--planner-cap", action="store_true",
                    help="cap every rollout at the planner's step cap (HybridOptions.max_steps) instead of the "
                         "authors' 1.5x the expert path's steps")
    args = ap.parse_args(argv)
    if not 0.0 <= args.smoothing < 1.0:
        ap.error(f"--smoothing must be in [0, 1), got {args.smoothing}")
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(message)s", datefmt="%H:%M:%S")
    solved, scenario = [], args.scenario
    for path in args.policy:
        pol = load_policy(path)
        scenario = scenario or pol.scenario
        ev = evaluate_policy(pol, args.split, scenario=scenario, shield=args.shield, smoothing=args.smoothing,
                             planner_cap=args.planner_cap)
        solved.append(ev.solved)
        print(json.dumps({"policy": str(path), "scenario": scenario, "split": args.split, "shield": args.shield,
                          "smoothing": args.smoothing, "planner_cap": args.planner_cap, **ev.summary()}, indent=1))
    if len(solved) > 1:
        together = np.cumsum(np.array(solved), axis=0) > 0
        print(json.dumps({"together": [{"policies": [str(p) for p in args.policy[: k + 1]],
                                        "success": float(together[k].mean())} for k in range(1, len(solved))]},
                         indent=1))


if __name__ == "__main__":
    main()
