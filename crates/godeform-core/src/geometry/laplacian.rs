//! Laplacian energy: how much the deformation changes the Laplacian coordinates
//! `delta_i(X) = sum_j w_ij (x_i - x_j)` of a graph ([`Graph`]):
//! `E(X') = (1 / N) sum_i |delta_i(X') - delta_i(X)|^2` (squared L2, mean over points).
//! With no rest shape, `delta_i(X) = 0` and E is a pure smoothness energy.

use glam::{DVec3, Vec3};

use crate::error::{Error, Result, check_cloud};
use crate::geometry::graph::{Energy, Graph};

/// The Laplacian coordinates `delta_i(X)` of `points` on `graph`, in f64.
pub fn laplacian_coordinates(graph: &Graph, points: &[Vec3]) -> Result<Vec<DVec3>> {
    graph.check_len("points", points.len())?;
    Ok((0..points.len())
        .map(|i| {
            let xi = points[i].as_dvec3();
            graph
                .edges(i)
                .map(|(j, w)| w * (xi - points[j].as_dvec3()))
                .sum()
        })
        .collect())
}

/// The Laplacian energy of `deformed` relative to `rest` (or to zero Laplacian
/// coordinates when `rest` is `None`), and its gradient
/// `dE/dx'_k = (2 / N) (L^T (L X' - L X))_k`.
pub fn laplacian_energy(graph: &Graph, rest: Option<&[Vec3]>, deformed: &[Vec3]) -> Result<Energy> {
    check_cloud("deformed points", deformed)?;
    let mut residual = laplacian_coordinates(graph, deformed)?;
    if let Some(rest) = rest {
        check_cloud("rest points", rest)?;
        if rest.len() != deformed.len() {
            return Err(Error::invalid(
                "rest points",
                format!("has {} points, deformed has {}", rest.len(), deformed.len()),
            ));
        }
        for (r, d) in residual.iter_mut().zip(laplacian_coordinates(graph, rest)?) {
            *r -= d;
        }
    }
    let n = deformed.len() as f64;
    let value = residual.iter().map(|r| r.length_squared()).sum::<f64>() / n;
    let mut gradient = vec![DVec3::ZERO; deformed.len()];
    for (i, r) in residual.iter().enumerate() {
        for (j, w) in graph.edges(i) {
            let g = (2.0 / n) * w * *r;
            gradient[i] += g;
            gradient[j] -= g;
        }
    }
    Ok(Energy {
        value,
        gradient: gradient.into_iter().map(|g| g.as_vec3()).collect(),
    })
}
