"""Plan among your own boxes: the shipped image policy on obstacles it never saw, against pure
RRTConnect, side by side, drawn.

    python examples/own_boxes.py [--out out] [--queries 6] [--seed 0] [--timeout 5]

The scene is a user's, written here as three ``hm.Box`` (a shelf, a bar overhead, a tilted
block; none of them in any training workspace). ``Planner(robot="widowx")`` picks the shipped
``"vision"`` policy for it (``result.extra["policy"]``): it renders the boxes into the 55 x 111
occupancy image, computes the policy's view, rolls the policy out, certifies every segment and
hands over to OMPL where the neural path fails. ``Planner(policy=None)`` is pure OMPL
RRTConnect. Both plan the same ``--queries`` queries, drawn the authors' way (independent
uniform start and goal configurations, an obstacle between them), one after the other.

Prints one line per query (each planner's source and time) and the totals, and writes
``OUT/own_boxes.png``: one panel per query with the hybrid's path (the arm fading from start
to end, the goal circle). Timings depend on the machine: compare the two columns of one run.
"""

from __future__ import annotations

import argparse
import logging
import math
from pathlib import Path

import numpy as np

import hybridmp as hm
from hybridmp._cli import HelpFormatter
from hybridmp.scenarios import sample_queries
from hybridmp.viz import draw_scene

log = logging.getLogger("examples.own_boxes")

BOXES = (
    hm.Box(center=(0.27, 0.0, 0.12), size=(0.06, 0.02, 0.16), rpy=(0.0, 0.3, 0.0)),   # a shelf side
    hm.Box(center=(0.05, 0.0, 0.38), size=(0.12, 0.02, 0.05)),                       # a bar overhead
    hm.Box(center=(-0.20, 0.0, 0.25), size=(0.08, 0.02, 0.08), rpy=(0.0, 0.6, 0.0)),  # a tilted block
)
"""The user's obstacles (full sizes in metres; the arm moves in the XZ plane, so the boxes are
thin slabs across it, 2 cm deep, as in the paper)."""


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=HelpFormatter)
    ap.add_argument("--out", default="out", help="folder for the picture")
    ap.add_argument("--queries", type=int, default=6, help="queries to plan")
    ap.add_argument("--seed", type=int, default=0, help="seed of the queries and of both planners")
    ap.add_argument("--timeout", type=float, default=5.0, help="planning time limit per query (s)")
    args = ap.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    if args.queries < 1:
        ap.error("--queries must be at least 1")

    hybrid = hm.Planner(robot="widowx", seed=args.seed)
    rrt = hm.Planner(robot="widowx", seed=args.seed, policy=None)
    world = hybrid.world(BOXES)
    queries = sample_queries(world, args.queries, np.random.default_rng(args.seed))
    goals = [hm.EndEffectorGoal(position=tuple(q.goal), tolerance=0.04) for q in queries]
    # one untimed plan each: loads the policy and compiles the rollout and the collision core
    hybrid.plan(queries[0].start, goals[0], BOXES, timeout=args.timeout)
    rrt.plan(queries[0].start, goals[0], BOXES, timeout=args.timeout)

    results = []
    for i, (q, goal) in enumerate(zip(queries, goals)):
        h = hybrid.plan(q.start, goal, BOXES, timeout=args.timeout)
        r = rrt.plan(q.start, goal, BOXES, timeout=args.timeout)
        results.append((h, r))
        print(f"query {i}: hybrid {'ok' if h.success else 'FAILED'} ({h.source}, policy "
              f"{h.extra.get('policy', '-')}) {1000 * h.time_total:7.1f} ms | RRTConnect "
              f"{'ok' if r.success else 'FAILED'} {1000 * r.time_total:7.1f} ms")
    neural = sum(h.source == "nmp" for h, _ in results)
    th = sum(h.time_total for h, _ in results)
    tr = sum(r.time_total for _, r in results)
    print(f"hybrid: {sum(h.success for h, _ in results)}/{len(results)} solved, {neural} by the policy's own path, "
          f"{1000 * th:.0f} ms in all; RRTConnect: {sum(r.success for _, r in results)}/{len(results)} solved, "
          f"{1000 * tr:.0f} ms in all ({tr / max(th, 1e-9):.1f}x the hybrid's time)")

    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    cols = min(3, len(results))
    rows = math.ceil(len(results) / cols)
    fig = Figure(figsize=(4.0 * cols, 2.6 * rows + 1.2), dpi=110, layout="constrained")
    FigureCanvasAgg(fig)
    handles, labels = [], []
    for i, ((h, r), q, goal) in enumerate(zip(results, queries, goals)):
        ax = fig.add_subplot(rows, cols, i + 1)
        title = (f"query {i}: {h.source}, {1000 * h.time_total:.0f} ms\n(RRTConnect {1000 * r.time_total:.0f} ms)"
                 if h.success else f"query {i}: not solved\n({h.reason[:40]})")
        draw_scene(world, path=h.path if h.success else None, start=q.start, goal=goal, ax=ax, title=title)
        legend = ax.get_legend()
        if legend is not None:
            if not handles:
                handles, labels = legend.legend_handles, [t.get_text() for t in legend.get_texts()]
            legend.remove()
    if handles:
        fig.legend(handles, labels, loc="outside lower center", ncol=5, fontsize=7, frameon=False)
    fig.suptitle(f"the user's boxes: hybrid ({sum(h.source == 'nmp' for h, _ in results)} of {len(results)} by the "
                 "policy alone) against pure RRTConnect", fontsize=10)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    fig.savefig(out / "own_boxes.png")
    log.info("wrote %s", out / "own_boxes.png")


if __name__ == "__main__":
    main()
