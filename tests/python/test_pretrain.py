"""Pretraining the tiny encoder (godeform.pretrain): the geometric targets against a
per-pixel loop and analytic plane and sphere cases, the data order and jitter, a short run
that lowers the loss, an exact resume, the export (transformers, the network, the CLI's
--backbone-weights) and the held-out check.

Runs on datasets generated here by ``godeform dataset generate`` (``$GODEFORM_BIN``, else
target/release or target/debug) at 32 px, with a small encoder; the tests that need them
skip without the binary.
"""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
from pathlib import Path

import numpy as np
import pytest
import torch

from godeform.model import GODeform, tiny
from godeform.model.vit import ViT
from godeform.pretrain import PretrainConfig, Views, export_encoder, load_encoder, train
from godeform.pretrain.__main__ import main
from godeform.pretrain.evaluate import evaluate, format_report
from godeform.pretrain.heads import losses, total_loss
from godeform.pretrain.targets import EDGE_PIXELS, patch_part_shares, patch_targets, pixel_targets
from godeform.pretrain.trainer import CheckpointError, Jitter, batch_indices, build, jitter, learning_rate, load_checkpoint, make_batch, on_white, shape_index

ROOT = Path(__file__).resolve().parents[2]
BINARIES = [Path(os.environ["GODEFORM_BIN"])] if os.environ.get("GODEFORM_BIN") else [ROOT / "target" / "release" / "godeform", ROOT / "target" / "debug" / "godeform"]


# ---------------------------------------------------------------- targets


def look_at(eye, target=(0.0, 0.0, 0.0)) -> np.ndarray:
    """world_from_camera of an OpenCV camera at ``eye`` looking at ``target``, world y up."""
    eye, target = np.asarray(eye, float), np.asarray(target, float)
    z = target - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, [0.0, -1.0, 0.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = x, y, z, eye
    return m


def brute_force(depth, mask, intrinsics, world_from_camera):
    """The targets of targets.py's docstring, one pixel at a time."""
    fx, fy, cx, cy = intrinsics
    h, w = depth.shape
    m = np.asarray(world_from_camera, float)
    centre_z = (np.linalg.inv(m) @ [0.0, 0.0, 0.0, 1.0])[2]
    on = lambda i, j: 0 <= i < h and 0 <= j < w and mask[i, j] > 0 and depth[i, j] > 0  # noqa: E731

    def point(i, j):
        z = float(depth[i, j])
        return np.array([(j + 0.5 - cx) / fx * z, (i + 0.5 - cy) / fy * z, z])

    xyz, rel, normal = np.zeros((h, w, 3)), np.zeros((h, w)), np.zeros((h, w, 3))
    has_mask, has_normal = np.zeros((h, w), bool), np.zeros((h, w), bool)
    for i in range(h):
        for j in range(w):
            if not on(i, j):
                continue
            p = point(i, j)
            has_mask[i, j] = True
            xyz[i, j] = m[:3, :3] @ p + m[:3, 3]
            rel[i, j] = p[2] - centre_z
            tangents = []
            for (di, dj), f in (((0, 1), fx), ((1, 0), fy)):
                usable = [on(i + s * di, j + s * dj) and abs(depth[i + s * di, j + s * dj] - depth[i, j]) < EDGE_PIXELS * depth[i, j] / f for s in (-1, 1)]
                if usable[0] and usable[1]:
                    tangents.append(point(i + di, j + dj) - point(i - di, j - dj))
                elif usable[1]:
                    tangents.append(point(i + di, j + dj) - p)
                elif usable[0]:
                    tangents.append(p - point(i - di, j - dj))
            if len(tangents) == 2:
                n = np.cross(tangents[1], tangents[0])
                if np.linalg.norm(n) > 0:
                    n /= np.linalg.norm(n)
                    normal[i, j] = -n if n @ p > 0 else n
                    has_normal[i, j] = True
    return xyz, rel, normal, has_mask, has_normal


def brute_force_patches(xyz, rel, normal, has_mask, has_normal, grid):
    h = xyz.shape[0]
    b = h // grid
    out = {k: [] for k in ("xyz", "depth", "normal", "coverage", "normal_weight")}
    for pi in range(grid):
        for pj in range(grid):
            sl = (slice(pi * b, (pi + 1) * b), slice(pj * b, (pj + 1) * b))
            on, hn = has_mask[sl], has_normal[sl]
            out["coverage"].append(on.mean())
            out["xyz"].append(xyz[sl][on].mean(0) if on.any() else np.zeros(3))
            out["depth"].append(rel[sl][on].mean() if on.any() else 0.0)
            s = normal[sl][hn].sum(0) if hn.any() else np.zeros(3)
            ok = np.linalg.norm(s) > 0
            out["normal"].append(s / np.linalg.norm(s) if ok else np.zeros(3))
            out["normal_weight"].append(hn.mean() if ok else 0.0)
    return {k: np.array(v) for k, v in out.items()}


def sphere_view(h=32, centre=(0.05, -0.02, 0.0), radius=0.3, eye=(0.6, 0.9, 1.7)):
    """Depth map of a sphere (object frame) seen by a look-at camera, f = 2.5 h px."""
    intr = (2.5 * h, 2.5 * h, h / 2, h / 2)
    m = look_at(eye)
    c_cam = np.linalg.inv(m) @ [*centre, 1.0]
    u = (np.arange(h) + 0.5 - intr[2]) / intr[0]
    v = (np.arange(h) + 0.5 - intr[3]) / intr[1]
    rays = np.stack(np.broadcast_arrays(u[None, :], v[:, None], 1.0), -1)  # z = 1 rays
    a = (rays**2).sum(-1)
    bq = -2 * (rays @ c_cam[:3])
    cq = c_cam[:3] @ c_cam[:3] - radius**2
    disc = bq**2 - 4 * a * cq
    t = np.where(disc >= 0, (-bq - np.sqrt(np.maximum(disc, 0))) / (2 * a), 0.0)
    depth = t.astype(np.float32)  # z of ray * t with ray z = 1
    return depth, (depth > 0).astype(np.uint8) * 255, intr, m, np.asarray(centre), radius


def test_targets_equal_a_per_pixel_loop():
    rng = np.random.default_rng(0)
    depth, mask, intr, m, _, _ = sphere_view()
    depth = depth.copy()
    depth[20:28, 4:12] = np.where(depth[20:28, 4:12] > 0, depth[20:28, 4:12] - 0.2, 1.9)  # a box in front: depth steps
    depth[5, 16] = 0.0  # a hole
    mask = (depth > 0).astype(np.uint8) * 255
    mask[rng.random(mask.shape) < 0.03] = 0  # and stray masked-out pixels
    t = pixel_targets(depth, mask, intr, m)
    xyz, rel, normal, has_mask, has_normal = brute_force(depth, mask, intr, m)
    assert np.array_equal(t.mask, has_mask) and np.array_equal(t.has_normal, has_normal)
    assert 0.5 < has_normal.sum() / has_mask.sum() < 1.0
    np.testing.assert_allclose(t.xyz, xyz, atol=1e-6)
    np.testing.assert_allclose(t.depth, rel, atol=1e-6)
    np.testing.assert_allclose(t.normal, normal, atol=1e-5)
    p = patch_targets(t, 4)
    want = brute_force_patches(xyz, rel, normal, has_mask, has_normal, 4)
    for k, v in want.items():
        np.testing.assert_allclose(getattr(p, k), v, atol=1e-5, err_msg=k)


def test_a_plane_has_its_normal_and_lies_on_its_plane():
    # The plane n . X = d in the camera frame, seen at a slant.
    h, intr = 32, (30.0, 34.0, 15.0, 17.5)
    n = np.array([0.3, -0.4, -1.0])
    n /= np.linalg.norm(n)
    d = -2.0 * 0.9
    u = (np.arange(h) + 0.5 - intr[2]) / intr[0]
    v = (np.arange(h) + 0.5 - intr[3]) / intr[1]
    rays = np.stack(np.broadcast_arrays(u[None, :], v[:, None], 1.0), -1)
    depth = (d / (rays @ n)).astype(np.float64)
    m = look_at((0.4, 1.0, 1.6))
    t = pixel_targets(depth, np.full((h, h), 255, np.uint8), intr, m)
    assert t.has_normal.all()
    np.testing.assert_allclose(t.normal.reshape(-1, 3), np.broadcast_to(n, (h * h, 3)), atol=2e-6)
    n_world, d_world = m[:3, :3] @ n, d + (m[:3, :3] @ n) @ m[:3, 3]
    np.testing.assert_allclose(t.xyz.reshape(-1, 3) @ n_world, d_world, atol=2e-6)
    centre_z = (np.linalg.inv(m) @ [0, 0, 0, 1])[2]
    np.testing.assert_allclose(t.depth, depth - centre_z, atol=2e-6)
    p = patch_targets(t, 4)
    assert np.all(p.coverage == 1.0) and np.all(p.normal_weight == 1.0)
    np.testing.assert_allclose(p.xyz @ n_world, d_world, atol=2e-6)  # means of points on a plane
    np.testing.assert_allclose(p.normal, np.broadcast_to(n, (16, 3)), atol=2e-6)


def test_a_sphere_is_recovered():
    depth, mask, intr, m, centre, radius = sphere_view(h=64)
    t = pixel_targets(depth, mask, intr, m)
    r = np.linalg.norm(t.xyz[t.mask] - centre, axis=1)
    np.testing.assert_allclose(r, radius, atol=1e-5)
    truth = (t.xyz - centre) / radius @ m[:3, :3]  # object-frame normal -> camera frame
    angle = np.degrees(np.arccos(np.clip(np.sum(t.normal * truth, -1), -1, 1)))
    # Away from the silhouette (where the surface turns away and differences are one-sided)
    # the central differences are within a degree.
    p = t.xyz @ m[:3, :3] - m[:3, 3] @ m[:3, :3]  # camera-frame points
    facing = -np.sum(truth * p, -1) / np.linalg.norm(p, axis=-1)
    assert t.has_normal[t.mask & (facing > 0.3)].all()
    assert angle[t.mask & (facing > 0.5)].max() < 1.0
    assert np.median(angle[t.has_normal]) < 0.5
    p = patch_targets(t, 8)
    assert abs(p.coverage.sum() * 64 - t.mask.sum()) < 1e-3
    covered = p.coverage == 1.0
    assert covered.sum() >= 4
    # A full patch's mean point is inside the sphere, close to its surface.
    r_patch = np.linalg.norm(p.xyz[covered] - centre, axis=1)
    assert np.all(r_patch <= radius + 1e-6) and np.all(r_patch > radius - 0.02)


def test_targets_refuse_a_grid_that_does_not_divide_the_image():
    depth, mask, intr, m, _, _ = sphere_view(h=30)
    with pytest.raises(ValueError, match="does not split"):
        patch_targets(pixel_targets(depth, mask, intr, m), 4)


# ---------------------------------------------------------------- order, jitter, schedule


def test_each_epoch_visits_every_view_once_in_a_seeded_order():
    n, b = 10, 4
    stream = np.concatenate([batch_indices(3, s, b, n) for s in range(5)])
    assert sorted(stream[:10]) == list(range(10)) and sorted(stream[10:20]) == list(range(10))
    assert np.array_equal(batch_indices(3, 2, b, n), batch_indices(3, 2, b, n))
    assert not np.array_equal(stream[:10], np.concatenate([batch_indices(4, s, b, n) for s in range(3)])[:10])


def test_jitter_is_seeded_and_off_at_zero():
    rgb = np.random.default_rng(0).integers(0, 256, (3, 8, 8, 3), dtype=np.uint8)
    a = jitter(rgb, Jitter(), np.random.default_rng([1, 2, 1]))
    assert np.array_equal(a, jitter(rgb, Jitter(), np.random.default_rng([1, 2, 1])))
    assert not np.array_equal(a, rgb)
    assert np.array_equal(jitter(rgb, Jitter(0.0, 0.0, 0.0, 0.0), np.random.default_rng(0)), rgb)


def test_on_white_whitens_the_background_of_the_picked_share_only():
    rng = np.random.default_rng(5)
    rgb = rng.integers(0, 255, (400, 6, 6, 3), dtype=np.uint8)
    mask = rng.uniform(size=(400, 6, 6)) < 0.5
    out = on_white(rgb, mask, 0.3, np.random.default_rng([1, 2, 2]))
    assert np.array_equal(out, on_white(rgb, mask, 0.3, np.random.default_rng([1, 2, 2])))
    assert np.array_equal(out[mask], rgb[mask])  # the object is never touched
    white = np.array([(out[i][~mask[i]] == 255).all() for i in range(400)])
    changed = np.array([not np.array_equal(out[i], rgb[i]) for i in range(400)])
    assert np.array_equal(white, changed) and 0.22 < white.mean() < 0.38  # a whole image or none, about 30%
    assert np.array_equal(on_white(rgb, mask, 0.0, np.random.default_rng(0)), rgb)
    assert (on_white(rgb, mask, 1.0, np.random.default_rng(0))[~mask] == 255).all()
    with pytest.raises(ValueError, match="white_background"):
        PretrainConfig(white_background=1.5)


def test_learning_rate_warms_up_then_decays_to_the_minimum():
    c = PretrainConfig(steps=100, warmup_steps=10, lr=1e-3, min_lr=1e-5)
    lrs = [learning_rate(c, s) for s in range(100)]
    assert lrs[9] == 1e-3 and lrs[0] == 1e-4
    assert all(a >= b for a, b in zip(lrs[9:], lrs[10:])) and abs(lrs[-1] - 1e-5) < 1e-6


# ---------------------------------------------------------------- on generated data


def small_model_config():
    base = tiny()
    return base.replace(encoder=dataclasses.replace(base.encoder, image_size=32, hidden_size=32, num_layers=2, num_heads=2, intermediate_size=64))


def generate(root: Path, seed: int) -> Path:
    binary = next((b for b in BINARIES if b.exists()), None)
    if binary is None:
        pytest.skip(f"no godeform binary at {', '.join(map(str, BINARIES))} (cargo build --release -p godeform-cli): these tests generate their dataset with it")
    args = ["dataset", "generate", str(root), "--shapes-per-category", "3", "--templates", "1", "--resolution", "32", "--views", "4", "--points", "256", "--seed", str(seed)]
    subprocess.run([str(binary), *args], check=True, capture_output=True)
    return root


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    """(training dataset, held-out dataset, model config JSON) at 32 px."""
    base = tmp_path_factory.mktemp("pretrain")
    model = base / "model.json"
    model.write_text(small_model_config().to_json())
    return generate(base / "train", 5), generate(base / "heldout", 6), model


@pytest.fixture
def one_thread():
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def test_views_hold_the_seen_categories_with_their_targets(data):
    import godeform

    root, _, _ = data
    v = Views(root, 4)
    manifest = json.loads((root / "manifest.json").read_text())
    shapes = [s for s in manifest["shapes"] if s["seen"] and s["role"] != "test"]
    assert len(v) == sum(4 if s["role"] == "template" else 1 for s in shapes)
    assert {i.category for i in v.info} == {"chair", "table", "airplane", "car", "cabinet", "bowl", "bottle"}
    assert v.rgb.shape == (len(v), 32, 32, 3) and v.xyz.shape == (len(v), 16, 3)
    assert v.mask.shape == (len(v), 32, 32) and v.mask.dtype == bool
    # Every patch with surface pixels has mask pixels (the targets' pixels are the mask's with depth).
    patch_has_mask = v.mask.reshape(len(v), 4, 8, 4, 8).any(axis=(2, 4)).reshape(len(v), 16)
    assert (patch_has_mask >= (v.coverage > 0)).all() and 0 < v.mask.mean() < 1
    np.testing.assert_allclose(np.linalg.norm(v.extent, axis=1), 1.0, atol=1e-4)
    np.testing.assert_allclose(np.linalg.norm(v.direction, axis=1), 1.0, atol=1e-5)
    # Patch means of points on the object lie in its bounding box (a convex set).
    covered = v.coverage > 0
    assert covered.sum() > len(v) * 2
    assert np.all(np.abs(v.xyz) <= v.extent[:, None] / 2 + 1e-3)
    assert np.all(v.depth[~covered] == 0) and np.all(v.xyz[~covered] == 0)
    # Back-projected pixels lie on the surface: near its sampled points.
    from godeform.pretrain.data import DEPTH_SCALE
    from PIL import Image

    folder = root / "shapes" / v.info[0].category / v.info[0].shape
    camera = json.loads((folder / "views" / "00" / "camera.json").read_text())
    depth = np.asarray(Image.open(folder / "views" / "00" / "depth.png")).astype(np.float32) / DEPTH_SCALE
    mask = np.asarray(Image.open(folder / "views" / "00" / "mask.png"))
    t = pixel_targets(depth, mask, [camera[k] for k in ("fx", "fy", "cx", "cy")], np.array(camera["world_from_camera"]))
    points = godeform.read_mesh(str(folder / "points.ply"))["vertices"]
    near = np.min(np.linalg.norm(t.xyz[t.mask][:, None] - points[None], axis=-1), axis=1)
    assert t.mask.sum() > 20 and np.median(near) < 0.05


def fixed_loss(model, c, views) -> float:
    mc = c.model_config()
    batch = make_batch(views, np.arange(len(views)), mc, shape_index(views))
    model.eval()
    with torch.no_grad():
        return float(total_loss(losses(model(batch.pixels), batch, c.tau, c.tau_target), c.loss))


def test_a_short_run_lowers_the_loss(data, tmp_path, one_thread):
    root, _, model = data
    c = PretrainConfig(model=str(model), steps=40, batch_size=8, warmup_steps=5, lr=2e-3, min_lr=1e-4)
    views = Views(root, 4)
    before = fixed_loss(build(c)[0], c, views)
    result = train(c, root, tmp_path / "run", quiet=True)
    assert result == {"step": 40, "done": True, "loss": result["loss"]}
    trained = trained_model(tmp_path / "run")
    after = fixed_loss(trained, c, views)
    assert after < 0.6 * before, (before, after)
    log = (tmp_path / "run" / "log.txt").read_text()
    assert "step 40/40" in log and "done: 40 steps" in log
    records = [json.loads(line) for line in (tmp_path / "run" / "log.jsonl").read_text().splitlines()]
    assert records[-1]["step"] == 40 and {"xyz", "normal", "contrast", "lr"} <= set(records[-1])
    assert (tmp_path / "run" / "export" / "encoder.safetensors").exists()


def trained_model(run):
    from godeform.pretrain.trainer import model_from_checkpoint

    return model_from_checkpoint(load_checkpoint(run))[0]


def test_resume_gives_the_uninterrupted_result(data, tmp_path, one_thread):
    root, _, model = data
    c = PretrainConfig(model=str(model), steps=6, batch_size=8, warmup_steps=2, lr=1e-3)
    train(c, root, tmp_path / "a", quiet=True)
    stopped = train(c, root, tmp_path / "b", quiet=True, stop_after=2)
    assert stopped["done"] is False and load_checkpoint(tmp_path / "b")["step"] == 2
    train(None, root, tmp_path / "b", quiet=True, resume=True, stop_after=2)
    assert main(["run", str(root), str(tmp_path / "b"), "--resume", "--log-every", "1"]) == 0
    a, b = load_checkpoint(tmp_path / "a"), load_checkpoint(tmp_path / "b")
    assert a["step"] == b["step"] == 6
    for k in a["model"]:
        assert torch.equal(a["model"][k], b["model"][k]), k
    for sa, sb in zip(a["optimizer"]["state"].values(), b["optimizer"]["state"].values()):
        assert all(torch.equal(sa[k], sb[k]) for k in sa)
    assert "resumed at step 4/6" in (tmp_path / "b" / "log.txt").read_text()
    # A folder with a run is not overwritten; a resume keeps the run's settings.
    with pytest.raises(CheckpointError, match="already holds a run"):
        train(c, root, tmp_path / "a", quiet=True)
    with pytest.raises(CheckpointError, match="differs"):
        train(dataclasses.replace(c, lr=5e-4), root, tmp_path / "a", quiet=True, resume=True)
    assert main(["run", str(root), str(tmp_path / "a"), "--resume", "--lr", "1e-4"]) == 2


def test_the_export_is_dinov3_for_transformers_and_the_network(data, tmp_path):
    import transformers
    from safetensors import safe_open

    from godeform.model.config import EncoderConfig

    from godeform.model import GODeformConfig

    _, _, model = data
    mc = GODeformConfig.from_json(model.read_text())
    torch.manual_seed(0)
    vit = ViT(mc.encoder).eval()
    with torch.no_grad():
        for p in vit.parameters():
            p.add_(0.05 * torch.randn_like(p))
    export_encoder(vit, tmp_path / "export", {"godeform.pretrained_steps": "7"})
    with safe_open(str(tmp_path / "export" / "encoder.safetensors"), "pt") as f:
        assert sorted(f.keys()) == sorted(vit.state_dict()) and f.metadata()["godeform.pretrained_steps"] == "7"
    hf_config = json.loads((tmp_path / "export" / "hf" / "config.json").read_text())
    assert dataclasses.replace(EncoderConfig.from_hf(hf_config, 32), mask_token=False) == mc.encoder
    hf = transformers.DINOv3ViTModel.from_pretrained(tmp_path / "export" / "hf").eval()
    x = torch.randn(2, 3, 32, 32)
    with torch.no_grad():
        ref = hf(pixel_values=x)
        tokens, global_token = vit(x)
    torch.testing.assert_close(tokens, ref.last_hidden_state[:, 1 + mc.encoder.num_register_tokens :], atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(global_token, ref.pooler_output, atol=1e-5, rtol=1e-5)
    for source in (tmp_path / "export" / "encoder.safetensors", tmp_path / "export", tmp_path / "export" / "hf"):
        network = GODeform(mc)
        load_encoder(network, source)
        for k, v in vit.state_dict().items():
            assert torch.equal(network.encoder.state_dict()[k], v), (source, k)
    wrong = GODeform(mc.replace(encoder=dataclasses.replace(mc.encoder, num_layers=1)))
    with pytest.raises(ValueError):
        load_encoder(wrong, tmp_path / "export" / "hf")


def test_the_tiny_encoder_export_has_the_networks_keys(tmp_path):
    vit = ViT(tiny().encoder)
    export_encoder(vit, tmp_path)
    network = GODeform(tiny())
    load_encoder(network, tmp_path / "encoder.safetensors")
    assert torch.equal(network.encoder.embeddings.register_tokens, vit.embeddings.register_tokens)


def test_deform_takes_the_exported_hf_folder(data, tmp_path):
    """The export through the user's DINOv3 code path: `godeform deform --backbone dinov3
    --backbone-weights hf/` equals the network carrying the same encoder weights."""
    import godeform
    from PIL import Image

    from godeform.model import GODeformConfig, save

    _, _, model = data
    binary = next((b for b in BINARIES if b.exists()), None)
    if binary is None:
        pytest.skip("no godeform binary")
    mc = GODeformConfig.from_json(model.read_text())
    torch.manual_seed(1)
    vit = ViT(mc.encoder)
    export_encoder(vit, tmp_path / "export")
    torch.manual_seed(2)
    network = GODeform(mc)
    with torch.no_grad():  # move every weight off its initial value
        for p in network.parameters():
            p.add_(0.02 * torch.randn_like(p))
    load_encoder(network, tmp_path / "export")
    save(network, tmp_path / "m.safetensors", tmp_path / "m.json")
    rng = np.random.default_rng(2)
    godeform.write_ply(str(tmp_path / "t.ply"), rng.normal(size=(mc.template.num_points, 3)).astype(np.float32) * 0.2)
    Image.fromarray(rng.integers(0, 256, (32, 32, 3), dtype=np.uint8)).save(tmp_path / "x.png")
    common = [str(binary), "deform", "--template", str(tmp_path / "t.ply"), "--image", str(tmp_path / "x.png"), "--mask", "none", "--weights", str(tmp_path / "m.safetensors"),
              "--config", str(tmp_path / "m.json"), "--device", "cpu"]
    own = subprocess.run([*common, "--out", str(tmp_path / "own.ply")], capture_output=True, text=True)
    assert own.returncode == 0, own.stderr
    hf = subprocess.run([*common, "--backbone", "dinov3", "--backbone-weights", str(tmp_path / "export" / "hf"), "--out", str(tmp_path / "hf.ply")], capture_output=True, text=True)
    assert hf.returncode == 0, hf.stderr
    own_points = godeform.read_mesh(str(tmp_path / "own.ply"))["vertices"]
    assert np.array_equal(own_points, godeform.read_mesh(str(tmp_path / "hf.ply"))["vertices"])
    # and another encoder's folder changes the result: the folder is what is used.
    torch.manual_seed(3)
    export_encoder(ViT(mc.encoder), tmp_path / "other")
    other = subprocess.run([*common, "--backbone", "dinov3", "--backbone-weights", str(tmp_path / "other" / "hf"), "--out", str(tmp_path / "other.ply")], capture_output=True, text=True)
    assert other.returncode == 0, other.stderr
    assert not np.array_equal(own_points, godeform.read_mesh(str(tmp_path / "other.ply"))["vertices"])


def test_the_check_reports_dense_errors_and_retrieval(data, tmp_path, one_thread, capsys):
    root, heldout, model = data
    c = PretrainConfig(model=str(model), steps=3, batch_size=8, warmup_steps=1)
    train(c, root, tmp_path / "run", quiet=True)
    r = evaluate(tmp_path / "run", heldout)
    manifest = json.loads((heldout / "manifest.json").read_text())
    assert r["views"] == sum(4 if s["role"] == "template" else 1 for s in manifest["shapes"] if s["seen"])
    d, t = r["dense"], r["retrieval"]
    assert d["patches"] > 0 and 0 < d["xyz_error_mean_baseline"] < 0.5 and np.isfinite(d["xyz_error"])
    assert abs(t["category_chance"] - 1 / 7) < 1e-6 and abs(t["primary_view_hit_chance"] - 0.25) < 1e-6
    assert t["primary_view_best_angle"] <= t["primary_view_angle"] and t["primary_view_best_angle"] <= t["primary_view_random_angle"]
    assert "retrieval_untrained" in r and "xyz error" in format_report(r)
    assert main(["evaluate", str(tmp_path / "run"), str(heldout), "--format", "json"]) == 0
    assert json.loads(capsys.readouterr().out)["step"] == 3
    assert main(["export", str(tmp_path / "run"), str(tmp_path / "out")]) == 0
    assert (tmp_path / "out" / "hf" / "model.safetensors").exists()
    assert main(["evaluate", str(tmp_path / "nothing"), str(heldout)]) == 2


def test_a_run_on_all_categories_can_start_from_an_export(data, tmp_path, one_thread):
    from godeform.pretrain.data import DataError, dataset_categories

    root, _, model = data
    first = ["run", str(root), str(tmp_path / "a"), "--model", str(model), "--steps", "2", "--batch-size", "4", "--warmup-steps", "1"]
    assert main(first) == 0
    export = tmp_path / "a" / "export"
    assert main(["run", str(root), str(tmp_path / "b"), "--model", str(model), "--steps", "1", "--batch-size", "4", "--warmup-steps", "1",
                 "--categories", "all", "--init", str(export)]) == 0
    stored = json.loads((tmp_path / "b" / "config.json").read_text())["pretrain"]
    categories = dataset_categories(root)
    assert tuple(stored["categories"]) == categories and len(categories) == 11 and stored["init"] == str(export.resolve())
    # The unseen categories' templates are in (their targets are all test targets).
    views = Views(root, 4, categories)
    assert {"mug", "teapot", "lotion_pump", "camera"} <= {i.category for i in views.info}
    assert all(i.role == "template" for i in views.info if i.category == "mug")
    # Built from the export, the encoder is the first run's, the heads the seeded ones.
    c = PretrainConfig.from_dict(stored)
    started, _ = build(c)
    exported = trained_model(tmp_path / "a")
    for k, v in exported.encoder.state_dict().items():
        assert torch.equal(started.encoder.state_dict()[k], v), k
    seeded = build(dataclasses.replace(c, init=""))[0]
    assert not torch.equal(seeded.encoder.state_dict()["embeddings.patch_embeddings.weight"], started.encoder.state_dict()["embeddings.patch_embeddings.weight"])
    assert all(torch.equal(a, b) for (k, a), b in zip(seeded.state_dict().items(), started.state_dict().values()) if not k.startswith("encoder."))
    # A category the dataset lacks is an error naming it.
    with pytest.raises(DataError, match="categories sofa"):
        Views(root, 4, ("chair", "sofa"))
    assert main(["run", str(root), str(tmp_path / "c"), "--model", str(model), "--steps", "1", "--categories", "chair,sofa"]) == 2


def test_the_pretraining_reads_datasets_with_the_trainers_rules(data, tmp_path):
    # One reader (godeform.dataset): a hostile manifest is refused here as in the trainer
    # and the Rust reader, before any path is built from its names.
    from godeform.dataset import DatasetError
    from godeform.pretrain.data import DataError, dataset_categories

    assert DataError is DatasetError
    root, _, _ = data
    hostile = tmp_path / "hostile"
    hostile.mkdir()
    manifest = json.loads((root / "manifest.json").read_text())
    manifest["shapes"][0]["id"] = "../../etc"
    (hostile / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(DatasetError, match=r"shapes\[0\]\.id '\.\./\.\./etc' contains a path separator"):
        Views(hostile, 4)
    with pytest.raises(DatasetError, match="plain file name"):
        dataset_categories(hostile)
    manifest["version"] = 7
    (hostile / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(DatasetError, match="version 7, expected 1"):
        Views(hostile, 4)


# ---------------------------------------------------------------- the part head


def test_part_shares_equal_a_per_patch_count():
    rng = np.random.default_rng(3)
    for h, grid, count in ((16, 4, 5), (24, 3, 2), (8, 8, 7)):
        classes = rng.integers(-1, count, size=(h, h))
        classes[: h // grid, : h // grid] = -1  # one patch without labels
        shares, weight = patch_part_shares(classes, count, grid)
        b = h // grid
        for p in range(grid * grid):
            block = classes[(p // grid) * b : (p // grid + 1) * b, (p % grid) * b : (p % grid + 1) * b].ravel()
            labelled = block[block >= 0]
            want = np.bincount(labelled, minlength=count) / max(len(labelled), 1)
            np.testing.assert_allclose(shares[p], want, atol=1e-6)
            assert weight[p] == pytest.approx(len(labelled) / block.size)
        assert weight[0] == 0 and np.all(shares[0] == 0)
    with pytest.raises(ValueError, match="does not split"):
        patch_part_shares(np.zeros((10, 10), dtype=np.int64), 2, 3)


def test_views_label_each_pixel_with_its_nearest_points_part(data, tmp_path):
    import shutil

    import godeform
    from godeform.pretrain.data import dataset_parts

    root, _, _ = data
    parts = dataset_parts(root, ("chair", "table"))
    assert parts == tuple(sorted(parts)) and {"chair/seat", "chair/leg", "table/top"} <= set(parts)
    assert not any(p.startswith(("car/", "bowl/")) for p in parts)
    v = Views(root, 4, ("chair", "table"), parts=parts)
    assert v.part.shape == (len(v), 16, len(parts))
    # Every object pixel of a labelled shape gets a class: the weight is the coverage.
    np.testing.assert_allclose(v.part_weight, v.coverage, atol=1e-6)
    covered = v.part_weight > 0
    np.testing.assert_allclose(v.part[covered].sum(-1), 1.0, atol=1e-5)
    assert np.all(v.part[~covered] == 0)
    # A chair's patches hold only chair classes.
    chair = np.array([i.category == "chair" for i in v.info])
    chair_classes = np.array([p.startswith("chair/") for p in parts])
    assert np.all(v.part[chair][..., ~chair_classes] == 0)
    # Against a brute-force nearest point on one view.
    info = v.info[0]
    folder = root / "shapes" / info.category / info.shape
    _, _, pixels, _ = Views._view(folder / "views" / "00", 4)
    mesh = godeform.read_mesh(str(folder / "points.ply"))
    names = json.loads((folder / "parts.json").read_text())
    labels = np.asarray(mesh["properties"]["part"])
    q = pixels.xyz[pixels.mask]
    nearest = np.argmin(((q[:, None] - mesh["vertices"][None]) ** 2).sum(-1), axis=1)
    want = np.full(pixels.mask.shape, -1)
    want[pixels.mask] = [parts.index(f"{info.category}/{names[labels[i]]}") for i in nearest]
    np.testing.assert_array_equal(v._pixel_parts(pixels, v._labelled_points(folder, info.category)), want)
    np.testing.assert_allclose(v.part[0], patch_part_shares(want, len(parts), 4)[0], atol=1e-6)
    # A shape with one part name (an imported mesh's) has no part weight.
    copy = tmp_path / "copy"
    shutil.copytree(root, copy)
    for f in (copy / "shapes" / "chair").glob("*/parts.json"):
        f.write_text('["mesh"]')
    u = Views(copy, 4, ("chair", "table"), parts=parts)
    chair = np.array([i.category == "chair" for i in u.info])
    assert np.all(u.part_weight[chair] == 0) and np.all(u.part_weight[~chair] == v.part_weight[~chair])


def test_the_part_loss_is_the_weighted_cross_entropy(data):
    from godeform.pretrain.heads import part_loss

    root, _, model = data
    from godeform.pretrain.data import dataset_parts

    parts = dataset_parts(root, ("chair", "table"))
    c = PretrainConfig(model=str(model), categories=("chair", "table"), parts=parts)
    views = Views(root, 4, c.categories, parts=parts)
    net = build(c)[0].eval()
    batch = make_batch(views, np.arange(len(views)), c.model_config(), shape_index(views))
    with torch.no_grad():
        out = net(batch.pixels)
    logp = torch.log_softmax(out["part_logits"].double(), -1).numpy()
    ce = -(views.part * logp).sum(-1)
    want = (ce * views.part_weight).sum() / views.part_weight.sum()
    assert float(part_loss(out, batch)) == pytest.approx(want, rel=1e-5)
    # Without a part head the term is 0 and the other terms are unchanged.
    plain = build(dataclasses.replace(c, parts=()))[0].eval()
    with torch.no_grad():
        terms = losses(plain(batch.pixels), batch, c.tau, c.tau_target)
    assert float(terms["part"]) == 0.0 and "part_logits" not in plain(batch.pixels)


def test_a_run_with_parts_learns_them_resumes_and_reports_them(data, tmp_path, one_thread, capsys):
    root, heldout, model = data
    args = ["--model", str(model), "--batch-size", "8", "--warmup-steps", "2", "--lr", "2e-3", "--categories", "chair,table", "--parts"]
    assert main(["run", str(root), str(tmp_path / "a"), "--steps", "30", *args]) == 0
    stored = PretrainConfig.from_dict(json.loads((tmp_path / "a" / "config.json").read_text())["pretrain"])
    assert "chair/seat" in stored.parts
    records = [json.loads(line) for line in (tmp_path / "a" / "log.jsonl").read_text().splitlines()]
    assert records[-1]["part"] < 0.8 * records[0]["part"], (records[0]["part"], records[-1]["part"])
    # Stopped and resumed, the part head comes back bit for bit.
    assert main(["run", str(root), str(tmp_path / "b"), "--steps", "30", "--stop-after", "10", *args]) == 0
    assert main(["run", str(root), str(tmp_path / "b"), "--resume"]) == 0
    a, b = load_checkpoint(tmp_path / "a"), load_checkpoint(tmp_path / "b")
    assert any(k.startswith("part_head.") for k in a["model"])
    assert all(torch.equal(a["model"][k], b["model"][k]) for k in a["model"])
    r = evaluate(tmp_path / "a", heldout)
    q = r["parts"]
    assert q["patches"] > 0 and 0 <= q["part_accuracy"] <= 1 and 0 < q["part_accuracy_category_majority"] < 1
    assert "part accuracy" in format_report(r)
    # A dataset without part labels cannot take --parts.
    copy = tmp_path / "unlabelled"
    import shutil

    shutil.copytree(root, copy)
    for f in copy.glob("shapes/*/*/parts.json"):
        f.unlink()
    assert main(["run", str(copy), str(tmp_path / "c"), "--steps", "1", *args]) == 2
    assert "no shape of the trained categories has part labels" in capsys.readouterr().err
