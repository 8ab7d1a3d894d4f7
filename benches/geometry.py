"""Geometry benchmark: godeform against the reference implementations, in one run.

    python benches/geometry.py [--quick]

Each row is measured in a fresh child process so that its peak memory (the growth of
the process's high-water RSS during the timed calls) belongs to it alone. Times are the
best of several repetitions (at least half a second of them) after a warm-up. Prints a Markdown table: our time, the
reference's time, the ratio (reference / ours, > 1 means godeform is faster), and peak
extra memory of each. One reference is godeform itself: `godeform_floor`, the same call
on one thread divided by the thread count, the floor of perfect scaling (its ratio is
below 1 by what the parallel call costs beyond that).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time

import numpy as np


def cloud(n, seed, scale=1.0, offset=0.0):
    return (np.random.default_rng(seed).uniform(-scale, scale, (n, 3)) + offset).astype(np.float32)


# --- the implementations, each a function of (a, b) returning a number ---------------

def chamfer_godeform(a, b):
    import godeform
    return godeform.chamfer(a, b).distance


def chamfer_godeform_floor(a, b):
    """The same call on one thread (its child runs with RAYON_NUM_THREADS=1), timed as
    that time over the parent's thread count: the floor of perfect scaling, which a
    call's fixed costs (the threads' wake-up, the merge, Python) keep it above."""
    return chamfer_godeform(a, b)


# Implementations measured on one thread, their time divided by the parent's threads.
ONE_THREAD = {"chamfer_godeform_floor"}


def chamfer_ckdtree(a, b):
    from scipy.spatial import cKDTree
    da, _ = cKDTree(b).query(a, workers=-1)
    db, _ = cKDTree(a).query(b, workers=-1)
    return (da ** 2).mean() + (db ** 2).mean()


def chamfer_pykdtree(a, b):
    from pykdtree.kdtree import KDTree
    da, _ = KDTree(b).query(a)
    db, _ = KDTree(a).query(b)
    return (da.astype(np.float64) ** 2).mean() + (db.astype(np.float64) ** 2).mean()


def chamfer_torch_cdist(a, b):
    import torch
    d = torch.cdist(torch.from_numpy(a), torch.from_numpy(b)) ** 2
    return (d.min(1).values.mean() + d.min(0).values.mean()).item()


def emd_godeform(a, b):
    import godeform
    return godeform.emd(a, b).distance


def emd_scipy(a, b):
    from scipy.optimize import linear_sum_assignment
    from scipy.spatial.distance import cdist
    cost = cdist(a, b)
    r, c = linear_sum_assignment(cost)
    return cost[r, c].mean()


def emd_pot(a, b):
    import ot
    from scipy.spatial.distance import cdist
    w = np.full(len(a), 1.0 / len(a))
    return ot.emd2(w, w, cdist(a, b))


def knn_godeform(a, b):
    import godeform
    return float(godeform.knn(a, a, 16)[1].sum())


def knn_ckdtree(a, b):
    from scipy.spatial import cKDTree
    d, _ = cKDTree(a).query(a, 16, workers=-1)
    return float((d ** 2).sum())


IMPLEMENTATIONS = {f.__name__: f for f in [chamfer_godeform, chamfer_godeform_floor, chamfer_ckdtree, chamfer_pykdtree, chamfer_torch_cdist, emd_godeform, emd_scipy, emd_pot, knn_godeform, knn_ckdtree]}

# (row name, points, ours, references, repetitions)
ROWS = [
    ("Chamfer 1024 vs 1024", 1024, "chamfer_godeform", ["chamfer_godeform_floor", "chamfer_ckdtree", "chamfer_pykdtree", "chamfer_torch_cdist"], 50),
    ("Chamfer 16384 vs 16384", 16384, "chamfer_godeform", ["chamfer_ckdtree", "chamfer_pykdtree", "chamfer_torch_cdist"], 5),
    ("Exact EMD 1024", 1024, "emd_godeform", ["emd_scipy", "emd_pot"], 3),
    ("Exact EMD 2048", 2048, "emd_godeform", ["emd_scipy", "emd_pot"], 2),
    ("k-NN k=16, 100k points", 100_000, "knn_godeform", ["knn_ckdtree"], 3),
    ("Chamfer 1M vs 1M", 1_000_000, "chamfer_godeform", ["chamfer_ckdtree"], 1),
]


def measure(impl: str, n: int, reps: int) -> dict:
    """Runs in the child: best time over `reps` after a warm-up, and peak extra RSS."""
    a, b = cloud(n, 1), cloud(n, 2, 0.9, 0.05)
    f = IMPLEMENTATIONS[impl]
    if n <= 2048 or reps > 1:
        f(a[: min(n, 256)], b[: min(n, 256)])  # load libraries, start thread pools
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    best, value, done, began = float("inf"), None, 0, time.perf_counter()
    # At least `reps` calls and at least half a second of them, so that short rows are
    # timed on a machine whose cores are all awake (a VM's idle vCPU takes a while).
    while done < reps or time.perf_counter() - began < 0.5:
        start = time.perf_counter()
        value = f(a, b)
        best = min(best, time.perf_counter() - start)
        done += 1
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - before
    return {"seconds": best, "value": float(value), "peak_mib": peak / 1024}


def child(impl: str, n: int, reps: int) -> dict:
    env = {**os.environ, "RAYON_NUM_THREADS": "1"} if impl in ONE_THREAD else None
    out = subprocess.run([sys.executable, __file__, "--child", impl, str(n), str(reps)], capture_output=True, text=True, env=env)
    if out.returncode != 0:
        return {"error": out.stderr.strip().splitlines()[-1] if out.stderr.strip() else f"exit {out.returncode}"}
    result = json.loads(out.stdout)
    if impl in ONE_THREAD:
        import godeform
        result["seconds"] /= godeform.threads()
    return result


def fmt_time(s):
    return f"{s * 1e3:.3f} ms" if s < 1 else f"{s:.2f} s"


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="skip the 1M-point row")
    parser.add_argument("--child", nargs=3, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        impl, n, reps = args.child
        print(json.dumps(measure(impl, int(n), int(reps))))
        return

    import godeform
    print(f"godeform threads: {godeform.threads()}")
    print("| row | godeform | peak MiB | reference | reference time | peak MiB | ratio |")
    print("|---|---:|---:|---|---:|---:|---:|")
    for name, n, ours, refs, reps in ROWS:
        if args.quick and n >= 1_000_000:
            continue
        mine = child(ours, n, reps)
        for ref in refs:
            theirs = child(ref, n, reps)
            if "error" in theirs or "error" in mine:
                print(f"| {name} | {fmt_time(mine.get('seconds', float('nan')))} | | {ref} | failed: {theirs.get('error', mine.get('error'))} | | |")
                continue
            rel = abs(mine["value"] - theirs["value"]) / max(abs(theirs["value"]), 1e-30)
            agree = "" if rel < 1e-4 else f" (values differ by {rel:.1e})"
            print(
                f"| {name} | {fmt_time(mine['seconds'])} | {mine['peak_mib']:.1f} | {ref.split('_', 1)[1]} | "
                f"{fmt_time(theirs['seconds'])} | {theirs['peak_mib']:.1f} | {theirs['seconds'] / mine['seconds']:.1f}x{agree} |",
                flush=True,
            )


if __name__ == "__main__":
    main()
