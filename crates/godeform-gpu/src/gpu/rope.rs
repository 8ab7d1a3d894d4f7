//! Rotary position embeddings on the heads of a token matrix (`rope.wgsl`).

use super::Wgpu;
use crate::error::Result;
use crate::ops;
use crate::tensor::Tensor;

/// The WGSL source (without the shared prelude).
pub(super) const SOURCE: &str = include_str!("rope.wgsl");

pub(super) fn rope(
    gpu: &Wgpu,
    x: &Tensor,
    cos: &Tensor,
    sin: &Tensor,
    heads: usize,
    first: usize,
) -> Result<Tensor> {
    let (n, dh) = ops::check_rope(x, cos, sin, heads, first)?;
    let out = gpu.alloc(x.len())?;
    let len = x.len() as u32;
    let params = [
        len,
        n as u32,
        heads as u32,
        dh as u32,
        first as u32,
        0,
        0,
        0,
    ];
    let inputs = [
        x.gpu("rope")?.raw()?,
        cos.gpu("rope")?.raw()?,
        sin.gpu("rope")?.raw()?,
    ];
    gpu.dispatch("rope", &params, &inputs, &out, [len.div_ceil(256), 1, 1])?;
    Ok(Wgpu::tensor(x.shape.clone(), out))
}
