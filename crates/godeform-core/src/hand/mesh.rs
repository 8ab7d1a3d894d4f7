//! The posed hand as one triangle mesh: every geom's shape (primitives tessellated,
//! mesh assets as they are) moved to its place at a configuration, for viewing and for
//! writing beside the object.

use glam::{DVec3, Vec3};

use super::{Hand, Kinematics, Shape};
use crate::geometry::mesh::TriMesh;

/// Segments around a tessellated circle.
const AROUND: usize = 16;
/// Rings from pole to pole of a tessellated sphere.
const RINGS: usize = 8;

/// Vertices and faces of a shape in its geom's frame.
fn tessellate(shape: &Shape) -> (Vec<DVec3>, Vec<[u32; 3]>) {
    match shape {
        Shape::Sphere { radius } => lathe(&sphere_profile(*radius, 0.0, 0.0)),
        Shape::Capsule { radius, half } => lathe(&sphere_profile(*radius, *half, -*half)),
        Shape::Cylinder { radius, half } => lathe(&[
            (0.0, -half),
            (*radius, -half),
            (*radius, *half),
            (0.0, *half),
        ]),
        Shape::Ellipsoid { radii } => {
            let (v, f) = lathe(&sphere_profile(1.0, 0.0, 0.0));
            (v.into_iter().map(|p| p * *radii).collect(), f)
        }
        Shape::Box { half } => {
            let corner = |i: usize| {
                DVec3::new(
                    if i & 1 == 0 { -half.x } else { half.x },
                    if i & 2 == 0 { -half.y } else { half.y },
                    if i & 4 == 0 { -half.z } else { half.z },
                )
            };
            let faces = vec![
                [0, 2, 3],
                [0, 3, 1],
                [4, 5, 7],
                [4, 7, 6],
                [0, 1, 5],
                [0, 5, 4],
                [2, 6, 7],
                [2, 7, 3],
                [0, 4, 6],
                [0, 6, 2],
                [1, 3, 7],
                [1, 7, 5],
            ];
            ((0..8).map(corner).collect(), faces)
        }
        Shape::Mesh { vertices, faces } => (vertices.clone(), faces.clone()),
    }
}

/// The profile `(radius, z)` of a sphere of `radius` whose upper half is lifted to `top`
/// and lower half dropped to `bottom` (a capsule; a sphere when both are 0), pole to pole.
fn sphere_profile(radius: f64, top: f64, bottom: f64) -> Vec<(f64, f64)> {
    (0..=RINGS)
        .map(|i| {
            let a = std::f64::consts::PI * i as f64 / RINGS as f64;
            let z = -radius * a.cos();
            let shift = if i * 2 < RINGS {
                bottom
            } else if i * 2 > RINGS {
                top
            } else {
                0.0
            };
            (radius * a.sin(), z + shift)
        })
        .collect()
}

/// The surface of revolution about z of a profile `(radius, z)` from bottom to top whose
/// ends lie on the axis; outward-facing triangles.
fn lathe(profile: &[(f64, f64)]) -> (Vec<DVec3>, Vec<[u32; 3]>) {
    let mut vertices = Vec::new();
    for &(r, z) in profile {
        for k in 0..AROUND {
            let a = std::f64::consts::TAU * k as f64 / AROUND as f64;
            vertices.push(DVec3::new(r * a.cos(), r * a.sin(), z));
        }
    }
    let at = |ring: usize, k: usize| (ring * AROUND + k % AROUND) as u32;
    let mut faces = Vec::new();
    for ring in 0..profile.len() - 1 {
        for k in 0..AROUND {
            let (a, b, c, d) = (
                at(ring, k),
                at(ring, k + 1),
                at(ring + 1, k + 1),
                at(ring + 1, k),
            );
            faces.push([a, b, c]);
            faces.push([a, c, d]);
        }
    }
    (vertices, faces)
}

impl Hand {
    /// The hand at `k` as one mesh in the object frame, each length multiplied by
    /// `scale`: its visual geoms when it has any (MJCF `contype` and `conaffinity` 0),
    /// else its collision geoms.
    pub fn posed_mesh(&self, k: &Kinematics, scale: f64) -> TriMesh {
        let visual = self.geoms.iter().any(|g| !g.collides);
        let mut vertices: Vec<Vec3> = Vec::new();
        let mut faces: Vec<[u32; 3]> = Vec::new();
        for g in self.geoms.iter().filter(|g| g.collides != visual) {
            let (v, f) = tessellate(&g.shape);
            let base = vertices.len() as u32;
            let frame = k.bodies[g.body];
            vertices.extend(
                v.iter()
                    .map(|p| (frame.apply(g.pos + g.quat * *p) * scale).as_vec3()),
            );
            faces.extend(f.iter().map(|t| t.map(|i| i + base)));
        }
        TriMesh::new(vertices, faces)
    }
}
