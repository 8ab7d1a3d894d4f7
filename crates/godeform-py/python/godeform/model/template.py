"""The template side (docs/MODEL.md step 2): visible points of each rendered view and their
image features, computed once per template and cached.

Cameras: intrinsics ``(fx, fy, cx, cy)`` in pixels of the encoder's S x S input image
(pixel (0, 0)'s centre at (0.5, 0.5)), extrinsics ``world_from_camera`` 4x4 ``[R | t]``
with OpenCV axes (x right, y down, z forward). Depth maps hold camera z, 0 for background.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

import godeform

from .config import GODeformConfig

__all__ = ["PreparedTemplate", "Views", "bilinear", "lift", "part_rows", "prepare", "project", "select_visible", "visible"]


@dataclass
class Views:
    """K rendered views of each of B templates."""

    pixels: torch.Tensor
    """(B, K, 3, S, S) encoder inputs (preprocessed)."""
    intrinsics: torch.Tensor
    """(B, K, 4) fx, fy, cx, cy in pixels."""
    world_from_camera: torch.Tensor
    """(B, K, 4, 4)."""
    depth: torch.Tensor
    """(B, K, S, S) rendered camera z, 0 where nothing was drawn."""


@dataclass
class PreparedTemplate:
    """What a deformation needs from a template; cacheable (no gradient flows into it)."""

    points: torch.Tensor
    """(B, N, 3) template points S."""
    world_from_camera: torch.Tensor
    """(B, K, 4, 4) the views' cameras E^k."""
    global_tokens: torch.Tensor
    """(B, K, D) the views' global tokens."""
    visible_index: torch.Tensor
    """(B, K, M) int64 template indices of the selected visible points (0 where padded)."""
    visible_mask: torch.Tensor
    """(B, K, M) bool, False for padding."""
    visible_features: torch.Tensor
    """(B, K, M, D) lifted patch features f_vis^k (0 where padded)."""
    parts: torch.Tensor | None = None
    """(B, N) int64 rows of ``part_embed`` (:func:`part_rows`: 0 for an unknown part), for a
    network with ``part_labels``; None: every point unknown."""

    def to(self, device) -> PreparedTemplate:
        """A copy with every tensor on ``device``."""
        return PreparedTemplate(**{k: None if v is None else v.to(device) for k, v in vars(self).items()})


def part_rows(names, vocabulary: tuple[str, ...], count: int) -> torch.Tensor:
    """(count,) int64: each point's row of the part-label embedding for its part name in
    ``names`` (``count`` strings, or None for a template without labels: all 0): 1 + the
    name's index in ``vocabulary``, 0 (unknown) for a name outside it."""
    if names is None:
        return torch.zeros(count, dtype=torch.long)
    if len(names) != count:
        raise ValueError(f"{len(names)} part names for {count} template points")
    index = {n: i + 1 for i, n in enumerate(vocabulary)}
    return torch.tensor([index.get(n, 0) for n in names], dtype=torch.long)


def project(points: torch.Tensor, intrinsics: torch.Tensor, world_from_camera: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Pixels (N, 2) (u, v) and camera depths z (N,) of ``points`` (N, 3), in float32 in this
    order: ``d = p - t``; ``c_i = (d_x R[0, i] + d_y R[1, i]) + d_z R[2, i]``;
    ``u = fx (c_x / z) + cx``, ``v = fy (c_y / z) + cy``."""
    r, t = world_from_camera[:3, :3], world_from_camera[:3, 3]
    d = points - t
    c = d[:, 0:1] * r[0] + d[:, 1:2] * r[1] + d[:, 2:3] * r[2]
    z = c[:, 2]
    u = intrinsics[0] * (c[:, 0] / z) + intrinsics[2]
    v = intrinsics[1] * (c[:, 1] / z) + intrinsics[3]
    return torch.stack((u, v), dim=-1), z


def visible(uv: torch.Tensor, z: torch.Tensor, depth: torch.Tensor, tolerance: float) -> torch.Tensor:
    """(N,) bool: in front of the camera (z > 0), inside the image (0 <= u < W, 0 <= v < H),
    on a drawn pixel ``depth[floor(v), floor(u)] > 0`` and within ``tolerance`` of it."""
    h, w = depth.shape
    inside = (z > 0) & (uv[:, 0] >= 0) & (uv[:, 0] < w) & (uv[:, 1] >= 0) & (uv[:, 1] < h)
    col = torch.floor(uv[:, 0]).long().clamp(0, w - 1)
    row = torch.floor(uv[:, 1]).long().clamp(0, h - 1)
    d = depth[row, col]
    return inside & (d > 0) & ((z - d).abs() <= tolerance)


def select_visible(points: torch.Tensor, visible_mask: torch.Tensor, count: int) -> tuple[torch.Tensor, torch.Tensor]:
    """``count`` of the visible points: all of them in index order when there are at most
    ``count`` (then padded with index 0, mask False), else farthest point sampling among
    them (in index order) from the first. Returns ``(index (count,), mask (count,))``."""
    candidates = torch.nonzero(visible_mask).squeeze(1)
    index = torch.zeros(count, dtype=torch.long, device=points.device)
    mask = torch.zeros(count, dtype=torch.bool, device=points.device)
    if len(candidates) > count:
        cloud = np.ascontiguousarray(points[candidates].detach().to("cpu", torch.float32).numpy())
        chosen = torch.from_numpy(godeform.farthest_point_sampling(cloud, count, 0)).to(points.device)
        candidates = candidates[chosen]
    index[: len(candidates)] = candidates
    mask[: len(candidates)] = True
    return index, mask


def bilinear(grid: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
    """Bilinear samples of ``grid`` (B, H, W, C) at ``points`` (B, N, 2) given as (x, y) in
    grid units (cell centres at integers), clamped to [0, W-1] x [0, H-1]: with ``x0 =
    floor(x)``, ``x1 = min(x0 + 1, W - 1)``, ``fx = x - x0`` (same for y), ``(g00 (1-fx) +
    g01 fx)(1-fy) + (g10 (1-fx) + g11 fx) fy`` -- PyTorch's ``grid_sample(align_corners=
    False, padding_mode="border")``. Out: (B, N, C)."""
    b, h, w, c = grid.shape
    x = points[..., 0].clamp(0, w - 1)
    y = points[..., 1].clamp(0, h - 1)
    x0, y0 = torch.floor(x), torch.floor(y)
    fx, fy = (x - x0)[..., None], (y - y0)[..., None]
    x0, y0 = x0.long(), y0.long()
    x1, y1 = (x0 + 1).clamp(max=w - 1), (y0 + 1).clamp(max=h - 1)
    flat = grid.reshape(b, h * w, c)

    def at(yy, xx):
        return torch.gather(flat, 1, (yy * w + xx)[..., None].expand(-1, -1, c))

    return (at(y0, x0) * (1 - fx) + at(y0, x1) * fx) * (1 - fy) + (at(y1, x0) * (1 - fx) + at(y1, x1) * fx) * fy


def lift(patch_tokens: torch.Tensor, uv: torch.Tensor, grid_size: int, patch: int) -> torch.Tensor:
    """Features (B, N, D) at pixels ``uv`` (B, N, 2) of patch tokens (B, grid^2, D) (row-major
    grid): bilinear at grid coordinates ``u / patch - 0.5``, ``v / patch - 0.5``."""
    grid = patch_tokens.reshape(patch_tokens.shape[0], grid_size, grid_size, -1)
    return bilinear(grid, uv / patch - 0.5)


def check_shape(name: str, x: torch.Tensor, shape: tuple) -> None:
    """Raises ``ValueError`` naming ``name`` unless ``x`` is a float32 tensor of ``shape``
    (``None`` matches any size)."""
    fits = isinstance(x, torch.Tensor) and x.dim() == len(shape) and all(w is None or w == n for w, n in zip(shape, x.shape))
    if not fits or x.dtype != torch.float32:
        got = f"{x.dtype} {tuple(x.shape)}" if isinstance(x, torch.Tensor) else type(x).__name__
        raise ValueError(f"{name} must be a float32 tensor of shape {shape}, got {got}")


@torch.no_grad()
def prepare(encode, points: torch.Tensor, views: Views, config: GODeformConfig) -> PreparedTemplate:
    """Encodes the views with ``encode`` (pixels (n, 3, S, S) -> (patch tokens, global
    tokens)), keeps M visible points per view (:func:`visible` with the configured depth
    tolerance, :func:`select_visible`) and lifts their features (:func:`lift`; zeros where
    padded). Shapes must be those of ``config`` (N points, K views, S pixels)."""
    t, patch = config.template, config.encoder.patch_size
    check_shape("points", points, (None, t.num_points, 3))
    b, k, s, count = points.shape[0], t.num_views, config.encoder.image_size, t.num_visible
    check_shape("views.pixels", views.pixels, (b, k, 3, s, s))
    check_shape("views.intrinsics", views.intrinsics, (b, k, 4))
    check_shape("views.world_from_camera", views.world_from_camera, (b, k, 4, 4))
    check_shape("views.depth", views.depth, (b, k, s, s))
    tokens, global_tokens = encode(views.pixels.flatten(0, 1))
    tokens = tokens.reshape(b, k, *tokens.shape[1:])
    index = torch.zeros(b, k, count, dtype=torch.long, device=points.device)
    mask = torch.zeros(b, k, count, dtype=torch.bool, device=points.device)
    uv = torch.zeros(b, k, count, 2, device=points.device)
    for i in range(b):
        for j in range(k):
            pixels, z = project(points[i], views.intrinsics[i, j], views.world_from_camera[i, j])
            index[i, j], mask[i, j] = select_visible(points[i], visible(pixels, z, views.depth[i, j], t.depth_tolerance), count)
            uv[i, j] = pixels[index[i, j]]
    features = lift(tokens.flatten(0, 1), uv.flatten(0, 1), s // patch, patch).reshape(b, k, count, -1)
    return PreparedTemplate(
        points=points,
        world_from_camera=views.world_from_camera,
        global_tokens=global_tokens.reshape(b, k, -1),
        visible_index=index,
        visible_mask=mask,
        visible_features=features * mask[..., None],
    )
