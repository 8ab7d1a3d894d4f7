"""The Rust inference (godeform-gpu, through ``godeform._native.Model``) against the
PyTorch reference on the same random weights: template preparation, the condition and
the deformation, within 1e-4 of the reference's magnitude on the CPU backend and 1e-3 on
wgpu (lavapipe in CI, where ``GODEFORM_REQUIRE_GPU=1`` makes a missing adapter a failure).
"""

import os

import numpy as np
import pytest
import torch

from godeform import _native
from godeform.model import GODeform, paper, save, tiny

from test_model import small_encoder, synthetic


def randomised(config, seed):
    """The network with every parameter perturbed (norms near 1, biases nonzero), eval mode."""
    torch.manual_seed(seed)
    model = GODeform(config).eval()
    g = torch.Generator().manual_seed(seed + 1)
    with torch.no_grad():
        for name, p in model.named_parameters():
            noise = torch.randn(p.shape, generator=g)
            p.add_(0.05 * noise if p.dim() > 1 else 0.2 * noise)
    return model


def arr(t):
    """A C-contiguous float32 (or index/bool) numpy copy of a tensor slice."""
    return np.ascontiguousarray(t.numpy())


def close(what, got, want, tol):
    got, want = np.asarray(got, np.float64), np.asarray(want, np.float64)
    assert got.shape == want.shape, f"{what}: {got.shape} vs {want.shape}"
    scale = np.abs(want).max()
    worst = np.abs(got - want).max()
    assert worst <= tol * scale, f"{what}: worst error {worst:.3g} at scale {scale:.3g}"


def rust_model(model, tmp_path, device):
    weights, config = tmp_path / "model.safetensors", tmp_path / "config.json"
    save(model, weights, config)
    try:
        return _native.Model(str(weights), str(config), device)
    except OSError as e:
        if device == "gpu" and os.environ.get("GODEFORM_REQUIRE_GPU") != "1":
            pytest.skip(f"no wgpu adapter: {e}")
        raise


def check(config, tmp_path, device, tol, batch=2, seed=0):
    model = randomised(config, seed)
    points, views, target = synthetic(config, batch=batch, seed=seed)
    rust = rust_model(model, tmp_path, device)
    # With part labels: template 0 labelled with random rows (unknown among them), the
    # others without (None on the Rust side, row 0 everywhere on the PyTorch side).
    rows = [None] * batch
    if config.part_labels:
        g = torch.Generator().manual_seed(seed + 2)
        rows[0] = torch.randint(0, len(config.part_labels) + 1, (points.shape[1],), generator=g)
    with torch.no_grad():
        prepared = model.prepare_template(points, views)
        if config.part_labels:
            prepared.parts = torch.stack([torch.zeros(points.shape[1], dtype=torch.long) if r is None else r for r in rows])
        tokens, global_token = model.encode(target)
        cond = model.condition(prepared, tokens, global_token)
        out1 = model(prepared, tokens, global_token, steps=1)
        x1 = points + 0.5 * model.velocity(points, torch.zeros(batch), cond)
        v1 = model.velocity(x1, torch.full((batch,), 0.5), cond)
    r_tokens, r_global = rust.encode(arr(target))
    close("patch tokens", r_tokens, tokens, tol)
    close("global tokens", r_global, global_token, tol)
    templates = []
    for b in range(batch):
        t = rust.prepare_template(arr(points[b]), arr(views.pixels[b]), arr(views.intrinsics[b]),
                                  arr(views.world_from_camera[b]), arr(views.depth[b]))
        assert np.array_equal(t.visible_mask, arr(prepared.visible_mask[b]))
        assert np.array_equal(t.visible_index, arr(prepared.visible_index[b]))
        close("lifted features", t.visible_features, prepared.visible_features[b], tol)
        close("view global tokens", t.global_tokens, prepared.global_tokens[b], tol)
        with torch.no_grad():
            geometry = model.geometry(points[b : b + 1])[0]
        close("kept geometric features", t.geometry, geometry, tol)
        templates.append(t)
    # Downstream stages start from the reference's encoder outputs, so that each stage's
    # tolerance is its own.
    exact = [_native.PreparedTemplate(arr(points[b]), arr(views.world_from_camera[b]),
                                      arr(prepared.global_tokens[b]), arr(prepared.visible_index[b]),
                                      arr(prepared.visible_mask[b]), arr(prepared.visible_features[b]),
                                      None if rows[b] is None else arr(rows[b]))
             for b in range(batch)]
    for t, r in zip(exact, rows):
        assert (t.parts is None) if r is None else np.array_equal(t.parts, arr(r))
    assert all(t.geometry is None for t in exact)  # computed in each call below
    r_cond = rust.condition(exact, arr(tokens), arr(global_token))
    close("condition", r_cond, cond, tol)
    # The velocity at moved points (the second Euler step's input). Whole multi-step runs
    # are not compared: a last-bit difference in x can move a point across a grid cell
    # of the backbone's voxelisation, and then the two sides rightly differ.
    close("velocity at the half-step points", rust.velocity(arr(x1), np.full(batch, 0.5, np.float32), arr(cond)), v1, tol)
    d1 = out1 - points
    close("deformation, 1 step", rust.deform(exact, arr(tokens), arr(global_token)) - arr(points), d1, tol)
    # Rust's own Euler steps compose its velocities (from its own condition).
    half = arr(points) + 0.5 * rust.velocity(arr(points), np.zeros(batch, np.float32), r_cond)
    two = half + 0.5 * rust.velocity(np.ascontiguousarray(half, np.float32), np.full(batch, 0.5, np.float32), r_cond)
    close("2 Euler steps", rust.deform(exact, arr(tokens), arr(global_token), steps=2), two, 1e-6)
    # End to end from Rust's own template preparation and target encoding (labelled
    # templates compared only through the arrays above: Rust's preparation has no labels).
    if not config.part_labels:
        close("end to end", rust.deform(templates, r_tokens, r_global) - arr(points), d1, 10 * tol)
    return model, rust


def test_tiny_config_matches_pytorch_on_the_cpu(tmp_path):
    check(tiny(), tmp_path, "cpu", 1e-4)


@pytest.mark.slow
@pytest.mark.parametrize("labels", [(), ("seat", "back", "leg")])
def test_tiny_config_with_a_small_encoder_matches_pytorch_on_wgpu(tmp_path, labels):
    # Lavapipe runs the kernels on the CPU at under 1 GFLOP/s: the full tiny encoder
    # would take a minute here, and it is the same code path.
    check(small_encoder(tiny()).replace(part_labels=labels), tmp_path, "gpu", 1e-3)


def test_part_labels_match_pytorch_on_the_cpu(tmp_path):
    """The part-label input (step 7b) on the CPU backend; the labels change the condition
    (so the comparison above tests them) and a row past the vocabulary is refused."""
    config = small_encoder(tiny()).replace(part_labels=("seat", "back", "leg"))
    model, rust = check(config, tmp_path, "cpu", 1e-4)
    points, views, target = synthetic(config, batch=1, seed=4)
    with torch.no_grad():
        prepared = model.prepare_template(points, views)
        tokens, global_token = model.encode(target)
        plain = model.condition(prepared, tokens, global_token)
        prepared.parts = torch.randint(1, 4, (1, points.shape[1]))
        assert not torch.allclose(plain, model.condition(prepared, tokens, global_token), atol=1e-4)
    fields = [arr(points[0]), arr(views.world_from_camera[0]), arr(prepared.global_tokens[0]), arr(prepared.visible_index[0]),
              arr(prepared.visible_mask[0]), arr(prepared.visible_features[0])]
    beyond = _native.PreparedTemplate(*fields, np.full(points.shape[1], 4, np.int64))
    with pytest.raises(ValueError, match="parts holds row 4"):
        rust.condition([beyond], arr(tokens), arr(global_token))
    with pytest.raises(ValueError, match="parts holds 3 rows"):
        _native.PreparedTemplate(*fields, np.zeros(3, np.int64))
    # Named points prepared by Rust: rows by the vocabulary, unknown names 0; one name
    # for every point is no labels.
    n = config.template.num_points
    cloud = np.ascontiguousarray(arr(points[0]))
    names = [("seat", "leg", "lamp")[i % 3] for i in range(n)]
    assert rust.prepare_points(cloud, None, names).parts.tolist() == [(1, 3, 0)[i % 3] for i in range(n)]
    assert rust.prepare_points(cloud, None, ["seat"] * n).parts is None
    assert rust.prepare_points(cloud).parts is None
    with pytest.raises(ValueError, match="1 part names for"):
        rust.prepare_points(cloud, None, ["seat"])


def test_paper_config_with_a_small_encoder_matches_pytorch_on_the_cpu(tmp_path):
    check(small_encoder(paper()), tmp_path, "cpu", 1e-4, batch=1)


def test_loading_errors_name_the_key(tmp_path):
    model = randomised(tiny(), 0)
    weights, config = tmp_path / "model.safetensors", tmp_path / "config.json"
    save(model, weights, config)
    from safetensors.torch import load_file, save_file
    state = load_file(str(weights))
    del state["aggregation.cross.norm_context.weight"]
    save_file(state, str(tmp_path / "missing.safetensors"))
    with pytest.raises(ValueError, match="missing tensor aggregation.cross.norm_context.weight"):
        _native.Model(str(tmp_path / "missing.safetensors"), str(config))
    state = load_file(str(weights))
    state["extra.weight"] = torch.zeros(2)
    save_file(state, str(tmp_path / "extra.safetensors"))
    with pytest.raises(ValueError, match="unexpected tensor extra.weight"):
        _native.Model(str(tmp_path / "extra.safetensors"), str(config))
    text = config.read_text().replace('"tau": 0.1', '"tau": -1.0')
    (tmp_path / "bad.json").write_text(text)
    with pytest.raises(ValueError, match="propagation.tau: must be positive"):
        _native.Model(str(weights), str(tmp_path / "bad.json"))


@pytest.mark.parametrize("method", ["dinov3", "dinov2"])
def test_preprocessing_matches_the_reference(tmp_path, method):
    import dataclasses

    from godeform.model import preprocess
    from godeform.model.config import IMAGENET_MEAN, IMAGENET_STD, PreprocessConfig

    config = small_encoder(tiny())
    if method == "dinov2":
        encoder = dataclasses.replace(config.encoder, kind="dinov2", num_register_tokens=0, rope_theta=0.0,
                                      position_grid=4, key_bias=True)
        config = config.replace(encoder=encoder, preprocess=PreprocessConfig(
            method="dinov2", shortest_edge=72, rescale_factor=1 / 255, image_mean=IMAGENET_MEAN, image_std=IMAGENET_STD))
    rust = rust_model(randomised(config, 0), tmp_path, "cpu")
    rng = np.random.default_rng(0)
    for h, w in [(64, 64), (50, 90), (120, 70), (64, 200), (31, 33)]:
        image = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
        want = preprocess(image, config.encoder, config.preprocess)[0].numpy()
        close(f"{method} {h}x{w}", rust.preprocess(image), want, 1e-5)


def test_shipped_preset_configs_are_the_presets():
    from pathlib import Path

    from godeform.model.config import GODeformConfig

    here = Path(__file__).resolve().parents[2] / "assets" / "configs"
    for preset in (paper, tiny):
        text = (here / f"{preset.__name__}.json").read_text()
        assert GODeformConfig.from_json(text) == preset(), f"assets/configs/{preset.__name__}.json is stale: run assets/configs/make.py"


@pytest.mark.skipif(os.environ.get("GODEFORM_SLOW") != "1", reason="full-size paper network: minutes on 2 cores; GODEFORM_SLOW=1 runs it")
def test_full_paper_config_matches_pytorch_on_the_cpu(tmp_path):
    check(paper(), tmp_path, "cpu", 1e-4, batch=1)
