//! Choosing a backend: `--device auto|cpu|gpu` and `GODEFORM_DEVICE`.

use std::str::FromStr;
use std::sync::Arc;

use crate::cpu::Cpu;
use crate::error::{Error, Result};
use crate::gpu::Wgpu;
use crate::ops::Backend;

/// Which backend to run on.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum DeviceChoice {
    /// A hardware GPU when there is one, else the CPU (saying so on stderr).
    #[default]
    Auto,
    /// The CPU backend.
    Cpu,
    /// A GPU adapter, software adapters such as lavapipe included; none is an error.
    Gpu,
}

impl FromStr for DeviceChoice {
    type Err = Error;

    fn from_str(s: &str) -> Result<Self> {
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
    pub fn from_env() -> Result<DeviceChoice> {
        match std::env::var("GODEFORM_DEVICE") {
            Ok(v) => v.parse(),
            Err(_) => Ok(DeviceChoice::Auto),
        }
    }

    /// Opens the chosen backend. `Auto` falls back to the CPU when no hardware GPU is
    /// found, printing one line that says so; `Gpu` without an adapter is an error.
    pub fn open(self) -> Result<Arc<dyn Backend>> {
        let (backend, fallback) = self.open_with_fallback()?;
        if let Some(e) = fallback {
            eprintln!("godeform: {e}; running on the CPU");
        }
        Ok(backend)
    }

    /// [`DeviceChoice::open`] printing nothing: the reason `Auto` fell back to the CPU
    /// comes beside the backend, for the caller to report.
    pub fn open_with_fallback(self) -> Result<(Arc<dyn Backend>, Option<Error>)> {
        match self {
            DeviceChoice::Cpu => Ok((Arc::new(Cpu), None)),
            DeviceChoice::Gpu => Ok((Arc::new(Wgpu::new(true)?), None)),
            DeviceChoice::Auto => match Wgpu::new(false) {
                Ok(gpu) => Ok((Arc::new(gpu), None)),
                Err(e) => Ok((Arc::new(Cpu), Some(e))),
            },
        }
    }
}

/// Every backend this machine has: the CPU, and the wgpu backend when an adapter exists
/// (software adapters such as lavapipe included), for running one piece of work on each
/// (benchmarks, tests). Without an adapter the list holds the CPU only and the reason
/// comes beside it.
pub fn every_backend() -> (Vec<Arc<dyn Backend>>, Option<Error>) {
    let cpu: Arc<dyn Backend> = Arc::new(Cpu);
    match Wgpu::new(true) {
        Ok(gpu) => (vec![cpu, Arc::new(gpu)], None),
        Err(e) => (vec![cpu], Some(e)),
    }
}

/// The backends the test suites run on: [`every_backend`], a missing adapter noted on
/// stderr and skipped, except under `GODEFORM_REQUIRE_GPU=1` (CI sets it), where it is
/// the error returned, so the kernels cannot silently go untested.
pub fn backends_under_test() -> Result<Vec<Arc<dyn Backend>>> {
    let (backends, missing) = every_backend();
    if let Some(e) = missing {
        if std::env::var("GODEFORM_REQUIRE_GPU").is_ok_and(|v| v == "1") {
            return Err(e);
        }
        eprintln!("skipping the wgpu backend: {e}");
    }
    Ok(backends)
}
