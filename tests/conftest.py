"""Shared fixtures: the real bundled robots and the paper's workspaces."""

from __future__ import annotations

import numpy as np
import pytest

from hybridmp.collision import CollisionWorld
from hybridmp.robot import RobotModel
from hybridmp.scenarios import fixed_workspace


@pytest.fixture(scope="session")
def widowx() -> RobotModel:
    return RobotModel.from_name("widowx")


@pytest.fixture(scope="session")
def planar2() -> RobotModel:
    return RobotModel.from_name("planar2")


@pytest.fixture(scope="session")
def hard_world(widowx) -> CollisionWorld:
    return CollisionWorld(widowx, fixed_workspace("hard").obstacles)


@pytest.fixture(scope="session")
def simple_world(widowx) -> CollisionWorld:
    return CollisionWorld(widowx, fixed_workspace("simple").obstacles)


@pytest.fixture()
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)
