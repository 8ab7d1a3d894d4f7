"""The torch losses (`godeform.torch`) against plain torch references, forward and
backward, in one run:

    python benches/torch_losses.py [--batch 8] [--points 2048]

- `chamfer_distance` (the Rust core finds the neighbours, torch differentiates the
  gathered pairs) against the same loss written with `torch.cdist` (the full B x N x N
  distance matrix), on float32 batches;
- `laplacian_loss` and `arap_loss` with their k-NN graphs built once and passed
  (`graphs=knn_graphs(rest, 8)`, the cached-graph path) against the same call that
  rebuilds the graphs each time.

Each row is the best of several calls (at least half a second of them) after a warm-up;
the values of both sides are checked to agree. Prints a Markdown table with the ratio
(reference / ours: above 1, godeform's way is faster).
"""

from __future__ import annotations

import argparse
import time

import torch

from godeform.torch import arap_loss, chamfer_distance, knn_graphs, laplacian_loss


def best_time(f, reps: int = 3) -> tuple[float, float]:
    """Best seconds over at least `reps` calls and half a second, and the last value."""
    f()
    best, value, done, began = float("inf"), None, 0, time.perf_counter()
    while done < reps or time.perf_counter() - began < 0.5:
        start = time.perf_counter()
        value = f()
        best = min(best, time.perf_counter() - start)
        done += 1
    return best, value


def cdist_chamfer(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    d = torch.cdist(x, y) ** 2
    return (d.min(2).values.mean(1) + d.min(1).values.mean(1)).mean()


def forward_backward(loss, *inputs):
    """A closure: the loss of fresh leaves of `inputs`, backpropagated; returns its value."""

    def run():
        leaves = [t.detach().clone().requires_grad_(True) for t in inputs]
        value = loss(*leaves)
        value.backward()
        return float(value.detach())

    return run


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--batch", type=int, default=8)
    parser.add_argument("--points", type=int, default=2048)
    args = parser.parse_args()
    b, n = args.batch, args.points
    g = torch.Generator().manual_seed(0)
    x = torch.rand(b, n, 3, generator=g)
    y = torch.rand(b, n, 3, generator=g) * 0.9 + 0.05
    rest = torch.rand(b, n, 3, generator=g)
    deformed = rest + 0.01 * torch.randn(b, n, 3, generator=g)
    graphs = knn_graphs(rest, 8)
    rows = [
        (
            f"chamfer_distance fwd+bwd, B {b}, N {n}",
            forward_backward(lambda a, c: chamfer_distance(a, c)[0], x, y),
            "torch.cdist",
            forward_backward(cdist_chamfer, x, y),
        ),
        (
            f"laplacian_loss fwd+bwd, B {b}, N {n}, cached graphs",
            forward_backward(lambda d: laplacian_loss(d, rest, graphs=graphs), deformed),
            "graphs rebuilt per call",
            forward_backward(lambda d: laplacian_loss(d, rest, k=8), deformed),
        ),
        (
            f"arap_loss fwd+bwd, B {b}, N {n}, cached graphs",
            forward_backward(lambda d: arap_loss(d, rest, graphs=graphs), deformed),
            "graphs rebuilt per call",
            forward_backward(lambda d: arap_loss(d, rest, k=8), deformed),
        ),
    ]
    print(f"torch threads: {torch.get_num_threads()}")
    print("| row | godeform | reference | reference time | ratio |")
    print("|---|---:|---|---:|---:|")
    for name, ours, ref_name, ref in rows:
        (mine, a), (theirs, c) = best_time(ours), best_time(ref)
        rel = abs(a - c) / max(abs(c), 1e-30)
        agree = "" if rel < 1e-4 else f" (values differ by {rel:.1e})"
        print(f"| {name} | {mine * 1e3:.1f} ms | {ref_name} | {theirs * 1e3:.1f} ms | {theirs / mine:.1f}x{agree} |", flush=True)


if __name__ == "__main__":
    main()
