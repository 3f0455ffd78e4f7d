"""The paper's workspaces: fixed ``simple`` and ``hard``, the random ``vision`` family, the
challenging-query samplers and the 55x111 occupancy image.

This module is the one home of the scenario names (:data:`SCENARIOS`), the query-set split names
(:data:`SPLITS`) and the vision family's workspace split (:data:`VISION_TRAIN_WORKSPACES`,
:data:`VISION_HELD_OUT_WORKSPACES`, :func:`split_workspaces`); the vision family always comes
from its own ``workspace_seed`` (default :data:`VISION_WORKSPACE_SEED`), never from an
experiment's seed.

Queries. :func:`draw_uniform_queries` draws them the authors' way: start and goal
configurations independent and uniform within the joint limits, both valid, start and goal
end-effector points above the floor (z > 0), and challenging (:func:`is_challenging`). It is
vectorised (thousands of queries a second) and is the default of :func:`sample_queries`; the
older way, a goal taken from a random tree grown from the start
(:func:`reachable_configurations`), stays available as ``method="tree"``.

Box convention. The paper's authors stored each box as ``(center_x, center_z, side_x, side_z,
theta)`` and multiplied each side by 0.7 when loading, then passed it to the simulator as a
*half* extent. hybridmp keeps the simulator's (collision) reading: the box's full size along its
own x axis is ``2 * 0.7 * side_x`` (likewise z), its thickness along y is 0.02 m, and it is
rotated by ``theta`` about the world y axis (``rpy=(0, theta, 0)``). Occupancy images are drawn
from exactly the same boxes, so what the policy sees is what the collision checker tests.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from numba import njit

from .collision import CollisionWorld
from .errors import InvalidOptionError
from .geometry import Box, MeshObstacle, Obstacle
from .robot import RobotModel

SIDE_SCALE = 0.7
"""Factor the authors applied to every stored side length."""
THICKNESS = 0.02
"""Full box thickness along y (m)."""

IMAGE_SHAPE = (55, 111)
"""(rows, columns) of the occupancy image."""
IMAGE_X = (-0.5, 0.5)
"""World x range (m) covered by the image columns, left to right."""
IMAGE_Z = (0.0, 0.5)
"""World z range (m) covered by the image rows, bottom to top (row 0 is the top, z = 0.5)."""

GOAL_TOLERANCE = 0.04
"""Distance (m) of the end-effector point to the goal that counts as reached."""

# Obstacle figures of the paper's fixed workspaces: (center_x, center_z, side_x, side_z, theta).
_FIXED = {
    "simple": [
        (0.07594453562484582, 0.40132549314536625, 0.08972291045787252, 0.02132579099750269, 0.5073497407407829),
    ],
    "hard": [
        (-0.015600530314605725, 0.3815686931312881, 0.06051720874926647, 0.031595362424980254, 0.44640866069928176),
        (-0.2639301407596243, 0.19137343346711688, 0.06620918769422199, 0.07311964687027067, 0.49666947854374277),
        (0.12125023443611699, 0.3316286907276146, 0.03453702324022941, 0.013662605269010942, 1.0425917443644306),
    ],
}

# Vision generator figures (paper, supplementary).
_VISION_PIVOT = np.array([0.0, 0.125])
_VISION_REF = np.array([0.355, 0.078])
_VISION_RADIUS = (0.2, 0.3)
_VISION_SIDE = (0.01, 0.1)
_VISION_COUNTS = (2, 3, 4, 5)
_VISION_COUNT_P = (0.05, 0.5, 0.4, 0.05)
VISION_SIZE = 1000
"""Number of vision workspaces; the first 800 are for training, the last 200 for testing."""
VISION_TRAIN = 800
"""Number of vision training workspaces (the first ones of the family)."""
VISION_WORKSPACE_SEED = 0
"""Default seed of the vision workspace family (independent of any experiment seed)."""

SCENARIOS = ("simple", "hard", "vision")
"""Scenario names."""
SPLITS = ("train", "test", "validation")
"""Query-set split names, in generation order."""
VISION_TRAIN_WORKSPACES = range(VISION_TRAIN)
"""Vision workspaces of the train split (0..799)."""
VISION_HELD_OUT_WORKSPACES = range(VISION_TRAIN, VISION_SIZE)
"""Vision workspaces of the test and validation splits (800..999)."""
QUERY_METHODS = ("uniform", "tree")
"""Query samplers of :func:`sample_queries`: the authors' independent uniform pairs, or a goal
from a random tree grown from the start."""


def paper_box(center_x: float, center_z: float, side_x: float, side_z: float, theta: float) -> Box:
    """A :class:`Box` from the authors' stored figures (see the module docstring)."""
    return Box(center=(center_x, 0.0, center_z),
               size=(2 * SIDE_SCALE * side_x, THICKNESS, 2 * SIDE_SCALE * side_z),
               rpy=(0.0, theta, 0.0))


@dataclass(frozen=True)
class Workspace:
    """A fixed set of obstacles (the ``F`` of the paper's workspace ``W = (F, c0, g)``)."""

    name: str
    obstacles: tuple[Obstacle, ...]
    params: tuple[tuple[float, ...], ...] = ()
    """The stored ``(center_x, center_z, side_x, side_z, theta)`` of each box, if any."""

    @property
    def obstacle_centers(self) -> np.ndarray:
        """``(O, 2)`` obstacle centres in the XZ plane (m)."""
        out = []
        for o in self.obstacles:
            c = np.asarray(o.center) if isinstance(o, Box) else np.asarray(o.mesh.bounds).mean(axis=0)
            out.append((c[0], c[2]))
        return np.array(out, float).reshape(-1, 2)

    def image(self, *, supersample: int = 4) -> np.ndarray:
        """The 55x111 grey-scale occupancy image (float32 in [0, 1], see :func:`occupancy_image`)."""
        return occupancy_image(self.obstacles, supersample=supersample)


@dataclass(frozen=True)
class Query:
    """A start configuration and an end-effector goal (with one configuration reaching it)."""

    start: np.ndarray
    """``(dof,)`` start configuration (rad)."""
    goal_config: np.ndarray
    """``(dof,)`` a valid configuration whose end-effector point is :attr:`goal`."""
    goal: np.ndarray
    """``(task_dim,)`` goal point in task space (m)."""
    workspace: int = 0
    """Index of the workspace (for the vision family)."""


def fixed_workspace(name: str) -> Workspace:
    """The paper's ``"simple"`` (one box) or ``"hard"`` (three boxes, a narrow passage) workspace."""
    if name not in _FIXED:
        raise InvalidOptionError(f"unknown fixed workspace {name!r}; choose 'simple' or 'hard'")
    params = tuple(_FIXED[name])
    return Workspace(name, tuple(paper_box(*p) for p in params), params)


def vision_workspaces(
    n: int = VISION_SIZE,
    *,
    seed: int = VISION_WORKSPACE_SEED,
    robot: RobotModel | None = None,
    min_free_fraction: float = 0.05,
    box_counts: Sequence[int] = _VISION_COUNTS,
    count_p: Sequence[float] | None = None,
    radius: tuple[float, float] = _VISION_RADIUS,
    size_scale: float = 1.0,
    name: str = "vision",
) -> list[Workspace]:
    """The paper's random obstacle configurations.

    Each box centre lies at a distance ``U(0.2, 0.3)`` from ``(x=0, z=0.125)`` along a ray at an
    angle ``U(0, pi)`` measured (counter-clockwise in the XZ plane, toward +z) from the
    direction of ``(0.355, 0.078) - (0, 0.125)``; stored sides ``U(0.01, 0.1)``; rotation
    ``U(0, pi/2)``; 2/3/4/5 boxes with probabilities 0.05/0.5/0.4/0.05. With ``robot`` given, a
    configuration that leaves fewer than ``min_free_fraction`` of random robot configurations
    collision-free (e.g. a box through the fixed base) is redrawn.

    The keyword options other than ``seed`` and ``robot`` draw *other* families, out of the
    paper's distribution (left at their defaults, the family is the paper's, the same for a
    seed): ``box_counts`` with probabilities ``count_p`` (left out: the paper's probabilities
    for the paper's counts, uniform for other counts), the centres' ``radius`` range (m) around
    the pivot, and ``size_scale`` times the sides.

    Returns ``n`` workspaces named ``<name>-<i>``; by convention the first 800 train, the rest test.
    """
    if n <= 0:
        raise InvalidOptionError(f"n must be positive, got {n}")
    counts = tuple(int(c) for c in box_counts)
    if not counts or min(counts) < 1:
        raise InvalidOptionError(f"box_counts must be positive integers, got {box_counts!r}")
    if count_p is None:
        probs = np.asarray(_VISION_COUNT_P, float) if counts == _VISION_COUNTS else None  # None: uniform
    else:
        probs = np.asarray(count_p, float)
        if probs.shape != (len(counts),) or np.any(probs < 0) or abs(probs.sum() - 1) > 1e-9:
            raise InvalidOptionError(f"count_p must be {len(counts)} probabilities (one per box count "
                                     f"{counts}) summing to 1, got {count_p!r}")
    if not (0 <= radius[0] <= radius[1]):
        raise InvalidOptionError(f"radius must be a range (low, high) with 0 <= low <= high (m), got {radius!r}")
    if not size_scale > 0:
        raise InvalidOptionError(f"size_scale must be positive, got {size_scale!r}")
    side = (_VISION_SIDE[0] * size_scale, _VISION_SIDE[1] * size_scale)
    rng = np.random.default_rng(seed)
    d = _VISION_REF - _VISION_PIVOT
    base_angle = math.atan2(d[1], d[0])
    world = CollisionWorld(robot) if robot is not None else None
    probe = robot.random_configurations(200, np.random.default_rng(seed + 1)) if robot is not None else None
    out: list[Workspace] = []
    while len(out) < n:
        count = int(rng.choice(counts, p=probs))
        params = []
        for _ in range(count):
            r = rng.uniform(*radius)
            a = base_angle + rng.uniform(0.0, math.pi)
            cx, cz = _VISION_PIVOT + r * np.array([math.cos(a), math.sin(a)])
            sx, sz = rng.uniform(*side, size=2)
            params.append((float(cx), float(cz), float(sx), float(sz), float(rng.uniform(0.0, math.pi / 2))))
        boxes = tuple(paper_box(*p) for p in params)
        if world is not None:
            free = world.with_obstacles(boxes).is_valid_batch(probe).mean()
            if free < min_free_fraction:
                continue
        out.append(Workspace(f"{name}-{len(out)}", boxes, tuple(params)))
    return out


def vision_split(workspaces: list[Workspace]) -> tuple[list[Workspace], list[Workspace]]:
    """Split the vision family 80/20: (train, test)."""
    k = int(round(len(workspaces) * VISION_TRAIN / VISION_SIZE))
    return workspaces[:k], workspaces[k:]


def check_scenario(name: str) -> str:
    """``name`` if it is one of :data:`SCENARIOS`, else :class:`InvalidOptionError` (a ``ValueError``)."""
    if name not in SCENARIOS:
        raise InvalidOptionError(f"unknown scenario {name!r}; choose one of {', '.join(SCENARIOS)}")
    return name


def check_split(split: str) -> str:
    """``split`` if it is one of :data:`SPLITS`, else :class:`InvalidOptionError` (a ``ValueError``)."""
    if split not in SPLITS:
        raise InvalidOptionError(f"unknown split {split!r}; choose one of {', '.join(SPLITS)}")
    return split


def split_workspaces(scenario: str, split: str) -> range:
    """Indices of the workspaces whose queries make up ``split`` of ``scenario``: ``range(1)``
    for simple and hard; for vision the train workspaces (0..799) for ``train`` and the held-out
    ones (800..999) for ``test`` and ``validation``."""
    check_split(split)
    if check_scenario(scenario) != "vision":
        return range(1)
    return VISION_TRAIN_WORKSPACES if split == "train" else VISION_HELD_OUT_WORKSPACES


_FAMILIES: dict[tuple, tuple[Workspace, ...]] = {}


def scenario_workspaces(name: str, *, robot: RobotModel | None = None,
                        workspace_seed: int = VISION_WORKSPACE_SEED) -> list[Workspace]:
    """The workspaces of scenario ``name``: the one fixed workspace of simple/hard, or the 1000
    vision workspaces of :func:`vision_workspaces` drawn from ``workspace_seed`` (pass the
    ``robot`` the family is used with: it filters workspaces that leave the arm no room).

    The vision family takes about ten seconds to draw; the last few are kept in memory, keyed by
    the seed and the robot's record (name, settings, URDF sha256)."""
    if check_scenario(name) != "vision":
        return [fixed_workspace(name)]
    from .robot import robot_record

    key = (int(workspace_seed), None if robot is None else repr(sorted(robot_record(robot).items())))
    if key not in _FAMILIES:
        if len(_FAMILIES) >= 4:
            _FAMILIES.pop(next(iter(_FAMILIES)))
        _FAMILIES[key] = tuple(vision_workspaces(seed=int(workspace_seed), robot=robot))
    return list(_FAMILIES[key])


def challenging_mask(start_task: np.ndarray, goal: np.ndarray, centers: np.ndarray,
                     *, min_distance: float = GOAL_TOLERANCE) -> np.ndarray:
    """:func:`is_challenging` for ``N`` pairs at once: ``(N,)`` bool for start and goal points
    ``(N, task_dim)`` and obstacle centres ``(O, task_dim)``."""
    s = np.asarray(start_task, float)
    g = np.asarray(goal, float)
    c = np.asarray(centers, float).reshape(-1, s.shape[-1])
    span = np.linalg.norm(g - s, axis=-1)
    if len(c) == 0:
        return np.zeros(span.shape, bool)
    ds = np.linalg.norm(s[..., None, :] - c, axis=-1)
    dg = np.linalg.norm(g[..., None, :] - c, axis=-1)
    return (span > min_distance) & np.any((ds <= span[..., None]) & (dg <= span[..., None]), axis=-1)


def is_challenging(start_task: np.ndarray, goal: np.ndarray, centers: np.ndarray,
                   *, min_distance: float = GOAL_TOLERANCE) -> bool:
    """The paper's test: start and goal further apart than ``min_distance`` and some obstacle
    centre ``o`` with ``|o - s| <= |g - s|`` and ``|o - g| <= |g - s|`` (all in task space)."""
    return bool(challenging_mask(np.asarray(start_task, float)[None], np.asarray(goal, float)[None], centers,
                                 min_distance=min_distance)[0])


def draw_uniform_queries(
    world: CollisionWorld,
    n: int,
    rng: np.random.Generator,
    *,
    centers: np.ndarray | None = None,
    challenging: bool = True,
    min_height: float = 0.0,
    workspace: int = 0,
    max_tries: int = 1_000_000,
) -> list[Query]:
    """``n`` queries drawn the authors' way, vectorised (no planning).

    Start and goal configurations are independent and uniform within the joint limits; each
    must be valid (collision-free) with its end-effector point above ``min_height`` (world z,
    the authors' ``z > 0``), and the pair must be challenging (:func:`is_challenging`, with
    ``centers`` defaulting to the world's obstacle centres; ``challenging=False`` only asks the
    two points to be more than :data:`GOAL_TOLERANCE` apart). Configurations are drawn in
    batches, filtered one by one, and the survivors are paired in order — the same distribution
    as drawing independent pairs and rejecting, with far fewer collision checks. Whether the
    goal can be reached from the start is not checked (see :mod:`training.queries`).

    Raises :class:`InvalidOptionError` if ``max_tries`` candidate pairs yield too few queries.
    """
    if n < 0:
        raise InvalidOptionError(f"n must be non-negative, got {n}")
    robot = world.robot
    if centers is None:
        centers = Workspace("w", world.obstacles).obstacle_centers
    axes = list(robot.task_axes)
    starts, goals, tasks_g = [], [], []
    count = tries = 0
    while count < n:
        if tries >= max_tries:
            raise InvalidOptionError(f"found only {count} of {n} queries in {max_tries} tries")
        m = int(min(max(512, 8 * (n - count)), 50_000))  # candidate configurations this round
        q = robot.random_configurations(m, rng)
        ee = robot.ee_position(q)
        ok = ee[:, 2] > min_height
        ok[ok] = world.is_valid_batch(q[ok])
        q, task = q[ok], ee[ok][:, axes]
        half = len(q) // 2
        tries += m // 2
        if half == 0:
            continue
        s, g, ts, tg = q[:half], q[half: 2 * half], task[:half], task[half: 2 * half]
        keep = (challenging_mask(ts, tg, centers) if challenging
                else np.linalg.norm(tg - ts, axis=1) > GOAL_TOLERANCE)
        keep = np.flatnonzero(keep)[: n - count]
        starts.append(s[keep])
        goals.append(g[keep])
        tasks_g.append(tg[keep])
        count += len(keep)
    if n == 0:
        return []
    S, G, TG = np.concatenate(starts), np.concatenate(goals), np.concatenate(tasks_g)
    return [Query(S[i].copy(), G[i].copy(), TG[i].copy(), int(workspace)) for i in range(n)]


def sample_queries(
    world: CollisionWorld,
    n: int,
    rng: np.random.Generator,
    *,
    centers: np.ndarray | None = None,
    challenging: bool = True,
    method: str | None = None,
    reachable: bool = False,
    workspace: int = 0,
    max_tries: int = 200_000,
) -> list[Query]:
    """Draw ``n`` queries with valid start and goal configurations (rejection sampling).

    ``method="uniform"`` (the default) is the authors' way, :func:`draw_uniform_queries`:
    independent uniform start and goal configurations, valid, end-effector points at z > 0,
    challenging. ``method="tree"`` (or the older flag ``reachable=True``) takes the goal
    configuration from a random tree grown from the start with certified motions
    (:func:`reachable_configurations`), so a path is known to exist; its goals lie closer to
    their starts than the authors' (median end-effector distance about 0.29 m against 0.43 m
    on hard) and no z > 0 rule applies.

    With ``challenging=True`` (the paper's rule) an obstacle centre must lie between start and
    goal (see :func:`is_challenging`); ``centers`` defaults to the world's box centres.
    Raises :class:`InvalidOptionError` if ``max_tries`` candidates yield too few queries.
    """
    if method is None:
        method = "tree" if reachable else "uniform"
    elif reachable and method != "tree":
        raise InvalidOptionError(f"reachable=True asks for method='tree', got method={method!r}")
    if method not in QUERY_METHODS:
        raise InvalidOptionError(f"unknown query method {method!r}; choose one of {', '.join(QUERY_METHODS)}")
    if method == "uniform":
        return draw_uniform_queries(world, n, rng, centers=centers, challenging=challenging,
                                    workspace=workspace, max_tries=max_tries)
    robot = world.robot
    if centers is None:
        centers = Workspace("w", world.obstacles).obstacle_centers
    out: list[Query] = []
    tries = 0
    while len(out) < n:
        if tries >= max_tries:
            raise InvalidOptionError(f"found only {len(out)} of {n} queries in {max_tries} tries")
        batch = robot.random_configurations(256, rng)
        valid = batch[world.is_valid_batch(batch)]
        tries += 128
        if len(valid) < 2:
            continue
        for s in valid[:4]:
            goals = reachable_configurations(world, s, rng)
            st, gt = robot.task_position(s), robot.task_position(goals)
            ok = [k for k in range(len(goals))
                  if (is_challenging(st, gt[k], centers) if challenging
                      else np.linalg.norm(gt[k] - st) > GOAL_TOLERANCE)]
            tries += 1
            if ok:
                k = ok[int(rng.integers(len(ok)))]
                out.append(Query(s.copy(), goals[k].copy(), gt[k].copy(), workspace))
                if len(out) == n:
                    break
    return out


def reachable_configurations(
    world: CollisionWorld,
    start: np.ndarray,
    rng: np.random.Generator,
    *,
    rounds: int = 12,
    batch: int = 64,
    step: float = 0.5,
) -> np.ndarray:
    """Nodes ``(K, dof)`` of a random tree grown from ``start`` (RRT-style, batched).

    Each round draws ``batch`` random configurations, steers the nearest tree node toward each
    by at most ``step`` rad and keeps the extensions whose straight motion passes the certified
    check, so every returned node is connected to ``start`` by a valid path.
    """
    robot = world.robot
    nodes = [np.asarray(start, float)]
    tree = np.asarray(start, float)[None]
    for _ in range(rounds):
        target = robot.random_configurations(batch, rng)
        d2 = ((target[:, None, :] - tree[None]) ** 2).sum(-1)
        near = tree[np.argmin(d2, axis=1)]
        delta = target - near
        length = np.linalg.norm(delta, axis=1, keepdims=True)
        new = near + delta * np.minimum(1.0, step / np.maximum(length, 1e-12))
        ok = world.is_motion_valid_batch(near, new)
        if ok.any():
            nodes.extend(new[ok])
            tree = np.asarray(nodes)
    return tree[1:] if len(tree) > 1 else tree


@njit(cache=True)
def _mark_inside(inside, xs, zs, r0, r1, c0, c1, center, R, half):  # pragma: no cover - compiled
    """Set ``inside[r, c]`` for the points ``(xs[c], 0, zs[r])``, ``r0 <= r < r1``, ``c0 <= c < c1``,
    that lie inside or on the box of ``center``, rotation ``R`` and half sizes ``half``: the test
    of :meth:`hybridmp.geometry.Box.contains` (``|(p - c) R| <= half``, the same products and sums
    in the same order), without building the points."""
    for r in range(r0, r1):
        pz = zs[r] - center[2]
        for c in range(c0, c1):
            px, py = xs[c] - center[0], 0.0 - center[1]
            ok = True
            for k in range(3):
                if abs(px * R[0, k] + py * R[1, k] + pz * R[2, k]) > half[k]:
                    ok = False
                    break
            if ok:
                inside[r, c] = True


def occupancy_image(obstacles, *, supersample: int = 4, shape: tuple[int, int] = IMAGE_SHAPE) -> np.ndarray:
    """Grey-scale occupancy image of the XZ section (y = 0) of ``obstacles``.

    Returns a float32 array of ``shape`` (55 rows over z in [0, 0.5] top to bottom, 111 columns
    over x in [-0.5, 0.5]) whose pixels hold the fraction of the pixel covered by obstacles,
    estimated on a ``supersample x supersample`` grid of points per pixel.
    """
    if supersample < 1:
        raise InvalidOptionError(f"supersample must be >= 1, got {supersample}")
    rows, cols = shape
    dx = (IMAGE_X[1] - IMAGE_X[0]) / cols
    dz = (IMAGE_Z[1] - IMAGE_Z[0]) / rows
    offs = (np.arange(supersample) + 0.5) / supersample
    xs = IMAGE_X[0] + (np.arange(cols)[:, None] + offs[None]).reshape(-1) * dx
    zs = IMAGE_Z[1] - (np.arange(rows)[:, None] + offs[None]).reshape(-1) * dz
    inside = np.zeros((len(zs), len(xs)), bool)
    blocks = []  # pixel ranges (r0, r1, c0, c1) whose coverage changed
    full = None
    for o in obstacles:
        if isinstance(o, Box):
            # Only the points within the box's x/z extent can be inside: build and test those
            # (the same answer, a fraction of the work: the whole grid is ~100k points).
            c = o.corners()
            ci = np.flatnonzero((xs >= c[:, 0].min() - 1e-12) & (xs <= c[:, 0].max() + 1e-12))
            ri = np.flatnonzero((zs >= c[:, 2].min() - 1e-12) & (zs <= c[:, 2].max() + 1e-12))
            if len(ci) and len(ri):
                r0, r1, c0, c1 = ri[0], ri[-1] + 1, ci[0], ci[-1] + 1
                _mark_inside(inside, xs, zs, r0, r1, c0, c1, np.asarray(o.center, float), o.rotation,
                             o.half_extents)
                blocks.append((r0 // supersample, -(-r1 // supersample), c0 // supersample, -(-c1 // supersample)))
        elif isinstance(o, MeshObstacle):
            if full is None:
                X, Z = np.meshgrid(xs, zs)
                full = np.stack([X, np.zeros_like(X), Z], axis=-1).reshape(-1, 3)
            inside |= o.mesh.contains(full).reshape(inside.shape)
            blocks.append((0, rows, 0, cols))
    # A pixel's value is the mean of its supersample x supersample points (an exact count over a
    # power of two or not: the sum of booleans is an integer, divided once), computed only where
    # an obstacle reached; the rest stays 0.
    img = np.zeros((rows, cols))
    s = supersample
    for r0, r1, c0, c1 in blocks:
        img[r0:r1, c0:c1] = inside[r0 * s: r1 * s, c0 * s: c1 * s].reshape(r1 - r0, s, c1 - c0, s).mean(axis=(1, 3))
    return img.astype(np.float32)


def pixel_centers(shape: tuple[int, int] = IMAGE_SHAPE) -> tuple[np.ndarray, np.ndarray]:
    """World ``(x, z)`` of each pixel centre: two arrays of ``shape`` (m)."""
    rows, cols = shape
    dx = (IMAGE_X[1] - IMAGE_X[0]) / cols
    dz = (IMAGE_Z[1] - IMAGE_Z[0]) / rows
    x = IMAGE_X[0] + (np.arange(cols) + 0.5) * dx
    z = IMAGE_Z[1] - (np.arange(rows) + 0.5) * dz
    return np.meshgrid(x, z)


@dataclass
class ScenarioSet:
    """A named scenario: its workspaces (one for simple/hard, many for vision)."""

    name: str
    workspaces: list[Workspace] = field(default_factory=list)


def load_scenario(name: str, *, robot: RobotModel | None = None,
                  workspace_seed: int = VISION_WORKSPACE_SEED) -> ScenarioSet:
    """``"simple"``, ``"hard"`` or ``"vision"`` (1000 workspaces drawn from ``workspace_seed``;
    see :func:`scenario_workspaces`)."""
    return ScenarioSet(name, scenario_workspaces(name, robot=robot, workspace_seed=workspace_seed))
