"""hybridmp: fast, always-correct robot-arm motion planning.

A neural motion planner proposes a path, FCL certifies it, OMPL takes over when it fails.
"""

from ._numba_cache import refresh_hybridmp as _refresh_numba_cache

_refresh_numba_cache()  # before any compiled kernel loads (see hybridmp._numba_cache)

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
from .hybrid import HybridOptions
from .ik import IKOptions
from .networks import PolicyFileError
from .ompl_planner import OMPLOptions
from .planner import Planner, PlanResult

__version__ = "0.1.0"

__all__ = [
    "Box",
    "CollisionError",
    "EndEffectorGoal",
    "HybridMPError",
    "HybridOptions",
    "IKOptions",
    "InvalidConfigurationError",
    "InvalidObstacleError",
    "InvalidOptionError",
    "JointLimitError",
    "MeshObstacle",
    "OMPLOptions",
    "PlanResult",
    "Planner",
    "PolicyFileError",
    "UnknownRobotError",
    "UnreachableGoalError",
    "__version__",
]
