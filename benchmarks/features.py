"""Cost of the DDPG-MP transition model's input features, side by side in one run.

    python benchmarks/features.py [--batch 512] [--repeats 30] [--threads 1]

Prints milliseconds per forward + backward (w.r.t. the action, as in the actor update) at
``--batch`` transitions on ``--threads`` threads (default 1): the features as first written
(kept as the reference in tests/training/reference_features.py) and the current ones, through
torch (the path other devices take) and with the compiled CPU kernels (the default), all groups
and each group alone (``base`` is in every row: goal, joints, action, truncated next joints;
``fk``, ``field`` and ``self`` each add their group), then the whole shipped TransitionModel
(hard and vision, parameters frozen) with either. Each figure is the median of ``--repeats``
calls and, in brackets, the fastest; on a shared machine the fastest is the steadier figure, and
``--clock cpu`` (the thread's CPU time: time spent waiting for the core is left out) steadier
still (``taskset -c 0`` helps too). ``--flush-denormal`` runs with subnormal floats flushed to zero
(the models' activations and gradients still produce some).
"""

from __future__ import annotations

import argparse
import importlib.util
import statistics
import sys
import time
from pathlib import Path

# benchmarks/ompl.py would shadow the ompl library: keep this folder off sys.path; the checkout on it
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]
ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import numpy as np
import torch


def _reference_module():
    """tests/training/reference_features.py (the original implementation), loaded by path."""
    spec = importlib.util.spec_from_file_location("reference_features", ROOT / "tests" / "training" / "reference_features.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _time_ms(fn, repeats: int, clock=time.perf_counter) -> tuple[float, float]:
    """Median and fastest time (ms, by ``clock``) of ``fn()`` over ``repeats`` calls, after two
    warm-ups."""
    fn()
    fn()
    times = []
    for _ in range(repeats):
        t0 = clock()
        fn()
        times.append(clock() - t0)
    return 1000 * statistics.median(times), 1000 * min(times)


def main() -> None:
    from hybridmp._cli import HelpFormatter

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=HelpFormatter)
    ap.add_argument("--batch", type=int, default=512, help="transitions per call")
    ap.add_argument("--repeats", type=int, default=30, help="timed calls per figure")
    ap.add_argument("--threads", type=int, default=1, help="torch threads")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--flush-denormal", action="store_true", help="flush subnormal floats to zero")
    ap.add_argument("--clock", choices=("wall", "cpu"), default="wall",
                    help="wall time, or this thread's CPU time (steadier on a shared machine)")
    args = ap.parse_args()
    clock = time.perf_counter if args.clock == "wall" else time.thread_time
    torch.set_num_threads(args.threads)
    if args.flush_denormal:
        torch.set_flush_denormal(True)

    from hybridmp.image_features import signed_distance_field
    from hybridmp.robot import RobotModel
    from hybridmp.scenarios import fixed_workspace, vision_workspaces
    from training.features import TransitionFeatures
    from training.reward_model import WEIGHTS_DIR, image_fields, load

    ReferenceFeatures = _reference_module().ReferenceFeatures
    robot = RobotModel.from_name("widowx")
    rng = np.random.default_rng(args.seed)
    n = args.batch
    q = torch.as_tensor(robot.random_configurations(n, rng), dtype=torch.float32)
    d = rng.normal(size=(n, robot.dof))
    unit = torch.as_tensor(d / np.linalg.norm(d, axis=1, keepdims=True), dtype=torch.float32)
    goal = torch.as_tensor(rng.uniform([-0.4, 0.0], [0.4, 0.5], size=(n, 2)), dtype=torch.float32)
    hard_field = torch.as_tensor(signed_distance_field(fixed_workspace("hard").image()))[None]
    zeros = torch.zeros(n, dtype=torch.long)
    print(f"batch {n}, {torch.get_num_threads()} thread(s), torch {torch.__version__}; ms ({args.clock} clock) per "
          f"forward + backward, median [fastest] of {args.repeats}")

    def features_call(module):
        def call():
            action = (0.025 * unit).requires_grad_(True)
            module(goal, q, action, hard_field, zeros).sum().backward()
        return call

    groups = {"all": {"fk": True, "field": True, "self_distance": True}, "base": {"fk": False},
              "fk": {"fk": True}, "field": {"fk": False, "field": True}, "self": {"fk": False, "self_distance": True}}
    print(f"\n{'features (hard field)':24s} {'original':>18s} {'current, torch':>18s} {'compiled':>18s} "
          f"{'speed-up':>9s} {'vs torch':>9s}")
    for name, kw in groups.items():
        old = _time_ms(features_call(ReferenceFeatures(robot, **kw)), args.repeats, clock)
        torch_path = _time_ms(features_call(TransitionFeatures(robot, compiled=False, **kw)), args.repeats, clock)
        new = _time_ms(features_call(TransitionFeatures(robot, **kw)), args.repeats, clock)
        print(f"{name:24s} {old[0]:9.2f} [{old[1]:6.2f}] {torch_path[0]:9.2f} [{torch_path[1]:6.2f}] "
              f"{new[0]:9.2f} [{new[1]:6.2f}] {old[0] / new[0]:8.1f}x {torch_path[0] / new[0]:8.2f}x")

    print(f"\n{'TransitionModel':24s} {'original features':>18s} {'current':>18s} {'speed-up':>9s}")
    ws = vision_workspaces(64, robot=robot, seed=args.seed)
    images = np.stack([w.image() for w in ws])
    for scenario in ("hard", "vision"):
        model = load(WEIGHTS_DIR / f"reward_{scenario}.pt")
        for p in model.parameters():
            p.requires_grad_(False)
        kw = {}
        if model.vision:
            index = torch.as_tensor(rng.integers(len(images), size=n))
            with torch.no_grad():
                embedding = model.embed(torch.as_tensor(images))[index] if model.use_encoder else None
            kw = {"embedding": embedding, "fields": image_fields(images), "index": index}

        def model_call(model=model, kw=kw):
            action = unit.clone().requires_grad_(True)  # the actor's unit directions
            logits, reward = model(goal, q, action, **kw)
            (logits.sum() + reward.sum()).backward()

        new = _time_ms(model_call, args.repeats, clock)
        current = model.featurizer
        c = model.config
        model.featurizer = ReferenceFeatures(robot, fk=c.fk_features, field=c.image_features,
                                             self_distance=c.self_features, spacing=c.outline_spacing,
                                             sharpness=c.sharpness, goal_tolerance=current.goal_tolerance)
        old = _time_ms(model_call, args.repeats, clock)
        model.featurizer = current
        print(f"{scenario:24s} {old[0]:9.2f} [{old[1]:6.2f}] {new[0]:9.2f} [{new[1]:6.2f}] {old[0] / new[0]:8.1f}x")


if __name__ == "__main__":
    main()
