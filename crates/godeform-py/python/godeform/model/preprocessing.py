"""Images to encoder inputs, as the Hugging Face image processors of the encoders do it.

Both methods resample separably with PIL's filter-support scheme
(:func:`resample_weights`): an output sample i of an axis resized from n to m samples is
centred at ``(i + 0.5) * n / m`` in input pixels and weighs the input pixels j (centres
``j + 0.5``) by ``filter((j + 0.5 - centre) / s)``, ``s = max(n / m, 1)``, over the support
``filter support * s``, the weights normalised to sum 1.

- ``"dinov3"`` (``DINOv3ViTImageProcessorFast``): ``x = u8 * rescale_factor`` in float32,
  triangle filter (support 1) in float, ``(x - mean) / std``.
- ``"dinov2"`` (``BitImageProcessor``, the slow processor ``AutoImageProcessor`` loads for
  ``facebook/dinov2-*``): Pillow's 8-bit bicubic resize (Keys' cubic, a = -0.5, support 2)
  with its fixed-point weights (22 fractional bits) and a rounding to uint8 after each pass
  (in the order Pillow 13 picks, see ``_resize_u8``), so that the shorter side becomes
  ``shortest_edge`` (the longer ``int(shortest_edge * long / short)``); a centre crop to
  S x S at ``((h - S) // 2, (w - S) // 2)``; then ``float32(float64(u8) * rescale_factor)``
  and ``(x - mean) / std`` in float32.
"""

from __future__ import annotations

import numpy as np
import torch

from .config import EncoderConfig, PreprocessConfig

__all__ = ["preprocess", "resample_weights"]

PIL_PRECISION_BITS = 22


def _triangle(x: np.ndarray) -> np.ndarray:
    x = np.abs(x)
    return np.where(x < 1.0, 1.0 - x, 0.0)


def _bicubic(x: np.ndarray) -> np.ndarray:
    a = -0.5
    x = np.abs(x)
    near = ((a + 2.0) * x - (a + 3.0)) * x * x + 1
    far = (((x - 5) * x + 8) * x - 4) * a
    return np.where(x < 1.0, near, np.where(x < 2.0, far, 0.0))


FILTERS = {"bilinear": (_triangle, 1.0), "bicubic": (_bicubic, 2.0)}


def resample_weights(n: int, m: int, filter: str) -> np.ndarray:
    """(m, n) float64 weights resizing an axis of ``n`` samples to ``m`` (rows sum to 1),
    PIL's ``precompute_coeffs`` for the ``"bilinear"`` or ``"bicubic"`` filter, in its
    order of float64 operations (sequential sum of the weights)."""
    fn, support = FILTERS[filter]
    scale = n / m
    stretch = max(scale, 1.0)
    support = support * stretch
    inverse = 1.0 / stretch
    weights = np.zeros((m, n))
    for i in range(m):
        centre = (i + 0.5) * scale
        lo = max(int(centre - support + 0.5), 0)
        hi = min(int(centre + support + 0.5), n)
        w = fn((np.arange(lo, hi) - centre + 0.5) * inverse)
        total = np.cumsum(w)[-1]
        weights[i, lo:hi] = w / total if total != 0.0 else w
    return weights


def _resize_u8(image: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """Pillow 13's ``Image.resize(..., BICUBIC)`` of a uint8 (H, W, C) image to ``size``
    (h, w): each pass accumulates ``2**21 + sum_j k_j u8_j`` in integers and keeps bits
    22.. clamped to [0, 255]; the vertical pass runs first when ``H - h > 2 (W - w)`` and
    ``H > h``, else the horizontal one."""
    one = 1 << PIL_PRECISION_BITS

    def fixed(w: np.ndarray) -> np.ndarray:
        return np.trunc(np.where(w < 0, w * one - 0.5, w * one + 0.5)).astype(np.int64)

    def clip8(acc: np.ndarray) -> np.ndarray:
        return np.clip(acc >> PIL_PRECISION_BITS, 0, 255).astype(np.uint8)

    def horizontal(x: np.ndarray) -> np.ndarray:
        if size[1] == x.shape[1]:
            return x
        k = fixed(resample_weights(x.shape[1], size[1], "bicubic"))
        return clip8(np.einsum("ox,yxc->yoc", k, x.astype(np.int64)) + (one >> 1))

    def vertical(x: np.ndarray) -> np.ndarray:
        if size[0] == x.shape[0]:
            return x
        k = fixed(resample_weights(x.shape[0], size[0], "bicubic"))
        return clip8(np.einsum("oy,yxc->oxc", k, x.astype(np.int64)) + (one >> 1))

    (height, width), (h, w) = image.shape[:2], size
    if height - h > 0 and height - h > (width - w) * 2:
        return horizontal(vertical(image))
    return vertical(horizontal(image))


def preprocess(images, encoder: EncoderConfig, config: PreprocessConfig) -> torch.Tensor:
    """RGB uint8 images (B, H, W, 3) or one (H, W, 3), numpy or torch -> the encoder's
    float32 input (B, 3, S, S), S = ``encoder.image_size`` (see the module's docstring).
    A resize to the size an image already has is skipped."""
    x = images.numpy() if isinstance(images, torch.Tensor) else np.asarray(images)
    if x.dtype != np.uint8 or x.ndim not in (3, 4) or x.shape[-1] != 3:
        raise ValueError(f"images must be uint8 (B, H, W, 3) or (H, W, 3), got {x.dtype} {x.shape}")
    x = x if x.ndim == 4 else x[None]
    s = encoder.image_size
    mean = np.asarray(config.image_mean, dtype=np.float32)
    std = np.asarray(config.image_std, dtype=np.float32)
    out = []
    for image in x:
        height, width = image.shape[:2]
        if config.method == "dinov3":
            f = image.astype(np.float32) * np.float32(config.rescale_factor)
            if width != s:
                f = np.einsum("ox,yxc->yoc", resample_weights(width, s, "bilinear").astype(np.float32), f)
            if height != s:
                f = np.einsum("oy,yxc->oxc", resample_weights(height, s, "bilinear").astype(np.float32), f)
        else:
            short, long = min(height, width), max(height, width)
            long = int(config.shortest_edge * long / short)
            size = (config.shortest_edge, long) if height <= width else (long, config.shortest_edge)
            image = _resize_u8(image, size)
            top, left = (size[0] - s) // 2, (size[1] - s) // 2
            image = image[top : top + s, left : left + s]
            f = (image.astype(np.float64) * config.rescale_factor).astype(np.float32)
        out.append(((f - mean) / std).transpose(2, 0, 1))
    return torch.from_numpy(np.ascontiguousarray(np.stack(out)))

