//! Refinement of a prediction against what a depth camera sees (`model+fit`): the `fit`
//! objective (one-sided Chamfer from the depth's partial cloud, ARAP and Laplacian to the
//! template) minimised from the network's points and from the template, the lower
//! energy kept ([`godeform_core::fit::refine`]); the template correspondence is kept.

use godeform_core::Vec3;
use godeform_core::fit::{Fit, FitOptions, refine};
use godeform_core::render::camera::Camera;
use godeform_core::render::{Image, depth_points};

use crate::error::{Error, Result};

/// `prediction` (N points in correspondence with `template`, the camera's world frame)
/// refined against the points of `depth` (camera z, 0 where nothing was seen)
/// back-projected through `camera`. A depth map of another size than the camera's
/// image, or one that sees nothing, is an error.
pub fn refine_with_depth(
    template: &[Vec3],
    prediction: &[Vec3],
    depth: &Image<f32>,
    camera: &Camera,
    options: FitOptions,
) -> Result<Fit> {
    let partial = depth_points(depth, camera)?;
    if partial.is_empty() {
        return Err(Error::input(
            "refine",
            "the depth map sees nothing (every pixel 0)",
        ));
    }
    Ok(refine(template, prediction, &partial, options)?)
}
