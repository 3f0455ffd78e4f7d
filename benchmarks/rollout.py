"""Cost of one policy step at planning time, against certifying it, side by side in one run.

    python benchmarks/rollout.py [--policy hard] [--steps 400] [--repeats 5]

On the shipped policy, per step of a one-query rollout: the torch actor at batch 1, the
actor's forward pass in numpy (BLAS, the two-row form the planner used before), compiled
(:mod:`hybridmp.numba_mlp`, one row), a whole compiled step (observation, forward pass, joint
step, clip: :func:`hybridmp.numba_mlp.advance`) and the certified motion check of a 0.025-rad
segment (batched over the rollout, as the planner certifies). Then the compiled forward pass per
row at larger batches (``Planner.plan_many``) against BLAS. Medians of ``--repeats``; the
machine is noisy, so compare the ratios, which are measured in the same run.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

# benchmarks/ompl.py would shadow the ompl library: keep this folder off sys.path.
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]

import numpy as np  # noqa: E402
import torch  # noqa: E402

import hybridmp as hm  # noqa: E402
from hybridmp._cli import HelpFormatter  # noqa: E402
from hybridmp.mdp import observation  # noqa: E402
from hybridmp.nmp import rollout  # noqa: E402
from hybridmp.numba_mlp import advance, forward_rows  # noqa: E402
from hybridmp.policy import load  # noqa: E402
from hybridmp.scenarios import fixed_workspace  # noqa: E402


def _blas_forward(layers: list[tuple[np.ndarray, np.ndarray]], x: np.ndarray) -> np.ndarray:
    """The numpy forward pass of the planner before the compiled one, on the same layers
    (``PackedMLP.layers()``: the observation scaling folded into the first)."""
    (w0, b0), rest = layers[0], layers[1:]
    h = x @ w0 + b0
    for w, b in rest:
        np.maximum(h, np.expm1(np.minimum(h, 0.0)), out=h)
        h = h @ w + b
    np.tanh(h, out=h)
    return h / np.linalg.norm(h, axis=1, keepdims=True)


def _per_call(fn, n: int, repeats: int) -> float:
    """Median seconds per call of ``fn`` over ``repeats`` rounds of ``n`` calls."""
    fn()
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        for _ in range(n):
            fn()
        times.append((time.perf_counter() - t) / n)
    return float(np.median(times))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=HelpFormatter)
    ap.add_argument("--policy", default="hard", choices=["simple", "hard"], help="shipped policy (and its workspace)")
    ap.add_argument("--steps", type=int, default=400, help="steps of the timed rollout")
    ap.add_argument("--repeats", type=int, default=5, help="timed rounds (their median counts)")
    ap.add_argument("--seed", type=int, default=0, help="seed of the start and goal")
    args = ap.parse_args()
    torch.set_num_threads(1)

    planner = hm.Planner(robot="widowx", policy=None)
    robot = planner.robot
    policy = load(args.policy, robot)
    actor = policy.actor
    world = planner.world(list(fixed_workspace(args.policy).obstacles))
    rng = np.random.default_rng(args.seed)
    start = robot.random_configurations(1, rng)[0]
    goal = np.full(robot.task_dim, 9.0)  # out of reach: every rollout takes all its steps
    path = rollout(actor, robot, start[None], goal[None], mdp=policy.mdp, max_steps=args.steps).path(0)
    obs1 = observation(start[None], goal[None])
    obs2 = np.repeat(obs1, 2, axis=0).astype(float)
    x1 = actor.inputs(obs1)
    fixed, offset, scale = actor.step_inputs(goal)
    scratch = np.empty((args.steps + 1, robot.dof))
    scratch[0] = start
    lower, upper = np.asarray(robot.lower, float), np.asarray(robot.upper, float)
    layers = actor.mlp.layers()

    from hybridmp.networks import load_policy
    torch_actor = load_policy(policy.path).actor.eval()
    t_obs = torch.as_tensor(obs1)

    def torch_forward():
        with torch.no_grad():
            torch_actor(t_obs)

    rows = {
        "torch actor, batch 1": _per_call(torch_forward, 500, args.repeats),
        "numpy (BLAS) forward, 2 rows": _per_call(lambda: _blas_forward(layers, obs2), 500, args.repeats),
        "compiled forward, 1 row": _per_call(lambda: forward_rows(actor.mlp, x1), 500, args.repeats),
        "compiled step (advance)": _per_call(
            lambda: advance(actor.mlp, scratch, 0, args.steps, fixed, offset=offset, scale=scale, lower=lower,
                            upper=upper, step_size=policy.mdp.step_size), 3, args.repeats) / args.steps,
        "certified motion check / segment": _per_call(
            lambda: world.is_motion_valid_batch(path[:-1], path[1:]), 2, args.repeats) / (len(path) - 1),
    }
    check = rows["certified motion check / segment"]
    print(f"# {args.policy} policy, {args.steps}-step rollout, torch {torch.__version__} (1 thread), "
          f"medians of {args.repeats}")
    for name, sec in rows.items():
        print(f"{name:<36} {sec * 1e6:8.1f} us   {sec / check:5.2f} x motion check")
    print("# per row at batch N (Planner.plan_many's rollout)")
    for n in (8, 50, 200):
        obs = observation(robot.random_configurations(n, rng), np.repeat(goal[None], n, axis=0))
        xn = actor.inputs(obs)
        comp = _per_call(lambda xn=xn: forward_rows(actor.mlp, xn), 20, args.repeats) / n
        blas = _per_call(lambda xn=xn: _blas_forward(layers, xn), 20, args.repeats) / n
        print(f"N = {n:<4} compiled {comp * 1e6:6.1f} us/row   BLAS {blas * 1e6:6.1f} us/row   "
              f"compiled / BLAS {comp / blas:4.2f}")


if __name__ == "__main__":
    main()
