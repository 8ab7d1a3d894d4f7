//! Forward kinematics of a [`Hand`]: every body's frame for a wrist pose and joint
//! values, and the derivative of a point fixed to a body with respect to both.
//!
//! The derivative's columns are, in order: the wrist translation (x, y, z), a small
//! rotation `dtheta` of the whole hand about the wrist frame's origin in the object
//! frame (the wrist rotation becomes `exp(dtheta) R`), and every joint. A hinge moves a
//! point `p` of the bodies below it at `axis x (p - anchor)` per radian, a slide at
//! `axis` per metre.

use glam::{DMat3, DMat4, DQuat, DVec3};

use super::{Hand, JointKind};
use crate::error::{Error, Result};

/// A rigid transform, `x -> rotation * x + translation`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Frame {
    /// The rotation (unit quaternion).
    pub rotation: DQuat,
    /// The translation, metres.
    pub translation: DVec3,
}

impl Frame {
    /// The identity.
    pub const IDENTITY: Frame = Frame {
        rotation: DQuat::IDENTITY,
        translation: DVec3::ZERO,
    };

    /// The transform of `rotation` then `translation`.
    pub fn new(rotation: DQuat, translation: DVec3) -> Frame {
        Frame {
            rotation,
            translation,
        }
    }

    /// A 4 x 4 rigid transform (rotation orthonormal to 1e-6, last row 0 0 0 1).
    pub fn from_matrix(m: DMat4) -> Result<Frame> {
        let r = DMat3::from_mat4(m);
        let orthonormal = (r.transpose() * r - DMat3::IDENTITY)
            .to_cols_array()
            .iter()
            .all(|v| v.abs() < 1e-6)
            && r.determinant() > 0.0;
        if !m.is_finite() || !orthonormal || m.row(3) != glam::DVec4::W {
            return Err(Error::invalid(
                "pose",
                "is not a rigid transform (a rotation, a translation and the row 0 0 0 1)",
            ));
        }
        Ok(Frame::new(
            DQuat::from_mat3(&r).normalize(),
            m.w_axis.truncate(),
        ))
    }

    /// As a 4 x 4 matrix.
    pub fn to_matrix(&self) -> DMat4 {
        DMat4::from_rotation_translation(self.rotation, self.translation)
    }

    /// Where `p` (in this frame) lies outside it.
    pub fn apply(&self, p: DVec3) -> DVec3 {
        self.rotation * p + self.translation
    }

    /// `self` after `inner`: a frame given in `self`'s frame, expressed outside it.
    pub fn then(&self, inner: &Frame) -> Frame {
        Frame::new(
            (self.rotation * inner.rotation).normalize(),
            self.apply(inner.translation),
        )
    }
}

/// Where the hand is: its frame in the object's (the wrist pose) and every joint's value
/// (radians or metres, in [`Hand::joints`] order).
#[derive(Clone, Debug, PartialEq)]
pub struct Configuration {
    /// The hand's file frame in the object frame.
    pub root: Frame,
    /// One value per joint.
    pub q: Vec<f64>,
}

/// The frames of a configuration, and what its derivatives need.
#[derive(Clone, Debug)]
pub struct Kinematics {
    /// Every body's frame in the object frame.
    pub bodies: Vec<Frame>,
    /// Every joint's axis in the object frame (unit).
    pub axes: Vec<DVec3>,
    /// A point of every joint's axis in the object frame.
    pub anchors: Vec<DVec3>,
    kinds: Vec<JointKind>,
    /// The joints that move each body: its ancestors' and its own.
    chains: Vec<Vec<usize>>,
    root: DVec3,
}

impl Hand {
    /// The frames of every body at `c`. `c.q` must hold one finite value per joint.
    pub fn forward(&self, c: &Configuration) -> Result<Kinematics> {
        if c.q.len() != self.joints.len() {
            return Err(Error::invalid(
                "joint values",
                format!(
                    "{} given, the hand has {} joints",
                    c.q.len(),
                    self.joints.len()
                ),
            ));
        }
        if let Some(i) = c.q.iter().position(|v| !v.is_finite()) {
            return Err(Error::invalid(
                format!("joint {}", self.joints[i].name),
                "has a value that is not finite",
            ));
        }
        let mut bodies = Vec::with_capacity(self.bodies.len());
        let mut chains: Vec<Vec<usize>> = Vec::with_capacity(self.bodies.len());
        let (mut axes, mut anchors) = (
            vec![DVec3::ZERO; self.joints.len()],
            vec![DVec3::ZERO; self.joints.len()],
        );
        for b in &self.bodies {
            let (parent, mut chain) = match b.parent {
                Some(p) => (bodies[p], chains[p].clone()),
                None => (c.root, Vec::new()),
            };
            let mut frame = parent.then(&Frame::new(b.quat, b.pos));
            for j in b.joints.clone() {
                let joint = &self.joints[j];
                let value = c.q[j] - joint.reference;
                let motion = match joint.kind {
                    JointKind::Hinge => {
                        let r = DQuat::from_axis_angle(joint.axis, value);
                        Frame::new(r, joint.pos - r * joint.pos)
                    }
                    JointKind::Slide => Frame::new(DQuat::IDENTITY, joint.axis * value),
                };
                axes[j] = frame.rotation * joint.axis;
                anchors[j] = frame.apply(joint.pos);
                frame = frame.then(&motion);
                chain.push(j);
            }
            bodies.push(frame);
            chains.push(chain);
        }
        Ok(Kinematics {
            bodies,
            axes,
            anchors,
            kinds: self.joints.iter().map(|j| j.kind).collect(),
            chains,
            root: c.root.translation,
        })
    }
}

impl Kinematics {
    /// The point `local` of body `body`, in the object frame.
    pub fn point(&self, body: usize, local: DVec3) -> DVec3 {
        self.bodies[body].apply(local)
    }

    /// The point `local` of body `body` in the object frame and its derivative: one
    /// column per parameter, `6 + joints` of them (the module documentation gives the
    /// order).
    pub fn point_jacobian(&self, body: usize, local: DVec3) -> (DVec3, Vec<DVec3>) {
        let p = self.point(body, local);
        let mut columns = vec![DVec3::ZERO; 6 + self.axes.len()];
        columns[0] = DVec3::X;
        columns[1] = DVec3::Y;
        columns[2] = DVec3::Z;
        let arm = p - self.root;
        for (k, axis) in [DVec3::X, DVec3::Y, DVec3::Z].into_iter().enumerate() {
            columns[3 + k] = axis.cross(arm);
        }
        for &j in &self.chains[body] {
            columns[6 + j] = match self.kinds[j] {
                JointKind::Hinge => self.axes[j].cross(p - self.anchors[j]),
                JointKind::Slide => self.axes[j],
            };
        }
        (p, columns)
    }
}
