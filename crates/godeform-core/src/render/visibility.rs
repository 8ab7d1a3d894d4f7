//! Exact visibility by ray casting against a mesh (feature `parry`: parry's bounding
//! volume hierarchy): which points a camera sees, and the depth image through every
//! pixel centre, an independent check of the rasteriser in [`crate::render`].

use glam::{Vec2, Vec3};
use parry3d::query::{Ray, RayCast};

use crate::error::{Error, Result, check_cloud};
use crate::geometry::mesh::TriMesh;
use crate::render::Image;
use crate::render::camera::Camera;

/// A mesh prepared for ray casts.
pub struct RayScene {
    mesh: parry3d::shape::TriMesh,
}

impl RayScene {
    /// Builds the hierarchy over `mesh`'s triangles.
    pub fn new(mesh: &TriMesh) -> Result<RayScene> {
        mesh.validate()?;
        let mesh =
            parry3d::shape::TriMesh::new(mesh.vertices.positions.clone(), mesh.faces.clone())
                .map_err(|e| Error::invalid("mesh", format!("cannot be ray cast: {e}")))?;
        Ok(RayScene { mesh })
    }

    /// The camera-frame depth of the first surface along the ray through `pixel`, if any.
    pub fn depth_at(&self, camera: &Camera, pixel: Vec2) -> Option<f32> {
        // A direction with camera z = 1, so the time of impact is the depth.
        let k = &camera.intrinsics;
        let pose = &camera.world_from_camera;
        let dir = pose.rotation * Vec3::new((pixel.x - k.cx) / k.fx, (pixel.y - k.cy) / k.fy, 1.0);
        let ray = Ray::new(pose.translation, dir);
        self.mesh.cast_local_ray(&ray, f32::MAX, true)
    }

    /// The depth image from `camera` (camera-frame z at pixel centres, 0 where the ray
    /// misses), computed row by row in parallel.
    pub fn depth(&self, camera: &Camera) -> Image<f32> {
        let k = camera.intrinsics;
        let pixels = crate::parallel::map_indices((k.width * k.height) as usize, |i| {
            let (x, y) = (i as u32 % k.width, i as u32 / k.width);
            self.depth_at(camera, Vec2::new(x as f32 + 0.5, y as f32 + 0.5))
                .unwrap_or(0.0)
        });
        Image {
            width: k.width,
            height: k.height,
            pixels,
        }
    }

    /// Whether `camera` sees each of `points` (on or near the surface): the ray from the
    /// camera centre to the point meets no surface more than `tolerance` (world units)
    /// before it. Points behind the camera are not seen.
    pub fn visible(&self, camera: &Camera, points: &[Vec3], tolerance: f32) -> Result<Vec<bool>> {
        check_cloud("points", points)?;
        let eye = camera.world_from_camera.translation;
        let forward = camera.world_from_camera.rotation.z_axis;
        Ok(crate::parallel::map_indices(points.len(), |i| {
            let to = points[i] - eye;
            let distance = to.length();
            if to.dot(forward) <= 0.0 || distance == 0.0 {
                return false;
            }
            let ray = Ray::new(eye, to / distance);
            self.mesh
                .cast_local_ray(&ray, distance - tolerance, true)
                .is_none()
        }))
    }
}
