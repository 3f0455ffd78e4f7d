"""What a :class:`hybridmp.collision.CollisionWorld` reports: the colliding pairs at a
configuration and running counts of the collision work done."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .geometry import Box, Obstacle


@dataclass(frozen=True)
class Contact:
    """One colliding pair at a configuration: a robot link and an obstacle, or two robot links."""

    link: str
    """The robot link."""
    obstacle: int | None = None
    """Index of the obstacle it touches (in :attr:`CollisionWorld.obstacles`), or None."""
    other_link: str | None = None
    """The other robot link of a self-collision, or None."""
    obstacle_description: str = ""
    """A short description of the obstacle (kind and centre), empty for a self-collision."""

    def __str__(self) -> str:
        if self.obstacle is not None:
            extra = f" ({self.obstacle_description})" if self.obstacle_description else ""
            return f"link {self.link!r} hits obstacle {self.obstacle}{extra}"
        return f"links {self.link!r} and {self.other_link!r} hit each other"


def describe_obstacle(obstacle: Obstacle) -> str:
    """A short description of an obstacle for messages: a box's centre and size, a mesh's name."""
    if isinstance(obstacle, Box):
        centre = ", ".join(f"{v:.3g}" for v in obstacle.center)
        size = " x ".join(f"{v:.3g}" for v in obstacle.size)
        return f"box at ({centre}), size {size} m"
    return f"mesh {getattr(obstacle, 'name', 'mesh')!r}"


class CheckCounter:
    """Running counts of collision work done by a :class:`CollisionWorld`.

    The counts live in one int64 array (:attr:`counts`) that the compiled core increments in
    place; the attributes read and write it.
    """

    __slots__ = ("counts",)
    _FIELDS = ("state_checks", "motion_checks", "motion_iterations", "narrowphase")

    def __init__(self, state_checks: int = 0, motion_checks: int = 0, motion_iterations: int = 0,
                 narrowphase: int = 0) -> None:
        self.counts = np.array([state_checks, motion_checks, motion_iterations, narrowphase], np.int64)

    state_checks = property(lambda self: int(self.counts[0]), lambda self, v: self.counts.__setitem__(0, v),
                            doc="Configurations tested by the state check (single or batched).")
    motion_checks = property(lambda self: int(self.counts[1]), lambda self, v: self.counts.__setitem__(1, v),
                             doc="Segments tested by the certified motion check.")
    motion_iterations = property(lambda self: int(self.counts[2]), lambda self, v: self.counts.__setitem__(2, v),
                                 doc="Conservative-advancement probes taken by the motion check (all segments).")
    narrowphase = property(lambda self: int(self.counts[3]), lambda self, v: self.counts.__setitem__(3, v),
                           doc="Pairs handed to an exact test (the compiled core's separating-axis test or "
                               "GJK, or FCL's collide or distance).")

    def snapshot(self) -> CheckCounter:
        return CheckCounter(*self.counts.tolist())

    def since(self, before: CheckCounter) -> CheckCounter:
        return CheckCounter(*(self.counts - before.counts).tolist())

    def __eq__(self, other) -> bool:
        return isinstance(other, CheckCounter) and bool(np.array_equal(self.counts, other.counts))

    def __repr__(self) -> str:
        return "CheckCounter(" + ", ".join(f"{k}={getattr(self, k)}" for k in self._FIELDS) + ")"
