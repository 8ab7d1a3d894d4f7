//! k-NN queries, the kd-tree class and the neighbourhood graph class.

use godeform_core::geometry::graph::Graph as CoreGraph;
use godeform_core::geometry::neighbors::{KdTree as CoreKdTree, KnnResult};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;

use crate::arrays::{Array, Count, array, borrow, indices, mesh_from};
use crate::error::IntoPy;
use crate::interrupt::interruptible;

/// The `k` nearest points of `points` (N, 3) to each query (Q, 3), nearest first, ties
/// to the lower index. Returns `(indices (Q, k) int64, sq_dists (Q, k) float32)`.
/// Passing one array as both (a cloud's own k-NN graph) searches in the tree's order.
#[pyfunction]
pub(crate) fn knn<'py>(
    py: Python<'py>,
    points: &Bound<'py, PyAny>,
    queries: &Bound<'py, PyAny>,
    k: Count,
) -> PyResult<(Array<'py, i64>, Array<'py, f32>)> {
    let k = k.0;
    let (p, q) = (
        crate::arrays::points(points, "points")?,
        crate::arrays::points(queries, "queries")?,
    );
    let (p, q) = (p.points()?, q.points()?);
    let r = interruptible(py, p.len().max(q.len()), || {
        godeform_core::geometry::neighbors::knn(p, q, k)
    })?
    .py_err()?;
    knn_arrays(py, r, q.len())
}

/// A k-NN result as `(indices (Q, k) int64, sq_dists (Q, k) float32)`.
fn knn_arrays<'py>(
    py: Python<'py>,
    r: KnnResult,
    queries: usize,
) -> PyResult<(Array<'py, i64>, Array<'py, f32>)> {
    Ok((
        array(py, indices(&r.indices), &[queries, r.k])?,
        array(py, r.sq_dists, &[queries, r.k])?,
    ))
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
        let tree = interruptible(py, slice.len(), || CoreKdTree::build(slice))?.py_err()?;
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
        k: Count,
    ) -> PyResult<(Array<'py, i64>, Array<'py, f32>)> {
        let k = k.0;
        let q = crate::arrays::points(queries, "queries")?;
        let slice = q.points()?;
        let work = self.tree.len().max(slice.len());
        let r = interruptible(py, work, || self.tree.knn_batch(slice, k))?.py_err()?;
        knn_arrays(py, r, slice.len())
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
        let work = self.tree.len().max(slice.len());
        let (offsets, found) =
            interruptible(py, work, || self.tree.radius_batch(slice, radius))?.py_err()?;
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

/// The most vertices [`Graph::from_edges`] takes (its offsets are allocated up front).
const MAX_GRAPH_VERTICES: usize = 1 << 27;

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
            graph: interruptible(py, slice.len(), || CoreGraph::knn(slice, k))?.py_err()?,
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

    /// The graph of `n` vertices with the undirected edges `i[e] - j[e]` (int64, each
    /// pair once, i != j) of weight `w[e]` (float64, finite), held in both directions (a
    /// pair given twice adds its weights): e.g. a Laplacian's off-diagonal weights.
    #[staticmethod]
    fn from_edges(
        n: Count,
        i: &Bound<'_, PyAny>,
        j: &Bound<'_, PyAny>,
        w: &Bound<'_, PyAny>,
    ) -> PyResult<Graph> {
        let n = n.0;
        if n > MAX_GRAPH_VERTICES {
            return Err(PyValueError::new_err(format!(
                "n = {n} vertices: at most {MAX_GRAPH_VERTICES}"
            )));
        }
        let (i, j) = (
            borrow::<i64>(i, "i", 1, &[])?,
            borrow::<i64>(j, "j", 1, &[])?,
        );
        let w = borrow::<f64>(w, "w", 1, &[])?;
        let (i, j, w) = (i.slice()?, j.slice()?, w.slice()?);
        if i.len() != j.len() || i.len() != w.len() {
            return Err(PyValueError::new_err(format!(
                "i, j and w must have one entry per edge, got {}, {} and {}",
                i.len(),
                j.len(),
                w.len()
            )));
        }
        let index = |name: &str, v: i64| -> PyResult<u32> {
            u32::try_from(v)
                .ok()
                .filter(|&x| (x as usize) < n)
                .ok_or_else(|| {
                    PyValueError::new_err(format!("{name}: vertex {v} is not below n = {n}"))
                })
        };
        let mut edges = Vec::with_capacity(i.len());
        for e in 0..i.len() {
            let (a, b) = (index("i", i[e])?, index("j", j[e])?);
            if a == b || !w[e].is_finite() {
                return Err(PyValueError::new_err(format!(
                    "edge {e}: {a} - {b} of weight {}: an edge joins two vertices with a finite weight",
                    w[e]
                )));
            }
            edges.push((a.min(b), a.max(b), w[e]));
        }
        edges.sort_by_key(|&(a, b, _)| (a, b));
        edges.dedup_by(|later, kept| {
            let same = (later.0, later.1) == (kept.0, kept.1);
            if same {
                kept.2 += later.2;
            }
            same
        });
        Ok(Graph {
            graph: CoreGraph::from_symmetric_edges(n, &edges),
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
