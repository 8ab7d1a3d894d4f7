"""Weights as safetensors (float32, the module's ``state_dict`` keys) plus the config as
JSON, and loading them back with precise errors.

The keys are the PyTorch module tree's names (see :mod:`godeform.model.network`); the
encoder's are Hugging Face's behind the prefix ``encoder.``, so an HF ``DINOv3ViTModel`` or
``Dinov2Model`` ``model.safetensors`` loads into ``model.encoder`` with
:func:`load_weights` as it is.
"""

from __future__ import annotations

import json
from pathlib import Path

import torch
from safetensors import safe_open
from safetensors.torch import save_file
from torch import nn

from .config import GODeformConfig
from .network import GODeform

__all__ = ["WeightsError", "average", "load", "load_weights", "save"]


class WeightsError(ValueError):
    """A weights file that does not fit the module: the message names the file and key."""


def save(model: GODeform, weights: str | Path, config: str | Path, trained_steps: int = 0) -> None:
    """Writes ``model``'s weights to ``weights`` (safetensors) and its config to ``config``.
    ``trained_steps`` (the optimiser steps behind the weights) goes into the metadata as
    ``godeform.trained_steps``; the Rust side warns when it is 0 (untrained weights)."""
    state = {k: v.detach().to("cpu", torch.float32).contiguous() for k, v in model.state_dict().items()}
    metadata = {"format": "pt", "config": model.config.name, "godeform.trained_steps": str(int(trained_steps))}
    save_file(state, str(weights), metadata=metadata)
    Path(config).write_text(model.config.to_json())


#: Floating dtypes a weights file may hold: converted to float32 on loading, as the CLI does.
FLOAT_DTYPES = (torch.float32, torch.float16, torch.bfloat16, torch.float64)

#: Why a pickle checkpoint is refused, and how to convert it (the CLI says the same).
PICKLE_HINT = (
    "holds only pytorch_model.bin, a pickle, which godeform does not read; convert it once with "
    "`python -c \"from transformers import AutoModel; AutoModel.from_pretrained('DIR').save_pretrained('DIR', safe_serialization=True)\"`"
)


def _shards(path: Path) -> list[tuple[Path, set[str] | None]]:
    """The safetensors files of ``path`` with the keys each must hold (``None``: any):
    the file itself, or a Hugging Face checkpoint folder's ``model.safetensors`` or the
    shards its ``model.safetensors.index.json`` names, as the CLI reads them."""
    if path.suffix in (".bin", ".pt", ".pth") or path.name == "pytorch_model.bin":
        raise WeightsError(f"{path}: a pickle, which godeform does not read; " + PICKLE_HINT.split("; ", 1)[1])
    if not path.is_dir():
        return [(path, None)]
    if (path / "model.safetensors").exists():
        return [(path / "model.safetensors", None)]
    index = path / "model.safetensors.index.json"
    if not index.exists():
        if (path / "pytorch_model.bin").exists():
            raise WeightsError(f"{path}: {PICKLE_HINT}")
        raise WeightsError(f"{path}: has neither model.safetensors nor model.safetensors.index.json")
    try:
        weight_map = json.loads(index.read_text())["weight_map"]
    except (ValueError, KeyError, TypeError) as e:
        raise WeightsError(f"{index}: no \"weight_map\" object ({e})") from None
    if not isinstance(weight_map, dict) or not weight_map:
        raise WeightsError(f"{index}: the weight_map is empty or not an object")
    shards: dict[str, set[str]] = {}
    for key, shard in weight_map.items():
        if not isinstance(shard, str) or Path(shard).name != shard or shard in ("", ".", ".."):
            raise WeightsError(f"{index}: weight_map[{key!r}] is not a plain file name: {shard!r}")
        shards.setdefault(shard, set()).add(key)
    return [(path / shard, keys) for shard, keys in sorted(shards.items())]


def load_weights(module: nn.Module, path: str | Path, may_miss: tuple[str, ...] = ()) -> None:
    """Loads the weights at ``path`` into ``module``: a safetensors file, or a Hugging Face
    checkpoint folder (``model.safetensors``, or the shards of its index, each key in the
    shard the index gives it); float16, bfloat16 and float64 tensors are converted to
    float32. Every key of the module's ``state_dict`` must be there with the same shape,
    and nothing else; a ``WeightsError`` names the first key that is missing, unexpected,
    or of the wrong shape or dtype, or says how to convert a pickle checkpoint. Keys in
    ``may_miss`` (a fine-tune's new modules) keep the module's values when missing."""
    path = Path(path)
    expected = module.state_dict()
    state = {}
    for file, wanted in _shards(path):
        with safe_open(str(file), framework="pt") as f:
            held = set(f.keys())
            if wanted is not None and wanted != held:
                key = sorted(wanted - held or held - wanted)[0]
                where = "is not in" if key in wanted else "is in"
                raise WeightsError(f"{file}: key '{key}' {where} this shard, against the index")
            for key in sorted(held):
                if key not in expected:
                    raise WeightsError(f"{file}: unexpected key '{key}'")
                t = f.get_tensor(key)
                if t.dtype not in FLOAT_DTYPES:
                    raise WeightsError(f"{file}: key '{key}' has dtype {t.dtype}, expected a float (float32, float16, bfloat16 or float64)")
                if t.shape != expected[key].shape:
                    raise WeightsError(f"{file}: key '{key}' has shape {tuple(t.shape)}, expected {tuple(expected[key].shape)}")
                state[key] = t.to(torch.float32)
    for key in sorted(set(expected) - set(state) - set(may_miss)):
        raise WeightsError(f"{path}: missing key '{key}' (expected shape {tuple(expected[key].shape)})")
    for key in set(may_miss) & set(expected) - set(state):
        state[key] = expected[key]
    module.load_state_dict(state, strict=True)


def load(weights: str | Path, config: str | Path) -> GODeform:
    """The network described by ``config`` (JSON) with the weights of ``weights``, in eval mode."""
    model = GODeform(GODeformConfig.from_json(Path(config).read_text()))
    load_weights(model, weights)
    return model.eval()


def _trained_steps(weights: Path) -> int:
    with safe_open(str(weights), framework="pt") as f:
        text = (f.metadata() or {}).get("godeform.trained_steps", "0")
    try:
        return int(text)
    except ValueError:
        raise WeightsError(f"{weights}: metadata godeform.trained_steps is {text!r}, not an integer") from None


def average(a: str | Path, b: str | Path, weight: float, out: str | Path) -> tuple[Path, Path]:
    """Writes ``(1 - weight) * A + weight * B`` of two networks of one config (folders with
    ``model.safetensors`` and ``model.json``) to ``out``: the weight-space interpolation of
    a fine-tune and the network it started from (WiSE-FT, Wortsman et al. 2022), which can
    keep most of a fine-tune's gain on the new data and most of the start's skill on the
    old. The configs must be equal and ``weight`` in [0, 1]; the metadata's trained steps
    are the larger of the two."""
    if not 0.0 <= weight <= 1.0:
        raise ValueError(f"--weight {weight}: expected a share in [0, 1]")
    a, b, out = Path(a), Path(b), Path(out)
    configs = [GODeformConfig.from_json((d / "model.json").read_text()) for d in (a, b)]
    if configs[0].to_json() != configs[1].to_json():
        raise WeightsError(f"{a / 'model.json'} and {b / 'model.json'} describe different networks; only networks of one config can be averaged")
    first, second = load(a / "model.safetensors", a / "model.json"), load(b / "model.safetensors", b / "model.json")
    mixed = {k: torch.lerp(v, second.state_dict()[k], weight) if v.is_floating_point() else v for k, v in first.state_dict().items()}
    first.load_state_dict(mixed, strict=True)
    steps = max(_trained_steps(a / "model.safetensors"), _trained_steps(b / "model.safetensors"))
    out.mkdir(parents=True, exist_ok=True)
    save(first, out / "model.safetensors", out / "model.json", trained_steps=steps)
    return out / "model.safetensors", out / "model.json"

