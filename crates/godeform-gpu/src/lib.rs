//! # godeform-gpu
//!
//! The compute layer of godeform: the network's kernels behind one [`Backend`]
//! interface with two implementations, [`Cpu`] (gemm and rayon) and [`Wgpu`] (WGSL
//! compute shaders on Vulkan, Metal or DX12 through wgpu). Both accept exactly the same
//! inputs (shape rules live in [`ops`]) and are tested against float64 references.
//!
//! ```
//! use godeform_gpu::{Backend, Cpu, Matmul};
//!
//! let cpu = Cpu;
//! let a = cpu.upload(&[1.0, 2.0, 3.0, 4.0], &[2, 2])?;
//! let b = cpu.upload(&[1.0, 0.0, 0.0, 1.0], &[2, 2])?;
//! let c = cpu.matmul(&a, &b, None, Matmul::default())?;
//! assert_eq!(cpu.download(&c)?, [1.0, 2.0, 3.0, 4.0]);
//! # Ok::<(), godeform_gpu::Error>(())
//! ```
#![warn(missing_docs)]

mod cpu;
pub mod device;
pub mod error;
mod gpu;
pub mod math;
pub mod ops;
pub mod profile;
pub mod sparse;
pub mod tensor;

pub use cpu::{Cpu, on_pool};
pub use device::{DeviceChoice, backends_under_test, every_backend};
pub use error::{Error, Result};
pub use gpu::{Wgpu, shader_sources};
pub use ops::{Activation, Attention, Backend, Conv2d, GpuCounts, Matmul, Segment};
pub use tensor::Tensor;
