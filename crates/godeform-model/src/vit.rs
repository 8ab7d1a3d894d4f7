//! The image encoder: a ViT that loads Hugging Face `transformers` checkpoints of
//! `DINOv3ViTModel` (model type `dinov3_vit`: register tokens, RoPE on patch tokens
//! only, layer scale, no key bias by default) and `Dinov2Model` (`dinov2`: absolute
//! position embeddings, bicubically interpolated to the image's patch grid), from a
//! directory written by `save_pretrained` (`config.json` + `model.safetensors`).
//! Outputs match `last_hidden_state` (after the final layer norm): the patch tokens
//! and the class token (`pooler_output`), the global token of the paper.

use std::path::Path;

use serde::Deserialize;

use crate::error::{Error, Result};
use crate::layers::{Linear, Norm};
use crate::weights::Weights;
use godeform_gpu::ops::{Activation, Attention, Backend, Matmul};
use godeform_gpu::tensor::Tensor;

/// Which Hugging Face architecture a checkpoint holds.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Family {
    /// `DINOv3ViTModel`.
    Dinov3,
    /// `Dinov2Model`.
    Dinov2,
}

/// The fields of a Hugging Face `config.json` the encoder uses, with the defaults of
/// `DINOv3ViTConfig` / `Dinov2Config` (which `save_pretrained` leaves out).
#[derive(Clone, Debug, Deserialize)]
struct HfConfig {
    model_type: String,
    hidden_size: Option<usize>,
    num_hidden_layers: Option<usize>,
    num_attention_heads: Option<usize>,
    intermediate_size: Option<usize>,
    mlp_ratio: Option<f64>,
    patch_size: Option<usize>,
    image_size: Option<usize>,
    num_channels: Option<usize>,
    layer_norm_eps: Option<f64>,
    hidden_act: Option<String>,
    num_register_tokens: Option<usize>,
    rope_theta: Option<f64>,
    query_bias: Option<bool>,
    key_bias: Option<bool>,
    value_bias: Option<bool>,
    proj_bias: Option<bool>,
    mlp_bias: Option<bool>,
    qkv_bias: Option<bool>,
    use_gated_mlp: Option<bool>,
    use_swiglu_ffn: Option<bool>,
}

/// The encoder's sizes, resolved from a config.
#[derive(Clone, Debug, PartialEq)]
pub struct VitConfig {
    /// Architecture.
    pub family: Family,
    /// Token width D.
    pub hidden: usize,
    /// Transformer blocks.
    pub layers: usize,
    /// Attention heads.
    pub heads: usize,
    /// MLP hidden width.
    pub intermediate: usize,
    /// Patch side in pixels.
    pub patch: usize,
    /// Input channels.
    pub channels: usize,
    /// Layer-norm epsilon.
    pub eps: f32,
    /// Register tokens after the class token (DINOv3).
    pub registers: usize,
    /// RoPE base (DINOv3).
    pub rope_theta: f64,
    /// Training image side (DINOv2: the position-embedding grid is `image_size / patch`).
    pub image_size: usize,
    /// Biases of the query, key, value and output projections, and of the MLP.
    pub biases: [bool; 5],
}

impl VitConfig {
    /// Parses a Hugging Face `config.json`; `file` names it in errors.
    pub fn from_hf_json(text: &str, file: &str) -> Result<VitConfig> {
        let err = |reason: String| Error::Weights {
            file: file.to_owned(),
            reason,
        };
        let c: HfConfig =
            serde_json::from_str(text).map_err(|e| err(format!("not a config: {e}")))?;
        let family = match c.model_type.as_str() {
            "dinov3_vit" => Family::Dinov3,
            "dinov2" => Family::Dinov2,
            other => {
                return Err(err(format!(
                    "model_type {other:?}: expected dinov3_vit or dinov2"
                )));
            }
        };
        let act = c.hidden_act.as_deref().unwrap_or("gelu");
        if act != "gelu" {
            return Err(err(format!(
                "hidden_act {act:?}: only \"gelu\" (erf) is supported"
            )));
        }
        if c.use_gated_mlp == Some(true) || c.use_swiglu_ffn == Some(true) {
            return Err(err("gated (SwiGLU) MLPs are not supported".into()));
        }
        let v3 = family == Family::Dinov3;
        let hidden = c.hidden_size.unwrap_or(if v3 { 384 } else { 768 });
        let heads = c.num_attention_heads.unwrap_or(if v3 { 6 } else { 12 });
        if heads == 0 || !hidden.is_multiple_of(heads) {
            return Err(err(format!(
                "hidden_size {hidden} is not a multiple of num_attention_heads {heads}"
            )));
        }
        let intermediate = if v3 {
            c.intermediate_size.unwrap_or(1536)
        } else {
            (hidden as f64 * c.mlp_ratio.unwrap_or(4.0)) as usize
        };
        let qkv = c.qkv_bias.unwrap_or(true);
        Ok(VitConfig {
            family,
            hidden,
            layers: c.num_hidden_layers.unwrap_or(12),
            heads,
            intermediate,
            patch: c.patch_size.unwrap_or(if v3 { 16 } else { 14 }),
            channels: c.num_channels.unwrap_or(3),
            eps: c.layer_norm_eps.unwrap_or(if v3 { 1e-5 } else { 1e-6 }) as f32,
            registers: if v3 {
                c.num_register_tokens.unwrap_or(0)
            } else {
                0
            },
            rope_theta: c.rope_theta.unwrap_or(100.0),
            image_size: c.image_size.unwrap_or(224),
            biases: if v3 {
                [
                    c.query_bias.unwrap_or(true),
                    c.key_bias.unwrap_or(false),
                    c.value_bias.unwrap_or(true),
                    c.proj_bias.unwrap_or(true),
                    c.mlp_bias.unwrap_or(true),
                ]
            } else {
                [qkv, qkv, qkv, true, true]
            },
        })
    }

    /// Tokens before the patch tokens: the class token and the registers.
    pub fn prefix(&self) -> usize {
        1 + self.registers
    }
}

struct Block {
    norm1: Norm,
    q: Linear,
    k: Linear,
    v: Linear,
    /// The output projection with layer scale 1 folded in.
    o: Linear,
    norm2: Norm,
    up: Linear,
    /// The MLP's down projection with layer scale 2 folded in.
    down: Linear,
}

/// A loaded encoder on one backend.
pub struct Vit {
    /// Its sizes.
    pub config: VitConfig,
    backend: std::sync::Arc<dyn Backend>,
    cls: Vec<f32>,
    registers: Vec<f32>,
    /// DINOv2: `(grid side, [grid^2 + 1, D] embeddings)`.
    positions: Option<(usize, Vec<f32>)>,
    patch_weight: Tensor,
    patch_bias: Tensor,
    blocks: Vec<Block>,
    norm: Norm,
}

/// What the encoder gives for a batch of images.
pub struct VitOutput {
    /// Patch tokens `[B, h * w, D]`, row-major over the patch grid.
    pub patches: Tensor,
    /// The class token `[B, D]`.
    pub global: Tensor,
    /// The patch grid `(h, w)`.
    pub grid: (usize, usize),
}

fn check_bias(w: &mut Weights, key: &str, present: bool, n: usize) -> Result<Option<Vec<f32>>> {
    if present {
        w.take(key, &[n]).map(Some)
    } else {
        Ok(None)
    }
}

impl Vit {
    /// Loads `dir/config.json` and the weights of `dir` ([`Weights::read_pretrained`]:
    /// `model.safetensors` or sharded) onto `backend`. A file in place of the folder is
    /// an error that says a folder is expected.
    pub fn from_pretrained(dir: &Path, backend: std::sync::Arc<dyn Backend>) -> Result<Vit> {
        if dir.is_file() {
            return Err(Error::Weights {
                file: dir.display().to_string(),
                reason: "is a file; an image encoder checkpoint is a Hugging Face folder \
                         (config.json with model.safetensors or its shards): give its folder"
                    .into(),
            });
        }
        let config_path = dir.join("config.json");
        let text = std::fs::read_to_string(&config_path).map_err(|error| Error::Read {
            file: config_path.display().to_string(),
            error,
        })?;
        let config = VitConfig::from_hf_json(&text, &config_path.display().to_string())?;
        let mut weights = Weights::read_pretrained(dir)?;
        Vit::load(config, &mut weights, backend)
    }

    /// Builds the encoder of `config` from `weights` (Hugging Face key names).
    pub fn load(
        config: VitConfig,
        w: &mut Weights,
        backend: std::sync::Arc<dyn Backend>,
    ) -> Result<Vit> {
        let b = backend.as_ref();
        let (d, ff) = (config.hidden, config.intermediate);
        let v3 = config.family == Family::Dinov3;
        let (emb, layer, final_norm) = if v3 {
            ("embeddings", "layer", "norm")
        } else {
            ("embeddings", "encoder.layer", "layernorm")
        };
        let up = |w: &mut Weights, key: &str, shape: &[usize]| -> Result<Tensor> {
            let values = w.take(key, shape)?;
            Ok(b.upload(&values, shape)?)
        };
        let norm = |w: &mut Weights, prefix: &str| -> Result<Norm> {
            Ok(Norm::new(
                up(w, &format!("{prefix}.weight"), &[d])?,
                up(w, &format!("{prefix}.bias"), &[d])?,
                config.eps,
            ))
        };
        // A linear layer, optionally with its output scaled per channel (layer scale).
        let linear = |w: &mut Weights,
                      prefix: &str,
                      out: usize,
                      inp: usize,
                      bias: bool,
                      scale: Option<&[f32]>|
         -> Result<Linear> {
            let mut weight = w.take(&format!("{prefix}.weight"), &[out, inp])?;
            let mut bias = check_bias(w, &format!("{prefix}.bias"), bias, out)?;
            if let Some(s) = scale {
                for (row, &si) in weight.chunks_exact_mut(inp).zip(s) {
                    row.iter_mut().for_each(|x| *x *= si);
                }
                if let Some(bv) = bias.as_mut() {
                    bv.iter_mut().zip(s).for_each(|(x, &si)| *x *= si);
                }
            }
            Ok(Linear::new(
                b.upload(&weight, &[out, inp])?,
                bias.map(|v| b.upload(&v, &[out])).transpose()?,
            ))
        };
        let [qb, kb, vb, ob, mb] = config.biases;
        let mut blocks = Vec::with_capacity(config.layers);
        for i in 0..config.layers {
            let p = format!("{layer}.{i}");
            let ls1 = w.take(&format!("{p}.layer_scale1.lambda1"), &[d])?;
            let ls2 = w.take(&format!("{p}.layer_scale2.lambda1"), &[d])?;
            let (q, k, v, o) = if v3 {
                (
                    format!("{p}.attention.q_proj"),
                    format!("{p}.attention.k_proj"),
                    format!("{p}.attention.v_proj"),
                    format!("{p}.attention.o_proj"),
                )
            } else {
                (
                    format!("{p}.attention.attention.query"),
                    format!("{p}.attention.attention.key"),
                    format!("{p}.attention.attention.value"),
                    format!("{p}.attention.output.dense"),
                )
            };
            let (fc1, fc2) = if v3 {
                (format!("{p}.mlp.up_proj"), format!("{p}.mlp.down_proj"))
            } else {
                (format!("{p}.mlp.fc1"), format!("{p}.mlp.fc2"))
            };
            blocks.push(Block {
                norm1: norm(w, &format!("{p}.norm1"))?,
                q: linear(w, &q, d, d, qb, None)?,
                k: linear(w, &k, d, d, kb, None)?,
                v: linear(w, &v, d, d, vb, None)?,
                o: linear(w, &o, d, d, ob, Some(&ls1))?,
                norm2: norm(w, &format!("{p}.norm2"))?,
                up: linear(w, &fc1, ff, d, mb, None)?,
                down: linear(w, &fc2, d, ff, mb, Some(&ls2))?,
            });
        }
        let patch_key = if v3 {
            format!("{emb}.patch_embeddings")
        } else {
            format!("{emb}.patch_embeddings.projection")
        };
        let (c, ps) = (config.channels, config.patch);
        let patch_weight =
            up(w, &format!("{patch_key}.weight"), &[d, c, ps, ps])?.reshape(&[d, c * ps * ps])?;
        let patch_bias = up(w, &format!("{patch_key}.bias"), &[d])?;
        let cls = w.take(&format!("{emb}.cls_token"), &[1, 1, d])?;
        let registers = if config.registers > 0 {
            w.take(&format!("{emb}.register_tokens"), &[1, config.registers, d])?
        } else {
            Vec::new()
        };
        let positions = if v3 {
            None
        } else {
            let side = config.image_size / ps;
            Some((
                side,
                w.take(
                    &format!("{emb}.position_embeddings"),
                    &[1, side * side + 1, d],
                )?,
            ))
        };
        let norm = norm(w, final_norm)?;
        Ok(Vit {
            config,
            backend,
            cls,
            registers,
            positions,
            patch_weight,
            patch_bias,
            blocks,
            norm,
        })
    }

    /// The RoPE tables of DINOv3 for an `h x w` patch grid: `[h w, head_dim]` cos and sin.
    fn rope_tables(&self, h: usize, w: usize) -> Result<(Tensor, Tensor)> {
        let dh = self.config.hidden / self.config.heads;
        let quarter = dh / 4;
        // inv_freq = 1 / theta^(4 i / dh) for i < dh / 4 (f32, as transformers does).
        let inv: Vec<f32> = (0..quarter)
            .map(|i| 1.0 / (self.config.rope_theta as f32).powf(4.0 * i as f32 / dh as f32))
            .collect();
        let (mut cos, mut sin) = (
            Vec::with_capacity(h * w * dh),
            Vec::with_capacity(h * w * dh),
        );
        for y in 0..h {
            for x in 0..w {
                let cy = 2.0 * ((y as f32 + 0.5) / h as f32) - 1.0;
                let cx = 2.0 * ((x as f32 + 0.5) / w as f32) - 1.0;
                // Angles (y freqs, x freqs), tiled twice.
                let angles: Vec<f32> = [cy, cx]
                    .iter()
                    .flat_map(|&c| inv.iter().map(move |&f| 2.0 * std::f32::consts::PI * c * f))
                    .collect();
                for _ in 0..2 {
                    cos.extend(angles.iter().map(|a| a.cos()));
                    sin.extend(angles.iter().map(|a| a.sin()));
                }
            }
        }
        let b = self.backend.as_ref();
        Ok((b.upload(&cos, &[h * w, dh])?, b.upload(&sin, &[h * w, dh])?))
    }

    /// Encodes normalised images `[B, C, H, W]` (H and W multiples of the patch size).
    pub fn forward(&self, images: &Tensor) -> Result<VitOutput> {
        godeform_gpu::on_pool(|| {
            let b = self.backend.as_ref();
            let cfg = &self.config;
            let &[batch, c, hh, ww] = images.shape() else {
                return Err(Error::input(
                    "vit",
                    format!("images must be [B, C, H, W], got {:?}", images.shape()),
                ));
            };
            if c != cfg.channels
                || !hh.is_multiple_of(cfg.patch)
                || !ww.is_multiple_of(cfg.patch)
                || hh == 0
                || ww == 0
            {
                return Err(Error::input(
                    "vit",
                    format!(
                        "images {:?}: expected {} channels and sides that are positive multiples of {}",
                        images.shape(),
                        cfg.channels,
                        cfg.patch
                    ),
                ));
            }
            let (gh, gw) = (hh / cfg.patch, ww / cfg.patch);
            let np = gh * gw;
            let d = cfg.hidden;
            let patches = b.patchify(images, cfg.patch)?;
            let embedded = b.matmul(
                &patches,
                &self.patch_weight,
                Some(&self.patch_bias),
                Matmul {
                    trans_b: true,
                    ..Matmul::default()
                },
            )?;
            // The sequence [class, registers, patches] (+ positions for DINOv2), built on
            // the backend (no readback): each image's tokens as one row of tokens x d
            // values, the class token and registers repeated for every image.
            let prefix = cfg.prefix();
            let tokens = prefix + np;
            let once = vec![0u32; batch];
            let leading: Vec<f32> = self.cls.iter().chain(&self.registers).copied().collect();
            let leading = b.gather_rows(&b.upload(&leading, &[1, prefix * d])?, &once)?;
            let mut x = b.concat(&[&leading, &embedded.reshape(&[batch, np * d])?])?;
            if let Some((side, table)) = &self.positions {
                let positions = interpolate_positions(table, *side, gh, gw, d);
                let positions = b.upload(&positions, &[1, tokens * d])?;
                x = b.add(&x, &b.gather_rows(&positions, &once)?)?;
            }
            let mut x = x.reshape(&[batch, tokens, d])?;
            let rope = match cfg.family {
                Family::Dinov3 => Some(self.rope_tables(gh, gw)?),
                Family::Dinov2 => None,
            };
            let spec = Attention {
                heads: cfg.heads,
                scale: None,
            };
            for block in &self.blocks {
                let n1 = block.norm1.apply(b, &x)?;
                let mut q = block.q.apply(b, &n1, Activation::None)?;
                let mut k = block.k.apply(b, &n1, Activation::None)?;
                let v = block.v.apply(b, &n1, Activation::None)?;
                if let Some((cos, sin)) = &rope {
                    q = b.rope(&q, cos, sin, cfg.heads, prefix)?;
                    k = b.rope(&k, cos, sin, cfg.heads, prefix)?;
                }
                let a = b.attention(&q, &k, &v, None, spec)?;
                x = b.add(&x, &block.o.apply(b, &a, Activation::None)?)?;
                let n2 = block.norm2.apply(b, &x)?;
                let hidden = block.up.apply(b, &n2, Activation::Gelu)?;
                x = b.add(&x, &block.down.apply(b, &hidden, Activation::None)?)?;
            }
            let x = self.norm.apply(b, &x)?;
            let rows = |offset: usize, count: usize| -> Vec<u32> {
                (0..batch)
                    .flat_map(|i| (0..count).map(move |t| (i * tokens + offset + t) as u32))
                    .collect()
            };
            let flat = x.reshape(&[batch * tokens, d])?;
            Ok(VitOutput {
                patches: b
                    .gather_rows(&flat, &rows(prefix, np))?
                    .reshape(&[batch, np, d])?,
                global: b.gather_rows(&flat, &rows(0, 1))?,
                grid: (gh, gw),
            })
        })
    }
}

/// PyTorch's cubic convolution weights (A = -0.75) for fractional offset `t`.
fn cubic_weights(t: f32) -> [f32; 4] {
    const A: f32 = -0.75;
    let c1 = |x: f32| ((A + 2.0) * x - (A + 3.0)) * x * x + 1.0;
    let c2 = |x: f32| ((A * x - 5.0 * A) * x + 8.0 * A) * x - 4.0 * A;
    [c2(t + 1.0), c1(t), c1(1.0 - t), c2(2.0 - t)]
}

/// DINOv2's position embeddings `[side^2 + 1, D]` for an `h x w` patch grid: the class
/// position unchanged, the patch positions resized like `F.interpolate(mode="bicubic",
/// align_corners=False)` (source `(i + 0.5) * in / out - 0.5`, borders clamped).
fn interpolate_positions(table: &[f32], side: usize, h: usize, w: usize, d: usize) -> Vec<f32> {
    let mut out = Vec::with_capacity((h * w + 1) * d);
    out.extend_from_slice(&table[..d]);
    let grid = &table[d..];
    let taps = |out_len: usize, i: usize| -> ([usize; 4], [f32; 4]) {
        let scale = side as f32 / out_len as f32;
        let real = scale * (i as f32 + 0.5) - 0.5;
        let base = real.floor();
        let idx = [-1i64, 0, 1, 2].map(|o| (base as i64 + o).clamp(0, side as i64 - 1) as usize);
        (idx, cubic_weights(real - base))
    };
    for y in 0..h {
        let (ys, wy) = taps(h, y);
        for x in 0..w {
            let (xs, wx) = taps(w, x);
            for c in 0..d {
                let mut acc = 0.0f32;
                for (r, &yy) in ys.iter().enumerate() {
                    let mut row = 0.0f32;
                    for (q, &xx) in xs.iter().enumerate() {
                        row += wx[q] * grid[(yy * side + xx) * d + c];
                    }
                    acc += wy[r] * row;
                }
                out.push(acc);
            }
        }
    }
    out
}
