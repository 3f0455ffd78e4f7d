"""Reading a URDF's joints for :class:`hybridmp.robot.RobotModel`: the well-formedness check
(yourdfpy would print an XML error, retry leniently and fail later with a misleading
message), the joint record of the chain, ``<mimic>`` joints resolved to what they follow, the
choice of active and held joints, and the links in parent-before-child order."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import JointLimitError, UnknownRobotError


def check_xml(path: Path) -> None:
    """Raise :class:`UnknownRobotError` naming the XML error if ``path`` is not a well-formed
    URDF document (yourdfpy would print the error, retry leniently and fail later with a
    misleading message)."""
    import xml.etree.ElementTree as ET

    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as exc:
        lines = path.read_bytes().count(b"\n") + 1
        hint = " (at the end of the file: is it truncated?)" if exc.position[0] >= lines - 1 else ""
        raise UnknownRobotError(f"URDF {path} is not well-formed XML: {exc}{hint}") from None
    except OSError as exc:
        raise UnknownRobotError(f"could not read URDF {path}: {exc}") from None
    if root.tag != "robot":
        raise UnknownRobotError(f"URDF {path}: the root element is <{root.tag}>, expected <robot>")


def axis_matrix(axis: np.ndarray) -> np.ndarray:
    """The cross-product matrix ``[a]x`` ``(3, 3)`` of a unit axis ``(3,)`` (Rodrigues' rotation
    about it by ``theta`` is ``I + sin(theta) [a]x + (1 - cos(theta)) [a]x^2``)."""
    x, y, z = axis
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


@dataclass(frozen=True)
class Joint:
    """One URDF joint of the chain as :class:`hybridmp.robot.RobotModel` computes with it
    (links as indices into its ``link_names``)."""

    name: str
    kind: str  # "revolute", "prismatic" or "fixed"
    parent: int
    child: int
    origin_R: np.ndarray
    origin_t: np.ndarray
    axis: np.ndarray
    active: int  # index into the configuration vector, or -1
    value: float  # constant value for inactive joints
    multiplier: float = 1.0  # an active joint's value is multiplier * q[active] + offset
    offset: float = 0.0
    mimics: str | None = None  # the joint this one follows (URDF <mimic>), if any


def mimic_table(joints, path: Path) -> dict[str, tuple[str, float, float]]:
    """``{mimic joint: (leader, multiplier, offset)}`` from the URDF's ``<mimic>`` tags."""
    names = {j.name for j in joints}
    table = {}
    for j in joints:
        if j.mimic is None:
            continue
        leader = j.mimic.joint
        if leader not in names:
            raise UnknownRobotError(f"joint {j.name!r} of {path.name} mimics {leader!r}, which is not a joint")
        if j.type == "fixed":
            raise UnknownRobotError(f"joint {j.name!r} of {path.name} is fixed but has a <mimic> tag")
        mult = 1.0 if j.mimic.multiplier is None else float(j.mimic.multiplier)
        off = 0.0 if j.mimic.offset is None else float(j.mimic.offset)
        if not (math.isfinite(mult) and math.isfinite(off)):
            raise UnknownRobotError(f"joint {j.name!r} of {path.name} has a non-finite <mimic> multiplier or offset")
        table[j.name] = (leader, mult, off)
    return table


def follow_mimic(name: str, mimic: dict, active: list[str], fixed: dict[str, float]):
    """Resolve a mimic joint to the joint it finally follows: ``(leader, multiplier, offset,
    active index, held value)``; a held leader makes the mimic joint a held joint
    (``multiplier * value + offset``)."""
    mult, off, seen, root = 1.0, 0.0, [name], name
    while root in mimic:
        leader, m, o = mimic[root][:3]
        mult, off = mult * m, mult * o + off
        root = leader
        if root in seen:
            raise UnknownRobotError(f"mimic joints {seen} follow each other in a circle")
        seen.append(root)
    held = mimic[name][3] if len(mimic[name]) > 3 else None
    if root in active:
        if held is not None:
            raise UnknownRobotError(f"joint {name!r} mimics {root!r}, which is active: it follows it and "
                                    "cannot be held (leave it out of fixed_joints)")
        return root, mult, off, active.index(root), 0.0
    value = mult * fixed.get(root, 0.0) + off
    if held is not None and abs(held - value) > 1e-9:
        raise UnknownRobotError(f"joint {name!r} mimics {root!r} (held at {fixed.get(root, 0.0):g}), so it is at "
                                f"{value:g}, not {held:g}; hold {root!r} instead (or leave {name!r} out)")
    return root, 1.0, 0.0, -1, value


__all__ = ["Joint", "axis_matrix", "check_xml", "follow_mimic", "mimic_table"]


def root_link(joints, links: list[str], path: Path) -> str:
    """The one link that is no joint's child; :class:`UnknownRobotError` unless there is exactly one."""
    children = {j.child for j in joints}
    roots = [name for name in links if name not in children]
    if len(roots) != 1:
        raise UnknownRobotError(f"URDF {path} must have exactly one root link, found {roots}")
    return roots[0]


def select_joints(joints, active_joints, fixed: dict[str, float], mimic: dict, path: Path, name: str) -> list[str]:
    """The configuration's joints, in order: ``active_joints`` when given (checked: actuated,
    not mimic, not also held, no duplicates), else every actuated joint not held in ``fixed``.

    Updates ``fixed`` and ``mimic`` in place: a held mimic joint moves from ``fixed`` into its
    ``mimic`` entry (checked against its leader later, :func:`follow_mimic`), and with explicit
    ``active_joints`` every actuated joint nobody mentioned is held at 0. Raises
    :class:`UnknownRobotError` for a bad name or an empty selection and
    :class:`JointLimitError` for a held value outside its joint's limits.
    """
    # Mimic joints follow their leader (URDF <mimic>): never configuration entries themselves.
    actuated = [j.name for j in joints if j.type in ("revolute", "continuous", "prismatic") and j.name not in mimic]
    for n in list(fixed):
        if n in mimic:
            mimic[n] = (*mimic[n], fixed.pop(n))
    for n in fixed:
        if n not in actuated:
            raise UnknownRobotError(f"fixed joint {n!r} is not an actuated joint of {path.name}; "
                                    f"actuated joints: {actuated}")
    if active_joints is None:
        active = [n for n in actuated if n not in fixed]
    else:
        active = [str(n) for n in active_joints]
        for n in active:
            if n in mimic:
                raise UnknownRobotError(f"joint {n!r} mimics {mimic[n][0]!r} (URDF <mimic>): it follows that "
                                        f"joint; make {mimic[n][0]!r} active instead")
            if n not in actuated:
                raise UnknownRobotError(f"active joint {n!r} is not an actuated joint of "
                                        f"{path.name}; actuated joints: {actuated}")
            if n in fixed:
                raise UnknownRobotError(f"joint {n!r} is both active and fixed (held at {fixed[n]:g}); "
                                        "leave it out of fixed_joints to make it active")
        if len(set(active)) != len(active):
            raise UnknownRobotError(f"active_joints has duplicates: {active}")
        for n in actuated:  # actuated joints nobody mentioned are held at 0
            if n not in active and n not in fixed:
                fixed[n] = 0.0
    if not active:
        raise UnknownRobotError(f"robot {name!r} has no active joints")
    by_name = {j.name: j for j in joints}
    for n, v in fixed.items():
        j = by_name[n]
        if j.type == "continuous" or j.limit is None or j.limit.lower is None or j.limit.upper is None:
            continue
        lo, hi = float(j.limit.lower), float(j.limit.upper)
        if not lo <= v <= hi:
            raise JointLimitError(f"fixed joint {n!r} is held at {v:g}, outside its limits [{lo:g}, {hi:g}]")
    return active


def topological_order(joints, root: str) -> tuple[list[str], list]:
    """Link names from ``root``, parents before children (breadth first), and the joints in
    the same order (each joint where its child link is)."""
    order: list[str] = [root]
    by_parent: dict[str, list] = {}
    for j in joints:
        by_parent.setdefault(j.parent, []).append(j)
    ordered_joints = []
    frontier = [root]
    while frontier:
        parent = frontier.pop(0)
        for j in by_parent.get(parent, []):
            ordered_joints.append(j)
            order.append(j.child)
            frontier.append(j.child)
    return order, ordered_joints
