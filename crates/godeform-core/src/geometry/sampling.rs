//! Point sampling: area-weighted sampling of a mesh surface, and farthest point sampling.

use glam::Vec3;

use crate::error::{Error, Result};
use crate::geometry::mesh::TriMesh;
use crate::rng::Rng;

/// Points sampled on a mesh surface.
#[derive(Clone, Debug, PartialEq)]
pub struct SurfaceSamples {
    /// Sample positions.
    pub positions: Vec<Vec3>,
    /// The geometric (face) normal at each sample, unit length.
    pub normals: Vec<Vec3>,
    /// The face each sample lies on.
    pub faces: Vec<u32>,
}

/// Samples `count` points uniformly by area on the surface of `mesh`: a face is picked
/// with probability proportional to its area, then a point uniformly inside it. The
/// result depends only on the mesh and `seed`. Zero-area faces are never picked; a mesh
/// whose total area is zero is an error.
pub fn sample_surface(mesh: &TriMesh, count: usize, seed: u64) -> Result<SurfaceSamples> {
    mesh.validate()?;
    let mut cumulative = Vec::with_capacity(mesh.faces.len());
    let mut total = 0.0f64;
    for f in 0..mesh.faces.len() {
        total += f64::from(mesh.face_area(f));
        cumulative.push(total);
    }
    if !(total > 0.0) {
        return Err(Error::invalid(
            "mesh",
            "has no faces of positive area to sample",
        ));
    }
    let mut rng = Rng::new(seed);
    let mut out = SurfaceSamples {
        positions: Vec::with_capacity(count),
        normals: Vec::with_capacity(count),
        faces: Vec::with_capacity(count),
    };
    for _ in 0..count {
        let target = rng.next_f64() * total;
        // First face whose cumulative area exceeds the target: never a zero-area face.
        let f = cumulative
            .partition_point(|&c| c <= target)
            .min(cumulative.len() - 1);
        let [a, b, c] = mesh.corners(f);
        // Uniform point in a triangle (Osada et al. 2002).
        let r1 = rng.next_f64().sqrt() as f32;
        let r2 = rng.next_f64() as f32;
        let p = a * (1.0 - r1) + b * (r1 * (1.0 - r2)) + c * (r1 * r2);
        out.positions.push(p);
        out.normals.push((b - a).cross(c - a).normalize_or_zero());
        out.faces.push(f as u32);
    }
    Ok(out)
}

/// Farthest point sampling: picks `count` indices of `points`, starting at `start`,
/// each next one the point farthest (Euclidean) from those already picked; ties go to
/// the lowest index. The indices are distinct even when points repeat. O(N * count).
pub fn farthest_point_sampling(points: &[Vec3], count: usize, start: usize) -> Result<Vec<u32>> {
    crate::error::check_cloud("points", points)?;
    if count > points.len() {
        return Err(Error::invalid(
            "count",
            format!("cannot pick {count} distinct points from {}", points.len()),
        ));
    }
    if start >= points.len() {
        return Err(Error::invalid(
            "start",
            format!("index {start} is out of range for {} points", points.len()),
        ));
    }
    let mut picked = Vec::with_capacity(count);
    if count == 0 {
        return Ok(picked);
    }
    let mut nearest = vec![f32::INFINITY; points.len()];
    let mut current = start;
    for _ in 0..count {
        crate::cancel::check()?;
        picked.push(current as u32);
        // Picked points sit below every distance so that they are never picked again,
        // even among duplicate points.
        nearest[current] = -1.0;
        let c = points[current];
        let mut best = (f32::NEG_INFINITY, 0usize);
        for (i, (p, d)) in points.iter().zip(nearest.iter_mut()).enumerate() {
            let dist = p.distance_squared(c);
            if dist < *d {
                *d = dist;
            }
            if *d > best.0 {
                best = (*d, i);
            }
        }
        current = best.1;
    }
    Ok(picked)
}
