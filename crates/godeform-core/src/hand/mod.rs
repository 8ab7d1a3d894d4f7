//! Multi-fingered hands: the kinematic tree read from MJCF ([`mjcf`]), forward
//! kinematics with the derivatives of points on the links ([`kinematics`]), and the
//! surface as points with the contact candidates on pads and palm ([`surface`]), grasp
//! synthesis ([`grasp`]) and the posed hand as a mesh ([`mesh`]).
//!
//! Conventions: lengths in metres, angles in radians, a hand's frames as MuJoCo places
//! them in its file's world (`Hand` frame); a configuration puts that frame in the
//! object's with a rigid transform (the wrist pose) and sets every joint. Joints are
//! numbered in the file's order, which is MuJoCo's `qpos` order for hinge and slide
//! joints.

pub mod grasp;
pub mod kinematics;
pub mod mesh;
pub mod mjcf;
pub mod surface;

use std::ops::Range;

use glam::{DQuat, DVec3};

use crate::error::{Error, Result};

pub use grasp::{GraspOptions, HandContact, HandGrasp, Object, TERM_NAMES, Terms, Weights};
pub use kinematics::{Configuration, Frame, Kinematics};
pub use mjcf::{parse_hand, read_hand};
pub use surface::SurfacePoint;

/// A rigid link of the hand.
#[derive(Clone, Debug, PartialEq)]
pub struct Body {
    /// The MJCF name (may be empty).
    pub name: String,
    /// The parent body; `None` for the hand's root.
    pub parent: Option<usize>,
    /// The body frame's origin in the parent's frame, metres.
    pub pos: DVec3,
    /// The body frame's orientation in the parent's frame.
    pub quat: DQuat,
    /// Its joints, applied in order after the body's own frame.
    pub joints: Range<usize>,
}

/// How a joint moves its body.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum JointKind {
    /// A rotation about `axis` through `pos`, radians.
    Hinge,
    /// A translation along `axis`, metres.
    Slide,
}

/// A one-degree-of-freedom joint.
#[derive(Clone, Debug, PartialEq)]
pub struct Joint {
    /// The MJCF name (may be empty).
    pub name: String,
    /// The body it moves.
    pub body: usize,
    /// Hinge or slide.
    pub kind: JointKind,
    /// A point of the axis, in the body's frame.
    pub pos: DVec3,
    /// The unit axis, in the body's frame.
    pub axis: DVec3,
    /// The limits `(low, high)`, when the joint is limited.
    pub range: Option<(f64, f64)>,
    /// The value at which the joint leaves the body in its own frame (MJCF `ref`).
    pub reference: f64,
}

/// The shape of a geom, in the geom's frame (MuJoCo's: capsules and cylinders along z).
#[derive(Clone, Debug, PartialEq)]
pub enum Shape {
    /// A ball.
    Sphere {
        /// Radius, metres.
        radius: f64,
    },
    /// A cylinder of half-length `half` with hemispherical caps.
    Capsule {
        /// Radius, metres.
        radius: f64,
        /// Half the length of the cylinder part, metres.
        half: f64,
    },
    /// A flat-ended cylinder.
    Cylinder {
        /// Radius, metres.
        radius: f64,
        /// Half its length, metres.
        half: f64,
    },
    /// A box of half-sizes `half`.
    Box {
        /// Half-sizes along x, y, z, metres.
        half: DVec3,
    },
    /// An axis-aligned ellipsoid.
    Ellipsoid {
        /// Radii along x, y, z, metres.
        radii: DVec3,
    },
    /// A triangle mesh, its vertices in the geom's frame (scaled as the asset says).
    Mesh {
        /// Vertex positions, metres.
        vertices: Vec<DVec3>,
        /// Triangles as vertex indices.
        faces: Vec<[u32; 3]>,
    },
}

/// A shape fixed to a body.
#[derive(Clone, Debug, PartialEq)]
pub struct Geom {
    /// The MJCF name (may be empty).
    pub name: String,
    /// The body it is fixed to.
    pub body: usize,
    /// Its shape.
    pub shape: Shape,
    /// The geom frame's origin in the body's frame.
    pub pos: DVec3,
    /// The geom frame's orientation in the body's frame.
    pub quat: DQuat,
    /// Whether it takes part in collisions (`contype` or `conaffinity` nonzero), as
    /// against a visual-only geom.
    pub collides: bool,
    /// The MJCF visibility group.
    pub group: i32,
}

/// A marked frame on a body (fingertips, touch sensors).
#[derive(Clone, Debug, PartialEq)]
pub struct Site {
    /// The MJCF name (may be empty).
    pub name: String,
    /// The body it is fixed to.
    pub body: usize,
    /// Its origin in the body's frame.
    pub pos: DVec3,
    /// Its orientation in the body's frame.
    pub quat: DQuat,
}

/// A fixed tendon: the length `sum(coef * q[joint])`, held to `range` when limited. A
/// tight range couples joints (the Shadow Hand's distal and middle finger joints).
#[derive(Clone, Debug, PartialEq)]
pub struct Tendon {
    /// The MJCF name (may be empty).
    pub name: String,
    /// `(joint, coefficient)` terms.
    pub terms: Vec<(usize, f64)>,
    /// The limits of its length, when limited.
    pub range: Option<(f64, f64)>,
}

/// A hand: its bodies (the root first, every parent before its children), joints,
/// geoms, sites and fixed tendons.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Hand {
    /// The links.
    pub bodies: Vec<Body>,
    /// The joints, in the file's order.
    pub joints: Vec<Joint>,
    /// The shapes on the links.
    pub geoms: Vec<Geom>,
    /// The marked frames on the links.
    pub sites: Vec<Site>,
    /// The fixed tendons over the joints.
    pub tendons: Vec<Tendon>,
}

impl Hand {
    /// The index of the joint named `name`.
    pub fn joint(&self, name: &str) -> Option<usize> {
        self.joints.iter().position(|j| j.name == name)
    }

    /// The index of the body named `name`.
    pub fn body(&self, name: &str) -> Option<usize> {
        self.bodies.iter().position(|b| b.name == name)
    }

    /// The joint values closest to `q` within every joint's range (unlimited joints
    /// unchanged).
    pub fn clamp(&self, q: &[f64]) -> Vec<f64> {
        q.iter()
            .zip(&self.joints)
            .map(|(&v, j)| j.range.map_or(v, |(lo, hi)| v.clamp(lo, hi)))
            .collect()
    }

    /// Checks what the kinematics rely on: a root, parents before children, joints and
    /// tendons naming bodies and joints there are, and no geom without a size.
    pub(crate) fn check(&self) -> Result<()> {
        if self.joints.is_empty() {
            return Err(Error::invalid("hand", "has no joints"));
        }
        for (i, b) in self.bodies.iter().enumerate() {
            if b.parent.is_some_and(|p| p >= i) || (i > 0) != b.parent.is_some() {
                return Err(Error::invalid(
                    format!("body {}", b.name),
                    "is out of tree order",
                ));
            }
        }
        for j in &self.joints {
            if let Some((lo, hi)) = j.range
                && !(lo <= hi)
            {
                return Err(Error::invalid(
                    format!("joint {}", j.name),
                    format!("has limits that cannot be met: low {lo} above high {hi}"),
                ));
            }
        }
        for t in &self.tendons {
            // The lengths the joints' limits allow, against the tendon's range.
            let (mut lo, mut hi) = (0.0, 0.0);
            for &(j, coef) in &t.terms {
                let (a, b) = self.joints[j]
                    .range
                    .map_or((f64::NEG_INFINITY, f64::INFINITY), |(a, b)| {
                        (coef * a, coef * b)
                    });
                lo += a.min(b);
                hi += a.max(b);
            }
            if let Some((tlo, thi)) = t.range
                && (!(tlo <= thi) || tlo > hi || thi < lo)
            {
                return Err(Error::invalid(
                    format!("tendon {}", t.name),
                    format!(
                        "has a range [{tlo}, {thi}] that its joints' limits cannot meet (they allow [{lo}, {hi}])"
                    ),
                ));
            }
        }
        for g in &self.geoms {
            let sized = match &g.shape {
                Shape::Sphere { radius } => *radius > 0.0,
                Shape::Capsule { radius, half } | Shape::Cylinder { radius, half } => {
                    *radius > 0.0 && *half >= 0.0
                }
                Shape::Box { half } => half.min_element() > 0.0,
                Shape::Ellipsoid { radii } => radii.min_element() > 0.0,
                Shape::Mesh { vertices, faces } => !vertices.is_empty() && !faces.is_empty(),
            };
            if !sized {
                return Err(Error::invalid(
                    format!("geom \"{}\"", g.name),
                    "has no size (a zero radius, half-size or an empty mesh)",
                ));
            }
        }
        Ok(())
    }
}
