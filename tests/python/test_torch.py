"""The torch losses: values against the numpy core, gradients against autograd in
float64 (gradcheck) or finite differences."""

import numpy as np
import pytest
import torch

import godeform
import godeform.torch as gt
from conftest import random_cloud


def batch(rng, b, n, scale=1.0, offset=0.0):
    return torch.from_numpy(random_cloud(rng, b * n, scale, offset).reshape(b, n, 3))


def reference_chamfer(x, y, lx, ly, xn, yn, weights, batch_reduction, point_reduction, norm, single, abs_cosine):
    """pytorch3d's chamfer_distance written with torch.cdist, cloud by cloud, in float64."""
    terms = [[], []]
    normals = [[], []]
    for i in range(x.shape[0]):
        a, b = x[i, : lx[i]].double(), y[i, : ly[i]].double()
        for k, (p, q, pn, qn, n) in enumerate([(a, b, xn, yn, lx[i]), (b, a, yn, xn, ly[i])]):
            full = torch.zeros(p.shape[0] if k == 0 else q.shape[0], dtype=torch.float64)
            d = torch.cdist(p, q, p=norm) ** (2 if norm == 2 else 1) if q.shape[0] and p.shape[0] else None
            per = torch.zeros(x.shape[1] if k == 0 else y.shape[1], dtype=torch.float64)
            per_n = per.clone()
            if d is not None:
                j = d.argmin(1)
                per[:n] = d[torch.arange(n), j]
                if pn is not None:
                    pi, qi = pn[i, :n].double(), qn[i, : (ly[i] if k == 0 else lx[i])].double()[j]
                    cos = torch.nn.functional.cosine_similarity(pi, qi, dim=1, eps=1e-6)
                    per_n[:n] = 1 - (cos.abs() if abs_cosine else cos)
            w = 1.0 if weights is None else weights[i].double()
            terms[k].append(per * w)
            normals[k].append(per_n * w)
            del full
    out = []
    for k in range(2):
        t = torch.stack(terms[k])
        nt = torch.stack(normals[k])
        if point_reduction is None:
            out.append((t, nt))
            continue
        lengths = torch.tensor(lx if k == 0 else ly, dtype=torch.float64)
        if point_reduction == "max":
            t, nt = t.max(1).values, nt.max(1).values
        else:
            t, nt = t.sum(1), nt.sum(1)
            if point_reduction == "mean":
                t, nt = t / lengths.clamp(min=1), nt / lengths.clamp(min=1)
        if batch_reduction is not None:
            div = 1.0 if batch_reduction == "sum" else (weights.double().sum() if weights is not None else x.shape[0])
            t, nt = t.sum() / div, nt.sum() / div
        out.append((t, nt))
    if single:
        return out[0]
    if point_reduction is None:
        return (out[0][0], out[1][0]), (out[0][1], out[1][1])
    if point_reduction == "max":
        return torch.maximum(out[0][0], out[1][0]), torch.maximum(out[0][1], out[1][1])
    return out[0][0] + out[1][0], out[0][1] + out[1][1]


def close(a, b):
    if isinstance(a, tuple):
        return all(close(p, q) for p, q in zip(a, b))
    return torch.allclose(a.double(), b.double(), rtol=1e-5, atol=1e-7)


@pytest.mark.parametrize("point_reduction,batch_reduction", [("mean", "mean"), ("sum", "sum"), ("mean", None), ("max", "mean"), (None, None)])
@pytest.mark.parametrize("norm", [1, 2])
@pytest.mark.parametrize("padded", [False, True])
def test_chamfer_distance_is_pytorch3d_compatible(rng, point_reduction, batch_reduction, norm, padded):
    x, y = batch(rng, 3, 50), batch(rng, 3, 40, 0.8, 0.1)
    xn, yn = batch(rng, 3, 50), batch(rng, 3, 40)
    lx, ly = ([50, 31, 7], [40, 40, 12]) if padded else ([50] * 3, [40] * 3)
    weights = torch.tensor([1.0, 0.5, 2.0])
    for single in (False, True):
        for abs_cosine in (True, False):
            args = dict(batch_reduction=batch_reduction, point_reduction=point_reduction, norm=norm, single_directional=single, abs_cosine=abs_cosine)
            got = gt.chamfer_distance(x, y, torch.tensor(lx), torch.tensor(ly), xn, yn, weights, **args)
            want = reference_chamfer(x, y, lx, ly, xn, yn, weights, batch_reduction, point_reduction, norm, single, abs_cosine)
            assert close(got[0], want[0]) and close(got[1], want[1]), (args, got, want)
    # Without normals and weights the second value is None, and the positional order holds.
    loss, normals = gt.chamfer_distance(x, y, None, None, point_reduction=point_reduction, batch_reduction=batch_reduction, norm=norm)
    assert normals is None
    want = reference_chamfer(x, y, [50] * 3, [40] * 3, None, None, None, batch_reduction, point_reduction, norm, False, True)[0]
    assert close(loss, want)


def test_chamfer_distance_matches_the_core_and_refuses_bad_options(rng):
    x, y = batch(rng, 3, 100), batch(rng, 3, 80)
    per, _ = gt.chamfer_distance(x, y, batch_reduction=None)
    for i in range(3):
        assert per[i].item() == pytest.approx(godeform.chamfer(x[i].numpy(), y[i].numpy()).distance, rel=1e-6)
    loss, _ = gt.chamfer_distance(x, y)
    assert loss.item() == pytest.approx(per.mean().item(), rel=1e-6)
    with pytest.raises(ValueError, match="point_reduction is None"):
        gt.chamfer_distance(x, y, point_reduction=None)
    with pytest.raises(ValueError, match="norm"):
        gt.chamfer_distance(x, y, norm=3)
    with pytest.raises(ValueError, match="x_lengths"):
        gt.chamfer_distance(x, y, x_lengths=torch.tensor([100, 101, 3]))
    with pytest.raises(ValueError, match="together"):
        gt.chamfer_distance(x, y, x_normals=x)
    zero, _ = gt.chamfer_distance(x, y, weights=torch.zeros(3))
    assert zero.item() == 0.0


def test_chamfer_and_emd_gradcheck_in_float64(rng):
    x = batch(rng, 2, 30).double().requires_grad_()
    y = batch(rng, 2, 30, 0.8, 0.1).double().requires_grad_()
    assert torch.autograd.gradcheck(lambda a, b: gt.chamfer_distance(a, b)[0], (x, y))
    assert torch.autograd.gradcheck(lambda a, b: gt.emd_loss(a, b), (x, y))
    loss, _ = gt.chamfer_distance(x, y)
    assert loss.dtype == torch.float64


def test_emd_loss_matches_the_core(rng):
    x, y = batch(rng, 2, 200), batch(rng, 2, 200)
    per = gt.emd_loss(x, y, batch_reduction=None)
    for i in range(2):
        assert per[i].item() == pytest.approx(godeform.emd(x[i].numpy(), y[i].numpy()).distance, rel=1e-6)


@pytest.mark.parametrize("loss", ["laplacian", "arap"])
def test_energy_losses_match_the_core_and_finite_differences(rng, loss):
    rest = batch(rng, 2, 40)
    deformed = (rest + 0.05 * torch.randn(rest.shape, generator=torch.Generator().manual_seed(0))).requires_grad_()
    fn = gt.laplacian_loss if loss == "laplacian" else gt.arap_loss
    value = fn(deformed, rest, k=6, batch_reduction="sum")
    value.backward()
    graphs = gt.knn_graphs(rest, 6)
    core = getattr(godeform, loss)
    expected = sum(core(graphs[i], rest[i].numpy(), deformed[i].detach().numpy())[0] for i in range(2))
    assert value.item() == pytest.approx(expected, rel=1e-6)
    # Central differences on a few coordinates.
    h = 1e-3
    for (b, i, c) in [(0, 0, 0), (1, 7, 2), (0, 39, 1)]:
        plus, minus = deformed.detach().clone(), deformed.detach().clone()
        plus[b, i, c] += h
        minus[b, i, c] -= h
        fd = (fn(plus, rest, k=6, batch_reduction="sum") - fn(minus, rest, k=6, batch_reduction="sum")).item() / (plus[b, i, c] - minus[b, i, c]).item()
        assert deformed.grad[b, i, c].item() == pytest.approx(fd, rel=2e-2, abs=2e-3 * deformed.grad.abs().max().item())


def test_torch_inputs_are_checked(rng):
    x = batch(rng, 1, 10)
    with pytest.raises(ValueError, match=r"\(B, N, 3\)"):
        gt.chamfer_distance(x[0], x[0])
    bad = x.clone()
    bad[0, 0, 0] = float("nan")
    with pytest.raises(ValueError, match="NaN"):
        gt.chamfer_distance(bad, x)
    with pytest.raises(ValueError, match="batch_reduction"):
        gt.chamfer_distance(x, x, batch_reduction="max")


@pytest.mark.parametrize("loss", ["laplacian", "arap"])
def test_energy_losses_are_float64_through_and_gradcheck(rng, loss):
    rest = batch(rng, 2, 30).double()
    deformed = (rest + 0.05 * torch.randn(rest.shape, dtype=torch.float64, generator=torch.Generator().manual_seed(1))).requires_grad_()
    graphs = gt.knn_graphs(rest, 6)  # built once, passed to every call (the cached path)
    fn = gt.laplacian_loss if loss == "laplacian" else gt.arap_loss
    value = fn(deformed, rest, graphs=graphs)
    assert value.dtype == torch.float64
    assert torch.autograd.gradcheck(lambda d: fn(d, rest, graphs=graphs), (deformed,), eps=1e-6, atol=1e-5)
    if loss == "laplacian":
        assert torch.autograd.gradgradcheck(lambda d: fn(d, rest, graphs=graphs), (deformed,), eps=1e-6, atol=1e-5)
    else:
        with pytest.raises(RuntimeError, match="first derivatives only"):
            torch.autograd.grad(fn(deformed, rest, graphs=graphs), deformed, create_graph=True)
