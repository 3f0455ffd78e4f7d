"""The exception family raised for bad input.

Every error a caller can cause derives from :class:`HybridMPError` (itself a ``ValueError``), so
``except hybridmp.HybridMPError`` catches them all while each names its cause precisely.
"""

from __future__ import annotations


class HybridMPError(ValueError):
    """Base class of every input error raised by hybridmp."""


class InvalidConfigurationError(HybridMPError):
    """A joint configuration has the wrong shape or holds NaN/inf."""


class JointLimitError(HybridMPError):
    """A start or goal configuration, or a held joint's value, lies outside the joint limits."""


class CollisionError(HybridMPError):
    """A start or goal configuration is in collision (with an obstacle or the robot itself).

    :attr:`contacts` lists what collides (:class:`hybridmp.contacts.Contact`: the link and the
    obstacle index, or the two links), where known.
    """

    def __init__(self, message: str, contacts: tuple = ()) -> None:
        super().__init__(message)
        self.contacts = tuple(contacts)


class UnreachableGoalError(HybridMPError):
    """A task-space goal cannot be reached by any valid configuration."""


class InvalidObstacleError(HybridMPError):
    """An obstacle is degenerate (zero or negative size, NaN, empty mesh) or of an unknown type."""


class UnknownRobotError(HybridMPError):
    """A robot name is not bundled, or a URDF path/argument does not describe a usable robot."""


class InvalidOptionError(HybridMPError):
    """An option has an invalid value (for example a non-positive timeout)."""
