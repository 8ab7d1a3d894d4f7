//! The hand's surface as points: every collision geom sampled about `spacing` apart
//! (for penetration tests against an object), and among them the contact candidates on
//! the finger pads and the palm (for the grasp's contact energy).
//!
//! Which side of a link is its pad follows from its flexion joint: a hinge whose range
//! leans to one side (midpoint at least [`FLEXION_MIN`] from zero; abduction joints are
//! centred) turns the link's far end toward `sign(midpoint) * axis x length`, `length`
//! being the direction from the joint to the link's collision geoms. The palm is the
//! nearest common ancestor of the flexing links; its pad faces where they face at rest.

use glam::{DQuat, DVec3, Vec3};

use super::{Hand, JointKind, Shape};
use crate::error::{Error, Result};
use crate::geometry::mesh::TriMesh;

/// The smallest |range midpoint| of a flexion joint, radians.
pub const FLEXION_MIN: f64 = 0.2;
/// The smallest cosine between a candidate's normal and its link's pad direction (60
/// degrees).
pub const PAD_COSINE: f64 = 0.5;

/// A point of the hand's surface, fixed to a body.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SurfacePoint {
    /// The body it moves with.
    pub body: usize,
    /// The geom it lies on.
    pub geom: usize,
    /// Its position in the body's frame, metres.
    pub local: DVec3,
    /// The outward unit normal there, in the body's frame.
    pub normal: DVec3,
}

impl Hand {
    /// Points on every collision geom, about `spacing` metres apart (at least one per
    /// geom), with outward normals.
    pub fn surface_points(&self, spacing: f64) -> Result<Vec<SurfacePoint>> {
        if !(spacing > 0.0 && spacing.is_finite()) {
            return Err(Error::invalid(
                "spacing",
                format!("must be a positive length, got {spacing}"),
            ));
        }
        let planned: f64 = self
            .geoms
            .iter()
            .filter(|g| g.collides)
            .map(|g| planned_points(&g.shape, spacing))
            .sum();
        if planned > MAX_SURFACE_POINTS as f64 {
            return Err(Error::invalid(
                "spacing",
                format!(
                    "{spacing} m would put {planned:.3e} points on the hand's collision geoms, over the {MAX_SURFACE_POINTS} allowed (a hand this large needs a coarser spacing)"
                ),
            ));
        }
        let mut out = Vec::new();
        for (g, geom) in self.geoms.iter().enumerate().filter(|(_, g)| g.collides) {
            for (p, n) in shape_points(&geom.shape, spacing)? {
                out.push(SurfacePoint {
                    body: geom.body,
                    geom: g,
                    local: geom.pos + geom.quat * p,
                    normal: (geom.quat * n).normalize(),
                });
            }
        }
        if out.is_empty() {
            return Err(Error::invalid("hand", "has no collision geoms"));
        }
        Ok(out)
    }

    /// The surface points (see [`Hand::surface_points`]) on the finger pads and the
    /// palm: those whose normal is within 60 degrees of their link's pad direction.
    pub fn contact_candidates(&self, spacing: f64) -> Result<Vec<SurfacePoint>> {
        let pads = self.pad_directions();
        let points = self.surface_points(spacing)?;
        let kept: Vec<SurfacePoint> = points
            .into_iter()
            .filter(|p| pads[p.body].is_some_and(|d| p.normal.dot(d) >= PAD_COSINE))
            .collect();
        if kept.is_empty() {
            return Err(Error::invalid(
                "hand",
                "has no finger pads: no link with a flexion joint has collision geoms",
            ));
        }
        Ok(kept)
    }

    /// Each body's pad direction in its own frame: flexing links and the palm; `None`
    /// for the others.
    pub fn pad_directions(&self) -> Vec<Option<DVec3>> {
        let mut pads: Vec<Option<DVec3>> = vec![None; self.bodies.len()];
        for (b, body) in self.bodies.iter().enumerate() {
            let Some(j) = body.joints.clone().rev().find(|&j| {
                let joint = &self.joints[j];
                joint.kind == JointKind::Hinge
                    && joint
                        .range
                        .is_some_and(|(lo, hi)| (0.5 * (lo + hi)).abs() >= FLEXION_MIN)
            }) else {
                continue;
            };
            let joint = &self.joints[j];
            let centres: Vec<DVec3> = self
                .geoms
                .iter()
                .filter(|g| g.collides && g.body == b)
                .map(|g| g.pos)
                .collect();
            if centres.is_empty() {
                continue;
            }
            let length = centres.iter().sum::<DVec3>() / centres.len() as f64 - joint.pos;
            let (lo, hi) = joint.range.unwrap_or_default();
            let sign = (lo + hi).signum();
            pads[b] = (sign * joint.axis.cross(length)).try_normalize();
        }
        if let Some(palm) = self.common_ancestor(&pads) {
            // At rest every frame's rotation relative to the palm is its bodies' own
            // rotations chained.
            let rest = self.rest_rotations();
            let toward: DVec3 = pads
                .iter()
                .enumerate()
                .filter_map(|(b, d)| d.map(|d| rest[palm].inverse() * (rest[b] * d)))
                .sum();
            pads[palm] = toward.try_normalize();
        }
        pads
    }

    /// The nearest common ancestor of the bodies with a pad.
    fn common_ancestor(&self, pads: &[Option<DVec3>]) -> Option<usize> {
        let chain = |mut b: usize| {
            let mut up = vec![b];
            while let Some(p) = self.bodies[b].parent {
                up.push(p);
                b = p;
            }
            up.reverse();
            up
        };
        let mut common: Option<Vec<usize>> = None;
        for (b, _) in pads.iter().enumerate().filter(|(_, d)| d.is_some()) {
            let c = chain(b);
            common = Some(match common {
                None => c,
                Some(prev) => prev
                    .iter()
                    .zip(&c)
                    .take_while(|(x, y)| x == y)
                    .map(|(x, _)| *x)
                    .collect(),
            });
        }
        common.and_then(|c| c.last().copied())
    }

    /// Every body's rotation in the hand frame with every joint at its reference.
    fn rest_rotations(&self) -> Vec<DQuat> {
        let mut out: Vec<DQuat> = Vec::with_capacity(self.bodies.len());
        for b in &self.bodies {
            let parent = b.parent.map_or(DQuat::IDENTITY, |p| out[p]);
            out.push((parent * b.quat).normalize());
        }
        out
    }
}

/// The most surface points a hand may be sampled with.
pub const MAX_SURFACE_POINTS: usize = 2_000_000;

/// How many points [`shape_points`] puts on `shape` at spacing `s` (in floating point,
/// so that a hostile size cannot overflow it).
fn planned_points(shape: &Shape, s: f64) -> f64 {
    use std::f64::consts::PI;
    let count = |area: f64| (area / (s * s)).ceil().max(1.0);
    let cells = |length: f64| (length / s).ceil().max(1.0);
    match shape {
        Shape::Sphere { radius } => count(4.0 * PI * radius * radius),
        Shape::Capsule { radius, half } => {
            cells(2.0 * PI * radius) * cells(2.0 * half) + count(4.0 * PI * radius * radius)
        }
        Shape::Cylinder { radius, half } => {
            cells(2.0 * PI * radius) * cells(2.0 * half) + 2.0 * count(PI * radius * radius)
        }
        Shape::Box { half } => (0..3)
            .map(|a| 2.0 * cells(2.0 * half[(a + 1) % 3]) * cells(2.0 * half[(a + 2) % 3]))
            .sum(),
        Shape::Ellipsoid { radii } => {
            let r = radii.max_element();
            count(4.0 * PI * r * r)
        }
        Shape::Mesh { vertices, faces } => {
            let area: f64 = faces
                .iter()
                .map(|f| {
                    let [a, b, c] =
                        f.map(|i| vertices.get(i as usize).copied().unwrap_or_default());
                    0.5 * (b - a).cross(c - a).length()
                })
                .sum();
            count(area)
        }
    }
}

/// Points and outward normals on `shape`, in the geom's frame, about `s` apart.
fn shape_points(shape: &Shape, s: f64) -> Result<Vec<(DVec3, DVec3)>> {
    use std::f64::consts::PI;
    let count = |area: f64| ((area / (s * s)).ceil() as usize).max(1);
    let mut out = Vec::new();
    match shape {
        Shape::Sphere { radius } => {
            for d in sphere(count(4.0 * PI * radius * radius)) {
                out.push((d * *radius, d));
            }
        }
        Shape::Capsule { radius, half } => {
            side(*radius, *half, s, &mut out);
            for d in sphere(count(4.0 * PI * radius * radius)) {
                let end = if d.z >= 0.0 { *half } else { -*half };
                out.push((d * *radius + DVec3::Z * end, d));
            }
        }
        Shape::Cylinder { radius, half } => {
            side(*radius, *half, s, &mut out);
            for end in [-1.0, 1.0] {
                for (x, y) in disc(count(PI * radius * radius)) {
                    out.push((
                        DVec3::new(x * radius, y * radius, end * half),
                        DVec3::Z * end,
                    ));
                }
            }
        }
        Shape::Box { half } => {
            for axis in 0..3 {
                let (u, v) = ((axis + 1) % 3, (axis + 2) % 3);
                let (nu, nv) = (cells(2.0 * half[u], s), cells(2.0 * half[v], s));
                for sign in [-1.0, 1.0] {
                    for i in 0..nu {
                        for j in 0..nv {
                            let mut p = DVec3::ZERO;
                            p[axis] = sign * half[axis];
                            p[u] = half[u] * (2.0 * (i as f64 + 0.5) / nu as f64 - 1.0);
                            p[v] = half[v] * (2.0 * (j as f64 + 0.5) / nv as f64 - 1.0);
                            let mut n = DVec3::ZERO;
                            n[axis] = sign;
                            out.push((p, n));
                        }
                    }
                }
            }
        }
        Shape::Ellipsoid { radii } => {
            let r = radii.max_element();
            for d in sphere(count(4.0 * PI * r * r)) {
                let p = d * *radii;
                out.push((p, (p / (*radii * *radii)).normalize()));
            }
        }
        Shape::Mesh { vertices, faces } => {
            let mesh = TriMesh::new(
                vertices.iter().map(|v| v.as_vec3()).collect::<Vec<Vec3>>(),
                faces.clone(),
            );
            let area: f64 = (0..mesh.faces.len())
                .map(|f| f64::from(mesh.face_area(f)))
                .sum();
            let samples = crate::geometry::sampling::sample_surface(&mesh, count(area), 0)?;
            for (p, n) in samples.positions.iter().zip(&samples.normals) {
                out.push((p.as_dvec3(), n.as_dvec3()));
            }
        }
    }
    Ok(out)
}

/// Cells of about `s` along a length (at least one).
fn cells(length: f64, s: f64) -> usize {
    ((length / s).ceil() as usize).max(1)
}

/// The side of a z-axis cylinder of `radius` and half-length `half`, in rings.
fn side(radius: f64, half: f64, s: f64, out: &mut Vec<(DVec3, DVec3)>) {
    let around = cells(2.0 * std::f64::consts::PI * radius, s);
    let rings = cells(2.0 * half, s);
    for i in 0..rings {
        let z = half * (2.0 * (i as f64 + 0.5) / rings as f64 - 1.0);
        for k in 0..around {
            let a = 2.0 * std::f64::consts::PI * k as f64 / around as f64;
            let n = DVec3::new(a.cos(), a.sin(), 0.0);
            out.push((n * radius + DVec3::Z * z, n));
        }
    }
}

/// `n` nearly even directions (a Fibonacci sphere).
fn sphere(n: usize) -> impl Iterator<Item = DVec3> {
    let golden = std::f64::consts::PI * (3.0 - 5f64.sqrt());
    (0..n).map(move |i| {
        let z = 1.0 - 2.0 * (i as f64 + 0.5) / n as f64;
        let r = (1.0 - z * z).max(0.0).sqrt();
        let a = golden * i as f64;
        DVec3::new(r * a.cos(), r * a.sin(), z)
    })
}

/// `n` nearly even points of the unit disc (a sunflower).
fn disc(n: usize) -> impl Iterator<Item = (f64, f64)> {
    let golden = std::f64::consts::PI * (3.0 - 5f64.sqrt());
    (0..n).map(move |i| {
        let r = ((i as f64 + 0.5) / n as f64).sqrt();
        let a = golden * i as f64;
        (r * a.cos(), r * a.sin())
    })
}
