"""The `fit` baseline against an independent objective (numpy + scipy's cKDTree and
batched SVD) minimised by scipy's L-BFGS-B."""

import numpy as np
import pytest
from scipy.optimize import minimize
from scipy.spatial import cKDTree

import godeform

K = 8


def knn_graph(x):
    """Each point's K nearest other points (uniform weights 1/K)."""
    _, idx = cKDTree(x).query(x, K + 1)
    return idx[:, 1:]


def objective(flat, template, partial, nbrs, w_arap, w_lap):
    """Value and gradient of mean_p min_j |p - x_j|^2 + w_arap ARAP + w_lap Lap."""
    x = flat.reshape(-1, 3)
    n = len(x)
    grad = np.zeros_like(x)
    d, j = cKDTree(x).query(partial)
    value = np.mean(d**2)
    np.add.at(grad, j, 2.0 * (x[j] - partial) / len(partial))
    w = 1.0 / K
    e = template[:, None, :] - template[nbrs]  # (N, K, 3) rest edges
    e2 = x[:, None, :] - x[nbrs]
    s = np.einsum("nka,nkb->nab", e, e2) * w
    u, _, vt = np.linalg.svd(s)
    r = np.einsum("nba,ncb->nac", vt, u)  # V U^T
    flip = np.linalg.det(r) < 0
    u[flip, :, -1] *= -1  # singular values descend: the last is the smallest
    r = np.einsum("nba,ncb->nac", vt, u)
    res = e2 - np.einsum("nab,nkb->nka", r, e)
    value += w_arap * w * np.sum(res**2) / n
    g = w_arap * 2.0 * w * res / n
    grad += g.sum(axis=1)
    np.add.at(grad, nbrs.ravel(), -g.reshape(-1, 3))
    lap = lambda y: w * (K * y - y[nbrs].sum(axis=1))  # noqa: E731
    delta = lap(x) - lap(template)
    value += w_lap * np.sum(delta**2) / n
    g = w_lap * 2.0 * w * delta / n
    grad += K * g
    np.add.at(grad, nbrs.ravel(), -np.repeat(g, K, axis=0))
    return value, grad.ravel()


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_fit_reaches_scipys_minimum_of_an_independent_objective(seed):
    rng = np.random.default_rng(seed)
    template = rng.uniform(-0.4, 0.4, (300, 3)).astype(np.float32)
    # A bent, shifted copy of the template, seen from one side.
    target = template + np.stack([0.1 * template[:, 1] ** 2, 0.02 + 0 * template[:, 0], 0.05 * template[:, 0]], 1)
    partial = target[target[:, 2] > -0.1].astype(np.float32)
    w_arap, w_lap = 0.1, 3.0
    out = godeform.fit(template, partial, arap_weight=w_arap, laplacian_weight=w_lap, neighbors=K, iterations=500)
    nbrs = knn_graph(template.astype(np.float64))
    args = (template.astype(np.float64), partial.astype(np.float64), nbrs, w_arap, w_lap)
    # The energies godeform reports are the independent objective's values.
    start, _ = objective(template.astype(np.float64).ravel(), *args)
    ours, _ = objective(out.points.astype(np.float64).ravel(), *args)
    assert out.initial_energy == pytest.approx(start, rel=1e-5)
    assert out.energy == pytest.approx(ours, rel=1e-4)
    ref = minimize(objective, template.astype(np.float64).ravel(), args=args, jac=True, method="L-BFGS-B",
                   options={"maxiter": 2000, "ftol": 1e-12, "gtol": 1e-10})
    assert ours < start / 5
    assert ours <= 1.05 * ref.fun, (ours, ref.fun)


def test_fit_rejects_bad_arrays():
    template = np.zeros((20, 3), np.float32)
    with pytest.raises(ValueError, match="partial"):
        godeform.fit(template, np.full((5, 3), np.nan, np.float32))
    with pytest.raises(TypeError, match="template"):
        godeform.fit(template.astype(np.float64), template)
