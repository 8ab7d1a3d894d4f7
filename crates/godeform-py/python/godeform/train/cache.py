"""The feature cache: the frozen encoder's outputs per shape, computed once and kept on disk
so that epochs (and later runs) do not re-encode images.

Layout: ``<cache_dir>/<key>/templates/<id>.safetensors`` and ``.../targets/<id>.safetensors``.
The key (:func:`cache_key`) hashes the encoder's weights, the parts of the model config the
features depend on (encoder, preprocessing, template), the dataset (its folder and
manifest) and the share of targets put on white, so a new encoder or config never reads
old features.

An entry holds the tensors below and, in its safetensors metadata, the key, the size and
modification time of each source file and a SHA-256 of the tensors. An entry whose
metadata disagrees with the sources is *stale*; one that does not parse, lacks a tensor,
has the wrong shape or fails its digest is *corrupt*; both are recomputed (and counted in
:attr:`FeatureCache.stats`). Entries are written to a temporary file and renamed, so a
killed run or two DDP processes never leave half an entry.

Template entry (K views, M visible points, D encoder width, N points):
``points`` (N, 3), ``intrinsics`` (K, 4) (stored pixels), ``world_from_camera`` (K, 4, 4),
``global_tokens`` (K, D), ``visible_index`` (K, M) int64, ``visible_mask`` (K, M) bool,
``visible_features`` (K, M, D) -- the :class:`~godeform.model.PreparedTemplate` pieces.
Target entry: ``tokens`` (T, D) patch tokens, ``global_token`` (D,), ``points`` (N, 3),
``intrinsics`` (4,), ``world_from_camera`` (4, 4), ``mask`` (R, R) uint8.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
from pathlib import Path

import numpy as np
import torch
from safetensors import SafetensorError, safe_open
from safetensors.torch import save_file

from ..dataset import on_white
from ..model import GODeform, PreparedTemplate
from .dataset import Dataset

__all__ = ["FeatureCache", "cache_key", "default_cache_dir", "on_white_target"]

FORMAT = "godeform-features-1"


def default_cache_dir() -> Path:
    """``$XDG_CACHE_HOME/godeform/features``, ``~/.cache/godeform/features`` by default."""
    return Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "godeform" / "features"


def _tensor_digest(h, tensors: dict[str, torch.Tensor]) -> None:
    for name in sorted(tensors):
        t = tensors[name].contiguous()
        h.update(f"{name}:{t.dtype}:{tuple(t.shape)}".encode())
        h.update(t.view(torch.uint8).numpy().tobytes() if t.numel() else b"")


def on_white_target(id: str, share: float) -> bool:
    """Whether target ``id``'s image is put on white for a ``white_background`` of
    ``share``: the first 8 bytes of SHA-256(id) as a fraction of 2^64, below ``share``."""
    return int.from_bytes(hashlib.sha256(id.encode()).digest()[:8], "big") / 2.0**64 < share


def cache_key(model: GODeform, dataset: Dataset, white_background: float = 0.0) -> str:
    """16 hex digits of SHA-256 over the encoder's state (names, dtypes, shapes, bytes), the
    encoder / preprocess / template config, the dataset's resolved folder and manifest, and
    ``white_background`` when it is not 0 (so caches made without it keep their key)."""
    h = hashlib.sha256(FORMAT.encode())
    _tensor_digest(h, {k: v.detach().cpu() for k, v in model.encoder.state_dict().items()})
    c = model.config
    h.update(json.dumps([repr(c.encoder), repr(c.preprocess), repr(c.template)]).encode())
    h.update(str(dataset.root.resolve()).encode())
    h.update(dataset.manifest_text.encode())
    if white_background:
        h.update(f"white_background:{white_background!r}".encode())
    return h.hexdigest()[:16]


def _digest(tensors: dict[str, torch.Tensor]) -> str:
    h = hashlib.sha256()
    _tensor_digest(h, tensors)
    return h.hexdigest()


class FeatureCache:
    """Cached features of ``dataset``'s shapes under the encoder of ``model``, a share
    ``white_background`` of the targets encoded on white (:func:`on_white_target`)."""

    def __init__(self, root: str | Path, model: GODeform, dataset: Dataset, white_background: float = 0.0):
        self.model, self.dataset = model, dataset
        self.white_background = white_background
        self.key = cache_key(model, dataset, white_background)
        self.folder = Path(root) / self.key
        self.stats = {"hits": 0, "computed": 0, "stale": 0, "corrupt": 0}
        self._checked: set[Path] = set()
        c = model.config
        k, m, d, n = c.template.num_views, c.template.num_visible, c.encoder.hidden_size, c.template.num_points
        tokens = (c.encoder.image_size // c.encoder.patch_size) ** 2
        self._shapes = {
            "templates": {
                "points": ((n, 3), torch.float32),
                "intrinsics": ((k, 4), torch.float32),
                "world_from_camera": ((k, 4, 4), torch.float32),
                "global_tokens": ((k, d), torch.float32),
                "visible_index": ((k, m), torch.int64),
                "visible_mask": ((k, m), torch.bool),
                "visible_features": ((k, m, d), torch.float32),
            },
            "targets": {
                "tokens": ((tokens, d), torch.float32),
                "global_token": ((d,), torch.float32),
                "points": ((n, 3), torch.float32),
                "intrinsics": ((4,), torch.float32),
                "world_from_camera": ((4, 4), torch.float32),
                "mask": ((None, None), torch.uint8),
            },
        }

    def path(self, kind: str, id: str) -> Path:
        return self.folder / kind / f"{id}.safetensors"

    def _sources(self, id: str) -> str:
        out = []
        for f in self.dataset.source_files(id):
            try:
                st = f.stat()
            except FileNotFoundError:
                raise FileNotFoundError(f"{f}: missing (a source of the features of {id})") from None
            out.append([str(f.relative_to(self.dataset.root)), st.st_size, st.st_mtime_ns])
        return json.dumps(out)

    def _read(self, kind: str, id: str, check: bool) -> tuple[dict | None, str]:
        """The entry's tensors and ``"hit"``, or None and why not (``"missing"``,
        ``"stale"``, ``"corrupt"``). ``check`` verifies sources, shapes and digest."""
        path = self.path(kind, id)
        if not path.exists():
            return None, "missing"
        try:
            with safe_open(str(path), framework="pt") as f:
                meta = f.metadata() or {}
                if check and (meta.get("format") != FORMAT or meta.get("key") != self.key or meta.get("sources") != self._sources(id)):
                    return None, "stale"
                tensors = {name: f.get_tensor(name) for name in f.keys()}
        except (SafetensorError, OSError, ValueError, RuntimeError):
            return None, "corrupt"
        if check:
            expected = self._shapes[kind]
            if set(tensors) != set(expected):
                return None, "corrupt"
            for name, (shape, dtype) in expected.items():
                t = tensors[name]
                if t.dtype != dtype or t.dim() != len(shape) or any(w is not None and w != s for w, s in zip(shape, t.shape)):
                    return None, "corrupt"
            if meta.get("digest") != _digest(tensors):
                return None, "corrupt"
        return tensors, "hit"

    def _write(self, kind: str, id: str, tensors: dict[str, torch.Tensor]) -> None:
        path = self.path(kind, id)
        path.parent.mkdir(parents=True, exist_ok=True)
        tensors = {k: v.detach().cpu().contiguous() for k, v in tensors.items()}
        meta = {"format": FORMAT, "key": self.key, "sources": self._sources(id), "digest": _digest(tensors)}
        tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
        save_file(tensors, str(tmp), metadata=meta)
        os.replace(tmp, path)

    def _compute(self, kind: str, id: str) -> dict[str, torch.Tensor]:
        ds, model = self.dataset, self.model
        device = next(model.encoder.parameters()).device
        points = torch.from_numpy(ds.points(id))
        if kind == "templates":
            views = ds.template_views(id)
            views = type(views)(**{k: v.to(device) for k, v in vars(views).items()})
            prepared = model.prepare_template(points[None].to(device), views)
            prepared = prepared.to("cpu")
            stored = [ds.view(id, k) for k in range(ds.config.template.num_views)]
            return {
                "points": points,
                "intrinsics": torch.from_numpy(np.stack([v.intrinsics for v in stored])),
                "world_from_camera": prepared.world_from_camera[0],
                "global_tokens": prepared.global_tokens[0],
                "visible_index": prepared.visible_index[0],
                "visible_mask": prepared.visible_mask[0],
                "visible_features": prepared.visible_features[0],
            }
        view = ds.view(id, 0)
        if on_white_target(id, self.white_background):
            view = dataclasses.replace(view, rgb=on_white(view.rgb, view.mask))
        with torch.no_grad():
            tokens, global_token = (x.cpu() for x in model.encode(ds.encoder_pixels([view]).to(device)))
        return {
            "tokens": tokens[0],
            "global_token": global_token[0],
            "points": points,
            "intrinsics": torch.from_numpy(view.intrinsics),
            "world_from_camera": torch.from_numpy(view.world_from_camera),
            "mask": torch.from_numpy(view.mask.copy()),
        }

    def get(self, kind: str, id: str) -> dict[str, torch.Tensor]:
        """The entry ``kind`` (``"templates"`` or ``"targets"``) of shape ``id``: read from
        disk (checked fully the first time this process reads it), or computed and written."""
        path = self.path(kind, id)
        tensors, why = self._read(kind, id, check=path not in self._checked)
        if tensors is None:
            if why != "missing":
                self.stats[why] += 1
            tensors = self._compute(kind, id)
            self._write(kind, id, tensors)
            self.stats["computed"] += 1
        else:
            self.stats["hits"] += 1
        self._checked.add(path)
        return tensors

    def fill(self, templates: list[str], targets: list[str], rank: int = 0, world: int = 1, progress=None) -> None:
        """Makes sure every listed entry is on disk and valid; process ``rank`` of ``world``
        takes every ``world``-th entry (callers synchronise afterwards)."""
        jobs = [("templates", i) for i in templates] + [("targets", i) for i in targets]
        mine = jobs[rank::world]
        for n, (kind, id) in enumerate(mine):
            self.get(kind, id)
            if progress is not None:
                progress(n + 1, len(mine))

    def template(self, ids: list[str]) -> tuple[PreparedTemplate, torch.Tensor]:
        """The prepared templates of ``ids`` as one batch, and their stored-pixel intrinsics
        (B, K, 4)."""
        entries = [self.get("templates", i) for i in ids]

        def stack(name):
            return torch.stack([e[name] for e in entries])

        prepared = PreparedTemplate(
            points=stack("points"),
            world_from_camera=stack("world_from_camera"),
            global_tokens=stack("global_tokens"),
            visible_index=stack("visible_index"),
            visible_mask=stack("visible_mask"),
            visible_features=stack("visible_features"),
        )
        return prepared, stack("intrinsics")

    def target(self, ids: list[str]) -> dict[str, torch.Tensor]:
        """The targets of ``ids`` as a batch: each entry's tensors stacked (masks must share
        one size)."""
        entries = [self.get("targets", i) for i in ids]
        sizes = {tuple(e["mask"].shape) for e in entries}
        if len(sizes) > 1:
            raise ValueError(f"targets {ids} have masks of different sizes {sorted(sizes)}")
        return {name: torch.stack([e[name] for e in entries]) for name in entries[0]}
