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
- :func:`arm_field_minima` (numpy, float64; the planner's step-by-step rollout).

Both read the field from the row's embedding (``(H * W,)`` flattened field after the grid view,
see :func:`hybridmp.networks.view_inputs`), so a policy needs nothing but its inputs.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from .image_features import _pixel_size, arm_outline_points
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
            _, H, W = fields.shape
            flat = fields.reshape(n, H * W)
        else:
            (H, W), flat = shape, fields
        values = _bilinear_torch(flat, pts, H, W, column)  # (N, Q)
        out = torch.full((n, self.n_primitives), float("inf"), dtype=values.dtype, device=values.device)
        out = out.scatter_reduce(1, self.prims.expand(n, -1), values, reduce="amin", include_self=True)
        return _scale(out, *LOCAL_CLIP)


def _bilinear_torch(flat: torch.Tensor, pts: torch.Tensor, H: int, W: int, column: int = 0) -> torch.Tensor:
    """Bilinear lookup of row ``i``'s flattened field ``flat[i]`` at its points ``pts[i]``
    (world ``(x, z)``, m); points beyond the image read the border (as
    :func:`hybridmp.image_features.sample_field`)."""
    dz, dx = _pixel_size((H, W))
    col = ((pts[..., 0] - IMAGE_X[0]) / dx - 0.5).clamp(0.0, W - 1.0)
    row = ((IMAGE_Z[1] - pts[..., 1]) / dz - 0.5).clamp(0.0, H - 1.0)
    c0 = col.detach().floor().clamp(max=W - 2).long()
    r0 = row.detach().floor().clamp(max=H - 2).long()
    fc, fr = col - c0, row - r0
    base = r0 * W + c0 + column

    def at(off):
        return flat.gather(1, base + off)

    top = at(0) * (1 - fc) + at(1) * fc
    bottom = at(W) * (1 - fc) + at(W + 1) * fc
    return top * (1 - fr) + bottom * fr


class ArmFieldMinimaNumpy:
    """:class:`ArmFieldMinima` in numpy (float64), for the planner's rollout: call with joints
    ``(N, dof)`` and flattened fields ``(N, H * W)`` of shape ``field_shape``."""

    def __init__(self, robot: RobotModel, *, spacing: float = LOCAL_SPACING) -> None:
        self.robot = robot
        self.links, self.local, self.prims = arm_outline_points(robot, spacing=spacing)
        self.n_primitives = int(self.prims.max()) + 1
        self.task_axes = list(robot.task_axes)
        order = np.argsort(self.prims, kind="stable")
        self._order = order
        self._starts = np.searchsorted(self.prims[order], np.arange(self.n_primitives))

    def __call__(self, joints: np.ndarray, fields: np.ndarray, field_shape: tuple[int, int]) -> np.ndarray:
        q = np.asarray(joints, float).reshape(-1, self.robot.dof)
        T = self.robot.link_matrices(q)[:, self.links][:, :, self.task_axes]  # (N, Q, 2, 4)
        pts = np.einsum("nqij,qj->nqi", T[..., :3], self.local) + T[..., 3]
        H, W = field_shape
        dz, dx = _pixel_size((H, W))
        col = np.clip((pts[..., 0] - IMAGE_X[0]) / dx - 0.5, 0.0, W - 1.0)
        row = np.clip((IMAGE_Z[1] - pts[..., 1]) / dz - 0.5, 0.0, H - 1.0)
        c0 = np.minimum(np.floor(col), W - 2).astype(int)
        r0 = np.minimum(np.floor(row), H - 2).astype(int)
        fc, fr = col - c0, row - r0
        flat = np.asarray(fields, float).reshape(len(q), H * W)
        base = r0 * W + c0
        at = lambda off: np.take_along_axis(flat, base + off, axis=1)
        v = (at(0) * (1 - fc) + at(1) * fc) * (1 - fr) + (at(W) * (1 - fc) + at(W + 1) * fc) * fr
        minima = np.minimum.reduceat(v[:, self._order], self._starts, axis=1)
        return _scale(minima, *LOCAL_CLIP)


def arm_field_minima(robot: RobotModel, joints: np.ndarray, field: np.ndarray) -> np.ndarray:
    """The scaled field minima ``(N, P)`` of ``robot``'s moving primitives at ``joints``
    ``(N, dof)`` in one signed distance field ``field`` ``(H, W)`` (m) (numpy; see the module)."""
    field = np.asarray(field, float)
    q = np.asarray(joints, float).reshape(-1, robot.dof)
    return ArmFieldMinimaNumpy(robot)(q, np.broadcast_to(field.reshape(1, -1), (len(q), field.size)), field.shape)


__all__ = ["LOCAL_CLIP", "LOCAL_SPACING", "ArmFieldMinima", "ArmFieldMinimaNumpy", "arm_field_minima"]
