"""Pictures of planning scenes in the world XZ plane (matplotlib, Agg only).

The robots hybridmp plans for move in the world XZ plane, so a scene is drawn looking along the
world y axis: x to the right, z up, both in metres. Every 3-D shape (robot collision primitive or
obstacle) is drawn as the convex hull of its projection on XZ.

Only matplotlib's object-oriented API is used (:class:`matplotlib.figure.Figure` with a
:class:`~matplotlib.backends.backend_agg.FigureCanvasAgg`): no pyplot, no global state, safe to
call from threads and headless machines.

Main entry points:

* :func:`draw_scene` -- a :class:`~matplotlib.figure.Figure` of obstacles, the arm, a path and
  the start/goal;
* :func:`save_png` / :func:`save_gif` -- the same written to disk (a still, or an animation of the
  arm moving along a path);
* :func:`image_figure` -- a grey-scale occupancy image with world-coordinate axes;
* :func:`xz_outline` -- the XZ outline polygon of one primitive.

The geometry behind the pictures (XZ outlines, path resampling, goal parsing, the arm drawer)
lives in the private :mod:`hybridmp._viz_geometry`; :func:`xz_outline` and :data:`TRACE_STEP`
are defined there and importable from here.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.colors import to_rgba
from matplotlib.figure import Figure
from matplotlib.legend_handler import HandlerTuple
from matplotlib.patches import Circle, Patch, Polygon

from ._viz_geometry import (
    _Z_ARM,
    _Z_GHOST,
    _Z_GOAL,
    _Z_MARKER,
    _Z_OBSTACLE,
    _Z_TRACE,
    LINK_EDGE,  # noqa: F401 -- kept importable from hybridmp.viz with the other colours
    TRACE_STEP,
    _arc_length,
    _ArmDrawer,
    _at_arc,
    _check_path,
    _densify,
    _ee_xz,
    _obstacle_outline,
    _parse_goal,
    xz_outline,
)
from .errors import InvalidOptionError

if TYPE_CHECKING:  # pragma: no cover
    from .collision import CollisionWorld

log = logging.getLogger(__name__)

__all__ = [
    "DPI",
    "FIGSIZE",
    "FINAL_ALPHA",
    "GHOST_ALPHA",
    "GHOST_COLOR",
    "GIF_DPI",
    "OBSTACLE_COLOR",
    "TRACE_STEP",
    "draw_scene",
    "image_figure",
    "save_gif",
    "save_png",
    "xz_outline",
]

FIGSIZE: tuple[float, float] = (8.0, 4.4)
"""Default figure size of :func:`draw_scene`, inches (at :data:`DPI`: 960 x 528 pixels)."""
DPI: int = 120
"""Default resolution of :func:`draw_scene` and :func:`save_png`, dots per inch."""
GIF_DPI: int = 80
"""Default resolution of :func:`save_gif` frames, dots per inch."""
OBSTACLE_COLOR = "#a0a0a0"
"""Fill colour of obstacles (RGB 160, 160, 160)."""
OBSTACLE_EDGE = "#505050"
START_COLOR = "#2ca02c"
GOAL_COLOR = "#d62728"
TRACE_COLOR = "#1f3a93"
GHOST_COLOR = TRACE_COLOR
"""Colour of the ghost arms along a path (and of the arm at its end)."""
GHOST_ALPHA = (0.08, 0.3)
"""Opacity of the first and of the last ghost before the end: ghosts darken from start to end."""
FINAL_ALPHA = 0.5
"""Opacity of the arm at the end of the path, drawn with a thicker outline so it stands out."""
DEFAULT_BOUNDS = ((-0.5, 0.5), (0.0, 0.55))


# ---------------------------------------------------------------------------------- paths
def _frame_count(length: float, max_frames: int) -> int:
    """Frames of an animation of a path of joint-space length ``length`` (radians).

    ``max_frames`` for any path longer than ``(max_frames - 1) * TRACE_STEP``; shorter paths get
    one frame per :data:`TRACE_STEP` (at least 2); a zero-length path gets 1.
    """
    if length <= 0.0:
        return 1
    return int(min(max_frames, max(2, math.ceil(length / TRACE_STEP) + 1)))


# ---------------------------------------------------------------------------------- ghosts
def _ghost_styles(n: int) -> list[dict[str, Any]]:
    """Drawing styles of ``n`` ghost arms in time order: one colour, darker along the path;
    the last one (the end of the path) more opaque, with a thicker outline."""
    lo, hi = GHOST_ALPHA
    styles = [{"facecolor": GHOST_COLOR, "edgecolor": GHOST_COLOR, "linewidth": 0.6,
               "alpha": lo + (hi - lo) * (k / max(n - 2, 1))} for k in range(n - 1)]
    # The end pose: a translucent fill with an opaque black outline, drawn above the solid
    # start arm so that neither hides the other where they overlap.
    styles.append({"facecolor": to_rgba(GHOST_COLOR, FINAL_ALPHA), "edgecolor": "black", "linewidth": 1.6,
                   "alpha": None})
    return styles


def _ghost_legend(styles: list[dict[str, Any]]) -> list[Any]:
    """Legend handles drawn exactly like the ghosts: the faintest, middle and darkest ghost
    side by side, and the end pose."""
    handles: list[Any] = []
    along = styles[:-1]
    if along:
        picks = sorted({0, len(along) // 2, len(along) - 1})
        swatches = tuple(Patch(**along[k]) for k in picks)
        handles.append((swatches, "arm along path (start → end)"))
    handles.append((Patch(**styles[-1]), "arm at path end"))
    return handles


# ---------------------------------------------------------------------------------- figures
def _new_axes(figsize: tuple[float, float], dpi: float) -> tuple[Figure, Axes]:
    fig = Figure(figsize=figsize, dpi=dpi, layout="constrained")
    FigureCanvasAgg(fig)
    return fig, fig.add_subplot()


def _check_bounds(bounds: Any) -> np.ndarray:
    try:
        b = np.asarray(bounds, float)
    except (TypeError, ValueError) as exc:
        raise InvalidOptionError(f"bounds must be ((xmin, xmax), (zmin, zmax)), got {bounds!r}") from exc
    if b.shape != (2, 2) or not np.all(np.isfinite(b)) or not np.all(b[:, 0] < b[:, 1]):
        raise InvalidOptionError(f"bounds must be ((xmin, xmax), (zmin, zmax)) with min < max, got {bounds!r}")
    return b


def _setup_axes(ax: Axes, bounds: np.ndarray, title: str | None) -> None:
    ax.set_xlim(*bounds[0])
    ax.set_ylim(*bounds[1])
    ax.set_aspect("equal", adjustable="box")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("z [m]")
    ax.grid(True, color="0.92", linewidth=0.6, zorder=0)
    ax.set_axisbelow(True)
    if title:
        ax.set_title(title)


def _draw_static(ax: Axes, world: CollisionWorld, arm: _ArmDrawer, *, start: np.ndarray | None,
                 goal: Any, goal_tolerance: float, goal_space: str) -> None:
    """Obstacles, the start marker and the goal."""
    for i, obstacle in enumerate(world.obstacles):
        ax.add_patch(Polygon(_obstacle_outline(obstacle), closed=True, facecolor=OBSTACLE_COLOR,
                             edgecolor=OBSTACLE_EDGE, linewidth=1.0, zorder=_Z_OBSTACLE,
                             label="obstacle" if i == 0 else None))
    robot = world.robot
    if goal is not None:
        kind, value, radius = _parse_goal(robot, goal, goal_tolerance, goal_space)
        if kind == "joint":
            arm.draw(ax, value, alpha=0.35, zorder=_Z_GOAL, moving_only=True, edgecolor=GOAL_COLOR,
                     fill=False, linewidth=1.0)
            gx, gz = _ee_xz(robot, value)
            ax.plot([gx], [gz], marker="*", markersize=12, color=GOAL_COLOR, linestyle="none",
                    zorder=_Z_MARKER, label="goal")
        else:
            ax.add_patch(Circle(tuple(value), radius, facecolor=GOAL_COLOR, alpha=0.18, edgecolor="none",
                                zorder=_Z_GOAL))
            ax.add_patch(Circle(tuple(value), radius, facecolor="none", edgecolor=GOAL_COLOR, linewidth=1.5,
                                zorder=_Z_MARKER, label=f"goal (±{radius:.3g} m)"))
            ax.plot([value[0]], [value[1]], marker="+", markersize=8, color=GOAL_COLOR, linestyle="none",
                    zorder=_Z_MARKER)
    if start is not None:
        sx, sz = _ee_xz(robot, start)
        ax.plot([sx], [sz], marker="o", markersize=8, color=START_COLOR, markeredgecolor="black",
                linestyle="none", zorder=_Z_MARKER, label="start")


def _finish_legend(ax: Axes, extra: Sequence[tuple[Any, str]] = ()) -> None:
    """The legend, outside the axes on the right; ``extra`` adds ``(handle, label)`` entries
    (a tuple handle shows its patches side by side)."""
    handles, labels = ax.get_legend_handles_labels()
    for h, label in extra:
        handles.append(h)
        labels.append(label)
    if handles:
        ax.legend(handles, labels, loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0.0,
                  fontsize=7, frameon=True, handler_map={tuple: HandlerTuple(ndivide=None, pad=0.0)})


def draw_scene(
    world: CollisionWorld,
    *,
    q: Any = None,
    path: Any = None,
    start: Any = None,
    goal: Any = None,
    goal_tolerance: float = 0.04,
    goal_space: str = "auto",
    ax: Axes | None = None,
    title: str | None = None,
    ghosts: int = 6,
    bounds: Sequence[Sequence[float]] = DEFAULT_BOUNDS,
    figsize: tuple[float, float] = FIGSIZE,
    dpi: float = DPI,
) -> Figure:
    """Draw a planning scene in the world XZ plane.

    Args:
        world: the robot and obstacles.
        q: configuration ``(dof,)`` (radians) at which the arm is drawn solid. Default: ``start``,
            else the first waypoint of ``path``; no arm if all three are None.
        path: joint path ``(T, dof)``, radians. Drawn as the end-effector trace (the path is
            interpolated every :data:`TRACE_STEP` radians before forward kinematics) plus
            ``ghosts`` translucent arms spread evenly along it (by joint-space arc length),
            in :data:`GHOST_COLOR`, fading in from start to end (opacity :data:`GHOST_ALPHA`);
            the last one, at the end of the path, is more opaque with a black outline. The
            legend shows the same swatches.
        start: start configuration ``(dof,)``; a green marker at its end-effector point.
            Default: the first waypoint of ``path``.
        goal: a joint goal ``(dof,)`` (red star at its end-effector point and a faint red arm),
            or a task-space goal: a point ``(task_dim,)`` metres (radius ``goal_tolerance``) or
            any object with ``.position`` and ``.tolerance`` -- a red disc of that radius.
        goal_tolerance: radius (metres) of a task-space goal given as a plain point.
        goal_space: ``"auto"`` (a goal of length ``dof`` is a joint goal, anything else a task
            goal -- so for a 2-DoF arm a plain length-2 goal is a joint goal), ``"joint"`` or
            ``"task"``.
        ax: draw into these axes (its figure is returned) instead of a new figure.
        title: axes title.
        ghosts: number of ghost arms along ``path`` (0 for none).
        bounds: ``((xmin, xmax), (zmin, zmax))`` plot limits, metres.
        figsize: size in inches of a new figure.
        dpi: resolution of a new figure (also used by :func:`save_png`), so that
            ``ax.transData`` maps metres to the pixels of the saved image.

    Returns:
        The :class:`~matplotlib.figure.Figure` (with an Agg canvas when created here).

    Raises:
        InvalidConfigurationError: ``q``, ``start``, ``path`` or ``goal`` has a bad shape or
            holds NaN/inf.
        InvalidOptionError: bad ``bounds``, ``ghosts`` or ``goal_space``.
    """
    robot = world.robot
    b = _check_bounds(bounds)
    if isinstance(ghosts, bool) or not isinstance(ghosts, (int, np.integer)) or ghosts < 0:
        raise InvalidOptionError(f"ghosts must be a non-negative integer, got {ghosts!r}")
    path_arr = None if path is None else _check_path(robot, path)
    start_arr = robot.check_configuration(start, "start") if start is not None else (
        path_arr[0] if path_arr is not None else None)
    q_arr = robot.check_configuration(q, "q") if q is not None else start_arr

    if ax is None:
        fig, ax = _new_axes(figsize, dpi)
    else:
        fig = ax.figure
    _setup_axes(ax, b, title)
    arm = _ArmDrawer(world)
    _draw_static(ax, world, arm, start=start_arr, goal=goal, goal_tolerance=goal_tolerance,
                 goal_space=goal_space)

    extra: list[Any] = []
    if path_arr is not None:
        fine, arc = _densify(path_arr)
        trace = _ee_xz(robot, fine)
        ax.plot(trace[:, 0], trace[:, 1], color=TRACE_COLOR, linewidth=1.6, zorder=_Z_TRACE,
                label="end-effector path")
        if ghosts and arc[-1] > 0.0:
            at = _at_arc(path_arr, _arc_length(path_arr), arc[-1] * np.arange(1, ghosts + 1) / ghosts)
            styles = _ghost_styles(int(ghosts))
            for k, (g, style) in enumerate(zip(at, styles)):
                # later ghosts on top, so the time order reads where they overlap; the end
                # pose above the solid start arm
                z = _Z_ARM + 0.5 if k == len(styles) - 1 else _Z_GHOST + 0.5 * k / ghosts
                arm.draw(ax, g, zorder=z, moving_only=True, **style)
            extra += _ghost_legend(styles)
    if q_arr is not None:
        arm.draw(ax, q_arr, label=True)
        joints = arm.joint_points(q_arr)
        ax.plot(joints[:, 0], joints[:, 1], "o", color="black", markersize=2.5, zorder=_Z_ARM + 0.1)
    _finish_legend(ax, extra)
    log.debug("drew scene: %d obstacles, path %s, q %s", len(world.obstacles),
              None if path_arr is None else path_arr.shape, q_arr)
    return fig


def save_png(world: CollisionWorld, file: str | Path, *, dpi: float = DPI, **kwargs: Any) -> Path:
    """Draw a scene with :func:`draw_scene` (``**kwargs`` are passed on) and write it as a PNG.

    The image is ``figsize * dpi`` pixels (960 x 528 by default). Returns the path written.
    """
    if "ax" in kwargs:
        raise InvalidOptionError("save_png draws its own figure; do not pass ax")
    out = Path(file)
    fig = draw_scene(world, dpi=dpi, **kwargs)
    fig.savefig(out, dpi=dpi, format="png")
    log.info("wrote %s", out)
    return out


def _frame_caption(title: str | None, k: int, n: int, delay: float, travelled: float, total: float) -> str:
    """Title of GIF frame ``k`` of ``n``: the frame and the joint-space distance travelled
    (``travelled`` of ``total`` rad). No time: a viewer would read it as planning time."""
    return (f"{title + '  ' if title else ''}frame {k + 1}/{n}: {travelled:.2f} of {total:.2f} rad "
            "along the path")


def save_gif(
    world: CollisionWorld,
    path: Any,
    file: str | Path,
    *,
    fps: float = 15,
    max_frames: int = 60,
    goal: Any = None,
    goal_tolerance: float = 0.04,
    goal_space: str = "auto",
    title: str | None = None,
    bounds: Sequence[Sequence[float]] = DEFAULT_BOUNDS,
    figsize: tuple[float, float] = FIGSIZE,
    dpi: float = GIF_DPI,
) -> Path:
    """Write an animated GIF of the arm moving along ``path``.

    The ``(T, dof)`` joint path (radians) is resampled evenly in joint-space arc length to
    ``n`` frames: ``max_frames``, or fewer for a path shorter than ``(max_frames - 1) * 0.01``
    radians (one frame per 0.01 rad, at least 2; a path that does not move gives 1 frame).
    Each frame shows the obstacles, the start marker, the goal, the end-effector trace so far
    and the arm, titled with the frame and the joint-space distance travelled
    (``frame 12/60: 1.42 of 3.10 rad along the path``; no time, which would read as planning
    time). Every frame has the same layout
    (computed once). Frames are rendered with Agg and written with Pillow, looping forever.

    Args:
        world: the robot and obstacles.
        path: joint path ``(T, dof)``, radians.
        file: output file.
        fps: frames per second (> 0).
        max_frames: most frames (>= 1).
        goal, goal_tolerance, goal_space, title, bounds, figsize: as in :func:`draw_scene`.
        dpi: frame resolution (frames are ``figsize * dpi`` pixels).

    Returns:
        The path written.

    Raises:
        InvalidConfigurationError: bad ``path`` or ``goal`` shape.
        InvalidOptionError: bad ``fps``, ``max_frames`` or ``bounds``.
    """
    from PIL import Image

    robot = world.robot
    path_arr = _check_path(robot, path)
    if not (isinstance(fps, (int, float, np.number)) and math.isfinite(fps) and fps > 0):
        raise InvalidOptionError(f"fps must be a positive number, got {fps!r}")
    if isinstance(max_frames, bool) or not isinstance(max_frames, (int, np.integer)) or max_frames < 1:
        raise InvalidOptionError(f"max_frames must be a positive integer, got {max_frames!r}")
    b = _check_bounds(bounds)

    arc = _arc_length(path_arr)
    n = _frame_count(float(arc[-1]), int(max_frames))
    s_frames = np.linspace(0.0, arc[-1], n)
    frames_q = _at_arc(path_arr, arc, s_frames)
    fine, fine_arc = _densify(path_arr)
    trace = _ee_xz(robot, fine)
    frames_ee = _ee_xz(robot, frames_q)

    fig, ax = _new_axes(figsize, dpi)
    _setup_axes(ax, b, None)
    arm = _ArmDrawer(world)
    _draw_static(ax, world, arm, start=path_arr[0], goal=goal, goal_tolerance=goal_tolerance,
                 goal_space=goal_space)
    (line,) = ax.plot([], [], color=TRACE_COLOR, linewidth=1.6, zorder=_Z_TRACE, label="end-effector path")
    patches = arm.draw(ax, frames_q[0], label=True)
    (joint_dots,) = ax.plot([], [], "o", color="black", markersize=2.5, zorder=_Z_ARM + 0.1)
    # GIF stores frame delays in hundredths of a second.
    duration = max(round(100.0 / float(fps)), 1) * 10

    def caption(k: int) -> str:
        return _frame_caption(title, k, n, duration / 1000.0, float(s_frames[k]), float(arc[-1]))

    heading = ax.set_title(caption(n - 1))
    _finish_legend(ax)
    # Lay the figure out once, then freeze it: the constrained layout of the first draw
    # differs from the later ones (the title's size is only known after a draw), which made
    # the first frame jump.
    fig.canvas.draw()
    fig.canvas.draw()
    fig.set_layout_engine("none")

    images = []
    for k in range(n):
        q = frames_q[k]
        for patch, xy in zip(patches, arm.outlines(q)):
            patch.set_xy(xy)
        upto = trace[fine_arc <= s_frames[k] + 1e-12]
        upto = np.vstack([upto, frames_ee[k][None]])
        line.set_data(upto[:, 0], upto[:, 1])
        jp = arm.joint_points(q)
        joint_dots.set_data(jp[:, 0], jp[:, 1])
        heading.set_text(caption(k))
        fig.canvas.draw()
        rgb = np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()
        images.append(Image.fromarray(rgb))
    out = Path(file)
    images[0].save(out, format="GIF", save_all=True, append_images=images[1:], duration=duration, loop=0)
    log.info("wrote %s (%d frames, %d ms each)", out, n, duration)
    return out


def image_figure(
    image: Any,
    *,
    extent: Sequence[Sequence[float]] = ((-0.5, 0.5), (0.0, 0.5)),
    ax: Axes | None = None,
    title: str | None = None,
    figsize: tuple[float, float] = (6.0, 3.6),
    dpi: float = DPI,
) -> Figure:
    """Show a grey-scale occupancy image with world-coordinate axes.

    Args:
        image: 2-D array ``(H, W)`` (for example a workspace's 55 x 111 occupancy image); row 0
            is the top of the picture (largest z), column 0 the left (smallest x). Values in
            ``[0, 1]`` are shown with 0 white (free) and 1 black (occupied); other ranges are
            scaled to their min/max.
        extent: ``((xmin, xmax), (zmin, zmax))`` in metres covered by the outer edges of the
            image's pixels.
        ax: draw into these axes instead of a new figure.
        title: axes title.
        figsize, dpi: size (inches) and resolution of a new figure.

    Returns:
        The :class:`~matplotlib.figure.Figure`.

    Raises:
        InvalidOptionError: ``image`` is not a finite 2-D numeric array, or ``extent`` is bad.
    """
    try:
        img = np.asarray(image, dtype=float)
    except (TypeError, ValueError) as exc:
        raise InvalidOptionError(f"image must be a 2-D numeric array, got {type(image).__name__}") from exc
    if img.ndim != 2 or img.size == 0 or not np.all(np.isfinite(img)):
        raise InvalidOptionError(f"image must be a non-empty finite 2-D array, got shape {img.shape}")
    e = _check_bounds(extent)
    lo, hi = (0.0, 1.0) if img.min() >= 0.0 and img.max() <= 1.0 else (float(img.min()), float(img.max()))
    if ax is None:
        fig, ax = _new_axes(figsize, dpi)
    else:
        fig = ax.figure
    ax.imshow(img, cmap="gray_r", vmin=lo, vmax=hi if hi > lo else lo + 1.0, origin="upper",
              extent=(e[0, 0], e[0, 1], e[1, 0], e[1, 1]), interpolation="nearest")
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("z [m]")
    if title:
        ax.set_title(title)
    return fig
