"""The hybrid planner against the policy alone and pure OMPL RRTConnect and RRT, side by side.

    python examples/compare_rrt.py [--scenario simple hard] [--queries 200] [--split test] [--timeout 5]
        [--handovers join start perturb perturb-join bridge] [--alternates 2] [--seed 0] [--out runs/compare_rrt] [--no-progress]
    python examples/compare_rrt.py --scenario vision --policy RUN/best_policy.pt   # unseen workspaces

On the first ``--queries`` shipped test (or ``--split validation``) queries of each scenario (``training/data``: drawn the
authors' way, i.e. uniform starts and goals, challenging, each solved by the OMPL expert in
5 s), among that scenario's obstacles (``vision``: each query's own held-out workspace, 800-999), with one
time limit, it runs for every query:

* ``policy``: the shipped policy's rollout alone (or ``--policy``'s), no OMPL (start check + certified rollout,
  ``hybridmp.hybrid.neural_attempt``, through the planner's default clearance shield,
  ``HybridOptions.shield``); solved when it reaches the goal with every segment certified. Its collision world is built once, outside the timing (``Planner.plan`` builds
  one per call, about a millisecond, inside its ``time_total``); no time limit (milliseconds).
* ``hybrid-<handover>``: ``Planner(policy="auto", hybrid=HybridOptions(handover=...))`` for
  each of ``--handovers`` (the rollout, second opinions from the other policies that know the
  obstacles, then OMPL RRTConnect as the handover says); with ``--alternates``, also
  ``hybrid-<handover>-a<k>`` rows with ``HybridOptions(alternates=k)`` (``a0``: the chosen
  policy alone before OMPL). Their sources count ``nmp-alt`` for a second opinion's path.
* ``rrtconnect`` and ``rrt``: ``Planner(policy=None)``, pure OMPL (IK, search, simplification).

The methods are interleaved (query i: every method, in an order rotated by one each query;
then query i + 1) so that machine noise hits them alike; every method first plans one untimed
warm-up query per scenario. Times are ``PlanResult.time_total`` (everything: input checks, IK,
rollout, motion checks, OMPL, re-validation); a failure counts with the time it took.

Reports per scenario and method: success rate; mean, median and p95 time; mean certified
motion checks per query; mean joint-space length of the successful paths; the hybrids' source
counts and speedups over pure RRTConnect and RRT (ratio of mean times and of median times);
on the queries the policy alone solves, the hybrid's total time over the time the same checker
takes to re-validate the path it returned (``world.is_motion_valid_batch`` on its segments,
timed after the plan): the hybrid's overhead over bare certification. Every successful path is
checked (starts exactly at the start, ends within 0.04 m of the goal point, within the joint
limits, every segment certified); violations are counted (there should be none).

Prints the markdown table (stdout) and writes ``OUT/compare_rrt.md`` (table and run details),
``OUT/compare_rrt.json`` (settings, summary and every per-query record) and
``OUT/compare_rrt.png`` (time distributions). Progress goes to stderr (tqdm where installed,
else a log line every 10 queries). ``--queries 5`` takes under a minute; a full default run
(2 scenarios x 200 queries x 6 methods) about half an hour on a 2-core machine, nearly all of
it the OMPL searches on hard (about 7 s per query for the six methods together).
"""

from __future__ import annotations

import argparse
import datetime
import json
import logging
import os
import platform
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

# The checkout's root first: ``training`` (the shipped queries) is not installed with hybridmp.
ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import numpy as np

import hybridmp as hm
from hybridmp._cli import HelpFormatter, progress
from hybridmp.hybrid import HANDOVERS, HybridOptions, neural_attempt
from hybridmp.policy import choose, load
from hybridmp.scenarios import fixed_workspace, vision_workspaces

log = logging.getLogger("examples.compare_rrt")

TOLERANCE = 0.04
"""End-effector goal radius (m), the paper's."""
SCENARIOS = ("simple", "hard", "vision")
DEFAULT_SCENARIOS = ("simple", "hard")
OMPL_METHODS = ("rrtconnect", "rrt")
WARMUP_TIMEOUT = 1.0
"""Time limit (s) of the untimed warm-up plans (they only load and cache)."""
REVALIDATE_REPEATS = 3
"""Timed re-validations of a hybrid's neural path (their median counts)."""


# ---------------------------------------------------------------------------------- methods
class PolicyAlone:
    """The policy's certified rollout, no OMPL: what ``Planner`` does before any handover."""

    name = "policy"

    def __init__(self, checker: hm.Planner, policy) -> None:
        self.checker, self.policy = checker, policy
        self.options = HybridOptions()
        self._worlds: dict = {}

    def __call__(self, start: np.ndarray, goal: np.ndarray, timeout: float, obstacles) -> dict:
        key = id(obstacles)
        if key not in self._worlds:  # built outside the timing (see the module)
            world = self.checker.world(obstacles)
            self._worlds[key] = (obstacles, world, self.policy.embedding(obstacles) if self.policy.image else None)
        _, self.world, embedding = self._worlds[key]
        before = self.world.counter.snapshot()
        t0 = time.perf_counter()
        q0 = self.checker.check_configuration(self.world, start)
        row = self.checker.policy_goal(self.world, self.policy, hm.EndEffectorGoal(tuple(goal), TOLERANCE), q0)
        attempt = neural_attempt(self.policy, self.world, q0, row, TOLERANCE, self.options, embedding)
        elapsed = time.perf_counter() - t0
        counts = self.world.counter.since(before)
        ok = bool(attempt.success)
        return dict(success=ok, source="nmp" if ok else "none", time_total=elapsed, wall=elapsed,
                    motion_checks=counts.motion_checks, state_checks=counts.state_checks, ompl_calls=0,
                    path=attempt.path if ok else None, reason="" if ok else _rollout_failure(attempt),
                    nmp_steps=len(attempt.path) - 1, policy=self.policy.name)


def _rollout_failure(attempt) -> str:
    if attempt.first_invalid >= 0:
        return f"segment {attempt.first_invalid} rejected by the motion check"
    return f"goal not reached in {len(attempt.path) - 1} steps"


class Planned:
    """One :class:`hybridmp.Planner` (hybrid or pure OMPL), planning among each query's obstacles."""

    def __init__(self, name: str, planner: hm.Planner) -> None:
        self.name, self.planner = name, planner

    def __call__(self, start: np.ndarray, goal: np.ndarray, timeout: float, obstacles) -> dict:
        t0 = time.perf_counter()
        try:
            res = self.planner.plan(start, hm.EndEffectorGoal(tuple(goal), TOLERANCE), obstacles, timeout=timeout)
        except hm.HybridMPError as exc:  # not expected for the shipped queries; counted as a failure
            wall = time.perf_counter() - t0
            return dict(success=False, source="error", time_total=wall, wall=wall, motion_checks=0,
                        state_checks=0, ompl_calls=0, path=None, reason=f"{type(exc).__name__}: {exc}", error=True)
        wall = time.perf_counter() - t0
        x = res.extra
        return dict(success=bool(res.success), source=res.source, time_total=res.time_total, wall=wall,
                    time_nmp=res.time_nmp, time_ompl=res.time_ompl, time_validation=res.time_validation,
                    motion_checks=res.motion_checks, state_checks=res.state_checks, ompl_calls=res.ompl_calls,
                    path=res.path if res.success else None, reason=res.reason, policy=x.get("policy"),
                    handover=x.get("handover"), nmp_steps=x.get("nmp_steps"), nmp_reached=x.get("nmp_reached"),
                    ompl_status=x.get("ompl_status"), over_time=bool(x.get("over_time", False)),
                    policies_tried=x.get("policies_tried"))


def make_methods(scenario: str, handovers: list[str], seed: int, policy_spec: str = "auto",
                 obstacles=None, alternates: list[int] | None = None) -> tuple[list, hm.Planner]:
    """The methods for one scenario and the plain planner; ``policy_spec``: the hybrids' and
    the policy-alone row's policy (``"auto"``: what the default Planner picks for the
    scenario's ``obstacles``, one of its workspaces); ``alternates``: the
    :attr:`HybridOptions.alternates` values to run each handover with (the default's rows are
    ``hybrid-<handover>``, the others ``hybrid-<handover>-a<k>``)."""
    base = hm.Planner(robot="widowx", policy=None, seed=seed)
    default = HybridOptions().alternates
    hybrids = {f"{h}" + ("" if k == default else f"-a{k}"):
               hm.Planner(robot="widowx", policy=policy_spec, hybrid=HybridOptions(handover=h, alternates=k), seed=seed)
               for h in handovers for k in (alternates or [default])}
    if policy_spec == "auto":
        policy = choose(next(iter(hybrids.values())).policies if hybrids else
                        hm.Planner(robot="widowx", seed=seed).policies, obstacles)
        # its own copy: the policy-alone row embeds each workspace outside its timing, and a
        # Policy shared with a hybrid would hand that hybrid the cached embedding for free
        policy = load(policy.name, base.robot) if policy is not None else None
    else:
        policy = load(policy_spec, base.robot)
    for h, p in hybrids.items():  # the hybrid must roll out the same policy as "policy alone"
        picked = choose(p.policies, obstacles)
        if picked is None or picked.name != policy.name:
            log.warning("%s: hybrid-%s uses policy %r, the policy-alone row %r", scenario, h,
                        getattr(picked, "name", None), policy.name)
    # (the policy-alone row's own checker: one shared with "rrtconnect" would hand it the world built untimed)
    methods = [PolicyAlone(hm.Planner(robot="widowx", policy=None, seed=seed), policy)]
    methods += [Planned(f"hybrid-{h}", p) for h, p in hybrids.items()]
    methods.append(Planned("rrtconnect", base))
    methods.append(Planned("rrt", hm.Planner(robot="widowx", policy=None, ompl="rrt", seed=seed)))
    return methods, base


# ---------------------------------------------------------------------------------- checks
def verify(planner: hm.Planner, world, path: np.ndarray, start: np.ndarray, goal: np.ndarray, repeats: int = 1):
    """Violations of a returned path (empty: a valid solution) and the seconds the certified
    motion check takes to re-validate its segments (the median of ``repeats`` checks: a few
    milliseconds for a neural path, so one timing is noisy)."""
    robot = planner.robot
    bad = []
    if path.ndim != 2 or len(path) == 0 or path.shape[1] != robot.dof:
        return [f"path has shape {path.shape}"], 0.0
    if not np.array_equal(path[0], start):
        bad.append("does not start exactly at the start")
    miss = float(np.linalg.norm(robot.task_position(path[-1]) - goal))
    if not miss <= TOLERANCE:
        bad.append(f"ends {miss:.4f} m from the goal point")
    if not np.all(robot.within_limits(path)):
        bad.append("leaves the joint limits")
    times = []
    for _ in range(max(repeats, 1)):
        t0 = time.perf_counter()
        if len(path) > 1:
            ok = world.is_motion_valid_batch(path[:-1], path[1:])
        else:
            ok = np.array([world.is_valid(path[0])])
        times.append(time.perf_counter() - t0)
    seconds = float(np.median(times))
    if not ok.all():
        bad.append(f"{int((~ok).sum())} segment(s) not certified")
    return bad, seconds


def _percent(fraction: float) -> str:
    """``fraction`` as a percentage that never rounds a miss up to 100 % (or a hit down to 0 %)."""
    text = f"{fraction:.0%}"
    if (text == "100%" and fraction < 1.0) or (text == "0%" and fraction > 0.0):
        text = f"{fraction:.1%}"
    return text


# ---------------------------------------------------------------------------------- running
def run_scenario(scenario: str, args) -> tuple[list[dict], list[str]]:
    from training.queries import load_shipped

    test = load_shipped(scenario, args.split)
    n = min(args.queries, len(test))
    if n < args.queries:
        log.warning("%s: only %d shipped %s queries, not %d", scenario, n, args.split, args.queries)
    if scenario == "vision":
        family = vision_workspaces()
        query_obstacles = [family[int(w)].obstacles for w in test.workspace[:n]]
    else:
        query_obstacles = [fixed_workspace(scenario).obstacles] * n
    methods, planner = make_methods(scenario, args.handovers, args.seed, args.policy, query_obstacles[0],
                                    args.alternates)
    worlds: dict = {}
    names = [m.name for m in methods]
    log.info("%s: %d queries x %d methods (%s), timeout %g s", scenario, n, len(methods), ", ".join(names),
             args.timeout)
    for m in methods:  # untimed: imports, lazy kinematics caches, OMPL set-up
        m(test.starts[0], test.goals[0], min(args.timeout, WARMUP_TIMEOUT), query_obstacles[0])
    records = []
    t0 = time.perf_counter()
    for i in progress(range(n), scenario, log, every=10) if args.progress else range(n):
        start, goal, obstacles = test.starts[i], test.goals[i], query_obstacles[i]
        if id(obstacles) not in worlds:
            worlds[id(obstacles)] = planner.world(obstacles)
        world = worlds[id(obstacles)]
        k = i % len(methods)
        for m in methods[k:] + methods[:k]:
            rec = m(start, goal, args.timeout, obstacles)
            path = rec.pop("path")
            rec.update(scenario=scenario, query=i, method=m.name, length=None, waypoints=0, violations=[],
                       revalidate_s=None)
            if rec["success"]:
                repeats = REVALIDATE_REPEATS if rec["source"] == "nmp" and m.name.startswith("hybrid-") else 1
                rec["violations"], rec["revalidate_s"] = verify(planner, world, path, start, goal, repeats)
                rec["length"] = float(np.linalg.norm(np.diff(path, axis=0), axis=1).sum())
                rec["waypoints"] = len(path)
                for v in rec["violations"]:
                    log.error("%s query %d %s: %s", scenario, i, m.name, v)
            records.append(rec)
    log.info("%s: done in %.0f s", scenario, time.perf_counter() - t0)
    return records, names


# ---------------------------------------------------------------------------------- summary
def summarize(records: list[dict], scenarios: list[str], methods: dict[str, list[str]]) -> list[dict]:
    rows = []
    for sc in scenarios:
        by = {m: [r for r in records if r["scenario"] == sc and r["method"] == m] for m in methods[sc]}
        times = {m: np.array([r["time_total"] for r in rs]) for m, rs in by.items()}
        solved_by_policy = {r["query"] for r in by.get("policy", []) if r["success"]}
        for m, rs in by.items():
            t = times[m]
            ok = [r for r in rs if r["success"]]
            row = dict(scenario=sc, method=m, queries=len(rs), solved=len(ok), success=len(ok) / max(len(rs), 1),
                       mean_s=float(t.mean()), median_s=float(np.median(t)), p95_s=float(np.percentile(t, 95)),
                       motion_checks=float(np.mean([r["motion_checks"] for r in rs])),
                       length=float(np.mean([r["length"] for r in ok])) if ok else None,
                       violations=sum(len(r["violations"]) for r in rs),
                       errors=sum(bool(r.get("error")) for r in rs),
                       over_time=sum(bool(r.get("over_time")) for r in rs))
            if m.startswith("hybrid-"):
                row["sources"] = dict(Counter(_source(r) for r in rs).most_common())
                for base in OMPL_METHODS:
                    if base in times:
                        row[f"speedup_{base}"] = dict(mean=float(times[base].mean() / t.mean()),
                                                      median=float(np.median(times[base]) / np.median(t)))
                ratios = [r["time_total"] / r["revalidate_s"] for r in ok
                          if r["query"] in solved_by_policy and r["revalidate_s"]]
                row["total_over_revalidate"] = dict(n=len(ratios), median=float(np.median(ratios)),
                                                    max=float(np.max(ratios))) if ratios else None
            rows.append(row)
    return rows


def _source(rec: dict) -> str:
    """A hybrid record's source, ``"nmp-alt"`` for a path a second opinion found."""
    if rec["source"] == "nmp" and len(rec.get("policies_tried") or ()) > 1:
        return "nmp-alt"
    return rec["source"]


def _speed(row: dict, base: str) -> str:
    s = row.get(f"speedup_{base}")
    return f"{s['mean']:.1f}× / {s['median']:.1f}×" if s else "–"


def markdown_table(rows: list[dict]) -> str:
    head = ["scenario", "method", "success", "mean s", "median s", "p95 s", "motion checks", "length rad",
            "sources", "speedup vs RRTConnect (mean / median)", "speedup vs RRT (mean / median)",
            "total / re-validation (median / max, n)", "violations"]
    lines = ["| " + " | ".join(head) + " |", "|" + "|".join(["---"] * 2 + ["---:"] * (len(head) - 2)) + "|"]
    for r in rows:
        src = ", ".join(f"{k} {v}" for k, v in r["sources"].items()) if "sources" in r else "–"
        ratio = r.get("total_over_revalidate")
        ratio = f"{ratio['median']:.1f} / {ratio['max']:.1f} ({ratio['n']})" if ratio else "–"
        cells = [r["scenario"], r["method"], f"{_percent(r['success'])} ({r['solved']}/{r['queries']})",
                 f"{r['mean_s']:.3f}", f"{r['median_s']:.3f}", f"{r['p95_s']:.3f}", f"{r['motion_checks']:.0f}",
                 "–" if r["length"] is None else f"{r['length']:.2f}", src, _speed(r, "rrtconnect"),
                 _speed(r, "rrt"), ratio, str(r["violations"])]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def machine() -> str:
    cpu = platform.processor() or platform.machine()
    return f"{os.cpu_count()} CPU cores ({cpu}, {platform.system()}), Python {platform.python_version()}"


def git_commit() -> str | None:
    try:
        out = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"], capture_output=True,
                             text=True, timeout=10)
        dirty = subprocess.run(["git", "-C", str(ROOT), "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, timeout=10).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return None
    return (out.stdout.strip() + ("+dirty" if dirty else "")) if out.returncode == 0 else None


# ---------------------------------------------------------------------------------- figure
def plot(records: list[dict], scenarios: list[str], methods: dict[str, list[str]], path: Path, args) -> None:
    """Top row: fraction of queries solved within t (ECDF of the solved queries' times); bottom
    row: every query's time (box and points; x: failed); one column per scenario."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    order = list(dict.fromkeys(m for sc in scenarios for m in methods[sc]))
    colours = {m: plt.get_cmap("tab10")(i) for i, m in enumerate(order)}
    styles = {m: "--" if m in OMPL_METHODS else "-" for m in order}
    fig, axes = plt.subplots(2, len(scenarios), figsize=(max(6.4 * len(scenarios), 11.0), 8.8), squeeze=False,
                             layout="constrained")
    times = [r["time_total"] for r in records]
    lo, hi = max(min(times) / 2, 1e-5), max(max(times), args.timeout) * 1.6
    for c, sc in enumerate(scenarios):
        ecdf, box = axes[0, c], axes[1, c]
        names = methods[sc]
        by = {m: [r for r in records if r["scenario"] == sc and r["method"] == m] for m in names}
        n = len(by[names[0]])
        for m in names:
            solved = np.sort([r["time_total"] for r in by[m] if r["success"]])
            xs = np.concatenate([[lo], solved, [hi]])
            ys = np.concatenate([[0], np.arange(1, len(solved) + 1), [len(solved)]]) / max(len(by[m]), 1)
            ecdf.step(xs, ys, where="post", color=colours[m], ls=styles[m], lw=1.8, alpha=0.9)
        ecdf.axvline(args.timeout, color="0.4", ls=":", lw=1.2)
        ecdf.text(args.timeout, 0.5, "timeout ", color="0.3", fontsize=8, rotation=90, va="center", ha="right")
        ecdf.set(xscale="log", xlim=(lo, hi), ylim=(0, 1.03), xlabel="time_total (s, log scale)",
                 ylabel="fraction of queries solved within t", title=f"{sc}: solved within time t ({n} queries)")
        ecdf.grid(True, which="major", alpha=0.4)
        ecdf.grid(True, which="minor", alpha=0.12)

        data = [[r["time_total"] for r in by[m]] for m in names]
        box.boxplot(data, whis=(5, 95), showfliers=False, widths=0.6, medianprops=dict(color="k", lw=1.5),
                    boxprops=dict(color="0.45"), whiskerprops=dict(color="0.45"), capprops=dict(color="0.45"))
        rng = np.random.default_rng(0)
        for k, m in enumerate(names):
            x = k + 1 + rng.uniform(-0.2, 0.2, len(by[m]))
            ok = np.array([r["success"] for r in by[m]], bool)
            t = np.array(data[k])
            box.scatter(x[ok], t[ok], s=14, color=colours[m], alpha=0.75, lw=0, zorder=3)
            box.scatter(x[~ok], t[~ok], s=26, color=colours[m], marker="x", lw=1.3, zorder=3)
        box.axhline(args.timeout, color="0.4", ls=":", lw=1.2)
        box.text(0.55, args.timeout, "timeout", color="0.3", fontsize=8, va="bottom")
        labels = [f"{m}\n{_percent(np.mean([r['success'] for r in by[m]]))} solved" for m in names]
        box.set_xticks(range(1, len(names) + 1), labels, rotation=30, ha="right", rotation_mode="anchor",
                       fontsize=9)
        box.set(yscale="log", ylim=(lo, hi), ylabel="time_total per query (s, log scale)",
                title=f"{sc}: time per query (box 25-75 %, whiskers 5-95 %)")
        box.grid(True, axis="y", which="major", alpha=0.4)
        box.grid(True, axis="y", which="minor", alpha=0.12)
    handles = [plt.Line2D([], [], color=colours[m], ls=styles[m], lw=2, label=m) for m in order]
    handles += [plt.Line2D([], [], ls="", marker="o", color="0.3", label="solved"),
                plt.Line2D([], [], ls="", marker="x", color="0.3", label="failed")]
    fig.legend(handles=handles, loc="outside lower center", ncol=min(len(handles), 5 * len(scenarios)), fontsize=9,
               frameon=False)
    fig.suptitle(f"hybrid vs policy alone vs pure OMPL: the first {n} shipped {args.split} queries per scenario, "
                 f"timeout {args.timeout:g} s, seed {args.seed}\n{machine()}, load average {args.load_start:.1f} "
                 f"at the start", fontsize=10)
    fig.savefig(path, dpi=110)
    plt.close(fig)


# ---------------------------------------------------------------------------------- main
def _json_default(o):
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, (np.floating,)):
        return float(o)
    if isinstance(o, (np.bool_,)):
        return bool(o)
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=HelpFormatter)
    ap.add_argument("--scenario", nargs="+", default=list(DEFAULT_SCENARIOS), choices=SCENARIOS,
                    help="scenarios whose shipped queries to plan (vision: in the held-out workspaces 800-999)")
    ap.add_argument("--policy", default="auto",
                    help="policy of the hybrids and the policy-alone row: 'auto' (what the default Planner picks) "
                         "or a policy name or file, e.g. a vision run's best_policy.pt")
    ap.add_argument("--queries", type=int, default=200, help="the first N shipped queries of each scenario")
    ap.add_argument("--split", default="test", choices=("test", "validation"),
                    help="which shipped queries: the 200 test queries (the trainer picks its best policy on "
                         "them) or the 1000 validation queries (never seen in training or selection)")
    ap.add_argument("--timeout", type=float, default=5.0, help="planning time limit per query and method (s)")
    ap.add_argument("--handovers", nargs="+", default=list(HANDOVERS), choices=HANDOVERS,
                    help="hybrid handover strategies to compare (HybridOptions.handover)")
    ap.add_argument("--alternates", type=int, nargs="+", default=[HybridOptions().alternates],
                    help="HybridOptions.alternates values to run each handover with (second opinions: other "
                         "policies tried after the chosen one fails; 0: none); rows other than the default's "
                         "are named hybrid-<handover>-a<k>")
    ap.add_argument("--seed", type=int, default=0, help="seed of every Planner (IK and OMPL)")
    ap.add_argument("--out", default="runs/compare_rrt/", help="folder for the table, the JSON records and the PNG")
    ap.add_argument("--no-progress", dest="progress", action="store_false",
                    help="no progress bar or progress lines on stderr (default: show them)")
    args = ap.parse_args(argv)
    if args.queries < 1:
        ap.error("--queries must be at least 1")
    if not args.timeout > 0:
        ap.error("--timeout must be positive")
    if min(args.alternates) < 0:
        ap.error("--alternates must be >= 0")
    args.alternates = list(dict.fromkeys(args.alternates))
    args.scenario = list(dict.fromkeys(args.scenario))
    args.handovers = list(dict.fromkeys(args.handovers))
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(message)s", datefmt="%H:%M:%S")

    args.load_start = os.getloadavg()[0]
    started = datetime.datetime.now().astimezone()
    t0 = time.perf_counter()
    records, methods = [], {}
    for sc in args.scenario:
        recs, methods[sc] = run_scenario(sc, args)
        records += recs
    elapsed = time.perf_counter() - t0
    load_end = os.getloadavg()[0]

    rows = summarize(records, args.scenario, methods)
    table = markdown_table(rows)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    command = "python examples/compare_rrt.py " + " ".join(sys.argv[1:] if argv is None else argv)
    details = [f"`{command.strip()}`", "",
               f"{started:%Y-%m-%d %H:%M %Z}, commit {git_commit()}, {machine()}; load average "
               f"{args.load_start:.1f} at the start, {load_end:.1f} at the end; {elapsed:.0f} s in all.",
               f"Timeout {args.timeout:g} s, seed {args.seed}, goal tolerance {TOLERANCE} m, the first "
               f"{args.queries} shipped {args.split} queries per scenario.", ""]
    notes = ["", "Times are `PlanResult.time_total` over all queries (a failure counts with the time it took); "
             "length: mean joint-space length of the successful paths; speedup: the pure planner's mean "
             "(median) time over the hybrid's; total / re-validation: on the queries the policy alone solves, "
             "the hybrid's total time over the time `world.is_motion_valid_batch` takes to re-check the path "
             "it returned; violations: successful paths that do not start at the start, miss the goal, leave "
             "the joint limits or have an uncertified segment."]
    (out / "compare_rrt.md").write_text("\n".join(["# compare_rrt", ""] + details + [table] + notes) + "\n")
    meta = dict(command=command.strip(), started=started.isoformat(), elapsed_s=elapsed, commit=git_commit(),
                machine=machine(), cpu_count=os.cpu_count(), load_start=args.load_start, load_end=load_end,
                scenarios=args.scenario, queries=args.queries, split=args.split, timeout=args.timeout, seed=args.seed,
                handovers=args.handovers, alternates=args.alternates, tolerance=TOLERANCE, methods=methods)
    with open(out / "compare_rrt.json", "w") as f:
        json.dump(dict(settings=meta, summary=rows, records=records), f, indent=1, default=_json_default)
    plot(records, args.scenario, methods, out / "compare_rrt.png", args)
    log.info("wrote %s, %s and %s (%.0f s)", out / "compare_rrt.md", out / "compare_rrt.json",
             out / "compare_rrt.png", elapsed)
    print(table)
    bad = sum(r["violations"] for r in rows)
    if bad:
        log.error("%d violation(s) in returned paths: see the JSON records", bad)
    for r in rows:
        if r["errors"] or r["over_time"]:
            log.warning("%s %s: %d planning error(s), %d path(s) returned after the timeout (JSON records)",
                        r["scenario"], r["method"], r["errors"], r["over_time"])


if __name__ == "__main__":
    main()
