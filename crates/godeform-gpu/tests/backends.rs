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

/// [`all`] and, where the wgpu backend takes subgroup kernels, the same adapter opened
/// without them, so that both variants of those kernels are tested. Under
/// `GODEFORM_REQUIRE_GPU=1` an adapter without subgroups is an error, as a missing
/// adapter is: the subgroup kernels cannot silently go untested.
pub fn all_and_plain_gpu() -> Vec<Under> {
    let mut backends = all();
    match godeform_gpu::Wgpu::new(true) {
        Ok(gpu) if gpu.uses_subgroups() => {
            let plain =
                godeform_gpu::Wgpu::open(true, false).expect("the adapter opened a moment ago");
            assert!(!plain.uses_subgroups());
            backends.push(Under {
                backend: Arc::new(plain),
                tol: 1e-4,
            });
        }
        found => {
            let why = found.map_or_else(
                |e| e.to_string(),
                |g| format!("{} has no subgroups", g.name()),
            );
            if std::env::var("GODEFORM_REQUIRE_GPU").is_ok_and(|v| v == "1") {
                panic!("GODEFORM_REQUIRE_GPU=1 but {why}: the subgroup kernels would go untested");
            }
            eprintln!("skipping the plain wgpu variants: {why}");
        }
    }
    backends
}

#[test]
fn lists_the_backends_under_test() {
    for under in all_and_plain_gpu() {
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

#[test]
fn dispatches_are_batched_and_ordered_before_uploads() {
    // A chain of 300 products by a permutation (exact in f32) is recorded into batches
    // of at most 256 dispatches; an upload into a pooled buffer the recorded work still
    // reads waits for that work.
    use godeform_gpu::Matmul;
    let spec = Matmul {
        trans_a: false,
        trans_b: false,
        activation: godeform_gpu::Activation::None,
    };
    let (n, products) = (64, 300);
    let x0: Vec<f32> = (0..n * n).map(|i| ((i * 37) % 11) as f32 - 5.0).collect();
    // Column j of the product is column j + 1 of x (a cyclic shift).
    let mut w = vec![0.0f32; n * n];
    for j in 0..n {
        w[((j + 1) % n) * n + j] = 1.0;
    }
    let run = |b: &dyn Backend| -> (Vec<f32>, Vec<f32>) {
        let wt = b.upload(&w, &[n, n]).unwrap();
        let mut x = b.upload(&x0, &[n, n]).unwrap();
        for _ in 0..products - 1 {
            x = b.matmul(&x, &wt, None, spec).unwrap();
        }
        // The last product reads `x`; dropping `x` frees its buffer for the upload,
        // which must not overwrite it before the product has run.
        let y = b.matmul(&x, &wt, None, spec).unwrap();
        drop(x);
        let other = b.upload(&vec![7.0; n * n], &[n, n]).unwrap();
        (b.download(&y).unwrap(), b.download(&other).unwrap())
    };
    let cpu = godeform_gpu::Cpu;
    let want = run(&cpu);
    assert_eq!(cpu.gpu_counts(), None);
    let shifted: Vec<f32> = (0..n * n)
        .map(|i| x0[(i / n) * n + (i % n + products) % n])
        .collect();
    assert_eq!(want.0, shifted);
    for under in all() {
        let b = under.backend.as_ref();
        let Some(before) = b.gpu_counts() else {
            continue;
        };
        let got = run(b);
        let c = b.gpu_counts().unwrap().since(&before);
        assert_eq!((c.dispatches, c.readbacks, c.tables), (300, 2, 0), "{c:?}");
        // 256 products fill a batch; the upload of `other` submits the other 44; each
        // download submits itself.
        assert_eq!(c.submissions, 4, "{c:?}");
        assert_eq!(got, want);
    }
}
