"""Planning goals: a joint configuration or a task-space end-effector point."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .errors import InvalidConfigurationError, InvalidOptionError


@dataclass(frozen=True)
class EndEffectorGoal:
    """Reach a point with the robot's end-effector reference point.

    Args:
        position: the point in the robot's task space, metres (``(x, z)`` for the planar
            WidowX, i.e. ``robot.task_axes`` of the world position).
        tolerance: Euclidean distance (m) within which the goal counts as reached (the paper's
            0.04 by default); must be positive.
    """

    position: tuple[float, ...]
    tolerance: float = 0.04

    def __post_init__(self) -> None:
        try:
            pos = np.asarray(self.position, dtype=float)
        except (TypeError, ValueError) as exc:
            raise InvalidConfigurationError(f"EndEffectorGoal.position must be numeric, got {self.position!r}") from exc
        if pos.ndim != 1 or pos.size == 0:
            raise InvalidConfigurationError(f"EndEffectorGoal.position must be a 1-D point, got shape {pos.shape}")
        if not np.all(np.isfinite(pos)):
            raise InvalidConfigurationError(f"EndEffectorGoal.position contains NaN or inf: {pos.tolist()}")
        tol = float(self.tolerance)
        if not (math.isfinite(tol) and tol > 0):
            raise InvalidOptionError(f"EndEffectorGoal.tolerance must be positive and finite, got {self.tolerance!r}")
        object.__setattr__(self, "position", tuple(float(v) for v in pos))
        object.__setattr__(self, "tolerance", tol)

    def distance(self, task_points: np.ndarray) -> np.ndarray:
        """Distance (m) of task-space points ``(..., task_dim)`` to the goal position."""
        return np.linalg.norm(np.asarray(task_points, float) - np.asarray(self.position), axis=-1)
