//! A deformation of points carried to a mesh: the template's surface moved so that it
//! passes through the deformed points, as rigidly as possible everywhere else.
//!
//! [`BoundMesh::bind`] prepares a template mesh once: coincident vertices welded, edges
//! longer than [`MeshDeformOptions::max_edge`] times the points' spacing split (so that a coarse mesh, a box of 8 vertices, can
//! bend where the points do), and each template point tied to the spot of the surface
//! nearest it (a face and barycentric weights `b`). [`BoundMesh::deform`] then minimises,
//! over the vertex positions `X`,
//!
//! `E(X) = sum_k |b_k . X - p'_k|^2 + rigidity sum_i sum_j |(x_i - x_j) - R_i (v_i - v_j)|^2
//!        + anchor sum_i |x_i - a_i|^2`
//!
//! with `p'_k` the deformed points, the ARAP term of [`crate::geometry::arap`] on the mesh's
//! edges with uniform weights (cotangent weights turn negative on the obtuse slivers that
//! splitting and real meshes have, and make the system indefinite), and a weak pull
//! towards `a_i`, each vertex moved by the rigid motion that best maps its nearest points
//! onto their images, which carries parts that no point touches along with their
//! neighbours (and is the iteration's start). It is solved by the local-global
//! iteration of Sorkine and Alexa (2007): the rotations `R_i` for fixed `X`
//! ([`fit_rotation`]), then `X` for fixed rotations, a sparse symmetric positive definite
//! system solved by preconditioned conjugate gradients, warm-started, to a relative
//! residual of 1e-6. Each exactly solved step lowers E; the loop stops when one lowers it
//! by less than [`MeshDeformOptions::tolerance`] of itself.

use std::collections::HashMap;

use glam::{DMat3, DVec3, Vec3};
use parry3d::query::PointQueryWithLocation;

use crate::error::{Error, Result, check_cloud};
use crate::geometry::arap::fit_rotation;
use crate::geometry::frame::Aabb;
use crate::geometry::graph::Graph;
use crate::geometry::mesh::TriMesh;

/// How a mesh is bound and deformed.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MeshDeformOptions {
    /// The longest edge kept, as a multiple of the points' spacing `sqrt(area / N)`:
    /// longer edges are split at their midpoints.
    pub max_edge: f32,
    /// Splitting stops before the mesh would exceed this many faces.
    pub max_faces: usize,
    /// Weight of the ARAP term against the points' term.
    pub rigidity: f64,
    /// Weight of the pull towards each vertex's local rigid fit of its nearest points.
    pub anchor: f64,
    /// Local-global iterations at most.
    pub iterations: usize,
    /// The iteration stops when an iteration lowered E by less than this fraction of it.
    pub tolerance: f64,
    /// Template points farther from the mesh than this fraction of its diagonal are
    /// off it; more than a tenth of them off it is an error (the mesh is not the
    /// points' surface).
    pub max_offset: f32,
}

impl Default for MeshDeformOptions {
    fn default() -> Self {
        MeshDeformOptions {
            max_edge: 1.5,
            max_faces: 200_000,
            rigidity: 0.1,
            anchor: 1e-3,
            iterations: 30,
            tolerance: 1e-3,
            max_offset: 0.02,
        }
    }
}

/// The spot of the surface a template point is tied to: three vertices and their
/// barycentric weights (non-negative, summing to 1).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Binding {
    /// Vertex indices of the face.
    pub vertices: [u32; 3],
    /// Barycentric weights.
    pub weights: [f64; 3],
}

/// A template mesh prepared for deformation by its points.
#[derive(Clone, Debug)]
pub struct BoundMesh {
    /// The welded, split mesh at rest.
    mesh: TriMesh,
    /// For each face of `mesh`, the face of the input mesh it lies in.
    parents: Vec<u32>,
    /// The ARAP graph: the mesh's edges, weight 1 each way.
    graph: Graph,
    /// One binding per template point.
    bindings: Vec<Binding>,
    /// The template points.
    points: Vec<Vec3>,
    /// For each vertex, its nearest template points.
    nearest: Vec<Vec<u32>>,
    options: MeshDeformOptions,
}

/// Template points whose motion each vertex starts from.
const NEAREST: usize = 8;

/// The result of [`BoundMesh::deform`].
#[derive(Clone, Debug, PartialEq)]
pub struct DeformedMesh {
    /// The deformed mesh: the bound mesh's faces, its vertices moved.
    pub mesh: TriMesh,
    /// The energy `E` at the result.
    pub energy: f64,
    /// Local-global iterations run.
    pub iterations: usize,
}

impl BoundMesh {
    /// Binds `mesh` to `points`, the template points that will be deformed (on or near
    /// its surface, in its frame).
    pub fn bind(mesh: &TriMesh, points: &[Vec3], options: MeshDeformOptions) -> Result<BoundMesh> {
        mesh.validate()?;
        check_cloud("template points", points)?;
        if points.is_empty() {
            return Err(Error::invalid("template points", "are empty"));
        }
        let (positions, faces, parents) = weld(mesh);
        if faces.is_empty() {
            return Err(Error::invalid("mesh", "has no face of positive area"));
        }
        let welded = TriMesh::new(positions, faces);
        let spacing = (welded.area() / points.len() as f64).sqrt() as f32;
        let (mesh, parents) = split_long_edges(
            welded,
            parents,
            options.max_edge * spacing,
            options.max_faces,
        );
        let diagonal = Aabb::of(mesh.positions())?.diagonal();
        let bindings = bind_points(&mesh, points, options.max_offset * diagonal)?;
        let nearest = nearest_points(mesh.positions(), points)?;
        let graph = edge_graph(&mesh);
        Ok(BoundMesh {
            mesh,
            parents,
            graph,
            bindings,
            points: points.to_vec(),
            nearest,
            options,
        })
    }

    /// The mesh at rest (welded and split), whose vertices [`BoundMesh::deform`] moves.
    pub fn mesh(&self) -> &TriMesh {
        &self.mesh
    }

    /// For each face of [`BoundMesh::mesh`], the face of the input mesh it came from (to
    /// carry per-face attributes such as part labels).
    pub fn parents(&self) -> &[u32] {
        &self.parents
    }

    /// Each template point's spot on the surface.
    pub fn bindings(&self) -> &[Binding] {
        &self.bindings
    }

    /// The mesh moved to follow `deformed`, the images of the bound points
    /// (`deformed[k]` that of point `k`).
    pub fn deform(&self, deformed: &[Vec3]) -> Result<DeformedMesh> {
        check_cloud("deformed points", deformed)?;
        if deformed.len() != self.points.len() {
            return Err(Error::invalid(
                "deformed points",
                format!(
                    "has {} points, the mesh was bound to {}",
                    deformed.len(),
                    self.points.len()
                ),
            ));
        }
        let rest: Vec<DVec3> = self.mesh.positions().iter().map(|p| p.as_dvec3()).collect();
        let targets: Vec<DVec3> = deformed.iter().map(|p| p.as_dvec3()).collect();
        let anchors = self.anchors(&targets);
        let system = System {
            graph: &self.graph,
            bindings: &self.bindings,
            rigidity: self.options.rigidity,
            anchor: self.options.anchor,
        };
        let diagonal = system.diagonal(rest.len());
        let mut x = anchors.clone();
        let mut rotations = self.rotations(&rest, &x);
        let mut energy = self.energy(&rest, &x, &rotations, &targets, &anchors);
        let mut iterations = 0;
        while iterations < self.options.iterations {
            iterations += 1;
            let rhs = system.rhs(&rest, &rotations, &targets, &anchors);
            conjugate_gradients(&system, &diagonal, &rhs, &mut x)?;
            rotations = self.rotations(&rest, &x);
            let before = energy;
            energy = self.energy(&rest, &x, &rotations, &targets, &anchors);
            if before - energy <= self.options.tolerance * energy {
                break;
            }
        }
        let mut mesh = self.mesh.clone();
        mesh.vertices.positions = x.iter().map(|p| p.as_vec3()).collect();
        Ok(DeformedMesh {
            mesh,
            energy,
            iterations,
        })
    }

    /// Each vertex moved as its nearest points move, by the rigid motion that best maps
    /// them (rest to `targets`, least squares): exact for a rigid motion of the points.
    fn anchors(&self, targets: &[DVec3]) -> Vec<DVec3> {
        crate::parallel::map_indices(self.nearest.len(), |i| {
            let row = &self.nearest[i];
            let k = row.len() as f64;
            let rest = |j: &u32| self.points[*j as usize].as_dvec3();
            let moved = |j: &u32| targets[*j as usize];
            let c: DVec3 = row.iter().map(rest).sum::<DVec3>() / k;
            let c2: DVec3 = row.iter().map(moved).sum::<DVec3>() / k;
            let mut s = DMat3::ZERO;
            for j in row {
                let (e, e2) = (rest(j) - c, moved(j) - c2);
                s += DMat3::from_cols(e * e2.x, e * e2.y, e * e2.z);
            }
            let v = self.mesh.positions()[i].as_dvec3();
            c2 + fit_rotation(s) * (v - c)
        })
    }

    /// The rotation per vertex that best maps its rest edges to those of `x`.
    fn rotations(&self, rest: &[DVec3], x: &[DVec3]) -> Vec<DMat3> {
        crate::parallel::map_indices(rest.len(), |i| {
            let mut s = DMat3::ZERO;
            for (j, w) in self.graph.edges(i) {
                let (e, e2) = (rest[i] - rest[j], x[i] - x[j]);
                s += DMat3::from_cols(e * (w * e2.x), e * (w * e2.y), e * (w * e2.z));
            }
            fit_rotation(s)
        })
    }

    /// `E(x)` with `rotations` (those optimal for `x`: [`BoundMesh::rotations`]).
    fn energy(
        &self,
        rest: &[DVec3],
        x: &[DVec3],
        rotations: &[DMat3],
        targets: &[DVec3],
        anchors: &[DVec3],
    ) -> f64 {
        let points: f64 = self
            .bindings
            .iter()
            .zip(targets)
            .map(|(b, t)| (at(b, x) - *t).length_squared())
            .sum();
        let mut rigid = 0.0;
        for (i, r) in rotations.iter().enumerate() {
            for (j, w) in self.graph.edges(i) {
                rigid += w * ((x[i] - x[j]) - *r * (rest[i] - rest[j])).length_squared();
            }
        }
        let pull: f64 = x
            .iter()
            .zip(anchors)
            .map(|(a, b)| a.distance_squared(*b))
            .sum();
        points + self.options.rigidity * rigid + self.options.anchor * pull
    }
}

/// The point of the surface a binding names, on vertex positions `x`.
fn at(b: &Binding, x: &[DVec3]) -> DVec3 {
    (0..3)
        .map(|c| b.weights[c] * x[b.vertices[c] as usize])
        .sum()
}

/// The global step's linear system `A X = rhs`, from setting dE/dX to zero with the
/// rotations fixed: `A = 2 rigidity L + B^T B + anchor I`, with `L` the graph Laplacian
/// and `B` the bindings' barycentric rows.
struct System<'a> {
    graph: &'a Graph,
    bindings: &'a [Binding],
    rigidity: f64,
    anchor: f64,
}

impl System<'_> {
    /// `A x`.
    fn apply(&self, x: &[DVec3], out: &mut [DVec3]) {
        for (i, o) in out.iter_mut().enumerate() {
            let mut lx = DVec3::ZERO;
            for (j, w) in self.graph.edges(i) {
                lx += w * (x[i] - x[j]);
            }
            *o = 2.0 * self.rigidity * lx + self.anchor * x[i];
        }
        for b in self.bindings {
            let bx = at(b, x);
            for c in 0..3 {
                out[b.vertices[c] as usize] += b.weights[c] * bx;
            }
        }
    }

    /// The diagonal of `A` (the preconditioner).
    fn diagonal(&self, n: usize) -> Vec<f64> {
        let mut d: Vec<f64> = (0..n)
            .map(|i| {
                2.0 * self.rigidity * self.graph.edges(i).map(|(_, w)| w).sum::<f64>() + self.anchor
            })
            .collect();
        for b in self.bindings {
            for c in 0..3 {
                d[b.vertices[c] as usize] += b.weights[c] * b.weights[c];
            }
        }
        d
    }

    /// `rigidity sum_j w_ij (R_i + R_j)(v_i - v_j) + B^T p' + anchor a`.
    fn rhs(
        &self,
        rest: &[DVec3],
        rotations: &[DMat3],
        targets: &[DVec3],
        anchors: &[DVec3],
    ) -> Vec<DVec3> {
        let mut rhs: Vec<DVec3> = (0..rest.len())
            .map(|i| {
                let mut r = DVec3::ZERO;
                for (j, w) in self.graph.edges(i) {
                    r += w * ((rotations[i] + rotations[j]) * (rest[i] - rest[j]));
                }
                self.rigidity * r + self.anchor * anchors[i]
            })
            .collect();
        for (b, t) in self.bindings.iter().zip(targets) {
            for c in 0..3 {
                rhs[b.vertices[c] as usize] += b.weights[c] * *t;
            }
        }
        rhs
    }
}

/// Relative residual at which conjugate gradients stop.
const CG_TOLERANCE: f64 = 1e-6;
/// Conjugate-gradient iterations at most per solve.
const CG_ITERATIONS: usize = 2000;

/// Solves `A x = rhs` in place from the `x` given, three independent right-hand sides
/// (the coordinates) with the Jacobi preconditioner `diagonal`; stops with
/// [`Error::Cancelled`] when asked to (`crate::cancel`).
fn conjugate_gradients(
    system: &System<'_>,
    diagonal: &[f64],
    rhs: &[DVec3],
    x: &mut [DVec3],
) -> Result<()> {
    let n = x.len();
    let dot = |a: &[DVec3], b: &[DVec3]| -> DVec3 { a.iter().zip(b).map(|(p, q)| *p * *q).sum() };
    let mut ax = vec![DVec3::ZERO; n];
    system.apply(x, &mut ax);
    let mut r: Vec<DVec3> = rhs.iter().zip(&ax).map(|(b, a)| *b - *a).collect();
    let mut z: Vec<DVec3> = r.iter().zip(diagonal).map(|(r, d)| *r / *d).collect();
    let mut p = z.clone();
    let mut rz = dot(&r, &z);
    let scale = dot(rhs, rhs).max(DVec3::splat(f64::MIN_POSITIVE));
    for _ in 0..CG_ITERATIONS {
        crate::cancel::check()?;
        let rr = dot(&r, &r);
        if (rr / scale).max_element() <= CG_TOLERANCE * CG_TOLERANCE {
            break;
        }
        system.apply(&p, &mut ax);
        let pap = dot(&p, &ax);
        // A coordinate already solved has p = 0: keep it where it is.
        let alpha = DVec3::select(pap.cmpgt(DVec3::ZERO), rz / pap, DVec3::ZERO);
        for i in 0..n {
            x[i] += alpha * p[i];
            r[i] -= alpha * ax[i];
            z[i] = r[i] / diagonal[i];
        }
        let next = dot(&r, &z);
        let beta = DVec3::select(rz.cmpgt(DVec3::ZERO), next / rz, DVec3::ZERO);
        rz = next;
        for i in 0..n {
            p[i] = z[i] + beta * p[i];
        }
    }
    Ok(())
}

/// The mesh with vertices at bitwise-equal positions merged (-0 as 0), faces that
/// collapse or have no area dropped; returns positions, faces and each face's index
/// in `mesh`.
fn weld(mesh: &TriMesh) -> (Vec<Vec3>, Vec<[u32; 3]>, Vec<u32>) {
    let key = |p: Vec3| (p + Vec3::ZERO).to_array().map(f32::to_bits);
    let mut index: HashMap<[u32; 3], u32> = HashMap::new();
    let mut positions = Vec::new();
    let map: Vec<u32> = mesh
        .positions()
        .iter()
        .map(|&p| {
            *index.entry(key(p)).or_insert_with(|| {
                positions.push(p);
                positions.len() as u32 - 1
            })
        })
        .collect();
    let mut faces = Vec::with_capacity(mesh.faces.len());
    let mut parents = Vec::with_capacity(mesh.faces.len());
    for (f, face) in mesh.faces.iter().enumerate() {
        let [a, b, c] = face.map(|i| map[i as usize]);
        let [pa, pb, pc] = [a, b, c].map(|i| positions[i as usize]);
        if a != b && b != c && a != c && (pb - pa).cross(pc - pa).length_squared() > 0.0 {
            faces.push([a, b, c]);
            parents.push(f as u32);
        }
    }
    (positions, faces, parents)
}

/// Splits every edge longer than `max_edge` at its midpoint, the faces around it into
/// two, three or four (keeping their orientation), until no edge is longer or the next
/// round would pass `max_faces` faces. Returns the mesh and each face's parent.
fn split_long_edges(
    mut mesh: TriMesh,
    mut parents: Vec<u32>,
    max_edge: f32,
    max_faces: usize,
) -> (TriMesh, Vec<u32>) {
    let limit = max_edge * max_edge;
    loop {
        let positions = mesh.positions().to_vec();
        let long =
            |a: u32, b: u32| positions[a as usize].distance_squared(positions[b as usize]) > limit;
        let mut grown = mesh.faces.len();
        for f in &mesh.faces {
            grown += (0..3).filter(|&c| long(f[c], f[(c + 1) % 3])).count();
        }
        if grown == mesh.faces.len() || grown > max_faces {
            return (mesh, parents);
        }
        let mut midpoints: HashMap<(u32, u32), u32> = HashMap::new();
        let mut new_positions = positions.clone();
        let mut midpoint = |a: u32, b: u32| -> u32 {
            *midpoints.entry((a.min(b), a.max(b))).or_insert_with(|| {
                new_positions.push(0.5 * (positions[a as usize] + positions[b as usize]));
                new_positions.len() as u32 - 1
            })
        };
        let mut faces = Vec::with_capacity(grown);
        let mut new_parents = Vec::with_capacity(grown);
        for (face, &parent) in mesh.faces.iter().zip(&parents) {
            let split: Vec<usize> = (0..3)
                .filter(|&c| long(face[c], face[(c + 1) % 3]))
                .collect();
            // Rotated so that corner 0 starts the first split edge (or, with two, so that
            // the unsplit edge is 2 -> 0).
            let start = match split.as_slice() {
                [c] => *c,
                [a, b] => {
                    if (b + 1) % 3 == *a {
                        *b
                    } else {
                        *a
                    }
                }
                _ => 0,
            };
            let [a, b, c] = [face[start], face[(start + 1) % 3], face[(start + 2) % 3]];
            let pieces: Vec<[u32; 3]> = match split.len() {
                0 => vec![[a, b, c]],
                1 => {
                    let m = midpoint(a, b);
                    vec![[a, m, c], [m, b, c]]
                }
                2 => {
                    let (mab, mbc) = (midpoint(a, b), midpoint(b, c));
                    let p = |i: u32| positions[i as usize];
                    let (pab, pbc) = (0.5 * (p(a) + p(b)), 0.5 * (p(b) + p(c)));
                    if p(a).distance_squared(pbc) <= pab.distance_squared(p(c)) {
                        vec![[mab, b, mbc], [a, mab, mbc], [a, mbc, c]]
                    } else {
                        vec![[mab, b, mbc], [a, mab, c], [mab, mbc, c]]
                    }
                }
                _ => {
                    let (mab, mbc, mca) = (midpoint(a, b), midpoint(b, c), midpoint(c, a));
                    vec![[a, mab, mca], [mab, b, mbc], [mca, mbc, c], [mab, mbc, mca]]
                }
            };
            new_parents.extend(std::iter::repeat_n(parent, pieces.len()));
            faces.extend(pieces);
        }
        mesh = TriMesh::new(new_positions, faces);
        parents = new_parents;
    }
}

/// The mesh's edges as a graph, weight 1 in each direction.
fn edge_graph(mesh: &TriMesh) -> Graph {
    let mut edges: Vec<(u32, u32, f64)> = mesh
        .faces
        .iter()
        .flat_map(|f| {
            (0..3).map(move |c| (f[c].min(f[(c + 1) % 3]), f[c].max(f[(c + 1) % 3]), 1.0))
        })
        .collect();
    edges.sort_unstable_by_key(|&(i, j, _)| (i, j));
    edges.dedup_by_key(|&mut (i, j, _)| (i, j));
    Graph::from_symmetric_edges(mesh.vertices.len(), &edges)
}

/// Each point tied to the nearest spot of `mesh`'s surface; an error when more than a
/// tenth of them lie farther than `max_offset` from it.
fn bind_points(mesh: &TriMesh, points: &[Vec3], max_offset: f32) -> Result<Vec<Binding>> {
    let shape = parry3d::shape::TriMesh::new(mesh.positions().to_vec(), mesh.faces.clone())
        .map_err(|e| Error::invalid("mesh", format!("cannot be queried: {e}")))?;
    let found = crate::parallel::map_indices(points.len(), |k| {
        let (projection, (face, _)) = shape.project_local_point_and_get_location(points[k], false);
        let vertices = mesh.faces[face as usize];
        let offset = projection.point.distance(points[k]);
        let weights = barycentric(mesh.corners(face as usize), projection.point);
        (Binding { vertices, weights }, offset)
    });
    let off = found.iter().filter(|(_, d)| !(*d <= max_offset)).count();
    if off * 10 > points.len() {
        return Err(Error::invalid(
            "template points",
            format!(
                "{off} of {} lie farther than {max_offset:.4} from the mesh: it is not the surface they were sampled from",
                points.len()
            ),
        ));
    }
    Ok(found.into_iter().map(|(b, _)| b).collect())
}

/// Barycentric weights of `p` (on or near the triangle) in `[a, b, c]`, clamped into
/// the triangle.
fn barycentric([a, b, c]: [Vec3; 3], p: Vec3) -> [f64; 3] {
    let (a, b, c, p) = (a.as_dvec3(), b.as_dvec3(), c.as_dvec3(), p.as_dvec3());
    let (e1, e2, d) = (b - a, c - a, p - a);
    let (d11, d12, d22) = (e1.dot(e1), e1.dot(e2), e2.dot(e2));
    let (d1, d2) = (d.dot(e1), d.dot(e2));
    let det = d11 * d22 - d12 * d12;
    let (mut v, mut w) = if det > 0.0 {
        ((d22 * d1 - d12 * d2) / det, (d11 * d2 - d12 * d1) / det)
    } else {
        (0.0, 0.0)
    };
    v = v.max(0.0);
    w = w.max(0.0);
    let sum = v + w;
    if sum > 1.0 {
        v /= sum;
        w /= sum;
    }
    [1.0 - v - w, v, w]
}

/// For each vertex, its [`NEAREST`] nearest points (all of them when there are fewer).
fn nearest_points(vertices: &[Vec3], points: &[Vec3]) -> Result<Vec<Vec<u32>>> {
    let k = NEAREST.min(points.len());
    let found = crate::geometry::neighbors::knn(points, vertices, k)?;
    Ok(found.indices.chunks_exact(k).map(<[u32]>::to_vec).collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn splitting_keeps_the_surface_and_orientation() {
        // One long thin triangle: split until no edge is longer than 0.3.
        let mesh = TriMesh::new(
            vec![
                Vec3::ZERO,
                Vec3::new(2.0, 0.0, 0.0),
                Vec3::new(0.0, 0.2, 0.0),
            ],
            vec![[0, 1, 2]],
        );
        let (split, parents) = split_long_edges(mesh.clone(), vec![0], 0.3, 10_000);
        assert!(split.faces.len() > 1);
        assert!(parents.iter().all(|&p| p == 0));
        assert!((split.area() - mesh.area()).abs() < 1e-5);
        for f in 0..split.faces.len() {
            let [a, b, c] = split.corners(f);
            assert!((b - a).cross(c - a).z > 0.0, "face {f} flipped");
            for (p, q) in [(a, b), (b, c), (c, a)] {
                assert!(p.distance(q) <= 0.3 + 1e-6);
            }
        }
    }

    #[test]
    fn welding_merges_equal_positions_and_drops_collapsed_faces() {
        let p = vec![
            Vec3::ZERO,
            Vec3::X,
            Vec3::Y,
            Vec3::X, // a copy of 1
            Vec3::new(1.0, 1.0, 0.0),
            Vec3::new(-0.0, 0.0, 0.0), // a copy of 0
        ];
        let mesh = TriMesh::new(p, vec![[0, 1, 2], [3, 4, 2], [0, 5, 1]]);
        let (positions, faces, parents) = weld(&mesh);
        assert_eq!(positions.len(), 4);
        assert_eq!(faces, vec![[0, 1, 2], [1, 3, 2]]);
        assert_eq!(parents, vec![0, 1]);
    }

    #[test]
    fn barycentric_weights_rebuild_the_point() {
        let tri = [
            Vec3::ZERO,
            Vec3::new(1.0, 0.0, 0.0),
            Vec3::new(0.3, 1.0, 0.0),
        ];
        let q = Vec3::new(0.4, 0.3, 0.0);
        let w = barycentric(tri, q);
        let p: DVec3 = (0..3).map(|c| w[c] * tri[c].as_dvec3()).sum();
        assert!(p.distance(q.as_dvec3()) < 1e-12, "{p}");
        // Outside: clamped onto the triangle, weights non-negative.
        let w = barycentric(tri, Vec3::new(2.0, -1.0, 0.0));
        assert!(w.iter().all(|&x| x >= 0.0) && (w.iter().sum::<f64>() - 1.0).abs() < 1e-12);
    }
}
