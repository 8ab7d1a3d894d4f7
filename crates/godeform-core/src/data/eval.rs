//! Evaluation of deformations on a dataset (feature `io`): CD, exact EMD and S-IoU of
//! each method's prediction for every test target under the template selections
//! `random` (the manifest's seeded pairs), `retrieved` (chosen by an image encoder, given
//! by the caller) and `oracle` (the template with the lowest ground-truth CD: an upper
//! bound for retrieval), and the CD of the template mesh moved through each prediction,
//! summarised in the layout of the paper's Table 1. Results are appended to a JSON-lines file as they come, so an
//! interrupted run resumes where it stopped.

use std::collections::{HashMap, HashSet};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use serde::{Deserialize, Serialize};

use crate::Vec3;
use crate::data::dataset::{Entry, Manifest, Role, point_parts, shape_dir};
use crate::error::{Error, Result};
use crate::fit::silhouette::{MaskTarget, SilhouetteOptions, rotation_error_degrees};
use crate::fit::{FitOptions, fit, refine};
use crate::geometry::chamfer::{ChamferOptions, chamfer};
use crate::geometry::emd::{EmdOptions, emd};
use crate::geometry::mesh_deform::{BoundMesh, MeshDeformOptions};
use crate::geometry::sampling::sample_surface;
use crate::io::camera_json::read_camera;
use crate::io::image::read_depth;
use crate::io::image::read_mask;
use crate::io::ply::read_ply;
use crate::render::{depth_points, silhouette_iou};

/// How the template of a target is chosen.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Selection {
    /// The manifest's seeded random template of the target's category.
    Random,
    /// The template of lowest ground-truth Chamfer distance to the target.
    Oracle,
    /// The template picked from the target image ([`EvalOptions::retrieved`]; in
    /// godeform, by the encoder's global-token cosine similarity).
    Retrieved,
}

/// A method whose predictions are scored.
#[derive(Clone, Debug, PartialEq)]
pub enum Method {
    /// The template itself, undeformed.
    Identity,
    /// The classical baseline: the template fitted to the partial cloud of the target
    /// view's ground-truth depth ([`crate::fit`]).
    Fit(FitOptions),
    /// Predictions of another method, `dir/<target>__<template>.ply`, N points each, in
    /// correspondence with the template's points, scored under `name`.
    Predictions {
        /// The method's name in tables and result files.
        name: String,
        /// The folder of the PLY files.
        dir: PathBuf,
    },
    /// Predictions as in [`Method::Predictions`], each refined against the partial cloud
    /// of the target view's ground-truth depth (the inputs `Fit` gets) by
    /// [`crate::fit::refine`]: the fit objective from the template and from the
    /// prediction, the lower energy kept (`model+fit`).
    FitFrom {
        /// The method's name in tables and result files.
        name: String,
        /// The folder of the predictions' PLY files.
        dir: PathBuf,
        /// The refinement's settings.
        options: FitOptions,
    },
    /// Predictions as in [`Method::Predictions`], each refined against the target view's
    /// mask with its pose estimated ([`crate::fit::silhouette::refine`], `model+refine`): no
    /// depth, and of the camera only its intrinsics (its pose is what the pose errors are
    /// measured against). The starting rotations are the template rig's views in the
    /// order of `dir/<target>__<template>.views.json` ([`write_view_ranking`]).
    RefineFrom {
        /// The method's name in tables and result files.
        name: String,
        /// The folder of the predictions' PLY and view-ranking files.
        dir: PathBuf,
        /// The refinement's settings.
        options: SilhouetteOptions,
    },
}

impl Method {
    /// The name used in tables and result files.
    pub fn name(&self) -> String {
        match self {
            Method::Identity => "identity".into(),
            Method::Fit(_) => "fit".into(),
            Method::Predictions { name, .. }
            | Method::FitFrom { name, .. }
            | Method::RefineFrom { name, .. } => name.clone(),
        }
    }
}

/// The scores of one (method, selection, target, template).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PairResult {
    /// Method name.
    pub method: String,
    /// Template selection.
    pub selection: Selection,
    /// Target id.
    pub target: String,
    /// Template id.
    pub template: String,
    /// Category name.
    pub category: String,
    /// Whether the category is seen in training.
    pub seen: bool,
    /// Chamfer distance (squared L2, both ways), canonical units.
    pub cd: f64,
    /// The Chamfer distance of the template mesh moved through the prediction
    /// ([`crate::geometry::mesh_deform`]), sampled at as many points as the ground
    /// truth (seed 0), when the template has a mesh.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mesh_cd: Option<f64>,
    /// Exact EMD (mean L2 of the optimal bijection).
    pub emd: f64,
    /// Silhouette IoU from the target's camera.
    pub siou: f64,
    /// Part-label accuracy of the correspondence ([`part_accuracy`]), when both shapes
    /// carry part labels.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub part_accuracy: Option<f64>,
    /// The part accuracy of the pair's target ceiling ([`part_ceiling`]): what a perfect
    /// prediction under the part-aware flow target scores, so that a method's
    /// `part_accuracy` is never read alone.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub part_ceiling: Option<f64>,
    /// The error of an estimated pose ([`Method::RefineFrom`]) against the target view's
    /// camera.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pose: Option<PoseError>,
}

/// An estimated `camera_from_object` against the true one.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct PoseError {
    /// The angle of the rotation between them, degrees.
    pub rotation_degrees: f64,
    /// The distance between the translations over the true shape's bounding-box
    /// diagonal.
    pub translation: f64,
    /// The true shape under the estimated pose against itself under the true pose: the
    /// mean distance from each point to the nearest (ADD-S, blind to the shape's
    /// symmetries, which leave a silhouette's rotation ambiguous), over the diagonal.
    #[serde(default)]
    pub symmetric_distance: f64,
    /// The silhouette IoU the estimate reached against the mask.
    pub iou: f64,
    /// The prediction's silhouette IoU under the first pose, before the shape
    /// refinement (absent from rows written before it was recorded).
    #[serde(default)]
    pub start_iou: Option<f64>,
    /// Whether the shape was refined (false: the first pose's IoU was below the minimum,
    /// and the row's shape is the prediction).
    #[serde(default)]
    pub shape_refined: Option<bool>,
}

/// The template views of a prediction, most similar to the target image first (the
/// network's view retrieval), as `model+refine` starts its pose from them.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct ViewRanking {
    view_ranking: Vec<usize>,
}

/// Writes `dir/<target>__<template>.views.json` beside the prediction's PLY.
pub fn write_view_ranking(path: &Path, ranking: &[usize]) -> Result<()> {
    let text = serde_json::to_string(&ViewRanking {
        view_ranking: ranking.to_vec(),
    })
    .map_err(|e| Error::invalid("view ranking", e.to_string()))?;
    crate::io::write_atomically(path, text.as_bytes())
}

/// Reads a view ranking: each of the K template views once.
pub fn read_view_ranking(path: &Path) -> Result<Vec<usize>> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::from(e).in_file(path))?;
    let r: ViewRanking =
        crate::io::parse_json("view ranking", &text).map_err(|e| e.in_file(path))?;
    let mut seen = vec![false; r.view_ranking.len()];
    for &v in &r.view_ranking {
        if v >= seen.len() || std::mem::replace(&mut seen[v], true) {
            return Err(Error::format(
                "view ranking",
                format!("must hold each of the {} views once, found {v}", seen.len()),
            )
            .in_file(path));
        }
    }
    if seen.is_empty() {
        return Err(Error::format("view ranking", "is empty").in_file(path));
    }
    Ok(r.view_ranking)
}

/// The part-mismatch cost of the ceiling's correspondence (canonical units): the
/// trainer's default `part_mismatch`.
pub const CEILING_MISMATCH: f32 = 0.3;

/// What to evaluate.
#[derive(Clone, Debug)]
pub struct EvalOptions {
    /// Methods, rows of the table.
    pub methods: Vec<Method>,
    /// Template selections.
    pub selections: Vec<Selection>,
    /// Only these categories (all when empty).
    pub categories: Vec<String>,
    /// Only seen (`Some(true)`) or unseen (`Some(false)`) categories; both when `None`.
    pub seen: Option<bool>,
    /// At most this many targets per category.
    pub limit: Option<usize>,
    /// World radius of the splats of S-IoU.
    pub splat_radius: f32,
    /// `(i, n)`: only every n-th target from the i-th (0-based), so that n jobs of a
    /// cluster scheduler can share an evaluation; their result files merge with
    /// [`merge_results`].
    pub shard: Option<(usize, usize)>,
    /// The template of each target id under [`Selection::Retrieved`] (a target missing
    /// here is skipped with that reason).
    pub retrieved: HashMap<String, String>,
}

impl EvalOptions {
    /// An error for a selection or setting that cannot be evaluated on `manifest`: a
    /// category it does not have, a splat radius that is not positive, fit or refinement
    /// settings no pair can run with. Checked before any pair is scored.
    pub fn check(&self, manifest: &Manifest) -> Result<()> {
        let known: std::collections::BTreeSet<&str> = manifest
            .shapes
            .iter()
            .map(|e| e.category.as_str())
            .collect();
        if let Some(c) = self.categories.iter().find(|c| !known.contains(c.as_str())) {
            let known: Vec<&str> = known.into_iter().collect();
            return Err(Error::invalid(
                "category",
                format!(
                    "{c:?} is not a category of this dataset ({})",
                    known.join(", ")
                ),
            ));
        }
        if !(self.splat_radius > 0.0 && self.splat_radius.is_finite()) {
            return Err(Error::invalid(
                "splat radius",
                format!("must be finite and > 0, got {}", self.splat_radius),
            ));
        }
        for m in &self.methods {
            match m {
                Method::Fit(o) | Method::FitFrom { options: o, .. } => o.check()?,
                Method::RefineFrom { options, .. } => options.check()?,
                Method::Identity | Method::Predictions { .. } => {}
            }
        }
        Ok(())
    }

    /// Whether a stored result belongs to this selection: one of its methods and template
    /// selections, on one of `targets` (ids are unique in a manifest).
    pub fn selects(&self, result: &PairResult, targets: &HashSet<&str>) -> bool {
        self.selections.contains(&result.selection)
            && self.methods.iter().any(|m| m.name() == result.method)
            && targets.contains(result.target.as_str())
    }
}

impl Default for EvalOptions {
    /// Identity under the random selection on every test target, S-IoU splats of 0.015.
    fn default() -> Self {
        EvalOptions {
            methods: vec![Method::Identity],
            selections: vec![Selection::Random],
            categories: Vec::new(),
            seen: None,
            limit: None,
            splat_radius: 0.015,
            shard: None,
            retrieved: HashMap::new(),
        }
    }
}

/// A pair that could not be scored, and why.
#[derive(Clone, Debug, PartialEq)]
pub struct Skipped {
    /// `method / selection / target`.
    pub what: String,
    /// The error.
    pub reason: String,
}

fn points(path: &Path) -> Result<Vec<Vec3>> {
    Ok(read_ply(path)?.vertices.positions)
}

/// A shape's sampled points and, when it has them, each point's part name (from the
/// `part` property of `points.ply` and `parts.json`).
struct Labelled {
    points: Vec<Vec3>,
    parts: Option<Vec<String>>,
    /// The shape folder.
    dir: PathBuf,
    /// Its `mesh.ply` bound to `points`, when there is one (bound when first needed).
    surface: OnceLock<std::result::Result<Option<BoundMesh>, String>>,
}

impl Labelled {
    /// The shape's mesh bound to its points, `None` when it has no `mesh.ply`.
    fn surface(&self) -> Result<Option<&BoundMesh>> {
        let bound = self.surface.get_or_init(|| {
            let path = self.dir.join("mesh.ply");
            if !path.exists() {
                return Ok(None);
            }
            read_ply(&path)
                .and_then(|mesh| {
                    BoundMesh::bind(&mesh, &self.points, MeshDeformOptions::default())
                        .map_err(|e| e.in_file(&path))
                })
                .map(Some)
                .map_err(|e| e.to_string())
        });
        match bound {
            Ok(b) => Ok(b.as_ref()),
            Err(e) => Err(Error::invalid("template mesh", e.clone())),
        }
    }
}

/// `dir/points.ply` with its part names.
fn labelled(dir: &Path) -> Result<Labelled> {
    let cloud = read_ply(dir.join("points.ply"))?.vertices;
    let parts = point_parts(dir, &cloud)?;
    Ok(Labelled {
        dir: dir.to_path_buf(),
        surface: OnceLock::new(),
        points: cloud.positions,
        parts,
    })
}

/// The share of `truth` points whose part equals the part carried by their nearest
/// `predicted` point (exact nearest neighbour, ties to the lower index): how well the
/// correspondence of a deformation transfers template labels onto the target. A
/// prediction is in correspondence with the template, so `predicted_parts[i]` is the
/// template's label of point i.
pub fn part_accuracy(
    predicted: &[Vec3],
    predicted_parts: &[String],
    truth: &[Vec3],
    truth_parts: &[String],
) -> Result<f64> {
    if predicted.len() != predicted_parts.len() || truth.len() != truth_parts.len() {
        return Err(Error::invalid(
            "part labels",
            "one label per point is needed on both shapes",
        ));
    }
    let nearest = crate::geometry::neighbors::knn(predicted, truth, 1)?;
    let hits = nearest
        .indices
        .iter()
        .zip(truth_parts)
        .filter(|&(&i, t)| predicted_parts[i as usize] == *t)
        .count();
    Ok(hits as f64 / truth.len() as f64)
}

/// The part accuracy of a perfect prediction under the part-aware correspondence: each
/// template point placed exactly at its partner in the exact optimum of
/// `|p - q| + mismatch [part names differ]` between `template` and `truth` (equally many
/// points), scored by [`part_accuracy`].
pub fn part_ceiling(
    template: &[Vec3],
    template_parts: &[String],
    truth: &[Vec3],
    truth_parts: &[String],
    mismatch: f32,
) -> Result<f64> {
    if template.len() != template_parts.len() || truth.len() != truth_parts.len() {
        return Err(Error::invalid(
            "part labels",
            "one label per point is needed on both shapes",
        ));
    }
    let mut names: Vec<&String> = template_parts.iter().chain(truth_parts).collect();
    names.sort();
    names.dedup();
    let id = |n: &String| names.binary_search(&n).unwrap_or(0) as u32;
    let (la, lb): (Vec<u32>, Vec<u32>) = (
        template_parts.iter().map(id).collect(),
        truth_parts.iter().map(id).collect(),
    );
    let labels = crate::geometry::emd::LabelPenalty {
        a: &la,
        b: &lb,
        mismatch,
    };
    let phi =
        crate::geometry::emd::emd_with_labels(template, truth, labels, EmdOptions::default())?;
    let placed: Vec<Vec3> = phi.assignment.iter().map(|&j| truth[j as usize]).collect();
    part_accuracy(&placed, template_parts, truth, truth_parts)
}

/// Every template, read once per evaluation (an unreadable file is an error for the
/// pairs that need it, not for the whole run).
type Templates = HashMap<String, std::result::Result<Labelled, String>>;

fn template_points<'a>(templates: &'a Templates, id: &str) -> Result<&'a [Vec3]> {
    template_of(templates, id).map(|t| t.points.as_slice())
}

fn template_of<'a>(templates: &'a Templates, id: &str) -> Result<&'a Labelled> {
    match templates.get(id) {
        Some(Ok(p)) => Ok(p),
        Some(Err(e)) => Err(Error::invalid(format!("template {id}"), e.clone())),
        None => Err(Error::invalid(
            format!("template {id}"),
            "is not a template of the manifest",
        )),
    }
}

/// The template chosen for `target` under `selection`.
fn template_for(
    templates: &Templates,
    manifest: &Manifest,
    target: &Entry,
    selection: Selection,
    retrieved: &HashMap<String, String>,
    gt: &[Vec3],
) -> Result<String> {
    match selection {
        Selection::Retrieved => retrieved.get(&target.id).cloned().ok_or_else(|| {
            Error::invalid(format!("target {}", target.id), "has no retrieved template")
        }),
        Selection::Random => manifest
            .random_pairs
            .iter()
            .find(|p| p.target == target.id)
            .map(|p| p.template.clone())
            .ok_or_else(|| {
                Error::invalid(
                    format!("target {}", target.id),
                    "has no random pair in the manifest",
                )
            }),
        Selection::Oracle => {
            let mut best: Option<(f64, String)> = None;
            for t in manifest
                .shapes
                .iter()
                .filter(|e| e.category == target.category && e.role == Role::Template)
            {
                let cd = chamfer(
                    template_points(templates, &t.id)?,
                    gt,
                    ChamferOptions::default(),
                )?
                .distance;
                if best.as_ref().is_none_or(|(b, _)| cd < *b) {
                    best = Some((cd, t.id.clone()));
                }
            }
            best.map(|b| b.1).ok_or_else(|| {
                Error::invalid(format!("category {}", target.category), "has no template")
            })
        }
    }
}

fn score(
    root: &Path,
    templates: &Templates,
    manifest: &Manifest,
    target: &Entry,
    method: &Method,
    selection: Selection,
    options: &EvalOptions,
) -> Result<PairResult> {
    let dir = shape_dir(root, target)?;
    let truth = labelled(&dir)?;
    let gt = &truth.points;
    let template = template_for(
        templates,
        manifest,
        target,
        selection,
        &options.retrieved,
        gt,
    )?;
    let dir_of_view = dir.join("views/00");
    let camera = read_camera(dir_of_view.join("camera.json"))?;
    let template_parts = &template_of(templates, &template)?.parts;
    let partial = || {
        let path = dir_of_view.join("depth.png");
        depth_points(&read_depth(&path)?, &camera).map_err(|e| e.in_file(&path))
    };
    let prediction = |dir: &Path| points(&dir.join(format!("{}__{template}.ply", target.id)));
    let mut pose = None;
    let predicted = match method {
        Method::Identity => template_points(templates, &template)?.to_vec(),
        Method::RefineFrom { dir, options, .. } => {
            let start = prediction(dir)?;
            let ranking =
                read_view_ranking(&dir.join(format!("{}__{template}.views.json", target.id)))?;
            let rig = crate::render::camera::template_rig(ranking.len(), camera.intrinsics.width)?;
            let rotations: Vec<_> = ranking
                .iter()
                .map(|&v| rig[v].camera_from_world().rotation)
                .collect();
            let mask_path = dir_of_view.join("mask.png");
            let mask = read_mask(&mask_path)?;
            let mask = MaskTarget::new(&mask, options).map_err(|e| e.in_file(&mask_path))?;
            let refined = crate::fit::silhouette::refine(
                &start,
                &mask,
                &camera.intrinsics,
                &rotations,
                options,
            )?;
            let truth_pose = camera.camera_from_world();
            let estimate = refined.pose.camera_from_object;
            let diagonal = f64::from(crate::geometry::frame::Aabb::of(gt)?.diagonal());
            let placed = |p: &crate::render::camera::Pose| -> Vec<Vec3> {
                gt.iter().map(|&q| p.rotation * q + p.translation).collect()
            };
            let nearest =
                crate::geometry::neighbors::knn(&placed(&truth_pose), &placed(&estimate), 1)?;
            let add_s = nearest
                .sq_dists
                .iter()
                .map(|&d| f64::from(d).sqrt())
                .sum::<f64>()
                / gt.len() as f64;
            pose = Some(PoseError {
                symmetric_distance: add_s / diagonal,
                rotation_degrees: rotation_error_degrees(&estimate.rotation, &truth_pose.rotation),
                translation: f64::from(estimate.translation.distance(truth_pose.translation))
                    / diagonal,
                iou: refined.pose.iou,
                start_iou: Some(refined.start_iou),
                shape_refined: Some(refined.shape_refined),
            });
            refined.points
        }
        Method::Fit(options) => {
            fit(
                template_points(templates, &template)?,
                &partial()?,
                *options,
            )?
            .points
        }
        Method::Predictions { dir, .. } => prediction(dir)?,
        Method::FitFrom { dir, options, .. } => {
            let start = prediction(dir)?;
            refine(
                template_points(templates, &template)?,
                &start,
                &partial()?,
                *options,
            )?
            .points
        }
    };
    let mesh_cd = match template_of(templates, &template)?.surface()? {
        Some(surface) => {
            let moved = surface.deform(&predicted)?;
            let samples = sample_surface(&moved.mesh, gt.len(), 0)?;
            Some(chamfer(&samples.positions, gt, ChamferOptions::default())?.distance)
        }
        None => None,
    };
    let part_accuracy = match (template_parts, &truth.parts) {
        (Some(t), Some(g)) if t.len() == predicted.len() => {
            Some(part_accuracy(&predicted, t, gt, g)?)
        }
        _ => None,
    };
    let part_ceiling = match (template_parts, &truth.parts) {
        (Some(t), Some(g)) if part_accuracy.is_some() && t.len() == gt.len() => {
            let template = template_points(templates, &template)?;
            Some(part_ceiling(template, t, gt, g, CEILING_MISMATCH)?)
        }
        _ => None,
    };
    Ok(PairResult {
        method: method.name(),
        selection,
        target: target.id.clone(),
        template,
        category: target.category.clone(),
        seen: target.seen,
        part_accuracy,
        part_ceiling,
        pose,
        mesh_cd,
        cd: chamfer(&predicted, gt, ChamferOptions::default())?.distance,
        emd: emd(&predicted, gt, EmdOptions::default())?.distance,
        siou: silhouette_iou(&predicted, gt, &camera, options.splat_radius)?,
    })
}

/// Scores every (method, selection, test target) not yet in `results` (a JSON-lines
/// file, appended to as pairs finish), in parallel; returns the results of exactly this
/// selection (old and new; the file's other rows are kept in it, not returned) and the
/// pairs that could not be scored. `progress(done, total)` follows the work.
///
/// With the `retrieved` selection asked for, a stored `retrieved` result whose template
/// is not the one `options.retrieved` now gives its target (another network's
/// retrieval) is stale: it is left out of the returned results and its pair scored
/// again with the current template.
pub fn evaluate(
    root: &Path,
    manifest: &Manifest,
    options: &EvalOptions,
    results: &Path,
    progress: impl Fn(usize, usize) + Sync,
) -> Result<(Vec<PairResult>, Vec<Skipped>)> {
    if let Some((k, n)) = options.shard
        && (n == 0 || k >= n)
    {
        return Err(Error::invalid(
            "shard",
            format!("{k}/{n}: expected I/N with 0 <= I < N"),
        ));
    }
    options.check(manifest)?;
    // A results file (or its lock) in the dataset must not be a link out of it.
    for path in [results.to_path_buf(), ResultsLock::path(results)] {
        if path.starts_with(root) {
            crate::paths::confine(root, &path)?;
        }
    }
    if let Some(parent) = results.parent() {
        std::fs::create_dir_all(parent).map_err(|e| Error::from(e).in_file(parent))?;
    }
    // One writer per results file: a second evaluation of the same file is refused.
    let _lock = ResultsLock::take(results)?;
    let mut done = if results.exists() {
        drop_partial_line(results)?;
        merge_results(&[results.to_path_buf()])?
    } else {
        Vec::new()
    };
    if options.selections.contains(&Selection::Retrieved) {
        done.retain(|r| {
            r.selection != Selection::Retrieved
                || options
                    .retrieved
                    .get(&r.target)
                    .is_none_or(|t| *t == r.template)
        });
    }
    let targets = test_targets(manifest, options);
    let target_ids: HashSet<&str> = targets.iter().map(|t| t.id.as_str()).collect();
    done.retain(|r| options.selects(r, &target_ids));
    let seen_keys: HashSet<(String, Selection, String)> = done
        .iter()
        .map(|r| (r.method.clone(), r.selection, r.target.clone()))
        .collect();
    let mut jobs: Vec<(&Method, Selection, &Entry)> = Vec::new();
    for m in &options.methods {
        for &s in &options.selections {
            for &t in &targets {
                if !seen_keys.contains(&(m.name(), s, t.id.clone())) {
                    jobs.push((m, s, t));
                }
            }
        }
    }
    let file = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(results)
        .map_err(|e| Error::from(e).in_file(results))?;
    let file = std::sync::Mutex::new(file);
    let total = done.len() + jobs.len();
    let counter = std::sync::atomic::AtomicUsize::new(done.len());
    let templates = load_templates(root, manifest);
    let outcomes = crate::parallel::map_indices(jobs.len(), |i| {
        let (method, selection, target) = jobs[i];
        let outcome = score(
            root, &templates, manifest, target, method, selection, options,
        )
        .and_then(|r| record(&file, results, &r).map(|()| r));
        progress(
            counter.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1,
            total,
        );
        outcome.map_err(|e| Skipped {
            what: format!("{} / {:?} / {}", method.name(), selection, target.id),
            reason: e.to_string(),
        })
    });
    let mut skipped = Vec::new();
    for o in outcomes {
        match o {
            Ok(r) => done.push(r),
            Err(s) => skipped.push(s),
        }
    }
    Ok((done, skipped))
}

/// The test targets `options` selects (categories, split, limit per category, shard),
/// in manifest order.
pub fn test_targets<'a>(manifest: &'a Manifest, options: &EvalOptions) -> Vec<&'a Entry> {
    let mut per_category = HashMap::new();
    manifest
        .shapes
        .iter()
        .filter(|e| {
            e.role == Role::Test
                && options.seen.is_none_or(|seen| e.seen == seen)
                && (options.categories.is_empty() || options.categories.contains(&e.category))
        })
        .filter(|e| {
            let n = per_category.entry(e.category.clone()).or_insert(0usize);
            *n += 1;
            options.limit.is_none_or(|l| *n <= l)
        })
        .enumerate()
        .filter(|(i, _)| options.shard.is_none_or(|(k, n)| i % n == k))
        .map(|(_, e)| e)
        .collect()
}

fn load_templates(root: &Path, manifest: &Manifest) -> Templates {
    let template_ids: Vec<&Entry> = manifest
        .shapes
        .iter()
        .filter(|e| e.role == Role::Template)
        .collect();
    let loaded = crate::parallel::map_indices(template_ids.len(), |i| {
        shape_dir(root, template_ids[i])
            .and_then(|d| labelled(&d))
            .map_err(|e| e.to_string())
    });
    template_ids
        .iter()
        .map(|e| e.id.clone())
        .zip(loaded)
        .collect()
}

/// The template of each (target, selection) that `options` asks for (targets of
/// [`test_targets`]), for a caller that computes predictions before scoring them;
/// a pair whose template cannot be chosen is left out (scoring reports it).
pub fn planned_pairs(
    root: &Path,
    manifest: &Manifest,
    options: &EvalOptions,
) -> Vec<(String, Selection, String)> {
    let templates = load_templates(root, manifest);
    let targets = test_targets(manifest, options);
    let per_target = crate::parallel::map_indices(targets.len(), |i| {
        let target = targets[i];
        let gt = if options.selections.contains(&Selection::Oracle) {
            shape_dir(root, target)
                .and_then(|d| labelled(&d))
                .map(|l| l.points)
                .ok()
        } else {
            None
        };
        options
            .selections
            .iter()
            .filter_map(|&s| {
                let gt = match s {
                    Selection::Oracle => gt.as_deref()?,
                    _ => &[],
                };
                let t = template_for(&templates, manifest, target, s, &options.retrieved, gt);
                Some((target.id.clone(), s, t.ok()?))
            })
            .collect::<Vec<_>>()
    });
    per_target.into_iter().flatten().collect()
}

/// Appends one result to the results file (a whole line per write, so a crash never
/// leaves half a line behind another).
fn record(file: &std::sync::Mutex<std::fs::File>, path: &Path, r: &PairResult) -> Result<()> {
    let line = serde_json::to_string(r).map_err(|e| Error::format("JSON", e.to_string()))? + "\n";
    let mut f = file
        .lock()
        .map_err(|_| Error::invalid("results file", "a writer panicked"))?;
    f.write_all(line.as_bytes())
        .map_err(|e| Error::from(e).in_file(path))
}

/// Cuts a results file back to its last complete line, so that rows appended after an
/// interrupted write (a kill, a full disk) start on a line of their own.
fn drop_partial_line(path: &Path) -> Result<()> {
    let bytes = std::fs::read(path).map_err(|e| Error::from(e).in_file(path))?;
    if bytes.is_empty() || bytes.ends_with(b"\n") {
        return Ok(());
    }
    let keep = bytes.iter().rposition(|&b| b == b'\n').map_or(0, |i| i + 1);
    let file = std::fs::OpenOptions::new()
        .write(true)
        .open(path)
        .map_err(|e| Error::from(e).in_file(path))?;
    file.set_len(keep as u64)
        .map_err(|e| Error::from(e).in_file(path))
}

/// An exclusive lock on a results file, held while an evaluation appends to it: the
/// file `<results>.lock`, locked by the operating system (released when the process
/// ends, however it ends) and holding the holder's process id.
struct ResultsLock {
    _file: std::fs::File,
}

impl ResultsLock {
    /// `<results>.lock`.
    fn path(results: &Path) -> PathBuf {
        let mut name = results.as_os_str().to_owned();
        name.push(".lock");
        PathBuf::from(name)
    }

    fn take(results: &Path) -> Result<ResultsLock> {
        let path = ResultsLock::path(results);
        let mut file = std::fs::OpenOptions::new()
            .create(true)
            .truncate(false)
            .read(true)
            .write(true)
            .open(&path)
            .map_err(|e| Error::from(e).in_file(&path))?;
        match file.try_lock() {
            Ok(()) => {}
            Err(std::fs::TryLockError::WouldBlock) => {
                let holder = std::fs::read_to_string(&path).unwrap_or_default();
                return Err(Error::invalid(
                    results.display().to_string(),
                    format!(
                        "another evaluation (process {}) is writing these results; wait for it or use another --results file",
                        holder.trim()
                    ),
                ));
            }
            Err(std::fs::TryLockError::Error(e)) => {
                return Err(Error::from(e).in_file(&path));
            }
        }
        file.set_len(0).map_err(|e| Error::from(e).in_file(&path))?;
        write!(file, "{}", std::process::id()).map_err(|e| Error::from(e).in_file(&path))?;
        Ok(ResultsLock { _file: file })
    }
}

/// Reads a JSON-lines results file; a last line cut short by an interruption is
/// dropped (its pair is redone by the next run).
pub fn read_results(path: &Path) -> Result<Vec<PairResult>> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::from(e).in_file(path))?;
    let lines: Vec<&str> = text.lines().collect();
    let mut out = Vec::with_capacity(lines.len());
    for (i, line) in lines
        .iter()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
    {
        match serde_json::from_str::<PairResult>(line) {
            Ok(r) => {
                // Names from a results file are untrusted: each must be a plain name.
                for (what, name) in [
                    ("target", &r.target),
                    ("template", &r.template),
                    ("category", &r.category),
                ] {
                    crate::paths::check_name(what, name).map_err(|e| {
                        Error::format("results", format!("line {}: {e}", i + 1)).in_file(path)
                    })?;
                }
                r.check_values().map_err(|why| {
                    Error::format("results", format!("line {}: {why}", i + 1)).in_file(path)
                })?;
                out.push(r)
            }
            Err(_) if i + 1 == lines.len() => {}
            Err(e) => {
                return Err(Error::format("results", format!("line {}: {e}", i + 1)).in_file(path));
            }
        }
    }
    Ok(out)
}

/// The results of several files (for example the shards of one evaluation) as one
/// list, each (method, selection, target) once: by its last row, the newest (a
/// `retrieved` pair is scored again when the retrieval changes).
pub fn merge_results(paths: &[PathBuf]) -> Result<Vec<PairResult>> {
    let mut index = HashMap::new();
    let mut out: Vec<PairResult> = Vec::new();
    for p in paths {
        for r in read_results(p)? {
            match index.entry((r.method.clone(), r.selection, r.target.clone())) {
                std::collections::hash_map::Entry::Occupied(e) => {
                    let old: &PairResult = &out[*e.get()];
                    // The same pair scored again gives the same numbers; other numbers
                    // mean the file was edited or mixes two evaluations.
                    if old.template == r.template && old != &r {
                        return Err(Error::format(
                            "results",
                            format!(
                                "{} / {:?} / {} with template {} appears twice with different scores (cd {} and {}): the file mixes evaluations or was edited; remove one",
                                r.method, r.selection, r.target, r.template, old.cd, r.cd
                            ),
                        )
                        .in_file(p));
                    }
                    out[*e.get()] = r
                }
                std::collections::hash_map::Entry::Vacant(e) => {
                    e.insert(out.len());
                    out.push(r);
                }
            }
        }
    }
    Ok(out)
}

impl PairResult {
    /// Whether its scores can be scores: CD and EMD finite and at least 0, S-IoU and the
    /// part scores in [0, 1]; the error says which is not.
    pub fn check_values(&self) -> std::result::Result<(), String> {
        let distance = |v: f64| v.is_finite() && v >= 0.0;
        let share = |v: f64| (0.0..=1.0).contains(&v);
        let checks = [
            ("cd", distance(self.cd), self.cd),
            (
                "mesh_cd",
                self.mesh_cd.is_none_or(distance),
                self.mesh_cd.unwrap_or(0.0),
            ),
            ("emd", distance(self.emd), self.emd),
            ("siou", share(self.siou), self.siou),
            (
                "part_accuracy",
                self.part_accuracy.is_none_or(share),
                self.part_accuracy.unwrap_or(0.0),
            ),
            (
                "part_ceiling",
                self.part_ceiling.is_none_or(share),
                self.part_ceiling.unwrap_or(0.0),
            ),
        ];
        match checks.iter().find(|(_, ok, _)| !ok) {
            Some((name, _, v)) => Err(format!(
                "{name} is {v}, not a score (CD and EMD are at least 0, the others in [0, 1])"
            )),
            None => Ok(()),
        }
    }
}

/// One cell of the table: means over pairs, and their count.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct Cell {
    /// Mean CD.
    pub cd: f64,
    /// Mean [`PairResult::mesh_cd`], when every pair has one.
    pub mesh_cd: Option<f64>,
    /// Mean EMD.
    pub emd: f64,
    /// Mean S-IoU.
    pub siou: f64,
    /// Mean part-label accuracy over the pairs that have one (`None` when none has).
    pub part_accuracy: Option<f64>,
    /// Mean [`PairResult::part_ceiling`] over the pairs that have one.
    pub part_ceiling: Option<f64>,
    /// The median pose errors of the pairs with a [`PoseError`].
    pub pose: Option<PoseMedians>,
    /// Pairs averaged.
    pub pairs: usize,
}

/// The median of `values` (the mean of the middle two for an even count); `None` when
/// empty.
pub fn median(mut values: Vec<f64>) -> Option<f64> {
    values.sort_by(f64::total_cmp);
    let n = values.len();
    (n > 0).then(|| {
        if n % 2 == 1 {
            values[n / 2]
        } else {
            0.5 * (values[n / 2 - 1] + values[n / 2])
        }
    })
}

/// The medians of pose errors.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct PoseMedians {
    /// Of [`PoseError::rotation_degrees`].
    pub rotation_degrees: f64,
    /// Of [`PoseError::translation`].
    pub translation: f64,
    /// Of [`PoseError::symmetric_distance`].
    pub symmetric_distance: f64,
    /// Poses.
    pub pairs: usize,
}

/// The medians of the poses of `rows` (`None` when none has one).
fn pose_medians<'a>(rows: impl Iterator<Item = &'a PairResult>) -> Option<PoseMedians> {
    let poses: Vec<PoseError> = rows.filter_map(|r| r.pose).collect();
    let of = |f: fn(&PoseError) -> f64| median(poses.iter().map(f).collect());
    Some(PoseMedians {
        rotation_degrees: of(|p| p.rotation_degrees)?,
        translation: of(|p| p.translation)?,
        symmetric_distance: of(|p| p.symmetric_distance)?,
        pairs: poses.len(),
    })
}

/// The median pose errors of `method` per category (its rows with a pose), by name.
pub fn pose_by_category(results: &[PairResult], method: &str) -> Vec<(String, PoseMedians)> {
    let mut categories: Vec<&str> = results
        .iter()
        .filter(|r| r.method == method && r.pose.is_some())
        .map(|r| r.category.as_str())
        .collect();
    categories.sort_unstable();
    categories.dedup();
    categories
        .into_iter()
        .filter_map(|c| {
            let rows = results
                .iter()
                .filter(|r| r.method == method && r.category == c);
            Some((c.to_owned(), pose_medians(rows)?))
        })
        .collect()
}

/// A mean and its standard error.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct MeanSe {
    /// The sample mean.
    pub mean: f64,
    /// The standard error of the mean: the sample standard deviation (n - 1) over sqrt(n).
    pub se: f64,
}

impl MeanSe {
    /// Of `values` (at least two).
    fn of(values: &[f64]) -> MeanSe {
        let n = values.len() as f64;
        let mean = values.iter().sum::<f64>() / n;
        let var = values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1.0);
        MeanSe {
            mean,
            se: (var / n).sqrt(),
        }
    }
}

/// A method's scores minus a base method's on the same (target, template) pairs.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Paired {
    /// Pairs both methods scored.
    pub pairs: usize,
    /// CD of the method minus the base's (canonical units).
    pub cd: MeanSe,
    /// EMD of the method minus the base's.
    pub emd: MeanSe,
    /// The share of pairs where the method's CD is lower.
    pub better_cd: f64,
}

/// `method` against `base` over the (target, template) pairs both scored under
/// (`seen`, `selection`); `None` below two shared pairs (no standard error).
pub fn paired(
    results: &[PairResult],
    method: &str,
    base: &str,
    seen: bool,
    selection: Selection,
) -> Option<Paired> {
    let of = |m: &str| -> HashMap<(&str, &str), &PairResult> {
        results
            .iter()
            .filter(|r| r.method == m && r.seen == seen && r.selection == selection)
            .map(|r| ((r.target.as_str(), r.template.as_str()), r))
            .collect()
    };
    let (rows, base) = (of(method), of(base));
    let shared: Vec<(&PairResult, &PairResult)> = rows
        .iter()
        .filter_map(|(k, r)| Some((*r, *base.get(k)?)))
        .collect();
    if shared.len() < 2 {
        return None;
    }
    let diff = |f: fn(&PairResult) -> f64| -> Vec<f64> {
        shared.iter().map(|(a, b)| f(a) - f(b)).collect()
    };
    Some(Paired {
        pairs: shared.len(),
        cd: MeanSe::of(&diff(|r| r.cd)),
        emd: MeanSe::of(&diff(|r| r.emd)),
        better_cd: shared.iter().filter(|(a, b)| a.cd < b.cd).count() as f64 / shared.len() as f64,
    })
}

/// The mean scores of `method` over the pairs of (`seen`, `selection`).
pub fn cell(results: &[PairResult], method: &str, seen: bool, selection: Selection) -> Cell {
    let rows: Vec<&PairResult> = results
        .iter()
        .filter(|r| r.method == method && r.seen == seen && r.selection == selection)
        .collect();
    let n = rows.len();
    if n == 0 {
        return Cell::default();
    }
    let mean = |f: fn(&PairResult) -> f64| rows.iter().map(|r| f(r)).sum::<f64>() / n as f64;
    let mean_of = |f: fn(&PairResult) -> Option<f64>| {
        let values: Vec<f64> = rows.iter().filter_map(|r| f(r)).collect();
        (!values.is_empty()).then(|| values.iter().sum::<f64>() / values.len() as f64)
    };
    Cell {
        cd: mean(|r| r.cd),
        mesh_cd: rows
            .iter()
            .all(|r| r.mesh_cd.is_some())
            .then(|| mean(|r| r.mesh_cd.unwrap_or(0.0))),
        emd: mean(|r| r.emd),
        siou: mean(|r| r.siou),
        part_accuracy: mean_of(|r| r.part_accuracy),
        part_ceiling: mean_of(|r| r.part_ceiling),
        pose: pose_medians(rows.iter().copied()),
        pairs: n,
    }
}
