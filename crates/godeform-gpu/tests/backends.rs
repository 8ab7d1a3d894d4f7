//! The backends the kernel tests run on.

use std::sync::Arc;

use godeform_gpu::{Backend, backends_under_test};

/// A backend with the tolerances its results are held to.
pub struct Under {
    pub backend: Arc<dyn Backend>,
    /// Relative tolerance (of the reference's magnitude) for reductions and products.
    pub tol: f64,
}

/// The backends under test (`godeform_gpu::backends_under_test`) with their tolerances.
pub fn all() -> Vec<Under> {
    let backends = backends_under_test().expect("GODEFORM_REQUIRE_GPU=1 but no adapter");
    backends
        .into_iter()
        .map(|backend| {
            let tol = if backend.name().starts_with("CPU") {
                1e-5
            } else {
                1e-4
            };
            Under { backend, tol }
        })
        .collect()
}

#[test]
fn lists_the_backends_under_test() {
    for under in all() {
        println!("backend under test: {}", under.backend.name());
    }
}

#[test]
fn device_choices_parse_and_open() {
    use godeform_gpu::DeviceChoice;
    assert_eq!("GPU".parse::<DeviceChoice>().ok(), Some(DeviceChoice::Gpu));
    assert_eq!(
        " cpu ".parse::<DeviceChoice>().ok(),
        Some(DeviceChoice::Cpu)
    );
    let err = "cuda".parse::<DeviceChoice>().unwrap_err().to_string();
    assert!(err.contains("expected auto, cpu or gpu"), "{err}");
    assert!(DeviceChoice::Cpu.open().unwrap().name().starts_with("CPU"));
    // Auto never fails: a hardware GPU, or the CPU with a note on stderr.
    assert!(DeviceChoice::Auto.open().is_ok());
}
