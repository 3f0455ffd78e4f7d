"""Ship a trained policy: the deliberate copy of a run's best policy into the package.

    python -m training.ship runs/hard-ddpgmp-s0 --name hard

copies ``<run>/best_policy.pt`` to ``hybridmp/weights/policy_<name>.pt`` and writes its model card
``hybridmp/weights/policy_<name>.md`` (command, seed, episodes, updates, wall time, machine, test
and validation success) from what the policy file records. Training itself never writes there.
"""

from __future__ import annotations

import argparse
import json
import shutil
from pathlib import Path

from hybridmp.networks import load_policy, save_policy

PACKAGE_WEIGHTS = Path(__file__).resolve().parent.parent / "hybridmp" / "weights"


def model_card(name: str, info: dict, scenario: str) -> str:
    """The markdown model card of a shipped policy from its recorded ``info``."""
    val = info.get("validation", {})
    cfg = info.get("config", {})
    lines = [
        f"# policy_{name}.pt: DDPG-MP policy for the {scenario} scenario",
        "",
        "| what | value |",
        "|---|---|",
        f"| command | `{info.get('command', '?')}` |",
        f"| variant | {cfg.get('variant', '?')} |",
        f"| seed | {cfg.get('seed', '?')} |",
        f"| episodes | {info.get('episodes', '?')} |",
        f"| updates | {info.get('updates', '?')} |",
        f"| wall time | {info.get('wall_s', '?')} s |",
        f"| machine | {info.get('machine', '?')} |",
        f"| weights | {info.get('weights', 'actor')} (`actor`: the trained actor; `average`: the moving average of its weights, `--policy-average` per update; `slow average`: the slower one, `--slow-average`) |",
        f"| test success | {info.get('test_success', '?')} on {info.get('test_queries', '?')} test queries |",
        f"| validation success | {val.get('success', 'not validated')} on {val.get('n', '?')} unseen queries |",
        "",
        f"Re-evaluate: `python -m training.evaluate hybridmp/weights/policy_{name}.pt --split validation`.",
        "",
        "Full config:",
        "",
        "```json",
        json.dumps(cfg, indent=1),
        "```",
        "",
    ]
    return "\n".join(lines)


def validate(policy_path: Path) -> dict:
    """Success of a policy file on its scenario's validation queries (and write it into the
    file's ``info``, as the trainer does at the end of a run)."""
    from .evaluate import evaluate_policy

    pol = load_policy(policy_path)
    ev = evaluate_policy(pol, "validation")
    save_policy(policy_path, pol.actor, mdp=pol.mdp, robot=pol.robot, scenario=pol.scenario,
                workspace=pol.workspace, info=dict(pol.info, validation=ev.summary()))
    return ev.summary()


def ship(run_dir: Path, name: str, *, dest: Path = PACKAGE_WEIGHTS) -> Path:
    """Copy ``run_dir/best_policy.pt`` to ``dest/policy_<name>.pt`` with its model card
    (validating it first on the 1000 validation queries if the run did not)."""
    src = Path(run_dir) / "best_policy.pt"
    pol = load_policy(src)
    if "validation" not in pol.info:
        validate(src)
        pol = load_policy(src)
    dest.mkdir(parents=True, exist_ok=True)
    out = dest / f"policy_{name}.pt"
    shutil.copyfile(src, out)
    (dest / f"policy_{name}.md").write_text(model_card(name, pol.info, pol.scenario))
    return out


def main(argv: list[str] | None = None) -> None:
    from hybridmp._cli import HelpFormatter

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=HelpFormatter)
    ap.add_argument("run_dir", type=Path, help="run directory holding best_policy.pt")
    ap.add_argument("--name", required=True, help="shipped name: hybridmp/weights/policy_<name>.pt")
    args = ap.parse_args(argv)
    print(ship(args.run_dir, args.name))


if __name__ == "__main__":
    main()
