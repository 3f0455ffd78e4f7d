"""Collision-check throughput on the real WidowX: the compiled core and the FCL path side by side.

    python benchmarks/collision.py [--workspace hard] [--n 20000] [--steps 2000] [--seed 0]

For each backend (``CollisionWorld(..., backend="compiled")`` and ``backend="fcl"``, same
robot, obstacles and inputs, measured in one run) it prints state checks/s (single calls through
``is_valid`` and batched through ``is_valid_batch``) and certified motion checks/s of 0.025-rad
steps (the MDP's step) and of OMPL-length edges (RRTConnect's default range, 20 % of the space's
extent), single calls through ``is_motion_valid`` and batched through ``is_motion_valid_batch``;
then the ratios and whether the two backends agree on every answer. Run it on an idle core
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
from hybridmp.collision import CollisionWorld  # noqa: E402
from hybridmp.robot import RobotModel  # noqa: E402
from hybridmp.scenarios import fixed_workspace  # noqa: E402


def _per_second(fn, items, *, min_time: float = 0.3) -> float:
    """Calls per second of ``fn(*item)`` over ``items`` (repeated until ``min_time`` s)."""
    calls, t0 = 0, time.perf_counter()
    while True:
        for it in items:
            fn(*it)
        calls += len(items)
        elapsed = time.perf_counter() - t0
        if elapsed >= min_time:
            return calls / elapsed


def _median_us(fn, items, *, repeats: int = 3) -> float:
    """Median microseconds of one call ``fn(*item)``, each call timed on its own."""
    times = []
    clock = time.perf_counter
    for _ in range(repeats):
        for it in items:
            t0 = clock()
            fn(*it)
            times.append(clock() - t0)
    return 1e6 * float(np.median(times))


def _batched_per_second(fn, a, b=None, *, min_time: float = 0.3) -> float:
    calls, t0 = 0, time.perf_counter()
    while True:
        fn(a) if b is None else fn(a, b)
        calls += len(a)
        elapsed = time.perf_counter() - t0
        if elapsed >= min_time:
            return calls / elapsed


def _steps(robot, starts, length, rng):
    d = rng.normal(size=starts.shape)
    return np.clip(starts + length * d / np.linalg.norm(d, axis=1, keepdims=True), robot.lower, robot.upper)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=HelpFormatter)
    ap.add_argument("--workspace", default="hard", choices=["simple", "hard"], help="the paper's fixed workspace")
    ap.add_argument("--n", type=int, default=20000, help="configurations for the state-check figures")
    ap.add_argument("--steps", type=int, default=2000, help="segments for each motion figure")
    ap.add_argument("--seed", type=int, default=0, help="seed of the random configurations and steps")
    args = ap.parse_args()

    robot = RobotModel.from_name("widowx")
    obstacles = fixed_workspace(args.workspace).obstacles
    worlds = {b: CollisionWorld(robot, obstacles, backend=b) for b in ("compiled", "fcl")}
    rng = np.random.default_rng(args.seed)
    w = worlds["compiled"]
    print(f"robot {robot.name}: {w.n_primitives} primitives, {w.n_self_pairs} self pairs, "
          f"{len(w.obstacles)} obstacles ({args.workspace})")
    q = robot.random_configurations(args.n, rng)
    extent = float(np.linalg.norm(robot.upper - robot.lower))
    valid = worlds["fcl"].is_valid_batch(q)
    starts = q[valid][: args.steps]
    cases = {"0.025-rad steps": (starts, _steps(robot, starts, 0.025, rng)),
             f"OMPL-length edges ({0.2 * extent:.2f} rad)": (starts, _steps(robot, starts, 0.2 * extent, rng))}
    # Compile (or load the cache) before timing.
    w.is_valid(q[0]), w.is_valid_batch(q[:2]), w.is_motion_valid(starts[0], starts[0]),
    w.is_motion_valid_batch(starts[:2], starts[:2])

    rows, answers = [], {}
    for name, world in worlds.items():
        items = [(x,) for x in q[: max(args.n // 4, 1)]]
        single = _per_second(world.is_valid, items)
        median = _median_us(world.is_valid, items[:2000])
        batched = _batched_per_second(world.is_valid_batch, q)
        answers[name, "state"] = world.is_valid_batch(q)
        rows.append((name, "state checks", single, batched, median))
        for case, (a, b) in cases.items():
            pairs = list(zip(a, b))
            one = _per_second(world.is_motion_valid, pairs, min_time=0.5)
            median = _median_us(world.is_motion_valid, pairs[:1000], repeats=1 if name == "fcl" else 3)
            many = _batched_per_second(world.is_motion_valid_batch, a, b, min_time=0.5)
            answers[name, case] = world.is_motion_valid_batch(a, b)
            rows.append((name, f"motion checks, {case}", one, many, median))
    print(f"{'backend':<9} {'what':<44} {'single calls/s':>15} {'batched/s':>12} {'mean us':>8} {'median us':>10}")
    for name, what, one, many, median in rows:
        print(f"{name:<9} {what:<44} {one:>15,.0f} {many:>12,.0f} {1e6 / one:>8.1f} {median:>10.1f}")
    half = len(rows) // 2
    print("\ncompiled / fcl:")
    for (_, what, one_c, many_c, _), (_, _, one_f, many_f, _) in zip(rows[:half], rows[half:]):
        print(f"  {what:<44} single {one_c / one_f:6.1f}x   batched {many_c / many_f:6.1f}x")
    print("\nagreement (same inputs):")
    print(f"  state checks: {int((answers['compiled', 'state'] != answers['fcl', 'state']).sum())} of {len(q)} "
          f"differ ({answers['fcl', 'state'].mean():.1%} valid)")
    for case in cases:
        c, f = answers["compiled", case], answers["fcl", case]
        print(f"  {case}: compiled accepts {int(c.sum())}, fcl accepts {int(f.sum())} of {len(c)}; "
              f"compiled-only {int((c & ~f).sum())}, fcl-only {int((f & ~c).sum())}")


if __name__ == "__main__":
    main()
