"""The :class:`Planner` façade: checks the query, plans, re-validates, reports a :class:`PlanResult`."""

from __future__ import annotations

import logging
import time
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from .collision import DEFAULT_TOLERANCE, CollisionWorld
from .errors import HybridMPError, InvalidConfigurationError, InvalidOptionError
from .geometry import Box, Obstacle, as_obstacles
from .goals import EndEffectorGoal
from .hybrid import Handover, HybridOptions, neural_attempt, neural_attempts, shield_of
from .ik import IKOptions
from .nmp import Attempt
from .ompl_planner import OMPLOptions
from .policy import AUTO, Policy, UnrenderableObstacles, able, choose, resolve_policy
from .query import Query, check_configuration, check_query, check_timeout, indexed
from .result import FailedRollout, PlanResult, Run, share_counts
from .robot import RobotModel, resolve_robot

log = logging.getLogger(__name__)


def _ompl_options(ompl) -> OMPLOptions:
    if ompl is None:
        return OMPLOptions()
    if isinstance(ompl, str):
        return OMPLOptions(planner=ompl)
    if not isinstance(ompl, OMPLOptions):
        raise InvalidOptionError(f"ompl must be an OMPLOptions or a planner name, got {type(ompl).__name__} {ompl!r}")
    return ompl


class Planner:
    """Plan collision-free joint-space paths for one robot.

    Args:
        robot: a bundled robot name (``"widowx"``, ``"planar2"``), a URDF path, or a
            :class:`RobotModel`.
        active_joints, fixed_joints, ee_link, ee_offset, task_axes: robot options (see
            :class:`RobotModel`); for a bundled name they override its defaults.
        ompl: OMPL settings: an :class:`OMPLOptions`, or a planner name as a shorthand
            (``"rrtconnect"``, ``"rrt"``, ``"rrtstar"``, ``"prm"``, ``"bitstar"``).
        ik: IK settings for end-effector goals (:class:`IKOptions`).
        policy: the neural planner: ``"auto"`` (default: a shipped policy for this robot,
            picked per call by the obstacles: the one trained on exactly them, else an image
            policy once one ships (for obstacles it cannot see, the fixed-workspace fallback),
            else ``"simple"``; none for robots without one), a shipped name (``"simple"``,
            ``"hard"``), a policy file path, a :class:`hybridmp.policy.Policy`, a list of those
            (picked per call as for ``"auto"``), or None for OMPL alone.
        hybrid: how the policy is used and handed over to OMPL (:class:`HybridOptions`).
        self_collision: test non-adjacent robot links against each other.
        tolerance: clearance (m) the certified motion check demands (> 0).
        collision_backend: ``"auto"`` (the compiled collision core for box obstacles, FCL for
            meshes), ``"compiled"`` or ``"fcl"`` (see :class:`~hybridmp.collision.CollisionWorld`);
            left out: the ``HYBRIDMP_COLLISION_BACKEND`` environment variable, else ``"auto"``.
        seed: a non-negative integer; every :meth:`plan` call seeds the IK generator and OMPL's
            process-wide generator from it, so the same seed, robot, options and inputs give
            the same path whatever was planned before (see :meth:`plan` for the exceptions).

    Example:
        >>> planner = Planner(robot="widowx")
        >>> result = planner.plan(start, EndEffectorGoal((0.2, 0.3)), [Box((0.1, 0, 0.3), (0.05, 0.02, 0.05))])
    """

    def __init__(
        self,
        robot: str | Path | RobotModel = "widowx",
        *,
        active_joints: Sequence[str] | None = None,
        fixed_joints: Mapping[str, float] | None = None,
        ee_link: str | None = None,
        ee_offset: Sequence[float] | None = None,
        task_axes: Sequence[int] | None = None,
        ompl: OMPLOptions | str | None = None,
        ik: IKOptions | None = None,
        policy: str | Path | Policy | Sequence[str | Path | Policy] | None = AUTO,
        hybrid: HybridOptions | None = None,
        self_collision: bool = True,
        tolerance: float = DEFAULT_TOLERANCE,
        collision_backend: str | None = None,
        seed: int = 0,
    ) -> None:
        self.robot = resolve_robot(robot, active_joints=active_joints, fixed_joints=fixed_joints,
                                   ee_link=ee_link, ee_offset=ee_offset, task_axes=task_axes)
        self.ompl_options = _ompl_options(ompl)
        if ik is None:
            ik = IKOptions()
        elif not isinstance(ik, IKOptions):
            raise InvalidOptionError(f"ik must be an IKOptions, got {type(ik).__name__} {ik!r}")
        self.ik_options = ik
        self._base_world = CollisionWorld(self.robot, (), self_collision=self_collision, tolerance=tolerance,
                                          backend=collision_backend)
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
            raise InvalidOptionError(f"seed must be a non-negative integer, got {seed!r}")
        self.seed = int(seed)
        if hybrid is None:
            hybrid = HybridOptions()
        elif not isinstance(hybrid, HybridOptions):
            raise InvalidOptionError(f"hybrid must be a HybridOptions, got {type(hybrid).__name__} {hybrid!r}")
        self.hybrid = hybrid
        self._policies = resolve_policy(policy, self.robot)

    @property
    def policies(self) -> list[Policy]:
        """The policies this planner may use (empty: OMPL alone)."""
        return list(self._policies or [])

    def world(self, obstacles: Sequence[Obstacle] | None = None) -> CollisionWorld:
        """A :class:`CollisionWorld` of this planner's robot with ``obstacles``. The last world
        of boxes only is kept: equal boxes again reuse it, which saves rebuilding the FCL
        geometry (about a millisecond) on every call in one scene. Worlds with meshes are always
        built anew (a mesh may have been changed in place since)."""
        key = as_obstacles(obstacles)
        cached = self.__dict__.get("_last_world")
        if cached is not None and cached[0] == key:
            return cached[1]
        world = self._base_world.with_obstacles(key)
        if all(isinstance(o, Box) for o in key):
            self._last_world = (key, world)
        return world

    # ------------------------------------------------------------------ checks
    def check_configuration(self, world: CollisionWorld, q, what: str = "start") -> np.ndarray:
        """Validate one configuration: shape, finiteness, joint limits, collisions
        (:func:`hybridmp.query.check_configuration`)."""
        return check_configuration(self.robot, world, q, what)

    def goal_configurations(self, world: CollisionWorld, goal: EndEffectorGoal, *,
                            near: np.ndarray | None = None) -> np.ndarray:
        """Valid (collision-free) IK solutions ``(K, dof)`` inside the goal region, nearest to
        ``near`` (the start; joint-space L2) first when given. IK starts from random seeds drawn
        from a generator seeded with :attr:`seed`.

        Raises:
            UnreachableGoalError: no configuration within the joint limits reaches the goal.
            CollisionError: the goal is reachable only through colliding configurations.
        """
        return self._goal_configurations(world, goal, near, None)

    def _goal_configurations(self, world: CollisionWorld, goal: EndEffectorGoal, near: np.ndarray | None,
                             query: Query | None) -> np.ndarray:
        """:meth:`goal_configurations`, IK solved once per ``query`` (kept on it) when given."""
        return self._handover().goal_configurations(world, goal, near, query)

    def _handover(self) -> Handover:
        """The handover strategy with this planner's current settings."""
        return Handover(self.robot, self.hybrid, self.ompl_options, self.ik_options, self.seed)

    # ------------------------------------------------------------------ planning
    def plan(
        self,
        start: np.ndarray,
        goal: np.ndarray | EndEffectorGoal,
        obstacles: Sequence[Obstacle] | None = None,
        *,
        timeout: float = 5.0,
    ) -> PlanResult:
        """Plan from ``start`` to ``goal`` among ``obstacles``.

        With a policy (see :class:`Planner`), the policy's rollout comes first: a path it
        reaches the goal with, every segment certified, is returned as ``source="nmp"``
        without calling OMPL. When it fails, up to :attr:`HybridOptions.alternates` other
        policies that know the obstacles roll out in turn (second opinions, milliseconds
        each). When all fail, OMPL takes over as :attr:`HybridOptions.handover` says, with the time left (``"ompl"`` or a joined ``"nmp+ompl"`` path). Joint goals:
        the policy steers to the goal's end-effector point, then a certified straight segment
        (or OMPL) reaches the exact goal configuration.

        Args:
            start: start configuration ``(dof,)``, rad.
            goal: a goal configuration ``(dof,)`` or an :class:`EndEffectorGoal`.
            obstacles: :class:`Box`, :class:`MeshObstacle` or ``trimesh.Trimesh`` objects.
            timeout: seconds for the whole call (> 0). The rollout (milliseconds) is not cut
                short; a certified neural path found after the timeout is still returned
                (``extra["over_time"]``), a failed one leaves OMPL no time and says so.

        Returns:
            A :class:`PlanResult`; ``success=False`` with a ``reason`` when no path was found
            in time.

        Reproducibility: each call reseeds IK and OMPL from :attr:`seed` (OMPL's generator is
        process-wide, so a call reseeds it for the whole process). The policy is
        deterministic. A search that stops because it found a path (RRTConnect, RRT) returns
        the same path for the same seed and inputs. Neither the search nor the single
        simplification pass looks at the clock, so a loaded machine gives the same path, only
        later. Not reproducible: RRT* and BIT* (they improve their path until the timeout, so
        the result depends on the machine's speed), PRM (its solution is noticed by a second
        thread), a search that hits the timeout, extra simplification time
        (:attr:`OMPLOptions.max_simplify_time`), plans made from several threads at once, and
        timings.

        Raises:
            InvalidConfigurationError, JointLimitError, CollisionError, UnreachableGoalError,
            InvalidObstacleError, InvalidOptionError: for bad input (all :class:`HybridMPError`).
        """
        t0 = time.perf_counter()
        timeout = check_timeout(timeout)
        world = self.world(obstacles)
        run = Run(world, t0, timeout)
        query = check_query(self.robot, world, start, goal)
        run.time_validation += time.perf_counter() - t0
        if query.at_goal:
            return run.result(self.robot, True, query.start[None], "trivial")
        policy, emb, problem = self._policy_setup(world, run)
        attempt = None
        if policy is not None and not problem:
            self._set_policy_goal(run, query, policy)
            t = time.perf_counter()
            attempt = neural_attempt(policy, world, query.start, query.policy_goal, query.radius(policy), self.hybrid,
                                     emb)
            run.time_nmp += time.perf_counter() - t
            if not attempt.success:
                run.failed.append(FailedRollout(policy, emb, np.array(query.policy_goal, float), query.radius(policy),
                                                attempt))
                if self.hybrid.alternates:
                    policy, emb, attempt = self._second_opinions(run, query, policy, emb, attempt)
        return self._handover().complete(run, query, policy, emb, attempt, problem)

    def plan_many(
        self,
        starts: np.ndarray,
        goals: Sequence[np.ndarray | EndEffectorGoal] | np.ndarray,
        obstacles: Sequence[Obstacle] | None = None,
        *,
        timeout: float = 5.0,
    ) -> list[PlanResult]:
        """Plan many queries among the same obstacles: one batched rollout of the policy for
        all of them, one batched certification, OMPL only for the queries it does not solve.

        Each result is what :meth:`plan` returns for that query: the same path (the batched and
        the single rollout are bit-identical), source, handover and ``extra``. Times and check
        counts of the shared work are split evenly: the input checks over all queries, the
        rollout and its certification over the queries the policy attempted; ``time_total`` is
        a query's shares plus its own completion (handover, OMPL).

        Args:
            starts: ``(N, dof)`` start configurations (rad).
            goals: ``N`` goals, each a configuration ``(dof,)`` or an :class:`EndEffectorGoal`
                (an ``(N, dof)`` array: configurations).
            obstacles: as for :meth:`plan`.
            timeout: seconds per query (as for :meth:`plan`).

        Raises:
            every error of :meth:`plan`, naming the query's index: bad starts, goals and
            configuration goals before anything is planned; an end-effector goal that no
            configuration reaches (``UnreachableGoalError``, ``CollisionError``) when that
            query's OMPL handover needs its IK solutions (the policy tries first; a goal-joints
            policy needs one before its rollout).
        """
        t_batch = time.perf_counter()
        timeout = check_timeout(timeout)
        starts = np.asarray(starts, float)
        if starts.ndim != 2:
            raise InvalidConfigurationError(f"starts must be an (N, dof) array, got shape {starts.shape}")
        goals = list(goals)
        if len(goals) != len(starts):
            raise InvalidConfigurationError(f"{len(starts)} starts but {len(goals)} goals")
        world = self.world(obstacles)
        shared = Run(world, t_batch, timeout)
        queries = []
        for i, (s, g) in enumerate(zip(starts, goals)):
            try:
                queries.append(check_query(self.robot, world, s, g))
            except HybridMPError as exc:
                raise indexed(exc, i) from exc
        n = len(queries)
        todo = [i for i, q in enumerate(queries) if not q.at_goal]
        policy, emb, problem = self._policy_setup(world, shared) if todo else (None, None, "")
        checks = world.counter.since(shared.before)
        validation = time.perf_counter() - t_batch - shared.time_nmp  # world, input checks, policy choice
        attempts: dict[int, Attempt] = {}
        before_rollout = world.counter.snapshot()
        t = time.perf_counter()
        if policy is not None and not problem and todo:
            for i in todo:
                try:
                    self._set_policy_goal(shared, queries[i], policy)
                except HybridMPError as exc:
                    raise indexed(exc, i) from exc
            found = neural_attempts(policy, world, np.array([queries[i].start for i in todo]),
                                    np.array([queries[i].policy_goal for i in todo]),
                                    np.array([queries[i].radius(policy) for i in todo]), self.hybrid, emb)
            attempts = dict(zip(todo, found))
        failed = {i: [FailedRollout(policy, emb, np.array(queries[i].policy_goal, float), queries[i].radius(policy), a)]
                  for i, a in attempts.items() if not a.success}
        chosen, tried = self._second_opinions_many(shared, queries, policy, attempts, failed) \
            if attempts and self.hybrid.alternates else ({}, {})
        neural = time.perf_counter() - t + shared.time_nmp  # the rollouts, their checks, the embeddings
        rolled = world.counter.since(before_rollout)
        out = []
        for i, q in enumerate(queries):
            j = todo.index(i) if i in attempts else -1
            own_validation, own_nmp = validation / n, (neural / len(attempts) if j >= 0 else 0.0)
            run = Run(world, time.perf_counter() - own_validation - own_nmp, timeout)
            run.time_validation, run.time_nmp = own_validation, own_nmp
            run.shared = share_counts(checks, n, i)
            if j >= 0:
                run.shared = tuple(a + b for a, b in zip(run.shared, share_counts(rolled, len(attempts), j)))
            if q.at_goal:
                out.append(run.result(self.robot, True, q.start[None], "trivial"))
                continue
            run.extra.update(shared.extra)
            own_policy, own_emb = chosen.get(i, (policy, emb))
            if i in chosen:
                run.extra["policy"] = own_policy.name
            if len(tried.get(i, ())) > 1:
                run.extra["policies_tried"] = tried[i]
            run.failed = failed.get(i, [])
            try:
                out.append(self._handover().complete(run, q, own_policy, own_emb, attempts.get(i), problem))
            except HybridMPError as exc:
                raise indexed(exc, i) from exc
        return out

    # ------------------------------------------------------------------ plan internals
    def _policy_setup(self, world: CollisionWorld, run: Run):
        """The policy for these obstacles, its image embedding, and why it cannot be used."""
        if not self._policies:
            run.extra["policy"] = None
            if self._policies is not None:  # "auto" found none
                run.extra["policy_note"] = (f"no shipped policy was trained for this robot ({self.robot.name}, "
                                            f"joints {list(self.robot.joint_names)}): OMPL alone")
            return None, None, ""
        policy = choose(self._policies, world.obstacles)
        run.extra["policy"] = policy.name
        run.extra["shield"] = shield_of(world, self.hybrid) is not None  # the rollouts' clearance shield
        if not policy.trained_for(world.obstacles):
            run.extra["policy_note"] = (f"policy {policy.name!r} was trained for another workspace (its "
                                        f"{len(policy.workspace)} obstacle(s)); its path is certified all the same")
        t = time.perf_counter()
        try:
            emb = policy.embedding(world.obstacles)
        except UnrenderableObstacles as exc:
            run.time_validation += time.perf_counter() - t
            others = [p for p in self._policies if not p.image]
            if not others:
                return policy, None, f"the image policy {policy.name!r} cannot see the obstacles ({exc}): OMPL alone"
            fallback = choose(others, world.obstacles)  # "auto": a fixed-workspace policy still tries
            run.extra["policy"] = fallback.name
            run.extra["policy_note"] = (f"the image policy {policy.name!r} cannot see the obstacles ({exc}): "
                                        f"policy {fallback.name!r} (trained for another workspace) tries instead")
            return fallback, fallback.embedding(world.obstacles), ""
        run.time_nmp += time.perf_counter() - t
        return policy, emb, ""

    def _alternates(self, world: CollisionWorld, policy: Policy) -> list[Policy]:
        """The second opinions after ``policy`` (:attr:`HybridOptions.alternates`)."""
        return [p for p in able(self._policies, world.obstacles) if p is not policy][: self.hybrid.alternates]

    def _alternate_embedding(self, alt: Policy, world: CollisionWorld) -> tuple[bool, np.ndarray | None]:
        try:
            return True, alt.embedding(world.obstacles)
        except UnrenderableObstacles:
            return False, None

    def _second_opinions(self, run: Run, query: Query, policy: Policy, emb, attempt: Attempt):
        """After ``policy``'s rollout failed: the alternates' rollouts in turn; the first that
        succeeds as ``(policy, embedding, attempt)``, else the chosen policy's own."""
        world, tried = run.world, [policy.name]
        for alt in self._alternates(world, policy):
            t = time.perf_counter()
            ok, alt_emb = self._alternate_embedding(alt, world)
            run.time_nmp += time.perf_counter() - t
            if not ok:
                continue
            self._set_policy_goal(run, query, alt)
            t = time.perf_counter()
            found = neural_attempt(alt, world, query.start, query.policy_goal, query.radius(alt), self.hybrid, alt_emb)
            run.time_nmp += time.perf_counter() - t
            tried.append(alt.name)
            if found.success:
                run.extra.update(policy=alt.name, policies_tried=tried)
                return alt, alt_emb, found
            run.failed.append(FailedRollout(alt, alt_emb, np.array(query.policy_goal, float), query.radius(alt), found))
        if len(tried) > 1:
            run.extra["policies_tried"] = tried
        self._set_policy_goal(run, query, policy)
        return policy, emb, attempt

    def _second_opinions_many(self, shared: Run, queries: list[Query], policy: Policy, attempts: dict[int, Attempt],
                              failed_rollouts: dict[int, list]):
        """:meth:`_second_opinions` for the failed rows of a batch, one batched rollout per
        alternate; updates ``attempts`` and ``failed_rollouts`` (each failed rollout, as
        :attr:`hybridmp.result.Run.failed`) and returns each rescued query's
        ``(policy, embedding)`` and every failed query's list of policies tried."""
        world = shared.world
        failed = [i for i, a in attempts.items() if not a.success]
        tried = {i: [policy.name] for i in failed}
        chosen: dict[int, tuple[Policy, np.ndarray | None]] = {}
        for alt in self._alternates(world, policy):
            if not failed:
                break
            t = time.perf_counter()
            ok, alt_emb = self._alternate_embedding(alt, world)
            shared.time_nmp += time.perf_counter() - t
            if not ok:
                continue
            for i in failed:
                self._set_policy_goal(shared, queries[i], alt)
            found = neural_attempts(alt, world, np.array([queries[i].start for i in failed]),
                                    np.array([queries[i].policy_goal for i in failed]),
                                    np.array([queries[i].radius(alt) for i in failed]), self.hybrid, alt_emb)
            for i, a in zip(failed, found):
                tried[i].append(alt.name)
                if a.success:
                    attempts[i], chosen[i] = a, (alt, alt_emb)
                else:
                    failed_rollouts[i].append(FailedRollout(alt, alt_emb, np.array(queries[i].policy_goal, float),
                                                            queries[i].radius(alt), a))
            failed = [i for i in failed if i not in chosen]
        for i in failed:
            self._set_policy_goal(shared, queries[i], policy)
        return chosen, tried

    def policy_goal(self, world: CollisionWorld, policy: Policy, goal: np.ndarray | EndEffectorGoal,
                    start: np.ndarray) -> np.ndarray:
        """The goal row ``policy`` reads for ``goal`` (a checked configuration ``(dof,)`` or an
        :class:`EndEffectorGoal`): the end-effector point ``(task_dim,)``, and for a goal-joints
        policy also the goal's joints ``(task_dim + dof,)`` (a joint goal's own; for an
        end-effector goal, its valid IK solution nearest ``start``, which may raise as
        :meth:`goal_configurations` does)."""
        return self._policy_goal(world, policy, goal, start, None)

    def _policy_goal(self, world: CollisionWorld, policy: Policy, goal: np.ndarray | EndEffectorGoal,
                     start: np.ndarray, query: Query | None) -> np.ndarray:
        if isinstance(goal, EndEffectorGoal):
            point = np.asarray(goal.position)
            joints = self._goal_configurations(world, goal, start, query)[0] if policy.goal_joints else None
        else:
            point, joints = self.robot.task_position(goal), goal
        return np.concatenate([point, joints]) if policy.goal_joints else point

    def _set_policy_goal(self, run: Run, query: Query, policy: Policy) -> None:
        """:meth:`policy_goal` of the query, kept on it (the IK of a goal-joints policy timed as
        validation)."""
        if not policy.goal_joints:
            query.policy_goal = query.target
            return
        t = time.perf_counter()
        query.policy_goal = self._policy_goal(run.world, policy, query.goal, query.start, query)
        run.time_validation += time.perf_counter() - t

    def __repr__(self) -> str:
        names = [p.name for p in self._policies or []]
        return (f"Planner(robot={self.robot.name!r}, dof={self.robot.dof}, policies={names}, "
                f"ompl={self.ompl_options.planner!r}, seed={self.seed})")
