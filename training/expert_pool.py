"""Expert demonstrations planned in worker processes while the DDPG-MP updates run.

:func:`expert_job` plans one demonstration from a plain dict (picklable: scenario, robot,
query, MDP settings, budget and seeds), in a worker or in the trainer's process;
:func:`planned_queries_job` draws fresh training queries and keeps those the expert plans
(``--planned-queries``: training episodes only on queries known to have a path, each with its
demonstration ready);
:func:`expert_pool` starts the workers (spawned, one torch thread each, gone as soon as the
trainer is).
"""

from __future__ import annotations

import dataclasses
import os
import time

import numpy as np
import torch

from hybridmp.mdp import MDPConfig
from hybridmp.scenarios import VISION_SIZE

from .experts import Transitions, demonstration, seed_ompl
from .scenario import Setup

_WORKER_SETUP: dict = {}


def share_setup(setup: Setup, vision_size: int) -> None:
    """Let jobs planned in this process use ``setup`` (the trainer's) instead of building their own."""
    _WORKER_SETUP.clear()
    _WORKER_SETUP[(setup.scenario, setup.robot.name, vision_size)] = setup


def _setup(job: dict) -> Setup:
    key = (job["scenario"], job["robot"], job.get("vision_size", VISION_SIZE))
    if key not in _WORKER_SETUP:  # (a worker builds the scenario once)
        _WORKER_SETUP.clear()
        _WORKER_SETUP[key] = Setup.create(key[0], robot=key[1], vision_size=key[2])
    return _WORKER_SETUP[key]


_DRAW_CHUNK = 16
"""Queries drawn at a time by :func:`planned_draws`."""


def planned_draws(setup: Setup, seed: int):
    """The draws of a ``planned_queries_job`` with ``seed``, one at a time, forever: ``(start,
    goal, goal_config, workspace, ompl_seed)``. They depend on the seed alone (drawn in fixed
    chunks from their own generator); which of them OMPL solves within its budget also depends
    on the machine's speed."""
    draw_rng, seed_rng = (np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(2))
    while True:
        q = setup.draw(_DRAW_CHUNK, draw_rng)
        for i in range(_DRAW_CHUNK):
            yield q.starts[i], q.goals[i], q.goal_configs[i], int(q.workspace[i]), int(seed_rng.integers(1, 2**31))


def planned_queries_job(job: dict) -> dict:
    """Draw training queries the authors' way (:func:`planned_draws`) and plan each with the
    expert (budget ``job["timeout"]`` s) until ``job["n"]`` have a demonstration or
    ``job["max_draws"]`` were drawn. Returns plain arrays: ``starts``, ``goals``,
    ``goal_configs``, ``workspace`` of the planned queries, their ``demos``
    (:class:`Transitions`, one per query), ``index`` (each one's place among the draws) and
    ``drawn`` (how many were drawn in all: the rest had no path within the budget or a failed
    walk)."""
    setup = _setup(job)
    keep: list[tuple] = []
    drawn = 0
    draws = planned_draws(setup, job["seed"])
    while len(keep) < job["n"] and drawn < job["max_draws"]:
        start, goal, goal_config, w, ompl_seed = next(draws)
        sub = {**job, "workspace": w, "start": start, "goal": goal,
               "goal_config": goal_config if job.get("goal_joints") else None, "seed": ompl_seed}
        tr = expert_job(sub)
        if tr is not None:
            keep.append((start, goal, goal_config, w, tr, drawn))
        drawn += 1
    dof, task = setup.robot.dof, setup.robot.task_dim
    cols = list(zip(*keep)) if keep else [np.zeros((0, dof)), np.zeros((0, task)), np.zeros((0, dof)), [], [], []]
    return {"starts": np.array(cols[0], float).reshape(-1, dof), "goals": np.array(cols[1], float).reshape(-1, task),
            "goal_configs": np.array(cols[2], float).reshape(-1, dof), "workspace": np.array(cols[3], int),
            "demos": list(cols[4]), "index": np.array(cols[5], int), "drawn": drawn}


def expert_job(job: dict) -> Transitions | None:
    """Plan one demonstration (in a worker process or here): OMPL and numpy seeded by the job."""
    setup = _setup(job)
    seed_ompl(job["seed"])
    w = job["workspace"]
    gc = job.get("goal_config")
    tr = demonstration(setup.worlds[w], job["start"], job["goal"], MDPConfig(**job["mdp"]), timeout=job["timeout"],
                       rng=np.random.default_rng(job["seed"]), workspace=w, goal_config=gc)
    if tr is None or gc is None:
        return tr
    # goal-joints rows: the demonstration planned to the goal configuration, its rows carry it
    return dataclasses.replace(tr, goals=np.concatenate([tr.goals, np.repeat(np.asarray(gc, float)[None], len(tr), 0)], 1))


def _worker_init(parent: int) -> None:
    """Expert worker start-up: one torch thread, and exit as soon as the trainer is gone (a
    killed trainer must not leave planners running)."""
    import signal
    import threading

    torch.set_num_threads(1)
    # Ctrl-C reaches the whole process group: the trainer handles it and stops the workers.
    signal.signal(signal.SIGINT, signal.SIG_IGN)

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(1.0)
        os._exit(0)

    threading.Thread(target=watch, daemon=True, name="parent-watch").start()


def expert_pool(workers: int):
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor

    return ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn"),
                               initializer=_worker_init, initargs=(os.getpid(),))


__all__ = ["expert_job", "expert_pool", "planned_draws", "planned_queries_job", "share_setup"]
