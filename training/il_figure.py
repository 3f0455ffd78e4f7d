"""The paper's imitation-versus-RL figure: success against the number of expert demonstrations.

    python -m training.il_figure runs/il-bc-simple-1k runs/il-bc-simple-5k runs/il-dagger-simple-14k \\
        --ddpgmp runs/simple-ddpgmp-s0 --plot training/results/il_vs_rl_simple.png
    python -m training.il_figure RUN... --keep training/results/imitation_runs   # records to commit
    python -m training.il_figure training/results/imitation_runs/imitation-simple-*.json --plot FIGURE.png

Each imitation run (``python -m training.imitation``; its ``config.json`` and ``result.json``) is one
point: the validation success of its best test policy (1000 unseen queries) against the expert
demonstrations it learnt from (BC: its corpus; DAgger: its seed corpus plus every label, i.e.
every labelling plan that succeeded; the attempts are in the point as ``label_attempts``). A run not yet
finished has no validation: its best test success (200 queries) is drawn hollow and marked in the
table (a run without any test yet is left out, with a message). Each DDPG-MP run (``python -m
training.ddpgmp``) is a curve: at each test, the success of the policy the trainer keeps (the best
of the actor and its weight averages on the 200 test queries) against the demonstrations consumed
by then (``charts/demos_total``, the warm-start corpus included), with its final validation
success as a filled point when the run holds one. The paper's figures (simple: BC ~0.78 at
most, DAgger 0.80, DDPG-MP 0.994) are drawn as lines for reference.
"""

from __future__ import annotations

import argparse
import csv
import json
from pathlib import Path

PAPER_SIMPLE = {"bc": 0.78, "dagger": 0.80, "ddpgmp": 0.994}
"""The paper's simple-scenario figures: BC's peak, DAgger's and DDPG-MP's success."""


def _best_test(run_dir: Path) -> float | None:
    """The best ``eval/test_success*`` in a run's ``metrics.csv`` (None: no test yet)."""
    best = None
    path = run_dir / "metrics.csv"
    if path.exists():
        with open(path) as fh:
            for r in csv.DictReader(fh):
                if r["name"].startswith("eval/test_success"):
                    best = max(best or 0.0, float(r["value"]))
    return best


RECORD_FORMAT = "hybridmp.imitation_record/1"
"""A finished imitation run kept small enough to commit (``training/results/imitation_runs/``):
its config, command and result, without the run directory (which does not survive a new
machine)."""


def run_record(run_dir: Path) -> dict:
    """What a finished imitation run keeps for the figure: config, command and ``result.json``.

    Raises:
        FileNotFoundError: the run has no validation yet (it has not finished, or it was
            interrupted: resume it first).
    """
    from .imitation import ImitationConfig

    config = json.loads((run_dir / "config.json").read_text())["config"]
    res_path = run_dir / "result.json"
    result = json.loads(res_path.read_text()) if res_path.exists() else {}
    if "validation" not in result:
        raise FileNotFoundError(f"{run_dir} has no validation in a result.json: only a finished run is recorded")
    return {"format": RECORD_FORMAT, "run": run_dir.name, "config": config,
            "command": ImitationConfig.command_of(config), "result": result}


def _load_record(path: Path) -> dict:
    record = json.loads(path.read_text())
    if not isinstance(record, dict) or record.get("format") != RECORD_FORMAT:
        raise ValueError(f"{path} is not a {RECORD_FORMAT} file (python -m training.il_figure RUN --keep DIR "
                         "writes them)")
    return record


def imitation_point(run: Path) -> dict | None:
    """One imitation run's point: method, demonstrations used, success and what it is (None:
    the run has no test yet). ``run``: a run directory, or a run record (:func:`run_record`,
    a ``.json`` file)."""
    note = None
    if run.is_file():
        record = _load_record(run)
        cfg, res, note = record["config"], record["result"], record.get("note")
    else:
        cfg = json.loads((run / "config.json").read_text())["config"]
        res_path = run / "result.json"
        res = json.loads(res_path.read_text()) if res_path.exists() else {}
    demos = int(res.get("demos", cfg["demos"]))
    labels = int(res.get("labels", 0))
    val = res.get("validation", {}).get("success")
    success = val if val is not None else (res.get("best_test") if res.get("best_test") is not None
                                           else _best_test(run) if run.is_dir() else None)
    if success is None:
        return None
    if cfg["method"] == "bc":
        variant = "bc"
    else:
        variant = (f"dagger ({cfg.get('dagger_states', 'failed-last')}, every {cfg.get('dagger_every', 1)} "
                   f"epoch{'s' if cfg.get('dagger_every', 1) != 1 else ''}, <= {cfg.get('dagger_labels', 500)} "
                   f"labels a round, {demos:,}-demonstration seed)")
    measure = "validation" if val is not None else "best test (unfinished)"
    if note:
        measure += " (reconstructed)"
    # DAgger runs are one family per labelled-state rule and seed corpus (a curve joins only runs
    # that differ in how many labels they added)
    states = None if cfg["method"] == "bc" else cfg.get("dagger_states", "failed-last")
    family = "bc" if states is None else f"dagger {states} {demos}"
    return {"run": str(run), "method": cfg["method"], "variant": variant, "family": family, "states": states,
            "scenario": cfg["scenario"],
            "seed": cfg["seed"], "demos": demos, "labels": labels, "label_attempts": int(res.get("label_attempts", 0)),
            "demonstrations": demos + labels, "success": float(success), "measure": measure,
            "epochs": res.get("epochs"), "wall_s": res.get("wall")}


def ddpgmp_curve(run_dir: Path) -> dict:
    """A DDPG-MP run's test success (the best of the actor and its weight averages at each test)
    against the demonstrations consumed by then.

    Raises:
        ValueError: a run logged before ``charts/demos_total`` existed (its per-cycle counts
            miss the demonstrations the expert worker delivered).
    """
    cfg = json.loads((run_dir / "config.json").read_text())["config"]
    demos_at, tests = {}, {}
    with open(run_dir / "metrics.csv") as fh:
        for r in csv.DictReader(fh):
            ep = int(r["episodes"])
            if r["name"] == "charts/demos_total":
                demos_at[ep] = float(r["value"])
            elif r["name"].startswith("eval/test_success"):
                tests[ep] = max(tests.get(ep, 0.0), float(r["value"]))
    if tests and not demos_at:
        raise ValueError(f"{run_dir}: no charts/demos_total in its metrics.csv (a run logged before the "
                         "cumulative count existed): its demonstrations per test are unknown")
    points = []
    for ep, v in sorted(tests.items()):
        before = [e for e in demos_at if e <= ep]
        if before:
            points.append((demos_at[max(before)], v, ep))
    val = None
    res_path = run_dir / "result.json"
    if res_path.exists():
        res = json.loads(res_path.read_text())
        if "validation" in res:
            val = (float(res.get("demos", points[-1][0] if points else 0)), res["validation"]["success"])
    return {"run": str(run_dir), "scenario": cfg["scenario"], "seed": cfg["seed"], "points": points,
            "validation": val}


def table(points: list[dict], curves: list[dict], extra: list[tuple[float, float, str]] = ()) -> str:
    """Markdown rows of the imitation points, the DDPG-MP curves' milestones and ``extra``
    points ``(demonstrations, success, label)``."""
    lines = ["| method | demonstrations | success | measured on | epochs | wall |", "|---|---:|---:|---|---:|---:|"]
    for p in sorted(points, key=lambda p: (p["method"], p["demonstrations"])):
        wall = f"{p['wall_s'] / 60:.0f} min" if p["wall_s"] else "-"
        lines.append(f"| {p['variant']} | {p['demonstrations']:,} | {p['success']:.3f} | {p['measure']} | "
                     f"{p['epochs']} | {wall} |")
    for c in curves:
        for target in (0.5, 0.8, 0.9, 0.95):
            hit = next(((d, v, ep) for d, v, ep in c["points"] if v >= target), None)
            if hit:
                lines.append(f"| DDPG-MP, first test >= {target:g} | {hit[0]:,.0f} | {hit[1]:.3f} | test (200), "
                             f"episode {hit[2]:,} | - | - |")
        if c["validation"]:
            lines.append(f"| DDPG-MP, end of run | {c['validation'][0]:,.0f} | {c['validation'][1]:.3f} | "
                         "validation | - | - |")
    for d, v, label in extra:
        lines.append(f"| {label} | {d:,.0f} | {v:.3f} | validation | - | - |")
    return "\n".join(lines)


def paper_lines(scenario: str) -> list[tuple[str, float, str]]:
    """The paper's reference lines for a figure of ``scenario``: ``(key, success, label)``; its
    imitation-versus-RL figure is on simple only, so other scenarios have none."""
    if scenario != "simple":
        return []
    return [(key, PAPER_SIMPLE[key], label) for key, label in (("bc", "paper BC peak"), ("dagger", "paper DAgger"),
                                                               ("ddpgmp", "paper DDPG-MP"))]


def plot(points: list[dict], curves: list[dict], path: Path, *, title: str = "",
         extra: list[tuple[float, float, str]] = (), scenario: str = "simple") -> None:
    """Success against expert demonstrations (log x), imitation points and DDPG-MP curves (and
    the paper's lines, :func:`paper_lines`)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(10, 4.5))
    families = {"bc": ("tab:blue", "BC (ours)")}
    palette = {"failed-last": ["tab:orange", "tab:brown", "tab:olive"], "visited": ["tab:red", "tab:pink"]}
    shades = {}  # DAgger families drawn so far per labelled-state rule
    for p in sorted((p for p in points if p["states"] is not None), key=lambda p: (p["states"], p["demos"])):
        if p["family"] not in families:
            colors = palette.get(p["states"], ["tab:gray"])
            k = shades[p["states"]] = shades.get(p["states"], -1) + 1
            families[p["family"]] = (colors[k % len(colors)], f"DAgger, {p['states']}, {p['demos']:,}-demonstration seed (ours)")
    for family, (color, label) in families.items():
        mine = sorted((p for p in points if p["family"] == family), key=lambda p: p["demonstrations"])
        if not mine:
            continue
        xs = [p["demonstrations"] for p in mine]
        ax.plot(xs, [p["success"] for p in mine], "-", color=color, alpha=0.6)
        for p in mine:
            ax.plot(p["demonstrations"], p["success"], "o", color=color,
                    mfc=color if p["measure"].startswith("validation") else "white")
        ax.plot([], [], "o-", color=color, label=label)
    for c in curves:
        if c["points"]:
            ax.plot([max(d, 1) for d, _, _ in c["points"]], [v for _, v, _ in c["points"]], "-", color="tab:green",
                    label=f"DDPG-MP (ours, test, seed {c['seed']})")
        if c["validation"]:
            ax.plot(max(c["validation"][0], 1), c["validation"][1], "s", color="tab:green")
    for d, v, label in extra:
        ax.plot(d, v, "s", color="tab:green", label=label)
    styles = {"bc": (":", "tab:blue"), "dagger": ("--", "tab:orange"), "ddpgmp": ("-.", "tab:green")}
    for key, value, label in paper_lines(scenario):
        ax.axhline(value, ls=styles[key][0], lw=1, color=styles[key][1], alpha=0.7, label=label)
    ax.set_xscale("log")
    ax.set_ylim(0, 1.02)
    ax.set_xlabel("expert demonstrations used")
    ax.set_ylabel("success (filled: validation 1000; hollow: test 200)")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))  # outside: the points stay visible
    ax.set_title(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(prog="python -m training.il_figure", description=__doc__.split("\n\n")[0])
    ap.add_argument("runs", nargs="*", type=Path, help="imitation run directories, or their records (.json, --keep)")
    ap.add_argument("--ddpgmp", nargs="*", type=Path, default=[], help="DDPG-MP run directories (curves)")
    ap.add_argument("--point", nargs=3, action="append", default=[], metavar=("DEMOS", "SUCCESS", "LABEL"),
                    help="a DDPG-MP point known otherwise (e.g. a shipped policy's model card): demonstrations "
                         "consumed, validation success, label; may repeat")
    ap.add_argument("--plot", type=Path, default=None, help="write the figure to this PNG")
    ap.add_argument("--keep", type=Path, default=None, metavar="DIR",
                    help="write a record of each finished run directory given to DIR/<run name>.json (config, "
                         "command, result), to commit: the figure can be drawn from the records later")
    args = ap.parse_args(argv)
    if args.keep:
        args.keep.mkdir(parents=True, exist_ok=True)
        for r in args.runs:
            if r.is_dir():
                try:
                    record = run_record(r)
                except FileNotFoundError as exc:
                    print(f"not kept: {exc}")
                    continue
                out = args.keep / f"{r.name}.json"
                print(f"{'replaced' if out.exists() else 'kept'} {out}")
                out.write_text(json.dumps(record, indent=1) + "\n")
    points = []
    for r in args.runs:
        p = imitation_point(r)
        if p is None:
            print(f"{r}: no test yet, left out")
        else:
            points.append(p)
    curves = [ddpgmp_curve(r) for r in args.ddpgmp]
    scenarios = {p["scenario"] for p in points} | {c["scenario"] for c in curves}
    if len(scenarios) > 1:
        ap.error(f"the runs are of several scenarios ({', '.join(sorted(scenarios))}): one figure is one scenario")
    extra = [(float(d), float(v), label) for d, v, label in args.point]
    print(table(points, curves, extra))
    if args.plot:
        scenario = next(iter(scenarios), "simple")
        plot(points, curves, args.plot, title=f"{scenario}: imitation against DDPG-MP", extra=extra, scenario=scenario)
        print(f"wrote {args.plot}")


if __name__ == "__main__":
    main()
