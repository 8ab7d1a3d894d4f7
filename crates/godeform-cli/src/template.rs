//! Where the network comes from (`--weights`, `--config`, `--device`, `--backbone*`),
//! and `godeform template prepare`, which caches the template side of a deformation.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use anyhow::{Context, Result, bail};
use godeform_gpu::DeviceChoice;
use godeform_gpu::profile::{Counting, Profiler};
use godeform_model::{GoDeform, Template};
use serde_json::json;

use crate::Format;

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
    /// A Hugging Face checkpoint folder (config.json + model.safetensors, or a sharded
    /// model.safetensors.index.json) of the image encoder, used instead of the network's
    /// own encoder weights; the network must have been trained on it.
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

impl ModelArgs {
    /// Loads the network, saying on stderr when the weights carry no training record;
    /// with `profile`, on a FLOP-counting backend with a stage profiler attached.
    pub fn load(&self, profile: bool) -> Result<(GoDeform, Option<Arc<Profiler>>)> {
        let weights = match &self.weights {
            Some(w) => w.clone(),
            None => godeform_model::default_model_dir()
                .map(|d| d.join("model.safetensors"))
                .context("no --weights given and no default model in assets/model/ (train one: docs/TRAINING.md)")?,
        };
        // Next to the weights: model.json as `godeform.train` names it (in a training run
        // folder config.json is the trainer's config), else config.json.
        let config = self
            .config
            .clone()
            .unwrap_or_else(|| godeform_model::config_beside(&weights));
        let choice = match &self.device {
            Some(d) => d.parse::<DeviceChoice>()?,
            None => DeviceChoice::from_env()?,
        };
        let mut backend = crate::open_backend(choice)?;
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
        if model.trained_steps() == 0 {
            eprintln!(
                "godeform: warning: {} carries no training record (metadata godeform.trained_steps): these weights are untrained and the shapes they give mean nothing",
                weights.display()
            );
        }
        Ok((model, profiler))
    }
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
    let template = Template::read(&a.template, model.config.template.num_points)?;
    let prepared = model.prepare(&template)?;
    let out = a.out.clone().unwrap_or_else(|| cache_path(&a.template));
    let bytes = prepared.to_safetensors(&model.digest, &model.config.name)?;
    godeform_core::io::write_atomically(&out, &bytes)?;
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
