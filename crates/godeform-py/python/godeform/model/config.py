"""The GODeform network's configuration: one frozen dataclass tree, saved as JSON next to
the weights and read by both Python and Rust.

Every number the forward pass uses is here, so the Rust side needs nothing else. Widths are
channels, lengths are in the canonical object frame (bounding-box diagonal 1), image sizes
are pixels. ``to_json``/``from_json`` are strict: an unknown or missing field, or a value of
the wrong type, is a ``ValueError`` naming the field (``"encoder.hidden_size"``).
"""

from __future__ import annotations

import dataclasses
import json
import typing
from dataclasses import dataclass

__all__ = [
    "AblationConfig",
    "BackboneConfig",
    "EncoderConfig",
    "GeometryConfig",
    "GODeformConfig",
    "PreprocessConfig",
    "PropagationConfig",
    "StreamConfig",
    "TemplateConfig",
    "TimeConfig",
    "paper",
    "tiny",
]

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
SERIALIZATION_ORDERS = ("z", "z-trans", "hilbert", "hilbert-trans")


@dataclass(frozen=True)
class EncoderConfig:
    """The frozen ViT image encoder (docs/MODEL.md step 1).

    ``kind`` picks Hugging Face's parameter names and position scheme: ``"dinov3"``
    (``DINOv3ViTModel``: RoPE on patch tokens, register tokens) or ``"dinov2"``
    (``Dinov2Model``: bicubically interpolated absolute position embeddings). The
    activation is GELU (erf) and attention is scaled by ``1/sqrt(head size)`` in both.
    """

    kind: str
    image_size: int
    """Side of the square image fed to the encoder, px (after preprocessing)."""
    patch_size: int
    hidden_size: int
    num_layers: int
    num_heads: int
    intermediate_size: int
    """Hidden width of each layer's MLP."""
    layer_norm_eps: float
    layerscale_value: float
    """Initial layer-scale value (loaded weights replace it)."""
    num_register_tokens: int
    """dinov3: tokens between the CLS token and the patch tokens; dinov2: 0."""
    rope_theta: float
    """dinov3: base of the rotary frequencies; dinov2: 0."""
    position_grid: int
    """dinov2: side of the stored position-embedding grid (HF ``image_size // patch_size``);
    dinov3: 0."""
    query_bias: bool
    key_bias: bool
    value_bias: bool
    proj_bias: bool
    mlp_bias: bool
    mask_token: bool
    """Whether the weights hold ``embeddings.mask_token`` (never used by the forward pass)."""

    @property
    def head_dim(self) -> int:
        return self.hidden_size // self.num_heads

    @classmethod
    def from_hf(cls, hf: dict, image_size: int) -> EncoderConfig:
        """The encoder described by a Hugging Face ``config.json`` (a ``DINOv3ViTModel`` or a
        ``Dinov2Model``), fed square images of ``image_size`` px."""
        model_type = hf.get("model_type")
        if hf.get("hidden_act", "gelu") != "gelu":
            raise ValueError(f"hidden_act: only 'gelu' is supported, got {hf['hidden_act']!r}")
        if model_type == "dinov3_vit":
            if hf.get("use_gated_mlp", False):
                raise ValueError("use_gated_mlp: gated (SwiGLU) MLPs are not supported")
            return cls(
                kind="dinov3",
                image_size=image_size,
                patch_size=hf["patch_size"],
                hidden_size=hf["hidden_size"],
                num_layers=hf["num_hidden_layers"],
                num_heads=hf["num_attention_heads"],
                intermediate_size=hf["intermediate_size"],
                layer_norm_eps=float(hf["layer_norm_eps"]),
                layerscale_value=float(hf["layerscale_value"]),
                num_register_tokens=hf["num_register_tokens"],
                rope_theta=float(hf["rope_theta"]),
                position_grid=0,
                query_bias=hf["query_bias"],
                key_bias=hf["key_bias"],
                value_bias=hf["value_bias"],
                proj_bias=hf["proj_bias"],
                mlp_bias=hf["mlp_bias"],
                mask_token=True,
            )
        if model_type == "dinov2":
            if hf.get("use_swiglu_ffn", False):
                raise ValueError("use_swiglu_ffn: SwiGLU MLPs are not supported")
            qkv = hf.get("qkv_bias", True)
            return cls(
                kind="dinov2",
                image_size=image_size,
                patch_size=hf["patch_size"],
                hidden_size=hf["hidden_size"],
                num_layers=hf["num_hidden_layers"],
                num_heads=hf["num_attention_heads"],
                intermediate_size=int(hf["hidden_size"] * hf.get("mlp_ratio", 4)),
                layer_norm_eps=float(hf["layer_norm_eps"]),
                layerscale_value=float(hf["layerscale_value"]),
                num_register_tokens=0,
                rope_theta=0.0,
                position_grid=hf["image_size"] // hf["patch_size"],
                query_bias=qkv,
                key_bias=qkv,
                value_bias=qkv,
                proj_bias=True,
                mlp_bias=True,
                mask_token=hf.get("use_mask_token", True),
            )
        raise ValueError(f"model_type: expected 'dinov3_vit' or 'dinov2', got {model_type!r}")


@dataclass(frozen=True)
class PreprocessConfig:
    """How an RGB uint8 image becomes the encoder's input, as the HF image processors do it
    (details in :mod:`godeform.model.preprocessing`).

    ``method``:
    - ``"dinov3"`` (``DINOv3ViTImageProcessorFast``): ``x * rescale_factor``, bilinear
      antialiased resize of the float image to ``image_size`` x ``image_size``, then
      ``(x - mean) / std``.
    - ``"dinov2"`` (``BitImageProcessor`` as configured for ``facebook/dinov2-*``): Pillow's
      bicubic resize of the uint8 image so that its shorter side is ``shortest_edge``, a
      centre crop to ``image_size`` x ``image_size``, then ``x * rescale_factor`` and
      ``(x - mean) / std``.
    A resize to the size the image already has is skipped.
    """

    method: str
    shortest_edge: int
    """dinov2: the shorter side after resizing (>= image_size); dinov3: 0."""
    rescale_factor: float
    image_mean: tuple[float, ...]
    image_std: tuple[float, ...]


@dataclass(frozen=True)
class TemplateConfig:
    """The template and its views (steps 2 and 4)."""

    num_points: int
    """N, points of the template."""
    num_views: int
    """K, rendered views of the template."""
    num_visible: int
    """M, visible points kept per view (farthest point sampling, padded with a mask)."""
    depth_tolerance: float
    """A point is visible when |its camera z - the rendered depth at its pixel| <= this."""
    views_appearance: str = "parts"
    """How the K views are coloured: ``"parts"`` (each part in its label's colour) or
    ``"plain"`` (one grey, as an uncoloured mesh renders). A network trained on a dataset of
    ``random`` or ``plain`` appearance needs ``"plain"`` (the trainer checks it)."""


@dataclass(frozen=True)
class StreamConfig:
    """The attention streams of view-adaptive aggregation (step 5) and semantic alignment
    (step 8): pre-norm transformer blocks with GELU MLPs."""

    width: int
    heads: int
    mlp_ratio: int
    aggregation_layers: int
    """Self-attention blocks after the cross-view block."""
    alignment_layers: int
    """Self-attention blocks after the cross-attention to the target."""
    aggregation_residual: bool = True
    """Whether the aggregation adds its query q0 to the output of its blocks once more
    (``F_partial = blocks(q0) + q0``). The blocks are pre-norm with their own residual, so
    True counts q0 twice; the ``tiny`` preset (and the embedded model) was trained so.
    False is the paper's ``F_partial = F_fused + q0`` with q0 once (the ``paper``
    preset)."""


@dataclass(frozen=True)
class GeometryConfig:
    """The Point-MAE-style geometric encoder (step 6)."""

    num_groups: int
    """Centres picked by farthest point sampling from point 0."""
    group_size: int
    """Nearest points (the centre included) per group."""
    pointnet_widths: tuple[int, ...]
    """(a, b, c) of the mini-PointNet: 3 -> a -> b, [max, point] 2b -> c -> width."""
    width: int
    depth: int
    heads: int
    mlp_ratio: int
    pos_hidden: int
    """Hidden width of the positional-embedding MLP of the centres."""
    out_dim: int
    """Width of the per-point features G."""
    interp_k: int
    """Centres interpolated per point by the decoder."""
    interp_eps: float
    """Inverse-distance weights are 1 / (squared distance + interp_eps)."""


@dataclass(frozen=True)
class PropagationConfig:
    """Geometry-guided propagation (step 7)."""

    tau: float
    """Temperature of the softmax over cosine affinities."""


@dataclass(frozen=True)
class TimeConfig:
    """Sinusoidal time embedding followed by an MLP (Linear, SiLU, Linear)."""

    frequency_dim: int
    """Even: cos and sin of frequency_dim / 2 frequencies."""
    max_period: float
    scale: float
    """t in [0, 1] is multiplied by this before the sinusoids."""
    width: int


@dataclass(frozen=True)
class BackboneConfig:
    """The PointTransformerV3-style deformation backbone (step 9).

    Encoder stage s has ``enc_channels[s]`` channels, ``enc_depths[s]`` blocks,
    ``enc_heads[s]`` heads and patches of ``enc_patch_size[s]`` points; stages after the
    first start with a serialized pooling by ``pool_stride``. Decoder stage s (0 finest,
    one fewer than the encoder) unpools from stage s + 1 and runs ``dec_depths[s]`` blocks.
    Block i of a stage attends in order ``orders[i % len(orders)]``.
    """

    grid_size: float
    """Voxel side at stage 0 (canonical units)."""
    serialization_depth: int
    """Bits per grid coordinate in the serialization codes (coordinates must stay below
    2**serialization_depth)."""
    orders: tuple[str, ...]
    pool_stride: int
    cpe_kernel: int
    """Side of the submanifold sparse-conv kernel of the positional encoding (odd)."""
    mlp_ratio: int
    enc_channels: tuple[int, ...]
    enc_depths: tuple[int, ...]
    enc_heads: tuple[int, ...]
    enc_patch_size: tuple[int, ...]
    dec_channels: tuple[int, ...]
    dec_depths: tuple[int, ...]
    dec_heads: tuple[int, ...]
    dec_patch_size: tuple[int, ...]
    head_hidden: int
    """Hidden width of the velocity head."""


@dataclass(frozen=True)
class AblationConfig:
    """Switches for the paper's ablations (its Table 2). All True (the default) is the full
    network, whose forward pass and weight keys these switches leave exactly as they are;
    each False replaces one component (details in :meth:`godeform.model.GODeform.condition`):

    - ``view_aggregation`` False, "single view": the aggregation's keys and values are the
      primary view's visible points only (the primary still chosen among the K views).
    - ``multi_view_template`` False, the paper's "Our-SV": a single-view template, view 0
      alone (no primary to choose, keys and values from it).
    - ``primary_view_selection`` False: k* = 0 (the first view) instead of the argmax of
      the global-token cosine similarity.
    - ``primary_view_query`` False, the paper's "w/o PrimSel": no primary view; the
      aggregation's query is the mean of all K views' visible features (token m: the mean
      of the views' m-th visible points, over the views that have one), keys and poses as
      with k* = 0, and the tokens propagate from view 0's points.
    - ``pose_embedding`` False: e^k = e* = 0; there is no ``pose_embed`` module.
    - ``pose_aware_fusion`` False, the paper's "w/o PoseAware": the views' features are
      averaged directly: each of the primary view's visible points gets the mean of
      ``aggregation.in_proj`` of its features over the views that see it (no pose
      embedding, no attention); there is no ``pose_embed`` and no aggregation block.
    - ``propagation`` False: the primary view's visible points keep their fused features and
      every other point gets their (masked) mean; there is no ``geometry`` module.
    - ``relational_alignment`` False: FiLM by the mean of the target's patch tokens instead
      of cross-attention to them, ``c = F_complete (1 + gamma) + beta`` with ``(gamma, beta) =
      alignment.target_proj(mean tokens)`` (then the ``alignment.layers`` as before).

    (The sixth ablation, no flow matching, changes only the training objective; see
    :mod:`godeform.train`.) In JSON the whole ``ablation`` object may be left out (the full
    network; ``to_json`` leaves it out then, so the full network's JSON is unchanged) and
    so may any of its fields (True).
    """

    view_aggregation: bool = True
    multi_view_template: bool = True
    primary_view_selection: bool = True
    primary_view_query: bool = True
    pose_embedding: bool = True
    pose_aware_fusion: bool = True
    propagation: bool = True
    relational_alignment: bool = True

    @property
    def full(self) -> bool:
        """Whether this is the full network (no switch off)."""
        return self == AblationConfig()


@dataclass(frozen=True)
class GODeformConfig:
    """The whole network. ``layer_norm_eps`` is used by every layer norm outside the encoder;
    ``ablation`` switches components off for the ablation study (default: none)."""

    name: str
    encoder: EncoderConfig
    preprocess: PreprocessConfig
    template: TemplateConfig
    stream: StreamConfig
    geometry: GeometryConfig
    propagation: PropagationConfig
    time: TimeConfig
    backbone: BackboneConfig
    layer_norm_eps: float
    ablation: AblationConfig = AblationConfig()
    part_labels: tuple[str, ...] = ()
    """The part-name vocabulary of the template's part-label input (docs/MODEL.md, step
    7b): ``part_embed`` holds one learned row per name after row 0, the "unknown part" row
    that a point of no label or of a name outside this list gets. Empty (the default, and
    every config written before it existed): no part-label input."""

    def to_json(self) -> str:
        """The config as indented JSON (floats written exactly); the ``ablation`` object only
        when some switch is off, ``part_labels`` only when there are some."""
        data = dataclasses.asdict(self)
        if self.ablation.full:
            del data["ablation"]
        if not self.part_labels:
            del data["part_labels"]
        return json.dumps(data, indent=2) + "\n"

    @classmethod
    def from_json(cls, text: str) -> GODeformConfig:
        """Parses and validates JSON written by ``to_json``; strict about fields and types
        (only fields with a default, ``ablation`` and its switches, may be left out)."""
        try:
            data = json.loads(text)
        except json.JSONDecodeError as e:
            raise ValueError(f"config is not valid JSON: {e}") from None
        config = _build(cls, data, "")
        config.validate()
        return config

    def replace(self, **changes) -> GODeformConfig:
        """A copy with top-level fields replaced (``dataclasses.replace``), validated."""
        config = dataclasses.replace(self, **changes)
        config.validate()
        return config

    def validate(self) -> None:
        """Raises ``ValueError`` naming the first field whose value the network cannot use."""
        e, p, t, s, g, b = self.encoder, self.preprocess, self.template, self.stream, self.geometry, self.backbone

        def need(ok: bool, field: str, why: str) -> None:
            if not ok:
                raise ValueError(f"{field}: {why}")

        need(e.kind in ("dinov3", "dinov2"), "encoder.kind", f"expected 'dinov3' or 'dinov2', got {e.kind!r}")
        need(e.image_size > 0 and e.patch_size > 0 and e.image_size % e.patch_size == 0, "encoder.image_size", "must be a positive multiple of encoder.patch_size")
        need(e.num_heads > 0 and e.hidden_size % e.num_heads == 0, "encoder.num_heads", "must divide encoder.hidden_size")
        if e.kind == "dinov3":
            need(e.head_dim % 4 == 0, "encoder.num_heads", "dinov3 needs a head size divisible by 4 (2-D RoPE)")
            need(e.rope_theta > 0, "encoder.rope_theta", "must be positive for dinov3")
            need(e.position_grid == 0, "encoder.position_grid", "must be 0 for dinov3")
        else:
            need(e.num_register_tokens == 0, "encoder.num_register_tokens", "must be 0 for dinov2")
            need(e.rope_theta == 0, "encoder.rope_theta", "must be 0 for dinov2")
            need(e.position_grid > 0, "encoder.position_grid", "must be positive for dinov2")
            need(e.query_bias == e.key_bias == e.value_bias and e.proj_bias and e.mlp_bias, "encoder.key_bias", "dinov2 has one qkv bias flag and always biases its projections and MLP")
        need(p.method in ("dinov3", "dinov2"), "preprocess.method", f"expected 'dinov3' or 'dinov2', got {p.method!r}")
        need(len(p.image_mean) == 3 and len(p.image_std) == 3 and all(v > 0 for v in p.image_std), "preprocess.image_std", "mean and std need 3 values, std positive")
        need(p.rescale_factor > 0, "preprocess.rescale_factor", "must be positive")
        if p.method == "dinov2":
            need(p.shortest_edge >= e.image_size, "preprocess.shortest_edge", "must be at least encoder.image_size")
        else:
            need(p.shortest_edge == 0, "preprocess.shortest_edge", "must be 0 for the dinov3 method")
        need(0 < t.num_visible <= t.num_points, "template.num_visible", "must be between 1 and template.num_points")
        need(t.num_views > 0, "template.num_views", "must be positive")
        need(t.views_appearance in ("parts", "plain"), "template.views_appearance", f"expected 'parts' or 'plain', got {t.views_appearance!r}")
        need(t.depth_tolerance > 0, "template.depth_tolerance", "must be positive")
        need(s.heads > 0 and s.width % s.heads == 0, "stream.heads", "must divide stream.width")
        need(g.heads > 0 and g.width % g.heads == 0, "geometry.heads", "must divide geometry.width")
        need(len(g.pointnet_widths) == 3, "geometry.pointnet_widths", "needs 3 widths")
        need(0 < g.num_groups <= t.num_points and 0 < g.group_size <= min(t.num_points, 32), "geometry.group_size", "groups must fit in the template (and k-NN allows at most 32)")
        need(0 < g.interp_k <= g.num_groups, "geometry.interp_k", "must be between 1 and geometry.num_groups")
        need(self.propagation.tau > 0, "propagation.tau", "must be positive")
        need(self.time.frequency_dim > 0 and self.time.frequency_dim % 2 == 0, "time.frequency_dim", "must be positive and even")
        need(b.grid_size > 0, "backbone.grid_size", "must be positive")
        need(0 < b.serialization_depth <= 16, "backbone.serialization_depth", "must be between 1 and 16 bits")
        need(len(b.orders) > 0 and all(o in SERIALIZATION_ORDERS for o in b.orders), "backbone.orders", f"each must be one of {SERIALIZATION_ORDERS}")
        need(b.pool_stride >= 2 and b.pool_stride & (b.pool_stride - 1) == 0, "backbone.pool_stride", "must be a power of two >= 2")
        need(b.cpe_kernel % 2 == 1, "backbone.cpe_kernel", "must be odd")
        stages = len(b.enc_channels)
        need(stages > 0, "backbone.enc_channels", "needs at least one stage")
        for name in ("enc_depths", "enc_heads", "enc_patch_size"):
            need(len(getattr(b, name)) == stages, f"backbone.{name}", f"needs {stages} values, one per encoder stage")
        for name in ("dec_channels", "dec_depths", "dec_heads", "dec_patch_size"):
            need(len(getattr(b, name)) == stages - 1, f"backbone.{name}", f"needs {stages - 1} values, one per decoder stage")
        for i, (c, h) in enumerate(zip(b.enc_channels + b.dec_channels, b.enc_heads + b.dec_heads)):
            need(h > 0 and c % h == 0, "backbone.enc_heads" if i < stages else "backbone.dec_heads", f"{h} heads do not divide {c} channels")
        need(all(v > 0 for v in b.enc_patch_size + b.dec_patch_size), "backbone.enc_patch_size", "patch sizes must be positive")
        need(self.layer_norm_eps > 0, "layer_norm_eps", "must be positive")
        labels = self.part_labels
        need(all(isinstance(n, str) and n for n in labels), "part_labels", "names must be non-empty strings")
        need(len(set(labels)) == len(labels), "part_labels", "names must be unique")


def from_data(cls, data, path: str = ""):
    """Builds the (frozen) dataclass ``cls`` from parsed JSON ``data``, strictly: unknown
    fields, missing fields without a default and values of the wrong type are a
    ``ValueError`` naming the field (``path`` prefixes the names, e.g. ``"optim."``)."""
    return _build(cls, data, path)


def _build(cls, data, path: str):
    """Builds dataclass ``cls`` from parsed JSON ``data``; ``path`` names the field."""
    where = path or "config"
    if not isinstance(data, dict):
        raise ValueError(f"{where}: expected an object, got {type(data).__name__}")
    hints = typing.get_type_hints(cls)
    fields = dataclasses.fields(cls)
    names = [f.name for f in fields]
    for key in data:
        if key not in names:
            raise ValueError(f"unknown field '{path}{key}'")
    values = {}
    for f in fields:
        field = f"{path}{f.name}"
        if f.name not in data:
            if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
                raise ValueError(f"missing field '{field}'")
            continue
        values[f.name] = _value(hints[f.name], data[f.name], field)
    return cls(**values)


def _value(kind, value, field: str):
    """Checks and converts one JSON value to the field's type."""
    if dataclasses.is_dataclass(kind):
        return _build(kind, value, field + ".")
    if typing.get_origin(kind) is tuple:
        (item, _) = typing.get_args(kind)
        if not isinstance(value, list):
            raise ValueError(f"{field}: expected a list, got {type(value).__name__}")
        return tuple(_value(item, v, f"{field}[{i}]") for i, v in enumerate(value))
    if kind is bool:
        ok = isinstance(value, bool)
    elif kind is int:
        ok = isinstance(value, int) and not isinstance(value, bool)
    elif kind is float:
        ok = isinstance(value, (int, float)) and not isinstance(value, bool)
        value = float(value) if ok else value
    else:
        ok = isinstance(value, kind)
    if not ok:
        raise ValueError(f"{field}: expected {kind.__name__}, got {type(value).__name__} {value!r}")
    return value


def paper() -> GODeformConfig:
    """The paper's sizes: DINOv3 ViT-B/16 at 512 px, N = 1024, M = 512, K = 16, 512-wide
    streams with 8 heads, Point-MAE 12 x 384 / 6 heads with 256-wide point features, and a
    PointTransformerV3 backbone with its default widths and depths (patches of 256 points,
    a 0.02 grid)."""
    config = GODeformConfig(
        name="paper",
        encoder=EncoderConfig(
            kind="dinov3",
            image_size=512,
            patch_size=16,
            hidden_size=768,
            num_layers=12,
            num_heads=12,
            intermediate_size=3072,
            layer_norm_eps=1e-5,
            layerscale_value=1.0,
            num_register_tokens=4,
            rope_theta=100.0,
            position_grid=0,
            query_bias=True,
            key_bias=False,
            value_bias=True,
            proj_bias=True,
            mlp_bias=True,
            mask_token=True,
        ),
        preprocess=PreprocessConfig(method="dinov3", shortest_edge=0, rescale_factor=1 / 255, image_mean=IMAGENET_MEAN, image_std=IMAGENET_STD),
        template=TemplateConfig(num_points=1024, num_views=16, num_visible=512, depth_tolerance=0.01),
        stream=StreamConfig(width=512, heads=8, mlp_ratio=4, aggregation_layers=2, alignment_layers=2, aggregation_residual=False),
        geometry=GeometryConfig(
            num_groups=64,
            group_size=32,
            pointnet_widths=(128, 256, 512),
            width=384,
            depth=12,
            heads=6,
            mlp_ratio=4,
            pos_hidden=128,
            out_dim=256,
            interp_k=3,
            interp_eps=1e-8,
        ),
        propagation=PropagationConfig(tau=0.1),
        time=TimeConfig(frequency_dim=256, max_period=10000.0, scale=1000.0, width=256),
        backbone=BackboneConfig(
            grid_size=0.02,
            serialization_depth=10,
            orders=SERIALIZATION_ORDERS,
            pool_stride=2,
            cpe_kernel=3,
            mlp_ratio=4,
            enc_channels=(32, 64, 128, 256, 512),
            enc_depths=(2, 2, 2, 6, 2),
            enc_heads=(2, 4, 8, 16, 32),
            enc_patch_size=(256, 256, 256, 256, 256),
            dec_channels=(64, 64, 128, 256),
            dec_depths=(2, 2, 2, 2),
            dec_heads=(4, 4, 8, 16),
            dec_patch_size=(256, 256, 256, 256),
            head_hidden=64,
        ),
        layer_norm_eps=1e-5,
    )
    config.validate()
    return config


def tiny() -> GODeformConfig:
    """What two CPU cores can train (the embedded default): a 6 x 192 DINOv3-style ViT on
    128 px images with patches of 8 (256 tokens), K = 8, M = 256, N = 1024, 128-wide
    streams (no self-attention after the alignment's cross-attention: over N tokens it
    would cost more than the rest of a training step), a 4 x 128 geometric encoder and a
    three-stage backbone on a 0.04 grid."""
    base = paper()
    config = base.replace(
        name="tiny",
        encoder=dataclasses.replace(
            base.encoder,
            image_size=128,
            patch_size=8,
            hidden_size=192,
            num_layers=6,
            num_heads=3,
            intermediate_size=768,
            mask_token=False,
        ),
        template=TemplateConfig(num_points=1024, num_views=8, num_visible=256, depth_tolerance=0.02),
        stream=StreamConfig(width=128, heads=4, mlp_ratio=2, aggregation_layers=1, alignment_layers=0),
        geometry=dataclasses.replace(
            base.geometry, pointnet_widths=(32, 64, 128), width=128, depth=4, heads=4, mlp_ratio=2, pos_hidden=64, out_dim=64
        ),
        time=TimeConfig(frequency_dim=64, max_period=10000.0, scale=1000.0, width=64),
        backbone=dataclasses.replace(
            base.backbone,
            grid_size=0.04,
            mlp_ratio=2,
            enc_channels=(32, 64, 128),
            enc_depths=(1, 1, 2),
            enc_heads=(2, 4, 8),
            enc_patch_size=(128, 128, 128),
            dec_channels=(32, 64),
            dec_depths=(1, 1),
            dec_heads=(2, 4),
            dec_patch_size=(128, 128),
            head_hidden=32,
        ),
    )
    return config
