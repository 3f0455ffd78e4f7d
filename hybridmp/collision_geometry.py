"""FCL geometry of the robot's collision primitives and of obstacles, with sound distances.

Two FCL representations per shape:

* the exact primitive (``fcl.Box``, ``fcl.Cylinder``, ``fcl.Sphere``) for **collision** tests;
* an enclosing convex triangle mesh (``fcl.BVHModel``) for **distances**. python-fcl 0.7's
  primitive distance is not trustworthy: box-box distance over-estimates by centimetres for
  boxes aligned along y or z (upstream fcl issue #508) and GJK pairs (box-cylinder) by up to
  1e-4 m. Mesh-mesh distance is computed from exact triangle-triangle distances, and a mesh
  that encloses the primitive can only under-estimate the primitive's distance, which is the
  safe direction for a clearance certificate. Boxes are meshed exactly, cylinders as
  circumscribed 24-gon prisms, spheres as circumscribed polyhedra, robot meshes by their convex
  hull.

Mesh-mesh FCL queries only see surfaces, so a shape wholly inside another reads as apart; the
pair functions add a point-in-convex containment test whenever the bounding spheres overlap.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import fcl
import numpy as np

from .errors import InvalidObstacleError, UnknownRobotError
from .geometry import Box, MeshObstacle, Obstacle

CYLINDER_SIDES = 24
"""Sides of the circumscribed prism used for cylinder distances."""


def mesh_bvh(vertices: np.ndarray, faces: np.ndarray) -> fcl.BVHModel:
    """An FCL BVH model of a triangle mesh."""
    model = fcl.BVHModel()
    model.beginModel(len(vertices), len(faces))
    model.addSubModel(np.asarray(vertices, float), np.asarray(faces, np.int32))
    model.endModel()
    return model


def _hull(points: np.ndarray):
    import trimesh

    return trimesh.convex.convex_hull(np.asarray(points, float))


def enclosing_polytope(kind: str, dims: dict) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Convex polytope enclosing a primitive in its own frame (centred on the primitive).

    Returns ``vertices (V, 3)``, ``faces (F, 3)`` and outward ``planes (H, 4)`` with
    ``n . x <= d`` inside (rows ``(nx, ny, nz, d)``).
    """
    if kind == "box":
        h = 0.5 * np.asarray(dims["size"], float)
        pts = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], float) * h
    elif kind == "cylinder":
        n = CYLINDER_SIDES
        rc = dims["radius"] / np.cos(np.pi / n)  # circumscribed: the polygon's edges touch the circle
        ang = 2 * np.pi * (np.arange(n) + 0.5) / n
        ring = np.stack([rc * np.cos(ang), rc * np.sin(ang)], axis=1)
        hz = 0.5 * dims["length"]
        pts = np.vstack([np.c_[ring, np.full(n, -hz)], np.c_[ring, np.full(n, hz)]])
    elif kind == "sphere":
        import trimesh

        ico = trimesh.creation.icosphere(subdivisions=2, radius=1.0)
        # scale so the closest face plane lies at the sphere's radius
        normals = ico.face_normals
        offsets = np.einsum("ij,ij->i", normals, ico.vertices[ico.faces[:, 0]])
        pts = np.asarray(ico.vertices) * (dims["radius"] / offsets.min())
    elif kind == "mesh":
        pts = np.asarray(dims["vertices"], float)
    else:
        raise UnknownRobotError(f"unknown primitive kind {kind!r}")
    hull = _hull(pts)
    planes = np.c_[hull.face_normals, np.einsum("ij,ij->i", hull.face_normals, hull.vertices[hull.faces[:, 0]])]
    planes = np.unique(np.round(planes, 12), axis=0)
    return np.asarray(hull.vertices), np.asarray(hull.faces), planes


@dataclass
class RobotPrimitive:
    """One collision primitive of a robot link."""

    link: int
    local_R: np.ndarray
    local_t: np.ndarray
    radius: float
    """Bounding-sphere radius about ``local_t`` (m)."""
    kind: str
    dims: dict
    geom: object
    """Exact FCL geometry (collisions)."""
    dist_geom: object
    """Enclosing convex BVH mesh (distances)."""
    planes: np.ndarray
    """``(H, 4)`` half-spaces of the enclosing polytope in the primitive frame."""
    half_extents: np.ndarray
    """``(3,)`` half sizes of a box about ``local_t`` (primitive axes) enclosing the polytope."""
    obj: fcl.CollisionObject = field(default=None)
    dist_obj: fcl.CollisionObject = field(default=None)

    def __post_init__(self) -> None:
        self.obj = fcl.CollisionObject(self.geom, fcl.Transform())
        self.dist_obj = fcl.CollisionObject(self.dist_geom, fcl.Transform())

    def copy(self) -> RobotPrimitive:
        """A primitive sharing the geometry but with its own FCL objects (poses)."""
        return RobotPrimitive(self.link, self.local_R, self.local_t, self.radius, self.kind, self.dims,
                              self.geom, self.dist_geom, self.planes, self.half_extents)

    def contains(self, point: np.ndarray, R: np.ndarray, t: np.ndarray) -> bool:
        """True if the world ``point`` lies in the enclosing polytope placed at ``(R, t)``."""
        local = (np.asarray(point) - t) @ R
        return bool(np.all(self.planes[:, :3] @ local <= self.planes[:, 3] + 1e-12))


@dataclass
class ObstacleGeometry:
    """FCL objects and bounds of one obstacle (fixed in the world)."""

    obj: fcl.CollisionObject
    dist_obj: fcl.CollisionObject
    R: np.ndarray
    """Box frame rotation (identity for meshes: AABB frame)."""
    center: np.ndarray
    half: np.ndarray
    probe: np.ndarray
    """A point of the obstacle (its centre for a box, a vertex for a mesh)."""
    source: Obstacle = field(repr=False)
    solid_mesh: object = field(default=None, repr=False)
    """Watertight trimesh for point containment (mesh obstacles), else None."""

    def contains(self, point: np.ndarray) -> bool:
        """True if the world ``point`` is inside the obstacle (mesh: only if watertight)."""
        if self.solid_mesh is None:
            local = (np.asarray(point) - self.center) @ self.R
            if isinstance(self.source, Box):
                return bool(np.all(np.abs(local) <= self.half))
            return False
        return bool(self.solid_mesh.contains(np.asarray(point, float)[None])[0])


def build_robot_primitives(robot) -> list[RobotPrimitive]:
    """Collision primitives of every link of ``robot`` from its URDF collision tags."""
    prims: list[RobotPrimitive] = []
    urdf_dir = robot.urdf_path.parent
    for link in robot.urdf.robot.links:
        li = robot.link_index(link.name)
        for c in link.collisions:
            origin = np.eye(4) if c.origin is None else np.asarray(c.origin, float)
            g = c.geometry
            local_R, local_t = origin[:3, :3].copy(), origin[:3, 3].copy()
            if g.box is not None:
                size = np.asarray(g.box.size, float)
                if np.any(size <= 0):
                    raise UnknownRobotError(f"link {link.name!r} has a box with non-positive size {size}")
                kind, dims, geom = "box", {"size": size}, fcl.Box(*size)
            elif g.cylinder is not None:
                r, h = float(g.cylinder.radius), float(g.cylinder.length)
                if r <= 0 or h <= 0:
                    raise UnknownRobotError(f"link {link.name!r} has a degenerate cylinder")
                kind, dims, geom = "cylinder", {"radius": r, "length": h}, fcl.Cylinder(r, h)
            elif g.sphere is not None:
                r = float(g.sphere.radius)
                if r <= 0:
                    raise UnknownRobotError(f"link {link.name!r} has a degenerate sphere")
                kind, dims, geom = "sphere", {"radius": r}, fcl.Sphere(r)
            elif g.mesh is not None:
                mesh = _load_mesh(urdf_dir, g.mesh.filename, g.mesh.scale)
                centre = 0.5 * (mesh.bounds[0] + mesh.bounds[1])
                hull = _hull(np.asarray(mesh.vertices) - centre)
                local_t = local_t + local_R @ centre
                kind = "mesh"
                dims = {"vertices": np.asarray(hull.vertices), "faces": np.asarray(hull.faces)}
                geom = mesh_bvh(dims["vertices"], dims["faces"])  # the hull: convex, encloses the mesh
            else:
                raise UnknownRobotError(f"link {link.name!r} has a collision element without geometry")
            verts, faces, planes = enclosing_polytope(kind, dims)
            radius = float(np.linalg.norm(verts, axis=1).max())
            half = np.abs(verts).max(axis=0)
            prims.append(RobotPrimitive(li, local_R, local_t, radius, kind, dims, geom,
                                        mesh_bvh(verts, faces), planes, half))
    if not prims:
        raise UnknownRobotError(f"robot {robot.name!r} has no collision geometry")
    return prims


def build_obstacle(o: Obstacle) -> ObstacleGeometry:
    """FCL objects of one obstacle."""
    if isinstance(o, Box):
        R, c = o.rotation, np.asarray(o.center)
        verts, faces, _ = enclosing_polytope("box", {"size": np.asarray(o.size)})
        tf = fcl.Transform(np.ascontiguousarray(R), np.ascontiguousarray(c))
        return ObstacleGeometry(fcl.CollisionObject(fcl.Box(*o.size), tf),
                                fcl.CollisionObject(mesh_bvh(verts, faces), tf), R, c, o.half_extents, c, o)
    if isinstance(o, MeshObstacle):
        verts = np.asarray(o.mesh.vertices, float)
        bvh = mesh_bvh(verts, np.asarray(o.mesh.faces))
        lo, hi = verts.min(axis=0), verts.max(axis=0)
        solid = o.mesh if getattr(o.mesh, "is_watertight", False) else None
        return ObstacleGeometry(fcl.CollisionObject(bvh, fcl.Transform()), fcl.CollisionObject(bvh, fcl.Transform()),
                                np.eye(3), 0.5 * (lo + hi), 0.5 * (hi - lo), verts[0], o, solid)
    raise InvalidObstacleError(f"unsupported obstacle type {type(o).__name__}")


def _load_mesh(urdf_dir: Path, filename: str, scale):
    import trimesh

    name = filename
    for prefix in ("file://", "package://"):
        name = name.removeprefix(prefix)
    path = Path(name)
    if not path.is_absolute():
        path = urdf_dir / path
    if not path.exists():
        raise UnknownRobotError(f"collision mesh not found: {filename} (looked for {path})")
    mesh = trimesh.load(str(path), force="mesh")
    if scale is not None:
        mesh.apply_scale(np.broadcast_to(np.asarray(scale, float), (3,)))
    return mesh
