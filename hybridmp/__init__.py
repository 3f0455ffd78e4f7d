"""hybridmp: fast, always-correct robot-arm motion planning.

A neural motion planner proposes a path, FCL certifies it, OMPL takes over when it fails.
"""

from .errors import (
    CollisionError,
    HybridMPError,
    InvalidConfigurationError,
    InvalidObstacleError,
    InvalidOptionError,
    JointLimitError,
    UnknownRobotError,
    UnreachableGoalError,
)
from .geometry import Box, MeshObstacle
from .goals import EndEffectorGoal
from .planner import Planner, PlanResult

__version__ = "0.1.0"

__all__ = [
    "Planner",
    "PlanResult",
    "Box",
    "MeshObstacle",
    "EndEffectorGoal",
    "HybridMPError",
    "InvalidConfigurationError",
    "JointLimitError",
    "CollisionError",
    "UnreachableGoalError",
    "InvalidObstacleError",
    "InvalidOptionError",
    "UnknownRobotError",
    "__version__",
]
