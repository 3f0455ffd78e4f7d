"""Does a local repair of a failed rollout pay for itself? (an idea measured, not adopted)

    python benchmarks/local_repair.py [POLICY] [--scenario vision] [--queries 200]

For each query the policy is rolled out and certified chunk by chunk (``hybridmp.nmp.rollout_one``,
the planner's own neural attempt). When it fails, the repair backs off a random 1..``backoff``
steps from the first rejected segment (a stuck rollout: from a random waypoint), rolls out
again with Gaussian noise on the first ``escape`` directions, and keeps the new attempt when it
certified at least one step; up to ``tries`` repairs a query. Printed per setting: the share of
queries solved and the mean time a query, side by side in one run (the machine is noisy).
Measured 2026-12-22 on vision (200 validation queries, the 13,600-episode policy, one other job
on the machine): alone 0.510 in 24 ms; 4 tries 0.555-0.560 in 25-35 ms; 16 tries 0.570-0.600 in
80 ms. Against a pure RRTConnect median of 0.16 s on these queries the extra 0.09 is not worth
the time, so the planner keeps its handovers (``HybridOptions.handover``).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

# benchmarks/ompl.py would shadow the ompl library: keep this folder off sys.path; the checkout on it
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]
ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402
import torch  # noqa: E402

from hybridmp.mdp import MDPConfig  # noqa: E402
from hybridmp.networks import load_policy, view_inputs  # noqa: E402
from hybridmp.nmp import NumpyActor, rollout_one  # noqa: E402
from training.evaluate import step_caps  # noqa: E402
from training.scenario import Setup  # noqa: E402


class Noisy:
    """The actor's directions, Gaussian noise added to the first ``steps`` of them."""

    def __init__(self, actor, sigma: float, steps: int, rng: np.random.Generator) -> None:
        self.actor, self.sigma, self.steps, self.rng, self.n = actor, sigma, steps, rng, 0

    def __call__(self, obs, embedding=None):
        d = self.actor(obs, embedding)
        if self.n < self.steps:
            d = d + self.sigma * self.rng.standard_normal(d.shape)
        self.n += 1
        return d


def repaired(actor, mdp, world, start, goal, emb, cap, *, tries, backoff, sigma, escape, rng, chunk=32):
    """Whether the rollout, repaired up to ``tries`` times, solves the query; and the tries used."""
    kw = dict(tolerance=mdp.goal_tolerance, step_size=mdp.step_size, chunk=chunk, embedding=emb)
    att = rollout_one(actor, world, start, goal, max_steps=cap, **kw)
    prefix, used = None, 0
    while not att.success and used < tries:
        cert = att.certified if prefix is None else np.vstack([prefix, att.certified[1:]])
        if att.first_invalid < 0:  # stuck: ran out of steps
            k = int(rng.integers(0, len(cert)))
        else:
            k = max(len(cert) - 1 - int(rng.integers(1, backoff + 1)), 0)
        pre, left = cert[: k + 1], cap - k
        if left <= 0:
            pre, left = cert[:1], cap
        again = rollout_one(Noisy(actor, sigma, escape, rng), world, pre[-1], goal, max_steps=left, **kw)
        used += 1
        if again.success or len(again.certified) > 1:
            prefix, att = pre, again
    return att.success, used


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("policy", nargs="?", default=str(ROOT / "hybridmp/weights/policy_vision.pt"))
    ap.add_argument("--scenario", default="vision", choices=("simple", "hard", "vision"))
    ap.add_argument("--queries", type=int, default=200, help="the first N validation queries")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    pol = load_policy(args.policy)
    setup = Setup.create(args.scenario)
    q = setup.queries("validation").head(args.queries)
    n = len(q.starts)
    mdp = MDPConfig(**pol.mdp)
    actor = NumpyActor(pol.actor)
    embs = {}
    if pol.actor.config.image:
        uniq = np.unique(q.workspace)
        with torch.no_grad():
            e = pol.actor.embed(torch.as_tensor(view_inputs(pol.actor.config, setup.images[uniq],
                                                            obstacles=[setup.worlds[i].obstacles for i in uniq]),
                                                dtype=torch.float32)).double().numpy()
        embs = {w: e[i] for i, w in enumerate(uniq)}
    caps = step_caps(q.expert_steps, n, mdp)
    settings = [("alone", dict(tries=0, backoff=8, sigma=0.5, escape=16))]
    for tries in (4, 16):
        for backoff, sigma, escape in ((8, 0.5, 16), (16, 1.0, 24), (24, 0.7, 40)):
            settings.append((f"{tries} tries, back {backoff}, noise {sigma} x {escape}",
                             dict(tries=tries, backoff=backoff, sigma=sigma, escape=escape)))
    print(f"{args.scenario} validation, {n} queries, {Path(args.policy).name}")
    for name, kw in settings:
        rng = np.random.default_rng(args.seed)
        ok, used = np.zeros(n, bool), np.zeros(n, int)
        t = time.perf_counter()
        for i in range(n):
            w = int(q.workspace[i]) if q.workspace is not None else 0
            ok[i], used[i] = repaired(actor, mdp, setup.worlds[w], q.starts[i], q.goals[i], embs.get(w), int(caps[i]),
                                      rng=rng, **kw)
        dt = time.perf_counter() - t
        print(f"{name:36s} success {ok.mean():.3f}   {dt / n * 1e3:6.1f} ms a query   repairs {used.mean():.2f}",
              flush=True)


if __name__ == "__main__":
    main()
