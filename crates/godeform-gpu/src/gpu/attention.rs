//! Multi-head scaled dot-product attention with an optional additive mask (`attention.wgsl`).

use super::Wgpu;
use crate::error::Result;
use crate::ops::Attention;
use crate::tensor::Tensor;

/// The WGSL sources (without the shared prelude): one 64-wide value chunk per
/// workgroup, for heads of at most 64 values, and 12 chunks, for wider ones, so that a
/// key tile's scores are computed once for up to 768 values (`VC` in attention.wgsl).
pub(super) const SOURCE: &str = concat!("const VC: u32 = 1u;\n", include_str!("attention.wgsl"));
pub(super) const WIDE_SOURCE: &str =
    concat!("const VC: u32 = 12u;\n", include_str!("attention.wgsl"));

/// Value columns per value chunk, and chunks per workgroup of the wide kernel.
const CHUNK: usize = 64;
const WIDE_CHUNKS: usize = 12;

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
    // Query tiles of 16 rows times value groups of one or 12 chunks (attention.wgsl).
    let (kernel, span) = if d.dv <= CHUNK {
        ("attention", CHUNK)
    } else {
        ("attention_wide", CHUNK * WIDE_CHUNKS)
    };
    let tiles = d.nq.div_ceil(16) * d.dv.div_ceil(span);
    let groups = [tiles as u32, spec.heads as u32, d.batch as u32];
    gpu.dispatch(kernel, &params, &inputs, &out, groups)?;
    Ok(Wgpu::tensor(vec![d.batch, d.nq, spec.heads * d.dv], out))
}
