//! Vectorisable f32 approximations of `exp` and `erf` for the CPU kernels (softmax,
//! attention, GELU), which spend most of their time in them. Both stay well inside the
//! kernels' tolerances: `exp` with relative error below 3e-7, `erf` with absolute error
//! below 1e-6 (the formula of the WGSL kernels: 1.5e-7 in exact arithmetic, f32
//! rounding adds the rest). The row softmax built on `exp` is here too, shared by the
//! CPU backend's attention and softmax.

/// `e^x` for f32, relative error below 3e-7 for |x| < 87; saturates at `e^-87.3`
/// (about 1.2e-38, still a normal f32) below -87.3 and at +inf above 88.7. Range
/// reduction `x = n ln 2 + r`, |r| <= ln 2 / 2, then a degree-6 polynomial for `e^r`
/// and the exponent bits for `2^n`.
#[inline(always)]
pub fn exp(x: f32) -> f32 {
    const LOG2E: f32 = std::f32::consts::LOG2_E;
    const LN2_HI: f32 = 0.693_145_75;
    const LN2_LO: f32 = 1.428_606_8e-6;
    // Rounds to the nearest integer by adding and subtracting 1.5 * 2^23 (exact for
    // |v| < 2^22); `f32::round` would be a libm call on baseline x86-64 and block
    // vectorisation.
    const ROUND: f32 = 12_582_912.0;
    let x = x.clamp(-87.3, 88.7);
    let shifted = x * LOG2E + ROUND;
    let n = shifted - ROUND;
    let r = (x - n * LN2_HI) - n * LN2_LO;
    // Taylor coefficients 1/k! (the remainder at |r| <= 0.347 is below 2e-8).
    let p = 1.0
        + r * (1.0
            + r * (0.5
                + r * (1.0 / 6.0 + r * (1.0 / 24.0 + r * (1.0 / 120.0 + r * (1.0 / 720.0))))));
    // 2^n from the bits of `shifted`, whose low mantissa bits hold n + 2^22: integer
    // operations that vectorise, where the saturating `n as i32` does not.
    let biased = shifted
        .to_bits()
        .wrapping_sub(ROUND.to_bits())
        .wrapping_add(127);
    let scale = f32::from_bits(biased << 23);
    p * scale
}

/// `erf(x)` for f32 with absolute error below 1e-6 (Abramowitz and Stegun 7.1.26).
#[inline(always)]
pub fn erf(x: f32) -> f32 {
    // Beyond |x| = 4, erf is ±1 in f32 (1 - erf(4) = 1.5e-8). The clamp also keeps
    // `poly * exp(-x^2)` out of the subnormal range, where each product costs about a
    // hundred cycles.
    let a = x.abs().min(4.0);
    let t = 1.0 / (1.0 + 0.327_591_1 * a);
    let poly = ((((1.061_405_4 * t - 1.453_152_1) * t + 1.421_413_7) * t - 0.284_496_74) * t
        + 0.254_829_6)
        * t;
    let y = 1.0 - poly * exp(-a * a);
    if x >= 0.0 { y } else { -y }
}

/// Lanes of the row reductions: independent accumulators, so that the compiler
/// vectorises a maximum or a sum (a single f32 accumulator forces one add at a time).
const LANES: usize = 8;

/// `f` folded over `row` in [`LANES`] interleaved accumulators, then across them.
#[inline(always)]
fn fold_lanes(row: &[f32], init: f32, f: impl Fn(f32, f32) -> f32) -> f32 {
    let mut acc = [init; LANES];
    let chunks = row.chunks_exact(LANES);
    let rest = chunks.remainder();
    for c in chunks {
        for l in 0..LANES {
            acc[l] = f(acc[l], c[l]);
        }
    }
    acc.into_iter().chain(rest.iter().copied()).fold(init, f)
}

/// Whether the loops here may run their AVX2 copies (the CPU has AVX2 and
/// [`godeform_core::simd::simd`] allows it). The copies compute bit-identical results:
/// Rust never fuses a multiply and an add by itself, so only the vector width changes
/// (8 lanes where baseline x86-64 gives the compiler 4).
#[cfg(target_arch = "x86_64")]
#[inline(always)]
pub(crate) fn avx2() -> bool {
    godeform_core::simd::simd() >= godeform_core::simd::Simd::Avx2
}

/// Softmax of `row` in place. Entries of `-inf` (masked keys) get weight 0, and a row
/// of only `-inf` becomes zeros.
pub fn softmax_in_place(row: &mut [f32]) {
    #[cfg(target_arch = "x86_64")]
    if avx2() {
        // SAFETY: the CPU has AVX2 (`avx2`).
        return unsafe { softmax_avx2(row) };
    }
    softmax_body(row)
}

/// [`softmax_in_place`] compiled for AVX2.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn softmax_avx2(row: &mut [f32]) {
    softmax_body(row)
}

#[inline(always)]
fn softmax_body(row: &mut [f32]) {
    let inv = exp_shifted(row);
    row.iter_mut().for_each(|v| *v *= inv);
}

/// `row[j] = exp(row[j] - max)` in place (`-inf` entries, masked keys, become exactly 0;
/// a row of only `-inf` becomes zeros); returns the reciprocal of the row's new sum, 0
/// for a row of zeros. The shared part of [`softmax_in_place`] and
/// [`attention_weights`].
#[inline(always)]
fn exp_shifted(row: &mut [f32]) -> f32 {
    // `f32::max` handles NaN operands and does not vectorise; this comparison does.
    let max = fold_lanes(row, f32::NEG_INFINITY, |a, b| if b > a { b } else { a });
    if max == f32::NEG_INFINITY {
        row.fill(0.0);
        return 0.0;
    }
    for v in row.iter_mut() {
        // Masked entries get exactly 0 (`exp` would saturate at about 1.2e-38, not 0).
        *v = if *v == f32::NEG_INFINITY {
            0.0
        } else {
            exp(*v - max)
        };
    }
    1.0 / fold_lanes(row, 0.0, |a, b| a + b)
}

/// One row of attention weights before normalisation, in place: `row[j] = exp(scale
/// row[j] - max)` for the keys `mask` keeps (`mask[j] > 0.5`, all of them when `None`),
/// 0 for the others, `max` being the largest kept `scale row[j]`. Returns the reciprocal
/// of the row's sum (0 when every key is masked), by which the caller scales the row's
/// output: `softmax_in_place` of the scaled, masked row is this row times it, bit for bit.
/// Its final pass over the row, the normalisation, moves to the caller's smaller output.
pub fn attention_weights(row: &mut [f32], scale: f32, mask: Option<&[f32]>) -> f32 {
    #[cfg(target_arch = "x86_64")]
    if avx2() {
        // SAFETY: the CPU has AVX2 (`avx2`).
        return unsafe { attention_weights_avx2(row, scale, mask) };
    }
    attention_weights_body(row, scale, mask)
}

/// [`attention_weights`] compiled for AVX2.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn attention_weights_avx2(row: &mut [f32], scale: f32, mask: Option<&[f32]>) -> f32 {
    attention_weights_body(row, scale, mask)
}

#[inline(always)]
fn attention_weights_body(row: &mut [f32], scale: f32, mask: Option<&[f32]>) -> f32 {
    match mask {
        Some(mask) => row.iter_mut().zip(mask).for_each(|(v, &m)| {
            *v = if m > 0.5 {
                *v * scale
            } else {
                f32::NEG_INFINITY
            }
        }),
        None => row.iter_mut().for_each(|v| *v *= scale),
    }
    exp_shifted(row)
}

/// Layer norm of row `r` into `o` with weights `g` and biases `b` (all of one length):
/// `(r - mean) / sqrt(var + eps) * g + b`, the mean and the (biased) variance summed in
/// `LANES` accumulators so that they vectorise.
pub fn layer_norm_row(o: &mut [f32], r: &[f32], g: &[f32], b: &[f32], eps: f32) {
    #[cfg(target_arch = "x86_64")]
    if avx2() {
        // SAFETY: the CPU has AVX2 (`avx2`).
        return unsafe { layer_norm_row_avx2(o, r, g, b, eps) };
    }
    layer_norm_row_body(o, r, g, b, eps)
}

/// [`layer_norm_row`] compiled for AVX2.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn layer_norm_row_avx2(o: &mut [f32], r: &[f32], g: &[f32], b: &[f32], eps: f32) {
    layer_norm_row_body(o, r, g, b, eps)
}

#[inline(always)]
fn layer_norm_row_body(o: &mut [f32], r: &[f32], g: &[f32], b: &[f32], eps: f32) {
    let n = r.len() as f32;
    let mean = fold_lanes(r, 0.0, |a, v| a + v) / n;
    let mut acc = [0f32; LANES];
    let chunks = r.chunks_exact(LANES);
    let rest = chunks.remainder();
    for c in chunks {
        for l in 0..LANES {
            acc[l] += (c[l] - mean) * (c[l] - mean);
        }
    }
    let var =
        (acc.iter().sum::<f32>() + rest.iter().map(|v| (v - mean) * (v - mean)).sum::<f32>()) / n;
    let inv = 1.0 / (var + eps).sqrt();
    for (((o, &v), &g), &b) in o.iter_mut().zip(r).zip(g).zip(b) {
        *o = (v - mean) * inv * g + b;
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn exp_and_erf_are_within_their_stated_errors() {
        let mut worst_exp = 0f64;
        let mut worst_erf = 0f64;
        for i in -800_000..=800_000 {
            let x = i as f32 * 1e-4;
            let want = f64::from(x).exp();
            worst_exp = worst_exp.max((f64::from(super::exp(x)) - want).abs() / want);
            worst_erf = worst_erf.max((f64::from(super::erf(x)) - libm::erf(f64::from(x))).abs());
        }
        assert!(worst_exp < 3e-7, "exp relative error {worst_exp:e}");
        assert!(worst_erf < 1e-6, "erf absolute error {worst_erf:e}");
        // Saturation instead of garbage outside the range.
        assert_eq!(super::exp(-200.0), super::exp(-87.3));
        assert!(super::exp(-87.3) > 0.0 && super::exp(-87.3) < 1e-37);
        assert!(super::exp(100.0) > 1e38);
    }

    #[test]
    fn the_avx2_copies_are_bit_identical_to_the_baseline() {
        use crate::ops::Activation;
        use godeform_core::simd::{Simd, limit_simd, simd};
        let mut rng = godeform_core::rng::Rng::new(11);
        let x: Vec<f32> = (0..4099)
            .map(|_| (rng.next_f64() * 60.0 - 30.0) as f32)
            .collect();
        let run = || {
            let mut outs = vec![x.clone(), x.clone()];
            super::softmax_in_place(&mut outs[0]);
            let mask: Vec<f32> = (0..x.len())
                .map(|i| f32::from(u8::from(i % 3 > 0)))
                .collect();
            let inv = super::attention_weights(&mut outs[1], 0.125, Some(&mask));
            outs.push(vec![inv]);
            let (g, b): (Vec<f32>, Vec<f32>) = x.iter().map(|v| (v * 0.1, 1.0 - v)).unzip();
            let mut ln = vec![0.0; x.len()];
            super::layer_norm_row(&mut ln, &x, &g, &b, 1e-5);
            outs.push(ln);
            for act in [Activation::Gelu, Activation::Silu, Activation::Relu] {
                let mut y = x.clone();
                act.apply_all(&mut y);
                outs.push(y);
            }
            outs
        };
        let wide = run();
        let level = simd();
        limit_simd(Simd::Portable);
        let baseline = run();
        limit_simd(Simd::Avx512);
        assert_eq!(simd(), level);
        for (w, b) in wide.iter().zip(&baseline) {
            assert!(w.iter().zip(b).all(|(w, b)| w.to_bits() == b.to_bits()));
        }
    }

    #[test]
    fn attention_weights_times_their_scale_are_the_softmax_bit_for_bit() {
        let mut rng = godeform_core::rng::Rng::new(9);
        for len in [1usize, 5, 8, 16, 31, 261, 2048] {
            for masked in [false, true] {
                let row: Vec<f32> = (0..len)
                    .map(|_| (rng.next_f64() * 80.0 - 40.0) as f32)
                    .collect();
                let mask: Vec<f32> = (0..len)
                    .map(|_| f32::from(u8::from(rng.next_f64() > 0.3)))
                    .collect();
                let scale = (rng.next_f64() * 0.5 + 0.05) as f32;
                let mask = masked.then_some(&mask[..]);
                let mut want: Vec<f32> = row
                    .iter()
                    .enumerate()
                    .map(|(j, &v)| match mask {
                        Some(m) if m[j] <= 0.5 => f32::NEG_INFINITY,
                        _ => v * scale,
                    })
                    .collect();
                super::softmax_in_place(&mut want);
                let mut got = row.clone();
                let inv = super::attention_weights(&mut got, scale, mask);
                for (j, (g, w)) in got.iter().zip(&want).enumerate() {
                    assert_eq!(
                        (g * inv).to_bits(),
                        w.to_bits(),
                        "len {len} masked {masked} key {j}"
                    );
                }
            }
        }
        // Every key masked: zero weights and a zero scale, not NaN.
        let mut row = [1.0f32, 2.0, 3.0];
        assert_eq!(
            super::attention_weights(&mut row, 0.5, Some(&[0.0; 3])),
            0.0
        );
        assert_eq!(row, [0.0; 3]);
    }

    #[test]
    fn softmax_in_place_matches_f64_on_random_rows_with_masked_entries() {
        let mut rng = godeform_core::rng::Rng::new(7);
        for len in [1usize, 3, 8, 17, 64, 129] {
            let row: Vec<f32> = (0..len)
                .map(|_| {
                    if rng.next_f64() < 0.2 {
                        f32::NEG_INFINITY
                    } else {
                        (rng.next_f64() * 40.0 - 20.0) as f32
                    }
                })
                .collect();
            let mut got = row.clone();
            super::softmax_in_place(&mut got);
            let max = row
                .iter()
                .copied()
                .fold(f64::NEG_INFINITY, |m, v| m.max(f64::from(v)));
            let e: Vec<f64> = row.iter().map(|&v| (f64::from(v) - max).exp()).collect();
            let sum: f64 = e.iter().sum();
            for (g, w) in got.iter().zip(&e) {
                let want = if max == f64::NEG_INFINITY {
                    0.0
                } else {
                    w / sum
                };
                assert!(
                    (f64::from(*g) - want).abs() < 1e-6,
                    "len {len}: {g} vs {want}"
                );
            }
        }
        let mut masked = [f32::NEG_INFINITY; 5];
        super::softmax_in_place(&mut masked);
        assert_eq!(masked, [0.0; 5]);
    }
}
