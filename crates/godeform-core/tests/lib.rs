//! Integration tests of godeform-core, one binary with a module per topic.

mod common;

mod appearance;
mod chamfer;
mod dataset;
mod emd;
mod energies;
mod eval;
mod fit;
mod grasp;
mod hand;
mod io;
mod mesh_deform;
mod mesh_formats;
mod neighbors;
mod render;
mod sampling;
mod shapes;
mod silhouette;
mod simd;
mod transfer;
