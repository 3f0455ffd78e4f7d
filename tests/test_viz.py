"""Tests of hybridmp.viz: real robot, real files, rendered pixels."""

from __future__ import annotations

import itertools
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import matplotlib.colors
import matplotlib.patches
import numpy as np
import pytest
from matplotlib.patches import Circle
from PIL import Image

from hybridmp import viz
from hybridmp.collision import CollisionWorld
from hybridmp.errors import InvalidConfigurationError, InvalidOptionError
from hybridmp.geometry import Box
from hybridmp.robot import RobotModel

# A big box up and to the left of the arm, well away from it at the configurations used here.
BIG_BOX = Box(center=(-0.3, 0.0, 0.3), size=(0.14, 0.02, 0.14))


@pytest.fixture(scope="module")
def robot() -> RobotModel:
    return RobotModel.from_name("widowx")


@pytest.fixture(scope="module")
def world(robot: RobotModel) -> CollisionWorld:
    return CollisionWorld(robot, [BIG_BOX])


@pytest.fixture(scope="module")
def path(robot: RobotModel) -> np.ndarray:
    """A joint path (3, dof) that keeps the arm on the right of the base."""
    start = np.zeros(robot.dof)
    mid = np.zeros(robot.dof)
    mid[:3] = (0.4, -0.3, 0.5)
    end = np.zeros(robot.dof)
    end[:3] = (0.8, 0.2, 0.6)
    return np.array([start, mid, end])


def _pixel(fig, x: float, z: float) -> tuple[int, int]:
    """(column, row) of world point (x, z) in the image of ``fig`` (row 0 = top)."""
    fig.canvas.draw()  # applies the equal aspect, fixing the axes position
    ax = fig.axes[0]
    px, py = ax.transData.transform((x, z))
    height = fig.canvas.get_width_height()[1]
    return int(px), int(height - py)


def _area(poly: np.ndarray) -> float:
    x, z = poly[:, 0], poly[:, 1]
    return 0.5 * float(np.dot(x, np.roll(z, -1)) - np.dot(z, np.roll(x, -1)))


# ------------------------------------------------------------------------------- outlines
def test_box_outline_is_rotated_rectangle() -> None:
    R = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])  # 90 deg about y
    poly = viz.xz_outline("box", {"size": (0.2, 0.02, 0.1)}, R, (0.1, 0.5, 0.3))
    assert poly.shape == (4, 2)
    np.testing.assert_allclose(poly.min(axis=0), (0.05, 0.2), atol=1e-12)
    np.testing.assert_allclose(poly.max(axis=0), (0.15, 0.4), atol=1e-12)
    assert _area(poly) == pytest.approx(0.02)  # counter-clockwise, so positive


def test_cylinder_and_sphere_outlines() -> None:
    cyl = viz.xz_outline("cylinder", {"radius": 0.05, "length": 0.3}, np.eye(3), (0.0, 0.0, 1.0))
    np.testing.assert_allclose(cyl.min(axis=0), (-0.05, 0.85), atol=1e-12)
    np.testing.assert_allclose(cyl.max(axis=0), (0.05, 1.15), atol=1e-12)
    sph = viz.xz_outline("sphere", {"radius": 0.1}, np.eye(3), (0.2, 5.0, -0.1))
    np.testing.assert_allclose(np.linalg.norm(sph - (0.2, -0.1), axis=1), 0.1)
    assert _area(sph) == pytest.approx(np.pi * 0.01, rel=0.01)


def test_mesh_outline_is_convex_hull_of_vertices() -> None:
    rng = np.random.default_rng(3)
    corners = np.array([[-1, 0, -1], [1, 0, -1], [1, 0, 1], [-1, 0, 1]], float)
    inside = rng.uniform(-0.9, 0.9, size=(50, 3))
    poly = viz.xz_outline("mesh", {"vertices": np.vstack([inside, corners])}, np.eye(3), np.zeros(3))
    assert sorted(map(tuple, poly)) == sorted(map(tuple, corners[:, [0, 2]]))
    with pytest.raises(InvalidOptionError):
        viz.xz_outline("cone", {}, np.eye(3), np.zeros(3))


# ------------------------------------------------------------------------------- PNG
def test_png_size_obstacle_and_background_pixels(world: CollisionWorld, robot: RobotModel,
                                                  tmp_path: Path) -> None:
    kwargs = {"q": np.zeros(robot.dof), "title": "widowx"}
    out = viz.save_png(world, tmp_path / "scene.png", **kwargs)
    assert out == tmp_path / "scene.png" and out.is_file()
    img = Image.open(out)
    assert img.format == "PNG"
    assert img.size == (round(viz.FIGSIZE[0] * viz.DPI), round(viz.FIGSIZE[1] * viz.DPI))
    rgb = np.asarray(img.convert("RGB"))

    fig = viz.draw_scene(world, **kwargs)  # same layout as the saved file
    col, row = _pixel(fig, BIG_BOX.center[0], BIG_BOX.center[2])
    assert tuple(rgb[row, col]) == (160, 160, 160)  # viz.OBSTACLE_COLOR
    col, row = _pixel(fig, 0.425, 0.475)  # empty corner, between grid lines
    assert tuple(rgb[row, col]) == (255, 255, 255)
    # The base link (static, at the origin) is drawn in the first link colour (tab10 blue).
    col, row = _pixel(fig, 0.0, 0.0445)
    assert tuple(rgb[row, col]) == (31, 119, 180)


def test_moved_obstacle_moves_in_picture(robot: RobotModel, tmp_path: Path) -> None:
    moved = CollisionWorld(robot, [Box(center=(0.3, 0.0, 0.45), size=(0.1, 0.02, 0.1))])
    out = viz.save_png(moved, tmp_path / "moved.png", q=np.zeros(robot.dof))
    rgb = np.asarray(Image.open(out).convert("RGB"))
    fig = viz.draw_scene(moved, q=np.zeros(robot.dof))
    col, row = _pixel(fig, 0.3, 0.45)
    assert tuple(rgb[row, col]) == (160, 160, 160)
    col, row = _pixel(fig, BIG_BOX.center[0], BIG_BOX.center[2])  # nothing there now
    assert tuple(rgb[row, col]) == (255, 255, 255)


def test_trace_follows_joint_interpolation(world: CollisionWorld, robot: RobotModel,
                                           path: np.ndarray) -> None:
    fig = viz.draw_scene(world, path=path, ghosts=3)
    ax = fig.axes[0]
    (trace,) = [ln for ln in ax.lines if ln.get_label() == "end-effector path"]
    xy = np.asarray(trace.get_xydata())
    np.testing.assert_allclose(xy[0], robot.task_position(path[0]), atol=1e-12)
    np.testing.assert_allclose(xy[-1], robot.task_position(path[-1]), atol=1e-12)
    # The trace is the image of the joint-space segment, not a straight task-space line.
    halfway = robot.task_position(0.5 * (path[0] + path[1]))
    assert np.min(np.linalg.norm(xy - halfway, axis=1)) < 2e-3
    steps = np.linalg.norm(np.diff(xy, axis=0), axis=1)
    assert steps.max() < 0.01  # 0.01 rad joint steps move the tip by well under 1 cm
    # Start marker at the start end-effector point; legend present; equal aspect, labels.
    (start,) = [ln for ln in ax.lines if ln.get_label() == "start"]
    np.testing.assert_allclose(start.get_xydata()[0], robot.task_position(path[0]))
    assert ax.get_legend() is not None
    assert ax.get_xlabel() == "x [m]" and ax.get_ylabel() == "z [m]"
    assert ax.get_aspect() == 1.0
    # 3 ghosts of the moving links plus the solid arm of every link.
    n_prim = world.n_primitives
    moving = sum(1 for g in world.primitive_geometry() if robot.link_ancestor_joints(g["link"]))
    polygons = [p for p in ax.patches if type(p).__name__ == "Polygon"]
    assert len(polygons) == len(world.obstacles) + n_prim + 3 * moving


def test_task_goal_circle(world: CollisionWorld) -> None:
    fig = viz.draw_scene(world, goal=(0.3, 0.2), goal_tolerance=0.05)
    circles = [p for p in fig.axes[0].patches if isinstance(p, Circle)]
    assert circles and all(c.radius == pytest.approx(0.05) for c in circles)
    np.testing.assert_allclose(circles[0].center, (0.3, 0.2))
    goal = SimpleNamespace(position=np.array([0.25, 0.1]), tolerance=0.02)
    fig = viz.draw_scene(world, goal=goal)
    circles = [p for p in fig.axes[0].patches if isinstance(p, Circle)]
    assert circles and all(c.radius == pytest.approx(0.02) for c in circles)
    np.testing.assert_allclose(circles[0].center, (0.25, 0.1))


def test_joint_goal_marker(world: CollisionWorld, robot: RobotModel, path: np.ndarray) -> None:
    fig = viz.draw_scene(world, goal=path[-1])
    ax = fig.axes[0]
    (marker,) = [ln for ln in ax.lines if ln.get_label() == "goal"]
    np.testing.assert_allclose(marker.get_xydata()[0], robot.task_position(path[-1]))
    assert not [p for p in ax.patches if isinstance(p, Circle)]


# ------------------------------------------------------------------------------- GIF
def test_gif_frame_count_and_size(world: CollisionWorld, path: np.ndarray, tmp_path: Path) -> None:
    out = viz.save_gif(world, path, tmp_path / "motion.gif", fps=10, max_frames=7, goal=path[-1])
    assert out.is_file()
    with Image.open(out) as img:
        assert img.format == "GIF"
        assert img.n_frames == 7
        assert img.size == (round(viz.FIGSIZE[0] * viz.GIF_DPI), round(viz.FIGSIZE[1] * viz.GIF_DPI))
        assert img.info.get("loop") == 0
        assert img.info.get("duration") == 100
        first = np.asarray(img.convert("RGB")).copy()
        img.seek(img.n_frames - 1)
        last = np.asarray(img.convert("RGB"))
    assert np.mean(np.any(first != last, axis=-1)) > 0.002  # the arm moved


def test_gif_short_and_still_paths(world: CollisionWorld, robot: RobotModel, tmp_path: Path) -> None:
    q0 = np.zeros(robot.dof)
    q1 = q0.copy()
    q1[0] = 0.03  # 0.03 rad: one frame per 0.01 rad -> 4 frames
    out = viz.save_gif(world, np.array([q0, q1]), tmp_path / "short.gif", max_frames=60)
    with Image.open(out) as img:
        assert img.n_frames == 4
    out = viz.save_gif(world, np.array([q0, q0]), tmp_path / "still.gif")
    with Image.open(out) as img:
        assert img.n_frames == 1


# ------------------------------------------------------------------------------- errors
@pytest.mark.parametrize("bad", ["wide", "flat", "nan", "empty"])
def test_bad_path_shape_raises(world: CollisionWorld, robot: RobotModel, tmp_path: Path, bad: str) -> None:
    dof = robot.dof
    path = {
        "wide": np.zeros((3, dof + 1)),
        "flat": np.zeros(dof),
        "nan": np.full((2, dof), np.nan),
        "empty": np.zeros((0, dof)),
    }[bad]
    with pytest.raises(InvalidConfigurationError):
        viz.draw_scene(world, path=path)
    with pytest.raises(InvalidConfigurationError):
        viz.save_png(world, tmp_path / "bad.png", path=path)
    with pytest.raises(InvalidConfigurationError):
        viz.save_gif(world, path, tmp_path / "bad.gif")
    assert not (tmp_path / "bad.png").exists() and not (tmp_path / "bad.gif").exists()


def test_bad_goal_and_options_raise(world: CollisionWorld, robot: RobotModel) -> None:
    with pytest.raises(InvalidConfigurationError):
        viz.draw_scene(world, goal=np.zeros(robot.dof + 1))
    with pytest.raises(InvalidConfigurationError):
        viz.draw_scene(world, q=np.zeros(robot.dof - 1))
    with pytest.raises(InvalidOptionError):
        viz.draw_scene(world, bounds=((0.5, -0.5), (0.0, 0.5)))
    with pytest.raises(InvalidOptionError):
        viz.draw_scene(world, ghosts=-1)


# ------------------------------------------------------------------------------- image
def test_image_figure_orientation() -> None:
    image = np.zeros((55, 111))
    image[:10, :20] = 1.0  # top-left block: small x, large z
    fig = viz.image_figure(image)
    ax = fig.axes[0]
    assert ax.get_xlim() == pytest.approx((-0.5, 0.5)) and ax.get_ylim() == pytest.approx((0.0, 0.5))
    assert ax.get_xlabel() == "x [m]" and ax.get_ylabel() == "z [m]"
    fig.canvas.draw()
    rgb = np.asarray(fig.canvas.buffer_rgba())[..., :3]
    col, row = _pixel(fig, -0.45, 0.47)
    assert tuple(rgb[row, col]) == (0, 0, 0)
    col, row = _pixel(fig, -0.45, 0.03)
    assert tuple(rgb[row, col]) == (255, 255, 255)
    with pytest.raises(InvalidOptionError):
        viz.image_figure(np.zeros((2, 3, 4)))


def test_viz_does_not_import_pyplot() -> None:
    code = "import sys, hybridmp.viz; assert 'matplotlib.pyplot' not in sys.modules"
    root = Path(__file__).resolve().parents[1]
    subprocess.run([sys.executable, "-c", code], check=True, cwd=root)


# ------------------------------------------------------------------------------- ghosts
def _ghost_polygons(ax, world: CollisionWorld) -> list:
    ghost = np.array(matplotlib.colors.to_rgb(viz.GHOST_COLOR))
    return [p for p in ax.patches if type(p).__name__ == "Polygon"
            and np.allclose(p.get_facecolor()[:3], ghost)]


def test_ghosts_fade_in_along_the_path_and_the_end_pose_stands_out(world: CollisionWorld,
                                                                    robot: RobotModel,
                                                                    path: np.ndarray) -> None:
    ghosts = 5
    fig = viz.draw_scene(world, path=path, ghosts=ghosts)
    ax = fig.axes[0]
    moving = sum(1 for g in world.primitive_geometry() if robot.link_ancestor_joints(g["link"]))
    polys = _ghost_polygons(ax, world)
    assert len(polys) == ghosts * moving
    # drawn in time order, one arm (``moving`` polygons) per ghost
    alphas = [polys[k * moving].get_alpha() for k in range(ghosts)]
    assert all(a < b for a, b in itertools.pairwise(alphas[:-1]))  # start -> end: fainter -> darker
    assert alphas[0] == pytest.approx(viz.GHOST_ALPHA[0]) and alphas[-2] == pytest.approx(viz.GHOST_ALPHA[1])
    end = polys[-moving:]
    assert alphas[-1] is None and end[0].get_facecolor()[3] == pytest.approx(viz.FINAL_ALPHA)  # fill alpha only
    assert all(p.get_linewidth() > polys[0].get_linewidth() for p in end)
    assert min(p.get_zorder() for p in end) > max(p.get_zorder() for p in polys[:-moving])
    # the last ghost is the arm at the end of the path
    final_outlines = [p.get_xy()[:-1] for p in end]
    arm = viz._ArmDrawer(world)
    expected = [xy for xy, m in zip(arm.outlines(path[-1]), arm.moving) if m]
    for got, want in zip(final_outlines, expected):
        np.testing.assert_allclose(got, want, atol=1e-12)


def test_legend_swatches_match_the_ghosts(world: CollisionWorld, path: np.ndarray) -> None:
    fig = viz.draw_scene(world, path=path, ghosts=5)
    fig.canvas.draw()
    ax = fig.axes[0]
    leg = ax.get_legend()
    labels = [t.get_text() for t in leg.get_texts()]
    assert "arm along path (start → end)" in labels and "arm at path end" in labels
    ghost_rgb = np.array(matplotlib.colors.to_rgb(viz.GHOST_COLOR))
    swatches = [r for r in leg.findobj(matplotlib.patches.Rectangle)
                if np.allclose(r.get_facecolor()[:3], ghost_rgb)]
    drawn = {(round(p.get_facecolor()[3], 6), round(p.get_linewidth(), 6),
              tuple(np.round(p.get_edgecolor(), 6))) for p in _ghost_polygons(ax, world)}
    seen = {(round(r.get_facecolor()[3], 6), round(r.get_linewidth(), 6),
             tuple(np.round(r.get_edgecolor(), 6))) for r in swatches}
    assert len(swatches) == 4  # faintest, middle, darkest ghost + the end pose
    assert seen <= drawn and len(seen) == 4


def test_gif_frames_share_one_layout_and_name_frame_and_distance(world: CollisionWorld, path: np.ndarray,
                                                            tmp_path: Path) -> None:
    out = viz.save_gif(world, path, tmp_path / "motion.gif", fps=10, max_frames=6, goal=path[-1])

    def spines(frame: np.ndarray) -> tuple:
        dark = frame.sum(-1) < 150
        return tuple(np.flatnonzero(dark.mean(1) > 0.5)), tuple(np.flatnonzero(dark.mean(0) > 0.5))

    boxes = []
    with Image.open(out) as img:
        for k in range(img.n_frames):
            img.seek(k)
            boxes.append(spines(np.asarray(img.convert("RGB")).astype(int)))
    assert boxes[0][0] and boxes[0][1]
    assert all(b == boxes[0] for b in boxes)  # the first frame used to sit 9 px higher
    assert viz._frame_caption(None, 0, 6, 0.1, 0.0, 1.25) == "frame 1/6: 0.00 of 1.25 rad along the path"
    assert viz._frame_caption("hard", 5, 6, 0.1, 1.25, 1.25) == "hard  frame 6/6: 1.25 of 1.25 rad along the path"


def test_the_end_pose_is_drawn_above_the_start_arm_and_frames_show_no_time(world, path):
    fig = viz.draw_scene(world, path=path, ghosts=4)
    patches = fig.axes[0].patches
    solid = [p for p in patches if p.get_alpha() == 1.0 and p.get_linewidth() == 0.8]  # the start arm
    end = [p for p in patches if p.get_linewidth() == 1.6]
    assert solid and end
    assert min(p.get_zorder() for p in end) > max(p.get_zorder() for p in solid)
    assert all(matplotlib.colors.to_rgba(p.get_edgecolor())[:3] == (0.0, 0.0, 0.0) for p in end)
    assert all(p.get_facecolor()[3] < 1.0 for p in end)  # translucent: the start arm shows through
    caption = viz._frame_caption("title", 83, 113, 0.07, 1.2, 2.8)
    assert caption.startswith("title  frame 84/113") and " s" not in caption.replace(" rad", "")
