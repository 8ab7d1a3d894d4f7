//! A small f32 tensor: a shape and storage on one backend (host memory or a GPU buffer).

use std::sync::Arc;

use crate::error::{Error, Result};

/// An immutable f32 tensor in row-major (C) order. Cloning is cheap (shared storage).
#[derive(Clone, Debug)]
pub struct Tensor {
    pub(crate) shape: Vec<usize>,
    pub(crate) storage: Storage,
}

/// Where a tensor's values live.
#[derive(Clone, Debug)]
pub(crate) enum Storage {
    /// Host memory, for the CPU backend.
    Host(Arc<HostBuf>),
    /// A buffer of the wgpu backend.
    Gpu(Arc<crate::gpu::GpuBuffer>),
}

/// A CPU tensor's values. A large buffer goes back to the CPU backend's pool
/// (`cpu::pool`) when the last tensor holding it is dropped.
#[derive(Debug)]
pub(crate) struct HostBuf(pub(crate) Vec<f32>);

impl Drop for HostBuf {
    fn drop(&mut self) {
        crate::cpu::pool::POOL.keep(std::mem::take(&mut self.0));
    }
}

impl Tensor {
    /// The dimensions.
    pub fn shape(&self) -> &[usize] {
        &self.shape
    }

    /// Number of values.
    pub fn len(&self) -> usize {
        self.shape.iter().product()
    }

    /// Whether the tensor holds no value.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The same values under another shape with as many values (no copy).
    pub fn reshape(&self, shape: &[usize]) -> Result<Tensor> {
        check_len("reshape", shape, self.len())?;
        Ok(Tensor {
            shape: shape.to_vec(),
            storage: self.storage.clone(),
        })
    }

    /// `(rows, cols)`: the last dimension and the product of the others.
    pub(crate) fn rows_cols(&self, op: &'static str) -> Result<(usize, usize)> {
        let (&cols, lead) = self
            .shape
            .split_last()
            .ok_or_else(|| Error::shape(op, "a scalar has no last dimension"))?;
        Ok((lead.iter().product(), cols))
    }

    /// The values of a CPU tensor, for `op`. Every op reads its inputs through here or
    /// [`Tensor::gpu`], so these are also where a cancellation request
    /// (`godeform_core::cancel`) stops a forward pass, between two ops.
    pub(crate) fn host(&self, op: &'static str) -> Result<&[f32]> {
        godeform_core::cancel::check()?;
        match &self.storage {
            Storage::Host(v) => Ok(&v.0),
            Storage::Gpu(_) => Err(Error::WrongBackend {
                op,
                found: "the GPU",
                expected: "the CPU",
            }),
        }
    }

    /// The buffer of a GPU tensor, for `op` (see [`Tensor::host`]).
    pub(crate) fn gpu(&self, op: &'static str) -> Result<&crate::gpu::GpuBuffer> {
        godeform_core::cancel::check()?;
        match &self.storage {
            Storage::Gpu(b) => Ok(b),
            Storage::Host(_) => Err(Error::WrongBackend {
                op,
                found: "the CPU",
                expected: "the GPU",
            }),
        }
    }
}

/// Checks that `shape` holds `len` values.
pub(crate) fn check_len(op: &'static str, shape: &[usize], len: usize) -> Result<()> {
    let want: usize = shape.iter().product();
    if want != len {
        return Err(Error::shape(
            op,
            format!("shape {shape:?} needs {want} values, got {len}"),
        ));
    }
    Ok(())
}
