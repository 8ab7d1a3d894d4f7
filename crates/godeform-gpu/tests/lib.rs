//! Tests of godeform-gpu: every shader validates with naga, and every kernel on every
//! available backend matches a float64 reference on random inputs of awkward sizes.

mod backends;
mod kernels;
mod profile;
mod shaders;
