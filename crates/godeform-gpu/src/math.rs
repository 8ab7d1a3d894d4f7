//! Vectorisable f32 approximations of `exp` and `erf` for the CPU kernels (softmax,
//! attention, GELU), which spend most of their time in them. Both stay well inside the
//! kernels' tolerances: `exp` with relative error below 3e-7, `erf` with absolute error
//! below 1e-6 (the formula of the WGSL kernels: 1.5e-7 in exact arithmetic, f32
//! rounding adds the rest).

/// `e^x` for f32, relative error below 3e-7 for |x| < 87; 0 below -87.3 and +inf
/// above 88.7. Range reduction `x = n ln 2 + r`, |r| <= ln 2 / 2, then a degree-6
/// polynomial for `e^r` and the exponent bits for `2^n`.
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
    let n = (x * LOG2E + ROUND) - ROUND;
    let r = (x - n * LN2_HI) - n * LN2_LO;
    // Taylor coefficients 1/k! (the remainder at |r| <= 0.347 is below 2e-8).
    let p = 1.0
        + r * (1.0
            + r * (0.5
                + r * (1.0 / 6.0 + r * (1.0 / 24.0 + r * (1.0 / 120.0 + r * (1.0 / 720.0))))));
    let scale = f32::from_bits((((n as i32) + 127) as u32) << 23);
    p * scale
}

/// `erf(x)` for f32 with absolute error below 1e-6 (Abramowitz and Stegun 7.1.26).
#[inline(always)]
pub fn erf(x: f32) -> f32 {
    let t = 1.0 / (1.0 + 0.327_591_1 * x.abs());
    let poly = ((((1.061_405_4 * t - 1.453_152_1) * t + 1.421_413_7) * t - 0.284_496_74) * t
        + 0.254_829_6)
        * t;
    let y = 1.0 - poly * exp(-x * x);
    if x >= 0.0 { y } else { -y }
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
}
