"""Trained policies as the planner uses them: which one, for which robot and workspace.

A :class:`Policy` wraps a policy file (:func:`hybridmp.networks.load_policy`) for one robot:
its actor in numpy (:class:`hybridmp.nmp.NumpyActor`), the MDP it was trained with (step
size, goal tolerance, step cap) and, for a fixed-workspace policy (``simple``, ``hard``), the
obstacles it was trained among. :func:`resolve_policy` turns the ``policy=`` argument of
:class:`hybridmp.Planner` into policies.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .geometry import Box, MeshObstacle, Obstacle
from .mdp import MDPConfig
from .networks import (
    PolicyFileError,
    check_robot_record,
    load_policy,
    shipped_policies,
    shipped_policy_path,
)
from .nmp import NumpyActor
from .robot import RobotModel, robot_record

AUTO = "auto"
"""``policy="auto"`` (the default): a shipped policy chosen per call by the obstacles."""

FALLBACK_POLICY = "simple"
"""The shipped fixed-workspace policy ``"auto"`` uses when no shipped policy was trained on the
given obstacles (and no image policy ships): the one trained among the fewest obstacles."""

EMBEDDING_CACHE = 16
"""Embeddings of this many recent box obstacle sets an image policy keeps."""

WORKSPACE_MATCH_TOL = 1e-6
"""Metres / radians within which obstacles count as a policy's training workspace."""


@dataclass(frozen=True, eq=False)
class Policy:
    """A trained policy for one robot, ready to roll out."""

    name: str
    """Its name: the shipped name (``"hard"``) or the file's stem."""
    path: Path
    """The policy file."""
    actor: NumpyActor
    """The actor's forward pass (numpy)."""
    mdp: MDPConfig
    """The MDP it was trained with (step size, goal tolerance, step cap)."""
    scenario: str
    """The scenario it was trained on."""
    workspace: tuple[Box, ...] | None
    """The obstacles of a fixed-workspace policy (None for an image policy)."""
    info: dict = field(default_factory=dict)
    """The model card's figures (command, seed, episodes, test and validation success)."""
    network: object = None
    """The torch actor (image policies embed the workspace image with it)."""
    robot: dict = field(default_factory=dict)
    """The robot record it was trained for (:func:`hybridmp.robot.robot_record`)."""
    _embeddings: dict = field(default_factory=dict, repr=False, compare=False)
    """Recent embeddings by obstacle set (see :meth:`embedding`)."""

    @property
    def goal_joints(self) -> bool:
        """True for a policy that also reads the goal's joints (``[point, joints]`` goal rows)."""
        return bool(self.network.config.goal_joints)

    @property
    def image(self) -> bool:
        """True for a policy that reads the workspace as an occupancy image."""
        return self.actor.image

    def trained_for(self, obstacles: Sequence[Obstacle]) -> bool:
        """Whether ``obstacles`` are this fixed-workspace policy's training obstacles (any
        order, within :data:`WORKSPACE_MATCH_TOL`); always True for an image policy."""
        if self.workspace is None:
            return True
        boxes = list(obstacles)
        if len(boxes) != len(self.workspace) or not all(isinstance(o, Box) for o in boxes):
            return False
        left = list(self.workspace)
        for o in boxes:
            hit = next((w for w in left if _same_box(o, w)), None)
            if hit is None:
                return False
            left.remove(hit)
        return True

    def embedding(self, obstacles: Sequence[Obstacle]) -> np.ndarray | None:
        """Image policies: the ``(1, E)`` embedding of the obstacles' occupancy image (through the
        policy's view: its encoder, or the fixed view computed as in training). Raises
        :class:`UnrenderableObstacles` when the image cannot show them faithfully. The last
        :data:`EMBEDDING_CACHE` embeddings of box obstacle sets are kept (rendering the image and
        its distance field costs milliseconds; planning many queries among the same boxes pays
        it once)."""
        if not self.image:
            return None
        key = tuple(obstacles) if all(isinstance(o, Box) for o in obstacles) else None
        cache = self._embeddings
        if key is not None and key in cache:
            cache[key] = cache.pop(key)  # most recently used last
            return cache[key].copy()
        emb = self._embed(obstacles)
        if key is not None:
            cache[key] = emb
            while len(cache) > EMBEDDING_CACHE:
                cache.pop(next(iter(cache)))
        return emb.copy()

    def _embed(self, obstacles: Sequence[Obstacle]) -> np.ndarray:
        import torch

        problem = unrenderable(obstacles) or _unseen_by_view(self.network.config, obstacles)
        if problem:
            raise UnrenderableObstacles(problem)
        x = torch.tensor(_view_inputs(self.network.config, obstacles))  # (a copy: the views are shared)
        with torch.no_grad():
            return self.network.embed(x).double().numpy()

    def __repr__(self) -> str:
        return f"Policy({self.name!r}, scenario={self.scenario!r}, file={str(self.path)!r})"


_VIEWS: dict = {}
"""The last :data:`EMBEDDING_CACHE` view inputs computed, by (view settings, box obstacles), shared by
every policy: image policies with the same view (the shipped vision policy and its second
opinions) read the same occupancy image and distance field, computed once."""


_IMAGES: dict = {}
"""The occupancy images of the last :data:`EMBEDDING_CACHE` box obstacle sets, shared by every
view (a ``"box-local"`` primary and ``"sdf-local"`` second opinions render the boxes once)."""


def _view_inputs(config, obstacles: Sequence[Obstacle]) -> np.ndarray:
    """What ``config``'s network embeds for ``obstacles``: :func:`hybridmp.networks.view_inputs`
    of their occupancy image ``(1, E)`` (or ``(1, H, W)``), from :data:`_VIEWS` for box sets."""
    from .networks import view_inputs
    from .scenarios import occupancy_image

    key = None
    if all(isinstance(o, Box) for o in obstacles):
        key = (config.view, tuple(config.image_shape), tuple(config.view_grid), config.view_encoder_sha,
               config.local_boxes, tuple(obstacles))
        hit = _VIEWS.get(key)
        if hit is not None:
            return hit
    image = _IMAGES.get(key[-1]) if key is not None else None
    if image is None:
        image = occupancy_image(tuple(obstacles))
        if key is not None:  # one rendering for every view of these boxes (the second opinions may read another)
            image.flags.writeable = False
            _IMAGES[key[-1]] = image
            while len(_IMAGES) > EMBEDDING_CACHE:
                _IMAGES.pop(next(iter(_IMAGES)), None)
    views = view_inputs(config, image[None], obstacles=[list(obstacles)])
    if key is not None:
        views.flags.writeable = False  # shared: nobody may change it in place
        _VIEWS[key] = views
        while len(_VIEWS) > EMBEDDING_CACHE:
            _VIEWS.pop(next(iter(_VIEWS)), None)
    return views


class UnrenderableObstacles(Exception):
    """The obstacles cannot be drawn into an image policy's occupancy image (the planner then
    uses OMPL alone and says why in ``PlanResult.reason``)."""


def unrenderable(obstacles: Sequence[Obstacle]) -> str:
    """Why an image policy cannot see ``obstacles`` (empty when it can): each must cross the
    arm's plane (y = 0) and lie inside the image's window (x in [-0.5, 0.5], z in [0, 0.5] m)."""
    from .scenarios import IMAGE_X, IMAGE_Z

    for i, o in enumerate(obstacles):
        if isinstance(o, Box):
            lo, hi = o.corners().min(axis=0), o.corners().max(axis=0)
        elif isinstance(o, MeshObstacle):
            lo, hi = np.asarray(o.mesh.bounds, float)
        else:
            return f"obstacle {i} is a {type(o).__name__}"
        if not lo[1] <= 0.0 <= hi[1]:
            return f"obstacle {i} does not cross the arm's plane y = 0 (y in [{lo[1]:.3g}, {hi[1]:.3g}] m)"
        if lo[0] < IMAGE_X[0] or hi[0] > IMAGE_X[1] or lo[2] < IMAGE_Z[0] or hi[2] > IMAGE_Z[1]:
            return (f"obstacle {i} reaches outside the image window x in {list(IMAGE_X)}, z in {list(IMAGE_Z)} m "
                    f"(x [{lo[0]:.3g}, {hi[0]:.3g}], z [{lo[2]:.3g}, {hi[2]:.3g}])")
    return ""


def _unseen_by_view(config, obstacles: Sequence[Obstacle]) -> str:
    """Why a ``"box-local"`` network cannot read ``obstacles`` (empty when it can): it reads
    boxes only, at most :attr:`NetworkConfig.local_boxes` of them."""
    if config.view != "box-local":
        return ""
    from .arm_boxes import unreadable

    return unreadable(list(obstacles), config.local_boxes)


def _same_box(a: Box, b: Box) -> bool:
    # plain floats: np.allclose costs ~50 us a call, and the planner asks for every query
    return all(abs(x - y) <= WORKSPACE_MATCH_TOL
               for k in ("center", "size", "rpy") for x, y in zip(getattr(a, k), getattr(b, k)))


def load(spec: str | os.PathLike, robot: RobotModel) -> Policy:
    """A shipped policy by name (``"simple"``, ``"hard"``, ``"vision"``, ...) or a
    policy file path, checked against ``robot``.

    Raises:
        PolicyFileError: no such shipped policy or file, a corrupt file, or one trained for
            another robot (the message names both).
    """
    text = os.fspath(spec)
    is_path = isinstance(spec, os.PathLike) or text.endswith(".pt") or os.sep in text
    path = Path(text) if is_path else shipped_policy_path(text)
    pf = load_policy(path, robot_record=robot_record(robot), robot=robot)
    workspace = None if pf.workspace is None else tuple(
        Box(tuple(b["center"]), tuple(b["size"]), tuple(b.get("rpy", (0.0, 0.0, 0.0)))) for b in pf.workspace)
    name = text if not is_path else path.stem
    want = robot.dof + robot.task_dim + (robot.dof if pf.network.goal_joints else 0)
    if pf.actor.obs_dim != want:
        raise PolicyFileError(f"{path}: its actor reads {pf.actor.obs_dim} observation values, but {robot.name} "
                              f"observations have {want} (joints, goal point"
                              f"{', goal joints' if pf.network.goal_joints else ''})")
    return Policy(name, path, NumpyActor(pf.actor), MDPConfig(**pf.mdp), pf.scenario, workspace, dict(pf.info),
                  pf.actor, dict(pf.robot))


def shipped_for(robot: RobotModel) -> list[Policy]:
    """Every shipped policy trained for ``robot`` (others are skipped): the fixed-workspace ones
    by name, then the image policies best first by their recorded validation success
    (:func:`measured_success`), so that among a user's boxes the best one is chosen and the
    second opinions roll out in the order most likely to succeed soonest: ``vision`` (the
    distilled network), then ``vision_alt3``, ``vision_ddpgmp``, ``vision_alt2``,
    ``vision_alt1``. (Ranked, the four DDPG-MP policies took 42.5k alternate steps on the vision
    validation queries instead of 49.0k by name, the same 27 left to OMPL.)"""
    out = []
    for name in shipped_policies():
        try:
            out.append(load(name, robot))
        except PolicyFileError:
            continue
    fixed = [p for p in out if not p.image]
    ranked = sorted((p for p in out if p.image), key=lambda p: (-measured_success(p), p.name))
    return fixed + ranked


def measured_success(policy: Policy) -> float:
    """A policy file's recorded validation success as the planner rolls it out
    (``training.ship``'s ``validation_planner``: the shield and the direction smoothing), else
    through the shield alone (``validation_shield``), else with its own directions
    (``validation``); 0 when it records none."""
    for key in ("validation_planner", "validation_shield", "validation"):
        record = policy.info.get(key)
        if isinstance(record, dict) and isinstance(record.get("success"), (int, float)):
            return float(record["success"])
    return 0.0


def resolve_policy(policy, robot: RobotModel) -> list[Policy] | None:
    """The candidates behind :class:`hybridmp.Planner`'s ``policy=``: None (pure OMPL), one
    :class:`Policy` (a name, a path or a Policy), a list or tuple of those (one is picked per
    call by :func:`choose`, as for ``"auto"``), or for ``"auto"`` every shipped policy for the
    robot (an empty list when none ships)."""
    from .errors import InvalidOptionError

    if policy is None:
        return None
    if isinstance(policy, (list, tuple)):
        if not policy:
            raise InvalidOptionError("policy: an empty list (None plans with OMPL alone)")
        out = []
        for p in policy:
            if p is None or (isinstance(p, str) and p == AUTO) or isinstance(p, (list, tuple)):
                raise InvalidOptionError(f"policy: a list holds policy names, files or Policy objects, got {p!r}")
            out += resolve_policy(p, robot)
        return out
    if isinstance(policy, Policy):
        check_robot_record(policy.robot, robot_record(robot), f"policy {policy.name!r} ({policy.path})")
        return [policy]
    if isinstance(policy, str) and policy == AUTO:
        return shipped_for(robot)
    if not isinstance(policy, (str, os.PathLike)):
        raise InvalidOptionError(f"policy must be None, 'auto', a shipped policy name ({', '.join(shipped_policies())}), "
                                 f"a policy file path, a Policy or a list of them, got {type(policy).__name__} {policy!r}")
    return [load(policy, robot)]


def choose(candidates: list[Policy], obstacles: Sequence[Obstacle]) -> Policy | None:
    """The policy for these obstacles: one trained on exactly them, else an image policy,
    else :data:`FALLBACK_POLICY` (else the first); None when there are no candidates."""
    if not candidates:
        return None
    fitting = able(candidates, obstacles)
    if fitting:
        return fitting[0]
    return next((p for p in candidates if p.name == FALLBACK_POLICY), candidates[0])


def able(candidates: list[Policy], obstacles: Sequence[Obstacle]) -> list[Policy]:
    """The candidates that know these obstacles, best first: those trained on exactly them,
    then the image policies (which see any obstacles they can render; a ``"box-local"`` one
    only boxes, at most its slots), each group in the candidates' order. A fixed-workspace
    policy trained elsewhere is not among them (the planner may still use one as
    :func:`choose`'s fallback)."""
    exact = [p for p in candidates if p.workspace is not None and p.trained_for(obstacles)]
    return exact + [p for p in candidates if p.image and not _unseen_by_view(p.network.config, obstacles)]


__all__ = ["AUTO", "FALLBACK_POLICY", "Policy", "UnrenderableObstacles", "able", "choose", "load", "measured_success",
           "resolve_policy", "shipped_for", "unrenderable"]
