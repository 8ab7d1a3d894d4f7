"""PLY/NPY round trips, surface sampling, farthest point sampling, normalisation."""

import numpy as np
import pytest

import godeform
from conftest import random_cloud


def test_ply_round_trip_with_properties(rng, tmp_path):
    v = random_cloud(rng, 50)
    faces = np.array([[0, 1, 2], [2, 3, 4]], np.uint32)
    normals = random_cloud(rng, 50)
    colors = rng.integers(0, 256, (50, 3)).astype(np.uint8)
    props = {"dx": rng.random(50).astype(np.float32), "corr": np.arange(50, dtype=np.uint32), "label": np.full(50, -3, np.int32)}
    for encoding in ("ascii", "binary_little_endian", "binary_big_endian"):
        path = tmp_path / f"m_{encoding}.ply"
        godeform.write_ply(path, v, faces, normals, colors, props, encoding=encoding)
        m = godeform.read_mesh(path)
        np.testing.assert_array_equal(m["vertices"], v)
        np.testing.assert_array_equal(m["faces"], faces)
        np.testing.assert_array_equal(m["normals"], normals)
        np.testing.assert_array_equal(m["colors"], colors)
        for name, values in props.items():
            np.testing.assert_array_equal(m["properties"][name], values)
            assert m["properties"][name].dtype == values.dtype
    with pytest.raises(ValueError, match="encoding"):
        godeform.write_ply(tmp_path / "x.ply", v, encoding="utf8")


def test_reads_points_saved_by_numpy(rng, tmp_path):
    v = random_cloud(rng, 20)
    for name, arr in (("c.npy", v), ("f64.npy", v.astype(np.float64)), ("fortran.npy", np.asfortranarray(v))):
        np.save(tmp_path / name, arr)
        np.testing.assert_array_equal(godeform.read_mesh(tmp_path / name)["vertices"], v)
    np.save(tmp_path / "bad.npy", np.zeros((4, 2), np.float32))
    with pytest.raises(ValueError, match=r"expected \(N, 3\)"):
        godeform.read_mesh(tmp_path / "bad.npy")


def test_surface_sampling_is_area_weighted_and_seeded():
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1], [3, 0, 1], [0, 3, 1]], np.float32)
    f = np.array([[0, 1, 2], [3, 4, 5]], np.uint32)
    p, n, face = godeform.sample_surface(v, f, 20000, seed=7)
    p2, _, _ = godeform.sample_surface(v, f, 20000, seed=7)
    np.testing.assert_array_equal(p, p2)
    assert abs((face == 1).mean() - 0.9) < 0.01  # areas 0.5 and 4.5
    np.testing.assert_allclose(np.abs(n[:, 2]), 1.0)


def test_farthest_point_sampling_against_numpy(rng):
    pts = random_cloud(rng, 300)
    picked = godeform.farthest_point_sampling(pts, 32, start=5)
    assert picked[0] == 5 and len(set(picked.tolist())) == 32
    dist = ((pts - pts[5]) ** 2).sum(1)
    for t in range(1, 32):
        assert picked[t] == int(np.argmax(dist))
        dist = np.minimum(dist, ((pts - pts[picked[t]]) ** 2).sum(1))


def test_normalize_to_the_canonical_frame(rng):
    pts = random_cloud(rng, 100, 5.0, 20.0)
    out, center, scale = godeform.normalize(pts)
    lo, hi = out.min(0), out.max(0)
    np.testing.assert_allclose((lo + hi) / 2, 0.0, atol=1e-6)
    assert np.linalg.norm(hi - lo) == pytest.approx(1.0, rel=1e-6)
    np.testing.assert_allclose(out, (pts - center) * scale, rtol=1e-6, atol=1e-6)
