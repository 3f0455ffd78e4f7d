"""Input features of the DDPG-MP transition model, computed differentiably in torch.

A transition is ``(goal, c_t, a_t)`` (plus the workspace's occupancy image for vision, or the
fixed workspace's image for simple/hard). :class:`TransitionFeatures` maps a batch of them to
one feature row each, differentiable in the action (the actor update differentiates through
the model):

- ``base``: goal, joints, scaled action, truncated next joints ``clip(c_t + a_t)``, truncated
  length (the limit penalty's argument).
- ``fk``: link origins and three points per moving primitive (centre, both ends of its longest
  axis) at the next joints, the end-effector offset to the goal and its norm (the goal class is
  a sharp threshold on that norm).
- ``field`` (needs the workspace's signed distance field): the field's minimum over points
  covering each moving primitive and over the whole arm, at the next and the mid-step joints.
- ``self``: for every primitive pair the collision world tests for self-collision, the signed
  distance of the closest outline point of one primitive to the other's section rectangle
  (both ways, the smaller kept), at the next joints.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from hybridmp.collision import CollisionWorld
from hybridmp.image_features import arm_outline_points, primitive_sections, sample_field
from hybridmp.robot import RobotModel

SELF_SPACING = 0.025
"""Spacing (m) of the outline points used for the self-distance features."""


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
                 spacing: float = 0.01) -> None:
        super().__init__()
        self.robot = robot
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
            n += k * len(robot.link_names) + k * len(links) + k + 1
        if field:
            links, local, prim = arm_outline_points(robot, spacing=spacing)
            self._field_links, self._field_prim = torch.as_tensor(links), torch.as_tensor(prim)
            self.register_buffer("_field_local", torch.tensor(local), persistent=False)
            self.n_prims = int(prim.max()) + 1
            n += 2 * (self.n_prims + 1)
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
        # separated planar sections are closest at a corner of one of them: a coarse grid (which
        # keeps the corners) gives exact distances there and the sign of shallow overlaps
        links, local, prim = arm_outline_points(robot, spacing=SELF_SPACING, moving_only=False)
        point_ids, rect_ids, pair_ids = [], [], []
        keep = [(a, b) for a, b in pairs if sections[a]["planar"] or sections[b]["planar"]]
        pairs = keep
        for p, (a, b) in enumerate(pairs):
            for src, dst in ((a, b), (b, a)):
                if not sections[dst]["planar"]:
                    continue  # distances to the rectangle of a primitive turning out of the plane would be wrong
                ids = np.flatnonzero(prim == src)
                point_ids.append(ids)
                rect_ids.append(np.full(len(ids), dst))
                pair_ids.append(np.full(len(ids), p))
        self._self_point_links = torch.as_tensor(links)
        self.register_buffer("_self_point_local", torch.tensor(local), persistent=False)
        self._self_points = torch.as_tensor(np.concatenate(point_ids))
        self._self_rects = torch.as_tensor(np.concatenate(rect_ids))
        self._self_pair = torch.as_tensor(np.concatenate(pair_ids))
        self._rect_links = torch.as_tensor([s["link"] for s in sections])
        self.register_buffer("_rect_t", torch.tensor(np.stack([s["t"] for s in sections])), persistent=False)
        self.register_buffer("_rect_axes", torch.tensor(np.stack([s["axes"] for s in sections])), persistent=False)
        self.register_buffer("_rect_half", torch.tensor(np.stack([s["half"] for s in sections])), persistent=False)
        self.n_pairs = len(pairs)
        return self.n_pairs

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

    def self_distances(self, q: torch.Tensor, frames=None) -> torch.Tensor:
        """Signed section distances ``(N, n_pairs)`` (m) of the self-collision pairs at ``q``
        (exact for two separated planar sections: the closest points include a corner)."""
        R, t = frames if frames is not None else self.robot.link_frames_torch(q.double())
        li = self._self_point_links
        pts = t[:, li] + torch.einsum("npij,pj->npi", R[:, li], self._self_point_local)  # (N, P, 3)
        rl = self._rect_links
        centre = t[:, rl] + torch.einsum("nsij,sj->nsi", R[:, rl], self._rect_t)  # (N, S, 3)
        axes = torch.einsum("nsij,skj->nski", R[:, rl], self._rect_axes)  # (N, S, 2, 3)
        # project every point on the axes of every section once: (N, P, S, 2)
        proj = torch.einsum("npi,nski->npsk", pts, axes) - torch.einsum("nsi,nski->nsk", centre, axes)[:, None]
        uv = proj[:, self._self_points, self._self_rects].abs() - self._rect_half[self._self_rects]  # (N, M, 2)
        d = torch.linalg.vector_norm(uv.clamp_min(0) + 1e-12, dim=2) + uv.max(dim=2).values.clamp_max(0)
        out = torch.full((len(q), self.n_pairs), float("inf"), dtype=d.dtype, device=d.device)
        return out.scatter_reduce(1, self._self_pair.expand(len(q), -1), d, reduce="amin").float()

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
        if self.fk:
            R, t = frames
            li = self._fk_links
            pts = t[:, li] + torch.einsum("nkij,kj->nki", R[:, li], self._fk_local)
            off = self.robot.task_position_torch(nxt.double()).float() - goal
            parts += [t[:, :, self.axes].float().flatten(1), pts[:, :, self.axes].float().flatten(1), off,
                      torch.linalg.vector_norm(off + 1e-12, dim=1, keepdim=True)]
        if self.field:
            if fields is None or index is None:
                raise ValueError("field features need the workspaces' fields and each row's index")
            mid = torch.maximum(torch.minimum(joints + 0.5 * action, self.upper), self.lower)
            parts += [self.field_minima(nxt, fields, index, frames), self.field_minima(mid, fields, index)]
        if self.self_distance:
            parts.append(self.self_distances(nxt, frames))
        return torch.cat(parts, dim=1)
