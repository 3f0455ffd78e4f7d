"""One :class:`hybridmp.hybrid.HybridOptions` field at several values, side by side.

    python benchmarks/hybrid_options.py [--option bridge_timeout] [--values 0.1 0.03]
                                        [--scenario vision] [--queries 300]

For each shipped validation query the default planner (``Planner(robot="widowx")``, policy
``"auto"``, second opinions on) plans once per value of the option, the values in a rotating
order per query, so a noisy machine loads them alike. Printed per value: success, mean and
total ``time_total`` and the sources of the paths.

Measured 2026-12-24 on vision, 300 validation queries, with two training runs on the machine:

- ``bridge_timeout`` (s each OMPL bridge may take). A bridge that succeeds mostly takes a few
  milliseconds (OMPL between two nearby waypoints of the rollout); one that fails uses up its
  whole allowance before the query goes on. Two runs: 0.1 s 14.02 / 12.61 s in all, 0.05 s
  13.07 s, 0.03 s 12.59 / 11.60 s, 0.015 s 16.72 s (one query lost to the 5 s timeout); all
  others 100 %. On hard (100 queries, the policy solves 98 alone) 0.1 s and 0.03 s were level
  (1.03 / 1.11 s). The default became 0.03 s. Idle (13:52): 0.1 s 5.20 s, 0.03 s 4.68 s.
- ``roots`` (the search from the start also grows from every ``roots``-th waypoint of each
  failed rollout's certified prefix; 0: from the start alone): 0 9.05 s in all, 4 8.31 s,
  8 7.76 / 8.34 s, 16 8.21 s, 32 8.34 s, all 100 %; searches from the start alone 15 -> 2-3.
  The default became 8. Idle (13:51): 0 6.07 s, 8 5.21 s.
- ``handover`` with roots on: bridge 9.30 s, start 16.83 s.
- ``leaves`` (2026-12-24 15:40, beside one training run; the search from the start also ends
  on the failed rollouts' certified tails): 0 5.41 s in all, 8 5.02 s, both 100 %. The
  default became 8.
- ``bridge_timeout`` again, with roots and leaves (16:35-16:45, beside one training run):
  300 queries 0.03 4.90 / 4.08 s against 0.015 4.46 / 3.82 s, 0.01 3.61 / 4.04 s, 0.005
  3.99 s, 0.003 3.84 s; all 1000 queries (``--queries 1000``) 0.03 29.10 s against 0.01
  28.00 s (99.8 % each, the same 2 out of time); hard (300) 1.24 / 1.25 s. The default
  became 0.01.
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import sys
from pathlib import Path

# benchmarks/ompl.py would shadow the ompl library: keep this folder off sys.path; the checkout on it
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]
ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

import hybridmp as hm  # noqa: E402
from hybridmp._cli import HelpFormatter  # noqa: E402
from hybridmp.hybrid import HybridOptions  # noqa: E402
from hybridmp.scenarios import fixed_workspace, vision_workspaces  # noqa: E402
from training.queries import load_shipped  # noqa: E402

log = logging.getLogger("hybrid_options")
TOLERANCE = 0.04  # m, the goal tolerance of the shipped queries (as examples/compare_rrt.py)


def parse(name: str, default, text: str):
    """``text`` as a value of the field ``name`` whose default is ``default``."""
    if isinstance(default, bool):
        if text.lower() not in ("true", "false", "1", "0"):
            raise SystemExit(f"{name}: expected true or false, got {text!r}")
        return text.lower() in ("true", "1")
    if isinstance(default, int):
        return int(text)
    if isinstance(default, float):
        return float(text)
    return text


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0],
                                 formatter_class=HelpFormatter)
    ap.add_argument("--scenario", default="vision", choices=["simple", "hard", "vision"],
                    help="whose shipped validation queries (and policy) to plan")
    ap.add_argument("--queries", type=int, default=300, help="first N shipped validation queries")
    ap.add_argument("--option", default="bridge_timeout", help="the HybridOptions field to vary")
    ap.add_argument("--values", nargs="+", default=["0.1", "0.03"],
                    help="its values (parsed as the field's default is: int, float, bool or str)")
    ap.add_argument("--timeout", type=float, default=5.0, help="seconds per plan call")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(message)s", datefmt="%H:%M:%S")
    test = load_shipped(args.scenario, "validation")
    n = min(args.queries, len(test))
    if args.scenario == "vision":
        family = vision_workspaces()
        obstacles = [family[int(w)].obstacles for w in test.workspace[:n]]
    else:
        obstacles = [fixed_workspace(args.scenario).obstacles] * n
    fields = {f.name: f for f in dataclasses.fields(HybridOptions)}
    if args.option not in fields:
        ap.error(f"--option: HybridOptions has no field {args.option!r} (it has {', '.join(fields)})")
    values = [parse(args.option, getattr(HybridOptions(), args.option), v) for v in args.values]
    planners = {v: hm.Planner(robot="widowx", hybrid=HybridOptions(**{args.option: v})) for v in values}
    goal = [hm.EndEffectorGoal(tuple(g), TOLERANCE) for g in test.goals[:n]]
    for p in planners.values():  # untimed warm-up: imports, compiled kernels, OMPL set-up
        p.plan(test.starts[0], goal[0], obstacles[0], timeout=args.timeout)
    times = {v: [] for v in values}
    solved = {v: 0 for v in values}
    sources: dict = {v: {} for v in values}
    for i in range(n):
        k = i % len(values)
        for v in values[k:] + values[:k]:
            r = planners[v].plan(test.starts[i], goal[i], obstacles[i], timeout=args.timeout)
            times[v].append(r.time_total)
            solved[v] += bool(r.success)
            sources[v][r.source] = sources[v].get(r.source, 0) + 1
        if (i + 1) % 50 == 0:
            log.info("%d / %d queries", i + 1, n)
    print(f"{args.scenario}, {n} validation queries, timeout {args.timeout:g} s")
    print(f"| {args.option} | success | mean s | total s | sources |")
    print("|---:|---:|---:|---:|---|")
    for v in values:
        src = ", ".join(f"{s} {c}" for s, c in sorted(sources[v].items(), key=lambda x: -x[1]))
        print(f"| {v} | {solved[v] / n:.1%} | {np.mean(times[v]):.4f} | {np.sum(times[v]):.2f} | {src} |")


if __name__ == "__main__":
    main()
