"""Ship a trained policy: the deliberate copy of a run's best policy into the package.

    python -m training.ship runs/hard-ddpgmp-s0 --name hard
    python -m training.ship runs/simple-ddpgmp-s0 --name simple --from-checkpoint average

copies ``<run>/best_policy.pt`` to ``hybridmp/weights/policy_<name>.pt`` and writes its model card
``hybridmp/weights/policy_<name>.md`` (command, seed, episodes, updates, wall time, machine, test
and validation success) from what the policy file records. Training itself never writes there.

``--from-checkpoint {actor,average,slow-average}`` ships one of the networks of the run's last
checkpoint instead (``<run>/checkpoint.pt``, as of its last test), written first as
``<run>/checkpoint_<weights>_<episodes>.pt`` and tested on the 200 test queries. For a run whose
best-test mark was set long ago: the trainer keeps a new best only when it beats the mark, and
near 99 % the 200 test queries separate policies by single queries, while the validation set
(1000) can tell them apart.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import shutil
from pathlib import Path

import torch

from hybridmp.networks import load_policy, save_policy

from .paths import PACKAGE_WEIGHTS


def recorded_command(info: dict) -> str:
    """The command that makes the recorded config (``info["config"]``), rebuilt by its config
    class (``command_of``: policies written before it recorded fewer flags); the recorded
    command when there is no config."""
    cfg = info.get("config")
    if not cfg:
        return info.get("command", "?")
    if "teachers" in cfg:
        from .distill import DistillConfig

        return DistillConfig.command_of(cfg)
    if "method" in cfg:
        from .imitation import ImitationConfig

        return ImitationConfig.command_of(cfg)
    from .ddpgmp_config import Config

    return Config.command_of(cfg)


def _validation_rows(info: dict) -> list[str]:
    """The card's validation rows: own directions, through the shield, as the planner rolls it out."""
    val = info.get("validation", {})
    return [
        f"| validation success | {val.get('success', 'not validated')} on {val.get('n', '?')} unseen queries |",
        *([f"| validation: reached / collided | {val['reached']:.3f} / {val['collided']:.3f} (stuck: "
           f"{max(1 - val['success'] - val['collided'], 0):.3f}) |"] if "reached" in val and "collided" in val else []),
        *([f"| validation with the planner's clearance shield | {info['validation_shield']['success']} (reached / "
           f"collided {info['validation_shield']['reached']:.3f} / {info['validation_shield']['collided']:.3f}; "
           "`HybridOptions.shield`, the planner's default) |"] if "validation_shield" in info else []),
        *([f"| validation as the planner rolls it out | {info['validation_planner']['success']} (reached / "
           f"collided {info['validation_planner']['reached']:.3f} / {info['validation_planner']['collided']:.3f}; "
           "the clearance shield and the direction smoothing, `HybridOptions.smoothing`; the authors' step caps) |"]
          if "validation_planner" in info else []),
    ]


def image_policy_note(view: str | None) -> str:
    """The card's paragraph on where ``Planner(policy="auto")`` uses an image policy reading ``view``."""
    which = (" (at most 8: it reads their exact rectangles; meshes go to the `sdf-local` policies, which render "
             "them)" if view == "box-local" else " or meshes")
    return (f"An image policy: `Planner(policy=\"auto\")` uses it for any box obstacles{which} that cross the "
            "arm's plane inside the image window (x in [-0.5, 0.5] m, z in [0, 0.5] m), and says so in "
            "`extra[\"policy\"]`; every path it returns is certified, and OMPL takes over where it fails. Where it "
            "stops working (more, larger or off-centre boxes): `python -m training.ood` and the table in "
            "training/README.md.")


def _footer(name: str, cfg: dict) -> list[str]:
    return [f"Re-evaluate: `python -m training.evaluate hybridmp/weights/policy_{name}.pt --split validation` "
            "(`--shield`: through the planner's clearance shield; `--shield --smoothing`: as the planner rolls it out).",
            "", "Full config:", "", "```json", json.dumps(cfg, indent=1), "```", ""]


def distill_card(name: str, info: dict, network: dict | None = None) -> str:
    """The model card of a network made by ``training.distill`` (DAgger on the shipped DDPG-MP
    vision policies' paths) from its recorded ``info``; ``network`` is its actor's config."""
    cfg = info.get("config", {})
    digests = info.get("teacher_sha256", {})
    teachers = ", ".join(f"`{t}`" + (f" (network sha256 {digests[t][:12]})" if t in digests else "")
                         for t in info.get("teachers", []))
    lines = [
        f"# policy_{name}.pt: vision policy distilled from the DDPG-MP vision policies",
        "",
        "A single network that imitates what the shipped DDPG-MP vision policies know together: it starts "
        f"from `{info.get('started_from', '?')}` (trained with DDPG-MP, the paper's method) and is fine-tuned "
        "by DAgger with the DDPG-MP policies as teachers, on freshly generated workspaces of the paper's "
        "family (none of the paper's 800 training or 200 held-out workspaces), with the paper's imitation "
        "loss (`python -m training.distill`).",
        "",
        "| what | value |",
        "|---|---|",
        *([f"| command | `{recorded_command(info)}` |"] if "lineage" not in info else [
            "| commands, in turn in one run directory (forks resume its checkpoint with other settings) | "
            + "; ".join(f"rounds {seg['rounds']}: `{seg['command']}`" for seg in info["lineage"]) + " |"]),
        "| method | distillation (DAgger, policy teachers, cosine imitation loss) |",
        f"| teachers, tried in order | {teachers or '?'} |",
        f"| started from | `{info.get('started_from', '?')}` |",
        f"| seed | {cfg.get('seed', '?')} |",
        f"| rounds | {info.get('rounds', '?')} ({info.get('workspaces', '?')} generated workspaces) |",
        f"| updates | {info.get('updates', '?')} (batch {cfg.get('batch_size', '?')}, Adam {cfg.get('lr', '?')}) |",
        f"| wall time | {info.get('wall_s', '?')} s |",
        f"| machine | {info.get('machine', '?')} |",
        f"| test success | {info.get('test_success', '?')} on {info.get('test_queries', '?')} test queries "
        f"(through the shield, {info.get('test_shield', '?')} m) |",
        *_validation_rows(info),
        *([f"| view of the image | `{network.get('view')}` |"] if network else []),
        "",
        image_policy_note((network or {}).get("view")),
        "",
        *_footer(name, cfg),
    ]
    return "\n".join(lines)


def model_card(name: str, info: dict, scenario: str, network: dict | None = None) -> str:
    """The markdown model card of a shipped policy from its recorded ``info`` (``network``: its
    actor's config, read by the distillation card)."""
    if info.get("method") == "distill":
        return distill_card(name, info, network)
    cfg = info.get("config", {})
    lines = [
        f"# policy_{name}.pt: DDPG-MP policy for the {scenario} scenario",
        "",
        "| what | value |",
        "|---|---|",
        f"| command | `{recorded_command(info)}` |",
        f"| variant | {cfg.get('variant', '?')} |",
        f"| seed | {cfg.get('seed', '?')} |",
        f"| episodes | {info.get('episodes', '?')} |",
        f"| updates | {info.get('updates', '?')} |",
        f"| wall time | {info.get('wall_s', '?')} s |",
        f"| machine | {info.get('machine', '?')} |",
        f"| weights | {info.get('weights', 'actor')} (`actor`: the trained actor; `average`: the moving average of its weights, `--policy-average` per update; `slow average`: the slower one, `--slow-average`) |",
        f"| test success | {info.get('test_success', '?')} on {info.get('test_queries', '?')} test queries |",
        *([f"| written from | `{info['source']}` |"] if "source" in info else []),
        *_validation_rows(info),
        *([f"| view swapped | trained reading `{info['view_swap']['trained_view']}`, shipped reading "
           f"`{info['view_swap']['shipped_view']}` (the same networks; with its own view: test "
           f"{info['view_swap'].get('test_success')}, validation "
           f"{(info['view_swap'].get('validation') or {}).get('success', '?')}; from `{info['view_swap']['source']}`) |"]
          if "view_swap" in info else []),
        *([f"| view of the image{' in training' if 'view_swap' in info else ''} | `{cfg.get('view')}`"
           + (f"; imitation ({cfg['method']})" if "method" in cfg else
              f"; transition model `{cfg.get('transition_model', 'learned')}`"
              f"{'; planned training queries' if cfg.get('planned_queries') else ''}"
              f"{'; warm start ' + str(cfg['warm_start']) if cfg.get('warm_start') else ''}") + " |"]
          if scenario == "vision" else []),
        "",
        *([image_policy_note((network or {}).get("view") or (info.get("view_swap") or {}).get("shipped_view")
                             or cfg.get("view")), ""] if scenario == "vision" else []),
        *_footer(name, cfg),
    ]
    return "\n".join(lines)


def validate(policy_path: Path) -> dict:
    """Success of a policy file on its scenario's validation queries: its own directions,
    through the planner's clearance shield, and as the planner rolls it out (the shield and the
    direction smoothing); all three are written into the file's ``info`` (``validation``,
    ``validation_shield``, ``validation_planner``; the trainer writes the first at the end of
    a run)."""
    from hybridmp.shield import DEFAULT_MARGIN

    from .evaluate import SMOOTHING, evaluate_policy

    pol = load_policy(policy_path)
    ev = evaluate_policy(pol, "validation")
    shielded = evaluate_policy(pol, "validation", shield=DEFAULT_MARGIN)
    planner = evaluate_policy(pol, "validation", shield=DEFAULT_MARGIN, smoothing=SMOOTHING)
    save_policy(policy_path, pol.actor, mdp=pol.mdp, robot=pol.robot, scenario=pol.scenario,
                workspace=pol.workspace, info=dict(pol.info, validation=ev.summary(),
                                                   validation_shield=shielded.summary(),
                                                   validation_planner=planner.summary()))
    return ev.summary()


CHECKPOINT_WEIGHTS = {"actor": "actor", "average": "average_actor", "slow-average": "slow_actor"}
"""``--from-checkpoint`` choices and the checkpoint's network each names."""


def policy_from_checkpoint(run_dir: Path, weights: str) -> Path:
    """Write network ``weights`` (a :data:`CHECKPOINT_WEIGHTS` key) of ``run_dir/checkpoint.pt``
    as a policy file ``run_dir/checkpoint_<weights>_<episodes>.pt``, its test success measured
    on the 200 test queries; the file's robot, MDP and workspace records come from the run's
    ``best_policy.pt`` (the same run), its episodes, updates, wall time and config from the
    checkpoint.

    Raises:
        ValueError: an unknown ``weights`` or a checkpoint without that network.
        FileNotFoundError: no checkpoint or no best_policy.pt in ``run_dir``.
    """
    from .evaluate import evaluate_policy

    if weights not in CHECKPOINT_WEIGHTS:
        raise ValueError(f"weights must be one of {sorted(CHECKPOINT_WEIGHTS)}, got {weights!r}")
    run_dir = Path(run_dir)
    ckpt, template = run_dir / "checkpoint.pt", run_dir / "best_policy.pt"
    for f in (ckpt, template):
        if not f.exists():
            raise FileNotFoundError(f"{f} not found: --from-checkpoint needs a run directory with checkpoint.pt "
                                    "and best_policy.pt")
    blob = torch.load(ckpt, map_location="cpu", weights_only=False)
    key = CHECKPOINT_WEIGHTS[weights]
    if key not in blob.get("agent", {}):
        raise ValueError(f"{ckpt} has no {weights} network (it was saved before that network existed)")
    pol = load_policy(template)
    pol.actor.load_state_dict(blob["agent"][key])
    k = blob["counters"]
    info = {n: v for n, v in pol.info.items() if n not in ("validation", "test_success", "test_queries")}
    info.update(episodes=k["episodes"], updates=k["updates"], wall_s=round(k["wall"], 1),
                weights=weights.replace("-", " "), config=blob["config"], source=f"{ckpt} ({weights})")
    ev = evaluate_policy(pol, "test")  # (its actor now holds the checkpoint's network)
    out = run_dir / f"checkpoint_{weights}_{k['episodes']}.pt"
    save_policy(out, pol.actor, mdp=pol.mdp, robot=pol.robot, scenario=pol.scenario, workspace=pol.workspace,
                info=dict(info, test_success=ev.success, test_queries=ev.n))
    return out


SWAPPABLE_VIEWS = ("sdf-local", "box-local")
"""Local views whose networks have the same shapes: a policy trained with one can be shipped
reading the other (:func:`with_view`)."""


def with_view(src: Path, view: str, out: Path) -> Path:
    """Write policy file ``src`` as ``out`` with its local view swapped to ``view`` (the same
    networks: the grid view plus one minimum per moving link, read from the field or from the
    exact box distances), its test success measured again with the new view and the original
    figures kept under ``info["view_swap"]``.

    Raises:
        ValueError: ``src`` does not read a local view, or ``view`` is not one.
    """
    import dataclasses

    from hybridmp.arm_boxes import DEFAULT_SLOTS
    from hybridmp.networks import Actor

    from .evaluate import evaluate_policy

    if view not in SWAPPABLE_VIEWS:
        raise ValueError(f"view must be one of {', '.join(SWAPPABLE_VIEWS)}, got {view!r}")
    pol = load_policy(src)
    before = pol.actor.config
    if before.view not in SWAPPABLE_VIEWS or not before.image:
        raise ValueError(f"{src} reads view {before.view!r}: only {', '.join(SWAPPABLE_VIEWS)} policies can swap views")
    config = dataclasses.replace(before, view=view, local_boxes=DEFAULT_SLOTS if view == "box-local" else 0)
    actor = Actor(pol.actor.obs_offset.numpy(), pol.actor.obs_scale.numpy(), pol.actor.dof, config,
                  robot=pol.actor.local.robot)
    actor.load_state_dict(pol.actor.state_dict())
    pol.actor = actor.eval()
    ev = evaluate_policy(pol, "test")
    swap = {"trained_view": before.view, "shipped_view": view, "test_success": pol.info.get("test_success"),
            "validation": pol.info.get("validation"), "source": str(src)}
    info = {k: v for k, v in pol.info.items() if k != "validation"}
    info.update(view_swap=swap, test_success=ev.success, test_queries=ev.n)
    return save_policy(out, actor, mdp=pol.mdp, robot=pol.robot, scenario=pol.scenario, workspace=pol.workspace,
                       info=info)


def ship(run_dir: Path, name: str, *, dest: Path = PACKAGE_WEIGHTS, from_checkpoint: str | None = None,
         view: str | None = None) -> Path:
    """Copy ``run_dir/best_policy.pt`` (with ``from_checkpoint``: that network of the run's last
    checkpoint, :func:`policy_from_checkpoint`; ``run_dir`` may also be a policy file) to
    ``dest/policy_<name>.pt`` with its model card (validating it first on the 1000 validation
    queries if the run did not); with ``view``, reading that local view instead of its own
    (:func:`with_view`, written first beside the source as ``<stem>_<view>.pt``)."""
    run_dir = Path(run_dir)
    if run_dir.is_file() and from_checkpoint is None:
        src = run_dir
    else:
        src = run_dir / "best_policy.pt" if from_checkpoint is None else policy_from_checkpoint(run_dir, from_checkpoint)
    if view is not None:
        swapped = src.with_name(f"{src.stem}_{view}.pt")
        if swapped.parent.resolve() == Path(dest).resolve():
            raise ValueError(f"--view would write {swapped} into the package's weights: ship from a run directory")
        src = with_view(src, view, swapped)
    pol = load_policy(src)
    if any(k not in pol.info for k in ("validation", "validation_shield", "validation_planner")):
        validate(src)
        pol = load_policy(src)
    dest.mkdir(parents=True, exist_ok=True)
    out = dest / f"policy_{name}.pt"
    shutil.copyfile(src, out)
    (dest / f"policy_{name}.md").write_text(model_card(name, pol.info, pol.scenario,
                                                       network=dataclasses.asdict(pol.actor.config)))
    return out


def main(argv: list[str] | None = None) -> None:
    from hybridmp._cli import HelpFormatter

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=HelpFormatter)
    ap.add_argument("run_dir", type=Path, help="run directory holding best_policy.pt (or a policy file)")
    ap.add_argument("--name", required=True, help="shipped name: hybridmp/weights/policy_<name>.pt")
    ap.add_argument("--from-checkpoint", choices=sorted(CHECKPOINT_WEIGHTS), default=None,
                    help="ship this network of the run's last checkpoint instead of best_policy.pt")
    ap.add_argument("--view", choices=SWAPPABLE_VIEWS, default=None,
                    help="ship it reading this local view instead of its own (the same networks; test and "
                         "validation measured again)")
    args = ap.parse_args(argv)
    print(ship(args.run_dir, args.name, from_checkpoint=args.from_checkpoint, view=args.view))


if __name__ == "__main__":
    main()
