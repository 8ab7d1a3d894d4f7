"""Weights as safetensors (float32, the module's ``state_dict`` keys) plus the config as
JSON, and loading them back with precise errors.

The keys are the PyTorch module tree's names (see :mod:`godeform.model.network`); the
encoder's are Hugging Face's behind the prefix ``encoder.``, so an HF ``DINOv3ViTModel`` or
``Dinov2Model`` ``model.safetensors`` loads into ``model.encoder`` with
:func:`load_weights` as it is.
"""

from __future__ import annotations

from pathlib import Path

import torch
from safetensors import safe_open
from safetensors.torch import save_file
from torch import nn

from .config import GODeformConfig
from .network import GODeform

__all__ = ["WeightsError", "load", "load_weights", "save"]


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


def load_weights(module: nn.Module, path: str | Path, may_miss: tuple[str, ...] = ()) -> None:
    """Loads the safetensors file ``path`` into ``module``: every key of its ``state_dict``
    must be there with the same shape, in float32, and nothing else; a ``WeightsError``
    names the first key that is missing, unexpected, or of the wrong shape or dtype. Keys
    in ``may_miss`` (a fine-tune's new modules) keep the module's values when missing."""
    expected = module.state_dict()
    state = {}
    with safe_open(str(path), framework="pt") as f:
        keys = list(f.keys())
        for key in sorted(set(expected) - set(keys) - set(may_miss)):
            raise WeightsError(f"{path}: missing key '{key}' (expected shape {tuple(expected[key].shape)})")
        for key in keys:
            if key not in expected:
                raise WeightsError(f"{path}: unexpected key '{key}'")
            t = f.get_tensor(key)
            if t.dtype != torch.float32:
                raise WeightsError(f"{path}: key '{key}' has dtype {t.dtype}, expected torch.float32")
            if t.shape != expected[key].shape:
                raise WeightsError(f"{path}: key '{key}' has shape {tuple(t.shape)}, expected {tuple(expected[key].shape)}")
            state[key] = t
    for key in set(may_miss) & set(expected) - set(keys):
        state[key] = expected[key]
    module.load_state_dict(state, strict=True)


def load(weights: str | Path, config: str | Path) -> GODeform:
    """The network described by ``config`` (JSON) with the weights of ``weights``, in eval mode."""
    model = GODeform(GODeformConfig.from_json(Path(config).read_text()))
    load_weights(model, weights)
    return model.eval()
