//! The canonical object frame: y up, centred at the bounding-box centre, scaled so that
//! the bounding-box diagonal is 1 (the ShapeNetCore v2 convention).

use glam::Vec3;

use crate::error::{Error, Result};

/// An axis-aligned bounding box.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Aabb {
    /// Smallest corner.
    pub min: Vec3,
    /// Largest corner.
    pub max: Vec3,
}

impl Aabb {
    /// The bounding box of `points`; an error if it is empty or not finite.
    pub fn of(points: &[Vec3]) -> Result<Aabb> {
        crate::error::check_cloud("points", points)?;
        let (min, max) = points.iter().fold(
            (Vec3::splat(f32::INFINITY), Vec3::splat(f32::NEG_INFINITY)),
            |(lo, hi), &p| (lo.min(p), hi.max(p)),
        );
        Ok(Aabb { min, max })
    }

    /// Centre of the box.
    pub fn center(&self) -> Vec3 {
        0.5 * (self.min + self.max)
    }

    /// Length of the diagonal.
    pub fn diagonal(&self) -> f32 {
        (self.max - self.min).length()
    }
}

/// A similarity `p_canonical = scale * (p_input - center)`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CanonicalFrame {
    /// The input-frame point that maps to the origin.
    pub center: Vec3,
    /// Multiplier from input units to canonical units.
    pub scale: f32,
}

impl CanonicalFrame {
    /// The frame that puts the bounding box of `points` at the origin with diagonal 1.
    /// An error for an empty, non-finite or single-point (zero-diagonal) cloud.
    pub fn fit(points: &[Vec3]) -> Result<CanonicalFrame> {
        let aabb = Aabb::of(points)?;
        let diagonal = aabb.diagonal();
        if !(diagonal > 0.0 && diagonal.is_finite()) {
            return Err(Error::invalid(
                "points",
                "all points coincide: the bounding box has no size",
            ));
        }
        Ok(CanonicalFrame {
            center: aabb.center(),
            scale: 1.0 / diagonal,
        })
    }

    /// Maps an input-frame point to the canonical frame.
    pub fn to_canonical(&self, p: Vec3) -> Vec3 {
        (p - self.center) * self.scale
    }

    /// Maps a canonical-frame point back to the input frame.
    pub fn from_canonical(&self, p: Vec3) -> Vec3 {
        p / self.scale + self.center
    }

    /// Maps `points` to the canonical frame in place.
    pub fn apply(&self, points: &mut [Vec3]) {
        for p in points {
            *p = self.to_canonical(*p);
        }
    }
}

/// Moves `points` into the canonical frame in place and returns the frame used.
pub fn normalize(points: &mut [Vec3]) -> Result<CanonicalFrame> {
    let frame = CanonicalFrame::fit(points)?;
    frame.apply(points);
    Ok(frame)
}
