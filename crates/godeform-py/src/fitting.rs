//! The `fit` baseline and `model+refine`'s silhouette refinement.

use godeform_core::fit::FitOptions;
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::PyDict;

use crate::arrays::{Array, array, points, points_array};
use crate::error::IntoPy;
use crate::interrupt::interruptible;

/// The `fit` baseline: `template` deformed onto `partial` (one-sided Chamfer + ARAP +
/// Laplacian, L-BFGS): `(points (N, 3), energy, initial_energy, chamfer, iterations)`.
#[pyfunction]
#[pyo3(signature = (template, partial, arap_weight = None, laplacian_weight = None, neighbors = None, iterations = None))]
pub(crate) fn fit<'py>(
    py: Python<'py>,
    template: &Bound<'py, PyAny>,
    partial: &Bound<'py, PyAny>,
    arap_weight: Option<f64>,
    laplacian_weight: Option<f64>,
    neighbors: Option<usize>,
    iterations: Option<usize>,
) -> PyResult<(Array<'py, f32>, f64, f64, f64, usize)> {
    let d = FitOptions::default();
    let options = FitOptions {
        arap_weight: arap_weight.unwrap_or(d.arap_weight),
        laplacian_weight: laplacian_weight.unwrap_or(d.laplacian_weight),
        neighbors: neighbors.unwrap_or(d.neighbors),
        iterations: iterations.unwrap_or(d.iterations),
        ..d
    };
    let (t, p) = (points(template, "template")?, points(partial, "partial")?);
    let (ts, ps) = (t.points()?, p.points()?);
    let f = interruptible(py, ts.len().max(ps.len()), || {
        godeform_core::fit::fit(ts, ps, options)
    })?
    .py_err()?;
    Ok((
        points_array(py, &f.points, &[ts.len()])?,
        f.energy,
        f.initial_energy,
        f.chamfer,
        f.iterations,
    ))
}

/// `model+refine` on a mask: the pose of `points` (N, 3; object frame) in a pinhole
/// camera `(fx, fy, cx, cy)` from the object's `mask` (H, W) bool, started from each of
/// `rotations` (R, 3, 3) float32 camera_from_object rotations in order (best guess
/// first; the first `candidates` tried), then the shape refined against the silhouette
/// under ARAP + Laplacian toward `points` and the pose fitted again. Returns a dict:
/// `points` (N, 3), `camera_from_object` (4, 4), `iou`, `silhouette_energy` (world
/// units squared), `energy` and `initial_energy` (the shape objective), `candidate`,
/// `start_iou` (the IoU of `points` under the first pose) and `shape_refined` (false when
/// `start_iou` is below `min_pose_iou`: the shape is `points`). `shape_iterations=0`
/// estimates the pose only.
#[pyfunction]
#[pyo3(signature = (points, mask, intrinsics, rotations, candidates = None, silhouette_weight = None, shape_iterations = None, min_pose_iou = None))]
#[allow(clippy::too_many_arguments)]
pub(crate) fn refine_silhouette<'py>(
    py: Python<'py>,
    points: &Bound<'py, PyAny>,
    mask: &Bound<'py, PyAny>,
    intrinsics: (f32, f32, f32, f32),
    rotations: &Bound<'py, PyAny>,
    candidates: Option<usize>,
    silhouette_weight: Option<f64>,
    shape_iterations: Option<usize>,
    min_pose_iou: Option<f64>,
) -> PyResult<Bound<'py, PyDict>> {
    use godeform_core::fit::silhouette::{MaskTarget, SilhouetteOptions};
    let d = SilhouetteOptions::default();
    let options = SilhouetteOptions {
        candidates: candidates.unwrap_or(d.candidates),
        silhouette_weight: silhouette_weight.unwrap_or(d.silhouette_weight),
        shape_iterations: shape_iterations.unwrap_or(d.shape_iterations),
        min_pose_iou: min_pose_iou.unwrap_or(d.min_pose_iou),
        ..d
    };
    let p = crate::arrays::points(points, "points")?;
    let m = crate::arrays::borrow::<bool>(mask, "mask", 2, &[None, None])?;
    let r = crate::arrays::borrow::<f32>(rotations, "rotations", 3, &[Some(3), Some(3)])?;
    let (h, w) = (m.shape()[0] as u32, m.shape()[1] as u32);
    let image = godeform_core::render::Image {
        width: w,
        height: h,
        pixels: m.slice()?.to_vec(),
    };
    let (fx, fy, cx, cy) = intrinsics;
    let k = godeform_core::render::camera::Intrinsics {
        fx,
        fy,
        cx,
        cy,
        width: w,
        height: h,
    };
    // Row-major 3x3 blocks, each checked to be a rotation.
    let turns: Vec<_> = r
        .slice()?
        .chunks_exact(9)
        .enumerate()
        .map(|(i, c)| {
            let row = |j: usize| [c[3 * j], c[3 * j + 1], c[3 * j + 2], 0.0];
            godeform_core::render::camera::Pose::from_rows(&[
                row(0),
                row(1),
                row(2),
                [0.0, 0.0, 0.0, 1.0],
            ])
            .map(|pose| pose.rotation)
            .map_err(|_| {
                PyValueError::new_err(format!(
                    "rotations[{i}] is not a rotation (orthonormal, determinant 1)"
                ))
            })
        })
        .collect::<PyResult<_>>()?;
    let ps = p.points()?;
    let refined = interruptible(py, ps.len(), || {
        let target = MaskTarget::new(&image, &options)?;
        godeform_core::fit::silhouette::refine(ps, &target, &k, &turns, &options)
    })?
    .py_err()?;
    let out = PyDict::new(py);
    out.set_item("points", points_array(py, &refined.points, &[ps.len()])?)?;
    let rows = refined.pose.camera_from_object.to_rows();
    out.set_item(
        "camera_from_object",
        array(py, rows.iter().flatten().copied().collect(), &[4, 4])?,
    )?;
    out.set_item("iou", refined.pose.iou)?;
    out.set_item("silhouette_energy", refined.pose.energy)?;
    out.set_item("energy", refined.energy)?;
    out.set_item("initial_energy", refined.initial_energy)?;
    out.set_item("candidate", refined.pose.candidate)?;
    out.set_item("start_iou", refined.start_iou)?;
    out.set_item("shape_refined", refined.shape_refined)?;
    Ok(out)
}
