"""The arm's exact clearance to each obstacle box in the task plane: the ``"box-local"`` view.

The ``"sdf-local"`` view (:mod:`hybridmp.arm_features`) gives actor and critic each moving
primitive's clearance read from the workspace image's signed distance field (1 cm pixels,
outline points 2 cm apart). At the first colliding state of the shipped vision policy's failed
validation rollouts that field still read 0 to 9 mm of clearance in 142 of 175 cases: the
image cannot resolve the last centimetre, where the collisions are. The ``"box-local"`` view
keeps the image's coarse grid view (:func:`hybridmp.image_features.sdf_grid_view`) and replaces
the field minima with exact signed distances, one per moving primitive: the primitive's
rectangle in the task plane against each obstacle box's (:func:`plane_rectangles`,
:func:`rectangle_distance`), the minimum over the boxes, clipped to
:data:`hybridmp.arm_features.LOCAL_CLIP` and scaled to ``[-1, 1]`` as before. The same
rectangles give the exact-geometry ``p~`` of training (``training.box_model``), so what the
networks read and what the actor update penalises agree.

A workspace's boxes travel in its embedding: after the grid view, ``slots`` rows of
:data:`SLOT` numbers ``[cx, cz, ux, uz, hu, hw, present]`` (:func:`obstacle_rows`; empty slots
are zeros), computed once per workspace. A policy sees at most ``slots`` boxes.

Two implementations of the same numbers, as for the field minima:

- :class:`ArmBoxMinima` (torch, differentiable in the joints; the trainer and the networks);
- :class:`ArmBoxMinimaNumpy` (float64, compiled with numba, one row at a time; the planner).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import torch
from numba import njit
from torch import nn

from .arm_features import LOCAL_CLIP, _near_goal, goal_candidates
from .box_kernels import (ABSENT, NO_SHIELD, SLOT, box_distances_into, rect_distance_scalar, shield_into,
                          shield_scratch)
from .collision_kernels import H_LINKS, H_PRIMS
from .geometry import Box
from .image_features import primitive_sections
from .numba_mlp import _forward_row, blend_into, folded_base, remember_into, smoothing_memory
from .robot import RobotModel


DEFAULT_SLOTS = 8
"""Obstacle slots of a ``"box-local"`` network (the vision workspaces have 2-5 boxes)."""

PLANE_AXES = (0, 2)
"""The world axes of the image's plane (x, z): the plane the rectangles live in."""

_PLANE_EPS = 1e-12


# ---------------------------------------------------------------------------------- rectangles
def plane_rectangles(R: torch.Tensor, center: torch.Tensor, half: torch.Tensor, axis: torch.Tensor,
                     task_axes: Sequence[int]) -> tuple[torch.Tensor, ...]:
    """Rectangles in the task plane of boxes with world rotations ``R`` ``(..., 3, 3)``, centres
    ``(..., 3)`` and half sizes ``(..., 3)``: centre ``(cx, cz)``, unit axis ``(ux, uz)`` (the
    projection of local axis ``axis`` ``(...)`` long) and half extents ``hu``, ``hw`` along it
    and its perpendicular ``w = (-uz, ux)``, each ``(...)``: the bounding rectangle of the box's
    projection."""
    i, j = task_axes
    ex, ez = R[..., i, :], R[..., j, :]  # (..., 3): the plane components of the three local axes
    ux = torch.gather(ex, -1, axis[..., None]).squeeze(-1)
    uz = torch.gather(ez, -1, axis[..., None]).squeeze(-1)
    norm = torch.sqrt(ux * ux + uz * uz + _PLANE_EPS)
    ux, uz = ux / norm, uz / norm
    hu = (half * (ex * ux[..., None] + ez * uz[..., None]).abs()).sum(-1)
    hw = (half * (ez * ux[..., None] - ex * uz[..., None]).abs()).sum(-1)
    return center[..., i], center[..., j], ux, uz, hu, hw


def rectangle_distance(a: tuple[torch.Tensor, ...], b: tuple[torch.Tensor, ...]) -> torch.Tensor:
    """Signed distance (m) of rectangles ``a`` and ``b``, each ``(cx, cz, ux, uz, hu, hw)``
    (broadcast shapes; see :func:`plane_rectangles`): the exact distance when they are apart,
    minus the smallest translation that separates them when they overlap (the best of the four
    separating axes)."""
    cax, caz, uax, uaz, hua, hwa = a
    cbx, cbz, ubx, ubz, hub, hwb = b
    dx, dz = cbx - cax, cbz - caz
    C = uax * ubx + uaz * ubz  # ua.ub = wa.wb
    S = uax * ubz - uaz * ubx  # wa.ub = -(ua.wb)
    aC, aS = C.abs(), S.abs()
    d_ua, d_wa = dx * uax + dz * uaz, dz * uax - dx * uaz  # d in A's frame
    d_ub, d_wb = dx * ubx + dz * ubz, dz * ubx - dx * ubz  # d in B's frame
    gap = torch.stack([d_ua.abs() - hua - hub * aC - hwb * aS, d_wa.abs() - hwa - hub * aS - hwb * aC,
                       d_ub.abs() - hub - hua * aC - hwa * aS, d_wb.abs() - hwb - hua * aS - hwa * aC]).amax(0)

    def corners_to(px, pz, hu, hw, cu, sw_, hu2, hw2):
        # corners p +- hu (cu) +- hw (sw_) of one rectangle in the other's frame, to that one
        best = None
        for su in (-1.0, 1.0):
            for sw in (-1.0, 1.0):
                x = (px + su * hu * cu[0] + sw * hw * sw_[0]).abs() - hu2
                z = (pz + su * hu * cu[1] + sw * hw * sw_[1]).abs() - hw2
                dist = torch.sqrt(x.clamp_min(0.0) ** 2 + z.clamp_min(0.0) ** 2 + 1e-18)
                best = dist if best is None else torch.minimum(best, dist)
        return best

    # A's corners in B's frame: centre -d, ua = (C, -S), wa = (S, C); B's in A's: d, ub = (C, S), wb = (-S, C)
    apart = torch.minimum(corners_to(-d_ub, -d_wb, hua, hwa, (C, -S), (S, C), hub, hwb),
                          corners_to(d_ua, d_wa, hub, hwb, (C, S), (-S, C), hua, hwa))
    return torch.where(gap > 0, apart, gap)


def in_plane_axis(robot: RobotModel, sections: list[dict]) -> np.ndarray:
    """Per section, the local axis that stays in the task plane in every configuration."""
    probe = robot.random_configurations(256, np.random.default_rng(0))
    R = robot.link_matrices(probe)[..., :3, :3]
    axes = []
    for s in sections:
        world = R[:, s["link"]] @ s["axes3"].T  # (256, 3, 3): local axes as columns
        norms = np.linalg.norm(world[:, list(robot.task_axes), :], axis=1)  # (256, 3)
        score = norms.min(axis=0) * (s["half3"] > 0)
        axes.append(int(np.argmax(score)))
    return np.array(axes)


def box_rectangle(box: Box, task_axes: Sequence[int] = PLANE_AXES) -> np.ndarray:
    """The task-plane rectangle ``[cx, cz, ux, uz, hu, hw]`` (float64, m) of one box, its local
    x axis projected as ``u``: :func:`plane_rectangles` in numpy (the same numbers, without
    torch's per-call cost)."""
    i, j = task_axes
    R = box.rotation  # rpy_to_matrix(box.rpy), computed once per box
    half = np.asarray(box.size, float) / 2
    ex, ez = R[i], R[j]
    ux, uz = ex[0], ez[0]
    norm = math.sqrt(ux * ux + uz * uz + _PLANE_EPS)
    ux, uz = ux / norm, uz / norm
    hu = hw = 0.0
    for k in range(3):  # in axis order, as torch sums three terms
        hu += half[k] * abs(ex[k] * ux + ez[k] * uz)
        hw += half[k] * abs(ez[k] * ux - ex[k] * uz)
    return np.array([box.center[i], box.center[j], ux, uz, hu, hw])


def unreadable(obstacles: Sequence, slots: int) -> str:
    """Why a ``"box-local"`` view of ``slots`` slots cannot hold ``obstacles`` (empty when it
    can): it reads boxes only, at most ``slots`` of them."""
    for i, o in enumerate(obstacles):
        if not isinstance(o, Box):
            return f"obstacle {i} is a {type(o).__name__}, and the box-local view reads boxes only"
    if len(obstacles) > slots:
        return f"{len(obstacles)} boxes, and the box-local view reads at most {slots}"
    return ""


def obstacle_rows(obstacles: Sequence[Box], slots: int) -> np.ndarray:
    """The ``(slots * SLOT,)`` float32 obstacle part of a ``"box-local"`` embedding: each box's
    rectangle (:func:`box_rectangle`) and 1.0, then zeros. Raises ValueError (the reason of
    :func:`unreadable`) for an obstacle that is not a :class:`Box` or for more than ``slots``
    boxes."""
    obstacles = list(obstacles)
    problem = unreadable(obstacles, slots)
    if problem:
        raise ValueError(problem)
    out = np.zeros((slots, SLOT), np.float32)
    for m, b in enumerate(obstacles):
        out[m, :6] = box_rectangle(b)
        out[m, 6] = 1.0
    return out.ravel()


def _scale(d, lo: float, hi: float):
    return 2.0 * (d.clip(lo, hi) - lo) / (hi - lo) - 1.0


def section_arrays(robot: RobotModel, sections: list[dict]) -> tuple[np.ndarray, ...]:
    """The compiled kernels' view of ``sections`` (:func:`hybridmp.image_features.primitive_sections`):
    ``(links (S,) int64, sec_t (S, 3), sec_axes (S, 3, 3), sec_half (S, 3), sec_axis (S,) int64)``
    (float64, C-contiguous; ``sec_axis``: :func:`in_plane_axis`)."""
    f = lambda x, dt=np.float64: np.ascontiguousarray(np.array(x), dt)  # noqa: E731
    return (f([s["link"] for s in sections], np.int64), f(np.stack([s["t"] for s in sections])),
            f(np.stack([s["axes3"] for s in sections])), f(np.stack([s["half3"] for s in sections])),
            f(in_plane_axis(robot, sections), np.int64))


def section_pairs(sections: list[dict], self_pairs) -> list[tuple[int, int]]:
    """The primitive index pairs ``self_pairs`` (:attr:`hybridmp.collision.CollisionWorld.self_pairs`)
    as index pairs into ``sections``, leaving out pairs with a primitive that has no section
    (a mesh)."""
    by_index = {s["index"]: k for k, s in enumerate(sections)}
    return [(by_index[a], by_index[b]) for a, b in self_pairs if a in by_index and b in by_index]


def _sections(robot: RobotModel) -> tuple[list[dict], np.ndarray]:
    if tuple(robot.task_axes) != PLANE_AXES:
        raise ValueError(f"the box-local view lives in the image's x-z plane; robot {robot.name!r} plans in "
                         f"axes {tuple(robot.task_axes)}")
    sections = primitive_sections(robot, moving_only=True)
    if not sections:
        raise ValueError(f"robot {robot.name!r} has no moving box, cylinder or sphere primitives")
    return sections, in_plane_axis(robot, sections)


# ---------------------------------------------------------------------------------- torch
class ArmBoxMinima(nn.Module):
    """``(N, dof)`` joints and rows holding ``(slots, SLOT)`` obstacle slots -> ``(N, P)``
    scaled minima, one per moving primitive of ``robot`` (the order of
    :func:`hybridmp.image_features.primitive_sections`, as the field minima), differentiable in
    the joints; in the joints' dtype."""

    def __init__(self, robot: RobotModel) -> None:
        super().__init__()
        from .torch_kinematics import TorchKinematics

        sections, axis = _sections(robot)
        f = lambda x, dt=torch.float32: torch.as_tensor(np.array(x), dtype=dt)  # noqa: E731
        self.kinematics = TorchKinematics(robot, dtype=torch.float32)
        self.register_buffer("sec_link", f([s["link"] for s in sections], torch.long), persistent=False)
        self.register_buffer("sec_t", f(np.stack([s["t"] for s in sections])), persistent=False)
        self.register_buffer("sec_axes", f(np.stack([s["axes3"] for s in sections])), persistent=False)
        self.register_buffer("sec_half", f(np.stack([s["half3"] for s in sections])), persistent=False)
        self.register_buffer("sec_axis", f(axis, torch.long), persistent=False)
        self.n_primitives = len(sections)
        self.robot = robot
        """The robot (for :class:`ArmBoxMinimaNumpy` copies of this module)."""

    def rectangles(self, joints: torch.Tensor) -> tuple[torch.Tensor, ...]:
        """Each moving primitive's rectangle at ``joints`` ``(N, dof)``: ``(cx, cz, ux, uz, hu,
        hw)``, each ``(N, P)``."""
        T = self.kinematics.transforms(joints)  # (N, L, 3, 4)
        Tl = T[:, self.sec_link]
        dt = joints.dtype
        R = Tl[..., :3] @ self.sec_axes.transpose(-1, -2).to(dt)
        center = (Tl[..., :3] @ self.sec_t.to(dt)[..., None])[..., 0] + Tl[..., 3]
        half = self.sec_half.to(dt).expand(len(joints), -1, -1)
        return plane_rectangles(R, center, half, self.sec_axis.expand(len(joints), -1), PLANE_AXES)

    def distances(self, joints: torch.Tensor, slots: torch.Tensor) -> torch.Tensor:
        """Signed distances (m) ``(N, P)``: each primitive to its nearest box of ``slots``
        ``(N, K, SLOT)`` (:data:`ABSENT` without boxes)."""
        arm = tuple(x[:, :, None] for x in self.rectangles(joints))  # (N, P, 1)
        s = slots.to(joints.dtype)
        boxes = tuple(s[:, None, :, k] for k in range(6))  # (N, 1, K)
        d = rectangle_distance(arm, boxes)  # (N, P, K)
        present = (s[:, None, :, 6] > 0.5).expand_as(d)
        d = torch.where(present, d, torch.full_like(d, ABSENT))
        return d.amin(-1) if d.shape[-1] else torch.full(d.shape[:2], ABSENT, dtype=d.dtype, device=d.device)

    def forward(self, joints: torch.Tensor, rows: torch.Tensor, *, shape: tuple[int, int],
                column: int = 0) -> torch.Tensor:
        """``rows`` ``(N, >= column + K * SLOT)`` holding each row's obstacle slots from
        ``column`` on; ``shape`` ``(K, SLOT)``."""
        K, width = shape
        slots = rows[:, column: column + K * width].reshape(len(rows), K, width)
        return _scale(self.distances(joints, slots), *LOCAL_CLIP)


# ---------------------------------------------------------------------------------- compiled
@njit(cache=True, error_model="numpy")
def _box_minima_into(q, ft, it, T, M, R, t, links, sec_t, sec_axes, sec_half, sec_axis, slots, K, ti, tj, lo, hi,
                     rect, out):  # pragma: no cover - compiled
    """The scaled box minima ``out`` ``(P,)`` at joints ``q``: each primitive's distance to its
    nearest present slot (:func:`hybridmp.box_kernels.box_distances_into`, the link frames into
    ``T``), clipped and scaled."""
    box_distances_into(q, ft, it, T, M, R, t, links, sec_t, sec_axes, sec_half, sec_axis, slots, K, ti, tj, rect, out)
    for p in range(links.shape[0]):
        best = out[p]
        out[p] = 2.0 * (min(max(best, lo), hi) - lo) / (hi - lo) - 1.0


@njit(cache=True)
def _box_minima_rows(Q, ft, it, links, sec_t, sec_axes, sec_half, sec_axis, rows, K, ti, tj, lo,
                     hi):  # pragma: no cover - compiled
    L, NP = it[H_LINKS], it[H_PRIMS]
    T, M = np.empty((L, 4, 4)), np.empty((4, 4))
    R, t = np.empty((NP, 3, 3)), np.empty((NP, 3))
    rect = np.empty(6)
    out = np.empty((Q.shape[0], links.shape[0]))
    for r in range(Q.shape[0]):
        _box_minima_into(Q[r], ft, it, T, M, R, t, links, sec_t, sec_axes, sec_half, sec_axis, rows[r], K, ti, tj,
                         lo, hi, rect, out[r])
    return out


@njit(cache=True)
def _advance_boxes(path, t0, n, fixed, offset, scale, weights, biases, shapes, width, lower, upper, step_size,
                   ft, it, links, sec_t, sec_axes, sec_half, sec_axis, slots, K, ti, tj, lo,
                   hi, base, ee, ee_off, goal, reach2, shield, memory):  # pragma: no cover - compiled
    """:func:`hybridmp.numba_mlp.advance` for a ``"box-local"`` actor: the input row of each
    step is ``[scaled joints (float32-rounded), fixed (scaled goal, grid view), box minima]``;
    stops early at goal candidates as :func:`hybridmp.arm_features._advance_local`."""
    dof = path.shape[1]
    nf = fixed.shape[0]
    P = links.shape[0]
    x = np.empty(dof + nf + P)
    for j in range(nf):
        x[dof + j] = fixed[j]
    L, NP = it[H_LINKS], it[H_PRIMS]
    T, M = np.empty((L, 4, 4)), np.empty((4, 4))
    R, tt = np.empty((NP, 3, 3)), np.empty((NP, 3))
    rect = np.empty(6)
    q32 = np.empty(dof)
    d = np.empty(dof)
    h0 = np.empty(width)
    h1 = np.empty(width)
    work = shield_scratch(shield, dof)
    for s in range(t0, t0 + n):
        for j in range(dof):
            q32[j] = np.float64(np.float32(path[s, j]))
            x[j] = (q32[j] - offset[j]) / scale[j]
        _box_minima_into(q32, ft, it, T, M, R, tt, links, sec_t, sec_axes, sec_half, sec_axis, slots, K, ti, tj,
                         lo, hi, rect, x[dof + nf:])
        if s > t0 and _near_goal(T, ee, ee_off, goal, ti, tj, reach2):
            return s
        _forward_row(x, weights, biases, shapes, h0, h1, d, dof, P, base)
        blend_into(d, memory)
        shield_into(path[s], d, step_size, lower, upper, shield, work)
        remember_into(d, memory)
        for j in range(dof):
            v = path[s, j] + step_size * d[j]
            path[s + 1, j] = min(max(v, lower[j]), upper[j])
    return t0 + n


class ArmBoxMinimaNumpy:
    """:class:`ArmBoxMinima` for the planner (float64, compiled with numba): call with joints
    ``(N, dof)`` and obstacle slot rows ``(N, K * SLOT)`` of shape ``(K, SLOT)``. Rows are
    computed one at a time (a row's minima do not depend on its batch)."""

    def __init__(self, robot: RobotModel) -> None:
        from .collision import CollisionWorld

        sections, _ = _sections(robot)
        self.robot = robot
        self.links, self.sec_t, self.sec_axes, self.sec_half, self.sec_axis = section_arrays(robot, sections)
        self.n_primitives = len(sections)
        table = CollisionWorld(robot, backend="compiled").pair_table
        self.ft, self.it = table.ft, table.it

    def _geometry(self):
        return (self.ft, self.it, self.links, self.sec_t, self.sec_axes, self.sec_half, self.sec_axis)

    def __call__(self, joints: np.ndarray, rows: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
        q = np.ascontiguousarray(np.asarray(joints, float).reshape(-1, self.robot.dof))
        K, width = shape
        if width != SLOT:
            raise ValueError(f"obstacle slots have {SLOT} numbers, got shape {shape}")
        flat = np.ascontiguousarray(np.asarray(rows, float).reshape(len(q), -1)[:, : K * SLOT])
        return _box_minima_rows(q, *self._geometry(), flat, K, *PLANE_AXES, *LOCAL_CLIP)

    def advance(self, mlp, path: np.ndarray, t: int, n: int, fixed: np.ndarray, rows: np.ndarray,
                shape: tuple[int, int], *, offset: np.ndarray, scale: np.ndarray, lower: np.ndarray,
                upper: np.ndarray, step_size: float, base: np.ndarray | None = None,
                stop_near: tuple[np.ndarray, float] | None = None, shield: tuple | None = None,
                memory: np.ndarray | None = None) -> int:
        """Roll ``n`` steps of a ``"box-local"`` actor (``mlp``: its
        :class:`hybridmp.numba_mlp.PackedMLP`) on from ``path[t]`` in place, folded and stopping
        near the goal as :meth:`hybridmp.arm_features.ArmFieldMinimaNumpy.advance` (``shield``,
        ``memory`` too); returns the last state's index."""
        if not (0 <= t and t + n < len(path)):
            raise ValueError(f"steps {t + 1}..{t + n} do not fit a path of {len(path)} points")
        K, _ = shape
        slots = np.ascontiguousarray(np.asarray(rows, np.float64).ravel()[: K * SLOT])
        base = folded_base(mlp, fixed, len(path[0]), self.n_primitives, base)
        return _advance_boxes(path, t, n, fixed, offset, scale, mlp.weights, mlp.biases, mlp.shapes, mlp.width,
                              lower, upper, float(step_size), *self._geometry(), slots, K, *PLANE_AXES, *LOCAL_CLIP,
                              base, *goal_candidates(self.robot, stop_near), NO_SHIELD if shield is None else shield,
                              smoothing_memory(len(path[0])) if memory is None else memory)


__all__ = ["DEFAULT_SLOTS", "SLOT", "ArmBoxMinima", "ArmBoxMinimaNumpy", "box_rectangle", "in_plane_axis",
           "obstacle_rows", "plane_rectangles", "rect_distance_scalar", "rectangle_distance", "section_arrays",
           "section_pairs", "unreadable"]
