"""Features of an occupancy image that a network can read at the arm's own position.

The vision scenario gives a policy (or the DDPG-MP transition model) the 55x111 occupancy image of
the XZ section of the workspace. A small MLP over a global image embedding must learn where each
link is relative to each obstacle from scratch, and generalises poorly to unseen workspaces. These
helpers turn the image into a signed distance field (metres; negative inside obstacles) and read
it, differentiably, at points outlining the arm's collision primitives: a local, translation-
equivariant view of the same image that needs nothing but the image and forward kinematics.

- :func:`signed_distance_field`: numpy ``(H, W)`` image -> ``(H, W)`` signed distances (m).
- :func:`arm_outline_points`: points (link index, link-frame position) covering each moving
  primitive's XZ section.
- :func:`sample_field`: bilinear lookup of stacked fields at world points (torch, differentiable
  in the points).
"""

from __future__ import annotations


import numpy as np
from numba import njit

from .robot import RobotModel
from .scenarios import IMAGE_SHAPE, IMAGE_X, IMAGE_Z


def _pixel_size(shape: tuple[int, int]) -> tuple[float, float]:
    rows, cols = shape
    return (IMAGE_Z[1] - IMAGE_Z[0]) / rows, (IMAGE_X[1] - IMAGE_X[0]) / cols


def signed_distance_field(image: np.ndarray, *, threshold: float = 0.5) -> np.ndarray:
    """Signed distance (m) from each pixel centre to the obstacle boundary of an occupancy image.

    ``image`` ``(H, W)`` holds covered fractions (see :func:`hybridmp.scenarios.occupancy_image`,
    row 0 at the top z, column 0 at the smallest x); a pixel counts as occupied when its value
    exceeds ``threshold`` (default: half covered). Positive outside
    obstacles, negative inside, zero on pixel edges between free and occupied pixels. An image
    without obstacles gives a field of large positive distances (the image diagonal). Returns
    float32 ``(H, W)``.

    The distance from a pixel is the exact Euclidean distance (pixel sizes ``dz`` by ``dx``) to
    the centre of the nearest pixel of the other kind, less half a pixel: the values of
    ``scipy.ndimage.distance_transform_edt(..., sampling=(dz, dx))`` bit for bit (the same
    nearest pixel, the same arithmetic; tested), compiled (:func:`_nearest_offsets`: ~0.13 ms
    for a 55x111 image instead of scipy's ~0.35).
    """
    image = np.asarray(image, dtype=float)
    if image.ndim != 2 or not np.isfinite(image).all():
        raise ValueError(f"expected a finite (H, W) occupancy image, got shape {image.shape}")
    dz, dx = _pixel_size(image.shape)
    occupied = image > threshold
    half = 0.5 * min(dz, dx)
    if not occupied.any():
        return np.full(image.shape, np.hypot(*(np.array(image.shape) * (dz, dx))), np.float32)
    if occupied.all():
        return np.full(image.shape, -np.hypot(*(np.array(image.shape) * (dz, dx))), np.float32)
    out = np.empty(image.shape, np.float32)
    _signed_field(occupied, dz, dx, half, out)
    return out


@njit(cache=True)
def _nearest_offsets(feature, dz, dx, di, dj):  # pragma: no cover - compiled
    """Integer offsets ``(di, dj)`` ``(H, W)`` from each pixel to the nearest ``feature`` pixel
    (rows ``dz`` apart, columns ``dx``; at least one feature pixel): an exact separable
    transform. Down each column the nearest feature row; then along each row the lower envelope
    of the columns' parabolas ``(row offset * dz)^2 + ((j - j') * dx)^2`` (Felzenszwalb and
    Huttenlocher). The envelope's breakpoints are floats, but two different offsets are never
    closer in squared distance than ``dx^2 / 12100`` on the 55x111 vision grid (its pixel sizes' ratio is
    111/110), far above rounding, so the nearest pixel is the exact one."""
    h, w = feature.shape
    big = 1 << 30
    near = np.empty((h, w), np.int64)  # nearest feature row in the column (big: none)
    for j in range(w):
        last = -big
        for i in range(h):
            if feature[i, j]:
                last = i
            near[i, j] = last
        nxt = big
        for i in range(h - 1, -1, -1):
            if feature[i, j]:
                nxt = i
            if nxt - i < i - near[i, j]:
                near[i, j] = nxt
    f = np.empty(w)
    v = np.empty(w, np.int64)
    z = np.empty(w + 1)
    for i in range(h):
        k = -1
        for q in range(w):
            r = near[i, q]
            if r < -big // 2 or r > big // 2:
                continue
            f[q] = ((r - i) * dz) ** 2
            s = 0.0
            while k >= 0:
                p = v[k]
                s = ((f[q] + (q * dx) ** 2) - (f[p] + (p * dx) ** 2)) / (2.0 * dx * dx * (q - p))
                if s <= z[k]:
                    k -= 1
                else:
                    break
            k += 1
            v[k] = q
            z[k] = -np.inf if k == 0 else s
            z[k + 1] = np.inf
        k = 0
        for j in range(w):
            while z[k + 1] < j:
                k += 1
            di[i, j] = near[i, v[k]] - i
            dj[i, j] = v[k] - j


@njit(cache=True)
def _signed_field(occupied, dz, dx, half, out):  # pragma: no cover - compiled
    """:func:`signed_distance_field` of the boolean image ``occupied`` (both kinds present)
    into float32 ``out``: distances as scipy's ``distance_transform_edt`` computes them from
    the nearest pixel (``sqrt((di dz)^2 + (dj dx)^2)``, in that order), less ``half``."""
    h, w = occupied.shape
    di = np.empty((h, w), np.int64)
    dj = np.empty((h, w), np.int64)
    free = ~occupied
    _nearest_offsets(occupied, dz, dx, di, dj)  # outside: to the nearest occupied pixel
    for i in range(h):
        for j in range(w):
            if free[i, j]:
                a, b = di[i, j] * dz, dj[i, j] * dx
                out[i, j] = np.float32(np.sqrt(a * a + b * b) - half)
    _nearest_offsets(free, dz, dx, di, dj)  # inside: to the nearest free pixel
    for i in range(h):
        for j in range(w):
            if occupied[i, j]:
                a, b = di[i, j] * dz, dj[i, j] * dx
                out[i, j] = np.float32(-(np.sqrt(a * a + b * b) - half))


SDF_GRID = (11, 22)
"""Cells (rows over z, columns over x) of :func:`sdf_grid_view`: about 4.5 cm square each."""

SDF_GRID_CLIP = (-0.05, 0.25)
"""Signed distances (m) below and above which :func:`sdf_grid_view` saturates."""


def sdf_grid_view(image: np.ndarray, *, grid: tuple[int, int] = SDF_GRID, sdf: np.ndarray | None = None) -> np.ndarray:
    """A fixed geometric view of an occupancy image (no learning): its signed distance field
    (:func:`signed_distance_field`), min-pooled over ``grid`` cells (each cell holds the
    smallest distance to an obstacle over its pixels), clipped to :data:`SDF_GRID_CLIP` and
    scaled to ``[-1, 1]``. ``image`` ``(H, W)`` -> float32 ``(grid[0] * grid[1],)``, row-major.
    ``sdf``: the image's :func:`signed_distance_field` when the caller has it already.

    The planner computes it from the user's obstacles exactly as the trainer does from each
    workspace (both render :func:`hybridmp.scenarios.occupancy_image` first).
    """
    if sdf is None:
        sdf = signed_distance_field(image)
    rows, cols = grid
    if not (1 <= rows <= sdf.shape[0] and 1 <= cols <= sdf.shape[1]):
        raise ValueError(f"grid {grid} does not fit an image of shape {sdf.shape}")
    # cell edges: strictly increasing (rows <= H, so consecutive edges differ by >= 1 before rounding)
    r = np.linspace(0, sdf.shape[0], rows + 1).round().astype(int)
    c = np.linspace(0, sdf.shape[1], cols + 1).round().astype(int)
    cells = np.minimum.reduceat(np.minimum.reduceat(sdf, r[:-1], axis=0), c[:-1], axis=1)
    lo, hi = SDF_GRID_CLIP
    return (2.0 * (np.clip(cells, lo, hi) - lo) / (hi - lo) - 1.0).astype(np.float32).reshape(-1)


def primitive_sections(robot: RobotModel, *, moving_only: bool = True) -> list[dict]:
    """The rectangle in which each box, cylinder or sphere primitive meets the task plane.

    One dict per primitive (in :meth:`hybridmp.collision.CollisionWorld.primitive_geometry`
    order, skipping meshes and, with ``moving_only``, primitives no joint moves): ``index`` (the
    primitive's index there), ``link`` (link index), ``t`` ``(3,)`` centre and ``axes``
    ``(2, 3)`` the two in-plane local axes (link frame), ``half`` ``(2,)`` half extents (m),
    ``planar`` (whether the dropped axis stays normal to the plane in every configuration, as
    for links moved only by joints about that normal) and ``half3`` ``(3,)``, ``axes3``
    ``(3, 3)``: the full box (local axes as rows). A cylinder counts as its bounding box;
    its section across its axis is a rectangle 2r x length.
    """
    from .collision import CollisionWorld

    plane_normal = np.zeros(3)
    plane_normal[[a for a in range(3) if a not in robot.task_axes]] = 1.0
    probe = robot.random_configurations(64, np.random.default_rng(0))
    frames = robot.link_matrices(probe)[..., :3, :3]  # (64, L, 3, 3)
    out = []
    for i, g in enumerate(CollisionWorld(robot).primitive_geometry()):
        li = robot.link_index(g["link"])
        if moving_only and not robot.link_ancestor_joints(li):
            continue
        if g["kind"] == "box":
            half = 0.5 * np.asarray(g["size"], float)
        elif g["kind"] == "cylinder":
            half = np.array([g["radius"], g["radius"], 0.5 * g["length"]])
        elif g["kind"] == "sphere":
            half = np.full(3, g["radius"])
        else:
            continue
        R = np.asarray(g["R"])
        drop = int(np.argmax(np.abs(plane_normal @ R)))  # the local axis across the plane
        a, b = [k for k in range(3) if k != drop]
        normal_world = frames[:, li] @ R[:, drop]
        planar = bool(np.all(np.abs(normal_world @ plane_normal) > 1 - 1e-9))
        out.append({"index": i, "link": li, "t": np.asarray(g["t"], float), "axes": R[:, [a, b]].T,
                    "half": half[[a, b]], "planar": planar, "axes3": R.T, "half3": half})
    return out


def arm_outline_points(robot: RobotModel, *, spacing: float = 0.01,
                       moving_only: bool = True) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Points covering each primitive's section by the task plane (:func:`primitive_sections`).

    A grid over each rectangle, boundary and interior, at most ``spacing`` metres apart; for a
    primitive that turns out of the plane (not ``planar``), a grid over its whole box, whose
    projection covers every section it can have. Returns
    ``links (P,)`` (link index of each point), ``local (P, 3)`` (link-frame position, m) and
    ``primitive (P,)`` (index of the section in :func:`primitive_sections`' list).
    """
    if not spacing > 0:
        raise ValueError(f"spacing must be > 0, got {spacing}")
    links, pts, prims = [], [], []
    for k, sec in enumerate(primitive_sections(robot, moving_only=moving_only)):
        half, axes = (sec["half"], sec["axes"]) if sec["planar"] else (sec["half3"], sec["axes3"])
        grids = np.meshgrid(*[np.linspace(-h, h, max(int(np.ceil(2 * h / spacing)), 1) + 1) for h in half])
        local = sec["t"] + sum(g.reshape(-1, 1) * ax for g, ax in zip(grids, axes))
        pts.append(local)
        links.append(np.full(len(local), sec["link"]))
        prims.append(np.full(len(local), k))
    if not pts:
        raise ValueError(f"robot {robot.name!r} has no moving box, cylinder or sphere primitives")
    return np.concatenate(links), np.concatenate(pts), np.concatenate(prims)


def sample_field(fields, index, points):
    """Bilinear lookup of signed distance fields at task-plane points (torch, differentiable).

    ``fields`` ``(K, H, W)`` stacked fields (from :func:`signed_distance_field`), ``index``
    ``(N,)`` long: the field of each row, ``points`` ``(N, P, 2)`` world ``(x, z)`` (m). Points
    beyond the image read the nearest border pixel. Returns ``(N, P)`` distances (m).
    """

    _, H, W = fields.shape
    return sample_flat(fields.reshape(-1), index[:, None] * (H * W), points, (H, W))


def sample_flat(flat, offset, points, shape: tuple[int, int]):
    """:func:`sample_field` on fields laid out anywhere in one flat tensor: row ``i``'s field
    ``(H, W)`` = ``shape`` starts at ``flat[offset[i, 0]]`` (row-major). ``points`` ``(N, P, 2)``
    -> ``(N, P)`` distances (m), differentiable in the points."""
    H, W = shape
    dz, dx = _pixel_size((H, W))
    col = (points[..., 0] - IMAGE_X[0]) / dx - 0.5
    row = (IMAGE_Z[1] - points[..., 1]) / dz - 0.5
    col = col.clamp(0.0, W - 1.0)
    row = row.clamp(0.0, H - 1.0)
    c0 = col.detach().floor().clamp(max=W - 2).long()
    r0 = row.detach().floor().clamp(max=H - 2).long()
    fc, fr = col - c0, row - r0
    base = offset + r0 * W + c0

    def at(step):
        idx = base + step
        return flat.gather(0, idx.reshape(-1)).view(idx.shape)

    top = at(0) * (1 - fc) + at(1) * fc
    bottom = at(W) * (1 - fc) + at(W + 1) * fc
    return top * (1 - fr) + bottom * fr


__all__ = ["IMAGE_SHAPE", "SDF_GRID", "arm_outline_points", "primitive_sections", "sample_field", "sample_flat",
           "sdf_grid_view", "signed_distance_field"]
