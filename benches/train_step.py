"""Training throughput with cached features, and the share of a step spent in the Rust
core, against the same steps with pure Python references for the Rust losses:

    python benches/train_step.py [--dataset DIR] [--steps 20] [--threads 1]

Without ``--dataset`` a small dataset is generated with ``target/release/godeform``
(build it first). The trainer runs the ``tiny`` network from a random initialisation
(speed does not depend on the weights) with the settings of the project's fine-tunes
(batch 8, nearest pairs 0.5, part-aware targets 0.3, every loss term on). Each run
first fills the feature cache and takes ``--warmup`` steps, then resumes for
``--steps`` timed steps:

- ``godeform``: the trainer as shipped; its samples/s are those of an unprofiled run,
  the share of the Rust core (every call into the native module: the EMD targets, the
  Chamfer and graph losses' forward and backward, the k-NN graphs) that of the same
  steps under cProfile;
- ``reference``: the same steps with the EMD targets from
  ``scipy.optimize.linear_sum_assignment`` on the full cost matrix and the Chamfer
  loss from ``torch.cdist`` (what a trainer without the Rust core would use).

Prints a Markdown table with the ratio (reference time / godeform time).
"""

from __future__ import annotations

import argparse
import cProfile
import json
import contextlib
import pstats
import subprocess
import sys
import tempfile
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import scipy.optimize
import scipy.spatial
import torch

import godeform
import godeform.torch as gt
from godeform.train import TrainConfig, train
from godeform.train.config import OptimConfig

ROOT = Path(__file__).resolve().parent.parent


def generate(folder: Path) -> Path:
    """A dataset large enough that the timed steps' (template, target) pairs are mostly
    new, so that their EMD targets are computed as in a real run, not taken from the
    trainer's per-pair memo."""
    binary = ROOT / "target" / "release" / "godeform"
    if not binary.exists():
        sys.exit(f"{binary}: not built; run `cargo build --release -p godeform-cli` first, or pass --dataset")
    data = folder / "data"
    subprocess.run(
        [str(binary), "dataset", "generate", str(data), "--seed", "11", "--shapes-per-category", "24", "--templates", "4", "--resolution", "128", "--views", "8", "--points", "1024", "-q"],
        check=True,
    )
    return data


def reference_emd(a, b, max_relative_gap=None, labels_a=None, labels_b=None, mismatch_cost=0.0):
    """``godeform.emd``'s assignment from scipy: the exact optimum of the same cost."""
    cost = scipy.spatial.distance.cdist(a, b)
    if labels_a is not None and labels_b is not None and mismatch_cost > 0:
        cost += mismatch_cost * (labels_a[:, None] != labels_b[None, :])
    _, cols = scipy.optimize.linear_sum_assignment(cost)
    return SimpleNamespace(assignment=cols)


def reference_chamfer(x, y, point_reduction="mean", **_):
    """The trainer's Chamfer term (squared L2, batch mean) from the full distance matrix."""
    d = torch.cdist(x, y) ** 2
    reduce = (lambda t: t.mean(1)) if point_reduction == "mean" else (lambda t: t.sum(1))
    return (reduce(d.min(2).values) + reduce(d.min(1).values)).mean(), None


@contextlib.contextmanager
def references():
    saved = godeform.emd, gt.chamfer_distance
    godeform.emd, gt.chamfer_distance = reference_emd, reference_chamfer
    try:
        yield
    finally:
        godeform.emd, gt.chamfer_distance = saved


def native_labels() -> tuple[set[str], tuple[str, ...]]:
    """How cProfile names the native module's calls: the exact labels of its classes'
    static and class methods, and the substrings of its functions and methods."""
    exact, parts = set(), ["godeform._native."]
    for name in dir(godeform._native):
        item = getattr(godeform._native, name)
        if isinstance(item, type):
            parts.append(f" of '{item.__module__}.{item.__name__}' objects")
            exact.update(f"<built-in method {m}>" for m in vars(item) if not m.startswith("_"))
    return exact, tuple(parts)


def native_seconds(stats: pstats.Stats) -> float:
    """Seconds spent inside the native module's calls (their own time)."""
    exact, parts = native_labels()
    return sum(
        own for (filename, _, label), (_, _, own, _, _) in stats.stats.items()
        if filename == "~" and (label in exact or any(p in label for p in parts))
    )


def timed(dataset: Path, folder: Path, config: TrainConfig, warmup: int, steps: int, profile: bool):
    """(samples/s of the timed steps, seconds in the Rust core or None, wall seconds,
    the last step's loss)."""
    run = folder / "run"
    train(dataset, run, config, stop_after=warmup)
    profiler = cProfile.Profile() if profile else None
    if profiler:
        profiler.enable()
    result = train(dataset, run, resume=True, stop_after=warmup + steps)
    if profiler:
        profiler.disable()
    elapsed = steps * config.optim.batch_size / result.samples_per_second
    native = native_seconds(pstats.Stats(profiler)) if profiler else None
    last = json.loads((run / "log.jsonl").read_text().splitlines()[-1])
    return result.samples_per_second, native, elapsed, last["loss"]


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--dataset", type=Path)
    parser.add_argument("--steps", type=int, default=20)
    parser.add_argument("--warmup", type=int, default=3)
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        dataset = args.dataset or generate(tmp)
        total = args.warmup + args.steps
        # The tiny preset with plain template views, as the generator's random-appearance
        # datasets have (and the fine-tunes of docs/TRAINING.md use).
        model = json.loads((ROOT / "assets" / "configs" / "tiny.json").read_text())
        model["template"]["views_appearance"] = "plain"
        (tmp / "model.json").write_text(json.dumps(model))
        config = TrainConfig(
            model=str(tmp / "model.json"),
            cache_dir=str(tmp / "cache"),
            nearest_pairs=0.5,
            optim=OptimConfig(steps=total, batch_size=8, lr=2e-4),
            log_every=total,
        )
        rows = {}
        rows["godeform"] = timed(dataset, tmp / "ours", config, args.warmup, args.steps, profile=False)
        _, native, wall, _ = timed(dataset, tmp / "ours-profiled", config, args.warmup, args.steps, profile=True)
        with references():
            rows["reference"] = timed(dataset, tmp / "reference", config, args.warmup, args.steps, profile=False)
    ours, ref = rows["godeform"][0], rows["reference"][0]
    losses = rows["godeform"][3], rows["reference"][3]
    if abs(losses[0] - losses[1]) > 1e-3 * abs(losses[1]):
        print(f"WARNING: the last losses differ (godeform {losses[0]:.6g}, reference {losses[1]:.6g}): the two runs did not train the same", file=sys.stderr)
    print(f"tiny, batch 8, {args.threads} torch thread(s), {args.steps} steps after {args.warmup}, features cached\n")
    print("| trainer | samples/s | s per step | share in the Rust core | ratio |")
    print("|---|---:|---:|---:|---:|")
    print(f"| godeform | {ours:.2f} | {8 / ours:.3f} | {native / wall:.0%} (profiled) | |")
    print(f"| reference (scipy EMD, torch.cdist Chamfer) | {ref:.2f} | {8 / ref:.3f} | | {ours / ref:.2f}x |")
    print(f"\nlast loss: godeform {losses[0]:.6g}, reference {losses[1]:.6g}")


if __name__ == "__main__":
    main()
