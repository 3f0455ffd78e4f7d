"""training.distill: DAgger with the shipped vision policies as teachers on generated workspaces:
its pure parts, a smoke run end to end (the student plans in hybridmp), resuming."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

import hybridmp as hm
from hybridmp.nmp import Rollout
from hybridmp.scenarios import vision_workspaces
from training.distill import DistillConfig, DistillTrainer, failure_states, main, path_rows
from training.queries import load_shipped
from training.ship import recorded_command


def test_path_rows_are_each_steps_start_and_unit_direction():
    p = np.array([[0.0, 0, 0, 0], [0.025, 0, 0, 0], [0.025, 0, 0, 0], [0.025, 0.025, 0, 0]])
    rows = path_rows([p, None], np.array([[0.1, 0.2], [0.3, 0.4]]), np.array([5, 6]), dof=4)
    assert len(rows) == 2  # the step that did not move (clipped at a limit) is left out
    np.testing.assert_allclose(rows.actions, [[1, 0, 0, 0], [0, 1, 0, 0]])
    np.testing.assert_array_equal(rows.joints, p[[0, 2]].astype(np.float32))
    assert rows.workspace.tolist() == [5, 5]
    np.testing.assert_array_equal(rows.goals, np.float32([[0.1, 0.2]] * 2))  # float32, as observations are


def test_failure_states_span_each_failed_rollout_up_to_its_collision():
    paths = np.arange(3 * 11 * 4, dtype=float).reshape(3, 11, 4)
    res = Rollout(paths, np.array([10, 10, 10]), np.array([True, False, True]))
    first = np.array([-1, -1, 4])  # solved, stalled, collided in segment 4
    states = failure_states(res, first, 3)
    assert [i for i, _ in states] == [1, 1, 1, 2, 2, 2]
    np.testing.assert_array_equal(states[2][1], paths[1, 10])  # the stalled one to its end
    np.testing.assert_array_equal(states[5][1], paths[2, 4])  # the collided one to its last valid state


def test_config_refuses_bad_settings():
    for bad in ({"teachers": ()}, {"rounds": 0}, {"lr": 0.0}, {"shield": 0.02}, {"max_wall_time": -1.0},
                {"smoothing": 1.0}):
        with pytest.raises(ValueError):
            DistillConfig(**bad)


def test_smoke_run_end_to_end_and_the_student_plans_in_hybridmp(tmp_path):
    run = tmp_path / "distill-smoke"
    result = main(["--smoke", "--run-dir", str(run), "--no-progress"])
    assert result["rounds"] == 2 and result["workspaces"] == 8 and result["queries"] == 48
    assert 0 < result["teacher_solved"] <= 48 and result["rows"] > 100 and result["updates"] == 10
    assert all(0.0 <= result["validation"][k]["success"] <= 1.0 for k in ("planner", "shield", "own"))
    for name in ("metrics.csv", "curve.png", "checkpoint.pt", "compact.pt", "best_policy.pt", "config.json",
                 "result.json"):
        assert (run / name).exists(), name
    text = (run / "metrics.csv").read_text()
    assert text.startswith("round,wall_s,name,value")
    for metric in ("losses/bc", "charts/teacher_solved", "charts/student_fresh", "eval/test_success"):
        assert metric in text
    json.loads((run / "result.json").read_text(), parse_constant=lambda c: pytest.fail(f"non-JSON {c}"))
    blob = torch.load(run / "best_policy.pt", weights_only=True)
    assert recorded_command(blob["info"]).startswith("python -m training.distill")
    assert blob["info"]["teachers"] == ["vision", "vision_alt3", "vision_alt2", "vision_alt1"]
    planner = hm.Planner("widowx", policy=run / "best_policy.pt")
    sp = load_shipped("vision", "validation")
    obstacles = vision_workspaces()[int(sp.workspace[0])].obstacles
    res = planner.plan(sp.starts[0], hm.EndEffectorGoal(tuple(sp.goals[0])), obstacles, timeout=5.0)
    assert res.success and "nmp_steps" in res.extra
    np.testing.assert_array_equal(res.path[0], sp.starts[0])


def test_generated_workspaces_are_new_and_a_resumed_run_is_the_same_run(tmp_path):
    trainer = DistillTrainer(DistillConfig(smoke=True, run_dir=tmp_path / "probe-smoke", progress=False))
    paper = {tuple(w.obstacles) for w in trainer.base.worlds}
    spaces = trainer.workspaces(0)
    assert len(spaces) == 4 and not any(tuple(w.obstacles) in paper for w in spaces)
    assert [w.obstacles for w in trainer.workspaces(0)] == [w.obstacles for w in spaces]  # seeded per round
    base = ["--smoke", "--no-progress"]
    main(base + ["--run-dir", str(tmp_path / "once-smoke")])
    main(base + ["--run-dir", str(tmp_path / "twice-smoke"), "--rounds", "1"])
    with pytest.raises(FileExistsError, match="already holds a run"):
        main(base + ["--run-dir", str(tmp_path / "twice-smoke")])
    out = main(base + ["--run-dir", str(tmp_path / "twice-smoke"), "--resume"])
    assert out["rounds"] == 2
    a = torch.load(tmp_path / "once-smoke" / "checkpoint.pt", weights_only=False)
    b = torch.load(tmp_path / "twice-smoke" / "checkpoint.pt", weights_only=False)
    for k in a["student"]:
        torch.testing.assert_close(a["student"][k], b["student"][k], rtol=0, atol=0)
    assert a["counters"]["updates"] == b["counters"]["updates"]
