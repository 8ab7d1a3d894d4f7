//! The one error type of godeform-model.

/// Everything that can go wrong loading or running the network; each message names the
/// file, tensor or argument concerned.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A kernel, a device or a tensor shape (godeform-gpu).
    #[error(transparent)]
    Compute(#[from] godeform_gpu::Error),
    /// Geometry, rendering or file reading in godeform-core (templates, images).
    #[error(transparent)]
    Core(#[from] godeform_core::Error),
    /// A weights, config or cache file that cannot be read at all.
    #[error("{file}: cannot read: {error}")]
    Read {
        /// The file.
        file: String,
        /// Why (in the message, so not also a `source`: a chain printed whole would
        /// say it twice).
        error: std::io::Error,
    },
    /// A weights or config file that cannot be used: missing key, wrong shape or dtype,
    /// a config that does not fit the weights.
    #[error("{file}: {reason}")]
    Weights {
        /// The file (or directory) concerned.
        file: String,
        /// What is wrong, naming the key or field.
        reason: String,
    },
    /// A template or prepared-template file whose contents do not fit the network.
    #[error("{file}: {reason}")]
    Template {
        /// The file or shape folder.
        file: String,
        /// What is wrong.
        reason: String,
    },
    /// Inputs of the network that do not fit it (image sizes, template sizes, steps).
    #[error("{op}: {reason}")]
    Input {
        /// The operation, e.g. `"deform"`.
        op: &'static str,
        /// What does not fit.
        reason: String,
    },
}

/// `Result` with godeform-model's [`Error`].
pub type Result<T, E = Error> = std::result::Result<T, E>;

impl Error {
    pub(crate) fn input(op: &'static str, reason: impl Into<String>) -> Error {
        Error::Input {
            op,
            reason: reason.into(),
        }
    }
}
