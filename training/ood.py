"""Where an image policy stops working: its success on workspace families out of the paper's
distribution, beside new workspaces drawn the paper's way.

Each variant draws ``--workspaces`` fresh workspaces with :func:`hybridmp.scenarios.vision_workspaces`'
options (more boxes, larger boxes, boxes nearer to or farther from the arm's pivot; workspaces
with a box outside the policy's image window are drawn again, and counted), then challenging
queries the authors' way (:meth:`training.scenario.Setup.draw`), each kept only when the expert
(OMPL RRTConnect within ``--timeout``, walked in the MDP's steps) reaches GOAL: so every query
is plannable and has the authors' step cap ``ceil(1.5 x expert steps)``. The policy alone is then
rolled out and certified (:func:`training.evaluate.evaluate_actor`, the planner's own rollout).

    python -m training.ood hybridmp/weights/policy_vision.pt --out runs/ood

writes ``ood.json``, ``ood.md`` (the table) and ``ood.png`` (success, collided and stuck shares
per variant) into ``--out``; each variant's planned queries are cached there (``queries-*.npz``),
so a second run with the same settings plans nothing.
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
import logging
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hybridmp.mdp import MDPConfig
from hybridmp.scenarios import vision_workspaces
from hybridmp.shield import DEFAULT_MARGIN

from .evaluate import SMOOTHING

log = logging.getLogger("training.ood")

VARIANTS: dict[str, dict] = {
    "paper's family, new workspaces": {},
    "6-8 boxes": {"box_counts": (6, 7, 8)},
    "boxes 1.25x larger": {"size_scale": 1.25},
    "boxes 1.5x larger": {"size_scale": 1.5},
    "off-centre: nearer (r 0.10-0.20 m)": {"radius": (0.10, 0.20)},
    "off-centre: farther (r 0.30-0.36 m)": {"radius": (0.30, 0.36)},
}
"""Name -> :func:`hybridmp.scenarios.vision_workspaces` options (the paper's: 2-5 boxes, sides
0.01-0.1 m, centres 0.2-0.3 m from the pivot)."""


@dataclass(frozen=True)
class OODConfig:
    """What to measure: with the policy's robot and MDP, these fields determine the queries."""

    workspaces: int = 40
    """Fresh workspaces per variant."""
    queries: int = 200
    """Plannable queries per variant."""
    timeout: float = 2.0
    """Expert (OMPL) budget per drawn query (s)."""
    seed: int = 0
    """Seed of the workspaces, the query draws and the expert."""
    max_draws: int = 5000
    """Give up a variant after this many drawn queries."""


def _variant_seed(config: OODConfig, index: int) -> int:
    return int(np.random.SeedSequence([config.seed, 0x00D, index]).generate_state(1)[0])


def variant_workspaces(config: OODConfig, index: int, robot) -> tuple[list, int]:
    """The variant's workspaces (all inside the image window) and how many were drawn again for
    reaching outside it."""
    from hybridmp.policy import unrenderable

    name, options = list(VARIANTS.items())[index]
    out, redrawn, batch, seed = [], 0, config.workspaces, _variant_seed(config, index)
    while len(out) < config.workspaces:
        for w in vision_workspaces(batch, seed=seed, robot=robot, name=f"ood{index}", **options):
            if unrenderable(w.obstacles):
                redrawn += 1
            elif len(out) < config.workspaces:
                out.append(w)
        seed += 1
        if redrawn > 50 * config.workspaces:
            raise RuntimeError(f"variant {name!r}: almost no workspace fits the image window")
    return out, redrawn


def plan_queries(config: OODConfig, index: int, setup, rng: np.random.Generator, mdp: MDPConfig | None = None) -> dict:
    """Draw and plan until ``config.queries`` queries have an expert walk (in ``mdp``'s steps,
    the policy's MDP) that ends in GOAL, or ``config.max_draws`` queries were drawn."""
    from .experts import demonstration

    mdp = mdp or MDPConfig()
    pool = np.arange(len(setup.worlds))
    rows: dict[str, list] = {"starts": [], "goals": [], "goal_configs": [], "workspace": [], "expert_steps": []}
    drawn = 0
    t0 = time.perf_counter()
    while len(rows["starts"]) < config.queries and drawn < config.max_draws:
        q = setup.draw(16, rng, pool=pool)
        for i in range(len(q.starts)):
            drawn += 1
            w = int(q.workspace[i])
            tr = demonstration(setup.worlds[w], q.starts[i], q.goals[i], mdp, timeout=config.timeout,
                               rng=np.random.default_rng(rng.integers(2**31)), workspace=w)
            if tr is None:
                continue
            for k, v in (("starts", q.starts[i]), ("goals", q.goals[i]), ("goal_configs", q.goal_configs[i]),
                         ("workspace", w), ("expert_steps", len(tr))):
                rows[k].append(v)
            if len(rows["starts"]) == config.queries:
                break
        log.info("%s: %d of %d queries planned, %d drawn (%.0f s)", list(VARIANTS)[index], len(rows["starts"]),
                 config.queries, drawn, time.perf_counter() - t0)
    out = {k: np.asarray(v) for k, v in rows.items()}
    out["drawn"] = np.asarray(drawn)
    if len(rows["starts"]) < config.queries:
        log.warning("%s: only %d of %d queries planned in %d draws (--max-draws)", list(VARIANTS)[index],
                    len(rows["starts"]), config.queries, drawn)
    return out


def _key(config: OODConfig, index: int, robot, mdp: MDPConfig) -> str:
    from hybridmp.robot import robot_record

    blob = json.dumps({"config": dataclasses.asdict(config), "variant": list(VARIANTS.items())[index],
                       "robot": robot_record(robot), "mdp": dataclasses.asdict(mdp)}, sort_keys=True, default=list)
    return hashlib.sha256(blob.encode()).hexdigest()[:12]


def measure(policy_path: str | Path, config: OODConfig | None = None, *, out: str | Path = "runs/ood",
            variants: list[int] | None = None, shield: float | None = None,
            smoothing: float = 0.0) -> list[dict]:
    """Every variant's row: counts, the policy's success, collided and stuck shares (``shield``:
    rolled out through the planner's clearance shield with that margin, m; ``smoothing``: with
    the planner's direction smoothing; see :func:`training.evaluate.evaluate_actor`)."""
    from hybridmp.collision import CollisionWorld
    from hybridmp.networks import load_policy, view_inputs
    from hybridmp.robot import resolve_robot

    from .evaluate import evaluate_actor
    from .scenario import Setup

    config = config or OODConfig()
    chosen = list(range(len(VARIANTS))) if variants is None else list(variants)
    bad = [v for v in chosen if not 0 <= v < len(VARIANTS)]
    if bad:
        raise ValueError(f"variants {bad} do not exist: choose among 0..{len(VARIANTS) - 1} "
                         f"({', '.join(f'{i}: {n}' for i, n in enumerate(VARIANTS))})")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    pol = load_policy(policy_path)
    if not pol.actor.config.image:
        raise ValueError(f"{policy_path} is not an image policy: it knows one fixed workspace only")
    robot = resolve_robot(pol.robot.get("name", "widowx"))
    base = CollisionWorld(robot)
    rows = []
    mdp = MDPConfig(**pol.mdp)
    for index in chosen:
        name = list(VARIANTS)[index]
        ws, redrawn = variant_workspaces(config, index, robot)
        worlds = [base.with_obstacles(w.obstacles) for w in ws]
        images = np.stack([w.image() for w in ws]).astype(np.float32)
        setup = Setup("vision", robot, worlds, images, np.arange(len(ws)), np.arange(len(ws)))
        cache = out / f"queries-{index}-{_key(config, index, robot, mdp)}.npz"
        if cache.exists():
            q = dict(np.load(cache))
        else:
            q = plan_queries(config, index, setup, np.random.default_rng([config.seed, 0x0D0, index]), mdp)
            np.savez(cache, **q)
        if not len(q["starts"]):
            raise RuntimeError(f"variant {name!r}: no plannable query in {int(q['drawn'])} draws")
        ev = evaluate_actor(pol.actor, worlds, q["starts"], q["goals"], workspace=q["workspace"],
                            expert_steps=q["expert_steps"], mdp=mdp,
                            images=view_inputs(pol.actor.config, images, obstacles=[w.obstacles for w in worlds]),
                            goal_configs=q["goal_configs"], shield=shield, smoothing=smoothing)
        n, drawn = len(q["starts"]), int(q["drawn"])
        row = {"variant": name, "options": {k: v for k, v in VARIANTS[name].items()}, "workspaces": len(ws),
               "boxes_mean": float(np.mean([len(w.obstacles) for w in ws])), "workspaces_redrawn": redrawn,
               "queries": n, "short": n < config.queries, "drawn": drawn, "plannable_share": n / drawn if drawn else 0.0,
               "success": ev.success, "reached": ev.reached, "collided": ev.collided,
               "stuck": max(1.0 - ev.success - ev.collided, 0.0) if n else 0.0, "seconds": ev.seconds}
        log.info("%-38s success %.3f  collided %.3f  (%d queries)", name, ev.success, ev.collided, n)
        rows.append(row)
    return rows


def table(rows: list[dict]) -> str:
    """The rows as a markdown table."""
    lines = ["| workspaces | boxes (mean) | plannable share of draws | queries | success | collided | stuck |",
             "|---|---:|---:|---:|---:|---:|---:|"]
    for r in rows:
        lines.append(f"| {r['variant']} | {r['boxes_mean']:.1f} | {r['plannable_share']:.2f} | "
                     f"{r['queries']}{' (short of the target)' if r.get('short') else ''} | "
                     f"**{r['success']:.3f}** | {r['collided']:.3f} | {r['stuck']:.3f} |")
    return "\n".join(lines)


def plot(rows: list[dict], path: str | Path, *, title: str = "") -> None:
    """Stacked bars: success, collided and stuck share per variant."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = [r["variant"] for r in rows]
    y = np.arange(len(rows))
    fig, ax = plt.subplots(figsize=(8, 0.5 * len(rows) + 1.4))
    left = np.zeros(len(rows))
    for key, color in (("success", "tab:green"), ("collided", "tab:red"), ("stuck", "tab:gray")):
        v = np.array([r[key] for r in rows])
        ax.barh(y, v, left=left, color=color, label=key)
        left += v
    ax.set_yticks(y, names)
    ax.invert_yaxis()
    ax.set_xlim(0, 1)
    ax.set_xlabel("share of plannable queries (policy alone)")
    ax.legend(loc="lower right", fontsize=8)
    ax.set_title(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(prog="python -m training.ood", description=__doc__.split("\n\n")[0])
    ap.add_argument("policy", help="an image policy file (hybridmp.policy/1)")
    ap.add_argument("--out", default="runs/ood", help="output folder (tables, figure, cached queries)")
    for f in dataclasses.fields(OODConfig):
        ap.add_argument(f"--{f.name.replace('_', '-')}", type=type(f.default), default=f.default)
    ap.add_argument("--variants", type=int, nargs="*", default=None,
                    help=f"which variants (indices into: {', '.join(VARIANTS)}); default all")
    ap.add_argument("--shield", nargs="?", type=float, const=DEFAULT_MARGIN, default=None, metavar="MARGIN",
                    help="roll out through the planner's clearance shield (hybridmp.shield, the planner's default), "
                         f"keeping MARGIN metres from the boxes (default {DEFAULT_MARGIN}); without it: the policy's "
                         "own directions")
    ap.add_argument("--smoothing", nargs="?", type=float, const=SMOOTHING, default=0.0, metavar="S",
                    help="the planner's direction smoothing (HybridOptions.smoothing): each direction blended with "
                         f"the previous step's, weight S (default {SMOOTHING}); without it: none")
    args = ap.parse_args(argv)
    if not 0.0 <= args.smoothing < 1.0:
        ap.error(f"--smoothing must be in [0, 1), got {args.smoothing}")
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s", datefmt="%H:%M:%S")
    config = OODConfig(**{f.name: getattr(args, f.name) for f in dataclasses.fields(OODConfig)})
    t0 = time.perf_counter()
    rows = measure(args.policy, config, out=args.out, variants=args.variants, shield=args.shield,
                   smoothing=args.smoothing)
    out = Path(args.out)
    record = {"policy": str(args.policy), "config": dataclasses.asdict(config), "shield": args.shield,
              "smoothing": args.smoothing, "rows": rows,
              "wall_s": time.perf_counter() - t0}
    (out / "ood.json").write_text(json.dumps(record, indent=1, default=list))
    (out / "ood.md").write_text(table(rows) + "\n")
    how = "policy alone" if args.shield is None else f"policy with the shield ({args.shield} m)"
    how += f", smoothing {args.smoothing}" if args.smoothing else ""
    plot(rows, out / "ood.png", title=f"{Path(args.policy).name}: {how} on plannable queries")
    print(table(rows))
    print(f"wrote {out / 'ood.json'}, {out / 'ood.md'}, {out / 'ood.png'} ({record['wall_s']:.0f} s)")


if __name__ == "__main__":
    main()
