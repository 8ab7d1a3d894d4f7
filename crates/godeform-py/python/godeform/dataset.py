"""The files of a godeform dataset (docs/DATASET.md) read in Python, for the trainer
(:mod:`godeform.train`) and the encoder's pretraining (:mod:`godeform.pretrain`): one
reader, one error class, the Rust reader's rules.

A dataset is untrusted input: every id and category of its manifest must be a plain file
name (as ``godeform_core::paths`` demands), a shape folder may not lead out of the
dataset, and a missing or malformed file is a :class:`DatasetError` that names it.
"""

from __future__ import annotations

import json
import unicodedata
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from PIL import Image

import godeform

__all__ = [
    "DEPTH_SCALE",
    "MAX_NAME_BYTES",
    "Camera",
    "DatasetError",
    "Manifest",
    "ManifestShape",
    "name_problem",
    "on_white",
    "read_camera",
    "read_json",
    "read_manifest",
    "read_part_names",
    "read_png",
    "read_points",
]

DEPTH_SCALE = 10000.0
"""depth.png holds camera z x 10000 (0 = background)."""

MAX_NAME_BYTES = 128
"""The longest id or category accepted, as in the Rust reader (``godeform_core::paths``)."""

MANIFEST_VERSION = 1
"""The manifest layout this reader reads (``godeform_core::dataset::MANIFEST_VERSION``)."""


def on_white(rgb: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """``rgb`` (..., H, W, 3) uint8 with every pixel outside ``mask`` (..., H, W) (bool, or
    uint8 above 127 as ``mask.png``) set to white: a render seen as ``godeform deform
    --mask`` shows a photo's object."""
    inside = mask if mask.dtype == bool else mask > 127
    out = rgb.copy()
    out[~inside] = 255
    return out


class DatasetError(ValueError):
    """A dataset file that is missing, malformed or does not fit: the message names it."""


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


def read_json(path: Path) -> dict:
    """A JSON file's object."""
    try:
        return json.loads(Path(path).read_text())
    except FileNotFoundError:
        raise DatasetError(f"{path}: missing") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise DatasetError(f"{path}: not valid JSON ({e})") from None


@dataclass(frozen=True)
class ManifestShape:
    """One manifest entry."""

    id: str
    category: str
    seen: bool
    role: str
    """``template``, ``train`` or ``test``."""
    folder: Path
    """``shapes/<category>/<id>`` under the dataset root."""


@dataclass(frozen=True)
class Manifest:
    """A dataset's manifest, checked."""

    path: Path
    text: str
    """The file as stored (caches key on it)."""
    settings: dict
    """The ``config`` it was generated with (``views``, ``points``, ``appearance``...)."""
    shapes: tuple[ManifestShape, ...]
    """In manifest order."""

    @property
    def appearance(self) -> str:
        return self.settings.get("appearance", "parts")


def read_manifest(root: str | Path) -> Manifest:
    """``root/manifest.json``: its version, every shape's fields, every id and category a
    plain file name, and no shape folder leading out of ``root``."""
    root = Path(root)
    path = root / "manifest.json"
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise DatasetError(f"{path}: missing (not a godeform dataset folder?)") from None
    except (OSError, UnicodeDecodeError) as e:
        raise DatasetError(f"{path}: unreadable ({e})") from None
    try:
        data = json.loads(text)
        if data.get("version") != MANIFEST_VERSION:
            raise DatasetError(f"{path}: version {data.get('version')!r}, expected {MANIFEST_VERSION}")
        settings = data["config"]
        shapes = []
        for i, s in enumerate(data["shapes"]):
            for field in ("category", "id"):
                why = name_problem(s[field])
                if why:
                    raise DatasetError(f"{path}: shapes[{i}].{field} {s[field]!r} {why}; a name must be a plain file name")
            shapes.append(ManifestShape(s["id"], s["category"], bool(s["seen"]), s["role"], root / "shapes" / s["category"] / s["id"]))
    except (json.JSONDecodeError, KeyError, TypeError, AttributeError) as e:
        raise DatasetError(f"{path}: not a dataset manifest ({e!r})") from None
    base = root.resolve()
    for shape in shapes:
        if shape.folder.exists() and not shape.folder.resolve().is_relative_to(base):
            raise DatasetError(f"{shape.folder}: leads outside {base} (to {shape.folder.resolve()}): a symlink out of the dataset is refused")
    return Manifest(path, text, settings, tuple(shapes))


_PNG_MODES = {"rgb": ("RGB",), "mask": ("L",), "depth": ("I;16", "I;16B", "I")}


def read_png(path: Path, kind: str) -> np.ndarray:
    """A view's image: ``rgb`` (H, W, 3) uint8, ``mask`` (H, W) uint8 (255 = object) or
    ``depth`` (H, W) float32 camera z (0 = background), each from the PNG mode the
    dataset writes."""
    modes = _PNG_MODES[kind]
    try:
        with Image.open(path) as image:
            if image.mode not in modes:
                wanted = "a 16-bit grey PNG" if kind == "depth" else f"a PNG of mode {modes[0]}"
                raise DatasetError(f"{path}: expected {wanted}, got mode {image.mode}")
            array = np.asarray(image)
    except FileNotFoundError:
        raise DatasetError(f"{path}: missing") from None
    except OSError as e:
        raise DatasetError(f"{path}: not a readable image ({e})") from None
    if kind == "depth":
        return np.ascontiguousarray(array.astype(np.float32) / np.float32(DEPTH_SCALE))
    return np.ascontiguousarray(array.astype(np.uint8, copy=False))


@dataclass(frozen=True)
class Camera:
    """A view's ``camera.json``."""

    intrinsics: np.ndarray
    """(4,) float64 fx, fy, cx, cy in pixels."""
    world_from_camera: np.ndarray
    """(4, 4) float64."""
    width: int
    height: int


def read_camera(path: Path) -> Camera:
    """A view's camera, its fields and a finite 4 x 4 pose checked."""
    data = read_json(path)
    try:
        intrinsics = np.array([float(data[k]) for k in ("fx", "fy", "cx", "cy")], dtype=np.float64)
        width, height = int(data["width"]), int(data["height"])
        world_from_camera = np.array(data["world_from_camera"], dtype=np.float64)
    except (KeyError, TypeError, ValueError) as e:
        raise DatasetError(f"{path}: needs fx, fy, cx, cy, width, height and world_from_camera ({e!r})") from None
    if world_from_camera.shape != (4, 4) or not np.isfinite(world_from_camera).all():
        raise DatasetError(f"{path}: world_from_camera must be a finite 4 x 4 matrix, got shape {world_from_camera.shape}")
    return Camera(intrinsics, world_from_camera, width, height)


def read_points(path: Path) -> np.ndarray:
    """A shape's points (``points.ply``, or any mesh the Rust reader reads) as (N, 3)
    float32, finite."""
    if not Path(path).exists():
        raise DatasetError(f"{path}: missing")
    try:
        points = godeform.read_mesh(str(path))["vertices"]
    except Exception as e:  # the Rust reader's IO and parse errors
        raise DatasetError(f"{path}: {e}") from None
    points = np.ascontiguousarray(points, dtype=np.float32)
    if not np.isfinite(points).all():
        raise DatasetError(f"{path}: holds NaN or infinite coordinates")
    return points


def read_part_names(points_path: Path, names_path: Path) -> np.ndarray | None:
    """(N,) object array: the part name of each point of ``points_path`` (its ``part``
    labels) as named by ``names_path`` (``parts.json``, a list of names); None when there
    are no part labels (one name in ``parts.json``, or one for every point, as imported
    meshes have, counts as none, as for the Rust template reader)."""
    try:
        labels = godeform.read_mesh(str(points_path)).get("properties", {}).get("part")
        names = json.loads(Path(names_path).read_text()) if Path(names_path).exists() else None
    except Exception as e:  # the Rust reader's IO and parse errors, JSON errors
        raise DatasetError(f"{points_path}: {e}") from None
    if labels is None or names is None:
        return None
    if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
        raise DatasetError(f"{names_path}: expected a list of part names")
    if len(names) < 2:
        return None
    labels = np.asarray(labels)
    if labels.size and (labels.min() < 0 or labels.max() >= len(names)):
        raise DatasetError(f"{points_path}: part labels up to {labels.max()} for the {len(names)} names of {names_path}")
    per_point = np.asarray(names, dtype=object)[labels]
    return per_point if len(set(per_point.tolist())) > 1 else None
