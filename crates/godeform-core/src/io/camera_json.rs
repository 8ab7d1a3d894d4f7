//! Cameras as JSON: `{"fx", "fy", "cx", "cy", "width", "height", "world_from_camera"}`
//! with `world_from_camera` a row-major 4x4 matrix (OpenCV camera axes).

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::render::camera::{Camera, Intrinsics, Pose};

#[derive(Serialize, Deserialize)]
struct CameraJson {
    fx: f32,
    fy: f32,
    cx: f32,
    cy: f32,
    width: u32,
    height: u32,
    world_from_camera: [[f32; 4]; 4],
}

/// The JSON text of a camera.
pub fn camera_to_json(camera: &Camera) -> Result<String> {
    let k = camera.intrinsics;
    let json = CameraJson {
        fx: k.fx,
        fy: k.fy,
        cx: k.cx,
        cy: k.cy,
        width: k.width,
        height: k.height,
        world_from_camera: camera.world_from_camera.to_rows(),
    };
    serde_json::to_string_pretty(&json).map_err(|e| Error::format("camera JSON", e.to_string()))
}

/// Parses a camera from JSON; a missing field, a non-rigid pose or non-positive focal
/// lengths are errors naming the problem.
pub fn camera_from_json(text: &str) -> Result<Camera> {
    let j: CameraJson = super::parse_json("camera JSON", text)?;
    if !(j.fx > 0.0 && j.fy > 0.0) || j.width == 0 || j.height == 0 {
        return Err(Error::format(
            "camera JSON",
            "focal lengths and image size must be positive",
        ));
    }
    let intrinsics = Intrinsics {
        fx: j.fx,
        fy: j.fy,
        cx: j.cx,
        cy: j.cy,
        width: j.width,
        height: j.height,
    };
    Ok(Camera {
        intrinsics,
        world_from_camera: Pose::from_rows(&j.world_from_camera)?,
    })
}

/// Reads a camera JSON file.
pub fn read_camera(path: impl AsRef<Path>) -> Result<Camera> {
    let path = path.as_ref();
    let text = std::fs::read_to_string(path).map_err(|e| Error::from(e).in_file(path))?;
    camera_from_json(&text).map_err(|e| e.in_file(path))
}

/// Writes a camera JSON file.
pub fn write_camera(path: impl AsRef<Path>, camera: &Camera) -> Result<()> {
    let path = path.as_ref();
    std::fs::write(path, camera_to_json(camera)?).map_err(|e| Error::from(e).in_file(path))
}
