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


def _lengths(lengths, points: torch.Tensor, name: str) -> torch.Tensor | None:
    """``lengths`` (B,) checked against ``points`` (B, P, 3); None when every cloud is full."""
    b, p = points.shape[:2]
    if lengths is None:
        return None
    lengths = torch.as_tensor(lengths, device=points.device)
    if lengths.shape != (b,) or lengths.dtype.is_floating_point:
        raise ValueError(f"{name} must be an integer tensor of shape ({b},), got {tuple(lengths.shape)} {lengths.dtype}")
    if (lengths < 0).any() or (lengths > p).any():
        raise ValueError(f"{name} must be between 0 and {p}, got {lengths.tolist()}")
    return None if bool((lengths == p).all()) else lengths.long()


def _nearest(x: torch.Tensor, y: torch.Tensor, lx: torch.Tensor | None, ly: torch.Tensor | None, norm: int) -> tuple[np.ndarray, np.ndarray]:
    """For each point of ``x`` its nearest valid point of ``y`` (B, P1) and the other way
    (B, P2), under squared L2 (``norm=2``, the Rust core) or L1 (``norm=1``); entries
    beyond a cloud's length (and of an empty other cloud) are 0."""
    xs, ys = _as_f32(x, "x"), _as_f32(y, "y")
    if norm == 2 and lx is None and ly is None:
        _, near_y, near_x = _native.chamfer_batch(xs, ys, "both")
        return near_y, near_x
    b = xs.shape[0]
    near_y = np.zeros(xs.shape[:2], np.int64)
    near_x = np.zeros(ys.shape[:2], np.int64)
    for i in range(b):
        nx = xs.shape[1] if lx is None else int(lx[i])
        ny = ys.shape[1] if ly is None else int(ly[i])
        if nx == 0 or ny == 0:
            continue
        a, c = xs[i, :nx], ys[i, :ny]
        if norm == 2:
            r = _native.chamfer(a, c, "both", "auto")
            near_y[i, :nx], near_x[i, :ny] = r[3], r[5]
        else:
            d = torch.cdist(torch.from_numpy(a).double(), torch.from_numpy(c).double(), p=1)
            near_y[i, :nx], near_x[i, :ny] = d.argmin(1).numpy(), d.argmin(0).numpy()
    return near_y, near_x


def _one_direction(x, y, near, lx, x_normals, y_normals, weights, point_reduction, batch_reduction, norm, abs_cosine):
    """The terms of x -> y, reduced as ``pytorch3d.loss.chamfer_distance`` reduces them."""
    b, p = x.shape[:2]
    matched = _gather(y, near)
    diff = x - matched
    cham = (diff**2).sum(-1) if norm == 2 else diff.abs().sum(-1)
    mask = None if lx is None else torch.arange(p, device=x.device)[None, :] >= lx[:, None]
    if mask is not None:
        cham = cham.masked_fill(mask, 0.0)
    if weights is not None:
        cham = cham * weights.view(b, 1)
    cham_norm = None
    if x_normals is not None:
        cos = torch.nn.functional.cosine_similarity(x_normals, _gather(y_normals, near), dim=2, eps=1e-6)
        cham_norm = 1 - (cos.abs() if abs_cosine else cos)
        if mask is not None:
            cham_norm = cham_norm.masked_fill(mask, 0.0)
        if weights is not None:
            cham_norm = cham_norm * weights.view(b, 1)
    if point_reduction is None:
        return cham, cham_norm
    if point_reduction == "max":
        reduce = lambda t: t.max(1).values  # noqa: E731
    else:
        count = torch.full((b,), p, device=x.device) if lx is None else lx
        divisor = count.clamp(min=1).to(cham.dtype) if point_reduction == "mean" else 1.0
        reduce = lambda t: t.sum(1) / divisor  # noqa: E731
    cham = reduce(cham)
    cham_norm = None if cham_norm is None else reduce(cham_norm)
    if batch_reduction is not None:
        div = 1.0 if batch_reduction == "sum" else (weights.sum() if weights is not None else max(b, 1))
        cham = cham.sum() / div
        cham_norm = None if cham_norm is None else cham_norm.sum() / div
    return cham, cham_norm


def chamfer_distance(
    x: torch.Tensor,
    y: torch.Tensor,
    x_lengths: torch.Tensor | None = None,
    y_lengths: torch.Tensor | None = None,
    x_normals: torch.Tensor | None = None,
    y_normals: torch.Tensor | None = None,
    weights: torch.Tensor | None = None,
    batch_reduction: str | None = "mean",
    point_reduction: str | None = "mean",
    norm: int = 2,
    single_directional: bool = False,
    abs_cosine: bool = True,
):
    """Chamfer distance between batches ``x`` (B, P1, 3) and ``y`` (B, P2, 3): a drop-in for
    ``pytorch3d.loss.chamfer_distance`` on tensors, with its arguments in its order, and the
    nearest neighbours found by the Rust core.

    Per cloud: ``mean_x min_y d(x, y) + mean_y min_x d(y, x)`` with ``d`` the squared L2
    distance (``norm=2``) or the L1 distance (``norm=1``); ``single_directional`` keeps the
    first term. ``x_lengths``/``y_lengths`` (B,) give the valid points of padded clouds;
    with ``x_normals`` and ``y_normals`` (B, P, 3) the normal term is ``1 - |cos|`` of each
    point's normal and its neighbour's (``1 - cos`` without ``abs_cosine``). ``weights``
    (B,) weight the clouds. ``point_reduction`` is "mean", "sum", "max" or None (per-point
    terms: returns ``((cham_x, cham_y), (norm_x, norm_y))``); ``batch_reduction`` "mean"
    (by the weights' sum when given), "sum" or None.

    Returns ``(loss, loss_normals)``, ``loss_normals`` None without normals.
    """
    if batch_reduction not in (None, "mean", "sum"):
        raise ValueError(f"batch_reduction must be 'mean', 'sum' or None, got {batch_reduction!r}")
    if point_reduction not in (None, "mean", "sum", "max"):
        raise ValueError(f"point_reduction must be 'mean', 'sum', 'max' or None, got {point_reduction!r}")
    if point_reduction is None and batch_reduction is not None:
        raise ValueError("batch_reduction must be None when point_reduction is None")
    if norm not in (1, 2):
        raise ValueError(f"norm must be 1 or 2, got {norm!r}")
    _as_f32(x, "x"), _as_f32(y, "y")
    if x.shape[0] != y.shape[0]:
        raise ValueError(f"x and y must have the same batch size, got {x.shape[0]} and {y.shape[0]}")
    if (x_normals is None) != (y_normals is None):
        raise ValueError("x_normals and y_normals must be given together")
    for name, n, pts in (("x_normals", x_normals, x), ("y_normals", y_normals, y)):
        if n is not None and n.shape != pts.shape:
            raise ValueError(f"{name} must have the shape of its points {tuple(pts.shape)}, got {tuple(n.shape)}")
    lx, ly = _lengths(x_lengths, x, "x_lengths"), _lengths(y_lengths, y, "y_lengths")
    if weights is not None:
        if weights.shape != (x.shape[0],):
            raise ValueError(f"weights must have shape ({x.shape[0]},), got {tuple(weights.shape)}")
        if (weights < 0).any():
            raise ValueError("weights must be non-negative")
        if not (weights > 0).any():
            zero = (x.sum((1, 2)) * weights).sum() * 0.0
            return zero, (zero if x_normals is not None else None)
    near_y, near_x = _nearest(x, y, lx, ly, norm)
    common = dict(weights=weights, point_reduction=point_reduction, batch_reduction=batch_reduction, norm=norm, abs_cosine=abs_cosine)
    cham_x, norm_x = _one_direction(x, y, near_y, lx, x_normals, y_normals, **common)
    if single_directional:
        return cham_x, norm_x
    cham_y, norm_y = _one_direction(y, x, near_x, ly, y_normals, x_normals, **common)
    if point_reduction is None:
        return (cham_x, cham_y), ((norm_x, norm_y) if norm_x is not None else None)
    if point_reduction == "max":
        return torch.maximum(cham_x, cham_y), (torch.maximum(norm_x, norm_y) if norm_x is not None else None)
    return cham_x + cham_y, (norm_x + norm_y if norm_x is not None else None)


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


def _edges(graph, device) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """A graph's edges as (rows, neighbours, weights) tensors (weights in float64)."""
    offsets, neighbors, weights = graph.csr()
    rows = np.repeat(np.arange(len(offsets) - 1), np.diff(offsets))
    return torch.from_numpy(rows).to(device), torch.from_numpy(neighbors).to(device), torch.from_numpy(weights).to(device)


def _laplacian_coordinates(points: torch.Tensor, rows, nbrs, w) -> torch.Tensor:
    """``delta_i = sum_j w_ij (x_i - x_j)`` (N, 3), in ``points``' dtype."""
    terms = w.to(points.dtype)[:, None] * (points[rows] - points[nbrs])
    return torch.zeros_like(points).index_add_(0, rows, terms)


class _Arap(torch.autograd.Function):
    """ARAP energy of one cloud with the optimal rotations held fixed, in the input's
    dtype: by the envelope theorem its gradient is the energy's gradient. Its second
    derivative would need the rotations' derivative, so it refuses a double backward."""

    @staticmethod
    def forward(ctx, deformed, rest, rotations, rows, nbrs, w):
        residual = (deformed[rows] - deformed[nbrs]) - torch.einsum("eab,eb->ea", rotations[rows], rest[rows] - rest[nbrs])
        weighted = residual * w.to(deformed.dtype)[:, None]
        ctx.save_for_backward(weighted, rows, nbrs)
        ctx.n = deformed.shape[0]
        return (weighted * residual).sum() / ctx.n

    @staticmethod
    def backward(ctx, grad_output):
        if torch.is_grad_enabled():
            raise RuntimeError(
                "arap_loss has first derivatives only (create_graph=True asks for more): the optimal rotations' own derivative is not modelled"
            )
        weighted, rows, nbrs = ctx.saved_tensors
        g = torch.zeros((ctx.n, 3), dtype=weighted.dtype, device=weighted.device)
        g.index_add_(0, rows, 2 * weighted).index_add_(0, nbrs, -2 * weighted)
        return grad_output * g / ctx.n, None, None, None, None, None


def _graphs_for(rest, graphs, k, batch):
    if graphs is None:
        if rest is None:
            raise ValueError("pass graphs, or rest points to build k-NN graphs on")
        graphs = knn_graphs(rest, k)
    if len(graphs) != batch:
        raise ValueError(f"{len(graphs)} graphs for a batch of {batch} clouds")
    return list(graphs)


def laplacian_loss(deformed: torch.Tensor, rest: torch.Tensor | None = None, graphs=None, k: int = 8, batch_reduction: str | None = "mean") -> torch.Tensor:
    """Laplacian energy per cloud, ``(1/N) sum_i |delta_i(X') - delta_i(X)|^2`` with
    ``delta_i(X) = sum_j w_ij (x_i - x_j)``, on ``graphs`` (one ``godeform.Graph`` per
    cloud; by default uniform k-NN graphs of ``rest``). ``rest=None`` with explicit graphs
    measures plain smoothness.

    Computed in torch in the input's dtype (float64 in, float64 out), so autograd gives
    exact first and second derivatives. Building the k-NN graphs costs more than the
    energy: in a training loop build them once, ``graphs = knn_graphs(rest, k)``, and pass
    ``graphs=graphs`` on every call."""
    _as_f32(deformed, "deformed")
    if rest is not None:
        _as_f32(rest, "rest")
    graphs = _graphs_for(rest, graphs, k, deformed.shape[0])
    values = []
    for b, graph in enumerate(graphs):
        edges = _edges(graph, deformed.device)
        delta = _laplacian_coordinates(deformed[b], *edges)
        if rest is not None:
            delta = delta - _laplacian_coordinates(rest[b].to(deformed.dtype), *edges)
        values.append((delta**2).sum() / deformed.shape[1])
    return _reduce(torch.stack(values), batch_reduction)


def arap_loss(deformed: torch.Tensor, rest: torch.Tensor, graphs=None, k: int = 8, batch_reduction: str | None = "mean") -> torch.Tensor:
    """As-rigid-as-possible energy per cloud, ``(1/N) sum_i sum_j w_ij |e'_ij - R_i e_ij|^2``
    with optimal per-point rotations, on ``graphs`` (default: uniform k-NN graphs of ``rest``).

    The rotations come from the Rust core; the energy is computed in torch in the input's
    dtype (float64 in, float64 out) with the rotations fixed, which gives its exact
    gradient. A double backward raises an error (the rotations' own derivative is not
    modelled). As for :func:`laplacian_loss`, pass ``graphs=knn_graphs(rest, k)`` built
    once instead of rebuilding them on every call."""
    if rest is None:
        raise ValueError("arap_loss needs rest points")
    deformed_np, rest_np = _as_f32(deformed, "deformed"), _as_f32(rest, "rest")
    graphs = _graphs_for(rest, graphs, k, deformed.shape[0])
    values = []
    for b, graph in enumerate(graphs):
        rotations = _native.arap(graph, np.ascontiguousarray(rest_np[b]), np.ascontiguousarray(deformed_np[b]))[2]
        rotations = torch.from_numpy(rotations).to(deformed.device, deformed.dtype)
        values.append(_Arap.apply(deformed[b], rest[b].to(deformed.dtype), rotations, *_edges(graph, deformed.device)))
    return _reduce(torch.stack(values), batch_reduction)
