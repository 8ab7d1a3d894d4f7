"""Dense geometric targets of one rendered view, per pixel and per encoder patch.

Conventions (docs/DATASET.md): a view has a depth map of camera z (0 = background), a mask,
pinhole intrinsics ``fx, fy, cx, cy`` with pixel centres at ``i + 0.5`` and OpenCV camera
axes (x right, y down, z forward), and ``world_from_camera``, the camera-to-object 4x4 of
the shape's canonical frame (y up, bounding-box centre at the origin, diagonal 1).

Per pixel (:func:`pixel_targets`):

- ``xyz``: the pixel's surface point in the canonical (object) frame, NOCS-like but not
  shifted: coordinates lie in about [-0.5, 0.5];
- ``depth``: camera z minus the camera z of the object's centre (the origin), so the target
  is the object's relief as seen from the camera, about [-0.5, 0.5];
- ``normal``: the unit surface normal in the **camera** frame (it is what the image's
  shading shows; the object-frame geometry is the xyz target's job), facing the camera
  (``n . p < 0`` for the camera-frame point p). It is the normalised cross product of the
  vertical and horizontal tangents of the back-projected depth map: along each image axis,
  the central difference ``p[i+1] - p[i-1]`` when both neighbours are usable, else the one
  usable one-sided difference, else none. A neighbour is usable when it is on the object and
  its depth differs from the pixel's by less than ``EDGE_PIXELS`` pixel footprints
  (``EDGE_PIXELS * z / f``; slopes up to about 76 degrees from frontal), so depth
  discontinuities between surfaces do not make normals;
- ``mask``: on the object (mask > 0 and depth > 0); ``has_normal``: a normal was made.

Per patch (:func:`patch_targets`): the image is cut into ``grid x grid`` blocks (the
encoder's patches; the dataset image side must be a multiple of ``grid``) and each block
gets ``coverage`` (the fraction of its pixels on the object), the mean ``xyz`` and
``depth`` over its object pixels, the normalised mean of its pixels' normals, and
``normal_weight`` (the fraction of its pixels with a normal). Blocks without object pixels
have zero targets (and zero weight).

Part shares (:func:`patch_part_shares`), for the part head: from per-pixel part classes
(-1 where a pixel has none), each patch's share of its labelled pixels per class, and its
``part_weight``, the fraction of its pixels that are labelled.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["EDGE_PIXELS", "PatchTargets", "PixelTargets", "patch_part_shares", "patch_targets", "pixel_targets", "view_direction"]

EDGE_PIXELS = 4.0
"""Depth steps larger than this many pixel footprints are edges, not surface (normals)."""


@dataclass
class PixelTargets:
    """Per-pixel targets of one (H, W) view (float32 unless said otherwise)."""

    xyz: np.ndarray
    """(H, W, 3) object-frame surface point, 0 off the object."""
    depth: np.ndarray
    """(H, W) camera z minus the object centre's camera z, 0 off the object."""
    normal: np.ndarray
    """(H, W, 3) unit camera-frame normal facing the camera, 0 where ``has_normal`` is False."""
    mask: np.ndarray
    """(H, W) bool, on the object."""
    has_normal: np.ndarray
    """(H, W) bool."""


@dataclass
class PatchTargets:
    """Per-patch targets of one view, patches in row-major (y, x) order as the encoder's
    tokens (P = grid^2, float32)."""

    xyz: np.ndarray
    """(P, 3) mean object-frame point over the patch's object pixels."""
    depth: np.ndarray
    """(P,) mean relative depth over the patch's object pixels."""
    normal: np.ndarray
    """(P, 3) unit mean camera-frame normal (0 where ``normal_weight`` is 0)."""
    coverage: np.ndarray
    """(P,) fraction of the patch's pixels on the object (the mask target and the weight of
    the xyz and depth targets)."""
    normal_weight: np.ndarray
    """(P,) fraction of the patch's pixels with a normal (the weight of the normal target)."""


def camera_points(depth: np.ndarray, intrinsics) -> np.ndarray:
    """(H, W, 3) float64 camera-frame points of a depth map (camera z, pixel centres i + 0.5)."""
    fx, fy, cx, cy = (float(v) for v in intrinsics)
    h, w = depth.shape
    z = depth.astype(np.float64)
    u = (np.arange(w, dtype=np.float64) + 0.5 - cx) / fx
    v = (np.arange(h, dtype=np.float64) + 0.5 - cy) / fy
    return np.stack([u[None, :] * z, v[:, None] * z, z], axis=-1)


def _tangent(p: np.ndarray, usable_prev: np.ndarray, usable_next: np.ndarray, axis: int) -> tuple[np.ndarray, np.ndarray]:
    """Tangent along image ``axis`` (0 rows, 1 columns) and where it exists."""
    prev = np.roll(p, 1, axis=axis)
    nxt = np.roll(p, -1, axis=axis)
    central = usable_prev & usable_next
    t = np.where(central[..., None], nxt - prev, np.where(usable_next[..., None], nxt - p, p - prev))
    return t, usable_prev | usable_next


def _neighbour_usable(z: np.ndarray, on: np.ndarray, limit: np.ndarray, axis: int, step: int) -> np.ndarray:
    """Whether the neighbour at ``step`` (+-1) along ``axis`` is on the object and no edge away."""
    n = z.shape[axis]
    zn = np.roll(z, -step, axis=axis)
    ok = np.roll(on, -step, axis=axis) & on & (np.abs(zn - z) < limit)
    border = [slice(None)] * 2
    border[axis] = n - 1 if step > 0 else 0
    ok[tuple(border)] = False
    return ok


def pixel_targets(depth: np.ndarray, mask: np.ndarray, intrinsics, world_from_camera: np.ndarray) -> PixelTargets:
    """The per-pixel targets of a view (see the module's docstring) from its depth map
    (camera z, float, 0 = background), mask (nonzero = object), intrinsics (fx, fy, cx, cy)
    and ``world_from_camera`` (4, 4)."""
    m = np.asarray(world_from_camera, dtype=np.float64)
    on = (np.asarray(mask) > 0) & (depth > 0)
    p = camera_points(depth, intrinsics)
    z = p[..., 2]
    xyz = p @ m[:3, :3].T + m[:3, 3]
    centre_z = -(m[:3, :3].T @ m[:3, 3])[2]  # camera z of the object-frame origin
    rel = np.where(on, z - centre_z, 0.0)
    fx, fy = float(intrinsics[0]), float(intrinsics[1])
    tangents = []
    for axis, f in ((1, fx), (0, fy)):
        limit = EDGE_PIXELS * z / f
        nxt = _neighbour_usable(z, on, limit, axis, 1)
        prev = _neighbour_usable(z, on, limit, axis, -1)
        tangents.append(_tangent(p, prev, nxt, axis))
    (tx, has_x), (ty, has_y) = tangents
    n = np.cross(ty, tx)  # x right, y down, z forward: (down x right) points at the camera
    length = np.linalg.norm(n, axis=-1)
    has_normal = on & has_x & has_y & (length > 0)
    n = np.where(has_normal[..., None], n / np.where(length > 0, length, 1.0)[..., None], 0.0)
    n = np.where((np.sum(n * p, axis=-1) > 0)[..., None], -n, n)
    return PixelTargets(
        xyz=np.where(on[..., None], xyz, 0.0).astype(np.float32),
        depth=rel.astype(np.float32),
        normal=n.astype(np.float32),
        mask=on,
        has_normal=has_normal,
    )


def _blocks(x: np.ndarray, grid: int) -> np.ndarray:
    """(H, W, ...) -> (grid^2, (H/grid) (W/grid), ...) pixels per patch, row-major patches."""
    h, w = x.shape[:2]
    bh, bw = h // grid, w // grid
    rest = x.shape[2:]
    x = x.reshape(grid, bh, grid, bw, *rest).swapaxes(1, 2)
    return x.reshape(grid * grid, bh * bw, *rest)


def patch_targets(pixels: PixelTargets, grid: int) -> PatchTargets:
    """Averages per-pixel targets over the ``grid x grid`` patches (module docstring)."""
    h, w = pixels.mask.shape
    if h % grid or w % grid:
        raise ValueError(f"a {w} x {h} image does not split into {grid} x {grid} patches")
    on = _blocks(pixels.mask.astype(np.float64), grid)
    has_n = _blocks(pixels.has_normal.astype(np.float64), grid)
    count = on.sum(1)
    safe = np.maximum(count, 1.0)
    xyz = (_blocks(pixels.xyz.astype(np.float64), grid) * on[..., None]).sum(1) / safe[:, None]
    depth = (_blocks(pixels.depth.astype(np.float64), grid) * on).sum(1) / safe
    nsum = (_blocks(pixels.normal.astype(np.float64), grid) * has_n[..., None]).sum(1)
    nlen = np.linalg.norm(nsum, axis=1)
    normal = np.where((nlen > 0)[:, None], nsum / np.where(nlen > 0, nlen, 1.0)[:, None], 0.0)
    pixels_per_patch = on.shape[1]
    return PatchTargets(
        xyz=xyz.astype(np.float32),
        depth=depth.astype(np.float32),
        normal=normal.astype(np.float32),
        coverage=(count / pixels_per_patch).astype(np.float32),
        normal_weight=(np.where(nlen > 0, has_n.sum(1), 0.0) / pixels_per_patch).astype(np.float32),
    )


def patch_part_shares(classes: np.ndarray, count: int, grid: int) -> tuple[np.ndarray, np.ndarray]:
    """Per-patch part targets (module docstring) of per-pixel part classes (H, W) int (-1:
    none, else below ``count``): ``(shares (P, count), part_weight (P,))`` float32, each
    labelled patch's shares summing to 1, an unlabelled patch's all 0."""
    h, w = classes.shape
    if h % grid or w % grid:
        raise ValueError(f"a {w} x {h} image does not split into {grid} x {grid} patches")
    blocks = _blocks(np.asarray(classes, dtype=np.int64), grid)
    one_hot = (blocks[..., None] == np.arange(count)).astype(np.float64)
    labelled = one_hot.sum((1, 2))
    shares = one_hot.sum(1) / np.maximum(labelled, 1.0)[:, None]
    return shares.astype(np.float32), (labelled / blocks.shape[1]).astype(np.float32)


def view_direction(world_from_camera: np.ndarray) -> np.ndarray:
    """(3,) float32 unit vector from the object's centre to the camera, object frame."""
    c = np.asarray(world_from_camera, dtype=np.float64)[:3, 3]
    return (c / np.linalg.norm(c)).astype(np.float32)
