//! Chamfer distance and EMD, single and batched.

use godeform_core::Batch;
use godeform_core::geometry::chamfer::{ChamferOptions, Direction, Method};
use godeform_core::geometry::emd::{EmdMode, EmdOptions};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;

use crate::arrays::{Array, array, batch, borrow, indices, points};
use crate::error::IntoPy;
use crate::interrupt::interruptible;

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
pub(crate) fn chamfer<'py>(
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
    let r = interruptible(py, pa.len().max(pb.len()), || {
        godeform_core::geometry::chamfer::chamfer(pa, pb, options)
    })?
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
pub(crate) fn chamfer_batch<'py>(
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
    let results = interruptible(py, pa.len().max(pb.len()), || {
        godeform_core::geometry::chamfer::chamfer_batch(
            Batch::new(pa, sa[1])?,
            Batch::new(pb, sb[1])?,
            options,
        )
    })?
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
pub(crate) fn emd<'py>(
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
        (None, None) => interruptible(py, pa.len(), || {
            godeform_core::geometry::emd::emd(pa, pb, options)
        })?,
        (Some(la), Some(lb)) => {
            let (la, lb) = (
                borrow::<u32>(la, "labels_a", 1, &[])?,
                borrow::<u32>(lb, "labels_b", 1, &[])?,
            );
            let labels = godeform_core::geometry::emd::LabelPenalty {
                a: la.slice()?,
                b: lb.slice()?,
                mismatch: mismatch_cost,
            };
            interruptible(py, pa.len(), || {
                godeform_core::geometry::emd::emd_with_labels(pa, pb, labels, options)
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
pub(crate) fn emd_batch<'py>(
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
        godeform_core::geometry::emd::emd_batch(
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
