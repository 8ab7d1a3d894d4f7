//! The GODeform network on a [`crate::Backend`]: weights loading and the image encoder
//! (the rest of the network follows the PyTorch reference in the Python package).

pub mod vit;
pub mod weights;

pub use vit::{Family, Vit, VitConfig, VitOutput};
pub use weights::Weights;
