use glam::{DVec3, Quat};
use godeform_core::data::shapes::{Category, generate};
use godeform_core::geometry::arap::arap_energy;
use godeform_core::geometry::chamfer::{ChamferOptions, chamfer};
use godeform_core::geometry::graph::Graph;
use godeform_core::geometry::mesh_deform::{BoundMesh, MeshDeformOptions};
use godeform_core::geometry::sampling::sample_surface;
use godeform_core::rng::Rng;
use godeform_core::{TriMesh, Vec3};

/// A closed box of 8 vertices and 12 faces, centred at the origin with sides `s`.
fn cuboid(s: Vec3) -> TriMesh {
    let h = 0.5 * s;
    let positions = (0..8)
        .map(|i| {
            Vec3::new(
                if i & 1 == 0 { -h.x } else { h.x },
                if i & 2 == 0 { -h.y } else { h.y },
                if i & 4 == 0 { -h.z } else { h.z },
            )
        })
        .collect();
    let faces = vec![
        [0, 2, 1],
        [1, 2, 3],
        [4, 5, 6],
        [5, 7, 6], // z faces
        [0, 1, 4],
        [1, 5, 4],
        [2, 6, 3],
        [3, 6, 7], // y faces
        [0, 4, 2],
        [2, 4, 6],
        [1, 3, 5],
        [3, 7, 5], // x faces
    ];
    TriMesh::new(positions, faces)
}

fn samples(mesh: &TriMesh, n: usize, seed: u64) -> Vec<Vec3> {
    sample_surface(mesh, n, seed).unwrap().positions
}

fn random_rotation(rng: &mut Rng) -> Quat {
    let mut c = || rng.normal() as f32;
    Quat::from_xyzw(c(), c(), c(), c()).normalize()
}

/// The farthest any vertex of `moved` lies from `expected` of its rest position.
fn farthest(moved: &TriMesh, bound: &BoundMesh, expected: impl Fn(Vec3) -> Vec3) -> f32 {
    moved
        .positions()
        .iter()
        .zip(bound.mesh().positions())
        .map(|(x, &v)| x.distance(expected(v)))
        .fold(0.0, f32::max)
}

#[test]
fn undeformed_points_leave_the_mesh_where_it_is() {
    for category in [Category::Chair, Category::Mug, Category::Airplane] {
        let shape = generate(category, 3).unwrap();
        let points = samples(&shape.mesh, 1024, 1);
        let bound = BoundMesh::bind(&shape.mesh, &points, MeshDeformOptions::default()).unwrap();
        let out = bound.deform(&points).unwrap();
        let moved = farthest(&out.mesh, &bound, |v| v);
        assert!(moved < 1e-4, "{category:?}: a vertex moved {moved}");
        assert_eq!(bound.parents().len(), bound.mesh().faces.len());
    }
}

#[test]
fn a_rigid_motion_of_the_points_moves_the_mesh_rigidly() {
    let mut rng = Rng::new(7);
    for seed in 0..3 {
        let shape = generate(Category::Chair, seed).unwrap();
        let points = samples(&shape.mesh, 1024, seed);
        let bound = BoundMesh::bind(&shape.mesh, &points, MeshDeformOptions::default()).unwrap();
        let (q, t) = (random_rotation(&mut rng), Vec3::new(0.2, -0.1, 0.3));
        let moved: Vec<Vec3> = points.iter().map(|&p| q * p + t).collect();
        let out = bound.deform(&moved).unwrap();
        let worst = farthest(&out.mesh, &bound, |v| q * v + t);
        assert!(worst < 1e-4, "seed {seed}: {worst} from the rigid motion");
    }
}

/// The result against the energy computed independently: the core's ARAP energy (its
/// gradient, scaled back from its mean over vertices) plus the points' term, on random
/// smooth deformations of a connected mesh with no pull (anchor 0).
#[test]
fn the_result_is_a_stationary_point_of_the_energy() {
    let mut rng = Rng::new(11);
    for case in 0..3 {
        let mesh = cuboid(Vec3::new(1.0, 0.3, 0.2));
        let points = samples(&mesh, 300, case);
        let options = MeshDeformOptions {
            anchor: 0.0,
            iterations: 500,
            tolerance: 1e-12,
            rigidity: 0.5 + case as f64,
            ..MeshDeformOptions::default()
        };
        let bound = BoundMesh::bind(&mesh, &points, options).unwrap();
        let (a, b) = (rng.normal() as f32 * 0.3, rng.normal() as f32 * 0.3);
        let deformed: Vec<Vec3> = points
            .iter()
            .map(|p| *p + Vec3::new(0.0, a * p.x * p.x, b * p.x * p.z))
            .collect();
        let out = bound.deform(&deformed).unwrap();
        let rest = bound.mesh();
        // Every edge of a face once, weight 1.
        let mut unique = std::collections::BTreeSet::new();
        for f in &rest.faces {
            for (a, b) in [(f[0], f[1]), (f[1], f[2]), (f[2], f[0])] {
                unique.insert((a.min(b), a.max(b)));
            }
        }
        let edges: Vec<(u32, u32, f64)> = unique.into_iter().map(|(a, b)| (a, b, 1.0)).collect();
        let graph = Graph::from_symmetric_edges(rest.vertices.len(), &edges);
        let x = out.mesh.positions();
        let arap = arap_energy(&graph, rest.positions(), x).unwrap();
        let n = x.len() as f64;
        let mut gradient: Vec<DVec3> = arap
            .energy
            .gradient
            .iter()
            .map(|g| options.rigidity * n * g.as_dvec3())
            .collect();
        let mut data = 0.0;
        for (binding, target) in bound.bindings().iter().zip(&deformed) {
            let at: DVec3 = (0..3)
                .map(|c| binding.weights[c] * x[binding.vertices[c] as usize].as_dvec3())
                .sum();
            let r = at - target.as_dvec3();
            data += r.length_squared();
            for c in 0..3 {
                gradient[binding.vertices[c] as usize] += 2.0 * binding.weights[c] * r;
            }
        }
        let energy = data + options.rigidity * n * arap.energy.value;
        assert!(
            (energy - out.energy).abs() <= 1e-6 * energy.max(1e-9),
            "case {case}: energy {} reported, {energy} recomputed",
            out.energy
        );
        let largest = gradient.iter().map(|g| g.length()).fold(0.0, f64::max);
        let scale: f64 = deformed
            .iter()
            .zip(&points)
            .map(|(d, p)| f64::from(d.distance(*p)))
            .fold(0.0, f64::max);
        assert!(
            largest < 1e-3 * scale,
            "case {case}: gradient {largest} at the result (displacements up to {scale})"
        );
    }
}

#[test]
fn splitting_lets_a_coarse_box_bend_with_its_points() {
    let mesh = cuboid(Vec3::new(1.0, 0.1, 0.1));
    let points = samples(&mesh, 1024, 2);
    let bend = |p: Vec3| p + Vec3::new(0.0, 0.6 * p.x * p.x, 0.0);
    let deformed: Vec<Vec3> = points.iter().map(|&p| bend(p)).collect();
    let error = |options: MeshDeformOptions| {
        let bound = BoundMesh::bind(&mesh, &points, options).unwrap();
        let out = bound.deform(&deformed).unwrap();
        let on_mesh = samples(&out.mesh, 4096, 3);
        let truth: Vec<Vec3> = samples(&mesh, 4096, 4).into_iter().map(bend).collect();
        chamfer(&on_mesh, &truth, ChamferOptions::default())
            .unwrap()
            .distance
    };
    let split = error(MeshDeformOptions::default());
    let unsplit = error(MeshDeformOptions {
        max_edge: 1e6,
        ..MeshDeformOptions::default()
    });
    assert!(split < 2e-4, "split mesh: CD {split}");
    assert!(
        split * 5.0 < unsplit,
        "split {split} against unsplit {unsplit}"
    );
}

#[test]
fn bad_inputs_are_refused() {
    let mesh = cuboid(Vec3::ONE);
    let points = samples(&mesh, 100, 0);
    let far: Vec<Vec3> = points.iter().map(|p| *p * 3.0).collect();
    let err = BoundMesh::bind(&mesh, &far, MeshDeformOptions::default()).unwrap_err();
    assert!(err.to_string().contains("not the surface"), "{err}");
    let bound = BoundMesh::bind(&mesh, &points, MeshDeformOptions::default()).unwrap();
    let err = bound.deform(&points[..50]).unwrap_err();
    assert!(err.to_string().contains("bound to 100"), "{err}");
    let mut nan = points.clone();
    nan[3].x = f32::NAN;
    assert!(bound.deform(&nan).is_err());
    let flat = TriMesh::new(vec![Vec3::ZERO, Vec3::X, Vec3::X * 2.0], vec![[0, 1, 2]]);
    let err = BoundMesh::bind(&flat, &points, MeshDeformOptions::default()).unwrap_err();
    assert!(err.to_string().contains("no face"), "{err}");
}
