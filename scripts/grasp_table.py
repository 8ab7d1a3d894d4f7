"""From an image to a hand grasp that holds: the table of issue 43 §3 (docs/GRASPS.md).

    python scripts/grasp_table.py DATASET [--categories mug,bottle,...] [--targets 8]
        [--weights W] [--out DATASET/eval/hand_grasps.jsonl] [--format text|json]

For each test target of a category (with the template its ``random_pairs`` entry draws),
a Shadow Hand grasp is synthesised (``godeform.Hand.grasp``) on four shapes, the rows:

- ``truth``: the target's own points and normals, its contact map from its part labels
  (the upper bound);
- ``model``: the network's deformation of the template onto the target's image (seen
  through its stored mask, as ``godeform eval --mask`` does), the template's contact
  map carried by the correspondence, the template's normals re-estimated on it
  (``godeform._native.normals_at``, the rule of ``godeform grasp``);
- ``model+fit``: that prediction refined against the target view's depth
  (``godeform.fit``, from the prediction and from the template, the lower energy kept,
  as ``godeform eval --method model+fit``);
- ``identity``: the undeformed template and its map.

Every grasp is then tried on the target's ground-truth mesh in MuJoCo
(``scripts/grasp_sim.py``: CoACD pieces, six pulls of the object's weight, held under
2 cm). The contact map is 1 on the part a hand holds (:data:`HAND_PART`) and 0 elsewhere;
the object is scaled to a bounding-box diagonal of :data:`SIZE` metres. Scored per
grasp: ``success``; ``penetration``, the hand's deepest overlap with the true mesh at the
start of the simulation (MuJoCo's contact depth, mm); ``agreement``, the share of the
hand's touching contact points whose nearest true surface point is on the held part;
``seconds``, the synthesis time. Each shape is planned on with its mesh (the target's; the
template's, carried by the deformation through ``godeform.BoundMesh``), to which the
planner measures the hand's penetration. Rows for one target share the seed. The table counts
the grasps that hold, and those that hold with the hand under :data:`CLEAN` (5 mm)
inside the true mesh at the start.

Results are appended to ``--out`` (one JSON line per target and row) and a rerun skips
what is there; the convex pieces of each target are cached beside it. The table: per
category and row, the success rate with its standard error ``sqrt(p (1 - p) / n)``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

import godeform
from godeform import _native
from godeform import dataset as ds

sys.path.insert(0, str(Path(__file__).resolve().parent))
import grasp_sim  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
SHADOW = ROOT / "assets" / "hands" / "shadow" / "hand.xml"

#: The part a hand holds, per category.
HAND_PART = {
    "bottle": "body",
    "bowl": "outside",
    "camera": "body",
    "lotion_pump": "bottle",
    "mug": "outside",
    "teapot": "body",
}
#: The object's bounding-box diagonal, metres: a household object of the category.
SIZE = {
    "bottle": 0.24,
    "bowl": 0.18,
    "camera": 0.15,
    "lotion_pump": 0.22,
    "mug": 0.14,
    "teapot": 0.22,
}
ROWS = ("truth", "model", "model+fit", "identity")
#: A grasp that holds with the hand at most this deep in the true mesh at the start
#: (metres) is also counted in the table's ``clean`` column: one deeper could not be
#: reached without pushing the object.
CLEAN = 0.005


def shape_cloud(folder: Path):
    """A dataset shape's points, outward normals and per-point part names."""
    cloud = godeform.read_mesh(str(folder / "points.ply"))
    if "normals" not in cloud:
        raise ds.DatasetError(f"{folder / 'points.ply'}: no normals (nx ny nz)")
    parts = ds.read_part_names(folder / "points.ply", folder / "parts.json")
    return (np.ascontiguousarray(cloud["vertices"], np.float32),
            np.ascontiguousarray(cloud["normals"], np.float32), parts)


def contact_map(parts, category: str) -> np.ndarray:
    """1 on the points of the held part, 0 elsewhere."""
    if parts is None:
        raise ds.DatasetError(f"{category}: the shape has no part labels, so no contact map")
    return (np.asarray(parts) == HAND_PART[category]).astype(np.float64)


def depth_cloud(view: Path) -> np.ndarray:
    """The world points of a view's depth image, one per covered pixel at its centre
    (the partial cloud ``godeform eval --method model+fit`` fits)."""
    depth = ds.read_png(view / "depth.png", "depth")
    camera = ds.read_camera(view / "camera.json")
    return godeform.depth_points(np.ascontiguousarray(depth, np.float32), np.asarray(camera.intrinsics, np.float32),
                                 np.asarray(camera.world_from_camera, np.float32))


def model_fit(prediction: np.ndarray, template: np.ndarray, partial: np.ndarray) -> np.ndarray:
    """The prediction refined against the partial cloud: fitted from the prediction and
    from the template, the lower energy kept."""
    fits = [godeform.fit(start, partial) for start in (prediction, template)]
    return min(fits, key=lambda f: f.energy).points


def plan(hand, points, normals, contact, mesh, scale: float, seed: int):
    """A hand grasp on the shape (points and its mesh ``(vertices, faces)``, canonical
    units, scaled to metres) and its time."""
    started = time.perf_counter()
    vertices, faces = mesh
    g = hand.grasp(np.asarray(points, np.float64) * scale, np.asarray(normals, np.float64),
                   np.asarray(contact, np.float64), seed=seed,
                   mesh=(np.asarray(vertices, np.float64) * scale, np.ascontiguousarray(faces, np.uint32)))
    return g, time.perf_counter() - started


def read_surface(folder: Path):
    """A dataset shape's mesh: (vertices (V, 3) float32, faces (F, 3) uint32)."""
    mesh = godeform.read_mesh(str(folder / "mesh.ply"))
    return np.ascontiguousarray(mesh["vertices"], np.float32), np.ascontiguousarray(mesh["faces"], np.uint32)


def agreement(g: dict, truth_points: np.ndarray, truth_contact: np.ndarray, scale: float) -> float | None:
    """The share of the grasp's touching contact points whose nearest true surface point
    is on the held part (None when nothing touches)."""
    touching = [c["position"] for c in g["contacts"] if c["touches"]]
    if not touching:
        return None
    _, nearest = cKDTree(truth_points).query(np.asarray(touching) / scale)
    return float(truth_contact[nearest].mean())


def pieces_for(target: Path, cache: Path, scale: float):
    """The target mesh's convex pieces (metres), cached."""
    path = cache / f"{target.name}.npz"
    if path.exists():
        stored = np.load(path)
        return [(stored[f"v{i}"], stored[f"f{i}"]) for i in range(int(stored["count"]))]
    vertices, faces = read_surface(target)
    pieces = grasp_sim.convex_pieces(np.asarray(vertices, np.float64) * scale, faces.astype(np.int64))
    cache.mkdir(parents=True, exist_ok=True)
    arrays = {f"v{i}": v for i, (v, _) in enumerate(pieces)} | {f"f{i}": f for i, (_, f) in enumerate(pieces)}
    np.savez(path, count=len(pieces), **arrays)
    return pieces


def run(args) -> list[dict]:
    manifest = ds.read_manifest(args.dataset)
    shapes = {s.id: s for s in manifest.shapes}
    pairs = json.loads(manifest.text)["random_pairs"]
    done = []
    if args.out.exists():
        done = [json.loads(line) for line in args.out.read_text().splitlines() if line.strip()]
    seen = {(r["target"], r["row"]) for r in done}
    hand = godeform.Hand(SHADOW)
    model = godeform.Model(args.weights)
    prepared = {}
    per_category = {c: 0 for c in args.categories}
    with args.out.open("a") as out:
        for pair in pairs:
            target, template = shapes[pair["target"]], shapes[pair["template"]]
            category = target.category
            if category not in per_category or per_category[category] >= args.targets:
                continue
            index = per_category[category]
            per_category[category] += 1
            if all((target.id, row) in seen for row in ROWS):
                continue
            scale = SIZE[category]
            seed = args.seed + index
            t_points, t_normals, t_parts = shape_cloud(target.folder)
            truth_contact = contact_map(t_parts, category)
            m_points, m_normals, m_parts = shape_cloud(template.folder)
            template_contact = contact_map(m_parts, category)
            view = target.folder / "views" / "00"
            if template.id not in prepared:
                surface = read_surface(template.folder)
                prepared[template.id] = (model.prepare(template.folder), surface,
                                         godeform.BoundMesh(*surface, m_points))
            p, template_mesh, bound = prepared[template.id]
            d = model.deform(p, [view / "rgb.png"], masks=[view / "mask.png"])[0]
            # The template points the network moved (all of them unless it kept fewer).
            kept, kept_normals, kept_contact = (a[d.correspondence] for a in (m_points, m_normals, template_contact))
            fitted = model_fit(d.points, kept, depth_cloud(view))

            def moved(points):
                """The template's mesh carried by a deformation of its points."""
                whole = m_points.copy()
                whole[d.correspondence] = points
                return bound.deform(whole)[0], bound.faces.astype(np.uint32)

            shapes_of = {
                "truth": (t_points, t_normals, truth_contact, read_surface(target.folder)),
                "model": (d.points, _native.normals_at(d.points, d.points, kept_normals), kept_contact, moved(d.points)),
                "model+fit": (fitted, _native.normals_at(fitted, fitted, kept_normals), kept_contact, moved(fitted)),
                "identity": (m_points, m_normals, template_contact, template_mesh),
            }
            pieces = pieces_for(target.folder, args.out.parent / "hand_grasp_pieces", scale)
            for row in ROWS:
                if (target.id, row) in seen:
                    continue
                g, seconds = plan(hand, *shapes_of[row], scale, seed)
                sim = grasp_sim.simulate(SHADOW, grasp_sim.from_synthesis(hand, g), pieces)
                record = {
                    "target": target.id, "template": template.id, "category": category, "row": row,
                    "seed": seed, "scale": scale, "success": sim["success"], "moved": sim["moved"],
                    "settle_drift": sim["settle_drift"],
                    "penetration": sim["penetration"], "planned_penetration": g["penetration"],
                    "force_closure": g["force_closure"], "epsilon": g["epsilon"],
                    "agreement": agreement(g, t_points, truth_contact, scale), "seconds": seconds,
                }
                out.write(json.dumps(record) + "\n")
                out.flush()
                done.append(record)
                if not args.quiet:
                    print(f"{target.id} {row:9s} {'holds' if sim['success'] else 'slips'} "
                          f"({max(sim['moved'], default=sim['settle_drift']) * 100:.1f} cm, {sim['penetration'] * 1000:.1f} mm in, {seconds:.1f} s)",
                          file=sys.stderr, flush=True)
    return [r for r in done if r["category"] in per_category]


def table(records: list[dict]) -> list[dict]:
    """Per category and row (and over all categories): n, success rate and its standard
    error, mean penetration (mm), mean agreement, mean seconds."""
    rows = []
    categories = sorted({r["category"] for r in records})
    for category in categories + ["all"]:
        for row in ROWS:
            rs = [r for r in records if r["row"] == row and category in ("all", r["category"])]
            if not rs:
                continue
            success = np.array([r["success"] for r in rs], np.float64)
            clean = np.array([r["success"] and r["penetration"] <= CLEAN for r in rs], np.float64)
            p, c = float(success.mean()), float(clean.mean())
            agree = [r["agreement"] for r in rs if r["agreement"] is not None]
            rows.append({
                "category": category, "row": row, "n": len(rs), "success": p,
                "se": float(np.sqrt(p * (1 - p) / len(rs))),
                "clean": c, "clean_se": float(np.sqrt(c * (1 - c) / len(rs))),
                "penetration_mm": float(np.mean([r["penetration"] for r in rs]) * 1000),
                "agreement": float(np.mean(agree)) if agree else None,
                "seconds": float(np.mean([r["seconds"] for r in rs])),
            })
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("dataset", type=Path)
    ap.add_argument("--categories", default=",".join(HAND_PART), help="comma-separated (default: every category of HAND_PART)")
    ap.add_argument("--targets", type=int, default=8, help="test targets per category")
    ap.add_argument("--seed", type=int, default=0, help="the first target's synthesis seed (the i-th target: seed + i)")
    ap.add_argument("--weights", type=Path, default=None, help="network weights (default: the embedded model)")
    ap.add_argument("--out", type=Path, default=None, help="results, JSON lines (default: DATASET/eval/hand_grasps.jsonl)")
    ap.add_argument("--format", choices=["text", "json"], default="text")
    ap.add_argument("-q", "--quiet", action="store_true")
    args = ap.parse_args(argv)
    args.categories = [c for c in args.categories.split(",") if c]
    unknown = [c for c in args.categories if c not in HAND_PART]
    if unknown:
        ap.error(f"--categories {','.join(unknown)}: no held part known (known: {', '.join(HAND_PART)})")
    if args.targets < 1:
        ap.error("--targets must be at least 1")
    if args.out is None:
        # Inside the dataset, as godeform eval writes: a linked eval/ must not lead out.
        eval_dir = args.dataset / "eval"
        if eval_dir.exists() and not eval_dir.resolve().is_relative_to(args.dataset.resolve()):
            ap.error(f"{eval_dir}: leads outside {args.dataset} (to {eval_dir.resolve()}); give --out")
        args.out = eval_dir / "hand_grasps.jsonl"
    args.out.parent.mkdir(parents=True, exist_ok=True)
    rows = table(run(args))
    if args.format == "json":
        print(json.dumps(rows))
        return 0
    print(f"| category | row | n | holds | holds, under {CLEAN * 1000:.0f} mm in | penetration (mm) | agreement | s per grasp |")
    print("|---|---|---:|---:|---:|---:|---:|---:|")
    for r in rows:
        agree = "-" if r["agreement"] is None else f"{r['agreement']:.2f}"
        print(f"| {r['category']} | {r['row']} | {r['n']} | {100 * r['success']:.0f} ± {100 * r['se']:.0f}% "
              f"| {100 * r['clean']:.0f} ± {100 * r['clean_se']:.0f}% "
              f"| {r['penetration_mm']:.1f} | {agree} | {r['seconds']:.1f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
