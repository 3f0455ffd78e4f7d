"""The transition-model features as first written (float64 FK with python loops, per-point
field lookups, SAT over 4 x 2 x 2 einsums): the reference the fast
:class:`training.features.TransitionFeatures` must reproduce (the shipped reward models were
trained on these features). Used by tests/training/test_features.py and benchmarks/features.py;
not part of the library."""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from hybridmp.collision import CollisionWorld
from hybridmp.image_features import _pixel_size, arm_outline_points, primitive_sections
from hybridmp.robot import RobotModel
from hybridmp.urdf_chain import axis_matrix as _axis_matrix
from hybridmp.scenarios import IMAGE_X, IMAGE_Z


def reference_frames(robot: RobotModel, q: torch.Tensor, needed: set[int] | None = None):
    """Link rotations and origins (lists over links) at ``q``: the original per-joint loop."""
    n = q.shape[0]
    dtype, device = q.dtype, q.device
    eye = torch.eye(3, dtype=dtype, device=device)
    Rs: list = [None] * len(robot.link_names)
    ts: list = [None] * len(robot.link_names)
    Rs[0] = eye.expand(n, 3, 3)
    ts[0] = torch.zeros(n, 3, dtype=dtype, device=device)
    for k, jt in enumerate(robot._joints):
        if needed is not None and k not in needed:
            continue
        oR = torch.as_tensor(jt.origin_R, dtype=dtype, device=device)
        ot = torch.as_tensor(jt.origin_t, dtype=dtype, device=device)
        Rp, tp = Rs[jt.parent], ts[jt.parent]
        tc = tp + Rp @ ot
        value = q[:, jt.active] if jt.active >= 0 else torch.full((n,), jt.value, dtype=dtype, device=device)
        if jt.kind == "revolute":
            K = torch.as_tensor(_axis_matrix(jt.axis), dtype=dtype, device=device)
            s, c = torch.sin(value)[:, None, None], torch.cos(value)[:, None, None]
            local = eye + s * K + (1.0 - c) * (K @ K)
            Rc = Rp @ (oR @ local)
        else:
            Rc = Rp @ oR
            if jt.kind == "prismatic":
                tc = tc + (Rc @ torch.as_tensor(jt.axis, dtype=dtype, device=device)) * value[:, None]
        Rs[jt.child], ts[jt.child] = Rc, tc
    return Rs, ts


def reference_link_frames(robot: RobotModel, q: torch.Tensor):
    Rs, ts = reference_frames(robot, q)
    return torch.stack(Rs, dim=1), torch.stack(ts, dim=1)


def reference_task_position(robot: RobotModel, q: torch.Tensor) -> torch.Tensor:
    i = robot.link_index(robot.ee_link)
    Rs, ts = reference_frames(robot, q, set(robot._ancestors[i]))
    offset = torch.as_tensor(robot.ee_offset, dtype=q.dtype, device=q.device)
    return (ts[i] + Rs[i] @ offset)[:, list(robot.task_axes)]


def reference_sample_field(fields, index, points):
    _, H, W = fields.shape
    dz, dx = _pixel_size((H, W))
    col = (points[..., 0] - IMAGE_X[0]) / dx - 0.5
    row = (IMAGE_Z[1] - points[..., 1]) / dz - 0.5
    col = col.clamp(0.0, W - 1.0)
    row = row.clamp(0.0, H - 1.0)
    c0 = col.detach().floor().clamp(max=W - 2).long()
    r0 = row.detach().floor().clamp(max=H - 2).long()
    fc, fr = col - c0, row - r0
    flat = fields.reshape(-1)
    offset = index[:, None] * (H * W)

    def at(r, c):
        return flat[offset + r * W + c]

    top = at(r0, c0) * (1 - fc) + at(r0, c0 + 1) * fc
    bottom = at(r0 + 1, c0) * (1 - fc) + at(r0 + 1, c0 + 1) * fc
    return top * (1 - fr) + bottom * fr


def _axis_points(robot: RobotModel) -> tuple[np.ndarray, np.ndarray]:
    links, pts = [], []
    for sec in primitive_sections(robot):
        k = int(np.argmax(sec["half"]))
        e = sec["axes"][k] * sec["half"][k]
        for p in (sec["t"], sec["t"] + e, sec["t"] - e):
            links.append(sec["link"])
            pts.append(p)
    return np.array(links, int), np.array(pts, float)


class ReferenceFeatures(nn.Module):
    """The original ``TransitionFeatures`` (same arguments, same feature rows)."""

    def __init__(self, robot: RobotModel, *, fk: bool = True, field: bool = False, self_distance: bool = False,
                 spacing: float = 0.01, sharpness: float = 0.002, goal_tolerance: float = 0.04) -> None:
        super().__init__()
        self.robot = robot
        self.sharpness, self.goal_tolerance = sharpness, goal_tolerance
        self.fk, self.field, self.self_distance = fk, field, self_distance
        dof, k = robot.dof, robot.task_dim
        self.axes = list(robot.task_axes)
        self.register_buffer("lower", torch.tensor(robot.lower, dtype=torch.float32), persistent=False)
        self.register_buffer("upper", torch.tensor(robot.upper, dtype=torch.float32), persistent=False)
        n = k + 3 * dof + 1
        if fk:
            links, local = _axis_points(robot)
            self._fk_links = torch.as_tensor(links)
            self.register_buffer("_fk_local", torch.tensor(local), persistent=False)
            n += k * len(robot.link_names) + k * len(links) + k + 2
        if field:
            links, local, prim = arm_outline_points(robot, spacing=spacing)
            self._field_links, self._field_prim = torch.as_tensor(links), torch.as_tensor(prim)
            self.register_buffer("_field_local", torch.tensor(local), persistent=False)
            self.n_prims = int(prim.max()) + 1
            n += 2 * (self.n_prims + 2)
        if self_distance:
            n += self._init_self_pairs()
        self.n_out = n

    def _init_self_pairs(self) -> int:
        robot = self.robot
        sections = primitive_sections(robot, moving_only=False)
        by_index = {s["index"]: j for j, s in enumerate(sections)}
        pairs = [(by_index[a], by_index[b]) for a, b in CollisionWorld(robot).self_pairs
                 if a in by_index and b in by_index]
        if not pairs:
            self.self_distance = False
            return 0
        self._rect_links = torch.as_tensor([s["link"] for s in sections])
        self.register_buffer("_box_t", torch.tensor(np.stack([s["t"] for s in sections])), persistent=False)
        self.register_buffer("_box_axes", torch.tensor(np.stack([s["axes3"] for s in sections])), persistent=False)
        self.register_buffer("_box_half", torch.tensor(np.stack([s["half3"] for s in sections])), persistent=False)
        self._pair_a = torch.as_tensor([a for a, _ in pairs])
        self._pair_b = torch.as_tensor([b for _, b in pairs])
        self.n_pairs = len(pairs)
        return 2 * (self.n_pairs + 2)

    def _sharp(self, d: torch.Tensor) -> torch.Tensor:
        return torch.tanh(d / self.sharpness)

    def field_minima(self, q, fields, index, frames=None):
        R, t = frames if frames is not None else reference_link_frames(self.robot, q.double())
        li = self._field_links
        pts = t[:, li] + torch.einsum("npij,pj->npi", R[:, li], self._field_local)
        d = reference_sample_field(fields, index, pts[:, :, self.axes].float())
        per = torch.full((len(q), self.n_prims), float("inf"), dtype=d.dtype, device=d.device)
        per = per.scatter_reduce(1, self._field_prim.expand(len(q), -1), d, reduce="amin")
        return torch.cat([per, per.min(dim=1, keepdim=True).values], dim=1)

    def rectangles(self, q, frames=None):
        R, t = frames if frames is not None else reference_link_frames(self.robot, q.double())
        rl = self._rect_links
        centre = (t[:, rl] + torch.einsum("nsij,sj->nsi", R[:, rl], self._box_t))[..., self.axes]
        axes3 = torch.einsum("nsij,skj->nski", R[:, rl], self._box_axes)[..., self.axes]
        k = torch.linalg.vector_norm(axes3, dim=3).argmax(dim=2)
        u = torch.take_along_dim(axes3, k[..., None, None].expand(-1, -1, 1, 2), dim=2)[:, :, 0]
        u = u / torch.linalg.vector_norm(u, dim=2, keepdim=True)
        v = torch.stack([-u[..., 1], u[..., 0]], dim=2)
        axes = torch.stack([u, v], dim=2)
        half = torch.einsum("nski,nsli->nskl", axes3, axes).abs().mul(self._box_half[None, :, :, None]).sum(2)
        return centre, axes, half

    def self_distances(self, q, frames=None):
        c, ax, h = self.rectangles(q, frames)
        a, b = self._pair_a, self._pair_b
        ca, cb, axa, axb, ha, hb = c[:, a], c[:, b], ax[:, a], ax[:, b], h[:, a], h[:, b]
        normals = torch.cat([axa, axb], dim=2)
        ra = torch.einsum("nmki,nmji->nmjk", axa, normals).abs().mul(ha[:, :, None]).sum(3)
        rb = torch.einsum("nmki,nmji->nmjk", axb, normals).abs().mul(hb[:, :, None]).sum(3)
        gap = torch.einsum("nmi,nmji->nmj", cb - ca, normals).abs() - ra - rb
        sat = gap.max(dim=2).values

        def corners_to(cs, axs, hs, ct, axt, ht):
            signs = torch.tensor([[1, 1], [1, -1], [-1, 1], [-1, -1]], dtype=cs.dtype, device=cs.device)
            pts = cs[:, :, None] + torch.einsum("jk,nmki->nmji", signs * 1.0, axs * hs[..., None])
            local = torch.einsum("nmji,nmki->nmjk", pts - ct[:, :, None], axt).abs() - ht[:, :, None]
            return torch.linalg.vector_norm(local.clamp_min(0) + 1e-12, dim=3).min(dim=2).values

        sep = torch.minimum(corners_to(ca, axa, ha, cb, axb, hb), corners_to(cb, axb, hb, ca, axa, ha))
        return torch.where(sat < 0, sat, sep).float()

    def forward(self, goal, joints, action, fields=None, index=None):
        raw = joints + action
        nxt = torch.maximum(torch.minimum(raw, self.upper), self.lower)
        trunc = torch.linalg.vector_norm(raw - nxt + 1e-12, dim=1, keepdim=True)
        parts = [goal, joints, action, nxt, trunc]
        frames = reference_link_frames(self.robot, nxt.double()) if (self.fk or self.field or self.self_distance) else None
        if self.field or self.self_distance:
            mid = torch.maximum(torch.minimum(joints + 0.5 * action, self.upper), self.lower)
            mid_frames = reference_link_frames(self.robot, mid.double())
        if self.fk:
            R, t = frames
            li = self._fk_links
            pts = t[:, li] + torch.einsum("nkij,kj->nki", R[:, li], self._fk_local)
            off = reference_task_position(self.robot, nxt.double()).float() - goal
            dist = torch.linalg.vector_norm(off + 1e-12, dim=1, keepdim=True)
            parts += [t[:, :, self.axes].float().flatten(1), pts[:, :, self.axes].float().flatten(1), off, dist,
                      self._sharp(dist - self.goal_tolerance)]
        if self.field:
            if fields is None or index is None:
                raise ValueError("field features need the workspaces' fields and each row's index")
            for f in (self.field_minima(nxt, fields, index, frames), self.field_minima(mid, fields, index, mid_frames)):
                parts += [f, self._sharp(f[:, -1:])]
        if self.self_distance:
            for d in (self.self_distances(nxt, frames), self.self_distances(mid, mid_frames)):
                low = d.min(dim=1, keepdim=True).values
                parts += [d, low, self._sharp(low)]
        return torch.cat(parts, dim=1)
