//! Which vector instruction set the numeric kernels use: the best the CPU has (AVX-512,
//! AVX2, or portable Rust), detected at run time. Every level computes bit-identical
//! results; tests and benchmarks can lower the level to check that.

use std::sync::atomic::{AtomicU8, Ordering};

/// A vector instruction set, in increasing order of width.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub enum Simd {
    /// Plain Rust, vectorised by the compiler where it can.
    Portable = 0,
    /// AVX2 (8 f32 lanes).
    Avx2 = 1,
    /// AVX-512F (16 f32 lanes, mask registers).
    Avx512 = 2,
}

static LIMIT: AtomicU8 = AtomicU8::new(Simd::Avx512 as u8);

/// The best level the CPU supports, capped by [`limit_simd`].
pub fn simd() -> Simd {
    let limit = LIMIT.load(Ordering::Relaxed);
    #[cfg(target_arch = "x86_64")]
    {
        if limit >= Simd::Avx512 as u8 && std::arch::is_x86_feature_detected!("avx512f") {
            return Simd::Avx512;
        }
        if limit >= Simd::Avx2 as u8 && std::arch::is_x86_feature_detected!("avx2") {
            return Simd::Avx2;
        }
    }
    let _ = limit;
    Simd::Portable
}

/// Caps the level used from now on, in every thread (for tests and benchmarks that
/// compare the kernels).
pub fn limit_simd(max: Simd) {
    LIMIT.store(max as u8, Ordering::Relaxed);
}
