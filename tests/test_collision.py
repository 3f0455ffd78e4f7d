import numpy as np
import pytest
import trimesh
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hybridmp.collision import CollisionWorld, interpolate
from hybridmp.errors import InvalidConfigurationError, InvalidObstacleError
from hybridmp.geometry import Box, MeshObstacle
from hybridmp.scenarios import fixed_workspace


def test_self_collision_fraction(widowx, rng):
    # The real arm folds onto its base in roughly one random configuration in seven.
    world = CollisionWorld(widowx)
    q = widowx.random_configurations(4000, rng)
    frac = world.in_collision_batch(q).mean()
    assert 0.05 < frac < 0.30, frac
    assert CollisionWorld(widowx, self_collision=False).in_collision_batch(q).mean() == 0.0


def test_zero_configuration_is_free(widowx):
    world = CollisionWorld(widowx)
    assert world.is_valid(np.zeros(4))
    assert world.clearance(np.zeros(4)) > 0.01


def test_box_blocks_the_arm(widowx):
    q = np.zeros(4)
    tip = widowx.ee_position(q)
    world = CollisionWorld(widowx, [Box(center=tip, size=(0.05, 0.05, 0.05))])
    assert not world.is_valid(q)
    assert world.clearance(q) == 0.0
    far = CollisionWorld(widowx, [Box(center=(0.0, 0.0, 2.0), size=(0.1, 0.1, 0.1))], self_collision=False)
    assert far.is_valid(q)
    # clearance to a far box is the distance between it and the highest point of the arm
    assert 1.0 < far.clearance(q) < 2.0
    # with self-collision on, clearance also counts the gaps between non-adjacent links
    assert 0.0 < CollisionWorld(widowx).clearance(q) < far.clearance(q)


def test_mesh_obstacle_matches_box(widowx, rng):
    box = Box(center=(0.2, 0.0, 0.3), size=(0.06, 0.1, 0.06), rpy=(0.0, 0.4, 0.0))
    mesh = trimesh.creation.box(extents=box.size)
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = box.rotation, box.center
    mesh.apply_transform(T)
    a = CollisionWorld(widowx, [box])
    b = CollisionWorld(widowx, [MeshObstacle(mesh)])
    q = widowx.random_configurations(500, rng)
    np.testing.assert_array_equal(a.is_valid_batch(q), b.is_valid_batch(q))


def test_batch_and_single_state_checks_agree(hard_world, rng):
    q = hard_world.robot.random_configurations(300, rng)
    batch = hard_world.is_valid_batch(q)
    single = np.array([hard_world.is_valid(x) for x in q])
    np.testing.assert_array_equal(batch, single)
    assert 0.1 < batch.mean() < 0.95


def test_joint_limits_make_states_invalid(simple_world):
    q = np.zeros(4)
    q[0] = simple_world.robot.upper[0] + 0.01
    assert not simple_world.is_valid(q)
    assert not simple_world.is_motion_valid(np.zeros(4), q)


def test_clearance_is_exact_distance(widowx):
    # A box plane below the base: clearance = gap between the base's bottom (z=0) and the box.
    world = CollisionWorld(widowx, [Box(center=(0.0, 0.0, -0.5 - 0.03), size=(2.0, 2.0, 1.0))],
                           self_collision=False)
    q = np.array([0.0, 0.0, 0.0, 0.0])
    bottoms = [g["t"][2] - (g["length"] / 2 if g["kind"] == "cylinder" else g["size"][2] / 2)
               for g in world.primitive_geometry() if g["link"] == "arm_base_link"]
    assert world.clearance(q) == pytest.approx(0.03 + min(bottoms), abs=1e-7)


def _corner_tunnel_case(world, rng, tries=4000):
    """Find a 0.025-rad step and a 3 mm cube that a corner of the arm clips between the two
    ends of the step (free at both ends, hit in between)."""
    robot = world.robot
    geo = world.primitive_geometry()
    boxes = [i for i, g in enumerate(geo) if g["kind"] == "box"]
    signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], float)
    for _ in range(tries):
        q0 = robot.random_configurations(1, rng)[0]
        d = rng.normal(size=robot.dof)
        q1 = np.clip(q0 + 0.025 * d / np.linalg.norm(d), robot.lower, robot.upper)
        pi = boxes[rng.integers(len(boxes))]
        corner = signs[rng.integers(8)] * 0.5 * geo[pi]["size"]
        R, c = world.primitive_poses(0.5 * (q0 + q1))
        point = c[pi] + R[pi] @ corner
        inward = -(R[pi] @ np.sign(corner))
        cube = Box(center=point + 0.001 * inward / np.linalg.norm(inward), size=(0.003, 0.003, 0.003))
        w = world.with_obstacles([cube])
        if w.is_valid(q0) and w.is_valid(q1) and not w.is_motion_valid_sampled(q0, q1, resolution=0.0005):
            return w, q0, q1
    raise AssertionError("no tunnelling case found")


def test_thin_box_between_samples_is_caught(widowx):
    world, q0, q1 = _corner_tunnel_case(CollisionWorld(widowx), np.random.default_rng(3))
    assert world.is_motion_valid_sampled(q0, q1, resolution=0.05)  # sampling the ends only tunnels
    assert not world.is_motion_valid(q0, q1)


def test_free_motion_is_accepted(widowx):
    world = CollisionWorld(widowx, [Box(center=(0.0, 0.0, 2.0), size=(0.1, 0.1, 0.1))])
    assert world.is_motion_valid(np.zeros(4), np.array([0.3, -0.2, 0.4, 1.0]))


def test_batch_motion_check_agrees_with_single(hard_world, rng):
    robot = hard_world.robot
    q0 = robot.random_configurations(200, rng)
    q0 = q0[hard_world.is_valid_batch(q0)]
    d = rng.normal(size=q0.shape)
    q1 = np.clip(q0 + 0.3 * d / np.linalg.norm(d, axis=1, keepdims=True), robot.lower, robot.upper)
    batch = hard_world.is_motion_valid_batch(q0, q1)
    single = np.array([hard_world.is_motion_valid(a, b) for a, b in zip(q0, q1)])
    np.testing.assert_array_equal(batch, single)
    assert 0 < batch.sum() < len(batch)


_HARD = fixed_workspace("hard").obstacles


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])
@given(
    u=st.lists(st.floats(0.0, 1.0), min_size=4, max_size=4),
    direction=st.lists(st.floats(-1.0, 1.0), min_size=4, max_size=4),
    length=st.sampled_from([0.025, 0.05, 0.1, 0.25, 0.6]),
)
def test_certified_check_never_accepts_a_colliding_segment(hard_world, u, direction, length):
    robot = hard_world.robot
    q0 = robot.lower + np.asarray(u) * (robot.upper - robot.lower)
    d = np.asarray(direction)
    if np.linalg.norm(d) < 1e-3:
        d = np.ones(4)
    q1 = np.clip(q0 + length * d / np.linalg.norm(d), robot.lower, robot.upper)
    certified = hard_world.is_motion_valid(q0, q1)
    dense = bool(np.all(hard_world.is_valid_batch(interpolate(q0, q1, 0.0005))))
    if certified:
        assert dense, (q0.tolist(), q1.tolist())


def test_certified_check_near_obstacles_many_segments(hard_world):
    # Segments that start close to an obstacle (clearance < 3 cm), where tunnelling would bite.
    robot = hard_world.robot
    rng = np.random.default_rng(7)
    q = robot.random_configurations(6000, rng)
    q = q[hard_world.is_valid_batch(q)]
    near = [x for x in q[:1500] if hard_world.clearance(x) < 0.03][:300]
    assert len(near) >= 200
    accepted = 0
    for q0 in near:
        d = rng.normal(size=4)
        q1 = np.clip(q0 + rng.choice([0.025, 0.1, 0.3]) * d / np.linalg.norm(d), robot.lower, robot.upper)
        if hard_world.is_motion_valid(q0, q1):
            accepted += 1
            assert np.all(hard_world.is_valid_batch(interpolate(q0, q1, 0.0005)))
    assert accepted > 50  # the check is not trivially rejecting everything


def test_bad_obstacles():
    with pytest.raises(InvalidObstacleError, match="positive"):
        Box(center=(0, 0, 0), size=(0.1, 0.0, 0.1))
    with pytest.raises(InvalidObstacleError, match="positive"):
        Box(center=(0, 0, 0), size=(0.1, -0.1, 0.1))
    with pytest.raises(InvalidObstacleError, match="finite"):
        Box(center=(0, np.nan, 0), size=(0.1, 0.1, 0.1))
    with pytest.raises(InvalidObstacleError, match="shape"):
        Box(center=(0, 0), size=(0.1, 0.1, 0.1))
    with pytest.raises(InvalidObstacleError, match="no triangles"):
        MeshObstacle(trimesh.Trimesh(vertices=np.zeros((0, 3)), faces=np.zeros((0, 3), int)))


def test_bad_obstacle_list(widowx):
    with pytest.raises(InvalidObstacleError, match="obstacle 1"):
        CollisionWorld(widowx, [Box((0, 0, 1), (0.1, 0.1, 0.1)), "box"])


def test_motion_check_shapes(simple_world):
    with pytest.raises(InvalidConfigurationError):
        simple_world.is_motion_valid(np.zeros(4), np.zeros(3))
    with pytest.raises(InvalidConfigurationError):
        simple_world.is_motion_valid_batch(np.zeros((2, 4)), np.zeros((3, 4)))


def test_clearance_of_axis_aligned_boxes_is_not_overestimated(planar2):
    # python-fcl 0.7's box-box distance over-estimates some axis-aligned pairs (fcl issue
    # #508: here it says 0.076 m for a 0.047 m gap); the world must give the exact gap.
    # planar2 at q = 0 stands upright: its top link is a 0.03-wide box ending at z = 0.45.
    lid = Box(center=(0.049, 0.0, 0.586), size=(0.041, 0.089, 0.181))
    world = CollisionWorld(planar2, [lid], self_collision=False)
    gap_x = (0.049 - 0.041 / 2) - 0.015
    gap_z = (0.586 - 0.181 / 2) - 0.45
    assert world.clearance(np.zeros(2)) == pytest.approx(np.hypot(gap_x, gap_z), abs=1e-9)


def test_world_group_matches_each_world(widowx):
    from hybridmp.collision import WorldGroup
    from hybridmp.scenarios import vision_workspaces

    base = CollisionWorld(widowx)
    worlds = [base.with_obstacles(ws.obstacles) for ws in vision_workspaces(6, seed=2, robot=widowx)]
    worlds.append(base.with_obstacles([]))  # a world with no obstacles pads the group
    group = WorldGroup(worlds)
    rng = np.random.default_rng(4)
    idx = rng.integers(len(worlds), size=300)
    q0 = widowx.random_configurations(300, rng)
    d = rng.normal(size=q0.shape)
    q1 = np.clip(q0 + 0.1 * d / np.linalg.norm(d, axis=1, keepdims=True), widowx.lower, widowx.upper)
    got = group.is_motion_valid_batch(idx, q0, q1)
    want = np.array([worlds[i].is_motion_valid(a, b) for i, a, b in zip(idx, q0, q1)])
    np.testing.assert_array_equal(got, want)
    assert 0 < got.sum() < len(got)
    with pytest.raises(InvalidObstacleError, match="share one robot"):
        WorldGroup([base, CollisionWorld(widowx, self_collision=False)])


def _urdf(tmp_path, body: str):
    path = tmp_path / "r.urdf"
    path.write_text(f"<robot name='r'>{body}</robot>")
    from hybridmp.robot import RobotModel

    return path, RobotModel


_LIMIT = "<limit lower='-3' upper='3' effort='1' velocity='1'/>"


def test_held_prismatic_joint_counts_in_the_motion_bound(tmp_path):
    # base -j1 (revolute about y)- a -slide (prismatic along z, held at 0.5)- b [small box]
    path, RobotModel = _urdf(tmp_path, f"""
        <link name='base'/><link name='a'/>
        <link name='b'><collision><geometry><box size='0.01 0.01 0.01'/></geometry></collision></link>
        <joint name='j1' type='revolute'><parent link='base'/><child link='a'/><axis xyz='0 1 0'/>{_LIMIT}</joint>
        <joint name='slide' type='prismatic'><parent link='a'/><child link='b'/><axis xyz='0 0 1'/>{_LIMIT}</joint>""")
    robot = RobotModel(path, fixed_joints={"slide": 0.5})
    box = Box(center=(0.5 * np.sin(0.2), 0.0, 0.5 * np.cos(0.2)), size=(0.05, 0.05, 0.05))
    world = CollisionWorld(robot, [box])
    assert not world.is_valid(np.array([0.2]))
    assert not world.is_motion_valid(np.array([0.0]), np.array([1.0]))


def test_obstacle_inside_the_cylinder_enclosure_is_not_missed(tmp_path):
    # a 20 um cube just outside a cylinder but inside its enclosing 24-gon prism
    path, RobotModel = _urdf(tmp_path, f"""
        <link name='base'/>
        <link name='a'><collision><origin xyz='0 0 0.3'/><geometry><cylinder radius='0.02' length='0.1'/></geometry></collision></link>
        <joint name='j1' type='revolute'><parent link='base'/><child link='a'/><axis xyz='0 1 0'/>{_LIMIT}</joint>""")
    robot = RobotModel(path)
    a = np.radians(7.5)
    world = CollisionWorld(robot, [Box(center=(0.02002 * np.cos(a), 0.02002 * np.sin(a), 0.3), size=(2e-5,) * 3)])
    assert not world.is_valid(np.array([3.5e-4]))
    assert not world.is_motion_valid(np.array([-3.5e-4]), np.array([3.5e-4]))
    assert world.clearance(np.array([0.0])) <= 2e-5


def test_accepted_segments_keep_the_tolerance(widowx):
    world = CollisionWorld(widowx, fixed_workspace("hard").obstacles, tolerance=0.02)
    rng = np.random.default_rng(8)
    q0 = widowx.random_configurations(3000, rng)
    q0 = q0[world.is_valid_batch(q0)][:400]
    d = rng.normal(size=q0.shape)
    q1 = np.clip(q0 + 0.3 * d / np.linalg.norm(d, axis=1, keepdims=True), widowx.lower, widowx.upper)
    ok = world.is_motion_valid_batch(q0, q1)
    assert 20 < ok.sum() < len(ok)
    worst = min(world.clearance(x) for a, b in zip(q0[ok][:40], q1[ok][:40]) for x in interpolate(a, b, 0.02))
    assert worst >= 0.02


def test_world_group_with_an_empty_world_and_no_self_pairs(widowx):
    from hybridmp.collision import WorldGroup

    w0 = CollisionWorld(widowx, [], self_collision=False)
    w1 = w0.with_obstacles([Box((0.3, 0.0, 0.1), (0.05, 0.05, 0.05))])
    got = WorldGroup([w0, w1]).is_motion_valid_batch([0, 1], np.zeros((2, 4)), np.full((2, 4), 0.1))
    np.testing.assert_array_equal(got, [w0.is_motion_valid(np.zeros(4), np.full(4, 0.1)),
                                        w1.is_motion_valid(np.zeros(4), np.full(4, 0.1))])
