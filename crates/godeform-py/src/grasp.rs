//! Grasp quality: force closure and the epsilon metric.

use godeform_core::Vec3;
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::PyDict;

use crate::arrays::{Array, Count, array, points, points_array};
use crate::error::IntoPy;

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
#[pyo3(signature = (positions, normals, friction, center = (0.0, 0.0, 0.0), torque_scale = 1.0, cones = "exact", edges = Count(8), directions = None, seed = 0))]
#[allow(clippy::too_many_arguments)]
pub(crate) fn grasp_quality<'py>(
    py: Python<'py>,
    positions: &Bound<'py, PyAny>,
    normals: &Bound<'py, PyAny>,
    friction: f64,
    center: (f32, f32, f32),
    torque_scale: f64,
    cones: &str,
    edges: Count,
    directions: Option<Count>,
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
    let cones = cone_model(cones, edges.0)?;
    let d = EpsilonOptions::default();
    let options = EpsilonOptions {
        directions: directions.map_or(d.directions, |c| c.0),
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

/// The unit normal of `surface` (M, 3) at each point of `at` (N, 3): the normal of the
/// plane fitted to its `neighbors` nearest surface points, turned to agree with `like`
/// (N, 3), the rule by which `godeform grasp` and `transfer` re-estimate a template's
/// normals on a deformed shape. (N, 3) float32.
#[pyfunction]
#[pyo3(signature = (surface, at, like, neighbors = Count(16)))]
pub(crate) fn normals_at<'py>(
    py: Python<'py>,
    surface: &Bound<'py, PyAny>,
    at: &Bound<'py, PyAny>,
    like: &Bound<'py, PyAny>,
    neighbors: Count,
) -> PyResult<Array<'py, f32>> {
    let (s, a, l) = (
        points(surface, "surface")?,
        points(at, "at")?,
        points(like, "like")?,
    );
    let (s, a, l) = (s.points()?, a.points()?, l.points()?);
    let normals = py
        .detach(|| godeform_core::grasp::normals_at(s, a, l, neighbors.0))
        .py_err()?;
    points_array(py, &normals, &[normals.len()])
}
