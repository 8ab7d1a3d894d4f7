"""The pretrained encoder as the network and ``godeform deform`` take it.

:func:`export_encoder` writes, into a folder:

- ``encoder.safetensors``: the state_dict of :class:`godeform.model.vit.ViT` for the
  encoder config (Hugging Face ``DINOv3ViTModel`` names, float32, no ``encoder.`` prefix):
  what ``load_weights(model.encoder, path)`` takes (:func:`load_encoder`), and the
  trainer's ``encoder_weights``;
- ``hf/``: ``config.json`` + ``model.safetensors`` written by transformers'
  ``DINOv3ViTModel.save_pretrained`` (it adds the unused ``embeddings.mask_token``), for
  ``godeform deform --backbone dinov3 --backbone-weights DIR``.
"""

from __future__ import annotations

import json
from pathlib import Path

import torch
from safetensors.torch import load_file, save_file

from ..model.config import EncoderConfig
from ..model.export import load_weights
from ..model.vit import ViT

__all__ = ["ENCODER_FILE", "HF_FOLDER", "export_encoder", "hf_config", "load_encoder"]

ENCODER_FILE = "encoder.safetensors"
HF_FOLDER = "hf"


def hf_config(c: EncoderConfig):
    """transformers' ``DINOv3ViTConfig`` of the (dinov3-kind) encoder config ``c``."""
    import transformers

    if c.kind != "dinov3":
        raise ValueError(f"encoder.kind: only 'dinov3' encoders are pretrained here, got {c.kind!r}")
    return transformers.DINOv3ViTConfig(
        hidden_size=c.hidden_size,
        intermediate_size=c.intermediate_size,
        num_hidden_layers=c.num_layers,
        num_attention_heads=c.num_heads,
        patch_size=c.patch_size,
        image_size=c.image_size,
        num_channels=3,
        num_register_tokens=c.num_register_tokens,
        layer_norm_eps=c.layer_norm_eps,
        layerscale_value=c.layerscale_value,
        rope_theta=c.rope_theta,
        query_bias=c.query_bias,
        key_bias=c.key_bias,
        value_bias=c.value_bias,
        proj_bias=c.proj_bias,
        mlp_bias=c.mlp_bias,
        use_gated_mlp=False,
        hidden_act="gelu",
    )


def export_encoder(encoder: ViT, out: str | Path, metadata: dict[str, str] | None = None) -> Path:
    """Writes ``encoder.safetensors`` and ``hf/`` (module docstring) into ``out``; returns
    ``out``. ``metadata`` (strings) goes into ``encoder.safetensors``' header."""
    import transformers

    out = Path(out)
    (out / HF_FOLDER).mkdir(parents=True, exist_ok=True)
    state = {k: v.detach().to("cpu", torch.float32).contiguous() for k, v in encoder.state_dict().items()}
    tmp = out / (ENCODER_FILE + ".tmp")
    save_file(state, str(tmp), metadata={"format": "pt", **(metadata or {})})
    tmp.replace(out / ENCODER_FILE)
    hf = transformers.DINOv3ViTModel(hf_config(encoder.config))
    missing, unexpected = hf.load_state_dict(state, strict=False)
    if unexpected or set(missing) - {"embeddings.mask_token"}:
        raise RuntimeError(f"the encoder's keys are not DINOv3ViTModel's: missing {missing}, unexpected {unexpected}")
    hf.save_pretrained(out / HF_FOLDER)
    return out


def load_encoder(model: torch.nn.Module, path: str | Path) -> None:
    """Loads exported encoder weights into ``model.encoder`` (a GODeform network, or anything
    with an ``encoder`` ViT): ``path`` is an ``encoder.safetensors``, an export folder, or an
    HF folder (its ``embeddings.mask_token`` is dropped when the network has none). The
    encoder's config must fit (a ``WeightsError`` names the first key that does not); for an
    HF folder its ``config.json`` must describe the network's encoder."""
    path = Path(path)
    if path.is_dir() and (path / ENCODER_FILE).exists():
        path = path / ENCODER_FILE
    if not path.is_dir():
        load_weights(model.encoder, path)
        return
    if not (path / "model.safetensors").exists() and (path / HF_FOLDER).is_dir():
        path = path / HF_FOLDER
    config = EncoderConfig.from_hf(json.loads((path / "config.json").read_text()), model.encoder.config.image_size)
    ours = model.encoder.config
    if {**vars(config), "mask_token": ours.mask_token} != vars(ours):
        raise ValueError(f"{path / 'config.json'}: this encoder ({config}) is not the network's ({ours})")
    state = load_file(str(path / "model.safetensors"))
    if not ours.mask_token:
        state.pop("embeddings.mask_token", None)
    model.encoder.load_state_dict(state, strict=True)
