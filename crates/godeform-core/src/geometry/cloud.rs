//! Point clouds with optional per-point attributes, and batches of equally sized clouds.

use glam::Vec3;

use crate::error::{Error, Result};

/// Values of one extra per-point property, kept in the type it was read or made with
/// (a displacement as `F32`, a correspondence index as `U32`, a part label as `I32`...).
#[derive(Clone, Debug, PartialEq)]
pub enum Scalars {
    /// 8-bit unsigned values.
    U8(Vec<u8>),
    /// 32-bit signed values (PLY `char`, `short` and `int` are read into this).
    I32(Vec<i32>),
    /// 32-bit unsigned values (PLY `ushort` and `uint` are read into this).
    U32(Vec<u32>),
    /// 32-bit floats.
    F32(Vec<f32>),
    /// 64-bit floats.
    F64(Vec<f64>),
}

impl Scalars {
    /// Number of values.
    pub fn len(&self) -> usize {
        match self {
            Scalars::U8(v) => v.len(),
            Scalars::I32(v) => v.len(),
            Scalars::U32(v) => v.len(),
            Scalars::F32(v) => v.len(),
            Scalars::F64(v) => v.len(),
        }
    }

    /// Whether there are no values.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Value `i` as `f64` (exact for every stored type).
    pub fn get_f64(&self, i: usize) -> Option<f64> {
        match self {
            Scalars::U8(v) => v.get(i).map(|&x| f64::from(x)),
            Scalars::I32(v) => v.get(i).map(|&x| f64::from(x)),
            Scalars::U32(v) => v.get(i).map(|&x| f64::from(x)),
            Scalars::F32(v) => v.get(i).map(|&x| f64::from(x)),
            Scalars::F64(v) => v.get(i).copied(),
        }
    }
}

/// A named extra per-point property.
#[derive(Clone, Debug, PartialEq)]
pub struct Property {
    /// Property name as written in the file (e.g. `"dx"`, `"correspondence"`).
    pub name: String,
    /// One value per point.
    pub values: Scalars,
}

/// A point cloud: positions (metres or canonical-frame units) and optional per-point
/// normals, 8-bit RGB colours and extra named scalar properties, all of the same length.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct PointCloud {
    /// Point positions.
    pub positions: Vec<Vec3>,
    /// Unit normals, one per point.
    pub normals: Option<Vec<Vec3>>,
    /// RGB colours, one per point.
    pub colors: Option<Vec<[u8; 3]>>,
    /// Extra per-point properties.
    pub properties: Vec<Property>,
}

impl PointCloud {
    /// A cloud of bare positions.
    pub fn from_positions(positions: Vec<Vec3>) -> Self {
        PointCloud {
            positions,
            ..Default::default()
        }
    }

    /// Number of points.
    pub fn len(&self) -> usize {
        self.positions.len()
    }

    /// Whether the cloud has no points.
    pub fn is_empty(&self) -> bool {
        self.positions.is_empty()
    }

    /// The property called `name`, if there is one.
    pub fn property(&self, name: &str) -> Option<&Scalars> {
        self.properties
            .iter()
            .find(|p| p.name == name)
            .map(|p| &p.values)
    }

    /// Adds (or replaces) a property; its length must equal the number of points.
    pub fn set_property(&mut self, name: &str, values: Scalars) -> Result<()> {
        if values.len() != self.len() {
            return Err(Error::invalid(
                format!("property {name:?}"),
                format!("has {} values for {} points", values.len(), self.len()),
            ));
        }
        match self.properties.iter_mut().find(|p| p.name == name) {
            Some(p) => p.values = values,
            None => self.properties.push(Property {
                name: name.to_owned(),
                values,
            }),
        }
        Ok(())
    }

    /// Checks that every attribute has one entry per point and that positions are finite.
    pub fn validate(&self) -> Result<()> {
        crate::error::check_finite("positions", &self.positions)?;
        let n = self.len();
        let lengths = [
            ("normals", self.normals.as_ref().map(Vec::len)),
            ("colors", self.colors.as_ref().map(Vec::len)),
        ];
        for (what, len) in lengths {
            if let Some(len) = len.filter(|&len| len != n) {
                return Err(Error::invalid(
                    what,
                    format!("has {len} entries for {n} points"),
                ));
            }
        }
        for p in &self.properties {
            if p.values.len() != n {
                return Err(Error::invalid(
                    format!("property {:?}", p.name),
                    format!("has {} values for {n} points", p.values.len()),
                ));
            }
        }
        Ok(())
    }
}

/// A borrowed batch of `len() = B` clouds of `n` points each, stored contiguously as
/// `B x n x 3` (the layout of a C-contiguous `(B, n, 3)` array).
#[derive(Clone, Copy, Debug)]
pub struct Batch<'a> {
    points: &'a [Vec3],
    n: usize,
}

impl<'a> Batch<'a> {
    /// Views `points` as clouds of `n` points; `points.len()` must be a multiple of `n`.
    pub fn new(points: &'a [Vec3], n: usize) -> Result<Self> {
        if n == 0 || !points.len().is_multiple_of(n) {
            return Err(Error::invalid(
                "batch",
                format!("{} points cannot be split into clouds of {n}", points.len()),
            ));
        }
        Ok(Batch { points, n })
    }

    /// Number of clouds B.
    pub fn len(&self) -> usize {
        self.points.len() / self.n
    }

    /// Whether the batch holds no cloud.
    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }

    /// Points per cloud.
    pub fn points_per_cloud(&self) -> usize {
        self.n
    }

    /// Cloud `b`.
    pub fn cloud(&self, b: usize) -> &'a [Vec3] {
        &self.points[b * self.n..(b + 1) * self.n]
    }

    /// `f(a_i, b_i)` for the matching clouds of `self` and `other`, in parallel; an error
    /// names the batch element it came from.
    pub fn zip_map<T, F>(&self, other: &Batch<'_>, f: F) -> Result<Vec<T>>
    where
        T: Send,
        F: Fn(&[Vec3], &[Vec3]) -> Result<T> + Sync + Send,
    {
        self.zip_map_at_most(other, usize::MAX, f)
    }

    /// [`Batch::zip_map`] with at most `at_once` elements in flight (each at least 1): for
    /// work whose memory is budgeted for the whole call.
    pub fn zip_map_at_most<T, F>(&self, other: &Batch<'_>, at_once: usize, f: F) -> Result<Vec<T>>
    where
        T: Send,
        F: Fn(&[Vec3], &[Vec3]) -> Result<T> + Sync + Send,
    {
        if self.len() != other.len() {
            return Err(Error::invalid(
                "batch",
                format!("{} clouds in A but {} in B", self.len(), other.len()),
            ));
        }
        let at_once = at_once.max(1);
        let mut out = Vec::with_capacity(self.len());
        for start in (0..self.len()).step_by(at_once) {
            let count = at_once.min(self.len() - start);
            let results = crate::parallel::map_indices(count, |k| {
                let i = start + k;
                f(self.cloud(i), other.cloud(i))
                    .map_err(|e| Error::invalid(format!("batch element {i}"), e.to_string()))
            });
            for r in results {
                out.push(r?);
            }
        }
        Ok(out)
    }

    /// The clouds in order.
    pub fn iter(&self) -> impl Iterator<Item = &'a [Vec3]> + 'a {
        self.points.chunks_exact(self.n)
    }
}

/// Reinterprets a flat `[x0, y0, z0, x1, ...]` slice as points, without copying.
pub fn points_from_flat(flat: &[f32]) -> Result<&[Vec3]> {
    if !flat.len().is_multiple_of(3) {
        return Err(Error::invalid(
            "points",
            format!("{} floats is not a multiple of 3", flat.len()),
        ));
    }
    Ok(bytemuck::cast_slice(flat))
}

/// The flat `[x0, y0, z0, x1, ...]` view of points, without copying.
pub fn flat_from_points(points: &[Vec3]) -> &[f32] {
    bytemuck::cast_slice(points)
}
