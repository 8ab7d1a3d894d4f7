//! Multi-head scaled dot-product attention with an optional additive mask (`attention.wgsl`).

use super::Wgpu;
use crate::error::Result;
use crate::ops::Attention;
use crate::tensor::Tensor;

/// The WGSL source (without the shared prelude).
pub(super) const SOURCE: &str = include_str!("attention.wgsl");

pub(super) fn attention(
    gpu: &Wgpu,
    q: &Tensor,
    k: &Tensor,
    v: &Tensor,
    mask: Option<&Tensor>,
    spec: Attention,
) -> Result<Tensor> {
    const OP: &str = "attention";
    let d = spec.dims(q, k, v, mask)?;
    let out = gpu.alloc(d.batch * d.nq * spec.heads * d.dv)?;
    let mask_buf = gpu.optional(mask, OP)?;
    let params = [
        d.nq as u32,
        d.nk as u32,
        spec.heads as u32,
        d.dq as u32,
        d.dv as u32,
        u32::from(mask.is_some()),
        spec.scale_for(d.dq).to_bits(),
        0,
    ];
    let inputs = [
        q.gpu(OP)?.raw()?,
        k.gpu(OP)?.raw()?,
        v.gpu(OP)?.raw()?,
        mask_buf,
    ];
    // Query tiles of 16 rows times value chunks of 64 columns (attention.wgsl).
    let tiles = d.nq.div_ceil(16) * d.dv.div_ceil(64);
    let groups = [tiles as u32, spec.heads as u32, d.batch as u32];
    gpu.dispatch("attention", &params, &inputs, &out, groups)?;
    Ok(Wgpu::tensor(vec![d.batch, d.nq, spec.heads * d.dv], out))
}
