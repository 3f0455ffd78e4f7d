"""Audit a world's compiled collision core against FCL: state answers on random and grazing
configurations, and motion answers on segments drawn near contact, re-checked by dense FCL
sampling.

Use it on a robot of your own before trusting the compiled core with it::

    from hybridmp.collision_audit import audit
    report = audit(world, states=100_000, segments=10_000, rng=np.random.default_rng(0))
    assert report.sound, report

The tests run it at a small scale; ``benchmarks/soundness.py`` runs it at full scale.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .collision import CollisionWorld, interpolate
from .errors import InvalidOptionError


@dataclass(frozen=True)
class AuditReport:
    """What :func:`audit` found. A disagreement is *conservative* when the compiled core says
    colliding where FCL says free with less than the world's tolerance of clearance (documented:
    GJK reports contact within ``tolerance``)."""

    states: int
    """Random configurations compared."""
    state_disagreements: int
    """Of those, how many the two backends answered differently."""
    boundary_states: int
    """Grazing configurations (within ~1e-8 rad of a contact) compared."""
    boundary_disagreements: int
    """Of those, how many the two backends answered differently."""
    unexplained_disagreements: int
    """State disagreements (random or grazing) that are not conservative: must be 0."""
    segments: int
    """Segments drawn near contact."""
    compiled_accepted: int
    """Segments the compiled certified check accepted."""
    fcl_accepted: int
    """Segments the FCL certified check accepted."""
    unsound: int
    """Segments the compiled check accepted that dense FCL sampling finds in collision: must be 0."""
    resolution: float
    """Joint-space spacing (rad) of the dense re-check."""

    @property
    def sound(self) -> bool:
        """No unexplained state disagreement and no accepted segment in collision."""
        return self.unexplained_disagreements == 0 and self.unsound == 0


def grazing_configurations(world: CollisionWorld, n: int, rng: np.random.Generator, *,
                           precision: float = 1e-8) -> np.ndarray:
    """``(n, dof)`` configurations within ``precision`` rad of a contact: bisection between a
    free and a colliding configuration (FCL's answers) along random joint-space lines; half of
    them end on the free side, half on the colliding side."""
    robot = world.robot
    ref = world.with_backend("fcl")
    out = np.empty((0, robot.dof))
    while len(out) < n:
        q = robot.random_configurations(max(4 * (n - len(out)), 64), rng)
        free = ref.is_valid_batch(q)
        a, b = q[free], q[~free]
        m = min(len(a), len(b))
        if m == 0:
            continue
        a, b = a[:m], b[:m]
        for _ in range(int(np.ceil(np.log2(np.linalg.norm(robot.upper - robot.lower) / precision)))):
            mid = 0.5 * (a + b)
            ok = ref.is_valid_batch(mid)
            a = np.where(ok[:, None], mid, a)
            b = np.where(ok[:, None], b, mid)
        side = rng.random(m) < 0.5
        out = np.vstack([out, np.where(side[:, None], a, b)])
    return out[:n]


def grazing_segments(world: CollisionWorld, n: int, rng: np.random.Generator, *,
                     step: float = 0.025) -> tuple[np.ndarray, np.ndarray]:
    """``n`` segments of joint-space length ``step`` (clipped to the limits) passing through
    grazing configurations at a random fraction of their length, in random directions: many
    cross an obstacle, many pass within micrometres of one."""
    robot = world.robot
    g = grazing_configurations(world, n, rng)
    u = rng.normal(size=g.shape)
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    a = rng.random((n, 1))
    # Shift each segment sideways by up to a few mm of joint motion: some graze, some clear.
    side = rng.normal(size=g.shape) * rng.choice([0.0, 1e-4, 1e-3, 5e-3], size=(n, 1))
    q0 = np.clip(g + side - a * step * u, robot.lower, robot.upper)
    q1 = np.clip(g + side + (1 - a) * step * u, robot.lower, robot.upper)
    return q0, q1


def audit(world: CollisionWorld, *, states: int, segments: int, rng: np.random.Generator,
          resolution: float = 0.0005, boundary_states: int | None = None) -> AuditReport:
    """Compare ``world``'s compiled core with FCL (see the module docstring).

    Args:
        world: a world on the compiled backend.
        states: random configurations for the state comparison.
        segments: near-contact segments for the motion comparison.
        rng: the generator of every draw.
        resolution: spacing (rad) of the dense FCL re-check of accepted segments.
        boundary_states: grazing configurations compared (default ``states // 10``).

    Raises:
        InvalidOptionError: ``world`` is not on the compiled backend.
    """
    if world.backend != "compiled":
        raise InvalidOptionError(f"audit compares the compiled core with FCL; this world uses {world.backend!r}")
    ref = world.with_backend("fcl")
    robot = world.robot
    q = robot.random_configurations(states, rng)
    c_state, f_state = world.is_valid_batch(q), ref.is_valid_batch(q)
    nb = states // 10 if boundary_states is None else boundary_states
    g = grazing_configurations(world, nb, rng) if nb else np.empty((0, robot.dof))
    c_g, f_g = world.is_valid_batch(g), ref.is_valid_batch(g)
    unexplained = 0
    for qq, c, f in ((q, c_state, f_state), (g, c_g, f_g)):
        for i in np.flatnonzero(c != f):
            # Conservative: compiled says colliding, FCL free with less than tolerance to spare.
            if not (f[i] and not c[i] and ref.clearance(qq[i]) < world.tolerance):
                unexplained += 1
    q0, q1 = grazing_segments(world, segments, rng)
    c_mot, f_mot = world.is_motion_valid_batch(q0, q1), ref.is_motion_valid_batch(q0, q1)
    unsound = 0
    accepted = np.flatnonzero(c_mot)
    for chunk in np.array_split(accepted, max(len(accepted) // 2000, 1)):
        dense = [interpolate(q0[i], q1[i], resolution) for i in chunk]
        if not dense:
            continue
        ok = ref.is_valid_batch(np.vstack(dense))
        starts = np.cumsum([0] + [len(d) for d in dense[:-1]])
        unsound += int((~np.logical_and.reduceat(ok, starts)).sum())
    return AuditReport(states, int((c_state != f_state).sum()), nb, int((c_g != f_g).sum()), unexplained,
                       segments, int(c_mot.sum()), int(f_mot.sum()), unsound, resolution)
