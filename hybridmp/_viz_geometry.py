"""Geometry behind :mod:`hybridmp.viz`: XZ outlines, path resampling, goals, the arm drawer.

The robots hybridmp plans for move in the world XZ plane, so every 3-D shape (robot collision
primitive or obstacle) is drawn as the convex hull of its projection on XZ, x to the right, z up,
both in metres (:func:`xz_outline`).

Joint paths are measured by their joint-space arc length (L2 norm, radians): the end-effector
trace interpolates a path every :data:`TRACE_STEP` radians, and ghosts and animation frames are
placed evenly in arc length. Goals are read as a joint configuration or as a task-space point
(with a radius) in XZ.

:class:`_ArmDrawer` precomputes a world's robot primitives and link colours once and adds the arm
at a configuration to matplotlib axes, one polygon per primitive.

This module is private: :func:`xz_outline` and :data:`TRACE_STEP` are public from
:mod:`hybridmp.viz`. Like :mod:`hybridmp.viz`, it imports matplotlib, and ``import hybridmp``
imports neither.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

import numpy as np
from matplotlib import colormaps
from matplotlib.axes import Axes
from matplotlib.patches import Polygon

from .errors import InvalidConfigurationError, InvalidOptionError
from .geometry import Box, MeshObstacle

if TYPE_CHECKING:  # pragma: no cover
    from .collision import CollisionWorld
    from .robot import RobotModel

TRACE_STEP = 0.01
"""Joint-space spacing (L2 norm, radians) at which paths are interpolated for the trace."""
LINK_EDGE = "#202020"
_CIRCLE_POINTS = 24  # per cylinder cap
_SPHERE_POINTS = 48

# z-orders: obstacles < goal < ghosts < trace < arm < markers
_Z_OBSTACLE, _Z_GOAL, _Z_GHOST, _Z_TRACE, _Z_ARM, _Z_MARKER = 1.0, 1.5, 2.0, 3.0, 4.0, 5.0


# ---------------------------------------------------------------------------------- geometry
def _convex_hull(points: np.ndarray) -> np.ndarray:
    """Convex hull of ``(M, 2)`` points, counter-clockwise, no repeated first point: ``(K, 2)``.

    Andrew's monotone chain; collinear points on the boundary are dropped. Fewer than three
    distinct points (or all collinear) give the distinct extreme points (``K`` = 1 or 2).
    """
    pts = np.unique(np.asarray(points, float).reshape(-1, 2), axis=0)  # sorted by x, then z
    if len(pts) <= 2:
        return pts

    def cross(o: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
        return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])

    lower: list[np.ndarray] = []
    for p in pts:
        while len(lower) >= 2 and cross(lower[-2], lower[-1], p) <= 0.0:
            lower.pop()
        lower.append(p)
    upper: list[np.ndarray] = []
    for p in pts[::-1]:
        while len(upper) >= 2 and cross(upper[-2], upper[-1], p) <= 0.0:
            upper.pop()
        upper.append(p)
    hull = np.array(lower[:-1] + upper[:-1])
    return hull if len(hull) >= 2 else pts[[0, -1]]


def _circle(n: int) -> np.ndarray:
    a = np.linspace(0.0, 2.0 * math.pi, n, endpoint=False)
    return np.stack([np.cos(a), np.sin(a)], axis=1)


def xz_outline(kind: str, dims: Mapping[str, Any], R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Outline of a 3-D primitive projected on the world XZ plane.

    Args:
        kind: ``"box"``, ``"cylinder"``, ``"sphere"`` or ``"mesh"`` (as in
            :meth:`CollisionWorld.primitive_geometry`).
        dims: sizes in metres: ``size`` ``(3,)`` full side lengths (box); ``radius`` and
            ``length`` along the local z axis (cylinder); ``radius`` (sphere); ``vertices``
            ``(V, 3)`` relative to the primitive centre (mesh).
        R: ``(3, 3)`` world rotation of the primitive.
        t: ``(3,)`` world position of the primitive centre, metres.

    Returns:
        ``(K, 2)`` polygon ``(x, z)`` in metres, counter-clockwise: the convex hull of the
        projected shape (box: its 8 corners; cylinder: two 24-point cap circles; sphere: a
        48-point circle; mesh: its vertices).

    Raises:
        InvalidOptionError: unknown ``kind`` or missing/invalid sizes.
    """
    R = np.asarray(R, float).reshape(3, 3)
    t = np.asarray(t, float).reshape(3)
    try:
        if kind == "box":
            half = 0.5 * np.asarray(dims["size"], float).reshape(3)
            signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], float)
            local = signs * half
        elif kind == "cylinder":
            r, h = float(dims["radius"]), float(dims["length"])
            ring = r * _circle(_CIRCLE_POINTS)
            local = np.concatenate([
                np.column_stack([ring, np.full(len(ring), -0.5 * h)]),
                np.column_stack([ring, np.full(len(ring), 0.5 * h)]),
            ])
        elif kind == "sphere":
            # The projection of a sphere is a circle whatever its orientation.
            r = float(dims["radius"])
            return _convex_hull(t[[0, 2]] + r * _circle(_SPHERE_POINTS))
        elif kind == "mesh":
            local = np.asarray(dims["vertices"], float).reshape(-1, 3)
        else:
            raise InvalidOptionError(f"unknown primitive kind {kind!r}; expected box, cylinder, sphere or mesh")
    except (KeyError, TypeError, ValueError) as exc:
        if isinstance(exc, InvalidOptionError):
            raise
        raise InvalidOptionError(f"bad sizes for a {kind!r} primitive: {dict(dims)!r} ({exc})") from exc
    world = local @ R.T + t
    return _convex_hull(world[:, [0, 2]])


def _obstacle_outline(obstacle: Any) -> np.ndarray:
    """``(K, 2)`` XZ hull of an obstacle (a :class:`Box` or :class:`MeshObstacle`)."""
    if isinstance(obstacle, Box):
        return _convex_hull(obstacle.corners()[:, [0, 2]])
    if isinstance(obstacle, MeshObstacle):
        return _convex_hull(np.asarray(obstacle.mesh.vertices, float)[:, [0, 2]])
    raise InvalidOptionError(f"cannot draw obstacle of type {type(obstacle).__name__}")


# ---------------------------------------------------------------------------------- paths
def _densify(path: np.ndarray, step: float = TRACE_STEP) -> tuple[np.ndarray, np.ndarray]:
    """Interpolate a ``(T, dof)`` joint path so consecutive points are at most ``step`` apart.

    Returns the points ``(K, dof)`` and their joint-space arc length ``(K,)`` (radians, L2).
    """
    if len(path) == 1:
        return path.copy(), np.zeros(1)
    pieces = [path[:1]]
    for a, b in itertools.pairwise(path):
        k = max(math.ceil(float(np.linalg.norm(b - a)) / step), 1)
        s = np.linspace(0.0, 1.0, k + 1)[1:, None]
        pieces.append(a + s * (b - a))
    fine = np.concatenate(pieces)
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(fine, axis=0), axis=1))])
    return fine, arc


def _arc_length(path: np.ndarray) -> np.ndarray:
    """Cumulative joint-space arc length ``(T,)`` of a ``(T, dof)`` path (radians, L2)."""
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(path, axis=0), axis=1))])


def _at_arc(path: np.ndarray, arc: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Configurations ``(len(s), dof)`` at arc lengths ``s`` along ``path`` (linear in joints)."""
    return np.stack([np.interp(s, arc, path[:, j]) for j in range(path.shape[1])], axis=1)


def _check_path(robot: RobotModel, path: Any) -> np.ndarray:
    path = robot.check_configuration(path, "path", batch=True)
    if len(path) == 0:
        raise InvalidConfigurationError("path must have at least one waypoint, got shape "
                                        f"{path.shape}")
    return path


# ---------------------------------------------------------------------------------- robot helpers
def _ee_xz(robot: RobotModel, q: np.ndarray) -> np.ndarray:
    """End-effector point in the XZ plane, ``(2,)`` or ``(N, 2)`` metres."""
    if robot.task_axes == (0, 2):
        return robot.task_position(q)
    return robot.ee_position(q)[..., [0, 2]]


def _task_to_xz(robot: RobotModel, position: np.ndarray) -> np.ndarray:
    """A task-space point ``(task_dim,)`` (or an XZ point ``(2,)``) as ``(x, z)`` metres."""
    axes = robot.task_axes
    if position.shape == (len(axes),) and 0 in axes and 2 in axes:
        return position[[axes.index(0), axes.index(2)]]
    if position.shape == (2,):
        return position
    if position.shape == (3,):
        return position[[0, 2]]
    raise InvalidConfigurationError(
        f"task-space goal must have shape ({len(axes)},) for {robot.name} (task axes {axes}), "
        f"got shape {position.shape}")


class _ArmDrawer:
    """Precomputed drawing data of a world's robot: which primitives, which link colours."""

    def __init__(self, world: CollisionWorld) -> None:
        self.world = world
        self.robot = world.robot
        self.geometry = world.primitive_geometry()
        links: list[str] = []
        for g in self.geometry:
            if g["link"] not in links:
                links.append(g["link"])
        links.sort(key=self.robot.link_index)
        self.links = links
        cmap = colormaps["tab10"]
        self.colors = {name: cmap(i % cmap.N) for i, name in enumerate(links)}
        self.moving = np.array([bool(self.robot.link_ancestor_joints(g["link"])) for g in self.geometry])

    def outlines(self, q: np.ndarray) -> list[np.ndarray]:
        """XZ outline ``(K, 2)`` of every primitive at configuration ``q`` ``(dof,)``."""
        rots, centres = self.world.primitive_poses(q)
        return [xz_outline(g["kind"], g, rots[i], centres[i]) for i, g in enumerate(self.geometry)]

    def draw(self, ax: Axes, q: np.ndarray, *, alpha: float = 1.0, zorder: float = _Z_ARM,
             label: bool = False, moving_only: bool = False, edgecolor: Any = LINK_EDGE,
             fill: bool = True, linewidth: float = 0.8, facecolor: Any = None) -> list[Polygon]:
        """Add the arm at ``q`` as one filled polygon per primitive (in each link's colour, or
        all in ``facecolor``); returns the patches."""
        patches = []
        labelled: set[str] = set()
        for i, (g, xy) in enumerate(zip(self.geometry, self.outlines(q))):
            if moving_only and not self.moving[i]:
                continue
            name = g["link"]
            lab = name if label and name not in labelled else None
            labelled.add(name)
            face = (self.colors[name] if facecolor is None else facecolor) if fill else "none"
            patch = Polygon(xy, closed=True, facecolor=face, edgecolor=edgecolor, linewidth=linewidth,
                            alpha=alpha, zorder=zorder, label=lab)
            ax.add_patch(patch)
            patches.append(patch)
        return patches

    def joint_points(self, q: np.ndarray) -> np.ndarray:
        """``(J, 2)`` XZ positions of the active joints (origins of the links they drive), metres."""
        T = self.robot.link_matrices(q)
        idx = [child for _parent, child, active, _t in self.robot.joint_origins() if active >= 0]
        return T[idx][:, [0, 2], 3]


# ---------------------------------------------------------------------------------- goals
def _parse_goal(robot: RobotModel, goal: Any, tolerance: float, goal_space: str
                ) -> tuple[str, np.ndarray, float]:
    """Classify ``goal`` as ``("joint", q (dof,), 0)`` or ``("task", xz (2,), radius)``."""
    if goal_space not in ("auto", "joint", "task"):
        raise InvalidOptionError(f"goal_space must be 'auto', 'joint' or 'task', got {goal_space!r}")
    if hasattr(goal, "position") and hasattr(goal, "tolerance"):
        position = np.asarray(goal.position, float).reshape(-1)
        radius = float(goal.tolerance)
        kind = "task"
    else:
        try:
            position = np.asarray(goal, float)
        except (TypeError, ValueError) as exc:
            raise InvalidConfigurationError(f"goal must be numeric, got {goal!r}") from exc
        radius = float(tolerance)
        kind = goal_space
        if kind == "auto":
            n = position.shape[0] if position.ndim == 1 else -1
            # A length that fits both (a 2-DoF planar arm) is read as a joint goal.
            kind = "joint" if n == robot.dof else "task"
    if kind == "joint":
        return "joint", robot.check_configuration(position, "goal"), 0.0
    if not np.all(np.isfinite(position)):
        raise InvalidConfigurationError(f"goal contains NaN or inf: {position.tolist()}")
    if not (math.isfinite(radius) and radius >= 0.0):
        raise InvalidOptionError(f"goal tolerance must be a finite non-negative number, got {radius}")
    return "task", _task_to_xz(robot, position), radius
