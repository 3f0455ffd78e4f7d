"""Where a policy fails on a query split, and whether the reward model saw it coming.

    python benchmarks/policy_failures.py [POLICY] [--split validation] [--reward-model FILE]

Rolls the policy out on the fixed queries (the trainer's test rule: ``ceil(1.5 x expert steps)``,
certified motion check) and prints:

* success, collided, not reached (no collision) at the test cap, and success at 2x and 4x the cap
  (is the cap the limit, or the collisions?); of the rollouts that reach neither goal nor
  obstacle at 4x, how many are stuck (moved at most two steps over their last 50: a two-state
  oscillation) and how far from the goal they end;
* for the steps that collide: the collision probability ``p~`` gives them (the reward model of
  the policy's scenario), and the same for the 1, 2 and 3 steps before;
* on the free steps of solved paths: how often ``p~`` raises a false alarm;
* at the states where the policy collides (and 1, 2 steps before): the share of 512 random
  directions that ``p~`` calls free (> 0.9), i.e. whether the actor had a way out.

This is the diagnostic behind ``--risk-focus`` (training/README.md). Default policy: the shipped
hard one; one torch thread (a few minutes on hard's 1000 validation queries).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

# benchmarks/ompl.py would shadow the ompl library: keep this folder off sys.path; the checkout on it
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]
ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import numpy as np
import torch

from hybridmp.mdp import COLLISION, FREE, MDPConfig, normalize
from hybridmp.networks import load_policy
from hybridmp.nmp import NumpyActor, certify, rollout

MULTIPLIERS = (1, 2, 4)
"""Step caps tried, in multiples of the test cap. One rollout at the largest serves all of them:
the policy is deterministic, so a shorter cap's path is a prefix of the longer one."""
STUCK_WINDOW = 50
"""Steps at the end of an unreached rollout over which 'stuck' is judged (net move <= 2 steps)."""


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("policy", nargs="?", default=str(ROOT / "hybridmp" / "weights" / "policy_hard.pt"))
    ap.add_argument("--split", choices=("test", "validation"), default="validation")
    ap.add_argument("--reward-model", default=None, help="default training/weights/reward_<scenario>.pt")
    ap.add_argument("--directions", type=int, default=512, help="random directions tried per state")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    from training.evaluate import goal_rows, step_caps
    from training.reward_model import load as load_reward_model
    from training.scenario import Setup

    pol = load_policy(args.policy)
    if pol.scenario == "vision":
        raise SystemExit("vision policies are not handled here (one reward model field per workspace)")
    setup = Setup.create(pol.scenario)
    q = setup.queries(args.split)
    mdp = MDPConfig(**pol.mdp)
    goals = goal_rows(pol.actor, q.goals, q.goal_configs)
    caps = step_caps(q.expert_steps, len(q.starts), mdp)
    actor = NumpyActor(pol.actor)

    res = rollout(actor, setup.robot, q.starts, goals, mdp=mdp, max_steps=caps * MULTIPLIERS[-1])
    first = certify(setup.worlds, res, world_index=q.workspace)

    def outcome(mult: int) -> tuple[np.ndarray, np.ndarray]:
        """(solved, collided) ``(N,)`` had the rollout been capped at ``mult`` x the test cap."""
        cap = caps * mult
        collided = (first >= 0) & (first < np.minimum(res.steps, cap))
        return res.reached & (res.steps <= cap) & ~collided, collided

    solved, coll = outcome(1)
    print(f"{pol.scenario} {args.split} ({len(q.starts)} queries), policy {args.policy}")
    print(f"  success {solved.mean():.3f}   collided {coll.mean():.3f}   not reached, no collision "
          f"{(~solved & ~coll).mean():.3f}")
    for m in MULTIPLIERS[1:]:
        print(f"  success with {m}x the step cap: {outcome(m)[0].mean():.3f}")
    stuck_rows = np.flatnonzero(~res.reached & (first < 0))  # no goal and no collision, even at the largest cap
    if len(stuck_rows):
        tail = [res.paths[i, max(0, res.steps[i] - STUCK_WINDOW): res.steps[i] + 1] for i in stuck_rows]
        net = np.array([np.linalg.norm(t[-1] - t[0]) for t in tail])
        left = np.linalg.norm(setup.robot.task_position(res.paths[stuck_rows, res.steps[stuck_rows]])
                              - q.goals[stuck_rows], axis=1)
        print(f"  not reached at {MULTIPLIERS[-1]}x, no collision: {len(stuck_rows)}; moved at most 2 steps over "
              f"the last {STUCK_WINDOW} (stuck, oscillating): {(net <= 2 * mdp.step_size + 1e-9).sum()}; "
              f"end-effector distance left median {np.median(left):.3f} m")

    model = load_reward_model(args.reward_model or ROOT / "training" / "weights" / f"reward_{pol.scenario}.pt").eval()
    T = lambda a: torch.as_tensor(np.asarray(a), dtype=torch.float32)

    def probs(g, j, a):
        with torch.no_grad():
            logits, _ = model(T(g), T(j), T(a))
        return torch.softmax(logits, 1).numpy()

    rows = np.flatnonzero(coll)
    points = q.goals
    if len(rows) == 0:
        print("  no collisions")
        return
    print(f"  p~ on the {len(rows)} colliding steps and before them (collision probability):")
    for back in (0, 1, 2, 3):
        r = rows[first[rows] - back >= 0]
        t = first[r] - back
        p = probs(points[r], res.paths[r, t], normalize(res.paths[r, t + 1] - res.paths[r, t]))[:, COLLISION]
        label = "the colliding step" if back == 0 else f"{back} step{'s' if back > 1 else ''} before"
        print(f"    {label:<20} median {np.median(p):.3f}   > 0.5: {(p > 0.5).mean():.3f}   (n={len(r)})")
    ok = np.flatnonzero(solved)
    j0 = np.concatenate([res.paths[i, : res.steps[i]] for i in ok])
    j1 = np.concatenate([res.paths[i, 1: res.steps[i] + 1] for i in ok])
    g = np.repeat(points[ok], res.steps[ok], axis=0)
    pf = probs(g, j0, normalize(j1 - j0))[:, COLLISION]
    print(f"  free steps of the solved paths: {len(pf)}, p~ collision > 0.5 on {(pf > 0.5).mean():.5f}, "
          f"> 0.1 on {(pf > 0.1).mean():.5f}")
    rng = np.random.default_rng(args.seed)
    dirs = normalize(rng.normal(size=(args.directions, setup.robot.dof)))
    print(f"  a way out: share of {args.directions} random directions with p~ free > 0.9 at the state")
    for back in (0, 1, 2):
        share = []
        for r in rows[first[rows] - back >= 0]:
            j = res.paths[r, first[r] - back]
            p = probs(np.repeat(points[r][None], len(dirs), 0), np.repeat(j[None], len(dirs), 0), dirs)[:, FREE]
            share.append((p > 0.9).mean())
        share = np.array(share)
        label = "where it collides" if back == 0 else f"{back} step{'s' if back > 1 else ''} before"
        print(f"    {label:<20} median {np.median(share):.2f}   states with none: {(share == 0).mean():.2f}")


if __name__ == "__main__":
    main()
