"""The robots hybridmp ships (:data:`BUNDLED_ROBOTS`: their URDF files and kinematic settings)
and where their files lie. Data only: :meth:`hybridmp.robot.RobotModel.from_name` and
:func:`hybridmp.robot.resolve_robot` build models from it."""

from __future__ import annotations

from dataclasses import dataclass
from importlib import resources
from pathlib import Path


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


__all__ = ["BUNDLED_ROBOTS", "BundledRobot", "bundled_robot_path"]
