"""The hybrid planner's neural half: options, the neural attempt and the OMPL handover.

:class:`hybridmp.Planner` validates the query and calls :func:`neural_attempt` (the policy's
rollout, certified as it goes), then :meth:`Handover.complete`: the one home of the strategy
(done, connect to a goal configuration, OMPL bridges around where the rollout collides, noisy
rollouts, OMPL joined to the neural prefix or from the start). Everything the planner returns is certified: neural segments by the rollout's
check, OMPL's path by :class:`hybridmp.ompl_planner.OMPLPlanner`'s re-validation, and the seam
of a joined or bridged path is a shared waypoint (the OMPL path starts bit for bit where the
neural prefix ends, and a bridge ends bit for bit on the rollout's waypoint).
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass

import numpy as np

from .errors import InvalidOptionError
from .goals import EndEffectorGoal
from .ik import IKOptions
from .nmp import Attempt, certify, extend, rollout, rollout_one, shortcut
from .shield import shield_for
from .ompl_planner import OMPLOptions, OMPLPlanner, ompl_seed
from .query import Query, valid_goal_configurations
from .result import PlanResult, Run
from .robot import RobotModel

log = logging.getLogger(__name__)

HANDOVERS = ("join", "start", "perturb", "perturb-join", "bridge")
"""Handover strategies: ``"join"`` OMPL from the last certified neural state (a few steps back),
joined to the neural prefix; ``"start"`` OMPL from the start; ``"perturb"`` a few noisy
rollouts first, then OMPL from the start; ``"perturb-join"`` the noisy rollouts, then ``"join"``
from the first rollout; ``"bridge"`` the policy's whole rollout with short OMPL bridges around
each stretch of it that collides (and to the goal where it ends in collision or short of the
goal), then OMPL from the start if a bridge fails."""


@dataclass(frozen=True)
class HybridOptions:
    """How :class:`hybridmp.Planner` uses its policy."""

    handover: str = "bridge"
    """What to do when the policy's path fails: one of :data:`HANDOVERS` (measured side by side
    by ``examples/compare_rrt.py``; results in the README). ``"bridge"`` by default: short OMPL
    bridges around where the rollout collides (at most ``max_bridges`` x ``bridge_timeout``,
    0.04 s), then OMPL from the start with all the time left, so the hybrid solves whatever
    OMPL alone would solve in that time less those bridges (on vision it saved 40 of 47 failed
    rollouts a search from the start); ``"start"`` gives OMPL the whole remaining time from
    the start at once; ``"join"`` splits the time between two searches and can miss a query
    OMPL needs most of the time for."""
    backoff: int = 4
    """``"join"``, ``"perturb-join"``: OMPL starts at least this many steps before the first
    rejected segment (room to turn), at the certified waypoint nearest the goal. ``"bridge"``:
    each bridge starts this many steps before the stretch it goes around."""
    join_fraction: float = 0.5
    """``"join"``, ``"perturb-join"``: share of the remaining time OMPL gets from the neural
    state; if that fails, OMPL from the start gets the rest."""
    perturbed_rollouts: int = 4
    """``"perturb"``, ``"perturb-join"``: noisy rollouts tried one after another (each stops at
    its first rejected chunk) before OMPL."""
    perturbation: float = 0.3
    """``"perturb"``, ``"perturb-join"``: standard deviation of the Gaussian noise added to each
    unit direction."""
    shortcut: bool = False
    """Shortcut every returned path (certified straight jumps between its waypoints): shorter,
    sparser paths for a few more motion checks."""
    shortcut_prefix: bool = True
    """Shortcut the neural prefix of a joined ``"nmp+ompl"`` path (its OMPL part is simplified
    by OMPL), and the whole of a ``"bridge"`` path; cheap next to the OMPL search it follows."""
    max_steps: int | None = 400
    """Step cap of a rollout (None: the policy's training cap, its MDP's ``max_steps``). Hard
    queries need up to ~450 steps (1.5x their expert path, the test episodes' cap): on 1000
    validation queries the hard policy of 11,200 episodes solved 61 % with 200 steps, 85 % with
    400 and with 600 (the shipped simple policy: 97.3 %, 98.6 %, 98.6 %)."""
    chunk: int = 128
    """Steps rolled out between two batched certifications of a single query."""
    bridge_timeout: float = 0.01
    """``"bridge"``: seconds each OMPL bridge may take (at most ``join_fraction`` of the time
    left); a bridge that fails hands the query to OMPL from the start with the rest. Most
    bridges that succeed take a few milliseconds, and a bridge that fails wastes its whole
    allowance: on 300 vision validation queries 0.03 s gave a 8-10 % lower mean than 0.1 s,
    with the same 100 % success (idle: 4.68 s in all against 5.20 s); since the search from
    the start also grows from the rollouts' prefixes and ends on their tails
    (:attr:`roots`, :attr:`leaves`), shorter bridges do better still: on all 1000 vision
    validation queries 28.00 s in all with 0.01 s against 29.10 s with 0.03 s (both 99.8 %,
    the same two queries out of time), on the first 300 3.61-4.04 s against 4.08-4.90 s in
    three runs; on hard level (1.25 / 1.24 s, ``benchmarks/hybrid_options.py``)."""
    max_bridges: int = 4
    """``"bridge"``: most bridges per query (a rollout that collides more often goes to OMPL
    from the start)."""
    alternates: int = 3
    """Second opinions: when the chosen policy's rollout fails, up to this many other
    candidate policies that know these obstacles (:func:`hybridmp.policy.able`: trained on
    exactly them, or image policies; with ``policy="auto"`` the other shipped vision policies
    among a user's boxes, best recorded validation success first) roll out in turn from
    the start, each certified as it goes,
    and the first that succeeds is returned (``source="nmp"``, ``extra["policy"]`` its name,
    ``extra["policies_tried"]`` all that rolled out). A failed rollout costs milliseconds,
    an OMPL search tenths of seconds. When all fail, the handover goes on from the chosen
    policy's attempt. 0: the chosen policy alone. 3 since ``vision_alt3`` shipped: on all 1000
    vision validation queries 17.39 s in all against 24.14 s with 2 (one more query solved)."""
    roots: int = 8
    """When the handover ends in an OMPL search from the start, that search's start tree also
    grows from every ``roots``-th waypoint (and the last) of the certified prefix of each
    rollout that failed (the chosen policy's and the second opinions'), each joined to the
    start by certified segments. A path found from such a waypoint is returned as that
    prefix (shortcut) joined to OMPL's path (``source="nmp+ompl"``, ``extra["ompl_root"]``
    names the policy and step). The rollouts usually get most of the way before they collide:
    on the vision validation queries whose rollouts failed, RRTConnect from the start and
    these waypoints had a median of 15 ms against 92 ms from the start alone; behind the
    bridges, the 300 first vision validation queries took 5.21 s in all against 6.07 s
    without roots (idle, ``benchmarks/hybrid_options.py --option roots``). 0: from the start
    alone."""

    leaves: int = 8
    """The same from-start search also ends at every ``leaves``-th waypoint (and the first)
    of the certified tail of each failed rollout that reaches the goal once continued past its
    collisions (the chosen policy's and the second opinions'): the stretch after the last
    segment the motion check rejects, which the rollout itself joins to the goal. A path found
    to such a waypoint is returned joined to that tail (shortcut) (``source="nmp+ompl"``,
    ``extra["ompl_leaf"]`` names the policy and step). End-effector goals only. On 300 vision
    validation queries behind the bridges and roots: 5.02 s in all against 5.41 s without
    (beside a training run, ``benchmarks/hybrid_options.py --option leaves``). 0: the goal
    configurations alone."""

    shield: bool = True
    """Roll every policy out through the clearance shield (:mod:`hybridmp.shield`): where a
    step would bring the arm within :attr:`shield_margin` of a box or of its own links, its
    direction is turned along the clearance gradient, so the arm slides along the obstacle
    instead of into it. The
    path is certified as any rollout. On the 1000 vision validation queries the DDPG-MP
    ``"vision_ddpgmp"`` policy solves 0.908 with it against 0.786 without (collisions 0.168 -> 0.007),
    and the four DDPG-MP vision policies together 0.971 against 0.902; simple 0.993 -> 0.996, hard
    0.975 -> 0.980 (``python -m training.evaluate POLICY --split validation --shield``). False:
    the policies' own directions (what ``training.evaluate`` reports without ``--shield``)."""
    shield_margin: float = 1e-3
    """Metres: the clearance each shielded step keeps from the boxes and between the arm's links
    at its end and midpoint; at most ``hybridmp.shield.MAX_MARGIN`` (0.01)."""
    smoothing: float = 0.8
    """Direction smoothing of every rollout, in ``[0, 1)``: each step's direction is
    ``normalize((1 - smoothing) pi(s) + smoothing d_prev)``, ``d_prev`` the direction the
    previous step took (after the shield, which then corrects the blend): it damps the policies'
    dithering in free space, their commonest failure. Chosen on 1500 queries drawn in the
    vision *training* workspaces (the ``"vision_ddpgmp"`` policy at the 400-step cap solved 0.579 /
    0.586 / 0.591 / 0.589 / 0.594 / 0.597 of them at 0 / 0.5 / 0.65 / 0.75 / 0.8 / 0.9). On the
    1000 vision validation queries, through the shield: ``"vision_ddpgmp"`` 0.908 -> 0.918 at the
    authors' step cap, 0.923 -> 0.944 at the planner's 400 steps (``vision_alt3`` 0.901 ->
    0.926 and 0.920 -> 0.948), the four DDPG-MP vision policies together 0.971 -> 0.972 and 0.973 ->
    0.977 (so 77 -> 56 queries need a second opinion, 27 -> 23 go to OMPL); simple 0.996 ->
    0.996, hard 0.980 -> 0.981 (``python -m training.evaluate POLICY --split validation
    --shield --smoothing [--planner-cap]``). 0: the policies' own directions."""

    def __post_init__(self) -> None:
        if self.handover not in HANDOVERS:
            raise InvalidOptionError(f"unknown handover {self.handover!r}; choose one of {', '.join(HANDOVERS)}")
        for name, lo in (("backoff", 0), ("perturbed_rollouts", 1), ("chunk", 1), ("max_bridges", 1),
                         ("alternates", 0), ("roots", 0), ("leaves", 0)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < lo:
                raise InvalidOptionError(f"{name} must be an integer >= {lo}, got {v!r}")
        if self.max_steps is not None and (isinstance(self.max_steps, bool) or not isinstance(
                self.max_steps, (int, np.integer)) or self.max_steps < 1):
            raise InvalidOptionError(f"max_steps must be None or a positive integer, got {self.max_steps!r}")
        if not (isinstance(self.join_fraction, (int, float)) and 0.0 < self.join_fraction <= 1.0):
            raise InvalidOptionError(f"join_fraction must be in (0, 1], got {self.join_fraction!r}")
        for name in ("perturbation", "bridge_timeout", "shield_margin"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and v > 0):
                raise InvalidOptionError(f"{name} must be a positive number, got {v!r}")
        from .shield import MAX_MARGIN

        if not self.shield_margin <= MAX_MARGIN:
            raise InvalidOptionError(f"shield_margin must be at most {MAX_MARGIN} m (the shield looks only within "
                                     f"a few centimetres of the obstacles), got {self.shield_margin!r}")
        if not (isinstance(self.smoothing, (int, float)) and not isinstance(self.smoothing, bool)
                and 0.0 <= self.smoothing < 1.0):
            raise InvalidOptionError(f"smoothing must be a number in [0, 1), got {self.smoothing!r}")
        for name in ("shortcut", "shortcut_prefix", "shield"):
            if not isinstance(getattr(self, name), (bool, np.bool_)):
                raise InvalidOptionError(f"{name} must be True or False, got {getattr(self, name)!r}")


def step_cap(policy, options: HybridOptions) -> int:
    return int(options.max_steps or policy.mdp.max_steps)


def shield_of(world, options: HybridOptions):
    """The :class:`hybridmp.shield.Shield` the rollouts in ``world`` use (None: off, or no
    shield for this robot)."""
    return shield_for(world, options.shield_margin) if options.shield else None


def neural_attempt(policy, world, start: np.ndarray, target: np.ndarray, tolerance: float,
                   options: HybridOptions, embedding: np.ndarray | None) -> Attempt:
    """The policy's rollout from ``start`` toward the end-effector point ``target`` (m; a
    goal-joints policy: the point, then the goal's joints), through the shield of
    :func:`shield_of`, certified chunk by chunk (:func:`hybridmp.nmp.rollout_one`)."""
    return rollout_one(policy.actor, world, start, target, tolerance=tolerance, step_size=policy.mdp.step_size,
                       max_steps=step_cap(policy, options), chunk=options.chunk, embedding=embedding,
                       shield=shield_of(world, options), smoothing=float(options.smoothing))


def neural_attempts(policy, world, starts: np.ndarray, targets: np.ndarray, tolerances: np.ndarray,
                    options: HybridOptions, embedding: np.ndarray | None) -> list[Attempt]:
    """:func:`neural_attempt` for many queries in one world: one batched rollout, one batched
    certification."""
    n = len(starts)
    emb = None if embedding is None else np.repeat(embedding, n, axis=0)
    res = rollout(policy.actor, world.robot, starts, targets, mdp=policy.mdp, max_steps=step_cap(policy, options),
                  embedding=emb, tolerance=tolerances, shield=shield_of(world, options),
                  smoothing=float(options.smoothing))
    first = certify(world, res)
    return [_as_chunked(res.path(i), bool(res.reached[i]), int(first[i]), options.chunk) for i in range(n)]


def _as_chunked(path: np.ndarray, reached: bool, first_invalid: int, chunk: int) -> Attempt:
    """A batched row cut where :func:`hybridmp.nmp.rollout_one` stops: at the end of the chunk
    holding the first rejected segment (so ``plan`` and ``plan_many`` report the same attempt)."""
    if first_invalid < 0:
        return Attempt(path.copy(), reached, -1)
    end = min((first_invalid // chunk + 1) * chunk, len(path) - 1)
    return Attempt(path[: end + 1].copy(), reached and end == len(path) - 1, first_invalid)


class _Noisy:
    """The policy's directions plus Gaussian noise (for ``"perturb"``)."""

    def __init__(self, actor, sigma: float, rng: np.random.Generator) -> None:
        self.actor, self.sigma, self.rng = actor, sigma, rng

    def __call__(self, obs, embedding=None):
        d = self.actor(obs, embedding)
        return d + self.sigma * self.rng.standard_normal(d.shape)


def perturbed_attempt(policy, world, start: np.ndarray, target: np.ndarray, tolerance: float,
                      options: HybridOptions, embedding: np.ndarray | None, seed: int) -> tuple[Attempt | None, int]:
    """``"perturb"``: up to ``perturbed_rollouts`` noisy rollouts from ``start``, one after the
    other, each certified as it goes (stopping at its first rejected chunk); the first that
    succeeds (and its index), or ``(None, -1)``."""
    noisy = _Noisy(policy.actor, options.perturbation, np.random.default_rng([seed, 104729]))
    for i in range(options.perturbed_rollouts):
        att = rollout_one(noisy, world, start, target, tolerance=tolerance, step_size=policy.mdp.step_size,
                          max_steps=step_cap(policy, options), chunk=options.chunk, embedding=embedding,
                          shield=shield_of(world, options), smoothing=float(options.smoothing))
        if att.success:
            return att, i
    return None, -1


def join_point(attempt: Attempt, robot, target: np.ndarray, backoff: int) -> int:
    """Index of the neural waypoint OMPL starts from for ``"join"``: of the certified waypoints
    up to ``backoff`` steps before the first rejected segment (all of them for a rollout that
    ran out of steps), the one whose end-effector point is nearest the goal (0: no progress)."""
    certified = attempt.certified
    last = len(certified) - 1
    if attempt.first_invalid >= 0:
        last = max(last - backoff, 0)
    dist = np.linalg.norm(robot.task_position(certified[: last + 1]) - target[: robot.task_dim], axis=1)
    return int(np.argmin(dist))


def joined(prefix: np.ndarray, tail: np.ndarray) -> np.ndarray:
    """``prefix`` ``(K, dof)`` then ``tail`` ``(M, dof)``, whose first waypoint must equal the
    prefix's last bit for bit (the seam is one shared waypoint)."""
    if not np.array_equal(prefix[-1], tail[0]):
        raise AssertionError("joined paths must share the seam waypoint exactly")
    return np.vstack([prefix, tail[1:]])


def finish_path(world, path: np.ndarray, options: HybridOptions) -> np.ndarray:
    """The returned path: shortcut when asked (every segment certified either way)."""
    return shortcut(world, path) if options.shortcut else path


def join_prefix(world, prefix: np.ndarray, options: HybridOptions) -> np.ndarray:
    """The neural prefix of a joined path, shortcut unless told not to (same ends)."""
    return shortcut(world, prefix) if options.shortcut_prefix or options.shortcut else prefix


@dataclass(frozen=True)
class Handover:
    """What happens to a query after the policy's attempt (:class:`hybridmp.Planner` validates
    the query, rolls the policy out, then calls :meth:`complete`): return the certified neural
    path, connect it to a goal configuration, try noisy rollouts, join OMPL to its certified
    prefix, or plan with OMPL from the start, as :attr:`HybridOptions.handover` says. Every path
    it returns is certified; OMPL's re-validated by :class:`hybridmp.ompl_planner.OMPLPlanner`."""

    robot: RobotModel
    options: HybridOptions
    ompl_options: OMPLOptions
    ik_options: IKOptions
    seed: int
    """The planner's seed: IK's generator, OMPL's and the noisy rollouts' are seeded from it."""

    def goal_configurations(self, world, goal: EndEffectorGoal, near: np.ndarray | None,
                            query: Query | None) -> np.ndarray:
        """Valid IK solutions ``(K, dof)`` of an end-effector goal, nearest ``near`` first, solved
        once per ``query`` (kept on it) when given (:func:`hybridmp.query.valid_goal_configurations`)."""
        return valid_goal_configurations(self.robot, world, goal, seed=self.seed, ik_options=self.ik_options,
                                         count=self.ompl_options.goal_samples, near=near, query=query)

    def complete(self, run: Run, query: Query, policy, emb, attempt: Attempt | None, problem: str) -> PlanResult:
        """Everything after the neural attempt: done, connect, or hand over to OMPL."""
        opts, world, robot = self.options, run.world, self.robot
        if problem:
            run.notes.append(problem)
        if attempt is not None:
            tol = query.radius(policy)
            run.extra.update(nmp_steps=len(attempt.path) - 1, nmp_reached=attempt.reached,
                             nmp_first_invalid=attempt.first_invalid)
            if attempt.success and len(attempt.path) == 1:
                # a joint goal whose end-effector point the start already reaches: nothing to join
                run.extra["handover"] = "start"
            elif attempt.success:
                if query.goal_config is None:
                    return run.result(robot, True, finish_path(world, attempt.path, opts), "nmp")
                path = self._straight_to_goal_config(run, query, attempt.path)
                if path is not None:
                    return run.result(robot, True, finish_path(world, path, opts), "nmp")
                res = self.ompl(run, query, attempt.path[-1], fraction=opts.join_fraction)
                if res is not None:
                    run.extra["handover"] = "connect"
                    path = joined(join_prefix(world, attempt.path, opts), res.path)
                    return run.result(robot, True, finish_path(world, path, opts), "nmp+ompl")
                run.extra["handover"] = "start"
            else:
                join = opts.handover == "join"
                if opts.handover == "bridge":
                    res = self.bridge(run, query, policy, emb, attempt)
                    if res is not None:
                        return res
                elif opts.handover in ("perturb", "perturb-join"):
                    t = time.perf_counter()
                    found, k = perturbed_attempt(policy, world, query.start, query.policy_goal, tol, opts, emb,
                                                 self.seed)
                    run.time_nmp += time.perf_counter() - t
                    run.extra["handover"] = opts.handover
                    if found is not None:
                        run.extra["perturbed_rollout"] = k
                        return self.complete(run, query, policy, emb, found, "")
                    join = opts.handover == "perturb-join"
                if join:
                    res = self.join(run, query, attempt)
                    if res is not None:
                        return res
                elif opts.handover == "start":
                    run.extra["handover"] = "start"
        if run.remaining() <= 0 and attempt is not None:
            return run.result(robot, False, None, "none", reason=(
                f"the {run.timeout:g} s timeout was used up by the neural rollout and checks "
                f"({run.elapsed():.3g} s): no time left for OMPL"))
        roots, where = self.roots(run)
        leaves, ends = self.leaves(run, query)
        res = self.ompl(run, query, query.start, fraction=1.0, roots=roots, leaves=leaves)
        if res is None:
            return run.result(robot, False, None, "none", reason=run.failure)
        r, g = res.extra.get("root", 0), res.extra.get("leaf", 0)
        if r == 0 and g == 0:
            return run.result(robot, True, res.path, "ompl")
        t = time.perf_counter()
        path = res.path
        if r:
            name, prefix, step = where[r - 1]
            run.extra["ompl_root"] = {"policy": name, "step": step}
            path = joined(join_prefix(world, prefix[: step + 1], opts), path)
        if g:
            name, tail, step = ends[g - 1]
            run.extra["ompl_leaf"] = {"policy": name, "step": step}
            path = joined(path, join_prefix(world, tail, opts))
        run.time_nmp += time.perf_counter() - t
        return run.result(robot, True, finish_path(world, path, opts), "nmp+ompl")

    def roots(self, run: Run) -> tuple[np.ndarray | None, list[tuple[str, np.ndarray, int]]]:
        """The extra roots ``(R, dof)`` of the from-start search (:attr:`HybridOptions.roots`)
        from the failed rollouts' certified prefixes (``run.failed``), and for each root its
        ``(policy name, prefix, step)``; ``(None, [])`` when there are none."""
        every = self.options.roots
        where = []
        for name, prefix in ((f.name, f.certified) for f in run.failed) if every else ():
            last = len(prefix) - 1
            steps = list(range(every, last + 1, every))
            if last >= 1 and (not steps or steps[-1] != last):
                steps.append(last)
            where.extend((name, prefix, k) for k in steps)
        if not where:
            return None, []
        return np.array([p[k] for _, p, k in where]), where

    def continued(self, run: Run, policy, emb, goal: np.ndarray, tolerance: float, attempt: Attempt):
        """A failed rollout continued to the goal or its step cap past its collisions (the
        rollout is Markov in the joints): ``(path (T + 1, dof), reached, seg_ok (T,), state_ok
        (T + 1,))``, the checks of the segments and states past the attempt's certified prefix
        done here (once per attempt and query: kept on ``run``)."""
        cache = run.continued
        hit = cache.get(id(attempt))
        if hit is not None and hit[0] is attempt:
            return hit[1]
        t = time.perf_counter()
        path, reached, cap = attempt.path, attempt.reached, step_cap(policy, self.options)
        if not reached and len(path) - 1 < cap:
            rest, reached = extend(policy.actor, self.robot, path[-1], np.asarray(goal, float), tolerance=tolerance,
                                   step_size=policy.mdp.step_size, max_steps=cap - (len(path) - 1), embedding=emb,
                                   shield=shield_of(run.world, self.options),
                                   smoothing=float(self.options.smoothing))
            path = np.vstack([path, rest[1:]])
        steps, done = len(path) - 1, len(attempt.certified) - 1
        seg_ok = np.ones(steps, bool)  # the attempt certified its first ``done`` segments; the rest is checked here
        state_ok = np.ones(steps + 1, bool)
        if done < steps:
            seg_ok[done:] = run.world.is_motion_valid_batch(path[done:-1], path[done + 1:])
            state_ok[done + 1:] = run.world.is_valid_batch(path[done + 1:])
        run.time_nmp += time.perf_counter() - t
        out = (path, bool(reached), seg_ok, state_ok)
        cache[id(attempt)] = (attempt, out)
        return out

    def leaves(self, run: Run, query: Query) -> tuple[np.ndarray | None, list[tuple[str, np.ndarray, int]]]:
        """The extra goal states ``(G, dof)`` of the from-start search (:attr:`HybridOptions.leaves`)
        from the certified tails of the failed rollouts (``run.failed``) continued to the
        goal, and for each its ``(policy name, tail from it to the goal, step)``;
        ``(None, [])`` when there are none (or for a joint goal)."""
        every = self.options.leaves
        if not every or query.goal_config is not None:
            return None, []
        ends = []
        for f in run.failed:
            path, reached, seg_ok, _ = self.continued(run, f.policy, f.embedding, f.goal, f.tolerance, f.attempt)
            bad = np.flatnonzero(~seg_ok)
            if not reached or not len(bad) or bad[-1] >= len(seg_ok) - 1:
                continue  # short of the goal, never rejected (then it succeeded), or rejected at its end
            first = int(bad[-1]) + 1  # the tail: every segment from here to the goal is certified
            ends.extend((f.name, path[k:], k) for k in range(first, len(path) - 1, every))
        if not ends:
            return None, []
        return np.array([tail[0] for _, tail, _ in ends]), ends

    def join(self, run: Run, query: Query, attempt: Attempt) -> PlanResult | None:
        """``"join"``: OMPL from the certified neural waypoint nearest the goal (with
        :attr:`HybridOptions.join_fraction` of the time left), joined to the neural prefix; None
        when there is no such waypoint or OMPL fails from it."""
        opts, world = self.options, run.world
        t = time.perf_counter()
        j = join_point(attempt, self.robot, query.target, opts.backoff)
        prefix = join_prefix(world, attempt.path[: j + 1], opts) if j > 0 else None
        run.time_nmp += time.perf_counter() - t
        run.extra["handover"] = opts.handover  # "join", or "perturb-join" once its noisy rollouts failed
        if j == 0:
            return None
        run.extra["join_step"] = j
        res = self.ompl(run, query, prefix[-1], fraction=opts.join_fraction)
        if res is None:
            return None
        return run.result(self.robot, True, finish_path(world, joined(prefix, res.path), opts), "nmp+ompl")

    def bridge(self, run: Run, query: Query, policy, emb, attempt: Attempt) -> PlanResult | None:
        """``"bridge"``: the policy's whole rollout (``attempt`` continued past the chunk where
        its check stopped it), each stretch of it the certified motion check rejects replaced
        by an OMPL path from a certified waypoint :attr:`HybridOptions.backoff` steps before the
        stretch to the first valid waypoint after it whose next segment is certified too. Where
        the rollout has no such waypoint left (it ends in collision) or ends short of the goal,
        the last bridge goes to the goal itself, from the waypoint nearest it. Each bridge gets
        :attr:`HybridOptions.bridge_timeout`; the seams are shared waypoints (OMPL's path starts
        and ends bit for bit at them) and the whole path is re-checked before it is returned.
        None when a bridge fails or more than :attr:`HybridOptions.max_bridges` are needed (the
        caller then plans from the start)."""
        opts, world, robot = self.options, run.world, self.robot
        run.extra.update(handover="bridge", bridges=0)
        path, reached, seg_ok, state_ok = self.continued(run, policy, emb, query.policy_goal, query.radius(policy),
                                                         attempt)
        steps = len(path) - 1
        out, k, at_goal = [path[0]], 0, False
        while not at_goal:
            if k < steps and seg_ok[k]:
                out.append(path[k + 1])
                k += 1
                continue
            if k == steps and reached:
                break
            if run.extra["bridges"] == opts.max_bridges:
                return None
            if k < steps:  # a rejected segment: around it to the next free stretch, or to the goal
                exits = np.flatnonzero(state_ok[k + 1:] & np.append(seg_ok[k + 1:], True)) + k + 1
                back = min(opts.backoff, len(out) - 1)
                del out[len(out) - back:]
            else:  # ran out of steps short of the goal: from the waypoint nearest the goal
                exits = np.zeros(0, int)
                dist = np.linalg.norm(robot.task_position(np.array(out)) - query.target[: robot.task_dim], axis=1)
                del out[int(np.argmin(dist)) + 1:]
            run.extra["bridges"] += 1
            if len(exits):
                k = int(exits[0])
                piece = self._ompl_between(run, out[-1], path[k])
            else:
                r = self.ompl(run, query, out[-1], fraction=opts.join_fraction, cap=opts.bridge_timeout)
                piece, at_goal = (None if r is None else r.path), True
            if piece is None:
                return None
            out.extend(piece[1:])
        full = np.array(out)
        t = time.perf_counter()
        bad = world.first_invalid_segment(full)
        run.time_validation += time.perf_counter() - t
        if bad >= 0:  # every piece is certified: this would be a bug; plan from the start instead
            log.error("a bridged path failed hybridmp's final check (segment %d); please report this as a bug", bad)
            return None
        if query.goal_config is not None and not at_goal:
            # the rollout ends at the goal's end-effector point: on to the exact configuration
            straight = self._straight_to_goal_config(run, query, full)
            if straight is None:
                r = self.ompl(run, query, full[-1], fraction=opts.join_fraction, cap=opts.bridge_timeout)
                if r is None:
                    return None
                straight = joined(full, r.path)
            full = straight
        t = time.perf_counter()
        full = shortcut(world, full) if opts.shortcut_prefix or opts.shortcut else full
        run.time_nmp += time.perf_counter() - t
        return run.result(robot, True, full, "nmp+ompl")

    def _straight_to_goal_config(self, run: Run, query: Query, path: np.ndarray) -> np.ndarray | None:
        """``path`` ``(K, dof)`` with the query's goal configuration appended when the straight
        segment to it is certified (``path`` itself when it already ends there); None when
        the segment is rejected."""
        last, goal = path[-1], query.goal_config
        if np.array_equal(last, goal):
            return path
        t = time.perf_counter()
        straight = run.world.motion_validator()(last, goal)
        run.time_validation += time.perf_counter() - t
        return np.vstack([path, goal[None]]) if straight else None

    def _ompl_between(self, run: Run, a: np.ndarray, b: np.ndarray) -> np.ndarray | None:
        """An OMPL path from configuration ``a`` to ``b`` (both valid) within the bridge time."""
        remaining = min(self.options.bridge_timeout, run.remaining() * self.options.join_fraction)
        if remaining <= 0:
            return None
        res = OMPLPlanner(run.world, options=self.ompl_options).plan(a, b, timeout=remaining,
                                                                      seed=ompl_seed(self.seed))
        run.ompl_calls += 1
        run.time_ompl += res.solve_time + res.simplify_time
        run.time_validation += res.validate_time
        return res.path if res.success else None

    def ompl(self, run: Run, query: Query, start: np.ndarray, *, fraction: float, cap: float | None = None,
             roots: np.ndarray | None = None, leaves: np.ndarray | None = None):
        """OMPL from ``start`` (and ``roots``, see :meth:`OMPLPlanner.plan`) to the query's goal
        (or one of ``leaves``)
        with ``fraction`` of the time left (at most ``cap`` seconds): its result on success, else
        None (the failure is kept in ``run``)."""
        t = time.perf_counter()
        goal_configs = None
        if query.goal_config is None:
            goal_configs = self.goal_configurations(run.world, query.goal, start, query)
        run.time_validation += time.perf_counter() - t
        remaining = run.remaining() * fraction
        if cap is not None:
            remaining = min(remaining, cap)
        if remaining <= 0:
            run.failure = run.failure or (f"the {run.timeout:g} s timeout was used up by the input checks, the "
                                          "neural attempt and IK before the search could start")
            return None
        ompl = OMPLPlanner(run.world, options=self.ompl_options)
        goal = query.goal if query.goal_config is None else query.goal_config
        res = ompl.plan(start, goal, timeout=remaining, goal_configs=goal_configs, seed=ompl_seed(self.seed),
                        roots=roots, leaves=leaves)
        run.ompl_calls += 1
        run.time_ompl += res.solve_time + res.simplify_time
        run.time_validation += res.validate_time
        run.extra.update(ompl_status=res.status, planner=self.ompl_options.planner)
        if not res.success:
            run.extra["closest_distance"] = res.closest
            run.failure = f"{res.reason} (OMPL {self.ompl_options.planner}, timeout {run.timeout:g} s)"
            return None
        return res


__all__ = ["HANDOVERS", "Handover", "HybridOptions", "finish_path", "join_point", "join_prefix", "joined", "neural_attempt",
           "neural_attempts", "perturbed_attempt", "shield_of"]
