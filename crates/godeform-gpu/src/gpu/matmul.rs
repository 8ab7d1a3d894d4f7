//! Batched matrix products with optional transposes, bias and activation (`matmul.wgsl`).

use super::Wgpu;
use crate::error::Result;
use crate::ops::Matmul;
use crate::tensor::Tensor;

/// The WGSL source (without the shared prelude).
pub(super) const SOURCE: &str = include_str!("matmul.wgsl");

pub(super) fn matmul(
    gpu: &Wgpu,
    a: &Tensor,
    b: &Tensor,
    bias: Option<&Tensor>,
    spec: Matmul,
) -> Result<Tensor> {
    let d = spec.dims(a, b, bias)?;
    let out = gpu.alloc(d.batch * d.m * d.n)?;
    let bias_buf = gpu.optional(bias, "matmul")?;
    let flags = u32::from(spec.trans_a)
        | (u32::from(spec.trans_b) << 1)
        | (u32::from(bias.is_some()) << 2)
        | (spec.activation.code() << 8);
    let b_stride = if d.b_batched { d.k * d.n } else { 0 };
    let params = [
        d.m as u32,
        d.n as u32,
        d.k as u32,
        (d.m * d.k) as u32,
        b_stride as u32,
        flags,
        0,
        0,
    ];
    let groups = [
        d.n.div_ceil(16) as u32,
        d.m.div_ceil(16) as u32,
        d.batch as u32,
    ];
    gpu.dispatch(
        "matmul",
        &params,
        &[a.gpu("matmul")?.raw()?, b.gpu("matmul")?.raw()?, bias_buf],
        &out,
        groups,
    )?;
    Ok(Wgpu::tensor(d.out_shape, out))
}
