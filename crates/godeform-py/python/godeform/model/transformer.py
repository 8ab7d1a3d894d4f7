"""Transformer pieces shared by every part of the network: masked multi-head attention,
rotary embedding, the GELU MLP and the pre-norm block.

Token tensors are ``(B, n, width)``; a key mask is ``(B, n_keys)`` bool, True for keys to
attend to. These are the Rust backend's ``attention`` and ``rope`` primitives.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

__all__ = ["Attention", "Block", "Mlp", "apply_rope", "attend"]


def attend(q: torch.Tensor, k: torch.Tensor, v: torch.Tensor, heads: int, key_mask: torch.Tensor | None = None, scale: float | None = None) -> torch.Tensor:
    """``softmax(q k^T * scale) v`` per head; ``scale`` defaults to ``1/sqrt(head size)``.

    ``q`` (B, nq, heads*dq), ``k`` (B, nk, heads*dq), ``v`` (B, nk, heads*dv) -> (B, nq,
    heads*dv); head h uses channels ``h*d:(h+1)*d``. Masked keys get exactly zero weight; a
    batch element whose keys are all masked gets zeros.
    """
    b, nq, _ = q.shape
    nk = k.shape[1]
    q = q.view(b, nq, heads, -1).transpose(1, 2)
    k = k.view(b, nk, heads, -1).transpose(1, 2)
    v = v.view(b, nk, heads, -1).transpose(1, 2)
    if key_mask is None:
        out = F.scaled_dot_product_attention(q, k, v, scale=scale)
    else:
        has_key = key_mask.any(-1)
        allowed = key_mask | ~has_key[:, None]
        bias = torch.zeros(b, 1, 1, nk, dtype=q.dtype, device=q.device).masked_fill(~allowed[:, None, None, :], float("-inf"))
        out = F.scaled_dot_product_attention(q, k, v, attn_mask=bias, scale=scale)
        out = out * has_key[:, None, None, None].to(out.dtype)
    return out.transpose(1, 2).reshape(b, nq, -1)


def apply_rope(x: torch.Tensor, cos: torch.Tensor, sin: torch.Tensor, heads: int, first: int) -> torch.Tensor:
    """Rotary embedding of tokens ``first:`` of ``x`` (B, n, heads*dh) with tables ``cos``,
    ``sin`` (n - first, dh): ``x * cos + rotate_half(x) * sin`` per head, where
    ``rotate_half(x) = (-x[dh/2:], x[:dh/2])`` (Hugging Face's convention). Tokens before
    ``first`` pass unchanged."""
    b, n, _ = x.shape
    x = x.view(b, n, heads, -1)
    head, rest = x[:, :first], x[:, first:]
    half = rest.shape[-1] // 2
    rotated = torch.cat((-rest[..., half:], rest[..., :half]), dim=-1)
    rest = rest * cos[:, None, :] + rotated * sin[:, None, :]
    return torch.cat((head, rest), dim=1).reshape(b, n, -1)


class Attention(nn.Module):
    """Multi-head attention with separate ``q_proj``, ``k_proj``, ``v_proj`` and ``o_proj``
    (the names of Hugging Face's ``DINOv3ViTAttention``). ``context`` (keys and values,
    width ``context_dim``) defaults to ``x``; ``rope`` is ``(cos, sin, first)`` for
    :func:`apply_rope` on queries and keys."""

    def __init__(self, dim: int, heads: int, context_dim: int | None = None, query_bias: bool = True, key_bias: bool = True, value_bias: bool = True, proj_bias: bool = True):
        super().__init__()
        context_dim = dim if context_dim is None else context_dim
        self.heads = heads
        self.q_proj = nn.Linear(dim, dim, bias=query_bias)
        self.k_proj = nn.Linear(context_dim, dim, bias=key_bias)
        self.v_proj = nn.Linear(context_dim, dim, bias=value_bias)
        self.o_proj = nn.Linear(dim, dim, bias=proj_bias)

    def forward(self, x: torch.Tensor, context: torch.Tensor | None = None, key_mask: torch.Tensor | None = None, rope: tuple | None = None) -> torch.Tensor:
        context = x if context is None else context
        q, k, v = self.q_proj(x), self.k_proj(context), self.v_proj(context)
        if rope is not None:
            q, k = apply_rope(q, *rope[:2], self.heads, rope[2]), apply_rope(k, *rope[:2], self.heads, rope[2])
        return self.o_proj(attend(q, k, v, self.heads, key_mask))


class Mlp(nn.Module):
    """``fc2(gelu(fc1(x)))`` with the erf GELU (the names of Hugging Face's ``Dinov2MLP``)."""

    def __init__(self, dim: int, hidden: int, out: int | None = None):
        super().__init__()
        self.fc1 = nn.Linear(dim, hidden)
        self.fc2 = nn.Linear(hidden, dim if out is None else out)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.fc2(F.gelu(self.fc1(x)))


class Block(nn.Module):
    """Pre-norm transformer block: ``x += attention(norm1(x), norm_context(context))``, then
    ``x += mlp(norm2(x))``. A self-attention block (``context_dim=None``) has no
    ``norm_context`` and attends to ``norm1(x)``."""

    def __init__(self, dim: int, heads: int, mlp_ratio: int, eps: float, context_dim: int | None = None):
        super().__init__()
        self.norm1 = nn.LayerNorm(dim, eps=eps)
        if context_dim is not None:
            self.norm_context = nn.LayerNorm(context_dim, eps=eps)
        self.attention = Attention(dim, heads, context_dim)
        self.norm2 = nn.LayerNorm(dim, eps=eps)
        self.mlp = Mlp(dim, dim * mlp_ratio)

    def forward(self, x: torch.Tensor, context: torch.Tensor | None = None, key_mask: torch.Tensor | None = None) -> torch.Tensor:
        h = self.norm1(x)
        kv = h if context is None else self.norm_context(context)
        x = x + self.attention(h, kv, key_mask)
        return x + self.mlp(self.norm2(x))
