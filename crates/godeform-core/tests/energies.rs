use glam::{DMat3, DVec3, Quat};
use godeform_core::geometry::arap::{arap_energy, fit_rotation};
use godeform_core::geometry::graph::{Energy, Graph};
use godeform_core::geometry::laplacian::laplacian_energy;
use godeform_core::rng::Rng;
use godeform_core::{TriMesh, Vec3};
use proptest::prelude::*;

use crate::common::{check_gradient, random_cloud};

/// A bumpy grid mesh of `side x side` vertices.
fn grid_mesh(rng: &mut Rng, side: usize) -> TriMesh {
    let mut positions = Vec::new();
    for i in 0..side {
        for j in 0..side {
            let h = rng.next_f64() as f32 * 0.05;
            positions.push(Vec3::new(i as f32 * 0.1, h, j as f32 * 0.1));
        }
    }
    let mut faces = Vec::new();
    for i in 0..side - 1 {
        for j in 0..side - 1 {
            let v = (i * side + j) as u32;
            let s = side as u32;
            faces.push([v, v + 1, v + s]);
            faces.push([v + 1, v + s + 1, v + s]);
        }
    }
    TriMesh::new(positions, faces)
}

fn perturb(rng: &mut Rng, points: &[Vec3], amount: f32) -> Vec<Vec3> {
    points
        .iter()
        .map(|&p| {
            p + amount
                * Vec3::new(
                    rng.normal() as f32,
                    rng.normal() as f32,
                    rng.normal() as f32,
                )
        })
        .collect()
}

fn rigid(points: &[Vec3], seed: u64) -> Vec<Vec3> {
    let mut rng = Rng::new(seed);
    let q = Quat::from_xyzw(
        rng.normal() as f32,
        rng.normal() as f32,
        rng.normal() as f32,
        rng.normal() as f32,
    )
    .normalize();
    let t = Vec3::new(0.3, -1.2, 2.0);
    points.iter().map(|&p| q * p + t).collect()
}

/// Random (rest, deformed) pairs on a k-NN graph of a cloud and on a cotangent graph of
/// a bumpy grid mesh.
fn energy_cases(seed: u64) -> Vec<(Graph, Vec<Vec3>, Vec<Vec3>)> {
    let mut rng = Rng::new(seed);
    let rest = random_cloud(&mut rng, 50, 1.0, 0.0);
    let deformed = perturb(&mut rng, &rest, 0.05);
    let mesh = grid_mesh(&mut rng, 6);
    let mesh_deformed = perturb(&mut rng, mesh.positions(), 0.02);
    vec![
        (Graph::knn(&rest, 8).unwrap(), rest, deformed),
        (
            Graph::cotangent(&mesh).unwrap(),
            mesh.positions().to_vec(),
            mesh_deformed,
        ),
    ]
}

#[test]
fn laplacian_gradient_matches_finite_differences() {
    for (graph, rest, deformed) in energy_cases(10) {
        for r in [Some(&rest[..]), None] {
            let Energy { value, gradient } = laplacian_energy(&graph, r, &deformed).unwrap();
            assert!(value > 0.0);
            check_gradient(
                |x| laplacian_energy(&graph, r, x).unwrap().value,
                &deformed,
                &gradient,
            );
        }
    }
}

#[test]
fn arap_gradient_matches_finite_differences() {
    for (graph, rest, deformed) in energy_cases(11) {
        let arap = arap_energy(&graph, &rest, &deformed).unwrap();
        assert!(arap.energy.value > 0.0);
        let energy = |x: &[Vec3]| arap_energy(&graph, &rest, x).unwrap().energy.value;
        check_gradient(energy, &deformed, &arap.energy.gradient);
    }
}

#[test]
fn fitted_rotations_are_proper_and_optimal() {
    let mut rng = Rng::new(12);
    for _ in 0..200 {
        let s = DMat3::from_cols_array(&std::array::from_fn(|_| rng.normal()));
        let r = fit_rotation(s);
        assert!((r.determinant() - 1.0).abs() < 1e-9);
        assert!((r * r.transpose() - DMat3::IDENTITY).abs_diff_eq(DMat3::ZERO, 1e-9));
        // trace(R S) is at least that of random rotations nearby.
        let trace = |m: DMat3| m.x_axis.x + m.y_axis.y + m.z_axis.z;
        let best = trace(r * s);
        for _ in 0..20 {
            let axis = DVec3::new(rng.normal(), rng.normal(), rng.normal()).normalize();
            let other = DMat3::from_axis_angle(axis, 0.1 * rng.normal()) * r;
            assert!(trace(other * s) <= best + 1e-12);
        }
    }
}

#[test]
fn graphs_and_bad_input() {
    let mut rng = Rng::new(13);
    let points = random_cloud(&mut rng, 30, 1.0, 0.0);
    assert!(Graph::knn(&points, 0).is_err());
    assert!(Graph::knn(&points, 30).is_err());
    let graph = Graph::knn(&points, 5).unwrap();
    assert!(laplacian_energy(&graph, None, &points[..29]).is_err());
    assert!(arap_energy(&graph, &points, &points[..29]).is_err());
    let mut nan = points.clone();
    nan[4].z = f32::NAN;
    assert!(arap_energy(&graph, &points, &nan).is_err());
    // A degenerate (zero-area) face is named.
    let mut mesh = grid_mesh(&mut rng, 3);
    mesh.faces.push([0, 1, 1]);
    let err = Graph::cotangent(&mesh).unwrap_err().to_string();
    assert!(
        err.contains(&format!("face {}", mesh.faces.len() - 1)),
        "{err}"
    );
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(32))]
    #[test]
    fn arap_vanishes_under_rigid_motion(seed in any::<u64>(), n in 12usize..80, k in 3usize..10) {
        let mut rng = Rng::new(seed);
        let rest = random_cloud(&mut rng, n, 1.0, 0.0);
        let moved = rigid(&rest, seed ^ 1);
        let graph = Graph::knn(&rest, k).unwrap();
        let arap = arap_energy(&graph, &rest, &moved).unwrap();
        prop_assert!(arap.energy.value < 1e-10, "energy {}", arap.energy.value);
        // So does the Laplacian energy under a translation, and the smoothness energy of a constant field.
        let shifted: Vec<Vec3> = rest.iter().map(|&p| p + Vec3::new(1.0, 2.0, 3.0)).collect();
        prop_assert!(laplacian_energy(&graph, Some(&rest), &shifted).unwrap().value < 1e-10);
        let constant = vec![Vec3::new(0.5, -0.25, 2.0); n];
        let flat = laplacian_energy(&graph, None, &constant).unwrap();
        prop_assert_eq!(flat.value, 0.0);
        prop_assert!(flat.gradient.iter().all(|g| *g == Vec3::ZERO));
    }
}
