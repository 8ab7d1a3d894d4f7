"""Training the GODeform network (docs/MODEL.md "Training, in short"; docs/TRAINING.md): ``python -m godeform.train``.

- :mod:`.config`: ``TrainConfig`` (JSON): loss weights, ablation switches, Adam and the
  schedule, silhouette, cache and checkpoint settings.
- :mod:`.dataset`: a godeform dataset folder (docs/DATASET.md) read and checked against the
  model config.
- :mod:`.cache`: the frozen encoder's features per shape, cached on disk.
- :mod:`.pairs`: the (target, template) pairs and flow times of each step, from the seed.
- :mod:`.objective`: ``L = FM + 100 CD + Lap + ARAP + reg + 5 sil``; :mod:`.silhouette`:
  the soft splatting behind ``sil``.
- :mod:`.trainer`: the loop, checkpoints and resume, logs, DDP, export; :mod:`.plot`: the
  loss curves.
"""

from .cache import FeatureCache, cache_key
from .config import LossWeights, OptimConfig, SilhouetteConfig, TrainConfig, model_config, paper_recipe
from .dataset import Dataset, DatasetError, part_vocabulary
from .objective import Batch, Objective, correspondence
from .pairs import PairPlan
from .trainer import CheckpointError, Result, export_checkpoint, load_checkpoint, lr_factor, train

__all__ = [
    "Batch",
    "CheckpointError",
    "Dataset",
    "DatasetError",
    "FeatureCache",
    "LossWeights",
    "Objective",
    "OptimConfig",
    "PairPlan",
    "Result",
    "SilhouetteConfig",
    "TrainConfig",
    "cache_key",
    "correspondence",
    "export_checkpoint",
    "load_checkpoint",
    "lr_factor",
    "model_config",
    "part_vocabulary",
    "paper_recipe",
    "train",
]
