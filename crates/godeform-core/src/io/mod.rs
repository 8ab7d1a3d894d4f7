//! File formats (feature `io`): PLY, OBJ, NPY, PNG and JPEG images, camera JSON and
//! camera frames of robot recordings.

pub mod camera_json;
pub mod frames;
#[cfg(feature = "grasp")]
pub mod grasp_json;
pub mod image;
#[cfg(feature = "mcap")]
pub mod mcap;
pub mod npy;
pub mod obj;
pub mod ply;

use std::path::Path;

use crate::error::{Error, Result};
use crate::geometry::mesh::TriMesh;
use crate::render::Image;

/// The temporary file an atomic write of `path` goes through: `.<name>.partial` in the
/// same folder (so the rename cannot cross file systems).
pub fn partial_path(path: &Path) -> std::path::PathBuf {
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    path.with_file_name(format!(".{name}.partial"))
}

/// Writes `bytes` to `path` atomically: into [`partial_path`], then renamed into place,
/// so that a crash or a full disk leaves the old file (or none), never a truncated one.
pub fn write_atomically(path: impl AsRef<Path>, bytes: &[u8]) -> Result<()> {
    let path = path.as_ref();
    let partial = partial_path(path);
    if let Err(e) = std::fs::write(&partial, bytes) {
        let _ = std::fs::remove_file(&partial);
        return Err(Error::from(e).in_file(path));
    }
    std::fs::rename(&partial, path).map_err(|e| Error::from(e).in_file(path))
}

/// Parses the JSON `text` of `format` (e.g. `"camera JSON"`); an error names the field
/// where it happened (`contacts[1].normal: invalid type: ...`), with line and column.
pub fn parse_json<T: serde::de::DeserializeOwned>(format: &'static str, text: &str) -> Result<T> {
    let de = &mut serde_json::Deserializer::from_str(text);
    let value = serde_path_to_error::deserialize(&mut *de).map_err(|e| {
        let path = e.path().to_string();
        let inner = e.into_inner();
        match path.as_str() {
            "." | "" => Error::format(format, inner.to_string()),
            _ => Error::format(format, format!("{path}: {inner}")),
        }
    })?;
    de.end().map_err(|e| Error::format(format, e.to_string()))?;
    Ok(value)
}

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
        // A path that is not there is reported as such (the OS's error), whatever its name.
        _ if let Err(e) = std::fs::metadata(path) => Err(Error::from(e).in_file(path)),
        other => Err(Error::invalid(
            path.display().to_string(),
            format!("unknown extension `{other}` (expected .ply, .obj or .npy)"),
        )),
    }
}

/// Reads a depth map by extension: a 16-bit PNG written by [`image::write_depth`], or a
/// `.npy` `H x W` float array of camera-frame depths (0 where nothing was seen).
pub fn read_depth_map(path: impl AsRef<Path>) -> Result<Image<f32>> {
    let path = path.as_ref();
    match extension(path).as_str() {
        "png" => image::read_depth(path),
        "npy" => {
            let array = npy::read_npy(path)?;
            let pixels: Vec<f32> = match (&array.shape[..], &array.data) {
                ([_, _], npy::NpyData::F32(v)) => v.clone(),
                ([_, _], npy::NpyData::F64(v)) => v.iter().map(|&x| x as f32).collect(),
                _ => {
                    return Err(Error::invalid(
                        "depth array",
                        format!(
                            "has shape {:?}; expected a float32 or float64 (H, W) array",
                            array.shape
                        ),
                    )
                    .in_file(path));
                }
            };
            Ok(Image {
                width: array.shape[1] as u32,
                height: array.shape[0] as u32,
                pixels,
            })
        }
        other => Err(Error::invalid(
            path.display().to_string(),
            format!("unknown depth extension `{other}` (expected .png or .npy)"),
        )),
    }
}

fn extension(path: &Path) -> String {
    path.extension()
        .and_then(|e| e.to_str())
        .unwrap_or("")
        .to_ascii_lowercase()
}
