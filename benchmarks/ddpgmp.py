"""DDPG-MP costs, side by side in one run: per update at batch 512 (critic, plain DDPG actor,
model-based actor, the reward model's features alone) and per cycle (env, experts, updates).

    python benchmarks/ddpgmp.py --scenario hard --threads 1 --repeats 20 --cycles 3

Prints milliseconds (median of ``--repeats``) and the ratio of the model-based to the plain actor
update; then runs ``--cycles`` real training cycles and prints their split and episodes per hour.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

# benchmarks/ompl.py would shadow the ompl library: keep this folder off sys.path; the checkout on it
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np
import torch


def _interleaved_ms(fns: list, repeats: int) -> tuple[list[float], list[float]]:
    """Median ms of each function, timed in turn within every repetition (machine noise hits
    them alike), and the median over repetitions of each one's time relative to the second's."""
    for fn in fns:
        fn()  # warm-up
    times = [[] for _ in fns]
    for _ in range(repeats):
        for i, fn in enumerate(fns):
            t0 = time.perf_counter()
            fn()
            times[i].append(time.perf_counter() - t0)
    ratios = [statistics.median(a / b for a, b in zip(t, times[1])) for t in times]
    return [1000 * statistics.median(t) for t in times], ratios


def main() -> None:
    from hybridmp._cli import HelpFormatter
    from training.agent import batch_tensors, critic_loss, ddpg_actor_loss, model_based_actor_loss
    from training.ddpgmp import Config, Trainer

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=HelpFormatter)
    ap.add_argument("--scenario", default="hard", choices=("simple", "hard", "vision"), help="scenario")
    ap.add_argument("--batch", type=int, default=512, help="batch size")
    ap.add_argument("--threads", type=int, default=1, help="torch threads")
    ap.add_argument("--repeats", type=int, default=20, help="timed repetitions per item")
    ap.add_argument("--cycles", type=int, default=3, help="real training cycles to time (0: skip)")
    ap.add_argument("--transition-model", default="learned", choices=("learned", "exact"),
                    help="the model-based actor's p~ and r~ (see python -m training.ddpgmp --help)")
    ap.add_argument("--view", default="encoder", choices=("encoder", "sdf-grid", "sdf-local", "box-local", "frozen-encoder"),
                    help="vision: what actor and critic read of the image (see python -m training.ddpgmp --help)")
    ap.add_argument("--workspaces", type=int, default=0,
                    help="vision: spread the timed batch over this many distinct training workspaces (a long "
                         "run's replay mix; 0: the few the filled buffer holds)")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    with tempfile.TemporaryDirectory() as tmp:
        tr = Trainer(Config(scenario=args.scenario, run_dir=Path(tmp) / "run", progress=False, threads=args.threads,
                            batch_size=args.batch, test_every=10_000, view=args.view,
                            transition_model=args.transition_model))
        ag, c = tr.agent, tr.config
        # fill the buffer with real exploration episodes
        while len(tr.buffer) < 4 * args.batch:
            eps, _, _ = tr.collect()
            for e in eps:
                tr.buffer.add(e)
        rng = np.random.default_rng(0)
        if args.workspaces:  # relabel the buffer's rows over that many workspaces: the cost, not the data, counts
            pool = rng.choice(tr.setup.train_pool, min(args.workspaces, len(tr.setup.train_pool)), replace=False)
            tr.buffer.data["workspace"][: len(tr.buffer)] = rng.choice(pool, size=len(tr.buffer))
        b = batch_tensors(tr.buffer.sample(args.batch, rng), tr.device)

        def critic_step():
            loss = critic_loss(ag.critic, ag.target_actor, ag.target_critic, b, c.gamma, c.critic_l2, tr.images_t)
            ag.critic_opt.zero_grad()
            loss.backward()

        def plain_actor():
            loss = ddpg_actor_loss(ag.actor, ag.critic, b, c.actor_preact_l2, tr.images_t)
            ag.actor_opt.zero_grad()
            loss.backward(inputs=list(ag.actor.parameters()))

        def mb_actor():
            loss = model_based_actor_loss(ag.actor, ag.critic, tr.model, b, gamma=c.gamma,
                                          preact_l2=c.actor_preact_l2, lower=tr.lower, upper=tr.upper,
                                          step_size=tr.mdp.step_size, images=tr.images_t, fields=tr.fields)
            ag.actor_opt.zero_grad()
            loss.backward(inputs=list(ag.actor.parameters()))

        def features():
            a = torch.nn.functional.normalize(torch.randn(args.batch, tr.robot.dof), dim=1).requires_grad_(True)
            if hasattr(tr.model, "features"):
                f = tr.model.features(b["goals"], b["joints"], a, tr.fields, b["workspace"])
                f.sum().backward()
            else:  # the exact-geometry model: its whole forward pass
                logits, r = tr.model(b["goals"], b["joints"], a, index=b["workspace"])
                (logits.sum() + r.sum()).backward()

        def full_update():
            tr.update()

        names = ["critic update (fwd+bwd, targets)", "plain DDPG actor (fwd+bwd)", "model-based actor (fwd+bwd)",
                 "p~ features alone (fwd+bwd; exact: the whole model)", "one full DDPG-MP update (critic+actor+targets+opt)"]
        ms, ratios = _interleaved_ms([critic_step, plain_actor, mb_actor, features, full_update], args.repeats)
        distinct = len(torch.unique(b["workspace"])) if "workspace" in b else 1
        print(f"# {args.scenario}, batch {args.batch}, {args.threads} thread(s), torch {torch.__version__}, "
              f"timed in turn, medians of {args.repeats}; view {args.view}, {args.transition_model} p~, {distinct} distinct workspaces in the batch")
        for name, t, r in zip(names, ms, ratios):
            print(f"{name:55s} {t:8.1f} ms  {r:5.2f} x plain actor")
        print(f"{'model-based / plain actor update (median ratio)':55s} {ratios[2]:8.2f} x")
        if args.cycles:
            t_env = t_exp = t_upd = 0.0
            n_ep = 0
            for _ in range(args.cycles):
                t0 = time.perf_counter()
                eps, q, success = tr.collect()
                t1 = time.perf_counter()
                demos = tr.demonstrations(q, success)
                t2 = time.perf_counter()
                for e in list(eps) + list(demos):
                    tr.buffer.add(e)
                for _ in range(c.updates_per_cycle):
                    tr.update()
                t3 = time.perf_counter()
                t_env, t_exp, t_upd, n_ep = t_env + t1 - t0, t_exp + t2 - t1, t_upd + t3 - t2, n_ep + len(eps)
            total = t_env + t_exp + t_upd
            print(f"per cycle ({c.episodes_per_cycle} episodes, {c.updates_per_cycle} updates): env {t_env / args.cycles:.2f} s, "
                  f"experts {t_exp / args.cycles:.2f} s, updates {t_upd / args.cycles:.2f} s")
            print(f"episodes per hour (sequential): {3600 * n_ep / total:.0f}")


if __name__ == "__main__":
    main()
