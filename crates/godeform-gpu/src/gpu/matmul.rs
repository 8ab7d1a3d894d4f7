//! Batched matrix products with optional transposes, bias and activation: the
//! register-blocked kernel (`matmul_blocked.wgsl`) for products of at least
//! [`BLOCK`] rows and columns, the plain 16 x 16 tiled one (`matmul.wgsl`) below that;
//! both on the loads and epilogue of `matmul_common.wgsl`.

use super::Wgpu;
use crate::error::Result;
use crate::ops::Matmul;
use crate::tensor::Tensor;

/// The plain kernel's WGSL source (without the shared prelude).
pub(super) const SOURCE: &str = concat!(
    include_str!("matmul_common.wgsl"),
    include_str!("matmul.wgsl")
);

/// The blocked kernel's WGSL source (without the shared prelude).
pub(super) const BLOCKED_SOURCE: &str = concat!(
    include_str!("matmul_common.wgsl"),
    include_str!("matmul_blocked.wgsl")
);

/// The blocked kernel's output block (rows and columns per workgroup).
const BLOCK: usize = 64;

/// The plain kernel's output tile.
const TILE: usize = 16;

/// Whether a product of `m` x `n` outputs runs on the blocked kernel: when it fills at
/// least one whole block each way.
fn blocked(m: usize, n: usize) -> bool {
    m >= BLOCK && n >= BLOCK
}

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
    let (kernel, tile) = if blocked(d.m, d.n) {
        ("matmul_blocked", BLOCK)
    } else {
        ("matmul", TILE)
    };
    let groups = [
        d.n.div_ceil(tile) as u32,
        d.m.div_ceil(tile) as u32,
        d.batch as u32,
    ];
    gpu.dispatch(
        kernel,
        &params,
        &[a.gpu("matmul")?.raw()?, b.gpu("matmul")?.raw()?, bias_buf],
        &out,
        groups,
    )?;
    Ok(Wgpu::tensor(d.out_shape, out))
}
