"""The ablation table: runs of several variants compared at the same episode budget.

    python -m training.ablations runs/abl-hard-ddpg-s0 runs/abl-hard-ddpg-her-s0 ... --episodes 2000
    python -m training.ablations runs/vision-sdf-s0 runs/vision-local-s0 --episodes 8000 --plot views.png
    python -m training.ablations RUN... --episodes 8000 --keep training/results/runs   # summaries to commit

For each run directory (its ``config.json`` and ``metrics.csv``) prints one markdown row: the
variant, the best test success among the tests at or before ``--episodes`` (and where it was
reached; the actor's or its weight average's, whichever the trainer kept), the last test
success at or before the budget, the wall time to the budget and, when
the run's ``result.json`` holds the validation of its best test policy and the run stopped at
the budget, that validation success. The paper's figures (validation, 1000 queries, 80K
episodes on hard) are printed beside them. Vision runs are labelled with their view, transition
model and query source. ``--plot PNG`` draws every run's test success (the better of the actor
and its weight average at each test) against episodes and against wall time. ``--keep DIR``
writes a summary of each run (its config, result and test rows: a directory this module and
``training.il_figure`` read like the run's own) small enough to commit, since run directories
do not survive a new machine.
"""

from __future__ import annotations

import argparse
import csv
import json
from pathlib import Path

PAPER_HARD = {"ddpg": 0.318, "ddpg-her": 0.286, "ddpgmp-noexpert": 0.819, "ddpgmp-her": 0.689, "ddpgmp": 0.973}
"""The paper's validation success on hard per variant (Table: DDPG, DDPG+HER, DDPG-MP (no
expert), DDPG-MP+HER (no expert), DDPG-MP)."""
PAPER_VISION = {"ddpg": 0.897, "ddpg-her": 0.925, "ddpgmp": 0.936}
"""The paper's validation success on vision per variant (160K episodes)."""
PAPER = {"hard": PAPER_HARD, "vision": PAPER_VISION}

SUMMARY_ROWS = ("eval/", "charts/demos_total")
"""The metrics a run summary (:func:`keep_summary`) keeps: every test, and the demonstrations consumed."""


def keep_summary(run_dir: Path, dest: Path) -> Path:
    """Write ``dest/<run name>/`` with the run's ``config.json``, ``result.json`` (when it has
    one) and the rows of its ``metrics.csv`` named in :data:`SUMMARY_ROWS` plus its last row
    (where it stopped); returns that directory."""
    import shutil

    out = dest / run_dir.name
    out.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(run_dir / "config.json", out / "config.json")
    if (run_dir / "result.json").exists():
        shutil.copyfile(run_dir / "result.json", out / "result.json")
    with open(run_dir / "metrics.csv") as fh:
        lines = fh.read().splitlines()
    kept = [lines[0]] + [ln for ln in lines[1:-1] if ln.split(",")[2].startswith(SUMMARY_ROWS)] + lines[-1:]
    (out / "metrics.csv").write_text("\n".join(kept) + "\n")
    return out


def run_row(run_dir: Path, budget: int) -> dict:
    """One run's figures at the episode budget."""
    cfg = json.loads((run_dir / "config.json").read_text())["config"]
    tests, wall, curve = [], None, {}
    with open(run_dir / "metrics.csv") as fh:
        for r in csv.DictReader(fh):
            ep = int(r["episodes"])
            if ep <= budget:
                wall = float(r["wall_s"])
                if r["name"] in ("eval/test_success", "eval/test_success_average", "eval/test_success_slow_average"):
                    tests.append((ep, float(r["value"])))
                    best_so = curve.get(ep, (0.0, 0.0))[1]
                    curve[ep] = (float(r["wall_s"]), max(best_so, float(r["value"])))
    if not tests:
        raise ValueError(f"{run_dir}: no test at or before {budget} episodes")
    best_ep, best = max(tests, key=lambda t: (t[1], -t[0]))
    last_ep = max(ep for ep, _ in tests)
    last = max(v for ep, v in tests if ep == last_ep)
    val = None
    result = run_dir / "result.json"
    if result.exists():
        res = json.loads(result.read_text())
        if res.get("episodes") == budget and "validation" in res:
            val = res["validation"]["success"]
    return {"variant": cfg["variant"], "label": _label(cfg),
            "seed": cfg["seed"], "scenario": cfg["scenario"], "best_test": best,
            "best_episode": best_ep, "last_test": last, "last_episode": last_ep, "wall_s": wall,
            "validation": val, "curve": sorted((ep, w, v) for ep, (w, v) in curve.items())}


def _label(cfg: dict) -> str:
    """The variant and what was added to it, from a run's recorded config."""
    from .ddpgmp import Config

    label = Config(scenario=cfg["scenario"], variant=cfg["variant"], goal_joints=bool(cfg.get("goal_joints")),
                   hindsight=cfg.get("hindsight")).label
    if cfg["scenario"] == "vision":
        label += f", view {cfg.get('view', 'encoder')}"
        model_based = cfg["variant"].startswith("ddpgmp")  # the plain variants have no p~
        label += ", exact p~" if cfg.get("transition_model") == "exact" and model_based else ""
        label += ", planned queries" if cfg.get("planned_queries") else ""
    if cfg.get("warm_start"):
        label += ", imitation warm start"
    if cfg.get("demo_bc"):
        label += f", demo BC {cfg['demo_bc']:g}"
    for key, name in (("actor_lr", "actor lr"), ("critic_lr", "critic lr")):
        if key in cfg and cfg[key] != 1e-3:  # the paper's rate (Config's default)
            label += f", {name} {cfg[key]:g}"
    return label


def plot(rows: list[dict], path: Path, budget: int) -> None:
    """Test success against episodes and wall time, one line per run."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4), sharey=True)
    for r in rows:
        ep, wall, v = zip(*r["curve"]) if r["curve"] else ((), (), ())
        axes[0].plot(ep, v, "-o", ms=3, label=f"{r['label']} (seed {r['seed']})")
        axes[1].plot([w / 60 for w in wall], v, "-o", ms=3)
    axes[0].set(xlabel="episodes", ylabel="test success (200, best of actor / averages)", ylim=(0, 1.02))
    axes[1].set(xlabel="wall time (min)")
    for ax in axes:
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8, loc="upper left")
    fig.suptitle(f"{rows[0]['scenario']}: runs compared up to {budget} episodes")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def table(rows: list[dict], budget: int) -> str:
    paper = "paper (160K episodes)" if rows and rows[0]["scenario"] == "vision" else "paper (80K episodes)"
    out = [f"| variant | best test (200), <= {budget} episodes | last test | validation (1000) | wall | {paper} |",
           "|---|---|---|---|---|---|"]
    for r in rows:
        val = f"{r['validation']:.3f}" if r["validation"] is not None else "-"
        plain = r.get("label", r["variant"]) == r["variant"] or (
            r["scenario"] == "vision" and r["label"].startswith(f"{r['variant']}, view ")
            and "warm start" not in r["label"])
        paper = PAPER.get(r["scenario"], {}).get(r["variant"]) if plain else None
        out.append(f"| {r.get('label', r['variant'])} | {r['best_test']:.3f} (at {r['best_episode']}) | {r['last_test']:.3f} "
                   f"(at {r['last_episode']}) | {val} | {r['wall_s'] / 60:.0f} min | "
                   f"{paper if paper is not None else '-'} |")
    return "\n".join(out)


def main(argv: list[str] | None = None) -> None:
    from hybridmp._cli import HelpFormatter

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=HelpFormatter)
    ap.add_argument("runs", type=Path, nargs="+", help="run directories")
    ap.add_argument("--episodes", type=int, required=True, help="the episode budget compared")
    ap.add_argument("--plot", type=Path, default=None, help="also draw the runs' test curves into this PNG")
    ap.add_argument("--keep", type=Path, default=None, metavar="DIR",
                    help="write a summary of each run to DIR/<run name>/ (config, result, test rows), to commit")
    args = ap.parse_args(argv)
    for r in args.runs if args.keep else ():
        print(f"kept {keep_summary(r, args.keep)}")
    rows = [run_row(r, args.episodes) for r in args.runs]
    print(table(rows, args.episodes))
    if args.plot is not None:
        plot(rows, args.plot, args.episodes)


if __name__ == "__main__":
    main()
