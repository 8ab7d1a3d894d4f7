//! Sparse convolution over a neighbour table (`sparse_conv.wgsl`).

use super::Wgpu;
use crate::error::Result;
use crate::ops;
use crate::sparse::NeighborTable;
use crate::tensor::Tensor;

/// The WGSL source (without the shared prelude).
pub(super) const SOURCE: &str = include_str!("sparse_conv.wgsl");

pub(super) fn sparse_conv(
    gpu: &Wgpu,
    x: &Tensor,
    nb: &NeighborTable,
    weight: &Tensor,
    bias: Option<&Tensor>,
) -> Result<Tensor> {
    const OP: &str = "sparse_conv";
    let (cin, cout) = ops::check_sparse_conv(x, nb, weight, bias)?;
    let table = gpu.table(&nb.table.iter().map(|&j| j as f32).collect::<Vec<_>>());
    let out = gpu.alloc(nb.n * cout)?;
    let bias_buf = gpu.optional(bias, OP)?;
    let params = [
        nb.n as u32,
        nb.k as u32,
        cin as u32,
        cout as u32,
        u32::from(bias.is_some()),
        0,
        0,
        0,
    ];
    let inputs = [x.gpu(OP)?.raw()?, &table, weight.gpu(OP)?.raw()?, bias_buf];
    gpu.dispatch(
        "sparse_conv",
        &params,
        &inputs,
        &out,
        [((nb.n * cout) as u32).div_ceil(256), 1, 1],
    )?;
    Ok(Wgpu::tensor(vec![nb.n, cout], out))
}
