"""Robot model: a URDF (loaded with yourdfpy) reduced to a fast, batched kinematic chain.

The model keeps the URDF's link tree, chooses which joints are *active* (the configuration
space) and which actuated joints are held at fixed values, and computes forward kinematics for
``N`` configurations at once in numpy (and differentiably in torch, for training).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from .errors import InvalidConfigurationError, UnknownRobotError
from .robot_registry import BUNDLED_ROBOTS, BundledRobot, bundled_robot_path  # noqa: F401 - re-exported
from .urdf_chain import (Joint, axis_matrix, check_xml, follow_mimic, mimic_table, root_link, select_joints,
                         topological_order)

log = logging.getLogger(__name__)

_REVOLUTE = ("revolute", "continuous")


class RobotModel:
    """A kinematic chain loaded from a URDF.

    Args:
        urdf: path of a URDF file.
        active_joints: names of the joints that make up the configuration, in order. Default:
            every actuated (revolute, continuous, prismatic) joint not in ``fixed_joints``.
        fixed_joints: actuated joints held at constant values, ``{name: value}`` (radians or
            metres).
        ee_link: link carrying the end-effector point. Default: the last link of the chain.
        ee_offset: end-effector point in ``ee_link``'s frame, metres.
        task_axes: world axes forming the task space of end-effector goals (``(0, 2)`` for a
            planar arm in the XZ plane).
        name: a label for messages and pictures.

    Raises:
        UnknownRobotError: the file is missing, is not well-formed XML, or does not describe a
            usable robot (unknown joint/link names, a joint both active and fixed, ...).
        JointLimitError: a held joint's value lies outside that joint's limits.
        InvalidConfigurationError: a held joint's value is not a finite number.
    """

    def __init__(
        self,
        urdf: str | Path,
        *,
        active_joints: Sequence[str] | None = None,
        fixed_joints: Mapping[str, float] | None = None,
        ee_link: str | None = None,
        ee_offset: Sequence[float] = (0.0, 0.0, 0.0),
        task_axes: Sequence[int] = (0, 1, 2),
        name: str | None = None,
    ) -> None:
        import yourdfpy

        path = Path(urdf)
        if not path.is_file():
            raise UnknownRobotError(f"URDF file not found: {path}")
        check_xml(path)
        try:
            self.urdf = yourdfpy.URDF.load(
                str(path), build_scene_graph=False, load_meshes=False, load_collision_meshes=False
            )
        except Exception as exc:  # yourdfpy raises many kinds for malformed XML
            raise UnknownRobotError(f"could not parse URDF {path}: {exc}") from exc
        self.urdf_path = path.resolve()
        self.name = name or self.urdf.robot.name or path.stem
        fixed = {}
        for k, v in (fixed_joints or {}).items():
            try:
                fixed[str(k)] = float(v)
            except (TypeError, ValueError):
                raise InvalidConfigurationError(f"fixed joint {k!r} must be held at a number, got {v!r}") from None
            if not math.isfinite(fixed[str(k)]):
                raise InvalidConfigurationError(f"fixed joint {k!r} must be held at a finite value, got {v!r}")

        joints = list(self.urdf.robot.joints)
        root = root_link(joints, [link.name for link in self.urdf.robot.links], path)
        for j in joints:
            if j.type not in (*_REVOLUTE, "prismatic", "fixed"):
                raise UnknownRobotError(f"joint {j.name!r} has unsupported type {j.type!r}")
        mimic = mimic_table(joints, path)
        active = select_joints(joints, active_joints, fixed, mimic, path, self.name)
        order, ordered_joints = topological_order(joints, root)
        self.link_names: tuple[str, ...] = tuple(order)
        self._link_index = {n: i for i, n in enumerate(order)}

        self._joints: list[Joint] = []
        lower, upper = [0.0] * len(active), [0.0] * len(active)
        for j in ordered_joints:
            origin = np.eye(4) if j.origin is None else np.asarray(j.origin, float)
            axis = np.array([1.0, 0.0, 0.0]) if j.axis is None else np.asarray(j.axis, float)
            if j.type != "fixed":
                norm = np.linalg.norm(axis)
                if norm == 0:
                    raise UnknownRobotError(f"joint {j.name!r} has a zero axis")
                axis = axis / norm
            kind = "revolute" if j.type in _REVOLUTE else j.type
            idx = active.index(j.name) if j.name in active else -1
            value = fixed.get(j.name, 0.0) if kind != "fixed" else 0.0
            mult, off, leader = 1.0, 0.0, None
            if j.name in mimic:
                leader, mult, off, idx, value = follow_mimic(j.name, mimic, active, fixed)
            if idx >= 0 and leader is None:
                if j.type == "continuous":
                    lo, hi = -math.pi, math.pi
                elif j.limit is None or j.limit.lower is None or j.limit.upper is None:
                    raise UnknownRobotError(f"active joint {j.name!r} has no position limits")
                else:
                    lo, hi = float(j.limit.lower), float(j.limit.upper)
                if not lo < hi:
                    raise UnknownRobotError(f"joint {j.name!r} has empty limits [{lo}, {hi}]")
                lower[idx], upper[idx] = lo, hi
            self._joints.append(
                Joint(j.name, kind, self._link_index[j.parent], self._link_index[j.child],
                       origin[:3, :3].copy(), origin[:3, 3].copy(), axis, idx, value, mult, off, leader)
            )
        self.joint_names: tuple[str, ...] = tuple(active)
        self.fixed_joint_values: dict[str, float] = fixed
        self.lower = np.array(lower)
        self.upper = np.array(upper)
        self.lower.flags.writeable = False
        self.upper.flags.writeable = False

        self.ee_link = ee_link or order[-1]
        if self.ee_link not in self._link_index:
            raise UnknownRobotError(f"ee_link {self.ee_link!r} is not a link of {path.name}; links: {order}")
        self.ee_offset = np.asarray(ee_offset, float)
        if self.ee_offset.shape != (3,) or not np.all(np.isfinite(self.ee_offset)):
            raise UnknownRobotError(f"ee_offset must be three finite numbers, got {ee_offset!r}")
        self.task_axes = tuple(int(a) for a in task_axes)
        if not self.task_axes or any(a not in (0, 1, 2) for a in self.task_axes):
            raise UnknownRobotError(f"task_axes must be a non-empty subset of (0, 1, 2), got {task_axes!r}")
        # Joints on the path from the root to each link (indices into self._joints).
        self._ancestors: list[list[int]] = [[] for _ in order]
        for k, jt in enumerate(self._joints):
            self._ancestors[jt.child] = self._ancestors[jt.parent] + [k]
        self._build_chain()

    # ------------------------------------------------------------------ construction helpers
    @classmethod
    def from_name(cls, name: str) -> RobotModel:
        """Load a bundled robot (``"widowx"`` or ``"planar2"``)."""
        if name not in BUNDLED_ROBOTS:
            raise UnknownRobotError(f"unknown robot {name!r}; bundled robots: {sorted(BUNDLED_ROBOTS)} "
                                    "(or pass a URDF path)")
        spec = BUNDLED_ROBOTS[name]
        return cls(bundled_robot_path(spec.urdf), fixed_joints=dict(spec.fixed_joints),
                   ee_link=spec.ee_link, ee_offset=spec.ee_offset, task_axes=spec.task_axes, name=name)

    # ------------------------------------------------------------------ basic properties
    @property
    def dof(self) -> int:
        """Number of active joints."""
        return len(self.joint_names)

    @property
    def task_dim(self) -> int:
        """Dimension of the task space (2 for the planar WidowX)."""
        return len(self.task_axes)

    def link_index(self, link: str) -> int:
        """Index of ``link`` in :attr:`link_names` (the second axis of :meth:`link_transforms`)."""
        try:
            return self._link_index[link]
        except KeyError:
            raise UnknownRobotError(f"unknown link {link!r}; links: {list(self.link_names)}") from None

    def link_ancestor_joints(self, link: str | int) -> list[tuple[int, str, np.ndarray]]:
        """Active joints moving ``link``: list of ``(config index, kind, axis)`` root first."""
        idx = link if isinstance(link, int) else self.link_index(link)
        return [(self._joints[k].active, self._joints[k].kind, self._joints[k].axis)
                for k in self._ancestors[idx] if self._joints[k].active >= 0]

    def rigid_groups(self) -> list[int]:
        """For each link, the id of the rigid body it belongs to (links joined by fixed or
        held joints move together)."""
        group = list(range(len(self.link_names)))
        for jt in self._joints:
            if jt.active < 0:
                group[jt.child] = group[jt.parent]
        return group

    def parent_link(self, link: int) -> int:
        """Index of the parent link of ``link`` (-1 for the root)."""
        for jt in self._joints:
            if jt.child == link:
                return jt.parent
        return -1

    @property
    def joints(self) -> tuple[Joint, ...]:
        """Every joint of the chain, parents before children (name, kind, parent and child link
        indices, origin, unit axis, active index or -1, held value)."""
        return tuple(self._joints)

    def chain_tables(self) -> dict:
        """The forward-kinematics tables per joint (read-only copies): ``A``, ``B``, ``C``, ``D``
        ``(J, 4, 4)`` with ``joint = A + sin(angle) B + (1 - cos(angle)) C + travel D``, ``is_rev``,
        ``is_pri`` ``(J,)`` and ``links`` (parent, child) link indices."""
        c = self._chain
        return {k: (v.copy() if isinstance(v, np.ndarray) else v) for k, v in c.items()}

    def joint_origins(self) -> list[tuple[int, int, int, np.ndarray]]:
        """For each joint: ``(parent link, child link, active index, origin translation)``."""
        return [(jt.parent, jt.child, jt.active, jt.origin_t) for jt in self._joints]

    # ------------------------------------------------------------------ input checks
    def check_configuration(self, q, what: str = "configuration", *, batch: bool = False) -> np.ndarray:
        """Return ``q`` as a float array, raising :class:`InvalidConfigurationError` if its shape
        is not ``(dof,)`` (or ``(N, dof)`` with ``batch=True``) or if it holds NaN/inf."""
        try:
            arr = np.asarray(q, dtype=float)
        except (TypeError, ValueError) as exc:
            raise InvalidConfigurationError(f"{what} must be numeric, got {q!r}") from exc
        ok = arr.ndim == 2 and arr.shape[1] == self.dof if batch else arr.shape == (self.dof,)
        if not ok:
            want = f"(N, {self.dof})" if batch else f"({self.dof},)"
            raise InvalidConfigurationError(
                f"{what} must have shape {want} for {self.name} (joints {list(self.joint_names)}), "
                f"got shape {arr.shape}")
        if not np.all(np.isfinite(arr)):
            raise InvalidConfigurationError(f"{what} contains NaN or inf: {arr.tolist()}")
        return arr

    def within_limits(self, q: np.ndarray, *, tol: float = 0.0) -> np.ndarray | bool:
        """True where every joint of ``q`` (``(dof,)`` or ``(N, dof)``) is within its limits."""
        q = np.asarray(q, float)
        ok = np.all((q >= self.lower - tol) & (q <= self.upper + tol), axis=-1)
        return bool(ok) if q.ndim == 1 else ok

    def random_configurations(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """``(n, dof)`` configurations drawn uniformly within the joint limits."""
        return rng.uniform(self.lower, self.upper, size=(n, self.dof))

    # ------------------------------------------------------------------ kinematics (numpy)
    def link_transforms(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """World rotations ``(N, L, 3, 3)`` and translations ``(N, L, 3)`` of every link.

        ``q`` is ``(N, dof)`` (or ``(dof,)``, giving ``(L, 3, 3)`` and ``(L, 3)``); the link order
        is :attr:`link_names`. No input checking: call :meth:`check_configuration` first.
        """
        T = self.link_matrices(q)
        return T[..., :3, :3], T[..., :3, 3]

    def link_matrices(self, q: np.ndarray) -> np.ndarray:
        """Homogeneous world transforms ``(N, L, 4, 4)`` (or ``(L, 4, 4)``) of every link."""
        q = np.asarray(q, float)
        single = q.ndim == 1
        if single:
            q = q[None]
        n = q.shape[0]
        c = self._chain
        values = np.empty((n, c["n_joints"]))
        values[:, c["active_cols"]] = q[:, c["active_idx"]] * c["active_mult"] + c["active_off"]
        values[:, c["const_cols"]] = c["const_values"]
        # origin @ [R(angle) | axis * travel] = A + sin B + (1 - cos) C + travel D, per joint.
        angle = values * c["is_rev"]
        joint_T = (c["A"] + np.sin(angle)[..., None, None] * c["B"]
                   + (1.0 - np.cos(angle))[..., None, None] * c["C"])
        if c["has_prismatic"]:
            joint_T = joint_T + (values * c["is_pri"])[..., None, None] * c["D"]
        T = np.empty((n, len(self.link_names), 4, 4))
        T[:, 0] = np.eye(4)
        for j, (parent, child) in enumerate(c["links"]):
            T[:, child] = T[:, parent] @ joint_T[:, j]
        return T[0] if single else T

    def _build_chain(self) -> None:
        J = len(self._joints)
        origin = np.zeros((J, 4, 4))
        K = np.zeros((J, 3, 3))
        axis = np.zeros((J, 3))
        for k, jt in enumerate(self._joints):
            origin[k, :3, :3], origin[k, :3, 3], origin[k, 3, 3] = jt.origin_R, jt.origin_t, 1.0
            axis[k] = jt.axis if jt.kind != "fixed" else 0.0
            K[k] = axis_matrix(axis[k])
        active_cols = [k for k, jt in enumerate(self._joints) if jt.active >= 0]
        const_cols = [k for k, jt in enumerate(self._joints) if jt.active < 0]
        K4 = np.zeros((J, 4, 4))
        K4[:, :3, :3] = K
        D = np.zeros((J, 4, 4))
        D[:, :3, 3] = np.einsum("jab,jb->ja", origin[:, :3, :3], axis)
        is_pri = np.array([jt.kind == "prismatic" for jt in self._joints], float)
        self._chain = {
            "A": origin,
            "B": origin @ K4,
            "C": origin @ K4 @ K4,
            "D": D * is_pri[:, None, None],
            "has_prismatic": bool(is_pri.any()),
            "is_pri": is_pri,
            "n_joints": J,
            "is_rev": np.array([jt.kind == "revolute" for jt in self._joints], float),
            "active_cols": np.array(active_cols, int),
            "active_idx": np.array([self._joints[k].active for k in active_cols], int),
            "active_mult": np.array([self._joints[k].multiplier for k in active_cols], float),
            "active_off": np.array([self._joints[k].offset for k in active_cols], float),
            "const_cols": np.array(const_cols, int),
            "const_values": np.array([self._joints[k].value for k in const_cols], float),
            "links": [(jt.parent, jt.child) for jt in self._joints],
        }

    def link_pose(self, q: np.ndarray, link: str) -> np.ndarray:
        """``(4, 4)`` (or ``(N, 4, 4)``) homogeneous world transform of ``link``."""
        R, t = self.link_transforms(q)
        i = self.link_index(link)
        T = np.zeros(R.shape[:-3] + (4, 4))
        T[..., :3, :3] = R[..., i, :, :]
        T[..., :3, 3] = t[..., i, :]
        T[..., 3, 3] = 1.0
        return T

    def ee_position(self, q: np.ndarray) -> np.ndarray:
        """World position ``(3,)`` or ``(N, 3)`` of the end-effector point, metres."""
        R, t = self.link_transforms(q)
        i = self._link_index[self.ee_link]
        return t[..., i, :] + R[..., i, :, :] @ self.ee_offset

    def task_position(self, q: np.ndarray) -> np.ndarray:
        """End-effector point in task space: ``(task_dim,)`` or ``(N, task_dim)``, metres."""
        return self.ee_position(q)[..., list(self.task_axes)]

    def task_jacobian(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The end-effector point in task space ``(N, task_dim)`` (m) and its Jacobian
        ``(N, task_dim, dof)`` (m/rad, or m/m for prismatic joints) at configurations ``q``
        ``(N, dof)``, from one batched forward kinematics: a revolute joint moves the point by
        ``axis x (point - joint origin)``, a prismatic one along its axis, each scaled by its
        mimic multiplier and summed per active joint. Exact, not finite differences."""
        q = np.asarray(q, float).reshape(-1, self.dof)
        T = self.link_matrices(q)
        ee = self._link_index[self.ee_link]
        p = T[:, ee, :3, 3] + T[:, ee, :3, :3] @ self.ee_offset  # (N, 3)
        J = np.zeros((len(q), 3, self.dof))
        for jt in (self._joints[k] for k in self._ancestors[ee]):
            if jt.active < 0 or jt.kind not in ("revolute", "prismatic"):
                continue
            axis = T[:, jt.child, :3, :3] @ jt.axis  # the joint's axis in the world (N, 3)
            col = axis if jt.kind == "prismatic" else _cross(axis, p - T[:, jt.child, :3, 3])
            J[:, :, jt.active] += jt.multiplier * col
        axes = list(self.task_axes)
        return p[:, axes], J[:, axes, :]

    def task_point(self, q: np.ndarray) -> np.ndarray:
        """:meth:`task_position` of one configuration ``(dof,)`` -> ``(task_dim,)`` (m), faster:
        only the joints between the base and the end-effector link, 2-D matrix products (the
        neural rollout calls it once per step)."""
        fast = self.__dict__.get("_ee_fast")
        if fast is None:
            fast = self._ee_fast = self._build_ee_fast()
        cols, A, B, C, active, const, rev, offset, axes = fast
        values = np.empty(len(cols))
        values[active[0]] = np.asarray(q, float)[active[1]] * active[2] + active[3]
        values[const[0]] = const[1]
        angle = values * rev
        s, c = np.sin(angle), 1.0 - np.cos(angle)
        T = A[0] + s[0] * B[0] + c[0] * C[0]
        for k in range(1, len(cols)):
            T = T @ (A[k] + s[k] * B[k] + c[k] * C[k])
        return (T[:3, :3] @ offset + T[:3, 3])[axes]

    def ee_speed_bound(self) -> float:
        """``L`` (m/rad): the end-effector point moves at most ``L * |dq|`` (joint-space L2) in
        any motion ``dq`` (Cauchy-Schwarz over the joints' lever arms: each revolute joint's
        arm is at most the summed lengths of the joint offsets after it plus the end-effector
        offset). Computed once (the rollout asks for every query)."""
        bound = self.__dict__.get("_ee_speed")
        if bound is not None:
            return bound
        fast = self.__dict__.get("_ee_fast")
        if fast is None:
            fast = self._ee_fast = self._build_ee_fast()
        cols, A = fast[0], fast[1]
        lengths = np.linalg.norm(A[:, :3, 3], axis=1)
        tail = np.linalg.norm(self.ee_offset)
        arms = np.array([lengths[k + 1:].sum() + tail for k in range(len(cols))])
        # Per configuration entry: the summed arms of the joints it drives (a mimic joint adds
        # |multiplier| times its arm to its leader's), then Cauchy-Schwarz over the entries.
        where, idx, mult = fast[4][0], fast[4][1], fast[4][2]
        per_dof = np.zeros(self.dof)
        np.add.at(per_dof, idx, arms[where] * np.abs(mult))
        self._ee_speed = float(np.linalg.norm(per_dof))
        return self._ee_speed

    def _build_ee_fast(self):
        c = self._chain
        if c["has_prismatic"]:
            raise NotImplementedError("task_point supports revolute and fixed joints only")
        parent_joint = {child: j for j, (_parent, child) in enumerate(c["links"])}
        cols, link = [], self._link_index[self.ee_link]
        while link in parent_joint:
            j = parent_joint[link]
            cols.append(j)
            link = c["links"][j][0]
        cols = cols[::-1]
        where = {j: k for k, j in enumerate(cols)}
        act = [(where[j], i, m, o) for j, i, m, o in zip(c["active_cols"], c["active_idx"], c["active_mult"],
                                                         c["active_off"]) if j in where]
        con = [(where[j], v) for j, v in zip(c["const_cols"], c["const_values"]) if j in where]
        active = (np.array([a[0] for a in act], int), np.array([a[1] for a in act], int),
                  np.array([a[2] for a in act], float), np.array([a[3] for a in act], float))
        const = (np.array([a for a, _ in con], int), np.array([b for _, b in con], float))
        return (cols, c["A"][cols], c["B"][cols], c["C"][cols], active, const, c["is_rev"][cols],
                np.asarray(self.ee_offset, float), list(self.task_axes))

    # ------------------------------------------------------------------ kinematics (torch)
    def torch_kinematics(self):
        """The chain as a :class:`hybridmp.torch_kinematics.TorchKinematics` module (float64
        constants, built once and cached). Modules that keep FK state of their own (and move it
        with ``.to``) should build their own ``TorchKinematics(robot)``."""
        kin = self.__dict__.get("_torch_kinematics")
        if kin is None:
            from .torch_kinematics import TorchKinematics

            kin = self._torch_kinematics = TorchKinematics(self)
        return kin

    def ee_position_torch(self, q):
        """Differentiable end-effector position: torch ``(N, dof)`` -> ``(N, 3)``, metres.

        Follows the dtype and device of ``q``.
        """
        return self.torch_kinematics().ee_position(q)

    def link_frames_torch(self, q):
        """Differentiable world frames of every link: rotations ``(N, L, 3, 3)`` and origins
        ``(N, L, 3)`` (torch, views of one ``(N, L, 3, 4)`` tensor), metres."""
        return self.torch_kinematics().link_frames(q)

    def link_origins_torch(self, q):
        """Differentiable world origins of every link: torch ``(N, dof)`` -> ``(N, L, 3)``, metres."""
        return self.torch_kinematics().link_frames(q)[1]

    def task_position_torch(self, q):
        """Differentiable task-space end-effector point: torch ``(N, dof)`` -> ``(N, task_dim)``."""
        return self.torch_kinematics().task_position(q)

    def __repr__(self) -> str:
        return (f"RobotModel(name={self.name!r}, dof={self.dof}, joints={list(self.joint_names)}, "
                f"ee_link={self.ee_link!r})")


def resolve_robot(
    robot: str | Path | RobotModel,
    *,
    active_joints: Sequence[str] | None = None,
    fixed_joints: Mapping[str, float] | None = None,
    ee_link: str | None = None,
    ee_offset: Sequence[float] | None = None,
    task_axes: Sequence[int] | None = None,
) -> RobotModel:
    """The :class:`RobotModel` meant by ``robot``: a bundled robot name (``"widowx"``,
    ``"planar2"``), the path of a URDF file, or a model (returned as is).

    The options (see :class:`RobotModel`) override a bundled robot's defaults; for a URDF path
    they default to every actuated joint, the chain's last link, no offset and task axes
    ``(0, 1, 2)``; with a :class:`RobotModel` they must be left out.

    Raises:
        UnknownRobotError: an unknown name, a missing or unreadable file, options given with a
            model, or an argument of another type.
    """
    custom = (active_joints, fixed_joints, ee_link, ee_offset, task_axes)
    if isinstance(robot, RobotModel):
        if any(v is not None for v in custom):
            raise UnknownRobotError("pass robot options either to RobotModel or to Planner, not both")
        return robot
    if isinstance(robot, str) and robot in BUNDLED_ROBOTS:
        if all(v is None for v in custom):
            return RobotModel.from_name(robot)
        spec = BUNDLED_ROBOTS[robot]
        held = dict(spec.fixed_joints)
        if fixed_joints is None and active_joints is not None:
            clash = [str(n) for n in active_joints if n in held]
            if clash:
                raise UnknownRobotError(
                    f"{robot!r} holds {', '.join(f'{n}={held[n]:g}' for n in clash)} fixed by default, so "
                    f"{clash} cannot be active; pass fixed_joints={{}} (or fixed_joints without "
                    f"{', '.join(repr(n) for n in clash)}) to free {'it' if len(clash) == 1 else 'them'}")
        return RobotModel(
            bundled_robot_path(spec.urdf),
            active_joints=active_joints,
            fixed_joints=held if fixed_joints is None else fixed_joints,
            ee_link=ee_link or spec.ee_link,
            ee_offset=spec.ee_offset if ee_offset is None else ee_offset,
            task_axes=spec.task_axes if task_axes is None else task_axes,
            name=robot,
        )
    if isinstance(robot, (str, Path)):
        path = Path(robot)
        if path.suffix.lower() != ".urdf" and not path.is_file():
            raise UnknownRobotError(f"unknown robot {str(robot)!r}; bundled robots: {sorted(BUNDLED_ROBOTS)}, "
                                    "or pass the path of a .urdf file")
        return RobotModel(path, active_joints=active_joints, fixed_joints=fixed_joints, ee_link=ee_link,
                          ee_offset=(0.0, 0.0, 0.0) if ee_offset is None else ee_offset,
                          task_axes=(0, 1, 2) if task_axes is None else task_axes)
    raise UnknownRobotError(f"robot must be a bundled name, a URDF path or a RobotModel, got {type(robot).__name__}")


def robot_record(robot: str | Path | RobotModel) -> dict:
    """What identifies a robot in a cache or a shipped data file: name, URDF content hash
    (sha256) and kinematic settings (``robot`` as for :func:`resolve_robot`)."""
    import hashlib

    robot = resolve_robot(robot)
    return {
        "name": robot.name,
        "urdf_sha256": hashlib.sha256(Path(robot.urdf_path).read_bytes()).hexdigest(),
        "active_joints": list(robot.joint_names),
        "fixed_joints": {k: float(v) for k, v in sorted(robot.fixed_joint_values.items())},
        "ee_link": robot.ee_link,
        "ee_offset": [float(v) for v in robot.ee_offset],
        "task_axes": list(robot.task_axes),
    }


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise cross products of ``(N, 3)`` arrays (``np.cross`` costs more in overhead)."""
    out = np.empty_like(a)
    out[:, 0] = a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1]
    out[:, 1] = a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2]
    out[:, 2] = a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]
    return out
