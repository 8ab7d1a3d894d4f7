"""godeform.refine_silhouette: a shape's pose from its mask (model+refine), checked on
masks drawn here in numpy from a known camera."""

import numpy as np
import pytest

import godeform


def rotation(axis, angle):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k


def l_shape(rng, n):
    """Points on an L of two boxes: no symmetry leaves its silhouettes unchanged."""
    a = rng.uniform([-0.4, -0.1, -0.1], [0.4, 0.1, 0.1], (n // 2, 3))
    b = rng.uniform([0.2, 0.1, -0.1], [0.4, 0.4, 0.3], (n - n // 2, 3))
    return np.concatenate([a, b]).astype(np.float32)


def draw_mask(points, r, t, k, size):
    """Pixels hit by the projections of a dense sample (dense enough to leave no hole)."""
    fx, fy, cx, cy = k
    c = points @ r.T + t
    u = np.floor(fx * c[:, 0] / c[:, 2] + cx).astype(int)
    v = np.floor(fy * c[:, 1] / c[:, 2] + cy).astype(int)
    mask = np.zeros((size, size), bool)
    keep = (u >= 0) & (u < size) & (v >= 0) & (v < size)
    mask[v[keep], u[keep]] = True
    return mask


def angle_between(a, b):
    return np.degrees(np.arccos(np.clip((np.trace(a @ b.T) - 1) / 2, -1, 1)))


def test_recovers_the_pose_of_a_known_shape_from_a_turned_start():
    rng = np.random.default_rng(0)
    size, k = 128, (176.0, 176.0, 64.0, 64.0)
    errors = []
    for trial in range(6):
        truth_r = rotation(rng.normal(size=3), rng.uniform(0, np.pi))
        truth_t = np.array([0.05, -0.03, 2.0])
        mask = draw_mask(l_shape(rng, 200_000), truth_r, truth_t, k, size)
        shape = l_shape(rng, 1024)
        start = (rotation(rng.normal(size=3), np.radians(20)) @ truth_r).astype(np.float32)
        out = godeform.refine_silhouette(shape, mask, k, start[None], shape_iterations=0)
        pose = out["camera_from_object"]
        assert pose.shape == (4, 4) and np.allclose(pose[3], [0, 0, 0, 1])
        errors.append(angle_between(pose[:3, :3], truth_r))
        assert np.linalg.norm(pose[:3, 3] - truth_t) < 0.15, pose
        assert 0.5 < out["iou"] <= 1.0
        np.testing.assert_array_equal(out["points"], shape)  # no shape refinement
    # From 20 degrees off to a few (two boxes' silhouettes pin some turns only loosely).
    assert max(errors) < 12.0 and np.median(errors) < 6.0, errors


def test_refinement_lowers_its_objective_and_keeps_the_correspondence():
    rng = np.random.default_rng(1)
    size, k = 96, (130.0, 130.0, 48.0, 48.0)
    truth_r, truth_t = rotation([1, 2, 0.5], 0.8), np.array([0.0, 0.0, 2.0])
    mask = draw_mask(l_shape(rng, 100_000) * [1.2, 1.0, 1.0], truth_r, truth_t, k, size)
    shape = l_shape(rng, 512)
    turns = truth_r[None].astype(np.float32)
    out = godeform.refine_silhouette(shape, mask, k, turns, min_pose_iou=0.0)
    assert out["shape_refined"] and out["energy"] < out["initial_energy"]
    assert out["points"].shape == shape.shape
    again = godeform.refine_silhouette(shape, mask, k, turns, min_pose_iou=0.0)
    np.testing.assert_array_equal(out["points"], again["points"])
    # A minimum above the first pose's IoU keeps the shape as given.
    kept = godeform.refine_silhouette(shape, mask, k, turns, min_pose_iou=1.0)
    assert not kept["shape_refined"] and kept["start_iou"] < 1.0
    np.testing.assert_array_equal(kept["points"], shape)
    assert kept["energy"] == kept["initial_energy"]


def test_bad_inputs_are_named():
    shape = l_shape(np.random.default_rng(2), 256)
    mask = np.zeros((32, 32), bool)
    mask[10:20, 10:20] = True
    eye = np.eye(3, dtype=np.float32)[None]
    k = (40.0, 40.0, 16.0, 16.0)
    with pytest.raises(TypeError, match="mask must have dtype bool"):
        godeform.refine_silhouette(shape, mask.astype(np.float32), k, eye)
    with pytest.raises(ValueError, match=r"rotations\[0\] is not a rotation"):
        godeform.refine_silhouette(shape, mask, k, 2 * eye)
    with pytest.raises(ValueError, match="empty"):
        godeform.refine_silhouette(shape, np.zeros((32, 32), bool), k, eye)
    with pytest.raises(ValueError, match="starting rotations"):
        godeform.refine_silhouette(shape, mask, k, np.zeros((0, 3, 3), np.float32))
