"""The network as a library: ``godeform.Model`` prepares a template and deforms it onto
images in this process, with the same Rust code and the same outputs as ``godeform
deform`` (no subprocess).

    model = godeform.Model()                       # the embedded model, "auto" device
    prepared = model.prepare("chair.ply")          # mesh, point-only PLY, shape folder
    out = model.deform(prepared, ["photo.png"])    # paths or (H, W, 3) uint8 arrays
    out[0].points                                   # (N, 3): template point i moved
    model.deform(prepared, ["cup.jpg"], masks="auto")   # the object's mask found first
"""

from __future__ import annotations

import os
from typing import NamedTuple, Sequence, Union

import numpy as np

from . import _native

Image = Union[str, os.PathLike, np.ndarray]

TRAINING_FILL: float = _native.TRAINING_FILL
"""The share of the image side a masked object's larger side spans in the training
renders (the framing of ``--mask``; ``godeform deform --mask-fill``'s default)."""


class Deformation(NamedTuple):
    """One image's deformation of a template."""

    points: np.ndarray
    """(N, 3) float32: the deformed template, world units in the template's frame."""
    correspondence: np.ndarray
    """(N,) int64: the template point each deformed point is (``points[i]`` is point
    ``correspondence[i]`` of the template as given, moved: the identity unless the
    network kept N points of a denser cloud), as ``template_index`` in the PLY
    ``godeform deform`` writes."""
    primary_view: int
    """The template view whose global token is most similar to the image's."""


class Model:
    """The GODeform network.

    ``weights``: a safetensors file (default: the embedded model in ``assets/model``);
    ``config``: its JSON config (default: ``model.json``, else ``config.json``, beside
    the weights); ``device``: ``"auto"`` (a hardware GPU, else the CPU), ``"cpu"`` or
    ``"gpu"``. A missing file raises ``FileNotFoundError``, an unusable one
    ``ValueError`` naming the file and tensor or field.
    """

    def __init__(self, weights: str | os.PathLike | None = None, config: str | os.PathLike | None = None,
                 device: str = "auto"):
        self._native = _native.Model(
            None if weights is None else os.fspath(weights),
            None if config is None else os.fspath(config),
            device,
        )
        self._device = device
        self._salient = None

    def find_mask(self, image: Image, box: tuple[int, int, int, int] | None = None) -> np.ndarray:
        """The object's mask (H, W) bool in an image (a path or an (H, W, 3) uint8 array)
        found by the salient-object network (U-2-Net, ``assets/salient``), as ``godeform
        deform --mask auto`` finds it; ``box`` (x0, y0, x1, y1), pixels, keeps the
        largest object in it. A mask covering almost none or almost all of the image (or
        box) raises ``ValueError``; missing network weights ``FileNotFoundError`` naming
        the set-up command."""
        if self._salient is None:
            self._salient = _native.SalientNet(None, self._device)
        pixels = _native.read_image(os.fspath(image)) if isinstance(image, (str, os.PathLike)) else image
        return self._salient.mask(pixels, box)

    @property
    def device(self) -> str:
        """The backend's name."""
        return self._native.device

    @property
    def digest(self) -> str:
        """The weights file's digest (what ``godeform eval`` names the model by)."""
        return self._native.digest

    @property
    def trained_steps(self) -> int:
        """Optimiser steps recorded in the weights (0: untrained, the shapes mean nothing)."""
        return self._native.trained_steps

    @property
    def num_points(self) -> int:
        """N, the template points the network deforms."""
        return self._native.num_points

    def prepare(self, template: str | os.PathLike | np.ndarray, colors: np.ndarray | None = None,
                part_names: Sequence[str] | None = None):
        """The template side of every deformation, done once: renders the template's
        views, encodes them and lifts their features onto its points.

        ``template``: a path (a dataset shape folder, a mesh whose surface is sampled at
        N points, a point-only PLY, or a ``.safetensors`` cache from ``godeform template
        prepare``), or an (M, 3) float32 point array with M >= N (``colors``: (M, 3)
        uint8 for its splats, else grey; ``part_names``: M part names, the labels a
        network with a part-label input reads; a shape folder carries its own).
        """
        if isinstance(template, np.ndarray):
            names = None if part_names is None else [str(n) for n in part_names]
            return self._native.prepare_points(template, colors, names)
        if colors is not None or part_names is not None:
            raise ValueError("colors and part_names go with a point array; a template file carries its own")
        return self._native.prepare(os.fspath(template))

    def deform(self, prepared, images: Sequence[Image], masks: Sequence[Image] | str | None = None,
               mask_fill: float = TRAINING_FILL, steps: int = 1) -> list[Deformation]:
        """Deforms ``prepared`` onto the object in each image, in one batch.

        ``images``: paths (PNG or JPEG) or (H, W, 3) uint8 arrays, read as ``godeform
        deform --image`` reads them. ``masks``: one per image, paths, (H, W) bool arrays
        or ``"auto"`` (found by :meth:`find_mask`), or ``"auto"`` for every image; each
        object is then put on white and framed at ``mask_fill`` as ``--mask`` does.
        Without masks the images are seen as they are. ``steps``: Euler steps of the
        flow (1 is the paper's).
        """
        if isinstance(images, (str, os.PathLike, np.ndarray)):
            raise TypeError("images must be a list of images (paths or arrays), not one image")
        pixels = [_native.read_image(os.fspath(i)) if isinstance(i, (str, os.PathLike)) else i for i in images]
        if isinstance(masks, str):
            if masks != "auto":
                raise ValueError(f"masks={masks!r}: expected 'auto' or one mask per image")
            masks = ["auto"] * len(pixels)
        if masks is not None:
            masks = [self.find_mask(p) if isinstance(m, str) and m == "auto"
                     else _native.read_mask(os.fspath(m)) if isinstance(m, (str, os.PathLike)) else m
                     for p, m in zip(pixels, masks)] + list(masks[len(pixels):])
        if not pixels:
            return []
        points, primaries = self._native.deform_images(prepared, pixels, masks, mask_fill, steps)
        index = prepared.source_index
        return [Deformation(p, index.copy(), int(v)) for p, v in zip(points, primaries)]
