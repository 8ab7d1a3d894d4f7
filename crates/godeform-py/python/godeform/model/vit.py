"""The image encoder (docs/MODEL.md step 1): a ViT with the exact parameter names of Hugging
Face ``DINOv3ViTModel`` (``kind="dinov3"``) or ``Dinov2Model`` (``kind="dinov2"``), so that
``load_state_dict`` accepts their safetensors files directly (images are prepared for it by
:mod:`godeform.model.preprocessing`).

Both variants: patch embedding (a Conv2d with stride = kernel = patch), a CLS token (then,
for dinov3, the register tokens) before the patch tokens in row-major (y, x) order, pre-norm
layers ``x += ls1 * attn(norm1(x)); x += ls2 * mlp(norm2(x))`` with GELU (erf) MLPs, and a
final layer norm. Positions: dinov3 rotates the queries and keys of the patch tokens (2-D
RoPE, :func:`rope_tables`); dinov2 adds absolute position embeddings, bicubically
interpolated to the patch grid (:func:`interpolate_positions`).
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from .config import EncoderConfig
from .transformer import Attention, Mlp, attend

__all__ = ["ViT", "interpolate_positions", "rope_tables"]


def rope_tables(h: int, w: int, head_dim: int, theta: float) -> tuple[torch.Tensor, torch.Tensor]:
    """DINOv3's rotary tables for an ``h`` x ``w`` patch grid: ``(cos, sin)``, each
    (h*w, head_dim) float32, rows in row-major patch order.

    Patch centres ``c_y = 2 (i + 0.5) / h - 1`` and ``c_x = 2 (j + 0.5) / w - 1``;
    frequencies ``f_m = 1 / theta ** (4 m / head_dim)`` for m < head_dim / 4; angles
    ``2 pi c_y f_m`` then ``2 pi c_x f_m`` (head_dim / 2 values), repeated twice.
    """
    freq = 1 / theta ** torch.arange(0, 1, 4 / head_dim, dtype=torch.float32)
    ys = torch.arange(0.5, h, dtype=torch.float32) / h
    xs = torch.arange(0.5, w, dtype=torch.float32) / w
    coords = torch.stack(torch.meshgrid(ys, xs, indexing="ij"), dim=-1).flatten(0, 1)
    coords = 2.0 * coords - 1.0
    angles = (2 * math.pi * coords[:, :, None] * freq[None, None, :]).flatten(1, 2).tile(2)
    return torch.cos(angles), torch.sin(angles)


def interpolate_positions(positions: torch.Tensor, grid: int, h: int, w: int, square: bool) -> torch.Tensor:
    """DINOv2's position embeddings (1, 1 + grid^2, D) for an ``h`` x ``w`` patch grid:
    the CLS row, then the grid resized by ``F.interpolate(mode="bicubic",
    align_corners=False)`` (Keys' cubic with a = -0.75, edge-clamped) to (h, w), row-major.
    Returned unchanged when ``h * w == grid^2`` and the image is ``square`` (as HF does)."""
    if h * w == grid * grid and square:
        return positions
    dim = positions.shape[-1]
    patch = positions[:, 1:].reshape(1, grid, grid, dim).permute(0, 3, 1, 2)
    patch = F.interpolate(patch, size=(h, w), mode="bicubic", align_corners=False)
    return torch.cat((positions[:, :1], patch.permute(0, 2, 3, 1).reshape(1, h * w, dim)), dim=1)


class LayerScale(nn.Module):
    """``x * lambda1`` per channel."""

    def __init__(self, dim: int, value: float):
        super().__init__()
        self.lambda1 = nn.Parameter(torch.full((dim,), value))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x * self.lambda1


class Dinov3Mlp(nn.Module):
    """``down_proj(gelu(up_proj(x)))``."""

    def __init__(self, dim: int, hidden: int, bias: bool):
        super().__init__()
        self.up_proj = nn.Linear(dim, hidden, bias=bias)
        self.down_proj = nn.Linear(hidden, dim, bias=bias)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.down_proj(F.gelu(self.up_proj(x)))


class Dinov2SelfAttention(nn.Module):
    """The ``query``, ``key`` and ``value`` projections of ``Dinov2SelfAttention``."""

    def __init__(self, dim: int, bias: bool):
        super().__init__()
        self.query = nn.Linear(dim, dim, bias=bias)
        self.key = nn.Linear(dim, dim, bias=bias)
        self.value = nn.Linear(dim, dim, bias=bias)


class Dinov2SelfOutput(nn.Module):
    """The output projection ``dense``."""

    def __init__(self, dim: int):
        super().__init__()
        self.dense = nn.Linear(dim, dim)


class Dinov2Attention(nn.Module):
    """Self-attention under DINOv2's names: ``attention.{query,key,value}``, ``output.dense``."""

    def __init__(self, dim: int, heads: int, bias: bool):
        super().__init__()
        self.heads = heads
        self.attention = Dinov2SelfAttention(dim, bias)
        self.output = Dinov2SelfOutput(dim)

    def forward(self, x: torch.Tensor, rope: None = None) -> torch.Tensor:
        """``rope`` is always None: DINOv2 positions are absolute (in the embeddings)."""
        a = self.attention
        return self.output.dense(attend(a.query(x), a.key(x), a.value(x), self.heads))


class ViTLayer(nn.Module):
    """One pre-norm layer with layer scale; attention and MLP named as in HF's model."""

    def __init__(self, c: EncoderConfig):
        super().__init__()
        d = c.hidden_size
        self.norm1 = nn.LayerNorm(d, eps=c.layer_norm_eps)
        if c.kind == "dinov3":
            self.attention = Attention(d, c.num_heads, query_bias=c.query_bias, key_bias=c.key_bias, value_bias=c.value_bias, proj_bias=c.proj_bias)
        else:
            self.attention = Dinov2Attention(d, c.num_heads, c.query_bias)
        self.layer_scale1 = LayerScale(d, c.layerscale_value)
        self.norm2 = nn.LayerNorm(d, eps=c.layer_norm_eps)
        self.mlp = Dinov3Mlp(d, c.intermediate_size, c.mlp_bias) if c.kind == "dinov3" else Mlp(d, c.intermediate_size)
        self.layer_scale2 = LayerScale(d, c.layerscale_value)

    def forward(self, x: torch.Tensor, rope: tuple | None) -> torch.Tensor:
        x = x + self.layer_scale1(self.attention(self.norm1(x), rope=rope))
        return x + self.layer_scale2(self.mlp(self.norm2(x)))


class Dinov3Embeddings(nn.Module):
    """CLS token, register tokens and the patch embedding of ``DINOv3ViTEmbeddings``."""

    def __init__(self, c: EncoderConfig):
        super().__init__()
        d = c.hidden_size
        self.cls_token = nn.Parameter(torch.zeros(1, 1, d))
        if c.mask_token:
            self.mask_token = nn.Parameter(torch.zeros(1, 1, d))
        self.register_tokens = nn.Parameter(torch.zeros(1, c.num_register_tokens, d))
        self.patch_embeddings = nn.Conv2d(3, d, kernel_size=c.patch_size, stride=c.patch_size)

    def forward(self, pixels: torch.Tensor) -> torch.Tensor:
        b = pixels.shape[0]
        patches = self.patch_embeddings(pixels).flatten(2).transpose(1, 2)
        return torch.cat((self.cls_token.expand(b, -1, -1), self.register_tokens.expand(b, -1, -1), patches), dim=1)


class Dinov2PatchEmbeddings(nn.Module):
    """The patch embedding ``projection`` of ``Dinov2PatchEmbeddings``."""

    def __init__(self, c: EncoderConfig):
        super().__init__()
        self.projection = nn.Conv2d(3, c.hidden_size, kernel_size=c.patch_size, stride=c.patch_size)


class Dinov2Embeddings(nn.Module):
    """CLS token, position embeddings and the patch embedding of ``Dinov2Embeddings``."""

    def __init__(self, c: EncoderConfig):
        super().__init__()
        d = c.hidden_size
        self.grid = c.position_grid
        self.cls_token = nn.Parameter(torch.zeros(1, 1, d))
        if c.mask_token:
            self.mask_token = nn.Parameter(torch.zeros(1, d))
        self.patch_embeddings = Dinov2PatchEmbeddings(c)
        self.position_embeddings = nn.Parameter(torch.zeros(1, c.position_grid**2 + 1, d))

    def forward(self, pixels: torch.Tensor) -> torch.Tensor:
        b, _, height, width = pixels.shape
        conv = self.patch_embeddings.projection
        patches = conv(pixels).flatten(2).transpose(1, 2)
        h, w = height // conv.stride[0], width // conv.stride[1]
        x = torch.cat((self.cls_token.expand(b, -1, -1), patches), dim=1)
        return x + interpolate_positions(self.position_embeddings, self.grid, h, w, height == width)


class ViT(nn.Module):
    """The encoder: ``forward(pixels (B, 3, H, W))`` -> ``(patch tokens (B, h*w, D),
    global token (B, D))``, both after the final layer norm, h = H / patch, w = W / patch,
    the global token being the CLS token. H and W need not be equal.

    Module tree (= weight keys) as HF's: dinov3 ``embeddings``, ``layer.{i}``, ``norm``;
    dinov2 ``embeddings``, ``encoder.layer.{i}``, ``layernorm``. No augmentation, ever.
    """

    def __init__(self, config: EncoderConfig):
        super().__init__()
        self.config = config
        c = config
        layers = nn.ModuleList(ViTLayer(c) for _ in range(c.num_layers))
        if c.kind == "dinov3":
            self.embeddings = Dinov3Embeddings(c)
            self.layer = layers
            self.norm = nn.LayerNorm(c.hidden_size, eps=c.layer_norm_eps)
        else:
            self.embeddings = Dinov2Embeddings(c)
            self.encoder = nn.Module()
            self.encoder.layer = layers
            self.layernorm = nn.LayerNorm(c.hidden_size, eps=c.layer_norm_eps)
        self._init_weights()

    def _init_weights(self) -> None:
        """HF's initialisation: truncated normal (std 0.02) weights and tokens, zero biases."""
        for m in self.modules():
            if isinstance(m, (nn.Linear, nn.Conv2d)):
                nn.init.trunc_normal_(m.weight, std=0.02)
                if m.bias is not None:
                    nn.init.zeros_(m.bias)
        e = self.embeddings
        tokens = [e.cls_token, e.register_tokens] if self.config.kind == "dinov3" else [e.cls_token, e.position_embeddings]
        for t in tokens:
            nn.init.trunc_normal_(t, std=0.02)

    def forward(self, pixels: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        c = self.config
        x = self.embeddings(pixels)
        if c.kind == "dinov3":
            layers, norm = self.layer, self.norm
            cos, sin = rope_tables(pixels.shape[2] // c.patch_size, pixels.shape[3] // c.patch_size, c.head_dim, c.rope_theta)
            rope = (cos.to(x.device, x.dtype), sin.to(x.device, x.dtype), 1 + c.num_register_tokens)
        else:
            layers, norm, rope = self.encoder.layer, self.layernorm, None
        for layer in layers:
            x = layer(x, rope)
        x = norm(x)
        return x[:, 1 + c.num_register_tokens :], x[:, 0]

