"""Plan one path for the WidowX through the paper's hard workspace and draw it.

    python examples/quickstart.py [--out out] [--seed 0]

Writes ``out/quickstart.png`` (the arm, the obstacles, the path) and ``out/quickstart.gif``.
"""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

import numpy as np

import hybridmp as hm
from hybridmp._cli import HelpFormatter
from hybridmp.scenarios import fixed_workspace, sample_queries
from hybridmp.viz import save_gif, save_png


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=HelpFormatter)
    ap.add_argument("--out", default="out", help="folder for the pictures")
    ap.add_argument("--seed", type=int, default=0, help="seed of the query and of the planner")
    ap.add_argument("--timeout", type=float, default=5.0, help="planning time limit (s)")
    args = ap.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(message)s")

    planner = hm.Planner(robot="widowx", seed=args.seed)
    obstacles = fixed_workspace("hard").obstacles
    query = sample_queries(planner.world(obstacles), 1, np.random.default_rng(args.seed))[0]
    goal = hm.EndEffectorGoal(position=tuple(query.goal), tolerance=0.04)

    result = planner.plan(query.start, goal, obstacles, timeout=args.timeout)
    print(f"success={result.success} source={result.source} waypoints={len(result.path)} "
          f"length={result.length:.2f} rad time={result.time_total * 1000:.0f} ms "
          f"({result.motion_checks} certified motion checks) {result.reason}")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    world = planner.world(obstacles)
    path = result.path if result.success else None
    save_png(world, out / "quickstart.png", path=path, start=query.start, goal=goal,
             title=f"hard workspace: {result.source}, {result.time_total * 1000:.0f} ms")
    if result.success:
        save_gif(world, result.path, out / "quickstart.gif", goal=goal)


if __name__ == "__main__":
    main()
