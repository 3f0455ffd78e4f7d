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
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from hybridmp.collision import CollisionWorld
from hybridmp.image_features import arm_outline_points, primitive_sections, sample_field
from hybridmp.robot import RobotModel


def _axis_points(robot: RobotModel) -> tuple[np.ndarray, np.ndarray]:
    """Link index and link-frame position of three points per moving primitive section: its
    centre and the two ends of its longest in-plane axis."""
    links, pts = [], []
    for sec in primitive_sections(robot):
        k = int(np.argmax(sec["half"]))
        e = sec["axes"][k] * sec["half"][k]
        for p in (sec["t"], sec["t"] + e, sec["t"] - e):
            links.append(sec["link"])
            pts.append(p)
    return np.array(links, int), np.array(pts, float)


class TransitionFeatures(nn.Module):
    """Feature rows ``(N, n_out)`` of transitions; see the module docstring for the groups."""

    def __init__(self, robot: RobotModel, *, fk: bool = True, field: bool = False, self_distance: bool = False,
                 spacing: float = 0.01, sharpness: float = 0.002, goal_tolerance: float = 0.04) -> None:
        super().__init__()
        if not sharpness > 0:
            raise ValueError(f"sharpness must be > 0, got {sharpness}")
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
        """``tanh(d / sharpness)``: a smooth step at a class boundary (contact, goal radius),
        which a small MLP cannot carve out of a raw distance scaled by its spread."""
        return torch.tanh(d / self.sharpness)

    # ------------------------------------------------------------------ groups
    def field_minima(self, q: torch.Tensor, fields: torch.Tensor, index: torch.Tensor, frames=None) -> torch.Tensor:
        """Per-primitive and overall minimum ``(N, n_prims + 1)`` (m) of the signed distance
        field over the arm at joints ``q`` ``(N, dof)``; ``fields`` ``(K, H, W)``, ``index`` ``(N,)``
        (``frames``: the link frames at ``q`` if already computed)."""
        R, t = frames if frames is not None else self.robot.link_frames_torch(q.double())
        li = self._field_links
        pts = t[:, li] + torch.einsum("npij,pj->npi", R[:, li], self._field_local)
        d = sample_field(fields, index, pts[:, :, self.axes].float())
        per = torch.full((len(q), self.n_prims), float("inf"), dtype=d.dtype, device=d.device)
        per = per.scatter_reduce(1, self._field_prim.expand(len(q), -1), d, reduce="amin")
        return torch.cat([per, per.min(dim=1, keepdim=True).values], dim=1)

    def rectangles(self, q: torch.Tensor, frames=None) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Each primitive's projection on the task plane as a rectangle at ``q``: centres
        ``(N, S, 2)``, unit axes ``(N, S, 2, 2)`` and half extents ``(N, S, 2)`` (m). Exact for
        boxes with one axis in the plane (every WidowX primitive: a section for the links the
        pitch joints move, the roll-turned box of the last link); a bounding rectangle otherwise."""
        R, t = frames if frames is not None else self.robot.link_frames_torch(q.double())
        rl = self._rect_links
        centre = (t[:, rl] + torch.einsum("nsij,sj->nsi", R[:, rl], self._box_t))[..., self.axes]
        axes3 = torch.einsum("nsij,skj->nski", R[:, rl], self._box_axes)[..., self.axes]  # (N, S, 3, 2)
        # the local axis closest to the plane gives the first rectangle axis
        k = torch.linalg.vector_norm(axes3, dim=3).argmax(dim=2)
        u = torch.take_along_dim(axes3, k[..., None, None].expand(-1, -1, 1, 2), dim=2)[:, :, 0]
        u = u / torch.linalg.vector_norm(u, dim=2, keepdim=True)
        v = torch.stack([-u[..., 1], u[..., 0]], dim=2)
        axes = torch.stack([u, v], dim=2)  # (N, S, 2, 2)
        half = torch.einsum("nski,nsli->nskl", axes3, axes).abs().mul(self._box_half[None, :, :, None]).sum(2)
        return centre, axes, half

    def self_distances(self, q: torch.Tensor, frames=None) -> torch.Tensor:
        """Signed distances ``(N, n_pairs)`` (m) between the plane projections of the
        self-collision pairs at ``q``: the exact distance when separated (closest points
        include a corner), minus the penetration depth (separating-axis test) when overlapping."""
        c, ax, h = self.rectangles(q, frames)
        a, b = self._pair_a, self._pair_b
        ca, cb, axa, axb, ha, hb = c[:, a], c[:, b], ax[:, a], ax[:, b], h[:, a], h[:, b]
        normals = torch.cat([axa, axb], dim=2)  # (N, M, 4, 2)
        ra = torch.einsum("nmki,nmji->nmjk", axa, normals).abs().mul(ha[:, :, None]).sum(3)
        rb = torch.einsum("nmki,nmji->nmjk", axb, normals).abs().mul(hb[:, :, None]).sum(3)
        gap = torch.einsum("nmi,nmji->nmj", cb - ca, normals).abs() - ra - rb
        sat = gap.max(dim=2).values  # < 0: overlapping, by this depth

        def corners_to(cs, axs, hs, ct, axt, ht):
            signs = torch.tensor([[1, 1], [1, -1], [-1, 1], [-1, -1]], dtype=cs.dtype, device=cs.device)
            pts = cs[:, :, None] + torch.einsum("jk,nmki->nmji", signs * 1.0, axs * hs[..., None])
            local = torch.einsum("nmji,nmki->nmjk", pts - ct[:, :, None], axt).abs() - ht[:, :, None]
            return torch.linalg.vector_norm(local.clamp_min(0) + 1e-12, dim=3).min(dim=2).values

        sep = torch.minimum(corners_to(ca, axa, ha, cb, axb, hb), corners_to(cb, axb, hb, ca, axa, ha))
        return torch.where(sat < 0, sat, sep).float()

    def forward(self, goal: torch.Tensor, joints: torch.Tensor, action: torch.Tensor,
                fields: torch.Tensor | None = None, index: torch.Tensor | None = None) -> torch.Tensor:
        """Raw feature rows ``(N, n_out)``. ``goal`` ``(N, task_dim)`` m, ``joints`` and
        ``action`` ``(N, dof)`` rad (the scaled step). With field features, ``fields``
        ``(K, H, W)`` signed distance fields and ``index`` ``(N,)`` the field of each row."""
        raw = joints + action
        nxt = torch.maximum(torch.minimum(raw, self.upper), self.lower)
        trunc = torch.linalg.vector_norm(raw - nxt + 1e-12, dim=1, keepdim=True)
        parts = [goal, joints, action, nxt, trunc]
        frames = self.robot.link_frames_torch(nxt.double()) if (self.fk or self.field or self.self_distance) else None
        if self.field or self.self_distance:  # both groups also look at the mid-step joints
            mid = torch.maximum(torch.minimum(joints + 0.5 * action, self.upper), self.lower)
            mid_frames = self.robot.link_frames_torch(mid.double())
        if self.fk:
            R, t = frames
            li = self._fk_links
            pts = t[:, li] + torch.einsum("nkij,kj->nki", R[:, li], self._fk_local)
            off = self.robot.task_position_torch(nxt.double()).float() - goal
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
