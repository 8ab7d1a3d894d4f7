use godeform_core::geometry::chamfer::{
    Chamfer, ChamferOptions, Direction, Method, chamfer, chamfer_batch,
};
use godeform_core::geometry::neighbors::knn_brute;
use godeform_core::rng::Rng;
use godeform_core::{Batch, Vec3};
use proptest::prelude::*;

use crate::common::{grid_cloud, random_cloud};

fn options(method: Method) -> ChamferOptions {
    ChamferOptions {
        direction: Direction::Both,
        method,
    }
}

/// Chamfer from scratch: for each point, the brute-force nearest neighbour.
fn reference(a: &[Vec3], b: &[Vec3]) -> (f64, Vec<u32>, Vec<u32>) {
    let one_way = |x: &[Vec3], y: &[Vec3]| {
        let near: Vec<_> = x.iter().map(|&p| knn_brute(y, p, 1).unwrap()[0]).collect();
        let mean = near.iter().map(|n| f64::from(n.sq_dist)).sum::<f64>() / x.len() as f64;
        (mean, near.iter().map(|n| n.index).collect::<Vec<_>>())
    };
    let (ab, ia) = one_way(a, b);
    let (ba, ib) = one_way(b, a);
    (ab + ba, ia, ib)
}

fn assert_matches_reference(got: &Chamfer, a: &[Vec3], b: &[Vec3]) {
    let (distance, ia, ib) = reference(a, b);
    assert_eq!(got.nearest_in_b, ia);
    assert_eq!(got.nearest_in_a, ib);
    assert!(
        (got.distance - distance).abs() <= 1e-12 * distance.max(1e-30),
        "{} vs {distance}",
        got.distance
    );
}

#[test]
fn brute_force_and_kdtree_match_the_reference() {
    let mut rng = Rng::new(3);
    for &(n, m) in &[
        (1usize, 1usize),
        (7, 33),
        (33, 7),
        (1000, 1025),
        (1025, 1000),
        (3000, 2500),
    ] {
        for offset in [0.0f32, 100.0] {
            let a = random_cloud(&mut rng, n, 1.0, offset);
            let b = random_cloud(&mut rng, m, 1.0, offset);
            for method in [Method::BruteForce, Method::KdTree, Method::Auto] {
                assert_matches_reference(&chamfer(&a, &b, options(method)).unwrap(), &a, &b);
            }
        }
        let a = grid_cloud(&mut rng, n, 6);
        let b = grid_cloud(&mut rng, m, 6);
        for method in [Method::BruteForce, Method::KdTree] {
            assert_matches_reference(&chamfer(&a, &b, options(method)).unwrap(), &a, &b);
        }
    }
}

#[test]
fn one_direction_and_batches() {
    let mut rng = Rng::new(4);
    let a = random_cloud(&mut rng, 6 * 100, 1.0, 0.0);
    let b = random_cloud(&mut rng, 6 * 80, 1.0, 0.0);
    let one = chamfer(
        &a[..100],
        &b[..80],
        ChamferOptions {
            direction: Direction::AToB,
            method: Method::Auto,
        },
    )
    .unwrap();
    let both = chamfer(&a[..100], &b[..80], ChamferOptions::default()).unwrap();
    assert_eq!(one.distance, both.a_to_b);
    assert!(one.nearest_in_a.is_empty());
    let batch = chamfer_batch(
        Batch::new(&a, 100).unwrap(),
        Batch::new(&b, 80).unwrap(),
        ChamferOptions::default(),
    )
    .unwrap();
    assert_eq!(batch.len(), 6);
    for (i, r) in batch.iter().enumerate() {
        assert_eq!(
            *r,
            chamfer(
                &a[i * 100..(i + 1) * 100],
                &b[i * 80..(i + 1) * 80],
                ChamferOptions::default()
            )
            .unwrap()
        );
    }
    assert!(
        chamfer_batch(
            Batch::new(&a, 100).unwrap(),
            Batch::new(&b[..80], 80).unwrap(),
            ChamferOptions::default()
        )
        .is_err()
    );
}

#[test]
fn rejects_empty_and_non_finite_clouds() {
    let a = vec![Vec3::ZERO, Vec3::ONE];
    assert!(chamfer(&a, &[], ChamferOptions::default()).is_err());
    let err = chamfer(
        &a,
        &[Vec3::new(0.0, f32::INFINITY, 0.0)],
        ChamferOptions::default(),
    )
    .unwrap_err();
    assert!(err.to_string().contains("cloud B"), "{err}");
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(48))]
    #[test]
    fn symmetric_and_zero_on_identical_clouds(seed in any::<u64>(), n in 1usize..200, m in 1usize..200) {
        let mut rng = Rng::new(seed);
        let a = random_cloud(&mut rng, n, 1.0, 0.0);
        let b = random_cloud(&mut rng, m, 1.0, 0.0);
        let ab = chamfer(&a, &b, ChamferOptions::default()).unwrap();
        let ba = chamfer(&b, &a, ChamferOptions::default()).unwrap();
        prop_assert!((ab.distance - ba.distance).abs() <= 1e-12 * ab.distance);
        prop_assert_eq!(&ab.nearest_in_b, &ba.nearest_in_a);
        prop_assert_eq!(chamfer(&a, &a, ChamferOptions::default()).unwrap().distance, 0.0);
        assert_matches_reference(&ab, &a, &b);
    }
}
