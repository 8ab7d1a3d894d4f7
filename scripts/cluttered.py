"""How `godeform deform --mask` copes with photos that do not look like renders.

For the first PER_CATEGORY test targets of each category of a generated dataset, pastes
the target's render (its mask, scaled by 1 to 2 and shifted at random) onto a cluttered
320 x 240 background, then deforms the target's random template (the manifest's pair)
with the embedded model from (a) the clean render, (b) the cluttered photo and (c) the
cluttered photo with its mask, and prints the Chamfer distance (x 1e3) of each to the
ground truth, per split.

    python scripts/cluttered.py /work/test-data /tmp/cluttered [--per-category 5]
"""

from __future__ import annotations

import argparse
import json
import subprocess
from collections import defaultdict
from pathlib import Path

import numpy as np
from PIL import Image

import godeform

ROOT = Path(__file__).resolve().parents[1]
BINARY = ROOT / "target" / "release" / "godeform"
CANVAS = (320, 240)


def clutter(rng: np.random.Generator) -> np.ndarray:
    """A background: a smooth colour field, noise and a few solid boxes."""
    w, h = CANVAS
    y, x = np.mgrid[0:h, 0:w] / w
    phase = rng.uniform(0, 6, 3)
    field = np.stack([np.sin(4 * x + p) * np.cos(3 * y + 2 * p) for p in phase], -1)
    image = 128 + 90 * field + rng.normal(0, 12, (h, w, 3))
    for _ in range(6):
        x0, y0 = rng.integers(0, w - 20), rng.integers(0, h - 20)
        image[y0 : y0 + rng.integers(10, 80), x0 : x0 + rng.integers(10, 80)] = rng.uniform(0, 255, 3)
    return np.clip(image, 0, 255).astype(np.uint8)


def composite(rgb: np.ndarray, mask: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """The object of `rgb` (where `mask`) scaled and placed on clutter, and its mask."""
    ys, xs = np.nonzero(mask)
    crop = (slice(ys.min(), ys.max() + 1), slice(xs.min(), xs.max() + 1))
    scale = rng.uniform(1.0, 2.0)
    size = (max(1, round((np.ptp(xs) + 1) * scale)), max(1, round((np.ptp(ys) + 1) * scale)))
    obj = np.asarray(Image.fromarray(rgb[crop]).resize(size, Image.BICUBIC))
    obj_mask = np.asarray(Image.fromarray(mask[crop].astype(np.uint8) * 255).resize(size, Image.NEAREST)) > 127
    w, h = CANVAS
    x0, y0 = rng.integers(0, w - size[0] + 1), rng.integers(0, h - size[1] + 1)
    photo, full_mask = clutter(rng), np.zeros((h, w), bool)
    region = (slice(y0, y0 + size[1]), slice(x0, x0 + size[0]))
    photo[region][obj_mask] = obj[obj_mask]
    full_mask[region] = obj_mask
    return photo, full_mask


def deform(template: Path, images: list[Path], masks: list[Path], out: Path) -> list[np.ndarray]:
    # One image writes a PLY, several a folder of them.
    out = out if len(images) > 1 else out.with_suffix(".ply")
    args = [str(BINARY), "deform", "--template", str(template), "--out", str(out), "--device", "cpu", "--format", "json"]
    for i, image in enumerate(images):
        args += ["--image", str(image)] + (["--mask", str(masks[i])] if masks else [])
    report = subprocess.run(args, check=True, capture_output=True, text=True)
    return [godeform.read_mesh(r["out"])["vertices"] for r in json.loads(report.stdout)["results"]]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("data", type=Path)
    parser.add_argument("out", type=Path)
    parser.add_argument("--per-category", type=int, default=5)
    parser.add_argument("--seed", type=int, default=0)
    a = parser.parse_args()
    manifest = json.loads((a.data / "manifest.json").read_text())
    shapes = {s["id"]: s for s in manifest["shapes"]}
    pairs = {p["target"]: p["template"] for p in manifest["random_pairs"]}
    rng = np.random.default_rng(a.seed)
    taken: dict[str, int] = defaultdict(int)
    by_template: dict[str, list[str]] = defaultdict(list)
    for s in manifest["shapes"]:
        if s["role"] == "test" and taken[s["category"]] < a.per_category:
            taken[s["category"]] += 1
            by_template[pairs[s["id"]]].append(s["id"])
    folder = lambda sid: a.data / "shapes" / shapes[sid]["category"] / sid  # noqa: E731
    scores: dict[tuple[str, str], list[float]] = defaultdict(list)
    for template, targets in sorted(by_template.items()):
        work = a.out / template
        work.mkdir(parents=True, exist_ok=True)
        clean, photos, masks = [], [], []
        for t in targets:
            view = folder(t) / "views" / "00"
            rgb = np.asarray(Image.open(view / "rgb.png").convert("RGB"))
            mask = np.asarray(Image.open(view / "mask.png")) > 127
            photo, photo_mask = composite(rgb, mask, rng)
            Image.fromarray(photo).save(work / f"{t}.png")
            Image.fromarray(photo_mask.astype(np.uint8) * 255).save(work / f"{t}_mask.png")
            clean.append(view / "rgb.png")
            photos.append(work / f"{t}.png")
            masks.append(work / f"{t}_mask.png")
        truth = [godeform.read_mesh(str(folder(t) / "points.ply"))["vertices"] for t in targets]
        template_points = godeform.read_mesh(str(folder(template) / "points.ply"))["vertices"]
        runs = {
            "identity": [template_points] * len(targets),
            "clean render": deform(folder(template), clean, [], work / "clean"),
            "cluttered photo": deform(folder(template), photos, [], work / "photo"),
            "cluttered photo + --mask": deform(folder(template), photos, masks, work / "masked"),
        }
        split = "seen" if shapes[template]["seen"] else "unseen"
        for name, clouds in runs.items():
            for cloud, gt in zip(clouds, truth):
                scores[(split, name)].append(1e3 * godeform.chamfer(np.ascontiguousarray(cloud), gt).distance)
        print(f"{template}: {len(targets)} targets", flush=True)
    print("\n| input | seen CD x1e3 | unseen CD x1e3 |\n|---|---:|---:|")
    for name in ("identity", "clean render", "cluttered photo", "cluttered photo + --mask"):
        cells = [f"{np.mean(scores[(s, name)]):.2f} (n={len(scores[(s, name)])})" for s in ("seen", "unseen")]
        print(f"| {name} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
