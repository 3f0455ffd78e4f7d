"""Differentiable forward kinematics in torch, as an ``nn.Module`` whose chain constants are buffers.

:class:`TorchKinematics` computes the same transforms as :meth:`hybridmp.robot.RobotModel.link_matrices`
(per joint ``origin @ [R(angle) | axis * travel] = A + sin B + (1 - cos) C + travel D``) for a
batch of configurations, in the batch's dtype and on its device. Joints held at fixed values and
links that no active joint moves are folded into constants when the module is built, so a
forward pass is one batched matrix product for all joint transforms and one small product per
moving joint whose parent also moves. The constants are (non-persistent) buffers: ``.to(device)``
or ``.to(torch.float32)`` moves them with the module.
"""

from __future__ import annotations

from typing import Any, Protocol

import numpy as np
import torch
from torch import nn

from .urdf_chain import Joint


class KinematicChain(Protocol):
    """What :class:`TorchKinematics` reads of a robot (a :class:`hybridmp.robot.RobotModel`)."""

    @property
    def dof(self) -> int: ...

    @property
    def joints(self) -> tuple[Joint, ...]: ...

    link_names: Any
    ee_link: str
    ee_offset: Any
    task_axes: Any

    def chain_tables(self) -> dict: ...

    def link_index(self, link: str) -> int: ...


class TorchKinematics(nn.Module):
    """Batched, differentiable forward kinematics of ``robot`` (torch).

    Args:
        robot: the kinematic chain.
        dtype: floating dtype of the chain constants (float64 keeps them exact; computations run
            in the dtype of the configurations passed in, the constants converted as needed).
    """

    def __init__(self, robot: KinematicChain, *, dtype: torch.dtype = torch.float64) -> None:
        super().__init__()
        chain = robot.chain_tables()  # numpy constants of RobotModel.link_matrices
        joints = robot.joints
        n_links = len(robot.link_names)
        const: list[np.ndarray | None] = [None] * n_links  # (4, 4) world frames known at build time
        const[0] = np.eye(4)
        # Each moving link: ("joint", active slot, child) when its parent is constant (the parent's
        # frame is folded into the joint's constants) or ("compose", parent, slot or -1, child)
        # when its parent moves; slot -1 composes with the constant joint transform ``fixed``.
        steps: list[tuple] = []
        coef_mats, q_cols, fixed, scales, shifts = [], [], [], [], []
        for j, jt in enumerate(joints):
            mats = np.stack([chain["A"][j], chain["B"][j], chain["C"][j], chain["D"][j]])  # (4, 4, 4)
            if jt.active < 0:
                angle = jt.value if jt.kind == "revolute" else 0.0
                travel = jt.value if jt.kind == "prismatic" else 0.0
                T = mats[0] + np.sin(angle) * mats[1] + (1 - np.cos(angle)) * mats[2] + travel * mats[3]
                if const[jt.parent] is not None:
                    const[jt.child] = const[jt.parent] @ T
                else:
                    steps.append(("compose", jt.parent, -1 - len(fixed), jt.child))
                    fixed.append(T)
                continue
            slot = len(coef_mats)
            if const[jt.parent] is not None:
                mats = const[jt.parent] @ mats  # fold the constant parent frame into the joint
                steps.append(("joint", slot, jt.child))
            else:
                steps.append(("compose", jt.parent, slot, jt.child))
            coef_mats.append(mats.reshape(4, 16))
            q_cols.append(jt.active)
            scales.append(jt.multiplier)
            shifts.append(jt.offset)
        kinds = [jt.kind for jt in joints if jt.active >= 0]
        self.n_links = n_links
        self.dof = robot.dof
        self._steps = steps
        self._const_links = [i for i in range(n_links) if const[i] is not None]
        self.has_prismatic = "prismatic" in kinds
        self.ee_link = robot.link_index(robot.ee_link)
        self.task_axes = tuple(robot.task_axes)

        def buf(name: str, value, kind=dtype) -> None:
            self.register_buffer(name, torch.as_tensor(np.asarray(value), dtype=kind), persistent=False)

        n_coef = 4 if self.has_prismatic else 3
        buf("joint_coefficients", np.stack(coef_mats)[:, :n_coef] if coef_mats else np.zeros((0, n_coef, 16)))
        buf("joint_columns", q_cols, torch.long)
        # value = scale * q[column] + shift (mimic joints; 1 and 0 otherwise)
        self.has_mimic = any(m != 1.0 or o != 0.0 for m, o in zip(scales, shifts))
        buf("joint_scales", scales)
        buf("joint_shifts", shifts)
        buf("is_revolute", [k == "revolute" for k in kinds])
        buf("is_prismatic", [k == "prismatic" for k in kinds])
        buf("fixed_transforms", np.stack(fixed) if fixed else np.zeros((0, 4, 4)))
        buf("constant_frames", np.stack([const[i][:3] for i in self._const_links]))  # (Lc, 3, 4)
        buf("ee_offset", robot.ee_offset)
        buf("task_index", list(self.task_axes), torch.long)

    def _like(self, t: torch.Tensor, q: torch.Tensor) -> torch.Tensor:
        return t.to(dtype=q.dtype, device=q.device)

    def transforms(self, q: torch.Tensor) -> torch.Tensor:
        """World transforms ``[R | t]`` ``(N, L, 3, 4)`` of every link (links in
        :attr:`hybridmp.robot.RobotModel.link_names` order, metres) at joints ``q`` ``(N, dof)``
        (rad; metres for prismatic joints), in the dtype and on the device of ``q``. A view of
        :meth:`transforms_batch_last`'s result."""
        return self.transforms_batch_last(q.T).permute(3, 0, 1, 2)

    def transforms_batch_last(self, q_t: torch.Tensor) -> torch.Tensor:
        """:meth:`transforms` with the batch as the last axis: joints ``q_t`` ``(dof, N)`` ->
        transforms ``(L, 3, 4, N)``. Every elementwise operation then runs over contiguous rows
        of ``N`` numbers, which is what makes small per-configuration matrices fast on a CPU."""
        n = q_t.shape[-1]
        frames: list[torch.Tensor | None] = [None] * self.n_links
        const = self._like(self.constant_frames, q_t)
        for k, i in enumerate(self._const_links):
            frames[i] = const[k, :, :, None].expand(3, 4, n)
        if len(self.joint_columns):
            values = q_t.index_select(0, self.joint_columns.to(q_t.device))  # (J, N)
            if self.has_mimic:
                values = values * self._like(self.joint_scales, q_t)[:, None] + self._like(self.joint_shifts, q_t)[:, None]
            if self.has_prismatic:
                angle = values * self._like(self.is_revolute, q_t)[:, None]
                coef = [torch.ones_like(values), torch.sin(angle), 1.0 - torch.cos(angle),
                        values * self._like(self.is_prismatic, q_t)[:, None]]
            else:
                coef = [torch.ones_like(values), torch.sin(values), 1.0 - torch.cos(values)]
            # (J, 16, c) @ (J, c, N): every joint's transform (constant parents folded in)
            joint_T = torch.bmm(self._like(self.joint_coefficients, q_t).transpose(1, 2), torch.stack(coef, dim=1))
            joint_T = joint_T.view(-1, 4, 4, n).unbind(0)  # (unbind: one backward node for all)
        fixed = self._like(self.fixed_transforms, q_t)
        for step in self._steps:
            if step[0] == "joint":
                _, slot, child = step
                frames[child] = joint_T[slot][:3]
            else:
                _, parent, slot, child = step
                local = joint_T[slot][None] if slot >= 0 else fixed[-1 - slot][None, :, :, None]
                frames[child] = (frames[parent][:, :, None] * local).sum(1)  # (3, 4, N) @ (4, 4, N)
        return torch.stack(frames, dim=0)

    def link_frames(self, q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """World rotations ``(N, L, 3, 3)`` and origins ``(N, L, 3)`` (m) of every link at ``q``."""
        T = self.transforms(q)
        return T[..., :3], T[..., 3]

    def ee_position(self, q: torch.Tensor) -> torch.Tensor:
        """End-effector point ``(N, 3)`` (m) at ``q`` ``(N, dof)``."""
        T = self.transforms_batch_last(q.T)[self.ee_link]  # (3, 4, N)
        return ((T[:, :3] * self._like(self.ee_offset, q)[None, :, None]).sum(1) + T[:, 3]).T

    def task_position(self, q: torch.Tensor) -> torch.Tensor:
        """End-effector point in task space ``(N, task_dim)`` (m) at ``q`` ``(N, dof)``."""
        return self.ee_position(q)[:, list(self.task_axes)]

    def forward(self, q: torch.Tensor) -> torch.Tensor:
        """Same as :meth:`transforms`."""
        return self.transforms(q)


__all__ = ["TorchKinematics"]
