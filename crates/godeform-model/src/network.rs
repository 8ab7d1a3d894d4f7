//! The GODeform network (docs/MODEL.md) as in `godeform.model.network`: template
//! preparation (step 2), the condition (steps 3 to 8) and the flow's velocity (steps 9
//! and 10), from the files `godeform.model.save` writes (safetensors + JSON config).

use std::path::Path;
use std::sync::Arc;

use godeform_core::Vec3;

use crate::backbone::Backbone;
use crate::config::ModelConfig;
use crate::error::{Error, Result};
use crate::geometry::GeometryEncoder;
use crate::layers::{Block, Linear, Loader};
use crate::vit::Vit;
use crate::weights::Weights;
use godeform_gpu::ops::{Activation, Backend};
use godeform_gpu::profile::Profiler;
use godeform_gpu::tensor::Tensor;

/// The K rendered views of one template, at the encoder's input size S.
pub struct TemplateViews {
    /// `[K, 3, S, S]` encoder inputs (preprocessed).
    pub pixels: Tensor,
    /// `fx, fy, cx, cy` per view, pixels of the S x S image.
    pub intrinsics: Vec<[f32; 4]>,
    /// `world_from_camera` per view, row-major 4x4.
    pub world_from_camera: Vec<[[f32; 4]; 4]>,
    /// `K x S x S` camera-z depth maps, 0 where nothing was drawn.
    pub depth: Vec<f32>,
}

/// What a deformation needs from a template (host memory, cacheable).
#[derive(Clone, Debug, PartialEq)]
pub struct PreparedTemplate {
    /// The N template points S.
    pub points: Vec<Vec3>,
    /// The template file's point of each of `points` ([`crate::Template::source_index`]:
    /// `0..N` unless farthest point sampling kept N of more).
    pub source_index: Vec<u32>,
    /// The K views' cameras E^k.
    pub world_from_camera: Vec<[[f32; 4]; 4]>,
    /// `K x D` global tokens of the views.
    pub global_tokens: Vec<f32>,
    /// `K x M` template indices of the selected visible points (0 where padded).
    pub visible_index: Vec<u32>,
    /// `K x M`, false for padding.
    pub visible_mask: Vec<bool>,
    /// `K x M x D` lifted patch features (0 where padded).
    pub visible_features: Vec<f32>,
    /// `N x G` point features of the geometric encoder (step 6; G is the config's
    /// `geometry.out_dim`), which depend on the points alone. `None` for a template
    /// assembled elsewhere (from Python arrays, say): [`GoDeform::condition`] then
    /// computes them on every call.
    pub geometry: Option<Vec<f32>>,
    /// The `part_embed` row of each of the N points ([`ModelConfig::part_rows`]: 0 for
    /// an unknown part), for a network with `part_labels`; `None`: every point unknown.
    pub parts: Option<Vec<u32>>,
}

/// The network on one backend.
pub struct GoDeform {
    /// Its configuration.
    pub config: ModelConfig,
    /// The weights file's digest ([`Weights::digest`]).
    pub digest: String,
    /// The weights file's metadata.
    pub metadata: std::collections::BTreeMap<String, String>,
    profiler: Option<Arc<Profiler>>,
    backend: Arc<dyn Backend>,
    /// The image encoder.
    pub encoder: Vit,
    pose_embed: Linear,
    aggregation: Aggregation,
    geometry: GeometryEncoder,
    /// `[V + 1, width]` part-label embedding (step 7b), with `part_labels` only.
    part_embed: Option<Tensor>,
    alignment: Alignment,
    time_embed: TimeEmbedding,
    backbone: Backbone,
}

/// A projection into the stream, a cross-attention block and self-attention blocks:
/// the shape of both [`Aggregation`] and [`Alignment`].
struct Stream {
    proj: Linear,
    cross: Block,
    layers: Vec<Block>,
}

impl Stream {
    /// The `cross` block from `x` to `context` (keys masked by `context_mask`), then the
    /// self-attention `layers` (keys masked by `self_mask`).
    fn attend(
        &self,
        b: &dyn Backend,
        x: &Tensor,
        context: &Tensor,
        context_mask: Option<&Tensor>,
        self_mask: Option<&Tensor>,
    ) -> Result<Tensor> {
        let mut x = self.cross.apply(b, x, Some(context), context_mask)?;
        for layer in &self.layers {
            x = layer.apply(b, &x, None, self_mask)?;
        }
        Ok(x)
    }
}

/// View-adaptive aggregation (step 5), as `godeform.model.network.Aggregation`:
/// `q0 = in_proj(queries)`, the `cross` block to `in_proj(keys)` (padded keys masked),
/// then the self-attention `layers` over the primary view's tokens; `F_partial =
/// F_fused + q0`, the blocks' own residual carrying q0 once, plus q0 again when
/// `residual` (the config's `stream.aggregation_residual`).
struct Aggregation {
    stream: Stream,
    residual: bool,
}

impl Aggregation {
    /// `queries` `[B, M, D]`, `keys` `[B, K M, D]`, masks `[B, K M]` and `[B, M]`.
    fn apply(
        &self,
        b: &dyn Backend,
        queries: &Tensor,
        keys: &Tensor,
        key_mask: &Tensor,
        query_mask: &Tensor,
    ) -> Result<Tensor> {
        let q0 = self.stream.proj.apply(b, queries, Activation::None)?;
        let kv = self.stream.proj.apply(b, keys, Activation::None)?;
        let x = self
            .stream
            .attend(b, &q0, &kv, Some(key_mask), Some(query_mask))?;
        Ok(if self.residual { b.add(&x, &q0)? } else { x })
    }
}

/// Semantic alignment (step 8), as `godeform.model.network.Alignment`: the `cross` block
/// from F_complete to `target_proj` of the target's patch tokens, then the
/// self-attention `layers`: the condition c.
struct Alignment(Stream);

impl Alignment {
    /// `f_complete` `[B, N, width]`, `target_tokens` `[B, T, D]` -> `[B, N, width]`.
    fn apply(
        &self,
        b: &dyn Backend,
        f_complete: &Tensor,
        target_tokens: &Tensor,
    ) -> Result<Tensor> {
        let target = self.0.proj.apply(b, target_tokens, Activation::None)?;
        self.0.attend(b, f_complete, &target, None, None)
    }
}

/// The flow time's embedding, as `godeform.model.network.TimeEmbedding`:
/// `fc2(silu(fc1([cos(a), sin(a)])))` with `a_m = (t * scale) f_m`, `f_m =
/// exp(-ln(max_period) m / half)` for `m < half = frequency_dim / 2` (float32).
struct TimeEmbedding {
    fc1: Linear,
    fc2: Linear,
    config: crate::config::TimeConfig,
}

impl TimeEmbedding {
    /// The embeddings `[B, width]` of times `t` (one per cloud).
    fn apply(&self, b: &dyn Backend, t: &[f32]) -> Result<Tensor> {
        let cfg = &self.config;
        let half = cfg.frequency_dim / 2;
        let freq: Vec<f32> = (0..half)
            .map(|m| (-(cfg.max_period.ln() as f32) * m as f32 / half as f32).exp())
            .collect();
        let mut emb = Vec::with_capacity(t.len() * cfg.frequency_dim);
        for &ti in t {
            let a: Vec<f32> = freq.iter().map(|f| ti * cfg.scale as f32 * f).collect();
            emb.extend(a.iter().map(|v| v.cos()));
            emb.extend(a.iter().map(|v| v.sin()));
        }
        let emb = b.upload(&emb, &[t.len(), cfg.frequency_dim])?;
        let h = self.fc1.apply(b, &emb, Activation::Silu)?;
        self.fc2.apply(b, &h, Activation::None)
    }
}

/// `x / max(|x|, 1e-12)` (PyTorch's `F.normalize`).
fn normalized(x: &[f32]) -> Vec<f32> {
    let norm = x.iter().map(|v| v * v).sum::<f32>().sqrt().max(1e-12);
    x.iter().map(|v| v / norm).collect()
}

/// The cosine similarity of global tokens as the network compares them (both
/// normalised as `F.normalize` does, then the dot product): primary-view selection and
/// template retrieval.
pub fn cosine_similarity(a: &[f32], b: &[f32]) -> f32 {
    normalized(a)
        .iter()
        .zip(&normalized(b))
        .map(|(x, y)| x * y)
        .sum()
}

/// `[P^k]` rows 0..3 flattened: `P^k = (E^{k*})^-1 E^k` with the rigid inverse.
fn relative_pose(primary: &[[f32; 4]; 4], e: &[[f32; 4]; 4]) -> [f32; 12] {
    let mut inv = [[0f32; 4]; 4];
    for i in 0..3 {
        for j in 0..3 {
            inv[i][j] = primary[j][i];
        }
        inv[i][3] = -(0..3).map(|j| primary[j][i] * primary[j][3]).sum::<f32>();
    }
    inv[3][3] = 1.0;
    let mut out = [0f32; 12];
    for i in 0..3 {
        for j in 0..4 {
            out[i * 4 + j] = (0..4).map(|m| inv[i][m] * e[m][j]).sum();
        }
    }
    out
}

/// `safetensors` bytes with their JSON header's keys in sorted order, so that the same
/// tensors and metadata give the same file (the writer takes its metadata as a
/// `HashMap`, whose order changes from run to run). Same keys, same length: the header
/// is rewritten in place, its padding kept.
fn sorted_header(mut bytes: Vec<u8>) -> Result<Vec<u8>> {
    let bad = |why: &str| Error::input("template cache", why.to_owned());
    let head: [u8; 8] = bytes
        .get(..8)
        .and_then(|b| b.try_into().ok())
        .ok_or_else(|| bad("no header"))?;
    let n = usize::try_from(u64::from_le_bytes(head)).map_err(|_| bad("header too long"))?;
    let header = bytes
        .get(8..8 + n)
        .ok_or_else(|| bad("header past the end"))?;
    let text = std::str::from_utf8(header).map_err(|_| bad("header not UTF-8"))?;
    let value: serde_json::Value =
        serde_json::from_str(text.trim_end()).map_err(|e| bad(&e.to_string()))?;
    let mut sorted = serde_json::to_vec(&value).map_err(|e| bad(&e.to_string()))?;
    if sorted.len() > n {
        return Err(bad("sorted header longer than the original"));
    }
    sorted.resize(n, b' ');
    bytes[8..8 + n].copy_from_slice(&sorted);
    Ok(bytes)
}

impl GoDeform {
    /// Loads `weights` (safetensors) and `config` (JSON).
    pub fn load(weights: &Path, config: &Path, backend: Arc<dyn Backend>) -> Result<GoDeform> {
        GoDeform::load_with_encoder(weights, config, None, backend)
    }

    /// Like [`GoDeform::load`], with the image encoder taken from a Hugging Face
    /// checkpoint folder (`config.json` + `model.safetensors` of a `DINOv3ViTModel` or
    /// `Dinov2Model`) instead of the network's `encoder.*` tensors; its architecture and
    /// sizes must be those of the network's config.
    pub fn load_with_encoder(
        weights: &Path,
        config: &Path,
        encoder: Option<&Path>,
        backend: Arc<dyn Backend>,
    ) -> Result<GoDeform> {
        let mut w = Weights::read(weights)?;
        let file = config.display().to_string();
        let text = std::fs::read_to_string(config).map_err(|error| Error::Read {
            file: file.clone(),
            error,
        })?;
        let config = ModelConfig::from_json(&text, &file)?;
        let external = match encoder {
            Some(dir) => {
                let vit = Vit::from_pretrained(dir, backend.clone())?;
                let want = config.vit();
                let got = &vit.config;
                let fits = got.family == want.family
                    && got.hidden == want.hidden
                    && got.layers == want.layers
                    && got.heads == want.heads
                    && got.patch == want.patch
                    && got.registers == want.registers;
                if !fits {
                    return Err(Error::Weights {
                        file: dir.display().to_string(),
                        reason: format!(
                            "this encoder ({:?}, {} wide, {} layers, {} heads, patch {}, {} registers) is not the network's ({:?}, {} wide, {} layers, {} heads, patch {}, {} registers): the network reads the features of the encoder it was trained on, so train one on this encoder first (docs/TRAINING.md, \"Training on a Hugging Face encoder\": `python -m godeform.train run DATA RUN --set encoder_weights=...`) and pass its weights with --weights",
                            got.family,
                            got.hidden,
                            got.layers,
                            got.heads,
                            got.patch,
                            got.registers,
                            want.family,
                            want.hidden,
                            want.layers,
                            want.heads,
                            want.patch,
                            want.registers
                        ),
                    });
                }
                Some(vit)
            }
            None => None,
        };
        let model = GoDeform::build(config, &mut w, external, backend)?;
        let unused = w.unused();
        if let Some(key) = unused.iter().find(|k| {
            **k != "encoder.embeddings.mask_token"
                && !(encoder.is_some() && k.starts_with("encoder."))
        }) {
            return Err(Error::Weights {
                file: w.file().to_owned(),
                reason: format!("unexpected tensor {key}: the config does not use it"),
            });
        }
        Ok(model)
    }

    /// The network of `config` with [`Weights::synthetic`] random weights (benchmarks).
    pub fn synthetic(
        config: ModelConfig,
        seed: u64,
        backend: Arc<dyn Backend>,
    ) -> Result<GoDeform> {
        GoDeform::build(config, &mut Weights::synthetic(seed), None, backend)
    }

    /// Builds the network of `config` from `w`, with `encoder` when given (else the
    /// `encoder.*` tensors of `w`).
    fn build(
        config: ModelConfig,
        w: &mut Weights,
        encoder: Option<Vit>,
        backend: Arc<dyn Backend>,
    ) -> Result<GoDeform> {
        let encoder = match encoder {
            Some(e) => e,
            None => w.scoped("encoder.", |w| Vit::load(config.vit(), w, backend.clone()))?,
        };
        let b = backend.as_ref();
        let mut l = Loader {
            weights: w,
            backend: b,
        };
        let (d, s, eps) = (
            config.encoder.hidden_size,
            &config.stream,
            config.layer_norm_eps,
        );
        let stream = |l: &mut Loader<'_>, p: &str, proj: &str, layers: usize| -> Result<Stream> {
            Ok(Stream {
                proj: l.linear(&format!("{p}.{proj}"), d, s.width)?,
                cross: l.block(
                    &format!("{p}.cross"),
                    s.width,
                    s.heads,
                    s.mlp_ratio,
                    eps,
                    Some(s.width),
                )?,
                layers: (0..layers)
                    .map(|i| {
                        l.block(
                            &format!("{p}.layers.{i}"),
                            s.width,
                            s.heads,
                            s.mlp_ratio,
                            eps,
                            None,
                        )
                    })
                    .collect::<Result<_>>()?,
            })
        };
        let t = &config.time;
        let model = GoDeform {
            pose_embed: l.linear("pose_embed", 12, d)?,
            aggregation: Aggregation {
                stream: stream(&mut l, "aggregation", "in_proj", s.aggregation_layers)?,
                residual: s.aggregation_residual,
            },
            geometry: GeometryEncoder::load(&mut l, &config.geometry, eps)?,
            part_embed: match config.part_labels.len() {
                0 => None,
                v => Some(l.tensor("part_embed.weight", &[v + 1, s.width])?),
            },
            alignment: Alignment(stream(
                &mut l,
                "alignment",
                "target_proj",
                s.alignment_layers,
            )?),
            time_embed: TimeEmbedding {
                fc1: l.linear("time_embed.fc1", t.frequency_dim, t.width)?,
                fc2: l.linear("time_embed.fc2", t.width, t.width)?,
                config: t.clone(),
            },
            backbone: Backbone::load(&mut l, &config.backbone, 3 + s.width + t.width, eps)?,
            encoder,
            config,
            backend,
            digest: w.digest.clone(),
            metadata: w.metadata.clone(),
            profiler: None,
        };
        Ok(model)
    }

    /// The backend it runs on.
    pub fn backend(&self) -> &dyn Backend {
        self.backend.as_ref()
    }

    /// The backend, shared (for other networks to run beside this one).
    pub fn shared_backend(&self) -> Arc<dyn Backend> {
        Arc::clone(&self.backend)
    }

    /// Times the stages of later calls with `profiler` (whose counting backend must be
    /// the one the network was loaded on).
    pub fn set_profiler(&mut self, profiler: Arc<Profiler>) {
        self.profiler = Some(profiler);
    }

    /// Ends the current profiling stage (a no-op without a profiler).
    pub fn mark(&self, stage: &str) -> Result<()> {
        match &self.profiler {
            Some(p) => Ok(p.mark(stage)?),
            None => Ok(()),
        }
    }

    /// Step 2 for one template: encodes its views, keeps M visible points per view (in
    /// front, inside the image, on a drawn pixel and within the depth tolerance of it;
    /// all in index order when at most M, else farthest point sampling among them from
    /// the first) and lifts their features bilinearly from the patch grid.
    pub fn prepare_template(
        &self,
        points: &[Vec3],
        views: &TemplateViews,
    ) -> Result<PreparedTemplate> {
        godeform_gpu::on_pool(|| {
            let b = self.backend();
            let c = &self.config;
            let (k, s, m) = (
                c.template.num_views,
                c.encoder.image_size,
                c.template.num_visible,
            );
            let patch = c.encoder.patch_size;
            let bad = |what: &str, why: String| {
                Err(Error::input("prepare_template", format!("{what}: {why}")))
            };
            if points.len() != c.template.num_points {
                return bad(
                    "points",
                    format!(
                        "{} points, the config wants {}",
                        points.len(),
                        c.template.num_points
                    ),
                );
            }
            if views.pixels.shape() != [k, 3, s, s]
                || views.intrinsics.len() != k
                || views.world_from_camera.len() != k
                || views.depth.len() != k * s * s
            {
                return bad(
                    "views",
                    format!(
                        "need {k} views of {s} x {s} pixels (images {:?})",
                        views.pixels.shape()
                    ),
                );
            }
            if let Some(i) = points.iter().position(|p| !p.is_finite()) {
                return bad("points", format!("point {i} is not finite"));
            }
            let out = self.encoder.forward(&views.pixels)?;
            let tol = c.template.depth_tolerance as f32;
            let (mut index, mut mask, mut uv) = (
                Vec::with_capacity(k * m),
                Vec::with_capacity(k * m),
                Vec::with_capacity(k * m * 2),
            );
            for v in 0..k {
                let e = &views.world_from_camera[v];
                let [fx, fy, cx, cy] = views.intrinsics[v];
                let depth = &views.depth[v * s * s..(v + 1) * s * s];
                let projected: Vec<(f32, f32, bool)> = points
                    .iter()
                    .map(|p| {
                        let d = [p.x - e[0][3], p.y - e[1][3], p.z - e[2][3]];
                        let cam =
                            [0, 1, 2].map(|i| (d[0] * e[0][i] + d[1] * e[1][i]) + d[2] * e[2][i]);
                        let z = cam[2];
                        let (u, vv) = (fx * (cam[0] / z) + cx, fy * (cam[1] / z) + cy);
                        let inside =
                            z > 0.0 && u >= 0.0 && u < s as f32 && vv >= 0.0 && vv < s as f32;
                        let col = (u.floor() as i64).clamp(0, s as i64 - 1) as usize;
                        let row = (vv.floor() as i64).clamp(0, s as i64 - 1) as usize;
                        let dz = depth[row * s + col];
                        (u, vv, inside && dz > 0.0 && (z - dz).abs() <= tol)
                    })
                    .collect();
                let mut candidates: Vec<u32> = (0..points.len() as u32)
                    .filter(|&i| projected[i as usize].2)
                    .collect();
                if candidates.len() > m {
                    let cloud: Vec<Vec3> = candidates.iter().map(|&i| points[i as usize]).collect();
                    let chosen =
                        godeform_core::geometry::sampling::farthest_point_sampling(&cloud, m, 0)
                            .map_err(|e| Error::input("prepare_template", e.to_string()))?;
                    candidates = chosen.iter().map(|&j| candidates[j as usize]).collect();
                }
                for slot in 0..m {
                    let i = candidates.get(slot).copied().unwrap_or(0);
                    index.push(i);
                    mask.push(slot < candidates.len());
                    let (u, vv, _) = projected[i as usize];
                    uv.extend_from_slice(&[u / patch as f32 - 0.5, vv / patch as f32 - 0.5]);
                }
            }
            let (gh, gw) = out.grid;
            let dim = c.encoder.hidden_size;
            let grid = out.patches.reshape(&[k, gh, gw, dim])?;
            let mut features = b.download(&b.bilinear(&grid, &b.upload(&uv, &[k, m, 2])?)?)?;
            for (row, &keep) in features.chunks_exact_mut(dim).zip(&mask) {
                if !keep {
                    row.iter_mut().for_each(|x| *x = 0.0);
                }
            }
            Ok(PreparedTemplate {
                points: points.to_vec(),
                source_index: (0..points.len() as u32).collect(),
                world_from_camera: views.world_from_camera.clone(),
                global_tokens: b.download(&out.global)?,
                visible_index: index,
                visible_mask: mask,
                visible_features: features,
                geometry: Some(self.geometry_features(points)?),
                parts: None,
            })
        })
    }

    /// Step 6 for one template's points: the geometric encoder's `N x G` point features
    /// (host), which [`PreparedTemplate::geometry`] keeps.
    pub fn geometry_features(&self, points: &[Vec3]) -> Result<Vec<f32>> {
        godeform_gpu::on_pool(|| {
            let b = self.backend();
            Ok(b.download(&self.geometry.forward(b, &[points.to_vec()])?)?)
        })
    }

    /// The geometric features `[B, N, G]` of `templates` (their sizes checked): each
    /// one's own [`PreparedTemplate::geometry`], or computed now where it has none.
    fn template_geometry(&self, templates: &[&PreparedTemplate]) -> Result<Tensor> {
        let (n, g) = (
            self.config.template.num_points,
            self.config.geometry.out_dim,
        );
        let mut features = Vec::with_capacity(templates.len() * n * g);
        for t in templates {
            match &t.geometry {
                Some(f) => features.extend_from_slice(f),
                None => features.extend(self.geometry_features(&t.points)?),
            }
        }
        Ok(self.backend().upload(&features, &[templates.len(), n, g])?)
    }

    /// Step 3: the view of `template` whose global token is most cosine-similar to the
    /// target's (`D` values; the first on ties).
    pub fn primary_view(&self, template: &PreparedTemplate, target_global: &[f32]) -> usize {
        self.view_ranking(template, target_global)[0]
    }

    /// The views of `template` by decreasing cosine similarity of their global tokens to
    /// the target's (`D` values; ties in view order): the view retrieval that
    /// `model+refine` starts its pose from.
    pub fn view_ranking(&self, template: &PreparedTemplate, target_global: &[f32]) -> Vec<usize> {
        let d = self.config.encoder.hidden_size;
        let similarity: Vec<f32> = template
            .global_tokens
            .chunks_exact(d)
            .map(|g| cosine_similarity(g, target_global))
            .collect();
        let mut order: Vec<usize> = (0..similarity.len()).collect();
        order.sort_by(|&a, &b| similarity[b].total_cmp(&similarity[a]));
        order
    }

    /// Steps 3 to 8: the condition c `[B, N, width]` for prepared templates and their
    /// targets' patch tokens `[B, T, D]` and global tokens (host, `B x D`).
    pub fn condition(
        &self,
        templates: &[&PreparedTemplate],
        target_tokens: &Tensor,
        target_global: &[f32],
    ) -> Result<Tensor> {
        godeform_gpu::on_pool(|| {
            let b = self.backend();
            let c = &self.config;
            let (k, m, d) = (
                c.template.num_views,
                c.template.num_visible,
                c.encoder.hidden_size,
            );
            let batch = templates.len();
            if target_global.len() != batch * d || target_tokens.shape().first() != Some(&batch) {
                return Err(Error::input(
                    "condition",
                    format!("{batch} templates need {batch} targets"),
                ));
            }
            for (i, t) in templates.iter().enumerate() {
                t.check_sizes(c)
                    .map_err(|e| Error::input("condition", format!("template {i}: {e}")))?;
            }
            // 3. Primary views; 4. pose vectors (all B K of them, then the identity's).
            let mut primaries = Vec::with_capacity(batch);
            let mut poses = Vec::with_capacity(batch * k * 12 + 12);
            for (i, t) in templates.iter().enumerate() {
                let primary = self.primary_view(t, &target_global[i * d..(i + 1) * d]);
                primaries.push(primary);
                for e in &t.world_from_camera {
                    poses.extend_from_slice(&relative_pose(&t.world_from_camera[primary], e));
                }
            }
            poses.extend_from_slice(&[1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0]);
            let e = self.pose_embed.apply(
                b,
                &b.upload(&poses, &[batch * k + 1, 12])?,
                Activation::None,
            )?;
            self.mark("primary view, pose embedding")?;
            // Keys f^k + e^k and queries f*^{k*} + e*: the features and masks come from
            // the host, the pose vectors stay on the backend (no readback).
            let mut features = Vec::with_capacity(batch * k * m * d);
            let (mut key_mask, mut query_mask) = (Vec::new(), Vec::new());
            let (mut query_rows, mut vis_rows) = (Vec::new(), Vec::new());
            for (i, t) in templates.iter().enumerate() {
                let p = primaries[i];
                features.extend_from_slice(&t.visible_features);
                key_mask.extend(t.visible_mask.iter().map(|&v| f32::from(u8::from(v))));
                for slot in 0..m {
                    query_rows.push(((i * k + p) * m + slot) as u32);
                    query_mask.push(f32::from(u8::from(t.visible_mask[p * m + slot])));
                    vis_rows
                        .push((i * c.template.num_points) as u32 + t.visible_index[p * m + slot]);
                }
            }
            let features = b.upload(&features, &[batch * k * m, d])?;
            let key_poses: Vec<u32> = (0..batch * k * m).map(|r| (r / m) as u32).collect();
            let keys = b
                .add(&features, &b.gather_rows(&e, &key_poses)?)?
                .reshape(&[batch, k * m, d])?;
            let identity = vec![(batch * k) as u32; batch * m];
            let queries = b
                .add(
                    &b.gather_rows(&features, &query_rows)?,
                    &b.gather_rows(&e, &identity)?,
                )?
                .reshape(&[batch, m, d])?;
            let query_mask = b.upload(&query_mask, &[batch, m])?;
            let partial = self.aggregation.apply(
                b,
                &queries,
                &keys,
                &b.upload(&key_mask, &[batch, k * m])?,
                &query_mask,
            )?;
            self.mark("view-adaptive aggregation")?;
            // 6. Geometry (kept by the prepared templates); 7. propagation from the
            // primary view's visible points.
            let g = self.template_geometry(templates)?;
            self.mark("geometric features")?;
            let n = c.template.num_points;
            let out_dim = c.geometry.out_dim;
            let g_vis = b
                .gather_rows(&g.reshape(&[batch * n, out_dim])?, &vis_rows)?
                .reshape(&[batch, m, out_dim])?;
            let complete = crate::geometry::propagate(
                b,
                &g,
                &g_vis,
                &partial,
                Some(&query_mask),
                c.propagation.tau as f32,
            )?;
            self.mark("propagation")?;
            // 7b. The template's part labels.
            let complete = match &self.part_embed {
                None => complete,
                Some(table) => {
                    let rows: Vec<u32> = templates
                        .iter()
                        .flat_map(|t| match &t.parts {
                            Some(p) => p.clone(),
                            None => vec![0; n],
                        })
                        .collect();
                    let e = b
                        .gather_rows(table, &rows)?
                        .reshape(&[batch, n, c.stream.width])?;
                    b.add(&complete, &e)?
                }
            };
            // 8. Alignment with the target's patch tokens.
            let x = self.alignment.apply(b, &complete, target_tokens)?;
            self.mark("semantic alignment")?;
            Ok(x)
        })
    }

    /// v(x, t, c) `[B, N, 3]` for points `x` (host, `B x N x 3` flat), times `t` (one per
    /// cloud, in [0, 1]) and condition `c` `[B, N, width]`.
    pub fn velocity(&self, x: &[f32], t: &[f32], c: &Tensor) -> Result<Tensor> {
        godeform_gpu::on_pool(|| {
            let b = self.backend();
            let cfg = &self.config.time;
            let batch = t.len();
            let n = x.len() / 3 / batch.max(1);
            let temb = self.time_embed.apply(b, t)?;
            let rows: Vec<u32> = (0..batch * n).map(|r| (r / n) as u32).collect();
            let temb = b
                .gather_rows(&temb, &rows)?
                .reshape(&[batch, n, cfg.width])?;
            let xt = b.upload(x, &[batch, n, 3])?;
            let features = b.concat(&[&xt, c, &temb])?;
            self.mark("time embedding")?;
            let v = self.backbone.forward(b, x, batch, &features)?;
            self.mark("backbone")?;
            Ok(v)
        })
    }

    /// The deformed templates `B x N` (host): `steps` Euler steps of the flow from
    /// x = S, `x += (1 / steps) v(x, i / steps, c)`; one step is `S + v(S, 0, c)`.
    pub fn deform(
        &self,
        templates: &[&PreparedTemplate],
        c: &Tensor,
        steps: usize,
    ) -> Result<Vec<Vec<Vec3>>> {
        godeform_gpu::on_pool(|| {
            if steps == 0 {
                return Err(Error::input("deform", "steps must be at least 1"));
            }
            let mut x: Vec<f32> = templates
                .iter()
                .flat_map(|t| t.points.iter().flat_map(|p| p.to_array()))
                .collect();
            let batch = templates.len();
            for i in 0..steps {
                let t = vec![i as f32 / steps as f32; batch];
                let v = self.backend().download(&self.velocity(&x, &t, c)?)?;
                x.iter_mut()
                    .zip(&v)
                    .for_each(|(a, dv)| *a += (1.0 / steps as f32) * dv);
            }
            let n = x.len() / 3 / batch.max(1);
            Ok(x.chunks_exact(3 * n.max(1))
                .map(|cloud| {
                    cloud
                        .chunks_exact(3)
                        .map(|p| Vec3::new(p[0], p[1], p[2]))
                        .collect()
                })
                .collect())
        })
    }
}

impl PreparedTemplate {
    /// Whether its arrays have the sizes of `config`'s network (N points, K views, M
    /// visible points, D-wide features, G-wide geometric features) and its visible
    /// indices are points of it; the error says which does not.
    pub fn check_sizes(&self, config: &ModelConfig) -> std::result::Result<(), String> {
        let c = &config.template;
        let (n, k, m) = (c.num_points, c.num_views, c.num_visible);
        let (d, g) = (config.encoder.hidden_size, config.geometry.out_dim);
        let geometry = self.geometry.as_ref().map_or(n * g, Vec::len);
        let sizes = [
            ("points", self.points.len(), n, "points"),
            (
                "world_from_camera",
                self.world_from_camera.len(),
                k,
                "cameras",
            ),
            ("global_tokens", self.global_tokens.len(), k * d, "values"),
            ("visible_index", self.visible_index.len(), k * m, "values"),
            ("visible_mask", self.visible_mask.len(), k * m, "values"),
            (
                "visible_features",
                self.visible_features.len(),
                k * m * d,
                "values",
            ),
            ("geometry", geometry, n * g, "values"),
            (
                "parts",
                self.parts.as_ref().map_or(n, Vec::len),
                n,
                "values",
            ),
        ];
        for (name, got, want, unit) in sizes {
            if got != want {
                return Err(format!(
                    "{name} holds {got} {unit}, the network wants {want} (N {n}, K {k}, M {m}, D {d}, G {g})"
                ));
            }
        }
        if let Some(i) = self.visible_index.iter().find(|&&i| i as usize >= n) {
            return Err(format!("visible_index holds {i}, not a point below {n}"));
        }
        let rows = config.part_labels.len() + 1;
        match self.parts.iter().flatten().find(|&&r| r as usize >= rows) {
            Some(r) => Err(format!(
                "parts holds row {r}, beyond the {rows} rows of the network's part labels (prepared for another vocabulary?)"
            )),
            None => Ok(()),
        }
    }

    /// The template as safetensors bytes (all f32: `points [N, 3]`, `world_from_camera
    /// [K, 4, 4]`, `global_tokens [K, D]`, `visible_index [K, M]` (exact below 2^24),
    /// `visible_mask [K, M]` (0 or 1), `visible_features [K, M, D]`, `geometry [N, G]`
    /// when kept, `parts [N]` (part-label rows) when labelled, and `source_index [N]`
    /// when it is not `0..N`), with `weights`
    /// (the digest of the network's weights) and `config` in the metadata, so that a
    /// cache made with other weights is recognised.
    pub fn to_safetensors(&self, weights: &str, config: &str) -> Result<Vec<u8>> {
        use safetensors::tensor::TensorView;
        let (k, n) = (self.world_from_camera.len(), self.points.len());
        let m = self.visible_index.len() / k.max(1);
        let d = self.global_tokens.len() / k.max(1);
        let mut tensors: Vec<(&str, Vec<f32>, Vec<usize>)> = vec![
            (
                "points",
                self.points.iter().flat_map(|p| p.to_array()).collect(),
                vec![n, 3],
            ),
            (
                "world_from_camera",
                self.world_from_camera
                    .iter()
                    .flatten()
                    .flatten()
                    .copied()
                    .collect(),
                vec![k, 4, 4],
            ),
            ("global_tokens", self.global_tokens.clone(), vec![k, d]),
            (
                "visible_index",
                self.visible_index.iter().map(|&i| i as f32).collect(),
                vec![k, m],
            ),
            (
                "visible_mask",
                self.visible_mask
                    .iter()
                    .map(|&v| f32::from(u8::from(v)))
                    .collect(),
                vec![k, m],
            ),
            (
                "visible_features",
                self.visible_features.clone(),
                vec![k, m, d],
            ),
        ];
        if let Some(g) = &self.geometry {
            tensors.push(("geometry", g.clone(), vec![n, g.len() / n.max(1)]));
        }
        if let Some(parts) = &self.parts {
            tensors.push(("parts", parts.iter().map(|&r| r as f32).collect(), vec![n]));
        }
        if !self.source_index.iter().copied().eq(0..n as u32) {
            if self.source_index.iter().any(|&i| i >= 1 << 24) {
                return Err(Error::input(
                    "template cache",
                    "the template file has more than 2^24 points, beyond what the cache's f32 indices hold",
                ));
            }
            let index = self.source_index.iter().map(|&i| i as f32).collect();
            tensors.push(("source_index", index, vec![n]));
        }
        let bytes: Vec<(&str, Vec<u8>, Vec<usize>)> = tensors
            .into_iter()
            .map(|(name, v, shape)| (name, bytemuck::cast_slice(&v).to_vec(), shape))
            .collect();
        let views = bytes
            .iter()
            .map(|(name, b, shape)| {
                Ok((
                    *name,
                    TensorView::new(safetensors::Dtype::F32, shape.clone(), b)
                        .map_err(|e| Error::input("template cache", e.to_string()))?,
                ))
            })
            .collect::<Result<Vec<_>>>()?;
        let metadata = [
            ("weights".to_owned(), weights.to_owned()),
            ("config".to_owned(), config.to_owned()),
            ("format".to_owned(), "godeform-template-1".to_owned()),
        ];
        let bytes = safetensors::serialize(views, Some(metadata.into_iter().collect()))
            .map_err(|e| Error::input("template cache", e.to_string()))?;
        sorted_header(bytes)
    }

    /// Reads a template written by [`PreparedTemplate::to_safetensors`] for a network
    /// with `k` views, `m` visible points, `d`-wide features and `g`-wide geometric
    /// features (a cache written before they were kept has none); returns it and the
    /// digest of the weights it was made with.
    pub fn from_weights_file(
        w: &mut Weights,
        k: usize,
        m: usize,
        d: usize,
        g: usize,
    ) -> Result<(PreparedTemplate, String)> {
        if w.metadata.get("format").map(String::as_str) != Some("godeform-template-1") {
            return Err(Error::Weights {
                file: w.file().to_owned(),
                reason: "not a prepared template (run `godeform template prepare`)".into(),
            });
        }
        let points_shape = match w.shape("points").as_deref() {
            Some(&[n, 3]) => vec![n, 3],
            other => {
                return Err(Error::Weights {
                    file: w.file().to_owned(),
                    reason: format!("points must have shape [N, 3], got {other:?}"),
                });
            }
        };
        let points = w.take("points", &points_shape)?;
        let cameras = w.take("world_from_camera", &[k, 4, 4])?;
        let index = w.take("visible_index", &[k, m])?;
        let mask = w.take("visible_mask", &[k, m])?;
        let n = points_shape[0];
        if let Some(bad) = index
            .iter()
            .find(|&&i| !(i >= 0.0 && (i as usize) < n && i.fract() == 0.0))
        {
            return Err(Error::Weights {
                file: w.file().to_owned(),
                reason: format!("visible_index holds {bad}, not an index below {n}"),
            });
        }
        let mut indices = |key: &str, what: &str| -> Result<Option<Vec<u32>>> {
            if w.shape(key).is_none() {
                return Ok(None);
            }
            let v = w.take(key, &[n])?;
            if let Some(bad) = v.iter().find(|&&i| !(i >= 0.0 && i.fract() == 0.0)) {
                return Err(Error::Weights {
                    file: w.file().to_owned(),
                    reason: format!("{key} holds {bad}, not {what}"),
                });
            }
            Ok(Some(v.iter().map(|&i| i as u32).collect()))
        };
        let source_index =
            indices("source_index", "a point index")?.unwrap_or_else(|| (0..n as u32).collect());
        let parts = indices("parts", "a part-label row")?;
        let template = PreparedTemplate {
            points: points
                .chunks_exact(3)
                .map(|c| Vec3::new(c[0], c[1], c[2]))
                .collect(),
            source_index,
            world_from_camera: cameras
                .chunks_exact(16)
                .map(|c| std::array::from_fn(|r| std::array::from_fn(|col| c[r * 4 + col])))
                .collect(),
            global_tokens: w.take("global_tokens", &[k, d])?,
            visible_index: index.iter().map(|&i| i as u32).collect(),
            visible_mask: mask.iter().map(|&v| v != 0.0).collect(),
            visible_features: w.take("visible_features", &[k, m, d])?,
            geometry: match w.shape("geometry") {
                None => None,
                Some(_) => Some(w.take("geometry", &[n, g])?),
            },
            parts,
        };
        Ok((
            template,
            w.metadata.get("weights").cloned().unwrap_or_default(),
        ))
    }
}
