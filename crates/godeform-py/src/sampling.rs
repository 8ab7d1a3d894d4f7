//! Surface and farthest-point sampling, the canonical frame.

use godeform_core::geometry::{frame, sampling};
use pyo3::prelude::*;

use crate::arrays::{Array, Count, array, indices, mesh_from, points_array};
use crate::error::IntoPy;
use crate::interrupt::interruptible;

/// Farthest point sampling: `count` distinct indices into `points`, from `start`.
#[pyfunction]
#[pyo3(signature = (points, count, start = Count(0)))]
pub(crate) fn farthest_point_sampling<'py>(
    py: Python<'py>,
    points: &Bound<'py, PyAny>,
    count: Count,
    start: Count,
) -> PyResult<Array<'py, i64>> {
    let (count, start) = (count.0, start.0);
    let p = crate::arrays::points(points, "points")?;
    let slice = p.points()?;
    let picked = interruptible(py, slice.len(), || {
        sampling::farthest_point_sampling(slice, count, start)
    })?
    .py_err()?;
    array(py, indices(&picked), &[count])
}

/// Area-weighted uniform samples on a mesh: `(points (n, 3), normals (n, 3), faces (n,))`.
#[pyfunction]
#[pyo3(signature = (vertices, faces, count, seed = 0))]
pub(crate) fn sample_surface<'py>(
    py: Python<'py>,
    vertices: &Bound<'py, PyAny>,
    faces: &Bound<'py, PyAny>,
    count: Count,
    seed: u64,
) -> PyResult<(Array<'py, f32>, Array<'py, f32>, Array<'py, i64>)> {
    let count = count.0;
    let mesh = mesh_from(vertices, faces)?;
    let s = py
        .detach(|| sampling::sample_surface(&mesh, count, seed))
        .py_err()?;
    Ok((
        points_array(py, &s.positions, &[count])?,
        points_array(py, &s.normals, &[count])?,
        array(py, indices(&s.faces), &[count])?,
    ))
}

/// The canonical frame of `points` (bounding-box centre at the origin, diagonal 1):
/// `(normalised copy (N, 3), center (3,), scale)` with `p' = scale * (p - center)`.
#[pyfunction]
pub(crate) fn normalize<'py>(
    py: Python<'py>,
    points: &Bound<'py, PyAny>,
) -> PyResult<(Array<'py, f32>, Array<'py, f32>, f32)> {
    let p = crate::arrays::points(points, "points")?;
    let mut copy = p.points()?.to_vec();
    let f = frame::normalize(&mut copy).py_err()?;
    Ok((
        points_array(py, &copy, &[copy.len()])?,
        array(py, f.center.to_array().to_vec(), &[3])?,
        f.scale,
    ))
}
