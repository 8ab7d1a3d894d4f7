//! Random inputs shared by the tests.

use std::path::{Path, PathBuf};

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

/// A flat `x, y, z` f64 gradient as points.
pub fn gradient_points(flat: &[f64]) -> Vec<Vec3> {
    flat.chunks_exact(3)
        .map(|c| Vec3::new(c[0] as f32, c[1] as f32, c[2] as f32))
        .collect()
}

/// Asserts that `grad` is the gradient of `f` at `x` by central differences (step
/// 1e-3), within 2e-3 of the largest gradient component.
pub fn check_gradient(f: impl Fn(&[Vec3]) -> f64, x: &[Vec3], grad: &[Vec3]) {
    check_gradient_with_step(f, x, grad, 1e-3);
}

/// [`check_gradient`] with central differences of step `h`.
pub fn check_gradient_with_step(f: impl Fn(&[Vec3]) -> f64, x: &[Vec3], grad: &[Vec3], h: f32) {
    let scale = grad
        .iter()
        .map(|g| g.abs().max_element())
        .fold(0.0f32, f32::max)
        .max(1e-6);
    for i in 0..x.len() {
        for axis in 0..3 {
            let mut plus = x.to_vec();
            let mut minus = x.to_vec();
            plus[i][axis] += h;
            minus[i][axis] -= h;
            let step = f64::from(plus[i][axis]) - f64::from(minus[i][axis]);
            let fd = (f(&plus) - f(&minus)) / step;
            let g = f64::from(grad[i][axis]);
            assert!(
                (fd - g).abs() <= 2e-3 * f64::from(scale),
                "point {i} axis {axis}: finite difference {fd}, gradient {g}"
            );
        }
    }
}

/// Every file under `root` (path relative to it, bytes), sorted: a dataset compared byte for byte.
pub fn files(root: &Path) -> Vec<(PathBuf, Vec<u8>)> {
    let mut out = Vec::new();
    let mut stack = vec![root.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else {
                out.push((
                    p.strip_prefix(root).unwrap().to_path_buf(),
                    std::fs::read(&p).unwrap(),
                ));
            }
        }
    }
    out.sort();
    out
}
