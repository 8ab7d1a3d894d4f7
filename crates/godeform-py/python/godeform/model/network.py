"""The GODeform network (DESIGN.md "The model"), the reference the Rust inference follows.

Module tree (= weight keys): ``encoder`` (:class:`ViT`, HF names), ``pose_embed``,
``aggregation``, ``geometry``, ``alignment``, ``time_embed``, ``backbone``.

A deformation: :meth:`GODeform.prepare_template` once per template (cacheable), then
:meth:`GODeform.encode` of the target image, :meth:`GODeform.condition` and one or more
:meth:`GODeform.velocity` steps (:meth:`GODeform.forward` does the last two).
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from .backbone import Backbone
from .config import GODeformConfig, StreamConfig
from .geometry import GeometryEncoder, gather_points, propagate
from .template import PreparedTemplate, Views, prepare
from .transformer import Block
from .vit import ViT

__all__ = ["GODeform", "relative_poses"]

IDENTITY_POSE = (1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0)


def relative_poses(world_from_camera: torch.Tensor, primary: torch.Tensor) -> torch.Tensor:
    """Step 4's pose vectors (B, K, 12): ``P^k = (E^{k*})^-1 E^k`` for cameras (B, K, 4, 4)
    and primary views (B,), its rows 0-2 ``[R | t]`` flattened row-major. The inverse is
    the rigid one, ``[R^T | -R^T t]``, and ``P^k`` a float32 4x4 matrix product."""
    e = world_from_camera[torch.arange(world_from_camera.shape[0]), primary]
    r_t = e[:, :3, :3].transpose(1, 2)
    inverse = torch.zeros_like(e)
    inverse[:, :3, :3] = r_t
    inverse[:, :3, 3] = -(r_t @ e[:, :3, 3:]).squeeze(-1)
    inverse[:, 3, 3] = 1.0
    return (inverse[:, None] @ world_from_camera)[:, :, :3, :].flatten(2)


class Aggregation(nn.Module):
    """View-adaptive aggregation (step 5): ``q0 = in_proj(f_vis^{k*} + e*)``, keys/values
    ``in_proj(f_vis^k + e^k)`` of all K M visible points (padded ones masked); ``cross``
    block, then ``layers`` self-attention blocks over the M primary tokens (padded keys
    masked); ``F_partial = F_fused + q0``."""

    def __init__(self, dim: int, s: StreamConfig, eps: float):
        super().__init__()
        self.in_proj = nn.Linear(dim, s.width)
        self.cross = Block(s.width, s.heads, s.mlp_ratio, eps, context_dim=s.width)
        self.layers = nn.ModuleList(Block(s.width, s.heads, s.mlp_ratio, eps) for _ in range(s.aggregation_layers))

    def forward(self, queries: torch.Tensor, keys: torch.Tensor, key_mask: torch.Tensor, query_mask: torch.Tensor) -> torch.Tensor:
        q0 = self.in_proj(queries)
        x = self.cross(q0, self.in_proj(keys), key_mask)
        for layer in self.layers:
            x = layer(x, key_mask=query_mask)
        return x + q0


class Alignment(nn.Module):
    """Semantic alignment (step 8): ``cross`` block from F_complete (B, N, width) to
    ``target_proj`` of the target's patch tokens, then ``layers`` self-attention blocks:
    the condition c (B, N, width)."""

    def __init__(self, dim: int, s: StreamConfig, eps: float):
        super().__init__()
        self.target_proj = nn.Linear(dim, s.width)
        self.cross = Block(s.width, s.heads, s.mlp_ratio, eps, context_dim=s.width)
        self.layers = nn.ModuleList(Block(s.width, s.heads, s.mlp_ratio, eps) for _ in range(s.alignment_layers))

    def forward(self, f_complete: torch.Tensor, target_tokens: torch.Tensor) -> torch.Tensor:
        x = self.cross(f_complete, self.target_proj(target_tokens))
        for layer in self.layers:
            x = layer(x)
        return x


class TimeEmbedding(nn.Module):
    """``fc2(silu(fc1([cos(a), sin(a)])))`` with ``a_m = (t * scale) f_m``,
    ``f_m = exp(-ln(max_period) m / half)`` for m < half = frequency_dim / 2 (float32)."""

    def __init__(self, frequency_dim: int, max_period: float, scale: float, width: int):
        super().__init__()
        self.frequency_dim, self.max_period, self.scale = frequency_dim, max_period, scale
        self.fc1 = nn.Linear(frequency_dim, width)
        self.fc2 = nn.Linear(width, width)

    def forward(self, t: torch.Tensor) -> torch.Tensor:
        half = self.frequency_dim // 2
        freq = torch.exp(-math.log(self.max_period) * torch.arange(half, dtype=torch.float32, device=t.device) / half)
        a = (t * self.scale)[:, None] * freq[None]
        return self.fc2(F.silu(self.fc1(torch.cat((torch.cos(a), torch.sin(a)), dim=-1))))


class GODeform(nn.Module):
    """The network. The encoder is frozen (``requires_grad`` False); everything else trains."""

    def __init__(self, config: GODeformConfig):
        super().__init__()
        config.validate()
        self.config = config
        c = config
        dim, width, eps = c.encoder.hidden_size, c.stream.width, c.layer_norm_eps
        self.encoder = ViT(c.encoder).requires_grad_(False)
        self.pose_embed = nn.Linear(12, dim)
        self.aggregation = Aggregation(dim, c.stream, eps)
        self.geometry = GeometryEncoder(c.geometry, eps)
        self.alignment = Alignment(dim, c.stream, eps)
        self.time_embed = TimeEmbedding(c.time.frequency_dim, c.time.max_period, c.time.scale, c.time.width)
        self.backbone = Backbone(3 + width + c.time.width, c.backbone, eps)

    def encode(self, pixels: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Encoder inputs (B, 3, S, S) -> (patch tokens (B, (S/patch)^2, D), global (B, D))."""
        return self.encoder(pixels)

    def prepare_template(self, points: torch.Tensor, views: Views) -> PreparedTemplate:
        """Step 2 for templates ``points`` (B, N, 3) and their ``views`` (see :mod:`template`)."""
        return prepare(self.encode, points, views, self.config)

    def condition(self, template: PreparedTemplate, target_tokens: torch.Tensor, target_global: torch.Tensor) -> torch.Tensor:
        """Steps 3 to 8: the condition c (B, N, width) from a prepared template and the
        target's patch tokens (B, T, D) and global token (B, D).

        3. k* = argmax_k of ``normalize(global_k) . normalize(target_global)`` (first
           maximum on ties).
        4. e^k = ``pose_embed(relative_poses)``, e* = ``pose_embed(identity [I | 0])``.
        5. :class:`Aggregation`; 6. G = ``geometry(points)``; 7. :func:`propagate` with the
           G rows of the primary view's visible points and its mask; 8. :class:`Alignment`.
        """
        b = template.points.shape[0]
        rows = torch.arange(b, device=template.points.device)
        similarity = (F.normalize(template.global_tokens, dim=-1) @ F.normalize(target_global, dim=-1)[:, :, None]).squeeze(-1)
        primary = similarity.argmax(dim=-1)
        e = self.pose_embed(relative_poses(template.world_from_camera, primary))
        e_star = self.pose_embed(torch.tensor(IDENTITY_POSE, device=e.device))
        features, mask = template.visible_features, template.visible_mask
        queries = features[rows, primary] + e_star
        keys = (features + e[:, :, None, :]).flatten(1, 2)
        primary_mask = mask[rows, primary]
        partial = self.aggregation(queries, keys, mask.flatten(1, 2), primary_mask)
        g = self.geometry(template.points)
        g_vis = gather_points(g, template.visible_index[rows, primary])
        complete = propagate(g, g_vis, partial, primary_mask, self.config.propagation.tau)
        return self.alignment(complete, target_tokens)

    def velocity(self, x: torch.Tensor, t: torch.Tensor, c: torch.Tensor) -> torch.Tensor:
        """v(x_t, t, c) (B, N, 3) for points ``x`` (B, N, 3), times ``t`` (B,) in [0, 1]: the
        backbone over per-point inputs ``[x, c, time_embed(t)]`` (concatenated in that order)."""
        temb = self.time_embed(t)[:, None, :].expand(-1, x.shape[1], -1)
        return self.backbone(x, torch.cat((x, c, temb), dim=-1))

    def forward(self, template: PreparedTemplate, target_tokens: torch.Tensor, target_global: torch.Tensor, steps: int = 1) -> torch.Tensor:
        """The deformed template T (B, N, 3): ``steps`` Euler steps of the flow from x = S,
        ``x += (1 / steps) v(x, i / steps, c)`` for i = 0..steps-1; one step is S + v(S, 0, c)."""
        if steps < 1:
            raise ValueError(f"steps must be at least 1, got {steps}")
        c = self.condition(template, target_tokens, target_global)
        x = template.points
        for i in range(steps):
            t = torch.full((x.shape[0],), i / steps, device=x.device)
            x = x + (1.0 / steps) * self.velocity(x, t, c)
        return x
