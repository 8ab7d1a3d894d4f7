"""The geometric encoder (docs/MODEL.md step 6, Point-MAE style) and geometry-guided propagation
(step 7).

Neighbourhoods come from the Rust core (``godeform.farthest_point_sampling`` from point 0,
``godeform.knn``: exact, nearest first, ties to the lower index, squared distances as
``dx*dx + dy*dy + dz*dz`` in float32), so that the Rust inference finds the same ones.
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

import godeform

from .config import GeometryConfig
from .transformer import Block, Mlp, attend

__all__ = ["GeometryEncoder", "PointNet", "knn", "propagate"]


def _cloud(x: torch.Tensor) -> np.ndarray:
    return np.ascontiguousarray(x.detach().to("cpu", torch.float32).numpy())


def knn(points: torch.Tensor, queries: torch.Tensor, k: int) -> tuple[torch.Tensor, torch.Tensor]:
    """The ``k`` nearest of ``points`` (B, N, 3) to each of ``queries`` (B, Q, 3):
    ``(indices (B, Q, k) int64, squared distances (B, Q, k) float32)``, nearest first."""
    found = [godeform.knn(_cloud(p), _cloud(q), k) for p, q in zip(points, queries)]
    idx = torch.from_numpy(np.stack([f[0] for f in found])).to(points.device)
    d2 = torch.from_numpy(np.stack([f[1] for f in found])).to(points.device)
    return idx, d2


def gather_points(x: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """Rows ``idx`` (B, ...) of ``x`` (B, N, C) -> (B, ..., C)."""
    flat = idx.reshape(idx.shape[0], -1)
    out = torch.gather(x, 1, flat[..., None].expand(-1, -1, x.shape[-1]))
    return out.reshape(*idx.shape, x.shape[-1])


def propagate(g_all: torch.Tensor, g_vis: torch.Tensor, f_vis: torch.Tensor, mask: torch.Tensor, tau: float) -> torch.Tensor:
    """Geometry-guided propagation: ``out_j = sum_i softmax_i(cos(g_j, g_i) / tau) f_i`` for
    every point j of ``g_all`` (B, N, C) over the visible points i of ``g_vis`` (B, M, C)
    with features ``f_vis`` (B, M, D); padded points (``mask`` (B, M) False) get no weight.
    Cosines are dot products of ``F.normalize``d rows (eps 1e-12). Out: (B, N, D)."""
    return attend(F.normalize(g_all, dim=-1), F.normalize(g_vis, dim=-1), f_vis, heads=1, key_mask=mask, scale=1.0 / tau)


class PointNet(nn.Module):
    """Point-MAE's mini-PointNet token of a group of relative positions (B, G, S, 3):
    ``h = fc2(relu(fc1(p)))``; ``h = [max_S h, h]`` (the group maximum first);
    ``fc4(relu(fc3(h)))`` and its maximum over the group -> (B, G, width)."""

    def __init__(self, widths: tuple[int, ...], width: int):
        super().__init__()
        a, b, c = widths
        self.fc1 = nn.Linear(3, a)
        self.fc2 = nn.Linear(a, b)
        self.fc3 = nn.Linear(2 * b, c)
        self.fc4 = nn.Linear(c, width)

    def forward(self, groups: torch.Tensor) -> torch.Tensor:
        h = self.fc2(F.relu(self.fc1(groups)))
        h = torch.cat((h.amax(dim=2, keepdim=True).expand_as(h), h), dim=-1)
        return self.fc4(F.relu(self.fc3(h))).amax(dim=2)


class GeometryEncoder(nn.Module):
    """Per-point geometric features G (B, N, out_dim) of template points (B, N, 3).

    1. ``num_groups`` centres by farthest point sampling from point 0; each centre's
       ``group_size`` nearest points (itself first), relative to the centre.
    2. Tokens ``group_embed`` (:class:`PointNet`); positions ``pos_embed(centre)``
       (Linear, GELU, Linear), added before every block: ``x = block(x + pos)``.
    3. ``depth`` pre-norm self-attention blocks, then ``norm``.
    4. Decoder: each point's ``interp_k`` nearest centres weighted by ``w = 1 / (d^2 +
       interp_eps)`` normalised to sum 1, ``sum_k w_k token_k`` (a (1, k) x (k, width)
       product per point), concatenated with the point's xyz -> ``decoder`` (Linear,
       GELU, Linear).
    """

    def __init__(self, g: GeometryConfig, eps: float):
        super().__init__()
        self.config = g
        self.group_embed = PointNet(g.pointnet_widths, g.width)
        self.pos_embed = Mlp(3, g.pos_hidden, g.width)
        self.layers = nn.ModuleList(Block(g.width, g.heads, g.mlp_ratio, eps) for _ in range(g.depth))
        self.norm = nn.LayerNorm(g.width, eps=eps)
        self.decoder = Mlp(g.width + 3, g.width, g.out_dim)

    def forward(self, points: torch.Tensor) -> torch.Tensor:
        g = self.config
        clouds = [_cloud(p) for p in points]
        centre_idx = torch.from_numpy(np.stack([godeform.farthest_point_sampling(p, g.num_groups, 0) for p in clouds])).to(points.device)
        centres = gather_points(points, centre_idx)
        group_idx, _ = knn(points, centres, g.group_size)
        groups = gather_points(points, group_idx) - centres[:, :, None, :]
        x = self.group_embed(groups)
        pos = self.pos_embed(centres)
        for layer in self.layers:
            x = layer(x + pos)
        x = self.norm(x)
        near, d2 = knn(centres, points, g.interp_k)
        w = 1.0 / (d2 + g.interp_eps)
        w = w / w.sum(dim=-1, keepdim=True)
        interp = (w[:, :, None, :] @ gather_points(x, near)).squeeze(2)
        return self.decoder(torch.cat((interp, points), dim=-1))
