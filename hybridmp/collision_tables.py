"""The explicit tables both motion checks work from: primitive motion rates, self pairs and
their relative rates, and the flat arrays the compiled core (:mod:`hybridmp.collision_kernels`)
reads. Built once per robot (and per obstacle set for the obstacle rows); nothing here reads
another module's private attributes.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from . import collision_kernels as ck
from . import convex_distance as cd
from .geometry import Box, Obstacle


@dataclass(frozen=True)
class PairTable:
    """Everything the certified motion check needs to know about the robot's pairs.

    Robot-obstacle pairs are flattened primitive-major (pair ``k`` is primitive ``k // O`` with
    obstacle ``k % O``); self pairs follow.
    """

    prim_rate: np.ndarray
    """``(P, dof)``: bound on how far (m) any point of primitive ``p`` moves per radian (or
    metre) of joint ``j``."""
    prim_radius: np.ndarray
    """``(P,)`` bounding-sphere radius of each primitive about its centre (m)."""
    prim_half: np.ndarray
    """``(P, 3)`` half sizes of a box about each primitive's centre (its axes) enclosing it."""
    self_a: np.ndarray
    """``(S,)`` first primitive of each self pair."""
    self_b: np.ndarray
    """``(S,)`` second primitive of each self pair."""
    self_rate: np.ndarray
    """``(S, dof)`` bound on the relative motion of the two primitives of each self pair."""
    ft: np.ndarray
    """Float table of the compiled core (layout in :mod:`hybridmp.collision_kernels`)."""
    it: np.ndarray
    """Integer table of the compiled core."""

    @property
    def n_primitives(self) -> int:
        return len(self.prim_radius)

    @property
    def n_self_pairs(self) -> int:
        return len(self.self_a)


def joint_contributions(robot, primitives) -> tuple[np.ndarray, np.ndarray]:
    """How fast each active joint moves each primitive: ``contrib (P, J)`` (m per unit of the
    configuration entry the joint follows) and that entry per joint ``(J,)`` (-1 for joints
    that do not move: fixed or held).

    ``contrib[p, j]`` bounds the distance from joint ``j``'s axis to any point of primitive
    ``p`` over the whole joint range (the lever arm: the chain's link offsets plus the
    primitive's centre distance and bounding radius; prismatic joints below add their travel),
    times the joint's mimic multiplier; 0 where joint ``j`` is not on ``p``'s chain.
    """
    joints = robot.joints
    contrib = np.zeros((len(primitives), len(joints)))
    entry = np.array([jt.active for jt in joints], np.int64)
    child_of = {jt.child: k for k, jt in enumerate(joints)}
    travel = np.maximum(np.abs(robot.lower), np.abs(robot.upper))
    for pi, prim in enumerate(primitives):
        arm = float(np.linalg.norm(prim.local_t)) + prim.radius
        link = prim.link
        while link in child_of:
            k = child_of[link]
            joint = joints[k]
            if joint.active >= 0:
                m = abs(joint.multiplier)
                if joint.kind == "revolute":
                    contrib[pi, k] = m * arm
                else:  # prismatic: every point moves at unit speed; the arm grows by the travel
                    contrib[pi, k] = m
                    arm += m * travel[joint.active] + abs(joint.offset)
            elif joint.kind == "prismatic":  # a held prismatic joint still offsets the child
                arm += abs(joint.value)
            arm += float(np.linalg.norm(joint.origin_t))
            link = joint.parent
    return contrib, entry


def _per_entry(contrib: np.ndarray, entry: np.ndarray, dof: int) -> np.ndarray:
    """Sum joint contributions ``(..., J)`` into configuration entries ``(..., dof)``."""
    out = np.zeros((*contrib.shape[:-1], dof))
    for k, d in enumerate(entry):
        if d >= 0:
            out[..., d] += contrib[..., k]
    return out


def _self_pair_rates(contrib: np.ndarray, entry: np.ndarray, dof: int, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Relative motion rates ``(S, dof)`` of self pairs ``(a[s], b[s])`` from the joint
    contributions: only the joints on exactly one of the two chains move one primitive relative
    to the other (a joint on both moves them rigidly together); a mimic joint is its own joint,
    though it shares its leader's configuration entry."""
    on = contrib > 0
    only_a = on[a] & ~on[b]
    only_b = on[b] & ~on[a]
    return _per_entry(contrib[a] * only_a + contrib[b] * only_b, entry, dof)


_KIND = {"box": cd.BOX, "cylinder": cd.CYLINDER, "sphere": cd.SPHERE, "mesh": cd.HULL}


def build_pair_table(robot, primitives, self_pairs: Sequence[tuple[int, int]]) -> PairTable:
    """The :class:`PairTable` of ``robot``'s ``primitives`` (from
    :func:`hybridmp.collision_geometry.build_robot_primitives`) and its tested self pairs."""
    P, dof = len(primitives), robot.dof
    contrib, entry = joint_contributions(robot, primitives)
    # Per configuration entry: the sum over the joints that follow it, mimic joints included.
    rate = _per_entry(contrib, entry, dof)
    sp = np.array(list(self_pairs), np.int64).reshape(-1, 2)
    a, b = sp[:, 0].copy(), sp[:, 1].copy()
    self_rate = _self_pair_rates(contrib, entry, dof, a, b)
    radius = np.array([p.radius for p in primitives], float)
    half = np.array([p.half_extents for p in primitives], float).reshape(P, 3)

    chain = robot.chain_tables()
    J = chain["n_joints"]
    kind = np.zeros(J, np.int64)
    idx = np.full(J, -1, np.int64)
    mult = np.zeros(J)
    off = np.zeros(J)
    for k, jt in enumerate(robot.joints):
        kind[k] = {"fixed": 0, "revolute": 1, "prismatic": 2}[jt.kind]
        if jt.active >= 0:
            idx[k], mult[k], off[k] = jt.active, jt.multiplier, jt.offset
        else:
            off[k] = jt.value
    links = np.array(chain["links"], np.int64).reshape(-1, 2)
    local = np.zeros((P, 4, 4))
    dims = np.zeros((P, 3))
    pkind = np.zeros(P, np.int64)
    voff = np.zeros(P, np.int64)
    vcnt = np.zeros(P, np.int64)
    verts = [np.zeros((0, 3))]
    n_verts = 0
    for p, prim in enumerate(primitives):
        local[p, :3, :3], local[p, :3, 3], local[p, 3, 3] = prim.local_R, prim.local_t, 1.0
        pkind[p] = _KIND[prim.kind]
        if prim.kind == "box":
            dims[p] = 0.5 * np.asarray(prim.dims["size"], float)
        elif prim.kind == "cylinder":
            dims[p] = (prim.dims["radius"], 0.5 * prim.dims["length"], 0.0)
        elif prim.kind == "sphere":
            dims[p, 0] = prim.dims["radius"]
        else:
            v = np.asarray(prim.dims["vertices"], float).reshape(-1, 3)
            voff[p], vcnt[p] = n_verts, len(v)
            verts.append(v)
            n_verts += len(v)
    header = np.zeros(ck.HEADER, np.int64)
    header[ck.H_DOF], header[ck.H_JOINTS], header[ck.H_LINKS] = dof, J, len(robot.link_names)
    header[ck.H_PRIMS], header[ck.H_SELF], header[ck.H_VERTS] = P, len(a), n_verts
    int_parts = [(ck.I_JKIND, kind), (ck.I_JIDX, idx), (ck.I_JPARENT, links[:, 0]), (ck.I_JCHILD, links[:, 1]),
                 (ck.I_PKIND, pkind), (ck.I_PLINK, np.array([p.link for p in primitives], np.int64)),
                 (ck.I_SPA, a), (ck.I_SPB, b), (ck.I_PVOFF, voff), (ck.I_PVCNT, vcnt)]
    pos = ck.HEADER
    ints = [header]
    for slot, arr in int_parts:
        header[slot] = pos
        ints.append(np.asarray(arr, np.int64).reshape(-1))
        pos += ints[-1].size
    float_parts = [(ck.F_A, chain["A"]), (ck.F_B, chain["B"]), (ck.F_C, chain["C"]), (ck.F_D, chain["D"]),
                   (ck.F_JMULT, mult), (ck.F_JOFF, off), (ck.F_PLOCAL, local), (ck.F_PDIMS, dims),
                   (ck.F_PRADIUS, radius), (ck.F_PHALF, half), (ck.F_PRATE, rate), (ck.F_SPRATE, self_rate),
                   (ck.F_LOWER, robot.lower), (ck.F_UPPER, robot.upper), (ck.F_VERTS, np.vstack(verts))]
    floats = []
    fpos = 0
    for slot, arr in float_parts:
        header[slot] = fpos
        floats.append(np.ascontiguousarray(arr, float).reshape(-1))
        fpos += floats[-1].size
    it = np.concatenate(ints)
    ft = np.concatenate(floats)
    return PairTable(rate, radius, half, a, b, self_rate, ft, it)


def obstacle_rows(obstacles: Sequence[Obstacle]) -> np.ndarray | None:
    """Box obstacles as compiled-core rows ``(O, 15)`` (centre, rotation row-major, half
    extents); None if any obstacle is not a box (the FCL path then handles the world)."""
    rows = np.zeros((len(obstacles), ck.OB_WIDTH))
    for o, ob in enumerate(obstacles):
        if not isinstance(ob, Box):
            return None
        rows[o, :3] = ob.center
        rows[o, 3:12] = np.asarray(ob.rotation, float).reshape(-1)
        rows[o, 12:] = ob.half_extents
    return rows


def stack_obstacle_rows(sets: Sequence[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Several worlds' rows as ``(W, O_max, 15)`` (padding far away) and their counts ``(W,)``."""
    n = np.array([len(r) for r in sets], np.int64)
    out = np.zeros((len(sets), max(int(n.max(initial=0)), 1), ck.OB_WIDTH))
    out[:, :, :3] = 1e9
    out[:, :, 3:12] = np.eye(3).reshape(-1)
    for w, r in enumerate(sets):
        out[w, :len(r)] = r
    return out, n
