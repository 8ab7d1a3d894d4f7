//! Each kernel against a float64 reference on every backend, on random inputs of
//! awkward sizes. Tolerances, relative to the largest magnitude of the reference, with
//! `tol` = 1e-5 on the CPU and 1e-4 on wgpu (`backends::all`):
//!
//! | kernel | tolerance |
//! |---|---|
//! | matmul (k-term sums) | `tol * sqrt(k)` |
//! | layer norm, softmax | `10 * tol` |
//! | activations, add, scale | `tol` |
//! | attention | `4 * tol` |
//! | rope | `tol` |
//! | concat, gather (copies) | exact |

use godeform_core::rng::Rng;
use godeform_gpu::{Activation, Matmul};

use crate::backends::{Under, all, all_and_plain_gpu};

fn random(rng: &mut Rng, n: usize) -> Vec<f32> {
    (0..n).map(|_| rng.normal() as f32).collect()
}

/// Asserts `got` equals `want` within `tol` relative to the largest |want| (and the
/// same absolute floor), naming the worst element.
fn assert_close(what: &str, got: &[f32], want: &[f64], tol: f64) {
    assert_eq!(got.len(), want.len(), "{what}: length");
    let scale = want.iter().fold(1e-6f64, |m, v| m.max(v.abs()));
    let (worst, err) = got
        .iter()
        .zip(want)
        .map(|(&g, &w)| (f64::from(g) - w).abs())
        .enumerate()
        .fold((0, 0.0), |acc, (i, e)| if e > acc.1 { (i, e) } else { acc });
    assert!(
        err <= tol * scale,
        "{what}: element {worst} is {} instead of {} (error {err:.3e}, allowed {:.3e})",
        got[worst],
        want[worst],
        tol * scale
    );
}

fn gelu64(x: f64) -> f64 {
    0.5 * x * (1.0 + libm::erf(x / std::f64::consts::SQRT_2))
}

fn act64(a: Activation, x: f64) -> f64 {
    match a {
        Activation::None => x,
        Activation::Relu => x.max(0.0),
        Activation::Gelu => gelu64(x),
        Activation::Silu => x / (1.0 + (-x).exp()),
    }
}

#[test]
fn matmul_with_transposes_batches_bias_and_activations() {
    let mut rng = Rng::new(1);
    let cases = [
        (1, 1, 1, 1),
        (7, 33, 5, 2),
        (33, 7, 1025, 1),
        (1000, 17, 33, 1),
        (5, 1025, 64, 3),
        // At least 64 x 64 outputs: the wgpu backend's register-blocked kernel, with
        // whole blocks, partial blocks and k not a multiple of its 16-wide steps.
        (64, 64, 16, 1),
        (130, 70, 47, 2),
        (200, 129, 300, 1),
    ];
    for Under { backend, tol } in all() {
        for &(m, n, k, batch) in &cases {
            for (trans_a, trans_b, shared_b, act) in [
                (false, false, false, Activation::None),
                (true, false, false, Activation::Relu),
                (false, true, true, Activation::Gelu),
                (true, true, true, Activation::Silu),
            ] {
                let a = random(&mut rng, batch * m * k);
                let bb = if shared_b { 1 } else { batch };
                let b = random(&mut rng, bb * k * n);
                let bias = random(&mut rng, n);
                let a_shape = if trans_a {
                    vec![batch, k, m]
                } else {
                    vec![batch, m, k]
                };
                let b_shape = match (shared_b, trans_b) {
                    (true, true) => vec![n, k],
                    (true, false) => vec![k, n],
                    (false, true) => vec![batch, n, k],
                    (false, false) => vec![batch, k, n],
                };
                let mut want = vec![0f64; batch * m * n];
                for bi in 0..batch {
                    let boff = if shared_b { 0 } else { bi * k * n };
                    for i in 0..m {
                        for j in 0..n {
                            let mut s = f64::from(bias[j]);
                            for p in 0..k {
                                let av = if trans_a {
                                    a[bi * m * k + p * m + i]
                                } else {
                                    a[bi * m * k + i * k + p]
                                };
                                let bv = if trans_b {
                                    b[boff + j * k + p]
                                } else {
                                    b[boff + p * n + j]
                                };
                                s += f64::from(av) * f64::from(bv);
                            }
                            want[(bi * m + i) * n + j] = act64(act, s);
                        }
                    }
                }
                let spec = Matmul {
                    trans_a,
                    trans_b,
                    activation: act,
                };
                let ta = backend.upload(&a, &a_shape).unwrap();
                let tb = backend.upload(&b, &b_shape).unwrap();
                let tbias = backend.upload(&bias, &[n]).unwrap();
                let out = backend.matmul(&ta, &tb, Some(&tbias), spec).unwrap();
                assert_eq!(out.shape(), [batch, m, n]);
                let what = format!(
                    "{}: matmul {m}x{n}x{k} batch {batch} {spec:?}",
                    backend.name()
                );
                // Products of k terms: the tolerance grows with sqrt(k).
                assert_close(
                    &what,
                    &backend.download(&out).unwrap(),
                    &want,
                    tol * (k as f64).sqrt().max(1.0),
                );
            }
        }
    }
}

#[test]
fn matmul_rejects_mismatched_shapes() {
    for Under { backend, .. } in all() {
        let a = backend.upload(&[0.0; 6], &[2, 3]).unwrap();
        let b = backend.upload(&[0.0; 8], &[4, 2]).unwrap();
        let err = backend
            .matmul(&a, &b, None, Matmul::default())
            .unwrap_err()
            .to_string();
        assert!(err.contains("inner sizes differ"), "{err}");
        let bias = backend.upload(&[0.0; 3], &[3]).unwrap();
        let b = backend.upload(&[0.0; 6], &[3, 2]).unwrap();
        assert!(
            backend
                .matmul(&a, &b, Some(&bias), Matmul::default())
                .is_err()
        );
        assert!(backend.upload(&[0.0; 5], &[2, 3]).is_err());
    }
}

#[test]
fn rowwise_kernels_match_the_reference() {
    let mut rng = Rng::new(2);
    // On wgpu with and without the subgroup reductions where the adapter has them.
    for Under { backend, tol } in all_and_plain_gpu() {
        // Row widths of 1 to over 256 invocations per row (wgpu takes the width rounded up
        // to a power of two, at most 256), with partial workgroups of rows: narrower and
        // wider than a subgroup (8 lanes on lavapipe, 32 on NVIDIA).
        for &(rows, cols) in &[
            (1usize, 1usize),
            (7, 33),
            (33, 1000),
            (3, 1025),
            (1000, 7),
            (100, 32),
            (5, 256),
        ] {
            let x: Vec<f32> = random(&mut rng, rows * cols)
                .iter()
                .map(|v| v * 3.0 + 1.0)
                .collect();
            let gamma = random(&mut rng, cols);
            let beta = random(&mut rng, cols);
            let eps = 1e-5f32;
            let mut ln = vec![0f64; rows * cols];
            let mut sm = vec![0f64; rows * cols];
            let mut l2 = vec![0f64; rows * cols];
            for r in 0..rows {
                let row: Vec<f64> = x[r * cols..(r + 1) * cols]
                    .iter()
                    .map(|&v| f64::from(v))
                    .collect();
                let mean = row.iter().sum::<f64>() / cols as f64;
                let var = row.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / cols as f64;
                let max = row.iter().copied().fold(f64::NEG_INFINITY, f64::max);
                let z: f64 = row.iter().map(|v| (v - max).exp()).sum();
                let norm = row.iter().map(|v| v * v).sum::<f64>().sqrt().max(1e-12);
                for j in 0..cols {
                    l2[r * cols + j] = row[j] / norm;
                    ln[r * cols + j] = (row[j] - mean) / (var + f64::from(eps)).sqrt()
                        * f64::from(gamma[j])
                        + f64::from(beta[j]);
                    sm[r * cols + j] = (row[j] - max).exp() / z;
                }
            }
            let tx = backend.upload(&x, &[rows, cols]).unwrap();
            let tg = backend.upload(&gamma, &[cols]).unwrap();
            let tbeta = backend.upload(&beta, &[cols]).unwrap();
            let name = backend.name();
            let out = backend.layer_norm(&tx, &tg, &tbeta, eps).unwrap();
            assert_close(
                &format!("{name}: layer_norm {rows}x{cols}"),
                &backend.download(&out).unwrap(),
                &ln,
                tol * 10.0,
            );
            let out = backend.softmax(&tx).unwrap();
            assert_close(
                &format!("{name}: softmax {rows}x{cols}"),
                &backend.download(&out).unwrap(),
                &sm,
                tol * 10.0,
            );
            let out = backend.l2_normalize(&tx).unwrap();
            assert_close(
                &format!("{name}: l2_normalize {rows}x{cols}"),
                &backend.download(&out).unwrap(),
                &l2,
                tol * 10.0,
            );
        }
    }
}

#[test]
fn elementwise_concat_and_gather_match_the_reference() {
    let mut rng = Rng::new(3);
    for Under { backend, tol } in all() {
        let name = backend.name();
        for &n in &[1usize, 7, 33, 1000, 1025, 70_001] {
            let x = random(&mut rng, n);
            let y = random(&mut rng, n);
            let tx = backend.upload(&x, &[n]).unwrap();
            let ty = backend.upload(&y, &[n]).unwrap();
            for act in [Activation::Relu, Activation::Gelu, Activation::Silu] {
                let want: Vec<f64> = x.iter().map(|&v| act64(act, f64::from(v))).collect();
                let got = backend
                    .download(&backend.activation(&tx, act).unwrap())
                    .unwrap();
                assert_close(&format!("{name}: {act:?} of {n}"), &got, &want, tol);
                if name.starts_with("CPU") {
                    // The CPU's vectorised chunks are its one-value definition, bit for bit.
                    let one_by_one: Vec<f32> = x.iter().map(|&v| act.apply(v)).collect();
                    assert!(got == one_by_one, "{name}: {act:?} of {n} is not `apply`'s");
                }
            }
            let sum: Vec<f64> = x
                .iter()
                .zip(&y)
                .map(|(&a, &b)| f64::from(a) + f64::from(b))
                .collect();
            assert_close(
                &format!("{name}: add {n}"),
                &backend.download(&backend.add(&tx, &ty).unwrap()).unwrap(),
                &sum,
                tol,
            );
            let scaled: Vec<f64> = x.iter().map(|&a| f64::from(a) * -0.75).collect();
            assert_close(
                &format!("{name}: scale {n}"),
                &backend
                    .download(&backend.scale(&tx, -0.75).unwrap())
                    .unwrap(),
                &scaled,
                tol,
            );
        }
        // Concatenation along the last dimension of [2, 3, c] parts, and row gathers.
        let parts: Vec<Vec<f32>> = [1usize, 7, 33]
            .iter()
            .map(|&c| random(&mut rng, 6 * c))
            .collect();
        let tensors: Vec<_> = parts
            .iter()
            .zip([1usize, 7, 33])
            .map(|(p, c)| backend.upload(p, &[2, 3, c]).unwrap())
            .collect();
        let cat = backend.concat(&tensors.iter().collect::<Vec<_>>()).unwrap();
        assert_eq!(cat.shape(), [2, 3, 41]);
        let mut want = Vec::new();
        for r in 0..6 {
            for (p, c) in parts.iter().zip([1usize, 7, 33]) {
                want.extend(p[r * c..(r + 1) * c].iter().map(|&v| f64::from(v)));
            }
        }
        assert_close(
            &format!("{name}: concat"),
            &backend.download(&cat).unwrap(),
            &want,
            0.0,
        );
        let table = random(&mut rng, 1025 * 5);
        let t = backend.upload(&table, &[1025, 5]).unwrap();
        let idx: Vec<u32> = (0..300).map(|_| rng.below(1025) as u32).collect();
        let g = backend.gather_rows(&t, &idx).unwrap();
        let want: Vec<f64> = idx
            .iter()
            .flat_map(|&i| {
                table[i as usize * 5..i as usize * 5 + 5]
                    .iter()
                    .map(|&v| f64::from(v))
            })
            .collect();
        assert_close(
            &format!("{name}: gather_rows"),
            &backend.download(&g).unwrap(),
            &want,
            0.0,
        );
        assert!(backend.gather_rows(&t, &[1025]).is_err());
        assert!(backend.add(&t, &g).is_err());
    }
}

#[test]
fn tensors_from_another_backend_are_refused() {
    let backends = all();
    if backends.len() < 2 {
        return;
    }
    let cpu_tensor = backends[0].backend.upload(&[1.0, 2.0], &[2]).unwrap();
    let err = backends[1]
        .backend
        .scale(&cpu_tensor, 2.0)
        .unwrap_err()
        .to_string();
    assert!(err.contains("lives on the CPU"), "{err}");
}

/// Attention per head in f64: softmax over the attended keys of q.k * scale, times v.
#[allow(clippy::too_many_arguments)]
fn attention64(
    q: &[f32],
    k: &[f32],
    v: &[f32],
    mask: Option<&[f32]>,
    b: usize,
    nq: usize,
    nk: usize,
    heads: usize,
    dq: usize,
    dv: usize,
    scale: f64,
) -> Vec<f64> {
    let mut out = vec![0f64; b * nq * heads * dv];
    for bi in 0..b {
        for h in 0..heads {
            for i in 0..nq {
                let qi = &q[(bi * nq + i) * heads * dq + h * dq..][..dq];
                let scores: Vec<Option<f64>> = (0..nk)
                    .map(|j| {
                        if mask.is_some_and(|m| m[bi * nk + j] <= 0.5) {
                            return None;
                        }
                        let kj = &k[(bi * nk + j) * heads * dq + h * dq..][..dq];
                        Some(
                            scale
                                * qi.iter()
                                    .zip(kj)
                                    .map(|(&a, &c)| f64::from(a) * f64::from(c))
                                    .sum::<f64>(),
                        )
                    })
                    .collect();
                let max = scores
                    .iter()
                    .flatten()
                    .copied()
                    .fold(f64::NEG_INFINITY, f64::max);
                let weights: Vec<f64> = scores
                    .iter()
                    .map(|s| s.map_or(0.0, |s| (s - max).exp()))
                    .collect();
                let z: f64 = weights.iter().sum();
                if z == 0.0 {
                    continue;
                }
                for d in 0..dv {
                    let acc: f64 = (0..nk)
                        .map(|j| weights[j] * f64::from(v[(bi * nk + j) * heads * dv + h * dv + d]))
                        .sum();
                    out[(bi * nq + i) * heads * dv + h * dv + d] = acc / z;
                }
            }
        }
    }
    out
}

#[test]
fn fused_attention_matches_the_reference() {
    use godeform_gpu::ops::Attention;
    let mut rng = Rng::new(4);
    // (batch, queries, keys, heads, dq, dv, masked): self- and cross-attention, head
    // sizes below, at and above the kernel's 64-wide chunks, padded keys.
    let cases = [
        (1, 1, 1, 1, 1, 1, false),
        (2, 7, 33, 3, 8, 5, false),
        (1, 33, 1025, 2, 64, 64, true),
        (1, 1000, 7, 1, 65, 130, true),
        (2, 17, 40, 4, 16, 16, true),
        // Wider than one workgroup's 12 value chunks (768 values): two value groups.
        (1, 20, 50, 2, 32, 800, true),
    ];
    for Under { backend, tol } in all() {
        let name = backend.name();
        for &(b, nq, nk, heads, dq, dv, masked) in &cases {
            let q = random(&mut rng, b * nq * heads * dq);
            let k = random(&mut rng, b * nk * heads * dq);
            let v = random(&mut rng, b * nk * heads * dv);
            // Mask out about a third of the keys, and all keys of the last batch element
            // beyond the first, so that a fully-masked row never happens but sparse ones do.
            let mask: Vec<f32> = (0..b * nk)
                .map(|i| {
                    if (i % nk) == 0 || rng.next_f64() > 0.33 {
                        1.0
                    } else {
                        0.0
                    }
                })
                .collect();
            let scale = 1.0 / (dq as f64).sqrt();
            let want = attention64(
                &q,
                &k,
                &v,
                masked.then_some(&mask[..]),
                b,
                nq,
                nk,
                heads,
                dq,
                dv,
                scale,
            );
            let tq = backend.upload(&q, &[b, nq, heads * dq]).unwrap();
            let tk = backend.upload(&k, &[b, nk, heads * dq]).unwrap();
            let tv = backend.upload(&v, &[b, nk, heads * dv]).unwrap();
            let tm = backend.upload(&mask, &[b, nk]).unwrap();
            let spec = Attention { heads, scale: None };
            let out = backend
                .attention(&tq, &tk, &tv, masked.then_some(&tm), spec)
                .unwrap();
            assert_eq!(out.shape(), [b, nq, heads * dv]);
            let what = format!(
                "{name}: attention b{b} nq{nq} nk{nk} h{heads} dq{dq} dv{dv} masked {masked}"
            );
            assert_close(&what, &backend.download(&out).unwrap(), &want, tol * 4.0);
        }
        // A fully masked row gives zeros, not NaN.
        let t = backend.upload(&[1.0, 2.0, 3.0, 4.0], &[1, 2, 2]).unwrap();
        let none = backend.upload(&[0.0, 0.0], &[1, 2]).unwrap();
        let out = backend
            .download(
                &backend
                    .attention(
                        &t,
                        &t,
                        &t,
                        Some(&none),
                        Attention {
                            heads: 1,
                            scale: None,
                        },
                    )
                    .unwrap(),
            )
            .unwrap();
        assert_eq!(out, [0.0; 4], "{name}");
        let bad = backend.upload(&[0.0; 3], &[1, 3]).unwrap();
        assert!(
            backend
                .attention(
                    &t,
                    &t,
                    &t,
                    Some(&bad),
                    Attention {
                        heads: 1,
                        scale: None
                    }
                )
                .is_err()
        );
        assert!(
            backend
                .attention(
                    &t,
                    &t,
                    &t,
                    None,
                    Attention {
                        heads: 3,
                        scale: None
                    }
                )
                .is_err()
        );
    }
}

#[test]
fn rope_matches_the_hugging_face_formula() {
    let mut rng = Rng::new(6);
    for Under { backend, tol } in all() {
        let (b, n, heads, dh, first) = (2usize, 37usize, 3usize, 8usize, 5usize);
        let x = random(&mut rng, b * n * heads * dh);
        let cos: Vec<f32> = (0..(n - first) * dh)
            .map(|i| (i as f32 * 0.37).cos())
            .collect();
        let sin: Vec<f32> = (0..(n - first) * dh)
            .map(|i| (i as f32 * 0.37).sin())
            .collect();
        let mut want = vec![0f64; x.len()];
        for row in 0..b * n {
            let t = row % n;
            for h in 0..heads {
                for i in 0..dh {
                    let at = row * heads * dh + h * dh;
                    let xi = f64::from(x[at + i]);
                    want[at + i] = if t < first {
                        xi
                    } else {
                        let half = dh / 2;
                        let rot = if i < half {
                            -f64::from(x[at + i + half])
                        } else {
                            f64::from(x[at + i - half])
                        };
                        let c = f64::from(cos[(t - first) * dh + i]);
                        let s = f64::from(sin[(t - first) * dh + i]);
                        xi * c + rot * s
                    };
                }
            }
        }
        let out = backend
            .rope(
                &backend.upload(&x, &[b, n, heads * dh]).unwrap(),
                &backend.upload(&cos, &[n - first, dh]).unwrap(),
                &backend.upload(&sin, &[n - first, dh]).unwrap(),
                heads,
                first,
            )
            .unwrap();
        assert_close(
            &format!("{}: rope", backend.name()),
            &backend.download(&out).unwrap(),
            &want,
            tol,
        );
        let short = backend.upload(&cos[..dh], &[1, dh]).unwrap();
        assert!(
            backend
                .rope(
                    &backend.upload(&x, &[b, n, heads * dh]).unwrap(),
                    &short,
                    &short,
                    heads,
                    first
                )
                .is_err()
        );
    }
}

#[test]
fn bilinear_sampling_matches_grid_sample_with_border_padding() {
    let mut rng = Rng::new(7);
    for Under { backend, tol } in all() {
        for &(b, h, w, c, n) in &[
            (1usize, 1usize, 1usize, 1usize, 5usize),
            (2, 7, 5, 33, 100),
            (1, 32, 32, 64, 1025),
        ] {
            let grid = random(&mut rng, b * h * w * c);
            // Positions inside and well outside the grid (clamped), in grid units.
            let pts: Vec<f32> = (0..b * n)
                .flat_map(|_| {
                    [
                        (rng.next_f64() * (w as f64 + 4.0) - 2.0) as f32,
                        (rng.next_f64() * (h as f64 + 4.0) - 2.0) as f32,
                    ]
                })
                .collect();
            let mut want = vec![0f64; b * n * c];
            for bi in 0..b {
                for i in 0..n {
                    let x = f64::from(pts[(bi * n + i) * 2]).clamp(0.0, (w - 1) as f64);
                    let y = f64::from(pts[(bi * n + i) * 2 + 1]).clamp(0.0, (h - 1) as f64);
                    let (x0, y0) = (x.floor() as usize, y.floor() as usize);
                    let (x1, y1) = ((x0 + 1).min(w - 1), (y0 + 1).min(h - 1));
                    let (fx, fy) = (x - x0 as f64, y - y0 as f64);
                    for ch in 0..c {
                        let g = |yy: usize, xx: usize| {
                            f64::from(grid[((bi * h + yy) * w + xx) * c + ch])
                        };
                        want[(bi * n + i) * c + ch] = g(y0, x0) * (1.0 - fx) * (1.0 - fy)
                            + g(y0, x1) * fx * (1.0 - fy)
                            + g(y1, x0) * (1.0 - fx) * fy
                            + g(y1, x1) * fx * fy;
                    }
                }
            }
            let out = backend
                .bilinear(
                    &backend.upload(&grid, &[b, h, w, c]).unwrap(),
                    &backend.upload(&pts, &[b, n, 2]).unwrap(),
                )
                .unwrap();
            assert_close(
                &format!("{}: bilinear {h}x{w}x{c}", backend.name()),
                &backend.download(&out).unwrap(),
                &want,
                tol,
            );
        }
    }
}

#[test]
fn patchify_then_matmul_is_a_strided_convolution() {
    use godeform_gpu::Matmul;
    let mut rng = Rng::new(8);
    for Under { backend, tol } in all() {
        let (b, c, h, w, s, d) = (2usize, 3usize, 28usize, 14usize, 7usize, 5usize);
        let img = random(&mut rng, b * c * h * w);
        let weight = random(&mut rng, d * c * s * s);
        let bias = random(&mut rng, d);
        let (ph, pw) = (h / s, w / s);
        let mut want = vec![0f64; b * ph * pw * d];
        for bi in 0..b {
            for py in 0..ph {
                for px in 0..pw {
                    for o in 0..d {
                        let mut acc = f64::from(bias[o]);
                        for ch in 0..c {
                            for ky in 0..s {
                                for kx in 0..s {
                                    acc += f64::from(
                                        img[((bi * c + ch) * h + py * s + ky) * w + px * s + kx],
                                    ) * f64::from(weight[((o * c + ch) * s + ky) * s + kx]);
                                }
                            }
                        }
                        want[((bi * ph + py) * pw + px) * d + o] = acc;
                    }
                }
            }
        }
        let patches = backend
            .patchify(&backend.upload(&img, &[b, c, h, w]).unwrap(), s)
            .unwrap();
        assert_eq!(patches.shape(), [b, ph * pw, c * s * s]);
        let wt = backend.upload(&weight, &[d, c * s * s]).unwrap();
        let bt = backend.upload(&bias, &[d]).unwrap();
        let out = backend
            .matmul(
                &patches,
                &wt,
                Some(&bt),
                Matmul {
                    trans_b: true,
                    ..Default::default()
                },
            )
            .unwrap();
        assert_close(
            &format!("{}: patch embedding", backend.name()),
            &backend.download(&out).unwrap(),
            &want,
            tol * 12.0,
        );
        assert!(
            backend
                .patchify(&backend.upload(&img, &[b, c, h, w]).unwrap(), 5)
                .is_err()
        );
    }
}

#[test]
fn knn_and_fps_equal_the_geometry_core() {
    let mut rng = Rng::new(9);
    for Under { backend, .. } in all() {
        let name = backend.name();
        for &(b, n, q, k) in &[
            (1usize, 1usize, 1usize, 1usize),
            (2, 33, 7, 5),
            (1, 1025, 1000, 16),
            (3, 200, 50, 32),
        ] {
            let pts = random(&mut rng, b * n * 3);
            let qs = random(&mut rng, b * q * 3);
            let (idx, d2) = backend
                .knn(
                    &backend.upload(&pts, &[b, n, 3]).unwrap(),
                    &backend.upload(&qs, &[b, q, 3]).unwrap(),
                    k,
                )
                .unwrap();
            let d2 = backend.download(&d2).unwrap();
            let p3 = godeform_core::geometry::cloud::points_from_flat(&pts).unwrap();
            let q3 = godeform_core::geometry::cloud::points_from_flat(&qs).unwrap();
            for bi in 0..b {
                let want = godeform_core::geometry::neighbors::knn(
                    &p3[bi * n..(bi + 1) * n],
                    &q3[bi * q..(bi + 1) * q],
                    k,
                )
                .unwrap();
                let at = bi * q * k..(bi + 1) * q * k;
                assert_eq!(
                    idx[at.clone()],
                    want.indices[..],
                    "{name}: knn indices b{b} n{n} q{q} k{k}"
                );
                for (g, w) in d2[at].iter().zip(&want.sq_dists) {
                    assert!(
                        (g - w).abs() <= 1e-6 * w.max(1e-6),
                        "{name}: knn distance {g} vs {w}"
                    );
                }
            }
            let count = n.min(64);
            let picked = backend
                .farthest_point_sampling(&backend.upload(&pts, &[b, n, 3]).unwrap(), count, n / 3)
                .unwrap();
            for bi in 0..b {
                let want = godeform_core::geometry::sampling::farthest_point_sampling(
                    &p3[bi * n..(bi + 1) * n],
                    count,
                    n / 3,
                )
                .unwrap();
                assert_eq!(
                    picked[bi * count..(bi + 1) * count],
                    want[..],
                    "{name}: fps b{bi} n{n}"
                );
            }
        }
        let t = backend.upload(&[0.0; 6], &[1, 2, 3]).unwrap();
        assert!(backend.knn(&t, &t, 3).is_err());
        assert!(backend.farthest_point_sampling(&t, 3, 0).is_err());
    }
}

#[test]
fn sparse_convolution_matches_a_dense_reference() {
    use godeform_gpu::sparse::neighbor_table;
    let mut rng = Rng::new(10);
    // Active voxels: a random subset of an 8^3 grid.
    let mut coords = Vec::new();
    for z in 0..8 {
        for y in 0..8 {
            for x in 0..8 {
                if rng.next_f64() < 0.3 {
                    coords.push([x, y, z]);
                }
            }
        }
    }
    let nb = neighbor_table(&coords, 3).unwrap();
    // The table against a brute-force search over the coordinates.
    for (i, c) in coords.iter().enumerate() {
        for (o, off) in (-1..=1)
            .flat_map(|dz| (-1..=1).flat_map(move |dy| (-1..=1).map(move |dx| [dx, dy, dz])))
            .enumerate()
        {
            let target = [c[0] + off[0], c[1] + off[1], c[2] + off[2]];
            let want = coords
                .iter()
                .position(|&d| d == target)
                .map_or(-1, |j| j as i32);
            assert_eq!(nb.table[i * 27 + o], want);
        }
    }
    assert!(neighbor_table(&[[0, 0, 0], [0, 0, 0]], 3).is_err());
    // Wide inputs (300 channels) and a narrow output, and the reverse.
    let n = coords.len();
    for Under { backend, tol } in all() {
        for (cin, cout) in [(7usize, 33usize), (300, 5)] {
            let x = random(&mut rng, n * cin);
            let w = random(&mut rng, 27 * cin * cout);
            let bias = random(&mut rng, cout);
            let mut want = vec![0f64; n * cout];
            for i in 0..n {
                for o in 0..cout {
                    let mut acc = f64::from(bias[o]);
                    for k in 0..27 {
                        let j = nb.table[i * 27 + k];
                        if j >= 0 {
                            for c in 0..cin {
                                acc += f64::from(x[j as usize * cin + c])
                                    * f64::from(w[(k * cin + c) * cout + o]);
                            }
                        }
                    }
                    want[i * cout + o] = acc;
                }
            }
            let out = backend
                .sparse_conv(
                    &backend.upload(&x, &[n, cin]).unwrap(),
                    &nb,
                    &backend.upload(&w, &[27, cin, cout]).unwrap(),
                    Some(&backend.upload(&bias, &[cout]).unwrap()),
                )
                .unwrap();
            assert_close(
                &format!("{}: sparse_conv {cin} -> {cout}", backend.name()),
                &backend.download(&out).unwrap(),
                &want,
                tol * 15.0,
            );
        }
    }
    // The CPU backend's per-offset products run in parallel; their sum must not depend on
    // how many threads there are.
    let (cin, cout) = (16, 24);
    let (x, w) = (random(&mut rng, n * cin), random(&mut rng, 27 * cin * cout));
    let run = |threads: usize| {
        use godeform_gpu::Backend;
        let cpu = godeform_gpu::Cpu;
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        pool.install(|| {
            let out = cpu
                .sparse_conv(
                    &cpu.upload(&x, &[n, cin]).unwrap(),
                    &nb,
                    &cpu.upload(&w, &[27, cin, cout]).unwrap(),
                    None,
                )
                .unwrap();
            cpu.download(&out).unwrap()
        })
    };
    let one = run(1);
    for threads in [2, 3, 8] {
        assert!(
            run(threads) == one,
            "sparse_conv on {threads} threads differs from one"
        );
    }
}

#[test]
fn image_convolution_matches_a_direct_sum() {
    use godeform_gpu::Conv2d;
    let mut rng = Rng::new(12);
    // Odd and even sides, kernels 1, 3 and 5, dilations up to past the image's side
    // (every tap but the centre in the padding), channel counts around the products'
    // blocking, and multiples of 16 output channels (the CPU's direct kernel on x86-64
    // with AVX2: tiles of 6 pixels, the pixels left over one at a time).
    let cases = [
        (7usize, 5usize, 3usize, 1usize, 4usize, 9usize),
        (9, 12, 3, 2, 17, 3),
        (6, 6, 3, 8, 5, 6),
        (5, 11, 5, 1, 3, 16),
        (13, 4, 1, 1, 33, 7),
        (10, 7, 3, 1, 13, 32),
        (8, 9, 3, 2, 20, 64),
        (3, 3, 3, 4, 1, 16),
        (1, 1, 1, 1, 2, 48),
    ];
    for Under { backend, tol } in all() {
        for &(h, w, k, d, cin, cout) in &cases {
            for activation in [Activation::None, Activation::Relu] {
                let x = random(&mut rng, h * w * cin);
                let weight = random(&mut rng, k * k * cin * cout);
                let bias = random(&mut rng, cout);
                let r = (k / 2) as i64;
                let mut want = vec![0f64; h * w * cout];
                for y in 0..h as i64 {
                    for xx in 0..w as i64 {
                        for o in 0..cout {
                            let mut acc = f64::from(bias[o]);
                            for (t, (dy, dx)) in (-r..=r)
                                .flat_map(|dy| (-r..=r).map(move |dx| (dy, dx)))
                                .enumerate()
                            {
                                let (sy, sx) = (y + dy * d as i64, xx + dx * d as i64);
                                if sy < 0 || sx < 0 || sy >= h as i64 || sx >= w as i64 {
                                    continue;
                                }
                                let j = (sy * w as i64 + sx) as usize;
                                for c in 0..cin {
                                    acc += f64::from(x[j * cin + c])
                                        * f64::from(weight[(t * cin + c) * cout + o]);
                                }
                            }
                            let i = (y * w as i64 + xx) as usize;
                            want[i * cout + o] = if activation == Activation::Relu {
                                acc.max(0.0)
                            } else {
                                acc
                            };
                        }
                    }
                }
                let spec = Conv2d {
                    height: h,
                    width: w,
                    dilation: d,
                    activation,
                };
                let out = backend
                    .conv2d(
                        &backend.upload(&x, &[h * w, cin]).unwrap(),
                        &backend.upload(&weight, &[k * k, cin, cout]).unwrap(),
                        Some(&backend.upload(&bias, &[cout]).unwrap()),
                        spec,
                    )
                    .unwrap();
                assert_close(
                    &format!(
                        "{}: conv2d {h}x{w} k{k} d{d} {cin}->{cout} {activation:?}",
                        backend.name()
                    ),
                    &backend.download(&out).unwrap(),
                    &want,
                    tol * 15.0,
                );
            }
        }
        // Shapes that do not fit are refused, naming the operation.
        let x = backend.upload(&[0.0; 12], &[6, 2]).unwrap();
        let spec = |height, width, dilation| Conv2d {
            height,
            width,
            dilation,
            activation: Activation::None,
        };
        for (weight, spec, why) in [
            (vec![4, 2, 3], spec(2, 3, 1), "an even kernel"),
            (vec![8, 2, 3], spec(2, 3, 1), "8 offsets"),
            (vec![9, 3, 3], spec(2, 3, 1), "3 input channels for 2"),
            (vec![9, 2, 3], spec(3, 3, 1), "9 pixels for 6 rows"),
            (vec![9, 2, 3], spec(2, 3, 0), "dilation 0"),
        ] {
            let n = weight.iter().product();
            let wt = backend.upload(&vec![0.0; n], &weight).unwrap();
            let err = backend
                .conv2d(&x, &wt, None, spec)
                .err()
                .map(|e| e.to_string());
            assert!(
                err.as_deref().is_some_and(|e| e.contains("conv2d")),
                "{}: {why}: {err:?}",
                backend.name()
            );
        }
    }
}

#[test]
fn segment_max_and_mean_match_the_reference() {
    use godeform_gpu::Segment;
    let mut rng = Rng::new(11);
    for Under { backend, tol } in all() {
        let (rows, c) = (1025usize, 33usize);
        let x = random(&mut rng, rows * c);
        // Random segment boundaries, some segments empty.
        let mut offsets: Vec<u32> = (0..40).map(|_| rng.below(rows as u64 + 1) as u32).collect();
        offsets.extend([0, rows as u32, 500, 500]);
        offsets.sort();
        let t = backend.upload(&x, &[rows, c]).unwrap();
        for op in [Segment::Max, Segment::Mean] {
            let mut want = Vec::new();
            for s in offsets.windows(2) {
                for ch in 0..c {
                    let vals: Vec<f64> = (s[0]..s[1])
                        .map(|r| f64::from(x[r as usize * c + ch]))
                        .collect();
                    want.push(match (op, vals.is_empty()) {
                        (_, true) => 0.0,
                        (Segment::Max, false) => {
                            vals.iter().copied().fold(f64::NEG_INFINITY, f64::max)
                        }
                        (Segment::Mean, false) => vals.iter().sum::<f64>() / vals.len() as f64,
                    });
                }
            }
            let out = backend.segment_reduce(&t, &offsets, op).unwrap();
            assert_close(
                &format!("{}: segment {op:?}", backend.name()),
                &backend.download(&out).unwrap(),
                &want,
                tol * 10.0,
            );
        }
        assert!(backend.segment_reduce(&t, &[0, 5], Segment::Max).is_err());
    }
}

/// `on_pool` runs its closure on a thread of rayon's pool (inline when already on one)
/// and returns its value; the CPU backend's results are the same from a pool thread as
/// from outside the pool, bit for bit, at sizes that split across threads.
#[test]
fn on_pool_runs_on_the_pool_with_the_same_results() {
    use godeform_gpu::{Backend, Cpu, on_pool};
    assert_eq!(
        rayon::current_thread_index(),
        None,
        "a test thread is not a pool thread"
    );
    let (index, nested) = on_pool(|| {
        (
            rayon::current_thread_index(),
            on_pool(rayon::current_thread_index),
        )
    });
    assert!(index.is_some(), "the closure ran outside the pool");
    assert_eq!(nested, index, "a nested call did not run inline");

    let mut rng = Rng::new(40);
    let (m, k, n) = (700, 96, 130);
    let (a, b, bias) = (
        random(&mut rng, m * k),
        random(&mut rng, k * n),
        random(&mut rng, n),
    );
    let product = || {
        let cpu = Cpu;
        let spec = Matmul {
            activation: Activation::Gelu,
            ..Default::default()
        };
        let (ta, tb, tbias) = (
            cpu.upload(&a, &[m, k]).unwrap(),
            cpu.upload(&b, &[k, n]).unwrap(),
            cpu.upload(&bias, &[n]).unwrap(),
        );
        let c = cpu.matmul(&ta, &tb, Some(&tbias), spec).unwrap();
        let s = cpu.softmax(&c).unwrap();
        (cpu.download(&c).unwrap(), cpu.download(&s).unwrap())
    };
    assert_eq!(on_pool(product), product());
}
