"""training.distill: DAgger with the shipped vision policies as teachers on generated workspaces:
its pure parts, a smoke run end to end (the student plans in hybridmp), resuming."""

from __future__ import annotations

import copy
import json

import numpy as np
import pytest
import torch

import hybridmp as hm
from hybridmp.networks import load_policy, shipped_policy_path
from hybridmp.nmp import Rollout
from hybridmp.scenarios import vision_workspaces
from training.distill import (SHIPPED_TEACHERS, DistillConfig, DistillTrainer, failure_states, main,
                              network_digest, path_rows, student_caps)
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
                {"smoothing": 1.0}, {"dagger_cap": 0.5}, {"dagger_cap": -1.0}):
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
    assert blob["info"]["teachers"] == list(SHIPPED_TEACHERS)
    assert SHIPPED_TEACHERS == ("vision_ddpgmp", "vision_alt3", "vision_alt2", "vision_alt1")
    assert blob["info"]["teacher_sha256"] == {  # the teachers' networks, recorded whatever their names
        t: network_digest(load_policy(shipped_policy_path(t)).actor) for t in SHIPPED_TEACHERS}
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
    # a fork: resumed with another learning rate and shortcut labels, both take effect
    fork = DistillTrainer(DistillConfig(smoke=True, run_dir=tmp_path / "twice-smoke", resume=True, lr=5e-5,
                                        shortcut_labels=True, progress=False))
    fork.load_checkpoint()
    assert [g["lr"] for g in fork.opt.param_groups] == [5e-5] and fork.counters.round == 2
    with pytest.raises(ValueError, match="another config"):
        DistillTrainer(DistillConfig(smoke=True, run_dir=tmp_path / "twice-smoke", resume=True,
                                     dagger_states=2, progress=False)).load_checkpoint()


def test_a_network_digest_reads_the_network_only():
    pol = load_policy(shipped_policy_path("vision_alt1"))
    digest = network_digest(pol.actor)
    assert len(digest) == 64 and digest == network_digest(copy.deepcopy(pol.actor))
    other = copy.deepcopy(pol.actor)
    with torch.no_grad():
        next(other.parameters()).view(-1)[0] += 1e-6
    assert network_digest(other) != digest
    assert network_digest(load_policy(shipped_policy_path("vision_alt2")).actor) != digest


def test_the_shipped_distilled_policy_and_its_card():
    """The shipped ``vision`` network was made by this trainer from the shipped DDPG-MP vision
    policies (their networks' digests recorded), and its card says how, with no unknowns."""
    from hybridmp.networks import WEIGHTS_DIR

    pol = load_policy(shipped_policy_path("vision"))
    info = pol.info
    assert info["method"] == "distill" and info["started_from"] == info["teachers"][0] == "vision_ddpgmp"
    assert info["teacher_sha256"] == {t: network_digest(load_policy(shipped_policy_path(t)).actor)
                                      for t in info["teachers"]}
    assert recorded_command(info).startswith("python -m training.distill --seed 0")
    card = (WEIGHTS_DIR / "policy_vision.md").read_text()
    assert card.startswith("# policy_vision.pt: vision policy distilled from the DDPG-MP vision policies")
    assert "?" not in card.split("Full config")[0]  # (the card writes "?" for what the file does not record)
    for row in ("| teachers, tried in order | `vision_ddpgmp` (network sha256", "| rounds |",
                "| validation as the planner rolls it out |", "| view of the image | `box-local` |"):
        assert row in card, row
    assert f"| validation as the planner rolls it out | {info['validation_planner']['success']} " in card


def test_shortcut_labels_walk_certified_shorter_paths():
    """``shortcut_labels``: a teacher's certified path, shortcut and walked again in the MDP's
    steps, has the same ends, no step longer than the MDP's, a shorter length, and every
    segment certified; the walk of a straight segment is its evenly spaced points."""
    from hybridmp.collision import CollisionWorld
    from hybridmp.nmp import certify, rollout
    from hybridmp.policy import load
    from hybridmp.robot import resolve_robot
    from hybridmp.shield import shield_for
    from training.distill import shortened_paths, walk

    w = walk(np.array([[0.0, 0.0], [0.1, 0.0]]), 0.025)
    np.testing.assert_allclose(w, [[0, 0], [0.025, 0], [0.05, 0], [0.075, 0], [0.1, 0]], atol=1e-15)
    assert len(walk(np.array([[0.0, 0.0], [0.0, 0.0], [0.03, 0.0]]), 0.025)) == 3
    robot = resolve_robot("widowx")
    pol = load("vision_alt3", robot)
    sp = load_shipped("vision", "validation")
    spaces = vision_workspaces()
    shorter = 0
    for i in range(12):
        obstacles = spaces[int(sp.workspace[i])].obstacles
        world = CollisionWorld(robot, obstacles)
        res = rollout(pol.actor, robot, sp.starts[i:i + 1], sp.goals[i:i + 1], mdp=pol.mdp, max_steps=400,
                      embedding=pol.embedding(obstacles), shield=shield_for(world))
        if not (res.reached[0] and certify(world, res)[0] < 0):
            continue
        path = res.path(0)
        (short,) = shortened_paths([world], np.zeros(1, int), [path], pol.mdp.step_size)
        np.testing.assert_array_equal(short[0], path[0])
        np.testing.assert_array_equal(short[-1], path[-1])
        steps = np.linalg.norm(np.diff(short, axis=0), axis=1)
        assert steps.max() <= pol.mdp.step_size + 1e-12 and steps.min() > 0
        assert world.path_is_valid(short) and robot.within_limits(short).all()
        shorter += steps.sum() < np.linalg.norm(np.diff(path, axis=0), axis=1).sum() - 1e-9
    assert shorter >= 5
    assert shortened_paths([world], np.zeros(1, int), [None], 0.025) == [None]


def test_student_caps_follow_the_label_paths():
    caps = np.array([400, 400, 400])
    paths = [np.zeros((41, 4)), np.zeros((301, 4)), np.zeros((11, 4))]  # 40, 300 and 10 steps
    np.testing.assert_array_equal(student_caps(caps, paths, 0.0), caps)
    np.testing.assert_array_equal(student_caps(caps, paths, 1.5), [60, 400, 15])
    np.testing.assert_array_equal(student_caps(caps[:1], [np.zeros((3, 4))], 1.5), [3])  # ceil(1.5 x 2)
