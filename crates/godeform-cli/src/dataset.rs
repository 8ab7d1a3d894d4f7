//! `godeform dataset generate OUT`: the procedural dataset of the paper's protocol.

use std::path::PathBuf;

use anyhow::Result;
use godeform_core::dataset::{DatasetConfig, Role, generate_dataset};
use indicatif::{ProgressBar, ProgressStyle};

/// Arguments of `godeform dataset`.
#[derive(clap::Args)]
pub struct Args {
    #[command(subcommand)]
    what: What,
}

#[derive(clap::Subcommand)]
enum What {
    /// Generates (or resumes) a dataset: templates with K views, targets with one view,
    /// points with part labels, a manifest (layout: docs/DATASET.md).
    Generate(GenerateArgs),
}

#[derive(clap::Args)]
struct GenerateArgs {
    /// Output folder (created; an interrupted run resumes in it).
    out: PathBuf,
    /// Seed of everything.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Shapes per seen category.
    #[arg(long, default_value_t = 500)]
    shapes_per_category: usize,
    /// Templates per seen category.
    #[arg(long, default_value_t = 50)]
    templates: usize,
    /// Image side in pixels.
    #[arg(long, default_value_t = 512)]
    resolution: u32,
    /// Views per template.
    #[arg(long, default_value_t = 16)]
    views: usize,
    /// Surface points per shape.
    #[arg(long, default_value_t = 1024)]
    points: usize,
}

/// Runs the command.
pub fn run(args: &Args) -> Result<()> {
    let What::Generate(a) = &args.what;
    let config = DatasetConfig {
        seed: a.seed,
        shapes_per_category: a.shapes_per_category,
        templates: a.templates,
        resolution: a.resolution,
        views: a.views,
        points: a.points,
        ..DatasetConfig::default()
    };
    let bar = ProgressBar::new(0);
    bar.set_style(
        ProgressStyle::with_template("{bar:40} {pos}/{len} shapes, {eta} left  {msg}")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    let manifest = generate_dataset(&a.out, &config, |done, total, id| {
        bar.set_length(total as u64);
        bar.set_position(done as u64);
        bar.set_message(id.to_owned());
    })?;
    bar.finish_and_clear();
    let count = |r: Role| manifest.shapes.iter().filter(|e| e.role == r).count();
    eprintln!(
        "{}: {} templates, {} train and {} test targets in {} categories",
        a.out.display(),
        count(Role::Template),
        count(Role::Train),
        count(Role::Test),
        godeform_core::shapes::Category::ALL.len()
    );
    Ok(())
}
