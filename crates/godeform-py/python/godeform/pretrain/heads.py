"""The pretraining network: the image encoder (:class:`godeform.model.vit.ViT`, Hugging
Face names) with two small heads, and its loss.

- Patch head, on each patch token (after the encoder's final norm): ``Linear(D, hidden),
  GELU, Linear(hidden, 8)`` -> object-frame xyz (3), relative depth (1), camera-frame
  normal (3, normalised in the loss), and the coverage logit (1).
- Part head (when the run has part classes), on each patch token: ``Linear(D, hidden),
  GELU, Linear(hidden, parts)`` -> part-class logits, trained toward the patch's part
  shares. The other targets say where each pixel's surface is, this one which part it
  belongs to, which the network otherwise reads from part colours where a render has them.
- Global head, on the global (CLS) token: one ``Linear(D, C + 6)`` -> category logits (C),
  viewing direction (3, normalised) and bounding-box extents (3). Linear, so what it reads
  must be linearly present in the token itself.

The global token is what the deformation network compares by cosine, to pick the primary
template view (same shape, different viewpoints: it must encode the viewpoint) and to
retrieve templates (different shapes: it must encode category and shape). Beyond the
linear heads, the ``contrast`` term shapes its cosine geometry directly: within a batch, the
distribution ``q_i = softmax_j(cos(g_i, g_j) / tau)`` over the other views j is pulled
(KL divergence) to ``p_i = softmax_j(s_ij / tau_target)`` with the target similarity
``s_ij = 2 [same category] + [same shape] + d_i . d_j`` (d the unit viewing directions):
the category dominates, then the shape, then the viewpoint.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from ..model.config import EncoderConfig
from ..model.vit import ViT

__all__ = ["Batch", "LOSS_TERMS", "LossWeights", "Pretrainer", "losses", "total_loss"]

LOSS_TERMS = ("mask", "xyz", "depth", "normal", "part", "category", "view", "extent", "contrast")


@dataclass(frozen=True)
class LossWeights:
    """Weights of the loss terms; with these each weighted term is about 0.2 to 2 at the
    start (xyz, depth and extents are squared errors of values of about 0.1 to 0.5 in
    canonical units, so they get 10)."""

    mask: float = 1.0
    """Binary cross-entropy of the coverage logit against the coverage (a soft label)."""
    xyz: float = 10.0
    """Coverage-weighted mean squared error per coordinate of the object-frame points."""
    depth: float = 10.0
    """Coverage-weighted mean squared error of the relative depth."""
    normal: float = 1.0
    """Normal-weighted mean of 1 - cos(predicted, target normal)."""
    part: float = 1.0
    """Part-weighted mean cross-entropy of the part logits against the part shares (0
    without a part head)."""
    category: float = 0.5
    """Cross-entropy of the category logits."""
    view: float = 0.5
    """Mean of 1 - cos(predicted, true viewing direction)."""
    extent: float = 10.0
    """Mean squared error of the bounding-box extents."""
    contrast: float = 1.0
    """KL divergence of the global-token cosine neighbourhoods (module docstring)."""


@dataclass
class Batch:
    """One batch of B views (tensors; P patches)."""

    pixels: torch.Tensor
    """(B, 3, S, S) encoder input."""
    xyz: torch.Tensor
    """(B, P, 3)."""
    depth: torch.Tensor
    """(B, P)."""
    normal: torch.Tensor
    """(B, P, 3)."""
    coverage: torch.Tensor
    """(B, P)."""
    normal_weight: torch.Tensor
    """(B, P)."""
    category: torch.Tensor
    """(B,) int64."""
    direction: torch.Tensor
    """(B, 3)."""
    extent: torch.Tensor
    """(B, 3)."""
    shape: torch.Tensor
    """(B,) int64 shape index (same value = same shape)."""
    part: torch.Tensor | None = None
    """(B, P, parts) part shares, None without part classes."""
    part_weight: torch.Tensor | None = None
    """(B, P)."""


class Pretrainer(nn.Module):
    """``encoder`` (the ViT to pretrain) plus ``patch_head``, ``global_head`` and, with
    ``parts`` > 0 classes, ``part_head``."""

    def __init__(self, encoder: EncoderConfig, categories: int, hidden: int, parts: int = 0):
        super().__init__()
        self.categories = categories
        self.encoder = ViT(encoder)
        d = encoder.hidden_size
        self.patch_head = nn.Sequential(nn.Linear(d, hidden), nn.GELU(), nn.Linear(hidden, 8))
        self.global_head = nn.Linear(d, categories + 6)
        self.part_head = nn.Sequential(nn.Linear(d, hidden), nn.GELU(), nn.Linear(hidden, parts)) if parts else None

    def forward(self, pixels: torch.Tensor) -> dict[str, torch.Tensor]:
        """Predictions for encoder inputs (B, 3, S, S): ``xyz`` (B, P, 3), ``depth`` (B, P),
        ``normal`` (B, P, 3, unnormalised), ``coverage_logit`` (B, P), ``category_logits``
        (B, C), ``direction`` (B, 3, unnormalised), ``extent`` (B, 3), the encoder's
        ``tokens`` (B, P, D) and ``global`` (B, D), and with a part head ``part_logits``
        (B, P, parts)."""
        tokens, global_token = self.encoder(pixels)
        p = self.patch_head(tokens)
        g = self.global_head(global_token)
        c = self.categories
        parts = {} if self.part_head is None else {"part_logits": self.part_head(tokens)}
        return {
            **parts,
            "xyz": p[..., 0:3],
            "depth": p[..., 3],
            "normal": p[..., 4:7],
            "coverage_logit": p[..., 7],
            "category_logits": g[:, :c],
            "direction": g[:, c : c + 3],
            "extent": g[:, c + 3 : c + 6],
            "tokens": tokens,
            "global": global_token,
        }


def _weighted_mean(values: torch.Tensor, weights: torch.Tensor) -> torch.Tensor:
    return (values * weights).sum() / weights.sum().clamp_min(1e-6)


def contrast_loss(global_token: torch.Tensor, batch: Batch, tau: float, tau_target: float) -> torch.Tensor:
    """The ``contrast`` term (module docstring): mean over views i of KL(p_i || q_i) over the
    batch's other views j; 0 for a batch of one."""
    b = global_token.shape[0]
    if b < 2:
        return global_token.sum() * 0.0
    g = F.normalize(global_token, dim=-1)
    eye = torch.eye(b, dtype=torch.bool, device=g.device)
    same_cat = (batch.category[:, None] == batch.category[None, :]).float()
    same_shape = (batch.shape[:, None] == batch.shape[None, :]).float()
    s = 2.0 * same_cat + same_shape + batch.direction @ batch.direction.T
    log_p = torch.log_softmax((s / tau_target).masked_fill(eye, float("-inf")), dim=1)
    log_q = torch.log_softmax(((g @ g.T) / tau).masked_fill(eye, float("-inf")), dim=1)
    kl = torch.where(eye, 0.0, log_p.exp() * (log_p - log_q))
    return kl.sum(1).mean()


def part_loss(out: dict[str, torch.Tensor], batch: Batch) -> torch.Tensor:
    """The ``part`` term: the ``part_weight``-weighted mean over patches of the cross-entropy
    ``-sum_c share_c log softmax(logits)_c``; 0 without a part head or part targets."""
    if "part_logits" not in out or batch.part is None:
        return batch.coverage.sum() * 0.0
    ce = -(batch.part * torch.log_softmax(out["part_logits"], dim=-1)).sum(-1)
    return _weighted_mean(ce, batch.part_weight)


def losses(out: dict[str, torch.Tensor], batch: Batch, tau: float, tau_target: float) -> dict[str, torch.Tensor]:
    """The unweighted loss terms (see :class:`LossWeights`), each a scalar tensor."""
    cov, nw = batch.coverage, batch.normal_weight
    cos_n = F.cosine_similarity(out["normal"], batch.normal, dim=-1, eps=1e-6)
    cos_d = F.cosine_similarity(out["direction"], batch.direction, dim=-1, eps=1e-6)
    return {
        "mask": F.binary_cross_entropy_with_logits(out["coverage_logit"], cov),
        "xyz": _weighted_mean((out["xyz"] - batch.xyz).square().mean(-1), cov),
        "depth": _weighted_mean((out["depth"] - batch.depth).square(), cov),
        "normal": _weighted_mean(1.0 - cos_n, nw),
        "part": part_loss(out, batch),
        "category": F.cross_entropy(out["category_logits"], batch.category),
        "view": (1.0 - cos_d).mean(),
        "extent": (out["extent"] - batch.extent).square().mean(),
        "contrast": contrast_loss(out["global"], batch, tau, tau_target),
    }


def total_loss(terms: dict[str, torch.Tensor], weights: LossWeights) -> torch.Tensor:
    """``sum_k weights.k * terms[k]``."""
    return sum(getattr(weights, k) * terms[k] for k in LOSS_TERMS)
