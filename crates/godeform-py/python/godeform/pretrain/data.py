"""The rendered views of a godeform dataset (docs/DATASET.md) with their pretraining targets,
all held in memory: at 128 px a view is about 60 KB of images and 10 KB of targets.

:class:`Views` reads every view of the chosen shapes (all K views of a template, the one
view of a target) and computes, per view, the per-patch targets of
:mod:`godeform.pretrain.targets` and the global ones: the category, the viewing direction
(object centre to camera, object frame) and the shape's bounding-box extents (side lengths
of the bounding box of ``mesh.ply``, canonical frame, so their squares sum to 1).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from PIL import Image

import godeform

from .targets import patch_targets, pixel_targets, view_direction

__all__ = ["DEPTH_SCALE", "SEEN", "DataError", "ViewInfo", "Views", "dataset_categories"]

SEEN = ("chair", "table", "airplane", "car", "cabinet", "bowl", "bottle")
"""The seen categories, in the order of the category head's classes."""
DEPTH_SCALE = 10000.0
"""depth.png holds camera z x 10000 (0 = background)."""


class DataError(ValueError):
    """A dataset file that is missing or unusable: the message names it."""


@dataclass(frozen=True)
class ViewInfo:
    """Where a view comes from."""

    shape: str
    category: str
    role: str
    """``template``, ``train`` or ``test``."""
    view: int


def _image(path: Path, modes: tuple[str, ...]) -> np.ndarray:
    try:
        with Image.open(path) as image:
            if image.mode not in modes:
                raise DataError(f"{path}: expected a PNG of mode {' or '.join(modes)}, got {image.mode}")
            return np.asarray(image)
    except FileNotFoundError:
        raise DataError(f"{path}: missing") from None
    except OSError as e:
        raise DataError(f"{path}: not a readable image ({e})") from None


def _json(path: Path) -> dict:
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise DataError(f"{path}: missing") from None
    except (OSError, json.JSONDecodeError) as e:
        raise DataError(f"{path}: not valid JSON ({e})") from None


def dataset_categories(root: str | Path) -> tuple[str, ...]:
    """Every category of the dataset at ``root``, in manifest order."""
    manifest = _json(Path(root) / "manifest.json")
    try:
        return tuple(dict.fromkeys(s["category"] for s in manifest["shapes"]))
    except (KeyError, TypeError) as e:
        raise DataError(f"{Path(root) / 'manifest.json'}: not a dataset manifest ({e!r})") from None


class Views:
    """All views of the shapes of ``roles`` in ``categories`` of the dataset at ``root``, in
    manifest order (then view order), with targets for ``grid x grid`` patches.

    Arrays (V views, P = grid^2 patches): ``rgb`` (V, H, W, 3) uint8; ``xyz`` (V, P, 3),
    ``depth`` (V, P), ``normal`` (V, P, 3), ``coverage`` (V, P), ``normal_weight`` (V, P);
    ``category`` (V,) int64 (index into ``categories``), ``direction`` (V, 3), ``extent``
    (V, 3); ``info`` a list of :class:`ViewInfo`. Float arrays are float32.
    """

    def __init__(self, root: str | Path, grid: int, categories: tuple[str, ...] = SEEN, roles: tuple[str, ...] = ("template", "train")):
        self.root = Path(root)
        self.categories = tuple(categories)
        manifest = _json(self.root / "manifest.json")
        try:
            shapes = [s for s in manifest["shapes"] if s["category"] in self.categories and s["role"] in roles]
            settings = manifest["config"]
        except (KeyError, TypeError) as e:
            raise DataError(f"{self.root / 'manifest.json'}: not a dataset manifest ({e!r})") from None
        missing = [c for c in self.categories if not any(s["category"] == c for s in shapes)]
        if missing:
            raise DataError(f"{self.root}: no shapes of roles {', '.join(roles)} in categories {', '.join(missing)}")
        self.settings = settings
        columns: dict[str, list] = {k: [] for k in ("rgb", "xyz", "depth", "normal", "coverage", "normal_weight", "category", "direction", "extent")}
        self.info: list[ViewInfo] = []
        for s in shapes:
            folder = self.root / "shapes" / s["category"] / s["id"]
            extent = self._extent(folder / "mesh.ply")
            views = sorted(p for p in (folder / "views").iterdir() if p.is_dir()) if (folder / "views").is_dir() else []
            if not views:
                raise DataError(f"{folder / 'views'}: no views")
            for k, vdir in enumerate(views):
                rgb, targets, direction = self._view(vdir, grid)
                columns["rgb"].append(rgb)
                for name in ("xyz", "depth", "normal", "coverage", "normal_weight"):
                    columns[name].append(getattr(targets, name))
                columns["category"].append(self.categories.index(s["category"]))
                columns["direction"].append(direction)
                columns["extent"].append(extent)
                self.info.append(ViewInfo(s["id"], s["category"], s["role"], k))
        sizes = {c.shape for c in columns["rgb"]}
        if len(sizes) != 1:
            raise DataError(f"{self.root}: views of different sizes {sorted(sizes)}")
        self.rgb = np.stack(columns.pop("rgb"))
        self.category = np.asarray(columns.pop("category"), dtype=np.int64)
        for name, values in columns.items():
            setattr(self, name, np.stack(values).astype(np.float32))

    def __len__(self) -> int:
        return len(self.info)

    @staticmethod
    def _extent(path: Path) -> np.ndarray:
        if not path.exists():
            raise DataError(f"{path}: missing")
        try:
            points = godeform.read_mesh(str(path))["vertices"]
        except Exception as e:  # the Rust reader's IO and parse errors
            raise DataError(f"{path}: {e}") from None
        return (points.max(0) - points.min(0)).astype(np.float32)

    @staticmethod
    def _view(folder: Path, grid: int):
        camera = _json(folder / "camera.json")
        try:
            intrinsics = [float(camera[k]) for k in ("fx", "fy", "cx", "cy")]
            world_from_camera = np.asarray(camera["world_from_camera"], dtype=np.float64)
            size = (int(camera["height"]), int(camera["width"]))
        except (KeyError, TypeError, ValueError) as e:
            raise DataError(f"{folder / 'camera.json'}: needs fx, fy, cx, cy, width, height and world_from_camera ({e!r})") from None
        if world_from_camera.shape != (4, 4):
            raise DataError(f"{folder / 'camera.json'}: world_from_camera must be 4 x 4")
        rgb = _image(folder / "rgb.png", ("RGB",))
        depth = _image(folder / "depth.png", ("I;16", "I;16B", "I")).astype(np.float32) / np.float32(DEPTH_SCALE)
        mask = _image(folder / "mask.png", ("L",))
        for name, image in (("rgb", rgb), ("depth", depth), ("mask", mask)):
            if image.shape[:2] != size:
                raise DataError(f"{folder / (name + '.png')}: {image.shape[1]} x {image.shape[0]} pixels, camera.json says {size[1]} x {size[0]}")
        if size[0] != size[1] or size[0] % grid:
            raise DataError(f"{folder}: {size[1]} x {size[0]} images; pretraining needs square ones whose side is a multiple of {grid} (the patch grid)")
        targets = patch_targets(pixel_targets(depth, mask, intrinsics, world_from_camera), grid)
        return np.ascontiguousarray(rgb), targets, view_direction(world_from_camera)
