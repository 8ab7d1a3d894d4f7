"""The rendered views of a godeform dataset (docs/DATASET.md) with their pretraining targets,
all held in memory: at 128 px a view is about 60 KB of images and 10 KB of targets.

:class:`Views` reads every view of the chosen shapes (all K views of a template, the one
view of a target) and computes, per view, the per-patch targets of
:mod:`godeform.pretrain.targets` and the global ones: the category, the viewing direction
(object centre to camera, object frame) and the shape's bounding-box extents (side lengths
of the bounding box of ``mesh.ply``, canonical frame, so their squares sum to 1).

With part classes (``"category/name"``, :func:`dataset_parts`), each object pixel also gets
the part of its surface point: the label of the nearest of the shape's labelled points
(``points.ply`` and ``parts.json``), and each patch its part shares
(:func:`godeform.pretrain.targets.patch_part_shares`). A shape without part labels (an
imported mesh) gives its patches zero part weight. The shares come from the geometry
alone, so a render whose colours say nothing of the parts (``--appearance random``)
still teaches where they are.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

import godeform

from ..dataset import DEPTH_SCALE, DatasetError, read_camera, read_manifest, read_part_names, read_png, read_points
from .targets import patch_part_shares, patch_targets, pixel_targets, view_direction

__all__ = ["DEPTH_SCALE", "SEEN", "DataError", "ViewInfo", "Views", "dataset_categories", "dataset_parts"]

SEEN = ("chair", "table", "airplane", "car", "cabinet", "bowl", "bottle")
"""The seen categories, in the order of the category head's classes."""

DataError = DatasetError
"""A dataset file that is missing or unusable (:class:`godeform.dataset.DatasetError`)."""


@dataclass(frozen=True)
class ViewInfo:
    """Where a view comes from."""

    shape: str
    category: str
    role: str
    """``template``, ``train`` or ``test``."""
    view: int


def dataset_categories(root: str | Path) -> tuple[str, ...]:
    """Every category of the dataset at ``root``, in manifest order."""
    return tuple(dict.fromkeys(s.category for s in read_manifest(root).shapes))


def dataset_parts(root: str | Path, categories: tuple[str, ...]) -> tuple[str, ...]:
    """The part classes of ``categories`` in the dataset at ``root``: every ``"category/name"``
    of its shapes' ``parts.json``, sorted."""
    classes = set()
    for s in read_manifest(root).shapes:
        if s.category in categories:
            names = read_part_names(s.folder / "points.ply", s.folder / "parts.json")
            classes.update(f"{s.category}/{n}" for n in ([] if names is None else set(names)))
    return tuple(sorted(classes))


class Views:
    """All views of the shapes of ``roles`` in ``categories`` of the dataset at ``root``, in
    manifest order (then view order), with targets for ``grid x grid`` patches.

    Arrays (V views, P = grid^2 patches): ``rgb`` (V, H, W, 3) uint8; ``mask`` (V, H, W)
    bool (``mask.png`` above 127: the object, as ``godeform deform --mask`` reads a mask); ``xyz`` (V, P, 3),
    ``depth`` (V, P), ``normal`` (V, P, 3), ``coverage`` (V, P), ``normal_weight`` (V, P);
    ``category`` (V,) int64 (index into ``categories``), ``direction`` (V, 3), ``extent``
    (V, 3); with ``parts`` (part classes), ``part`` (V, P, len(parts)) and ``part_weight``
    (V, P); ``info`` a list of :class:`ViewInfo`. Float arrays are float32.
    """

    def __init__(
        self,
        root: str | Path,
        grid: int,
        categories: tuple[str, ...] = SEEN,
        roles: tuple[str, ...] = ("template", "train"),
        parts: tuple[str, ...] = (),
    ):
        self.root = Path(root)
        self.categories = tuple(categories)
        manifest = read_manifest(self.root)
        shapes = [s for s in manifest.shapes if s.category in self.categories and s.role in roles]
        settings = manifest.settings
        missing = [c for c in self.categories if not any(s.category == c for s in shapes)]
        if missing:
            raise DataError(f"{self.root}: no shapes of roles {', '.join(roles)} in categories {', '.join(missing)}")
        self.settings = settings
        self.parts = tuple(parts)
        names = ("rgb", "mask", "xyz", "depth", "normal", "coverage", "normal_weight", "category", "direction", "extent") + (("part", "part_weight") if parts else ())
        columns: dict[str, list] = {k: [] for k in names}
        self.info: list[ViewInfo] = []
        for s in shapes:
            folder = s.folder
            extent = self._extent(folder / "mesh.ply")
            labelled = self._labelled_points(folder, s.category) if parts else None
            views = sorted(p for p in (folder / "views").iterdir() if p.is_dir()) if (folder / "views").is_dir() else []
            if not views:
                raise DataError(f"{folder / 'views'}: no views")
            for k, vdir in enumerate(views):
                rgb, mask, pixels, direction = self._view(vdir, grid)
                targets = patch_targets(pixels, grid)
                columns["rgb"].append(rgb)
                columns["mask"].append(mask > 127)
                for name in ("xyz", "depth", "normal", "coverage", "normal_weight"):
                    columns[name].append(getattr(targets, name))
                if parts:
                    shares, weight = patch_part_shares(self._pixel_parts(pixels, labelled), len(parts), grid)
                    columns["part"].append(shares)
                    columns["part_weight"].append(weight)
                columns["category"].append(self.categories.index(s.category))
                columns["direction"].append(direction)
                columns["extent"].append(extent)
                self.info.append(ViewInfo(s.id, s.category, s.role, k))
        sizes = {c.shape for c in columns["rgb"]}
        if len(sizes) != 1:
            raise DataError(f"{self.root}: views of different sizes {sorted(sizes)}")
        self.rgb = np.stack(columns.pop("rgb"))
        self.mask = np.stack(columns.pop("mask"))
        self.category = np.asarray(columns.pop("category"), dtype=np.int64)
        for name, values in columns.items():
            setattr(self, name, np.stack(values).astype(np.float32))

    def __len__(self) -> int:
        return len(self.info)

    @staticmethod
    def _extent(path: Path) -> np.ndarray:
        points = read_points(path)
        return (points.max(0) - points.min(0)).astype(np.float32)

    def _labelled_points(self, folder: Path, category: str) -> tuple[np.ndarray, np.ndarray] | None:
        """The shape's points and their part classes (index into ``parts``, -1 for a name
        that is not a class), or None when it has no part labels."""
        names = read_part_names(folder / "points.ply", folder / "parts.json")
        if names is None:
            return None
        index = {c: i for i, c in enumerate(self.parts)}
        classes = np.array([index.get(f"{category}/{n}", -1) for n in names], dtype=np.int64)
        return read_points(folder / "points.ply"), classes

    @staticmethod
    def _pixel_parts(pixels, labelled: tuple[np.ndarray, np.ndarray] | None) -> np.ndarray:
        """(H, W) int64 part class of each object pixel (its nearest labelled point's), -1
        elsewhere and everywhere for a shape without labels."""
        out = np.full(pixels.mask.shape, -1, dtype=np.int64)
        if labelled is None or not pixels.mask.any():
            return out
        points, classes = labelled
        nearest, _ = godeform.knn(points, np.ascontiguousarray(pixels.xyz[pixels.mask], dtype=np.float32), 1)
        out[pixels.mask] = classes[nearest[:, 0]]
        return out

    @staticmethod
    def _view(folder: Path, grid: int):
        camera = read_camera(folder / "camera.json")
        intrinsics = [float(v) for v in camera.intrinsics]
        world_from_camera = camera.world_from_camera
        size = (camera.height, camera.width)
        rgb, depth, mask = (read_png(folder / f"{kind}.png", kind) for kind in ("rgb", "depth", "mask"))
        for name, image in (("rgb", rgb), ("depth", depth), ("mask", mask)):
            if image.shape[:2] != size:
                raise DataError(f"{folder / (name + '.png')}: {image.shape[1]} x {image.shape[0]} pixels, camera.json says {size[1]} x {size[0]}")
        if size[0] != size[1] or size[0] % grid:
            raise DataError(f"{folder}: {size[1]} x {size[0]} images; pretraining needs square ones whose side is a multiple of {grid} (the patch grid)")
        return np.ascontiguousarray(rgb), mask, pixel_targets(depth, mask, intrinsics, world_from_camera), view_direction(world_from_camera)
