//! Row kernels: layer norm, softmax and L2 normalisation (`rows.wgsl`).

use super::Wgpu;
use crate::error::Result;
use crate::ops;
use crate::tensor::Tensor;

/// The WGSL source (without the shared prelude): the ops with the plain reductions.
pub(super) const SOURCE: &str = concat!(include_str!("rows.wgsl"), include_str!("rows_plain.wgsl"));

/// The name and source of the variant with subgroup reductions (the `subgroups` feature).
pub(super) const SUBGROUP_KERNEL: &str = "rows_subgroup";
pub(super) const SUBGROUP_SOURCE: &str = concat!(
    include_str!("rows.wgsl"),
    include_str!("rows_subgroup.wgsl")
);

/// Invocations per workgroup (`WG` in rows.wgsl).
const ROW_GROUP: usize = 256;

pub(super) fn rows(
    gpu: &Wgpu,
    x: &Tensor,
    gamma: Option<(&Tensor, &Tensor)>,
    op: u32,
    eps: f32,
    what: &'static str,
) -> Result<Tensor> {
    let (rows, cols) = x.rows_cols(what)?;
    let (gamma, beta) = match gamma {
        Some((gamma, beta)) => (gamma.gpu(what)?.raw()?, beta.gpu(what)?.raw()?),
        None => (&gpu.dummy, &gpu.dummy),
    };
    let out = gpu.alloc(x.len())?;
    // Invocations per row: the width rounded up to a power of two, 1 to 256 (rows.wgsl).
    let lanes = cols.next_power_of_two().clamp(1, ROW_GROUP);
    let params = [
        rows as u32,
        cols as u32,
        op,
        eps.to_bits(),
        lanes as u32,
        0,
        0,
        0,
    ];
    let kernel = if uses_subgroups(gpu, lanes) {
        SUBGROUP_KERNEL
    } else {
        "rows"
    };
    gpu.dispatch(
        kernel,
        &params,
        &[x.gpu(what)?.raw()?, gamma, beta],
        &out,
        [rows.div_ceil(ROW_GROUP / lanes) as u32, 1, 1],
    )?;
    Ok(Wgpu::tensor(x.shape.clone(), out))
}

/// Most subgroups a row may span for the subgroup reduction: beyond a subgroup, each
/// invocation reads every run's result (rows_subgroup.wgsl), where the tree takes
/// log2(lanes) steps. On lavapipe (8-lane subgroups, beside a training run) the subgroup
/// kernel was 2x faster than the tree at 32 lanes (4 runs) and 1.6x to 2x slower at
/// 256 (32 runs): docs/BENCHMARKS.md.
const MAX_SUBGROUP_RUNS: usize = 4;

/// Whether rows of `lanes` invocations take the subgroup kernel: the device has
/// subgroups and a row spans at most [`MAX_SUBGROUP_RUNS`] of the smallest subgroups the
/// adapter may use.
pub(super) fn uses_subgroups(gpu: &Wgpu, lanes: usize) -> bool {
    gpu.subgroups && lanes <= MAX_SUBGROUP_RUNS * gpu.info.subgroup_min_size.max(1) as usize
}

pub(super) fn layer_norm(
    gpu: &Wgpu,
    x: &Tensor,
    gamma: &Tensor,
    beta: &Tensor,
    eps: f32,
) -> Result<Tensor> {
    ops::check_norm_params(x, gamma, beta)?;
    rows(gpu, x, Some((gamma, beta)), 0, eps, "layer_norm")
}

pub(super) fn softmax(gpu: &Wgpu, x: &Tensor) -> Result<Tensor> {
    rows(gpu, x, None, 1, 0.0, "softmax")
}

pub(super) fn l2_normalize(gpu: &Wgpu, x: &Tensor) -> Result<Tensor> {
    rows(gpu, x, None, 2, 1e-12, "l2_normalize")
}
