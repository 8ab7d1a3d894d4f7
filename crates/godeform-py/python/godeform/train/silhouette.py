"""A differentiable silhouette of a point cloud: soft splatting of the points into camera
images, and the losses against a reference silhouette (soft IoU; the paper's squared
difference).

Each point p projects (pinhole, OpenCV axes, ``world_from_camera`` camera-to-world) to
pixel coordinates (u, v) (pixel (i, j)'s centre at (j + 0.5, i + 0.5)) and covers the
pixels around it with a Gaussian footprint ``w = opacity exp(-d^2 / (2 sigma^2))``, cut
off beyond ``ceil(3 sigma)`` pixels; a pixel's occupancy is ``1 - prod_p (1 - w_p)`` (the
probability that some point covers it). Points behind the camera cover nothing. Gradients
flow to the points through (u, v).
"""

from __future__ import annotations

import math

import numpy as np
import torch
import torch.nn.functional as F

import godeform

__all__ = ["TargetSilhouettes", "camera_points", "resize_mask", "scale_intrinsics", "soft_iou_loss", "soft_silhouette", "squared_difference_loss"]


def camera_points(points: torch.Tensor, world_from_camera: torch.Tensor) -> torch.Tensor:
    """Points (B, N, 3) in the frames of cameras (B, V, 4, 4): (B, V, N, 3),
    ``c = R^T (p - t)``."""
    r = world_from_camera[..., :3, :3]
    t = world_from_camera[..., :3, 3]
    return (points[:, None, :, :] - t[:, :, None, :]) @ r


def scale_intrinsics(intrinsics: torch.Tensor, source: int, size: int) -> torch.Tensor:
    """Intrinsics (..., 4) of ``source`` x ``source`` images for ``size`` x ``size`` images
    of the same field of view (everything scales by size / source)."""
    return intrinsics * (size / source)


def soft_silhouette(points: torch.Tensor, intrinsics: torch.Tensor, world_from_camera: torch.Tensor, size: int, sigma: float, opacity: float) -> torch.Tensor:
    """Occupancy images (B, V, size, size) in [0, 1) of ``points`` (B, N, 3) seen by V
    cameras: ``intrinsics`` (B, V, 4) (fx, fy, cx, cy in pixels of these images) and
    ``world_from_camera`` (B, V, 4, 4). ``sigma`` in pixels."""
    b, n, _ = points.shape
    v = world_from_camera.shape[1]
    c = camera_points(points, world_from_camera)
    z = c[..., 2]
    front = z > 1e-6
    zs = torch.where(front, z, torch.ones_like(z))
    fx, fy, cx, cy = (intrinsics[..., i, None] for i in range(4))
    u = fx * (c[..., 0] / zs) + cx
    w_ = fy * (c[..., 1] / zs) + cy
    radius = max(1, math.ceil(3 * sigma))
    offsets = torch.arange(-radius, radius + 1, device=points.device)
    col = torch.floor(u).long()[..., None, None] + offsets[None, :]  # (B, V, N, 1, R)
    row = torch.floor(w_).long()[..., None, None] + offsets[:, None]  # (B, V, N, R, 1)
    du = (col.to(points.dtype) + 0.5) - u[..., None, None]
    dv = (row.to(points.dtype) + 0.5) - w_[..., None, None]
    weight = opacity * torch.exp(-(du * du + dv * dv) / (2 * sigma * sigma))
    inside = (col >= 0) & (col < size) & (row >= 0) & (row < size) & front[..., None, None]
    log_free = torch.log1p(-weight) * inside
    pixel = (row.clamp(0, size - 1) * size + col.clamp(0, size - 1)).expand_as(log_free)
    image = torch.zeros(b, v, size * size, dtype=points.dtype, device=points.device)
    image = image.scatter_add(2, pixel.reshape(b, v, -1), log_free.reshape(b, v, -1))
    return (1 - torch.exp(image)).reshape(b, v, size, size)


def resize_mask(mask: torch.Tensor, size: int) -> torch.Tensor:
    """uint8 masks (..., H, W) (255 = object) -> float coverage (..., size, size) in [0, 1]
    by area averaging."""
    lead = mask.shape[:-2]
    x = mask.reshape(-1, 1, *mask.shape[-2:]).to(torch.float32) / 255.0
    if x.shape[-2:] != (size, size):
        x = F.adaptive_avg_pool2d(x, size)
    return x.reshape(*lead, size, size)


def soft_iou_loss(pred: torch.Tensor, target: torch.Tensor, eps: float = 1e-6) -> torch.Tensor:
    """``1 - sum(p t) / sum(p + t - p t)`` per image (..., H, W), averaged over all images."""
    inter = (pred * target).sum(dim=(-2, -1))
    union = (pred + target - pred * target).sum(dim=(-2, -1))
    return (1 - inter / (union + eps)).mean()


def squared_difference_loss(pred: torch.Tensor, target: torch.Tensor, sums: bool = True) -> torch.Tensor:
    """The paper's L_sil: ``sum_k |pred_k - target_k|^2`` over the views and pixels of each
    item's images (B, V, H, W), averaged over the batch; with ``sums`` false the mean over
    the views and pixels instead (the sum divided by V H W), the normalisation of the
    project's other terms."""
    per_item = ((pred - target) ** 2).flatten(1)
    return (per_item.sum(1) if sums else per_item.mean(1)).mean()


class TargetSilhouettes:
    """Training targets' silhouettes in the templates' cameras, the reference of the paper's
    L_sil: each target's ``mesh.ply`` (``dataset.mesh``) rendered at ``resolution`` x
    ``resolution`` (:func:`godeform.render_masks`, as the dataset renders masks), kept per
    target for the cameras it was last rendered in (the template rig is one for all
    templates, so each target is rendered once)."""

    def __init__(self, dataset, resolution: int):
        self.dataset = dataset
        self.resolution = resolution
        self._kept: dict[str, tuple[np.ndarray, torch.Tensor]] = {}
        """Per target: the cameras' key and the (K, R, R) bool masks (K R^2 bytes: 128 KB
        at 8 views of 128 px, 300 MB for the 2394 training targets of docs/TRAINING.md)."""

    def __call__(self, targets: list[str], intrinsics: torch.Tensor, world_from_camera: torch.Tensor, source: int) -> torch.Tensor:
        """(B, K, R, R) float32 in {0, 1}: target b in the K cameras ``intrinsics`` (B, K, 4)
        (pixels of ``source`` x ``source`` images) and ``world_from_camera`` (B, K, 4, 4)."""
        return torch.stack([self._masks(t, k, e, source) for t, k, e in zip(targets, intrinsics, world_from_camera)])

    def _masks(self, target: str, intrinsics: torch.Tensor, cameras: torch.Tensor, source: int) -> torch.Tensor:
        k = np.ascontiguousarray(scale_intrinsics(intrinsics.cpu(), source, self.resolution).numpy(), dtype=np.float32)
        e = np.ascontiguousarray(cameras.cpu().numpy(), dtype=np.float32)
        key = np.concatenate([k.ravel(), e.ravel()])
        kept = self._kept.get(target)
        if kept is None or not np.array_equal(kept[0], key):
            masks = godeform.render_masks(*self.dataset.mesh(target), k, e, self.resolution, self.resolution)
            kept = self._kept[target] = (key, torch.from_numpy(masks))  # bool: 8x less memory than float
        return kept[1].to(device=intrinsics.device, dtype=torch.float32)
