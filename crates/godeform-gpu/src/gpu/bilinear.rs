//! Bilinear sampling of feature grids at image points (`bilinear.wgsl`).

use super::Wgpu;
use crate::error::Result;
use crate::ops;
use crate::tensor::Tensor;

/// The WGSL source (without the shared prelude).
pub(super) const SOURCE: &str = include_str!("bilinear.wgsl");

pub(super) fn bilinear(gpu: &Wgpu, grid: &Tensor, points: &Tensor) -> Result<Tensor> {
    let (b, h, w, c, n) = ops::check_bilinear(grid, points)?;
    let out = gpu.alloc(b * n * c)?;
    let params = [b as u32, n as u32, h as u32, w as u32, c as u32, 0, 0, 0];
    let inputs = [grid.gpu("bilinear")?.raw()?, points.gpu("bilinear")?.raw()?];
    gpu.dispatch(
        "bilinear",
        &params,
        &inputs,
        &out,
        [((b * n * c) as u32).div_ceil(256), 1, 1],
    )?;
    Ok(Wgpu::tensor(vec![b, n, c], out))
}
