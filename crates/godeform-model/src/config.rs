//! The network's configuration: the JSON written by the Python package's
//! `GODeformConfig.to_json` (`godeform.model.config`), read strictly (an unknown or
//! missing field is an error naming it). Field meanings are documented there.

use serde::Deserialize;

use crate::error::{Error, Result};
use crate::vit::{Family, VitConfig};

/// The image encoder.
#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
#[allow(missing_docs)]
pub struct EncoderConfig {
    pub kind: String,
    pub image_size: usize,
    pub patch_size: usize,
    pub hidden_size: usize,
    pub num_layers: usize,
    pub num_heads: usize,
    pub intermediate_size: usize,
    pub layer_norm_eps: f64,
    pub layerscale_value: f64,
    pub num_register_tokens: usize,
    pub rope_theta: f64,
    pub position_grid: usize,
    pub query_bias: bool,
    pub key_bias: bool,
    pub value_bias: bool,
    pub proj_bias: bool,
    pub mlp_bias: bool,
    pub mask_token: bool,
}

/// Image preparation for the encoder.
#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
#[allow(missing_docs)]
pub struct PreprocessConfig {
    pub method: String,
    pub shortest_edge: usize,
    pub rescale_factor: f64,
    pub image_mean: Vec<f64>,
    pub image_std: Vec<f64>,
}

/// The template side.
#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
#[allow(missing_docs)]
pub struct TemplateConfig {
    pub num_points: usize,
    pub num_views: usize,
    pub num_visible: usize,
    pub depth_tolerance: f64,
    /// How the K template views are coloured: `parts` (part colours, for a template
    /// with part labels) or `plain` (one grey; the views of a network trained on
    /// `random`-appearance data). Configs written before it existed are `parts`.
    #[serde(default = "parts")]
    pub views_appearance: String,
}

fn parts() -> String {
    "parts".to_owned()
}

/// The aggregation and alignment streams.
#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
#[allow(missing_docs)]
pub struct StreamConfig {
    pub width: usize,
    pub heads: usize,
    pub mlp_ratio: usize,
    pub aggregation_layers: usize,
    pub alignment_layers: usize,
    /// Whether the aggregation adds its query q0 once more after its blocks (which carry
    /// it through their own residual): true for the `tiny` preset and the embedded model,
    /// false for the paper's single residual (`paper`). Absent: true.
    #[serde(default = "yes")]
    pub aggregation_residual: bool,
}

/// The default of switches that are on unless a config says otherwise.
fn yes() -> bool {
    true
}

/// The Point-MAE-style geometric encoder.
#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
#[allow(missing_docs)]
pub struct GeometryConfig {
    pub num_groups: usize,
    pub group_size: usize,
    pub pointnet_widths: Vec<usize>,
    pub width: usize,
    pub depth: usize,
    pub heads: usize,
    pub mlp_ratio: usize,
    pub pos_hidden: usize,
    pub out_dim: usize,
    pub interp_k: usize,
    pub interp_eps: f64,
}

/// Geometry-guided propagation.
#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
#[allow(missing_docs)]
pub struct PropagationConfig {
    pub tau: f64,
}

/// The time embedding.
#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
#[allow(missing_docs)]
pub struct TimeConfig {
    pub frequency_dim: usize,
    pub max_period: f64,
    pub scale: f64,
    pub width: usize,
}

/// The PointTransformerV3-style backbone.
#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
#[allow(missing_docs)]
pub struct BackboneConfig {
    pub grid_size: f64,
    pub serialization_depth: u32,
    pub orders: Vec<String>,
    pub pool_stride: i64,
    pub cpe_kernel: usize,
    pub mlp_ratio: usize,
    pub enc_channels: Vec<usize>,
    pub enc_depths: Vec<usize>,
    pub enc_heads: Vec<usize>,
    pub enc_patch_size: Vec<usize>,
    pub dec_channels: Vec<usize>,
    pub dec_depths: Vec<usize>,
    pub dec_heads: Vec<usize>,
    pub dec_patch_size: Vec<usize>,
    pub head_hidden: usize,
}

/// The ablation switches of the Python trainer (all on: the full network). The Rust
/// inference runs the full network only; a config with a switch off is refused
/// (`python -m godeform.train predict` runs the ablations).
#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
#[allow(missing_docs)]
pub struct AblationConfig {
    pub view_aggregation: bool,
    pub multi_view_template: bool,
    pub primary_view_selection: bool,
    pub primary_view_query: bool,
    pub pose_embedding: bool,
    pub pose_aware_fusion: bool,
    pub propagation: bool,
    pub relational_alignment: bool,
}

impl Default for AblationConfig {
    fn default() -> Self {
        AblationConfig {
            view_aggregation: true,
            multi_view_template: true,
            primary_view_selection: true,
            primary_view_query: true,
            pose_embedding: true,
            pose_aware_fusion: true,
            propagation: true,
            relational_alignment: true,
        }
    }
}

/// The whole network.
#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
#[allow(missing_docs)]
pub struct ModelConfig {
    pub name: String,
    pub encoder: EncoderConfig,
    pub preprocess: PreprocessConfig,
    pub template: TemplateConfig,
    pub stream: StreamConfig,
    pub geometry: GeometryConfig,
    pub propagation: PropagationConfig,
    pub time: TimeConfig,
    pub backbone: BackboneConfig,
    pub layer_norm_eps: f64,
    #[serde(default)]
    pub ablation: AblationConfig,
    /// The part-name vocabulary of the template's part-label input (docs/MODEL.md, step
    /// 7b): `part_embed` has a row per name after row 0, the unknown part. Empty (and
    /// absent in configs written before it existed): no part-label input.
    #[serde(default)]
    pub part_labels: Vec<String>,
}

/// The serialization orders the backbone knows.
pub const ORDERS: [&str; 4] = ["z", "z-trans", "hilbert", "hilbert-trans"];

impl ModelConfig {
    /// The `part_embed` row of each part name (`None`: a template without labels, every
    /// point unknown): 1 + the name's index in `part_labels`, 0 for a name outside it.
    pub fn part_rows(&self, names: Option<&[String]>, count: usize) -> Vec<u32> {
        match names {
            None => vec![0; count],
            Some(names) => names
                .iter()
                .map(|n| {
                    self.part_labels
                        .iter()
                        .position(|v| v == n)
                        .map_or(0, |i| i as u32 + 1)
                })
                .collect(),
        }
    }

    /// Parses and validates the JSON of `file`.
    pub fn from_json(text: &str, file: &str) -> Result<ModelConfig> {
        let config: ModelConfig =
            godeform_core::io::parse_json("GODeform config", text).map_err(|e| Error::Weights {
                file: file.to_owned(),
                reason: e.to_string(),
            })?;
        config.validate().map_err(|(field, why)| Error::Weights {
            file: file.to_owned(),
            reason: format!("{field}: {why}"),
        })?;
        Ok(config)
    }

    /// The first field the network cannot use, and why (the checks the Rust forward
    /// pass relies on; the Python side checks the same).
    fn validate(&self) -> std::result::Result<(), (&'static str, String)> {
        let need = |ok: bool, field: &'static str, why: &str| {
            if ok {
                Ok(())
            } else {
                Err((field, why.to_owned()))
            }
        };
        let (e, t, s, g, b) = (
            &self.encoder,
            &self.template,
            &self.stream,
            &self.geometry,
            &self.backbone,
        );
        need(
            self.ablation == AblationConfig::default(),
            "ablation",
            "a switch is off: the Rust inference runs the full network only (run an ablation with python -m godeform.train predict)",
        )?;
        need(
            self.part_labels.iter().all(|n| !n.is_empty())
                && self
                    .part_labels
                    .iter()
                    .collect::<std::collections::BTreeSet<_>>()
                    .len()
                    == self.part_labels.len(),
            "part_labels",
            "names must be non-empty and unique",
        )?;
        need(
            e.kind == "dinov3" || e.kind == "dinov2",
            "encoder.kind",
            "expected dinov3 or dinov2",
        )?;
        need(
            e.patch_size > 0 && e.image_size > 0 && e.image_size.is_multiple_of(e.patch_size),
            "encoder.image_size",
            "must be a positive multiple of encoder.patch_size",
        )?;
        need(
            e.num_heads > 0 && e.hidden_size.is_multiple_of(e.num_heads),
            "encoder.num_heads",
            "must divide encoder.hidden_size",
        )?;
        need(
            0 < t.num_visible && t.num_visible <= t.num_points,
            "template.num_visible",
            "must be between 1 and template.num_points",
        )?;
        need(t.num_views > 0, "template.num_views", "must be positive")?;
        need(
            t.views_appearance == "parts" || t.views_appearance == "plain",
            "template.views_appearance",
            "expected parts or plain",
        )?;
        need(
            s.heads > 0 && s.width.is_multiple_of(s.heads),
            "stream.heads",
            "must divide stream.width",
        )?;
        need(
            g.heads > 0 && g.width.is_multiple_of(g.heads),
            "geometry.heads",
            "must divide geometry.width",
        )?;
        need(
            g.pointnet_widths.len() == 3,
            "geometry.pointnet_widths",
            "needs 3 widths",
        )?;
        need(
            0 < g.num_groups
                && g.num_groups <= t.num_points
                && 0 < g.group_size
                && g.group_size <= t.num_points.min(godeform_gpu::ops::MAX_K),
            "geometry.group_size",
            "groups must fit in the template (k-NN allows at most 32)",
        )?;
        need(
            0 < g.interp_k && g.interp_k <= g.num_groups.min(godeform_gpu::ops::MAX_K),
            "geometry.interp_k",
            "must be between 1 and geometry.num_groups",
        )?;
        need(
            self.propagation.tau > 0.0,
            "propagation.tau",
            "must be positive",
        )?;
        need(
            self.time.frequency_dim > 0 && self.time.frequency_dim.is_multiple_of(2),
            "time.frequency_dim",
            "must be positive and even",
        )?;
        need(b.grid_size > 0.0, "backbone.grid_size", "must be positive")?;
        need(
            0 < b.serialization_depth && b.serialization_depth <= 16,
            "backbone.serialization_depth",
            "must be between 1 and 16 bits",
        )?;
        need(
            !b.orders.is_empty() && b.orders.iter().all(|o| ORDERS.contains(&o.as_str())),
            "backbone.orders",
            "each must be z, z-trans, hilbert or hilbert-trans",
        )?;
        need(
            b.pool_stride >= 2 && (b.pool_stride & (b.pool_stride - 1)) == 0,
            "backbone.pool_stride",
            "must be a power of two >= 2",
        )?;
        need(b.cpe_kernel % 2 == 1, "backbone.cpe_kernel", "must be odd")?;
        let stages = b.enc_channels.len();
        need(
            stages > 0,
            "backbone.enc_channels",
            "needs at least one stage",
        )?;
        need(
            b.enc_depths.len() == stages
                && b.enc_heads.len() == stages
                && b.enc_patch_size.len() == stages,
            "backbone.enc_depths",
            "needs one value per encoder stage",
        )?;
        need(
            b.dec_channels.len() + 1 == stages
                && b.dec_depths.len() + 1 == stages
                && b.dec_heads.len() + 1 == stages
                && b.dec_patch_size.len() + 1 == stages,
            "backbone.dec_channels",
            "needs one value per decoder stage (stages - 1)",
        )?;
        let heads_fit = b
            .enc_channels
            .iter()
            .chain(&b.dec_channels)
            .zip(b.enc_heads.iter().chain(&b.dec_heads))
            .all(|(c, h)| *h > 0 && c.is_multiple_of(*h));
        need(
            heads_fit,
            "backbone.enc_heads",
            "heads must divide their stage's channels",
        )?;
        need(
            b.enc_patch_size
                .iter()
                .chain(&b.dec_patch_size)
                .all(|&p| p > 0),
            "backbone.enc_patch_size",
            "patch sizes must be positive",
        )?;
        need(
            self.layer_norm_eps > 0.0,
            "layer_norm_eps",
            "must be positive",
        )
    }

    /// The encoder's [`VitConfig`].
    pub fn vit(&self) -> VitConfig {
        let e = &self.encoder;
        VitConfig {
            family: if e.kind == "dinov3" {
                Family::Dinov3
            } else {
                Family::Dinov2
            },
            hidden: e.hidden_size,
            layers: e.num_layers,
            heads: e.num_heads,
            intermediate: e.intermediate_size,
            patch: e.patch_size,
            channels: 3,
            eps: e.layer_norm_eps as f32,
            registers: e.num_register_tokens,
            rope_theta: e.rope_theta,
            image_size: e.position_grid * e.patch_size,
            biases: [
                e.query_bias,
                e.key_bias,
                e.value_bias,
                e.proj_bias,
                e.mlp_bias,
            ],
        }
    }
}
