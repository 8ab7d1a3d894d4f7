"""The automatic mask (`godeform deform --mask auto`) against a dataset's stored masks.

    python scripts/mask_results.py DATASET [--weights U2NET.onnx] [--json OUT.json]

For every test target's first view (views/00): the salient-object network's mask, its IoU
with the stored mask, and the refusals (a mask covering too little or too much of the
image); per category, seen and unseen, and overall. Prints a table; --json writes each
target's IoU and the summary.
"""

import argparse
import json
import sys
import time
from collections import defaultdict
from pathlib import Path

import numpy as np

from godeform import _native


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("dataset", type=Path)
    parser.add_argument("--weights", type=Path, default=None)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args()
    manifest = json.loads((args.dataset / "manifest.json").read_text())
    net = _native.SalientNet(str(args.weights) if args.weights else None, device=args.device)
    targets = [e for e in manifest["shapes"] if e["role"] == "test"]
    rows, began = [], time.perf_counter()
    for i, e in enumerate(targets):
        view = args.dataset / "shapes" / e["category"] / e["id"] / "views" / "00"
        image = _native.read_image(str(view / "rgb.png"))
        stored = _native.read_mask(str(view / "mask.png"))
        try:
            auto = net.mask(image)
            iou = float((auto & stored).sum() / max(1, (auto | stored).sum()))
            refused = None
        except ValueError as err:
            iou, refused = 0.0, str(err)
        rows.append({"target": e["id"], "category": e["category"], "seen": e["seen"], "iou": iou, "refused": refused})
        print(f"\r{i + 1}/{len(targets)} targets", end="", file=sys.stderr)
    print(f"\r{len(targets)} targets in {time.perf_counter() - began:.0f} s", file=sys.stderr)
    groups = defaultdict(list)
    for r in rows:
        groups[(not r["seen"], r["category"])].append(r)
    summary = {}
    print("| category | seen | targets | mask IoU (mean) | median | refused |")
    print("|---|---|---:|---:|---:|---:|")
    for (unseen, category), rs in sorted(groups.items()):
        ious = [r["iou"] for r in rs]
        refused = sum(r["refused"] is not None for r in rs)
        summary[category] = {"seen": not unseen, "targets": len(rs), "iou": float(np.mean(ious)), "refused": refused}
        print(f"| {category} | {'no' if unseen else 'yes'} | {len(rs)} | {np.mean(ious):.3f} | {np.median(ious):.3f} | {refused} |")
    for label, seen in (("seen", True), ("unseen", False)):
        ious = [r["iou"] for r in rows if r["seen"] == seen]
        if ious:
            summary[label] = {"targets": len(ious), "iou": float(np.mean(ious))}
            print(f"| **{label}** | | {len(ious)} | {np.mean(ious):.3f} | {np.median(ious):.3f} | {sum(r['refused'] is not None for r in rows if r['seen'] == seen)} |")
    if args.json:
        args.json.write_text(json.dumps({"targets": rows, "summary": summary}, indent=1))


if __name__ == "__main__":
    main()
