"""Torch forward kinematics as a module (hybridmp.torch_kinematics) against the numpy chain."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from hybridmp.robot import BUNDLED_ROBOTS, RobotModel
from hybridmp.torch_kinematics import TorchKinematics


@pytest.mark.parametrize("name", sorted(BUNDLED_ROBOTS))
@pytest.mark.parametrize("dtype, tol", [(torch.float64, 1e-6), (torch.float32, 1e-5)])
def test_transforms_match_numpy(name, dtype, tol, rng):
    robot = RobotModel.from_name(name)
    kin = TorchKinematics(robot, dtype=dtype)
    q = robot.random_configurations(200, rng)
    R, t = robot.link_transforms(q)
    T = kin.transforms(torch.as_tensor(q, dtype=dtype))
    assert T.shape == (200, len(robot.link_names), 3, 4) and T.dtype == dtype
    assert np.abs(T[..., :3].double().numpy() - R).max() < tol
    assert np.abs(T[..., 3].double().numpy() - t).max() < tol
    p = kin.task_position(torch.as_tensor(q, dtype=dtype)).double().numpy()
    assert np.abs(p - robot.task_position(q)).max() < tol
    if dtype == torch.float64:  # exact: the same per-joint formula as RobotModel.link_matrices
        assert np.abs(T[..., 3].numpy() - t).max() < 1e-12


def test_held_joints_and_custom_chains_match_numpy(rng):
    """Joints held at non-zero values fold into constants, active joints in any order."""
    from hybridmp.robot import bundled_robot_path

    path = bundled_robot_path(BUNDLED_ROBOTS["widowx"].urdf)
    robot = RobotModel(path, active_joints=["joint_4", "joint_2"], fixed_joints={"joint_1": 0.3, "joint_3": -0.7},
                       ee_link="wrist_2_link", ee_offset=(0.01, 0.02, 0.03))
    q = robot.random_configurations(50, rng)
    T = TorchKinematics(robot).transforms(torch.as_tensor(q))
    np.testing.assert_allclose(T.numpy(), robot.link_matrices(q)[..., :3, :], atol=1e-12)
    np.testing.assert_allclose(robot.ee_position_torch(torch.as_tensor(q)).numpy(), robot.ee_position(q), atol=1e-12)


def test_robot_wrappers_follow_the_dtype_of_q(widowx, rng):
    q = widowx.random_configurations(8, rng)
    R, t = widowx.link_frames_torch(torch.as_tensor(q, dtype=torch.float32))
    assert R.dtype == t.dtype == torch.float32
    np.testing.assert_allclose(t.double().numpy(), widowx.link_transforms(q)[1], atol=1e-5)
    origins = widowx.link_origins_torch(torch.as_tensor(q))
    np.testing.assert_allclose(origins.numpy(), widowx.link_transforms(q)[1], atol=1e-12)


def test_gradient_matches_finite_differences(widowx, rng):
    kin = TorchKinematics(widowx)
    q = torch.tensor(widowx.random_configurations(6, rng), requires_grad=True)
    weights = torch.as_tensor(rng.normal(size=(len(widowx.link_names), 3, 4)))
    assert torch.autograd.gradcheck(lambda x: (kin.transforms(x) * weights).sum(), (q,))


def test_constants_are_buffers_that_follow_to(widowx):
    kin = TorchKinematics(widowx, dtype=torch.float32)
    assert not [k for k, v in vars(kin).items() if isinstance(v, torch.Tensor)]  # every tensor is a buffer
    assert not kin.state_dict()  # non-persistent: nothing added to the state of modules holding one
    kin64 = kin.to(torch.float64)
    floats = [b for b in kin64.buffers() if b.is_floating_point()]
    assert floats and all(b.dtype == torch.float64 for b in floats)
    meta = TorchKinematics(widowx).to("meta")
    assert all(b.device.type == "meta" for b in meta.buffers())
    out = meta.transforms(torch.zeros(5, widowx.dof, dtype=torch.float64, device="meta"))
    assert out.device.type == "meta" and out.shape == (5, len(widowx.link_names), 3, 4)
