"""Input features of the DDPG-MP transition model, computed differentiably in torch.

A transition is ``(goal, c_t, a_t)`` (plus the workspace's occupancy image for vision, or the
fixed workspace's image for simple/hard). :class:`TransitionFeatures` maps a batch of them to
one feature row each, differentiable in the action (the actor update differentiates through
the model):

- ``base``: goal, joints, scaled action, truncated next joints ``clip(c_t + a_t)``, truncated
  length (the limit penalty's argument).
- ``fk``: link origins and three points per moving primitive (centre, both ends of its longest
  axis) at the next joints, the end-effector offset to the goal, its norm and a smooth step
  ``tanh((norm - goal_tolerance) / sharpness)`` (the goal class is a sharp threshold on it).
- ``field`` (needs the workspace's signed distance field): the field's minimum over points
  covering each moving primitive and over the whole arm (also as a smooth step at 0), at the next
  and the mid-step joints.
- ``self``: for every primitive pair the collision world tests for self-collision, the signed
  distance between the two primitives' rectangles in the task plane (exact when separated,
  minus the penetration depth when overlapping), their minimum and a smooth step of it at 0, at
  the next and the mid-step joints.

How it is fast (a batch of 512, forward and backward, in ~9 ms on one core of a slow 2-core
CPU instead of ~230-370 for the first version; ``python benchmarks/features.py``): everything runs in the module's dtype (float32) with the batch as the last axis, so
each operation works on contiguous rows of configurations. Forward kinematics runs once for the
next and the mid-step joints stacked into one batch (:class:`hybridmp.torch_kinematics.TorchKinematics`);
points on the links are products of the task-plane rows of the link transforms with fixed
weights. The field's minimum over each primitive's outline points is found without autograd
(on a CPU a compiled kernel, :func:`training.feature_kernels.outline_argmin`; elsewhere
``grid_sample`` over all points at once) and only the lowest point is evaluated again with
autograd; the self distances' values come without autograd too, with their gradient written
out (the gradient of a minimum is the gradient at its argmin: the same values, the same first
derivatives; :mod:`training.feature_geometry`), on a CPU as compiled, vectorised kernels
(:mod:`training.feature_kernels`). Second
derivatives of the self distances are refused.
"""

from __future__ import annotations

import itertools

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from hybridmp.collision import CollisionWorld
from hybridmp.image_features import (
    _pixel_size,
    arm_outline_points,
    primitive_sections,
    sample_field,
)
from hybridmp.robot import RobotModel
from hybridmp.scenarios import IMAGE_X, IMAGE_Z
from hybridmp.torch_kinematics import TorchKinematics

from . import feature_kernels
from .feature_geometry import (
    _CORNER_SIGNS,
    _axis_points,
    _CompiledSelfDistance,
    _point_weights,
    _rectangles,
    _segment_argmin,
    _SelfDistance,
)

_FIELD_BLOCK = 4096  # configurations per grid_sample call (bounds the no-grad pass's memory)


class TransitionFeatures(nn.Module):
    """Feature rows ``(N, n_out)`` of transitions; see the module docstring for the groups.

    Computations run in the dtype of the module's buffers (float32 unless moved with ``.to``),
    with the batch as the last axis internally; every constant, index tensors included, is a
    non-persistent buffer, so ``.to(device)`` moves them all and the state dict holds none.

    On a CPU the self distances (float64 inside) and the field's search for the lowest outline
    point (float32) run as compiled kernels (:mod:`training.feature_kernels`; their numpy
    constants are float64 copies made here); ``compiled=False``, or tensors on another device,
    take the torch path. Both give the same features to float precision (the field's search can
    pick another of two outline points whose values tie to float precision).
    """

    def __init__(self, robot: RobotModel, *, fk: bool = True, field: bool = False, self_distance: bool = False,
                 spacing: float = 0.01, sharpness: float = 0.002, goal_tolerance: float = 0.04,
                 compiled: bool = True) -> None:
        super().__init__()
        if not sharpness > 0:
            raise ValueError(f"sharpness must be > 0, got {sharpness}")
        self.robot = robot
        self.compiled = compiled
        self.sharpness, self.goal_tolerance = sharpness, goal_tolerance
        self.fk, self.field, self.self_distance = fk, field, self_distance
        dof, k = robot.dof, robot.task_dim
        if k != 2:
            raise ValueError(f"transition features need a planar task space (task_dim 2), got {robot.task_axes}")
        self.axes = list(robot.task_axes)
        L = len(robot.link_names)
        self.kinematics = TorchKinematics(robot, dtype=torch.float32)
        self._buffer("lower", robot.lower)
        self._buffer("upper", robot.upper)
        self._buffer("_task_rows", self.axes, torch.long)
        n = k + 3 * dof + 1
        if fk:
            links, local = _axis_points(robot)
            ee = robot.link_index(robot.ee_link)
            # points: every link origin, the primitives' axis points, the end-effector point
            pts_links = np.concatenate([np.arange(L), links, [ee]])
            pts_local = np.concatenate([np.zeros((L, 3)), local.reshape(-1, 3), robot.ee_offset[None]])
            W = _point_weights(L, pts_links, pts_local)  # (P, 4 L)
            # rows (point, task axis), columns (link, task axis, column): one product with the
            # task-plane rows of the transforms (L, 2, 4, N) flattened to (8 L, N)
            W2 = np.einsum("plj,ik->pilkj", W.reshape(-1, L, 4), np.eye(2)).reshape(2 * len(W), 8 * L)
            self._buffer("_fk_weights", W2)
            n += k * L + k * len(links) + k + 2
        if field:
            links, local, prim = arm_outline_points(robot, spacing=spacing)
            order = np.argsort(prim, kind="stable")  # each primitive's points contiguous
            links, local, prim = links[order], local[order], prim[order]
            self.n_prims = int(prim.max()) + 1
            bounds = np.searchsorted(prim, np.arange(self.n_prims + 1))
            self._field_segments = [(int(a), int(b)) for a, b in itertools.pairwise(bounds)]
            W = _point_weights(L, links, local)  # (P, 4 L)
            # block-interleaved copy for batch-first grids: (link, column, axis) -> (point, axis)
            W2 = np.einsum("pk,ij->kipj", W, np.eye(2)).reshape(8 * L, 2 * len(W))
            self._buffer("_field_weights_rows", W2)
            self._buffer("_field_local_h", np.c_[local, np.ones(len(local))].T)  # (4, P): homogeneous
            self._buffer("_field_prim_links", [links[a] for a, _ in self._field_segments], torch.long)
            # numpy constants of the compiled search (the points in float64; it rounds them to float32)
            self._np_outline = (local.astype(np.float64), links.astype(np.int64), bounds.astype(np.int64))
            cuts = np.flatnonzero(np.diff(links)) + 1  # runs of points on one link
            self._field_runs = [(int(a), int(b), int(links[a])) for a, b in
                                zip(np.r_[0, cuts], np.r_[cuts, len(links)])]
            n += 2 * (self.n_prims + 2)
        if self_distance:
            n += self._init_self_pairs()
        self.n_out = n

    def _buffer(self, name: str, value, dtype: torch.dtype = torch.float32) -> None:
        self.register_buffer(name, torch.tensor(np.array(value), dtype=dtype), persistent=False)

    def _init_self_pairs(self) -> int:
        robot = self.robot
        sections = primitive_sections(robot, moving_only=False)
        by_index = {s["index"]: j for j, s in enumerate(sections)}
        pairs = [(by_index[a], by_index[b]) for a, b in CollisionWorld(robot).self_pairs
                 if a in by_index and b in by_index]
        if not pairs:
            self.self_distance = False
            return 0
        # rows (section, [centre, local axis 0-2], task axis), columns as the task-plane rows of
        # the transforms (L, 2, 4) flattened: the centre is R t + t_link, an axis R a (no t_link)
        L = len(robot.link_names)
        W = np.zeros((len(sections), 4, 2, L, 2, 4))
        for j, sec in enumerate(sections):
            rows = np.concatenate([np.append(sec["t"], 1.0)[None], np.c_[sec["axes3"], np.zeros(3)]])  # (4, 4)
            for i in range(2):
                W[j, :, i, sec["link"], i, :] = rows
        self._buffer("_rect_weights", W.reshape(len(sections) * 8, L * 8))
        self._buffer("_box_half", np.stack([s["half3"] for s in sections]))  # (S, 3)
        # numpy constants of the compiled kernel (not tensors: .to() leaves them, float64)
        self._np_sections = (np.array([sec["link"] for sec in sections], np.int64),
                             np.stack([sec["t"] for sec in sections]).astype(np.float64),
                             np.stack([sec["axes3"] for sec in sections]).astype(np.float64),
                             np.stack([sec["half3"] for sec in sections]).astype(np.float64),
                             np.array([a for a, _ in pairs], np.int64), np.array([b for _, b in pairs], np.int64))
        self._buffer("_pair_a", [a for a, _ in pairs], torch.long)
        self._buffer("_pair_b", [b for _, b in pairs], torch.long)
        # per corner index 0-7 (see _pair_cases): whether it is B's, its signs along u and v
        self._buffer("_corner_cases", [[0] * 4 + [1] * 4, [s for s, _ in _CORNER_SIGNS] * 2,
                                       [s for _, s in _CORNER_SIGNS] * 2])
        self._buffer("_axis_cases", [[0, 0, 1, 1], [1, 0, 1, 0]])  # per separating axis 0-3: B's, u
        self.n_pairs = len(pairs)
        return 2 * (self.n_pairs + 2)

    def _sharp(self, d: torch.Tensor) -> torch.Tensor:
        """``tanh(d / sharpness)``: a smooth step at a class boundary (contact, goal radius),
        which a small MLP cannot carve out of a raw distance scaled by its spread."""
        return torch.tanh(d / self.sharpness)

    def _use_kernels(self, t: torch.Tensor) -> bool:
        """Whether the compiled kernels serve tensors like ``t`` (CPU, with values)."""
        return self.compiled and t.device.type == "cpu"

    # ------------------------------------------------------------------ kinematics
    @property
    def dtype(self) -> torch.dtype:
        """The dtype the features are computed in (that of the module's buffers)."""
        return self.lower.dtype

    def task_transforms(self, q_t: torch.Tensor) -> torch.Tensor:
        """Task-plane rows of the link transforms, batch last: ``(L, 2, 4, C)`` (``[R | t]``, m)
        at joints ``q_t`` ``(dof, C)`` (rad), in the module's dtype."""
        T = self.kinematics.transforms_batch_last(q_t.to(self.dtype))
        return T.index_select(1, self._task_rows)

    def _frames(self, q: torch.Tensor, frames: torch.Tensor | None) -> torch.Tensor:
        """Batch-last task-plane transforms at ``q`` ``(N, dof)``, or from ``frames`` ``(N, L, 3, 4)``."""
        if frames is None:
            return self.task_transforms(q.T)
        return frames.to(self.dtype).permute(1, 2, 3, 0).index_select(1, self._task_rows)

    # ------------------------------------------------------------------ field group
    @staticmethod
    def _grid_affine(shape: torch.Size) -> tuple[tuple[float, float], tuple[float, float]]:
        """Scale and offset per task axis mapping world ``(x, z)`` (m) to ``grid_sample``'s
        normalised ``(column, row)`` coordinates (align_corners: -1 and 1 are the border pixels'
        centres) for fields of ``shape`` ``(K, H, W)``."""
        H, W = shape[-2:]
        dz, dx = _pixel_size((H, W))
        # column = (x - x0) / dx - 0.5 and row = (z1 - z) / dz - 0.5, then 2 * (.) / (size - 1) - 1
        sx, sz = 2.0 / (dx * (W - 1)), -2.0 / (dz * (H - 1))
        bx = 2.0 * (-IMAGE_X[0] / dx - 0.5) / (W - 1) - 1.0
        bz = 2.0 * (IMAGE_Z[1] / dz - 0.5) / (H - 1) - 1.0
        return (sx, sz), (bx, bz)

    def _outline_argmin(self, Tt: torch.Tensor, fields: torch.Tensor, index: torch.Tensor, group: int,
                        images: torch.Tensor | None = None) -> torch.Tensor:
        """Without autograd: for each configuration and moving primitive, the outline point where
        the field is lowest. ``Tt`` ``(L, 2, 4, C)`` for ``C = B * group`` configurations (row
        ``b`` of ``index`` ``(B,)`` owns configurations ``b * group ... b * group + group - 1``;
        ``images``: each row's field ``(B, 1, H, W)`` if already gathered). Returns indices
        ``(n_prims, C)`` into the outline points."""
        C, P = Tt.shape[-1], self._field_local_h.shape[1]
        if self._use_kernels(Tt) and fields.numel() < 2**31 - 1:  # (the kernel's flat indices are int32)
            if fields.shape[0] == 1:  # one field: every configuration reads it, as on the torch path
                rows = torch.zeros(C, dtype=torch.long)
            else:  # the kernel does not check its indices: out of range would read outside the fields
                rows = (index.repeat_interleave(group) if group > 1 else index).long()
                if len(rows) != C:
                    raise IndexError(f"expected a field index for each of the {C // group} rows, got {len(index)}")
                if C and (rows.min() < 0 or rows.max() >= fields.shape[0]):
                    raise IndexError(f"field indices must lie in [0, {fields.shape[0]}) (one per field), got "
                                     f"[{int(rows.min())}, {int(rows.max())}]")
            dz, dx = _pixel_size(tuple(fields.shape[-2:]))
            found = feature_kernels.outline_argmin(Tt.contiguous().numpy(),
                                                   fields.detach().to(torch.float32).contiguous().numpy(),
                                                   rows.numpy(), *self._np_outline, IMAGE_X[0], IMAGE_Z[1], dx, dz)
            return torch.from_numpy(found).long()
        (sx, sz), (bx, bz) = self._grid_affine(fields.shape)
        X = Tt * Tt.new_tensor([sx, sz])[None, :, None, None]  # world -> normalised grid coordinates
        X[:, :, 3] += Tt.new_tensor([bx, bz])[None, :, None]  # (every point has weight 1 on its link's t)
        best = []
        if fields.shape[0] == 1:  # one image: every configuration a column of one grid (P, C, 2)
            X = X.permute(0, 2, 3, 1).contiguous()  # (L, 4, C, 2)
            image = fields[:, None].to(self.dtype)
            for c0 in range(0, C, _FIELD_BLOCK):
                c1 = min(c0 + _FIELD_BLOCK, C)
                grid = Tt.new_empty(P, c1 - c0, 2)
                for a, b, link in self._field_runs:  # points of one link: (n, 4) @ (4, (c, axis))
                    torch.mm(self._field_local_h[:, a:b].T, X[link, :, c0:c1].reshape(4, -1), out=grid[a:b].view(b - a, -1))
                d = F.grid_sample(image, grid[None], mode="bilinear", padding_mode="border", align_corners=True)[0, 0]
                best.append(_segment_argmin(d, self._field_segments))  # d: (P, c)
        else:  # each row's own image: rows are grid_sample's batch, grids (B, group, P, 2)
            X = X.permute(3, 0, 2, 1).reshape(C, -1)  # (C, (link, column, axis))
            rows = max(_FIELD_BLOCK // group, 1)
            for r0 in range(0, C // group, rows):
                r1 = min(r0 + rows, C // group)
                grid = (X[r0 * group:r1 * group] @ self._field_weights_rows).view(r1 - r0, group, P, 2)
                rows_images = (images[r0:r1] if images is not None
                               else fields.index_select(0, index[r0:r1])[:, None].to(self.dtype))
                d = F.grid_sample(rows_images, grid, mode="bilinear", padding_mode="border", align_corners=True)
                d = d.view(-1, P)  # (c, P)
                best.append(torch.stack([d[:, a:b].min(dim=1).indices + a for a, b in self._field_segments]))
        return torch.cat(best, dim=1) if len(best) > 1 else best[0]

    def _field_minima(self, Tt: torch.Tensor, fields: torch.Tensor, index: torch.Tensor, group: int) -> torch.Tensor:
        """Batch-last :meth:`field_minima`: ``(n_prims + 1, C)`` from ``Tt`` ``(L, 2, 4, C)``
        (``group`` configurations per row of ``index`` ``(B,)``)."""
        one_field = fields.shape[0] == 1
        B = Tt.shape[-1] // group
        # each row's own field, gathered once for both lookups (unless that is many rows)
        images = fields.index_select(0, index)[:, None].to(self.dtype) if not one_field and B * group <= _FIELD_BLOCK else None
        with torch.no_grad():
            best = self._outline_argmin(Tt.detach(), fields, index, group, images)  # (n_prims, C)
        local = self._field_local_h[:, best].transpose(0, 1)  # (n_prims, 4, C): homogeneous
        Tp = Tt.index_select(0, self._field_prim_links)  # (n_prims, 2, 4, C)
        pts = (Tp * local[:, None]).sum(2)  # (n_prims, 2, C)
        if one_field or images is not None:  # the same bilinear lookup as sample_field, as one op
            (sx, sz), (bx, bz) = self._grid_affine(fields.shape)
            grid = pts * pts.new_tensor([sx, sz])[:, None] + pts.new_tensor([bx, bz])[:, None]
            if one_field:
                per = F.grid_sample(fields[:, None].to(self.dtype), grid.transpose(1, 2)[None], mode="bilinear",
                                    padding_mode="border", align_corners=True)[0, 0]  # (n_prims, C)
            else:
                grid = grid.view(len(grid), 2, B, group).permute(2, 3, 0, 1)  # (B, group, n_prims, 2)
                per = F.grid_sample(images, grid, mode="bilinear", padding_mode="border",
                                    align_corners=True).view(B * group, -1).T  # (n_prims, C)
        else:
            rows = index.repeat_interleave(group) if group > 1 else index
            per = sample_field(fields, rows, pts.permute(2, 0, 1)).T.to(self.dtype)  # (n_prims, C)
        return torch.cat([per, per.amin(dim=0, keepdim=True)])

    def field_minima(self, q: torch.Tensor, fields: torch.Tensor, index: torch.Tensor,
                     frames: torch.Tensor | None = None) -> torch.Tensor:
        """Per-primitive and overall minimum ``(N, n_prims + 1)`` (m) of the signed distance
        field over the arm at joints ``q`` ``(N, dof)``; ``fields`` ``(K, H, W)``, ``index`` ``(N,)``
        (``frames``: the link transforms at ``q`` ``(N, L, 3, 4)`` if already computed)."""
        return self._field_minima(self._frames(q, frames), fields, index.to(self._task_rows.device), 1).T

    # ------------------------------------------------------------------ self group
    def _boxes(self, Tt: torch.Tensor) -> torch.Tensor:
        """Centre and task-plane projections of the 3 local axes of every section ``(S, 4, 2, C)``
        (m) from ``Tt`` ``(L, 2, 4, C)``: one product with fixed weights (see ``__init__``)."""
        L, C = Tt.shape[0], Tt.shape[-1]
        return (self._rect_weights @ Tt.reshape(8 * L, C)).view(-1, 4, 2, C)

    def rectangles(self, q: torch.Tensor, frames: torch.Tensor | None = None
                   ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Each primitive's projection on the task plane as a rectangle at ``q``: centres
        ``(N, S, 2)``, unit axes ``(N, S, 2, 2)`` and half extents ``(N, S, 2)`` (m). Exact for
        boxes with one axis in the plane (every WidowX primitive: a section for the links the
        pitch joints move, the roll-turned box of the last link); a bounding rectangle otherwise."""
        r = _rectangles(self._boxes(self._frames(q, frames)), self._box_half)[0].permute(2, 1, 0)  # (N, S, 6)
        u = r[..., 2:4]
        return r[..., 0:2], torch.stack([u, torch.stack([-u[..., 1], u[..., 0]], dim=-1)], dim=2), r[..., 4:6]

    def _self_distances(self, Tt: torch.Tensor) -> torch.Tensor:
        """Batch-last :meth:`self_distances`: ``(n_pairs, C)`` from ``Tt`` ``(L, 2, 4, C)``."""
        if self._use_kernels(Tt):
            return _CompiledSelfDistance.apply(Tt, self._np_sections)
        return _SelfDistance.apply(self._boxes(Tt), self._box_half, self._pair_a, self._pair_b,
                                   self._corner_cases, self._axis_cases)

    def self_distances(self, q: torch.Tensor, frames: torch.Tensor | None = None) -> torch.Tensor:
        """Signed distances ``(N, n_pairs)`` (m) between the plane projections of the
        self-collision pairs at ``q``: the exact distance when separated (closest points
        include a corner), minus the penetration depth (separating-axis test) when overlapping
        (``frames``: the link transforms at ``q`` ``(N, L, 3, 4)`` if already computed)."""
        return self._self_distances(self._frames(q, frames)).T

    # ------------------------------------------------------------------ all groups
    def forward(self, goal: torch.Tensor, joints: torch.Tensor, action: torch.Tensor,
                fields: torch.Tensor | None = None, index: torch.Tensor | None = None) -> torch.Tensor:
        """Raw feature rows ``(N, n_out)`` in the module's dtype. ``goal`` ``(N, task_dim)`` m,
        ``joints`` and ``action`` ``(N, dof)`` rad (the scaled step). With field features,
        ``fields`` ``(K, H, W)`` signed distance fields and ``index`` ``(N,)`` the field of each row."""
        if self.field and (fields is None or index is None):
            raise ValueError("field features need the workspaces' fields and each row's index")
        dtype = self.dtype
        goal, joints, action = goal.to(dtype).T, joints.to(dtype).T, action.to(dtype).T  # batch last
        n = goal.shape[1]
        lower, upper = self.lower[:, None], self.upper[:, None]
        raw = joints + action
        nxt = torch.maximum(torch.minimum(raw, upper), lower)
        trunc = torch.linalg.vector_norm(raw - nxt + 1e-12, dim=0, keepdim=True)
        parts = [goal, joints, action, nxt, trunc]
        if self.fk or self.field or self.self_distance:
            group = 2 if (self.field or self.self_distance) else 1  # both groups also look at the mid-step
            if group == 2:
                mid = torch.maximum(torch.minimum(joints + 0.5 * action, upper), lower)
                q = torch.stack([nxt, mid], dim=2).view(-1, 2 * n)  # (dof, C): (next, mid) per row
            else:
                q = nxt
            Tt = self.task_transforms(q)  # (L, 2, 4, group * N)
        if self.fk:
            L = Tt.shape[0]
            pts = self._fk_weights @ Tt.reshape(8 * L, -1)  # (2 P, group * N): (point, axis)
            if group > 1:
                pts = pts.view(len(pts), n, group).unbind(2)[0]  # the next joints' columns
            origins, axis_pts, ee = pts.split([2 * L, len(pts) - 2 * L - 2, 2])
            off = ee - goal
            dist = torch.linalg.vector_norm(off + 1e-12, dim=0, keepdim=True)
            parts += [origins, axis_pts, off, dist, self._sharp(dist - self.goal_tolerance)]
        if self.field:
            f = self._field_minima(Tt, fields, index.to(Tt.device), group)  # (n_prims + 1, 2 N)
            for fs in f.view(len(f), n, 2).unbind(2):  # next, mid
                parts += [fs, self._sharp(fs[-1:])]
        if self.self_distance:
            d = self._self_distances(Tt)  # (n_pairs, 2 N)
            low = d.amin(dim=0, keepdim=True)
            for ds, ls, ss in zip(*(t.view(len(t), n, 2).unbind(2) for t in (d, low, self._sharp(low)))):
                parts += [ds, ls, ss]
        return torch.cat(parts).T.contiguous()
