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


def test_chamfer_distance_values_and_reductions(rng):
    x, y = batch(rng, 3, 100), batch(rng, 3, 80)
    per = gt.chamfer_distance(x, y, batch_reduction=None)
    for i in range(3):
        assert per[i].item() == pytest.approx(godeform.chamfer(x[i].numpy(), y[i].numpy()).distance, rel=1e-6)
    assert gt.chamfer_distance(x, y).item() == pytest.approx(per.mean().item(), rel=1e-6)
    assert gt.chamfer_distance(x, y, batch_reduction="sum").item() == pytest.approx(per.sum().item(), rel=1e-6)
    one = gt.chamfer_distance(x, y, batch_reduction=None, single_directional=True)
    assert one[0].item() == pytest.approx(godeform.chamfer(x[0].numpy(), y[0].numpy()).a_to_b, rel=1e-6)
    summed = gt.chamfer_distance(x, y, batch_reduction=None, point_reduction="sum")
    assert summed[0].item() == pytest.approx(100 * godeform.chamfer(x[0].numpy(), y[0].numpy()).a_to_b + 80 * godeform.chamfer(x[0].numpy(), y[0].numpy()).b_to_a, rel=1e-5)


def test_chamfer_and_emd_gradcheck_in_float64(rng):
    x = batch(rng, 2, 30).double().requires_grad_()
    y = batch(rng, 2, 30, 0.8, 0.1).double().requires_grad_()
    assert torch.autograd.gradcheck(lambda a, b: gt.chamfer_distance(a, b), (x, y))
    assert torch.autograd.gradcheck(lambda a, b: gt.emd_loss(a, b), (x, y))
    loss = gt.chamfer_distance(x, y)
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
