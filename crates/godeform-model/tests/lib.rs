//! Tests of godeform-model: the image encoder against Hugging Face `transformers` and the
//! geometry-guided propagation against its definition, on every backend under test
//! (`godeform_gpu::backends_under_test`); the template cache on the CPU.

mod config;
mod encoder;
mod isolate;
mod propagation;
mod template_cache;
