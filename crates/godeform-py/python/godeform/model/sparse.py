"""Voxels of point rows, submanifold sparse convolution over a hashed neighbour table, and
segment reductions: the Rust backend's ``neighbor_table``, ``sparse_conv`` and
``segment_reduce``.

Rows of several clouds are stacked; ``batch`` (R,) gives each row's cloud. A voxel's key is
``batch << 3 depth | z << 2 depth | y << depth | x``, and voxels are numbered in ascending
key order (no output depends on this numbering; it only has to be one).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import nn

__all__ = ["SparseConv", "gather_rows", "Voxels", "kernel_offsets", "neighbor_table", "segment_max", "segment_mean", "voxelize"]


@dataclass
class Voxels:
    """The occupied voxels of some rows: ``key`` (V,) ascending, ``grid`` (V, 3),
    ``batch`` (V,), and ``inverse`` (R,), the voxel of each row."""

    key: torch.Tensor
    grid: torch.Tensor
    batch: torch.Tensor
    inverse: torch.Tensor

    def __len__(self) -> int:
        return self.key.shape[0]


def gather_rows(x: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
    """Rows ``index`` (any shape) of ``x`` (R, C) -> (*index.shape, C) (``index_select``,
    whose backward is a fast ``index_add``)."""
    return x.index_select(0, index.reshape(-1)).reshape(*index.shape, x.shape[-1])


def voxel_key(grid: torch.Tensor, batch: torch.Tensor, depth: int) -> torch.Tensor:
    """``batch << 3 depth | z << 2 depth | y << depth | x`` (R,) int64."""
    return batch << (3 * depth) | grid[:, 2] << (2 * depth) | grid[:, 1] << depth | grid[:, 0]


def voxelize(grid: torch.Tensor, batch: torch.Tensor, depth: int) -> Voxels:
    """The distinct (batch, grid) cells of rows ``grid`` (R, 3) int64, ``batch`` (R,)."""
    if grid.numel() and (grid.min() < 0 or grid.max() >= 1 << depth):
        raise ValueError(f"grid coordinates must lie in [0, 2**{depth}), got [{grid.min().item()}, {grid.max().item()}]")
    key, inverse = torch.unique(voxel_key(grid, batch, depth), sorted=True, return_inverse=True)
    first = torch.full((key.shape[0],), grid.shape[0], dtype=torch.long, device=grid.device)
    first = first.scatter_reduce(0, inverse, torch.arange(grid.shape[0], device=grid.device), reduce="amin")
    return Voxels(key, grid.index_select(0, first), batch.index_select(0, first), inverse)


def kernel_offsets(size: int) -> torch.Tensor:
    """(size^3, 3) offsets (dx, dy, dz) of a cubic kernel in (dz, dy, dx) lexicographic order,
    each from -size // 2 to size // 2: offset o = (dz + r) size^2 + (dy + r) size + (dx + r)
    is tap ``[dz + r, dy + r, dx + r]`` of a dense Conv3d weight over (z, y, x) volumes."""
    r = torch.arange(-(size // 2), size // 2 + 1)
    dz, dy, dx = torch.meshgrid(r, r, r, indexing="ij")
    return torch.stack((dx, dy, dz), dim=-1).reshape(-1, 3)


def neighbor_table(voxels: Voxels, size: int, depth: int) -> torch.Tensor:
    """(V, size^3) int64: the voxel at each kernel offset (:func:`kernel_offsets`) of each
    voxel in the same cloud, -1 where it is not occupied."""
    offsets = kernel_offsets(size).to(voxels.grid.device)
    cells = voxels.grid[:, None, :] + offsets[None]
    inside = ((cells >= 0) & (cells < 1 << depth)).all(-1)
    batch = voxels.batch[:, None].expand(-1, offsets.shape[0])
    key = voxel_key(cells.clamp(0, (1 << depth) - 1).reshape(-1, 3), batch.reshape(-1), depth).reshape(cells.shape[:2])
    pos = torch.searchsorted(voxels.key, key).clamp(max=len(voxels) - 1)
    found = inside & (voxels.key[pos] == key)
    return torch.where(found, pos, -1)


def segment_mean(x: torch.Tensor, inverse: torch.Tensor, count: int) -> torch.Tensor:
    """Channel means (count, C) of the rows of ``x`` (R, C) sharing a segment ``inverse`` (R,):
    the sum in ascending row order divided by the number of rows."""
    total = x.new_zeros(count, x.shape[1]).index_add(0, inverse, x)
    return total / torch.bincount(inverse, minlength=count).to(x.dtype)[:, None]


def segment_max(x: torch.Tensor, inverse: torch.Tensor, count: int) -> torch.Tensor:
    """Channel maxima (count, C) of the rows of ``x`` (R, C) sharing a segment ``inverse``."""
    index = inverse[:, None].expand_as(x)
    return x.new_zeros(count, x.shape[1]).scatter_reduce(0, index, x, reduce="amax", include_self=False)


class SparseConv(nn.Module):
    """Submanifold sparse convolution: ``out_i = bias + sum_o x_{table[i, o]} weight[o]``
    over the kernel offsets o with an occupied neighbour. ``weight`` is (size^3, Cin, Cout)
    in :func:`kernel_offsets` order (the Rust kernel's layout; a dense Conv3d weight
    (Cout, Cin, kz, ky, kx) is ``weight.permute(2, 1, 0).reshape(Cout, Cin, size, size, size)``)."""

    def __init__(self, cin: int, cout: int, size: int):
        super().__init__()
        taps = size**3
        bound = 1 / math.sqrt(taps * cin)
        self.weight = nn.Parameter(torch.empty(taps, cin, cout).uniform_(-bound, bound))
        self.bias = nn.Parameter(torch.empty(cout).uniform_(-bound, bound))

    def forward(self, x: torch.Tensor, table: torch.Tensor) -> torch.Tensor:
        """``x`` (V, Cin) voxel features, ``table`` (V, size^3) from :func:`neighbor_table`."""
        padded = torch.cat((x, x.new_zeros(1, x.shape[1])), dim=0)
        gathered = gather_rows(padded, torch.where(table >= 0, table, x.shape[0]))
        return gathered.flatten(1) @ self.weight.flatten(0, 1) + self.bias
