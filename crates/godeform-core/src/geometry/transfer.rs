//! Moving what is known on a template onto a deformed shape: per-point attributes go
//! through the deformation's correspondence (point i of the result is template point
//! `template_index[i]`), and from there onto any other cloud by nearest neighbours.

use crate::Vec3;
use crate::error::{Error, Result};
use crate::geometry::cloud::Scalars;

/// `values` (one per template point) for each point of a deformed shape whose points are
/// template points `template_index`.
pub fn by_correspondence(values: &Scalars, template_index: &[u32]) -> Result<Scalars> {
    let n = values.len();
    if let Some(&bad) = template_index.iter().find(|&&i| i as usize >= n) {
        return Err(Error::invalid(
            "template index",
            format!("{bad} is not a point of the {n}-point template"),
        ));
    }
    Ok(pick(values, template_index))
}

/// `values` (one per point of `from`) carried onto each point of `to` from its nearest
/// point of `from` (exact, ties to the lower index).
pub fn by_nearest(values: &Scalars, from: &[Vec3], to: &[Vec3]) -> Result<Scalars> {
    if values.len() != from.len() {
        return Err(Error::invalid(
            "attributes",
            format!("{} values for {} points", values.len(), from.len()),
        ));
    }
    let nearest = crate::geometry::neighbors::knn(from, to, 1)?;
    Ok(pick(values, &nearest.indices))
}

fn pick(values: &Scalars, index: &[u32]) -> Scalars {
    fn take<T: Copy>(v: &[T], index: &[u32]) -> Vec<T> {
        index.iter().map(|&i| v[i as usize]).collect()
    }
    match values {
        Scalars::U8(v) => Scalars::U8(take(v, index)),
        Scalars::I32(v) => Scalars::I32(take(v, index)),
        Scalars::U32(v) => Scalars::U32(take(v, index)),
        Scalars::F32(v) => Scalars::F32(take(v, index)),
        Scalars::F64(v) => Scalars::F64(take(v, index)),
    }
}

/// Keypoints given as positions on the template (`name -> xyz`) moved with the
/// deformation: each snaps to its nearest template point, whose deformed position it
/// takes. Returns `(name, template point, deformed position)`.
pub fn keypoints(
    named: &[(String, Vec3)],
    template: &[Vec3],
    deformed: &[Vec3],
) -> Result<Vec<(String, u32, Vec3)>> {
    if template.len() != deformed.len() {
        return Err(Error::invalid(
            "deformed points",
            format!(
                "{} points for a {}-point template",
                deformed.len(),
                template.len()
            ),
        ));
    }
    let at: Vec<Vec3> = named.iter().map(|(_, p)| *p).collect();
    crate::error::check_finite("keypoints", &at)?;
    let nearest = crate::geometry::neighbors::knn(template, &at, 1)?;
    Ok(named
        .iter()
        .zip(&nearest.indices)
        .map(|((name, _), &i)| (name.clone(), i, deformed[i as usize]))
        .collect())
}
