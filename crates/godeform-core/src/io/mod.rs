//! File formats (feature `io`): meshes (PLY, OBJ, glTF, STL, OFF, AC3D), NPY arrays,
//! PNG and JPEG images, camera JSON and camera frames of robot recordings.

pub mod ac3d;
pub mod camera_json;
pub mod frames;
pub mod gltf;
#[cfg(feature = "grasp")]
pub mod grasp_json;
pub mod image;
#[cfg(feature = "mcap")]
pub mod mcap;
pub mod npy;
pub mod obj;
pub mod off;
pub mod ply;
pub mod polygons;
pub mod stl;

use std::path::Path;

use crate::error::{Error, Result};
use crate::geometry::mesh::TriMesh;
use crate::render::Image;

pub use polygons::MeshFile;

/// The largest mesh or array file read, in bytes (1 GiB): a larger one is refused
/// before it is read, with this limit in the message.
pub const MESH_FILE_LIMIT: u64 = 1 << 30;

/// The largest image file read, in bytes (256 MiB: more than a PNG of the 64-megapixel
/// limit needs; trailing data beyond it is refused unread).
pub const IMAGE_FILE_LIMIT: u64 = 1 << 28;

/// The mesh file extensions [`read_mesh_file`] reads (lower case), in the order an
/// imported shape folder's `model.<ext>` is looked for.
pub const MESH_EXTENSIONS: [&str; 8] = ["obj", "ply", "glb", "gltf", "stl", "off", "ac", "acc"];

/// The whole of a mesh file `path`: [`read_checked`] with [`MESH_FILE_LIMIT`] and no
/// signature (OBJ, STL, OFF have none).
pub(crate) fn read_bounded(path: &Path, format: &'static str) -> Result<Vec<u8>> {
    read_checked(path, format, MESH_FILE_LIMIT, |_| Ok(()))
}

/// The whole of `path`, which must be a regular file (not a folder, FIFO or device)
/// of at most `limit` bytes whose first bytes (up to 64) `start` accepts: the format's
/// signature is checked before the rest is read, so a large file of another kind costs
/// no memory. `format` names the file's kind in the errors.
pub fn read_checked(
    path: &Path,
    format: &'static str,
    limit: u64,
    start: impl Fn(&[u8]) -> Result<()>,
) -> Result<Vec<u8>> {
    use std::io::Read;
    let in_file = |e: Error| e.in_file(path);
    let meta = std::fs::metadata(path).map_err(|e| in_file(e.into()))?;
    if !meta.is_file() {
        return Err(in_file(Error::format(
            format,
            "is not a regular file (a folder, FIFO or device)",
        )));
    }
    if meta.len() > limit {
        return Err(in_file(Error::format(
            format,
            format!(
                "the file has {} bytes, over the {limit}-byte limit of {format} files",
                meta.len()
            ),
        )));
    }
    let mut file = std::fs::File::open(path).map_err(|e| in_file(e.into()))?;
    let mut bytes = Vec::new();
    (&mut file)
        .take(64)
        .read_to_end(&mut bytes)
        .map_err(|e| in_file(e.into()))?;
    start(&bytes).map_err(in_file)?;
    bytes.reserve(meta.len() as usize);
    file.take(limit + 1 - bytes.len() as u64)
        .read_to_end(&mut bytes)
        .map_err(|e| in_file(e.into()))?;
    if bytes.len() as u64 > limit {
        return Err(in_file(Error::format(
            format,
            format!(
                "the file grew past the {limit}-byte limit of {format} files while it was read"
            ),
        )));
    }
    Ok(bytes)
}

/// Reads a mesh file by extension (any case): `.ply`, `.obj`, `.glb` / `.gltf`, `.stl`,
/// `.off`, `.ac` / `.acc`, or `.npy` holding `N x 3` points (a mesh with no faces);
/// multi-object files flattened with their transforms, in the file's own units and axes.
pub fn read_mesh_file(path: impl AsRef<Path>) -> Result<MeshFile> {
    let path = path.as_ref();
    let parsed = match extension(path).as_str() {
        "ply" => ply::read_ply(path).map(MeshFile::whole),
        "npy" => npy::read_npy(path)?
            .to_points()
            .map(|points| MeshFile::whole(TriMesh::new(points, Vec::new()))),
        "obj" => obj::parse_obj_file(&read_bounded(path, "OBJ")?),
        "stl" => stl::parse_stl(&read_bounded(path, "STL")?),
        "off" => off::parse_off(&read_bounded(path, "OFF")?),
        "ac" | "acc" => ac3d::parse_ac3d(&read_bounded(path, "AC3D")?),
        "glb" | "gltf" => {
            let dir = path
                .parent()
                .filter(|d| !d.as_os_str().is_empty())
                .unwrap_or(Path::new("."));
            gltf::parse_gltf(&read_bounded(path, "glTF")?, Some(dir))
        }
        // A path that is not there is reported as such (the OS's error), whatever its name.
        _ if let Err(e) = std::fs::metadata(path) => Err(Error::from(e)),
        other => {
            return Err(Error::invalid(
                path.display().to_string(),
                format!(
                    "unknown extension `{other}` (expected .{} or .npy)",
                    MESH_EXTENSIONS.join(", .")
                ),
            ));
        }
    };
    parsed.map_err(|e| match e {
        Error::File { .. } => e,
        e => e.in_file(path),
    })
}

/// The extensions [`write_mesh`] writes.
pub const MESH_OUTPUT_EXTENSIONS: [&str; 3] = ["ply", "obj", "glb"];

/// Writes `mesh` by extension (any case): binary `.ply` (faces, colours as `red green
/// blue` and every vertex property), `.obj` (colours after the positions) or `.glb`
/// (colours as `COLOR_0`), atomically ([`write_atomically`]).
pub fn write_mesh(path: impl AsRef<Path>, mesh: &TriMesh) -> Result<()> {
    let path = path.as_ref();
    let bytes = match extension(path).as_str() {
        "ply" => ply::encode_ply(mesh, ply::Encoding::BinaryLittleEndian),
        "obj" => obj::encode_obj(mesh),
        "glb" => gltf::encode_glb(mesh),
        other => {
            return Err(Error::invalid(
                path.display().to_string(),
                format!(
                    "cannot write a mesh as `{other}` (expected .{})",
                    MESH_OUTPUT_EXTENSIONS.join(", .")
                ),
            ));
        }
    }
    .map_err(|e| e.in_file(path))?;
    write_atomically(path, &bytes)
}

/// Reads a mesh or point cloud by extension ([`read_mesh_file`]); faces skipped for
/// having fewer than 3 distinct vertices are reported once on stderr with their count,
/// and each of the reader's warnings on a line of its own.
pub fn read_mesh(path: impl AsRef<Path>) -> Result<TriMesh> {
    let path = path.as_ref();
    let file = read_mesh_file(path)?;
    if file.skipped > 0 {
        eprintln!(
            "warning: {}: skipped {} faces with fewer than 3 distinct vertices",
            path.display(),
            file.skipped
        );
    }
    for w in &file.warnings {
        eprintln!("warning: {}: {w}", path.display());
    }
    Ok(file.mesh)
}

/// A fresh temporary file for an atomic write of `path`: `.<name>.<pid>-<n>.partial` in
/// the same folder (so the rename cannot cross file systems), unique per call, so that
/// concurrent writers of one path (two processes, or threads) never share one; the last
/// rename wins and no reader sees a mixed file.
pub fn partial_path(path: &Path) -> std::path::PathBuf {
    static NEXT: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
    let n = NEXT.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    path.with_file_name(format!(".{name}.{}-{n}.partial", std::process::id()))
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
