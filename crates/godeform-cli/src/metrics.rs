//! `godeform metrics A B`: the paper's point-cloud metrics between two shapes.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use godeform_core::Vec3;
use godeform_core::geometry::chamfer::{ChamferOptions, chamfer};
use godeform_core::geometry::emd::{EmdMode, EmdOptions, emd};
use serde_json::json;

use crate::Format;

/// Arguments of `godeform metrics`.
#[derive(clap::Args)]
pub struct Args {
    /// The first shape (prediction): .ply, .obj or .npy (N x 3). Mesh vertices are used.
    a: PathBuf,
    /// The second shape (ground truth).
    b: PathBuf,
    /// Compute EMD approximately, certified within this relative gap of the optimum
    /// (exact when omitted).
    #[arg(long, value_name = "GAP", conflicts_with = "chamfer_only")]
    emd_max_gap: Option<f64>,
    /// Chamfer distance alone, no EMD (for clouds too large for an exact assignment).
    #[arg(long)]
    chamfer_only: bool,
    /// Output format.
    #[arg(long, value_enum, default_value_t = Format::Text)]
    format: Format,
}

fn read_points(path: &Path) -> Result<Vec<Vec3>> {
    // The core's error already names the file.
    let mesh = godeform_core::io::read_mesh(path)?;
    Ok(mesh.vertices.positions)
}

/// Runs the command.
pub fn run(args: &Args) -> Result<()> {
    let a = read_points(&args.a)?;
    let b = read_points(&args.b)?;
    let names = || format!("{} (A) and {} (B)", args.a.display(), args.b.display());
    let cd = chamfer(&a, &b, ChamferOptions::default())
        .with_context(|| format!("Chamfer distance of {}", names()))?;
    let mode = args
        .emd_max_gap
        .map_or(EmdMode::Exact, |g| EmdMode::Approximate {
            max_relative_gap: g,
        });
    let emd = if a.len() == b.len() && !args.chamfer_only {
        Some(
            emd(
                &a,
                &b,
                EmdOptions {
                    mode,
                    ..EmdOptions::default()
                },
            )
            .with_context(|| format!("EMD of {}", names()))?,
        )
    } else {
        None
    };
    match args.format {
        Format::Json => {
            let emd_json = emd.as_ref().map(|e| json!({"distance": e.distance, "lower_bound": e.lower_bound, "gap": e.gap, "exact": args.emd_max_gap.is_none()}));
            let out = json!({
                "a": {"path": args.a, "points": a.len()},
                "b": {"path": args.b, "points": b.len()},
                "chamfer": {"distance": cd.distance, "a_to_b": cd.a_to_b, "b_to_a": cd.b_to_a},
                "emd": emd_json,
            });
            outln!("{out}");
        }
        Format::Text => {
            outln!("A: {} ({} points)", args.a.display(), a.len());
            outln!("B: {} ({} points)", args.b.display(), b.len());
            outln!(
                "CD  x 1e3: {:.4}  (A->B {:.4}, B->A {:.4}; squared L2, mean both ways)",
                cd.distance * 1e3,
                cd.a_to_b * 1e3,
                cd.b_to_a * 1e3
            );
            match &emd {
                Some(e) if args.emd_max_gap.is_none() => outln!(
                    "EMD x 1e2: {:.4}  (exact optimal bijection, mean L2)",
                    e.distance * 1e2
                ),
                Some(e) => outln!(
                    "EMD x 1e2: {:.4}  (approximate, within {:.2e} of the optimum)",
                    e.distance * 1e2,
                    e.gap
                ),
                None if args.chamfer_only => {}
                None => outln!(
                    "EMD: not defined for {} vs {} points (it needs equally many)",
                    a.len(),
                    b.len()
                ),
            }
        }
    }
    Ok(())
}
