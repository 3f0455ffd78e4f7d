"""The robots hybridmp ships (:data:`BUNDLED_ROBOTS`) and how a ``robot`` argument becomes a
:class:`hybridmp.robot.RobotModel` (:func:`resolve_robot`); :func:`robot_record`, what identifies
a robot in caches and shipped files."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

from .errors import UnknownRobotError
from .robot import RobotModel


@dataclass(frozen=True)
class BundledRobot:
    """Description of a robot shipped with hybridmp."""

    urdf: str
    """URDF path relative to the bundled ``robots/`` folder."""
    ee_link: str
    """Link that carries the end-effector reference point."""
    ee_offset: tuple[float, float, float]
    """End-effector reference point in ``ee_link``'s frame, metres."""
    fixed_joints: tuple[tuple[str, float], ...] = ()
    """Actuated joints held at a constant value (name, radians)."""
    task_axes: tuple[int, ...] = (0, 1, 2)
    """World axes of the task space (``(0, 2)`` = the XZ plane)."""


BUNDLED_ROBOTS: dict[str, BundledRobot] = {
    # The paper's planar 4-DoF WidowX: joint_1 (base yaw) held at 0, goals are (x, z).
    "widowx": BundledRobot(
        urdf="widowx/widowx.urdf",
        ee_link="wrist_2_link",
        ee_offset=(-0.02, 0.0, 0.035),
        fixed_joints=(("joint_1", 0.0),),
        task_axes=(0, 2),
    ),
    # A 2-DoF planar arm in the XZ plane, for fast tests.
    "planar2": BundledRobot(
        urdf="planar2/planar2.urdf", ee_link="tip_link", ee_offset=(0.0, 0.0, 0.0), task_axes=(0, 2)
    ),
}


def bundled_robot_path(relative: str) -> Path:
    """Absolute path of a file in the bundled robots folder (installed or in a checkout)."""
    try:
        base = Path(str(resources.files("hybridmp.robots")))
    except ModuleNotFoundError:  # pragma: no cover - running from a bare checkout
        base = Path(__file__).resolve().parents[1] / "robots"
    path = base / relative
    if not path.exists():
        checkout = Path(__file__).resolve().parents[1] / "robots" / relative
        if checkout.exists():
            return checkout
    return path


def resolve_robot(
    robot: str | Path | RobotModel,
    *,
    active_joints: Sequence[str] | None = None,
    fixed_joints: Mapping[str, float] | None = None,
    ee_link: str | None = None,
    ee_offset: Sequence[float] | None = None,
    task_axes: Sequence[int] | None = None,
) -> RobotModel:
    """The :class:`RobotModel` meant by ``robot``: a bundled robot name (``"widowx"``,
    ``"planar2"``), the path of a URDF file, or a model (returned as is).

    The options (see :class:`RobotModel`) override a bundled robot's defaults; for a URDF path
    they default to every actuated joint, the chain's last link, no offset and task axes
    ``(0, 1, 2)``; with a :class:`RobotModel` they must be left out.

    Raises:
        UnknownRobotError: an unknown name, a missing or unreadable file, options given with a
            model, or an argument of another type.
    """
    custom = (active_joints, fixed_joints, ee_link, ee_offset, task_axes)
    if isinstance(robot, RobotModel):
        if any(v is not None for v in custom):
            raise UnknownRobotError("pass robot options either to RobotModel or to Planner, not both")
        return robot
    if isinstance(robot, str) and robot in BUNDLED_ROBOTS:
        if all(v is None for v in custom):
            return RobotModel.from_name(robot)
        spec = BUNDLED_ROBOTS[robot]
        held = dict(spec.fixed_joints)
        if fixed_joints is None and active_joints is not None:
            clash = [str(n) for n in active_joints if n in held]
            if clash:
                raise UnknownRobotError(
                    f"{robot!r} holds {', '.join(f'{n}={held[n]:g}' for n in clash)} fixed by default, so "
                    f"{clash} cannot be active; pass fixed_joints={{}} (or fixed_joints without "
                    f"{', '.join(repr(n) for n in clash)}) to free {'it' if len(clash) == 1 else 'them'}")
        return RobotModel(
            bundled_robot_path(spec.urdf),
            active_joints=active_joints,
            fixed_joints=held if fixed_joints is None else fixed_joints,
            ee_link=ee_link or spec.ee_link,
            ee_offset=spec.ee_offset if ee_offset is None else ee_offset,
            task_axes=spec.task_axes if task_axes is None else task_axes,
            name=robot,
        )
    if isinstance(robot, (str, Path)):
        path = Path(robot)
        if path.suffix.lower() != ".urdf" and not path.is_file():
            raise UnknownRobotError(f"unknown robot {str(robot)!r}; bundled robots: {sorted(BUNDLED_ROBOTS)}, "
                                    "or pass the path of a .urdf file")
        return RobotModel(path, active_joints=active_joints, fixed_joints=fixed_joints, ee_link=ee_link,
                          ee_offset=(0.0, 0.0, 0.0) if ee_offset is None else ee_offset,
                          task_axes=(0, 1, 2) if task_axes is None else task_axes)
    raise UnknownRobotError(f"robot must be a bundled name, a URDF path or a RobotModel, got {type(robot).__name__}")


def robot_record(robot: str | Path | RobotModel) -> dict:
    """What identifies a robot in a cache or a shipped data file: name, URDF content hash
    (sha256) and kinematic settings (``robot`` as for :func:`resolve_robot`)."""
    import hashlib

    robot = resolve_robot(robot)
    return {
        "name": robot.name,
        "urdf_sha256": hashlib.sha256(Path(robot.urdf_path).read_bytes()).hexdigest(),
        "active_joints": list(robot.joint_names),
        "fixed_joints": {k: float(v) for k, v in sorted(robot.fixed_joint_values.items())},
        "ee_link": robot.ee_link,
        "ee_offset": [float(v) for v in robot.ee_offset],
        "task_axes": list(robot.task_axes),
    }
