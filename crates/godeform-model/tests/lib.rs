//! Tests of godeform-model: the image encoder against Hugging Face `transformers`, on
//! every backend under test (`godeform_gpu::backends_under_test`).

mod encoder;
mod isolate;
