//! Multi-fingered hands read from MJCF, and their forward kinematics (`godeform.Hand`).

use std::collections::HashMap;
use std::path::PathBuf;

use glam::{DMat4, DVec3};
use godeform_core::hand::{
    Configuration, Frame, GraspOptions, Hand as CoreHand, HandGrasp, Kinematics, Object,
    SurfacePoint, TERM_NAMES, Terms, Weights,
};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::PyDict;

use crate::arrays::{Array, array, borrow};
use crate::error::IntoPy;
use crate::interrupt::{NETWORK, interruptible};

/// A hand read from an MJCF file (`godeform_core::hand`): bodies, joints in MuJoCo's
/// `qpos` order, and forward kinematics in float64.
#[pyclass(module = "godeform._native", frozen)]
pub(crate) struct Hand {
    hand: CoreHand,
}

impl Hand {
    /// The kinematics at `root` (4, 4) float64 (the hand's file frame in the object's)
    /// and `q` (J,) float64.
    fn kinematics(&self, root: &Bound<'_, PyAny>, q: &Bound<'_, PyAny>) -> PyResult<Kinematics> {
        self.hand.forward(&Hand::configuration(root, q)?).py_err()
    }

    /// The configuration `root` (4, 4), `q` (J,).
    fn configuration(root: &Bound<'_, PyAny>, q: &Bound<'_, PyAny>) -> PyResult<Configuration> {
        let r = borrow::<f64>(root, "root", 2, &[Some(4), Some(4)])?;
        let m = DMat4::from_cols_array(&slice16(r.slice()?)).transpose();
        Ok(Configuration {
            root: Frame::from_matrix(m).py_err()?,
            q: borrow::<f64>(q, "q", 1, &[])?.slice()?.to_vec(),
        })
    }

    fn body_index(&self, body: usize) -> PyResult<usize> {
        if body < self.hand.bodies.len() {
            Ok(body)
        } else {
            Err(PyValueError::new_err(format!(
                "body {body}: the hand has {} bodies",
                self.hand.bodies.len()
            )))
        }
    }
}

/// `(body (K,) int64, geom (K,) int64, local (K, 3) float64, normal (K, 3) float64)`.
type PointArrays<'py> = (
    Array<'py, i64>,
    Array<'py, i64>,
    Array<'py, f64>,
    Array<'py, f64>,
);

fn point_arrays<'py>(py: Python<'py>, points: &[SurfacePoint]) -> PyResult<PointArrays<'py>> {
    let k = points.len();
    let flat = |f: fn(&SurfacePoint) -> DVec3| -> Vec<f64> {
        points.iter().flat_map(|p| f(p).to_array()).collect()
    };
    Ok((
        array(py, points.iter().map(|p| p.body as i64).collect(), &[k])?,
        array(py, points.iter().map(|p| p.geom as i64).collect(), &[k])?,
        array(py, flat(|p| p.local), &[k, 3])?,
        array(py, flat(|p| p.normal), &[k, 3])?,
    ))
}

/// An object from `points` (N, 3), `normals` (N, 3) float64 and `contact` (N,) float64.
fn object(
    points: &Bound<'_, PyAny>,
    normals: &Bound<'_, PyAny>,
    contact: &Bound<'_, PyAny>,
    mesh: Option<(Bound<'_, PyAny>, Bound<'_, PyAny>)>,
) -> PyResult<Object> {
    let vectors = |a: &Bound<'_, PyAny>, name: &str| -> PyResult<Vec<DVec3>> {
        let b = borrow::<f64>(a, name, 2, &[Some(3)])?;
        Ok(b.slice()?
            .chunks_exact(3)
            .map(|c| DVec3::new(c[0], c[1], c[2]))
            .collect())
    };
    let c = borrow::<f64>(contact, "contact", 1, &[])?;
    let object = Object::new(
        &vectors(points, "points")?,
        &vectors(normals, "normals")?,
        c.slice()?,
    )
    .py_err()?;
    let Some((vertices, faces)) = mesh else {
        return Ok(object);
    };
    let f = borrow::<u32>(&faces, "mesh faces", 2, &[Some(3)])?;
    let faces: Vec<[u32; 3]> = f
        .slice()?
        .chunks_exact(3)
        .map(|t| [t[0], t[1], t[2]])
        .collect();
    object
        .with_mesh(&vectors(&vertices, "mesh vertices")?, &faces)
        .py_err()
}

/// The options of a grasp call, from its keyword arguments; `weights` replaces the
/// named weights of the energy (`contact`, `facing`, `closure`, `penetration`,
/// `self_collision`, `tendons`).
fn options(
    starts: usize,
    iterations: usize,
    seed: u64,
    friction: f64,
    spacing: f64,
    weights: Option<HashMap<String, f64>>,
) -> PyResult<GraspOptions> {
    let mut w = Weights::default();
    for (name, value) in weights.unwrap_or_default() {
        let mut named = w.named_mut();
        let Some((_, slot)) = named.iter_mut().find(|(n, _)| *n == name) else {
            return Err(PyValueError::new_err(format!(
                "weights: no weight named {name:?} ({})",
                TERM_NAMES.join(", ")
            )));
        };
        if !(value >= 0.0 && value.is_finite()) {
            return Err(PyValueError::new_err(format!(
                "weights: {name} must be a finite value of at least 0, got {value}"
            )));
        }
        **slot = value;
    }
    Ok(GraspOptions {
        starts,
        iterations,
        seed,
        friction,
        spacing,
        weights: w,
        ..GraspOptions::default()
    })
}

fn terms_dict<'py>(py: Python<'py>, t: &Terms) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    for (k, v) in t.named().into_iter().chain([("total", t.total())]) {
        d.set_item(k, v)?;
    }
    Ok(d)
}

fn grasp_dict<'py>(
    py: Python<'py>,
    hand: &CoreHand,
    g: &HandGrasp,
) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    let root = g
        .configuration
        .root
        .to_matrix()
        .transpose()
        .to_cols_array()
        .to_vec();
    d.set_item("root", array(py, root, &[4, 4])?)?;
    d.set_item(
        "q",
        array(py, g.configuration.q.clone(), &[hand.joints.len()])?,
    )?;
    d.set_item("close", array(py, g.close.clone(), &[hand.joints.len()])?)?;
    d.set_item("terms", terms_dict(py, &g.terms)?)?;
    d.set_item("penetration", g.penetration)?;
    d.set_item("self_penetration", g.self_penetration)?;
    let tips = g.contacts.iter().map(|f| {
        let t = PyDict::new(py);
        t.set_item("body", hand.bodies[f.body].name.clone())?;
        t.set_item("position", f.position.to_array().to_vec())?;
        t.set_item("distance", f.distance)?;
        t.set_item("contact", f.contact)?;
        t.set_item("touches", f.touches)?;
        Ok(t)
    });
    d.set_item("contacts", tips.collect::<PyResult<Vec<_>>>()?)?;
    d.set_item("force_closure", g.force_closure())?;
    d.set_item("epsilon", g.quality.map(|q| q.epsilon.epsilon))?;
    d.set_item("agreement", g.agreement)?;
    d.set_item("start", g.start)?;
    d.set_item("iterations", g.iterations)?;
    Ok(d)
}

/// The 16 values of a row-major 4 x 4 matrix (the borrow checked the shape).
fn slice16(v: &[f64]) -> [f64; 16] {
    std::array::from_fn(|i| v[i])
}

#[pymethods]
impl Hand {
    /// Reads the MJCF file at `path` (with its includes and mesh files).
    #[new]
    fn new(py: Python<'_>, path: PathBuf) -> PyResult<Hand> {
        let hand = py
            .detach(|| godeform_core::hand::read_hand(&path))
            .py_err()?;
        Ok(Hand { hand })
    }

    /// The joints' names, in `qpos` order.
    #[getter]
    fn joint_names(&self) -> Vec<String> {
        self.hand.joints.iter().map(|j| j.name.clone()).collect()
    }

    /// The joints' limits (J, 2) float64, NaN for an unlimited joint.
    #[getter]
    fn joint_ranges<'py>(&self, py: Python<'py>) -> PyResult<Array<'py, f64>> {
        let v = self
            .hand
            .joints
            .iter()
            .flat_map(|j| {
                let (lo, hi) = j.range.unwrap_or((f64::NAN, f64::NAN));
                [lo, hi]
            })
            .collect();
        array(py, v, &[self.hand.joints.len(), 2])
    }

    /// The bodies' names, the root first and every parent before its children.
    #[getter]
    fn body_names(&self) -> Vec<String> {
        self.hand.bodies.iter().map(|b| b.name.clone()).collect()
    }

    /// Each body's parent (-1 for the root).
    #[getter]
    fn body_parents(&self) -> Vec<i64> {
        self.hand
            .bodies
            .iter()
            .map(|b| b.parent.map_or(-1, |p| p as i64))
            .collect()
    }

    /// Every body's frame (B, 4, 4) float64 in the object frame, for the hand's frame
    /// `root` (4, 4) in the object's and the joint values `q` (J,).
    fn forward<'py>(
        &self,
        py: Python<'py>,
        root: &Bound<'py, PyAny>,
        q: &Bound<'py, PyAny>,
    ) -> PyResult<Array<'py, f64>> {
        let k = self.kinematics(root, q)?;
        let values = k
            .bodies
            .iter()
            .flat_map(|f| f.to_matrix().transpose().to_cols_array())
            .collect();
        array(py, values, &[k.bodies.len(), 4, 4])
    }

    /// The point `local` (3,) of body `body` in the object frame (3,) and its
    /// derivative (3, 6 + J): wrist translation, wrist rotation (a small rotation about
    /// the wrist's origin, applied on the left), joints.
    fn point_jacobian<'py>(
        &self,
        py: Python<'py>,
        root: &Bound<'py, PyAny>,
        q: &Bound<'py, PyAny>,
        body: usize,
        local: (f64, f64, f64),
    ) -> PyResult<(Array<'py, f64>, Array<'py, f64>)> {
        let body = self.body_index(body)?;
        let k = self.kinematics(root, q)?;
        let (p, columns) = k.point_jacobian(body, DVec3::new(local.0, local.1, local.2));
        let n = columns.len();
        let rows = (0..3)
            .flat_map(|r| columns.iter().map(move |c| c[r]))
            .collect();
        Ok((
            array(py, p.to_array().to_vec(), &[3])?,
            array(py, rows, &[3, n])?,
        ))
    }

    /// Points on every collision geom about `spacing` metres apart, in their bodies'
    /// frames: `(body, geom, local (K, 3), normal (K, 3))`.
    fn surface_points<'py>(&self, py: Python<'py>, spacing: f64) -> PyResult<PointArrays<'py>> {
        point_arrays(py, &self.hand.surface_points(spacing).py_err()?)
    }

    /// The surface points on the finger pads and the palm (`godeform_core::hand::surface`).
    fn contact_candidates<'py>(&self, py: Python<'py>, spacing: f64) -> PyResult<PointArrays<'py>> {
        point_arrays(py, &self.hand.contact_candidates(spacing).py_err()?)
    }

    /// A grasp of the object sampled by `points` (N, 3) float64 metres with outward unit
    /// `normals` (N, 3) and a `contact` value (N,) per point
    /// (`godeform_core::hand::grasp`): a dict with the wrist pose `root` (4, 4), the
    /// joints `q` and the closing targets `close`, the energy's `terms`, `penetration`,
    /// `contacts`, `force_closure`, `epsilon` and `agreement`. `mesh`: the object's
    /// surface as `(vertices (V, 3) float64 metres, faces (F, 3) uint32)`, to which the
    /// penetration is then measured exactly. `weights` replaces some of the energy's
    /// weights by name.
    #[pyo3(signature = (points, normals, contact, *, mesh=None, starts=16, iterations=200, seed=0, friction=0.5, spacing=0.006, weights=None))]
    #[allow(clippy::too_many_arguments)]
    fn grasp<'py>(
        &self,
        py: Python<'py>,
        points: &Bound<'py, PyAny>,
        normals: &Bound<'py, PyAny>,
        contact: &Bound<'py, PyAny>,
        mesh: Option<(Bound<'py, PyAny>, Bound<'py, PyAny>)>,
        starts: usize,
        iterations: usize,
        seed: u64,
        friction: f64,
        spacing: f64,
        weights: Option<HashMap<String, f64>>,
    ) -> PyResult<Bound<'py, PyDict>> {
        let object = object(points, normals, contact, mesh)?;
        let options = options(starts, iterations, seed, friction, spacing, weights)?;
        let g = interruptible(py, NETWORK, || self.hand.grasp(&object, &options))?.py_err()?;
        grasp_dict(py, &self.hand, &g)
    }

    /// The grasp energy at `root` (4, 4), `q` (J,) on the object (as for
    /// [`Hand::grasp`]) and its gradient (6 + J,): `(energy, gradient, terms)`.
    #[pyo3(signature = (root, q, points, normals, contact, *, mesh=None, spacing=0.006))]
    #[allow(clippy::too_many_arguments)]
    fn grasp_energy<'py>(
        &self,
        py: Python<'py>,
        root: &Bound<'py, PyAny>,
        q: &Bound<'py, PyAny>,
        points: &Bound<'py, PyAny>,
        normals: &Bound<'py, PyAny>,
        contact: &Bound<'py, PyAny>,
        mesh: Option<(Bound<'py, PyAny>, Bound<'py, PyAny>)>,
        spacing: f64,
    ) -> PyResult<(f64, Array<'py, f64>, Bound<'py, PyDict>)> {
        let c = Hand::configuration(root, q)?;
        let object = object(points, normals, contact, mesh)?;
        let options = options(1, 1, 0, 0.5, spacing, None)?;
        let (terms, g) = self.hand.grasp_energy(&object, &c, &options).py_err()?;
        let n = g.len();
        Ok((terms.total(), array(py, g, &[n])?, terms_dict(py, &terms)?))
    }
}
