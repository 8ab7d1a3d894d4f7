//! The GODeform network on a [`crate::Backend`], following the PyTorch reference
//! (`godeform.model` in the Python package) module for module and key for key: weights
//! loading, the image encoder, the layers, the geometric encoder, the backbone and the
//! network.

pub mod backbone;
pub mod config;
pub mod geometry;
pub mod layers;
pub mod network;
pub mod preprocess;
pub mod vit;
pub mod weights;

pub use config::ModelConfig;
pub use network::{GoDeform, PreparedTemplate, TemplateViews};
pub use vit::{Family, Vit, VitConfig, VitOutput};
pub use weights::Weights;
