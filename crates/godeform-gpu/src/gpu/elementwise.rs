//! Element-wise kernels: activations, sums and scaling (`elementwise.wgsl`).

use super::Wgpu;
use crate::error::Result;
use crate::ops;
use crate::ops::Activation;
use crate::tensor::Tensor;

/// The WGSL source (without the shared prelude).
pub(super) const SOURCE: &str = include_str!("elementwise.wgsl");

pub(super) fn elementwise(
    gpu: &Wgpu,
    x: &Tensor,
    y: Option<&Tensor>,
    op: u32,
    scalar: f32,
    what: &'static str,
) -> Result<Tensor> {
    let xb = x.gpu(what)?;
    let yb = gpu.optional(y, what)?;
    let out = gpu.alloc(x.len())?;
    let len = x.len() as u32;
    gpu.dispatch(
        "elementwise",
        &[len, op, scalar.to_bits(), 0],
        &[xb.raw()?, yb],
        &out,
        [len.div_ceil(256), 1, 1],
    )?;
    Ok(Wgpu::tensor(x.shape.clone(), out))
}

pub(super) fn activation(gpu: &Wgpu, x: &Tensor, activation: Activation) -> Result<Tensor> {
    elementwise(gpu, x, None, activation.code(), 0.0, "activation")
}

pub(super) fn add(gpu: &Wgpu, a: &Tensor, b: &Tensor) -> Result<Tensor> {
    ops::same_shape("add", a, b)?;
    elementwise(gpu, a, Some(b), 5, 0.0, "add")
}

pub(super) fn scale(gpu: &Wgpu, x: &Tensor, s: f32) -> Result<Tensor> {
    elementwise(gpu, x, None, 4, s, "scale")
}
