"""The actor's MLP and the policy's joint steps, compiled with numba.

A rollout is sequential (each step needs the previous joints), so at planning time the actor
runs on one row at a time. Through numpy, a 4x200 MLP on one row costs one BLAS call and about
ten small array operations per layer; compiled, the whole step (observation, forward pass, unit
direction, joint step, limit clip) is one loop nest with no allocation.

Every row sees the same arithmetic in the same order at any batch size (:func:`forward_rows`
runs the rows one after the other through :func:`_forward_row`), so a row's result does not
depend on which other rows share its batch: ``Planner.plan`` and ``Planner.plan_many`` give
identical paths. ``benchmarks/rollout.py`` measures it against torch, numpy's BLAS and the
certified motion check of a step, side by side (2 cores: a compiled step ~40-53 us, the BLAS
forward pass of two rows ~130-240 us, a certified 0.025-rad segment ~110-120 us; at batches of
50-200 rows BLAS is 0.7-2.3x as fast per row, by the load: a small share of a batch next to its
certified checks). Nothing is compiled with ``fastmath`` (no reassociation, no fused
multiply-add), so the float64 arithmetic is exactly what the loops say.

An image policy's first layer reads mostly what stays fixed through a rollout (the goal and
the workspace's view: 244 of the vision actor's 255 inputs): its MLP is packed *folded*
(:attr:`PackedMLP.lead`, :attr:`PackedMLP.tail`), the fixed part summed into the bias once
per rollout (:func:`first_base`) and each step adding only the joints and the per-step link
minima. The sum is the same function in another order (the batched rows sum in that order
too, so single and batched rollouts still agree bit for bit); on the vision policy a step
went from ~21 to ~15 us (2026-12-24, beside a training run) and its validation success was
unchanged (0.779).

Layers travel as one flat weight array, one flat bias array and a ``(L, 2)`` table of their
shapes: any depth and width, no Python lists inside compiled code.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from .box_kernels import NO_SHIELD, shield_into, shield_scratch


@dataclass(frozen=True)
class PackedMLP:
    """The layers of an ELU MLP with a tanh output normalised to unit L2 norm (the actor)."""

    weights: np.ndarray
    """All weight matrices, each ``(in, out)`` row-major, one after the other: float32 when
    every weight is a float32 value (a torch actor's, unless a scaling was folded into it), else
    float64. The arithmetic is float64 either way (each float32 weight widens exactly), so the
    results are the same bit for bit; float32 halves the memory every step streams (a 4x200
    actor: 0.5 instead of 1 MB, which then fits the core's cache: a vision step ~18 -> ~15 us)."""
    biases: np.ndarray
    """All bias vectors, one after the other (float64)."""
    shapes: np.ndarray
    """``(L, 2)`` int64: ``(in, out)`` of each layer."""
    width: int
    """Widest layer output (scratch size)."""
    lead: int = 0
    """First layer: how many leading inputs (a rollout's joints) are summed after the middle
    ones (see :attr:`tail`)."""
    tail: int = 0
    """First layer: how many trailing inputs (per-step features) are summed last. The first
    layer sums its bias, then inputs ``lead .. n_in - tail`` (what stays fixed through a
    rollout: goal, image view), then ``0 .. lead``, then the last ``tail``; a rollout sums the
    fixed part once (:func:`first_base`) instead of at every step. ``lead = tail = 0``: plain
    input order."""

    @classmethod
    def pack(cls, weights: list[np.ndarray], biases: list[np.ndarray], *, lead: int = 0, tail: int = 0) -> PackedMLP:
        """From weights ``[(in, out), ...]`` and biases ``[(out,), ...]`` (see :attr:`lead`)."""
        if len(weights) != len(biases) or not weights:
            raise ValueError("need one bias per weight matrix, at least one layer")
        for i, (w, b) in enumerate(zip(weights, biases)):
            if w.ndim != 2 or b.shape != (w.shape[1],) or (i and w.shape[0] != weights[i - 1].shape[1]):
                raise ValueError(f"layer {i}: weight {w.shape} and bias {b.shape} do not chain")
        if lead < 0 or tail < 0 or lead + tail > weights[0].shape[0]:
            raise ValueError(f"lead {lead} and tail {tail} do not fit {weights[0].shape[0]} inputs")
        flat = np.concatenate([np.ascontiguousarray(w, np.float64).ravel() for w in weights])
        narrow = flat.astype(np.float32)
        if np.array_equal(narrow, flat):  # exact: the same float64 products, half the bytes
            flat = narrow
        return cls(flat,
                   np.concatenate([np.asarray(b, np.float64) for b in biases]),
                   np.array([w.shape for w in weights], np.int64),
                   int(max(w.shape[1] for w in weights)), int(lead), int(tail))

    @property
    def folded(self) -> bool:
        """Whether the first layer sums a fixed middle part first (:attr:`lead`, :attr:`tail`)."""
        return self.lead > 0 or self.tail > 0

    def layers(self) -> list[tuple[np.ndarray, np.ndarray]]:
        """The packed layers again: ``[(weight (in, out), bias (out,)), ...]`` (views)."""
        out, w_at, b_at = [], 0, 0
        for n_in, n_out in self.shapes.tolist():
            out.append((self.weights[w_at: w_at + n_in * n_out].reshape(n_in, n_out), self.biases[b_at: b_at + n_out]))
            w_at += n_in * n_out
            b_at += n_out
        return out

    @property
    def n_in(self) -> int:
        return int(self.shapes[0, 0])

    @property
    def n_out(self) -> int:
        return int(self.shapes[-1, 1])


@njit(cache=True)
def _layer(src, w, b, dst, elu):  # pragma: no cover - compiled
    """``dst = src @ w + b`` (``w`` ``(in, out)``), summed in input order; then ELU if ``elu``."""
    n_in, n_out = w.shape
    for j in range(n_out):
        dst[j] = b[j]
    for i in range(n_in):
        xi = src[i]
        for j in range(n_out):
            dst[j] += xi * w[i, j]
    if elu:
        for j in range(n_out):
            v = dst[j]
            if v < 0.0:
                dst[j] = np.expm1(v)


@njit(cache=True)
def _first_base(x, weights, biases, shapes, lead, tail, base):  # pragma: no cover - compiled
    """``base`` ``(out,)``: the first layer's bias plus inputs ``x[lead : n_in - tail]`` times
    their weights, summed in input order (see :attr:`PackedMLP.lead`)."""
    n_in, n_out = shapes[0, 0], shapes[0, 1]
    w = weights[: n_in * n_out].reshape((n_in, n_out))
    for j in range(n_out):
        base[j] = biases[j]
    for i in range(lead, n_in - tail):
        xi = x[i]
        for j in range(n_out):
            base[j] += xi * w[i, j]


@njit(cache=True)
def _forward_row(x, weights, biases, shapes, h0, h1, out, lead=0, tail=0, base=None):  # pragma: no cover
    """One row ``x`` ``(in,)`` through the layers into ``out`` ``(dof,)``: ELU between layers,
    tanh after the last, then unit L2 norm (at least 1e-6 before dividing). ``h0``, ``h1``:
    scratch of the widest layer. The first layer starts from ``base`` (:func:`_first_base` of
    this row's fixed inputs, ``lead`` and ``tail`` as :attr:`PackedMLP.lead`) and adds the
    first ``lead`` and last ``tail`` inputs; without ``base``, it sums every input in order."""
    n_layers = shapes.shape[0]
    n_in0, n_out0 = shapes[0, 0], shapes[0, 1]
    first = out if n_layers == 1 else h0[:n_out0]
    if base is None:
        _first_base(x, weights, biases, shapes, 0, 0, first)
    else:
        w0 = weights[: n_in0 * n_out0].reshape((n_in0, n_out0))
        for j in range(n_out0):
            first[j] = base[j]
        for i in range(lead):
            xi = x[i]
            for j in range(n_out0):
                first[j] += xi * w0[i, j]
        for i in range(n_in0 - tail, n_in0):
            xi = x[i]
            for j in range(n_out0):
                first[j] += xi * w0[i, j]
    if n_layers > 1:
        for j in range(n_out0):
            v = first[j]
            if v < 0.0:
                first[j] = np.expm1(v)
    w_at = n_in0 * n_out0
    b_at = n_out0
    for k in range(1, n_layers):
        n_in = shapes[k, 0]
        n_out = shapes[k, 1]
        w = weights[w_at: w_at + n_in * n_out].reshape((n_in, n_out))
        b = biases[b_at: b_at + n_out]
        if k % 2 == 1:
            src = h0[:n_in]
        else:
            src = h1[:n_in]
        if k == n_layers - 1:
            _layer(src, w, b, out, False)
        elif k % 2 == 0:
            _layer(src, w, b, h0[:n_out], True)
        else:
            _layer(src, w, b, h1[:n_out], True)
        w_at += n_in * n_out
        b_at += n_out
    s = 0.0
    for j in range(out.shape[0]):
        v = np.tanh(out[j])
        out[j] = v
        s += v * v
    s = max(np.sqrt(s), 1e-6)
    for j in range(out.shape[0]):
        out[j] /= s


@njit(cache=True)
def _forward_rows(x, weights, biases, shapes, width, out, lead=0, tail=0):  # pragma: no cover - compiled
    """:func:`_forward_row` for every row of ``x`` ``(N, in)`` into ``out`` ``(N, dof)``; with
    ``lead`` or ``tail``, each row's first layer summed in the folded order (its own
    :func:`_first_base`, then the rest), as a rollout of that row sums it."""
    h0 = np.empty(width)
    h1 = np.empty(width)
    base = np.empty(shapes[0, 1])
    for r in range(x.shape[0]):
        if lead > 0 or tail > 0:
            _first_base(x[r], weights, biases, shapes, lead, tail, base)
            _forward_row(x[r], weights, biases, shapes, h0, h1, out[r], lead, tail, base)
        else:
            _forward_row(x[r], weights, biases, shapes, h0, h1, out[r])


def forward_rows(mlp: PackedMLP, x: np.ndarray) -> np.ndarray:
    """Unit directions ``(N, dof)`` of input rows ``x`` ``(N, in)`` (float64), row by row."""
    x = np.ascontiguousarray(x, np.float64)
    if x.ndim != 2 or x.shape[1] != mlp.n_in:
        raise ValueError(f"expected input rows (N, {mlp.n_in}), got {x.shape}")
    out = np.empty((len(x), mlp.n_out))
    _forward_rows(x, mlp.weights, mlp.biases, mlp.shapes, mlp.width, out, mlp.lead, mlp.tail)
    return out


def first_base(mlp: PackedMLP, fixed: np.ndarray) -> np.ndarray:
    """The first layer's bias plus the fixed inputs ``fixed`` (``n_in - lead - tail`` values,
    the rollout's goal and view) times their weights: what every step of a folded rollout
    starts from (:attr:`PackedMLP.lead`). Empty for a plain MLP (every step sums it all)."""
    if not mlp.folded:
        return np.zeros(0)
    fixed = np.asarray(fixed, np.float64).ravel()
    if len(fixed) != mlp.n_in - mlp.lead - mlp.tail:
        raise ValueError(f"expected {mlp.n_in - mlp.lead - mlp.tail} fixed inputs, got {len(fixed)}")
    x = np.zeros(mlp.n_in)
    x[mlp.lead: mlp.n_in - mlp.tail] = fixed
    base = np.empty(int(mlp.shapes[0, 1]))
    _first_base(x, mlp.weights, mlp.biases, mlp.shapes, mlp.lead, mlp.tail, base)
    return base


def folded_base(mlp: PackedMLP, fixed: np.ndarray, lead: int, tail: int, base: np.ndarray | None) -> np.ndarray:
    """``base`` (or :func:`first_base` of ``fixed`` when None) for a rollout whose rows are
    ``lead`` joints, the fixed inputs, then ``tail`` per-step features; raises ValueError when
    ``mlp`` is not folded that way (:attr:`PackedMLP.lead`)."""
    if (mlp.lead, mlp.tail) != (lead, tail):
        raise ValueError(f"this rollout needs an MLP packed with lead={lead} (the joints) and tail={tail} "
                         f"(the per-step features), got lead={mlp.lead}, tail={mlp.tail}")
    return first_base(mlp, fixed) if base is None else np.ascontiguousarray(base, np.float64)


def smoothing_memory(dof: int, smoothing: float = 0.0) -> np.ndarray:
    """The state a rollout's direction smoothing carries from step to step (and across the
    chunks of one rollout): ``[smoothing, have a previous direction, previous direction (dof)]``
    (float64). ``smoothing`` 0: the policy's directions as they are."""
    if not 0.0 <= smoothing < 1.0:
        raise ValueError(f"smoothing must be in [0, 1), got {smoothing}")
    memory = np.zeros(dof + 2)
    memory[0] = smoothing
    return memory


@njit(cache=True)
def blend_into(d, memory):  # pragma: no cover - compiled
    """Direction smoothing: the unit direction ``d`` ``(dof,)`` becomes, in place,
    ``normalize((1 - b) d + b d_prev)`` with ``b = memory[0]`` and ``d_prev`` the direction the
    rollout's previous step took (:func:`remember_into`); the first step, or ``b = 0``, keeps
    ``d``. ``normalize`` as :func:`hybridmp.mdp.normalize` (a row of norm <= 1e-12 becomes 0)."""
    b = memory[0]
    if b <= 0.0 or memory[1] == 0.0:
        return
    s = 0.0
    for j in range(d.shape[0]):
        v = (1.0 - b) * d[j] + b * memory[2 + j]
        d[j] = v
        s += v * v
    norm = np.sqrt(s)
    for j in range(d.shape[0]):
        d[j] = d[j] / max(norm, 1e-12) if norm > 1e-12 else 0.0


@njit(cache=True)
def remember_into(d, memory):  # pragma: no cover - compiled
    """Keep the direction ``d`` a step took (after the shield) for the next step's blend."""
    if memory[0] <= 0.0:
        return
    memory[1] = 1.0
    for j in range(d.shape[0]):
        memory[2 + j] = d[j]


@njit(cache=True)
def blend_rows(d, memory):  # pragma: no cover - compiled
    """:func:`blend_into` for each row of ``d`` ``(N, dof)`` with its memory row ``(N, dof + 2)``."""
    for r in range(d.shape[0]):
        blend_into(d[r], memory[r])


@njit(cache=True)
def remember_rows(d, memory):  # pragma: no cover - compiled
    """:func:`remember_into` for each row."""
    for r in range(d.shape[0]):
        remember_into(d[r], memory[r])


@njit(cache=True)
def _advance(path, t, n, fixed, offset, scale, weights, biases, shapes, width, lower, upper,
             step_size, lead, base, shield, memory):  # pragma: no cover - compiled
    """Steps ``t + 1 .. t + n`` of one rollout into ``path`` ``(T + 1, dof)``.

    Input row of step ``s``: the joints ``path[s - 1]`` rounded to float32 (as the observation
    is; then ``(x - offset) / scale`` when ``offset`` is not empty, else the scaling is folded
    into the first layer), followed by ``fixed`` (the rest of the row, ready). Then the joints
    move ``step_size`` along the unit direction and are clipped to ``[lower, upper]``
    (:func:`hybridmp.mdp.next_joints`). A folded MLP (``base`` not empty, ``lead`` joints; see
    :attr:`PackedMLP.lead`) starts each step's first layer from ``base``. ``shield``: the tuple of
    :meth:`hybridmp.shield.Shield.kernel_args` (or :data:`hybridmp.box_kernels.NO_SHIELD`), which
    corrects each direction before the step (:func:`hybridmp.box_kernels.shield_into`), after
    the direction smoothing of ``memory`` (:func:`smoothing_memory`, :func:`blend_into`)."""
    dof = path.shape[1]
    work = shield_scratch(shield, dof)
    x = np.empty(dof + fixed.shape[0])
    for j in range(fixed.shape[0]):
        x[dof + j] = fixed[j]
    d = np.empty(dof)
    h0 = np.empty(width)
    h1 = np.empty(width)
    scaled = offset.shape[0] > 0
    for s in range(t, t + n):
        for j in range(dof):
            v = np.float64(np.float32(path[s, j]))
            x[j] = (v - offset[j]) / scale[j] if scaled else v
        if base.shape[0] > 0:
            _forward_row(x, weights, biases, shapes, h0, h1, d, lead, 0, base)
        else:
            _forward_row(x, weights, biases, shapes, h0, h1, d)
        blend_into(d, memory)
        shield_into(path[s], d, step_size, lower, upper, shield, work)
        remember_into(d, memory)
        for j in range(dof):
            v = path[s, j] + step_size * d[j]
            path[s + 1, j] = min(max(v, lower[j]), upper[j])
    return t + n


def advance(mlp: PackedMLP, path: np.ndarray, t: int, n: int, fixed: np.ndarray, *, offset: np.ndarray,
            scale: np.ndarray, lower: np.ndarray, upper: np.ndarray, step_size: float,
            base: np.ndarray | None = None, shield: tuple | None = None, memory: np.ndarray | None = None) -> int:
    """Roll ``n`` policy steps on from ``path[t]`` in place (see :func:`_advance`); returns
    ``t + n``. ``path`` ``(T + 1, dof)`` float64 C-contiguous with ``t + n <= T``; ``fixed``:
    the input row after the joints; ``offset``, ``scale``: ``(dof,)`` joint scaling or empty;
    ``base``: :func:`first_base` of ``fixed`` (computed here when None; a rollout computes it
    once for all its calls); ``shield``: :attr:`hybridmp.shield.Shield.kernel_args` (None: no
    shield); ``memory``: the rollout's :func:`smoothing_memory` (None: no smoothing), updated
    in place."""
    if not (0 <= t and t + n < len(path)):
        raise ValueError(f"steps {t + 1}..{t + n} do not fit a path of {len(path)} points")
    if mlp.tail:
        raise ValueError("this MLP reads per-step features after the fixed inputs: roll it out with its local view")
    if base is None:
        base = first_base(mlp, fixed)
    return _advance(path, t, n, fixed, offset, scale, mlp.weights, mlp.biases, mlp.shapes, mlp.width,
                    lower, upper, float(step_size), mlp.lead, base, NO_SHIELD if shield is None else shield,
                    smoothing_memory(len(path[0])) if memory is None else memory)


__all__ = ["PackedMLP", "advance", "blend_rows", "first_base", "folded_base", "forward_rows", "remember_rows",
           "smoothing_memory"]
