//! k-NN queries, the kd-tree class and the neighbourhood graph class.

use godeform_core::geometry::graph::Graph as CoreGraph;
use godeform_core::geometry::neighbors::KdTree as CoreKdTree;
use pyo3::prelude::*;

use crate::arrays::{Array, array, indices, mesh_from};
use crate::error::IntoPy;

/// The `k` nearest points of `points` (N, 3) to each query (Q, 3), nearest first, ties
/// to the lower index. Returns `(indices (Q, k) int64, sq_dists (Q, k) float32)`.
#[pyfunction]
pub(crate) fn knn<'py>(
    py: Python<'py>,
    points: &Bound<'py, PyAny>,
    queries: &Bound<'py, PyAny>,
    k: usize,
) -> PyResult<(Array<'py, i64>, Array<'py, f32>)> {
    let tree = KdTree::new(py, points)?;
    tree.knn(py, queries, k)
}

/// A kd-tree over a point cloud, for repeated exact k-NN and radius queries.
#[pyclass(module = "godeform._native", frozen)]
pub(crate) struct KdTree {
    tree: CoreKdTree,
}

#[pymethods]
impl KdTree {
    /// Builds the tree over `points` (N, 3) float32.
    #[new]
    fn new(py: Python<'_>, points: &Bound<'_, PyAny>) -> PyResult<KdTree> {
        let p = crate::arrays::points(points, "points")?;
        let slice = p.points()?;
        let tree = py.detach(|| CoreKdTree::build(slice)).py_err()?;
        Ok(KdTree { tree })
    }

    /// Number of points.
    fn __len__(&self) -> usize {
        self.tree.len()
    }

    /// `(indices (Q, k) int64, sq_dists (Q, k) float32)` of the `k` nearest points.
    fn knn<'py>(
        &self,
        py: Python<'py>,
        queries: &Bound<'py, PyAny>,
        k: usize,
    ) -> PyResult<(Array<'py, i64>, Array<'py, f32>)> {
        let q = crate::arrays::points(queries, "queries")?;
        let slice = q.points()?;
        let r = py.detach(|| self.tree.knn_batch(slice, k)).py_err()?;
        let n = slice.len();
        Ok((
            array(py, indices(&r.indices), &[n, k])?,
            array(py, r.sq_dists, &[n, k])?,
        ))
    }

    /// Points within `radius` of each query as CSR: `(offsets (Q + 1,), indices, sq_dists)`,
    /// the neighbours of query `i` being `indices[offsets[i]:offsets[i + 1]]`, nearest first.
    fn radius<'py>(
        &self,
        py: Python<'py>,
        queries: &Bound<'py, PyAny>,
        radius: f32,
    ) -> PyResult<(Array<'py, i64>, Array<'py, i64>, Array<'py, f32>)> {
        let q = crate::arrays::points(queries, "queries")?;
        let slice = q.points()?;
        let (offsets, found) = py
            .detach(|| self.tree.radius_batch(slice, radius))
            .py_err()?;
        let offsets: Vec<i64> = offsets.iter().map(|&o| o as i64).collect();
        let idx: Vec<i64> = found.iter().map(|n| i64::from(n.index)).collect();
        let d: Vec<f32> = found.iter().map(|n| n.sq_dist).collect();
        let (no, nf) = (offsets.len(), idx.len());
        Ok((
            array(py, offsets, &[no])?,
            array(py, idx, &[nf])?,
            array(py, d, &[nf])?,
        ))
    }
}

/// A weighted neighbourhood graph for the Laplacian and ARAP energies.
#[pyclass(module = "godeform._native", frozen)]
pub(crate) struct Graph {
    pub(crate) graph: CoreGraph,
}

#[pymethods]
impl Graph {
    /// The k-NN graph of `points` (N, 3) with uniform weights 1/k.
    #[staticmethod]
    fn knn(py: Python<'_>, points: &Bound<'_, PyAny>, k: usize) -> PyResult<Graph> {
        let p = crate::arrays::points(points, "points")?;
        let slice = p.points()?;
        Ok(Graph {
            graph: py.detach(|| CoreGraph::knn(slice, k)).py_err()?,
        })
    }

    /// The cotangent graph of a triangle mesh: `vertices` (N, 3) float32, `faces` (F, 3) uint32.
    #[staticmethod]
    fn cotangent(
        py: Python<'_>,
        vertices: &Bound<'_, PyAny>,
        faces: &Bound<'_, PyAny>,
    ) -> PyResult<Graph> {
        let mesh = mesh_from(vertices, faces)?;
        Ok(Graph {
            graph: py.detach(|| CoreGraph::cotangent(&mesh)).py_err()?,
        })
    }

    /// Number of vertices.
    fn __len__(&self) -> usize {
        self.graph.len()
    }

    /// `(offsets (N + 1,), neighbors, weights)` in CSR form.
    fn csr<'py>(
        &self,
        py: Python<'py>,
    ) -> PyResult<(Array<'py, i64>, Array<'py, i64>, Array<'py, f64>)> {
        let g = &self.graph;
        let offsets: Vec<i64> = g.offsets.iter().map(|&o| o as i64).collect();
        let (no, ne) = (offsets.len(), g.neighbors.len());
        Ok((
            array(py, offsets, &[no])?,
            array(py, indices(&g.neighbors), &[ne])?,
            array(py, g.weights.clone(), &[ne])?,
        ))
    }
}
