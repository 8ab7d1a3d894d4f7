//! `godeform fit`: the classical baseline, the template deformed onto the partial cloud
//! of a depth map (one-sided Chamfer + ARAP + Laplacian, L-BFGS).

use std::path::PathBuf;

use anyhow::{Context, Result};
use godeform_core::Vec3;
use godeform_core::fit::silhouette::SilhouetteOptions;
use godeform_core::fit::{FitOptions, fit};
use godeform_core::geometry::chamfer::{ChamferOptions, chamfer};
use godeform_core::io::camera_json::read_camera;
use godeform_core::io::image::read_rgb;
use godeform_core::io::{read_depth_map, read_mesh};
use godeform_core::render::depth_points;
use godeform_model::template::read_points;
use serde_json::json;

use crate::Format;
use crate::outputs::{Deformation, write_deformation_ply, write_mcap, write_panel};

/// The optimiser's settings, shared by `godeform fit`, `godeform eval --method fit` and
/// `model+fit`, and `godeform deform --depth`.
#[derive(clap::Args, Clone, Debug)]
pub struct FitArgs {
    /// Weight of the ARAP energy.
    #[arg(long, default_value_t = FitOptions::default().arap_weight)]
    arap_weight: f64,
    /// Weight of the Laplacian energy.
    #[arg(long, default_value_t = FitOptions::default().laplacian_weight)]
    laplacian_weight: f64,
    /// Neighbours per template point in the energies' graph.
    #[arg(long, default_value_t = FitOptions::default().neighbors)]
    fit_neighbors: usize,
    /// At most this many L-BFGS iterations.
    #[arg(long, default_value_t = FitOptions::default().iterations)]
    fit_iterations: usize,
}

impl FitArgs {
    /// The core's options.
    pub fn options(&self) -> FitOptions {
        FitOptions {
            arap_weight: self.arap_weight,
            laplacian_weight: self.laplacian_weight,
            neighbors: self.fit_neighbors,
            iterations: self.fit_iterations,
            ..FitOptions::default()
        }
    }
}

/// The settings of the refinement against a mask with the pose (`model+refine`), shared
/// by `godeform eval --method model+refine` and `godeform deform --refine-mask`.
#[derive(clap::Args, Clone, Debug)]
pub struct SilhouetteArgs {
    /// Weight of the silhouette energy against the ARAP and Laplacian energies (the
    /// --arap-weight and --laplacian-weight of fit, here toward the prediction).
    #[arg(long, default_value_t = SilhouetteOptions::default().silhouette_weight)]
    silhouette_weight: f64,
    /// Starting rotations tried by the pose fit: the first of the template views, most
    /// similar to the image first.
    #[arg(long, default_value_t = SilhouetteOptions::default().candidates)]
    pose_candidates: usize,
    /// L-BFGS iterations of the shape refinement against the silhouette (0: the pose
    /// only).
    #[arg(long, default_value_t = SilhouetteOptions::default().shape_iterations)]
    shape_iterations: usize,
    /// The shape is refined only when the prediction's silhouette under the estimated
    /// pose reaches this IoU with the mask (0 to 1); below it the prediction is kept and
    /// only the pose reported.
    #[arg(long, default_value_t = SilhouetteOptions::default().min_pose_iou)]
    min_pose_iou: f64,
}

impl SilhouetteArgs {
    /// The core's options, with the shape prior of `fit`.
    pub fn options(&self, fit: &FitArgs) -> SilhouetteOptions {
        SilhouetteOptions {
            silhouette_weight: self.silhouette_weight,
            candidates: self.pose_candidates,
            shape_iterations: self.shape_iterations,
            min_pose_iou: self.min_pose_iou,
            arap_weight: fit.arap_weight,
            laplacian_weight: fit.laplacian_weight,
            neighbors: fit.fit_neighbors,
            ..SilhouetteOptions::default()
        }
    }
}

/// Arguments of `godeform fit`.
#[derive(clap::Args)]
pub struct Args {
    /// The template: a dataset shape folder (its points.ply), a point cloud (.ply, .npy),
    /// or a mesh whose surface is sampled.
    #[arg(long)]
    template: PathBuf,
    /// Points sampled from a mesh template.
    #[arg(long, default_value_t = 1024)]
    points: usize,
    /// The target's depth map: 16-bit PNG (as `godeform dataset` writes) or .npy (H x W,
    /// camera-frame z in canonical units, 0 where nothing was seen).
    #[arg(long)]
    depth: PathBuf,
    /// The target camera (JSON, as `godeform dataset` writes).
    #[arg(long)]
    camera: PathBuf,
    /// The target's RGB image, for the panel and the recording.
    #[arg(long)]
    image: Option<PathBuf>,
    /// Ground-truth target points: adds them to the pictures and reports the CD.
    #[arg(long)]
    ground_truth: Option<PathBuf>,
    /// Where to write the deformed points (PLY with displacements and template indices).
    #[arg(long, default_value = "fit.ply")]
    out: PathBuf,
    /// Also write a PNG panel: image, template, result, ground truth.
    #[arg(long)]
    render: Option<PathBuf>,
    /// Also write an MCAP recording (Foxglove) of the same.
    #[arg(long)]
    mcap: Option<PathBuf>,
    #[command(flatten)]
    fit: FitArgs,
    /// Output format.
    #[arg(long, value_enum, default_value_t = Format::Text)]
    format: Format,
}

/// Runs the command.
pub fn run(args: &Args) -> Result<()> {
    let template = read_points(&args.template, args.points)?.positions;
    let camera = read_camera(&args.camera)?;
    let partial = depth_points(&read_depth_map(&args.depth)?, &camera)
        .with_context(|| args.depth.display().to_string())?;
    let image = args.image.as_deref().map(read_rgb).transpose()?;
    let truth = match &args.ground_truth {
        Some(p) => Some(read_mesh(p)?.vertices.positions),
        None => None,
    };
    let start = std::time::Instant::now();
    let result = fit(&template, &partial, args.fit.options()).context("fit")?;
    let seconds = start.elapsed().as_secs_f64();
    write_deformation_ply(&args.out, &template, &result.points, None)?;
    let deformation = Deformation {
        template: &template,
        deformed: &result.points,
        camera: &camera,
        image: image.as_ref(),
        truth: truth.as_deref(),
        overlay: false,
        mesh: None,
    };
    if let Some(path) = &args.render {
        write_panel(path, &deformation)?;
    }
    if let Some(path) = &args.mcap {
        write_mcap(path, &deformation)?;
    }
    let cd = |points: &[Vec3]| -> Result<Option<f64>> {
        truth
            .as_deref()
            .map(|t| Ok(chamfer(points, t, ChamferOptions::default())?.distance))
            .transpose()
    };
    let (cd_before, cd_after) = (cd(&template)?, cd(&result.points)?);
    match args.format {
        Format::Json => outln!(
            "{}",
            json!({
                "out": args.out, "render": args.render, "mcap": args.mcap,
                "partial_points": partial.len(), "iterations": result.iterations,
                "energy_before": result.initial_energy, "energy": result.energy,
                "one_sided_chamfer": result.chamfer, "seconds": seconds,
                "cd_before": cd_before, "cd": cd_after,
            })
        ),
        Format::Text => {
            outln!(
                "fitted {} template points to {} depth points in {} iterations ({seconds:.2} s): energy {:.4e} -> {:.4e}",
                template.len(),
                partial.len(),
                result.iterations,
                result.initial_energy,
                result.energy
            );
            if let (Some(b), Some(a)) = (cd_before, cd_after) {
                outln!(
                    "CD to the ground truth x1e3: {:.3} -> {:.3}",
                    b * 1e3,
                    a * 1e3
                );
            }
            outln!("wrote {}", args.out.display());
        }
    }
    Ok(())
}
