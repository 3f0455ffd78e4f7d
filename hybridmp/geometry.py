"""Obstacle shapes: oriented boxes and triangle meshes, in metres and radians."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cached_property
from typing import Union

import numpy as np

from .errors import InvalidObstacleError


def rpy_to_matrix(rpy) -> np.ndarray:
    """Rotation matrix of URDF roll-pitch-yaw angles: ``R = Rz(yaw) @ Ry(pitch) @ Rx(roll)``."""
    r, p, y = (float(a) for a in rpy)
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def _vector3(value, what: str) -> tuple[float, float, float]:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise InvalidObstacleError(f"{what} must be three numbers, got {value!r}") from exc
    if arr.shape != (3,):
        raise InvalidObstacleError(f"{what} must have shape (3,), got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise InvalidObstacleError(f"{what} must be finite, got {arr.tolist()}")
    return (float(arr[0]), float(arr[1]), float(arr[2]))


_CORNER_SIGNS = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], float)


def _frozen(a: np.ndarray) -> np.ndarray:
    a.flags.writeable = False
    return a


@dataclass(frozen=True)
class Box:
    """An oriented box obstacle.

    Args:
        center: ``(x, y, z)`` of the box centre in the world frame, metres.
        size: full side lengths ``(sx, sy, sz)`` along the box's own axes, metres; each > 0.
        rpy: orientation as URDF roll-pitch-yaw, radians. The paper's planar box rotated by
            ``theta`` about the world y axis is ``rpy=(0, theta, 0)`` with ``sy = 0.02``.
    """

    center: tuple[float, float, float]
    size: tuple[float, float, float]
    rpy: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        object.__setattr__(self, "center", _vector3(self.center, "Box.center"))
        object.__setattr__(self, "size", _vector3(self.size, "Box.size"))
        object.__setattr__(self, "rpy", _vector3(self.rpy, "Box.rpy"))
        if min(self.size) <= 0.0:
            raise InvalidObstacleError(f"Box.size must be positive along every axis, got {self.size}")

    # The derived arrays are computed once per box (a planner reads them for every view, shield
    # and image of the same obstacles) and read-only, so no caller can change a box through them.
    @cached_property
    def rotation(self) -> np.ndarray:
        """``(3, 3)`` rotation of the box frame in the world (read-only)."""
        return _frozen(rpy_to_matrix(self.rpy))

    @cached_property
    def half_extents(self) -> np.ndarray:
        """``(3,)`` half side lengths, metres (read-only)."""
        return _frozen(0.5 * np.asarray(self.size))

    def corners(self) -> np.ndarray:
        """``(8, 3)`` world coordinates of the corners (read-only)."""
        return self._corners

    @cached_property
    def _corners(self) -> np.ndarray:
        return _frozen(np.asarray(self.center) + (_CORNER_SIGNS * self.half_extents) @ self.rotation.T)

    def contains(self, points: np.ndarray) -> np.ndarray:
        """Boolean mask of which ``(..., 3)`` world points lie inside or on the box."""
        local = (np.asarray(points, float) - np.asarray(self.center)) @ self.rotation
        return np.all(np.abs(local) <= self.half_extents, axis=-1)


@dataclass(frozen=True, eq=False)
class MeshObstacle:
    """A triangle-mesh obstacle (a ``trimesh.Trimesh`` in world coordinates, metres)."""

    mesh: object
    name: str = field(default="mesh")

    def __post_init__(self) -> None:
        vertices = getattr(self.mesh, "vertices", None)
        faces = getattr(self.mesh, "faces", None)
        if vertices is None or faces is None:
            raise InvalidObstacleError("MeshObstacle.mesh must be a trimesh.Trimesh")
        vertices = np.asarray(vertices, float)
        if len(faces) == 0 or vertices.ndim != 2 or vertices.shape[1] != 3:
            raise InvalidObstacleError("MeshObstacle.mesh has no triangles")
        if not np.all(np.isfinite(vertices)):
            raise InvalidObstacleError("MeshObstacle.mesh has non-finite vertices")
        if np.ptp(vertices, axis=0).max() <= 0.0:
            raise InvalidObstacleError("MeshObstacle.mesh is degenerate (zero extent)")


Obstacle = Union[Box, MeshObstacle]


def as_obstacles(obstacles) -> tuple[Obstacle, ...]:
    """Normalise ``obstacles`` (None, one obstacle, or an iterable; trimesh meshes accepted)."""
    if obstacles is None:
        return ()
    if isinstance(obstacles, (Box, MeshObstacle)) or hasattr(obstacles, "faces"):
        obstacles = [obstacles]
    try:
        items = list(obstacles)
    except TypeError as exc:
        raise InvalidObstacleError(f"obstacles must be a list of Box/MeshObstacle, got {obstacles!r}") from exc
    result: list[Obstacle] = []
    for i, item in enumerate(items):
        if isinstance(item, (Box, MeshObstacle)):
            result.append(item)
        elif hasattr(item, "faces") and hasattr(item, "vertices"):
            result.append(MeshObstacle(item, name=f"mesh{i}"))
        else:
            raise InvalidObstacleError(
                f"obstacle {i} must be a hybridmp.Box, hybridmp.MeshObstacle or trimesh.Trimesh, "
                f"got {type(item).__name__}"
            )
    return tuple(result)
