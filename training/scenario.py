"""A scenario as the DDPG-MP trainer sees it: robot, collision worlds, images, where queries come from.

:class:`Setup` builds the workspaces of ``simple``, ``hard`` or ``vision`` (its training and
held-out pools), draws fresh training queries the authors' way and loads the fixed test and
validation splits; :class:`QuerySplitData` is a batch of queries.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from hybridmp.collision import CollisionWorld
from hybridmp.errors import InvalidOptionError
from hybridmp.robot import RobotModel, resolve_robot
from hybridmp.scenarios import (
    VISION_SIZE,
    VISION_WORKSPACE_SEED,
    draw_uniform_queries,
    fixed_workspace,
    vision_split,
    vision_workspaces,
)

log = logging.getLogger("training.scenario")


@dataclass
class QuerySplitData:
    """Queries of a split: ``starts (n, dof)``, ``goals (n, task_dim)``, ``workspace (n,)``,
    ``expert_steps (n,)`` (0: unknown), ``goal_configs (n, dof)`` (a valid configuration at
    each goal point)."""

    starts: np.ndarray
    goals: np.ndarray
    workspace: np.ndarray
    expert_steps: np.ndarray
    goal_configs: np.ndarray

    def head(self, n: int) -> QuerySplitData:
        return QuerySplitData(self.starts[:n], self.goals[:n], self.workspace[:n], self.expert_steps[:n],
                              self.goal_configs[:n])


@dataclass
class Setup:
    """The robot, the collision worlds and images of a scenario, and where its queries come from."""

    scenario: str
    robot: RobotModel
    worlds: list[CollisionWorld]
    images: np.ndarray
    train_pool: np.ndarray
    """Workspace indices that training draws from (vision: 0..799)."""
    held_out_pool: np.ndarray
    """Workspace indices of the test and validation queries (vision: 800..999)."""

    @classmethod
    def create(cls, scenario: str, *, robot: str = "widowx", vision_size: int = VISION_SIZE) -> Setup:
        """The scenario's setup; ``vision_size``: how many workspaces of the vision family (the
        first ones, split 80/20 as the whole family is; smoke runs use a few)."""
        rob = resolve_robot(robot)
        if scenario == "vision":
            ws = vision_workspaces(vision_size, robot=rob, seed=VISION_WORKSPACE_SEED)
            train, _ = vision_split(ws)
            train_pool, held = np.arange(len(train)), np.arange(len(train), len(ws))
        else:
            ws = [fixed_workspace(scenario)]
            train_pool = held = np.zeros(1, int)
        base = CollisionWorld(rob)
        worlds = [base.with_obstacles(w.obstacles) for w in ws]
        images = np.stack([w.image() for w in ws]).astype(np.float32)
        return cls(scenario, rob, worlds, images, train_pool, held)

    def draw(self, n: int, rng: np.random.Generator, *, pool: np.ndarray | None = None) -> QuerySplitData:
        """``n`` fresh challenging queries drawn the authors' way
        (:func:`hybridmp.scenarios.draw_uniform_queries`: start and goal independent and uniform
        among valid configurations, end-effector points above the floor), no planning; vision
        rows in workspaces drawn uniformly from ``pool`` (default: the training workspaces)."""
        pool = self.train_pool if pool is None else pool
        ws = pool[rng.integers(len(pool), size=n)]
        starts, goals = np.empty((n, self.robot.dof)), np.empty((n, self.robot.task_dim))
        configs = np.empty((n, self.robot.dof))
        for w in np.unique(ws):
            rows = np.flatnonzero(ws == w)
            try:
                qs = draw_uniform_queries(self.worlds[w], len(rows), rng, workspace=int(w), max_tries=200_000)
            except InvalidOptionError:  # a workspace with (almost) no challenging pair: another one
                other = self.draw(len(rows), rng, pool=pool[pool != w])
                starts[rows], goals[rows], ws[rows] = other.starts, other.goals, other.workspace
                configs[rows] = other.goal_configs
                continue
            starts[rows] = [q.start for q in qs]
            goals[rows] = [q.goal for q in qs]
            configs[rows] = [q.goal_config for q in qs]
        return QuerySplitData(starts, goals, ws.astype(int), np.zeros(n, int), configs)

    def queries(self, split: str, n: int | None = None) -> QuerySplitData:
        """The fixed test or validation queries (the same for every run and seed)."""
        from . import queries as qmod

        # The shipped, planned sets (simple, hard, and vision for the whole family: a smoke
        # run's few workspaces do not hold the vision set's workspaces 800..999).
        shipped = self.scenario in ("simple", "hard") or (
            self.scenario == "vision" and len(self.worlds) == VISION_SIZE and qmod.shipped_path("vision").exists())
        if shipped:
            sp = qmod.load_shipped(self.scenario, split, robot=self.robot)
            data = QuerySplitData(sp.starts, sp.goals, np.asarray(sp.workspace, int), np.asarray(sp.expert_steps, int),
                                  sp.goal_configs)
            return data if n is None else data.head(n)
        rng = np.random.default_rng([7919, ("test", "validation").index(split)])
        count = n if n is not None else (200 if split == "test" else 1000)
        log.warning("no shipped %s %s queries: drawing %d without expert paths (episode cap: max_steps)",
                    self.scenario, split, count)
        return self.draw(count, rng, pool=self.held_out_pool)


def workspace_records(scenario: str) -> list[dict] | None:
    """The obstacles of a fixed-workspace scenario as the policy file records them (box records:
    ``center``, ``size``, ``rpy``); None for vision (an image policy has no fixed workspace)."""
    if scenario == "vision":
        return None
    return [{"center": list(map(float, o.center)), "size": list(map(float, o.size)), "rpy": list(map(float, o.rpy))}
            for o in fixed_workspace(scenario).obstacles]


__all__ = ["QuerySplitData", "Setup", "workspace_records"]
