"""Neural motion planning: roll a trained actor out into candidate joint paths, then certify them.

:func:`rollout` steps ``N`` queries together: at each step the actor gives a unit direction for
every unfinished row, the joints move by the MDP step (:func:`hybridmp.mdp.next_joints`) and a
row stops when its end-effector point is within the goal tolerance or its step cap is reached.
The rollout is kinematic: collisions are decided afterwards by :func:`certify`, which runs the
certified motion check over every segment in one batch. Because the actor is deterministic and
does not see collisions, "the rollout reaches the goal and every segment up to it is
certified" is exactly the environment's success (goal before any collision, within the cap).

:class:`NumpyActor` evaluates the actor's MLP on numpy arrays through compiled loops
(:mod:`hybridmp.numba_mlp`): at batch 1 torch's per-call overhead, and even numpy's, would cost
more than the arithmetic. :func:`rollout_one` runs whole stretches of steps compiled.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .mdp import MDPConfig, goal_reached, normalize, observation


class NumpyActor:
    """The actor's forward pass on numpy arrays (float64, compiled: :mod:`hybridmp.numba_mlp`),
    from a :class:`hybridmp.networks.Actor`.

    Call with observation rows ``(N, obs_dim)`` (and, for image policies, embeddings
    ``(N, embed_dim)``) to get unit directions ``(N, dof)``. Each row is computed on its own, so
    its result does not depend on the batch it is in.
    """

    def __init__(self, actor) -> None:
        import torch

        from .numba_mlp import PackedMLP

        layers = [m for m in actor.body if isinstance(m, torch.nn.Linear)]
        self.weights = [m.weight.detach().cpu().double().numpy().T.copy() for m in layers]
        self.biases = [m.bias.detach().cpu().double().numpy().copy() for m in layers]
        self.offset = actor.obs_offset.detach().cpu().double().numpy()
        self.scale = actor.obs_scale.detach().cpu().double().numpy()
        self.image = actor.encoder is not None
        self.dof = actor.dof
        self.local = None
        """``"sdf-local"`` / ``"box-local"`` policies: the arm's field or box minima (compiled),
        computed at each row's joints from the field or obstacle slots in its embedding."""
        if getattr(actor, "local", None) is not None:
            if actor.config.view == "box-local":
                from .arm_boxes import ArmBoxMinimaNumpy

                self.local = ArmBoxMinimaNumpy(actor.local.robot)
            else:
                from .arm_features import ArmFieldMinimaNumpy

                self.local = ArmFieldMinimaNumpy(actor.local.robot)
            self.grid_width = actor.config.grid_width
            self.field_shape = tuple(actor.config.local_shape)
            """What follows the grid view in an embedding: the field ``(H, W)`` or the
            obstacle slots ``(K, SLOT)``."""
        self.unit = True  # its directions have unit norm: the rollout need not normalise them again
        if self.image:  # the embedding is not scaled: scale the observation part of each row
            # the first layer sums goal and view (fixed through a rollout) first, once per rollout
            tail = self.local.n_primitives if self.local is not None else 0
            self.mlp = PackedMLP.pack(self.weights, self.biases, lead=self.dof, tail=tail)
        else:  # ((x - offset) / scale) @ W0 + b0 = x @ W0' + b0'
            n = len(self.offset)
            w0 = self.weights[0][:n] / self.scale[:, None]
            b0 = self.biases[0] - (self.offset / self.scale) @ self.weights[0][:n]
            self.mlp = PackedMLP.pack([w0, *self.weights[1:]], [b0, *self.biases[1:]])

    def inputs(self, obs: np.ndarray, embedding: np.ndarray | None = None) -> np.ndarray:
        """The first layer's input rows ``(N, in)`` (float64) of observations ``(N, obs_dim)``."""
        x = np.array(obs, float, ndmin=2)
        if not self.image:
            return x
        if embedding is None:
            raise ValueError("an image policy needs the workspace embedding")
        emb = np.array(embedding, float, ndmin=2)
        if self.local is not None:
            g = self.grid_width
            emb = np.concatenate([emb[:, :g], self.local(x[:, : self.dof], emb[:, g:], self.field_shape)], axis=-1)
        return np.concatenate([(x - self.offset) / self.scale, emb], axis=-1)

    def __call__(self, obs: np.ndarray, embedding: np.ndarray | None = None) -> np.ndarray:
        from .numba_mlp import forward_rows

        return forward_rows(self.mlp, self.inputs(obs, embedding))

    def step_inputs(self, goal: np.ndarray, embedding: np.ndarray | None = None) -> tuple[np.ndarray, ...]:
        """For :func:`hybridmp.numba_mlp.advance`: the input row after the joints (the goal row
        ``(goal_dim,)`` as the observation rounds it, scaled for image policies, then the
        embedding) and the joints' offset and scale (empty where folded into the first layer)."""
        g = np.asarray(goal, np.float32).astype(float).ravel()
        if not self.image:
            return g, np.zeros(0), np.zeros(0)
        if embedding is None:
            raise ValueError("an image policy needs the workspace embedding")
        d = self.dof
        emb = np.asarray(embedding, float).ravel()
        if self.local is not None:
            emb = emb[: self.grid_width]  # the field's minima are computed at each step
        fixed = np.concatenate([(g - self.offset[d:]) / self.scale[d:], emb])
        return fixed, self.offset[:d].copy(), self.scale[:d].copy()


@dataclass
class Rollout:
    """Candidate paths of ``N`` queries."""

    paths: np.ndarray
    """``(N, T + 1, dof)`` joints; row ``i`` is meaningful up to ``steps[i]`` (then repeated)."""
    steps: np.ndarray
    """``(N,)`` steps taken (the last one reached the goal if ``reached``)."""
    reached: np.ndarray
    """``(N,)`` bool: the end-effector point came within the goal tolerance."""

    def path(self, i: int) -> np.ndarray:
        """Joints ``(steps[i] + 1, dof)`` of query ``i``."""
        return self.paths[i, : self.steps[i] + 1]


def rollout(actor, robot, starts: np.ndarray, goals: np.ndarray, *, mdp: MDPConfig | None = None,
            max_steps: int | np.ndarray = 200, embedding: np.ndarray | None = None,
            tolerance: float | np.ndarray | None = None, shield=None, smoothing: float = 0.0) -> Rollout:
    """Roll the actor out from ``starts`` ``(N, dof)`` toward end-effector goals ``goals``
    ``(N, task_dim)`` (m) (for a goal-joints policy, goal rows ``(N, task_dim + dof)``: the
    point, then the goal's joints; the goal test reads the point).

    ``actor``: a :class:`NumpyActor` or any callable ``(obs, embedding) -> directions``;
    ``max_steps``: one cap or ``(N,)`` caps; ``embedding``: ``(N, E)`` image embeddings for image
    policies; ``tolerance``: one goal radius or ``(N,)`` radii (m; default the MDP's);
    ``shield``: a :class:`hybridmp.shield.Shield` that corrects each direction before its step
    (None: the policy's directions as they are); ``smoothing``: blend each direction with the
    one the row's previous step took, ``normalize((1 - smoothing) d + smoothing d_prev)``,
    before the shield (:func:`hybridmp.numba_mlp.blend_into`; 0: none). A start already within
    the tolerance takes no step.
    """
    from .numba_mlp import smoothing_memory

    mdp = mdp or MDPConfig()
    if shield is not None:
        shield.check_robot(robot)
    q = np.array(starts, float, ndmin=2)
    goals = np.array(goals, float, ndmin=2)
    n = len(q)
    caps = np.broadcast_to(np.asarray(max_steps, int), (n,)).copy()
    tol = np.broadcast_to(np.asarray(mdp.goal_tolerance if tolerance is None else tolerance, float), (n,))
    horizon = int(caps.max()) if n else 0
    paths = np.empty((n, horizon + 1, robot.dof))
    paths[:, 0] = q
    steps = np.zeros(n, int)
    points = goals[:, : robot.task_dim]
    reached = goal_reached(robot.task_position(q), points, tol) if n else np.zeros(0, bool)
    active = ~reached & (caps > 0)
    memory = np.repeat(smoothing_memory(robot.dof, smoothing)[None], n, axis=0)
    for t in range(horizon):
        rows = np.flatnonzero(active)
        if len(rows) == 0:
            paths[:, t + 1:] = paths[:, t: t + 1]
            break
        emb = embedding[rows] if embedding is not None else None
        mem = memory[rows]
        d, unit = _shielded(shield, q[rows], actor(observation(q[rows], goals[rows]), emb),
                            getattr(actor, "unit", False), mdp.step_size, mem)
        memory[rows] = mem
        q_new = _step(q[rows], d, robot.lower, robot.upper, mdp.step_size, unit)
        q[rows] = q_new
        paths[:, t + 1] = q
        steps[rows] += 1
        hit = goal_reached(robot.task_position(q_new), points[rows], tol[rows])
        reached[rows] = hit
        active[rows] = ~hit & (steps[rows] < caps[rows])
    return Rollout(paths, steps, reached)


@dataclass
class Attempt:
    """One query's neural attempt: the rolled-out path and how far it is certified."""

    path: np.ndarray
    """``(T + 1, dof)`` joints from the start, 0.025-rad steps (the MDP's step size): the whole
    rollout, or up to the end of the chunk where the check found the first invalid segment."""
    reached: bool
    """The last point of :attr:`path` is within the goal tolerance."""
    first_invalid: int
    """Index of the first segment the certified motion check rejects (``-1``: every segment of
    :attr:`path` is certified; ``0`` with an invalid start)."""

    @property
    def success(self) -> bool:
        """The rollout reached the goal and every segment of it is certified."""
        return self.reached and self.first_invalid < 0

    @property
    def certified(self) -> np.ndarray:
        """The certified prefix ``(K, dof)``: every point up to the first invalid segment."""
        return self.path if self.first_invalid < 0 else self.path[: self.first_invalid + 1]


def rollout_one(actor, world, start: np.ndarray, goal: np.ndarray, *, tolerance: float, step_size: float = 0.025,
                max_steps: int = 200, chunk: int = 64, embedding: np.ndarray | None = None,
                shield=None, smoothing: float = 0.0) -> Attempt:
    """Roll the actor out for one query and certify it as it goes.

    Every ``chunk`` steps the new segments are checked in one batch (certified motion check of
    ``world``); the rollout stops at the chunk with the first invalid segment, so a path that
    collides early costs only that far. ``start`` ``(dof,)`` must be valid (not re-checked);
    ``goal`` ``(task_dim,)`` an end-effector point (m) (a goal-joints policy: the point, then
    the goal's joints), ``tolerance`` its radius (m). A :class:`NumpyActor` runs its steps
    compiled (:func:`hybridmp.numba_mlp.advance`); any other callable
    ``(obs (1, obs_dim), embedding) -> directions (1, dof)`` step by step. Both give the path of
    :func:`rollout` bit for bit (with the same ``shield``: a :class:`hybridmp.shield.Shield`,
    and ``smoothing``).
    """
    return _roll(actor, world.robot, world, start, goal, tolerance=tolerance, step_size=step_size,
                 max_steps=max_steps, chunk=chunk, embedding=embedding, shield=shield, smoothing=smoothing)


def extend(actor, robot, start: np.ndarray, goal: np.ndarray, *, tolerance: float, step_size: float = 0.025,
           max_steps: int = 200, embedding: np.ndarray | None = None, shield=None,
           smoothing: float = 0.0) -> tuple[np.ndarray, bool]:
    """:func:`rollout_one` without the checks: the path ``(T + 1, dof)`` from ``start`` until
    the goal is reached or ``max_steps`` are taken, and whether it reached the goal (the
    ``"bridge"`` handover continues a rollout past its first collision with it). The same path
    as :func:`rollout` for that row, bit for bit, compiled for a :class:`NumpyActor`."""
    att = _roll(actor, robot, None, start, goal, tolerance=tolerance, step_size=step_size, max_steps=max_steps,
                chunk=max(max_steps, 1), embedding=embedding, shield=shield, smoothing=smoothing)
    return att.path, att.reached


def _roll(actor, robot, world, start, goal, *, tolerance, step_size, max_steps, chunk, embedding, shield,
          smoothing=0.0) -> Attempt:
    """The loop of :func:`rollout_one` (``world`` None: nothing is certified)."""
    if chunk < 1 or max_steps < 0:
        raise ValueError(f"chunk must be >= 1 and max_steps >= 0, got {chunk}, {max_steps}")
    if shield is not None:
        shield.check_robot(robot)
    path = np.empty((max_steps + 1, robot.dof))
    path[0] = start
    goal = np.asarray(goal, float).ravel()
    # The end effector moves at most ``speed`` m per step: far from the goal, the goal test
    # (forward kinematics) can skip the steps that provably cannot reach it.
    speed = robot.ee_speed_bound() * step_size
    point = goal[: robot.task_dim]
    dist = float(np.linalg.norm(robot.task_point(path[0]) - point))
    reached = dist <= tolerance
    skip = _steps_out_of_reach(dist, tolerance, speed)
    # A local-view actor's compiled steps compute the forward kinematics anyway: they stop at
    # each state that may be within reach (a candidate), and only candidates and chunk ends are
    # tested here. The same states are tested either way where they matter: the first one
    # within reach ends the rollout.
    near = isinstance(actor, NumpyActor) and actor.local is not None
    from .numba_mlp import smoothing_memory

    memory = smoothing_memory(robot.dof, smoothing)  # carried across the chunks
    steps = _compiled_steps(actor, goal, embedding, robot, step_size, (point, tolerance) if near else None, shield,
                            memory) \
        if isinstance(actor, NumpyActor) else _python_steps(actor, goal, embedding, robot, step_size, shield, memory)
    t = checked = 0
    while not reached and t < max_steps:
        if near:
            t = steps(path, t, min(max_steps - t, chunk - (t - checked)))
            reached = float(np.linalg.norm(robot.task_point(path[t]) - point)) <= tolerance
        else:
            n = min(skip + 1, max_steps - t, chunk - (t - checked))
            t = steps(path, t, n)
            if n == skip + 1:  # the last new point may be within reach: test it
                dist = float(np.linalg.norm(robot.task_point(path[t]) - point))
                reached = dist <= tolerance
                skip = _steps_out_of_reach(dist, tolerance, speed)
            else:
                skip -= n
        if world is not None and (reached or t == max_steps or t - checked == chunk):
            ok = world.is_motion_valid_batch(path[checked:t], path[checked + 1: t + 1])
            if not ok.all():
                return Attempt(path[: t + 1].copy(), reached, checked + int(np.argmin(ok)))
            checked = t
    return Attempt(path[: t + 1].copy(), reached, -1)


def _compiled_steps(actor: NumpyActor, goal: np.ndarray, embedding, robot, step_size: float, stop_near=None,
                    shield=None, memory=None):
    from .numba_mlp import advance, first_base

    sh = None if shield is None else shield.kernel_args
    fixed, offset, scale = actor.step_inputs(goal, embedding)
    lower, upper = np.asarray(robot.lower, float), np.asarray(robot.upper, float)
    base = first_base(actor.mlp, fixed)  # goal and view through the first layer, once per rollout
    if actor.local is not None:  # "sdf-local" / "box-local": the minima at each step, compiled too
        field = np.ascontiguousarray(np.asarray(embedding, float).ravel()[actor.grid_width:])

        def local_steps(path: np.ndarray, t: int, n: int) -> int:
            return actor.local.advance(actor.mlp, path, t, n, fixed, field, actor.field_shape, offset=offset,
                                       scale=scale, lower=lower, upper=upper, step_size=step_size, base=base,
                                       stop_near=stop_near, shield=sh, memory=memory)
        return local_steps

    def steps(path: np.ndarray, t: int, n: int) -> int:
        return advance(actor.mlp, path, t, n, fixed, offset=offset, scale=scale, lower=lower, upper=upper,
                       step_size=step_size, base=base, shield=sh, memory=memory)
    return steps


def _python_steps(actor, goal: np.ndarray, embedding, robot, step_size: float, shield=None, memory=None):
    obs = np.empty((1, robot.dof + len(goal)), np.float32)  # as :func:`observation`
    obs[0, robot.dof:] = goal
    emb = None if embedding is None else np.asarray(embedding, float).reshape(1, -1)
    unit = getattr(actor, "unit", False)

    def steps(path: np.ndarray, t: int, n: int) -> int:
        for s in range(t, t + n):
            obs[0, : robot.dof] = path[s]
            d, is_unit = _shielded(shield, path[s: s + 1], actor(obs, emb)[:1], unit, step_size,
                                   None if memory is None else memory[None])
            path[s + 1] = _step(path[s: s + 1], d, robot.lower, robot.upper, step_size, is_unit)[0]
        return t + n
    return steps


def _shielded(shield, q: np.ndarray, d: np.ndarray, unit: bool, step_size: float,
              memory: np.ndarray | None = None) -> tuple[np.ndarray, bool]:
    """Directions ``d`` ``(N, dof)`` at joints ``q`` smoothed with the rows' ``memory``
    ``(N, dof + 2)`` (:func:`hybridmp.numba_mlp.smoothing_memory`, updated in place; None or
    smoothing 0: not) and then through ``shield`` (normalised first unless ``unit``; returned as
    new unit rows), or as they are with neither; and whether they are unit."""
    smooth = memory is not None and len(memory) and memory[0, 0] > 0
    if shield is None and not smooth:
        return d, unit
    from .numba_mlp import blend_rows, remember_rows

    d = np.array(d if unit else normalize(d), np.float64, order="C")
    if smooth:
        blend_rows(d, memory)
    if shield is not None:
        shield.apply(q, d, step_size=step_size)
    if smooth:
        remember_rows(d, memory)
    return d, True


def _step(q: np.ndarray, d: np.ndarray, lower: np.ndarray, upper: np.ndarray, step_size: float,
          unit: bool) -> np.ndarray:
    """:func:`hybridmp.mdp.next_joints` (the same arithmetic); ``unit``: ``d`` already holds unit
    directions (a :class:`NumpyActor`'s output), so they are not normalised a second time."""
    return np.clip(q + step_size * (d if unit else normalize(d)), lower, upper)


def _steps_out_of_reach(dist: float, tolerance: float, speed: float) -> int:
    """How many next steps certainly end outside the goal ball (each moves <= ``speed`` m)."""
    if speed <= 0:
        return 0
    return max(math.ceil((dist - tolerance) / speed) - 1, 0) if dist > tolerance else 0


def attempts(result: Rollout, first_invalid: np.ndarray) -> list[Attempt]:
    """The :class:`Attempt` of every row of a batched :func:`rollout` and its :func:`certify`."""
    return [Attempt(result.path(i).copy(), bool(result.reached[i]), int(first_invalid[i]))
            for i in range(len(result.steps))]


def shortcut(world, path: np.ndarray) -> np.ndarray:
    """A shorter path with the same ends: from each kept point, jump to the farthest later
    point whose straight segment the certified motion check accepts (trying the last point,
    then halving the jump). Every returned segment is certified; ``path`` ``(T, dof)`` must be
    certified segment by segment already (consecutive points are always a valid jump)."""
    path = np.asarray(path, float)
    if len(path) <= 2:
        return path.copy()
    keep = [0]
    i, last = 0, len(path) - 1
    motion_valid = world.motion_validator()
    while i < last:
        j = last
        while j > i + 1 and not motion_valid(path[i], path[j]):
            j = i + (j - i) // 2
        keep.append(j)
        i = j
    return path[keep]


def certify(worlds, result: Rollout, *, world_index: np.ndarray | None = None) -> np.ndarray:
    """First invalid segment of every rolled-out path ``(N,)`` (``-1``: all certified).

    ``worlds``: one :class:`hybridmp.collision.CollisionWorld`, or a list indexed by
    ``world_index`` ``(N,)``. Every segment of every path is checked in one batch per world with
    the certified motion check (a path's start must be valid; an invalid start reports 0)."""
    from .collision import CollisionWorld

    if isinstance(worlds, CollisionWorld):
        worlds, world_index = [worlds], np.zeros(len(result.steps), int)
    n = len(result.steps)
    first = np.full(n, -1)
    for w in np.unique(world_index) if n else []:
        rows = np.flatnonzero(world_index == w)
        seg_rows = np.repeat(rows, result.steps[rows])
        seg_t = np.concatenate([np.arange(result.steps[r]) for r in rows]) if len(seg_rows) else np.zeros(0, int)
        world = worlds[w]
        bad_start = ~world.is_valid_batch(result.paths[rows, 0])
        first[rows[bad_start]] = 0
        if len(seg_rows):
            ok = world.is_motion_valid_batch(result.paths[seg_rows, seg_t], result.paths[seg_rows, seg_t + 1])
            for r, t in zip(seg_rows[~ok], seg_t[~ok]):
                if first[r] < 0 or t < first[r]:
                    first[r] = t
    return first


__all__ = ["Attempt", "NumpyActor", "Rollout", "attempts", "certify", "extend", "rollout", "rollout_one", "shortcut"]
