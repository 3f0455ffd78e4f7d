"""Does the expert get to demonstrate? The share of a policy's failed training episodes that the
OMPL expert solves within each time budget (``--expert-timeout`` of the trainer).

    python benchmarks/expert_budget.py [POLICY] [--queries 400] [--timeouts 2 10 30] [--seed 123]

Draws ``--queries`` fresh training queries the trainer's way (:meth:`training.scenario.Setup.draw`),
rolls the policy out on them (deterministic, 400-step cap, certified motion check), and for
each failed one runs the trainer's expert (:func:`training.experts.expert_path`, then the scored
walk of :func:`training.experts.score_path`) with the first budget, and again with the next
budget while it fails. Prints one line per failed query and the number demonstrated within each
budget. Wall times depend on the machine and its load: run it on the machine that trains, under
the load it trains with. Default policy: the shipped hard one.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

# benchmarks/ompl.py would shadow the ompl library: keep this folder off sys.path; the checkout on it
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]
ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import numpy as np
import torch

from hybridmp.mdp import GOAL, MDPConfig
from hybridmp.networks import load_policy
from hybridmp.nmp import NumpyActor, certify, rollout


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("policy", nargs="?", default=str(ROOT / "hybridmp" / "weights" / "policy_hard.pt"))
    ap.add_argument("--queries", type=int, default=400, help="fresh training queries drawn")
    ap.add_argument("--timeouts", type=float, nargs="+", default=[2.0, 10.0, 30.0], help="budgets tried (s)")
    ap.add_argument("--max-steps", type=int, default=400, help="step cap of the rollout (the trainer's --max-steps)")
    ap.add_argument("--seed", type=int, default=123)
    args = ap.parse_args(argv)
    if args.queries < 1 or not args.timeouts or min(args.timeouts) <= 0:
        ap.error("--queries must be >= 1 and every timeout > 0")
    torch.set_num_threads(1)
    from training.experts import expert_path, score_path
    from training.scenario import Setup

    pol = load_policy(args.policy)
    if pol.actor.config.goal_joints or pol.actor.encoder is not None:
        raise SystemExit("goal-joints and image policies are not handled here")
    setup = Setup.create(pol.scenario)
    q = setup.draw(args.queries, np.random.default_rng(args.seed))
    mdp = MDPConfig(**pol.mdp)
    res = rollout(NumpyActor(pol.actor), setup.robot, q.starts, q.goals, mdp=mdp, max_steps=args.max_steps)
    first = certify(setup.worlds, res, world_index=q.workspace)
    ok = res.reached & (first < 0)
    failed = np.flatnonzero(~ok)
    print(f"{pol.scenario}: {len(q.starts)} fresh training queries, policy success {ok.mean():.3f}, "
          f"{len(failed)} failed ({int((first >= 0).sum())} collided)")
    budgets = sorted(args.timeouts)
    solved_at = []
    for i in failed:
        world = setup.worlds[q.workspace[i]]
        tries, at = [], None
        for k, budget in enumerate(budgets):
            t0 = time.perf_counter()
            path = expert_path(world, q.starts[i], q.goals[i], mdp, timeout=budget, rng=np.random.default_rng(int(i)))
            good = path is not None and score_path(world, path, q.goals[i], mdp).classes[-1] == GOAL
            tries.append(f"{budget:g} s: {'demo' if good else 'path, walk fails' if path is not None else 'none'} "
                         f"({time.perf_counter() - t0:.1f} s)")
            if path is not None:
                at = k if good else None
                break
        solved_at.append(at)
        print(f"  query {i:4d}  " + ";  ".join(tries), flush=True)
    counts = [sum(1 for a in solved_at if a is not None and a <= k) for k in range(len(budgets))]
    print("demonstrations of the failed episodes within " + ", ".join(
        f"{b:g} s: {c}" for b, c in zip(budgets, counts)) + f" (of {len(failed)})")


if __name__ == "__main__":
    main()
