"""k-NN and radius queries against scipy's cKDTree and numpy brute force."""

import numpy as np
import pytest
from scipy.spatial import cKDTree

import godeform
from conftest import grid_cloud, random_cloud


def brute_knn(points, queries, k):
    """Lowest (squared distance, index) pairs, distances computed as godeform does in f32."""
    d = ((queries[:, None, :] - points[None, :, :]) ** 2)
    d = (d[..., 0] + d[..., 1]) + d[..., 2]
    order = np.lexsort((np.broadcast_to(np.arange(len(points)), d.shape), d), axis=-1)[:, :k]
    return order, np.take_along_axis(d, order, -1)


@pytest.mark.parametrize("n", [1, 7, 33, 1000, 1025])
@pytest.mark.parametrize("tied", [False, True])
def test_knn_equals_brute_force_and_ckdtree(rng, n, tied):
    points = grid_cloud(rng, n) if tied else random_cloud(rng, n)
    queries = grid_cloud(rng, 64) if tied else random_cloud(rng, 64, 1.3)
    k = min(n, 16)
    idx, d2 = godeform.knn(points, queries, k)
    ref_idx, ref_d2 = brute_knn(points, queries, k)
    np.testing.assert_array_equal(idx, ref_idx)
    np.testing.assert_array_equal(d2, ref_d2)
    ckd_d, _ = cKDTree(points.astype(np.float64)).query(queries.astype(np.float64), k)
    np.testing.assert_allclose(np.sqrt(d2).reshape(ckd_d.shape), ckd_d, rtol=1e-6, atol=1e-7)


def test_radius_equals_ckdtree(rng):
    points = random_cloud(rng, 2000)
    queries = random_cloud(rng, 100)
    tree = godeform.KdTree(points)
    assert len(tree) == 2000
    offsets, idx, d2 = tree.radius(queries, 0.2)
    ref = cKDTree(points).query_ball_point(queries, 0.2)
    for i, expected in enumerate(ref):
        got = idx[offsets[i]:offsets[i + 1]]
        assert set(got.tolist()) == set(expected)
        assert np.all(np.diff(d2[offsets[i]:offsets[i + 1]]) >= 0)


def test_knn_rejects_bad_k(rng):
    points = random_cloud(rng, 10)
    with pytest.raises(ValueError, match="between 1 and the cloud size 10"):
        godeform.knn(points, points, 11)
