"""Planning-MDP throughput: environment transitions per second on the real WidowX.

    taskset -c 0 python benchmarks/env.py [--seconds 3] [--vision-workspaces 800] [--seed 0]

Steps :class:`training.gym_env.MotionPlanningVectorEnv` (one batched ``BatchEnv`` step per call,
certified motion checks, gymnasium's NEXT_STEP autoreset drawing fresh challenging queries) with
uniform random actions, at batch 16 and 256, in the ``hard`` workspace, in one vision workspace,
and across the vision workspaces (the 800 training workspaces by default, each episode in a
random one, as in training; the occupancy image in the observation). A *transition* is one sub-env taking one MDP
step; the NEXT_STEP reset slots (a finished sub-env's next step, which only resets it) are
counted apart. Each configuration runs twice: with cold query pools (every reset in a workspace
not seen yet samples fresh queries, about 4 ms: the first minutes of training) and with the
pools pre-filled by ``prefill_queries()`` (the steady state of a long run, where resets mostly
take queries drawn ahead; like training from a fixed query set). Run it on an idle core
(``taskset -c 0``): absolute figures vary on a shared machine.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

# benchmarks/ompl.py would shadow the ompl library: keep this folder off sys.path.
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]
# training/ lives in the checkout, not in the installed package.
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

from hybridmp._cli import HelpFormatter  # noqa: E402
from hybridmp.robot import RobotModel  # noqa: E402
from hybridmp.scenarios import vision_split, vision_workspaces  # noqa: E402
from training.gym_env import MotionPlanningVectorEnv  # noqa: E402


def measure(env: MotionPlanningVectorEnv, seconds: float, seed: int, prefill: bool) -> dict:
    rng = np.random.default_rng(seed)
    env.reset(seed=seed)
    if prefill:
        env.prefill_queries()
    for _ in range(20):  # warm up: fill the query pools a little
        env.step(rng.uniform(-1, 1, size=env.action_space.shape))
    transitions = resets = episodes = steps = 0
    classes = np.zeros(3, int)
    t0 = time.perf_counter()
    while True:
        actions = rng.uniform(-1, 1, size=env.action_space.shape)
        _obs, _rew, term, trunc, info = env.step(actions)
        stepped = info["_transition_class"]
        transitions += int(stepped.sum())
        resets += int((~stepped).sum())
        episodes += int((term | trunc).sum())
        classes += np.bincount(info["transition_class"][stepped], minlength=3)
        steps += 1
        elapsed = time.perf_counter() - t0
        if elapsed >= seconds:
            break
    return {"transitions/s": transitions / elapsed, "steps/s": steps / elapsed, "resets": resets,
            "episodes": episodes,
            "classes": classes / max(classes.sum(), 1)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=HelpFormatter)
    ap.add_argument("--seconds", type=float, default=3.0, help="timed stepping per measurement")
    ap.add_argument("--vision-workspaces", type=int, default=800,
                    help="vision training workspaces the episodes spread over")
    ap.add_argument("--batches", type=int, nargs="+", default=[16, 256], help="batch sizes (episodes stepped together)")
    ap.add_argument("--seed", type=int, default=0, help="seed of the envs and the random actions")
    args = ap.parse_args()

    robot = RobotModel.from_name("widowx")
    print(f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} CPUs (other work on this core skews the figures)")
    t = time.perf_counter()
    train, _test = vision_split(vision_workspaces(robot=robot))
    vision = train[: args.vision_workspaces]
    print(f"{len(vision)} vision workspaces ready in {time.perf_counter() - t:.1f} s")

    setups = [("hard", "hard", {}),
              ("vision", "vision, 1 workspace", {"workspaces": vision[:1], "image": True}),
              ("vision", f"vision, {len(vision)} workspaces", {"workspaces": vision, "image": True})]
    for name, label, kw in setups:
        for n in args.batches:
            t = time.perf_counter()
            env = MotionPlanningVectorEnv(n, name, robot=robot, seed=args.seed, **kw)
            env.precompute_images()
            built = time.perf_counter() - t
            for prefill in (False, True):
                r = measure(env, args.seconds, args.seed, prefill)
                free, goal, coll = r["classes"]
                pools = "pre-filled" if prefill else "cold"
                print(f"{label:22s} batch {n:4d}, query pools {pools:10s}: {r['transitions/s']:7,.0f} "
                      f"transitions/s ({r['steps/s']:6,.1f} batched steps/s; {r['episodes']} episodes "
                      f"ended; free/goal/collision {free:.1%}/{goal:.1%}/{coll:.1%}; "
                      f"{r['resets']} reset slots)")
            print(f"{'':22s} ({len(env.workspaces)} workspaces, env built in {built:.1f} s; "
                  f"load average {os.getloadavg()[0]:.2f})")


if __name__ == "__main__":
    main()
