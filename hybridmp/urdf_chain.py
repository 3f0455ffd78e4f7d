"""Reading a URDF's joints for :class:`hybridmp.robot.RobotModel`: the well-formedness check
(yourdfpy would print an XML error, retry leniently and fail later with a misleading
message), the joint record of the chain, and ``<mimic>`` joints resolved to what they follow."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import UnknownRobotError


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
