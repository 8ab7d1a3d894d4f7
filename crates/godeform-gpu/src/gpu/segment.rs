//! Max and mean over contiguous row segments (`segment.wgsl`).

use super::Wgpu;
use crate::error::Result;
use crate::ops;
use crate::ops::Segment;
use crate::tensor::Tensor;

/// The WGSL source (without the shared prelude).
pub(super) const SOURCE: &str = include_str!("segment.wgsl");

pub(super) fn segment_reduce(
    gpu: &Wgpu,
    x: &Tensor,
    offsets: &[u32],
    op: Segment,
) -> Result<Tensor> {
    let (rows, c) = x.rows_cols("segment_reduce")?;
    ops::check_segments(offsets, rows)?;
    let segments = offsets.len() - 1;
    let table = gpu.table(&offsets.iter().map(|&o| o as f32).collect::<Vec<_>>());
    let out = gpu.alloc(segments * c)?;
    let code = match op {
        Segment::Max => 0,
        Segment::Mean => 1,
    };
    let params = [segments as u32, c as u32, code, 0];
    let inputs = [x.gpu("segment_reduce")?.raw()?, &table];
    gpu.dispatch(
        "segment",
        &params,
        &inputs,
        &out,
        [((segments * c) as u32).div_ceil(256), 1, 1],
    )?;
    Ok(Wgpu::tensor(vec![segments, c], out))
}
