//! The one error type of godeform-core, grouped by topic.

use std::path::PathBuf;

/// Everything that can go wrong in godeform-core. Every variant names what was wrong
/// (the argument, the file, the element) so a message can be shown to a user as it is.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// An argument or array is unusable: empty, of the wrong size, or holding NaN/Inf.
    #[error("{what}: {reason}")]
    InvalidInput {
        /// The argument or element, e.g. `"target cloud"` or `"face 12"`.
        what: String,
        /// What is wrong with it.
        reason: String,
    },
    /// A file or byte stream does not follow its format.
    #[error("{format}: {reason}")]
    Format {
        /// The format being read: `"PLY"`, `"OBJ"`, `"NPY"`.
        format: &'static str,
        /// What is wrong, with the line or element where it is known.
        reason: String,
    },
    /// An operating-system error while reading or writing.
    #[error("{0}")]
    Io(std::io::Error),
    /// An error that happened while handling a file: the file's path, then the cause.
    /// (The message includes the cause, so the cause is not also reported as a source.)
    #[error("{}: {cause}", path.display())]
    File {
        /// The file that was being read or written.
        path: PathBuf,
        /// What went wrong.
        cause: Box<Error>,
    },
    /// The computation stopped because [`crate::cancel::request`] asked it to.
    #[error("cancelled")]
    Cancelled,
}

impl From<std::io::Error> for Error {
    fn from(err: std::io::Error) -> Self {
        Error::Io(err)
    }
}

/// `Result` with godeform-core's [`Error`].
pub type Result<T, E = Error> = std::result::Result<T, E>;

impl Error {
    /// An [`Error::InvalidInput`] for `what`.
    pub fn invalid(what: impl Into<String>, reason: impl Into<String>) -> Self {
        Error::InvalidInput {
            what: what.into(),
            reason: reason.into(),
        }
    }

    /// An [`Error::Format`] error.
    pub fn format(format: &'static str, reason: impl Into<String>) -> Self {
        Error::Format {
            format,
            reason: reason.into(),
        }
    }

    /// Wraps this error with the path of the file it concerns.
    pub fn in_file(self, path: impl Into<PathBuf>) -> Self {
        Error::File {
            path: path.into(),
            cause: Box::new(self),
        }
    }

    /// The innermost error, below any [`Error::File`] wrappers.
    pub fn root(&self) -> &Error {
        match self {
            Error::File { cause, .. } => cause.root(),
            other => other,
        }
    }
}

/// Checks that every coordinate of `points` is finite and that there is at least one point.
pub(crate) fn check_cloud(what: &str, points: &[glam::Vec3]) -> Result<()> {
    if points.is_empty() {
        return Err(Error::invalid(what, "the point cloud is empty"));
    }
    check_finite(what, points)
}

/// The largest coordinate magnitude accepted: squared distances between points within
/// it stay finite in f32 (3 * (2e18)^2 = 1.2e37 < 3.4e38).
pub const MAX_COORDINATE: f32 = 1e18;

/// Checks that every coordinate of `points` is finite and within [`MAX_COORDINATE`]
/// (an empty slice passes).
pub(crate) fn check_finite(what: &str, points: &[glam::Vec3]) -> Result<()> {
    match points
        .iter()
        .position(|p| !p.is_finite() || p.abs().max_element() > MAX_COORDINATE)
    {
        Some(i) => {
            let p = points[i];
            let why = if p.is_finite() {
                format!(
                    "beyond +-{MAX_COORDINATE:e}, where squared distances overflow f32 \
                     (rescale the cloud)"
                )
            } else {
                "not finite".to_owned()
            };
            Err(Error::invalid(
                what,
                format!("point {i} is {why} ({}, {}, {})", p.x, p.y, p.z),
            ))
        }
        None => Ok(()),
    }
}
