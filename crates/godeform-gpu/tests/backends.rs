//! The backends the kernel tests run on.

use godeform_gpu::{Backend, Cpu, Wgpu};

/// A backend with the tolerances its results are held to.
pub struct Under {
    pub backend: Box<dyn Backend>,
    /// Relative tolerance (of the reference's magnitude) for reductions and products.
    pub tol: f64,
}

/// The CPU backend, and the wgpu backend when an adapter exists (software adapters such
/// as lavapipe included). With none, prints that the GPU part is skipped, or fails when
/// `GODEFORM_REQUIRE_GPU=1` (CI sets it).
pub fn all() -> Vec<Under> {
    let mut out = vec![Under {
        backend: Box::new(Cpu),
        tol: 1e-5,
    }];
    match Wgpu::new(true) {
        Ok(gpu) => out.push(Under {
            backend: Box::new(gpu),
            tol: 1e-4,
        }),
        Err(e) => {
            if std::env::var("GODEFORM_REQUIRE_GPU").is_ok_and(|v| v == "1") {
                panic!("GODEFORM_REQUIRE_GPU=1 but no adapter: {e}");
            }
            eprintln!("skipping the wgpu backend: {e}");
        }
    }
    out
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
