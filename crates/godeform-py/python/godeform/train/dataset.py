"""Reading a godeform dataset (docs/DATASET.md) for training: the manifest, shapes' points,
and their views as the model's inputs.

Every file is checked against the model config on reading (image sizes, number of views and
points, camera fields); a problem is a :class:`DatasetError` naming the file. Views are
mapped onto the encoder's input image: the pixels through
:func:`godeform.model.preprocess`, the intrinsics and the depth map through the same
resize (and, for the ``dinov2`` method, centre crop), so the depth test of
:mod:`godeform.model.template` sees the geometry the encoder sees.
"""

from __future__ import annotations

import json
import unicodedata
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from PIL import Image

import godeform

from ..model import GODeformConfig, Views, preprocess

__all__ = ["Dataset", "DatasetError", "Shape", "View", "encoder_view"]

DEPTH_SCALE = 10000.0
"""depth.png holds camera z x 10000 (0 = background)."""


MAX_NAME_BYTES = 128
"""The longest id or category accepted, as in the Rust reader (``godeform_core::paths``)."""


def name_problem(name) -> str | None:
    """Why ``name`` (an id or category from a manifest, untrusted) is not a plain file-name
    component, or None: the rules of the Rust reader, so that no path built from it leaves
    the dataset."""
    if not isinstance(name, str):
        return f"is a {type(name).__name__}, not a string"
    if not name:
        return "is empty"
    if len(name.encode()) > MAX_NAME_BYTES:
        return f"is {len(name.encode())} bytes long (at most {MAX_NAME_BYTES})"
    if "/" in name or "\\" in name:
        return "contains a path separator"
    if any(unicodedata.category(c) == "Cc" for c in name):
        return "contains a control character"
    if name.startswith("."):
        return "starts with a dot"
    if name.startswith("-"):
        return "starts with a dash"
    return None


class DatasetError(ValueError):
    """A dataset file that is missing or does not fit the model: the message names it."""


@dataclass(frozen=True)
class Shape:
    """One manifest entry."""

    id: str
    category: str
    seen: bool
    role: str
    """``template``, ``train`` or ``test``."""
    folder: Path


@dataclass
class View:
    """One rendered view as stored (dataset pixels)."""

    rgb: np.ndarray
    """(H, W, 3) uint8."""
    depth: np.ndarray
    """(H, W) float32 camera z, 0 for background."""
    mask: np.ndarray
    """(H, W) uint8, 255 = object."""
    intrinsics: np.ndarray
    """(4,) float32 fx, fy, cx, cy in pixels of the stored images."""
    world_from_camera: np.ndarray
    """(4, 4) float32."""


def _read_image(path: Path, mode: str, dtype) -> np.ndarray:
    try:
        with Image.open(path) as image:
            if mode == "I;16" and image.mode not in ("I;16", "I;16B", "I"):
                raise DatasetError(f"{path}: expected a 16-bit grey PNG, got mode {image.mode}")
            if mode != "I;16" and image.mode != mode:
                raise DatasetError(f"{path}: expected a PNG of mode {mode}, got {image.mode}")
            array = np.asarray(image)
    except FileNotFoundError:
        raise DatasetError(f"{path}: missing") from None
    except OSError as e:
        raise DatasetError(f"{path}: not a readable image ({e})") from None
    return np.ascontiguousarray(array.astype(dtype, copy=False))


def _read_camera(path: Path) -> tuple[np.ndarray, np.ndarray, int, int]:
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise DatasetError(f"{path}: missing") from None
    except (OSError, json.JSONDecodeError) as e:
        raise DatasetError(f"{path}: not valid JSON ({e})") from None
    try:
        intrinsics = np.array([data[k] for k in ("fx", "fy", "cx", "cy")], dtype=np.float32)
        width, height = int(data["width"]), int(data["height"])
        world_from_camera = np.array(data["world_from_camera"], dtype=np.float32)
    except (KeyError, TypeError, ValueError) as e:
        raise DatasetError(f"{path}: needs fx, fy, cx, cy, width, height and world_from_camera ({e!r})") from None
    if world_from_camera.shape != (4, 4) or not np.isfinite(world_from_camera).all():
        raise DatasetError(f"{path}: world_from_camera must be a finite 4 x 4 matrix, got shape {world_from_camera.shape}")
    return intrinsics, world_from_camera, width, height


class Dataset:
    """A dataset folder read for the model ``config``: shapes by id, points and views."""

    def __init__(self, root: str | Path, config: GODeformConfig):
        self.root = Path(root)
        self.config = config
        manifest = self.root / "manifest.json"
        try:
            text = manifest.read_text()
        except FileNotFoundError:
            raise DatasetError(f"{manifest}: missing (not a godeform dataset folder?)") from None
        try:
            data = json.loads(text)
            if data.get("version") != 1:
                raise DatasetError(f"{manifest}: version {data.get('version')!r}, expected 1")
            self.settings = data["config"]
            for i, s in enumerate(data["shapes"]):
                for field in ("category", "id"):
                    why = name_problem(s[field])
                    if why:
                        raise DatasetError(f"{manifest}: shapes[{i}].{field} {s[field]!r} {why}; a name must be a plain file name")
            self.shapes = {
                s["id"]: Shape(s["id"], s["category"], bool(s["seen"]), s["role"], self.root / "shapes" / s["category"] / s["id"]) for s in data["shapes"]
            }
        except (json.JSONDecodeError, KeyError, TypeError, AttributeError) as e:
            raise DatasetError(f"{manifest}: not a dataset manifest ({e!r})") from None
        base = self.root.resolve()
        for shape in self.shapes.values():
            if shape.folder.exists() and not shape.folder.resolve().is_relative_to(base):
                raise DatasetError(f"{shape.folder}: leads outside {base} (to {shape.folder.resolve()}): a symlink out of the dataset is refused")
        self.manifest_text = text
        views, points = self.settings.get("views"), self.settings.get("points")
        t = config.template
        if views is not None and views != t.num_views:
            raise DatasetError(f"{manifest}: the dataset has {views} views per template, the model config's template.num_views is {t.num_views}")
        if points is not None and points != t.num_points:
            raise DatasetError(f"{manifest}: the dataset has {points} points per shape, the model config's template.num_points is {t.num_points}")
        self.appearance = self.settings.get("appearance", "parts")
        views_appearance = "parts" if self.appearance == "parts" else "plain"
        if views_appearance != t.views_appearance:
            raise DatasetError(
                f"{manifest}: the dataset's appearance is {self.appearance!r}, so its template views are {views_appearance!r}; "
                f"the model config's template.views_appearance is {t.views_appearance!r} (set it to {views_appearance!r})"
            )

    def ids(self, role: str, seen: bool | None = True) -> list[str]:
        """Ids of ``role`` (``template``, ``train``, ``test``), of seen (True), unseen (False)
        or all (None) categories, in manifest order."""
        return [s.id for s in self.shapes.values() if s.role == role and (seen is None or s.seen == seen)]

    def templates_by_category(self) -> dict[str, list[str]]:
        out: dict[str, list[str]] = {}
        for s in self.shapes.values():
            if s.role == "template":
                out.setdefault(s.category, []).append(s.id)
        return out

    def points_file(self, id: str) -> Path:
        return self.shapes[id].folder / "points.ply"

    def view_files(self, id: str, k: int) -> dict[str, Path]:
        folder = self.shapes[id].folder / "views" / f"{k:02d}"
        return {name: folder / f"{name}.{ext}" for name, ext in (("rgb", "png"), ("depth", "png"), ("mask", "png"), ("camera", "json"))}

    def num_views(self, id: str) -> int:
        return self.config.template.num_views if self.shapes[id].role == "template" else 1

    def source_files(self, id: str) -> list[Path]:
        """The files a shape's cached features are computed from."""
        files = [self.points_file(id)]
        for k in range(self.num_views(id)):
            files += self.view_files(id, k).values()
        return files

    def points(self, id: str) -> np.ndarray:
        """(N, 3) float32 surface points of shape ``id`` (N = template.num_points)."""
        path = self.points_file(id)
        if not path.exists():
            raise DatasetError(f"{path}: missing")
        try:
            mesh = godeform.read_mesh(str(path))
        except Exception as e:  # the Rust reader's IO and parse errors
            raise DatasetError(f"{path}: {e}") from None
        points = np.ascontiguousarray(mesh["vertices"], dtype=np.float32)
        n = self.config.template.num_points
        if points.shape != (n, 3):
            raise DatasetError(f"{path}: {points.shape[0]} points, the model config's template.num_points is {n}")
        if not np.isfinite(points).all():
            raise DatasetError(f"{path}: holds NaN or infinite coordinates")
        return points

    def part_names(self, id: str) -> np.ndarray:
        """(N,) object array: the part name of each of shape ``id``'s surface points (its
        ``part`` labels in ``points.ply`` named by ``parts.json``); None when the shape has
        no part labels (one label, as imported meshes have, counts as none)."""
        path = self.points_file(id)
        names_path = self.shapes[id].folder / "parts.json"
        try:
            labels = godeform.read_mesh(str(path)).get("properties", {}).get("part")
            names = json.loads(names_path.read_text()) if names_path.exists() else None
        except Exception as e:  # the Rust reader's IO and parse errors, JSON errors
            raise DatasetError(f"{path}: {e}") from None
        if labels is None or names is None or len(names) < 2:
            return None
        if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
            raise DatasetError(f"{names_path}: expected a list of part names")
        labels = np.asarray(labels)
        if labels.size and (labels.min() < 0 or labels.max() >= len(names)):
            raise DatasetError(f"{path}: part labels up to {labels.max()} for the {len(names)} names of {names_path}")
        return np.asarray(names, dtype=object)[labels]

    def view(self, id: str, k: int) -> View:
        """View ``k`` of shape ``id``, checked: square images of the camera's size."""
        files = self.view_files(id, k)
        intrinsics, world_from_camera, width, height = _read_camera(files["camera"])
        if width != height:
            raise DatasetError(f"{files['camera']}: {width} x {height} images, the trainer needs square ones")
        rgb = _read_image(files["rgb"], "RGB", np.uint8)
        depth = _read_image(files["depth"], "I;16", np.float32) / np.float32(DEPTH_SCALE)
        mask = _read_image(files["mask"], "L", np.uint8)
        for name, image in (("rgb", rgb), ("depth", depth), ("mask", mask)):
            if image.shape[:2] != (height, width):
                raise DatasetError(f"{files[name]}: {image.shape[1]} x {image.shape[0]} pixels, {files['camera']} says {width} x {height}")
        return View(rgb, depth, mask, intrinsics, world_from_camera)

    def encoder_pixels(self, views: list[View]) -> torch.Tensor:
        """The encoder inputs (n, 3, S, S) of ``views``' RGB images."""
        return preprocess(np.stack([v.rgb for v in views]), self.config.encoder, self.config.preprocess)

    def template_views(self, id: str) -> Views:
        """The K views of template ``id`` as the model's :class:`Views` (batch of one)."""
        views = [self.view(id, k) for k in range(self.config.template.num_views)]
        mapped = [encoder_view(v, self.config) for v in views]
        return Views(
            pixels=self.encoder_pixels(views)[None],
            intrinsics=torch.from_numpy(np.stack([m[0] for m in mapped]))[None],
            world_from_camera=torch.from_numpy(np.stack([v.world_from_camera for v in views]))[None],
            depth=torch.from_numpy(np.stack([m[1] for m in mapped]))[None],
        )


def encoder_view(view: View, config: GODeformConfig) -> tuple[np.ndarray, np.ndarray]:
    """A view's intrinsics (4,) and depth map (S, S) on the encoder's S x S input image.

    The preprocessing resizes the R x R image to E x E (E = S for the ``dinov3`` method,
    ``shortest_edge`` for ``dinov2``) and crops ``o = (E - S) // 2`` pixels off each side's
    start, so ``f' = f E / R`` and ``c' = c E / R - o``; the depth map is resampled at the
    nearest stored pixel of each encoder pixel's centre."""
    r = view.depth.shape[0]
    s = config.encoder.image_size
    e = s if config.preprocess.method == "dinov3" else config.preprocess.shortest_edge
    offset = (e - s) // 2
    fx, fy, cx, cy = (float(x) for x in view.intrinsics)
    scale = e / r
    intrinsics = np.array([fx * scale, fy * scale, cx * scale - offset, cy * scale - offset], dtype=np.float32)
    if r == s and e == s:
        return intrinsics, np.ascontiguousarray(view.depth)
    source = np.clip(np.floor((np.arange(s) + offset + 0.5) / scale).astype(np.int64), 0, r - 1)
    return intrinsics, np.ascontiguousarray(view.depth[source[:, None], source[None, :]])
