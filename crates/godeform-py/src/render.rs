//! Rendering: a mesh's silhouettes in pinhole cameras, as the dataset's `mask.png`, and a
//! depth image back to the points it saw.

use godeform_core::render::camera::{Camera, Intrinsics, Pose};
use godeform_core::render::{FaceColors, RenderOptions, depth_points as unproject, render_mesh};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;

use crate::arrays::{Array, array, borrow, mesh_from};
use crate::error::IntoPy;
use crate::interrupt::interruptible;
use crate::model::{check_pixels, image_of};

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
        .map(|(k, m)| camera(k, m, width, height))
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

/// A camera from `fx, fy, cx, cy` (pixels of a `width` x `height` image) and a row-major
/// 4 x 4 `world_from_camera`, refused when the pose is not rigid.
fn camera(k: &[f32], m: &[f32], width: u32, height: u32) -> godeform_core::Result<Camera> {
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
}

/// The world points a depth image saw (`godeform_core::render::depth_points`): `depth`
/// (H, W) float32, metres along the camera's axis (0: nothing there), `intrinsics` (4,)
/// float32 `fx, fy, cx, cy` in pixels, `world_from_camera` (4, 4) float32 (OpenCV
/// axes). One point per covered pixel, through its centre, row by row: (N, 3) float32,
/// the partial cloud `godeform eval --method model+fit` fits. A negative or non-finite
/// depth is an error.
#[pyfunction]
pub(crate) fn depth_points<'py>(
    py: Python<'py>,
    depth: &Bound<'py, PyAny>,
    intrinsics: &Bound<'py, PyAny>,
    world_from_camera: &Bound<'py, PyAny>,
) -> PyResult<Array<'py, f32>> {
    let d = borrow::<f32>(depth, "depth", 2, &[None])?;
    let (height, width) = (d.shape()[0], d.shape()[1]);
    check_pixels(width, height, "depth")?;
    let image = image_of(width, height, d.slice()?.to_vec(), "depth")?;
    let k = borrow::<f32>(intrinsics, "intrinsics", 1, &[Some(4)])?;
    let e = borrow::<f32>(
        world_from_camera,
        "world_from_camera",
        2,
        &[Some(4), Some(4)],
    )?;
    let camera = camera(k.slice()?, e.slice()?, image.width, image.height).py_err()?;
    let points = unproject(&image, &camera).py_err()?;
    let n = points.len();
    array(
        py,
        points.iter().flat_map(|p| p.to_array()).collect(),
        &[n, 3],
    )
}
