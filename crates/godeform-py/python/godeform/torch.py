"""PyTorch losses on the Rust geometry core, batched ``(B, N, 3)`` like
``pytorch3d.loss.chamfer_distance``.

The combinatorial part (nearest neighbours, the optimal EMD bijection, ARAP rotations)
runs in Rust on a float32 copy of the detached points; the differentiable part runs in
torch on the original tensors, in their dtype and on their device:

- ``chamfer_distance`` and ``emd_loss`` gather the matched points and differentiate the
  distance formula with torch autograd (exact almost everywhere, double-backward ready).
- ``laplacian_loss`` and ``arap_loss`` are ``torch.autograd.Function``s whose backward
  is the gradient computed by the Rust core.
"""

from __future__ import annotations

import numpy as np
import torch

from . import _native

__all__ = ["chamfer_distance", "emd_loss", "laplacian_loss", "arap_loss", "knn_graphs"]


def _as_f32(x: torch.Tensor, name: str) -> np.ndarray:
    if not isinstance(x, torch.Tensor):
        raise TypeError(f"{name} must be a torch.Tensor, got {type(x).__name__}")
    if x.dim() != 3 or x.shape[-1] != 3:
        raise ValueError(f"{name} must have shape (B, N, 3), got {tuple(x.shape)}")
    if not torch.isfinite(x).all():
        raise ValueError(f"{name} holds NaN or infinite values")
    return np.ascontiguousarray(x.detach().to("cpu", torch.float32).numpy())


def _reduce(per_cloud: torch.Tensor, batch_reduction: str | None) -> torch.Tensor:
    if batch_reduction == "mean":
        return per_cloud.mean()
    if batch_reduction == "sum":
        return per_cloud.sum()
    if batch_reduction is None:
        return per_cloud
    raise ValueError(f"batch_reduction must be 'mean', 'sum' or None, got {batch_reduction!r}")


def _gather(points: torch.Tensor, index: np.ndarray) -> torch.Tensor:
    idx = torch.from_numpy(index).to(points.device)
    return torch.gather(points, 1, idx.unsqueeze(-1).expand(-1, -1, 3))


def chamfer_distance(
    x: torch.Tensor,
    y: torch.Tensor,
    batch_reduction: str | None = "mean",
    point_reduction: str = "mean",
    single_directional: bool = False,
) -> torch.Tensor:
    """Chamfer distance between batches ``x`` (B, N, 3) and ``y`` (B, M, 3).

    Per cloud: ``mean_x min_y |x - y|^2 + mean_y min_x |y - x|^2`` (``point_reduction=
    "sum"`` sums instead); ``single_directional`` keeps only the first term. Then the
    batch is reduced by ``batch_reduction`` ("mean", "sum" or None).
    """
    if point_reduction not in ("mean", "sum"):
        raise ValueError(f"point_reduction must be 'mean' or 'sum', got {point_reduction!r}")
    direction = "a_to_b" if single_directional else "both"
    _, near_y, near_x = _native.chamfer_batch(_as_f32(x, "x"), _as_f32(y, "y"), direction)
    reduce = (lambda d: d.mean(-1)) if point_reduction == "mean" else (lambda d: d.sum(-1))
    per_cloud = reduce(((x - _gather(y, near_y)) ** 2).sum(-1))
    if not single_directional:
        per_cloud = per_cloud + reduce(((y - _gather(x, near_x)) ** 2).sum(-1))
    return _reduce(per_cloud, batch_reduction)


def emd_loss(x: torch.Tensor, y: torch.Tensor, batch_reduction: str | None = "mean", max_relative_gap: float | None = None) -> torch.Tensor:
    """EMD between equally sized batches ``x`` and ``y`` (B, N, 3): per cloud the mean
    unsquared distance over the optimal bijection (exact unless ``max_relative_gap``);
    the gradient flows through the matched pairs."""
    _, assignment, _ = _native.emd_batch(_as_f32(x, "x"), _as_f32(y, "y"), max_relative_gap)
    per_cloud = (x - _gather(y, assignment)).norm(dim=-1).mean(-1)
    return _reduce(per_cloud, batch_reduction)


def knn_graphs(rest: torch.Tensor, k: int) -> list:
    """Uniform k-NN graphs (``godeform.Graph``) of each rest cloud in a (B, N, 3) batch."""
    points = _as_f32(rest, "rest")
    return [_native.Graph.knn(np.ascontiguousarray(p), k) for p in points]


class _RustEnergy(torch.autograd.Function):
    """Energy per cloud with the Rust gradient as backward."""

    @staticmethod
    def forward(ctx, deformed, rest_np, graphs, kind):
        deformed_np = _as_f32(deformed, "deformed")
        values, grads = [], []
        for b, graph in enumerate(graphs):
            d = np.ascontiguousarray(deformed_np[b])
            r = None if rest_np is None else np.ascontiguousarray(rest_np[b])
            value, grad = _native.laplacian(graph, r, d) if kind == "laplacian" else _native.arap(graph, r, d)[:2]
            values.append(value)
            grads.append(grad)
        ctx.save_for_backward(torch.from_numpy(np.stack(grads)).to(deformed.device, deformed.dtype))
        return torch.tensor(values, dtype=deformed.dtype, device=deformed.device)

    @staticmethod
    def backward(ctx, grad_output):
        (grad,) = ctx.saved_tensors
        return grad_output[:, None, None] * grad, None, None, None


def _energy(kind, deformed, rest, graphs, k, batch_reduction):
    rest_np = None if rest is None else _as_f32(rest, "rest")
    if graphs is None:
        if rest is None:
            raise ValueError("pass graphs, or rest points to build k-NN graphs on")
        graphs = knn_graphs(rest, k)
    if len(graphs) != deformed.shape[0]:
        raise ValueError(f"{len(graphs)} graphs for a batch of {deformed.shape[0]} clouds")
    return _reduce(_RustEnergy.apply(deformed, rest_np, list(graphs), kind), batch_reduction)


def laplacian_loss(deformed: torch.Tensor, rest: torch.Tensor | None = None, graphs=None, k: int = 8, batch_reduction: str | None = "mean") -> torch.Tensor:
    """Laplacian energy per cloud, ``(1/N) sum_i |delta_i(X') - delta_i(X)|^2`` with
    ``delta_i(X) = sum_j w_ij (x_i - x_j)``, on ``graphs`` (one ``godeform.Graph`` per
    cloud; by default uniform k-NN graphs of ``rest``). ``rest=None`` with explicit graphs
    measures plain smoothness."""
    return _energy("laplacian", deformed, rest, graphs, k, batch_reduction)


def arap_loss(deformed: torch.Tensor, rest: torch.Tensor, graphs=None, k: int = 8, batch_reduction: str | None = "mean") -> torch.Tensor:
    """As-rigid-as-possible energy per cloud, ``(1/N) sum_i sum_j w_ij |e'_ij - R_i e_ij|^2``
    with optimal per-point rotations, on ``graphs`` (default: uniform k-NN graphs of ``rest``)."""
    if rest is None:
        raise ValueError("arap_loss needs rest points")
    return _energy("arap", deformed, rest, graphs, k, batch_reduction)
