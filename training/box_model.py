"""p~ and r~ from the exact box geometry (``--reward-model exact``), for the DDPG-MP actor update.

Where training knows the obstacles (every scenario here is boxes), the transition model need
not be learned from the image: a step is a collision when the arm, at some point of the step,
overlaps an obstacle box or itself. :class:`BoxGeometryModel` computes, differentiably in the
action, the smallest signed distance (m) between

- every moving collision primitive of the arm and every obstacle box of the row's workspace, and
- every self-collision pair the collision world tests,

at the mid-step and next joints, with all shapes as rectangles in the arm's plane
(:func:`plane_rectangles`: the bounding rectangle of the box's projection, aligned with its
in-plane axis; exact for the links that only joints about the plane's normal move, and for the
wrist link whose joint turns it about an axis in the plane, as long as the obstacle spans the
arm's thickness). :func:`rectangle_distance` is the exact signed distance of two rectangles
(separated: the smallest vertex-to-rectangle distance; overlapping: minus the penetration
depth along the best separating axis). Then

``p~_col = sigmoid(-d / sharpness)``, ``p~_goal = (1 - p~_col) sigmoid((tol - |ee - g|) / sharpness_goal)``,
``r~ = p~ . (free, goal, collision rewards) - limit penalty``.

The minimum over pairs is found compiled (:func:`nearest_pairs`, numba, no autograd) and only
each row's nearest pair is differentiated, so the values and gradients are those of the full
minimum at about a third of its torch cost (24 ms forward and backward for 512 steps, from 60).

Returned as ``(logits, r~)`` like :class:`training.transition_model.TransitionModel` (the logits
are the log-probabilities), so :func:`training.agent.model_based_actor_loss` takes either. Only
the actor update uses it; the planner never does (a policy reads its image view only).
"""

from __future__ import annotations

import numpy as np
import torch
from numba import njit
from torch import nn

from hybridmp.arm_boxes import in_plane_axis as _in_plane_axis
from hybridmp.arm_boxes import plane_rectangles, rectangle_distance
from hybridmp.arm_boxes import rect_distance_scalar as _rect_distance_scalar
from hybridmp.arm_boxes import section_pairs
from hybridmp.collision import CollisionWorld
from hybridmp.geometry import Box
from hybridmp.image_features import primitive_sections
from hybridmp.mdp import MDPConfig, next_joints_torch
from hybridmp.robot import RobotModel
from hybridmp.torch_kinematics import TorchKinematics

from .env import COLLISION, FREE, GOAL



@njit(cache=True, error_model="numpy")
def nearest_pairs(arm, ob, mask, moving, pair_a, pair_b):  # pragma: no cover - compiled
    """Per row, the index of the smallest signed distance in the order of
    :meth:`BoxGeometryModel.clearance`: moving primitive ``p`` to obstacle ``m`` at ``p M + m``,
    then self pair ``k`` at ``P M + k``; -1 where the row has neither an obstacle nor a self
    pair. ``arm (N, S, 6)``, ``ob (N, M, 6)``, ``mask (N, M)``."""
    n, M, P = arm.shape[0], ob.shape[1], len(moving)
    best = np.zeros(n, np.int64)
    for i in range(n):
        low, arg = np.inf, -1  # -1: no obstacle and no self pair at all
        for p in range(P):
            for m in range(M):
                if mask[i, m]:
                    d = _rect_distance_scalar(arm[i, moving[p]], ob[i, m])
                    if d < low:
                        low, arg = d, p * M + m
        for k in range(len(pair_a)):
            d = _rect_distance_scalar(arm[i, pair_a[k]], arm[i, pair_b[k]])
            if d < low:
                low, arg = d, P * M + k
        best[i] = arg
    return best


def obstacle_tensor(workspaces: list[list[Box]], task_axes: list[int]) -> tuple[torch.Tensor, torch.Tensor]:
    """Obstacle rectangles of each workspace, padded: ``(K, M, 6)`` rows ``[cx, cz, ux, uz, hu,
    hw]`` and a mask ``(K, M)`` of real obstacles."""
    from hybridmp.geometry import rpy_to_matrix

    K, M = len(workspaces), max((len(w) for w in workspaces), default=0)
    rect = torch.zeros(K, max(M, 1), 6, dtype=torch.float64)
    mask = torch.zeros(K, max(M, 1), dtype=torch.bool)
    for k, boxes in enumerate(workspaces):
        for m, b in enumerate(boxes):
            R = torch.as_tensor(rpy_to_matrix(b.rpy), dtype=torch.float64)
            half = torch.as_tensor(np.asarray(b.size, float) / 2)
            rect[k, m] = torch.stack(plane_rectangles(R, torch.as_tensor(np.asarray(b.center, float)), half,
                                                      torch.tensor(0), task_axes))
            mask[k, m] = True
    return rect, mask


class BoxGeometryModel(nn.Module):
    """Exact-geometry ``p~`` / ``r~`` of one scenario's box workspaces (see the module).

    Args:
        robot: the arm.
        workspaces: the obstacles (boxes) of every workspace, indexed like the trainer's worlds.
        mdp: the MDP (step size, goal tolerance, rewards, limit penalty).
        sharpness: metres over which ``p~_col`` goes from 0.73 to 0.27 across contact.
        goal_sharpness: the same across the goal radius.
    """

    def __init__(self, robot: RobotModel, workspaces: list[list[Box]], mdp: MDPConfig | None = None, *,
                 sharpness: float = 0.005, goal_sharpness: float = 0.002) -> None:
        super().__init__()
        self.robot, self.mdp = robot, mdp or MDPConfig()
        self.sharpness, self.goal_sharpness = sharpness, goal_sharpness
        self.task_axes = list(robot.task_axes)
        sections = primitive_sections(robot, moving_only=False)
        self.kinematics = TorchKinematics(robot, dtype=torch.float32)
        moving = [j for j, s in enumerate(sections) if robot.link_ancestor_joints(s["link"])]
        if not moving:
            raise ValueError(f"robot {robot.name!r} has no collision primitive that its joints move: "
                             "the exact-geometry model has nothing to measure")
        pairs = section_pairs(sections, CollisionWorld(robot).self_pairs)
        f = lambda x, dt=torch.float32: torch.as_tensor(np.array(x), dtype=dt)
        self.register_buffer("sec_link", f([s["link"] for s in sections], torch.long), persistent=False)
        self.register_buffer("sec_t", f(np.stack([s["t"] for s in sections])), persistent=False)
        self.register_buffer("sec_axes", f(np.stack([s["axes3"] for s in sections])), persistent=False)  # rows
        self.register_buffer("sec_half", f(np.stack([s["half3"] for s in sections])), persistent=False)
        self.register_buffer("sec_axis", f(_in_plane_axis(robot, sections), torch.long), persistent=False)
        self.register_buffer("moving", f(moving, torch.long), persistent=False)
        self.register_buffer("pair_a", f([a for a, _ in pairs], torch.long), persistent=False)
        self.register_buffer("pair_b", f([b for _, b in pairs], torch.long), persistent=False)
        rect, mask = obstacle_tensor(workspaces, self.task_axes)
        self.register_buffer("obstacles", rect.float(), persistent=False)
        self.register_buffer("obstacle_mask", mask, persistent=False)
        self.register_buffer("lower", f(robot.lower), persistent=False)
        self.register_buffer("upper", f(robot.upper), persistent=False)
        self.register_buffer("rewards", f(self.mdp.class_rewards), persistent=False)

    # ------------------------------------------------------------------ geometry
    def arm_rectangles(self, q: torch.Tensor) -> tuple[torch.Tensor, ...]:
        """Every section's rectangle at joints ``q`` ``(N, dof)``: ``(cx, cz, ux, uz, hu, hw)``,
        each ``(N, S)`` (see :func:`plane_rectangles`)."""
        T = self.kinematics.transforms(q)  # (N, L, 3, 4)
        Tl = T[:, self.sec_link]  # (N, S, 3, 4)
        R = Tl[..., :3] @ self.sec_axes.transpose(-1, -2).to(q.dtype)  # world rotation of each box
        center = (Tl[..., :3] @ self.sec_t.to(q.dtype)[..., None])[..., 0] + Tl[..., 3]
        half = self.sec_half.to(q.dtype).expand(len(q), -1, -1)
        return plane_rectangles(R, center, half, self.sec_axis.expand(len(q), -1), self.task_axes)

    def distances(self, q: torch.Tensor, workspace: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Signed distances at joints ``q`` ``(N, dof)``: moving primitive to obstacle
        ``(N, P, M)`` (+inf for padding) and self pairs ``(N, pairs)`` (m)."""
        return self._pair_distances(self.arm_rectangles(q), self.obstacles.to(q.dtype)[workspace], workspace)

    def _pair_distances(self, arm, ob, workspace) -> tuple[torch.Tensor, torch.Tensor]:
        """:meth:`distances` from the arm's rectangles and the rows' obstacles ``(N, M, 6)``."""
        A = tuple(x[:, self.moving][:, :, None] for x in arm)  # (N, P, 1)
        B = tuple(ob[:, None, :, k] for k in range(6))  # (N, 1, M)
        d_ob = rectangle_distance(A, B)
        d_ob = torch.where(self.obstacle_mask[workspace][:, None, :], d_ob, torch.full_like(d_ob, float("inf")))
        d_self = rectangle_distance(tuple(x[:, self.pair_a] for x in arm), tuple(x[:, self.pair_b] for x in arm))
        return d_ob, d_self

    def _nearest_pairs_torch(self, arm, ob, workspace) -> torch.Tensor:
        """:func:`nearest_pairs` in torch (devices other than the CPU)."""
        d_ob, d_self = self._pair_distances(arm, ob, workspace)
        d = torch.cat([d_ob.flatten(1), d_self], 1)
        return torch.where(torch.isfinite(d).any(1), d.argmin(1), torch.full_like(d[:, 0], -1, dtype=torch.long))

    def clearance(self, q: torch.Tensor, workspace: torch.Tensor) -> torch.Tensor:
        """``(N,)`` the smallest signed distance over obstacles and self pairs (m).

        Every pair's distance is computed without autograd to find each row's nearest pair;
        only that pair's distance is then computed again with autograd. The value is the same
        as the minimum over :meth:`distances` (the same function of the same numbers), and so is
        the gradient (the minimum's gradient is its argument's; at an exact tie, where torch's
        ``amin`` splits it between the tied pairs, it goes to one of them), at a fraction of the cost:
        the backward pass sees ``N`` pairs instead of ``N x (P M + pairs)``."""
        arm = self.arm_rectangles(q)  # with autograd: the kinematics are shared by both passes
        ob = self.obstacles.to(q.dtype)[workspace]  # (N, M, 6)
        n, P, M = len(q), len(self.moving), ob.shape[1]
        with torch.no_grad():
            if q.device.type == "cpu":
                best = torch.from_numpy(nearest_pairs(
                    torch.stack(arm, -1).detach().double().numpy(), ob.double().numpy(),
                    self.obstacle_mask[workspace].numpy(), self.moving.numpy(), self.pair_a.numpy(),
                    self.pair_b.numpy()))
            else:
                best = self._nearest_pairs_torch(tuple(x.detach() for x in arm), ob, workspace)
        none = best < 0  # nothing to collide with: infinitely clear
        best = best.clamp_min(0)
        is_ob = best < P * M
        k_self = (best - P * M).clamp_min(0)
        sec_a = torch.where(is_ob, self.moving[(best // max(M, 1)).clamp_max(P - 1)],
                            self.pair_a[k_self] if len(self.pair_a) else best)
        rows = torch.arange(n, device=q.device)
        a = tuple(x[rows, sec_a] for x in arm)
        if len(self.pair_b):
            sec_b = self.pair_b[k_self]
            arm_b = tuple(x[rows, sec_b] for x in arm)
        else:
            arm_b = a
        ob_b = ob[rows, best % max(M, 1)]  # (N, 6)
        b = tuple(torch.where(is_ob, ob_b[:, k], arm_b[k]) for k in range(6))
        d = rectangle_distance(a, b)
        return torch.where(none, torch.full_like(d, float("inf")), d) if bool(none.any()) else d

    # ------------------------------------------------------------------ the model
    def forward(self, goal, joints, action, embedding=None, fields=None, index=None) -> tuple[torch.Tensor, torch.Tensor]:
        """``(logits (N, 3), r~ (N,))`` of the steps ``action`` (unit directions) from ``joints``
        toward ``goal`` points, in workspaces ``index`` ``(N,)`` (0 when None)."""
        n = len(joints)
        ws = index if index is not None else torch.zeros(n, dtype=torch.long, device=joints.device)
        q_next, truncated = next_joints_torch(joints, action, self.lower, self.upper, self.mdp.step_size)
        q_mid = 0.5 * (joints + q_next)
        d = self.clearance(torch.cat([q_mid, q_next]), torch.cat([ws, ws]))
        d = torch.minimum(d[:n], d[n:])
        p_col = torch.sigmoid(-d / self.sharpness)
        ee = self.kinematics.task_position(q_next)
        dist = torch.linalg.vector_norm(ee - goal, dim=-1)
        p_goal = (1 - p_col) * torch.sigmoid((self.mdp.goal_tolerance - dist) / self.goal_sharpness)
        p_free = (1 - p_col - p_goal).clamp_min(0.0)
        columns = [p_free] * 3  # in class order
        columns[FREE], columns[GOAL], columns[COLLISION] = p_free, p_goal, p_col
        probs = torch.stack(columns, 1)
        r = probs @ self.rewards.to(joints.dtype) - self.mdp.penalty_per_rad * truncated
        return torch.log(probs.clamp_min(1e-12)), r


def for_setup(setup, mdp: MDPConfig | None = None, **kwargs) -> BoxGeometryModel:
    """The exact-geometry model of a :class:`training.scenario.Setup` (its worlds' boxes)."""
    boxes = []
    for w in setup.worlds:
        obs = list(w.obstacles)
        if not all(isinstance(o, Box) for o in obs):
            raise ValueError("the exact-geometry reward model needs box obstacles only")
        boxes.append(obs)
    return BoxGeometryModel(setup.robot, boxes, mdp, **kwargs)


__all__ = ["BoxGeometryModel", "for_setup", "obstacle_tensor", "plane_rectangles", "rectangle_distance"]
