"""The trainer's configuration: every loss weight, switch and optimiser setting of a run, as
one frozen dataclass tree saved as JSON in the run folder and inside every checkpoint.

JSON is parsed strictly (an unknown field or a value of the wrong type is a ``ValueError``
naming the field); fields left out take the defaults below, which are the paper's
objective (``L = FM + 100 CD + Lap + ARAP + reg + 5 sil``) and schedule (Adam, constant
learning rate, cosine annealing from half-way).
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from pathlib import Path

from ..model import GODeformConfig, paper, tiny
from ..model.config import AblationConfig, from_data

__all__ = ["LossWeights", "OptimConfig", "SilhouetteConfig", "TrainConfig", "model_config", "paper_recipe"]

PRESETS = {"tiny": tiny, "paper": paper}
SILHOUETTE_VIEWS = ("target", "template")
SILHOUETTE_REFERENCES = ("mask", "points")
SILHOUETTE_COMPARES = ("iou", "l2")
GRAPHS = ("knn", "cotangent")


@dataclass(frozen=True)
class LossWeights:
    """Weights of the objective's terms (see :mod:`godeform.train.objective`); 0 drops a
    term (it is then neither computed nor logged)."""

    flow_matching: float = 1.0
    chamfer: float = 100.0
    laplacian: float = 1.0
    arap: float = 1.0
    regularization: float = 1.0
    silhouette: float = 5.0
    correspondence: float = 0.0


@dataclass(frozen=True)
class SilhouetteConfig:
    """The silhouette term: the predicted points softly splatted into camera images
    (:func:`godeform.train.silhouette.soft_silhouette`), compared with the target's.

    ``views``: ``"target"`` (default), the target's own camera (the one its input image was
    rendered with); or ``"template"``, the template's K cameras (the paper's L_sil).
    ``reference``: ``"mask"`` (default), the target's silhouette: in its own view its
    rendered ``mask.png`` area-averaged to ``resolution``; in the template's views its
    ``mesh.ply`` rendered in those cameras at ``resolution`` (:func:`godeform.render_masks`,
    as the dataset renders masks; training targets only, the test data is unchanged); or
    ``"points"``, the target's ground-truth points splatted the same way as the
    prediction (zero loss at the ground truth; the mask's solid fill cannot be matched
    exactly by N splatted points, which biases the optimum slightly).
    ``compare``: ``"iou"`` (default), 1 - soft IoU per image, averaged over the views and
    the batch (:func:`godeform.train.silhouette.soft_iou_loss`); or ``"l2"``, the paper's
    squared difference of the silhouettes, summed over the views and their pixels (with
    ``sums``; without it the mean over them, as the other terms are means), averaged over
    the batch (:func:`godeform.train.silhouette.squared_difference_loss`).
    """

    views: str = "target"
    reference: str = "mask"
    compare: str = "iou"
    resolution: int = 128
    """Side of the silhouette images, px (camera intrinsics are scaled to it)."""
    sigma: float = 1.0
    """Standard deviation of each point's Gaussian footprint, px at ``resolution``."""
    opacity: float = 0.9
    """A point's occupancy at its own centre (< 1, so that the product stays differentiable)."""

    def needs_template_masks(self, loss: LossWeights) -> bool:
        """Whether batches need the targets' masks in the template's cameras."""
        return self.views == "template" and self.reference == "mask" and loss.silhouette > 0


@dataclass(frozen=True)
class OptimConfig:
    """Adam and the learning-rate schedule: ``lr`` constant for the first ``anneal_from``
    fraction of ``steps``, then cosine annealing to ``min_lr`` at the last step."""

    lr: float = 1e-5
    """The paper's 1e-5 (constant, then cosine from half-way); the short runs of
    docs/TRAINING.md set 2e-4."""
    betas: tuple[float, ...] = (0.9, 0.999)
    eps: float = 1e-8
    weight_decay: float = 0.0
    batch_size: int = 8
    """The global batch: split evenly over the DDP processes."""
    steps: int = 20000
    """Optimiser steps of the whole run (the schedule's length)."""
    anneal_from: float = 0.5
    min_lr: float = 0.0
    grad_clip: float = 0.0
    """Maximum global gradient norm; 0 disables clipping."""


@dataclass(frozen=True)
class TrainConfig:
    """A training run."""

    seed: int = 0
    """Seeds the model's initialisation, the pairs, the flow times: everything."""
    model: str = "tiny"
    """A preset (``"tiny"``, ``"paper"``) or the path of a model config JSON."""
    encoder_weights: str = ""
    """Safetensors of the frozen image encoder (Hugging Face names, e.g. a DINOv3
    ``model.safetensors``); empty: the seeded random initialisation (for tests only)."""
    init_weights: str = ""
    """Safetensors of a whole network of the same config (``model.safetensors`` of an
    exported model) to start from instead of the seeded initialisation: fine-tuning. Its
    encoder is then replaced by ``encoder_weights`` when that is set."""
    ablation: AblationConfig = AblationConfig()
    """The model's ablation switches (merged into the model config)."""
    flow_matching: bool = True
    """False: the "no flow matching" ablation, direct regression of x1 - x0 by v(S, 0, c)."""
    loss: LossWeights = LossWeights()
    nearest_pairs: float = 0.0
    """Share of the training pairs whose template is the target's nearest of its category
    (Chamfer distance) instead of a uniformly random one (:class:`PairPlan`); 0: the
    paper's random pairs only."""
    part_mismatch: float = 0.3
    """The flow target's part-mismatch cost (canonical units): x1 is the exact optimum of
    ``|p - q| + part_mismatch * (part names differ)`` between template and target points,
    so that labels and contacts land on the right part; 0 (and any pair where a shape has
    no part labels, e.g. imported meshes): plain EMD, geometry alone."""
    chamfer_part_mismatch: float = 0.0
    """The Chamfer term's part-mismatch penalty (canonical units): a pair of points of
    different part names costs ``|p - q|^2 + chamfer_part_mismatch^2``, so that the
    nearest neighbours the term pulls each point to keep to its part, as the part-aware
    x1 does (:func:`godeform.train.objective.part_aware_chamfer`); 0 (and any pair where a
    shape has no part labels): the plain Chamfer distance."""
    part_labels: bool = False
    """Train the template's part-label input (docs/MODEL.md, step 7b): the model config
    gets ``part_labels``, the sorted part names of the dataset's seen template and train
    shapes, unless it has its own; each template's points carry their names' rows (none
    for a shape without labels). False: the model config's own ``part_labels`` (none for
    the presets)."""
    part_dropout: float = 0.3
    """With part labels: the probability that a training template is shown unlabelled
    (every point unknown), so that the unlabelled path (a user's mesh) is trained as well;
    drawn per pair from the run's seeded numpy state. In [0, 1]."""
    part_lr: float = 0.0
    """With part labels: the peak learning rate of ``part_embed`` (the schedule's factor
    applies to it as to ``optim.lr``); 0: ``optim.lr``. The table starts at zero and must
    grow to the scale of F_complete (rows of norm about 20 in the tiny network, points
    about 5 apart), much further than Adam moves a weight at a fine-tune's rate."""
    white_background: float = 0.0
    """Share of the training targets whose image is put on white by its mask before it is
    encoded, as ``godeform deform --mask`` shows a photo's object (which ones: a hash of
    the target's id, :func:`godeform.train.cache.on_white_target`, so the cache holds one
    encoding per target); 0: every image as rendered. In [0, 1]."""
    graph: str = "knn"
    """The template graph of the Laplacian and ARAP terms: ``"knn"``, the uniform
    ``graph_neighbors``-NN graph (weights 1/k); or ``"cotangent"``, the paper's cotangent
    weights on the point cloud: the off-diagonal of Sharp and Crane's point-cloud
    Laplacian over ``graph_neighbors`` neighbours (``robust_laplacian``), the cotangent
    Laplacian of a local Delaunay triangulation, as a mesh's would be."""
    graph_neighbors: int = 8
    """k of the template graph (see ``graph``)."""
    sums: bool = False
    """True: the paper's sums over points for the Chamfer, Laplacian and ARAP terms (Chamfer
    summed both ways), and over views and pixels for the l2 silhouette; False: their means
    (N, or V H W, times smaller, so the same weights balance them differently:
    docs/TRAINING.md)."""
    silhouette: SilhouetteConfig = SilhouetteConfig()
    optim: OptimConfig = OptimConfig()
    cache_dir: str = ""
    """Where image features are cached; empty: ``$XDG_CACHE_HOME/godeform/features``
    (``~/.cache/godeform/features``)."""
    checkpoint_minutes: float = 5.0
    """Wall-clock minutes between checkpoints (one is always written at the end)."""
    log_every: int = 1
    """Steps between log lines."""

    def to_json(self) -> str:
        return json.dumps(dataclasses.asdict(self), indent=2) + "\n"

    @classmethod
    def from_json(cls, text: str, source: str = "config") -> TrainConfig:
        """Parses and validates trainer JSON (missing fields take their defaults)."""
        try:
            data = json.loads(text)
        except json.JSONDecodeError as e:
            raise ValueError(f"{source}: not valid JSON: {e}") from None
        try:
            config = from_data(cls, data)
            config.validate()
        except ValueError as e:
            raise ValueError(f"{source}: {e}") from None
        return config

    def replace(self, **changes) -> TrainConfig:
        config = dataclasses.replace(self, **changes)
        config.validate()
        return config

    def validate(self) -> None:
        """Raises ``ValueError`` naming the first field the trainer cannot use."""
        o, s, w = self.optim, self.silhouette, self.loss

        def need(ok: bool, field: str, why: str) -> None:
            if not ok:
                raise ValueError(f"{field}: {why}")

        need(self.model in PRESETS or self.model.endswith(".json"), "model", f"expected one of {sorted(PRESETS)} or a .json path, got {self.model!r}")
        for name in ("flow_matching", "chamfer", "laplacian", "arap", "regularization", "silhouette"):
            need(getattr(w, name) >= 0, f"loss.{name}", "must be non-negative")
        need(0 <= self.nearest_pairs <= 1, "nearest_pairs", "must be in [0, 1]")
        need(0 <= self.part_mismatch < float("inf"), "part_mismatch", "must be finite and at least 0")
        need(0 <= self.chamfer_part_mismatch < float("inf"), "chamfer_part_mismatch", "must be finite and at least 0")
        need(0 <= self.part_dropout <= 1, "part_dropout", "must be in [0, 1]")
        need(0 <= self.part_lr < float("inf"), "part_lr", "must be finite and at least 0")
        need(0 <= self.white_background <= 1, "white_background", "must be a share in [0, 1]")
        need(self.graph in GRAPHS, "graph", f"expected one of {GRAPHS}, got {self.graph!r}")
        need(self.graph_neighbors > 0, "graph_neighbors", "must be positive")
        need(s.views in SILHOUETTE_VIEWS, "silhouette.views", f"expected one of {SILHOUETTE_VIEWS}, got {s.views!r}")
        need(s.reference in SILHOUETTE_REFERENCES, "silhouette.reference", f"expected one of {SILHOUETTE_REFERENCES}, got {s.reference!r}")
        need(s.compare in SILHOUETTE_COMPARES, "silhouette.compare", f"expected one of {SILHOUETTE_COMPARES}, got {s.compare!r}")
        need(s.resolution > 0, "silhouette.resolution", "must be positive")
        need(s.sigma > 0, "silhouette.sigma", "must be positive")
        need(0 < s.opacity < 1, "silhouette.opacity", "must be in (0, 1)")
        need(o.lr > 0, "optim.lr", "must be positive")
        need(len(o.betas) == 2 and all(0 <= b < 1 for b in o.betas), "optim.betas", "needs two values in [0, 1)")
        need(o.eps > 0, "optim.eps", "must be positive")
        need(o.weight_decay >= 0, "optim.weight_decay", "must be non-negative")
        need(o.batch_size > 0, "optim.batch_size", "must be positive")
        need(o.steps > 0, "optim.steps", "must be positive")
        need(0 <= o.anneal_from <= 1, "optim.anneal_from", "must be in [0, 1]")
        need(0 <= o.min_lr <= o.lr, "optim.min_lr", "must be in [0, optim.lr]")
        need(o.grad_clip >= 0, "optim.grad_clip", "must be non-negative")
        need(self.checkpoint_minutes > 0, "checkpoint_minutes", "must be positive")
        need(self.log_every > 0, "log_every", "must be positive")


def paper_recipe() -> TrainConfig:
    """The paper's recipe where it speaks (docs/TRAINING.md "Where the paper speaks"): the
    ``paper`` network; L_sil as the squared difference of silhouettes over the K template
    views; CD, Laplacian and ARAP as sums, on cotangent weights; the weights 1, 100, 1, 1,
    1, 5; Adam at 1e-5, cosine from half-way; flow targets by plain EMD (no part cost). Written as ``assets/configs/train-paper.json``
    (``assets/configs/make.py``); ``encoder_weights`` (DINOv3) and the run's length are the
    user's."""
    return TrainConfig(
        model="paper",
        part_mismatch=0.0,
        graph="cotangent",
        graph_neighbors=30,
        sums=True,
        silhouette=SilhouetteConfig(views="template", reference="mask", compare="l2"),
    )


def model_config(config: TrainConfig, base: Path | None = None) -> GODeformConfig:
    """The network a run trains: the preset or JSON file ``config.model`` (a relative path
    is taken from ``base``) with ``config.ablation`` as its ablation switches."""
    if config.model in PRESETS:
        model = PRESETS[config.model]()
    else:
        path = Path(config.model)
        path = path if path.is_absolute() or base is None else base / path
        try:
            text = path.read_text()
        except OSError as e:
            raise FileNotFoundError(f"model config {path}: {e.strerror}") from None
        try:
            model = GODeformConfig.from_json(text)
        except ValueError as e:
            raise ValueError(f"{path}: {e}") from None
    if not model.ablation.full and model.ablation != config.ablation:
        raise ValueError(f"model config {config.model} has its own ablation switches; set them in the trainer's 'ablation' instead")
    return model.replace(ablation=config.ablation)
