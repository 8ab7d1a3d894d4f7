use godeform_core::geometry::neighbors::{KdTree, knn, knn_brute, radius_brute};
use godeform_core::rng::Rng;
use proptest::prelude::*;

use crate::common::{grid_cloud, random_cloud};

fn check_tree_equals_brute(
    points: &[godeform_core::Vec3],
    queries: &[godeform_core::Vec3],
    k: usize,
    radius: f32,
) {
    let tree = KdTree::build(points).unwrap();
    let batch = tree.knn_batch(queries, k).unwrap();
    let (nearest, nearest_d) = tree.nearest_batch(queries).unwrap();
    for (qi, &q) in queries.iter().enumerate() {
        let brute = knn_brute(points, q, k).unwrap();
        let got = tree.knn(q, k).unwrap();
        assert_eq!(got, brute, "query {qi}");
        let row: Vec<u32> = batch.indices[qi * k..(qi + 1) * k].to_vec();
        assert_eq!(row, brute.iter().map(|n| n.index).collect::<Vec<_>>());
        assert_eq!(nearest[qi], brute[0].index);
        assert_eq!(nearest_d[qi].to_bits(), brute[0].sq_dist.to_bits());
        assert_eq!(
            tree.within_radius(q, radius),
            radius_brute(points, q, radius),
            "radius query {qi}"
        );
    }
}

#[test]
fn kdtree_equals_brute_force_on_random_and_tied_clouds() {
    let mut rng = Rng::new(1);
    for &n in &[1usize, 7, 33, 1000, 1025] {
        let points = random_cloud(&mut rng, n, 1.0, 0.0);
        let queries = random_cloud(&mut rng, 50, 1.2, 0.0);
        check_tree_equals_brute(&points, &queries, n.min(16), 0.3);
        // Ties everywhere: points on a grid, queries on the same grid.
        let grid = grid_cloud(&mut rng, n, 5);
        let grid_queries = grid_cloud(&mut rng, 50, 5);
        check_tree_equals_brute(&grid, &grid_queries, n.min(16), 0.5);
    }
}

/// Batches large enough to be searched in Morton order, and a cloud's own k-NN (searched
/// in tree order): consecutive queries are close there, so each starts from the bound its
/// predecessor gives, which must lose no neighbour, tie or rounding case included.
#[test]
fn batches_in_search_order_equal_brute_force() {
    let mut rng = Rng::new(3);
    for tied in [false, true] {
        let points = if tied {
            grid_cloud(&mut rng, 3000, 12)
        } else {
            random_cloud(&mut rng, 3000, 1.0, 0.0)
        };
        let queries = if tied {
            grid_cloud(&mut rng, 2500, 12)
        } else {
            random_cloud(&mut rng, 2500, 1.1, 0.0)
        };
        let tree = KdTree::build(&points).unwrap();
        let k = 16;
        for (name, queries, got) in [
            ("batch", &queries, tree.knn_batch(&queries, k).unwrap()),
            ("self", &points, knn(&points, &points, k).unwrap()),
        ] {
            let (nearest, nearest_d) = tree.nearest_batch(queries).unwrap();
            for (qi, &q) in queries.iter().enumerate() {
                let brute = knn_brute(&points, q, k).unwrap();
                let row: Vec<(u32, u32)> = (qi * k..(qi + 1) * k)
                    .map(|j| (got.indices[j], got.sq_dists[j].to_bits()))
                    .collect();
                let want: Vec<(u32, u32)> = brute
                    .iter()
                    .map(|n| (n.index, n.sq_dist.to_bits()))
                    .collect();
                assert_eq!(row, want, "{name} query {qi}, tied {tied}");
                assert_eq!(
                    (nearest[qi], nearest_d[qi].to_bits()),
                    want[0],
                    "{name} nearest {qi}"
                );
            }
        }
    }
}

#[test]
fn knn_rejects_bad_input() {
    let points = random_cloud(&mut Rng::new(2), 10, 1.0, 0.0);
    assert!(knn(&points, &points, 0).is_err());
    assert!(knn(&points, &points, 11).is_err());
    assert!(knn(&[], &points, 1).is_err());
    let mut bad = points.clone();
    bad[3].y = f32::NAN;
    let err = KdTree::build(&bad).unwrap_err().to_string();
    assert!(err.contains("point 3"), "{err}");
    assert!(knn(&points, &bad, 2).is_err());
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]
    #[test]
    fn kdtree_knn_is_brute_force(seed in any::<u64>(), n in 1usize..300, k in 1usize..20, tied in any::<bool>()) {
        let mut rng = Rng::new(seed);
        let points = if tied { grid_cloud(&mut rng, n, 4) } else { random_cloud(&mut rng, n, 1.0, 0.0) };
        let queries = if tied { grid_cloud(&mut rng, 20, 4) } else { random_cloud(&mut rng, 20, 1.5, 0.0) };
        check_tree_equals_brute(&points, &queries, k.min(n), 0.4);
    }
}

/// A batch whose results would not fit the budget is refused before any allocation
/// (70 000 queries x 70 000 neighbours: 78 GiB), by every entry point.
#[test]
fn batch_queries_beyond_the_result_budget_are_refused_up_front() {
    let mut rng = godeform_core::rng::Rng::new(9);
    let cloud = crate::common::random_cloud(&mut rng, 70_000, 1.0, 0.0);
    let err = godeform_core::geometry::neighbors::knn(&cloud, &cloud, 70_000).unwrap_err();
    assert!(
        err.to_string()
            .contains("need 73.0 GiB, more than the limit of 4 GiB"),
        "{err}"
    );
    let tree = godeform_core::geometry::neighbors::KdTree::build(&cloud).unwrap();
    assert!(tree.knn_batch(&cloud, 70_000).is_err());
    // Within the budget the same cloud answers.
    assert_eq!(
        tree.knn_batch(&cloud[..10], 70_000).unwrap().indices.len(),
        700_000
    );
}
