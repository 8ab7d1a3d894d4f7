"""``godeform.render_masks`` against a brute-force point-in-triangle test of every pixel
centre, on random triangles in front of random cameras, and against the dataset's own
``mask.png``; ``godeform.depth_points`` against the pinhole back-projection written out
in numpy."""

import subprocess
from pathlib import Path

import numpy as np
import pytest

import godeform
from godeform.dataset import read_camera

ROOT = Path(__file__).resolve().parents[2]


def brute_force_mask(vertices, faces, k, world_from_camera, width, height):
    """Pixel (x, y) is covered when its centre (x + 0.5, y + 0.5) lies in a projected face
    whose corners are all in front of the camera."""
    r, t = world_from_camera[:3, :3].astype(np.float64), world_from_camera[:3, 3].astype(np.float64)
    cam = (vertices.astype(np.float64) - t) @ r  # camera_from_world: R^T (p - t)
    uv = np.stack([k[0] * cam[:, 0] / cam[:, 2] + k[2], k[1] * cam[:, 1] / cam[:, 2] + k[3]], -1)
    xs, ys = np.meshgrid(np.arange(width) + 0.5, np.arange(height) + 0.5)
    p = np.stack([xs, ys], -1)
    out = np.zeros((height, width), bool)
    cross = lambda a, b: a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]  # noqa: E731
    for f in faces:
        if (cam[f, 2] <= 1e-4).any():
            continue
        a, b, c = uv[f]
        area = cross(b - a, c - a)
        if area == 0:
            continue
        w0, w1, w2 = cross(c - b, p - b) / area, cross(a - c, p - c) / area, cross(b - a, p - a) / area
        out |= (w0 >= 0) & (w1 >= 0) & (w2 >= 0)
    return out


def look_at(eye):
    forward = -eye / np.linalg.norm(eye)
    right = np.cross(forward, [0.0, 1.0, 0.0])
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    m = np.eye(4, dtype=np.float32)
    m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = right, down, forward, eye
    return m


def test_masks_cover_the_pixel_centres_inside_the_projected_faces():
    rng = np.random.default_rng(11)
    width, height = 48, 40
    for trial in range(4):
        vertices = rng.uniform(-0.5, 0.5, (30, 3)).astype(np.float32)
        faces = rng.integers(0, 30, (12, 3)).astype(np.uint32)
        faces = faces[(faces[:, 0] != faces[:, 1]) & (faces[:, 1] != faces[:, 2]) & (faces[:, 0] != faces[:, 2])]
        eyes = rng.normal(size=(3, 3))
        eyes = 2.0 * eyes / np.linalg.norm(eyes, axis=1, keepdims=True)
        cams = np.stack([look_at(e) for e in eyes])
        k = np.tile(np.array([[50.0, 55.0, 24.0, 20.0]], dtype=np.float32), (3, 1))
        got = godeform.render_masks(vertices, faces, k, cams, width, height)
        assert got.shape == (3, height, width) and got.dtype == bool
        for v in range(3):
            want = brute_force_mask(vertices, faces, k[v], cams[v], width, height)
            assert want.sum() > 20, "the triangles are in view"
            assert (got[v] != want).mean() < 2e-3, f"trial {trial} view {v}: {(got[v] != want).sum()} pixels differ"


def test_masks_of_a_dataset_shape_are_its_rendered_masks(tmp_path):
    root = ROOT / "target"
    binary = next((b for b in (root / "release" / "godeform", root / "debug" / "godeform") if b.exists()), None)
    if binary is None:
        pytest.skip("no godeform binary (cargo build -p godeform-cli): this test renders its dataset with it")
    data = tmp_path / "data"
    args = ["dataset", "generate", str(data), "--shapes-per-category", "2", "--templates", "1", "--resolution", "48", "--views", "3", "--points", "64", "--seed", "4", "-q"]
    subprocess.run([str(binary), *args], check=True, capture_output=True)
    folders = sorted(p.parent for p in data.glob("shapes/*/*/mesh.ply"))
    assert folders
    for folder in folders[:4]:
        mesh = godeform.read_mesh(str(folder / "mesh.ply"))
        views = sorted(p for p in (folder / "views").iterdir() if p.is_dir())
        cams = [read_camera(v / "camera.json") for v in views]
        k = np.array([c.intrinsics for c in cams], dtype=np.float32)
        e = np.array([c.world_from_camera for c in cams], dtype=np.float32)
        got = godeform.render_masks(mesh["vertices"], mesh["faces"], k, e, cams[0].width, cams[0].height)
        for v, view in enumerate(views):
            want = godeform.read_mask(str(view / "mask.png"))
            assert want.any() and np.array_equal(got[v], want), view


def test_bad_cameras_and_sizes_are_refused_naming_them():
    v = np.zeros((3, 3), np.float32)
    f = np.array([[0, 1, 2]], np.uint32)
    k = np.ones((2, 4), np.float32)
    e = np.tile(np.eye(4, dtype=np.float32), (2, 1, 1))
    with pytest.raises(ValueError, match="world_from_camera"):
        godeform.render_masks(v, f, k, e[:1], 8, 8)
    with pytest.raises(ValueError, match="image size"):
        godeform.render_masks(v, f, k, e, 0, 8)
    with pytest.raises((TypeError, ValueError), match="intrinsics"):
        godeform.render_masks(v, f, np.ones((2, 3), np.float32), e, 8, 8)


def test_depth_points_are_the_pixel_centres_back_projected():
    rng = np.random.default_rng(5)
    for trial in range(3):
        height, width = 24 + trial, 31
        depth = rng.uniform(1.5, 3.0, (height, width)).astype(np.float32)
        depth[rng.random((height, width)) < 0.4] = 0.0
        k = np.array([40.0 + trial, 42.0, 15.3, 12.1], np.float32)
        pose = look_at(rng.normal(size=3) * 2.0)
        got = godeform.depth_points(depth, k, pose)
        # Row by row, through each covered pixel's centre, z along the camera's axis.
        v, u = np.nonzero(depth > 0)
        z = depth[v, u].astype(np.float64)
        local = np.stack([(u + 0.5 - k[2]) / k[0] * z, (v + 0.5 - k[3]) / k[1] * z, z, np.ones_like(z)], 1)
        want = (local @ pose.astype(np.float64).T)[:, :3]
        assert got.shape == want.shape and got.dtype == np.float32
        np.testing.assert_allclose(got, want, atol=1e-5, rtol=1e-5)
        # Each point is at its depth in front of the camera.
        cam = (got.astype(np.float64) - pose[:3, 3]) @ pose[:3, :3].astype(np.float64)
        np.testing.assert_allclose(cam[:, 2], z, rtol=1e-5)
    assert godeform.depth_points(np.zeros((4, 5), np.float32), k, pose).shape == (0, 3)


def test_bad_depths_and_cameras_are_refused_naming_them():
    depth = np.ones((4, 5), np.float32)
    k = np.array([10.0, 10.0, 2.5, 2.0], np.float32)
    pose = np.eye(4, dtype=np.float32)
    bad = depth.copy()
    bad[1, 2] = -1.0
    with pytest.raises(ValueError, match="depth image: pixel 7 holds -1"):
        godeform.depth_points(bad, k, pose)
    bad[1, 2] = np.nan
    with pytest.raises(ValueError, match="depth image: pixel 7"):
        godeform.depth_points(bad, k, pose)
    with pytest.raises(TypeError, match="depth must have dtype float32"):
        godeform.depth_points(depth.astype(np.float64), k, pose)
    with pytest.raises(ValueError, match="empty"):
        godeform.depth_points(np.ones((0, 5), np.float32), k, pose)
    with pytest.raises((TypeError, ValueError), match="intrinsics"):
        godeform.depth_points(depth, k[:3], pose)
    sheared = pose.copy()
    sheared[0, 1] = 0.5
    with pytest.raises(ValueError, match="rigid|rotation"):
        godeform.depth_points(depth, k, sheared)
