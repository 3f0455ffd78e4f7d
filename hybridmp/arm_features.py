"""Features of the arm in a workspace: the signed distance field's minimum over each link.

The ``"sdf-local"`` image view (:class:`hybridmp.networks.NetworkConfig`) gives actor and critic,
besides the workspace's coarse :func:`hybridmp.image_features.sdf_grid_view`, the clearance of
each moving collision primitive at the *current* joints: the minimum of the workspace image's
signed distance field (:func:`hybridmp.image_features.signed_distance_field`) over points covering
the primitive's section by the task plane (:func:`hybridmp.image_features.arm_outline_points`),
clipped to :data:`LOCAL_CLIP` and scaled to ``[-1, 1]``. Unlike a global embedding these numbers
mean the same thing in every workspace ("the wrist is 3 cm from an obstacle"), and they are
differentiable in the joints, so the model-based actor update sees which way clearance grows.

Two implementations of the same numbers:

- :class:`ArmFieldMinima` (torch, differentiable; the trainer's batches and the networks);
- :class:`ArmFieldMinimaNumpy` (float64, compiled with numba, one row at a time; the planner's
  rollouts), and :func:`arm_field_minima` for one field.

Both read the field from the row's embedding (``(H * W,)`` flattened field after the grid view,
see :func:`hybridmp.networks.view_inputs`), so a policy needs nothing but its inputs.
"""

from __future__ import annotations

import numpy as np
import torch
from numba import njit
from torch import nn

from .box_kernels import NO_SHIELD, shield_into, shield_scratch
from .collision_kernels import H_LINKS, H_PRIMS, primitive_poses_into
from .image_features import arm_outline_points, sample_flat
from .numba_mlp import _forward_row, blend_into, folded_base, remember_into, smoothing_memory
from .robot import RobotModel
from .scenarios import IMAGE_X, IMAGE_Z

LOCAL_CLIP = (-0.05, 0.25)
"""Signed distances (m) below and above which the arm's field minima saturate."""

LOCAL_SPACING = 0.02
"""Spacing (m) of the points that cover each primitive's section."""


def _scale(d, lo: float, hi: float):
    return 2.0 * (d.clip(lo, hi) - lo) / (hi - lo) - 1.0


class ArmFieldMinima(nn.Module):
    """``(N, dof)`` joints and ``(N, H, W)`` signed distance fields -> ``(N, P)`` scaled minima,
    one per moving primitive of ``robot`` (differentiable in the joints; in the joints' dtype).

    The outline points are buffers; the forward kinematics is
    :class:`hybridmp.torch_kinematics.TorchKinematics` (its constants non-persistent, rebuilt
    from the robot)."""

    def __init__(self, robot: RobotModel, *, spacing: float = LOCAL_SPACING) -> None:
        super().__init__()
        from .torch_kinematics import TorchKinematics

        links, local, prims = arm_outline_points(robot, spacing=spacing)
        order = np.argsort(links, kind="stable")  # points grouped by link: one product per link
        links, local, prims = links[order], local[order], prims[order]
        self.kinematics = TorchKinematics(robot, dtype=torch.float32)
        self.link_ids = [int(k) for k in np.unique(links)]
        self.link_counts = [int((links == k).sum()) for k in self.link_ids]
        homogeneous = np.concatenate([local, np.ones((len(local), 1))], axis=1).T  # (4, Q)
        self.register_buffer("local", torch.as_tensor(homogeneous, dtype=torch.float32), persistent=False)
        self.register_buffer("prims", torch.as_tensor(prims, dtype=torch.long), persistent=False)
        self.n_primitives = int(prims.max()) + 1
        self.task_axes = list(robot.task_axes)
        self.robot = robot
        """The robot (for :class:`ArmFieldMinimaNumpy` copies of this module)."""

    def points(self, joints: torch.Tensor) -> torch.Tensor:
        """Task-plane points ``(N, Q, 2)`` (m) of the outline at ``joints`` ``(N, dof)``."""
        T = self.kinematics.transforms(joints)[:, :, self.task_axes]  # (N, L, 2, 4)
        local = self.local.to(joints.dtype)
        parts, start = [], 0
        for k, n in zip(self.link_ids, self.link_counts):
            parts.append(T[:, k] @ local[:, start: start + n])  # (N, 2, n)
            start += n
        return torch.cat(parts, dim=2).transpose(1, 2)

    def forward(self, joints: torch.Tensor, fields: torch.Tensor, *, shape: tuple[int, int] | None = None,
                column: int = 0) -> torch.Tensor:
        """``fields`` ``(N, H, W)``; or rows ``(N, >= column + H * W)`` holding each row's
        flattened field from ``column`` on, with ``shape`` ``(H, W)`` (read in place, no copy)."""
        pts = self.points(joints)
        n = len(joints)
        if shape is None:
            shape = tuple(fields.shape[1:])
        rows = torch.arange(n, device=fields.device)[:, None] * fields[0].numel() + column
        values = sample_flat(fields.reshape(-1), rows, pts, shape)  # (N, Q)
        out = torch.full((n, self.n_primitives), float("inf"), dtype=values.dtype, device=values.device)
        out = out.scatter_reduce(1, self.prims.expand(n, -1), values, reduce="amin", include_self=True)
        return _scale(out, *LOCAL_CLIP)


@njit(cache=True)
def _minima_into(q, ft, it, T, M, R, t, links, local, starts, field, H, W, ti, tj, out):  # pragma: no cover
    """The scaled field minima ``out`` ``(P,)`` at joints ``q``: forward kinematics of the
    collision core (:func:`hybridmp.collision_kernels.primitive_poses_into`, its link frames in
    ``T``), then the bilinear field at each outline point, the minimum per primitive, clipped
    and scaled. ``starts`` ``(P + 1,)``: each primitive's first point (points in primitive order)."""
    primitive_poses_into(q, ft, it, T, M, R, t)
    dz = (IMAGE_Z[1] - IMAGE_Z[0]) / H
    dx = (IMAGE_X[1] - IMAGE_X[0]) / W
    lo, hi = LOCAL_CLIP
    for p in range(starts.shape[0] - 1):
        best = np.inf
        for k in range(starts[p], starts[p + 1]):
            Tl = T[links[k]]
            px = Tl[ti, 0] * local[k, 0] + Tl[ti, 1] * local[k, 1] + Tl[ti, 2] * local[k, 2] + Tl[ti, 3]
            pz = Tl[tj, 0] * local[k, 0] + Tl[tj, 1] * local[k, 1] + Tl[tj, 2] * local[k, 2] + Tl[tj, 3]
            col = min(max((px - IMAGE_X[0]) / dx - 0.5, 0.0), W - 1.0)
            row = min(max((IMAGE_Z[1] - pz) / dz - 0.5, 0.0), H - 1.0)
            c0 = min(int(np.floor(col)), W - 2)
            r0 = min(int(np.floor(row)), H - 2)
            fc, fr = col - c0, row - r0
            b = r0 * W + c0
            v = (field[b] * (1 - fc) + field[b + 1] * fc) * (1 - fr) + (field[b + W] * (1 - fc) + field[b + W + 1] * fc) * fr
            if v < best:
                best = v
        out[p] = 2.0 * (min(max(best, lo), hi) - lo) / (hi - lo) - 1.0


@njit(cache=True)
def _minima_rows(Q, ft, it, links, local, starts, fields, H, W, ti, tj):  # pragma: no cover
    L, P = it[H_LINKS], it[H_PRIMS]
    T, M = np.empty((L, 4, 4)), np.empty((4, 4))
    R, t = np.empty((P, 3, 3)), np.empty((P, 3))
    out = np.empty((Q.shape[0], starts.shape[0] - 1))
    for r in range(Q.shape[0]):
        _minima_into(Q[r], ft, it, T, M, R, t, links, local, starts, fields[r], H, W, ti, tj, out[r])
    return out


@njit(cache=True)
def _near_goal(T, ee, ee_off, goal, ti, tj, reach2):  # pragma: no cover - compiled
    """Whether the end-effector point of link frames ``T`` lies within ``sqrt(reach2)`` of ``goal``."""
    if reach2 < 0.0:
        return False
    Te = T[ee]
    px = Te[ti, 0] * ee_off[0] + Te[ti, 1] * ee_off[1] + Te[ti, 2] * ee_off[2] + Te[ti, 3] - goal[0]
    pz = Te[tj, 0] * ee_off[0] + Te[tj, 1] * ee_off[1] + Te[tj, 2] * ee_off[2] + Te[tj, 3] - goal[1]
    return px * px + pz * pz <= reach2


@njit(cache=True)
def _advance_local(path, t0, n, fixed, offset, scale, weights, biases, shapes, width, lower, upper, step_size,
                   ft, it, links, local, starts, field, H, W, ti, tj, base, ee, ee_off, goal,
                   reach2, shield, memory):  # pragma: no cover - compiled
    """:func:`hybridmp.numba_mlp.advance` for an ``"sdf-local"`` actor: the input row of each
    step is ``[scaled joints (float32-rounded), fixed (scaled goal, grid view), field minima]``.
    Stops early (returns ``s < t0 + n``) at the first state ``path[s]``, ``s > t0``, whose
    end-effector point (link ``ee``, offset ``ee_off``, from the forward kinematics the minima
    use) lies within ``sqrt(reach2)`` of the task-plane ``goal``: a candidate the caller tests
    exactly (``reach2 < 0``: never)."""
    dof = path.shape[1]
    nf = fixed.shape[0]
    P = starts.shape[0] - 1
    x = np.empty(dof + nf + P)
    for j in range(nf):
        x[dof + j] = fixed[j]
    L, NP = it[H_LINKS], it[H_PRIMS]
    T, M = np.empty((L, 4, 4)), np.empty((4, 4))
    R, tt = np.empty((NP, 3, 3)), np.empty((NP, 3))
    q32 = np.empty(dof)
    d = np.empty(dof)
    h0 = np.empty(width)
    h1 = np.empty(width)
    work = shield_scratch(shield, dof)
    for s in range(t0, t0 + n):
        for j in range(dof):
            q32[j] = np.float64(np.float32(path[s, j]))
            x[j] = (q32[j] - offset[j]) / scale[j]
        _minima_into(q32, ft, it, T, M, R, tt, links, local, starts, field, H, W, ti, tj, x[dof + nf:])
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


class ArmFieldMinimaNumpy:
    """:class:`ArmFieldMinima` for the planner (float64, compiled with numba): call with joints
    ``(N, dof)`` and flattened fields ``(N, H * W)`` of shape ``field_shape``. Rows are computed
    one at a time, so a row's minima do not depend on its batch (the planner's single and
    batched rollouts give the same paths)."""

    def __init__(self, robot: RobotModel, *, spacing: float = LOCAL_SPACING) -> None:
        from .collision import CollisionWorld

        self.robot = robot
        links, local, prims = arm_outline_points(robot, spacing=spacing)
        order = np.argsort(prims, kind="stable")
        self.links, self.local, self.prims = links[order].astype(np.int64), local[order].astype(np.float64), prims[order]
        self.n_primitives = int(self.prims.max()) + 1
        self.starts = np.searchsorted(self.prims, np.arange(self.n_primitives + 1)).astype(np.int64)
        self.task_axes = [int(a) for a in robot.task_axes]
        table = CollisionWorld(robot, backend="compiled").pair_table
        self.ft, self.it = table.ft, table.it

    def __call__(self, joints: np.ndarray, fields: np.ndarray, field_shape: tuple[int, int]) -> np.ndarray:
        q = np.ascontiguousarray(np.asarray(joints, float).reshape(-1, self.robot.dof))
        H, W = field_shape
        flat = np.ascontiguousarray(np.asarray(fields, float).reshape(len(q), H * W))
        return _minima_rows(q, self.ft, self.it, self.links, self.local, self.starts, flat, H, W, *self.task_axes)

    def advance(self, mlp, path: np.ndarray, t: int, n: int, fixed: np.ndarray, field: np.ndarray,
                field_shape: tuple[int, int], *, offset: np.ndarray, scale: np.ndarray, lower: np.ndarray,
                upper: np.ndarray, step_size: float, base: np.ndarray | None = None,
                stop_near: tuple[np.ndarray, float] | None = None, shield: tuple | None = None,
                memory: np.ndarray | None = None) -> int:
        """Roll ``n`` steps of an ``"sdf-local"`` actor (``mlp``: its
        :class:`hybridmp.numba_mlp.PackedMLP`, folded with ``lead`` the joints and ``tail`` the
        minima) on from ``path[t]`` in place; returns ``t + n``, or with ``stop_near`` =
        ``(goal point (task_dim,), radius)`` the first ``s`` in ``t + 1 .. t + n - 1`` whose
        end-effector point may be within ``radius`` (m) of the goal (the joints rounded to
        float32, as the actor reads them: the caller tests ``path[s]`` exactly). ``base``:
        :func:`hybridmp.numba_mlp.first_base` of ``fixed`` (computed here when None);
        ``shield``, ``memory``: as :func:`hybridmp.numba_mlp.advance`."""
        if not (0 <= t and t + n < len(path)):
            raise ValueError(f"steps {t + 1}..{t + n} do not fit a path of {len(path)} points")
        H, W = field_shape
        base = folded_base(mlp, fixed, len(path[0]), self.n_primitives, base)
        return _advance_local(path, t, n, fixed, offset, scale, mlp.weights, mlp.biases, mlp.shapes, mlp.width,
                              lower, upper, float(step_size), self.ft, self.it, self.links, self.local, self.starts,
                              np.ascontiguousarray(field, np.float64).ravel(), H, W, *self.task_axes, base,
                              *goal_candidates(self.robot, stop_near), NO_SHIELD if shield is None else shield,
                              smoothing_memory(len(path[0])) if memory is None else memory)


GOAL_MARGIN = 1e-6
"""Metres added to the goal radius of the compiled rollouts' early stop: more than the
end-effector error of the float32-rounded joints the kernels' forward kinematics reads, so
every state within the radius is a candidate (each candidate is then tested exactly)."""


def goal_candidates(robot: RobotModel, stop_near) -> tuple:
    """The goal arguments of the compiled local rollouts: ``(ee link, ee offset (3,), goal
    (2,), squared radius)``, the radius grown by :data:`GOAL_MARGIN` (-1: never stop)."""
    if stop_near is None:
        return (0, np.zeros(3), np.zeros(2), -1.0)
    point, radius = stop_near
    reach = float(radius) + GOAL_MARGIN
    return (robot.link_index(robot.ee_link), np.asarray(robot.ee_offset, np.float64),
            np.ascontiguousarray(np.asarray(point, np.float64)[:2]), reach * reach)


def arm_field_minima(robot: RobotModel, joints: np.ndarray, field: np.ndarray) -> np.ndarray:
    """The scaled field minima ``(N, P)`` of ``robot``'s moving primitives at ``joints``
    ``(N, dof)`` in one signed distance field ``field`` ``(H, W)`` (m) (numpy; see the module)."""
    field = np.asarray(field, float)
    q = np.asarray(joints, float).reshape(-1, robot.dof)
    return ArmFieldMinimaNumpy(robot)(q, np.broadcast_to(field.reshape(1, -1), (len(q), field.size)), field.shape)


__all__ = ["LOCAL_CLIP", "LOCAL_SPACING", "ArmFieldMinima", "ArmFieldMinimaNumpy", "arm_field_minima"]
