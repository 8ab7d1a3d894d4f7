//! The network in `godeform eval`: template retrieval by the encoder's global tokens
//! (`--selection retrieved`) and the network's predictions (`--method model`), written
//! as PLY files that the core's evaluation scores like any other method's.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use godeform_core::data::dataset::{Entry, Manifest, Role, shape_dir};
use godeform_core::data::eval::{Selection, write_view_ranking};
use godeform_core::io::image::{read_mask, read_rgb};
use godeform_model::isolate::isolate;
use godeform_model::network::cosine_similarity;
use godeform_model::{GoDeform, PreparedTemplate, Template};
use indicatif::ProgressBar;
use serde::{Deserialize, Serialize};

use crate::masks::MaskFinder;
use crate::outputs::write_deformation_ply;

/// Which template views a target's global token is compared with.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Retrieval {
    /// The template's canonical view (view 0: azimuth 0, elevation 15 degrees), as in
    /// the paper.
    Canonical,
    /// The most similar of the template's K views.
    Views,
}

/// The network and the templates it has prepared (each once per run).
pub struct Network {
    model: GoDeform,
    root: PathBuf,
    prepared: HashMap<String, PreparedTemplate>,
    /// With `Some((mask, fill))`, each target image is isolated by that mask as
    /// `godeform deform --mask` does, at this fill.
    mask: Option<(EvalMask, f32)>,
    /// The salient-object network, for `EvalMask::Auto`.
    finder: MaskFinder,
}

/// The masks `eval --mask` isolates target images by.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum EvalMask {
    /// The view's stored mask.
    Stored,
    /// Found by the salient-object network.
    Auto,
}

impl EvalMask {
    /// The suffix of the method's name (`+mask`, `+automask`).
    pub fn suffix(self) -> &'static str {
        match self {
            EvalMask::Stored => "mask",
            EvalMask::Auto => "automask",
        }
    }
}

/// `retrieved.json`: the retrieval of one set of weights.
#[derive(Serialize, Deserialize)]
struct RetrievedFile {
    weights: String,
    retrieval: Retrieval,
    templates: HashMap<String, String>,
}

fn bar(len: usize, what: &str) -> ProgressBar {
    crate::progress_bar(
        len as u64,
        &format!("{what} {{bar:40}} {{pos}}/{{len}}, {{eta}} left"),
    )
}

impl Network {
    /// The network for the dataset at `root`; `mask` as in [`Network::mask`], automatic
    /// masks by the salient network `mask_model` (default: the small one).
    pub fn new(
        model: GoDeform,
        root: &Path,
        mask: Option<(EvalMask, f32)>,
        mask_model: Option<PathBuf>,
    ) -> Self {
        Network {
            finder: MaskFinder::new(mask_model, model.shared_backend(), None),
            model,
            root: root.to_path_buf(),
            prepared: HashMap::new(),
            mask,
        }
    }

    /// The digest of the network's weights.
    pub fn digest(&self) -> &str {
        &self.model.digest
    }

    fn template(&mut self, manifest: &Manifest, id: &str) -> Result<&PreparedTemplate> {
        if !self.prepared.contains_key(id) {
            let entry = manifest
                .shapes
                .iter()
                .find(|e| e.id == id && e.role == Role::Template)
                .with_context(|| format!("template {id}: not in the manifest"))?;
            let dir = shape_dir(&self.root, entry)?;
            let t = Template::read(&dir, self.model.config.template.num_points)?;
            let p = self
                .model
                .prepare(&t)
                .with_context(|| dir.display().to_string())?;
            self.prepared.insert(id.to_owned(), p);
        }
        Ok(&self.prepared[id])
    }

    fn encode(&self, target: &Entry) -> Result<(godeform_gpu::Tensor, Vec<f32>)> {
        let view = shape_dir(&self.root, target)?.join("views/00");
        let path = view.join("rgb.png");
        let mut image = read_rgb(&path)?;
        if let Some((kind, fill)) = self.mask {
            let (mask, source) = match kind {
                EvalMask::Stored => {
                    let mask_path = view.join("mask.png");
                    (read_mask(&mask_path)?, mask_path.display().to_string())
                }
                EvalMask::Auto => (
                    self.finder.find(&path, &image)?.mask,
                    format!("the automatic mask of {}", path.display()),
                ),
            };
            image = isolate(&image, &mask, fill).with_context(|| source)?;
        }
        self.model
            .encode_images(&[image])
            .with_context(|| path.display().to_string())
    }

    /// The template of each target whose global token is most cosine-similar to the
    /// target image's (ties to the first in manifest order), kept in `cache`
    /// (`retrieved.json`) for these weights and `retrieval`.
    pub fn retrieve(
        &mut self,
        manifest: &Manifest,
        targets: &[&Entry],
        retrieval: Retrieval,
        cache: &Path,
    ) -> Result<HashMap<String, String>> {
        let mut known: HashMap<String, String> = std::fs::read_to_string(cache)
            .ok()
            .and_then(|t| serde_json::from_str::<RetrievedFile>(&t).ok())
            .filter(|f| f.weights == self.model.digest && f.retrieval == retrieval)
            .map(|f| f.templates)
            .unwrap_or_default();
        // The cache lives in the dataset, which is untrusted: keep only entries naming a
        // template of the target's own category (any other is retrieved again).
        known.retain(|target, template| {
            let category = |id: &str, role: Option<Role>| {
                manifest
                    .shapes
                    .iter()
                    .find(|e| e.id == id && role.is_none_or(|r| e.role == r))
                    .map(|e| e.category.clone())
            };
            category(template, Some(Role::Template))
                .is_some_and(|c| Some(c) == category(target, None))
        });
        let todo: Vec<&&Entry> = targets
            .iter()
            .filter(|t| !known.contains_key(&t.id))
            .collect();
        let progress = bar(todo.len(), "retrieving templates");
        let d = self.model.config.encoder.hidden_size;
        for target in todo {
            let (_, global) = self.encode(target)?;
            let mut best: Option<(f32, String)> = None;
            for e in manifest
                .shapes
                .iter()
                .filter(|e| e.category == target.category && e.role == Role::Template)
            {
                let tokens = &self.template(manifest, &e.id)?.global_tokens;
                let sim = match retrieval {
                    Retrieval::Canonical => cosine_similarity(&tokens[..d], &global),
                    Retrieval::Views => tokens
                        .chunks_exact(d)
                        .map(|g| cosine_similarity(g, &global))
                        .fold(f32::NEG_INFINITY, f32::max),
                };
                if best.as_ref().is_none_or(|(b, _)| sim > *b) {
                    best = Some((sim, e.id.clone()));
                }
            }
            if let Some((_, id)) = best {
                known.insert(target.id.clone(), id);
            }
            progress.inc(1);
        }
        progress.finish_and_clear();
        let file = RetrievedFile {
            weights: self.model.digest.clone(),
            retrieval,
            templates: known.clone(),
        };
        write_atomically(cache, serde_json::to_string_pretty(&file)?.as_bytes())?;
        Ok(known)
    }

    /// Writes the network's deformation of each planned (target, template) into
    /// `dir/<target>__<template>.ply` and its view ranking beside it (`.views.json`, as
    /// `model+refine` reads it); pairs with both files there are kept: a rerun resumes.
    pub fn predict(
        &mut self,
        manifest: &Manifest,
        pairs: &[(String, Selection, String)],
        steps: usize,
        dir: &Path,
    ) -> Result<()> {
        std::fs::create_dir_all(dir).with_context(|| dir.display().to_string())?;
        let mut per_target: Vec<(&str, Vec<&str>)> = Vec::new();
        for (target, _, template) in pairs {
            let stem = format!("{target}__{template}");
            if dir.join(format!("{stem}.ply")).exists()
                && dir.join(format!("{stem}.views.json")).exists()
            {
                continue;
            }
            match per_target.iter_mut().find(|(t, _)| t == target) {
                Some((_, list)) if !list.contains(&template.as_str()) => list.push(template),
                Some(_) => {}
                None => per_target.push((target, vec![template])),
            }
        }
        let progress = bar(per_target.len(), "predicting");
        for (target, templates) in per_target {
            let entry = manifest
                .shapes
                .iter()
                .find(|e| e.id == target)
                .with_context(|| format!("target {target}: not in the manifest"))?;
            let (patches, global) = self.encode(entry)?;
            for id in templates {
                self.template(manifest, id)?;
                let t = &self.prepared[id];
                let c = self.model.condition(&[t], &patches, &global)?;
                let deformed = self.model.deform(&[t], &c, steps)?;
                // Both written atomically (through a partial file), so a file there is
                // complete.
                write_view_ranking(
                    &dir.join(format!("{target}__{id}.views.json")),
                    &self.model.view_ranking(t, &global),
                )?;
                write_deformation_ply(
                    &dir.join(format!("{target}__{id}.ply")),
                    &t.points,
                    &deformed[0],
                    Some(&t.source_index),
                )?;
            }
            progress.inc(1);
        }
        progress.finish_and_clear();
        Ok(())
    }
}

/// Writes `bytes` to a temporary name next to `path`, then renames it into place.
fn write_atomically(path: &Path, bytes: &[u8]) -> Result<()> {
    if let Some(parent) = path.parent() {
        std::fs::create_dir_all(parent).with_context(|| parent.display().to_string())?;
    }
    Ok(godeform_core::io::write_atomically(path, bytes)?)
}
