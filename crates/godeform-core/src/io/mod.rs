//! File formats (feature `io`): PLY, OBJ, NPY, PNG images and camera JSON.

pub mod camera_json;
pub mod image;
pub mod npy;
pub mod obj;
pub mod ply;

use std::path::Path;

use crate::error::{Error, Result};
use crate::mesh::TriMesh;

/// Reads a mesh or point cloud by extension: `.ply`, `.obj`, or `.npy` holding `N x 3`
/// points (a mesh with no faces).
pub fn read_mesh(path: impl AsRef<Path>) -> Result<TriMesh> {
    let path = path.as_ref();
    match extension(path).as_str() {
        "ply" => ply::read_ply(path),
        "obj" => obj::read_obj(path),
        "npy" => {
            let points = npy::read_npy(path)?
                .to_points()
                .map_err(|e| e.in_file(path))?;
            Ok(TriMesh::new(points, Vec::new()))
        }
        other => Err(Error::invalid(
            path.display().to_string(),
            format!("unknown extension `{other}` (expected .ply, .obj or .npy)"),
        )),
    }
}

fn extension(path: &Path) -> String {
    path.extension()
        .and_then(|e| e.to_str())
        .unwrap_or("")
        .to_ascii_lowercase()
}
