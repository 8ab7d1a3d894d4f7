//! Pinhole cameras with OpenCV axes (x right, y down, z forward), extrinsics stored as
//! `world_from_camera` (the paper's E), and the view layouts of the paper: K template
//! views on the upper hemisphere around the object, and random target views.

use glam::{Mat3, Vec2, Vec3};

use crate::error::{Error, Result};
use crate::rng::Rng;

/// Pinhole intrinsics in pixels, for an image of `width x height` pixels. Pixel (0, 0)'s
/// centre is at (0.5, 0.5): `u = fx x / z + cx` with `cx = width / 2` for a centred
/// principal point.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Intrinsics {
    /// Focal length along x, pixels.
    pub fx: f32,
    /// Focal length along y, pixels.
    pub fy: f32,
    /// Principal point x, pixels.
    pub cx: f32,
    /// Principal point y, pixels.
    pub cy: f32,
    /// Image width, pixels.
    pub width: u32,
    /// Image height, pixels.
    pub height: u32,
}

impl Intrinsics {
    /// Square pixels, centred principal point and a vertical field of view in degrees.
    pub fn from_fov(fov_y_degrees: f32, width: u32, height: u32) -> Result<Intrinsics> {
        if !(fov_y_degrees > 0.0 && fov_y_degrees < 180.0) || width == 0 || height == 0 {
            return Err(Error::invalid(
                "intrinsics",
                format!(
                    "need 0 < fov < 180 degrees and a non-empty image, got {fov_y_degrees} and {width}x{height}"
                ),
            ));
        }
        let f = 0.5 * height as f32 / (0.5 * fov_y_degrees.to_radians()).tan();
        Ok(Intrinsics {
            fx: f,
            fy: f,
            cx: 0.5 * width as f32,
            cy: 0.5 * height as f32,
            width,
            height,
        })
    }

    /// The same camera for an image scaled to `width x height`.
    pub fn resized(&self, width: u32, height: u32) -> Intrinsics {
        let (sx, sy) = (
            width as f32 / self.width as f32,
            height as f32 / self.height as f32,
        );
        Intrinsics {
            fx: self.fx * sx,
            fy: self.fy * sy,
            cx: self.cx * sx,
            cy: self.cy * sy,
            width,
            height,
        }
    }
}

/// A rigid transform `p_world = rotation * p_camera + translation`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Pose {
    /// Columns are the camera's x (right), y (down) and z (forward) axes in the world.
    pub rotation: Mat3,
    /// The camera centre in the world.
    pub translation: Vec3,
}

impl Pose {
    /// The inverse transform.
    pub fn inverse(&self) -> Pose {
        let r = self.rotation.transpose();
        Pose {
            rotation: r,
            translation: -(r * self.translation),
        }
    }

    /// Applies the transform to a point.
    pub fn apply(&self, p: Vec3) -> Vec3 {
        self.rotation * p + self.translation
    }

    /// `self * other`.
    pub fn compose(&self, other: &Pose) -> Pose {
        Pose {
            rotation: self.rotation * other.rotation,
            translation: self.rotation * other.translation + self.translation,
        }
    }

    /// The 4x4 matrix, row-major.
    pub fn to_rows(&self) -> [[f32; 4]; 4] {
        let r = self.rotation;
        let t = self.translation;
        [
            [r.x_axis.x, r.y_axis.x, r.z_axis.x, t.x],
            [r.x_axis.y, r.y_axis.y, r.z_axis.y, t.y],
            [r.x_axis.z, r.y_axis.z, r.z_axis.z, t.z],
            [0.0, 0.0, 0.0, 1.0],
        ]
    }

    /// From a row-major 4x4 matrix whose top-left 3x3 is a rotation (orthonormal, det 1,
    /// within 1e-4) and whose last row is (0, 0, 0, 1).
    pub fn from_rows(m: &[[f32; 4]; 4]) -> Result<Pose> {
        let rotation = Mat3::from_cols(
            Vec3::new(m[0][0], m[1][0], m[2][0]),
            Vec3::new(m[0][1], m[1][1], m[2][1]),
            Vec3::new(m[0][2], m[1][2], m[2][2]),
        );
        let orthonormal = (rotation.transpose() * rotation - Mat3::IDENTITY)
            .abs()
            .to_cols_array()
            .iter()
            .all(|&e| e < 1e-4);
        if !orthonormal
            || (rotation.determinant() - 1.0).abs() > 1e-4
            || m[3] != [0.0, 0.0, 0.0, 1.0]
        {
            return Err(Error::invalid(
                "world_from_camera",
                "is not a rigid transform (rotation and translation)",
            ));
        }
        Ok(Pose {
            rotation,
            translation: Vec3::new(m[0][3], m[1][3], m[2][3]),
        })
    }
}

/// A pinhole camera: intrinsics and the `world_from_camera` pose.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Camera {
    /// Intrinsics.
    pub intrinsics: Intrinsics,
    /// Camera-to-world transform (OpenCV camera axes).
    pub world_from_camera: Pose,
}

/// A point projected into an image.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Projection {
    /// Pixel coordinates (u right, v down), continuous.
    pub pixel: Vec2,
    /// Depth: the camera-frame z, in world units.
    pub depth: f32,
}

impl Camera {
    /// A camera at `eye` looking at `target`, with `up` (world) pointing up in the image.
    pub fn look_at(eye: Vec3, target: Vec3, up: Vec3, intrinsics: Intrinsics) -> Result<Camera> {
        let forward = (target - eye).normalize_or_zero();
        let right = forward.cross(up).normalize_or_zero();
        if forward == Vec3::ZERO || right == Vec3::ZERO {
            return Err(Error::invalid(
                "look_at",
                "eye equals target, or the view direction is parallel to up",
            ));
        }
        let down = forward.cross(right);
        Ok(Camera {
            intrinsics,
            world_from_camera: Pose {
                rotation: Mat3::from_cols(right, down, forward),
                translation: eye,
            },
        })
    }

    /// The world-to-camera transform.
    pub fn camera_from_world(&self) -> Pose {
        self.world_from_camera.inverse()
    }

    /// The world point seen at `pixel` (continuous, pixel centres at `i + 0.5`) at
    /// camera-frame depth `depth`: the inverse of [`Camera::project`].
    pub fn unproject(&self, pixel: Vec2, depth: f32) -> Vec3 {
        let k = &self.intrinsics;
        self.world_from_camera.apply(Vec3::new(
            (pixel.x - k.cx) / k.fx * depth,
            (pixel.y - k.cy) / k.fy * depth,
            depth,
        ))
    }

    /// Projects a world point; `None` when it is not in front of the camera (z <= 1e-6).
    pub fn project(&self, p: Vec3) -> Option<Projection> {
        project_camera(&self.intrinsics, self.camera_from_world().apply(p))
    }
}

/// Projects a point given in camera coordinates.
pub fn project_camera(k: &Intrinsics, p: Vec3) -> Option<Projection> {
    (p.z > 1e-6).then(|| Projection {
        pixel: Vec2::new(k.fx * p.x / p.z + k.cx, k.fy * p.y / p.z + k.cy),
        depth: p.z,
    })
}

/// A camera at `radius` from the origin, at `elevation` above the horizontal plane and
/// `azimuth` around the y (up) axis, both in degrees, looking at the origin.
pub fn orbit_camera(
    azimuth_degrees: f32,
    elevation_degrees: f32,
    radius: f32,
    intrinsics: Intrinsics,
) -> Result<Camera> {
    let (az, el) = (azimuth_degrees.to_radians(), elevation_degrees.to_radians());
    let eye = radius * Vec3::new(el.cos() * az.sin(), el.sin(), el.cos() * az.cos());
    Camera::look_at(eye, Vec3::ZERO, Vec3::Y, intrinsics)
}

/// The template rig's vertical field of view (degrees): the dataset's default, the
/// rig the network's template views are rendered on.
pub const TEMPLATE_FOV_DEGREES: f32 = 40.0;
/// The template rig's camera distance from the origin (world units).
pub const TEMPLATE_DISTANCE: f32 = 2.0;

/// The template rig: [`template_views`] at [`TEMPLATE_DISTANCE`] with
/// [`TEMPLATE_FOV_DEGREES`] on square `size` x `size` images.
pub fn template_rig(k: usize, size: u32) -> Result<Vec<Camera>> {
    template_views(
        k,
        TEMPLATE_DISTANCE,
        Intrinsics::from_fov(TEMPLATE_FOV_DEGREES, size, size)?,
    )
}

/// The fixed layout of `k` template views on the upper hemisphere: two rings of
/// `k / 2` cameras (elevations 15 and 45 degrees, the upper ring turned by half a step;
/// one ring at 30 degrees when `k` is odd or below 4), at distance `radius`.
pub fn template_views(k: usize, radius: f32, intrinsics: Intrinsics) -> Result<Vec<Camera>> {
    if k == 0 {
        return Err(Error::invalid("template views", "need at least one view"));
    }
    let rings: Vec<(usize, f32, f32)> = if k < 4 || k % 2 == 1 {
        vec![(k, 30.0, 0.0)]
    } else {
        vec![(k / 2, 15.0, 0.0), (k / 2, 45.0, 0.5)]
    };
    let mut views = Vec::with_capacity(k);
    for (count, elevation, turn) in rings {
        for i in 0..count {
            let azimuth = (i as f32 + turn) * 360.0 / count as f32;
            views.push(orbit_camera(azimuth, elevation, radius, intrinsics)?);
        }
    }
    Ok(views)
}

/// A random target view on the upper hemisphere: azimuth uniform, elevation uniform in
/// `[5, 60]` degrees, distance uniform in `radius * [0.9, 1.1]`.
pub fn random_view(rng: &mut Rng, radius: f32, intrinsics: Intrinsics) -> Result<Camera> {
    let azimuth = rng.next_f64() as f32 * 360.0;
    let elevation = 5.0 + rng.next_f64() as f32 * 55.0;
    let r = radius * (0.9 + 0.2 * rng.next_f64() as f32);
    orbit_camera(azimuth, elevation, r, intrinsics)
}
