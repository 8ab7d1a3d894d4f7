//! The deformation of points carried to a mesh (`godeform.BoundMesh`).

use godeform_core::geometry::mesh_deform::{BoundMesh as CoreBoundMesh, MeshDeformOptions};
use pyo3::prelude::*;

use crate::arrays::{Array, array, indices, mesh_from, points_array};
use crate::error::IntoPy;
use crate::interrupt::interruptible;

/// A template mesh bound to the template's points, moved by [`BoundMesh::deform`]
/// through their deformation (`godeform_core::geometry::mesh_deform`).
#[pyclass(module = "godeform._native", frozen)]
pub(crate) struct BoundMesh {
    bound: CoreBoundMesh,
}

#[pymethods]
impl BoundMesh {
    /// Binds the mesh `vertices` (V, 3) float32 / `faces` (F, 3) uint32 to `points`
    /// (N, 3) float32 on its surface: welded, split where edges are longer than
    /// `max_edge` times the points' spacing, each point tied to its nearest surface spot.
    /// The solve's weights and stopping rule are `MeshDeformOptions`' (None: its defaults).
    #[new]
    #[allow(clippy::too_many_arguments)]
    #[pyo3(signature = (vertices, faces, points, *, max_edge = None, rigidity = None, anchor = None, iterations = None, tolerance = None))]
    fn new(
        py: Python<'_>,
        vertices: &Bound<'_, PyAny>,
        faces: &Bound<'_, PyAny>,
        points: &Bound<'_, PyAny>,
        max_edge: Option<f32>,
        rigidity: Option<f64>,
        anchor: Option<f64>,
        iterations: Option<usize>,
        tolerance: Option<f64>,
    ) -> PyResult<BoundMesh> {
        let mesh = mesh_from(vertices, faces)?;
        let p = crate::arrays::points(points, "points")?;
        let p = p.points()?;
        let d = MeshDeformOptions::default();
        let options = MeshDeformOptions {
            max_edge: max_edge.unwrap_or(d.max_edge),
            rigidity: rigidity.unwrap_or(d.rigidity),
            anchor: anchor.unwrap_or(d.anchor),
            iterations: iterations.unwrap_or(d.iterations),
            tolerance: tolerance.unwrap_or(d.tolerance),
            ..d
        };
        let bound = interruptible(py, mesh.faces.len(), || {
            CoreBoundMesh::bind(&mesh, p, options)
        })?
        .py_err()?;
        Ok(BoundMesh { bound })
    }

    /// The rest mesh's vertices (V', 3) float32, after welding and splitting.
    #[getter]
    fn vertices<'py>(&self, py: Python<'py>) -> PyResult<Array<'py, f32>> {
        let v = self.bound.mesh().positions();
        points_array(py, v, &[v.len()])
    }

    /// The rest mesh's faces (F', 3) int64.
    #[getter]
    fn faces<'py>(&self, py: Python<'py>) -> PyResult<Array<'py, i64>> {
        let f = &self.bound.mesh().faces;
        array(py, indices(f.as_flattened()), &[f.len(), 3])
    }

    /// For each face, the input face it lies in (F',) int64.
    #[getter]
    fn parents<'py>(&self, py: Python<'py>) -> PyResult<Array<'py, i64>> {
        let p = self.bound.parents();
        array(py, indices(p), &[p.len()])
    }

    /// The vertices (V', 3) float32 moved through `deformed` (N, 3), the images of the
    /// bound points in order, and the energy reached.
    fn deform<'py>(
        &self,
        py: Python<'py>,
        deformed: &Bound<'py, PyAny>,
    ) -> PyResult<(Array<'py, f32>, f64)> {
        let d = crate::arrays::points(deformed, "deformed")?;
        let d = d.points()?;
        let work = self.bound.mesh().faces.len();
        let out = interruptible(py, work, || self.bound.deform(d))?.py_err()?;
        let v = out.mesh.positions();
        Ok((points_array(py, v, &[v.len()])?, out.energy))
    }
}
