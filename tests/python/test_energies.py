"""Laplacian and ARAP energies against libigl and float64 numpy references, gradients
against finite differences."""

import igl
import numpy as np
import pytest
import scipy.sparse as sp

import godeform
from conftest import random_cloud


def grid_mesh(rng, side=7):
    i, j = np.meshgrid(np.arange(side), np.arange(side), indexing="ij")
    v = np.stack([i.ravel() * 0.1, rng.random(side * side) * 0.05, j.ravel() * 0.1], 1).astype(np.float32)
    faces = []
    for a in range(side - 1):
        for b in range(side - 1):
            p = a * side + b
            faces += [[p, p + 1, p + side], [p + 1, p + side + 1, p + side]]
    return v, np.asarray(faces, np.uint32)


def graph_matrix(graph, n):
    """The graph Laplacian L with (L x)_i = sum_j w_ij (x_i - x_j), as a scipy matrix."""
    offsets, nbrs, w = graph.csr()
    rows = np.repeat(np.arange(n), np.diff(offsets))
    W = sp.csr_matrix((w, (rows, nbrs)), shape=(n, n))
    return sp.diags(np.asarray(W.sum(1)).ravel()) - W


def reference_arap(graph, rest, deformed):
    offsets, nbrs, w = graph.csr()
    rest, deformed = rest.astype(np.float64), deformed.astype(np.float64)
    n = len(rest)
    energy, rotations, covariances = 0.0, [], []
    for i in range(n):
        js, ws = nbrs[offsets[i]:offsets[i + 1]], w[offsets[i]:offsets[i + 1]]
        e, e2 = rest[i] - rest[js], deformed[i] - deformed[js]
        S = (ws[:, None, None] * e[:, :, None] * e2[:, None, :]).sum(0)
        U, _, Vt = np.linalg.svd(S)
        R = Vt.T @ U.T
        if np.linalg.det(R) < 0:
            U[:, -1] *= -1  # numpy sorts singular values descending: the last is the smallest
            R = Vt.T @ U.T
        energy += (ws * ((e2 - e @ R.T) ** 2).sum(1)).sum()
        rotations.append(R)
        covariances.append(S)
    return energy / n, np.stack(rotations), np.stack(covariances)


def finite_difference(f, x, h=1e-3):
    grad = np.zeros(x.shape)
    for idx in np.ndindex(x.shape):
        plus, minus = x.copy(), x.copy()
        plus[idx] += h
        minus[idx] -= h
        grad[idx] = (f(plus) - f(minus)) / (float(plus[idx]) - float(minus[idx]))
    return grad


def test_cotangent_weights_match_libigl(rng):
    v, f = grid_mesh(rng)
    L = graph_matrix(godeform.Graph.cotangent(v, f), len(v))
    C = igl.cotmatrix(v.astype(np.float64), f.astype(np.int64))
    np.testing.assert_allclose((L + C).toarray(), 0.0, atol=1e-6 * abs(C).max())


def test_laplacian_energy_matches_the_sparse_formula(rng):
    rest = random_cloud(rng, 200)
    deformed = (rest + 0.05 * rng.standard_normal(rest.shape)).astype(np.float32)
    graph = godeform.Graph.knn(rest, 8)
    L = graph_matrix(graph, 200)
    r = L @ deformed.astype(np.float64) - L @ rest.astype(np.float64)
    value, grad = godeform.laplacian(graph, rest, deformed)
    assert value == pytest.approx((r ** 2).sum() / 200, rel=1e-9)
    np.testing.assert_allclose(grad, 2 / 200 * (L.T @ r), rtol=1e-5, atol=1e-7)
    smooth, _ = godeform.laplacian(graph, None, deformed)
    assert smooth == pytest.approx(((L @ deformed.astype(np.float64)) ** 2).sum() / 200, rel=1e-9)
    # The k-NN graph is the brute-force one.
    offsets, nbrs, _ = graph.csr()
    d = ((rest[:, None] - rest[None]) ** 2).sum(-1)
    np.fill_diagonal(d, np.inf)
    np.testing.assert_array_equal(np.sort(nbrs.reshape(200, 8), 1), np.sort(np.argsort(d, 1, kind="stable")[:, :8], 1))


@pytest.mark.parametrize("kind", ["knn", "cotangent"])
def test_arap_matches_a_numpy_reference_and_libigl_rotations(rng, kind):
    if kind == "knn":
        rest = random_cloud(rng, 150)
        graph = godeform.Graph.knn(rest, 10)
    else:
        rest, faces = grid_mesh(rng)
        graph = godeform.Graph.cotangent(rest, faces)
    deformed = (rest + 0.03 * rng.standard_normal(rest.shape)).astype(np.float32)
    value, grad, rotations = godeform.arap(graph, rest, deformed)
    ref_value, ref_rot, covariances = reference_arap(graph, rest, deformed)
    assert value == pytest.approx(ref_value, rel=1e-9)
    np.testing.assert_allclose(rotations, ref_rot, atol=1e-9)
    # libigl's binding reads the stack as dim blocks of n rows (row k of S_i at k * n + i)
    # and returns R_i^T-of-polar, i.e. V U^T, as columns 3i..3i+3.
    stack = np.ascontiguousarray(covariances.transpose(1, 0, 2).reshape(-1, 3))
    igl_rot = igl.fit_rotations(stack, False)
    np.testing.assert_allclose(rotations, igl_rot.reshape(3, -1, 3).transpose(1, 0, 2), atol=1e-7)


@pytest.mark.parametrize("energy", ["laplacian", "arap"])
def test_gradients_match_finite_differences(rng, energy):
    rest = random_cloud(rng, 40)
    deformed = (rest + 0.05 * rng.standard_normal(rest.shape)).astype(np.float32)
    graph = godeform.Graph.knn(rest, 6)
    if energy == "laplacian":
        f = lambda x: godeform.laplacian(graph, rest, x.astype(np.float32))[0]
        grad = godeform.laplacian(graph, rest, deformed)[1]
    else:
        f = lambda x: godeform.arap(graph, rest, x.astype(np.float32))[0]
        grad = godeform.arap(graph, rest, deformed)[1]
    fd = finite_difference(f, deformed)
    np.testing.assert_allclose(grad, fd, atol=2e-3 * np.abs(grad).max())


def test_rigid_motions_cost_nothing(rng):
    rest = random_cloud(rng, 100)
    q, _ = np.linalg.qr(rng.standard_normal((3, 3)))
    q *= np.sign(np.linalg.det(q))
    moved = (rest @ q.T + np.array([1.0, -2.0, 0.5])).astype(np.float32)
    graph = godeform.Graph.knn(rest, 8)
    assert godeform.arap(graph, rest, moved)[0] < 1e-10
    shifted = (rest + 3.0).astype(np.float32)
    assert godeform.laplacian(graph, rest, shifted)[0] < 1e-9
    with pytest.raises(ValueError, match="degenerate"):
        godeform.Graph.cotangent(rest[:3].copy(), np.array([[0, 1, 1]], np.uint32))


def test_graph_from_edges_holds_each_edge_both_ways_and_refuses_bad_ones():
    i, j, w = np.array([0, 2, 1, 0]), np.array([1, 1, 3, 1]), np.array([0.5, 2.0, 1.5, 0.25])
    g = godeform.Graph.from_edges(4, i, j, w)
    dense = graph_matrix(g, 4).toarray()
    W = np.zeros((4, 4))
    for a, b, x in zip(i, j, w):
        W[a, b] += x
        W[b, a] += x
    np.testing.assert_allclose(dense, np.diag(W.sum(1)) - W)  # 0 - 1 given twice: its weights add
    with pytest.raises(ValueError, match="not below n = 4"):
        godeform.Graph.from_edges(4, np.array([0]), np.array([4]), np.array([1.0]))
    with pytest.raises(ValueError, match="edge 0"):
        godeform.Graph.from_edges(4, np.array([2]), np.array([2]), np.array([1.0]))
    with pytest.raises(ValueError, match="edge 0"):
        godeform.Graph.from_edges(4, np.array([0]), np.array([1]), np.array([np.nan]))
    with pytest.raises(ValueError, match="one entry per edge"):
        godeform.Graph.from_edges(4, np.array([0, 1]), np.array([1]), np.array([1.0]))


def test_the_point_cloud_cotangent_graph_is_the_delaunay_meshs_inside():
    """On a jittered triangular lattice (a plane, well-shaped triangles) the trainer's
    ``graph`` cotangent (the point cloud's cotangent weights) equals libigl's cotangent
    Laplacian of the points' Delaunay triangulation (scipy) at every point two rows or more
    from the border, where each point's neighbours see the whole of its triangle fan."""
    from scipy.spatial import Delaunay

    from godeform.train import TrainConfig
    from godeform.train.objective import template_graph

    rng = np.random.default_rng(3)
    side = 14
    i, j = np.meshgrid(np.arange(side), np.arange(side), indexing="ij")
    xy = np.stack([i + 0.5 * (j % 2), j * np.sqrt(3) / 2], -1).reshape(-1, 2) * 0.1
    xy += rng.uniform(-0.01, 0.01, xy.shape)
    points = np.stack([xy[:, 0], np.zeros(len(xy)), xy[:, 1]], 1).astype(np.float32)
    faces = Delaunay(xy).simplices.astype(np.int64)
    L = graph_matrix(template_graph(points, TrainConfig(graph="cotangent", graph_neighbors=12)), len(points)).toarray()
    C = igl.cotmatrix(points.astype(np.float64), faces).toarray()
    inside = ((i >= 2) & (i < side - 2) & (j >= 2) & (j < side - 2)).ravel()
    np.testing.assert_allclose(L[inside], -C[inside], atol=1e-4)
    assert (np.abs(L[inside]) > 1e-9).sum(1).min() >= 6, "every inner point has its fan of neighbours"
