"""The GODeform network in PyTorch: the reference model that training uses and that the
Rust inference (``godeform-gpu``) reproduces from the exported weights.

- :mod:`.config`: ``GODeformConfig`` (JSON, strict) and the presets ``paper()``, ``tiny()``;
  ``AblationConfig``, the switches of the paper's ablations (default: the full network).
- :mod:`.preprocessing`: images to encoder inputs, as the HF image processors do it.
- :mod:`.vit`: the DINOv3 / DINOv2 image encoder with Hugging Face's parameter names.
- :mod:`.template`: visible points and lifted features of the template views (cacheable).
- :mod:`.geometry`: the Point-MAE-style geometric encoder and geometry-guided propagation.
- :mod:`.serialization`, :mod:`.sparse`, :mod:`.backbone`: the PointTransformerV3-style
  deformation backbone.
- :mod:`.network`: ``GODeform``; :mod:`.export`: safetensors + JSON.
"""

from .config import AblationConfig, GODeformConfig, paper, tiny
from .export import WeightsError, load, load_weights, save
from .network import GODeform
from .preprocessing import preprocess
from .template import PreparedTemplate, Views, part_rows

__all__ = ["AblationConfig", "GODeform", "GODeformConfig", "PreparedTemplate", "Views", "WeightsError", "load", "load_weights", "paper", "part_rows", "preprocess", "save", "tiny"]
