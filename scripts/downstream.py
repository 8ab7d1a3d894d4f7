"""What a correspondence carries onto the object: contact maps and grasps moved from the
template to the target, scored on the target's own surface and parts (issue 24).

    python scripts/downstream.py DATASET --pairs DATASET/eval/RESULTS.jsonl \
        [--method NAME=PREDICTIONS_DIR ...] [--out downstream.jsonl] [--format text|json]

The pairs are the random-template rows of a `godeform eval` results file (its identity
rows). Each pair is scored for the deformations:

- ``identity``: the template itself;
- ``oracle-emd``: each template point at its exact EMD partner on the target (the plain
  flow target);
- ``oracle-part``: at its partner under ``|p - q| + 0.3 [part names differ]`` (the
  part-aware flow target, the eval's part ceiling);
- ``NAME=DIR``: the PLYs ``DIR/<target>__<template>.ply`` (with ``template_index``) that
  `godeform eval` keeps in DATASET/eval/predictions/.

Contact map: per category one part that a robot touches (:data:`CONTACT_PART`). The
template's map is 1 on that part's points, 0 elsewhere; each target point takes the value
of its nearest deformed template point (the rule of the eval's part accuracy). Scored:
the IoU of that region and the target's own part, over the target's points.

Grasp: four contacts on the template's contact part, two antipodal pairs (:func:`plan_grasp`),
friction 0.5, in force closure on the template. Each contact moves with its template
point and is then placed on the real object: snapped to the nearest target point, with
that point's inward normal. Scored: the share of contacts on the target's contact part,
their distance from the deformed position to the target (canonical units), and force
closure and Ferrari-Canny epsilon on the target (``godeform._native.grasp_quality``,
torques about the target's centroid over its radius).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

import godeform
from godeform import _native
from godeform.train.objective import correspondence

#: The part a robot touches, per category (grasped, pressed or placed on).
CONTACT_PART = {
    "airplane": "fuselage",
    "bottle": "cap",
    "bowl": "outside",
    "cabinet": "handle",
    "camera": "body",
    "car": "body",
    "chair": "back",
    "lotion_pump": "pump",
    "mug": "handle",
    "table": "top",
    "teapot": "handle",
}
FRICTION = 0.5
#: The part-aware cost's mismatch (canonical units), as the eval's ceiling.
MISMATCH = 0.3


class Shape:
    """A dataset shape's points (N, 3), outward normals (N, 3) and part names (N,)."""

    def __init__(self, folder: Path):
        cloud = godeform.read_mesh(str(folder / "points.ply"))
        names = json.loads((folder / "parts.json").read_text())
        if "normals" not in cloud or "part" not in cloud["properties"]:
            raise ValueError(f"{folder / 'points.ply'}: a dataset shape's points need normals and a part property")
        self.points = cloud["vertices"].astype(np.float64)
        self.normals = cloud["normals"].astype(np.float64)
        self.parts = np.array([names[i] for i in cloud["properties"]["part"]])


def shape_folder(dataset: Path, shape_id: str) -> Path:
    return dataset / "shapes" / shape_id.rsplit("_", 1)[0] / shape_id


def oracle(template: Shape, target: Shape, part_aware: bool) -> np.ndarray:
    """Each template point at its exact EMD partner (part-aware with the mismatch cost):
    the trainer's flow target x1 (:func:`godeform.train.objective.correspondence`)."""
    parts = (template.parts, target.parts) if part_aware else None
    return target.points[correspondence(template.points, target.points, parts, MISMATCH if part_aware else 0.0)]


def prediction(path: Path, n: int) -> np.ndarray:
    """A predicted deformation in the template's point order."""
    cloud = godeform.read_mesh(str(path))
    order = cloud["properties"].get("template_index")
    if order is None or len(order) != n or sorted(order.tolist()) != list(range(n)):
        raise ValueError(f"{path}: template_index is not a permutation of the template's {n} points")
    out = np.empty((n, 3))
    out[order] = cloud["vertices"]
    return out


def contact_iou(deformed: np.ndarray, template_region: np.ndarray, target: Shape, part: str) -> float:
    """IoU, over the target's points, of the transferred region and the target's part."""
    nearest = cKDTree(deformed).query(target.points)[1]
    moved, truth = template_region[nearest], target.parts == part
    union = np.count_nonzero(moved | truth)
    return float(np.count_nonzero(moved & truth) / union) if union else 1.0


def quality(points: np.ndarray, normals: np.ndarray, cloud: np.ndarray) -> dict:
    """Force closure and epsilon of contacts at `points` with inward `normals` on `cloud`."""
    center = cloud.mean(0)
    radius = float(np.linalg.norm(cloud - center, axis=1).max())
    q = _native.grasp_quality(np.ascontiguousarray(points, np.float32), np.ascontiguousarray(normals, np.float32), FRICTION, tuple(float(c) for c in center), radius)
    return {"closure": bool(q["force_closure"]), "epsilon": float(q["epsilon"])}


def plan_grasp(shape: Shape, part: str, candidates: int = 24) -> np.ndarray | None:
    """Four template point indices on `part`: two antipodal pairs (each finger's inward
    normal along the line to its partner) on distinct lines (midpoints apart or directions
    30 degrees apart), the best-scoring such grasp in force closure on the template, or
    None."""
    idx = np.flatnonzero(shape.parts == part)
    if len(idx) < 4:
        return None
    p, n = shape.points[idx], shape.normals[idx]
    d = p[None, :, :] - p[:, None, :]
    length = np.linalg.norm(d, axis=2)
    unit = d / np.maximum(length, 1e-12)[..., None]
    # Finger i pushes along -n_i towards j; finger j along -n_j towards i.
    score = np.minimum(np.einsum("ijk,ik->ij", unit, -n), np.einsum("ijk,jk->ij", unit, n))
    score[length < 0.02] = -np.inf
    i, j = np.unravel_index(np.argsort(-score, axis=None)[: candidates * 40], score.shape)
    pairs = [(a, b) for a, b in zip(i, j) if a < b][: candidates * 4]
    for first, (a, b) in enumerate(pairs[:candidates]):
        tried = 0
        for c, e in pairs[first + 1 :]:
            apart = np.linalg.norm((p[c] + p[e]) - (p[a] + p[b])) / 2 >= 0.25 * length[a, b]
            turned = abs(float(unit[a, b] @ unit[c, e])) <= np.cos(np.radians(30))
            if len({a, b, c, e}) < 4 or not (apart or turned):
                continue
            chosen = np.array([a, b, c, e])
            if quality(p[chosen], -n[chosen], shape.points)["closure"]:
                return idx[chosen]
            tried += 1
            if tried == 4:
                break
    return None


def score_pair(template: Shape, target: Shape, part: str, grasp: np.ndarray | None, deformed: np.ndarray) -> dict:
    region = template.parts == part
    row = {"contact_iou": contact_iou(deformed, region, target, part)}
    if grasp is not None:
        moved = deformed[grasp]
        dist, nearest = cKDTree(target.points).query(moved)
        row.update(quality(target.points[nearest], -target.normals[nearest], target.points))
        row["on_part"] = float(np.mean(target.parts[nearest] == part))
        row["surface_distance"] = float(dist.mean())
    return row


def summarize(rows: list[dict], methods: list[str]) -> list[dict]:
    """Per method and split: means, and paired differences to identity with standard errors."""
    out = []
    for seen in (True, False):
        base = {(r["target"], r["template"]): r for r in rows if r["method"] == "identity" and r["seen"] == seen}
        for m in methods:
            rs = [r for r in rows if r["method"] == m and r["seen"] == seen]
            if not rs:
                continue
            cell = {"method": m, "split": "seen" if seen else "unseen", "pairs": len(rs)}
            for key in ("contact_iou", "on_part", "closure", "epsilon", "surface_distance"):
                vals = [(float(r[key]), float(base[(r["target"], r["template"])][key])) for r in rs if key in r]
                if not vals:
                    continue
                v = np.array(vals)
                diff = v[:, 0] - v[:, 1]
                cell[key] = float(v[:, 0].mean())
                cell[key + "_vs_identity"] = [float(diff.mean()), float(diff.std(ddof=1) / np.sqrt(len(diff))) if len(diff) > 1 else float("nan")]
                cell["grasps" if key == "closure" else "_"] = len(vals)
            cell.pop("_", None)
            out.append(cell)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("dataset", type=Path)
    ap.add_argument("--pairs", type=Path, required=True, help="a `godeform eval` results file (JSON lines); its random-template identity rows are the pairs")
    ap.add_argument("--method", action="append", default=[], help="NAME=DIR of prediction PLYs (repeatable)")
    ap.add_argument("--out", type=Path, help="per-pair rows, JSON lines")
    ap.add_argument("--format", choices=("text", "json"), default="text")
    args = ap.parse_args(argv)
    predicted = {}
    for spec in args.method:
        name, sep, folder = spec.partition("=")
        if not sep or not name or not Path(folder).is_dir():
            ap.error(f"--method {spec!r}: expected NAME=DIR with DIR a folder of prediction PLYs")
        predicted[name] = Path(folder)
    try:
        lines = args.pairs.read_text().splitlines()
        pairs = [json.loads(line) for line in lines if line.strip()]
    except (OSError, json.JSONDecodeError) as e:
        ap.error(f"--pairs {args.pairs}: {e}")
    pairs = [p for p in pairs if p.get("method") == "identity" and p.get("selection") == "random"]
    if not pairs:
        ap.error(f"--pairs {args.pairs}: no identity rows with random templates")
    methods = ["identity", "oracle-emd", "oracle-part", *predicted]
    rows, shapes, skipped = [], {}, 0

    def shape(sid: str) -> Shape:
        if sid not in shapes:
            shapes[sid] = Shape(shape_folder(args.dataset, sid))
        return shapes[sid]

    for k, p in enumerate(pairs):
        template, target = shape(p["template"]), shape(p["target"])
        part = CONTACT_PART.get(p["category"])
        if part is None or part not in set(template.parts) or part not in set(target.parts):
            skipped += 1
            continue
        grasp = plan_grasp(template, part)
        deformations = {"identity": template.points, "oracle-emd": oracle(template, target, False), "oracle-part": oracle(template, target, True)}
        for name, folder in predicted.items():
            deformations[name] = prediction(folder / f"{p['target']}__{p['template']}.ply", len(template.points))
        for name in methods:
            row = {"method": name, "target": p["target"], "template": p["template"], "category": p["category"], "seen": p["seen"]}
            rows.append(row | score_pair(template, target, part, grasp, deformations[name]))
        if (k + 1) % 20 == 0 or k + 1 == len(pairs):
            print(f"{k + 1}/{len(pairs)} pairs", file=sys.stderr, flush=True)
    if args.out:
        args.out.write_text("".join(json.dumps(r) + "\n" for r in rows))
    table = summarize(rows, methods)
    if skipped:
        print(f"{skipped} of {len(pairs)} pairs skipped: the template or the target has no contact part", file=sys.stderr)
    if args.format == "json":
        print(json.dumps(table))
        return 0
    print("| method | split | pairs | contact IoU % | grasps | contacts on the part % | closure % | epsilon x1e3 | distance to the target x1e3 |")
    print("|---|---|---:|---:|---:|---:|---:|---:|---:|")
    for c in table:
        def cell(key: str, scale: float) -> str:
            if key not in c:
                return "-"
            d, se = c[key + "_vs_identity"]
            return f"{scale * c[key]:.1f}" if c["method"] == "identity" else f"{scale * c[key]:.1f} ({scale * d:+.1f} ± {scale * se:.1f})"
        print(f"| {c['method']} | {c['split']} | {c['pairs']} | {cell('contact_iou', 100)} | {c.get('grasps', 0)} | {cell('on_part', 100)} | {cell('closure', 100)} | {cell('epsilon', 1e3)} | {cell('surface_distance', 1e3)} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
