"""What a :class:`hybridmp.collision.CollisionWorld` reports: the colliding pairs at a
configuration and running counts of the collision work done."""

from __future__ import annotations

from dataclasses import dataclass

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


@dataclass
class CheckCounter:
    """Running counts of collision work done by a :class:`CollisionWorld`."""

    state_checks: int = 0
    """Configurations tested by the state check (single or batched)."""
    motion_checks: int = 0
    """Segments tested by the certified motion check."""
    motion_iterations: int = 0
    """Conservative-advancement steps taken by the motion check (all segments)."""
    narrowphase: int = 0
    """Pairs handed to FCL (collide or distance)."""

    def snapshot(self) -> CheckCounter:
        return CheckCounter(self.state_checks, self.motion_checks, self.motion_iterations, self.narrowphase)

    def since(self, before: CheckCounter) -> CheckCounter:
        return CheckCounter(self.state_checks - before.state_checks,
                            self.motion_checks - before.motion_checks,
                            self.motion_iterations - before.motion_iterations,
                            self.narrowphase - before.narrowphase)
