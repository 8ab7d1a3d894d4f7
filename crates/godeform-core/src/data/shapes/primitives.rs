//! Mesh primitives and the builder that assembles labelled parts.

use glam::{Mat3, Vec3};

use crate::geometry::mesh::TriMesh;

/// Builds a mesh part by part; each added primitive is labelled with a part name.
#[derive(Clone, Debug, Default)]
pub struct ShapeBuilder {
    positions: Vec<Vec3>,
    faces: Vec<[u32; 3]>,
    face_parts: Vec<u32>,
    parts: Vec<String>,
}

impl ShapeBuilder {
    /// An empty builder.
    pub fn new() -> ShapeBuilder {
        ShapeBuilder::default()
    }

    fn part(&mut self, name: &str) -> u32 {
        match self.parts.iter().position(|p| p == name) {
            Some(i) => i as u32,
            None => {
                self.parts.push(name.to_owned());
                self.parts.len() as u32 - 1
            }
        }
    }

    /// Adds vertices and faces (indices local to `vertices`) as part `name`.
    pub fn add(&mut self, name: &str, vertices: &[Vec3], faces: &[[u32; 3]]) -> &mut Self {
        let label = self.part(name);
        let base = self.positions.len() as u32;
        self.positions.extend_from_slice(vertices);
        self.faces.extend(faces.iter().map(|f| f.map(|i| i + base)));
        self.face_parts
            .extend(std::iter::repeat_n(label, faces.len()));
        self
    }

    /// An axis-aligned box with centre `c` and full size `s`.
    pub fn cuboid(&mut self, name: &str, c: Vec3, s: Vec3) -> &mut Self {
        self.oriented_box(name, c, s, Mat3::IDENTITY)
    }

    /// Four square legs of side `side` standing on the floor (y = 0) to `height`, their
    /// axes at (±x, ±z).
    pub fn corner_legs(&mut self, x: f32, z: f32, height: f32, side: f32) -> &mut Self {
        for (sx, sz) in [(-1.0, -1.0), (1.0, -1.0), (-1.0, 1.0), (1.0, 1.0)] {
            self.cuboid(
                "leg",
                Vec3::new(sx * x, height / 2.0, sz * z),
                Vec3::new(side, height, side),
            );
        }
        self
    }

    /// A box with centre `c`, full size `s` along its local axes, rotated by `r`.
    pub fn oriented_box(&mut self, name: &str, c: Vec3, s: Vec3, r: Mat3) -> &mut Self {
        let h = s * 0.5;
        let v: Vec<Vec3> = (0..8)
            .map(|i| {
                let corner = Vec3::new(
                    if i & 1 == 0 { -h.x } else { h.x },
                    if i & 2 == 0 { -h.y } else { h.y },
                    if i & 4 == 0 { -h.z } else { h.z },
                );
                c + r * corner
            })
            .collect();
        const F: [[u32; 3]; 12] = [
            [0, 2, 1],
            [1, 2, 3],
            [4, 5, 6],
            [5, 7, 6],
            [0, 1, 4],
            [1, 5, 4],
            [2, 6, 3],
            [3, 6, 7],
            [0, 4, 2],
            [2, 4, 6],
            [1, 3, 5],
            [3, 7, 5],
        ];
        self.add(name, &v, &F)
    }

    /// A surface of revolution about the vertical axis through `base`: `profile` lists
    /// (radius, height) from bottom to top; zero radii close the ends.
    pub fn lathe(
        &mut self,
        name: &str,
        base: Vec3,
        profile: &[(f32, f32)],
        segments: usize,
    ) -> &mut Self {
        let mut v = Vec::new();
        for &(r, y) in profile {
            for j in 0..segments {
                let a = std::f32::consts::TAU * j as f32 / segments as f32;
                v.push(base + Vec3::new(r * a.cos(), y, r * a.sin()));
            }
        }
        let mut f = Vec::new();
        let s = segments as u32;
        for i in 0..profile.len().saturating_sub(1) as u32 {
            for j in 0..s {
                let (a, b) = (i * s + j, i * s + (j + 1) % s);
                let (c, d) = (a + s, b + s);
                f.push([a, c, b]);
                f.push([b, c, d]);
            }
        }
        self.add(name, &v, &f)
    }

    /// A closed vertical cylinder (or frustum) standing on `base`.
    pub fn cylinder(
        &mut self,
        name: &str,
        base: Vec3,
        r_bottom: f32,
        r_top: f32,
        height: f32,
        segments: usize,
    ) -> &mut Self {
        self.lathe(
            name,
            base,
            &[(0.0, 0.0), (r_bottom, 0.0), (r_top, height), (0.0, height)],
            segments,
        )
    }

    /// A closed cylinder of radius `r` from `a` to `b` (any direction).
    pub fn rod(&mut self, name: &str, a: Vec3, b: Vec3, r: f32, segments: usize) -> &mut Self {
        let axis = b - a;
        let len = axis.length().max(1e-6);
        let y = axis / len;
        let helper = if y.x.abs() < 0.9 { Vec3::X } else { Vec3::Z };
        let x = y.cross(helper).normalize();
        let z = x.cross(y);
        let mut part = ShapeBuilder::new();
        part.cylinder(name, Vec3::ZERO, r, r, len, segments);
        let rot = Mat3::from_cols(x, y, z);
        let v: Vec<Vec3> = part.positions.iter().map(|&p| a + rot * p).collect();
        self.add(name, &v, &part.faces)
    }

    /// An ellipsoid with centre `c` and semi-axes `r`.
    pub fn ellipsoid(
        &mut self,
        name: &str,
        c: Vec3,
        r: Vec3,
        rings: usize,
        segments: usize,
    ) -> &mut Self {
        let profile: Vec<(f32, f32)> = (0..=rings)
            .map(|i| {
                let t = std::f32::consts::PI * i as f32 / rings as f32;
                (t.sin(), -t.cos())
            })
            .collect();
        let mut part = ShapeBuilder::new();
        part.lathe(name, Vec3::ZERO, &profile, segments);
        let v: Vec<Vec3> = part.positions.iter().map(|&p| c + p * r).collect();
        self.add(name, &v, &part.faces)
    }

    /// A tube of radius `r` along the polyline `path` (open ends).
    pub fn tube(&mut self, name: &str, path: &[Vec3], r: f32, segments: usize) -> &mut Self {
        for w in path.windows(2) {
            self.rod(name, w[0], w[1], r, segments);
        }
        // Balls at the joints hide the seams between segments.
        for &p in &path[1..path.len().saturating_sub(1)] {
            self.ellipsoid(name, p, Vec3::splat(r), 6, segments);
        }
        self
    }

    /// The mesh and labels.
    pub fn finish(self) -> (TriMesh, Vec<u32>, Vec<String>) {
        (
            TriMesh::new(self.positions, self.faces),
            self.face_parts,
            self.parts,
        )
    }
}

/// An arc of `n + 1` points of radius `radius` around `centre` in the plane spanned by
/// `u` and `v`, from angle `from` to `to` (radians).
pub fn arc(centre: Vec3, u: Vec3, v: Vec3, radius: f32, from: f32, to: f32, n: usize) -> Vec<Vec3> {
    (0..=n)
        .map(|i| {
            let a = from + (to - from) * i as f32 / n as f32;
            centre + radius * (a.cos() * u + a.sin() * v)
        })
        .collect()
}
