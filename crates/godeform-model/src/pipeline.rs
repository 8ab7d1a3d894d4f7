//! The network as a library call: open weights (and the config beside them), encode
//! target images and deform a prepared template onto each of them.
//!
//! ```no_run
//! use std::path::Path;
//! use godeform_gpu::DeviceChoice;
//! use godeform_model::{GoDeform, Template};
//!
//! let model = GoDeform::open(Path::new("assets/model/model.safetensors"), None, DeviceChoice::Auto.open()?)?;
//! let template = Template::read(Path::new("chair.ply"), model.config.template.num_points)?;
//! let prepared = model.prepare(&template)?;
//! let image = godeform_core::io::image::read_rgb("photo.png")?;
//! let out = model.deform_images(&prepared, &[image], 1)?;
//! // out[0].points[i] is template point i moved onto the object.
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

use std::path::{Path, PathBuf};
use std::sync::Arc;

use godeform_core::Vec3;
use godeform_core::render::Image;
use godeform_gpu::{Backend, Tensor};

use crate::error::Result;
use crate::network::{GoDeform, PreparedTemplate};
use crate::preprocess::preprocess;

/// One image's deformation of a template.
#[derive(Clone, Debug, PartialEq)]
pub struct Deformation {
    /// The N deformed points: point i is template point i moved, which is the dense
    /// correspondence to the template (world units, the template's frame).
    pub points: Vec<Vec3>,
    /// The template view whose global token is most similar to the image's.
    pub primary_view: usize,
    /// Every template view, most similar to the image's first
    /// ([`GoDeform::view_ranking`]).
    pub view_ranking: Vec<usize>,
}

/// The embedded model's folder: `assets/model` under the current directory, or the one
/// of the source tree this crate was built in; `None` when neither holds weights.
pub fn default_model_dir() -> Option<PathBuf> {
    let local = PathBuf::from("assets/model");
    let built = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../assets/model");
    [local, built]
        .into_iter()
        .find(|d| d.join("model.safetensors").exists())
}

/// The config of `weights` when none is given: `model.json` beside them (as
/// `godeform.train` writes it, also in a training run folder, whose `config.json` is the
/// trainer's), else `config.json`.
pub fn config_beside(weights: &Path) -> PathBuf {
    let trained = weights.with_file_name("model.json");
    if trained.exists() {
        trained
    } else {
        weights.with_file_name("config.json")
    }
}

impl GoDeform {
    /// Loads `weights` with `config` ([`config_beside`] the weights when `None`) on
    /// `backend`.
    pub fn open(
        weights: &Path,
        config: Option<&Path>,
        backend: Arc<dyn Backend>,
    ) -> Result<GoDeform> {
        let config = config.map_or_else(|| config_beside(weights), Path::to_path_buf);
        GoDeform::load(weights, &config, backend)
    }

    /// The optimiser steps recorded in the weights' metadata (`godeform.trained_steps`;
    /// 0 when absent: untrained weights).
    pub fn trained_steps(&self) -> u64 {
        self.metadata
            .get("godeform.trained_steps")
            .and_then(|v| v.parse().ok())
            .unwrap_or(0)
    }

    /// The encoder's patch tokens `[B, T, D]` (on the backend) and global tokens (host,
    /// `B x D`) of RGB images of any size (resized by the config's preprocessing).
    pub fn encode_images(&self, images: &[Image<[u8; 3]>]) -> Result<(Tensor, Vec<f32>)> {
        godeform_gpu::on_pool(|| {
            let s = self.config.encoder.image_size;
            let mut pixels = Vec::with_capacity(images.len() * 3 * s * s);
            for im in images {
                let bytes: Vec<u8> = im.pixels.iter().flatten().copied().collect();
                pixels.extend(preprocess(
                    &bytes,
                    im.width as usize,
                    im.height as usize,
                    &self.config,
                )?);
            }
            let b = self.backend();
            let encoded = self
                .encoder
                .forward(&b.upload(&pixels, &[images.len(), 3, s, s])?)?;
            let global = b.download(&encoded.global)?;
            self.mark("encode targets")?;
            Ok((encoded.patches, global))
        })
    }

    /// Deforms `template` onto the object of each image in one batch, with `steps` Euler
    /// steps of the flow (1 is the paper's).
    pub fn deform_images(
        &self,
        template: &PreparedTemplate,
        images: &[Image<[u8; 3]>],
        steps: usize,
    ) -> Result<Vec<Deformation>> {
        godeform_gpu::on_pool(|| {
            let (patches, global) = self.encode_images(images)?;
            let refs = vec![template; images.len()];
            let c = self.condition(&refs, &patches, &global)?;
            let d = self.config.encoder.hidden_size;
            let clouds = self.deform(&refs, &c, steps)?;
            Ok(clouds
                .into_iter()
                .zip(global.chunks_exact(d))
                .map(|(points, g)| {
                    let view_ranking = self.view_ranking(template, g);
                    Deformation {
                        points,
                        primary_view: view_ranking[0],
                        view_ranking,
                    }
                })
                .collect())
        })
    }
}
