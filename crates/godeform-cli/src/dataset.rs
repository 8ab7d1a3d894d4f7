//! `godeform dataset generate OUT`, `godeform dataset import MESHES OUT` and `godeform
//! dataset merge OUT`: datasets of the paper's protocol (layout: docs/DATASET.md), built
//! whole or in shards.

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use godeform_core::data::appearance::Appearance;
use godeform_core::data::dataset::{
    DatasetConfig, Manifest, Role, UpAxis, build, merge_shards, plan, plan_import, read_splits,
};
use godeform_core::data::shapes::Category;
use serde_json::json;

use crate::Format;

/// Arguments of `godeform dataset`.
#[derive(clap::Args)]
pub struct Args {
    #[command(subcommand)]
    what: What,
}

#[derive(clap::Subcommand)]
enum What {
    /// Generates (or resumes) the procedural dataset: templates with K views, targets
    /// with one view, labelled points, a manifest.
    Generate(GenerateArgs),
    /// Imports (or resumes importing) meshes laid out as <category>/<id>/model.<ext>
    /// (.obj, .ply, .glb, .gltf, .stl, .off, .ac, .acc; or ShapeNetCore v2's
    /// models/model_normalized.obj), each turned to y up and normalised to the canonical
    /// frame.
    Import(ImportArgs),
    /// Ends a build run in shards (`--shard I/N`): checks that every shard is done and
    /// writes the one manifest.json.
    Merge(MergeArgs),
}

#[derive(clap::Args)]
struct MergeArgs {
    /// The dataset folder the shards wrote into.
    out: PathBuf,
    /// Output format of the summary: text on stderr, or one JSON object on stdout.
    #[arg(long, value_enum, default_value_t = Format::Text)]
    format: Format,
}

/// Settings shared by both subcommands.
#[derive(clap::Args)]
struct Settings {
    /// Seed of everything.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Templates per (seen) category.
    #[arg(long, default_value_t = 50)]
    templates: usize,
    /// Image side in pixels.
    #[arg(long, default_value_t = 512, value_parser = clap::value_parser!(u32).range(1..))]
    resolution: u32,
    /// Views per template.
    #[arg(long, default_value_t = 16, value_parser = at_least_one)]
    views: usize,
    /// Surface points per shape.
    #[arg(long, default_value_t = 1024, value_parser = at_least_one)]
    points: usize,
    /// Random per-axis stretch of training targets, exp(U[-a, a]) (0: none).
    #[arg(long, default_value_t = 0.0)]
    aspect_jitter: f32,
    /// How the views look: `random` (a random style per target: materials, textures,
    /// light, background, camera jitter, degradations; templates plain), `plain` (one
    /// colour, as an untextured mesh renders) or `parts` (each part in a fixed colour for
    /// its label, the original renders).
    #[arg(long, default_value = "random", value_parser = parse_appearance)]
    appearance: Appearance,
    /// Only every N-th shape from the I-th (0-based), for spreading a build over the jobs
    /// of a cluster scheduler; all write into OUT, then `godeform dataset merge OUT`.
    #[arg(long, value_name = "I/N")]
    shard: Option<String>,
    /// Output format of the summary: text on stderr, or one JSON object on stdout.
    #[arg(long, value_enum, default_value_t = Format::Text)]
    format: Format,
}

/// A count of at least 1.
fn at_least_one(s: &str) -> Result<usize, String> {
    match s.parse::<usize>() {
        Ok(n) if n >= 1 => Ok(n),
        Ok(_) => Err("must be at least 1".into()),
        Err(e) => Err(e.to_string()),
    }
}

fn parse_appearance(s: &str) -> Result<Appearance, String> {
    s.parse().map_err(|e: godeform_core::Error| e.to_string())
}

#[derive(clap::Args)]
struct GenerateArgs {
    /// Output folder (created; an interrupted run resumes in it).
    out: PathBuf,
    /// Shapes per seen category.
    #[arg(long, default_value_t = 500)]
    shapes_per_category: usize,
    /// Templates per unseen category.
    #[arg(long, default_value_t = DatasetConfig::default().unseen_templates)]
    unseen_templates: usize,
    /// Test targets per unseen category.
    #[arg(long, default_value_t = DatasetConfig::default().unseen_targets)]
    unseen_targets: usize,
    /// Extra seen categories beyond the paper's split, for training on more categories:
    /// comma-separated names (lamp, display, loudspeaker, watercraft, bench, rifle,
    /// telephone, faucet) or `all`.
    #[arg(long, value_delimiter = ',')]
    extra_categories: Vec<String>,
    #[command(flatten)]
    settings: Settings,
}

#[derive(clap::Args)]
struct ImportArgs {
    /// The folder of <category>/<id>/ mesh folders.
    meshes: PathBuf,
    /// Output folder (created; an interrupted run resumes in it).
    out: PathBuf,
    /// Categories to treat as unseen (5 templates, the rest test targets).
    #[arg(long, value_delimiter = ',')]
    unseen: Vec<String>,
    /// The axis the meshes call up: `y` (glTF, ShapeNet, OBJ from most tools) or `z`
    /// (CAD, Blender, many STL and OFF files), turned to the canonical frame's +y.
    #[arg(long, default_value = "y", value_parser = parse_up)]
    up: UpAxis,
    /// A JSON object giving each shape its role, `{"<category>/<id>": "template" |
    /// "train" | "test"}` (a published split; `scripts/real_corpus.sh` writes the real
    /// corpus's, by source family); then --templates is not used.
    #[arg(long)]
    splits: Option<PathBuf>,
    #[command(flatten)]
    settings: Settings,
}

fn parse_up(s: &str) -> Result<UpAxis, String> {
    s.parse().map_err(|e: godeform_core::Error| e.to_string())
}

fn config(s: &Settings, shapes_per_category: usize) -> DatasetConfig {
    DatasetConfig {
        seed: s.seed,
        shapes_per_category,
        templates: s.templates,
        resolution: s.resolution,
        views: s.views,
        points: s.points,
        aspect_jitter: s.aspect_jitter,
        appearance: s.appearance,
        ..DatasetConfig::default()
    }
}

/// The categories `--extra-categories` names (`all`: every extra one), each once, in
/// `Category::ALL` order, so that the manifest does not depend on how they were listed.
fn extra_categories(names: &[String]) -> Result<Vec<Category>> {
    let mut out = Vec::new();
    for name in names {
        if name == "all" {
            out.extend(Category::extras());
        } else {
            out.push(
                name.parse()
                    .with_context(|| format!("--extra-categories {name:?}"))?,
            );
        }
    }
    out.sort();
    out.dedup();
    Ok(out)
}

/// Runs the command.
pub fn run(args: &Args) -> Result<()> {
    let bar = crate::progress_bar(0, "writing shapes {bar:40} {pos}/{len}, {eta} left  {msg}");
    let progress = |done: usize, total: usize, id: &str| {
        bar.set_length(total as u64);
        bar.set_position(done as u64);
        bar.set_message(id.to_owned());
    };
    if let What::Generate(a) = &args.what {
        let t = a.settings.templates;
        if t == 0 || t >= a.shapes_per_category {
            bail!(
                "--templates {t}: must be between 1 and --shapes-per-category - 1 = {}",
                a.shapes_per_category.saturating_sub(1)
            );
        }
    }
    // Checked before the (possibly long) planning.
    let shard = match &args.what {
        What::Generate(GenerateArgs { settings, .. })
        | What::Import(ImportArgs { settings, .. }) => settings
            .shard
            .as_deref()
            .map(crate::parse_shard)
            .transpose()?,
        What::Merge(_) => None,
    };
    let (out, planned, settings) = match &args.what {
        What::Generate(a) => {
            let config = DatasetConfig {
                unseen_templates: a.unseen_templates,
                unseen_targets: a.unseen_targets,
                extra_categories: extra_categories(&a.extra_categories)?,
                ..config(&a.settings, a.shapes_per_category)
            };
            (&a.out, plan(&config)?, &a.settings)
        }
        What::Import(a) => {
            let splits = a.splits.as_deref().map(read_splits).transpose()?;
            let config = DatasetConfig {
                up: a.up,
                ..config(&a.settings, 0)
            };
            let planned = plan_import(&a.meshes, &config, &a.unseen, splits.as_ref())?;
            (&a.out, planned, &a.settings)
        }
        What::Merge(a) => {
            let manifest = merge_shards(&a.out)?;
            return summary(&a.out, &manifest, None, a.format);
        }
    };
    let manifest = build(out, planned, shard, progress)?;
    bar.finish_and_clear();
    summary(out, &manifest, shard, settings.format)
}

/// What a skipped mesh folder lacks.
const NO_MESH: &str = "no model.<ext> (.obj, .ply, .glb, .gltf, .stl, .off, .ac, .acc) or models/model_normalized.obj";

/// What was built (a shard's part, or the whole), and what was skipped.
fn summary(
    out: &std::path::Path,
    m: &Manifest,
    shard: Option<(usize, usize)>,
    format: Format,
) -> Result<()> {
    let count = |r: Role| m.shapes.iter().filter(|e| e.role == r).count();
    let mut categories: Vec<&str> = m.shapes.iter().map(|e| e.category.as_str()).collect();
    categories.sort_unstable();
    categories.dedup();
    match format {
        Format::Json => {
            let skipped: Vec<_> = m
                .unreadable
                .iter()
                .map(|(file, why)| json!({"file": file, "reason": why}))
                .chain(
                    m.skipped
                        .iter()
                        .map(|s| json!({"file": s, "reason": NO_MESH})),
                )
                .collect();
            outln!(
                "{}",
                json!({
                    "out": out, "templates": count(Role::Template), "train": count(Role::Train),
                    "test": count(Role::Test), "categories": categories, "skipped": skipped,
                    "shard": shard.map(|(i, n)| format!("{i}/{n}")),
                })
            );
        }
        Format::Text => {
            note!(
                "{}: {} templates, {} train and {} test targets in {} categories",
                out.display(),
                count(Role::Template),
                count(Role::Train),
                count(Role::Test),
                categories.len()
            );
            if let Some((i, n)) = shard {
                note!(
                    "shard {i}/{n} written; when every shard is, `godeform dataset merge {}`",
                    out.display()
                );
            }
            for (file, why) in &m.unreadable {
                eprintln!("skipped {file}: {why}");
            }
            for s in &m.skipped {
                eprintln!("skipped {s}: {NO_MESH}");
            }
        }
    }
    Ok(())
}
