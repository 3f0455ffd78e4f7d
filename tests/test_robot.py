import numpy as np
import pytest
import torch
import yourdfpy

from hybridmp.errors import InvalidConfigurationError, UnknownRobotError
from hybridmp.robot import (
    BUNDLED_ROBOTS,
    RobotModel,
    bundled_robot_path,
    resolve_robot,
    robot_record,
)


@pytest.mark.parametrize("name", sorted(BUNDLED_ROBOTS))
def test_fk_matches_yourdfpy(name, rng):
    robot = RobotModel.from_name(name)
    ref = yourdfpy.URDF.load(str(robot.urdf_path))
    actuated = list(ref.actuated_joint_names)
    q = robot.random_configurations(60, rng)
    T = robot.link_matrices(q)
    worst = 0.0
    for i in range(len(q)):
        cfg = np.array([robot.fixed_joint_values.get(n, 0.0) for n in actuated])
        for j, n in enumerate(robot.joint_names):
            cfg[actuated.index(n)] = q[i, j]
        ref.update_cfg(cfg)
        for li, link in enumerate(robot.link_names):
            worst = max(worst, np.abs(ref.get_transform(link) - T[i, li]).max())
    assert worst < 1e-9


def _fd_jacobian(robot, q, h=1e-6):
    eye = np.eye(robot.dof)
    return np.stack([(robot.task_position(q + h * eye[i]) - robot.task_position(q - h * eye[i])) / (2 * h)
                     for i in range(robot.dof)], axis=-1)


@pytest.mark.parametrize("name", sorted(BUNDLED_ROBOTS))
def test_task_jacobian_matches_finite_differences(name, rng):
    robot = RobotModel.from_name(name)
    q = robot.random_configurations(40, rng)
    p, J = robot.task_jacobian(q)
    np.testing.assert_allclose(p, robot.task_position(q), atol=1e-12)
    assert J.shape == (40, robot.task_dim, robot.dof)
    np.testing.assert_allclose(J, _fd_jacobian(robot, q), atol=1e-7)


def test_widowx_planar_setting(widowx):
    assert widowx.joint_names == ("joint_2", "joint_3", "joint_4", "joint_5")
    assert widowx.fixed_joint_values == {"joint_1": 0.0}
    assert widowx.dof == 4 and widowx.task_axes == (0, 2)
    np.testing.assert_allclose(widowx.lower, [-1.571, -1.571, -1.745, -2.617])
    np.testing.assert_allclose(widowx.upper, [1.571, 1.571, 1.745, 2.617])


def test_widowx_ee_point_at_zero(widowx):
    # joint_1..5 = 0: the forearm points along +x (joint_3's pitch of ~pi/2).
    # wrist_2 origin = (0.04825 + 0.14203 + 0.0715, 0, 0.125 + 0.14203); the ee point
    # (-0.02, 0, 0.035) in wrist_2 maps to (+0.035 in x, +0.02 in z) after the 90-degree pitch.
    p = widowx.ee_position(np.zeros(4))
    c, s = np.cos(1.570795), np.sin(1.570795)

    def pitch(v):  # rotation by joint_3's pitch about y
        return np.array([c * v[0] + s * v[2], v[1], -s * v[0] + c * v[2]])

    wrist_2 = np.array([0.04825, 0.0, 0.125 + 0.14203]) + pitch([0.0, 0.0, 0.14203 + 0.0715])
    expected = wrist_2 + pitch([-0.02, 0.0, 0.035])
    np.testing.assert_allclose(p, expected, atol=1e-12)
    np.testing.assert_allclose(widowx.task_position(np.zeros(4)), expected[[0, 2]], atol=1e-12)


def test_batched_fk_equals_single(widowx, rng):
    q = widowx.random_configurations(10, rng)
    batched = widowx.ee_position(q)
    for i in range(10):
        np.testing.assert_allclose(widowx.ee_position(q[i]), batched[i], atol=1e-14)


def test_torch_fk_matches_numpy_and_is_differentiable(widowx, rng):
    q = widowx.random_configurations(16, rng)
    qt = torch.tensor(q, dtype=torch.float64, requires_grad=True)
    p = widowx.task_position_torch(qt)
    np.testing.assert_allclose(p.detach().numpy(), widowx.task_position(q), atol=1e-12)
    p.sum().backward()
    # finite-difference check of the gradient of sum(task position)
    eps = 1e-6
    fd = np.zeros_like(q)
    for j in range(widowx.dof):
        dq = np.zeros(widowx.dof)
        dq[j] = eps
        fd[:, j] = (widowx.task_position(q + dq).sum(1) - widowx.task_position(q - dq).sum(1)) / (2 * eps)
    np.testing.assert_allclose(qt.grad.numpy(), fd, atol=1e-6)


def test_unknown_robot_name():
    with pytest.raises(UnknownRobotError, match="bundled robots"):
        RobotModel.from_name("ur5")


def test_custom_urdf_options():
    path = bundled_robot_path(BUNDLED_ROBOTS["widowx"].urdf)
    robot = RobotModel(path, active_joints=["joint_1", "joint_2"], ee_link="wrist_2_link")
    assert robot.dof == 2
    # joints not named are held at 0
    assert robot.fixed_joint_values == {"joint_3": 0.0, "joint_4": 0.0, "joint_5": 0.0}
    with pytest.raises(UnknownRobotError, match="not an actuated joint"):
        RobotModel(path, active_joints=["joint_9"])
    with pytest.raises(UnknownRobotError, match="ee_link"):
        RobotModel(path, ee_link="gripper")
    with pytest.raises(UnknownRobotError, match="not found"):
        RobotModel(path.parent / "missing.urdf")


def test_malformed_urdf(tmp_path):
    bad = tmp_path / "bad.urdf"
    bad.write_text("<robot name='x'><link name='a'/><joint name='j' type='revolute'>")
    with pytest.raises(UnknownRobotError):
        RobotModel(bad)


def test_check_configuration_shapes(widowx):
    with pytest.raises(InvalidConfigurationError, match=r"shape \(4,\)"):
        widowx.check_configuration(np.zeros(5))
    with pytest.raises(InvalidConfigurationError, match="NaN"):
        widowx.check_configuration([0.0, np.nan, 0.0, 0.0])
    with pytest.raises(InvalidConfigurationError, match="inf"):
        widowx.check_configuration([0.0, np.inf, 0.0, 0.0])
    with pytest.raises(InvalidConfigurationError, match="numeric"):
        widowx.check_configuration(["a", "b", "c", "d"])
    assert widowx.check_configuration(np.zeros((3, 4)), batch=True).shape == (3, 4)


def test_resolve_robot_and_robot_record(tmp_path, widowx):
    assert resolve_robot(widowx) is widowx
    named = resolve_robot("widowx")
    assert named.name == "widowx" and named.dof == 4 and named.task_axes == (0, 2)
    assert robot_record(named) == robot_record(widowx) == robot_record("widowx")
    # options override a bundled robot's defaults
    rolled = resolve_robot("widowx", fixed_joints={"joint_1": 0.0, "joint_5": 0.0})
    assert rolled.dof == 3 and robot_record(rolled)["active_joints"] == ["joint_2", "joint_3", "joint_4"]
    # a URDF path: default settings
    path = bundled_robot_path(BUNDLED_ROBOTS["planar2"].urdf)
    plain = resolve_robot(path)
    assert plain.task_axes == (0, 1, 2) and tuple(plain.ee_offset) == (0.0, 0.0, 0.0)
    # the record follows the URDF's content
    edited = tmp_path / "planar2.urdf"
    edited.write_text(path.read_text() + "\n<!-- edited -->\n")
    a, b = robot_record(plain), robot_record(str(edited))
    assert a["urdf_sha256"] != b["urdf_sha256"] and {**a, "urdf_sha256": 0, "name": 0} == {**b, "urdf_sha256": 0, "name": 0}
    with pytest.raises(UnknownRobotError, match="bundled robots"):
        resolve_robot("kuka")
    with pytest.raises(UnknownRobotError, match="not both"):
        resolve_robot(widowx, ee_link="wrist_2_link")
    with pytest.raises(UnknownRobotError, match="bundled name, a URDF path or a RobotModel"):
        resolve_robot(3)


def test_malformed_urdf_reports_the_xml_error(tmp_path, capfd):
    from hybridmp.robot import bundled_robot_path

    text = bundled_robot_path("widowx/widowx.urdf").read_text()
    truncated = tmp_path / "truncated.urdf"
    truncated.write_text(text[: len(text) // 2])
    cut_at_tag = tmp_path / "cut.urdf"
    cut_at_tag.write_text(text[: text.index("</link>") + len("</link>\n")])
    garbage = tmp_path / "garbage.urdf"
    garbage.write_text("this is not a URDF <<")
    other = tmp_path / "other.urdf"
    other.write_text("<sdf version='1.6'/>")
    for path, match in ((truncated, r"not well-formed XML: .*line \d+.*truncated"),
                        (cut_at_tag, r"not well-formed XML: no element found: line \d+.*truncated"),
                        (garbage, r"not well-formed XML: syntax error: line 1"),
                        (other, r"root element is <sdf>, expected <robot>")):
        with pytest.raises(UnknownRobotError, match=match):
            RobotModel(path)
    assert capfd.readouterr().err == ""  # nothing printed behind the caller's back


def test_fixed_joint_values_are_checked():
    from hybridmp.errors import JointLimitError
    from hybridmp.robot import bundled_robot_path

    urdf = bundled_robot_path("widowx/widowx.urdf")
    with pytest.raises(JointLimitError, match=r"'joint_1' is held at 5, outside its limits \[-2.617, 2.617\]"):
        RobotModel(urdf, fixed_joints={"joint_1": 5.0})
    with pytest.raises(InvalidConfigurationError, match="joint_1"):
        RobotModel(urdf, fixed_joints={"joint_1": float("nan")})
    assert RobotModel(urdf, fixed_joints={"joint_1": 2.6}).fixed_joint_values["joint_1"] == 2.6


def _panda_like(tmp_path, *, multiplier: float = 1.0, offset: float = 0.0):
    """A Panda-like arm written here: 7 revolute joints, a hand and two prismatic fingers, the
    second finger following the first (URDF <mimic>)."""
    links, joints = ['<link name="link0"><collision><origin xyz="0 0 0.05"/><geometry><box size="0.1 0.1 0.1"/>'
                     '</geometry></collision></link>'], []
    axes = ["0 0 1", "0 1 0", "0 0 1", "0 -1 0", "0 0 1", "0 -1 0", "0 0 1"]
    for i in range(1, 8):
        links.append(f'<link name="link{i}"><collision><origin xyz="0 0 0.05"/><geometry>'
                     f'<box size="0.05 0.05 0.1"/></geometry></collision></link>')
        joints.append(f'<joint name="panda_joint{i}" type="revolute"><parent link="link{i - 1}"/>'
                      f'<child link="link{i}"/><origin xyz="0 0 0.1"/><axis xyz="{axes[i - 1]}"/>'
                      f'<limit lower="-2.8" upper="2.8" effort="1" velocity="1"/></joint>')
    links.append('<link name="hand"><collision><origin xyz="0 0 0.01"/><geometry><box size="0.02 0.16 0.02"/>'
                 '</geometry></collision></link>')
    joints.append('<joint name="hand_joint" type="fixed"><parent link="link7"/><child link="hand"/>'
                  '<origin xyz="0 0 0.1"/></joint>')
    for k, sign in ((1, 1), (2, -1)):
        links.append(f'<link name="finger{k}"><collision><origin xyz="0 0 0.02"/><geometry>'
                     f'<box size="0.01 0.01 0.04"/></geometry></collision></link>')
        mimic = (f'<mimic joint="panda_finger_joint1" multiplier="{multiplier}" offset="{offset}"/>'
                 if k == 2 else "")
        joints.append(f'<joint name="panda_finger_joint{k}" type="prismatic"><parent link="hand"/>'
                      f'<child link="finger{k}"/><origin xyz="0 0 0.02"/><axis xyz="0 {sign} 0"/>'
                      f'<limit lower="0" upper="0.04" effort="1" velocity="1"/>{mimic}</joint>')
    path = tmp_path / "panda_like.urdf"
    path.write_text('<?xml version="1.0"?>\n<robot name="panda_like">' + "".join(links + joints) + "</robot>")
    return path


ARM = [f"panda_joint{i}" for i in range(1, 8)]


def test_mimic_joints_follow_their_held_leader(tmp_path):
    import hybridmp as hm

    path = _panda_like(tmp_path)
    planner = hm.Planner(str(path), active_joints=ARM, policy=None,
                         fixed_joints={"panda_finger_joint1": 0.02, "panda_finger_joint2": 0.02})
    robot = planner.robot
    assert robot.dof == 7
    q = np.zeros(7)
    f1, f2 = robot.link_pose(q, "finger1"), robot.link_pose(q, "finger2")
    assert np.isclose(f1[1, 3], 0.02) and np.isclose(f2[1, 3], -0.02)  # both fingers open 2 cm
    start, goal = np.full(7, 0.3), np.full(7, -0.3)
    res = planner.plan(start, goal, [hm.Box((0.3, 0.0, 0.4), (0.05, 0.05, 0.05))], timeout=10.0)
    assert res.success and np.array_equal(res.path[0], start)
    with pytest.raises(UnknownRobotError, match="so it is at 0.02, not 0.03"):
        RobotModel(path, active_joints=ARM, fixed_joints={"panda_finger_joint1": 0.02, "panda_finger_joint2": 0.03})


def test_mimic_joints_follow_an_active_leader_in_every_kinematics(tmp_path, rng):
    import torch

    from hybridmp import collision_kernels as ck
    from hybridmp.collision import CollisionWorld
    from hybridmp.collision_audit import audit

    path = _panda_like(tmp_path, multiplier=0.5, offset=0.01)
    robot = RobotModel(path, active_joints=[*ARM, "panda_finger_joint1"])
    assert robot.dof == 8 and "panda_finger_joint2" not in robot.joint_names
    q = robot.random_configurations(50, rng)
    T = robot.link_matrices(q)
    f2 = robot.link_index("finger2")
    # finger 2 slides along -y of the hand by 0.5 * q[finger 1] + 0.01
    hand = T[:, robot.link_index("hand")]
    local = np.linalg.solve(hand, T[:, f2])[:, :3, 3]
    np.testing.assert_allclose(local[:, 1], -(0.5 * q[:, 7] + 0.01), atol=1e-12)
    np.testing.assert_allclose(local[:, 2], 0.02, atol=1e-12)
    # the Jacobian of the hand's point sums the mimic joints' columns into their leader's
    _, J = robot.task_jacobian(q)
    np.testing.assert_allclose(J, _fd_jacobian(robot, q), atol=1e-7)
    torch_T = robot.link_frames_torch(torch.as_tensor(q))
    np.testing.assert_allclose(torch_T[1].numpy(), T[..., :3, 3], atol=1e-12)
    world = CollisionWorld(robot, [])
    R, t = ck.primitive_poses_batch(q, world.pair_table.ft, world.pair_table.it)
    np.testing.assert_allclose(t, world.primitive_poses(q)[1], atol=1e-12)
    report = audit(world.with_obstacles([]), states=2000, segments=1000, rng=rng)
    assert report.sound, report
    with pytest.raises(UnknownRobotError, match="mimics 'panda_finger_joint1'"):
        RobotModel(path, active_joints=[*ARM, "panda_finger_joint2"])
