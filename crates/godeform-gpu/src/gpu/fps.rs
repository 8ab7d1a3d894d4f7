//! Farthest point sampling, one workgroup per cloud (`fps.wgsl`).

use super::Wgpu;
use crate::error::Result;
use crate::ops;
use crate::tensor::Tensor;

/// The WGSL source (without the shared prelude).
pub(super) const SOURCE: &str = include_str!("fps.wgsl");

pub(super) fn farthest_point_sampling(
    gpu: &Wgpu,
    points: &Tensor,
    count: usize,
    start: usize,
) -> Result<Vec<u32>> {
    let (b, n) = ops::check_fps(points, count, start)?;
    let scratch = gpu.alloc(b * n)?;
    let out = gpu.alloc(b * count)?;
    let params = [b as u32, n as u32, count as u32, start as u32];
    let inputs = [
        points.gpu("farthest_point_sampling")?.raw()?,
        scratch.raw()?,
    ];
    gpu.dispatch("fps", &params, &inputs, &out, [b as u32, 1, 1])?;
    gpu.download_indices(&Wgpu::tensor(vec![b, count], out))
}
