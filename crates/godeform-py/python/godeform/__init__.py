"""godeform: shape recovery by template deformation.

This package exposes the Rust geometry core on numpy arrays (``godeform.chamfer``,
``godeform.emd``, ``godeform.KdTree``, ``godeform.Graph``, energies, sampling, mesh silhouettes, IO,
``godeform.BoundMesh``: a template mesh moved through its points' deformation,
``godeform.Hand``: a multi-fingered hand read from MJCF with its forward kinematics) and,
in ``godeform.torch``, autograd-ready losses for PyTorch, and the network itself:
``godeform.Model`` prepares a template and deforms it onto images (``godeform.pipeline``).

Conventions: point arrays are C-contiguous ``float32`` of shape ``(N, 3)`` (or
``(B, N, 3)`` for batches); anything else raises ``TypeError``/``ValueError`` naming
the argument, never a silent copy. Index outputs are ``int64``. The GIL is released
while Rust computes.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from . import _native
from ._native import (
    BoundMesh,
    Graph,
    Hand,
    KdTree,
    depth_points,
    farthest_point_sampling,
    normalize,
    read_image,
    read_mask,
    read_mesh,
    refine_silhouette,
    render_masks,
    sample_surface,
    threads,
    write_ply,
)
from .pipeline import Deformation, Model

__all__ = [
    "BoundMesh",
    "ChamferResult",
    "Deformation",
    "EmdResult",
    "Graph",
    "Hand",
    "KdTree",
    "arap",
    "chamfer",
    "chamfer_batch",
    "depth_points",
    "emd",
    "emd_batch",
    "farthest_point_sampling",
    "fit",
    "FitResult",
    "knn",
    "laplacian",
    "Model",
    "normalize",
    "read_image",
    "read_mask",
    "read_mesh",
    "refine_silhouette",
    "render_masks",
    "sample_surface",
    "threads",
    "write_ply",
]


class ChamferResult(NamedTuple):
    """Chamfer distance (squared L2, mean both ways) and the nearest neighbours behind it."""

    distance: float
    """``a_to_b + b_to_a`` (only ``a_to_b`` for ``direction="a_to_b"``)."""
    a_to_b: float
    """``mean_a min_b |a - b|^2``."""
    b_to_a: float
    """``mean_b min_a |b - a|^2`` (0 for ``direction="a_to_b"``)."""
    nearest_in_b: np.ndarray
    """(N,) int64: for each point of ``a``, its nearest point in ``b``."""
    sq_dist_a: np.ndarray
    """(N,) float32 squared distances to them."""
    nearest_in_a: np.ndarray
    """(M,) int64: for each point of ``b``, its nearest point in ``a`` (empty one-way)."""
    sq_dist_b: np.ndarray
    """(M,) float32 squared distances to them."""


class EmdResult(NamedTuple):
    """Earth mover's distance (mean unsquared L2 over a bijection) and the bijection."""

    distance: float
    """``mean_i |a_i - b[assignment[i]]|``."""
    assignment: np.ndarray
    """(N,) int64 permutation: point ``i`` of ``a`` goes to ``assignment[i]`` of ``b``."""
    lower_bound: float
    """A certified lower bound on the optimum (dual objective)."""
    gap: float
    """``distance - lower_bound``: zero up to rounding when exact."""


def chamfer(a: np.ndarray, b: np.ndarray, direction: str = "both", method: str = "auto") -> ChamferResult:
    """Chamfer distance between ``a`` (N, 3) and ``b`` (M, 3), the paper's definition.

    ``direction`` is ``"both"`` or ``"a_to_b"``; ``method`` is ``"auto"`` (brute force for
    small clouds, kd-tree for large), ``"brute"`` or ``"kdtree"``; all give the same result
    (ties go to the lower index).
    """
    return ChamferResult(*_native.chamfer(a, b, direction, method))


def chamfer_batch(a: np.ndarray, b: np.ndarray, direction: str = "both", method: str = "auto"):
    """Chamfer distances between matching clouds of ``a`` (B, N, 3) and ``b`` (B, M, 3).

    Returns ``(distances (B,), nearest_in_b (B, N), nearest_in_a (B, M))``.
    """
    return _native.chamfer_batch(a, b, direction, method)


def emd(
    a: np.ndarray,
    b: np.ndarray,
    max_relative_gap: float | None = None,
    labels_a: np.ndarray | None = None,
    labels_b: np.ndarray | None = None,
    mismatch_cost: float = 0.0,
) -> EmdResult:
    """Earth mover's distance between equally sized ``a`` and ``b`` (N, 3).

    Exact by default (equal to ``scipy.optimize.linear_sum_assignment`` on the same cost);
    with ``max_relative_gap`` a faster approximation whose ``gap`` is certified. With part
    labels ``labels_a``, ``labels_b`` ((N,) uint32, one label space) the pair cost is
    ``|a_i - b_j| + mismatch_cost * (labels differ)``, and ``distance`` is that cost's mean:
    the part-aware correspondence that keeps parts on parts.
    """
    return EmdResult(*_native.emd(a, b, max_relative_gap, labels_a, labels_b, mismatch_cost))


def emd_batch(a: np.ndarray, b: np.ndarray, max_relative_gap: float | None = None):
    """EMDs between matching clouds of ``a`` and ``b`` (B, N, 3).

    Returns ``(distances (B,), assignments (B, N), gaps (B,))``.
    """
    return _native.emd_batch(a, b, max_relative_gap)


def knn(points: np.ndarray, queries: np.ndarray, k: int):
    """The ``k`` nearest points of ``points`` to each query, nearest first.

    Returns ``(indices (Q, k) int64, sq_dists (Q, k) float32)``; ties go to the lower index.
    """
    return _native.knn(points, queries, k)


def laplacian(graph: Graph, rest: np.ndarray | None, deformed: np.ndarray):
    """Laplacian energy ``(1/N) sum_i |delta_i(X') - delta_i(X)|^2`` and its gradient.

    ``delta_i(X) = sum_j w_ij (x_i - x_j)`` on ``graph``; ``rest=None`` gives plain
    smoothness. Returns ``(value, gradient (N, 3))``.
    """
    return _native.laplacian(graph, rest, deformed)


class FitResult(NamedTuple):
    """The ``fit`` baseline's outcome."""

    points: np.ndarray
    """(N, 3) float32 deformed template, in correspondence with the template."""
    energy: float
    """The objective at ``points``."""
    initial_energy: float
    """The objective at the template."""
    chamfer: float
    """The one-sided Chamfer term at ``points`` (partial to deformed, squared L2 mean)."""
    iterations: int
    """L-BFGS iterations taken."""


def fit(
    template: np.ndarray,
    partial: np.ndarray,
    arap_weight: float | None = None,
    laplacian_weight: float | None = None,
    neighbors: int | None = None,
    iterations: int | None = None,
) -> FitResult:
    """Deforms ``template`` (N, 3) onto the partial cloud ``partial`` (M, 3).

    Minimises ``mean_p min_j |p - x'_j|^2 + arap_weight * ARAP + laplacian_weight * Lap``
    on the template's ``neighbors``-NN graph (uniform weights) with L-BFGS; ``None``
    takes the defaults of ``godeform fit``. Partial clouds above 2048 points are
    reduced by farthest point sampling.
    """
    return FitResult(*_native.fit(template, partial, arap_weight, laplacian_weight, neighbors, iterations))


def arap(graph: Graph, rest: np.ndarray, deformed: np.ndarray):
    """ARAP energy ``(1/N) sum_i sum_j w_ij |e'_ij - R_i e_ij|^2`` with optimal rotations.

    Returns ``(value, gradient (N, 3) float32, rotations (N, 3, 3) float64)``.
    """
    return _native.arap(graph, rest, deformed)
