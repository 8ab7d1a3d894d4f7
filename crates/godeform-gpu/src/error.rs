//! The one error type of godeform-gpu.

/// Everything that can go wrong in godeform-gpu; each message names the operation or
/// argument concerned.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A device name that is not `auto`, `cpu` or `gpu`.
    #[error("device {0:?}: expected auto, cpu or gpu")]
    UnknownDevice(String),
    /// `--device gpu` (or `GODEFORM_DEVICE=gpu`) with no GPU adapter to be had.
    #[error("no GPU adapter: {0}")]
    NoAdapter(String),
    /// Tensors whose shapes do not fit the operation.
    #[error("{op}: {reason}")]
    Shape {
        /// The operation, e.g. `"matmul"`.
        op: &'static str,
        /// What does not fit.
        reason: String,
    },
    /// A tensor that lives on another backend than the one asked to use it.
    #[error("{op}: the tensor lives on {found}, not on {expected}")]
    WrongBackend {
        /// The operation.
        op: &'static str,
        /// Where the tensor is.
        found: &'static str,
        /// Where it should be.
        expected: &'static str,
    },
    /// Bad geometry handed to godeform-core (k-NN, FPS): empty or non-finite clouds.
    #[error("{0}")]
    Geometry(#[from] godeform_core::Error),
    /// An error reported by the GPU driver or wgpu's validation.
    #[error("GPU: {0}")]
    Gpu(String),
}

/// `Result` with godeform-gpu's [`Error`].
pub type Result<T, E = Error> = std::result::Result<T, E>;

impl Error {
    pub(crate) fn shape(op: &'static str, reason: impl Into<String>) -> Error {
        Error::Shape {
            op,
            reason: reason.into(),
        }
    }
}
