"""The PyTorch reference model: shapes, determinism, gradients, config and export round
trips, and each geometric building block against an independent formula."""

import dataclasses
import itertools
import json
import math

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from godeform.model import GODeform, Views, WeightsError, load, paper, save, tiny
from godeform.model.config import GODeformConfig
from godeform.model.geometry import propagate
from godeform.model.network import relative_poses
from godeform.model.serialization import encode, hilbert, z_order
from godeform.model.sparse import SparseConv, kernel_offsets, neighbor_table, segment_max, segment_mean, voxelize
from godeform.model.template import bilinear, project, select_visible, visible

# ---------------------------------------------------------------- a synthetic template


def look_at(eye):
    """world_from_camera of a camera at ``eye`` looking at the origin, OpenCV axes, y up."""
    eye = torch.tensor(eye, dtype=torch.float32)
    z = -eye / eye.norm()
    x = torch.linalg.cross(torch.tensor([0.0, -1.0, 0.0]), z)
    x = x / x.norm()
    e = torch.eye(4)
    e[:3, 0], e[:3, 1], e[:3, 2], e[:3, 3] = x, torch.linalg.cross(z, x), z, eye
    return e


def splat_depth(points, intrinsics, world_from_camera, size):
    """Camera z of the nearest point per pixel, each point covering 3 x 3 pixels (0 = empty)."""
    uv, z = project(points, intrinsics, world_from_camera)
    col, row = uv[:, 0].floor().long(), uv[:, 1].floor().long()
    depth = torch.full((size * size,), math.inf)
    for dr, dc in itertools.product((-1, 0, 1), repeat=2):
        r, c = row + dr, col + dc
        ok = (r >= 0) & (r < size) & (c >= 0) & (c < size) & (z > 0)
        depth.scatter_reduce_(0, (r * size + c)[ok], z[ok], reduce="amin")
    return torch.where(torch.isinf(depth), 0.0, depth).reshape(size, size)


def synthetic(config, batch, seed=0):
    """Templates (ellipsoids of N points), their K views on the upper hemisphere, and a target."""
    g = torch.Generator().manual_seed(seed)
    n, k, s = config.template.num_points, config.template.num_views, config.encoder.image_size
    p = torch.randn(batch, n, 3, generator=g)
    points = 0.4 * p / p.norm(dim=-1, keepdim=True) * torch.tensor([1.0, 0.6, 0.8])
    f = 0.5 * s / math.tan(math.radians(25))
    intrinsics = torch.tensor([f, f, s / 2, s / 2]).expand(batch, k, 4).clone()
    cams = []
    for i in range(k):
        az, el = 2 * math.pi * i / k, math.radians(20 + 40 * (i % 2))
        cams.append(look_at([1.5 * math.cos(el) * math.cos(az), 1.5 * math.sin(el), 1.5 * math.cos(el) * math.sin(az)]))
    cams = torch.stack(cams).expand(batch, k, 4, 4).clone()
    depth = torch.stack([torch.stack([splat_depth(points[b], intrinsics[b, j], cams[b, j], s) for j in range(k)]) for b in range(batch)])
    views = Views(torch.randn(batch, k, 3, s, s, generator=g), intrinsics, cams, depth)
    return points, views, torch.randn(batch, 3, s, s, generator=g)


def small_encoder(config):
    """``config`` with a small random DINOv3 encoder (the full one is slow on the CPU)."""
    encoder = dataclasses.replace(config.encoder, image_size=64, hidden_size=64, num_layers=2, num_heads=4, intermediate_size=128)
    return config.replace(encoder=encoder)


@pytest.fixture(scope="module")
def tiny_setup():
    torch.manual_seed(0)
    model = GODeform(tiny()).eval()
    points, views, target = synthetic(model.config, batch=2)
    template = model.prepare_template(points, views)
    with torch.no_grad():
        tokens, global_token = model.encode(target)
    return model, template, tokens, global_token


# ---------------------------------------------------------------- the whole network


def test_tiny_shapes_and_output_is_template_plus_displacement(tiny_setup):
    model, template, tokens, global_token = tiny_setup
    c = model.config
    b, k, m, n = 2, c.template.num_views, c.template.num_visible, c.template.num_points
    assert tokens.shape == (b, (c.encoder.image_size // c.encoder.patch_size) ** 2, c.encoder.hidden_size) == (b, 256, 192)
    assert template.visible_features.shape == (b, k, m, c.encoder.hidden_size)
    assert template.visible_index.shape == template.visible_mask.shape == (b, k, m)
    assert template.global_tokens.shape == (b, k, c.encoder.hidden_size)
    with torch.no_grad():
        cond = model.condition(template, tokens, global_token)
        d = model.velocity(template.points, torch.zeros(b), cond)
        out = model(template, tokens, global_token)
    assert cond.shape == (b, n, c.stream.width)
    assert out.shape == (b, n, 3)
    assert torch.equal(out, template.points + d)


def test_paper_shapes_with_a_small_encoder():
    torch.manual_seed(0)
    config = small_encoder(paper())
    assert (config.template.num_views, config.template.num_visible, config.stream.width, config.geometry.width) == (16, 512, 512, 384)
    model = GODeform(config).eval()
    points, views, target = synthetic(config, batch=1)
    template = model.prepare_template(points, views)
    assert not template.visible_mask.all()  # some views see fewer than M points: padding is exercised
    with torch.no_grad():
        out = model(template, *model.encode(target))
    assert out.shape == (1, 1024, 3) and torch.isfinite(out).all()


def test_template_inputs_are_checked(tiny_setup):
    model = tiny_setup[0]
    points, views, _ = synthetic(model.config, batch=1)
    with pytest.raises(ValueError, match=r"views.depth must be a float32 tensor of shape \(1, 8, 128, 128\)"):
        model.prepare_template(points, dataclasses.replace(views, depth=views.depth[..., :64]))
    with pytest.raises(ValueError, match="points must be"):
        model.prepare_template(points[:, :100], views)


def test_forward_is_deterministic(tiny_setup):
    model, template, tokens, global_token = tiny_setup
    with torch.no_grad():
        a = model(template, tokens, global_token, steps=2)
        b = model(template, tokens, global_token, steps=2)
    assert torch.equal(a, b)
    torch.manual_seed(0)
    again = GODeform(tiny()).eval()
    assert all(torch.equal(p, q) for p, q in zip(model.state_dict().values(), again.state_dict().values()))


def test_euler_steps(tiny_setup):
    model, template, tokens, global_token = tiny_setup
    with torch.no_grad():
        c = model.condition(template, tokens, global_token)
        x = template.points
        for i in range(3):
            x = x + (1 / 3) * model.velocity(x, torch.full((2,), i / 3), c)
        assert torch.equal(model(template, tokens, global_token, steps=3), x)
    with pytest.raises(ValueError, match="steps"):
        model(template, tokens, global_token, steps=0)


def test_gradients_reach_every_trainable_parameter(tiny_setup):
    _, template, tokens, global_token = tiny_setup
    torch.manual_seed(1)
    model = GODeform(tiny())
    c = model.condition(template, tokens, global_token)
    x1 = template.points + 0.05 * torch.randn_like(template.points)
    t = torch.tensor([0.3, 0.8])
    xt = (1 - t[:, None, None]) * template.points + t[:, None, None] * x1
    loss = ((model.velocity(xt, t, c) - (x1 - template.points)) ** 2).mean() + (model.velocity(template.points, torch.zeros(2), c) ** 2).mean()
    loss.backward()
    for name, p in model.named_parameters():
        if name.startswith("encoder."):
            assert not p.requires_grad and p.grad is None, name
        else:
            assert p.grad is not None and torch.isfinite(p.grad).all() and p.grad.abs().max() > 0, name


def test_relative_poses():
    torch.manual_seed(0)
    a = torch.linalg.qr(torch.randn(3, 4, 3, 3)).Q
    cams = torch.zeros(3, 4, 4, 4)
    cams[..., :3, :3], cams[..., :3, 3], cams[..., 3, 3] = a, torch.randn(3, 4, 3), 1
    primary = torch.tensor([0, 2, 3])
    p = relative_poses(cams, primary)
    want = (torch.linalg.inv(cams[torch.arange(3), primary].double())[:, None] @ cams.double())[:, :, :3, :].flatten(2)
    torch.testing.assert_close(p.double(), want, atol=1e-5, rtol=0)
    torch.testing.assert_close(p[torch.arange(3), primary], torch.eye(4)[:3].flatten().expand(3, 12), atol=1e-6, rtol=0)


# ---------------------------------------------------------------- config and export


@pytest.mark.parametrize("preset", [paper, tiny])
def test_config_json_round_trip(preset):
    config = preset()
    again = GODeformConfig.from_json(config.to_json())
    assert again == config and again.to_json() == config.to_json()


def edited(change):
    data = json.loads(tiny().to_json())
    change(data)
    return json.dumps(data)


@pytest.mark.parametrize(
    "change, message",
    [
        (lambda d: d.update(extra=1), "unknown field 'extra'"),
        (lambda d: d["encoder"].update(colour="red"), "unknown field 'encoder.colour'"),
        (lambda d: d["stream"].pop("width"), "missing field 'stream.width'"),
        (lambda d: d.pop("backbone"), "missing field 'backbone'"),
        (lambda d: d["template"].update(num_points="1024"), "template.num_points: expected int"),
        (lambda d: d["template"].update(num_points=True), "template.num_points: expected int"),
        (lambda d: d["backbone"].update(enc_depths=[1, 1, 2.5]), r"backbone.enc_depths\[2\]: expected int"),
        (lambda d: d["preprocess"].update(image_mean=0.5), "preprocess.image_mean: expected a list"),
        (lambda d: d["stream"].update(heads=3), "stream.heads"),
        (lambda d: d["backbone"].update(orders=["z", "peano"]), "backbone.orders"),
        (lambda d: d["backbone"].update(dec_depths=[1]), "backbone.dec_depths"),
    ],
)
def test_config_json_is_strict(change, message):
    with pytest.raises(ValueError, match=message):
        GODeformConfig.from_json(edited(change))


def test_config_accepts_integral_floats():
    assert GODeformConfig.from_json(edited(lambda d: d["time"].update(scale=1000))).time.scale == 1000.0


def test_export_round_trip(tiny_setup, tmp_path):
    model, template, tokens, global_token = tiny_setup
    save(model, tmp_path / "w.safetensors", tmp_path / "c.json")
    again = load(tmp_path / "w.safetensors", tmp_path / "c.json")
    assert again.config == model.config
    assert again.state_dict().keys() == model.state_dict().keys()
    assert all(torch.equal(a, b) for a, b in zip(again.state_dict().values(), model.state_dict().values()))
    with torch.no_grad():
        assert torch.equal(again(template, tokens, global_token), model(template, tokens, global_token))


def test_export_errors_name_the_key(tiny_setup, tmp_path):
    from safetensors.torch import save_file

    model = tiny_setup[0]
    (tmp_path / "c.json").write_text(model.config.to_json())
    state = {k: v.contiguous() for k, v in model.state_dict().items()}
    cases = {
        "missing key 'pose_embed.bias'": {k: v for k, v in state.items() if k != "pose_embed.bias"},
        "unexpected key 'pose_embed.scale'": state | {"pose_embed.scale": torch.ones(3)},
        r"key 'time_embed.fc1.weight' has shape \(64, 3\), expected \(64, 64\)": state | {"time_embed.fc1.weight": torch.ones(64, 3)},
        "key 'pose_embed.bias' has dtype torch.int32": state | {"pose_embed.bias": state["pose_embed.bias"].int()},
    }
    for message, broken in cases.items():
        save_file(broken, str(tmp_path / "w.safetensors"))
        with pytest.raises(WeightsError, match=message):
            load(tmp_path / "w.safetensors", tmp_path / "c.json")


# ---------------------------------------------------------------- template side


def test_bilinear_is_grid_sample_with_border_padding():
    torch.manual_seed(0)
    grid = torch.randn(2, 5, 7, 6)
    pts = torch.rand(2, 40, 2) * torch.tensor([9.0, 7.0]) - 1.0  # inside and outside the grid
    want = F.grid_sample(
        grid.permute(0, 3, 1, 2), ((pts + 0.5) / torch.tensor([7.0, 5.0]) * 2 - 1)[:, None], mode="bilinear", padding_mode="border", align_corners=False
    )
    torch.testing.assert_close(bilinear(grid, pts), want[:, :, 0].transpose(1, 2), atol=1e-6, rtol=0)


def test_visibility_and_selection():
    s = 32
    e = look_at([0.0, 0.0, -2.0])
    k = torch.tensor([30.0, 30.0, s / 2, s / 2])
    # A front point, a point hidden right behind it, one off-image, one behind the camera.
    pts = torch.tensor([[0.0, 0.0, 0.0], [0.0, 0.0, 0.3], [5.0, 0.0, 0.0], [0.0, 0.0, -3.0]])
    uv, z = project(pts, k, e)
    torch.testing.assert_close(uv[0], torch.tensor([16.0, 16.0]))
    torch.testing.assert_close(z[:2], torch.tensor([2.0, 2.3]))
    seen = visible(uv, z, splat_depth(pts, k, e, s), tolerance=0.05)
    assert seen.tolist() == [True, False, False, False]
    index, mask = select_visible(pts, torch.tensor([False, True, True, False]), 3)
    assert index.tolist() == [1, 2, 0] and mask.tolist() == [True, True, False]
    cloud = torch.rand(50, 3)
    index, mask = select_visible(cloud, torch.arange(50) % 2 == 1, 5)
    assert mask.all() and index[0] == 1 and (index % 2 == 1).all() and len(set(index.tolist())) == 5


def test_propagation_matches_the_softmax_formula():
    torch.manual_seed(0)
    g_all, g_vis, f = torch.randn(2, 30, 8), torch.randn(2, 11, 8), torch.randn(2, 11, 5)
    mask = torch.rand(2, 11) > 0.3
    mask[1] = False  # no visible point: zeros
    tau = 0.2
    s = torch.einsum("bjc,bic->bji", g_all, g_vis) / (g_all.norm(dim=-1)[:, :, None] * g_vis.norm(dim=-1)[:, None, :])
    w = torch.softmax((s / tau).masked_fill(~mask[:, None, :], -math.inf), dim=-1)
    got = propagate(g_all, g_vis, f, mask, tau)
    torch.testing.assert_close(got[0], w[0] @ f[0], atol=1e-5, rtol=1e-5)
    assert torch.equal(got[1], torch.zeros(30, 5))


# ---------------------------------------------------------------- serialization


def morton_reference(x, y, z, depth):
    return sum(((x >> i) & 1) << (3 * i + 2) | ((y >> i) & 1) << (3 * i + 1) | ((z >> i) & 1) << (3 * i) for i in range(depth))


def hilbert_reference(x, y, z, depth):
    """An independent Hilbert index: the bit-matrix formulation of numpy-hilbert-curve
    (the one PointTransformerV3 ships), one point at a time in plain Python."""
    gray = [[(c >> (depth - 1 - b)) & 1 for b in range(depth)] for c in (x, y, z)]
    for bit in range(depth):
        for dim in range(3):
            on = gray[dim][bit]
            for low in range(bit + 1, depth):
                if on:
                    gray[0][low] ^= 1
                else:
                    swap = gray[0][low] ^ gray[dim][low]
                    gray[0][low] ^= swap
                    gray[dim][low] ^= swap
    bits = [gray[dim][bit] for bit in range(depth) for dim in range(3)]
    code, acc = 0, 0
    for b in bits:  # Gray code to binary: prefix XOR
        acc ^= b
        code = code << 1 | acc
    return code


def test_z_order_and_hilbert_match_references(rng):
    grid = torch.from_numpy(rng.integers(0, 1 << 10, (300, 3)))
    xs = grid.tolist()
    assert z_order(grid, 10).tolist() == [morton_reference(*p, 10) for p in xs]
    assert hilbert(grid, 10).tolist() == [hilbert_reference(*p, 10) for p in xs]
    assert encode(grid, "hilbert-trans", 10).tolist() == [hilbert_reference(y, x, z, 10) for x, y, z in xs]
    assert encode(grid, "z-trans", 10).tolist() == [morton_reference(y, x, z, 10) for x, y, z in xs]


@pytest.mark.parametrize("depth", [1, 2, 3, 4])
def test_hilbert_visits_the_whole_cube_in_unit_steps(depth):
    side = 1 << depth
    grid = torch.tensor(list(itertools.product(range(side), repeat=3)))
    code = hilbert(grid, depth)
    assert sorted(code.tolist()) == list(range(side**3))  # a bijection onto 0 .. 8^depth - 1
    path = grid[torch.argsort(code)]
    assert ((path[1:] - path[:-1]).abs().sum(-1) == 1).all()  # consecutive cells are face neighbours
    assert path[0].tolist() == [0, 0, 0]


# ---------------------------------------------------------------- sparse convolution and pooling


def random_voxels(rng, clouds=2, side=6, count=40):
    cells = [rng.choice(side**3, count, replace=False) for _ in range(clouds)]
    grid = torch.from_numpy(np.concatenate([np.stack(np.unravel_index(c, (side,) * 3), -1)[:, ::-1] for c in cells]).copy())
    batch = torch.arange(clouds).repeat_interleave(count)
    return grid, batch  # grid columns (x, y, z), every (batch, cell) once


@pytest.mark.parametrize("size", [3, 5])
def test_sparse_conv_equals_dense_conv3d_on_the_active_sites(rng, size):
    torch.manual_seed(0)
    side, cin, cout = 6, 4, 5
    grid, batch = random_voxels(rng, side=side)
    v = voxelize(grid, batch, depth=4)
    conv = SparseConv(cin, cout, size)
    x = torch.randn(len(v), cin)
    got = conv(x, neighbor_table(v, size, depth=4))
    dense = torch.zeros(2, cin, side, side, side)  # (batch, channel, z, y, x)
    dense[v.batch, :, v.grid[:, 2], v.grid[:, 1], v.grid[:, 0]] = x
    weight = conv.weight.permute(2, 1, 0).reshape(cout, cin, size, size, size)
    want = F.conv3d(dense, weight, conv.bias, padding=size // 2)[v.batch, :, v.grid[:, 2], v.grid[:, 1], v.grid[:, 0]]
    torch.testing.assert_close(got, want, atol=1e-5, rtol=1e-5)


def test_neighbor_table_against_a_dictionary(rng):
    grid, batch = random_voxels(rng, side=5, count=30)
    v = voxelize(grid, batch, depth=3)
    assert (v.key[1:] > v.key[:-1]).all() and torch.equal(v.grid[v.inverse], grid) and torch.equal(v.batch[v.inverse], batch)
    where = {(b, *g): i for i, (b, g) in enumerate(zip(v.batch.tolist(), v.grid.tolist()))}
    table = neighbor_table(v, 3, depth=3)
    offsets = kernel_offsets(3).tolist()
    assert offsets[0] == [-1, -1, -1] and offsets[1] == [0, -1, -1] and offsets[3] == [-1, 0, -1] and offsets[9] == [-1, -1, 0]
    for i, (b, g) in enumerate(zip(v.batch.tolist(), v.grid.tolist())):
        for o, d in enumerate(offsets):
            assert table[i, o] == where.get((b, g[0] + d[0], g[1] + d[1], g[2] + d[2]), -1)


def test_segment_reductions(rng):
    x = torch.randn(50, 3)
    seg = torch.from_numpy(rng.integers(0, 7, 50))
    seg[:7] = torch.arange(7)
    for s in range(7):
        torch.testing.assert_close(segment_mean(x, seg, 7)[s], x[seg == s].mean(0))
        assert torch.equal(segment_max(x, seg, 7)[s], x[seg == s].amax(0))


def test_backbone_levels_and_patches(tiny_setup):
    model, template = tiny_setup[0], tiny_setup[1]
    levels, inverses = model.backbone.levels(template.points)
    c = model.config.backbone
    assert len(levels) == len(c.enc_channels) and len(levels[0]) == 2 * 1024
    for fine, coarse, inverse in zip(levels, levels[1:], inverses):
        assert torch.equal(coarse.grid[inverse], fine.grid // c.pool_stride) and torch.equal(coarse.batch[inverse], fine.batch)
    level = levels[1]
    for order in c.orders:
        index, mask, back = level.patches(order, 64)
        rows = index[mask]
        assert sorted(rows.tolist()) == list(range(len(level)))  # every row in exactly one slot
        assert torch.equal(index.flatten()[back], torch.arange(len(level)))
        assert all(len(set(level.batch[index[p][mask[p]]].tolist())) == 1 for p in range(len(index)))  # one cloud per patch
        codes = encode(level.grid, order, c.serialization_depth)
        for b in range(2):
            seq = rows[level.batch[rows] == b]
            assert (codes[seq][1:] > codes[seq][:-1]).all()  # serialized order, codes distinct after pooling
