//! Triangle meshes.

use glam::Vec3;

use crate::error::{Error, Result};
use crate::geometry::cloud::PointCloud;

/// An indexed triangle mesh: vertices (with their attributes) and faces of three
/// vertex indices in counter-clockwise order seen from outside.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct TriMesh {
    /// Vertex positions and per-vertex attributes.
    pub vertices: PointCloud,
    /// Faces as vertex indices.
    pub faces: Vec<[u32; 3]>,
}

impl TriMesh {
    /// A mesh from positions and faces.
    pub fn new(positions: Vec<Vec3>, faces: Vec<[u32; 3]>) -> Self {
        TriMesh {
            vertices: PointCloud::from_positions(positions),
            faces,
        }
    }

    /// Vertex positions.
    pub fn positions(&self) -> &[Vec3] {
        &self.vertices.positions
    }

    /// The three corners of face `f` (indices must be valid: see [`TriMesh::validate`]).
    pub fn corners(&self, f: usize) -> [Vec3; 3] {
        let p = &self.vertices.positions;
        self.faces[f].map(|i| p[i as usize])
    }

    /// Area of face `f`.
    pub fn face_area(&self, f: usize) -> f32 {
        let [a, b, c] = self.corners(f);
        0.5 * (b - a).cross(c - a).length()
    }

    /// Total surface area.
    pub fn area(&self) -> f64 {
        (0..self.faces.len())
            .map(|f| f64::from(self.face_area(f)))
            .sum()
    }

    /// Checks vertex attributes and that every face index is in range. Degenerate
    /// (zero-area) faces are allowed here, as real meshes have them: sampling never
    /// picks them, and the operations that cannot handle them (cotangent weights)
    /// report them by index.
    pub fn validate(&self) -> Result<()> {
        self.vertices.validate()?;
        let n = self.vertices.len();
        for (f, face) in self.faces.iter().enumerate() {
            if let Some(&i) = face.iter().find(|&&i| i as usize >= n) {
                return Err(Error::invalid(
                    format!("face {f}"),
                    format!("vertex index {i} is out of range for {n} vertices"),
                ));
            }
        }
        Ok(())
    }
}
