"""The deformation backbone (docs/MODEL.md step 9): a PointTransformerV3-style U-Net over the
points at x_t, in plain PyTorch, with fixed serialization orders.

Rows of all B clouds are stacked cloud by cloud. Stage 0 has the B N points with integer
grid coordinates ``floor((x - min_cloud x) / grid_size)`` (float32 subtraction then
division, per axis, the minimum over the cloud's points); stage s + 1 has one row per
occupied cell of ``grid_s // pool_stride`` (in ascending voxel-key order, see
:mod:`godeform.model.sparse`), with that cell as its grid coordinate.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from .config import BackboneConfig
from .serialization import encode
from .sparse import SparseConv, Voxels, gather_rows, neighbor_table, segment_max, segment_mean, voxelize
from .transformer import Block, Mlp

__all__ = ["Backbone", "Level"]


class Level:
    """One resolution of the backbone's point set: ``grid`` (R, 3) int64, ``batch`` (R,)
    (ascending), its ``voxels`` (equal to the rows from stage 1 on) and their
    ``cpe_kernel``-cube neighbour ``table``."""

    def __init__(self, grid: torch.Tensor, batch: torch.Tensor, clouds: int, config: BackboneConfig):
        self.grid, self.batch, self.clouds, self.config = grid, batch, clouds, config
        self.voxels = voxelize(grid, batch, config.serialization_depth)
        self.table = neighbor_table(self.voxels, config.cpe_kernel, config.serialization_depth)
        self._patches: dict = {}

    def __len__(self) -> int:
        return self.grid.shape[0]

    def pooled(self) -> tuple[Level, torch.Tensor]:
        """The next coarser level and the row of it that each row of this one falls in."""
        parent = voxelize(self.grid // self.config.pool_stride, self.batch, self.config.serialization_depth)
        return Level(parent.grid, parent.batch, self.clouds, self.config), parent.inverse

    def patches(self, order: str, size: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Serialized patches: ``(index (P, size), mask (P, size), back (R,))``.

        Each cloud's rows are sorted by ``order``'s code (stable: ties keep the row order)
        and cut into ceil(n / size) patches of ``size`` consecutive rows; the last patch's
        empty slots hold row 0 and are masked out as keys (their outputs are dropped).
        ``index`` gives the row at each slot, ``back`` each row's flat slot ``p * size + j``.
        """
        cached = self._patches.get((order, size))
        if cached is not None:
            return cached
        depth = self.config.serialization_depth
        key = self.batch << (3 * depth) | encode(self.grid, order, depth)
        perm = torch.sort(key, stable=True).indices
        counts = torch.bincount(self.batch, minlength=self.clouds)
        starts = torch.cumsum(counts, 0) - counts
        per_cloud = (counts + size - 1) // size
        first_patch = torch.cumsum(per_cloud, 0) - per_cloud
        cloud = self.batch[perm]
        local = torch.arange(len(self), device=key.device) - starts[cloud]
        patch, slot = first_patch[cloud] + local // size, local % size
        total = int(per_cloud.sum())
        index = torch.zeros(total, size, dtype=torch.long, device=key.device)
        mask = torch.zeros(total, size, dtype=torch.bool, device=key.device)
        index[patch, slot] = perm
        mask[patch, slot] = True
        back = torch.empty_like(perm)
        back[perm] = patch * size + slot
        self._patches[(order, size)] = (index, mask, back)
        return index, mask, back


class ConditionalPositionalEncoding(nn.Module):
    """``norm(proj(gather(conv(segment_mean(x over voxels)))))``: rows averaged per voxel
    (a no-op after stage 0), a submanifold sparse conv, each row given its voxel's value."""

    def __init__(self, dim: int, kernel: int, eps: float):
        super().__init__()
        self.conv = SparseConv(dim, dim, kernel)
        self.proj = nn.Linear(dim, dim)
        self.norm = nn.LayerNorm(dim, eps=eps)

    def forward(self, x: torch.Tensor, level: Level) -> torch.Tensor:
        v: Voxels = level.voxels
        per_voxel = self.conv(segment_mean(x, v.inverse, len(v)), level.table)
        return self.norm(self.proj(gather_rows(per_voxel, v.inverse)))


class SerializedBlock(nn.Module):
    """``x += cpe(x)``, then a pre-norm transformer ``layer`` (:class:`Block`) inside the
    serialized patches of one order (keys masked in the padded last patches)."""

    def __init__(self, dim: int, heads: int, mlp_ratio: int, kernel: int, eps: float):
        super().__init__()
        self.cpe = ConditionalPositionalEncoding(dim, kernel, eps)
        self.layer = Block(dim, heads, mlp_ratio, eps)

    def forward(self, x: torch.Tensor, level: Level, order: str, patch: int) -> torch.Tensor:
        x = x + self.cpe(x, level)
        index, mask, back = level.patches(order, patch)
        return gather_rows(self.layer(gather_rows(x, index), key_mask=mask).flatten(0, 1), back)


class Projection(nn.Module):
    """``gelu(norm(proj(x)))``."""

    def __init__(self, cin: int, cout: int, eps: float):
        super().__init__()
        self.proj = nn.Linear(cin, cout)
        self.norm = nn.LayerNorm(cout, eps=eps)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return F.gelu(self.norm(self.proj(x)))


class Pooling(nn.Module):
    """Serialized grid pooling: ``gelu(norm(segment_max(proj(x) over each parent cell)))``."""

    def __init__(self, cin: int, cout: int, eps: float):
        super().__init__()
        self.proj = nn.Linear(cin, cout)
        self.norm = nn.LayerNorm(cout, eps=eps)

    def forward(self, x: torch.Tensor, inverse: torch.Tensor, parents: int) -> torch.Tensor:
        return F.gelu(self.norm(segment_max(self.proj(x), inverse, parents)))


class Unpooling(nn.Module):
    """Grid unpooling: ``skip(x_skip) + parent(x_parent)[inverse]``, both :class:`Projection`s."""

    def __init__(self, cparent: int, cskip: int, cout: int, eps: float):
        super().__init__()
        self.parent = Projection(cparent, cout, eps)
        self.skip = Projection(cskip, cout, eps)

    def forward(self, x_parent: torch.Tensor, x_skip: torch.Tensor, inverse: torch.Tensor) -> torch.Tensor:
        return self.skip(x_skip) + gather_rows(self.parent(x_parent), inverse)


class Stage(nn.Module):
    """``blocks`` at one level; block i attends in ``orders[i % len(orders)]``."""

    def __init__(self, dim: int, depth: int, heads: int, patch: int, c: BackboneConfig, eps: float):
        super().__init__()
        self.patch, self.orders = patch, c.orders
        self.blocks = nn.ModuleList(SerializedBlock(dim, heads, c.mlp_ratio, c.cpe_kernel, eps) for _ in range(depth))

    def forward(self, x: torch.Tensor, level: Level) -> torch.Tensor:
        for i, block in enumerate(self.blocks):
            x = block(x, level, self.orders[i % len(self.orders)], self.patch)
        return x


class Backbone(nn.Module):
    """``forward(x (B, N, 3), features (B, N, in_dim))`` -> velocities (B, N, 3).

    ``stem`` (:class:`Projection`) to ``enc_channels[0]``; encoder stage s (``enc.{s}``):
    for s > 0 ``pool`` from level s - 1, then its blocks; decoder stage s (``dec.{s}``, from
    the coarsest up): ``unpool`` from the stage above with encoder stage s's output as the
    skip, then its blocks; ``head`` (:class:`Mlp`: Linear, GELU, Linear) on stage 0's rows.
    """

    def __init__(self, in_dim: int, c: BackboneConfig, eps: float):
        super().__init__()
        self.config = c
        self.stem = Projection(in_dim, c.enc_channels[0], eps)
        self.enc = nn.ModuleList()
        for s, dim in enumerate(c.enc_channels):
            stage = Stage(dim, c.enc_depths[s], c.enc_heads[s], c.enc_patch_size[s], c, eps)
            if s > 0:
                stage.pool = Pooling(c.enc_channels[s - 1], dim, eps)
            self.enc.append(stage)
        self.dec = nn.ModuleList()
        for s, dim in enumerate(c.dec_channels):
            above = c.dec_channels[s + 1] if s + 1 < len(c.dec_channels) else c.enc_channels[-1]
            stage = Stage(dim, c.dec_depths[s], c.dec_heads[s], c.dec_patch_size[s], c, eps)
            stage.unpool = Unpooling(above, c.enc_channels[s], dim, eps)
            self.dec.append(stage)
        self.head = Mlp(c.dec_channels[0] if c.dec_channels else c.enc_channels[0], c.head_hidden, 3)

    def levels(self, x: torch.Tensor) -> tuple[list[Level], list[torch.Tensor]]:
        """The levels of the point set at ``x`` (B, N, 3) and, for each level after the
        first, the row of it that each row of the level below falls in."""
        b, n, _ = x.shape
        x = x.detach()
        grid = torch.floor((x - x.amin(dim=1, keepdim=True)) / self.config.grid_size).long().reshape(-1, 3)
        batch = torch.arange(b, device=x.device).repeat_interleave(n)
        levels, inverses = [Level(grid, batch, b, self.config)], []
        for _ in range(1, len(self.enc)):
            level, inverse = levels[-1].pooled()
            levels.append(level)
            inverses.append(inverse)
        return levels, inverses

    def forward(self, x: torch.Tensor, features: torch.Tensor) -> torch.Tensor:
        b, n, _ = x.shape
        levels, inverses = self.levels(x)
        h = self.stem(features.reshape(b * n, -1))
        skips = []
        for s, stage in enumerate(self.enc):
            if s > 0:
                h = stage.pool(h, inverses[s - 1], len(levels[s]))
            h = stage(h, levels[s])
            skips.append(h)
        for s in reversed(range(len(self.dec))):
            stage = self.dec[s]
            h = stage(stage.unpool(h, skips[s], inverses[s]), levels[s])
        return self.head(h).reshape(b, n, 3)
