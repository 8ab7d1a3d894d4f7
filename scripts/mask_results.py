"""The automatic mask (`godeform deform --mask auto`) against a dataset's stored masks.

    python scripts/mask_results.py DATASET [--weights U2NET.onnx] [--json OUT.json]
    python scripts/mask_results.py --photos PHOTO... --weights NEW.onnx [--reference OLD.onnx] [--sheet OUT.png]

For every test target's first view (views/00): the salient-object network's mask, its IoU
with the stored mask, and the refusals (a mask covering too little or too much of the
image); per category, seen and unseen, and overall. Prints a table; --json writes each
target's IoU and the summary.

With --photos (images without stored masks) it compares two networks instead: per photo,
the IoU of the --weights network's mask with the --reference network's (default: the
original small network, assets/salient/u2netp.onnx, the fine-tunes' base) and the share of the image each covers; --sheet draws each photo
with both masks' outlines (reference blue, --weights green).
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
    parser.add_argument("dataset", type=Path, nargs="?")
    parser.add_argument("--photos", type=Path, nargs="+", default=None)
    parser.add_argument("--reference", type=Path, default=Path(__file__).resolve().parents[1] / "assets" / "salient" / "u2netp.onnx")
    parser.add_argument("--sheet", type=Path, default=None)
    parser.add_argument("--weights", type=Path, default=None)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args()
    if args.photos:
        return photos(args)
    if args.dataset is None:
        parser.error("give a DATASET or --photos")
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


def photos(args) -> None:
    """The two networks' masks on each photo: their IoU and coverage, and the sheet."""
    net = _native.SalientNet(str(args.weights) if args.weights else None, device=args.device)
    ref = _native.SalientNet(str(args.reference), device=args.device)
    rows, drawn = [], []
    print("| photo | IoU with the reference | covered (reference) | covered |")
    print("|---|---:|---:|---:|")
    for path in args.photos:
        image = _native.read_image(str(path))
        a, b = net.soft_mask(image) > 127, ref.soft_mask(image) > 127
        iou = float((a & b).sum() / max(1, (a | b).sum()))
        rows.append({"photo": path.name, "iou": iou, "covered": float(a.mean()), "covered_reference": float(b.mean())})
        drawn.append((path.name, image, b, a))
        print(f"| {path.name} | {iou:.3f} | {b.mean():.2f} | {a.mean():.2f} |")
    print(f"mean IoU {np.mean([r['iou'] for r in rows]):.3f} over {len(rows)} photos")
    if args.json:
        args.json.write_text(json.dumps({"photos": rows}, indent=1))
    if args.sheet:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        cols = min(4, len(drawn))
        rows_n = (len(drawn) + cols - 1) // cols
        fig, axes = plt.subplots(rows_n, cols, figsize=(4 * cols, 3.4 * rows_n), squeeze=False)
        for ax in axes.flat:
            ax.axis("off")
        for ax, (name, image, b, a) in zip(axes.flat, drawn):
            ax.imshow(image)
            ax.contour(b, levels=[0.5], colors="dodgerblue", linewidths=1.5)
            ax.contour(a, levels=[0.5], colors="lime", linewidths=1.5)
            ax.set_title(name, fontsize=9)
        fig.tight_layout()
        fig.savefig(args.sheet, dpi=80)
        print(f"wrote {args.sheet}", file=sys.stderr)


if __name__ == "__main__":
    main()
