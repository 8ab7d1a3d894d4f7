//! Copies: concatenation along the last axis and row gathers (`copy.wgsl`).

use super::{Counters, Wgpu};
use crate::error::Result;
use crate::ops;
use crate::tensor::Tensor;
use wgpu::util::DeviceExt;

/// The WGSL source (without the shared prelude).
pub(super) const SOURCE: &str = include_str!("copy.wgsl");

pub(super) fn concat(gpu: &Wgpu, parts: &[&Tensor]) -> Result<Tensor> {
    let shape = ops::concat_shape(parts)?;
    let cols = shape[shape.len() - 1];
    let rows: usize = shape[..shape.len() - 1].iter().product();
    let out = gpu.alloc(rows * cols)?;
    let mut offset = 0;
    for p in parts {
        let (_, pc) = p.rows_cols("concat")?;
        let params = [
            rows as u32,
            pc as u32,
            cols as u32,
            offset as u32,
            0,
            0,
            0,
            0,
        ];
        gpu.dispatch(
            "copy",
            &params,
            &[p.gpu("concat")?.raw()?, &gpu.dummy],
            &out,
            [((rows * pc) as u32).div_ceil(256), 1, 1],
        )?;
        offset += pc;
    }
    Ok(Wgpu::tensor(shape, out))
}

pub(super) fn gather_rows(gpu: &Wgpu, x: &Tensor, indices: &[u32]) -> Result<Tensor> {
    let (rows, cols) = x.rows_cols("gather_rows")?;
    ops::check_rows(indices, rows)?;
    Counters::bump(&gpu.counters.tables);
    let idx = gpu
        .device
        .create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some("indices"),
            contents: bytemuck::cast_slice(if indices.is_empty() { &[0u32] } else { indices }),
            usage: wgpu::BufferUsages::STORAGE,
        });
    let out = gpu.alloc(indices.len() * cols)?;
    let n = indices.len();
    let params = [n as u32, cols as u32, cols as u32, 0, 1, 0, 0, 0];
    gpu.dispatch(
        "copy",
        &params,
        &[x.gpu("gather_rows")?.raw()?, &idx],
        &out,
        [((n * cols) as u32).div_ceil(256), 1, 1],
    )?;
    Ok(Wgpu::tensor(vec![n, cols], out))
}
