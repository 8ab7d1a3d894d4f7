"""Grasp quality against an independent reference: the Ferrari-Canny epsilon of
friction pyramids from scipy's convex hull (qhull) in wrench space. The exact
second-order-cone epsilon must lie between the hulls of the inscribed and the
circumscribed pyramids, whatever their tangent directions, and force closure must
agree with the origin being inside the hull."""

import numpy as np
import pytest
from scipy.spatial import ConvexHull

from godeform import _native


def pyramid_wrenches(p, n, mu, center, scale, k, outer, turn):
    """The 6D wrenches of k unit-normal-force edges per contact (torques / scale)."""
    out = []
    for pi, ni in zip(p, n):
        ni = ni / np.linalg.norm(ni)
        a = np.cross(ni, [0.3, 0.5, 0.8])
        t1 = a / np.linalg.norm(a)
        t2 = np.cross(ni, t1)
        m = mu / np.cos(np.pi / k) if outer else mu
        for j in range(k):
            th = 2 * np.pi * j / k + turn
            f = ni + m * (np.cos(th) * t1 + np.sin(th) * t2)
            out.append(np.concatenate([f, np.cross(pi - center, f) / scale]))
    return np.array(out)


def hull_epsilon(w):
    """Radius of the largest origin-centred ball in conv(w) (0 if the origin is out)."""
    hull = ConvexHull(w)
    offsets = hull.equations[:, -1]  # normal . x + offset <= 0 inside, unit normals
    return max(0.0, float(np.min(-offsets)))


def random_grasp(rng, m):
    p = rng.normal(size=(m, 3))
    p /= np.linalg.norm(p, axis=1, keepdims=True)
    n = -p + 0.3 * rng.normal(size=(m, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    return p.astype(np.float32), n.astype(np.float32)


@pytest.mark.parametrize("seed", range(6))
def test_exact_epsilon_lies_between_inscribed_and_circumscribed_hulls(seed):
    rng = np.random.default_rng(seed)
    p, n = random_grasp(rng, 3 + seed % 3)
    mu = float(rng.uniform(0.3, 0.8))
    center = rng.normal(size=3).astype(np.float32) * 0.1
    scale = float(rng.uniform(0.5, 1.5))
    q = _native.grasp_quality(p, n, mu, center=tuple(center), torque_scale=scale)
    closure, rank, eps, direction, radial = (
        q["force_closure"], q["rank"], q["epsilon"], q["direction"], q["radial"]
    )
    k = 24
    inner = hull_epsilon(pyramid_wrenches(p, n, mu, center, scale, k, False, 0.1 * seed))
    outer = hull_epsilon(pyramid_wrenches(p, n, mu, center, scale, k, True, 0.1 * seed))
    assert inner <= eps + 1e-6 and eps <= outer + 1e-6, (inner, eps, outer)
    assert rank == 6
    # The closure test agrees with the hull (away from the boundary case).
    if inner > 1e-4:
        assert closure
    if outer == 0.0:
        assert not closure and eps == 0.0
    if closure:
        assert abs(radial - eps) < 1e-4 * (1 + eps)
        assert abs(np.linalg.norm(direction) - 1) < 1e-9


@pytest.mark.parametrize("k", [4, 6, 10])
def test_our_pyramids_match_qhull_exactly(k):
    """Same pyramids (our tangent basis) on both sides: the same epsilon."""
    rng = np.random.default_rng(100 + k)
    hits = 0
    for _ in range(4):
        p, n = random_grasp(rng, 4)
        mu = 0.6
        eps = _native.grasp_quality(p, n, mu, cones="inscribed", edges=k)["epsilon"]
        # Our basis: t1 = n x (x axis, or y when n is near x), t2 = n x t1.
        w = []
        for pi, ni in zip(p.astype(np.float64), n.astype(np.float64)):
            ni = ni / np.linalg.norm(ni)
            helper = [1.0, 0, 0] if abs(ni[0]) < 0.9 else [0, 1.0, 0]
            t1 = np.cross(ni, helper)
            t1 /= np.linalg.norm(t1)
            t2 = np.cross(ni, t1)
            for j in range(k):
                th = 2 * np.pi * j / k
                f = ni + mu * (np.cos(th) * t1 + np.sin(th) * t2)
                w.append(np.concatenate([f, np.cross(pi, f)]))
        ref = hull_epsilon(np.array(w))
        assert abs(eps - ref) < 1e-6 * (1 + ref), (eps, ref)
        hits += ref > 0
    assert hits >= 1


def test_bad_inputs_are_named():
    p = np.zeros((2, 3), np.float32)
    with pytest.raises(ValueError, match="normals"):
        _native.grasp_quality(p, np.zeros((3, 3), np.float32), 0.5)
    with pytest.raises(ValueError, match="contact 0"):
        _native.grasp_quality(p, np.zeros((2, 3), np.float32), 0.5)
    with pytest.raises(ValueError, match="cones"):
        _native.grasp_quality(p, np.ones((2, 3), np.float32), 0.5, cones="cubic")
    with pytest.raises(ValueError, match="friction"):
        _native.grasp_quality(p, np.ones((2, 3), np.float32), -0.5)


def test_normals_at_are_the_least_squares_planes_of_the_nearest_points():
    """`normals_at` against numpy: the smallest-eigenvalue eigenvector of the covariance
    of each query's k nearest surface points (scipy's kd-tree), turned to agree with the
    reference normal, on a noisy random surface."""
    from scipy.spatial import cKDTree

    rng = np.random.default_rng(3)
    xy = rng.uniform(-1, 1, size=(600, 2))
    surface = np.column_stack([xy, 0.3 * np.sin(2 * xy[:, 0]) * np.cos(xy[:, 1]) + 0.01 * rng.normal(size=600)])
    surface = surface.astype(np.float32)
    at = surface[rng.choice(600, 80, replace=False)] + 0.005 * rng.normal(size=(80, 3)).astype(np.float32)
    like = rng.normal(size=(80, 3)).astype(np.float32)
    got = _native.normals_at(surface, np.ascontiguousarray(at), like, neighbors=12)
    _, idx = cKDTree(surface.astype(np.float64)).query(at.astype(np.float64), k=12)
    for i in range(80):
        q = surface[idx[i]].astype(np.float64)
        _, vecs = np.linalg.eigh(np.cov((q - q.mean(0)).T))
        n = vecs[:, 0] * np.sign(vecs[:, 0] @ like[i])
        np.testing.assert_allclose(got[i], n, atol=2e-4)
    with pytest.raises(ValueError, match="reference normals"):
        _native.normals_at(surface, np.ascontiguousarray(at), like[:5])
