"""The trainer (godeform.train): data and cache, the objective's terms, the EMD
correspondence, the schedule, resume = straight run, DDP on two CPU processes, the
ablation switches, export and the command line.

Runs on a dataset generated here by ``godeform dataset generate`` (``$GODEFORM_BIN``, else
``target/release/godeform``, else ``target/debug/godeform``, which ``cargo test`` builds)
at the smallest sizes (32 px, 2 views, 256 points) with a network shrunk to match;
skipped with a message when no binary has been built. Torch runs on one thread in these tests:
with the two cores busy (a compiler next door) two OpenMP threads on tiny ops were 100x
slower than one.
"""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from scipy.optimize import linear_sum_assignment

from godeform.model import GODeform, load, tiny
from godeform.model.network import VIEW_FIELDS
from godeform.model.export import WeightsError
from godeform.model.config import AblationConfig, GODeformConfig, StreamConfig, TemplateConfig, TimeConfig
from godeform.train import (
    Batch,
    CheckpointError,
    Dataset,
    DatasetError,
    FeatureCache,
    Objective,
    OptimConfig,
    LossWeights,
    PairPlan,
    SilhouetteConfig,
    TrainConfig,
    correspondence,
    lr_factor,
    model_config,
    paper_recipe,
    train,
)
from godeform.train.__main__ import main
from godeform.train.objective import template_graph
from godeform.train.silhouette import TargetSilhouettes, soft_silhouette, squared_difference_loss

ROOT = Path(__file__).resolve().parents[2]
BINARIES = [Path(p) for p in (os.environ.get("GODEFORM_BIN"),) if p] + [ROOT / "target" / build / "godeform" for build in ("release", "debug")]
ABLATIONS = ["view_aggregation", "multi_view_template", "primary_view_selection", "primary_view_query", "pose_embedding", "pose_aware_fusion", "propagation", "relational_alignment"]


def small_model() -> GODeformConfig:
    """The tiny network shrunk to what the 32 px / 2 view / 256 point dataset needs."""
    b = tiny()
    return b.replace(
        name="test",
        encoder=dataclasses.replace(b.encoder, image_size=32, patch_size=8, hidden_size=32, num_layers=1, num_heads=2, intermediate_size=64),
        template=TemplateConfig(num_points=256, num_views=2, num_visible=64, depth_tolerance=0.02, views_appearance="plain"),
        stream=StreamConfig(width=32, heads=2, mlp_ratio=2, aggregation_layers=1, alignment_layers=1),
        geometry=dataclasses.replace(b.geometry, num_groups=16, group_size=16, pointnet_widths=(16, 32, 32), width=32, depth=1, heads=2, mlp_ratio=2, pos_hidden=16, out_dim=16),
        time=TimeConfig(frequency_dim=16, max_period=10000.0, scale=1000.0, width=16),
        backbone=dataclasses.replace(
            b.backbone,
            enc_channels=(16, 32),
            enc_depths=(1, 1),
            enc_heads=(2, 2),
            enc_patch_size=(64, 64),
            dec_channels=(16,),
            dec_depths=(1,),
            dec_heads=(2,),
            dec_patch_size=(64,),
            head_hidden=16,
        ),
    )


@pytest.fixture(autouse=True)
def one_thread():
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    binary = next((b for b in BINARIES if b.exists()), None)
    if binary is None:
        pytest.skip(f"no godeform binary at {', '.join(map(str, BINARIES))} (cargo build --release -p godeform-cli): the trainer tests generate their dataset with it")
    root = tmp_path_factory.mktemp("train") / "dataset"
    args = ["dataset", "generate", str(root), "--shapes-per-category", "4", "--templates", "2", "--resolution", "32", "--views", "2", "--points", "256", "--seed", "3"]
    subprocess.run([str(binary), *args], check=True, capture_output=True)
    (root.parent / "model.json").write_text(small_model().to_json())
    return root


def config_for(dataset: Path, cache: Path, **changes) -> TrainConfig:
    optim = OptimConfig(batch_size=4, steps=4, lr=1e-3)
    base = TrainConfig(model=str(dataset.parent / "model.json"), cache_dir=str(cache), optim=optim)
    base = base.replace(silhouette=dataclasses.replace(base.silhouette, resolution=32))
    return base.replace(**changes)


def batch_for(model: GODeform, config: TrainConfig, ds: Dataset, cache: FeatureCache, pairs, t) -> Batch:
    """A training batch assembled the way the trainer does it."""
    import godeform

    template, intrinsics = cache.template([p[1] for p in pairs])
    target = cache.target([p[0] for p in pairs])
    x1 = torch.stack([p[torch.from_numpy(correspondence(x0.numpy(), p.numpy()))] for x0, p in zip(template.points, target["points"])])
    graphs = [template_graph(x0.numpy(), config) for x0 in template.points]
    if config.silhouette.needs_template_masks(config.loss):
        target["template_masks"] = TargetSilhouettes(ds, config.silhouette.resolution)([p[0] for p in pairs], intrinsics, template.world_from_camera, target["mask"].shape[-1])
    return Batch(template, intrinsics, target, x1, t, graphs)


def setup(dataset, tmp_path, **changes):
    config = config_for(dataset, tmp_path / "cache", **changes)
    torch.manual_seed(config.seed)
    model = GODeform(model_config(config))
    ds = Dataset(dataset, model.config)
    cache = FeatureCache(config.cache_dir, model, ds)
    plan = PairPlan(ds, config.seed, config.optim.batch_size)
    return config, model, ds, cache, plan


# ---------------------------------------------------------------- geometry pieces


def test_emd_correspondence_is_the_linear_sum_assignment(rng):
    a = rng.normal(size=(60, 3)).astype(np.float32)
    b = (rng.normal(size=(60, 3)) + 0.3).astype(np.float32)
    phi = correspondence(a, b)
    assert sorted(phi.tolist()) == list(range(60))
    cost = np.linalg.norm(a[:, None].astype(np.float64) - b[None].astype(np.float64), axis=-1)
    rows, cols = linear_sum_assignment(cost)
    assert np.array_equal(phi[rows], cols)


def test_soft_silhouette_of_one_point():
    e = torch.eye(4)
    e[2, 3] = -2.0  # camera at z = -2 looking along +z at the origin
    image = soft_silhouette(torch.zeros(1, 1, 3), torch.tensor([[[10.0, 10.0, 8.0, 8.0]]]), e[None, None], 16, 1.0, 0.9)
    assert image.shape == (1, 1, 16, 16)
    # the point lands on the corner between pixels (7, 7) and (8, 8): four equal pixels
    torch.testing.assert_close(image[0, 0, 7:9, 7:9], torch.full((2, 2), 0.9 * float(np.exp(-0.25))))
    assert image[0, 0, 0, 0] == 0 and image[0, 0, 12, 12] == 0
    p = torch.tensor([[[0.05, 0.02, 0.0]]], requires_grad=True)
    soft_silhouette(p, torch.tensor([[[10.0, 10.0, 8.0, 8.0]]]), e[None, None], 16, 1.0, 0.9)[0, 0, 7, 7].backward()
    assert p.grad[0, 0, 0] < 0 and p.grad[0, 0, 1] < 0  # moving away from pixel (7, 7) lowers it


def test_the_papers_silhouette_loss_is_the_squared_difference_summed_over_views_and_pixels(rng):
    pred, ref = (torch.from_numpy(rng.uniform(size=(2, 3, 5, 4))) for _ in range(2))
    want = np.mean([sum((pred[b, k, i, j] - ref[b, k, i, j]).item() ** 2 for k in range(3) for i in range(5) for j in range(4)) for b in range(2)])
    assert squared_difference_loss(pred, ref).item() == pytest.approx(want, rel=1e-12)
    assert squared_difference_loss(ref, ref).item() == 0
    # without the paper's sums (the tiny preset): the same per view and pixel
    assert squared_difference_loss(pred, ref, sums=False).item() == pytest.approx(want / (3 * 5 * 4), rel=1e-12)


def test_target_silhouettes_in_the_template_views_are_its_mesh_rendered_there(dataset, tmp_path):
    """L_sil's reference in the K template views: the target's mesh rendered in each
    camera, which for a template's own mesh are its stored masks; and the objective's term
    is the transcription sum_k |sil_k(T) - mask_k|^2, batch mean."""
    import godeform

    config, model, ds, cache, plan = setup(dataset, tmp_path, sums=True, silhouette=SilhouetteConfig(views="template", reference="mask", compare="l2", resolution=32))
    template_id = next(iter(ds.templates_by_category().values()))[0]
    entry, intrinsics = cache.template([template_id])
    stored = np.stack([ds.view(template_id, k).mask > 127 for k in range(ds.config.template.num_views)])
    masks = TargetSilhouettes(ds, 32)([template_id], intrinsics, entry.world_from_camera, stored.shape[-1])
    assert masks.shape == (1, *stored.shape) and np.array_equal(masks[0].numpy() > 0, stored)
    _, pairs, t = plan.batch(0)
    batch = batch_for(model, config, ds, cache, pairs, t)
    prediction = batch.template.points + 0.01
    got = Objective(model, config).silhouette(prediction, batch)
    s = config.silhouette
    want = 0.0
    for b, (target, _) in enumerate(pairs):
        vertices, faces = ds.mesh(target)
        for k in range(batch.template.world_from_camera.shape[1]):
            kk = batch.template_intrinsics[b, k] * (32 / batch.target["mask"].shape[-1])
            e = batch.template.world_from_camera[b, k]
            ref = godeform.render_masks(vertices, faces, kk[None].numpy().astype(np.float32), e[None].numpy().astype(np.float32), 32, 32)[0]
            sil = soft_silhouette(prediction[b : b + 1], kk[None, None], e[None, None], 32, s.sigma, s.opacity)[0, 0]
            want += float(((sil - torch.from_numpy(ref).float()) ** 2).sum())
    assert got.item() == pytest.approx(want / len(pairs), rel=1e-5)
    # the tiny preset's means: the same divided by the views and pixels
    views = batch.template.world_from_camera.shape[1]
    mean = Objective(model, dataclasses.replace(config, sums=False)).silhouette(prediction, batch)
    assert mean.item() == pytest.approx(want / len(pairs) / (views * 32 * 32), rel=1e-5)


def test_the_papers_regularisers_are_sums_on_cotangent_weights(dataset, tmp_path):
    """With ``sums`` and ``graph`` cotangent, CD, Laplacian and ARAP are the paper's sums,
    checked against a float64 transcription: brute-force nearest neighbours, the
    point-cloud Laplacian's weights taken from robust_laplacian directly, rotations by SVD."""
    import robust_laplacian

    changes = dict(graph="cotangent", graph_neighbors=12, sums=True, loss=LossWeights(silhouette=0.0))
    model, objective, batch = terms_of(dataset, tmp_path, **changes)
    _, terms = objective(batch)
    x0 = batch.template.points
    with torch.no_grad():
        c = model.condition(batch.template, batch.target["tokens"], batch.target["global_token"])
        prediction = (x0 + model.velocity(x0, torch.zeros(x0.shape[0]), c)).double().numpy()
    rest, target = x0.double().numpy(), batch.target["points"].double().numpy()
    cd, lap, arap = [], [], []
    for T, S, P in zip(prediction, rest, target):
        d2 = ((T[:, None] - P[None]) ** 2).sum(-1)
        cd.append(d2.min(1).sum() + d2.min(0).sum())
        L, _ = robust_laplacian.point_cloud_laplacian(S.astype(np.float32).astype(np.float64), n_neighbors=12)
        W = -L.toarray()
        np.fill_diagonal(W, 0.0)
        delta = lambda X: W.sum(1)[:, None] * X - W @ X  # noqa: E731
        lap.append(((delta(T) - delta(S)) ** 2).sum())
        energy = 0.0
        for i in range(len(S)):
            js = np.nonzero(W[i])[0]
            e, e2, w = S[i] - S[js], T[i] - T[js], W[i, js]
            U, _, Vt = np.linalg.svd((w[:, None, None] * e[:, :, None] * e2[:, None, :]).sum(0))
            R = Vt.T @ U.T
            if np.linalg.det(R) < 0:
                U[:, -1] *= -1
                R = Vt.T @ U.T
            energy += (w * ((e2 - e @ R.T) ** 2).sum(1)).sum()
        arap.append(energy)
    assert terms["chamfer"].item() == pytest.approx(np.mean(cd), rel=1e-4)
    assert terms["laplacian"].item() == pytest.approx(np.mean(lap), rel=1e-3)
    assert terms["arap"].item() == pytest.approx(np.mean(arap), rel=1e-3)
    means = terms_of(dataset, tmp_path / "means", **(changes | dict(sums=False)))
    _, mean_terms = means[1](means[2])
    n = x0.shape[1]
    assert mean_terms["laplacian"].item() == pytest.approx(terms["laplacian"].item() / n, rel=1e-5)


def test_the_paper_recipe_file_is_the_recipe():
    text = (Path(__file__).resolve().parents[2] / "assets/configs/train-paper.json").read_text()
    recipe = paper_recipe()
    assert TrainConfig.from_json(text) == recipe, "assets/configs/train-paper.json is stale: run assets/configs/make.py"
    assert (recipe.model, recipe.graph, recipe.sums, recipe.optim.lr, recipe.optim.anneal_from) == ("paper", "cotangent", True, 1e-5, 0.5)
    assert (recipe.silhouette.views, recipe.silhouette.reference, recipe.silhouette.compare) == ("template", "mask", "l2")
    w = recipe.loss
    assert (w.flow_matching, w.chamfer, w.laplacian, w.arap, w.regularization, w.silhouette) == (1, 100, 1, 1, 1, 5)


def test_lr_schedule_is_constant_then_cosine():
    o = OptimConfig(lr=1e-3, steps=100, anneal_from=0.5, min_lr=1e-4)
    assert [lr_factor(s, o) for s in (0, 25, 49, 50)] == [1.0, 1.0, 1.0, 1.0]
    assert lr_factor(75, o) == pytest.approx(0.1 + 0.9 * 0.5)
    assert lr_factor(100, o) == pytest.approx(0.1)
    assert all(lr_factor(s, o) >= lr_factor(s + 1, o) for s in range(100))


# ---------------------------------------------------------------- config


def test_train_config_json_round_trip_and_strictness():
    config = TrainConfig().replace(flow_matching=False, ablation=AblationConfig(propagation=False))
    assert TrainConfig.from_json(config.to_json()) == config
    assert TrainConfig.from_json('{"optim": {"lr": 0.01}}').optim == OptimConfig(lr=0.01)
    with pytest.raises(ValueError, match="unknown field 'optim.learning_rate'"):
        TrainConfig.from_json('{"optim": {"learning_rate": 0.01}}')
    with pytest.raises(ValueError, match="loss.chamfer: expected float"):
        TrainConfig.from_json('{"loss": {"chamfer": "100"}}')
    with pytest.raises(ValueError, match="silhouette.reference"):
        TrainConfig.from_json('{"silhouette": {"reference": "depth"}}')
    with pytest.raises(ValueError, match="silhouette.compare"):
        TrainConfig.from_json('{"silhouette": {"compare": "l1"}}')


def test_the_full_network_config_is_unchanged_by_the_switches():
    assert "ablation" not in json.loads(tiny().to_json())
    ablated = tiny().replace(ablation=AblationConfig(pose_embedding=False))
    assert GODeformConfig.from_json(ablated.to_json()) == ablated
    assert json.loads(ablated.to_json())["ablation"]["pose_embedding"] is False
    with pytest.raises(ValueError, match="ablation.propagation: expected bool"):
        GODeformConfig.from_json(json.dumps(json.loads(tiny().to_json()) | {"ablation": {"propagation": 0}}))


# ---------------------------------------------------------------- data, cache, objective


def test_nearest_pairs_take_the_brute_force_nearest_template(dataset):
    ds = Dataset(dataset, small_model())
    random_plan, mixed, nearest = (PairPlan(ds, 7, 4, p) for p in (0.0, 0.5, 1.0))

    def chamfer(a, b):
        d = ((a[:, None].astype(np.float64) - b[None]) ** 2).sum(-1)
        return 0.5 * (d.min(1).mean() + d.min(0).mean())

    for target in nearest.targets:
        choices = nearest.templates[nearest.categories[target]]
        cds = [chamfer(ds.points(target), ds.points(c)) for c in choices]
        assert nearest.nearest_template[target] == choices[int(np.argmin(cds))]
    for e in range(3):
        plain, half, all_near = random_plan.epoch(e), mixed.epoch(e), nearest.epoch(e)
        assert [p[0] for p in plain] == [p[0] for p in half] == [p[0] for p in all_near]  # the same target order
        assert all(t == nearest.nearest_template[g] for g, t in all_near)
        assert all(h in (p, n) for h, p, n in zip(half, plain, all_near))  # each pair is the random or the nearest one
    # The coin picks the nearest template in about half the pairs (where the two differ).
    differ = [(h, p) for e in range(40) for h, p, n in zip(mixed.epoch(e), random_plan.epoch(e), nearest.epoch(e)) if p != n]
    share = np.mean([h != p for h, p in differ])
    assert len(differ) > 100 and 0.35 < share < 0.65, (len(differ), share)
    with pytest.raises(ValueError, match="nearest"):
        PairPlan(ds, 7, 4, 1.5)


def test_dataset_errors_name_the_file(dataset, tmp_path):
    with pytest.raises(DatasetError, match=r"manifest.json: the dataset has 2 views per template, the model config's template.num_views is 8"):
        Dataset(dataset, tiny())
    copy = tmp_path / "copy"
    shutil.copytree(dataset, copy, ignore=shutil.ignore_patterns("dense.ply", "mesh.ply"))
    ds = Dataset(copy, small_model())
    id = ds.ids("template")[0]
    from PIL import Image

    rgb = ds.view_files(id, 1)["rgb"]
    Image.new("RGB", (16, 16)).save(rgb)
    with pytest.raises(DatasetError, match=rf"{rgb}: 16 x 16 pixels, .*camera.json says 32 x 32"):
        ds.template_views(id)
    camera = ds.view_files(id, 0)["camera"]
    camera.write_text("{}")
    with pytest.raises(DatasetError, match=rf"{camera}: needs fx"):
        ds.view(id, 0)
    with pytest.raises(DatasetError, match="manifest.json: missing"):
        Dataset(tmp_path / "nowhere", small_model())
    # The dataset's template views are plain (appearance random); a parts config is refused.
    parts = small_model().replace(template=dataclasses.replace(small_model().template, views_appearance="parts"))
    with pytest.raises(DatasetError, match=r"appearance is 'random', so its template views are 'plain'; .*views_appearance is 'parts'"):
        Dataset(copy, parts)
    # Hostile names in the manifest are refused, naming the entry.
    manifest = copy / "manifest.json"
    text = manifest.read_text()
    data = json.loads(text)
    for field, value, why in [("id", "../../escaped", "path separator"), ("category", ".hidden", "starts with a dot"), ("id", "-x", "starts with a dash"), ("id", "a\x07", "control character"), ("id", "x" * 200, "bytes long")]:
        hostile = json.loads(text)
        hostile["shapes"][3][field] = value
        manifest.write_text(json.dumps(hostile))
        with pytest.raises(DatasetError, match=rf"shapes\[3\]\.{field} .* {why}"):
            Dataset(copy, small_model())
    manifest.write_text(json.dumps(data))
    # A shape folder that is a symlink out of the dataset is refused.
    folder = ds.shapes[id].folder
    outside = tmp_path / "outside"
    folder.rename(outside)
    folder.symlink_to(outside)
    with pytest.raises(DatasetError, match="leads outside"):
        Dataset(copy, small_model())


def test_cache_detects_stale_and_corrupt_entries(dataset, tmp_path):
    config, model, ds, cache, plan = setup(dataset, tmp_path)
    ids = ds.ids("train")[:3]
    first = [cache.get("targets", i) for i in ids]
    assert cache.stats == {"hits": 0, "computed": 3, "stale": 0, "corrupt": 0}
    fresh = FeatureCache(config.cache_dir, model, ds)  # a new process: checks every entry once

    def same(a, b):
        return a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)

    assert all(same(e, fresh.get("targets", i)) for e, i in zip(first, ids))
    assert fresh.stats["hits"] == 3
    path = [fresh.path("targets", i) for i in ids]
    path[0].write_bytes(path[0].read_bytes()[:-100])  # truncated
    data = bytearray(path[1].read_bytes())
    data[-5] ^= 0xFF  # one flipped bit pattern inside a tensor
    path[1].write_bytes(bytes(data))
    rgb = ds.view_files(ids[2], 0)["rgb"]
    os.utime(rgb, ns=(rgb.stat().st_atime_ns, rgb.stat().st_mtime_ns + 10**9))  # a newer source
    again = FeatureCache(config.cache_dir, model, ds)
    entries = [again.get("targets", i) for i in ids]
    assert again.stats == {"hits": 0, "computed": 3, "stale": 1, "corrupt": 2}
    assert all(same(e, f) for e, f in zip(first, entries))
    other = GODeform(model.config)  # another encoder initialisation: another key
    assert FeatureCache(config.cache_dir, other, ds).key != cache.key


def test_white_background_encodes_the_picked_targets_on_white(dataset, tmp_path):
    from godeform.dataset import on_white
    from godeform.train.cache import on_white_target

    ids = [f"chair_{i:04d}" for i in range(2000)]
    assert not any(on_white_target(i, 0.0) for i in ids) and all(on_white_target(i, 1.0) for i in ids)
    assert 0.45 < np.mean([on_white_target(i, 0.5) for i in ids]) < 0.55
    assert [on_white_target(i, 0.3) for i in ids] == [on_white_target(i, 0.3) for i in ids]
    config, model, ds, cache, plan = setup(dataset, tmp_path)
    assert FeatureCache(config.cache_dir, model, ds, 0.0).key == cache.key  # caches made before keep their key
    white = FeatureCache(config.cache_dir, model, ds, 1.0)
    assert white.key != cache.key
    target = plan.batch(0)[1][0][0]
    view = ds.view(target, 0)
    whitened = on_white(view.rgb, view.mask)
    assert (whitened[view.mask <= 127] == 255).all() and np.array_equal(whitened[view.mask > 127], view.rgb[view.mask > 127])
    assert not np.array_equal(whitened, view.rgb), "the render has a background to whiten"
    with torch.no_grad():
        tokens, _ = model.encode(ds.encoder_pixels([dataclasses.replace(view, rgb=whitened)]))
        plain, _ = model.encode(ds.encoder_pixels([view]))
    torch.testing.assert_close(white.get("targets", target)["tokens"], tokens[0])
    torch.testing.assert_close(cache.get("targets", target)["tokens"], plain[0])
    with pytest.raises(ValueError, match="white_background"):
        TrainConfig().replace(white_background=2.0)


def terms_of(dataset, tmp_path, **changes):
    config, model, ds, cache, plan = setup(dataset, tmp_path, **changes)
    _, pairs, t = plan.batch(0)
    batch = batch_for(model, config, ds, cache, pairs, t)
    return model, Objective(model, config), batch


@pytest.mark.parametrize("silhouette", [("target", "mask", "iou"), ("template", "points", "iou"), ("template", "mask", "l2"), ("target", "mask", "l2")])
def test_every_term_is_finite_and_has_gradients(dataset, tmp_path, silhouette):
    views, reference, compare = silhouette
    model, objective, batch = terms_of(dataset, tmp_path, silhouette=SilhouetteConfig(views=views, reference=reference, compare=compare, resolution=32))
    total, terms = objective(batch)
    assert set(terms) == {"flow_matching", "chamfer", "laplacian", "arap", "regularization", "silhouette"}
    params = [p for p in model.parameters() if p.requires_grad]
    for name, value in terms.items():
        assert torch.isfinite(value) and value > 0, name
        grads = torch.autograd.grad(value, params, retain_graph=True, allow_unused=True)
        assert any(g is not None and g.abs().max() > 0 for g in grads), name
        assert all(g is None or torch.isfinite(g).all() for g in grads), name
    w = objective.config.loss
    assert torch.allclose(total, sum(getattr(w, n) * v for n, v in terms.items()))


def test_the_correspondence_term_holds_the_one_step_prediction_to_x1(dataset, tmp_path):
    model, objective, batch = terms_of(dataset, tmp_path, loss=LossWeights(correspondence=2.5))
    total, terms = objective(batch)
    x0, x1 = batch.template.points.double(), batch.x1.double()
    c = model.condition(batch.template, batch.target["tokens"], batch.target["global_token"])
    with torch.no_grad():
        d = model.velocity(batch.template.points, torch.zeros(x0.shape[0]), c).double()
    # Transcription: mean over pairs and points of the squared norm of D_i - (x1 - x0)_i.
    b, n = x0.shape[:2]
    expected = sum(float(((d[i, j] - (x1[i, j] - x0[i, j])) ** 2).sum()) for i in range(b) for j in range(n)) / (b * n)
    assert abs(terms["correspondence"].item() - expected) <= 1e-5 * expected
    w = objective.config.loss
    assert torch.allclose(total, sum(getattr(w, k) * v for k, v in terms.items()))
    params = [p for p in model.parameters() if p.requires_grad]
    grads = torch.autograd.grad(terms["correspondence"], params, allow_unused=True)
    assert any(g is not None and g.abs().max() > 0 for g in grads)
    _, _, default = terms_of(dataset, tmp_path / "default")
    assert "correspondence" not in Objective(model, objective.config.replace(loss=LossWeights()))(default)[1]


def test_loss_decreases_when_overfitting_one_pair(dataset, tmp_path):
    config, model, ds, cache, plan = setup(dataset, tmp_path)
    objective = Objective(model, config)
    pair = plan.batch(0)[1][:1]
    batch = batch_for(model, config, ds, cache, pair, torch.tensor([0.5]))
    optimizer = torch.optim.Adam([p for p in model.parameters() if p.requires_grad], lr=2e-3)
    losses = []
    for _ in range(40):
        loss, _ = objective(batch)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        losses.append(loss.item())
    assert losses[-1] < 0.3 * losses[0], losses


@pytest.mark.parametrize("switch", ABLATIONS + ["flow_matching"])
def test_each_ablation_switch_trains(dataset, tmp_path, switch):
    changes = {"flow_matching": False} if switch == "flow_matching" else {"ablation": AblationConfig(**{switch: False})}
    model, objective, batch = terms_of(dataset, tmp_path, **changes)
    keys = model.state_dict().keys()
    assert any(k.startswith("pose_embed.") for k in keys) == (switch not in ("pose_embedding", "pose_aware_fusion"))
    assert any(k.startswith("aggregation.cross.") for k in keys) == (switch != "pose_aware_fusion")
    assert any(k.startswith("geometry.") for k in keys) == (switch != "propagation")
    assert any(k.startswith("alignment.cross.") for k in keys) == (switch != "relational_alignment")
    total, terms = objective(batch)
    total.backward()
    for name, p in model.named_parameters():  # DDP needs every trainable parameter used
        if p.requires_grad:
            assert p.grad is not None and torch.isfinite(p.grad).all() and p.grad.abs().max() > 0, name


def ablated(model: GODeform, **switch) -> GODeform:
    """``model``'s network with ablation ``switch``es off, carrying the weights it keeps."""
    m = GODeform(model.config.replace(ablation=AblationConfig(**switch)))
    m.load_state_dict({k: v for k, v in model.state_dict().items() if k in m.state_dict()}, strict=False)
    return m


def test_ablations_change_what_they_say(dataset, tmp_path):
    model, objective, batch = terms_of(dataset, tmp_path)
    template, tokens, glob = batch.template, batch.target["tokens"], batch.target["global_token"]

    def condition(**switch):
        with torch.no_grad():
            return ablated(model, **switch).condition(template, tokens, glob)

    full = condition()
    # single view = the full network given only the primary view's features
    similarity = torch.nn.functional.normalize(template.global_tokens, dim=-1) @ torch.nn.functional.normalize(glob, dim=-1)[:, :, None]
    primary = similarity.squeeze(-1).argmax(-1)
    only = dataclasses.replace(template, visible_mask=template.visible_mask & (torch.arange(template.visible_mask.shape[1])[None, :, None] == primary[:, None, None]))
    with torch.no_grad():
        torch.testing.assert_close(condition(view_aggregation=False), model.condition(only, tokens, glob))
    # no primary-view selection: as if view 0 were the most similar one
    k = template.global_tokens.shape[1]
    sign = torch.where(torch.arange(k) == 0, 1.0, -1.0)[None, :, None]
    forced = dataclasses.replace(template, global_tokens=sign * glob[:, None, :].expand(-1, k, -1))
    with torch.no_grad():
        torch.testing.assert_close(condition(primary_view_selection=False), model.condition(forced, tokens, glob))
    assert not torch.equal(condition(pose_embedding=False), full)
    assert not torch.equal(condition(propagation=False), full)
    # Our-SV (the paper's): the full network given a template of view 0 alone
    view0 = dataclasses.replace(template, **{f: getattr(template, f)[:, :1] for f in VIEW_FIELDS})
    with torch.no_grad():
        torch.testing.assert_close(condition(multi_view_template=False), model.condition(view0, tokens, glob))
    assert not torch.equal(condition(multi_view_template=False), full)


def test_the_papers_ablations_compute_what_the_paper_defines(dataset, tmp_path):
    """w/o PrimSel: the aggregation's query is the mean of the K views' visible features
    (plus e*, poses relative to view 0); w/o PoseAware: each primary-view point's feature is
    the mean of in_proj of its features over the views that see it, checked by loops."""
    model, _, batch = terms_of(dataset, tmp_path)
    template, tokens, glob = batch.template, batch.target["tokens"], batch.target["global_token"]
    m = ablated(model, primary_view_query=False)
    seen = {}
    m.aggregation.register_forward_pre_hook(lambda _mod, args: seen.update(queries=args[0].detach().clone()))
    with torch.no_grad():
        m.condition(template, tokens, glob)
        e_star = m.pose_embed(torch.tensor([1.0, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0]))
    f, mask = template.visible_features, template.visible_mask
    b, k, mm, d = f.shape
    want = torch.zeros(b, mm, d)
    for i in range(b):
        for t in range(mm):
            views = [v for v in range(k) if mask[i, v, t]]
            if views:
                want[i, t] = sum(f[i, v, t] for v in views) / len(views)
    torch.testing.assert_close(seen["queries"], want + e_star)

    m = ablated(model, pose_aware_fusion=False)
    similarity = torch.nn.functional.normalize(template.global_tokens, dim=-1) @ torch.nn.functional.normalize(glob, dim=-1)[:, :, None]
    primary = similarity.squeeze(-1).argmax(-1)
    with torch.no_grad():
        got = m.aggregation(template, primary)
        projected = m.aggregation.in_proj(f)
    for i in range(b):
        for t in range(mm):
            if not mask[i, primary[i], t]:
                continue
            point = template.visible_index[i, primary[i], t]
            hits = [(v, u) for v in range(k) for u in range(mm) if mask[i, v, u] and template.visible_index[i, v, u] == point]
            torch.testing.assert_close(got[i, t], sum(projected[i, v, u] for v, u in hits) / len(hits))


# ---------------------------------------------------------------- the loop


def test_a_short_run_writes_everything_and_hits_the_cache(dataset, tmp_path):
    config = config_for(dataset, tmp_path / "cache", optim=OptimConfig(batch_size=4, steps=5, lr=1e-3), log_every=1)
    result = train(dataset, tmp_path / "run", config)
    run = tmp_path / "run"
    plan = PairPlan(Dataset(dataset, small_model()), config.seed, 4)
    entries = len(plan.template_ids()) + len(plan.targets)
    assert result.finished and result.step == 5 and 5 > plan.steps_per_epoch  # two epochs
    assert result.cache_stats["computed"] == entries  # every entry encoded once, none again
    assert result.cache_stats["hits"] >= 5 * 4 * 2
    log = [json.loads(line) for line in (run / "log.jsonl").read_text().splitlines()]
    assert [r["step"] for r in log] == [1, 2, 3, 4, 5]
    assert all(np.isfinite(r[k]) for r in log for k in ("loss", "flow_matching", "chamfer", "laplacian", "arap", "regularization", "silhouette"))
    assert (run / "curves.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert TrainConfig.from_json((run / "config.json").read_text()) == config
    exported = load(run / "model.safetensors", run / "model.json")
    assert all(torch.equal(a, b) for a, b in zip(exported.state_dict().values(), result.model.state_dict().values()))
    again = train(dataset, tmp_path / "run-again", config)  # a second run reads everything from the cache
    assert again.cache_stats["computed"] == 0
    assert all(torch.equal(a, b) for a, b in zip(again.model.state_dict().values(), result.model.state_dict().values()))
    with pytest.raises(CheckpointError, match="exists; pass --resume"):
        train(dataset, run, config)


def test_encoder_weights_are_loaded_and_key_the_cache(dataset, tmp_path):
    from safetensors.torch import save_file

    torch.manual_seed(5)
    encoder = GODeform(small_model()).encoder
    save_file({k: v.contiguous() for k, v in encoder.state_dict().items()}, str(tmp_path / "encoder.safetensors"))
    config = config_for(dataset, tmp_path / "cache", optim=OptimConfig(batch_size=4, steps=1))
    plain = train(dataset, tmp_path / "plain", config)
    loaded = train(dataset, tmp_path / "loaded", config.replace(encoder_weights=str(tmp_path / "encoder.safetensors")))
    assert all(torch.equal(a, b) for a, b in zip(loaded.model.encoder.state_dict().values(), encoder.state_dict().values()))
    assert loaded.cache_stats["computed"] == plain.cache_stats["computed"] > 0  # another encoder: its own features
    assert len(list((tmp_path / "cache").iterdir())) == 2


def test_init_weights_start_a_run_from_an_exported_network(dataset, tmp_path):
    from safetensors.torch import save_file

    config = config_for(dataset, tmp_path / "cache", optim=OptimConfig(batch_size=4, steps=1))
    first = train(dataset, tmp_path / "first", config)
    torch.manual_seed(6)
    encoder = GODeform(small_model()).encoder
    save_file({k: v.contiguous() for k, v in encoder.state_dict().items()}, str(tmp_path / "encoder.safetensors"))
    tuned = config.replace(init_weights=str(tmp_path / "first" / "model.safetensors"), encoder_weights=str(tmp_path / "encoder.safetensors"))
    start = train(dataset, tmp_path / "tuned", tuned, stop_after=0).model.state_dict()
    own = {**{k: v for k, v in first.model.state_dict().items() if not k.startswith("encoder.")},
           **{"encoder." + k: v for k, v in encoder.state_dict().items()}}
    assert start.keys() == own.keys()
    for k, v in own.items():
        assert torch.equal(start[k], v), k
    # Weights that do not fit the network are refused, naming the key.
    partial = dict(first.model.state_dict())
    dropped = next(k for k in partial if not k.startswith("encoder."))
    del partial[dropped]
    save_file({k: v.contiguous() for k, v in partial.items()}, str(tmp_path / "partial.safetensors"))
    with pytest.raises(WeightsError, match=f"missing key '{dropped}'"):
        train(dataset, tmp_path / "partial", config.replace(init_weights=str(tmp_path / "partial.safetensors")), stop_after=0)


def test_resume_gives_the_straight_run(dataset, tmp_path):
    config = config_for(dataset, tmp_path / "cache", optim=OptimConfig(batch_size=4, steps=6, lr=1e-3, anneal_from=0.3))
    straight = train(dataset, tmp_path / "straight", config)
    first = train(dataset, tmp_path / "split", config, stop_after=3)
    assert not first.finished and first.step == 3
    assert not (tmp_path / "split" / "model.safetensors").exists()
    second = train(dataset, tmp_path / "split", resume=True)
    assert second.finished and second.step == 6
    for (name, a), b in zip(straight.model.state_dict().items(), second.model.state_dict().values()):
        assert torch.equal(a, b), name
    log = lambda run: [json.loads(line)["loss"] for line in (tmp_path / run / "log.jsonl").read_text().splitlines()]  # noqa: E731
    assert log("split") == log("straight")
    with pytest.raises(CheckpointError, match="another config"):
        train(dataset, tmp_path / "split", config.replace(seed=5), resume=True)


def _ddp_worker(rank, world, port, dataset, run, config_json, out):
    os.environ.update(MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port), RANK=str(rank), WORLD_SIZE=str(world), LOCAL_RANK=str(rank))
    torch.set_num_threads(1)
    result = train(dataset, run, TrainConfig.from_json(config_json))
    torch.save(result.model.state_dict(), Path(out) / f"rank{rank}.pt")
    torch.distributed.destroy_process_group()


@pytest.mark.slow
def test_ddp_on_two_processes_keeps_the_ranks_equal(dataset, tmp_path):
    config = config_for(dataset, tmp_path / "cache", optim=OptimConfig(batch_size=4, steps=3, lr=1e-3))
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    torch.multiprocessing.spawn(_ddp_worker, args=(2, port, str(dataset), str(tmp_path / "ddp"), config.to_json(), str(tmp_path)), nprocs=2, join=True)
    a, b = torch.load(tmp_path / "rank0.pt"), torch.load(tmp_path / "rank1.pt")
    for name in a:
        assert torch.equal(a[name], b[name]), name
    assert len((tmp_path / "ddp" / "log.jsonl").read_text().splitlines()) == 3
    # the global batch is split, not changed: one process with the whole batch sees the
    # same first loss (later ones drift apart: Adam amplifies rounding in tiny gradients)
    train(dataset, tmp_path / "single", config)
    first = [json.loads((tmp_path / run / "log.jsonl").read_text().splitlines()[0]) for run in ("ddp", "single")]
    for term in ("loss", "flow_matching", "chamfer", "laplacian", "arap", "regularization", "silhouette"):
        assert first[0][term] == pytest.approx(first[1][term], rel=1e-5), term


def test_command_line(dataset, tmp_path, capsys):
    assert main(["config"]) == 0
    assert TrainConfig.from_json(capsys.readouterr().out) == TrainConfig()
    args = ["run", str(dataset), str(tmp_path / "run"), "--set", f"model={dataset.parent / 'model.json'}", "--set", f"cache_dir={tmp_path / 'cache'}"]
    args += ["--set", "optim.steps=2", "--set", "optim.batch_size=2", "--set", "silhouette.resolution=32", "--set", "loss.silhouette=0"]
    assert main(args + ["--stop-after", "1"]) == 0
    assert main(["run", str(dataset), str(tmp_path / "run"), "--resume"]) == 0
    log = [json.loads(line) for line in (tmp_path / "run" / "log.jsonl").read_text().splitlines()]
    assert [r["step"] for r in log] == [1, 2] and "silhouette" not in log[0]
    assert main(["export", str(tmp_path / "run" / "checkpoint.pt"), str(tmp_path / "out")]) == 0
    assert load(tmp_path / "out" / "model.safetensors", tmp_path / "out" / "model.json").config == small_model()
    assert main(["run", str(tmp_path / "nowhere"), str(tmp_path / "run2"), "--set", "optim.lr=-1"]) == 2
    assert "optim.lr: must be positive" in capsys.readouterr().err
    assert main(["run", str(tmp_path / "nowhere"), str(tmp_path / "run2")]) == 2
    assert "manifest.json: missing" in capsys.readouterr().err


def test_predict_writes_the_networks_deformations_for_eval(dataset, tmp_path, capsys):
    """`predict` writes one PLY per random pair, equal to the network's forward pass; the
    single-view switch changes the predictions (same weights); a weight-changing switch
    is refused."""
    import godeform
    from godeform.model import save

    torch.manual_seed(0)
    model = GODeform(small_model()).eval()
    for p in model.parameters():  # make the (random) network's output depend on its input
        p.data.mul_(3.0)
    save(model, tmp_path / "model.safetensors", tmp_path / "model.json", trained_steps=1)
    out = tmp_path / "pred"
    assert main(["predict", str(tmp_path), str(dataset), str(out)]) == 0
    manifest = json.loads((dataset / "manifest.json").read_text())
    pairs = [(p["target"], p["template"]) for p in manifest["random_pairs"]]
    assert sorted(f.name for f in out.iterdir()) == sorted(f"{t}__{s}.ply" for t, s in pairs)
    ds = Dataset(dataset, model.config)
    target, template = pairs[0]
    with torch.no_grad():
        prepared = model.prepare_template(torch.from_numpy(ds.points(template))[None], ds.template_views(template))
        tokens, g = model.encode(ds.encoder_pixels([ds.view(target, 0)]))
        expected = model(prepared, tokens, g)[0].numpy()
    got = godeform.read_mesh(str(out / f"{target}__{template}.ply"))["vertices"]
    np.testing.assert_allclose(got, expected, atol=1e-6)
    single = tmp_path / "single"
    assert main(["predict", str(tmp_path), str(dataset), str(single), "--switch", "view_aggregation=false"]) == 0
    other = godeform.read_mesh(str(single / f"{target}__{template}.ply"))["vertices"]
    assert np.abs(other - got).max() > 1e-6
    capsys.readouterr()
    assert main(["predict", str(tmp_path), str(dataset), str(single), "--switch", "propagation=false"]) == 2
    assert "only view_aggregation, multi_view_template, primary_view_selection, primary_view_query" in capsys.readouterr().err
    assert main(["predict", str(tmp_path), str(dataset), str(single), "--selection", str(tmp_path / "none.json")]) == 2
    assert "none.json: missing" in capsys.readouterr().err


def test_part_aware_correspondence_is_the_optimum_of_the_penalised_cost(rng):
    from scipy.optimize import linear_sum_assignment
    from scipy.spatial.distance import cdist

    from godeform.train.objective import correspondence

    n = 120
    template, target = rng.random((n, 3), dtype=np.float32), rng.random((n, 3), dtype=np.float32)
    names = np.array(["seat", "leg", "back"], dtype=object)
    parts = (names[rng.integers(0, 3, n)], names[rng.integers(0, 3, n)])
    cost = cdist(template.astype(np.float64), target.astype(np.float64))
    for mismatch in (0.0, 0.3):
        penalised = cost + mismatch * (parts[0][:, None] != parts[1][None, :])
        rows, cols = linear_sum_assignment(penalised)
        phi = correspondence(template, target, parts, mismatch)
        assert sorted(phi.tolist()) == list(range(n))
        assert penalised[np.arange(n), phi].mean() == pytest.approx(penalised[rows, cols].mean(), rel=1e-5)
    # Parts kept: the penalised target matches more points to the same part name.
    same = lambda phi: np.mean(parts[0] == parts[1][phi])  # noqa: E731
    assert same(correspondence(template, target, parts, 0.3)) > same(correspondence(template, target)) + 0.2


def test_part_aware_chamfer_is_the_brute_force_penalised_chamfer(rng):
    """Against a float64 numpy transcription of ``min (|p - q|^2 + m^2 [labels differ])``
    both ways, on random clouds and labels; plain Chamfer at m = 0; the gradient against
    finite differences."""
    import godeform.torch as gt

    from godeform.train.objective import part_aware_chamfer

    b, n, m = 2, 37, 29
    x, y = torch.from_numpy(rng.normal(size=(b, n, 3))), torch.from_numpy(rng.normal(size=(b, m, 3)))
    lx, ly = torch.from_numpy(rng.integers(0, 3, (b, n))), torch.from_numpy(rng.integers(0, 3, (b, m)))
    for mismatch in (0.0, 0.5):
        cost = ((x.numpy()[:, :, None] - y.numpy()[:, None]) ** 2).sum(-1) + mismatch**2 * (lx.numpy()[:, :, None] != ly.numpy()[:, None])
        for reduction, reduce in (("mean", np.mean), ("sum", np.sum)):
            want = np.mean([reduce(c.min(1)) + reduce(c.min(0)) for c in cost])
            assert part_aware_chamfer(x, y, lx, ly, mismatch, reduction).item() == pytest.approx(want, rel=1e-12)
    plain = gt.chamfer_distance(x.float(), y.float())[0].item()
    assert part_aware_chamfer(x, y, lx, ly, 0.0).item() == pytest.approx(plain, rel=1e-5)
    # the penalty moves the neighbours: a different value from the plain distance
    assert part_aware_chamfer(x, y, lx, ly, 0.5).item() > plain + 0.05
    xg = x.clone().requires_grad_(True)
    assert torch.autograd.gradcheck(lambda a: part_aware_chamfer(a, y, lx, ly, 0.5), (xg,), eps=1e-7, atol=1e-6)


def test_the_trainer_takes_the_part_aware_chamfer_with_labels(dataset, tmp_path):
    """``part_labels`` numbers two shapes' names alike; with ``chamfer_part_mismatch`` the
    objective's Chamfer term is :func:`part_aware_chamfer` on them, and the trainer feeds
    it: from the same start, its first logged Chamfer term is above the plain one while
    the flow-matching term (the same x1) is unchanged."""
    from godeform.train.objective import part_aware_chamfer, part_labels

    config, model, ds, cache, plan = setup(dataset, tmp_path, chamfer_part_mismatch=0.3)
    _, pairs, t = plan.batch(0)
    batch = batch_for(model, config, ds, cache, pairs, t)
    labels = []
    for target, template in pairs:
        names = (ds.part_names(template), ds.part_names(target))
        la, lb = part_labels(names)
        assert np.array_equal(la[:, None] == lb[None, :], names[0][:, None] == names[1][None, :])
        labels.append(torch.from_numpy(np.stack([la, lb]).astype(np.int64)))
    batch.parts = torch.stack(labels)
    _, terms = Objective(model, config)(batch)
    with torch.no_grad():
        c = model.condition(batch.template, batch.target["tokens"], batch.target["global_token"])
        prediction = batch.template.points + model.velocity(batch.template.points, torch.zeros(len(pairs)), c)
    want = part_aware_chamfer(prediction, batch.target["points"], batch.parts[:, 0], batch.parts[:, 1], 0.3)
    assert terms["chamfer"].item() == pytest.approx(want.item(), rel=1e-5)

    logs = {}
    for mismatch in (0.0, 0.3):
        changed = config.replace(chamfer_part_mismatch=mismatch, log_every=1, cache_dir=str(tmp_path / "cache"))
        train(dataset, tmp_path / f"run-{mismatch}", changed)
        logs[mismatch] = [json.loads(line) for line in (tmp_path / f"run-{mismatch}" / "log.jsonl").read_text().splitlines()]
    assert logs[0.3][0]["chamfer"] > logs[0.0][0]["chamfer"] * 1.01
    assert logs[0.3][0]["flow_matching"] == pytest.approx(logs[0.0][0]["flow_matching"], rel=1e-6)


def test_part_labels_are_learnt_from_a_start_without_them(dataset, tmp_path):
    """``part_labels``: the vocabulary is the sorted names of the seen template and train
    shapes; a fine-tune from weights without ``part_embed`` starts with it at zero (the
    same network: the condition equals the unlabelled one's), the labels then change the
    condition, a template's names map to their rows (unknown 0) and ``part_dropout`` 1
    shows every template unlabelled (its run equals the one that never sees labels)."""
    from godeform.model import part_rows
    from godeform.train import part_vocabulary

    base = config_for(dataset, tmp_path / "cache", optim=OptimConfig(batch_size=4, steps=2, lr=1e-3))
    first = train(dataset, tmp_path / "first", base)
    ds = Dataset(dataset, first.model.config)
    want = sorted({n for i in ds.ids("template") + ds.ids("train") for n in (ds.part_names(i) if ds.part_names(i) is not None else [])})
    assert part_vocabulary(ds) == tuple(want) and len(want) > 3
    labelled = base.replace(init_weights=str(tmp_path / "first" / "model.safetensors"), part_labels=True)
    start = train(dataset, tmp_path / "start", labelled, stop_after=0).model
    assert start.config.part_labels == tuple(want)
    assert torch.count_nonzero(start.part_embed.weight) == 0
    assert GODeformConfig.from_json((tmp_path / "start" / "model.json").read_text()).part_labels == tuple(want)

    template_id = ds.ids("template")[0]
    names = ds.part_names(template_id)
    rows = part_rows(names, start.config.part_labels, len(names))
    assert all(start.config.part_labels[r - 1] == n for r, n in zip(rows.tolist(), names))
    assert part_rows(["no-such-part", names[0]], start.config.part_labels, 2).tolist() == [0, want.index(names[0]) + 1]
    with pytest.raises(ValueError, match="3 part names for 2"):
        part_rows(["a", "b", "c"], start.config.part_labels, 2)

    tuned = train(dataset, tmp_path / "tuned", labelled).model
    assert torch.count_nonzero(tuned.part_embed.weight) > 0
    cache = FeatureCache(base.cache_dir, tuned, ds)
    template, _ = cache.template([template_id])
    target = cache.target([ds.ids("train")[0]])
    with torch.no_grad():
        unlabelled = tuned.condition(template, target["tokens"], target["global_token"])
        template.parts = rows[None]
        with_labels = tuned.condition(template, target["tokens"], target["global_token"])
        assert not torch.allclose(unlabelled, with_labels)
        template.parts = torch.zeros_like(rows)[None]
        assert torch.equal(tuned.condition(template, target["tokens"], target["global_token"]), unlabelled)

    # part_lr: the table's own rate (Adam moves a weight by about its rate per step).
    fast = train(dataset, tmp_path / "fast", labelled.replace(part_lr=0.1)).model
    assert fast.part_embed.weight.abs().max() > 20 * tuned.part_embed.weight.abs().max()
    with pytest.raises(ValueError, match="part_lr"):
        labelled.replace(part_lr=-1.0)
    # Dropout 1: only the unknown row is ever used, so only it moves.
    dropped = train(dataset, tmp_path / "dropped", labelled.replace(part_dropout=1.0)).model
    assert torch.count_nonzero(dropped.part_embed.weight[0]) > 0
    assert torch.count_nonzero(dropped.part_embed.weight[1:]) == 0
    with pytest.raises(ValueError, match="part_dropout"):
        labelled.replace(part_dropout=1.5)


def test_average_interpolates_two_networks_of_one_config_and_refuses_others(tmp_path):
    """``python -m godeform.train average``: every weight is (1 - w) A + w B, checked
    against the two state dicts; the metadata keeps the larger trained steps; networks of
    different configs and shares outside [0, 1] are refused with exit code 2."""
    from safetensors import safe_open

    from godeform.model import save
    from test_model import small_encoder

    config = small_encoder(tiny())
    folders = []
    for seed, steps in ((0, 100), (1, 300)):
        torch.manual_seed(seed)
        folder = tmp_path / f"net{seed}"
        folder.mkdir()
        save(GODeform(config), folder / "model.safetensors", folder / "model.json", trained_steps=steps)
        folders.append(folder)
    out = tmp_path / "mixed"
    assert main(["average", str(folders[0]), str(folders[1]), str(out), "--weight", "0.25"]) == 0
    a, b, mixed = (load(f / "model.safetensors", f / "model.json").state_dict() for f in (*folders, out))
    assert set(mixed) == set(a)
    for key, value in mixed.items():
        want = a[key].double() * 0.75 + b[key].double() * 0.25
        torch.testing.assert_close(value.double(), want, rtol=0, atol=1e-6, msg=key)
    assert (out / "model.json").read_text() == (folders[0] / "model.json").read_text()
    with safe_open(str(out / "model.safetensors"), framework="pt") as f:
        assert f.metadata()["godeform.trained_steps"] == "300"

    other = tmp_path / "other"
    other.mkdir()
    save(GODeform(config.replace(encoder=dataclasses.replace(config.encoder, num_layers=1))), other / "model.safetensors", other / "model.json")
    assert main(["average", str(folders[0]), str(other), str(tmp_path / "x")]) == 2
    assert main(["average", str(folders[0]), str(folders[1]), str(tmp_path / "y"), "--weight", "1.5"]) == 2
    assert not (tmp_path / "x").exists() and not (tmp_path / "y").exists()
