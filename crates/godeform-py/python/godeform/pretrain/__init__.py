"""Pretraining the ``tiny`` image encoder on rendered views with dense geometric targets
(docs/MODEL.md step 1; commands in docs/TRAINING.md, "Pretraining the tiny encoder").

No foundation weights reach these machines, so the small DINOv3-style ViT of
``godeform.model.tiny()`` learns from the procedural dataset's renders what the deformation
network needs from an encoder: patch tokens that know the object-frame position, relative
depth and normal of their pixels, and a global token whose cosine similarity follows
category, shape and viewpoint. It is then frozen and exported in Hugging Face's
``DINOv3ViTModel`` layout, so it takes the same code path as a user's DINOv3 weights.

- :mod:`.targets`: per-pixel and per-patch targets from depth, mask and camera.
- :mod:`.data`: a dataset's views with their targets, in memory.
- :mod:`.heads`: the encoder with its patch and global heads, and the loss.
- :mod:`.trainer`: the seeded, resumable training loop.
- :mod:`.export`: ``encoder.safetensors`` + an HF folder; :func:`load_encoder`.
- :mod:`.evaluate`: the held-out quality check.

``python -m godeform.pretrain run | export | evaluate`` (see :mod:`.__main__`).
"""

from .data import SEEN, Views
from .export import export_encoder, load_encoder
from .heads import LossWeights, Pretrainer
from .trainer import CheckpointError, Jitter, PretrainConfig, train

__all__ = ["SEEN", "CheckpointError", "Jitter", "LossWeights", "PretrainConfig", "Pretrainer", "Views", "export_encoder", "load_encoder", "train"]
