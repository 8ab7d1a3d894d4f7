//! Brute-force k-nearest neighbours on batches of clouds (`knn.wgsl`).

use super::Wgpu;
use crate::error::Result;
use crate::ops;
use crate::tensor::Tensor;

/// The WGSL source (without the shared prelude).
pub(super) const SOURCE: &str = include_str!("knn.wgsl");

pub(super) fn knn(
    gpu: &Wgpu,
    points: &Tensor,
    queries: &Tensor,
    k: usize,
) -> Result<(Vec<u32>, Tensor)> {
    let (b, n, q) = ops::check_knn(points, queries, k)?;
    let idx = gpu.alloc(b * q * k)?;
    let dist = gpu.alloc(b * q * k)?;
    let params = [b as u32, q as u32, n as u32, k as u32];
    let inputs = [
        points.gpu("knn")?.raw()?,
        queries.gpu("knn")?.raw()?,
        idx.raw()?,
    ];
    gpu.dispatch(
        "knn",
        &params,
        &inputs,
        &dist,
        [((b * q) as u32).div_ceil(64), 1, 1],
    )?;
    let idx = Wgpu::tensor(vec![b, q, k], idx);
    Ok((
        gpu.download_indices(&idx)?,
        Wgpu::tensor(vec![b, q, k], dist),
    ))
}
