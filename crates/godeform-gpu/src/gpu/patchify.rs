//! Images cut into flattened patches (`patchify.wgsl`).

use super::Wgpu;
use crate::error::Result;
use crate::ops;
use crate::tensor::Tensor;

/// The WGSL source (without the shared prelude).
pub(super) const SOURCE: &str = include_str!("patchify.wgsl");

pub(super) fn patchify(gpu: &Wgpu, images: &Tensor, patch: usize) -> Result<Tensor> {
    let (b, c, h, w) = ops::check_patchify(images, patch)?;
    let (patches, cols) = ((h / patch) * (w / patch), c * patch * patch);
    let out = gpu.alloc(b * patches * cols)?;
    let params = [
        b as u32,
        c as u32,
        h as u32,
        w as u32,
        patch as u32,
        0,
        0,
        0,
    ];
    let groups = [((b * patches * cols) as u32).div_ceil(256), 1, 1];
    gpu.dispatch(
        "patchify",
        &params,
        &[images.gpu("patchify")?.raw()?],
        &out,
        groups,
    )?;
    Ok(Wgpu::tensor(vec![b, patches, cols], out))
}
