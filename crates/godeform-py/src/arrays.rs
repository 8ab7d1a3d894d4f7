//! Borrowing numpy arrays as godeform-core slices without copying. Inputs must be
//! C-contiguous arrays of the exact dtype; anything else is refused with a message that
//! names the argument and says how to fix it (never a silent copy or cast). Results go
//! back as numpy arrays that take over the vector ([`array`]).

use godeform_core::geometry::cloud;
use godeform_core::{TriMesh, Vec3};
use numpy::{
    Element, IntoPyArray, PyArrayDescrMethods, PyArrayDyn, PyArrayMethods, PyReadonlyArrayDyn,
    PyUntypedArray, PyUntypedArrayMethods,
};
use pyo3::exceptions::{PyTypeError, PyValueError};
use pyo3::prelude::*;

/// A borrowed, validated C-contiguous array.
pub struct Borrowed<'py, T: Element> {
    array: PyReadonlyArrayDyn<'py, T>,
}

impl<'py, T: Element> Borrowed<'py, T> {
    /// The array's shape.
    pub fn shape(&self) -> &[usize] {
        self.array.shape()
    }

    /// The values in C order (contiguity was checked when borrowing).
    pub fn slice(&self) -> PyResult<&[T]> {
        self.array
            .as_slice()
            .map_err(|e| PyValueError::new_err(format!("array is not contiguous: {e}")))
    }
}

impl Borrowed<'_, f32> {
    /// The values as points (the last dimension is 3).
    pub fn points(&self) -> PyResult<&[Vec3]> {
        godeform_core::geometry::cloud::points_from_flat(self.slice()?).map_err(crate::error::to_py)
    }
}

/// Borrows `obj` (argument `name`) as a C-contiguous array of `T` with `ndim` dimensions
/// whose trailing dimensions equal `trailing` (`None` = any size).
pub fn borrow<'py, T: Element>(
    obj: &Bound<'py, PyAny>,
    name: &str,
    ndim: usize,
    trailing: &[Option<usize>],
) -> PyResult<Borrowed<'py, T>> {
    let py = obj.py();
    let untyped = obj.cast::<PyUntypedArray>().map_err(|_| {
        PyTypeError::new_err(format!(
            "{name} must be a numpy array, got {}",
            type_name(obj)
        ))
    })?;
    let want = numpy::dtype::<T>(py);
    if !untyped.dtype().is_equiv_to(&want) {
        return Err(PyTypeError::new_err(format!(
            "{name} must have dtype {}, got {} (convert with .astype(np.{}))",
            want.str()?,
            untyped.dtype().str()?,
            want.str()?
        )));
    }
    let shape = untyped.shape();
    if shape.len() != ndim
        || shape[ndim - trailing.len()..]
            .iter()
            .zip(trailing)
            .any(|(&s, t)| t.is_some_and(|t| t != s))
    {
        let expected: Vec<String> = (0..ndim - trailing.len())
            .map(|_| "_".to_owned())
            .chain(
                trailing
                    .iter()
                    .map(|t| t.map_or("_".to_owned(), |t| t.to_string())),
            )
            .collect();
        return Err(PyValueError::new_err(format!(
            "{name} must have shape ({}), got {shape:?}",
            expected.join(", ")
        )));
    }
    if !untyped.is_c_contiguous() {
        return Err(PyValueError::new_err(format!(
            "{name} must be C-contiguous (it is Fortran-ordered or strided); pass np.ascontiguousarray({name})"
        )));
    }
    let typed = obj
        .cast::<PyArrayDyn<T>>()
        .map_err(|_| PyTypeError::new_err(format!("{name} has an unexpected dtype")))?;
    let array = typed
        .try_readonly()
        .map_err(|e| PyValueError::new_err(format!("{name} cannot be borrowed: {e}")))?;
    Ok(Borrowed { array })
}

/// Borrows an `N x 3` float32 point array.
pub fn points<'py>(obj: &Bound<'py, PyAny>, name: &str) -> PyResult<Borrowed<'py, f32>> {
    borrow(obj, name, 2, &[Some(3)])
}

/// Borrows a `B x N x 3` float32 batch of point clouds.
pub fn batch<'py>(obj: &Bound<'py, PyAny>, name: &str) -> PyResult<Borrowed<'py, f32>> {
    borrow(obj, name, 3, &[None, Some(3)])
}

fn type_name(obj: &Bound<'_, PyAny>) -> String {
    obj.get_type()
        .name()
        .map(|n| n.to_string())
        .unwrap_or_else(|_| "an unknown type".to_owned())
}

pub(crate) type Array<'py, T> = Bound<'py, numpy::PyArrayDyn<T>>;

/// A flat vector as a numpy array of `shape` (moved, not copied).
/// A count or index from Python: an int at least 0. A negative one is a `ValueError`
/// (pyo3 notes the argument's name on it), not the `OverflowError` of a `usize`.
#[derive(Clone, Copy, Debug)]
pub struct Count(pub usize);

impl<'a, 'py> FromPyObject<'a, 'py> for Count {
    type Error = PyErr;

    fn extract(obj: pyo3::Borrowed<'a, 'py, PyAny>) -> PyResult<Self> {
        let v: i64 = obj.extract()?;
        usize::try_from(v)
            .map(Count)
            .map_err(|_| PyValueError::new_err(format!("expected an integer at least 0, got {v}")))
    }
}

pub(crate) fn array<'py, T: numpy::Element>(
    py: Python<'py>,
    values: Vec<T>,
    shape: &[usize],
) -> PyResult<Array<'py, T>> {
    values.into_pyarray(py).reshape(shape)
}

pub(crate) fn points_array<'py>(
    py: Python<'py>,
    p: &[Vec3],
    lead: &[usize],
) -> PyResult<Array<'py, f32>> {
    let mut shape = lead.to_vec();
    shape.push(3);
    array(py, cloud::flat_from_points(p).to_vec(), &shape)
}

pub(crate) fn indices(v: &[u32]) -> Vec<i64> {
    v.iter().map(|&i| i64::from(i)).collect()
}

/// A mesh from `vertices` (N, 3) float32 and `faces` (F, 3) uint32 arrays.
pub(crate) fn mesh_from(
    vertices: &Bound<'_, PyAny>,
    faces: &Bound<'_, PyAny>,
) -> PyResult<TriMesh> {
    let v = points(vertices, "vertices")?;
    let f = borrow::<u32>(faces, "faces", 2, &[Some(3)])?;
    let faces = f
        .slice()?
        .chunks_exact(3)
        .map(|c| [c[0], c[1], c[2]])
        .collect();
    Ok(TriMesh::new(v.points()?.to_vec(), faces))
}
