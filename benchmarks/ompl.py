"""OMPL success and planning time on the paper's hard workspace and vision test workspaces.

    python benchmarks/ompl.py [--n 100] [--timeout 5] [--planners rrtconnect rrt]
    python benchmarks/ompl.py --queries shipped --scenarios hard --n 200 --planners rrtconnect \
        --backends compiled fcl

``--queries shipped`` takes the first ``--n`` of the project's planned hard validation queries
(``training/data/queries-hard.npz``, the queries the trainer validates on) instead of sampling;
``--backends compiled fcl`` plans the same queries on both collision backends one after the
other (the compiled core and the FCL path), so the before/after ratio comes from one run.

Each query is a challenging start/goal pair (an obstacle centre between start and goal) with an
end-effector goal (tolerance 0.04 m) whose goal configuration is known to be reachable from the
start (a node of a random tree of certified motions; in cluttered vision workspaces random pairs
are often in different free-space components, which no planner can solve). Planned with
hybridmp.Planner with no policy (pure OMPL); every success is re-checked by dense 0.0005-rad
sampling on the FCL backend. Prints success rate and median / p95 time per planner and scenario.

Progress goes to stderr (a tqdm bar where tqdm is installed, else a line every 10 %): sampling
the reachable queries takes about 0.1 s each, and a full default run (2 scenarios x 2 planners
x 100 queries) several minutes.
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

# This file is named ompl.py: keep its folder off sys.path so `import ompl` finds the library.
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]

import numpy as np  # noqa: E402

import hybridmp as hm  # noqa: E402
from hybridmp._cli import HelpFormatter, progress  # noqa: E402
from hybridmp.collision import interpolate  # noqa: E402
from hybridmp.ompl_planner import PLANNERS, OMPLOptions  # noqa: E402
from hybridmp.scenarios import fixed_workspace, sample_queries, vision_split, vision_workspaces  # noqa: E402

log = logging.getLogger("benchmarks.ompl")


SHIPPED = Path(__file__).resolve().parent.parent / "training" / "data" / "queries-{}.npz"


def shipped_queries(scenario: str, n: int, split: str = "validation"):
    """The first ``n`` planned queries of a shipped split, as (obstacles, query) pairs."""
    from types import SimpleNamespace

    path = Path(str(SHIPPED).format(scenario))
    if not path.exists():
        raise SystemExit(f"no shipped queries for {scenario!r} ({path} is missing)")
    data = np.load(path)
    ws = fixed_workspace(scenario)
    starts, goals = data[f"{split}__starts"][:n], data[f"{split}__goals"][:n]
    return [(ws.obstacles, SimpleNamespace(start=s, goal=g)) for s, g in zip(starts, goals)]


def queries(planner: hm.Planner, scenario: str, n: int, seed: int):
    rng = np.random.default_rng(seed)
    if scenario == "hard":
        ws = fixed_workspace("hard")
        return [(ws.obstacles, q) for q in sample_queries(planner.world(ws.obstacles), n, rng, reachable=True)]
    _, test = vision_split(vision_workspaces(robot=planner.robot, seed=seed))
    out = []
    for i in progress(list(range(n)), f"{scenario}: sampling queries", log):
        ws = test[i % len(test)]
        out.append((ws.obstacles, sample_queries(planner.world(ws.obstacles), 1, rng, workspace=i,
                                                 reachable=True)[0]))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=HelpFormatter)
    ap.add_argument("--n", type=int, default=100, help="queries per scenario")
    ap.add_argument("--timeout", type=float, default=5.0, help="planning time limit per query (s)")
    ap.add_argument("--planners", nargs="+", default=["rrtconnect", "rrt"], choices=sorted(PLANNERS),
                    help="OMPL planners to compare")
    ap.add_argument("--scenarios", nargs="+", default=["hard", "vision"], choices=["hard", "vision"],
                    help="the paper's hard workspace and/or the vision test workspaces")
    ap.add_argument("--seed", type=int, default=0, help="seed of the queries and of the planners")
    ap.add_argument("--queries", default="sampled", choices=["sampled", "shipped"],
                    help="sampled reachable queries, or the shipped planned validation queries (hard only)")
    ap.add_argument("--backends", nargs="+", default=["auto"], choices=["auto", "compiled", "fcl"],
                    help="collision backends to plan with (the same queries on each)")
    args = ap.parse_args()
    if args.queries == "shipped" and "vision" in args.scenarios:
        ap.error("--queries shipped covers the hard workspace only (no shipped vision queries yet)")
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(message)s", datefmt="%H:%M:%S")

    print(f"{'scenario':8s} {'planner':11s} {'backend':9s} {'success':>8s} {'median s':>9s} {'mean s':>8s} "
          f"{'p95 s':>8s} {'dense ok':>9s}")
    for scenario in args.scenarios:
        base = hm.Planner("widowx", seed=args.seed)
        if args.queries == "shipped":
            cases = shipped_queries(scenario, args.n)
        else:
            log.info("%s: sampling %d reachable queries (about 0.1 s each)", scenario, args.n)
            cases = queries(base, scenario, args.n, args.seed)
        for name in args.planners:
            medians = {}
            reference = hm.Planner("widowx", policy=None, collision_backend="fcl")
            for backend in args.backends:
                planner = hm.Planner("widowx", ompl=OMPLOptions(planner=name), policy=None, seed=args.seed,
                                     collision_backend=backend)
                # Warm up (numba loads or compiles the collision core) before any query is timed.
                planner.plan(cases[0][1].start, hm.EndEffectorGoal(tuple(cases[0][1].goal)), cases[0][0], timeout=1.0)
                times, ok, dense_ok = [], 0, 0
                for obstacles, q in progress(cases, f"{scenario} {name} {backend}", log):
                    res = planner.plan(q.start, hm.EndEffectorGoal(tuple(q.goal)), obstacles, timeout=args.timeout)
                    times.append(res.time_total)
                    if res.success:
                        ok += 1
                        world = reference.world(obstacles)  # re-checked on FCL whatever the backend
                        dense_ok += all(np.all(world.is_valid_batch(interpolate(a, b, 0.0005)))
                                        for a, b in zip(res.path[:-1], res.path[1:]))
                t = np.array(times)
                medians[backend] = np.median(t)
                print(f"{scenario:8s} {name:11s} {backend:9s} {ok / len(cases):8.1%} {np.median(t):9.3f} "
                      f"{t.mean():8.3f} {np.percentile(t, 95):8.3f} {dense_ok:>4d}/{ok:<4d}", flush=True)
            if len(medians) > 1:
                first, *rest = medians
                for other in rest:
                    print(f"{scenario:8s} {name:11s} median {other} / {first}: {medians[other] / medians[first]:.1f}x")


if __name__ == "__main__":
    main()
