//! Procedural shape families: part-based generators of the paper's categories, with
//! structural variants and continuous proportions, in the canonical frame (y up), every
//! face labelled with its part.

mod categories;
mod primitives;

pub use categories::{Category, generate, variant};
pub use primitives::ShapeBuilder;

use crate::geometry::mesh::TriMesh;

/// A generated shape: its mesh in the canonical frame, a part label per face, the part
/// names (indexed by label) and the structural variant it was built as.
#[derive(Clone, Debug, PartialEq)]
pub struct Shape {
    /// The category.
    pub category: Category,
    /// The structural variant, e.g. `"swivel"` for a chair.
    pub variant: &'static str,
    /// The surface, normalised to the canonical frame.
    pub mesh: TriMesh,
    /// Part label of each face (an index into `parts`).
    pub face_parts: Vec<u32>,
    /// Part names.
    pub parts: Vec<String>,
}
