//! `godeform._native`: Python bindings of godeform-core. Thin by design: each function
//! borrows its numpy inputs ([`arrays`]), releases the GIL, calls the core, and hands
//! back numpy arrays; errors become Python exceptions in one place ([`error`]).

mod arrays;
mod error;
mod interrupt;
mod model;

use godeform_core::arap::arap_energy;
use godeform_core::chamfer::{ChamferOptions, Direction, Method};
use godeform_core::emd::{EmdMode, EmdOptions};
use godeform_core::fit::FitOptions;
use godeform_core::graph::Graph as CoreGraph;
use godeform_core::io::ply::{self, Encoding};
use godeform_core::laplacian::laplacian_energy;
use godeform_core::neighbors::KdTree as CoreKdTree;
use godeform_core::{Batch, PointCloud, TriMesh, Vec3, cloud, frame, sampling};
use numpy::{IntoPyArray, PyArray1, PyArrayMethods};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::PyDict;

use crate::arrays::{batch, borrow, points};
use crate::error::IntoPy;
use crate::interrupt::interruptible;

type Array<'py, T> = Bound<'py, numpy::PyArrayDyn<T>>;

/// A flat vector as a numpy array of `shape` (moved, not copied).
fn array<'py, T: numpy::Element>(
    py: Python<'py>,
    values: Vec<T>,
    shape: &[usize],
) -> PyResult<Array<'py, T>> {
    values.into_pyarray(py).reshape(shape)
}

fn points_array<'py>(py: Python<'py>, p: &[Vec3], lead: &[usize]) -> PyResult<Array<'py, f32>> {
    let mut shape = lead.to_vec();
    shape.push(3);
    array(py, cloud::flat_from_points(p).to_vec(), &shape)
}

fn indices(v: &[u32]) -> Vec<i64> {
    v.iter().map(|&i| i64::from(i)).collect()
}

fn chamfer_options(direction: &str, method: &str) -> PyResult<ChamferOptions> {
    let direction = match direction {
        "both" => Direction::Both,
        "a_to_b" => Direction::AToB,
        other => {
            return Err(PyValueError::new_err(format!(
                "direction must be 'both' or 'a_to_b', got {other:?}"
            )));
        }
    };
    let method = match method {
        "auto" => Method::Auto,
        "brute" => Method::BruteForce,
        "kdtree" => Method::KdTree,
        other => {
            return Err(PyValueError::new_err(format!(
                "method must be 'auto', 'brute' or 'kdtree', got {other:?}"
            )));
        }
    };
    Ok(ChamferOptions { direction, method })
}

fn emd_options(max_relative_gap: Option<f64>) -> EmdOptions {
    EmdOptions {
        mode: max_relative_gap.map_or(EmdMode::Exact, |g| EmdMode::Approximate {
            max_relative_gap: g,
        }),
        ..EmdOptions::default()
    }
}

/// Chamfer distance (squared L2, mean both ways) between `a` (N, 3) and `b` (M, 3).
/// Returns `(distance, a_to_b, b_to_a, nearest_in_b, sq_dist_a, nearest_in_a, sq_dist_b)`.
#[pyfunction]
#[pyo3(signature = (a, b, direction = "both", method = "auto"))]
#[allow(clippy::type_complexity)]
fn chamfer<'py>(
    py: Python<'py>,
    a: &Bound<'py, PyAny>,
    b: &Bound<'py, PyAny>,
    direction: &str,
    method: &str,
) -> PyResult<(
    f64,
    f64,
    f64,
    Array<'py, i64>,
    Array<'py, f32>,
    Array<'py, i64>,
    Array<'py, f32>,
)> {
    let options = chamfer_options(direction, method)?;
    let (a, b) = (points(a, "a")?, points(b, "b")?);
    let (pa, pb) = (a.points()?, b.points()?);
    let r = py
        .detach(|| godeform_core::chamfer::chamfer(pa, pb, options))
        .py_err()?;
    let (na, nb) = (r.nearest_in_b.len(), r.nearest_in_a.len());
    Ok((
        r.distance,
        r.a_to_b,
        r.b_to_a,
        array(py, indices(&r.nearest_in_b), &[na])?,
        array(py, r.sq_dist_a, &[na])?,
        array(py, indices(&r.nearest_in_a), &[nb])?,
        array(py, r.sq_dist_b, &[nb])?,
    ))
}

/// Chamfer distances between matching clouds of `a` (B, N, 3) and `b` (B, M, 3).
/// Returns `(distances (B,), nearest_in_b (B, N), nearest_in_a (B, M))`; the last is
/// empty with `direction="a_to_b"`.
#[pyfunction]
#[pyo3(signature = (a, b, direction = "both", method = "auto"))]
fn chamfer_batch<'py>(
    py: Python<'py>,
    a: &Bound<'py, PyAny>,
    b: &Bound<'py, PyAny>,
    direction: &str,
    method: &str,
) -> PyResult<(Array<'py, f64>, Array<'py, i64>, Array<'py, i64>)> {
    let options = chamfer_options(direction, method)?;
    let (a, b) = (batch(a, "a")?, batch(b, "b")?);
    let (sa, sb) = (a.shape().to_vec(), b.shape().to_vec());
    if sa[0] != sb[0] {
        return Err(PyValueError::new_err(format!(
            "a holds {} clouds but b holds {}",
            sa[0], sb[0]
        )));
    }
    let (pa, pb) = (a.points()?, b.points()?);
    let results = py
        .detach(|| {
            godeform_core::chamfer::chamfer_batch(
                Batch::new(pa, sa[1])?,
                Batch::new(pb, sb[1])?,
                options,
            )
        })
        .py_err()?;
    let distances = results.iter().map(|r| r.distance).collect();
    let near_b: Vec<i64> = results
        .iter()
        .flat_map(|r| indices(&r.nearest_in_b))
        .collect();
    let near_a: Vec<i64> = results
        .iter()
        .flat_map(|r| indices(&r.nearest_in_a))
        .collect();
    let m = if options.direction == Direction::Both {
        sb[1]
    } else {
        0
    };
    Ok((
        array(py, distances, &[sa[0]])?,
        array(py, near_b, &[sa[0], sa[1]])?,
        array(py, near_a, &[sa[0], m])?,
    ))
}

/// Earth mover's distance (mean unsquared L2 over the optimal bijection) between
/// equally sized `a` and `b` (N, 3). Exact unless `max_relative_gap` is given. With
/// `labels_a`, `labels_b` (N,) uint32 and `mismatch_cost`, the cost of a pair is
/// `|a_i - b_j| + mismatch_cost [labels differ]` (the part-aware correspondence).
/// Returns `(distance, assignment, lower_bound, gap)`.
#[pyfunction]
#[pyo3(signature = (a, b, max_relative_gap = None, labels_a = None, labels_b = None, mismatch_cost = 0.0))]
fn emd<'py>(
    py: Python<'py>,
    a: &Bound<'py, PyAny>,
    b: &Bound<'py, PyAny>,
    max_relative_gap: Option<f64>,
    labels_a: Option<&Bound<'py, PyAny>>,
    labels_b: Option<&Bound<'py, PyAny>>,
    mismatch_cost: f32,
) -> PyResult<(f64, Array<'py, i64>, f64, f64)> {
    let (a, b) = (points(a, "a")?, points(b, "b")?);
    let (pa, pb) = (a.points()?, b.points()?);
    let options = emd_options(max_relative_gap);
    let r = match (labels_a, labels_b) {
        (None, None) => interruptible(py, pa.len(), || godeform_core::emd::emd(pa, pb, options))?,
        (Some(la), Some(lb)) => {
            let (la, lb) = (
                borrow::<u32>(la, "labels_a", 1, &[])?,
                borrow::<u32>(lb, "labels_b", 1, &[])?,
            );
            let labels = godeform_core::emd::LabelPenalty {
                a: la.slice()?,
                b: lb.slice()?,
                mismatch: mismatch_cost,
            };
            interruptible(py, pa.len(), || {
                godeform_core::emd::emd_with_labels(pa, pb, labels, options)
            })?
        }
        _ => {
            return Err(PyValueError::new_err(
                "labels_a and labels_b must be given together",
            ));
        }
    }
    .py_err()?;
    let n = r.assignment.len();
    Ok((
        r.distance,
        array(py, indices(&r.assignment), &[n])?,
        r.lower_bound,
        r.gap,
    ))
}

/// EMDs between matching clouds of `a` and `b` (B, N, 3), in parallel over the batch.
/// Returns `(distances (B,), assignments (B, N), gaps (B,))`.
#[pyfunction]
#[pyo3(signature = (a, b, max_relative_gap = None))]
fn emd_batch<'py>(
    py: Python<'py>,
    a: &Bound<'py, PyAny>,
    b: &Bound<'py, PyAny>,
    max_relative_gap: Option<f64>,
) -> PyResult<(Array<'py, f64>, Array<'py, i64>, Array<'py, f64>)> {
    let (a, b) = (batch(a, "a")?, batch(b, "b")?);
    let (sa, sb) = (a.shape().to_vec(), b.shape().to_vec());
    if sa[..2] != sb[..2] {
        return Err(PyValueError::new_err(format!(
            "a and b must have the same shape for EMD, got {sa:?} and {sb:?}"
        )));
    }
    let (pa, pb) = (a.points()?, b.points()?);
    let results = interruptible(py, pa.len(), || {
        godeform_core::emd::emd_batch(
            Batch::new(pa, sa[1])?,
            Batch::new(pb, sb[1])?,
            emd_options(max_relative_gap),
        )
    })?
    .py_err()?;
    let distances = results.iter().map(|r| r.distance).collect();
    let gaps = results.iter().map(|r| r.gap).collect();
    let assignment: Vec<i64> = results
        .iter()
        .flat_map(|r| indices(&r.assignment))
        .collect();
    Ok((
        array(py, distances, &[sa[0]])?,
        array(py, assignment, &[sa[0], sa[1]])?,
        array(py, gaps, &[sa[0]])?,
    ))
}

/// The `k` nearest points of `points` (N, 3) to each query (Q, 3), nearest first, ties
/// to the lower index. Returns `(indices (Q, k) int64, sq_dists (Q, k) float32)`.
#[pyfunction]
fn knn<'py>(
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
struct KdTree {
    tree: CoreKdTree,
}

#[pymethods]
impl KdTree {
    /// Builds the tree over `points` (N, 3) float32.
    #[new]
    fn new(py: Python<'_>, points: &Bound<'_, PyAny>) -> PyResult<KdTree> {
        let p = arrays::points(points, "points")?;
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
        let q = arrays::points(queries, "queries")?;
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
        let q = arrays::points(queries, "queries")?;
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
struct Graph {
    graph: CoreGraph,
}

#[pymethods]
impl Graph {
    /// The k-NN graph of `points` (N, 3) with uniform weights 1/k.
    #[staticmethod]
    fn knn(py: Python<'_>, points: &Bound<'_, PyAny>, k: usize) -> PyResult<Graph> {
        let p = arrays::points(points, "points")?;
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

fn mesh_from(vertices: &Bound<'_, PyAny>, faces: &Bound<'_, PyAny>) -> PyResult<TriMesh> {
    let v = points(vertices, "vertices")?;
    let f = borrow::<u32>(faces, "faces", 2, &[Some(3)])?;
    let faces = f
        .slice()?
        .chunks_exact(3)
        .map(|c| [c[0], c[1], c[2]])
        .collect();
    Ok(TriMesh::new(v.points()?.to_vec(), faces))
}

/// Laplacian energy `(1/N) sum_i |delta_i(X') - delta_i(X)|^2` on `graph` and its
/// gradient: `(value, gradient (N, 3))`. `rest=None` measures plain smoothness.
#[pyfunction]
#[pyo3(signature = (graph, rest, deformed))]
fn laplacian<'py>(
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
fn arap<'py>(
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

/// The `fit` baseline: `template` deformed onto `partial` (one-sided Chamfer + ARAP +
/// Laplacian, L-BFGS): `(points (N, 3), energy, initial_energy, chamfer, iterations)`.
#[pyfunction]
#[pyo3(signature = (template, partial, arap_weight = None, laplacian_weight = None, neighbors = None, iterations = None))]
fn fit<'py>(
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
/// units squared), `energy` and `initial_energy` (the shape objective), `candidate`.
/// `shape_iterations=0` estimates the pose only.
#[pyfunction]
#[pyo3(signature = (points, mask, intrinsics, rotations, candidates = None, silhouette_weight = None, shape_iterations = None))]
#[allow(clippy::too_many_arguments)]
fn refine_silhouette<'py>(
    py: Python<'py>,
    points: &Bound<'py, PyAny>,
    mask: &Bound<'py, PyAny>,
    intrinsics: (f32, f32, f32, f32),
    rotations: &Bound<'py, PyAny>,
    candidates: Option<usize>,
    silhouette_weight: Option<f64>,
    shape_iterations: Option<usize>,
) -> PyResult<Bound<'py, PyDict>> {
    use godeform_core::silhouette::{MaskTarget, SilhouetteOptions};
    let d = SilhouetteOptions::default();
    let options = SilhouetteOptions {
        candidates: candidates.unwrap_or(d.candidates),
        silhouette_weight: silhouette_weight.unwrap_or(d.silhouette_weight),
        shape_iterations: shape_iterations.unwrap_or(d.shape_iterations),
        ..d
    };
    let p = arrays::points(points, "points")?;
    let m = arrays::borrow::<bool>(mask, "mask", 2, &[None, None])?;
    let r = arrays::borrow::<f32>(rotations, "rotations", 3, &[Some(3), Some(3)])?;
    let (h, w) = (m.shape()[0] as u32, m.shape()[1] as u32);
    let image = godeform_core::render::Image {
        width: w,
        height: h,
        pixels: m.slice()?.to_vec(),
    };
    let (fx, fy, cx, cy) = intrinsics;
    let k = godeform_core::camera::Intrinsics {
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
            godeform_core::camera::Pose::from_rows(&[row(0), row(1), row(2), [0.0, 0.0, 0.0, 1.0]])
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
        godeform_core::silhouette::refine(ps, &target, &k, &turns, &options)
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
    Ok(out)
}

/// The cone model named by `cones` (`"exact"`) and `edges` (`"inscribed"` or
/// `"circumscribed"` pyramids of that many edges).
fn cone_model(cones: &str, edges: usize) -> PyResult<godeform_core::grasp::Cones> {
    use godeform_core::grasp::Cones;
    match cones {
        "exact" => Ok(Cones::Exact),
        "inscribed" => Ok(Cones::Inscribed(edges)),
        "circumscribed" => Ok(Cones::Circumscribed(edges)),
        _ => Err(PyValueError::new_err(format!(
            "cones {cones:?}: expected exact, inscribed or circumscribed"
        ))),
    }
}

/// Grasp quality of contacts at `positions` (M, 3) with inward unit `normals` (M, 3)
/// and friction `friction`, torques about `center` divided by `torque_scale`: a dict of
/// `force_closure`, `rank`, `margin` (None when no balanced forces exist), `epsilon`,
/// `direction` (6,) and `radial`.
#[pyfunction]
#[pyo3(signature = (positions, normals, friction, center = (0.0, 0.0, 0.0), torque_scale = 1.0, cones = "exact", edges = 8, directions = None, seed = 0))]
#[allow(clippy::too_many_arguments)]
fn grasp_quality<'py>(
    py: Python<'py>,
    positions: &Bound<'py, PyAny>,
    normals: &Bound<'py, PyAny>,
    friction: f64,
    center: (f32, f32, f32),
    torque_scale: f64,
    cones: &str,
    edges: usize,
    directions: Option<usize>,
    seed: u64,
) -> PyResult<Bound<'py, PyDict>> {
    use godeform_core::grasp::{Contact, EpsilonOptions, Grasp, WrenchFrame};
    let (p, n) = (points(positions, "positions")?, points(normals, "normals")?);
    let (ps, ns) = (p.points()?, n.points()?);
    if ps.len() != ns.len() {
        return Err(PyValueError::new_err(format!(
            "positions: {} contacts but {} normals",
            ps.len(),
            ns.len()
        )));
    }
    let grasp = Grasp {
        contacts: ps
            .iter()
            .zip(ns)
            .map(|(&position, &normal)| Contact { position, normal })
            .collect(),
        friction,
        torque_scale: None,
    };
    let frame = WrenchFrame {
        center: Vec3::new(center.0, center.1, center.2),
        torque_scale,
    };
    let cones = cone_model(cones, edges)?;
    let d = EpsilonOptions::default();
    let options = EpsilonOptions {
        directions: directions.unwrap_or(d.directions),
        seed,
        ..d
    };
    let q = py
        .detach(|| godeform_core::grasp::quality_with(&grasp, &frame, cones, options))
        .py_err()?;
    let (c, e) = (q.closure, q.epsilon);
    let out = PyDict::new(py);
    out.set_item("force_closure", c.force_closure)?;
    out.set_item("rank", c.rank)?;
    out.set_item("margin", c.margin)?;
    out.set_item("epsilon", e.epsilon)?;
    out.set_item("direction", array(py, e.direction.to_vec(), &[6])?)?;
    out.set_item("radial", e.radial)?;
    Ok(out)
}

/// Farthest point sampling: `count` distinct indices into `points`, from `start`.
#[pyfunction]
#[pyo3(signature = (points, count, start = 0))]
fn farthest_point_sampling<'py>(
    py: Python<'py>,
    points: &Bound<'py, PyAny>,
    count: usize,
    start: usize,
) -> PyResult<Array<'py, i64>> {
    let p = arrays::points(points, "points")?;
    let slice = p.points()?;
    let picked = py
        .detach(|| sampling::farthest_point_sampling(slice, count, start))
        .py_err()?;
    array(py, indices(&picked), &[count])
}

/// Area-weighted uniform samples on a mesh: `(points (n, 3), normals (n, 3), faces (n,))`.
#[pyfunction]
#[pyo3(signature = (vertices, faces, count, seed = 0))]
fn sample_surface<'py>(
    py: Python<'py>,
    vertices: &Bound<'py, PyAny>,
    faces: &Bound<'py, PyAny>,
    count: usize,
    seed: u64,
) -> PyResult<(Array<'py, f32>, Array<'py, f32>, Array<'py, i64>)> {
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
fn normalize<'py>(
    py: Python<'py>,
    points: &Bound<'py, PyAny>,
) -> PyResult<(Array<'py, f32>, Array<'py, f32>, f32)> {
    let p = arrays::points(points, "points")?;
    let mut copy = p.points()?.to_vec();
    let f = frame::normalize(&mut copy).py_err()?;
    Ok((
        points_array(py, &copy, &[copy.len()])?,
        array(py, f.center.to_array().to_vec(), &[3])?,
        f.scale,
    ))
}

/// Reads a colour image, PNG or JPEG (told by its first bytes), as an `(H, W, 3)` uint8
/// array, exactly as `godeform deform --image` reads it: alpha dropped, grey repeated,
/// palettes expanded, 16-bit values reduced to their high byte.
#[pyfunction]
fn read_image<'py>(py: Python<'py>, path: std::path::PathBuf) -> PyResult<Array<'py, u8>> {
    let image = py
        .detach(|| godeform_core::io::image::read_rgb(&path))
        .py_err()?;
    let shape = [image.height as usize, image.width as usize, 3];
    array(py, image.pixels.into_iter().flatten().collect(), &shape)
}

/// Reads an object mask, PNG or JPEG, as an `(H, W)` bool array, exactly as `godeform
/// deform --mask` reads it: covered where the alpha of a cut-out, or else the grey
/// value, is above 127.
#[pyfunction]
fn read_mask<'py>(py: Python<'py>, path: std::path::PathBuf) -> PyResult<Array<'py, bool>> {
    let mask = py
        .detach(|| godeform_core::io::image::read_mask(&path))
        .py_err()?;
    let shape = [mask.height as usize, mask.width as usize];
    array(py, mask.pixels, &shape)
}

/// Reads a mesh or point cloud (`.ply`, `.obj`, `.npy`) into a dict with `vertices`,
/// `faces` (uint32, possibly empty), and where present `normals`, `colors` (uint8) and
/// one entry per extra PLY vertex property under `properties`.
#[pyfunction]
fn read_mesh<'py>(py: Python<'py>, path: std::path::PathBuf) -> PyResult<Bound<'py, PyDict>> {
    let mesh = py.detach(|| godeform_core::io::read_mesh(&path)).py_err()?;
    let v = &mesh.vertices;
    let n = v.len();
    let out = PyDict::new(py);
    out.set_item("vertices", points_array(py, &v.positions, &[n])?)?;
    let faces: Vec<u32> = mesh.faces.iter().flatten().copied().collect();
    out.set_item("faces", array(py, faces, &[mesh.faces.len(), 3])?)?;
    if let Some(normals) = &v.normals {
        out.set_item("normals", points_array(py, normals, &[n])?)?;
    }
    if let Some(colors) = &v.colors {
        out.set_item(
            "colors",
            array(py, colors.iter().flatten().copied().collect(), &[n, 3])?,
        )?;
    }
    let props = PyDict::new(py);
    for p in &v.properties {
        use godeform_core::cloud::Scalars;
        let value = match &p.values {
            Scalars::U8(x) => PyArray1::from_slice(py, x).into_any(),
            Scalars::I32(x) => PyArray1::from_slice(py, x).into_any(),
            Scalars::U32(x) => PyArray1::from_slice(py, x).into_any(),
            Scalars::F32(x) => PyArray1::from_slice(py, x).into_any(),
            Scalars::F64(x) => PyArray1::from_slice(py, x).into_any(),
        };
        props.set_item(&p.name, value)?;
    }
    out.set_item("properties", props)?;
    Ok(out)
}

/// Writes a PLY file: `vertices` (N, 3) float32, optional `faces` (F, 3) uint32,
/// `normals` (N, 3) float32, `colors` (N, 3) uint8, and `properties`, a dict of 1-D
/// arrays (float32, float64, int32, uint32 or uint8) of length N.
#[pyfunction]
#[pyo3(signature = (path, vertices, faces = None, normals = None, colors = None, properties = None, encoding = "binary_little_endian"))]
#[allow(clippy::too_many_arguments)]
fn write_ply<'py>(
    py: Python<'py>,
    path: std::path::PathBuf,
    vertices: &Bound<'py, PyAny>,
    faces: Option<&Bound<'py, PyAny>>,
    normals: Option<&Bound<'py, PyAny>>,
    colors: Option<&Bound<'py, PyAny>>,
    properties: Option<&Bound<'py, PyDict>>,
    encoding: &str,
) -> PyResult<()> {
    use godeform_core::cloud::{Property, Scalars};
    let encoding = match encoding {
        "ascii" => Encoding::Ascii,
        "binary_little_endian" => Encoding::BinaryLittleEndian,
        "binary_big_endian" => Encoding::BinaryBigEndian,
        other => {
            return Err(PyValueError::new_err(format!(
                "encoding must be 'ascii', 'binary_little_endian' or 'binary_big_endian', got {other:?}"
            )));
        }
    };
    let mut cloud = PointCloud::from_positions(points(vertices, "vertices")?.points()?.to_vec());
    if let Some(n) = normals {
        cloud.normals = Some(points(n, "normals")?.points()?.to_vec());
    }
    if let Some(c) = colors {
        let c = borrow::<u8>(c, "colors", 2, &[Some(3)])?;
        cloud.colors = Some(
            c.slice()?
                .chunks_exact(3)
                .map(|c| [c[0], c[1], c[2]])
                .collect(),
        );
    }
    if let Some(props) = properties {
        for (key, value) in props.iter() {
            let name: String = key.extract()?;
            let what = format!("properties[{name:?}]");
            let values = if let Ok(a) = borrow::<f32>(&value, &what, 1, &[]) {
                Scalars::F32(a.slice()?.to_vec())
            } else if let Ok(a) = borrow::<f64>(&value, &what, 1, &[]) {
                Scalars::F64(a.slice()?.to_vec())
            } else if let Ok(a) = borrow::<i32>(&value, &what, 1, &[]) {
                Scalars::I32(a.slice()?.to_vec())
            } else if let Ok(a) = borrow::<u32>(&value, &what, 1, &[]) {
                Scalars::U32(a.slice()?.to_vec())
            } else {
                Scalars::U8(borrow::<u8>(&value, &what, 1, &[])?.slice()?.to_vec())
            };
            cloud.properties.push(Property { name, values });
        }
    }
    let faces = match faces {
        Some(f) => borrow::<u32>(f, "faces", 2, &[Some(3)])?
            .slice()?
            .chunks_exact(3)
            .map(|c| [c[0], c[1], c[2]])
            .collect(),
        None => Vec::new(),
    };
    let mesh = TriMesh {
        vertices: cloud,
        faces,
    };
    py.detach(|| ply::write_ply(&path, &mesh, encoding))
        .py_err()
}

/// Number of threads the Rust core computes with.
#[pyfunction]
fn threads() -> usize {
    godeform_core::threads()
}

#[pymodule]
fn _native(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(chamfer, m)?)?;
    m.add_function(wrap_pyfunction!(chamfer_batch, m)?)?;
    m.add_function(wrap_pyfunction!(emd, m)?)?;
    m.add_function(wrap_pyfunction!(emd_batch, m)?)?;
    m.add_function(wrap_pyfunction!(knn, m)?)?;
    m.add_function(wrap_pyfunction!(laplacian, m)?)?;
    m.add_function(wrap_pyfunction!(arap, m)?)?;
    m.add_function(wrap_pyfunction!(farthest_point_sampling, m)?)?;
    m.add_function(wrap_pyfunction!(fit, m)?)?;
    m.add_function(wrap_pyfunction!(refine_silhouette, m)?)?;
    m.add_function(wrap_pyfunction!(grasp_quality, m)?)?;
    m.add_function(wrap_pyfunction!(sample_surface, m)?)?;
    m.add_function(wrap_pyfunction!(normalize, m)?)?;
    m.add_function(wrap_pyfunction!(read_image, m)?)?;
    m.add_function(wrap_pyfunction!(read_mask, m)?)?;
    m.add("TRAINING_FILL", godeform_model::isolate::TRAINING_FILL)?;
    m.add_function(wrap_pyfunction!(read_mesh, m)?)?;
    m.add_function(wrap_pyfunction!(write_ply, m)?)?;
    m.add_function(wrap_pyfunction!(threads, m)?)?;
    m.add_class::<KdTree>()?;
    m.add_class::<model::Model>()?;
    m.add_class::<model::PreparedTemplate>()?;
    m.add_class::<Graph>()?;
    Ok(())
}
