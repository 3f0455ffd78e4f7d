"""The ablation table: runs of several variants compared at the same episode budget.

    python -m training.ablations runs/abl-hard-ddpg-s0 runs/abl-hard-ddpg-her-s0 ... --episodes 2000

For each run directory (its ``config.json`` and ``metrics.csv``) prints one markdown row: the
variant, the best test success among the tests at or before ``--episodes`` (and where it was
reached; the actor's or its weight average's, whichever the trainer kept), the last test
success at or before the budget, the wall time to the budget and, when
the run's ``result.json`` holds the validation of its best test policy and the run stopped at
the budget, that validation success. The paper's figures (validation, 1000 queries, 80K
episodes on hard) are printed beside them.
"""

from __future__ import annotations

import argparse
import csv
import json
from pathlib import Path

PAPER_HARD = {"ddpg": 0.318, "ddpg-her": 0.286, "ddpgmp-noexpert": 0.819, "ddpgmp-her": 0.689, "ddpgmp": 0.973}
"""The paper's validation success on hard per variant (Table: DDPG, DDPG+HER, DDPG-MP (no
expert), DDPG-MP+HER (no expert), DDPG-MP)."""


def run_row(run_dir: Path, budget: int) -> dict:
    """One run's figures at the episode budget."""
    cfg = json.loads((run_dir / "config.json").read_text())["config"]
    tests, wall = [], None
    with open(run_dir / "metrics.csv") as fh:
        for r in csv.DictReader(fh):
            ep = int(r["episodes"])
            if ep <= budget:
                wall = float(r["wall_s"])
                if r["name"] in ("eval/test_success", "eval/test_success_average"):
                    tests.append((ep, float(r["value"])))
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
            "validation": val}


def _label(cfg: dict) -> str:
    """The variant and what was added to it, from a run's recorded config."""
    from .ddpgmp import Config

    return Config(scenario=cfg["scenario"], variant=cfg["variant"], goal_joints=bool(cfg.get("goal_joints")),
                  hindsight=cfg.get("hindsight")).label


def table(rows: list[dict], budget: int) -> str:
    out = [f"| variant | best test (200), <= {budget} episodes | last test | validation (1000) | wall | paper (80K episodes) |",
           "|---|---|---|---|---|---|"]
    for r in rows:
        val = f"{r['validation']:.3f}" if r["validation"] is not None else "-"
        paper = PAPER_HARD.get(r["variant"]) if r["scenario"] == "hard" and r.get("label", r["variant"]) == r["variant"] \
            else None
        out.append(f"| {r.get('label', r['variant'])} | {r['best_test']:.3f} (at {r['best_episode']}) | {r['last_test']:.3f} "
                   f"(at {r['last_episode']}) | {val} | {r['wall_s'] / 60:.0f} min | "
                   f"{paper if paper is not None else '-'} |")
    return "\n".join(out)


def main(argv: list[str] | None = None) -> None:
    from hybridmp._cli import HelpFormatter

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=HelpFormatter)
    ap.add_argument("runs", type=Path, nargs="+", help="run directories")
    ap.add_argument("--episodes", type=int, required=True, help="the episode budget compared")
    args = ap.parse_args(argv)
    print(table([run_row(r, args.episodes) for r in args.runs], args.episodes))


if __name__ == "__main__":
    main()
