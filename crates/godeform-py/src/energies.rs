//! The Laplacian and ARAP energies with their gradients.

use godeform_core::geometry::arap::arap_energy;
use godeform_core::geometry::laplacian::laplacian_energy;
use pyo3::prelude::*;

use crate::arrays::{Array, array, points, points_array};
use crate::error::IntoPy;
use crate::neighbors::Graph;

/// Laplacian energy `(1/N) sum_i |delta_i(X') - delta_i(X)|^2` on `graph` and its
/// gradient: `(value, gradient (N, 3))`. `rest=None` measures plain smoothness.
#[pyfunction]
#[pyo3(signature = (graph, rest, deformed))]
pub(crate) fn laplacian<'py>(
    py: Python<'py>,
    graph: &Graph,
    rest: Option<&Bound<'py, PyAny>>,
    deformed: &Bound<'py, PyAny>,
) -> PyResult<(f64, Array<'py, f32>)> {
    let d = points(deformed, "deformed")?;
    let r = rest.map(|r| points(r, "rest")).transpose()?;
    let (ds, rs) = (d.points()?, r.as_ref().map(|r| r.points()).transpose()?);
    let e = py
        .detach(|| laplacian_energy(&graph.graph, rs, ds))
        .py_err()?;
    Ok((e.value, points_array(py, &e.gradient, &[ds.len()])?))
}

/// ARAP energy on `graph` with its gradient and the per-vertex rotations:
/// `(value, gradient (N, 3) float32, rotations (N, 3, 3) float64 row-major)`.
#[pyfunction]
pub(crate) fn arap<'py>(
    py: Python<'py>,
    graph: &Graph,
    rest: &Bound<'py, PyAny>,
    deformed: &Bound<'py, PyAny>,
) -> PyResult<(f64, Array<'py, f32>, Array<'py, f64>)> {
    let (r, d) = (points(rest, "rest")?, points(deformed, "deformed")?);
    let (rs, ds) = (r.points()?, d.points()?);
    let a = py.detach(|| arap_energy(&graph.graph, rs, ds)).py_err()?;
    let n = ds.len();
    let rotations: Vec<f64> = a
        .rotations
        .iter()
        .flat_map(|m| m.transpose().to_cols_array())
        .collect();
    Ok((
        a.energy.value,
        points_array(py, &a.energy.gradient, &[n])?,
        array(py, rotations, &[n, 3, 3])?,
    ))
}
