"""The training objective (docs/MODEL.md "Training, in short"; docs/TRAINING.md), one module so that DDP wraps it whole.

For a batch of pairs (template S = x0, target points P, its image features):

- ``x1 = P[phi]``, phi the exact EMD bijection from the Rust core (:func:`correspondence`):
  template point i flows to target point phi(i).
- ``FM = mean_{b,i} |v(x_t, t, c)_i - (x1 - x0)_i|^2`` with ``t ~ U[0, 1]`` per pair and
  ``x_t = (1 - t) x0 + t x1`` (squared L2 of the velocity error, averaged over points).
  With ``flow_matching`` off (the "no flow matching" ablation), direct regression instead:
  ``FM = mean |v(S, 0, c) - (x1 - x0)|^2``, and no x_t is drawn.
- At the t = 0 prediction ``T = S + D``, ``D = v(S, 0, c)``:
  ``CD`` = Chamfer(T, P) (squared L2, mean both ways, :func:`godeform.torch.chamfer_distance`;
  with ``chamfer_part_mismatch`` > 0, :func:`part_aware_chamfer`, whose neighbours keep to
  their part as the part-aware x1 does);
  ``Lap`` = ``(1/N) sum_i |delta_i(T) - delta_i(S)|^2`` and ``ARAP`` =
  ``(1/N) sum_i sum_j w_ij |T_i - T_j - R_i (S_i - S_j)|^2`` (optimal rotations R_i) on the
  template's uniform ``graph_neighbors``-NN graph (:func:`godeform.torch.laplacian_loss`, :func:`godeform.torch.arap_loss`);
  with ``sums`` (the paper's forms) the three are sums over points instead of means, and
  with ``graph`` cotangent the graph has the point cloud's cotangent weights (:func:`template_graph`);
  without ``sums`` the l2 silhouette below is a mean over views and pixels too;
  ``reg = mean_{b,i} |D_i|^2``; ``corr = mean_{b,i} |D_i - (x1 - x0)_i|^2``, the
  one-step prediction held to the correspondence itself (not in the paper, weight 0 by
  default: FM supervises x1 only through x_t at random t, while the network is run at
  t = 0, where CD and the silhouette, which ignore correspondence, dominate); ``sil`` = 1 - soft IoU of T's soft splatting
  (:mod:`godeform.train.silhouette`) into the target's camera against the target's mask
  by default; the paper's ``sum_k |sil_k(T) - sil_k(P)|^2`` over the template's K cameras
  with ``views`` template, ``compare`` l2 (:class:`~godeform.train.config.SilhouetteConfig`,
  also for the ground-truth points as the reference).
- ``L = w_fm FM + w_cd CD + w_lap Lap + w_arap ARAP + w_reg reg + w_sil sil + w_corr corr``
  (the paper's weights 1, 100, 1, 1, 1, 5 by default, and 0); every term is a mean over the
  batch.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

import godeform
import godeform.torch as gt

from ..model import GODeform, PreparedTemplate
from .config import TrainConfig
from .silhouette import resize_mask, scale_intrinsics, soft_iou_loss, soft_silhouette, squared_difference_loss

__all__ = ["Batch", "Objective", "TERMS", "correspondence", "part_aware_chamfer", "part_labels", "template_graph"]

TERMS = ("flow_matching", "chamfer", "laplacian", "arap", "regularization", "silhouette", "correspondence")


def correspondence(template: np.ndarray, target: np.ndarray, parts: tuple[np.ndarray, np.ndarray] | None = None, mismatch: float = 0.0) -> np.ndarray:
    """(N,) int64: the exact minimum-EMD bijection from template points to target points
    (N, 3) (``godeform.emd``), so that ``target[phi]`` is x1 in the template's order.

    With ``parts`` (the part names of the template's and the target's points) and
    ``mismatch`` > 0, the bijection is the exact optimum of the part-aware cost
    ``|p - q| + mismatch * (names differ)``: the target that keeps parts on parts."""
    if template.shape != target.shape:
        raise ValueError(f"template and target need the same number of points, got {template.shape} and {target.shape}")
    a, b = np.ascontiguousarray(template, np.float32), np.ascontiguousarray(target, np.float32)
    if parts is None or mismatch == 0.0:
        return godeform.emd(a, b).assignment
    labels = part_labels(parts)
    return godeform.emd(a, b, labels_a=labels[0], labels_b=labels[1], mismatch_cost=mismatch).assignment


def part_labels(parts: tuple[np.ndarray, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Two shapes' part names per point (object arrays) as uint32 labels of one numbering
    (the sorted union of the names), so that equal labels mean equal names."""
    names = {n: i for i, n in enumerate(sorted(set(parts[0]) | set(parts[1])))}
    a, b = (np.fromiter((names[n] for n in p), dtype=np.uint32, count=len(p)) for p in parts)
    return a, b


def part_aware_chamfer(x: torch.Tensor, y: torch.Tensor, x_labels: torch.Tensor, y_labels: torch.Tensor, mismatch: float, reduction: str = "mean") -> torch.Tensor:
    """Chamfer distance of ``x`` (B, N, 3) and ``y`` (B, M, 3) whose cost counts a pair of
    different labels (``x_labels`` (B, N), ``y_labels`` (B, M) integers) ``mismatch``
    (canonical units) farther apart: ``c(p, q) = |p - q|^2 + mismatch^2 [label p != label
    q]``. Per cloud ``red_x min_y c + red_y min_x c`` with ``red`` the mean (``reduction``
    "mean") or the sum ("sum") over points, then the mean over the batch; with
    ``mismatch`` 0 it is :func:`godeform.torch.chamfer_distance`. The neighbours are
    chosen without gradient; the gradient is that of the chosen pairs' squared distances
    (a subgradient where two neighbours tie)."""
    penalty = mismatch**2 * (x_labels[:, :, None] != y_labels[:, None, :]).to(x.dtype)
    with torch.no_grad():
        cost = torch.cdist(x, y) ** 2 + penalty
        nearest_y, nearest_x = cost.argmin(2), cost.argmin(1)  # (B, N) into y, (B, M) into x

    def term(a: torch.Tensor, b: torch.Tensor, nearest: torch.Tensor, pen: torch.Tensor) -> torch.Tensor:
        partner = torch.gather(b, 1, nearest[..., None].expand(-1, -1, 3))
        per_point = ((a - partner) ** 2).sum(-1) + torch.gather(pen, 2, nearest[..., None])[..., 0]
        return per_point.sum(1) if reduction == "sum" else per_point.mean(1)

    return (term(x, y, nearest_y, penalty) + term(y, x, nearest_x, penalty.transpose(1, 2))).mean()


class Batch:
    """What one training step needs, assembled by the trainer from the feature cache."""

    def __init__(self, template: PreparedTemplate, template_intrinsics: torch.Tensor, target: dict[str, torch.Tensor], x1: torch.Tensor, t: torch.Tensor, graphs: list, parts: torch.Tensor | None = None):
        self.template = template
        """Prepared templates (B, ...); ``template.points`` is x0."""
        self.template_intrinsics = template_intrinsics
        """(B, K, 4) of the stored template views."""
        self.target = target
        """Target cache entries stacked: tokens, global_token, points, intrinsics, world_from_camera, mask;
        with a silhouette of ``views`` template and ``reference`` mask also ``template_masks``
        (B, K, R, R) float, the target's mesh rendered in the template's cameras at the
        silhouette's resolution."""
        self.x1 = x1
        """(B, N, 3) target points in the template's order (EMD bijection)."""
        self.t = t
        """(B,) flow times."""
        self.graphs = graphs
        """The templates' k-NN ``godeform.Graph``s."""
        self.parts = parts
        """(B, 2, N) int64 part labels of the template's and the target's points, one
        numbering per pair (:func:`part_labels`; all 0 for a pair where a shape has none),
        when ``chamfer_part_mismatch`` > 0; else None."""


def template_graph(points: np.ndarray, config: TrainConfig) -> godeform.Graph:
    """The Laplacian and ARAP graph of template ``points`` (N, 3) float32 (``config.graph``)."""
    points = np.ascontiguousarray(points, dtype=np.float32)
    if config.graph == "knn":
        return godeform.Graph.knn(points, config.graph_neighbors)
    import robust_laplacian
    import scipy.sparse as sp

    laplacian, _ = robust_laplacian.point_cloud_laplacian(points.astype(np.float64), n_neighbors=config.graph_neighbors)
    off = sp.triu(laplacian, k=1).tocoo()
    keep = off.data != 0
    return godeform.Graph.from_edges(len(points), off.row[keep].astype(np.int64), off.col[keep].astype(np.int64), -off.data[keep].astype(np.float64))


class Objective(nn.Module):
    """``forward(batch) -> (L, {term: value})`` for the network ``model`` (its only
    parameters), weighted by ``config.loss``; terms of weight 0 are skipped."""

    def __init__(self, model: GODeform, config: TrainConfig):
        super().__init__()
        self.model = model
        self.config = config

    def silhouette(self, prediction: torch.Tensor, batch: Batch) -> torch.Tensor:
        s = self.config.silhouette
        target = batch.target
        source = target["mask"].shape[-1]
        if s.views == "target":
            intrinsics = scale_intrinsics(target["intrinsics"][:, None], source, s.resolution)
            cameras = target["world_from_camera"][:, None]
        else:
            intrinsics = scale_intrinsics(batch.template_intrinsics, source, s.resolution)
            cameras = batch.template.world_from_camera
        if s.reference == "mask" and s.views == "template":
            reference = target["template_masks"]
        elif s.reference == "mask":
            reference = resize_mask(target["mask"][:, None], s.resolution)
        else:
            with torch.no_grad():
                reference = soft_silhouette(target["points"], intrinsics, cameras, s.resolution, s.sigma, s.opacity)
        predicted = soft_silhouette(prediction, intrinsics, cameras, s.resolution, s.sigma, s.opacity)
        if s.compare == "l2":
            return squared_difference_loss(predicted, reference, sums=self.config.sums)
        return soft_iou_loss(predicted, reference)

    def forward(self, batch: Batch) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        w, model = self.config.loss, self.model
        x0, x1 = batch.template.points, batch.x1
        c = model.condition(batch.template, batch.target["tokens"], batch.target["global_token"])
        zeros = torch.zeros(x0.shape[0], device=x0.device)
        d = model.velocity(x0, zeros, c)
        terms = {}
        # The one-step prediction's squared distance to x1: the "no flow matching"
        # ablation's regression and the correspondence term (computed only for them).
        one_step_error = ((d - (x1 - x0)) ** 2).sum(-1).mean() if not self.config.flow_matching or w.correspondence > 0 else None
        if self.config.flow_matching and w.flow_matching > 0:
            tt = batch.t[:, None, None]
            v = model.velocity((1 - tt) * x0 + tt * x1, batch.t, c)
            terms["flow_matching"] = ((v - (x1 - x0)) ** 2).sum(-1).mean()
        elif not self.config.flow_matching:
            terms["flow_matching"] = one_step_error
        if w.correspondence > 0:
            terms["correspondence"] = one_step_error
        prediction = x0 + d
        per_point = x0.shape[1] if self.config.sums else 1  # (1/N) sum_i -> sum_i
        if w.chamfer > 0:
            reduction = "sum" if self.config.sums else "mean"
            if batch.parts is not None:
                labels = batch.parts
                terms["chamfer"] = part_aware_chamfer(prediction, batch.target["points"], labels[:, 0], labels[:, 1], self.config.chamfer_part_mismatch, reduction)
            else:
                terms["chamfer"] = gt.chamfer_distance(prediction, batch.target["points"], point_reduction=reduction)[0]
        if w.laplacian > 0:
            terms["laplacian"] = per_point * gt.laplacian_loss(prediction, x0, graphs=batch.graphs)
        if w.arap > 0:
            terms["arap"] = per_point * gt.arap_loss(prediction, x0, graphs=batch.graphs)
        terms["regularization"] = (d**2).sum(-1).mean()
        if w.silhouette > 0:
            terms["silhouette"] = self.silhouette(prediction, batch)
        total = sum(getattr(w, name) * value for name, value in terms.items())
        return total, terms
