//! The geometry-guided propagation against its definition computed in float64, on every
//! backend under test, on random inputs of awkward sizes (masked points included);
//! within `4 * tol` of the reference's largest magnitude, `tol` 1e-5 on the CPU and 1e-4
//! on wgpu, as the attention kernel it runs on.

use godeform_core::rng::Rng;
use godeform_model::geometry::propagate;

fn random(rng: &mut Rng, n: usize) -> Vec<f32> {
    (0..n).map(|_| rng.normal() as f32).collect()
}

/// Asserts `got` equals `want` within `tol` relative to the largest |want|.
fn assert_close(what: &str, got: &[f32], want: &[f64], tol: f64) {
    assert_eq!(got.len(), want.len(), "{what}: length");
    let scale = want.iter().fold(1e-6f64, |m, v| m.max(v.abs()));
    let err = got
        .iter()
        .zip(want)
        .map(|(&g, &w)| (f64::from(g) - w).abs())
        .fold(0.0, f64::max);
    assert!(
        err <= tol * scale,
        "{what}: error {err:.3e}, allowed {:.3e}",
        tol * scale
    );
}

#[test]
fn propagation_matches_its_definition() {
    let mut rng = Rng::new(5);
    let backends =
        godeform_gpu::backends_under_test().expect("GODEFORM_REQUIRE_GPU=1 but no adapter");
    for backend in backends {
        let tol = if backend.name().starts_with("CPU") {
            1e-5
        } else {
            1e-4
        };
        let name = backend.name();
        for &(b, n, m, c, dim) in &[
            (1usize, 1usize, 1usize, 3usize, 1usize),
            (2, 1025, 33, 32, 7),
            (1, 100, 512, 256, 130),
        ] {
            let g_all = random(&mut rng, b * n * c);
            let g_vis = random(&mut rng, b * m * c);
            let f = random(&mut rng, b * m * dim);
            let mask: Vec<f32> = (0..b * m)
                .map(|i| {
                    if i % m == 0 || rng.next_f64() > 0.2 {
                        1.0
                    } else {
                        0.0
                    }
                })
                .collect();
            let tau = 0.1;
            // out_j = sum_i softmax_i(cos(g_j, g_i) / tau) f_i, computed directly.
            let unit = |x: &[f32]| -> Vec<f64> {
                let norm = x
                    .iter()
                    .map(|&v| f64::from(v).powi(2))
                    .sum::<f64>()
                    .sqrt()
                    .max(1e-12);
                x.iter().map(|&v| f64::from(v) / norm).collect()
            };
            let mut want = vec![0f64; b * n * dim];
            for bi in 0..b {
                let vis: Vec<Vec<f64>> = (0..m)
                    .map(|i| unit(&g_vis[(bi * m + i) * c..][..c]))
                    .collect();
                for j in 0..n {
                    let gj = unit(&g_all[(bi * n + j) * c..][..c]);
                    let s: Vec<f64> = vis
                        .iter()
                        .map(|gi| gi.iter().zip(&gj).map(|(a, b)| a * b).sum::<f64>() / tau)
                        .collect();
                    let max = (0..m)
                        .filter(|&i| mask[bi * m + i] > 0.5)
                        .map(|i| s[i])
                        .fold(f64::NEG_INFINITY, f64::max);
                    let w: Vec<f64> = (0..m)
                        .map(|i| {
                            if mask[bi * m + i] > 0.5 {
                                (s[i] - max).exp()
                            } else {
                                0.0
                            }
                        })
                        .collect();
                    let z: f64 = w.iter().sum();
                    for d in 0..dim {
                        want[(bi * n + j) * dim + d] = (0..m)
                            .map(|i| w[i] * f64::from(f[(bi * m + i) * dim + d]))
                            .sum::<f64>()
                            / z;
                    }
                }
            }
            let up = |x: &[f32], s: &[usize]| backend.upload(x, s).unwrap();
            let out = propagate(
                backend.as_ref(),
                &up(&g_all, &[b, n, c]),
                &up(&g_vis, &[b, m, c]),
                &up(&f, &[b, m, dim]),
                Some(&up(&mask, &[b, m])),
                tau as f32,
            )
            .unwrap();
            assert_close(
                &format!("{name}: propagate b{b} n{n} m{m} c{c} d{dim}"),
                &backend.download(&out).unwrap(),
                &want,
                tol * 4.0,
            );
        }
    }
}
