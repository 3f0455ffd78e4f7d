"""Transition-model features on the real WidowX (training.features).

The shipped reward models were trained on the features as first written; that implementation
is kept, as the reference, in tests/training/reference_features.py, and the fast one must agree
with it: distances to 1e-5 m, their smooth steps as far as those distances allow, gradients
with respect to the action likewise.
"""

from __future__ import annotations

import copy

import numpy as np
import pytest
import torch
from reference_features import ReferenceFeatures

from hybridmp.collision import CollisionWorld
from hybridmp.image_features import sample_field, signed_distance_field
from hybridmp.scenarios import fixed_workspace, vision_workspaces
from training.features import TransitionFeatures


@pytest.fixture(scope="module")
def fields(widowx) -> dict[str, torch.Tensor]:
    """Signed distance fields: the simple and hard workspaces' (one each), four vision ones."""
    out = {name: torch.as_tensor(signed_distance_field(fixed_workspace(name).image()))[None]
           for name in ("simple", "hard")}
    ws = vision_workspaces(4, robot=widowx, seed=5)
    out["vision"] = torch.as_tensor(np.stack([signed_distance_field(w.image()) for w in ws]))
    return out


def _transitions(robot, n: int, rng: np.random.Generator, n_fields: int):
    """Random starts (a tenth at a joint limit), 0.025-rad steps in random directions (a tenth of
    them 0.3 rad, past the limits), goals in the workspace (a third near the arm's tip)."""
    q = robot.random_configurations(n, rng)
    at_limit = rng.random(n) < 0.1
    q[at_limit, rng.integers(robot.dof, size=at_limit.sum())] = robot.upper[0]
    d = rng.normal(size=(n, robot.dof))
    a = d / np.linalg.norm(d, axis=1, keepdims=True) * np.where(rng.random(n) < 0.1, 0.3, 0.025)[:, None]
    goals = rng.uniform([-0.4, 0.0], [0.4, 0.5], size=(n, 2))
    near = rng.random(n) < 0.3
    goals[near] = robot.task_position(np.clip(q + a, robot.lower, robot.upper))[near] + rng.normal(0, 0.03, (near.sum(), 2))
    f32 = lambda x: torch.as_tensor(x, dtype=torch.float32)
    return f32(goals), f32(q), f32(a), torch.as_tensor(rng.integers(n_fields, size=n))


def _columns(f: TransitionFeatures) -> tuple[np.ndarray, dict[int, tuple[int, float]]]:
    """Indices of the distance columns (m) and, per smooth-step column, the distance column it
    steps and the offset subtracted first."""
    k, dof = f.robot.task_dim, f.robot.dof
    i = k + 3 * dof + 1  # base group
    dist, sharp = [], {}
    fk_points = (f._fk_weights.shape[0] - 2) if f.fk else 0  # link origins and axis points, x and z
    if f.fk:
        dist += list(range(i, i + fk_points + k + 1))  # points, offset to the goal, its norm
        i += fk_points + k + 1
        sharp[i] = (i - 1, f.goal_tolerance)
        i += 1
    if f.field:
        for _ in range(2):  # next, mid-step
            dist += list(range(i, i + f.n_prims + 1))
            i += f.n_prims + 1
            sharp[i] = (i - 1, 0.0)
            i += 1
    if f.self_distance:
        for _ in range(2):
            dist += list(range(i, i + f.n_pairs + 1))
            i += f.n_pairs + 1
            sharp[i] = (i - 1, 0.0)
            i += 1
    assert i == f.n_out
    return np.array(dist), sharp


@pytest.mark.parametrize("compiled", [True, False], ids=["compiled", "torch"])
@pytest.mark.parametrize("scenario", ["simple", "hard", "vision"])
def test_features_and_gradients_match_the_reference(widowx, fields, scenario, compiled):
    """(``compiled``: the CPU kernels of training.feature_kernels, or the torch path other
    devices take.)"""
    new = TransitionFeatures(widowx, fk=True, field=True, self_distance=True, compiled=compiled)
    old = ReferenceFeatures(widowx, fk=True, field=True, self_distance=True)
    assert new.n_out == old.n_out == 153
    field = fields[scenario]
    goal, q, a, index = _transitions(widowx, 2000, np.random.default_rng(["simple", "hard", "vision"].index(scenario)),
                                     len(field))
    a_new, a_old = a.clone().requires_grad_(True), a.clone().requires_grad_(True)
    x_new, x_old = new(goal, q, a_new, field, index), old(goal, q, a_old, field, index)
    assert x_new.shape == x_old.shape == (2000, 153) and x_new.dtype == torch.float32
    dist, sharp = _columns(new)
    base = np.arange(dist[0])
    torch.testing.assert_close(x_new[:, base], x_old[:, base], atol=1e-6, rtol=1e-6)
    diff = (x_new - x_old).abs().detach()
    assert diff[:, dist].max() < 1e-5  # metres
    for col, (src, _) in sharp.items():  # |d tanh(d / s)| <= |dd| / s
        assert torch.all(diff[:, col] <= diff[:, src] / new.sharpness + 1e-5)
    # both self-distance cases (apart: corner distance; overlapping: separating-axis depth) occur
    self_cols = dist[-2 * (new.n_pairs + 1):]
    assert (x_old[:, self_cols] < 0).float().mean() > 0.01 and (x_old[:, self_cols] > 0).float().mean() > 0.5
    # gradients w.r.t. the action of a random combination of the distance columns (the smooth
    # steps would weight a few rows near a contact by up to 1 / sharpness)
    w = torch.zeros(new.n_out)
    w[dist] = torch.as_tensor(np.random.default_rng(1).normal(size=len(dist)), dtype=torch.float32)
    (x_new @ w).sum().backward()
    (x_old @ w).sum().backward()
    err = (a_new.grad - a_old.grad).norm(dim=1) / a_old.grad.norm(dim=1).clamp_min(1e-6)
    # (a row may differ where two candidates of a minimum tie to float precision)
    assert err.median() < 1e-5 and (err > 1e-3).float().mean() < 0.005


@pytest.mark.parametrize(("compiled", "block"), [(True, None), (False, None), (False, 96)])
def test_group_methods_match_the_reference(widowx, fields, compiled, block, monkeypatch):
    """(``block``: configurations per field lookup in the torch path; small, the lookups run in
    several blocks and the per-row fields' re-evaluation takes the gather path.)"""
    if block is not None:
        monkeypatch.setattr("training.features._FIELD_BLOCK", block)
    new = TransitionFeatures(widowx, fk=False, field=True, self_distance=True, compiled=compiled)
    old = ReferenceFeatures(widowx, fk=False, field=True, self_distance=True)
    q = torch.as_tensor(widowx.random_configurations(500, np.random.default_rng(2)))  # float64, as tests pass it
    index = torch.as_tensor(np.random.default_rng(3).integers(4, size=500))
    for f, i in ((fields["hard"], torch.zeros(500, dtype=torch.long)), (fields["vision"], index)):
        got, want = new.field_minima(q, f, i), old.field_minima(q, f, i)
        assert got.shape == want.shape == (500, new.n_prims + 1)
        assert (got - want).abs().max() < 1e-5
    got, want = new.self_distances(q), old.self_distances(q)
    assert got.shape == want.shape == (500, new.n_pairs) and (got - want).abs().max() < 1e-5
    # the same rectangles (u and v may swap where two local axes lie in the plane)
    (c1, ax1, h1), (c2, ax2, h2) = new.rectangles(q), old.rectangles(q)
    torch.testing.assert_close(c1.double(), c2, atol=1e-6, rtol=0)

    def corners(c, ax, h):
        pts = [c + s1 * h[..., :1] * ax[..., 0, :] + s2 * h[..., 1:] * ax[..., 1, :] for s1 in (1, -1) for s2 in (1, -1)]
        pts = torch.stack(pts, dim=2).double()  # (N, S, 4, 2)
        key = pts[..., 0] * 1e3 + pts[..., 1]
        return torch.take_along_dim(pts, key.argsort(dim=2)[..., None], dim=2)

    torch.testing.assert_close(corners(c1, ax1, h1), corners(c2, ax2, h2), atol=1e-6, rtol=0)


def test_self_distances_agree_with_fcl(widowx):
    feats = TransitionFeatures(widowx, fk=False, self_distance=True)
    world = CollisionWorld(widowx)  # no obstacles: only self-collision
    assert feats.n_pairs == world.n_self_pairs
    q = widowx.random_configurations(3000, np.random.default_rng(4))
    d = feats.self_distances(torch.as_tensor(q)).numpy().min(axis=1)
    valid = world.is_valid_batch(q)
    assert 100 < (~valid).sum() < 2900
    assert np.all(d[~valid] < 0)  # every self-collision FCL finds reads as an overlap
    assert np.all(d[valid] > -1e-4)  # and no overlap deeper than FCL's contact tolerance where it finds none
    clearance = np.array([world.clearance(x) for x in q[valid][:200]])
    # exact for planar sections; the projection of the rolled last box may read a few mm closer
    assert np.all(d[valid][:200] <= clearance + 1e-6)
    assert np.median(clearance - d[valid][:200]) < 1e-6 and np.max(clearance - d[valid][:200]) < 0.006


def test_features_are_differentiable_and_sized(widowx):
    feats = TransitionFeatures(widowx, fk=True, field=True, self_distance=True)
    fields = torch.linspace(-0.1, 0.3, 55 * 111).reshape(1, 55, 111)
    action = torch.full((4, 4), 0.0125, requires_grad=True)
    x = feats(torch.zeros(4, 2), torch.zeros(4, 4), action, fields, torch.zeros(4, dtype=torch.long))
    assert x.shape == (4, feats.n_out) and torch.isfinite(x).all()
    x.sum().backward()
    assert torch.isfinite(action.grad).all() and action.grad.abs().sum() > 0


def test_self_distance_gradient_is_first_order_only(widowx):
    """The self-distance group's backward pass is written out: a second derivative is refused,
    not silently wrong."""
    feats = TransitionFeatures(widowx, fk=False, self_distance=True)
    action = torch.full((3, 4), 0.0125, requires_grad=True)
    x = feats(torch.zeros(3, 2), torch.zeros(3, 4), action)
    (g,) = torch.autograd.grad(x.sum(), action, create_graph=True)
    with pytest.raises(RuntimeError, match="once_differentiable|double backward|differentiable"):
        g.sum().backward()


def _plain_tensor_attributes(module: torch.nn.Module) -> list[str]:
    """Tensors a module (or a submodule) holds outside its parameters and buffers."""
    found = []
    for name, mod in module.named_modules():
        for key, value in vars(mod).items():
            if key in ("_parameters", "_buffers", "_modules"):
                continue
            items = value if isinstance(value, (list, tuple)) else value.values() if isinstance(value, dict) else [value]
            if any(isinstance(v, torch.Tensor) for v in items):
                found.append(f"{name}.{key}")
    return found


@pytest.mark.parametrize("scenario", ["hard", "vision"])
def test_models_move_with_to_as_one_piece(widowx, fields, scenario):
    """Every tensor of a TransitionModel (its features and their kinematics included) is a
    parameter or a buffer, so ``.to`` moves all of them: to float64, and to another device (meta)."""
    from training.reward_model import RewardModelConfig, TransitionModel

    model = TransitionModel(widowx, RewardModelConfig(scenario=scenario, encoder="none"))
    assert _plain_tensor_attributes(model) == []
    assert not [k for k in model.state_dict() if k.startswith("featurizer.")]  # constants are not state
    goal, q, a, index = _transitions(widowx, 64, np.random.default_rng(5), 4)
    field = fields["vision"] if scenario == "vision" else None
    ref = model(goal, q, a, fields=field, index=index)

    m64 = copy.deepcopy(model).to(torch.float64)
    tensors = list(m64.parameters()) + list(m64.buffers())
    assert all(t.dtype == torch.float64 for t in tensors if t.is_floating_point())
    a64 = a.double().requires_grad_(True)
    logits, reward = m64(goal.double(), q.double(), a64, fields=field, index=index)
    assert logits.dtype == reward.dtype == torch.float64
    torch.testing.assert_close(logits.float(), ref[0], atol=2e-3, rtol=1e-3)
    (logits.sum() + reward.sum()).backward()
    assert a64.grad.dtype == torch.float64 and torch.isfinite(a64.grad).all()

    meta = copy.deepcopy(model).to("meta")
    assert all(t.device.type == "meta" for t in list(meta.parameters()) + list(meta.buffers()))
    on = lambda t: t.to("meta") if t is not None else None
    logits, reward = meta(on(goal), on(q), on(a), fields=on(field), index=on(index))
    assert logits.device.type == "meta" and logits.shape == (64, 3) and reward.shape == (64,)


def test_features_follow_to_float64(widowx, fields):
    f32 = TransitionFeatures(widowx, fk=True, field=True, self_distance=True)
    f64 = copy.deepcopy(f32).to(torch.float64)
    assert f64.dtype == torch.float64 and _plain_tensor_attributes(f64) == []
    goal, q, a, _ = _transitions(widowx, 200, np.random.default_rng(6), 1)
    index = torch.zeros(200, dtype=torch.long)
    x32 = f32(goal, q, a, fields["hard"], index)
    x64 = f64(goal.double(), q.double(), a.double(), fields["hard"], index)
    assert x64.dtype == torch.float64
    dist, _ = _columns(f32)
    assert (x64[:, dist] - x32[:, dist].double()).abs().max() < 1e-5


def test_compiled_and_torch_paths_agree(widowx, fields):
    """The CPU kernels and the torch path: the same features and action gradients, row by row,
    float32 and float64 (where a minimum's candidates tie to float precision, a row's gradient
    may take the other candidate's; in float64 the torch path's constants are the float32 ones
    widened, the kernels' exact: ~1e-8 m apart, up to 500x that in the smooth steps)."""
    goal, q, a, index = _transitions(widowx, 1000, np.random.default_rng(7), len(fields["vision"]))
    for dtype in (torch.float32, torch.float64):
        out = []
        for compiled in (True, False):
            f = TransitionFeatures(widowx, fk=True, field=True, self_distance=True, compiled=compiled).to(dtype)
            act = a.to(dtype).clone().requires_grad_(True)
            x = f(goal.to(dtype), q.to(dtype), act, fields["vision"], index)
            x.sum().backward()
            out.append((x.detach(), act.grad))
        (x1, g1), (x2, g2) = out
        assert x1.dtype == x2.dtype == dtype
        tol = 1e-5 if dtype == torch.float32 else 1e-7
        assert (x1 - x2).abs().max() < tol * 100 and ((x1 - x2).abs() > tol).float().mean() < 0.001
        err = (g1 - g2).norm(dim=1) / g2.norm(dim=1).clamp_min(1e-6)
        assert err.median() < tol and (err > 1e-3).float().mean() < 0.005


@pytest.mark.parametrize("scenario", ["hard", "vision"])
def test_compiled_field_search_picks_the_torch_paths_outline_points(widowx, fields, scenario):
    """The compiled search (training.feature_kernels.outline_argmin, float32, chunks of 128
    configurations) and the torch path's ``grid_sample`` search choose the same lowest outline
    point of every primitive, but where two points' field values tie to float precision."""
    compiled = TransitionFeatures(widowx, fk=False, field=True)
    torch_path = TransitionFeatures(widowx, fk=False, field=True, compiled=False)
    field = fields[scenario]
    rng = np.random.default_rng(7)
    q = torch.as_tensor(widowx.random_configurations(1000, rng), dtype=torch.float32)  # 1000: a partial chunk
    index = torch.as_tensor(rng.integers(len(field), size=500))
    Tt = compiled.task_transforms(q.T)
    got = compiled._outline_argmin(Tt, field, index, 2)
    want = torch_path._outline_argmin(Tt, field, index, 2)
    assert got.shape == want.shape == (compiled.n_prims, 1000) and got.dtype == torch.long
    differ = got != want
    assert differ.float().mean() < 0.002
    # where they differ, both points read the same field value (float32 precision)
    rows = index.repeat_interleave(2)
    local = compiled._field_local_h  # (4, P) homogeneous
    links = compiled._field_prim_links
    for p, c in differ.nonzero().tolist():
        T = Tt[links[p], :, :, c]  # (2, 4)
        a, b = (sample_field(field, rows[c:c + 1], (T @ local[:, i[p, c]])[None, None]).item() for i in (got, want))
        assert abs(a - b) < 1e-5


def test_compiled_features_match_the_reference_on_a_few_rows(widowx, fields):
    """Fewer configurations than one chunk of the kernels (5 rows: 10 configurations)."""
    new = TransitionFeatures(widowx, fk=True, field=True, self_distance=True)
    old = ReferenceFeatures(widowx, fk=True, field=True, self_distance=True)
    goal, q, a, index = _transitions(widowx, 5, np.random.default_rng(11), 4)
    x_new, x_old = new(goal, q, a, fields["vision"], index), old(goal, q, a, fields["vision"], index)
    dist, _ = _columns(new)
    assert (x_new - x_old)[:, dist].abs().max() < 1e-5


def test_compiled_field_search_survives_non_finite_joints_and_checks_indices(widowx, fields):
    """A NaN configuration (a diverging actor) gives NaN features, not a crash or a read outside
    the field; field indices out of range are refused as the torch path refuses them."""
    feats = TransitionFeatures(widowx, fk=False, field=True)
    q = torch.as_tensor(widowx.random_configurations(300, np.random.default_rng(12)), dtype=torch.float32)
    q[[5, 150]] = float("nan")  # one in the first chunk of the search, one in the second
    Tt = feats.task_transforms(q.T)
    index = torch.zeros(150, dtype=torch.long)
    best = feats._outline_argmin(Tt, fields["hard"], index, 2)
    starts = torch.tensor([a for a, _ in feats._field_segments])
    assert torch.equal(best[:, 5], starts) and torch.equal(best[:, 150], starts)  # each primitive's first point
    ends = torch.tensor([b for _, b in feats._field_segments])
    assert torch.all((best >= starts[:, None]) & (best < ends[:, None]))
    m = feats.field_minima(q, fields["hard"], torch.zeros(300, dtype=torch.long))
    assert m.shape == (300, feats.n_prims + 1) and torch.isfinite(m[[0, 6, 151]]).all()
    # (grid_sample reads a border pixel at NaN coordinates; the feature rows still carry the NaN)
    x = feats(torch.zeros(300, 2), q, torch.zeros(300, 4), fields["hard"], torch.zeros(300, dtype=torch.long))
    assert torch.isnan(x[[5, 150]]).any(dim=1).all() and torch.isfinite(x[[0, 6, 151]]).all()
    vision = fields["vision"]  # 4 fields
    for bad in (4, -1):
        with pytest.raises(IndexError, match="field indices must lie in"):  # the search itself checks
            feats._outline_argmin(Tt[..., :20], vision, torch.full((10,), bad), 2)
        with pytest.raises(IndexError):
            feats.field_minima(q[:10], vision, torch.full((10,), bad))
    with pytest.raises(IndexError, match="a field index for each of the 10 rows, got 9"):
        feats._outline_argmin(Tt[..., :20], vision, torch.zeros(9, dtype=torch.long), 2)
