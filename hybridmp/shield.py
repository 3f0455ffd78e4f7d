"""The clearance shield: a policy's rollout that turns away from the boxes it is about to touch.

A trained policy's failures on unseen workspaces are mostly collisions: on the 1000 vision
validation queries the DDPG-MP ``"vision_ddpgmp"`` policy collides in 168 and runs out of steps in 46.
At planning time the obstacles are known exactly, so each step of a rollout can be checked
before it is taken. The shield does that with the arm's task-plane rectangles (the geometry of
the ``"box-local"`` view, :mod:`hybridmp.arm_boxes`): where some clearance (a moving primitive
to a box, or two of the arm's links) is within :data:`ACTIVATION`, the step's end and midpoint
are measured, and a direction that would bring a clearance under ``margin`` is corrected along
that clearance's gradient (:func:`hybridmp.box_kernels.shield_into`): the arm slides along the
obstacle instead of into it. Far from everything the policy's direction is used unchanged, and
the evaluations themselves are skipped where the clearances' Lipschitz bounds (the certified
motion check's rates) show the step cannot come near. With it that policy solves 0.908 of those
queries (collided 0.007), the four DDPG-MP vision policies together 0.971.

The shield is a filter on the policy's directions, not a certificate: the path it produces is
certified segment by segment against the full collision geometry like any rollout
(:func:`hybridmp.nmp.certify`). It reads the world's boxes that reach the arm's plane (meshes
are not read) and the self pairs the world tests, each as the same task-plane rectangles.
Robots that do not plan in the x-z plane, or whose links leave it (a base joint about a vertical
axis), get no shield (:func:`shield_for` returns None; :data:`PLANAR_TOLERANCE`).
"""

from __future__ import annotations

import dataclasses
import logging
import weakref
from dataclasses import dataclass

import numpy as np

from .box_kernels import SLOT, shield_rows
from .collision_geometry import build_robot_primitives
from .collision_tables import _per_entry, _self_pair_rates, joint_contributions
from .geometry import Box
from .robot import RobotModel

log = logging.getLogger(__name__)

ACTIVATION = 0.03
"""Metres: the shield acts only at a state where some clearance (a moving primitive to a box, or a
self pair) is at most this."""

ITERATIONS = 10
"""Corrections at most per step."""

PLANAR_TOLERANCE = 0.02
"""Metres: a robot gets a shield only if every moving primitive's centre stays this close to the
plane of its base in every sampled configuration (the rectangles then describe the arm; a base
joint that turns the arm out of the plane does not)."""

DEFAULT_MARGIN = 1e-3
"""Metres: the clearance a shielded step keeps at its end and midpoint (``HybridOptions.shield_margin``)."""

MAX_MARGIN = 0.01
"""Metres: the largest margin a shield takes. The shield looks only where some clearance is within
:data:`ACTIVATION`, and a 0.025-rad step can take up to about 2.5 cm off a clearance, so a margin
must stay well below :data:`ACTIVATION` (above it the shield would silently do nothing)."""


@dataclass(frozen=True)
class _ArmGeometry:
    """A robot's moving primitives as the compiled kernels read them, and the arm's slab."""

    arrays: tuple
    """``(ft, it, links, sec_t, sec_axes, sec_half, sec_axis, moving)``: every primitive's
    section (the base's too; :func:`hybridmp.image_features.primitive_sections`) and which of
    them move."""
    slab: tuple[float, float]
    """The interval (m) along the plane's normal that the moving primitives span."""
    sections: list
    """The sections themselves (:func:`hybridmp.image_features.primitive_sections`, moving or not)."""
    primitive: np.ndarray
    """Section -> primitive index."""
    contrib: np.ndarray
    """``(primitives, joints)``: :func:`hybridmp.collision_tables.joint_contributions`."""
    entry: np.ndarray
    """``(joints,)``: the configuration entry of each joint (-1: none)."""

    _rates: dict = dataclasses.field(default_factory=dict, compare=False, repr=False)

    def rates(self, dof: int, pairs: list[tuple[int, int]]) -> np.ndarray:
        """``(P + len(pairs), dof)`` m/rad: how fast each clearance of
        :func:`hybridmp.box_kernels.arm_distances_into` can shrink per unit of each joint: each
        moving section's primitive's motion rate, then each self pair's (of sections) relative
        rate (the certified motion check's bounds, :mod:`hybridmp.collision_tables`); computed
        once per pair list (read-only)."""
        key = (dof, tuple(pairs))
        hit = self._rates.get(key)
        if hit is not None:
            return hit
        moving = self.primitive[self.arrays[7]]
        a = self.primitive[np.array([p for p, _ in pairs], np.int64)]
        b = self.primitive[np.array([q for _, q in pairs], np.int64)]
        out = np.ascontiguousarray(np.concatenate([_per_entry(self.contrib[moving], self.entry, dof),
                                                   _self_pair_rates(self.contrib, self.entry, dof, a, b)]), np.float64)
        out.flags.writeable = False
        self._rates[key] = out
        return out


_geometry_cache: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def _arm_geometry(robot: RobotModel) -> _ArmGeometry | None:
    """The cached :class:`_ArmGeometry` of ``robot`` (None where the shield does not apply)."""
    if robot in _geometry_cache:
        return _geometry_cache[robot]
    _geometry_cache[robot] = geo = _build_geometry(robot)
    return geo


def _build_geometry(robot: RobotModel) -> _ArmGeometry | None:
    from .arm_boxes import PLANE_AXES, section_arrays
    from .collision import CollisionWorld
    from .image_features import primitive_sections

    if tuple(robot.task_axes) != PLANE_AXES:
        log.debug("no clearance shield for robot %r: it plans in axes %s", robot.name, tuple(robot.task_axes))
        return None
    sections = primitive_sections(robot, moving_only=False)
    moving = [k for k, sec in enumerate(sections) if robot.link_ancestor_joints(sec["link"])]
    if not moving:
        return None
    links, sec_t, sec_axes, sec_half, sec_axis = section_arrays(robot, sections)
    normal = [a for a in range(3) if a not in robot.task_axes][0]
    frames = robot.link_matrices(robot.random_configurations(64, np.random.default_rng(0)))  # (64, L, 4, 4)
    base = float(frames[0, 0, normal, 3])
    lo, hi = np.inf, -np.inf
    for k in moving:
        R = frames[:, links[k], :3, :3] @ sec_axes[k].T  # (64, 3, 3): the primitive's axes as columns
        c = (frames[:, links[k], :3, :3] @ sec_t[k] + frames[:, links[k], :3, 3])[:, normal]
        if np.abs(c - base).max() > PLANAR_TOLERANCE:
            log.debug("no clearance shield for robot %r: its primitives leave the plane", robot.name)
            return None
        reach = np.abs(R[:, normal, :]) @ sec_half[k]
        lo, hi = min(lo, float((c - reach).min())), max(hi, float((c + reach).max()))
    table = CollisionWorld(robot, backend="compiled").pair_table
    arrays = (table.ft, table.it, links, sec_t, sec_axes, sec_half, sec_axis, np.array(moving, np.int64))
    prims = build_robot_primitives(robot)
    contrib, entry = joint_contributions(robot, prims)
    # A section is the primitive's bounding box: its corners lie up to the box's half diagonal from
    # the centre, beyond the primitive's bounding radius for a cylinder. Lengthen the lever arms.
    for sec in sections:
        extra = max(float(np.linalg.norm(sec["half3"])) - prims[sec["index"]].radius, 0.0)
        on = contrib[sec["index"]] > 0
        contrib[sec["index"], on] += extra
    return _ArmGeometry(arrays, (lo, hi), sections, np.array([sec["index"] for sec in sections], np.int64), contrib,
                        entry)


class Shield:
    """The clearance shield of one robot among one set of boxes.

    Args:
        robot: the robot (its moving primitives, in the x-z plane).
        boxes: the obstacle boxes the shield reads (see :func:`shield_for` for which of a
            world's obstacles those are).
        self_pairs: the primitive index pairs whose self-collision it prevents too
            (:attr:`hybridmp.collision.CollisionWorld.self_pairs`; pairs with a mesh primitive
            are left out). None: the robot's default world's.
        margin: clearance (m) each shielded step keeps at its end and midpoint.
    """

    def __init__(self, robot: RobotModel, boxes: list[Box], *, self_pairs: list[tuple[int, int]] | None = None,
                 margin: float = DEFAULT_MARGIN) -> None:
        from .arm_boxes import PLANE_AXES, box_rectangle, section_pairs

        if not 0 < margin <= MAX_MARGIN:
            raise ValueError(f"the shield's margin must be in (0, {MAX_MARGIN}] m, got {margin}")
        geo = _arm_geometry(robot)
        if geo is None:
            raise ValueError(f"robot {robot.name!r} has no clearance shield (it does not plan in the x-z plane, "
                             "or its links leave it)")
        if self_pairs is None:
            from .collision import CollisionWorld

            self_pairs = CollisionWorld(robot).self_pairs
        self.robot = robot
        self.boxes = list(boxes)
        self.margin = float(margin)
        self.self_pairs = section_pairs(geo.sections, self_pairs)
        """The self pairs it reads, as section index pairs."""
        self._lower, self._upper = np.asarray(robot.lower, float), np.asarray(robot.upper, float)
        slots = np.zeros(max(len(self.boxes), 1) * SLOT)
        for m, b in enumerate(self.boxes):
            slots[m * SLOT: m * SLOT + 6] = box_rectangle(b)
            slots[m * SLOT + 6] = 1.0
        pair_a = np.array([a for a, _ in self.self_pairs], np.int64)
        pair_b = np.array([b for _, b in self.self_pairs], np.int64)
        self.kernel_args = (*geo.arrays, pair_a, pair_b, geo.rates(robot.dof, self.self_pairs), slots,
                            len(self.boxes), *PLANE_AXES, self.margin, ACTIVATION, ITERATIONS)
        """The tuple :func:`hybridmp.box_kernels.shield_into` reads."""

    def apply(self, joints: np.ndarray, directions: np.ndarray, *, step_size: float) -> int:
        """Shield unit ``directions`` ``(N, dof)`` at ``joints`` ``(N, dof)`` in place (each row
        on its own, float64 C-contiguous arrays); returns how many rows changed."""
        if directions.dtype != np.float64 or not directions.flags.c_contiguous:
            raise ValueError("the shield corrects float64 C-contiguous direction rows in place")
        q = np.ascontiguousarray(joints, np.float64)
        dof = self.robot.dof
        if q.ndim != 2 or q.shape[1] != dof or directions.shape != q.shape:
            raise ValueError(f"the shield of {self.robot.name!r} takes joints and directions of shape (N, {dof}), "
                             f"got {q.shape} and {directions.shape}")
        return int(shield_rows(q, directions, float(step_size), self._lower, self._upper, self.kernel_args))

    def check_robot(self, robot: RobotModel) -> None:
        """Raise ValueError unless ``robot`` is this shield's robot (the same joints)."""
        if robot is not self.robot and (robot.name, tuple(robot.joint_names)) != (
                self.robot.name, tuple(self.robot.joint_names)):
            raise ValueError(f"this shield is for robot {self.robot.name!r} (joints {list(self.robot.joint_names)}), "
                             f"not {robot.name!r} (joints {list(robot.joint_names)})")

    def __repr__(self) -> str:
        return (f"Shield({self.robot.name!r}, {len(self.boxes)} boxes, {len(self.self_pairs)} self pairs, "
                f"margin={self.margin})")


def reaches_slab(box: Box, slab: tuple[float, float], normal: int = 1) -> bool:
    """Whether ``box`` overlaps the interval ``slab`` (m) along world axis ``normal``."""
    reach = float(np.abs(box.rotation[normal]) @ box.half_extents)
    return box.center[normal] - reach <= slab[1] and box.center[normal] + reach >= slab[0]


_world_cache: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def shield_for(world, margin: float = DEFAULT_MARGIN) -> Shield | None:
    """The shield of a :class:`hybridmp.collision.CollisionWorld` (cached per world and margin):
    its boxes that reach the slab the arm's moving primitives span along the plane's normal
    (meshes are not read). None for a robot without a shield."""
    key = (float(margin),)
    cached = _world_cache.get(world)
    if cached is not None and key in cached:
        return cached[key]
    geo = _arm_geometry(world.robot)
    shield = None
    if geo is not None:
        normal = [a for a in range(3) if a not in world.robot.task_axes][0]
        boxes = [o for o in world.obstacles if isinstance(o, Box) and reaches_slab(o, geo.slab, normal)]
        shield = Shield(world.robot, boxes, self_pairs=world.self_pairs, margin=margin)
    _world_cache.setdefault(world, {})[key] = shield
    return shield


__all__ = ["ACTIVATION", "DEFAULT_MARGIN", "ITERATIONS", "MAX_MARGIN", "PLANAR_TOLERANCE", "Shield", "reaches_slab", "shield_for"]
