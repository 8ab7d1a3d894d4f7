//! `godeform shapes sheet OUT.png`: a contact sheet of generated shapes, one row per
//! category, so that a person can judge the procedural families at a glance.

use std::path::PathBuf;

use anyhow::{Context, Result};
use godeform_core::data::shapes::{Category, generate};
use godeform_core::render::camera::{Intrinsics, orbit_camera};
use godeform_core::render::{FaceColors, Image, RenderOptions, part_color, render_mesh};

/// Arguments of `godeform shapes`.
#[derive(clap::Args)]
pub struct Args {
    #[command(subcommand)]
    what: What,
}

#[derive(clap::Subcommand)]
enum What {
    /// Renders a grid of shapes (rows: categories, columns: seeds) into a PNG.
    Sheet(SheetArgs),
}

#[derive(clap::Args)]
struct SheetArgs {
    /// The PNG to write.
    out: PathBuf,
    /// Shapes per category.
    #[arg(long, default_value_t = 8)]
    per_category: usize,
    /// First seed.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Pixels per tile.
    #[arg(long, default_value_t = 128)]
    resolution: u32,
    /// Only these categories (comma-separated names).
    #[arg(long, value_delimiter = ',')]
    categories: Vec<String>,
}

/// Runs the command.
pub fn run(args: &Args) -> Result<()> {
    let What::Sheet(a) = &args.what;
    let categories: Vec<Category> = if a.categories.is_empty() {
        Category::ALL.to_vec()
    } else {
        a.categories
            .iter()
            .map(|c| c.parse())
            .collect::<Result<_, _>>()?
    };
    let tile = a.resolution;
    let k = Intrinsics::from_fov(35.0, tile, tile)?;
    let camera = orbit_camera(35.0, 25.0, 2.0, k)?;
    let (cols, rows) = (a.per_category as u32, categories.len() as u32);
    let mut sheet = Image::filled(cols * tile, rows * tile, [255u8; 3]);
    for (row, &category) in categories.iter().enumerate() {
        for col in 0..a.per_category {
            let seed = a.seed + col as u64;
            let shape = generate(category, seed)
                .with_context(|| format!("{} seed {seed}", category.name()))?;
            let colors: Vec<[u8; 3]> = shape.face_parts.iter().map(|&p| part_color(p)).collect();
            let r = render_mesh(
                &shape.mesh,
                FaceColors::PerFace(&colors),
                &camera,
                &RenderOptions::default(),
            )?;
            for y in 0..tile {
                for x in 0..tile {
                    let at =
                        ((row as u32 * tile + y) * cols * tile + col as u32 * tile + x) as usize;
                    sheet.pixels[at] = *r.rgb.get(x, y);
                }
            }
        }
    }
    godeform_core::io::image::write_rgb(&a.out, &sheet)?;
    note!(
        "wrote {} ({} categories x {} shapes)",
        a.out.display(),
        rows,
        cols
    );
    Ok(())
}
