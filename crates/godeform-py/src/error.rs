//! The one place where godeform-core errors become Python exceptions: a missing file is
//! `FileNotFoundError`, another OS error `OSError`, a malformed file or a bad argument
//! `ValueError`. Messages keep the core's wording, which names the file or argument.

use godeform_core::Error;
use pyo3::PyErr;
use pyo3::exceptions::{PyFileNotFoundError, PyOSError, PyPermissionError, PyValueError};

/// Converts a core error into the matching Python exception.
pub fn to_py(err: Error) -> PyErr {
    let message = err.to_string();
    match err.root() {
        Error::Io(io) => match io.kind() {
            std::io::ErrorKind::NotFound => PyFileNotFoundError::new_err(message),
            std::io::ErrorKind::PermissionDenied => PyPermissionError::new_err(message),
            _ => PyOSError::new_err(message),
        },
        _ => PyValueError::new_err(message),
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
