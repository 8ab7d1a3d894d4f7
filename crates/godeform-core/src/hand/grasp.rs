//! Grasp synthesis: a wrist pose and joint values that put a hand's fingertips on an
//! object's high-contact region without going into the object or into itself, in force
//! closure.
//!
//! The energy is a sum of squared residuals, minimised by Levenberg-Marquardt from
//! several starts (each backed off until the hand is clear of the object), the joints
//! projected onto their limits after every step, then again with the penetration
//! weighed more, the best start kept. Lengths are metres; the residuals (each times its
//! weight in [`Weights`]) are:
//! - contact: each contact point (fingertips and palm) to the tangent plane of the
//!   nearest point of the contact region (the object points whose contact value is at
//!   least half the largest), and along the plane to that point from farther than the
//!   points' spacing;
//! - facing: each fingertip pad's outward normal plus the object's outward normal at
//!   the nearest object point (zero when the pad faces the surface);
//! - closure: the net wrench of unit inward forces at the fingertips, torques over the
//!   object's radius (DexGraspNet's differentiable force-closure term);
//! - penetration: the depth of every hand surface point under the object's surface
//!   (its signed distance to the object's mesh, [`Object::with_mesh`], else to the
//!   tangent plane of the nearest object point), and of every object point inside a
//!   capsule or sphere of the hand;
//! - self-collision: the overlap of capsules and spheres on links neither of which
//!   carries the other;
//! - tendons: how far each limited fixed tendon is outside its range.
//!
//! The result is scored with the exact force-closure test and Ferrari-Canny epsilon of
//! [`crate::grasp`] on the fingertips that touch (within [`GraspOptions::touch`] of the
//! surface), and carries the joint targets that close the hand on the object
//! ([`HandGrasp::close`]: each touching fingertip moved [`GraspOptions::squeeze`]
//! further in), which position control needs to press.

use glam::{DMat3, DQuat, DVec3, Vec3};
use nalgebra::{DMatrix, DVector};

use super::kinematics::{Configuration, Frame, Kinematics};
use super::{Hand, Shape, SurfacePoint};
use crate::error::{Error, Result};
use crate::geometry::neighbors::KdTree;
use crate::grasp::{Contact, Grasp, Quality, WrenchFrame, quality};
use crate::rng::Rng;

/// How far outside the object the hand's surface is kept, metres: the object's points
/// sample its surface, and between them a link could go in by about this much unseen.
pub const CLEARANCE: f64 = 0.001;
/// The point of triangle `abc` closest to `p` (Ericson, Real-Time Collision Detection,
/// 5.1.5: the Voronoi region of `p` among the corners, edges and face).
fn closest_on_triangle(a: DVec3, b: DVec3, c: DVec3, p: DVec3) -> DVec3 {
    let (ab, ac, ap) = (b - a, c - a, p - a);
    let (d1, d2) = (ab.dot(ap), ac.dot(ap));
    if d1 <= 0.0 && d2 <= 0.0 {
        return a;
    }
    let bp = p - b;
    let (d3, d4) = (ab.dot(bp), ac.dot(bp));
    if d3 >= 0.0 && d4 <= d3 {
        return b;
    }
    let vc = d1 * d4 - d3 * d2;
    if vc <= 0.0 && d1 >= 0.0 && d3 <= 0.0 {
        return a + ab * (d1 / (d1 - d3));
    }
    let cp = p - c;
    let (d5, d6) = (ab.dot(cp), ac.dot(cp));
    if d6 >= 0.0 && d5 <= d6 {
        return c;
    }
    let vb = d5 * d2 - d1 * d6;
    if vb <= 0.0 && d2 >= 0.0 && d6 <= 0.0 {
        return a + ac * (d2 / (d2 - d6));
    }
    let va = d3 * d6 - d5 * d4;
    if va <= 0.0 && d4 - d3 >= 0.0 && d5 - d6 >= 0.0 {
        return b + (c - b) * ((d4 - d3) / ((d4 - d3) + (d5 - d6)));
    }
    let total = va + vb + vc;
    if total.abs() < 1e-300 {
        return a;
    }
    a + ab * (vb / total) + ac * (vc / total)
}

/// The side of the cells that group the hand's surface points into patches, metres.
const PATCH: f64 = 0.02;
/// How much more the penetration weighs in the second descent.
const PUSH_OUT: f64 = 10.0;
/// A start that goes into the object backs off along its approach by this, metres ...
const BACK_OFF: f64 = 0.01;
/// ... at most this many times.
const BACK_OFF_STEPS: usize = 10;

/// An object to grasp: points on its surface with outward normals and a contact value
/// each, metres.
#[derive(Clone, Debug)]
pub struct Object {
    points: Vec<DVec3>,
    normals: Vec<DVec3>,
    contact: Vec<f64>,
    tree: KdTree,
    /// The contact region's point indices, and a tree over them.
    region: Vec<usize>,
    region_tree: KdTree,
    centre: DVec3,
    radius: f64,
    /// The typical distance between neighbouring points, metres.
    spacing: f64,
    /// The surface as a triangle mesh, for exact signed distances ([`Object::with_mesh`]),
    /// and the largest distance of a point from it, metres.
    mesh: Option<(parry3d::shape::TriMesh, f32)>,
}

impl Object {
    /// An object from its surface points (metres), unit outward normals and per-point
    /// contact values (any scale; the region is where the value is at least half the
    /// largest, which must be positive).
    pub fn new(points: &[DVec3], normals: &[DVec3], contact: &[f64]) -> Result<Object> {
        if points.is_empty() {
            return Err(Error::invalid("object", "has no points"));
        }
        if normals.len() != points.len() || contact.len() != points.len() {
            return Err(Error::invalid(
                "object",
                format!(
                    "{} points, {} normals and {} contact values: one of each per point",
                    points.len(),
                    normals.len(),
                    contact.len()
                ),
            ));
        }
        if let Some(i) = points.iter().position(|p| !p.is_finite()) {
            return Err(Error::invalid(format!("object point {i}"), "is not finite"));
        }
        let normals: Vec<DVec3> = normals
            .iter()
            .enumerate()
            .map(|(i, n)| {
                n.try_normalize().ok_or_else(|| {
                    Error::invalid(format!("object normal {i}"), "is zero or not finite")
                })
            })
            .collect::<Result<_>>()?;
        if let Some(i) = contact.iter().position(|c| !c.is_finite()) {
            return Err(Error::invalid(
                format!("contact value {i}"),
                "is not finite",
            ));
        }
        let top = contact.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        if top <= 0.0 {
            return Err(Error::invalid(
                "contact map",
                "is empty: no point has a positive contact value",
            ));
        }
        let region: Vec<usize> = (0..points.len())
            .filter(|&i| contact[i] >= 0.5 * top)
            .collect();
        let as_f32 =
            |idx: &[usize]| -> Vec<Vec3> { idx.iter().map(|&i| points[i].as_vec3()).collect() };
        let all: Vec<usize> = (0..points.len()).collect();
        let tree = KdTree::build(&as_f32(&all))?;
        let region_tree = KdTree::build(&as_f32(&region))?;
        let centre = points.iter().sum::<DVec3>() / points.len() as f64;
        // The median distance from a point to its nearest other point.
        let mut gaps: Vec<f64> = (0..points.len())
            .step_by((points.len() / 256).max(1))
            .filter_map(|i| {
                let near = tree.knn(points[i].as_vec3(), 2.min(points.len())).ok()?;
                near.get(1).map(|nb| f64::from(nb.sq_dist).sqrt())
            })
            .collect();
        gaps.sort_by(f64::total_cmp);
        let spacing = gaps.get(gaps.len() / 2).copied().unwrap_or(0.0);
        let radius = points
            .iter()
            .map(|p| p.distance(centre))
            .fold(0.0, f64::max);
        if radius <= 0.0 {
            return Err(Error::invalid("object", "all its points coincide"));
        }
        Ok(Object {
            points: points.to_vec(),
            normals,
            contact: contact.to_vec(),
            tree,
            region,
            region_tree,
            centre,
            radius,
            spacing,
            mesh: None,
        })
    }

    /// The object with its surface as a triangle mesh (`vertices` in metres, in the
    /// points' frame; faces wound counter-clockwise seen from outside): the hand's
    /// penetration and its contacts' distances are then measured to the mesh, exactly,
    /// instead of to the tangent plane of the nearest point, which near thin walls and
    /// rims puts points that are outside under the surface.
    pub fn with_mesh(mut self, vertices: &[DVec3], faces: &[[u32; 3]]) -> Result<Object> {
        if faces.is_empty() {
            return Err(Error::invalid("object mesh", "has no faces"));
        }
        if let Some(i) = vertices.iter().position(|v| !v.is_finite()) {
            return Err(Error::invalid(
                format!("object mesh vertex {i}"),
                "is not finite",
            ));
        }
        if let Some((f, _)) = faces
            .iter()
            .enumerate()
            .find(|(_, f)| f.iter().any(|&v| v as usize >= vertices.len()))
        {
            return Err(Error::invalid(
                format!("object mesh face {f}"),
                format!("names a vertex beyond the {} vertices", vertices.len()),
            ));
        }
        let flags = parry3d::shape::TriMeshFlags::ORIENTED
            | parry3d::shape::TriMeshFlags::MERGE_DUPLICATE_VERTICES
            | parry3d::shape::TriMeshFlags::DELETE_DEGENERATE_TRIANGLES;
        let positions: Vec<Vec3> = vertices.iter().map(|v| v.as_vec3()).collect();
        let mesh = parry3d::shape::TriMesh::with_flags(positions, faces.to_vec(), flags)
            .map_err(|e| Error::invalid("object mesh", format!("cannot be queried: {e}")))?;
        use parry3d::query::PointQuery;
        let offset = self
            .points
            .iter()
            .map(|p| mesh.distance_to_local_point(p.as_vec3(), false))
            .fold(0.0f32, f32::max);
        self.mesh = Some((mesh, offset));
        Ok(self)
    }

    /// The nearest object point to `x`.
    fn nearest(&self, x: DVec3) -> usize {
        self.tree.nearest(x.as_vec3()).index as usize
    }

    /// The signed distance of `x` to the surface (negative inside) and its gradient,
    /// the outward unit direction: to the mesh when the object has one, else to the
    /// tangent plane of the nearest object point.
    pub fn signed_distance(&self, x: DVec3) -> (f64, DVec3) {
        let i = self.nearest(x);
        let Some((mesh, offset)) = &self.mesh else {
            return ((x - self.points[i]).dot(self.normals[i]), self.normals[i]);
        };
        use parry3d::query::PointQueryWithLocation;
        // The nearest object point and its distance from the mesh bound the distance to
        // the mesh, which prunes the search.
        let xf = x.as_vec3();
        let bound = (x.distance(self.points[i]) as f32 + offset) * 1.001 + 1e-6;
        let (projection, (face, _)) = mesh
            .project_local_point_and_get_location_with_max_dist(xf, false, bound)
            .unwrap_or_else(|| mesh.project_local_point_and_get_location(xf, false));
        // The side from parry (its pseudo-normals); the distance in double precision
        // on the triangle it found, so the energy is smooth to the optimiser's precision.
        let [a, b, c] = mesh.triangle(face).vertices().map(|v| v.as_dvec3());
        let away = x - closest_on_triangle(a, b, c, x);
        let sign = if projection.is_inside { -1.0 } else { 1.0 };
        let gradient = (away * sign).try_normalize().unwrap_or(self.normals[i]);
        (sign * away.length(), gradient)
    }

    /// Whether the ball of `radius` about `x` lies outside the object without touching
    /// its surface.
    fn clear_of(&self, x: DVec3, radius: f64) -> bool {
        if self.mesh.is_some() {
            return self.signed_distance(x).0 > radius;
        }
        // One nearest-point query for the plane's side and the distance to the points.
        let i = self.nearest(x);
        (x - self.points[i]).dot(self.normals[i]) > CLEARANCE && x.distance(self.points[i]) > radius
    }

    /// The surface near `x`, blended from the object's points (`region`: the contact
    /// region's only) so that it moves continuously with `x`.
    fn local(&self, x: DVec3, region: bool) -> Result<Local> {
        let (tree, map) = if region {
            (&self.region_tree, Some(&self.region[..]))
        } else {
            (&self.tree, None)
        };
        let k = BLEND.min(tree.len());
        let near = tree.knn(x.as_vec3(), k)?;
        let index = |nb: &crate::geometry::neighbors::Neighbor| {
            map.map_or(nb.index as usize, |m| m[nb.index as usize])
        };
        Ok(Local::blend(
            x,
            near.iter()
                .map(|nb| (self.points[index(nb)], self.normals[index(nb)])),
        ))
    }
}

/// Neighbours blended into the local surface: the farthest has weight 0, so the surface
/// stays continuous as the neighbours change.
const BLEND: usize = 6;

/// The object's surface near a point `x`: a point and unit normal blended from the
/// nearest object points, weights `d_far - d_i` (`d_far` the distance of the farthest
/// blended neighbour), and their derivatives with respect to `x`.
struct Local {
    point: DVec3,
    normal: DVec3,
    /// d point / d x.
    dpoint: DMat3,
    /// d normal / d x.
    dnormal: DMat3,
}

impl Local {
    fn blend(x: DVec3, near: impl Iterator<Item = (DVec3, DVec3)>) -> Local {
        let near: Vec<(DVec3, DVec3)> = near.collect();
        let unit = |p: DVec3| (x - p).try_normalize().unwrap_or(DVec3::ZERO);
        let (far, rest) = match near.split_last() {
            Some((far, rest)) if !rest.is_empty() => (*far, rest),
            _ => {
                let (p, n) = near.first().copied().unwrap_or((x, DVec3::Z));
                return Local {
                    point: p,
                    normal: n,
                    dpoint: DMat3::ZERO,
                    dnormal: DMat3::ZERO,
                };
            }
        };
        let d_far = x.distance(far.0);
        let u_far = unit(far.0);
        let weights: Vec<(f64, DVec3)> = rest
            .iter()
            .map(|(p, _)| (d_far - x.distance(*p), u_far - unit(*p)))
            .collect();
        let total: f64 = weights.iter().map(|w| w.0).sum();
        if total <= 1e-15 {
            // Equidistant neighbours: their plain mean, held fixed.
            let n = rest.len() as f64;
            let point = rest.iter().map(|r| r.0).sum::<DVec3>() / n;
            let normal = rest
                .iter()
                .map(|r| r.1)
                .sum::<DVec3>()
                .try_normalize()
                .unwrap_or(rest[0].1);
            return Local {
                point,
                normal,
                dpoint: DMat3::ZERO,
                dnormal: DMat3::ZERO,
            };
        }
        let point = rest
            .iter()
            .zip(&weights)
            .map(|((p, _), w)| *p * w.0)
            .sum::<DVec3>()
            / total;
        let mean = rest
            .iter()
            .zip(&weights)
            .map(|((_, n), w)| *n * w.0)
            .sum::<DVec3>()
            / total;
        let outer = |a: DVec3, b: DVec3| DMat3::from_cols(a * b.x, a * b.y, a * b.z);
        // d(sum w_i v_i / W) = sum (v_i - mean) dw_i^T / W.
        let dpoint = rest
            .iter()
            .zip(&weights)
            .fold(DMat3::ZERO, |acc, ((p, _), w)| acc + outer(*p - point, w.1))
            * (1.0 / total);
        let dmean = rest
            .iter()
            .zip(&weights)
            .fold(DMat3::ZERO, |acc, ((_, n), w)| acc + outer(*n - mean, w.1))
            * (1.0 / total);
        let length = mean.length().max(1e-12);
        let normal = mean / length;
        let dnormal = (DMat3::IDENTITY - outer(normal, normal)) * dmean * (1.0 / length);
        Local {
            point,
            normal,
            dpoint,
            dnormal,
        }
    }
}

/// The weights of the energy's residuals (each residual is multiplied by its weight
/// before squaring).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Weights {
    /// Contact points to the contact region (per metre).
    pub contact: f64,
    /// Pad normal against the surface normal (per unit of normal difference).
    pub facing: f64,
    /// Net wrench of the contact points' unit forces.
    pub closure: f64,
    /// Depth of the hand in the object and the object in the hand (per metre).
    pub penetration: f64,
    /// Overlap of the hand's links (per metre).
    pub self_collision: f64,
    /// Tendon lengths outside their ranges (per metre).
    pub tendons: f64,
}

impl Default for Weights {
    fn default() -> Weights {
        Weights {
            contact: 1.0,
            facing: 0.01,
            closure: 0.03,
            penetration: 3.0,
            self_collision: 3.0,
            tendons: 10.0,
        }
    }
}

/// How a grasp is searched for.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GraspOptions {
    /// Independent starts; the best result is kept.
    pub starts: usize,
    /// Levenberg-Marquardt iterations per start, at most.
    pub iterations: usize,
    /// Seeds the starts: the same seed gives the same grasp.
    pub seed: u64,
    /// Coulomb friction of the fingertips on the object, for the force-closure test.
    pub friction: f64,
    /// Spacing of the hand's surface points in the penetration test, metres.
    pub spacing: f64,
    /// A fingertip within this distance of the surface touches it, metres.
    pub touch: f64,
    /// How far [`HandGrasp::close`] moves each touching fingertip into the object,
    /// metres.
    pub squeeze: f64,
    /// Distance of the palm from the surface at the start, metres.
    pub standoff: f64,
    /// The deepest penetration of a usable grasp, metres: a start in force closure that
    /// ends deeper in the object is kept only when none in closure ends clear of it.
    pub max_penetration: f64,
    /// The energy's weights.
    pub weights: Weights,
}

impl Default for GraspOptions {
    fn default() -> GraspOptions {
        GraspOptions {
            starts: 16,
            iterations: 200,
            seed: 0,
            friction: 0.5,
            spacing: 0.006,
            touch: 0.005,
            squeeze: 0.02,
            standoff: 0.05,
            max_penetration: 0.003,
            weights: Weights::default(),
        }
    }
}

impl GraspOptions {
    fn check(&self) -> Result<()> {
        let positive = [
            ("spacing", self.spacing),
            ("touch", self.touch),
            ("standoff", self.standoff),
            ("max_penetration", self.max_penetration),
        ];
        for (name, v) in positive {
            if !(v > 0.0 && v.is_finite()) {
                return Err(Error::invalid(
                    name,
                    format!("must be a positive length, got {v}"),
                ));
            }
        }
        if !(self.friction >= 0.0 && self.friction.is_finite()) {
            return Err(Error::invalid(
                "friction",
                format!("must be at least 0, got {}", self.friction),
            ));
        }
        if !(self.squeeze >= 0.0 && self.squeeze.is_finite()) {
            return Err(Error::invalid(
                "squeeze",
                format!("must be a length of at least 0, got {}", self.squeeze),
            ));
        }
        if self.starts == 0 || self.iterations == 0 {
            return Err(Error::invalid(
                "starts and iterations",
                "must be at least 1",
            ));
        }
        Ok(())
    }
}

/// A contact point of the result (a fingertip or the palm).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct HandContact {
    /// The body (distal link) it is on.
    pub body: usize,
    /// Its contact point in the object frame, metres.
    pub position: DVec3,
    /// Its signed distance to the object's surface, metres (negative inside).
    pub distance: f64,
    /// The contact value at its nearest object point.
    pub contact: f64,
    /// Whether it touches (|distance| within [`GraspOptions::touch`]).
    pub touches: bool,
}

/// The energy's terms at a configuration (each the sum of its squared weighted
/// residuals).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Terms {
    /// Fingertips to the contact region.
    pub contact: f64,
    /// Pads facing the surface.
    pub facing: f64,
    /// The net wrench.
    pub closure: f64,
    /// Hand and object going into each other.
    pub penetration: f64,
    /// The hand going into itself.
    pub self_collision: f64,
    /// Tendons outside their ranges.
    pub tendons: f64,
}

/// The names of the energy's terms (and of their weights), in [`Terms::named`]'s order.
pub const TERM_NAMES: [&str; 6] = [
    "contact",
    "facing",
    "closure",
    "penetration",
    "self_collision",
    "tendons",
];

impl Weights {
    /// Each weight by its name in [`TERM_NAMES`].
    pub fn named_mut(&mut self) -> [(&'static str, &mut f64); 6] {
        let values = [
            &mut self.contact,
            &mut self.facing,
            &mut self.closure,
            &mut self.penetration,
            &mut self.self_collision,
            &mut self.tendons,
        ];
        let mut i = 0;
        values.map(|v| {
            i += 1;
            (TERM_NAMES[i - 1], v)
        })
    }
}

impl Terms {
    /// Each term by its name in [`TERM_NAMES`].
    pub fn named(&self) -> [(&'static str, f64); 6] {
        let values = [
            self.contact,
            self.facing,
            self.closure,
            self.penetration,
            self.self_collision,
            self.tendons,
        ];
        std::array::from_fn(|i| (TERM_NAMES[i], values[i]))
    }

    /// Their sum.
    pub fn total(&self) -> f64 {
        self.contact
            + self.facing
            + self.closure
            + self.penetration
            + self.self_collision
            + self.tendons
    }
}

/// A synthesised grasp.
#[derive(Clone, Debug)]
pub struct HandGrasp {
    /// The wrist pose (the hand's frame in the object's) and joint values.
    pub configuration: Configuration,
    /// The joint targets that close the hand onto the object (for position control).
    pub close: Vec<f64>,
    /// The energy's terms at the result.
    pub terms: Terms,
    /// The deepest point of the hand in the object or of the object in the hand, metres
    /// (0 when they do not overlap).
    pub penetration: f64,
    /// The deepest overlap of the hand's own links, metres.
    pub self_penetration: f64,
    /// The hand's contact points: the fingertips, then the palm.
    pub contacts: Vec<HandContact>,
    /// Force closure and epsilon of the touching fingertips (`None` with fewer than two).
    pub quality: Option<Quality>,
    /// The mean contact value under the touching fingertips, over the largest value (0
    /// when none touches).
    pub agreement: f64,
    /// Which start it came from.
    pub start: usize,
    /// The iterations its descent took.
    pub iterations: usize,
}

/// What synthesis needs of a hand, prepared once.
struct Prepared<'a> {
    hand: &'a Hand,
    /// HandContact contact points (one per distal pad link).
    tips: Vec<SurfacePoint>,
    /// Points on every collision geom.
    surface: Vec<SurfacePoint>,
    /// The surface points by geom: (body, local centre, radius, range in `surface`).
    patches: Vec<(usize, DVec3, f64, std::ops::Range<usize>)>,
    /// Capsules and spheres: (body, local end a, local end b, radius).
    cores: Vec<(usize, DVec3, DVec3, f64)>,
    /// Pairs of cores that may not overlap.
    pairs: Vec<(usize, usize)>,
    /// The palm's pad centre and direction in its frame, and its body.
    palm: Option<(usize, DVec3, DVec3)>,
}

impl<'a> Prepared<'a> {
    fn new(hand: &'a Hand, spacing: f64) -> Result<Prepared<'a>> {
        let candidates = hand.contact_candidates(spacing)?;
        let pads = hand.pad_directions();
        let carries = |upper: usize, mut b: usize| {
            while let Some(p) = hand.bodies[b].parent {
                if p == upper {
                    return true;
                }
                b = p;
            }
            false
        };
        let mut tips = Vec::new();
        for b in 0..hand.bodies.len() {
            let distal = pads[b].is_some()
                && !(0..hand.bodies.len()).any(|c| pads[c].is_some() && carries(b, c));
            let on: Vec<&SurfacePoint> = candidates.iter().filter(|p| p.body == b).collect();
            if !distal || on.is_empty() {
                continue;
            }
            let mean = on.iter().map(|p| p.local).sum::<DVec3>() / on.len() as f64;
            let nearest = on
                .iter()
                .min_by(|x, y| x.local.distance(mean).total_cmp(&y.local.distance(mean)));
            tips.extend(nearest.map(|p| **p));
        }
        if tips.len() < 2 {
            return Err(Error::invalid(
                "hand",
                format!(
                    "has {} fingertip pad(s); a grasp needs at least two",
                    tips.len()
                ),
            ));
        }
        let mut cores = Vec::new();
        for g in hand.geoms.iter().filter(|g| g.collides) {
            let (half, radius) = match g.shape {
                Shape::Capsule { radius, half } => (half, radius),
                Shape::Sphere { radius } => (0.0, radius),
                _ => continue,
            };
            let axis = g.quat * DVec3::Z * half;
            cores.push((g.body, g.pos - axis, g.pos + axis, radius));
        }
        let related = |a: usize, b: usize| a == b || carries(a, b) || carries(b, a);
        let mut pairs = Vec::new();
        for i in 0..cores.len() {
            for j in i + 1..cores.len() {
                // Links on one chain meet at their joints by design.
                if !related(cores[i].0, cores[j].0) {
                    pairs.push((i, j));
                }
            }
        }
        // The palm: the pad link that carries the most other pad links.
        let carried = |b: usize| {
            (0..hand.bodies.len())
                .filter(|&c| pads[c].is_some() && carries(b, c))
                .count()
        };
        let palm = (0..hand.bodies.len())
            .filter(|&b| pads[b].is_some() && carried(b) > 0)
            .max_by_key(|&b| (carried(b), std::cmp::Reverse(b)))
            .and_then(|b| {
                let on: Vec<DVec3> = candidates
                    .iter()
                    .filter(|p| p.body == b)
                    .map(|p| p.local)
                    .collect();
                let d = pads[b]?;
                (!on.is_empty()).then(|| (b, on.iter().sum::<DVec3>() / on.len() as f64, d))
            });
        // Patches: the points of one geom in one PATCH-sized cell of its body's frame,
        // small enough that most of a hand near the object skips its queries.
        let mut surface = hand.surface_points(spacing)?;
        let cell = |p: &SurfacePoint| (p.local / PATCH).floor().as_i64vec3().to_array();
        surface.sort_by_key(|p| (p.geom, cell(p)));
        let mut patches = Vec::new();
        let mut start = 0;
        while start < surface.len() {
            let key = (surface[start].geom, cell(&surface[start]));
            let end = start
                + surface[start..]
                    .iter()
                    .take_while(|p| (p.geom, cell(p)) == key)
                    .count();
            let part = &surface[start..end];
            let centre = part.iter().map(|p| p.local).sum::<DVec3>() / part.len() as f64;
            let radius = part
                .iter()
                .map(|p| p.local.distance(centre))
                .fold(0.0, f64::max);
            patches.push((part[0].body, centre, radius, start..end));
            start = end;
        }
        // The palm touches too: a grasp that presses the object onto it holds against
        // pulls that fingertips alone let slip.
        if let Some((b, centre, _)) = palm {
            let nearest = candidates.iter().filter(|p| p.body == b).min_by(|x, y| {
                x.local
                    .distance(centre)
                    .total_cmp(&y.local.distance(centre))
            });
            tips.extend(nearest.copied());
        }
        Ok(Prepared {
            hand,
            tips,
            surface,
            patches,
            cores,
            pairs,
            palm,
        })
    }
}

/// The normal equations of a least-squares problem, accumulated row by row.
struct Normal {
    h: DMatrix<f64>,
    g: DVector<f64>,
    energy: f64,
}

impl Normal {
    fn new(n: usize) -> Normal {
        Normal {
            h: DMatrix::zeros(n, n),
            g: DVector::zeros(n),
            energy: 0.0,
        }
    }

    /// A residual `r` with gradient `row` (already weighted).
    fn add(&mut self, r: f64, row: &[f64]) {
        self.energy += r * r;
        for (i, &a) in row.iter().enumerate().filter(|(_, a)| **a != 0.0) {
            self.g[i] += a * r;
            for (j, &b) in row.iter().enumerate() {
                self.h[(i, j)] += a * b;
            }
        }
    }
}

/// `u . column` for every column.
fn project(u: DVec3, columns: &[DVec3]) -> Vec<f64> {
    columns.iter().map(|c| u.dot(*c)).collect()
}

/// The closest points of segments `[a0, a1]` and `[b0, b1]`: the parameters on each.
fn closest_on_segments(a0: DVec3, a1: DVec3, b0: DVec3, b1: DVec3) -> (f64, f64) {
    let (d1, d2, r) = (a1 - a0, b1 - b0, a0 - b0);
    let (a, e, f) = (d1.length_squared(), d2.length_squared(), d2.dot(r));
    if a <= 1e-18 && e <= 1e-18 {
        return (0.0, 0.0);
    }
    if a <= 1e-18 {
        return (0.0, (f / e).clamp(0.0, 1.0));
    }
    let c = d1.dot(r);
    if e <= 1e-18 {
        return ((-c / a).clamp(0.0, 1.0), 0.0);
    }
    let b = d1.dot(d2);
    let denom = a * e - b * b;
    let mut s = if denom > 1e-18 {
        ((b * f - c * e) / denom).clamp(0.0, 1.0)
    } else {
        0.0
    };
    let mut t = (b * s + f) / e;
    if t < 0.0 {
        t = 0.0;
        s = (-c / a).clamp(0.0, 1.0);
    } else if t > 1.0 {
        t = 1.0;
        s = ((b - c) / a).clamp(0.0, 1.0);
    }
    (s, t)
}

/// The closest point of segment `[a, b]` to `p`, as its parameter.
fn closest_on_segment(a: DVec3, b: DVec3, p: DVec3) -> f64 {
    let d = b - a;
    let l = d.length_squared();
    if l <= 1e-18 {
        0.0
    } else {
        ((p - a).dot(d) / l).clamp(0.0, 1.0)
    }
}

/// What an evaluation measured besides the energy.
#[derive(Default)]
struct Measured {
    terms: Terms,
    penetration: f64,
    self_penetration: f64,
}

impl Prepared<'_> {
    /// The energy at `c`, and with `normal` its normal equations.
    fn evaluate(
        &self,
        object: &Object,
        c: &Configuration,
        w: &Weights,
        mut normal: Option<&mut Normal>,
    ) -> Result<Measured> {
        let k = self.hand.forward(c)?;
        let n = 6 + c.q.len();
        let mut m = Measured::default();
        let mut add = |term: &mut f64, r: f64, row: &dyn Fn() -> Vec<f64>| {
            *term += r * r;
            if let Some(normal) = normal.as_deref_mut() {
                normal.add(r, &row());
            }
        };
        let mut wrench = [0.0f64; 6];
        let mut wrench_rows = vec![vec![0.0; n]; 6];
        for tip in &self.tips {
            let (x, jx) = k.point_jacobian(tip.body, tip.local);
            // Onto the region's tangent plane; along it only from farther than the
            // points' spacing.
            let r = object.local(x, true)?;
            let gap = x - r.point;
            let off = gap.dot(r.normal);
            // d off / dx = n - dp^T n + dn^T (x - p).
            let doff = r.normal - r.dpoint.transpose() * r.normal + r.dnormal.transpose() * gap;
            add(&mut m.terms.contact, w.contact * off, &|| {
                project(doff * w.contact, &jx)
            });
            let along = gap - r.normal * off;
            let slide = along.length() - object.spacing;
            if slide > 0.0 {
                let u = along / along.length();
                // d |along| / dx = (I - dp)^T u - off dn^T u (u is normal to n).
                let dslide =
                    (DMat3::IDENTITY - r.dpoint).transpose() * u - r.dnormal.transpose() * u * off;
                add(&mut m.terms.contact, w.contact * slide, &|| {
                    project(dslide * w.contact, &jx)
                });
            }
            let s = object.local(x, false)?;
            let (pad, jn) = normal_jacobian(&k, tip, &jx);
            for axis in [DVec3::X, DVec3::Y, DVec3::Z] {
                let value = w.facing * axis.dot(pad + s.normal);
                let through = s.dnormal.transpose() * axis;
                add(&mut m.terms.facing, value, &|| {
                    jn.iter()
                        .zip(&jx)
                        .map(|(a, b)| w.facing * (axis.dot(*a) + through.dot(*b)))
                        .collect()
                });
            }
            let force = -s.normal;
            let torque = (x - object.centre).cross(force) / object.radius;
            for d in 0..3 {
                wrench[d] += force[d];
                wrench[3 + d] += torque[d];
            }
            // d force = -dn dx; d torque = (dx x force + (x - c) x d force) / rho.
            for (col, v) in jx.iter().enumerate() {
                let dforce = -(s.dnormal * *v);
                let dt = (v.cross(force) + (x - object.centre).cross(dforce)) / object.radius;
                for d in 0..3 {
                    wrench_rows[d][col] += dforce[d];
                    wrench_rows[3 + d][col] += dt[d];
                }
            }
        }
        for d in 0..6 {
            let row: Vec<f64> = wrench_rows[d].iter().map(|v| v * w.closure).collect();
            add(&mut m.terms.closure, w.closure * wrench[d], &|| row.clone());
        }
        for (body, centre, radius, range) in &self.patches {
            // A patch whose bounding ball is outside the object and clear of its surface
            // has no point inside.
            if object.clear_of(k.point(*body, *centre), *radius + CLEARANCE) {
                continue;
            }
            for s in &self.surface[range.clone()] {
                let x = k.point(s.body, s.local);
                let (depth, outward) = object.signed_distance(x);
                if depth < CLEARANCE {
                    m.penetration = m.penetration.max(-depth);
                    add(
                        &mut m.terms.penetration,
                        w.penetration * (depth - CLEARANCE),
                        &|| {
                            let (_, jx) = k.point_jacobian(s.body, s.local);
                            project(outward * w.penetration, &jx)
                        },
                    );
                }
            }
        }
        for &(body, a, b, radius) in &self.cores {
            let (wa, wb) = (k.point(body, a), k.point(body, b));
            let reach = (0.5 * wa.distance(wb) + radius + CLEARANCE) as f32;
            let centre = (0.5 * (wa + wb)).as_vec3();
            for hit in object.tree.within_radius(centre, reach) {
                let p = object.points[hit.index as usize];
                let t = closest_on_segment(wa, wb, p);
                let s = wa.lerp(wb, t);
                let dist = p.distance(s);
                if dist < radius && dist > 1e-12 {
                    m.penetration = m.penetration.max(radius - dist);
                    let u = (p - s) / dist;
                    let local = a.lerp(b, t);
                    add(
                        &mut m.terms.penetration,
                        w.penetration * (radius - dist),
                        &|| {
                            let (_, js) = k.point_jacobian(body, local);
                            project(u * w.penetration, &js)
                        },
                    );
                }
            }
        }
        for &(i, j) in &self.pairs {
            let (bi, ai0, ai1, ri) = self.cores[i];
            let (bj, aj0, aj1, rj) = self.cores[j];
            let (wi0, wi1, wj0, wj1) = (
                k.point(bi, ai0),
                k.point(bi, ai1),
                k.point(bj, aj0),
                k.point(bj, aj1),
            );
            let (s, t) = closest_on_segments(wi0, wi1, wj0, wj1);
            let (pi, pj) = (wi0.lerp(wi1, s), wj0.lerp(wj1, t));
            let dist = pi.distance(pj);
            let overlap = ri + rj - dist;
            if overlap > 0.0 && dist > 1e-12 {
                m.self_penetration = m.self_penetration.max(overlap);
                let u = (pi - pj) / dist;
                add(
                    &mut m.terms.self_collision,
                    w.self_collision * overlap,
                    &|| {
                        let (_, ji) = k.point_jacobian(bi, ai0.lerp(ai1, s));
                        let (_, jj) = k.point_jacobian(bj, aj0.lerp(aj1, t));
                        ji.iter()
                            .zip(&jj)
                            .map(|(a, b)| -w.self_collision * u.dot(*a - *b))
                            .collect()
                    },
                );
            }
        }
        for tendon in &self.hand.tendons {
            let Some((lo, hi)) = tendon.range else {
                continue;
            };
            let length: f64 = tendon.terms.iter().map(|&(j, coef)| coef * c.q[j]).sum();
            let excess = if length > hi {
                length - hi
            } else if length < lo {
                length - lo
            } else {
                continue;
            };
            add(&mut m.terms.tendons, w.tendons * excess, &|| {
                let mut row = vec![0.0; n];
                for &(j, coef) in &tendon.terms {
                    row[6 + j] += w.tendons * coef;
                }
                row
            });
        }
        Ok(m)
    }
}

/// A fingertip's outward pad normal in the object frame and its derivative (the
/// difference of the point jacobians at `local + normal` and `local`: only rotations
/// turn it).
fn normal_jacobian(k: &Kinematics, tip: &SurfacePoint, jx: &[DVec3]) -> (DVec3, Vec<DVec3>) {
    let (tipped, jt) = k.point_jacobian(tip.body, tip.local + tip.normal);
    let pad = tipped - k.point(tip.body, tip.local);
    (pad, jt.iter().zip(jx).map(|(a, b)| *a - *b).collect())
}

/// The configuration moved by the step `delta` (translation, rotation vector about the
/// wrist origin, joints), joints clamped to their limits.
fn retract(hand: &Hand, c: &Configuration, delta: &DVector<f64>) -> Configuration {
    let dt = DVec3::new(delta[0], delta[1], delta[2]);
    let dtheta = DVec3::new(delta[3], delta[4], delta[5]);
    let turn = DQuat::from_scaled_axis(dtheta);
    let q: Vec<f64> =
        c.q.iter()
            .enumerate()
            .map(|(j, v)| v + delta[6 + j])
            .collect();
    Configuration {
        root: Frame::new(
            (turn * c.root.rotation).normalize(),
            c.root.translation + dt,
        ),
        q: hand.clamp(&q),
    }
}

/// Takes the joints at a limit that the descent direction pushes past it out of the step
/// (their rows and columns of the normal equations cleared): the projection would undo
/// their part of the step, and the rest of it would no longer lower the energy.
fn freeze_at_limits(hand: &Hand, q: &[f64], eq: &mut Normal) {
    for (j, joint) in hand.joints.iter().enumerate() {
        let Some((lo, hi)) = joint.range else {
            continue;
        };
        let i = 6 + j;
        // The descent direction is -g.
        let outward =
            (q[j] >= hi - 1e-12 && eq.g[i] < 0.0) || (q[j] <= lo + 1e-12 && eq.g[i] > 0.0);
        if outward {
            eq.h.row_mut(i).fill(0.0);
            eq.h.column_mut(i).fill(0.0);
            eq.h[(i, i)] = 1.0;
            eq.g[i] = 0.0;
        }
    }
}

/// Consecutive steps that each lower the energy by under a millionth end a descent.
const STALLED: usize = 5;

/// Minimises the energy from `start` by Levenberg-Marquardt: the result, its
/// measurements and the iterations taken.
fn descend(
    p: &Prepared,
    object: &Object,
    start: Configuration,
    options: &GraspOptions,
) -> Result<(Configuration, Measured, usize)> {
    let n = 6 + start.q.len();
    let mut c = start;
    let mut lambda = 1e-3;
    let mut current = p.evaluate(object, &c, &options.weights, None)?;
    let mut done = 0;
    let mut small = 0;
    for _ in 0..options.iterations {
        done += 1;
        crate::cancel::check()?;
        let mut eq = Normal::new(n);
        p.evaluate(object, &c, &options.weights, Some(&mut eq))?;
        freeze_at_limits(p.hand, &c.q, &mut eq);
        let mut improved = false;
        while lambda < 1e10 {
            let mut a = eq.h.clone();
            for i in 0..n {
                a[(i, i)] += lambda * (eq.h[(i, i)] + 1e-6);
            }
            let Some(chol) = a.cholesky() else {
                lambda *= 10.0;
                continue;
            };
            let delta = -chol.solve(&eq.g);
            let next = retract(p.hand, &c, &delta);
            let measured = p.evaluate(object, &next, &options.weights, None)?;
            if measured.terms.total() < current.terms.total() {
                let gain = current.terms.total() - measured.terms.total();
                small = if gain <= 1e-6 * current.terms.total().max(1e-12) {
                    small + 1
                } else {
                    0
                };
                c = next;
                current = measured;
                lambda = (lambda / 3.0).max(1e-9);
                improved = small < STALLED;
                break;
            }
            lambda *= 4.0;
        }
        if !improved {
            break;
        }
    }
    Ok((c, current, done))
}

/// A start: the palm `standoff` above a contact-region point drawn by contact value,
/// facing it, turned at random about the normal; flexion joints a little closed.
fn initial(
    p: &Prepared,
    object: &Object,
    rng: &mut Rng,
    options: &GraspOptions,
) -> Result<Configuration> {
    let hand = p.hand;
    let weights: Vec<f64> = object.region.iter().map(|&i| object.contact[i]).collect();
    let total: f64 = weights.iter().sum();
    let mut pick = rng.next_f64() * total;
    let mut at = object.region[0];
    for (&i, &w) in object.region.iter().zip(&weights) {
        at = i;
        pick -= w;
        if pick <= 0.0 {
            break;
        }
    }
    // The mean normal of the region around the point steadies the approach direction.
    let around = object
        .tree
        .knn(object.points[at].as_vec3(), 16.min(object.points.len()))?;
    let outward = around
        .iter()
        .map(|nb| object.normals[nb.index as usize])
        .sum::<DVec3>()
        .try_normalize()
        .unwrap_or(object.normals[at]);
    let q: Vec<f64> = hand
        .joints
        .iter()
        .map(|j| match j.range {
            Some((lo, hi)) if (0.5 * (lo + hi)).abs() >= super::surface::FLEXION_MIN => {
                let open = if lo.abs() <= hi.abs() { lo } else { hi };
                open + (0.1 + 0.25 * rng.next_f64()) * (hi - lo) * (lo + hi).signum()
            }
            // Abduction and the thumb's rotation anywhere in the middle of their range:
            // the starts differ in where the thumb opposes the fingers.
            Some((lo, hi)) => 0.5 * (lo + hi) + 0.6 * (hi - lo) * (rng.next_f64() - 0.5),
            None => j.reference,
        })
        .collect();
    let q = hand.clamp(&q);
    let rest = hand.forward(&Configuration {
        root: Frame::IDENTITY,
        q: q.clone(),
    })?;
    let (centre, facing) = match p.palm {
        Some((b, local, d)) => (rest.point(b, local), rest.bodies[b].rotation * d),
        None => {
            let tips: Vec<DVec3> = p.tips.iter().map(|t| rest.point(t.body, t.local)).collect();
            let mean = tips.iter().sum::<DVec3>() / tips.len() as f64;
            let pads = p
                .tips
                .iter()
                .map(|t| rest.bodies[t.body].rotation * t.normal)
                .sum::<DVec3>();
            (mean, pads.try_normalize().unwrap_or(DVec3::Z))
        }
    };
    let turn = DQuat::from_rotation_arc(facing, -outward);
    let roll = DQuat::from_axis_angle(outward, std::f64::consts::TAU * rng.next_f64());
    let rotation = (roll * turn).normalize();
    let mut c = Configuration {
        root: Frame::new(
            rotation,
            object.points[at] + outward * options.standoff - rotation * centre,
        ),
        q,
    };
    // A hand that starts inside the object rarely finds its way out (a finger through a
    // thin wall is pushed from both sides): back off along the approach until clear.
    for _ in 0..BACK_OFF_STEPS {
        if p.evaluate(object, &c, &options.weights, None)?.penetration <= 0.0 {
            break;
        }
        c.root = Frame::new(rotation, c.root.translation + outward * BACK_OFF);
    }
    Ok(c)
}

/// The joint targets that move every touching fingertip `squeeze` further into the
/// object (damped least squares on the joints alone), within the limits.
fn closing(
    p: &Prepared,
    object: &Object,
    c: &Configuration,
    tips: &[HandContact],
    squeeze: f64,
) -> Result<Vec<f64>> {
    let k = p.hand.forward(c)?;
    let nj = c.q.len();
    // Each finger closes by its own joints: those that move one fingertip alone (the
    // wrist's move them all, and would carry the object rather than press it).
    let jacobians: Vec<(DVec3, Vec<DVec3>)> = p
        .tips
        .iter()
        .map(|t| k.point_jacobian(t.body, t.local))
        .collect();
    let moves = |j: usize| {
        jacobians
            .iter()
            .filter(|(_, jx)| jx[6 + j].length_squared() > 0.0)
            .count()
    };
    let own: Vec<bool> = (0..nj).map(|j| moves(j) == 1).collect();
    let mut eq = Normal::new(nj);
    for ((x, jx), _) in jacobians.iter().zip(tips).filter(|(_, f)| f.touches) {
        let inward = -object.normals[object.nearest(*x)];
        for axis in [DVec3::X, DVec3::Y, DVec3::Z] {
            let row: Vec<f64> = (0..nj)
                .map(|j| if own[j] { axis.dot(jx[6 + j]) } else { 0.0 })
                .collect();
            eq.add(-axis.dot(inward) * squeeze, &row);
        }
    }
    let mut a = eq.h.clone();
    for i in 0..nj {
        a[(i, i)] += 1e-4;
    }
    let delta = a
        .cholesky()
        .map(|chol| -chol.solve(&eq.g))
        .unwrap_or_else(|| DVector::zeros(nj));
    Ok(p.hand.clamp(
        &c.q.iter()
            .zip(delta.iter())
            .map(|(q, d)| q + d)
            .collect::<Vec<_>>(),
    ))
}

/// Scores a configuration: fingertips, force closure of those that touch, agreement.
fn score(
    p: &Prepared,
    object: &Object,
    c: Configuration,
    measured: Measured,
    start: usize,
    options: &GraspOptions,
) -> Result<HandGrasp> {
    let k = p.hand.forward(&c)?;
    let top = object
        .contact
        .iter()
        .copied()
        .fold(f64::NEG_INFINITY, f64::max);
    let contacts: Vec<HandContact> = p
        .tips
        .iter()
        .map(|t| {
            let x = k.point(t.body, t.local);
            let (distance, _) = object.signed_distance(x);
            let i = object.nearest(x);
            HandContact {
                body: t.body,
                position: x,
                distance,
                contact: object.contact[i],
                touches: distance.abs() <= options.touch,
            }
        })
        .collect();
    let touching: Vec<&HandContact> = contacts.iter().filter(|f| f.touches).collect();
    let quality = if touching.len() >= 2 {
        let grasp = Grasp {
            contacts: touching
                .iter()
                .map(|f| Contact {
                    position: f.position.as_vec3(),
                    normal: (-object.normals[object.nearest(f.position)]).as_vec3(),
                })
                .collect(),
            friction: options.friction,
            torque_scale: None,
        };
        let frame = WrenchFrame {
            center: object.centre.as_vec3(),
            torque_scale: object.radius,
        };
        Some(quality(&grasp, &frame)?)
    } else {
        None
    };
    let agreement = if touching.is_empty() {
        0.0
    } else {
        touching.iter().map(|f| f.contact).sum::<f64>() / touching.len() as f64 / top
    };
    let close = closing(p, object, &c, &contacts, options.squeeze)?;
    Ok(HandGrasp {
        configuration: c,
        close,
        terms: measured.terms,
        penetration: measured.penetration,
        self_penetration: measured.self_penetration,
        contacts,
        quality,
        agreement,
        start,
        iterations: 0,
    })
}

impl HandGrasp {
    /// Whether the touching fingertips are in force closure.
    pub fn force_closure(&self) -> bool {
        self.quality.is_some_and(|q| q.closure.force_closure)
    }
}

/// The order in which results are preferred: grasps in force closure first, and among
/// them those within `max_penetration` of the surface; then, in closure, the larger
/// epsilon if within it and the shallower penetration if not; out of closure, the
/// lower energy.
fn better(a: &HandGrasp, b: &HandGrasp, max_penetration: f64) -> bool {
    let tier = |g: &HandGrasp| match (g.force_closure(), g.penetration <= max_penetration) {
        (true, true) => 2,
        (true, false) => 1,
        (false, _) => 0,
    };
    let epsilon = |g: &HandGrasp| g.quality.map_or(0.0, |q| q.epsilon.epsilon);
    match (tier(a), tier(b)) {
        (x, y) if x != y => x > y,
        (2, _) => epsilon(a) > epsilon(b),
        (1, _) => a.penetration < b.penetration,
        _ => a.terms.total() < b.terms.total(),
    }
}

impl Hand {
    /// A grasp of `object`: the best of `options.starts` descents (see the module
    /// documentation), deterministic for `options.seed`.
    pub fn grasp(&self, object: &Object, options: &GraspOptions) -> Result<HandGrasp> {
        options.check()?;
        let p = Prepared::new(self, options.spacing)?;
        let results = crate::parallel::map_indices(options.starts, |s| -> Result<HandGrasp> {
            let mut rng = Rng::new(
                options
                    .seed
                    .wrapping_mul(0x9e37_79b9)
                    .wrapping_add(s as u64),
            );
            let start = initial(&p, object, &mut rng, options)?;
            let (c, _, first) = descend(&p, object, start, options)?;
            // Then out of the object: the same descent with the penetration weighed
            // PUSH_OUT times more, from where the first one stopped.
            let mut out = *options;
            out.weights.penetration *= PUSH_OUT;
            let (c, _, second) = descend(&p, object, c, &out)?;
            let measured = p.evaluate(object, &c, &options.weights, None)?;
            let iterations = first + second;
            let mut g = score(&p, object, c, measured, s, options)?;
            g.iterations = iterations;
            Ok(g)
        });
        let mut best: Option<HandGrasp> = None;
        for r in results {
            let r = r?;
            if best
                .as_ref()
                .is_none_or(|b| better(&r, b, options.max_penetration))
            {
                best = Some(r);
            }
        }
        best.ok_or_else(|| Error::invalid("starts", "must be at least 1"))
    }

    /// The energy's terms at `c` (see the module documentation) and the energy's
    /// gradient, `2 J^T r`: one entry per parameter, ordered as
    /// [`Kinematics::point_jacobian`]'s columns.
    pub fn grasp_energy(
        &self,
        object: &Object,
        c: &Configuration,
        options: &GraspOptions,
    ) -> Result<(Terms, Vec<f64>)> {
        let p = Prepared::new(self, options.spacing)?;
        let mut eq = Normal::new(6 + c.q.len());
        let measured = p.evaluate(object, c, &options.weights, Some(&mut eq))?;
        Ok((measured.terms, eq.g.iter().map(|g| 2.0 * g).collect()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn closest_on_triangle_is_the_nearest_of_a_dense_sampling() {
        // Brute force: the nearest of the triangle's barycentric samples is at least as
        // far as the closest point, and within the samples' spacing of it.
        let mut rng = Rng::new(9);
        let v = |rng: &mut Rng| DVec3::new(rng.normal(), rng.normal(), rng.normal());
        for _ in 0..60 {
            let (a, b, c, p) = (v(&mut rng), v(&mut rng), v(&mut rng), 2.0 * v(&mut rng));
            let exact = closest_on_triangle(a, b, c, p).distance(p);
            let n = 200;
            let mut sampled = f64::INFINITY;
            for i in 0..=n {
                for j in 0..=n - i {
                    let (u, w) = (i as f64 / n as f64, j as f64 / n as f64);
                    sampled = sampled.min((a + (b - a) * u + (c - a) * w).distance(p));
                }
            }
            let spacing = [(b - a).length(), (c - a).length(), (c - b).length()]
                .into_iter()
                .fold(0.0, f64::max)
                / n as f64;
            assert!(exact <= sampled + 1e-12, "{exact} > {sampled}");
            assert!(
                sampled - exact <= spacing,
                "{sampled} - {exact} > {spacing}"
            );
        }
    }
}
