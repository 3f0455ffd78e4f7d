"""Expert demonstrations planned in worker processes while the DDPG-MP updates run.

:func:`expert_job` plans one demonstration from a plain dict (picklable: scenario, robot,
query, MDP settings, budget and seeds), in a worker or in the trainer's process;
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


def expert_job(job: dict) -> Transitions | None:
    """Plan one demonstration (in a worker process or here): OMPL and numpy seeded by the job."""
    key = (job["scenario"], job["robot"], job.get("vision_size", VISION_SIZE))
    if key not in _WORKER_SETUP:  # (a worker builds the scenario once)
        _WORKER_SETUP.clear()
        _WORKER_SETUP[key] = Setup.create(key[0], robot=key[1], vision_size=key[2])
    setup = _WORKER_SETUP[key]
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


__all__ = ["expert_job", "expert_pool", "share_setup"]
