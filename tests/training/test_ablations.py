"""training.ablations reads real run directories (here: one smoke run) into the table."""

from __future__ import annotations

import json

from training.ablations import PAPER_HARD, keep_summary, run_row, table
from training.ddpgmp import Config, Trainer
from training.il_figure import ddpgmp_curve


def test_ablation_row_and_table_from_a_smoke_run(tmp_path):
    run = tmp_path / "abl"
    Trainer(Config(scenario="hard", variant="ddpg", smoke=True, run_dir=run, progress=False)).run()
    result = json.loads((run / "result.json").read_text())
    row = run_row(run, result["episodes"])
    assert row["variant"] == "ddpg" and row["scenario"] == "hard"
    assert 0.0 <= row["best_test"] <= 1.0 and row["best_episode"] <= result["episodes"]
    assert row["validation"] == result["validation"]["success"]
    text = table([row], result["episodes"])
    assert f"| ddpg | {row['best_test']:.3f}" in text and str(PAPER_HARD["ddpg"]) in text
    early = run_row(run, 16)  # a smaller budget: only the tests up to it, no validation
    assert early["last_episode"] <= 16 and early["validation"] is None
    # a goal-joints run is labelled as such and has no paper figure beside it
    gj = table([dict(row, variant="ddpgmp", label="ddpgmp + goal joints")], result["episodes"])
    assert "| ddpgmp + goal joints |" in gj and str(PAPER_HARD["ddpgmp"]) not in gj
    # the IL-versus-RL figure's DDPG-MP curve: test success against the demonstrations consumed
    curve = ddpgmp_curve(run)
    xs = [d for d, _, _ in curve["points"]]
    assert xs and curve["points"][-1][2] <= result["episodes"] and xs == sorted(xs)  # cumulative
    assert xs[-1] == result["demos"]  # (plain DDPG has no expert: 0; test_ddpgmp counts real ones)
    assert curve["validation"] == (result["demos"], result["validation"]["success"])
    # the summary kept for the repository reads as the run itself
    kept = keep_summary(run, tmp_path / "kept")
    assert kept.name == run.name and (kept / "metrics.csv").stat().st_size < (run / "metrics.csv").stat().st_size
    assert {k: v for k, v in run_row(kept, result["episodes"]).items() if k != "wall_s"} == \
        {k: v for k, v in row.items() if k != "wall_s"}
    assert ddpgmp_curve(kept)["points"] == curve["points"]
