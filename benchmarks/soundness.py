"""The compiled collision core against FCL at full scale (the test suite runs the same audit
smaller).

    python benchmarks/soundness.py [--states 1000000] [--segments 100000] [--vision 50] [--seed 0]

Random configurations go through both backends' state checks (simple, hard and ``--vision``
vision workspaces, the states split evenly between them), grazing configurations (within 1e-8
rad of a contact, found by bisection) too; segments of 0.025 rad drawn through grazing
configurations go through both certified checks, and every segment the compiled check accepts
is re-checked by FCL state checks every 0.0005 rad. Prints per scenario and in total: state
disagreements (and how many are not the documented conservative kind), how many segments each
check accepts, and accepted segments found in collision (must be 0).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]

import numpy as np  # noqa: E402

from hybridmp._cli import HelpFormatter  # noqa: E402
from hybridmp.collision import CollisionWorld  # noqa: E402
from hybridmp.collision_audit import audit  # noqa: E402
from hybridmp.robot import RobotModel  # noqa: E402
from hybridmp.scenarios import fixed_workspace, vision_workspaces  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=HelpFormatter)
    ap.add_argument("--states", type=int, default=1_000_000, help="random configurations in all")
    ap.add_argument("--segments", type=int, default=100_000, help="near-contact segments in all")
    ap.add_argument("--vision", type=int, default=50, help="vision workspaces (the first of the family)")
    ap.add_argument("--seed", type=int, default=0, help="seed of every draw")
    args = ap.parse_args()
    robot = RobotModel.from_name("widowx")
    base = CollisionWorld(robot)
    rng = np.random.default_rng(args.seed)
    groups = [("simple", [fixed_workspace("simple").obstacles]), ("hard", [fixed_workspace("hard").obstacles]),
              (f"vision x{args.vision}", [w.obstacles for w in vision_workspaces(robot=robot)[: args.vision]])]
    share_s, share_m = -(-args.states // 3), -(-args.segments // 3)  # rounded up: at least the totals asked
    total = np.zeros(9, int)
    print(f"{'scenario':<12} {'states':>9} {'differ':>7} {'grazing':>8} {'differ':>7} {'unexpl.':>8} "
          f"{'segments':>9} {'compiled ok':>12} {'fcl ok':>8} {'unsound':>8} {'s':>6}")
    for name, sets in groups:
        t0 = time.perf_counter()
        row = np.zeros(9, int)
        for obstacles in sets:
            r = audit(base.with_obstacles(obstacles), states=-(-share_s // len(sets)),
                      segments=-(-share_m // len(sets)), rng=rng)
            row += [r.states, r.state_disagreements, r.boundary_states, r.boundary_disagreements,
                    r.unexplained_disagreements, r.segments, r.compiled_accepted, r.fcl_accepted, r.unsound]
        total += row
        print(f"{name:<12} " + " ".join(f"{v:>{w},}" for v, w in zip(row, (9, 7, 8, 7, 8, 9, 12, 8, 8)))
              + f" {time.perf_counter() - t0:>6.0f}", flush=True)
    print(f"{'total':<12} " + " ".join(f"{v:>{w},}" for v, w in zip(total, (9, 7, 8, 7, 8, 9, 12, 8, 8))))
    print(f"compiled accepts {total[6] / max(total[7], 1):.3f}x the segments FCL accepts; "
          f"{'SOUND' if total[4] == 0 and total[8] == 0 else 'NOT SOUND'}")


if __name__ == "__main__":
    main()
