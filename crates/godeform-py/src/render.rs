//! Rendering: a mesh's silhouettes in pinhole cameras, as the dataset's `mask.png`.

use godeform_core::render::camera::{Camera, Intrinsics, Pose};
use godeform_core::render::{FaceColors, RenderOptions, render_mesh};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;

use crate::arrays::{Array, array, borrow, mesh_from};
use crate::error::IntoPy;
use crate::interrupt::interruptible;

/// The silhouettes of a mesh (`vertices` (V, 3) float32, `faces` (F, 3) uint32) in K
/// pinhole cameras: `intrinsics` (K, 4) float32 `fx, fy, cx, cy` in pixels of a `width`
/// x `height` image, `world_from_camera` (K, 4, 4) float32 (OpenCV axes): (K, height,
/// width) bool, true where a face covers the pixel centre, as the dataset's masks.
#[pyfunction]
pub(crate) fn render_masks<'py>(
    py: Python<'py>,
    vertices: &Bound<'py, PyAny>,
    faces: &Bound<'py, PyAny>,
    intrinsics: &Bound<'py, PyAny>,
    world_from_camera: &Bound<'py, PyAny>,
    width: u32,
    height: u32,
) -> PyResult<Array<'py, bool>> {
    if width == 0 || height == 0 || u64::from(width) * u64::from(height) > 1 << 24 {
        return Err(PyValueError::new_err(format!(
            "image size {width} x {height}: each side must be positive and the image at most 2^24 pixels"
        )));
    }
    let mesh = mesh_from(vertices, faces)?;
    let k = borrow::<f32>(intrinsics, "intrinsics", 2, &[Some(4)])?;
    let count = k.shape()[0];
    let e = borrow::<f32>(
        world_from_camera,
        "world_from_camera",
        3,
        &[Some(4), Some(4)],
    )?;
    if e.shape()[0] != count {
        return Err(PyValueError::new_err(format!(
            "world_from_camera: {} cameras for {count} intrinsics",
            e.shape()[0]
        )));
    }
    let cameras = k
        .slice()?
        .chunks_exact(4)
        .zip(e.slice()?.chunks_exact(16))
        .map(|(k, m)| {
            let rows = std::array::from_fn(|r| std::array::from_fn(|c| m[r * 4 + c]));
            Ok(Camera {
                intrinsics: Intrinsics {
                    fx: k[0],
                    fy: k[1],
                    cx: k[2],
                    cy: k[3],
                    width,
                    height,
                },
                world_from_camera: Pose::from_rows(&rows)?,
            })
        })
        .collect::<godeform_core::Result<Vec<Camera>>>()
        .py_err()?;
    let masks = interruptible(
        py,
        cameras.len() * (width * height) as usize,
        || -> godeform_core::Result<Vec<bool>> {
            let mut out = Vec::with_capacity(cameras.len() * (width * height) as usize);
            for camera in &cameras {
                godeform_core::cancel::check()?;
                let r = render_mesh(
                    &mesh,
                    FaceColors::Uniform([0; 3]),
                    camera,
                    &RenderOptions::default(),
                )?;
                out.extend(r.mask.pixels);
            }
            Ok(out)
        },
    )?
    .py_err()?;
    array(py, masks, &[count, height as usize, width as usize])
}
