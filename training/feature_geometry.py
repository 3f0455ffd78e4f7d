"""The geometry under :mod:`training.features`: points on the links, first minima, and the signed
distances between the primitives' task-plane rectangles with their gradient written out (the
self-distance features; :mod:`training.feature_kernels` compiles the same for a CPU).

Rectangles and pairs keep the batch as the last axis: boxes ``(S, 4, 2, C)`` (sections, corners,
plane axes, configurations), pair rectangles ``(6, M, C)``.
"""

from __future__ import annotations

import numpy as np
import torch
from torch.autograd.function import once_differentiable

from hybridmp.image_features import primitive_sections
from hybridmp.robot import RobotModel

from . import feature_kernels

_CORNER_SIGNS = ((1.0, 1.0), (1.0, -1.0), (-1.0, 1.0), (-1.0, -1.0))
_SAME_SIZE_INT = {torch.float64: torch.int64, torch.float32: torch.int32, torch.float16: torch.int16,
                  torch.bfloat16: torch.int16}


def _axis_points(robot: RobotModel) -> tuple[np.ndarray, np.ndarray]:
    """Link index and link-frame position of three points per moving primitive section: its
    centre and the two ends of its longest in-plane axis."""
    links, pts = [], []
    for sec in primitive_sections(robot):
        k = int(np.argmax(sec["half"]))
        e = sec["axes"][k] * sec["half"][k]
        for p in (sec["t"], sec["t"] + e, sec["t"] - e):
            links.append(sec["link"])
            pts.append(p)
    return np.array(links, int), np.array(pts, float)


def _point_weights(n_links: int, links: np.ndarray, local: np.ndarray) -> np.ndarray:
    """Weights ``(P, 4 L)`` with ``x_p = sum_(l, j) W[p, (l, j)] [R_l | t_l][i, j]`` the task-plane
    coordinate ``i`` of point ``p`` (on link ``links[p]``, at ``local[p]`` in its frame)."""
    P = len(links)
    W = np.zeros((P, n_links, 4))
    W[np.arange(P), links] = np.concatenate([np.asarray(local, float), np.ones((P, 1))], axis=1)
    return W.reshape(P, n_links * 4)


def _first_min(values: list[torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
    """Elementwise minimum of equally shaped tensors and the index (float, first on ties) of the
    tensor holding it. Comparisons and float arithmetic only: on a CPU, ``argmin`` over a short
    leading axis, ``where`` and ``masked_fill`` are several times slower."""
    low, arg = values[0], torch.zeros_like(values[0])
    for k, v in enumerate(values[1:], 1):
        better = (v < low).to(v.dtype)
        arg = torch.lerp(arg, torch.full_like(arg, float(k)), better)
        low = torch.minimum(low, v)
    return low, arg


def _segment_argmin(d: torch.Tensor, segments: list[tuple[int, int]]) -> torch.Tensor:
    """For values ``d`` ``(P, C)``: per segment ``[a, b)`` of rows, the row (into ``d``) of the
    first minimum in each column; ``(len(segments), C)`` long. Found as the largest of
    descending ranks where a row equals the segment's ``amin``: reductions across rows of a
    ``(P, C)`` tensor are fast on a CPU only without indices."""
    out = []
    for a, b in segments:
        seg = d[a:b]
        kind = torch.uint8 if b - a < 256 else torch.int32
        rank = torch.arange(b - a, 0, -1, dtype=kind, device=d.device)[:, None]  # the first row ranks highest
        hit = (seg == seg.amin(dim=0, keepdim=True)) * rank
        out.append(b - hit.amax(dim=0).long())
    return torch.stack(out)


def _pair_frames(A: torch.Tensor, B: torch.Tensor) -> tuple[torch.Tensor, ...]:
    """For rectangle pairs ``A``, ``B`` ``(6, ...)`` (centre, unit axis u, half extents along u
    and along v = u turned by +90 degrees): B's axis in A's frame ``(c, s)`` and the centres'
    offset in A's frame ``(pa, qa)`` and in B's ``(pb, qb)``."""
    ca0, ca1, ua0, ua1 = A[:4]
    cb0, cb1, ub0, ub1 = B[:4]
    d0, d1 = cb0 - ca0, cb1 - ca1
    c = torch.addcmul(ua0 * ub0, ua1, ub1)
    s = torch.addcmul(ua0 * ub1, ua1, ub0, value=-1)
    pa = torch.addcmul(d0 * ua0, d1, ua1)
    qa = torch.addcmul(d1 * ua0, d0, ua1, value=-1)
    pb = torch.addcmul(pa * c, qa, s)
    qb = torch.addcmul(qa * c, pa, s, value=-1)
    return c, s, pa, qa, pb, qb


def _pair_gaps(A: torch.Tensor, B: torch.Tensor, frames: tuple[torch.Tensor, ...]) -> list[torch.Tensor]:
    """Separating-axis gaps of the pairs along A's u, A's v, B's u, B's v (``frames``: from
    :func:`_pair_frames`); their maximum is < 0 exactly when the rectangles overlap."""
    c, s, pa, qa, pb, qb = frames
    hau, hav, hbu, hbv = A[4], A[5], B[4], B[5]
    ac, as_ = c.abs(), s.abs()
    return [pa.abs().sub_(hau).addcmul_(hbu, ac, value=-1).addcmul_(hbv, as_, value=-1),
            qa.abs().sub_(hav).addcmul_(hbu, as_, value=-1).addcmul_(hbv, ac, value=-1),
            pb.abs().sub_(hbu).addcmul_(hau, ac, value=-1).addcmul_(hav, as_, value=-1),
            qb.abs().sub_(hbv).addcmul_(hau, as_, value=-1).addcmul_(hav, ac, value=-1)]


def _pair_cases(A: torch.Tensor, B: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Without autograd, for rectangle pairs ``A``, ``B`` ``(6, M, C)`` (see :func:`_pair_frames`):
    the separating-axis gap ``(M, C)`` (the largest over the 4 axes; < 0: overlap by this
    depth), the distance from the nearest corner to the other rectangle (exact when they are
    apart: the closest points include a corner) and that corner (0-3: A's, 4-7: B's, signs as in
    ``_CORNER_SIGNS``; integer). In-place arithmetic on few buffers: the cost on a CPU is memory
    traffic and the number of operations, not arithmetic."""
    frames = _pair_frames(A, B)
    c, s, pa, qa, pb, qb = frames
    hau, hav, hbu, hbv = A[4], A[5], B[4], B[5]
    g0, g1, g2, g3 = _pair_gaps(A, B, frames)
    sat = torch.maximum(torch.maximum(g0, g1), torch.maximum(g2, g3))
    # squared distance from each corner to the other rectangle, in its frame: A's corners at
    # (-pb, -qb) +- hau (c, -s) +- hav (s, c) in B's (written |pb - ...|, the same absolute values),
    # B's at (pa, qa) +- hbu (c, s) +- hbv (-s, c) in A's; each clamped excess + 1e-12, as in the
    # norm the features were trained with
    dist = torch.empty((8,) + c.shape, dtype=c.dtype, device=c.device)
    oz = torch.empty_like(c)
    k = 0
    for x0, ex, kex, fx, kfx, z0, ez, kez, fz, kfz, hx, hz in (
            (pb, hau * c, -1, hav * s, -1, qb, hau * s, 1, hav * c, -1, hbu, hbv),
            (pa, hbu * c, 1, hbv * s, -1, qa, hbu * s, 1, hbv * c, 1, hau, hav)):
        xs = {1.0: torch.add(x0, ex, alpha=kex), -1.0: torch.add(x0, ex, alpha=-kex)}
        zs = {1.0: torch.add(z0, ez, alpha=kez), -1.0: torch.add(z0, ez, alpha=-kez)}
        for s1, s2 in _CORNER_SIGNS:
            o = dist[k]
            torch.add(xs[s1], fx, alpha=s2 * kfx, out=o)
            o.abs_().sub_(hx).clamp_min_(0).add_(1e-12)
            torch.add(zs[s1], fz, alpha=s2 * kfz, out=oz)
            oz.abs_().sub_(hz).clamp_min_(0).add_(1e-12)
            o.mul_(o).addcmul_(oz, oz)
            k += 1
    # positive floats order like their bit patterns: the corner goes in the lowest 3 bits (a
    # choice exact to 8 units in the last place) and one integer minimum finds it
    as_int = _SAME_SIZE_INT[dist.dtype]
    bits = dist.view(as_int) & -8
    bits |= torch.arange(8, dtype=as_int, device=c.device).view(8, 1, 1)
    corner = bits.amin(dim=0) & 7
    sep = dist.amin(dim=0).sqrt_()
    return sat, sep, corner


def _pair_distance_grad(grad: torch.Tensor, A: torch.Tensor, B: torch.Tensor, corner: torch.Tensor,
                        overlap: torch.Tensor, axis_cases: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Gradients ``(6, M, C)`` w.r.t. ``A`` and ``B`` of :class:`_SelfDistance` for the upstream
    gradient ``grad`` ``(M, C)``; ``corner`` ``(3, M, C)``: whether the chosen corner is B's and
    its signs along u and v; ``overlap`` ``(M, C)``: 1 where the separating-axis case holds (its
    axis is found here, for those pairs only: overlaps are rare); ``axis_cases`` ``(2, 4)``:
    per axis, whether it is B's and whether it is u. Row by row (``(M, C)`` operands): ``lerp``
    with a weight broadcast over a leading axis is several times slower per element on a CPU."""
    b_corner, s1, s2 = corner

    def pick(w: torch.Tensor, P: torch.Tensor, Q: torch.Tensor) -> tuple[list[torch.Tensor], list[torch.Tensor]]:
        """Rows of X (Q where ``w`` is 1, else P) and of the other rectangle Y."""
        return [torch.lerp(p, q, w) for p, q in zip(P, Q)], [torch.lerp(q, p, w) for p, q in zip(P, Q)]

    # apart: the distance from corner (s1, s2) of X to the other rectangle Y
    g = grad * (1 - overlap)
    (cx0, cx1, ux0, ux1, hxu, hxv), (cy0, cy1, uy0, uy1, hyu, hyv) = pick(b_corner, A, B)
    a, b = s1 * hxu, s2 * hxv
    p0 = (cx0 - cy0).addcmul_(a, ux0).addcmul_(b, ux1, value=-1)  # the corner, relative to Y's centre
    p1 = (cx1 - cy1).addcmul_(a, ux1).addcmul_(b, ux0)
    lx = torch.addcmul(p0 * uy0, p1, uy1)  # ... in Y's frame
    lz = torch.addcmul(p1 * uy0, p0, uy1, value=-1)
    ox = lx.abs().sub_(hyu)
    oz = lz.abs().sub_(hyv)
    mx, mz = (ox >= 0).to(g.dtype), (oz >= 0).to(g.dtype)
    ox.clamp_min_(0).add_(1e-12)
    oz.clamp_min_(0).add_(1e-12)
    scale = g / torch.addcmul(ox * ox, oz, oz).sqrt_()
    gox, goz = ox.mul_(scale).mul_(mx), oz.mul_(scale).mul_(mz)  # d/d(excess), where it is positive
    glx, glz = gox * torch.sign(lx), goz * torch.sign(lz)
    gp0 = torch.addcmul(glx * uy0, glz, uy1, value=-1)
    gp1 = torch.addcmul(glx * uy1, glz, uy0)
    gX = [gp0, gp1, torch.addcmul(a * gp0, b, gp1), torch.addcmul(a * gp1, b, gp0, value=-1),
          torch.addcmul(gp0 * ux0, gp1, ux1).mul_(s1), torch.addcmul(gp1 * ux0, gp0, ux1, value=-1).mul_(s2)]
    gY = [-gp0, -gp1, torch.addcmul(glx * p0, glz, p1), torch.addcmul(glx * p1, glz, p0, value=-1),
          -gox, -goz]
    gA, gB = torch.empty_like(A), torch.empty_like(B)
    for r in range(6):
        torch.lerp(gX[r], gY[r], b_corner, out=gA[r])
        torch.lerp(gY[r], gX[r], b_corner, out=gB[r])
    # overlapping: the gap along axis e of X (its u if first, else its v) against Y
    if overlap.is_meta:  # (no values: nothing to select)
        return gA, gB
    hit = overlap.view(-1).nonzero().squeeze(1)  # (K,) overlapping entries, flattened
    if hit.numel() == 0:
        return gA, gB
    A, B = A.view(6, -1).index_select(1, hit), B.view(6, -1).index_select(1, hit)  # (6, K)
    g = grad.reshape(-1).index_select(0, hit)
    _, axis = _first_min([-gap for gap in _pair_gaps(A, B, _pair_frames(A, B))])
    b_axis, first = axis_cases[:, axis.long()]  # (K,) each
    (cx0, cx1, ux0, ux1, hxu, hxv), (cy0, cy1, uy0, uy1, hyu, hyv) = pick(b_axis, A, B)
    e0, e1 = torch.lerp(-ux1, ux0, first), torch.lerp(ux0, ux1, first)
    w0, w1 = cy0 - cx0, cy1 - cx1
    st = torch.addcmul(w0 * e0, w1, e1).sign_().mul_(g)
    a1 = torch.addcmul(uy0 * e0, uy1, e1)
    a2 = torch.addcmul(uy0 * e1, uy1, e0, value=-1)
    k1 = torch.sign(a1).mul_(hyu).mul_(g)
    k2 = torch.sign(a2).mul_(hyv).mul_(g)
    ge0 = (st * w0).addcmul_(k1, uy0, value=-1).addcmul_(k2, uy1)  # d/de
    ge1 = (st * w1).addcmul_(k1, uy1, value=-1).addcmul_(k2, uy0, value=-1)
    g_first = g * first
    gX = [-st * e0, -st * e1, torch.lerp(ge1, ge0, first), torch.lerp(-ge0, ge1, first), -g_first, g_first - g]
    gY = [st * e0, st * e1, torch.addcmul(k1 * e0, k2, e1).neg_(), torch.addcmul(k2 * e0, k1, e1, value=-1),
          a1.abs_().mul_(g).neg_(), a2.abs_().mul_(g).neg_()]
    gA.view(6, -1).index_add_(1, hit, torch.stack([torch.lerp(x, y, b_axis) for x, y in zip(gX, gY)]))
    gB.view(6, -1).index_add_(1, hit, torch.stack([torch.lerp(y, x, b_axis) for x, y in zip(gX, gY)]))
    return gA, gB


def _rectangles(boxes: torch.Tensor, half: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Rectangles ``(6, S, C)`` of the sections: centre (2), unit axis u (2) and the half extents
    along u and along v = u turned by +90 degrees (2), m, from ``boxes`` ``(S, 4, 2, C)`` (centre,
    projected local axes) and the boxes' half extents ``half`` ``(S, 3)``. Also the local axis
    used for u ``(S, 1, C)`` (float) and its projected length ``(S, 1, C)``. Plain torch
    operations (differentiable with autograd)."""
    centre, A3 = boxes.split([1, 3], dim=1)  # (S, 1, 2, C), (S, 3, 2, C)
    axes = A3.unbind(1)  # (split, unbind: one backward node each, not a zero-filled copy per slice)
    with torch.no_grad():  # the local axis closest to the plane gives u
        _, k = _first_min([-(a * a).sum(1) for a in axes])  # (S, C)
        k = k[:, None]
    u = torch.lerp(torch.lerp(axes[0], axes[1], (k == 1).to(k.dtype)), axes[2], (k == 2).to(k.dtype))
    norm = torch.sqrt((u * u).sum(1, keepdim=True))  # (S, 1, C)
    u = u / norm  # (S, 2, C)
    u0, u1 = u[:, None].unbind(2)  # (S, 1, C) each
    a0, a1 = A3.unbind(2)  # (S, 3, C) each
    h = half[:, :, None]  # (S, 3, 1)
    half_u = ((a0 * u0 + a1 * u1).abs() * h).sum(1)  # (S, C)
    half_v = ((a1 * u0 - a0 * u1).abs() * h).sum(1)  # v = (-u_1, u_0)
    rect = torch.cat([centre[:, 0].transpose(0, 1), u.transpose(0, 1), half_u[None], half_v[None]])
    return rect, k, norm


def _rectangles_grad(grad: torch.Tensor, boxes: torch.Tensor, rect: torch.Tensor, k: torch.Tensor,
                     norm: torch.Tensor, half: torch.Tensor) -> torch.Tensor:
    """Gradient ``(S, 4, 2, C)`` w.r.t. ``boxes`` of :func:`_rectangles` for the upstream
    gradient ``grad`` ``(6, S, C)`` (``rect``, ``k``, ``norm``: its results)."""
    out = torch.empty_like(boxes)
    out[:, 0] = grad[0:2].transpose(0, 1)
    u0, u1 = rect[2], rect[3]
    g_hu, g_hv = grad[4], grad[5]
    gu0, gu1 = grad[2].clone(), grad[3].clone()  # d/du, half extents' terms added below
    for j in range(3):
        a0, a1 = boxes[:, 1 + j].unbind(1)
        hj = half[:, j, None]
        su = torch.sign(torch.addcmul(a0 * u0, a1, u1)).mul_(hj).mul_(g_hu)  # g_hu h_j sign(a_j . u)
        sv = torch.sign(torch.addcmul(a1 * u0, a0, u1, value=-1)).mul_(hj).mul_(g_hv)  # ... (a_j . v)
        gu0.addcmul_(su, a0).addcmul_(sv, a1)  # v = (-u_1, u_0): d(a . v)/du = (a_1, -a_0)
        gu1.addcmul_(su, a1).addcmul_(sv, a0, value=-1)
        torch.addcmul(su * u0, sv, u1, value=-1, out=out[:, 1 + j, 0])  # d/da_j = su u + sv v
        torch.addcmul(su * u1, sv, u0, out=out[:, 1 + j, 1])
    # u = a_k / |a_k|: d/da_k = (g - (g . u) u) / |a_k|, for the chosen axis k only
    radial = torch.addcmul(gu0 * u0, gu1, u1)
    n = norm[:, 0]
    t0, t1 = (gu0 - radial * u0).div_(n), (gu1 - radial * u1).div_(n)
    for j in range(3):
        pick = (k[:, 0] == j).to(t0.dtype)
        out[:, 1 + j, 0].addcmul_(pick, t0)
        out[:, 1 + j, 1].addcmul_(pick, t1)
    return out


class _SelfDistance(torch.autograd.Function):
    """Signed distances ``(M, C)`` (m) of the self-collision pairs from the sections' ``boxes``
    ``(S, 4, 2, C)``: the corner distance where the rectangles are apart, the separating-axis
    gap (minus the penetration depth) where they overlap. The values come from
    :func:`_rectangles` and :func:`_pair_cases` without autograd; the backward pass is written
    out (:func:`_pair_distance_grad`, :func:`_rectangles_grad`): the gradient of the active case
    at the chosen corner or axis (the gradient of a minimum is the gradient at its argmin),
    several times cheaper on a CPU than recording the candidates' graph. First derivatives only."""

    @staticmethod
    def forward(ctx, boxes: torch.Tensor, half: torch.Tensor, pair_a: torch.Tensor, pair_b: torch.Tensor,
                corner_cases: torch.Tensor, axis_cases: torch.Tensor) -> torch.Tensor:
        rect, k, norm = _rectangles(boxes, half)
        A, B = rect.index_select(1, pair_a), rect.index_select(1, pair_b)  # (6, M, C)
        sat, sep, corner = _pair_cases(A, B)
        overlap = (sat < 0).to(A.dtype)
        ctx.save_for_backward(boxes, half, pair_a, pair_b, rect, k, norm, A, B,
                              corner_cases[:, corner.long()], overlap, axis_cases)
        return torch.lerp(sep, sat, overlap)

    @staticmethod
    @once_differentiable
    def backward(ctx, grad: torch.Tensor) -> tuple[torch.Tensor | None, ...]:
        boxes, half, pair_a, pair_b, rect, k, norm, A, B, corner, overlap, axis_cases = ctx.saved_tensors
        gA, gB = _pair_distance_grad(grad, A, B, corner, overlap, axis_cases)
        g_rect = torch.zeros_like(rect).index_add_(1, pair_a, gA).index_add_(1, pair_b, gB)
        return _rectangles_grad(g_rect, boxes, rect, k, norm, half), None, None, None, None, None


class _CompiledSelfDistance(torch.autograd.Function):
    """:class:`_SelfDistance` through the compiled kernels (:mod:`training.feature_kernels`), for
    CPU tensors, from the task-plane transforms ``Tt`` ``(L, 2, 4, C)`` (the boxes are computed
    inside): the same values and first derivatives. ``sections`` holds the kernels' numpy
    constants (section links, centres, local axes, half extents, pair indices)."""

    @staticmethod
    def forward(ctx, Tt: torch.Tensor, sections: tuple[np.ndarray, ...]) -> torch.Tensor:
        d, *state = feature_kernels.self_distances(Tt.detach().numpy(), *sections)
        ctx.constants, ctx.state, ctx.shape = sections, state, Tt.shape
        return torch.from_numpy(d).to(Tt.dtype)

    @staticmethod
    @once_differentiable
    def backward(ctx, grad: torch.Tensor) -> tuple[torch.Tensor | None, ...]:
        g = feature_kernels.self_distances_grad(grad.contiguous().numpy(), ctx.shape[0], *ctx.constants, *ctx.state)
        return torch.from_numpy(g).to(grad.dtype), None
