//! As-rigid-as-possible energy (Sorkine and Alexa 2007) on a [`Graph`]:
//! `E(X') = (1 / N) sum_i sum_j w_ij |(x'_i - x'_j) - R_i (x_i - x_j)|^2`,
//! with each `R_i` the rotation that minimises vertex i's term: from the SVD
//! `S_i = sum_j w_ij e_ij e'_ij^T = U S V^T`, `R_i = V U^T`, and when that is a
//! reflection, the column of U with the smallest singular value is negated first.
//! All 3x3 work is done in f64 (a float32 SVD of small covariances gives wrong rotations).

use glam::{DMat3, DVec3, Vec3};
use nalgebra::Matrix3;

use crate::error::{Error, Result, check_cloud};
use crate::geometry::graph::{Energy, Graph};

/// The ARAP energy, its gradient and the optimal rotations.
#[derive(Clone, Debug, PartialEq)]
pub struct Arap {
    /// Energy and gradient. The gradient holds the rotations fixed, which is the exact
    /// gradient because each `R_i` minimises the energy (envelope theorem).
    pub energy: Energy,
    /// `R_i` per vertex, mapping rest edge vectors to deformed ones.
    pub rotations: Vec<DMat3>,
}

/// The rotation `R` maximising `trace(R S)` for `S = sum_j w_ij e_ij e'_ij^T` (so that `R e`
/// best fits `e'`): `R = V U^T` from `S = U S V^T`, with the reflection fix.
pub fn fit_rotation(s: DMat3) -> DMat3 {
    let m = Matrix3::from_column_slice(&s.to_cols_array());
    let svd = m.svd(true, true);
    let (Some(mut u), Some(v_t)) = (svd.u, svd.v_t) else {
        return DMat3::IDENTITY;
    };
    let v = v_t.transpose();
    if (v * u.transpose()).determinant() < 0.0 {
        let smallest = svd.singular_values.imin();
        for x in u.column_mut(smallest).iter_mut() {
            *x = -*x;
        }
    }
    let r = v * u.transpose();
    DMat3::from_cols_slice(r.as_slice())
}

/// The ARAP energy of `deformed` relative to `rest` on `graph`.
pub fn arap_energy(graph: &Graph, rest: &[Vec3], deformed: &[Vec3]) -> Result<Arap> {
    check_cloud("rest points", rest)?;
    check_cloud("deformed points", deformed)?;
    if rest.len() != deformed.len() {
        return Err(Error::invalid(
            "rest points",
            format!("has {} points, deformed has {}", rest.len(), deformed.len()),
        ));
    }
    graph.check_len("rest points", rest.len())?;
    let edge = |i: usize, j: usize| {
        (
            rest[i].as_dvec3() - rest[j].as_dvec3(),
            deformed[i].as_dvec3() - deformed[j].as_dvec3(),
        )
    };
    let rotations = crate::parallel::map_indices(rest.len(), |i| {
        let mut s = DMat3::ZERO;
        for (j, w) in graph.edges(i) {
            let (e, e2) = edge(i, j);
            // Outer product e e'^T: column c is e * e'[c].
            s += DMat3::from_cols(e * (w * e2.x), e * (w * e2.y), e * (w * e2.z));
        }
        fit_rotation(s)
    });
    let n = rest.len() as f64;
    let mut value = 0.0;
    let mut gradient = vec![DVec3::ZERO; rest.len()];
    for (i, r) in rotations.iter().enumerate() {
        for (j, w) in graph.edges(i) {
            let (e, e2) = edge(i, j);
            let residual = e2 - *r * e;
            value += w * residual.length_squared();
            let g = (2.0 / n) * w * residual;
            gradient[i] += g;
            gradient[j] -= g;
        }
    }
    Ok(Arap {
        energy: Energy {
            value: value / n,
            gradient: gradient.into_iter().map(|g| g.as_vec3()).collect(),
        },
        rotations,
    })
}
