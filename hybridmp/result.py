"""Planning results: :class:`PlanResult`, and the clock and counters of one query (:class:`Run`)."""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from .collision import CollisionWorld, interpolate
from .errors import InvalidOptionError
from .robot import RobotModel

SOURCES = ("nmp", "nmp+ompl", "ompl", "trivial", "none")
"""Every :attr:`PlanResult.source`."""


@dataclass
class PlanResult:
    """Outcome of :meth:`Planner.plan`.

    A successful path is certified collision-free along every segment (continuously, with
    :attr:`CollisionWorld.tolerance` clearance), stays within the joint limits, starts exactly
    at the start and ends at the goal configuration or within the end-effector goal tolerance.
    """

    success: bool
    """True if :attr:`path` solves the query."""
    path: np.ndarray
    """``(T, dof)`` joint-space waypoints (rad); ``(0, dof)`` on failure."""
    source: str
    """Who produced the path: ``"nmp"`` (the neural planner's rollout, certified; for a joint
    goal plus one certified straight segment to it), ``"nmp+ompl"`` (a neural prefix joined
    to an OMPL path at a shared waypoint), ``"ompl"`` (an OMPL planner from the start),
    ``"trivial"`` (the start already satisfies the goal: a one-waypoint path) or ``"none"``
    (failure)."""
    reason: str = ""
    """Why planning failed, in plain words, e.g. ``"no collision-free path found within the
    time limit (4.9 s of search); the closest it got was the end effector 0.12 m from the goal
    point (OMPL rrtconnect, timeout 5 s)"``. Empty on success: notes on how the planner
    worked (e.g. an image policy that cannot see the obstacles, and which policy tried instead)
    are in ``extra["policy_note"]``."""
    time_total: float = 0.0
    """Wall-clock seconds of the whole call."""
    time_nmp: float = 0.0
    """Seconds spent in the neural planner (0 when not used)."""
    time_ompl: float = 0.0
    """Seconds spent in OMPL (solve + simplify)."""
    time_validation: float = 0.0
    """Seconds spent building the collision world, checking inputs, solving IK (only when
    OMPL runs, for end-effector goals) and re-validating OMPL's path."""
    state_checks: int = 0
    """Configurations collision-checked during the call."""
    motion_checks: int = 0
    """Segments checked by the certified motion check during the call."""
    narrowphase_checks: int = 0
    """Primitive pairs handed to FCL during the call."""
    ompl_calls: int = 0
    """OMPL searches run during the call (0 when the policy solved the query)."""
    goal_config: np.ndarray | None = None
    """The final configuration ``(dof,)`` of a successful path."""
    extra: dict = field(default_factory=dict)
    """Backend details: ``"policy"`` (the policy's name, None without one), ``"policy_note"``
    (set when a fixed-workspace policy was trained for other obstacles), ``"nmp_steps"``,
    ``"nmp_reached"``, ``"nmp_first_invalid"`` (the rollout's steps, whether it reached the goal
    region, its first rejected segment or -1), ``"handover"`` (``"bridge"``, ``"join"``,
    ``"start"``, ``"perturb"``, or ``"connect"`` for a joint goal joined by OMPL), ``"bridges"``
    (how many OMPL bridges ``"bridge"`` tried), ``"perturbed_rollout"``,
    ``"over_time"`` (a certified path found after the timeout), ``"planner"`` (the OMPL
    planner's name), ``"ompl_status"`` (OMPL's own status, e.g. ``"Exact solution"``,
    ``"Approximate solution"``, ``"Timeout"``) and, on failure, ``"closest_distance"`` (how
    near an approximate solution came: metres from the goal point for an end-effector goal,
    rad from the goal configuration otherwise; None when OMPL had none)."""

    @property
    def length(self) -> float:
        """Joint-space length of the path (rad, sum of segment L2 norms)."""
        if len(self.path) < 2:
            return 0.0
        return float(np.linalg.norm(np.diff(self.path, axis=0), axis=1).sum())

    def interpolated(self, resolution: float = 0.025) -> np.ndarray:
        """The path resampled so consecutive points are at most ``resolution`` apart (rad)."""
        if not resolution > 0:
            raise InvalidOptionError(f"resolution must be positive, got {resolution}")
        if len(self.path) < 2:
            return self.path.copy()
        pieces = [interpolate(a, b, resolution)[:-1] for a, b in zip(self.path[:-1], self.path[1:])]
        return np.vstack(pieces + [self.path[-1:]])


@dataclass(frozen=True, eq=False)
class FailedRollout:
    """A policy's rollout that failed, kept for the handover (internal to :class:`hybridmp.Planner`)."""

    policy: object
    """The :class:`hybridmp.policy.Policy` that rolled out."""
    embedding: np.ndarray | None
    """Its workspace embedding (image policies)."""
    goal: np.ndarray
    """The goal row it read (:meth:`hybridmp.Planner.policy_goal`)."""
    tolerance: float
    """Its goal radius (m)."""
    attempt: object
    """Its :class:`hybridmp.nmp.Attempt`."""

    @property
    def name(self) -> str:
        return self.policy.name

    @property
    def certified(self) -> np.ndarray:
        """The certified prefix ``(K, dof)``."""
        return self.attempt.certified


class Run:
    """Clock, counters and notes of one query being planned (internal to :class:`hybridmp.Planner`)."""

    def __init__(self, world: CollisionWorld, t0: float, timeout: float) -> None:
        self.world, self.t0, self.timeout = world, t0, timeout
        self.before = world.counter.snapshot()
        self.time_nmp = self.time_ompl = self.time_validation = 0.0
        self.ompl_calls = 0
        self.extra: dict = {}
        self.notes: list[str] = []
        self.failure = ""
        self.shared = (0, 0, 0)
        self.failed: list[FailedRollout] = []
        """Each rollout that failed, in the order tried (the handover's roots and leaves)."""
        self.continued: dict = {}
        """Failed rollouts continued past their collisions, by ``id`` of their attempt
        (:meth:`hybridmp.hybrid.Handover.continued`: the bridge and the leaves share them)."""

    def elapsed(self) -> float:
        return time.perf_counter() - self.t0

    def remaining(self) -> float:
        return self.timeout - self.elapsed()

    def result(self, robot: RobotModel, success: bool, path, source: str, *, reason: str = "") -> PlanResult:
        counts = self.world.counter.since(self.before)
        path = np.empty((0, robot.dof)) if path is None else np.asarray(path, float)
        total = self.elapsed()
        if success and total > self.timeout:
            self.extra["over_time"] = True
        if success:  # notes on how the planner worked go to extra; reason is for failures only
            if self.notes:
                self.extra["policy_note"] = "; ".join(
                    [self.extra["policy_note"], *self.notes] if "policy_note" in self.extra else self.notes)
            reason = ""
        else:
            reason = "; ".join([*self.notes, reason] if reason else self.notes)
        return PlanResult(
            success=success, path=path, source=source, reason=reason, time_total=total, time_nmp=self.time_nmp,
            time_ompl=self.time_ompl, time_validation=self.time_validation,
            state_checks=counts.state_checks + self.shared[0], motion_checks=counts.motion_checks + self.shared[1],
            narrowphase_checks=counts.narrowphase + self.shared[2], ompl_calls=self.ompl_calls,
            goal_config=path[-1].copy() if success else None, extra=self.extra,
        )



def share_counts(counts, n: int, i: int) -> tuple[int, int, int]:
    """Query ``i``'s share of a batch's check counts among ``n`` queries (state, motion,
    narrow-phase): equal parts, the remainders to the first queries, so the shares add up."""
    out = []
    for total in (counts.state_checks, counts.motion_checks, counts.narrowphase):
        base, extra = divmod(total, max(n, 1))
        out.append(base + (1 if i < extra else 0))
    return tuple(out)


__all__ = ["SOURCES", "PlanResult", "Run", "share_counts"]
