//! # godeform-gpu
//!
//! The compute layer of godeform: the network's kernels (attention, geometry-guided
//! propagation, feature lifting, point-network operators) on a `Cpu` backend and a
//! `Wgpu` backend. This crate currently holds the device selection shared by the CLI
//! and the Python bindings; the kernels are tracked in the godeform-gpu issue.
#![warn(missing_docs)]

use std::str::FromStr;

/// Errors of godeform-gpu.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A device name that is not `auto`, `cpu` or `gpu`.
    #[error("device {0:?}: expected auto, cpu or gpu")]
    UnknownDevice(String),
}

/// Which backend to run on, as chosen by `--device` or `GODEFORM_DEVICE`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum DeviceChoice {
    /// A GPU adapter when there is one, else the CPU (saying so).
    #[default]
    Auto,
    /// The CPU backend.
    Cpu,
    /// A GPU adapter; having none is an error.
    Gpu,
}

impl FromStr for DeviceChoice {
    type Err = Error;

    fn from_str(s: &str) -> Result<Self, Error> {
        match s.trim().to_ascii_lowercase().as_str() {
            "auto" => Ok(DeviceChoice::Auto),
            "cpu" => Ok(DeviceChoice::Cpu),
            "gpu" => Ok(DeviceChoice::Gpu),
            _ => Err(Error::UnknownDevice(s.to_owned())),
        }
    }
}

impl DeviceChoice {
    /// The choice in the environment variable `GODEFORM_DEVICE`, `Auto` when unset.
    pub fn from_env() -> Result<DeviceChoice, Error> {
        match std::env::var("GODEFORM_DEVICE") {
            Ok(v) => v.parse(),
            Err(_) => Ok(DeviceChoice::Auto),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_device_names() {
        assert_eq!("GPU".parse::<DeviceChoice>().ok(), Some(DeviceChoice::Gpu));
        assert_eq!(
            " cpu ".parse::<DeviceChoice>().ok(),
            Some(DeviceChoice::Cpu)
        );
        assert!("cuda".parse::<DeviceChoice>().is_err());
    }
}
