//! The one place where godeform's errors become Python exceptions: a missing file is
//! `FileNotFoundError`, another OS error (a GPU that cannot be had included) `OSError`, a
//! malformed file or a bad argument `ValueError`. Messages keep the Rust wording, which
//! names the file or argument.

use godeform_core::Error;
use pyo3::PyErr;
use pyo3::exceptions::{PyFileNotFoundError, PyOSError, PyPermissionError, PyValueError};

/// The exception of an OS error `io` whose message is `message`.
fn io_to_py(io: &std::io::Error, message: String) -> PyErr {
    match io.kind() {
        std::io::ErrorKind::NotFound => PyFileNotFoundError::new_err(message),
        std::io::ErrorKind::PermissionDenied => PyPermissionError::new_err(message),
        _ => PyOSError::new_err(message),
    }
}

/// Converts a core error into the matching Python exception.
pub fn to_py(err: Error) -> PyErr {
    let message = err.to_string();
    match err.root() {
        Error::Io(io) => io_to_py(io, message),
        _ => PyValueError::new_err(message),
    }
}

/// Converts a kernel error: no GPU or a driver failure is `OSError`.
pub fn gpu_to_py(err: godeform_gpu::Error) -> PyErr {
    use godeform_gpu::Error as G;
    match err {
        G::Geometry(e) => to_py(e),
        G::Gpu(_) | G::NoAdapter(_) => PyOSError::new_err(err.to_string()),
        _ => PyValueError::new_err(err.to_string()),
    }
}

/// Converts a network error: an unreadable weights or config file is an OS error.
pub fn model_to_py(err: godeform_model::Error) -> PyErr {
    use godeform_model::Error as M;
    match err {
        M::Core(e) => to_py(e),
        M::Compute(e) => gpu_to_py(e),
        M::Read { ref error, .. } => io_to_py(error, err.to_string()),
        _ => PyValueError::new_err(err.to_string()),
    }
}

/// `Result` with conversion to Python exceptions.
pub trait IntoPy<T> {
    /// Maps the error to the matching Python exception.
    fn py_err(self) -> pyo3::PyResult<T>;
}

impl<T> IntoPy<T> for Result<T, Error> {
    fn py_err(self) -> pyo3::PyResult<T> {
        self.map_err(to_py)
    }
}

impl<T> IntoPy<T> for Result<T, godeform_gpu::Error> {
    fn py_err(self) -> pyo3::PyResult<T> {
        self.map_err(gpu_to_py)
    }
}

impl<T> IntoPy<T> for Result<T, godeform_model::Error> {
    fn py_err(self) -> pyo3::PyResult<T> {
        self.map_err(model_to_py)
    }
}
