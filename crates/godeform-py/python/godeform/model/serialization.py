"""Space-filling-curve codes of integer grid coordinates, PointTransformerV3's four orders.

``grid`` is (R, 3) int64 with columns (x, y, z), each in [0, 2**depth). Codes are int64
with 3 bits per level, the most significant level first:

- ``"z"``: Morton order; bit i of x, y, z goes to bit 3i + 2, 3i + 1, 3i of the code.
- ``"hilbert"``: Skilling's transposed Hilbert index ("Programming the Hilbert curve",
  2004, ``AxestoTranspose`` with x as the first axis) on ``depth`` bits, its bits
  interleaved like the Morton code.
- ``"z-trans"``, ``"hilbert-trans"``: the same with x and y swapped.
"""

from __future__ import annotations

import torch

__all__ = ["encode", "hilbert", "interleave", "z_order"]


def interleave(x: torch.Tensor, y: torch.Tensor, z: torch.Tensor, depth: int) -> torch.Tensor:
    """``sum_i (x_i << 3i + 2) | (y_i << 3i + 1) | (z_i << 3i)`` over bits i < depth."""
    code = torch.zeros_like(x)
    for i in range(depth):
        code |= ((x >> i) & 1) << (3 * i + 2) | ((y >> i) & 1) << (3 * i + 1) | ((z >> i) & 1) << (3 * i)
    return code


def z_order(grid: torch.Tensor, depth: int) -> torch.Tensor:
    """Morton codes (R,) of ``grid`` (R, 3)."""
    return interleave(grid[:, 0], grid[:, 1], grid[:, 2], depth)


def hilbert(grid: torch.Tensor, depth: int) -> torch.Tensor:
    """Hilbert codes (R,) of ``grid`` (R, 3) on a 2**depth cube (Skilling's algorithm)."""
    x = [grid[:, 0].clone(), grid[:, 1].clone(), grid[:, 2].clone()]
    q = 1 << (depth - 1)
    while q > 1:  # inverse undo
        p = q - 1
        for i in range(3):
            on = (x[i] & q) != 0
            t = (x[0] ^ x[i]) & p
            if i > 0:
                x[i] = torch.where(on, x[i], x[i] ^ t)
            x[0] = torch.where(on, x[0] ^ p, x[0] ^ t)
        q >>= 1
    for i in (1, 2):  # Gray encode
        x[i] = x[i] ^ x[i - 1]
    t = torch.zeros_like(x[0])
    q = 1 << (depth - 1)
    while q > 1:
        t = torch.where((x[2] & q) != 0, t ^ (q - 1), t)
        q >>= 1
    return interleave(x[0] ^ t, x[1] ^ t, x[2] ^ t, depth)


def encode(grid: torch.Tensor, order: str, depth: int) -> torch.Tensor:
    """The code (R,) of ``grid`` (R, 3) in ``order`` (one of the four above)."""
    if order.endswith("-trans"):
        grid = grid[:, [1, 0, 2]]
        order = order[: -len("-trans")]
    if order == "z":
        return z_order(grid, depth)
    if order == "hilbert":
        return hilbert(grid, depth)
    raise ValueError(f"unknown serialization order {order!r}")
