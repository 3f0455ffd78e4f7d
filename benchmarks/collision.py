"""Collision-check throughput on the real WidowX, measured side by side in one run.

    python benchmarks/collision.py [--workspace hard] [--n 20000] [--seed 0]

Prints state checks/s (single calls and batched), certified motion checks/s for 0.025-rad
steps, and their cost relative to checking the same steps by sampling at 0.001 rad (both as
one state check per sample and as one batched call per step). Run it on an idle core
(``taskset -c 0``): absolute figures vary on a shared machine, the ratios much less.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

# benchmarks/ompl.py would shadow the ompl library: keep this folder off sys.path.
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]

import numpy as np  # noqa: E402

from hybridmp._cli import HelpFormatter  # noqa: E402
from hybridmp.collision import CollisionWorld, interpolate  # noqa: E402
from hybridmp.robot import RobotModel  # noqa: E402
from hybridmp.scenarios import fixed_workspace  # noqa: E402


def _rate(fn, items) -> float:
    t = time.perf_counter()
    for it in items:
        fn(*it)
    return len(items) / (time.perf_counter() - t)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=HelpFormatter)
    ap.add_argument("--workspace", default="hard", choices=["simple", "hard"], help="the paper's fixed workspace")
    ap.add_argument("--n", type=int, default=20000, help="configurations for the state-check figures")
    ap.add_argument("--steps", type=int, default=2000, help="0.025-rad steps for the motion figures")
    ap.add_argument("--seed", type=int, default=0, help="seed of the random configurations and steps")
    args = ap.parse_args()

    robot = RobotModel.from_name("widowx")
    world = CollisionWorld(robot, fixed_workspace(args.workspace).obstacles)
    rng = np.random.default_rng(args.seed)
    print(f"robot {robot.name}: {world.n_primitives} primitives, {world.n_self_pairs} self pairs, "
          f"{len(world.obstacles)} obstacles ({args.workspace})")

    q = robot.random_configurations(args.n, rng)
    t = time.perf_counter()
    valid = world.is_valid_batch(q)
    batch_rate = args.n / (time.perf_counter() - t)
    single_rate = _rate(world.is_valid, [(x,) for x in q[: args.n // 4]])
    print(f"state checks: {single_rate:,.0f}/s single calls, {batch_rate:,.0f}/s batched "
          f"({valid.mean():.1%} of random configurations valid)")

    # 0.025-rad steps from valid configurations, in random directions (the env's step).
    starts = q[valid][: args.steps]
    d = rng.normal(size=starts.shape)
    ends = np.clip(starts + 0.025 * d / np.linalg.norm(d, axis=1, keepdims=True), robot.lower, robot.upper)
    pairs = list(zip(starts, ends))
    cert = _rate(world.is_motion_valid, pairs)
    world.counter = type(world.counter)()
    t = time.perf_counter()
    batch_cert_res = world.is_motion_valid_batch(starts, ends)
    cert_batched = len(pairs) / (time.perf_counter() - t)
    sampled_batched = _rate(lambda a, b: world.is_motion_valid_sampled(a, b, 0.001), pairs)

    def sampled_single(a, b):
        for x in interpolate(a, b, 0.001):
            if not world.is_valid(x):
                return False
        return True

    sampled_seq = _rate(sampled_single, pairs[: max(len(pairs) // 4, 1)])
    agree = np.array([world.is_motion_valid_sampled(a, b, 0.001) for a, b in pairs])
    print(f"certified motion checks (0.025-rad steps): {cert:,.0f}/s one at a time, "
          f"{cert_batched:,.0f}/s batched ({batch_cert_res.mean():.1%} accepted)")
    print(f"0.001-rad sampling of the same steps: {sampled_seq:,.0f}/s with one state check per sample, "
          f"{sampled_batched:,.0f}/s with one batched check per step")
    print(f"cost ratio sampled/certified: {cert / sampled_seq:.1f}x vs per-sample state checks, "
          f"{cert / sampled_batched:.1f}x vs batched sampling; batched certified vs batched sampling "
          f"{cert_batched / sampled_batched:.1f}x")
    print(f"certified accepted {batch_cert_res.sum()} steps, 0.001 sampling accepted {agree.sum()}; "
          f"certified-accepted but sampling-rejected: {(batch_cert_res & ~agree).sum()}")


if __name__ == "__main__":
    main()
