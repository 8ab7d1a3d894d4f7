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

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

import godeform

from ..dataset import DatasetError, ManifestShape, read_camera, read_manifest, read_part_names, read_png, read_points
from ..model import GODeformConfig, Views, preprocess

__all__ = ["Dataset", "DatasetError", "Shape", "View", "encoder_view", "part_vocabulary"]

Shape = ManifestShape
"""One manifest entry (:class:`godeform.dataset.ManifestShape`)."""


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


class Dataset:
    """A dataset folder read for the model ``config``: shapes by id, points and views."""

    def __init__(self, root: str | Path, config: GODeformConfig):
        self.root = Path(root)
        self.config = config
        read = read_manifest(self.root)
        manifest = read.path
        self.settings = read.settings
        self.shapes = {s.id: s for s in read.shapes}
        self.manifest_text = read.text
        views, points = self.settings.get("views"), self.settings.get("points")
        t = config.template
        if views is not None and views != t.num_views:
            raise DatasetError(f"{manifest}: the dataset has {views} views per template, the model config's template.num_views is {t.num_views}")
        if points is not None and points != t.num_points:
            raise DatasetError(f"{manifest}: the dataset has {points} points per shape, the model config's template.num_points is {t.num_points}")
        self.appearance = read.appearance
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

    def mesh(self, id: str) -> tuple[np.ndarray, np.ndarray]:
        """Shape ``id``'s ``mesh.ply``: vertices (V, 3) float32 and faces (F, 3) uint32."""
        path = self.shapes[id].folder / "mesh.ply"
        try:
            mesh = godeform.read_mesh(str(path))
        except (OSError, ValueError) as e:
            raise DatasetError(f"{path}: {e}") from None
        if len(mesh["faces"]) == 0:
            raise DatasetError(f"{path}: no faces, so no silhouette to render")
        return mesh["vertices"], mesh["faces"]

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
        points = read_points(path)
        n = self.config.template.num_points
        if points.shape != (n, 3):
            raise DatasetError(f"{path}: {points.shape[0]} points, the model config's template.num_points is {n}")
        return points

    def part_names(self, id: str) -> np.ndarray | None:
        """(N,) object array: the part name of each of shape ``id``'s surface points (its
        ``part`` labels in ``points.ply`` named by ``parts.json``); None when the shape has
        no part labels (one label, as imported meshes have, counts as none)."""
        return read_part_names(self.points_file(id), self.shapes[id].folder / "parts.json")

    def view(self, id: str, k: int) -> View:
        """View ``k`` of shape ``id``, checked: square images of the camera's size."""
        files = self.view_files(id, k)
        camera = read_camera(files["camera"])
        width, height = camera.width, camera.height
        if width != height:
            raise DatasetError(f"{files['camera']}: {width} x {height} images, the trainer needs square ones")
        rgb, depth, mask = (read_png(files[kind], kind) for kind in ("rgb", "depth", "mask"))
        for name, image in (("rgb", rgb), ("depth", depth), ("mask", mask)):
            if image.shape[:2] != (height, width):
                raise DatasetError(f"{files[name]}: {image.shape[1]} x {image.shape[0]} pixels, {files['camera']} says {width} x {height}")
        return View(rgb, depth, mask, camera.intrinsics.astype(np.float32), camera.world_from_camera.astype(np.float32))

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


def part_vocabulary(data: Dataset) -> tuple[str, ...]:
    """The sorted part names of ``data``'s seen template and train shapes (those with part
    labels): the ``part_labels`` of a network trained on it. A ``DatasetError`` when no
    shape has labels."""
    names: set[str] = set()
    for id in data.ids("template") + data.ids("train"):
        labels = data.part_names(id)
        if labels is not None:
            names.update(labels.tolist())
    if not names:
        raise DatasetError(f"{data.root}: no seen template or train shape has part labels (points.ply's part and parts.json), so there is nothing for part_labels to learn")
    return tuple(sorted(names))
