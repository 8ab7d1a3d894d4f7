"""Chamfer distance against scipy's cKDTree, computed in float64."""

import numpy as np
import pytest
from scipy.spatial import cKDTree

import godeform
from conftest import grid_cloud, random_cloud


def reference(a, b):
    a64, b64 = a.astype(np.float64), b.astype(np.float64)
    da, ia = cKDTree(b64).query(a64)
    db, ib = cKDTree(a64).query(b64)
    return (da ** 2).mean() + (db ** 2).mean(), ia, ib


CASES = [(n, m, method) for n, m in [(1, 1), (7, 33), (1000, 1025), (3000, 2500), (20000, 20000)] for method in ["auto", "brute", "kdtree"] if method != "brute" or n * m < 1e8]


@pytest.mark.parametrize("n,m,method", CASES)
@pytest.mark.parametrize("offset", [0.0, 100.0])
def test_matches_ckdtree(rng, n, m, offset, method):
    a, b = random_cloud(rng, n, 1.0, offset), random_cloud(rng, m, 1.0, offset)
    r = godeform.chamfer(a, b, method=method)
    distance, ia, ib = reference(a, b)
    # Float32 coordinate differences far from the origin are exact to ~1e-7 relative of
    # the offset; the cdist expansion used by torch would lose everything at offset 100.
    tol = 1e-5 if offset else 1e-6
    assert r.distance == pytest.approx(distance, rel=tol)
    assert np.mean(r.nearest_in_b == ia) > 0.999
    assert np.mean(r.nearest_in_a == ib) > 0.999
    assert r.a_to_b + r.b_to_a == pytest.approx(r.distance)


def test_ties_go_to_the_lower_index(rng):
    a, b = grid_cloud(rng, 500), grid_cloud(rng, 400)
    r = godeform.chamfer(a, b)
    d = ((a[:, None] - b[None]) ** 2).sum(-1)
    np.testing.assert_array_equal(r.nearest_in_b, d.argmin(1))
    np.testing.assert_array_equal(r.nearest_in_a, d.argmin(0))


def test_one_direction_and_batches(rng):
    a, b = random_cloud(rng, 4 * 300).reshape(4, 300, 3), random_cloud(rng, 4 * 200).reshape(4, 200, 3)
    distances, near_b, near_a = godeform.chamfer_batch(a, b)
    for i in range(4):
        one = godeform.chamfer(a[i], b[i])
        assert distances[i] == one.distance
        np.testing.assert_array_equal(near_b[i], one.nearest_in_b)
        np.testing.assert_array_equal(near_a[i], one.nearest_in_a)
    forward, _, empty = godeform.chamfer_batch(a, b, direction="a_to_b")
    assert empty.shape == (4, 0)
    assert forward[0] == pytest.approx(godeform.chamfer(a[0], b[0]).a_to_b)
