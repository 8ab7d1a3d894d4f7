//! # godeform-model
//!
//! The GODeform network on any [`godeform_gpu::Backend`], following the PyTorch
//! reference (`godeform.model` in the Python package) module for module and key for
//! key, and the pipeline around it: reading a template and rendering its views,
//! preparing it once, encoding target images and deforming the template onto each, and
//! refining a deformation against a depth map.

pub mod backbone;
pub mod config;
pub mod error;
pub mod geometry;
pub mod isolate;
pub mod layers;
pub mod network;
pub mod onnx;
pub mod pipeline;
pub mod preprocess;
pub mod refine;
pub mod salient;
pub mod template;
pub mod vit;
pub mod weights;

pub use config::ModelConfig;
pub use error::{Error, Result};
pub use network::{GoDeform, PreparedTemplate, TemplateViews};
pub use pipeline::{Deformation, config_beside, default_model_dir};
pub use template::Template;
pub use vit::{Family, Vit, VitConfig, VitOutput};
pub use weights::Weights;
