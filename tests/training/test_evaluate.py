"""training.evaluate: a policy's success on a shipped query split, and several policies together."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from hybridmp.networks import load_policy
from training.evaluate import evaluate_policy, main

WEIGHTS = Path(__file__).resolve().parents[2] / "hybridmp" / "weights"


def _objects(text: str) -> list[dict]:
    dec, out, i = json.JSONDecoder(), [], 0
    while i < len(text):
        if text[i].isspace():
            i += 1
            continue
        obj, i = dec.raw_decode(text, i)
        out.append(obj)
    return out


def test_several_policies_report_what_they_solve_together(capsys):
    files = [str(WEIGHTS / "policy_hard.pt"), str(WEIGHTS / "policy_simple.pt")]
    main([*files, "--scenario", "simple", "--split", "test"])
    first, second, together = _objects(capsys.readouterr().out)
    assert first["policy"] == files[0] and second["policy"] == files[1] and first["n"] == 200
    solved = [evaluate_policy(load_policy(f), "test", scenario="simple").solved for f in files]
    assert np.isclose(first["success"], solved[0].mean()) and np.isclose(second["success"], solved[1].mean())
    (row,) = together["together"]
    assert row["policies"] == files
    assert np.isclose(row["success"], (solved[0] | solved[1]).mean())
    assert max(first["success"], second["success"]) <= row["success"] <= 1.0


def test_the_shield_option_rolls_out_through_the_planners_shield(capsys):
    """``--shield``: the DDPG-MP vision policy on its 200 test queries, one workspace at a time through
    each world's clearance shield: fewer collisions, more solved (measured 0.82 -> 0.885)."""
    pol = load_policy(WEIGHTS / "policy_vision_ddpgmp.pt")
    plain = evaluate_policy(pol, "test")
    shielded = evaluate_policy(pol, "test", shield=1e-3)
    assert shielded.n == plain.n == 200
    assert shielded.collided < 0.5 * plain.collided and shielded.success > plain.success + 0.03
    main([str(WEIGHTS / "policy_vision_ddpgmp.pt"), "--split", "test", "--shield"])
    (out,) = _objects(capsys.readouterr().out)
    assert out["shield"] == 1e-3 and np.isclose(out["success"], shielded.success)
