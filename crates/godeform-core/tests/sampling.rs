use godeform_core::geometry::frame::{Aabb, normalize};
use godeform_core::geometry::sampling::{farthest_point_sampling, sample_surface};
use godeform_core::rng::Rng;
use godeform_core::{TriMesh, Vec3};

use crate::common::random_cloud;

#[test]
fn surface_samples_are_area_weighted_seeded_and_on_their_faces() {
    // Two triangles: one of area 0.5, one of area 4.5 (ratio 1:9), and a zero-area one.
    let mesh = TriMesh::new(
        vec![
            Vec3::new(0.0, 0.0, 0.0),
            Vec3::new(1.0, 0.0, 0.0),
            Vec3::new(0.0, 1.0, 0.0),
            Vec3::new(0.0, 0.0, 1.0),
            Vec3::new(3.0, 0.0, 1.0),
            Vec3::new(0.0, 3.0, 1.0),
            Vec3::new(5.0, 5.0, 5.0),
        ],
        vec![[0, 1, 2], [3, 4, 5], [6, 6, 6]],
    );
    let s = sample_surface(&mesh, 20000, 42).unwrap();
    assert_eq!(s, sample_surface(&mesh, 20000, 42).unwrap());
    assert_ne!(
        s.positions,
        sample_surface(&mesh, 20000, 43).unwrap().positions
    );
    let big = s.faces.iter().filter(|&&f| f == 1).count() as f64 / 20000.0;
    // Binomial standard deviation is 0.002; allow 5 of them.
    assert!((big - 0.9).abs() < 0.01, "fraction on the big face {big}");
    assert!(!s.faces.contains(&2));
    for (p, &f) in s.positions.iter().zip(&s.faces) {
        let z = if f == 0 { 0.0 } else { 1.0 };
        let size = if f == 0 { 1.0 } else { 3.0 };
        assert!((p.z - z).abs() < 1e-6 && p.x >= -1e-6 && p.y >= -1e-6 && p.x + p.y <= size + 1e-5);
    }
    // Uniform inside a triangle: the mean is the centroid.
    let mean_x: f64 = s
        .positions
        .iter()
        .zip(&s.faces)
        .filter(|(_, f)| **f == 1)
        .map(|(p, _)| f64::from(p.x))
        .sum::<f64>()
        / s.faces.iter().filter(|&&f| f == 1).count() as f64;
    assert!((mean_x - 1.0).abs() < 0.03, "mean x {mean_x}");
    assert!(sample_surface(&TriMesh::new(vec![Vec3::ZERO; 3], vec![[0, 1, 2]]), 5, 0).is_err());
}

#[test]
fn farthest_point_sampling_matches_its_definition() {
    let mut rng = Rng::new(20);
    let points = random_cloud(&mut rng, 500, 1.0, 0.0);
    let picked = farthest_point_sampling(&points, 64, 0).unwrap();
    assert_eq!(picked[0], 0);
    for t in 1..picked.len() {
        // Each pick maximises the distance to the earlier picks (brute force).
        let dist = |i: usize| {
            picked[..t]
                .iter()
                .map(|&j| points[i].distance_squared(points[j as usize]))
                .fold(f32::INFINITY, f32::min)
        };
        let best = (0..points.len()).map(dist).fold(0.0f32, f32::max);
        assert_eq!(dist(picked[t] as usize), best);
    }
    // Duplicates never make it pick a point twice.
    let dup = vec![Vec3::ONE; 10];
    let mut all = farthest_point_sampling(&dup, 10, 3).unwrap();
    all.sort();
    assert_eq!(all, (0..10).collect::<Vec<u32>>());
    assert!(farthest_point_sampling(&points, 501, 0).is_err());
    assert!(farthest_point_sampling(&points, 5, 500).is_err());
}

#[test]
fn normalisation_gives_the_canonical_frame() {
    let mut points = random_cloud(&mut Rng::new(21), 100, 7.0, 30.0);
    let original = points.clone();
    let frame = normalize(&mut points).unwrap();
    let aabb = Aabb::of(&points).unwrap();
    assert!(aabb.center().length() < 1e-5);
    assert!((aabb.diagonal() - 1.0).abs() < 1e-5);
    for (p, q) in points.iter().zip(&original) {
        assert!((frame.from_canonical(*p) - *q).length() < 1e-4);
    }
    assert!(normalize(&mut [Vec3::ONE; 4]).is_err());
    assert!(normalize(&mut Vec::new()).is_err());
}
