"""Inputs are borrowed without copies, and anything else is refused with a clear message."""

import numpy as np
import pytest

import godeform


def test_refuses_wrong_dtype_layout_and_shape(rng):
    a = rng.random((10, 3)).astype(np.float32)
    with pytest.raises(TypeError, match=r"a must have dtype float32, got float64"):
        godeform.chamfer(a.astype(np.float64), a)
    with pytest.raises(ValueError, match=r"b must be C-contiguous"):
        godeform.chamfer(a, np.asfortranarray(a))
    with pytest.raises(ValueError, match=r"C-contiguous"):
        godeform.chamfer(rng.random((20, 3)).astype(np.float32)[::2], a)
    with pytest.raises(ValueError, match=r"shape \(_, 3\), got \[10, 2\]"):
        godeform.chamfer(a[:, :2].copy(), a)
    with pytest.raises(TypeError, match=r"must be a numpy array, got list"):
        godeform.chamfer([[0.0, 0.0, 0.0]], a)
    with pytest.raises(ValueError, match=r"shape \(_, _, 3\)"):
        godeform.chamfer_batch(a, a)


def test_bad_values_name_what_is_wrong(rng):
    a = rng.random((10, 3)).astype(np.float32)
    bad = a.copy()
    bad[4, 1] = np.nan
    with pytest.raises(ValueError, match=r"cloud B: point 4 is not finite"):
        godeform.chamfer(a, bad)
    with pytest.raises(ValueError, match=r"equally many points, got 10 and 9"):
        godeform.emd(a, a[:9].copy())
    with pytest.raises(ValueError, match=r"empty"):
        godeform.chamfer(a, np.zeros((0, 3), np.float32))
    with pytest.raises(ValueError, match=r"direction must be"):
        godeform.chamfer(a, a, direction="sideways")


def test_file_errors_map_to_python_exceptions(tmp_path):
    with pytest.raises(FileNotFoundError, match="missing.ply"):
        godeform.read_mesh(tmp_path / "missing.ply")
    bad = tmp_path / "bad.ply"
    bad.write_bytes(b"ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\nproperty float z\nend_header\n0 0 0\n")
    with pytest.raises(ValueError, match=r"bad.ply: PLY: the file ends before vertex 1"):
        godeform.read_mesh(bad)
    # A file that is there but of a format no reader reads; one that is not there is
    # missing, whatever its extension; an empty STL has nothing to read.
    (tmp_path / "mesh.3ds").write_bytes(b"MM")
    with pytest.raises(ValueError, match=r"mesh.3ds: unknown extension `3ds`"):
        godeform.read_mesh(tmp_path / "mesh.3ds")
    for gone in ("gone.stl", "gone.3ds"):
        with pytest.raises(FileNotFoundError, match=gone):
            godeform.read_mesh(tmp_path / gone)
    (tmp_path / "mesh.stl").write_bytes(b"solid x\nendsolid x\n")
    with pytest.raises(ValueError, match=r"mesh.stl: STL: the file has no vertices"):
        godeform.read_mesh(tmp_path / "mesh.stl")


def test_outputs_are_fresh_numpy_arrays(rng):
    a = rng.random((50, 3)).astype(np.float32)
    r = godeform.chamfer(a, a)
    assert r.nearest_in_b.dtype == np.int64 and r.nearest_in_b.flags.c_contiguous
    np.testing.assert_array_equal(r.nearest_in_b, np.arange(50))
    assert r.distance == 0.0


def test_negative_counts_are_value_errors_naming_the_argument():
    """A count or index from Python (k, count, start, n, edges, steps) below 0 is a
    ValueError, with pyo3's note naming the argument, not an OverflowError."""
    p = np.zeros((10, 3), np.float32)
    p[:, 0] = np.arange(10)
    calls = {
        "k": lambda: godeform.knn(p, p, -1),
        "count": lambda: godeform.farthest_point_sampling(p, -2),
        "start": lambda: godeform.farthest_point_sampling(p, 2, -1),
        "n": lambda: godeform.Graph.from_edges(-3, np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0)),
    }
    for name, call in calls.items():
        with pytest.raises(ValueError, match="at least 0, got -") as e:
            call()
        assert any(f"'{name}'" in n for n in getattr(e.value, "__notes__", [])), (name, e.value)
    assert godeform.knn(p, p, 2)[0].shape == (10, 2)
