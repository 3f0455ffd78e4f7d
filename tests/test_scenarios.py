import math

import fcl
import numpy as np
import pytest

from hybridmp.collision import CollisionWorld
from hybridmp.errors import InvalidOptionError
from hybridmp.geometry import Box
from hybridmp.scenarios import (
    IMAGE_SHAPE,
    SCENARIOS,
    SPLITS,
    VISION_HELD_OUT_WORKSPACES,
    VISION_TRAIN_WORKSPACES,
    Workspace,
    challenging_mask,
    draw_uniform_queries,
    fixed_workspace,
    is_challenging,
    load_scenario,
    occupancy_image,
    paper_box,
    pixel_centers,
    sample_queries,
    scenario_workspaces,
    split_workspaces,
    vision_split,
    vision_workspaces,
)


def test_fixed_workspaces_box_convention():
    simple, hard = fixed_workspace("simple"), fixed_workspace("hard")
    assert len(simple.obstacles) == 1 and len(hard.obstacles) == 3
    box = simple.obstacles[0]
    cx, cz, sx, sz, theta = simple.params[0]
    assert box.center == pytest.approx((cx, 0.0, cz))
    assert box.size == pytest.approx((2 * 0.7 * sx, 0.02, 2 * 0.7 * sz))
    assert box.rpy == pytest.approx((0.0, theta, 0.0))
    with pytest.raises(InvalidOptionError):
        fixed_workspace("medium")
    with pytest.raises(InvalidOptionError):
        load_scenario("maze")


def test_paper_box_rotation_about_y():
    b = paper_box(0.0, 0.3, 0.05, 0.01, math.pi / 2)
    # rotated by 90 degrees about y, the long side (along the box x) points along world z
    corners = b.corners()
    assert np.ptp(corners[:, 2]) == pytest.approx(0.07)
    assert np.ptp(corners[:, 0]) == pytest.approx(0.014)


def test_vision_generator_follows_the_paper():
    ws = vision_workspaces(1000, seed=0)
    assert len(ws) == 1000
    again = vision_workspaces(5, seed=0)
    assert [w.params for w in again] == [w.params for w in ws[:5]]
    assert vision_workspaces(5, seed=1)[0].params != ws[0].params
    train, test = vision_split(ws)
    assert len(train) == 800 and len(test) == 200
    counts = np.array([len(w.obstacles) for w in ws])
    assert set(counts) <= {2, 3, 4, 5}
    assert 0.42 < np.mean(counts == 3) < 0.58 and 0.32 < np.mean(counts == 4) < 0.48
    ref = np.array([0.355, 0.078]) - np.array([0.0, 0.125])
    base = math.atan2(ref[1], ref[0])
    for w in ws[:200]:
        for cx, cz, sx, sz, theta in w.params:
            v = np.array([cx, cz - 0.125])
            assert 0.2 <= np.linalg.norm(v) <= 0.3
            angle = (math.atan2(v[1], v[0]) - base) % (2 * math.pi)
            assert 0.0 <= angle <= math.pi + 1e-12
            assert 0.01 <= sx <= 0.1 and 0.01 <= sz <= 0.1 and 0.0 <= theta <= math.pi / 2


def test_vision_generator_draws_other_families_on_request():
    """Out-of-distribution families (the generalisation report): more boxes, larger, off-centre;
    the paper's family is untouched by the options' defaults."""
    assert [w.params for w in vision_workspaces(5, seed=0, box_counts=(2, 3, 4, 5),
                                                count_p=(0.05, 0.5, 0.4, 0.05))] == \
        [w.params for w in vision_workspaces(5, seed=0)]
    many = vision_workspaces(60, seed=4, box_counts=(6, 7, 8), name="ood")  # other counts: uniform
    assert {len(w.obstacles) for w in many} == {6, 7, 8} and many[0].name == "ood-0"
    big = vision_workspaces(60, seed=4, size_scale=1.5)
    sides = np.array([p[2:4] for w in big for p in w.params])
    assert sides.min() >= 0.015 and sides.max() <= 0.15 and sides.max() > 0.12
    far = vision_workspaces(60, seed=4, radius=(0.3, 0.36))
    r = np.array([math.hypot(p[0], p[1] - 0.125) for w in far for p in w.params])
    assert r.min() >= 0.3 - 1e-12 and r.max() <= 0.36 + 1e-12
    for bad in ({"box_counts": ()}, {"box_counts": (0, 2)}, {"count_p": (0.5, 0.5)}, {"radius": (0.3, 0.2)},
                {"size_scale": 0.0}):
        with pytest.raises(InvalidOptionError):
            vision_workspaces(3, **bad)


def test_vision_workspaces_leave_the_arm_room(widowx):
    ws = vision_workspaces(20, seed=3, robot=widowx)
    q = widowx.random_configurations(200, np.random.default_rng(0))
    for w in ws:
        assert CollisionWorld(widowx, w.obstacles).is_valid_batch(q).mean() >= 0.05


def test_challenging_queries(hard_world):
    rng = np.random.default_rng(5)
    qs = sample_queries(hard_world, 50, rng)
    centers = np.array([[b.center[0], b.center[2]] for b in hard_world.obstacles])
    robot = hard_world.robot
    for q in qs:
        assert hard_world.is_valid(q.start) and hard_world.is_valid(q.goal_config)
        s = robot.task_position(q.start)
        np.testing.assert_allclose(robot.task_position(q.goal_config), q.goal)
        span = np.linalg.norm(q.goal - s)
        assert span > 0.04
        assert np.any((np.linalg.norm(centers - s, axis=1) <= span) & (np.linalg.norm(centers - q.goal, axis=1) <= span))
    # the rule itself
    assert is_challenging(np.array([0.0, 0.0]), np.array([1.0, 0.0]), np.array([[0.5, 0.1]]))
    assert not is_challenging(np.array([0.0, 0.0]), np.array([1.0, 0.0]), np.array([[1.5, 0.0]]))
    assert not is_challenging(np.array([0.0, 0.0]), np.array([0.03, 0.0]), np.array([[0.01, 0.0]]))


@pytest.mark.parametrize("name", ["simple", "hard"])
def test_image_agrees_with_collision_geometry(name):
    ws = fixed_workspace(name)
    img = occupancy_image(ws.obstacles, supersample=1)
    assert img.shape == IMAGE_SHAPE == (55, 111)
    X, Z = pixel_centers()
    probe = fcl.CollisionObject(fcl.Sphere(1e-6), fcl.Transform())
    boxes = [fcl.CollisionObject(fcl.Box(*b.size), fcl.Transform(b.rotation, np.asarray(b.center))) for b in ws.obstacles]
    occupied = 0
    for i in range(IMAGE_SHAPE[0]):
        for j in range(IMAGE_SHAPE[1]):
            probe.setTranslation(np.array([X[i, j], 0.0, Z[i, j]]))
            hit = any(fcl.collide(probe, b, fcl.CollisionRequest(), fcl.CollisionResult()) for b in boxes)
            assert hit == (img[i, j] == 1.0), (i, j)
            occupied += hit
    assert occupied > 5


def test_grey_image_and_orientation():
    # a box in the top-left corner of the region shows in the image's top-left corner
    box = Box(center=(-0.45, 0.0, 0.45), size=(0.05, 0.02, 0.05))
    img = occupancy_image([box])
    assert img.dtype == np.float32 and 0.0 <= img.min() and img.max() <= 1.0
    assert img[4:7, 4:7].min() == 1.0 and img[0, 0] == 0.0 and img[-10:, -10:].sum() == 0.0
    assert ((img > 0) & (img < 1)).any()  # partial pixels on the edges are grey
    # area is preserved: covered fraction * region area = box cross-section
    assert img.sum() * (1.0 / 111) * (0.5 / 55) == pytest.approx(0.05 * 0.05, rel=0.05)


def _reference_image(obstacles, supersample: int) -> np.ndarray:
    """The occupancy image the slow way: every supersample point of the window tested."""
    from hybridmp.scenarios import IMAGE_X, IMAGE_Z

    rows, cols = IMAGE_SHAPE
    offs = (np.arange(supersample) + 0.5) / supersample
    xs = IMAGE_X[0] + (np.arange(cols)[:, None] + offs).reshape(-1) * (IMAGE_X[1] - IMAGE_X[0]) / cols
    zs = IMAGE_Z[1] - (np.arange(rows)[:, None] + offs).reshape(-1) * (IMAGE_Z[1] - IMAGE_Z[0]) / rows
    X, Z = np.meshgrid(xs, zs)
    pts = np.stack([X, np.zeros_like(X), Z], axis=-1)
    inside = np.zeros(X.shape, bool)
    for o in obstacles:
        inside |= (o.contains(pts) if isinstance(o, Box) else
                   o.mesh.contains(pts.reshape(-1, 3)).reshape(X.shape))
    return inside.reshape(rows, supersample, cols, supersample).mean(axis=(1, 3)).astype(np.float32)


@pytest.mark.parametrize("supersample", [4, 3])
def test_image_matches_every_point_tested(supersample):
    # the image tests only the points near each obstacle: the same pixels, bit for bit, as
    # testing every point, for rotated, overlapping and window-crossing boxes and a mesh
    import trimesh

    from hybridmp.geometry import MeshObstacle

    rng = np.random.default_rng(7)
    scenes = [vision_workspaces(seed=0)[i].obstacles for i in range(5)]
    for _ in range(12):
        scenes.append(tuple(Box(tuple(rng.uniform([-0.6, -0.05, -0.1], [0.6, 0.05, 0.6])),
                                tuple(rng.uniform(0.005, 0.3, 3)), tuple(rng.uniform(-3, 3, 3)))
                            for _ in range(int(rng.integers(1, 7)))))
    mesh = trimesh.creation.icosphere(subdivisions=2, radius=0.06)
    mesh.apply_translation((0.1, 0.0, 0.3))
    scenes.append((MeshObstacle(mesh), scenes[-1][0]))
    for obstacles in scenes:
        img = occupancy_image(obstacles, supersample=supersample)
        assert np.array_equal(img, _reference_image(obstacles, supersample))
    assert img.sum() > 10  # the scene with the mesh covers pixels


def test_reachable_queries_are_solvable(widowx):
    from hybridmp.ompl_planner import OMPLPlanner
    from hybridmp.scenarios import reachable_configurations

    ws = vision_split(vision_workspaces(robot=widowx, seed=0))[1][0]
    world = CollisionWorld(widowx, ws.obstacles)
    rng = np.random.default_rng(0)
    start = sample_queries(world, 1, rng)[0].start
    nodes = reachable_configurations(world, start, rng)
    assert len(nodes) > 20 and np.all(world.is_valid_batch(nodes))
    for q in sample_queries(world, 3, rng, reachable=True):
        assert OMPLPlanner(world).plan(q.start, q.goal_config, timeout=5.0).success


# ------------------------------------------------------------------ the authors' query distribution
def _check_uniform_queries(world, qs, *, challenging=True):
    robot = world.robot
    S = np.array([q.start for q in qs])
    G = np.array([q.goal_config for q in qs])
    goals = np.array([q.goal for q in qs])
    assert np.all(world.is_valid_batch(S)) and np.all(world.is_valid_batch(G))
    assert np.all(robot.within_limits(S)) and np.all(robot.within_limits(G))
    np.testing.assert_allclose(robot.task_position(G), goals, atol=1e-12)
    assert np.all(robot.ee_position(S)[:, 2] > 0) and np.all(robot.ee_position(G)[:, 2] > 0)  # z > 0
    centers = Workspace("w", world.obstacles).obstacle_centers
    st = robot.task_position(S)
    if challenging:
        assert all(is_challenging(a, b, centers) for a, b in zip(st, goals))
    assert np.all(np.linalg.norm(goals - st, axis=1) > 0.04)
    return S, G, np.linalg.norm(goals - st, axis=1)


def test_uniform_queries_are_valid_challenging_and_above_the_floor(hard_world):
    qs = draw_uniform_queries(hard_world, 1000, np.random.default_rng(0), workspace=3)
    assert len(qs) == 1000 and all(q.workspace == 3 for q in qs)
    _check_uniform_queries(hard_world, qs)
    again = draw_uniform_queries(hard_world, 1000, np.random.default_rng(0), workspace=3)
    assert all(np.array_equal(a.start, b.start) and np.array_equal(a.goal_config, b.goal_config)
               for a, b in zip(qs, again))
    # sample_queries' default is this sampler
    via = sample_queries(hard_world, 5, np.random.default_rng(1))
    direct = draw_uniform_queries(hard_world, 5, np.random.default_rng(1))
    assert all(np.array_equal(a.goal_config, b.goal_config) for a, b in zip(via, direct))
    assert draw_uniform_queries(hard_world, 0, np.random.default_rng(0)) == []
    with pytest.raises(InvalidOptionError, match="query method"):
        sample_queries(hard_world, 1, np.random.default_rng(0), method="grid")


def test_uniform_start_and_goal_are_independent_and_uniform(hard_world):
    """Without the challenging filter the pairs are independent draws of the valid, z > 0
    configurations: no start-goal correlation, and both marginals match a plain rejection sample."""
    robot = hard_world.robot
    qs = draw_uniform_queries(hard_world, 3000, np.random.default_rng(2), challenging=False)
    S, G, _ = _check_uniform_queries(hard_world, qs, challenging=False)
    for j in range(robot.dof):
        assert abs(np.corrcoef(S[:, j], G[:, j])[0, 1]) < 0.08, j
    ref = robot.random_configurations(40_000, np.random.default_rng(3))
    ref = ref[(robot.ee_position(ref)[:, 2] > 0) & hard_world.is_valid_batch(ref)]
    sd = ref.std(axis=0)
    for X in (S, G):
        assert np.all(np.abs(X.mean(axis=0) - ref.mean(axis=0)) < 4 * sd / np.sqrt(len(X)))
        assert np.all(np.abs(X.std(axis=0) - sd) < 0.05 * sd)
        assert np.all(X.min(axis=0) < robot.lower + 0.05 * (robot.upper - robot.lower))
        assert np.all(X.max(axis=0) > robot.upper - 0.05 * (robot.upper - robot.lower))


def test_uniform_goals_lie_further_than_the_tree_samplers(hard_world):
    """The authors' pairs span about 0.43 m on hard (median), the tree sampler's about 0.29 m."""
    uniform = draw_uniform_queries(hard_world, 1000, np.random.default_rng(4))
    tree = sample_queries(hard_world, 8, np.random.default_rng(4), method="tree")
    assert all(np.array_equal(a.goal_config, b.goal_config)
               for a, b in zip(tree, sample_queries(hard_world, 2, np.random.default_rng(4), reachable=True)))
    _, _, d_uniform = _check_uniform_queries(hard_world, uniform)
    robot = hard_world.robot
    d_tree = np.linalg.norm(robot.task_position(np.array([q.start for q in tree]))
                            - np.array([q.goal for q in tree]), axis=1)
    assert np.median(d_uniform) > 0.38
    assert np.median(d_uniform) > np.median(d_tree) + 0.08


def test_challenging_mask_matches_is_challenging(rng):
    s = rng.uniform(-0.5, 0.5, (500, 2))
    g = rng.uniform(-0.5, 0.5, (500, 2))
    centers = rng.uniform(-0.5, 0.5, (3, 2))
    mask = challenging_mask(s, g, centers)
    assert mask.dtype == bool and 0 < mask.sum() < 500
    assert mask.tolist() == [is_challenging(a, b, centers) for a, b in zip(s, g)]
    assert not challenging_mask(s, g, np.empty((0, 2))).any()


def test_scenario_names_and_split_ranges_have_one_home(widowx):
    assert SCENARIOS == ("simple", "hard", "vision") and SPLITS == ("train", "test", "validation")
    assert split_workspaces("hard", "test") == range(1)
    assert split_workspaces("vision", "train") == VISION_TRAIN_WORKSPACES == range(800)
    assert split_workspaces("vision", "validation") == VISION_HELD_OUT_WORKSPACES == range(800, 1000)
    with pytest.raises(InvalidOptionError, match="simple, hard, vision"):
        split_workspaces("maze", "test")
    with pytest.raises(InvalidOptionError, match="train, test, validation"):
        split_workspaces("vision", "dev")
    assert scenario_workspaces("hard")[0].params == fixed_workspace("hard").params
    assert load_scenario("simple").workspaces[0].params == fixed_workspace("simple").params
