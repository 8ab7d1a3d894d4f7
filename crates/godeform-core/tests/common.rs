//! Random inputs shared by the tests.

use godeform_core::Vec3;
use godeform_core::rng::Rng;

/// `n` points uniform in the cube [-scale, scale]^3 around `offset`.
pub fn random_cloud(rng: &mut Rng, n: usize, scale: f32, offset: f32) -> Vec<Vec3> {
    (0..n)
        .map(|_| {
            let mut c = || (rng.next_f64() as f32 * 2.0 - 1.0) * scale + offset;
            Vec3::new(c(), c(), c())
        })
        .collect()
}

/// `n` points on a coarse integer grid, so that many distances tie exactly.
pub fn grid_cloud(rng: &mut Rng, n: usize, cells: u64) -> Vec<Vec3> {
    (0..n)
        .map(|_| {
            let mut c = || rng.below(cells) as f32 * 0.25;
            Vec3::new(c(), c(), c())
        })
        .collect()
}
