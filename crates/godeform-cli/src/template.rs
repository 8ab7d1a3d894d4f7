//! Templates for the network: reading them (a dataset shape folder, a mesh, or a
//! point-only PLY), rendering their K views, loading the network, and
//! `godeform template prepare`, which caches the template side of a deformation.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use anyhow::{Context, Result, bail};
use godeform_core::Vec3;
use godeform_core::appearance::PLAIN_COLOR;
use godeform_core::camera::{Camera, Intrinsics, template_views};
use godeform_core::io::npy::{NpyData, read_npy};
use godeform_core::io::read_mesh;
use godeform_core::render::{
    FaceColors, RenderOptions, part_color, render_mesh, splat_colors, splat_points,
};
use godeform_core::sampling::{farthest_point_sampling, sample_surface};
use godeform_gpu::DeviceChoice;
use godeform_gpu::model::preprocess::preprocess;
use godeform_gpu::model::{GoDeform, PreparedTemplate, TemplateViews, Weights};
use godeform_gpu::profile::{Counting, Profiler};
use serde_json::json;

use crate::Format;

/// Field of view and distance of the template cameras (the dataset's).
const FOV_DEGREES: f32 = 40.0;
const CAMERA_DISTANCE: f32 = 2.0;
/// World radius of the splats of a point-only template.
const SPLAT_RADIUS: f32 = 0.015;

/// Where the network comes from.
#[derive(clap::Args, Clone, Debug)]
pub struct ModelArgs {
    /// Network weights (safetensors, from `godeform.model.save`). Default: the embedded
    /// model in assets/model/.
    #[arg(long)]
    weights: Option<PathBuf>,
    /// Network config (JSON). Default: next to the weights, `model.json` (as
    /// `godeform.train` writes it, also in a training run folder), else `config.json`.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Backend: auto, cpu or gpu (also GODEFORM_DEVICE).
    #[arg(long, value_name = "DEVICE")]
    device: Option<String>,
    /// The image encoder's architecture when --backbone-weights is given (must be the
    /// network's).
    #[arg(long, value_enum, requires = "backbone_weights")]
    backbone: Option<Backbone>,
    /// A Hugging Face checkpoint folder (config.json + model.safetensors) of the image
    /// encoder, used instead of the network's own encoder weights.
    #[arg(long, value_name = "DIR")]
    backbone_weights: Option<PathBuf>,
}

/// Foundation encoders.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Backbone {
    /// `DINOv3ViTModel`.
    Dinov3,
    /// `Dinov2Model`.
    Dinov2,
}

/// The default model folder: `assets/model` under the current directory, or the one
/// of the source tree the binary was built in.
fn default_model_dir() -> Option<PathBuf> {
    let local = PathBuf::from("assets/model");
    let built = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../assets/model");
    [local, built]
        .into_iter()
        .find(|d| d.join("model.safetensors").exists())
}

impl ModelArgs {
    /// Loads the network, saying on stderr when the weights carry no training record;
    /// with `profile`, on a FLOP-counting backend with a stage profiler attached.
    pub fn load(&self, profile: bool) -> Result<(GoDeform, Option<Arc<Profiler>>)> {
        let weights = match &self.weights {
            Some(w) => w.clone(),
            None => default_model_dir()
                .map(|d| d.join("model.safetensors"))
                .context("no --weights given and no default model in assets/model/ (train one: docs/TRAINING.md)")?,
        };
        // Next to the weights: model.json as `godeform.train` names it (in a training run
        // folder config.json is the trainer's config), else config.json.
        let config = self.config.clone().unwrap_or_else(|| {
            let trained = weights.with_file_name("model.json");
            if trained.exists() {
                trained
            } else {
                weights.with_file_name("config.json")
            }
        });
        let choice = match &self.device {
            Some(d) => d.parse::<DeviceChoice>()?,
            None => DeviceChoice::from_env()?,
        };
        let mut backend = choice.open()?;
        let counter = profile.then(|| Arc::new(Counting::new(backend.clone())));
        if let Some(c) = &counter {
            backend = c.clone();
        }
        let mut model = GoDeform::load_with_encoder(
            &weights,
            &config,
            self.backbone_weights.as_deref(),
            backend,
        )?;
        let profiler = counter.map(|c| Arc::new(Profiler::new(c)));
        if let Some(p) = &profiler {
            model.set_profiler(p.clone());
        }
        if let Some(kind) = self.backbone {
            let want = if kind == Backbone::Dinov3 {
                "dinov3"
            } else {
                "dinov2"
            };
            if model.config.encoder.kind != want {
                bail!(
                    "--backbone {want}: the network was built for {}",
                    model.config.encoder.kind
                );
            }
        }
        if trained_steps(&model) == 0 {
            eprintln!(
                "godeform: warning: {} carries no training record (metadata godeform.trained_steps): these weights are untrained and the shapes they give mean nothing",
                weights.display()
            );
        }
        Ok((model, profiler))
    }
}

/// The optimiser steps recorded in the weights' metadata (0 when absent).
pub fn trained_steps(model: &GoDeform) -> u64 {
    model
        .metadata
        .get("godeform.trained_steps")
        .and_then(|v| v.parse().ok())
        .unwrap_or(0)
}

/// A template's points and what its views are rendered from.
pub struct Template {
    /// The N points the network deforms.
    pub points: Vec<Vec3>,
    /// The surface and a colour per face, when there is one.
    mesh: Option<(godeform_core::TriMesh, Vec<[u8; 3]>)>,
    /// A colour per point, for point-only templates.
    colors: Vec<[u8; 3]>,
}

/// Reads a template: a dataset shape folder (`mesh.ply`, `points.ply`, part colours
/// from `face_parts.npy`), a mesh file (its surface sampled at N points, grey), or a
/// point-only PLY (N points kept by farthest point sampling, its colours or grey).
pub fn read_template(path: &Path, n: usize) -> Result<Template> {
    if path.is_dir() {
        let mesh = read_mesh(path.join("mesh.ply"))?;
        let points = read_mesh(path.join("points.ply"))?.vertices.positions;
        let parts = read_npy(path.join("face_parts.npy"))?;
        let NpyData::U32(parts) = parts.data else {
            bail!("{}: face_parts.npy must hold uint32 labels", path.display());
        };
        if parts.len() != mesh.faces.len() {
            bail!(
                "{}: {} part labels for {} faces",
                path.display(),
                parts.len(),
                mesh.faces.len()
            );
        }
        let colors = parts.iter().map(|&p| part_color(p)).collect();
        return Ok(Template {
            points: fit_count(points, n, path)?,
            mesh: Some((mesh, colors)),
            colors: Vec::new(),
        });
    }
    let mesh = read_mesh(path)?;
    if mesh.faces.is_empty() {
        let colors = mesh.vertices.colors.clone();
        let points = mesh.vertices.positions;
        let keep = if points.len() > n {
            farthest_point_sampling(&points, n, 0)?
        } else {
            (0..points.len() as u32).collect()
        };
        let colors: Vec<[u8; 3]> = match colors {
            Some(c) => keep
                .iter()
                .map(|&i| c[i as usize])
                .collect::<Vec<[u8; 3]>>(),
            None => vec![PLAIN_COLOR; keep.len()],
        };
        let points = keep.iter().map(|&i| points[i as usize]).collect();
        return Ok(Template {
            points: fit_count(points, n, path)?,
            mesh: None,
            colors,
        });
    }
    let points = sample_surface(&mesh, n, 0)
        .with_context(|| format!("{}: sampling", path.display()))?
        .positions;
    let colors = vec![PLAIN_COLOR; mesh.faces.len()];
    Ok(Template {
        points,
        mesh: Some((mesh, colors)),
        colors: Vec::new(),
    })
}

fn fit_count(points: Vec<Vec3>, n: usize, path: &Path) -> Result<Vec<Vec3>> {
    match points.len() {
        m if m == n => Ok(points),
        m if m > n => Ok(farthest_point_sampling(&points, n, 0)?
            .iter()
            .map(|&i| points[i as usize])
            .collect()),
        m => bail!(
            "{}: {m} template points, the network needs {n}",
            path.display()
        ),
    }
}

/// The K template cameras at the encoder's image size.
pub fn cameras(model: &GoDeform) -> Result<Vec<Camera>> {
    let s = model.config.encoder.image_size as u32;
    Ok(template_views(
        model.config.template.num_views,
        CAMERA_DISTANCE,
        Intrinsics::from_fov(FOV_DEGREES, s, s)?,
    )?)
}

/// Renders the template's views and prepares it (step 2 of the network).
pub fn prepare(model: &GoDeform, template: &Template) -> Result<PreparedTemplate> {
    let cams = cameras(model)?;
    let s = model.config.encoder.image_size;
    let (mut pixels, mut depth) = (Vec::new(), Vec::new());
    // A network trained on plain template views sees every template in one grey.
    let plain = model.config.template.views_appearance == "plain";
    let plain_points = vec![PLAIN_COLOR; template.points.len()];
    for camera in &cams {
        let (rgb, d) = match &template.mesh {
            Some((mesh, colors)) => {
                let colors = if plain {
                    FaceColors::Uniform(PLAIN_COLOR)
                } else {
                    FaceColors::PerFace(colors)
                };
                let r = render_mesh(mesh, colors, camera, &RenderOptions::default())?;
                (r.rgb, r.depth)
            }
            None => {
                let rgb = splat_colors(
                    &template.points,
                    if plain {
                        &plain_points
                    } else {
                        &template.colors
                    },
                    camera,
                    SPLAT_RADIUS,
                    RenderOptions::default().background,
                )?;
                (rgb, splat_points(&template.points, camera, SPLAT_RADIUS)?.1)
            }
        };
        let bytes: Vec<u8> = rgb.pixels.iter().flatten().copied().collect();
        pixels.extend(preprocess(&bytes, s, s, &model.config)?);
        depth.extend(d.pixels);
    }
    let b = model.backend();
    let views = TemplateViews {
        pixels: b.upload(&pixels, &[cams.len(), 3, s, s])?,
        intrinsics: cams
            .iter()
            .map(|c| {
                [
                    c.intrinsics.fx,
                    c.intrinsics.fy,
                    c.intrinsics.cx,
                    c.intrinsics.cy,
                ]
            })
            .collect(),
        world_from_camera: cams.iter().map(|c| c.world_from_camera.to_rows()).collect(),
        depth,
    };
    Ok(model.prepare_template(&template.points, &views)?)
}

/// A prepared template from `path`: a cache written by `godeform template prepare` (for
/// these weights), or any template source, prepared now.
pub fn load_prepared(model: &GoDeform, path: &Path) -> Result<PreparedTemplate> {
    let c = &model.config;
    if path.extension().is_some_and(|e| e == "safetensors") {
        let mut w = Weights::read(path)?;
        let (t, digest) = PreparedTemplate::from_weights_file(
            &mut w,
            c.template.num_views,
            c.template.num_visible,
            c.encoder.hidden_size,
        )?;
        if digest != model.digest {
            bail!(
                "{}: prepared with other weights ({digest}, these are {}); prepare it again",
                path.display(),
                model.digest
            );
        }
        return Ok(t);
    }
    prepare(model, &read_template(path, c.template.num_points)?)
}

/// Arguments of `godeform template`.
#[derive(clap::Args)]
pub struct Args {
    #[command(subcommand)]
    what: What,
}

#[derive(clap::Subcommand)]
enum What {
    /// Renders a template's views, encodes them and stores the visible points, lifted
    /// features and global tokens, so that a deformation only encodes the target.
    Prepare(PrepareArgs),
}

#[derive(clap::Args)]
struct PrepareArgs {
    /// The template: a dataset shape folder, a mesh (PLY/OBJ) or a point-only PLY.
    template: PathBuf,
    /// Output file (default: `<template>.template.safetensors`).
    #[arg(long)]
    out: Option<PathBuf>,
    #[command(flatten)]
    model: ModelArgs,
    /// Output format.
    #[arg(long, value_enum, default_value_t = Format::Text)]
    format: Format,
}

/// The default cache file of a template source.
pub fn cache_path(template: &Path) -> PathBuf {
    let mut name = template
        .file_name()
        .map(|n| n.to_os_string())
        .unwrap_or_default();
    if template.is_dir() {
        return template.join("template.safetensors");
    }
    name.push(".template.safetensors");
    template.with_file_name(name)
}

/// Runs the command.
pub fn run(args: &Args) -> Result<()> {
    let What::Prepare(a) = &args.what;
    let (model, _) = a.model.load(false)?;
    let start = std::time::Instant::now();
    let template = read_template(&a.template, model.config.template.num_points)?;
    let prepared = prepare(&model, &template)?;
    let out = a.out.clone().unwrap_or_else(|| cache_path(&a.template));
    let bytes = prepared.to_safetensors(&model.digest, &model.config.name)?;
    let tmp = out.with_extension("partial");
    std::fs::write(&tmp, bytes).with_context(|| format!("{}: cannot write", tmp.display()))?;
    std::fs::rename(&tmp, &out).with_context(|| format!("{}: cannot write", out.display()))?;
    let visible: Vec<usize> = prepared
        .visible_mask
        .chunks_exact(model.config.template.num_visible)
        .map(|v| v.iter().filter(|&&x| x).count())
        .collect();
    match a.format {
        Format::Json => outln!(
            "{}",
            json!({"out": out, "views": visible.len(), "visible_points": visible, "seconds": start.elapsed().as_secs_f64(), "device": model.backend().name()})
        ),
        Format::Text => outln!(
            "prepared {} ({} views, {:?} visible points) in {:.2} s: {}",
            a.template.display(),
            visible.len(),
            visible,
            start.elapsed().as_secs_f64(),
            out.display()
        ),
    }
    Ok(())
}
