//! The procedural dataset of the paper's protocol (feature `io`): per seen category,
//! `shapes_per_category` shapes of which `templates` are templates and the rest are
//! split 9:1 into train and test targets; per unseen category 5 templates and 20 test
//! targets. Templates get K views, targets one random view; every shape gets its mesh
//! and N surface points with part labels. The layout is described in docs/DATASET.md.
//!
//! Generation is deterministic for a seed and resumable: each shape is written to a
//! temporary folder and renamed into place when complete, and a rerun skips the shapes
//! that are there.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::data::appearance::{Appearance, Style, render_fixed};
use crate::data::shapes::{Category, generate};
use crate::error::{Error, Result};
use crate::geometry::cloud::{PointCloud, Scalars};
use crate::geometry::sampling::sample_surface;
use crate::io::npy::{NpyArray, NpyData, write_npy};
use crate::io::ply::{Encoding, write_ply};
use crate::render::camera::{Intrinsics, random_view, template_views};
use crate::rng::Rng;

/// What to generate.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DatasetConfig {
    /// Seed of everything.
    pub seed: u64,
    /// Shapes per seen category.
    pub shapes_per_category: usize,
    /// Templates per seen category.
    pub templates: usize,
    /// Templates per unseen category.
    pub unseen_templates: usize,
    /// Targets per unseen category.
    pub unseen_targets: usize,
    /// Image side, pixels.
    pub resolution: u32,
    /// Surface points per shape (N).
    pub points: usize,
    /// Points of the dense ground-truth sample of targets.
    pub dense_points: usize,
    /// Views per template (K).
    pub views: usize,
    /// Vertical field of view of every camera, degrees.
    pub fov_degrees: f32,
    /// Distance of the template cameras from the object centre (canonical units).
    pub camera_distance: f32,
    /// Bound `a` of the random stretch of training targets: each axis is scaled by
    /// `exp(u)`, `u ~ U[-a, a]`, before the shape is put in the canonical frame, so that
    /// a network must read proportions from the image rather than from the category.
    /// 0 (the default) stretches nothing; templates and test targets are never stretched.
    #[serde(default)]
    pub aspect_jitter: f32,
    /// Extra seen categories beyond the paper's split ([`Category::extra`]), for training
    /// on more categories; they are generated like the seen ones, after the paper's, in
    /// [`Category::ALL`] order whatever the order given. None by default.
    #[serde(default, deserialize_with = "extra_categories")]
    pub extra_categories: Vec<Category>,
    /// How the views look ([`Appearance`]); manifests written before it was recorded
    /// are `parts`.
    #[serde(default)]
    pub appearance: Appearance,
    /// The axis imported meshes call up ([`UpAxis`]); `y` (the canonical frame's, and
    /// glTF's and ShapeNet's) by default and then left out of the manifest.
    #[serde(default, skip_serializing_if = "UpAxis::is_y")]
    pub up: UpAxis,
}

/// The up axis of a mesh source. The canonical frame's up is +y; a `z`-up mesh (STL and
/// OFF from CAD, Blender's exports) is turned by -90 degrees about x, so that its +z
/// becomes +y and its +y becomes -z.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum UpAxis {
    /// +y is up: nothing is turned.
    #[default]
    Y,
    /// +z is up.
    Z,
}

impl UpAxis {
    fn is_y(&self) -> bool {
        *self == UpAxis::Y
    }

    /// `p` turned so that this axis points along +y.
    pub fn to_y_up(self, p: glam::Vec3) -> glam::Vec3 {
        match self {
            UpAxis::Y => p,
            UpAxis::Z => glam::Vec3::new(p.x, p.z, -p.y),
        }
    }
}

impl std::str::FromStr for UpAxis {
    type Err = Error;
    fn from_str(s: &str) -> Result<UpAxis> {
        match s {
            "y" => Ok(UpAxis::Y),
            "z" => Ok(UpAxis::Z),
            other => Err(Error::invalid(
                "up axis",
                format!("{other:?} (expected y or z)"),
            )),
        }
    }
}

/// `extra_categories` as a list of names, or as the flag of manifests written when there
/// were four extra categories (`true`: lamp, display, loudspeaker, watercraft).
fn extra_categories<'de, D: serde::Deserializer<'de>>(
    d: D,
) -> std::result::Result<Vec<Category>, D::Error> {
    #[derive(Deserialize)]
    #[serde(untagged)]
    enum Given {
        Flag(bool),
        Names(Vec<Category>),
    }
    Ok(match Given::deserialize(d)? {
        Given::Flag(false) => Vec::new(),
        Given::Flag(true) => vec![
            Category::Lamp,
            Category::Display,
            Category::Loudspeaker,
            Category::Watercraft,
        ],
        Given::Names(names) => names,
    })
}

/// Points a shape may be sampled at (`points`, `dense_points`): 2^24, about 400 MB of
/// points, normals and labels per shape being written, one per thread.
pub const MAX_POINTS: usize = 1 << 24;
/// Shapes per category a plan may hold (ShapeNet's largest category has about 8 000):
/// the manifest lists every one.
pub const MAX_SHAPES_PER_CATEGORY: usize = 100_000;
/// Views per shape.
pub const MAX_VIEWS: usize = 1024;

impl DatasetConfig {
    /// Checks the settings every dataset needs, before anything is written.
    fn check(&self) -> Result<()> {
        if self.views == 0 || self.points == 0 || self.dense_points == 0 || self.resolution == 0 {
            return Err(Error::invalid(
                "dataset settings",
                "views, points and resolution must be positive",
            ));
        }
        for (what, value, limit) in [
            ("points", self.points, MAX_POINTS),
            ("dense_points", self.dense_points, MAX_POINTS),
            (
                "shapes_per_category",
                self.shapes_per_category,
                MAX_SHAPES_PER_CATEGORY,
            ),
            ("views", self.views, MAX_VIEWS),
        ] {
            if value > limit {
                return Err(Error::invalid(
                    what,
                    format!("{value} is more than the limit of {limit}"),
                ));
            }
        }
        let pixels = u64::from(self.resolution).pow(2);
        if pixels > crate::io::image::max_pixels() {
            return Err(Error::invalid(
                "resolution",
                format!(
                    "{0} x {0} images exceed the image limit of {1} pixels (GODEFORM_MAX_IMAGE_PIXELS), which readers would refuse",
                    self.resolution,
                    crate::io::image::max_pixels()
                ),
            ));
        }
        if let Some(c) = self.extra_categories.iter().find(|c| !c.extra()) {
            return Err(Error::invalid(
                "extra_categories",
                format!(
                    "{} is one of the paper's categories, not an extra one (expected some of {})",
                    c.name(),
                    Category::extras()
                        .map(|c| c.name())
                        .collect::<Vec<_>>()
                        .join(", ")
                ),
            ));
        }
        if !(0.0..=1.0).contains(&self.aspect_jitter) {
            return Err(Error::invalid(
                "aspect_jitter",
                format!("must be in [0, 1], got {}", self.aspect_jitter),
            ));
        }
        Ok(())
    }
}

impl Default for DatasetConfig {
    fn default() -> Self {
        DatasetConfig {
            seed: 0,
            shapes_per_category: 500,
            templates: 50,
            unseen_templates: 5,
            unseen_targets: 20,
            resolution: 512,
            points: 1024,
            dense_points: 16384,
            views: 16,
            fov_degrees: crate::render::camera::TEMPLATE_FOV_DEGREES,
            camera_distance: crate::render::camera::TEMPLATE_DISTANCE,
            aspect_jitter: 0.0,
            extra_categories: Vec::new(),
            appearance: Appearance::Random,
            up: UpAxis::Y,
        }
    }
}

/// A shape's role in the protocol.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Role {
    /// A category template (K views).
    Template,
    /// A training target (one view).
    Train,
    /// A test target (one view).
    Test,
}

/// One shape of the dataset.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Entry {
    /// Folder name under `shapes/<category>/`, e.g. `chair_0007`.
    pub id: String,
    /// Category name.
    pub category: String,
    /// Whether the category is seen in training.
    pub seen: bool,
    /// Template or target split.
    pub role: Role,
    /// Generator seed of the shape.
    pub shape_seed: u64,
    /// Structural variant (`"imported"` for imported meshes).
    pub variant: String,
    /// For an imported shape, its mesh file relative to the import root.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub source: Option<String>,
    /// Per-axis (x, y, z) scale applied before the canonical frame (see
    /// [`DatasetConfig::aspect_jitter`]); none for an unstretched shape.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub stretch: Option<[f32; 3]>,
}

/// A (target, template) pair of the random template setting.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Pair {
    /// Target id.
    pub target: String,
    /// Template id (same category).
    pub template: String,
}

/// `manifest.json`: the settings, every shape, and the random-setting pairs.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    /// Layout version.
    pub version: u32,
    /// The settings it was generated with.
    pub config: DatasetConfig,
    /// Every shape, templates first within each category.
    pub shapes: Vec<Entry>,
    /// For each test target, its seeded random template.
    pub random_pairs: Vec<Pair>,
    /// For an imported dataset, the folder the meshes came from.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub source_root: Option<String>,
    /// Imported shape folders without a mesh file, skipped.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub skipped: Vec<String>,
    /// Imported mesh files that could not be read, skipped: (file relative to the import
    /// root, the reader's error).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub unreadable: Vec<(String, String)>,
}

/// The shape list and pairs of `config` (no files).
pub fn plan(config: &DatasetConfig) -> Result<Manifest> {
    if config.templates == 0 || config.templates >= config.shapes_per_category {
        return Err(Error::invalid(
            "templates",
            format!(
                "must be between 1 and shapes_per_category - 1 = {}",
                config.shapes_per_category.saturating_sub(1)
            ),
        ));
    }
    config.check()?;
    let mut shapes = Vec::new();
    let mut random_pairs = Vec::new();
    let mut rng = Rng::new(config.seed ^ 0x005E_ED0F_DA7A);
    let categories = Category::ALL
        .into_iter()
        .filter(|c| !c.extra() || config.extra_categories.contains(c));
    for category in categories {
        let (total, templates) = if category.seen() {
            (config.shapes_per_category, config.templates)
        } else {
            (
                config.unseen_templates + config.unseen_targets,
                config.unseen_templates,
            )
        };
        let mut category_templates = Vec::new();
        for i in 0..total {
            let shape_seed = config
                .seed
                .wrapping_mul(1_000_003)
                .wrapping_add((category as u64) << 32 | i as u64);
            let role = role_of(i, templates, category.seen());
            let id = format!("{}_{i:04}", category.name());
            let variant = crate::data::shapes::variant(category, shape_seed).to_owned();
            if role == Role::Template {
                category_templates.push(id.clone());
            }
            if role == Role::Test {
                let t = &category_templates[rng.below(category_templates.len() as u64) as usize];
                random_pairs.push(Pair {
                    target: id.clone(),
                    template: t.clone(),
                });
            }
            shapes.push(Entry {
                id,
                category: category.name().to_owned(),
                seen: category.seen(),
                role,
                shape_seed,
                variant,
                source: None,
                stretch: stretch_of(config, role, shape_seed),
            });
        }
    }
    Ok(Manifest {
        version: MANIFEST_VERSION,
        config: config.clone(),
        shapes,
        random_pairs,
        source_root: None,
        skipped: Vec::new(),
        unreadable: Vec::new(),
    })
}

/// The role of shape `i` of a category with `templates` templates: templates first,
/// then targets, every tenth a test target (all of them in an unseen category).
fn role_of(i: usize, templates: usize, seen: bool) -> Role {
    if i < templates {
        Role::Template
    } else if !seen || (i - templates) % 10 == 9 {
        Role::Test
    } else {
        Role::Train
    }
}

/// The seeded stretch of a shape: a training target's when `aspect_jitter > 0`, else none.
fn stretch_of(config: &DatasetConfig, role: Role, shape_seed: u64) -> Option<[f32; 3]> {
    if role != Role::Train || config.aspect_jitter == 0.0 {
        return None;
    }
    let mut rng = Rng::new(shape_seed ^ 3);
    let a = f64::from(config.aspect_jitter);
    Some([(); 3].map(|_| ((2.0 * rng.next_f64() - 1.0) * a).exp() as f32))
}

/// The mesh file of an imported shape folder: `model.<ext>` for the extensions of
/// [`crate::io::MESH_EXTENSIONS`] in their order, or ShapeNetCore v2's
/// `models/model_normalized.obj`.
fn find_mesh(dir: &Path) -> Option<PathBuf> {
    crate::io::MESH_EXTENSIONS
        .iter()
        .map(|ext| dir.join(format!("model.{ext}")))
        .chain([dir.join("models/model_normalized.obj")])
        .find(|p| p.is_file())
}

/// Sorted subfolders of `d`, hidden ones left out.
fn subfolders(d: &Path) -> Result<Vec<PathBuf>> {
    let mut out: Vec<PathBuf> = std::fs::read_dir(d)
        .map_err(|e| Error::from(e).in_file(d))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.is_dir()
                && !p
                    .file_name()
                    .is_some_and(|n| n.to_string_lossy().starts_with('.'))
        })
        .collect();
    out.sort();
    Ok(out)
}

/// Roles given per shape, `"<category>/<id>"` -> role (`dataset import --splits FILE`):
/// a published split, or the real corpus's split by source family (docs/DATASET.md).
pub type Splits = std::collections::BTreeMap<String, Role>;

/// Reads a splits file: one JSON object of `"<category>/<id>": "template" | "train" |
/// "test"`; errors name the file and the entry.
pub fn read_splits(path: &Path) -> Result<Splits> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::from(e).in_file(path))?;
    crate::io::parse_json("splits JSON", &text).map_err(|e| e.in_file(path))
}

/// The shape list of a folder of meshes laid out as `<category>/<id>/model.obj` (or
/// `.ply`), ShapeNet style: categories and ids in sorted order; the categories named in
/// `unseen` get `config.unseen_templates` templates and only test targets, the others
/// `config.templates` templates and a 9:1 train/test split. With `splits`, every shape
/// has the role the file gives it (an unseen category's training targets become test
/// targets), templates first, and the template counts are not used.
pub fn plan_import(
    meshes: &Path,
    config: &DatasetConfig,
    unseen: &[String],
    splits: Option<&Splits>,
) -> Result<Manifest> {
    config.check()?;
    let name = |p: &Path| {
        p.file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default()
    };
    let rel = |p: &Path| {
        p.strip_prefix(meshes)
            .unwrap_or(p)
            .to_string_lossy()
            .into_owned()
    };
    let (mut shapes, mut random_pairs, mut skipped) = (Vec::new(), Vec::new(), Vec::new());
    let mut unreadable = Vec::new();
    let mut rng = Rng::new(config.seed ^ 0x0001_4D90_47ED);
    for (c, cat_dir) in subfolders(meshes)?.iter().enumerate() {
        let category = name(cat_dir);
        let seen = !unseen.contains(&category);
        let templates = if seen {
            config.templates
        } else {
            config.unseen_templates
        };
        let mut found = Vec::new();
        for dir in subfolders(cat_dir)? {
            match find_mesh(&dir) {
                // A mesh that does not read is skipped with its reason, not fatal.
                Some(mesh) => match crate::io::read_mesh(&mesh) {
                    Ok(_) => found.push((name(&dir), rel(&mesh))),
                    Err(e) => unreadable.push((rel(&mesh), e.to_string())),
                },
                None => skipped.push(rel(&dir)),
            }
        }
        let assigned = match splits {
            None => {
                if found.len() <= templates {
                    return Err(Error::invalid(
                        cat_dir.display().to_string(),
                        format!(
                            "has {} meshes; {templates} templates need at least one more",
                            found.len()
                        ),
                    ));
                }
                let roles = (0..found.len()).map(|i| role_of(i, templates, seen));
                found.into_iter().zip(roles).collect()
            }
            Some(splits) => split_roles(cat_dir, &category, seen, found, splits)?,
        };
        let mut category_templates = Vec::new();
        for (i, ((id, source), role)) in assigned.into_iter().enumerate() {
            let shape_seed = config
                .seed
                .wrapping_mul(1_000_003)
                .wrapping_add(((c as u64) << 32) | i as u64);
            if role == Role::Template {
                category_templates.push(id.clone());
            } else if role == Role::Test {
                let t = &category_templates[rng.below(category_templates.len() as u64) as usize];
                random_pairs.push(Pair {
                    target: id.clone(),
                    template: t.clone(),
                });
            }
            shapes.push(Entry {
                id,
                category: category.clone(),
                seen,
                role,
                shape_seed,
                variant: "imported".into(),
                source: Some(source),
                stretch: stretch_of(config, role, shape_seed),
            });
        }
    }
    if shapes.is_empty() {
        return Err(Error::invalid(
            meshes.display().to_string(),
            format!(
                "has no <category>/<id>/model.<ext> mesh (.{})",
                crate::io::MESH_EXTENSIONS.join(", .")
            ),
        ));
    }
    Ok(Manifest {
        version: MANIFEST_VERSION,
        config: config.clone(),
        shapes,
        random_pairs,
        source_root: Some(meshes.display().to_string()),
        skipped,
        unreadable,
    })
}

/// The shapes of one category with the roles `splits` gives them, templates first (then
/// id order); an unseen category's training targets become test targets. Every shape
/// must be in `splits`, and the category needs a template and a target.
fn split_roles(
    cat_dir: &Path,
    category: &str,
    seen: bool,
    found: Vec<(String, String)>,
    splits: &Splits,
) -> Result<Vec<((String, String), Role)>> {
    let mut out = Vec::with_capacity(found.len());
    for (id, source) in found {
        let key = format!("{category}/{id}");
        let role = match splits.get(&key) {
            Some(Role::Train) if !seen => Role::Test,
            Some(&role) => role,
            None => {
                return Err(Error::invalid(
                    "--splits",
                    format!("has no role for {key} (every imported shape needs one)"),
                ));
            }
        };
        out.push(((id, source), role));
    }
    out.sort_by_key(|(_, role)| *role != Role::Template);
    let templates = out.iter().filter(|(_, r)| *r == Role::Template).count();
    if templates == 0 || templates == out.len() {
        return Err(Error::invalid(
            cat_dir.display().to_string(),
            format!(
                "has {templates} templates and {} targets in --splits; it needs at least one of each",
                out.len() - templates
            ),
        ));
    }
    Ok(out)
}

/// The folder of a shape, `root/shapes/<category>/<id>`: its names are checked and,
/// when it exists, it and every symlink in it (its files, `views/NN/` files) must stay
/// inside `root` once symlinks are followed ([`crate::paths::join_under`],
/// [`crate::paths::confine_tree`]); every path built from a manifest goes through here.
pub fn shape_dir(root: &Path, entry: &Entry) -> Result<PathBuf> {
    let dir = crate::paths::join_under(root, "shape", &["shapes", &entry.category, &entry.id])?;
    crate::paths::confine_tree(root, &dir, 3)?;
    Ok(dir)
}

/// The manifest layout version this crate reads and writes.
pub const MANIFEST_VERSION: u32 = 1;

impl Manifest {
    /// Checks what a manifest from elsewhere may hold, since a dataset is untrusted
    /// input: the layout version; every category and id a plain file name
    /// ([`crate::paths::check_name`]), ids unique within a category; every pair naming shapes of the
    /// manifest; imported sources relative paths inside the import root. The error names
    /// the first offending entry. (Imported ids may repeat across categories: a folder
    /// name is unique within its category.)
    pub fn validate(&self) -> Result<()> {
        if self.version != MANIFEST_VERSION {
            return Err(Error::invalid(
                "manifest version",
                format!(
                    "{} (this godeform reads version {MANIFEST_VERSION})",
                    self.version
                ),
            ));
        }
        let mut ids = std::collections::HashSet::new();
        for (i, e) in self.shapes.iter().enumerate() {
            let what = |field: &str| format!("shapes[{i}].{field}");
            crate::paths::check_name(&what("category"), &e.category)?;
            crate::paths::check_name(&what("id"), &e.id)?;
            if let Some(source) = &e.source {
                crate::paths::check_relative(&what("source"), source)?;
            }
            if !ids.insert((e.category.as_str(), e.id.as_str())) {
                return Err(Error::invalid(
                    what("id"),
                    format!("{:?} appears twice in category {:?}", e.id, e.category),
                ));
            }
        }
        let names: std::collections::HashSet<&str> =
            self.shapes.iter().map(|e| e.id.as_str()).collect();
        for (i, p) in self.random_pairs.iter().enumerate() {
            for (field, id) in [("target", &p.target), ("template", &p.template)] {
                if !names.contains(id.as_str()) {
                    return Err(Error::invalid(
                        format!("random_pairs[{i}].{field}"),
                        format!("{id:?} is not a shape of the manifest"),
                    ));
                }
            }
        }
        Ok(())
    }
}

/// Reads and validates ([`Manifest::validate`]) `root/manifest.json`; errors name the file.
pub fn read_manifest(root: &Path) -> Result<Manifest> {
    read_manifest_file(&root.join("manifest.json"))
}

/// A manifest file (`manifest.json`, or a shard's), read and validated.
fn read_manifest_file(path: &Path) -> Result<Manifest> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::from(e).in_file(path))?;
    parse_manifest(&text).map_err(|e| e.in_file(path))
}

/// Parses and validates a manifest's JSON text, as [`read_manifest`] reads the file.
pub fn parse_manifest(text: &str) -> Result<Manifest> {
    let manifest: Manifest = crate::io::parse_json("manifest", text)?;
    manifest.validate()?;
    Ok(manifest)
}

/// The part name of each point of a shape folder `dir`'s `cloud` (its `points.ply`): the
/// `part` property indexing `dir/parts.json`'s names. `None` when the cloud has no `part`
/// property or the folder no `parts.json`; a `parts.json` that is not a list of names, or
/// a label past its end, is an error naming the file.
pub fn point_parts(dir: &Path, cloud: &PointCloud) -> Result<Option<Vec<String>>> {
    let names_path = dir.join("parts.json");
    let Some(labels) = cloud.property("part") else {
        return Ok(None);
    };
    if !names_path.is_file() {
        return Ok(None);
    }
    let text =
        std::fs::read_to_string(&names_path).map_err(|e| Error::from(e).in_file(&names_path))?;
    let names: Vec<String> =
        crate::io::parse_json("part names", &text).map_err(|e| e.in_file(&names_path))?;
    (0..cloud.len())
        .map(|i| {
            labels
                .get_f64(i)
                .filter(|l| *l >= 0.0 && l.fract() == 0.0)
                .and_then(|l| names.get(l as usize).cloned())
                .ok_or_else(|| {
                    Error::invalid(
                        dir.join("points.ply").display().to_string(),
                        format!(
                            "point {i} has part label {:?}, not one of the {} names of parts.json",
                            labels.get_f64(i),
                            names.len()
                        ),
                    )
                })
        })
        .collect::<Result<Vec<_>>>()
        .map(Some)
}

/// The part labels of an imported mesh: `face_parts.npy` (one uint32 per face, an index
/// into `parts.json`'s names) and `parts.json` beside it, as `scripts/real_corpus.py`
/// writes them and a generated shape folder holds them; one part `mesh` when the folder
/// has neither. Either alone, or labels that do not fit the mesh, are an error naming
/// the file.
fn imported_parts(mesh: &Path, faces: usize) -> Result<(Vec<u32>, Vec<String>)> {
    let dir = mesh.parent().unwrap_or(Path::new("."));
    let (labels, names) = (dir.join("face_parts.npy"), dir.join("parts.json"));
    match (labels.is_file(), names.is_file()) {
        (false, false) => return Ok((vec![0; faces], vec!["mesh".to_owned()])),
        (true, false) | (false, true) => {
            return Err(Error::invalid(
                dir.display().to_string(),
                "has one of face_parts.npy and parts.json without the other",
            ));
        }
        (true, true) => {}
    }
    let text = std::fs::read_to_string(&names).map_err(|e| Error::from(e).in_file(&names))?;
    let parts: Vec<String> =
        crate::io::parse_json("part names", &text).map_err(|e| e.in_file(&names))?;
    let array = crate::io::npy::read_npy(&labels)?;
    let face_parts = match (&array.shape[..], array.data) {
        ([n], NpyData::U32(v)) if *n == faces => v,
        (shape, _) => {
            return Err(Error::invalid(
                labels.display().to_string(),
                format!(
                    "has shape {shape:?}; expected ({faces},) uint32, one label per face of {}",
                    mesh.display()
                ),
            ));
        }
    };
    if let Some(bad) = face_parts.iter().find(|&&p| p as usize >= parts.len()) {
        return Err(Error::invalid(
            labels.display().to_string(),
            format!(
                "holds label {bad}, but {} names {} parts",
                names.display(),
                parts.len()
            ),
        ));
    }
    Ok((face_parts, parts))
}

/// Writes one shape's files into its folder (through a temporary folder renamed into
/// place, so a folder that exists is complete).
pub fn write_shape(root: &Path, entry: &Entry, manifest: &Manifest) -> Result<()> {
    let config = &manifest.config;
    // The surface with a part label per face: generated, or an imported mesh (its
    // folder's labels when it has them, else one part).
    let (mut mesh, face_parts, parts) = match (&entry.source, &manifest.source_root) {
        (Some(source), Some(source_root)) => {
            let path = Path::new(source_root).join(source);
            let mut mesh = crate::io::read_mesh(&path)?;
            for p in &mut mesh.vertices.positions {
                *p = config.up.to_y_up(*p);
            }
            crate::geometry::frame::normalize(&mut mesh.vertices.positions)?;
            mesh.vertices.normals = None;
            let (face_parts, parts) = imported_parts(&path, mesh.faces.len())?;
            (mesh, face_parts, parts)
        }
        _ => {
            let shape = generate(entry.category.parse()?, entry.shape_seed)?;
            (shape.mesh, shape.face_parts, shape.parts)
        }
    };
    if let Some(stretch) = entry.stretch {
        let scale = glam::Vec3::from_array(stretch);
        for p in &mut mesh.vertices.positions {
            *p *= scale;
        }
        crate::geometry::frame::normalize(&mut mesh.vertices.positions)?;
        mesh.vertices.normals = None;
    }
    let final_dir = shape_dir(root, entry)?;
    let tmp = final_dir.with_file_name(format!(".{}.partial", entry.id));
    if tmp.exists() {
        std::fs::remove_dir_all(&tmp).map_err(|e| Error::from(e).in_file(&tmp))?;
    }
    let mkdir = |p: &Path| std::fs::create_dir_all(p).map_err(|e| Error::from(e).in_file(p));
    mkdir(&tmp)?;
    write_ply(tmp.join("mesh.ply"), &mesh, Encoding::BinaryLittleEndian)?;
    write_npy(
        tmp.join("face_parts.npy"),
        &NpyArray::new(vec![face_parts.len()], NpyData::U32(face_parts.clone()))?,
    )?;
    std::fs::write(
        tmp.join("parts.json"),
        serde_json::to_string(&parts).map_err(|e| Error::format("JSON", e.to_string()))?,
    )
    .map_err(|e| Error::from(e).in_file(tmp.join("parts.json")))?;
    // Points with normals and part labels; the dense sample without normals, to keep it small.
    let labelled = |count: usize, seed: u64, normals: bool| -> Result<PointCloud> {
        let s = sample_surface(&mesh, count, seed)?;
        let mut cloud = PointCloud {
            positions: s.positions,
            normals: normals.then_some(s.normals),
            ..Default::default()
        };
        // As int, the signed type every PLY reader keeps (Open3D's tensor reader drops
        // uint properties); part labels are small.
        cloud.set_property(
            "part",
            Scalars::I32(
                s.faces
                    .iter()
                    .map(|&f| face_parts[f as usize] as i32)
                    .collect(),
            ),
        )?;
        Ok(cloud)
    };
    let save_cloud = |name: &str, cloud: PointCloud| {
        write_ply(
            tmp.join(name),
            &crate::TriMesh {
                vertices: cloud,
                faces: Vec::new(),
            },
            Encoding::BinaryLittleEndian,
        )
    };
    save_cloud(
        "points.ply",
        labelled(config.points, entry.shape_seed, true)?,
    )?;
    if entry.role != Role::Template {
        save_cloud(
            "dense.ply",
            labelled(config.dense_points, entry.shape_seed ^ 1, false)?,
        )?;
    }
    let k = Intrinsics::from_fov(config.fov_degrees, config.resolution, config.resolution)?;
    let views: Vec<(crate::render::camera::Camera, Option<Style>)> = match entry.role {
        Role::Template => template_views(config.views, config.camera_distance, k)?
            .into_iter()
            .map(|c| (c, None))
            .collect(),
        _ => {
            let camera = random_view(
                &mut Rng::new(entry.shape_seed ^ 2),
                config.camera_distance,
                k,
            )?;
            match config.appearance {
                Appearance::Random => {
                    let style = Style::draw(&mut Rng::new(entry.shape_seed ^ 5), parts.len());
                    vec![(style.camera.apply(&camera), Some(style))]
                }
                _ => vec![(camera, None)],
            }
        }
    };
    for (v, (camera, style)) in views.iter().enumerate() {
        let dir = tmp.join("views").join(format!("{v:02}"));
        mkdir(&dir)?;
        let r = match style {
            Some(style) => style.render(&mesh, &face_parts, camera)?,
            None => render_fixed(
                &mesh,
                &face_parts,
                config.appearance.template_views(),
                camera,
            )?,
        };
        crate::io::image::write_rgb(dir.join("rgb.png"), &r.rgb)?;
        crate::io::image::write_depth(dir.join("depth.png"), &r.depth)?;
        crate::io::image::write_mask(dir.join("mask.png"), &r.mask)?;
        crate::io::camera_json::write_camera(dir.join("camera.json"), camera)?;
    }
    if final_dir.exists() {
        std::fs::remove_dir_all(&final_dir).map_err(|e| Error::from(e).in_file(&final_dir))?;
    }
    std::fs::rename(&tmp, &final_dir).map_err(|e| Error::from(e).in_file(&final_dir))
}

/// Whether `dir` holds every file [`write_shape`] writes for `entry`.
fn shape_complete(dir: &Path, entry: &Entry, config: &DatasetConfig) -> bool {
    let views = if entry.role == Role::Template {
        config.views
    } else {
        1
    };
    let mut files: Vec<PathBuf> = ["mesh.ply", "face_parts.npy", "parts.json", "points.ply"]
        .iter()
        .map(|f| dir.join(f))
        .collect();
    if entry.role != Role::Template {
        files.push(dir.join("dense.ply"));
    }
    for v in 0..views {
        let view = dir.join("views").join(format!("{v:02}"));
        files.extend(["rgb.png", "depth.png", "mask.png", "camera.json"].map(|f| view.join(f)));
    }
    files.iter().all(|f| f.is_file())
}

/// Generates (or resumes) the procedural dataset of `config` at `root`; see [`build`].
pub fn generate_dataset(
    root: &Path,
    config: &DatasetConfig,
    progress: impl Fn(usize, usize, &str) + Sync,
) -> Result<Manifest> {
    build(root, plan(config)?, None, progress)
}

/// Imports (or resumes importing) the meshes under `meshes` into a dataset at `root`;
/// see [`plan_import`] and [`build`].
pub fn import_dataset(
    meshes: &Path,
    root: &Path,
    config: &DatasetConfig,
    unseen: &[String],
    progress: impl Fn(usize, usize, &str) + Sync,
) -> Result<Manifest> {
    build(
        root,
        plan_import(meshes, config, unseen, None)?,
        None,
        progress,
    )
}

/// One of `count` jobs a build is spread over (`--shard I/N`, a cluster's job array):
/// it writes the shapes at positions `index`, `index + count`, ... of the manifest.
pub type Shard = (usize, usize);

/// Writes the dataset of `manifest` at `root`: its manifest first (a folder holding
/// another dataset is refused), then every shape not yet there, in parallel;
/// `progress(done, total, id)` is called after each shape. The manifest is
/// `manifest.json`, or with a `shard`, `shards/<I>-of-<N>.json` and only that shard's
/// shapes: [`merge_shards`] writes `manifest.json` once every shard is done.
pub fn build(
    root: &Path,
    manifest: Manifest,
    shard: Option<Shard>,
    progress: impl Fn(usize, usize, &str) + Sync,
) -> Result<Manifest> {
    std::fs::create_dir_all(root).map_err(|e| Error::from(e).in_file(root))?;
    manifest.validate()?;
    let whole = root.join("manifest.json");
    let path = match shard {
        Some((i, n)) if !whole.exists() => {
            if n == 0 || i >= n {
                return Err(Error::invalid(
                    "shard",
                    format!("{i}/{n}: expected I/N with 0 <= I < N"),
                ));
            }
            let dir = crate::paths::join_under(root, "shards folder", &[SHARDS])?;
            std::fs::create_dir_all(&dir).map_err(|e| Error::from(e).in_file(&dir))?;
            // Neither the folder nor the shard's manifest may be a link out of the dataset.
            crate::paths::join_under(
                root,
                "shard manifest",
                &[SHARDS, &format!("{i}-of-{n}.json")],
            )?
        }
        _ => whole,
    };
    if path.exists() {
        if read_manifest_file(&path)? != manifest {
            return Err(Error::invalid(
                root.display().to_string(),
                "holds a dataset generated with other settings; choose another folder",
            ));
        }
    } else {
        crate::io::write_atomically(&path, manifest_text(&manifest)?.as_bytes())?;
    }
    for entry in &manifest.shapes {
        let dir = shape_dir(root, entry)?;
        if let Some(parent) = dir.parent() {
            std::fs::create_dir_all(parent).map_err(|e| Error::from(e).in_file(parent))?;
        }
    }
    // A shape folder is complete when renamed into place, unless a file was deleted from
    // it since: such a folder is written again.
    let mut todo: Vec<&Entry> = Vec::new();
    let mine = |k: usize| shard.is_none_or(|(i, n)| k % n == i);
    let ours: Vec<&Entry> = (manifest.shapes.iter().enumerate())
        .filter(|(k, _)| mine(*k))
        .map(|(_, e)| e)
        .collect();
    for &e in &ours {
        if !shape_complete(&shape_dir(root, e)?, e, &manifest.config) {
            todo.push(e);
        }
    }
    let total = ours.len();
    let done = std::sync::atomic::AtomicUsize::new(total - todo.len());
    let results = crate::parallel::map_indices(todo.len(), |i| {
        let r = write_shape(root, todo[i], &manifest);
        let n = done.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1;
        progress(n, total, &todo[i].id);
        r
    });
    results.into_iter().collect::<Result<Vec<()>>>()?;
    Ok(manifest)
}

/// The folder under a dataset's root where shards keep their manifests until merged.
const SHARDS: &str = "shards";

/// The manifest as `manifest.json` holds it.
fn manifest_text(manifest: &Manifest) -> Result<String> {
    serde_json::to_string_pretty(manifest).map_err(|e| Error::format("manifest", e.to_string()))
}

/// Ends a sharded build (`dataset merge ROOT`): the manifests in `ROOT/shards/` must be
/// `0-of-N.json` to `N-1-of-N.json`, all the same, and every shape of the manifest
/// complete; then `manifest.json` is written and `shards/` removed, leaving what one
/// unsharded build writes, byte for byte. Errors name the missing shards or shapes.
pub fn merge_shards(root: &Path) -> Result<Manifest> {
    let dir = crate::paths::join_under(root, "shards folder", &[SHARDS])?;
    let listing = std::fs::read_dir(&dir).map_err(|e| Error::from(e).in_file(&dir))?;
    let mut found: Vec<(usize, usize, PathBuf)> = Vec::new();
    for item in listing {
        let path = item.map_err(|e| Error::from(e).in_file(&dir))?.path();
        let name = path
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        let parsed = name.strip_suffix(".json").and_then(|stem| {
            let (i, n) = stem.split_once("-of-")?;
            Some((i.parse::<usize>().ok()?, n.parse::<usize>().ok()?))
        });
        match parsed {
            Some((i, n)) if i < n => {
                crate::paths::confine(root, &path)?;
                found.push((i, n, path));
            }
            // Partial writes and other files are not shards.
            _ => {}
        }
    }
    found.sort();
    let Some(&(_, count, _)) = found.first() else {
        return Err(Error::invalid(
            dir.display().to_string(),
            "holds no shard manifest (<I>-of-<N>.json)",
        ));
    };
    if let Some((_, n, p)) = found.iter().find(|(_, n, _)| *n != count) {
        return Err(Error::invalid(
            p.display().to_string(),
            format!("is a shard of {n}, the others of {count}"),
        ));
    }
    let missing: Vec<String> = (0..count)
        .filter(|i| !found.iter().any(|(j, _, _)| j == i))
        .map(|i| format!("{i}-of-{count}"))
        .collect();
    if !missing.is_empty() {
        return Err(Error::invalid(
            dir.display().to_string(),
            format!("lacks shard {} (run them first)", missing.join(", ")),
        ));
    }
    let manifest = read_manifest_file(&found[0].2)?;
    for (_, _, p) in &found[1..] {
        if read_manifest_file(p)? != manifest {
            return Err(Error::invalid(
                p.display().to_string(),
                "is the shard of another dataset (its manifest differs from 0's)",
            ));
        }
    }
    let mut incomplete = Vec::new();
    for e in &manifest.shapes {
        if !shape_complete(&shape_dir(root, e)?, e, &manifest.config) {
            incomplete.push(format!("{}/{}", e.category, e.id));
        }
    }
    if !incomplete.is_empty() {
        let shown: Vec<&str> = incomplete.iter().take(5).map(String::as_str).collect();
        return Err(Error::invalid(
            root.display().to_string(),
            format!(
                "has {} shapes not yet written ({}{}); rerun their shards",
                incomplete.len(),
                shown.join(", "),
                if incomplete.len() > 5 { ", ..." } else { "" }
            ),
        ));
    }
    crate::io::write_atomically(
        root.join("manifest.json"),
        manifest_text(&manifest)?.as_bytes(),
    )?;
    std::fs::remove_dir_all(&dir).map_err(|e| Error::from(e).in_file(&dir))?;
    Ok(manifest)
}
