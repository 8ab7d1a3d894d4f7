"""The GODeform network (docs/MODEL.md), the reference the Rust inference follows.

Module tree (= weight keys): ``encoder`` (:class:`ViT`, HF names), ``pose_embed``,
``aggregation``, ``geometry``, ``part_embed`` (only with ``config.part_labels``),
``alignment``, ``time_embed``, ``backbone``. The ablation
switches of ``config.ablation`` (:class:`~godeform.model.config.AblationConfig`) drop
``pose_embed`` or ``geometry`` and swap ``alignment`` for :class:`FiLMAlignment`; with all
switches on (the default) the module tree and forward pass are the full network's.

A deformation: :meth:`GODeform.prepare_template` once per template (cacheable), then
:meth:`GODeform.encode` of the target image, :meth:`GODeform.condition` and one or more
:meth:`GODeform.velocity` steps (:meth:`GODeform.forward` does the last two).
"""

from __future__ import annotations

import dataclasses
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

__all__ = ["GODeform", "FiLMAlignment", "mean_fill", "relative_poses"]

VIEW_FIELDS = ("world_from_camera", "global_tokens", "visible_index", "visible_mask", "visible_features")
"""The :class:`PreparedTemplate` fields with a view axis (axis 1)."""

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
    masked); ``F_partial = F_fused + q0``, the blocks' own residual carrying q0 once,
    plus q0 again when ``aggregation_residual`` (:class:`StreamConfig`)."""

    def __init__(self, dim: int, s: StreamConfig, eps: float):
        super().__init__()
        self.in_proj = nn.Linear(dim, s.width)
        self.cross = Block(s.width, s.heads, s.mlp_ratio, eps, context_dim=s.width)
        self.layers = nn.ModuleList(Block(s.width, s.heads, s.mlp_ratio, eps) for _ in range(s.aggregation_layers))
        self.residual = s.aggregation_residual

    def forward(self, queries: torch.Tensor, keys: torch.Tensor, key_mask: torch.Tensor, query_mask: torch.Tensor) -> torch.Tensor:
        q0 = self.in_proj(queries)
        x = self.cross(q0, self.in_proj(keys), key_mask)
        for layer in self.layers:
            x = layer(x, key_mask=query_mask)
        return x + q0 if self.residual else x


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


class FiLMAlignment(nn.Module):
    """The "no relational alignment" ablation of step 8: FiLM by pooled target features,
    ``(gamma, beta) = target_proj(mean_t tokens_t)`` (split in halves of ``width``),
    ``x = F_complete (1 + gamma) + beta``, then ``layers`` self-attention blocks."""

    def __init__(self, dim: int, s: StreamConfig, eps: float):
        super().__init__()
        self.target_proj = nn.Linear(dim, 2 * s.width)
        self.layers = nn.ModuleList(Block(s.width, s.heads, s.mlp_ratio, eps) for _ in range(s.alignment_layers))

    def forward(self, f_complete: torch.Tensor, target_tokens: torch.Tensor) -> torch.Tensor:
        gamma, beta = self.target_proj(target_tokens.mean(dim=1)).chunk(2, dim=-1)
        x = f_complete * (1 + gamma[:, None, :]) + beta[:, None, :]
        for layer in self.layers:
            x = layer(x)
        return x


class MeanFusion(nn.Module):
    """The paper's "w/o PoseAware" ablation of step 5: ``F_partial`` (B, M, width) of the
    primary view's visible points, each the mean of ``in_proj`` of its lifted features over
    the views that see it (a point seen by no other view keeps its own)."""

    def __init__(self, dim: int, s: StreamConfig):
        super().__init__()
        self.in_proj = nn.Linear(dim, s.width)

    def forward(self, template: PreparedTemplate, primary: torch.Tensor) -> torch.Tensor:
        b, k, m, _ = template.visible_features.shape
        n = template.points.shape[1]
        projected = self.in_proj(template.visible_features) * template.visible_mask[..., None]
        rows = torch.where(template.visible_mask, template.visible_index, n).reshape(b, k * m)  # padding to a spare row
        width = projected.shape[-1]
        sums = projected.new_zeros(b, n + 1, width).scatter_add(1, rows[..., None].expand(-1, -1, width), projected.reshape(b, k * m, width))
        counts = projected.new_zeros(b, n + 1).scatter_add(1, rows, template.visible_mask.reshape(b, k * m).to(projected.dtype))
        mean = sums / counts.clamp(min=1)[..., None]
        index = template.visible_index[torch.arange(b, device=primary.device), primary]
        return gather_points(mean, index)


def mean_fill(partial: torch.Tensor, index: torch.Tensor, mask: torch.Tensor, num_points: int) -> torch.Tensor:
    """The "no propagation" ablation of step 7: features (B, N, D) where the visible points
    ``index`` (B, M) (``mask`` True) keep their rows of ``partial`` (B, M, D) and every other
    point gets the mean of those rows (zeros when none is visible)."""
    b, m, d = partial.shape
    weights = mask.to(partial.dtype)[..., None]
    mean = (partial * weights).sum(dim=1) / weights.sum(dim=1).clamp(min=1)
    out = mean[:, None, :].expand(b, num_points + 1, d)
    rows = torch.where(mask, index, num_points)  # padding goes to a spare row, then dropped
    return out.scatter(1, rows[..., None].expand(-1, -1, d), partial)[:, :num_points]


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
        a = c.ablation
        self.encoder = ViT(c.encoder).requires_grad_(False)
        if a.pose_embedding and a.pose_aware_fusion:
            self.pose_embed = nn.Linear(12, dim)
        self.aggregation = Aggregation(dim, c.stream, eps) if a.pose_aware_fusion else MeanFusion(dim, c.stream)
        if a.propagation:
            self.geometry = GeometryEncoder(c.geometry, eps)
        if c.part_labels:
            # Zeros: a network fine-tuned from weights without part labels starts as that network.
            self.part_embed = nn.Embedding(len(c.part_labels) + 1, width)
            nn.init.zeros_(self.part_embed.weight)
        self.alignment = Alignment(dim, c.stream, eps) if a.relational_alignment else FiLMAlignment(dim, c.stream, eps)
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
           G rows of the primary view's visible points and its mask; 7b. with
           ``part_labels``, F_complete += ``part_embed(template.parts)`` (row 0, unknown,
           for every point when ``parts`` is None); 8. :class:`Alignment`.

        The ablation switches (``config.ablation``) change: 2. view 0 alone
        (``multi_view_template``); 3. k* = 0 (``primary_view_selection``, and
        ``primary_view_query``, whose query is then the views' mean); 4. e^k = e* = 0
        (``pose_embedding``); 5. keys and values from view k* only (``view_aggregation``),
        :class:`MeanFusion` instead of 4-5 (``pose_aware_fusion``); 6-7. :func:`mean_fill`
        instead (``propagation``); 8. :class:`FiLMAlignment` (``relational_alignment``).
        """
        a = self.config.ablation
        if not a.multi_view_template:
            template = dataclasses.replace(template, **{f: getattr(template, f)[:, :1] for f in VIEW_FIELDS})
        b = template.points.shape[0]
        rows = torch.arange(b, device=template.points.device)
        if a.primary_view_selection and a.primary_view_query and a.multi_view_template:
            similarity = (F.normalize(template.global_tokens, dim=-1) @ F.normalize(target_global, dim=-1)[:, :, None]).squeeze(-1)
            primary = similarity.argmax(dim=-1)
        else:
            primary = torch.zeros(b, dtype=torch.long, device=rows.device)
        features, mask = template.visible_features, template.visible_mask
        primary_mask = mask[rows, primary]
        if not a.pose_aware_fusion:
            partial = self.aggregation(template, primary)
        else:
            if a.pose_embedding:
                e = self.pose_embed(relative_poses(template.world_from_camera, primary))
                e_star = self.pose_embed(torch.tensor(IDENTITY_POSE, device=e.device))
            else:
                e = torch.zeros(*features.shape[:2], features.shape[-1], device=features.device)
                e_star = torch.zeros(features.shape[-1], device=features.device)
            if a.primary_view_query:
                queries = features[rows, primary]
            else:
                weights = mask.to(features.dtype)[..., None]
                queries = (features * weights).sum(1) / weights.sum(1).clamp(min=1)
            queries = queries + e_star
            if a.view_aggregation:
                keys = (features + e[:, :, None, :]).flatten(1, 2)
                partial = self.aggregation(queries, keys, mask.flatten(1, 2), primary_mask)
            else:
                partial = self.aggregation(queries, features[rows, primary] + e[rows, primary][:, None, :], primary_mask, primary_mask)
        if a.propagation:
            g = self.geometry(template.points)
            g_vis = gather_points(g, template.visible_index[rows, primary])
            complete = propagate(g, g_vis, partial, primary_mask, self.config.propagation.tau)
        else:
            complete = mean_fill(partial, template.visible_index[rows, primary], primary_mask, template.points.shape[1])
        if self.config.part_labels:
            parts = template.parts
            if parts is None:
                parts = torch.zeros(template.points.shape[:2], dtype=torch.long, device=complete.device)
            complete = complete + self.part_embed(parts)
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
