use godeform_core::geometry::emd::{Emd, EmdMode, EmdOptions, emd, emd_batch};
use godeform_core::rng::Rng;
use godeform_core::{Batch, Vec3};
use proptest::prelude::*;

use crate::common::{grid_cloud, random_cloud};

/// A textbook O(n^3) Hungarian algorithm (Kuhn-Munkres with potentials) on f64 costs,
/// written independently of the library's solver.
fn hungarian(cost: &[Vec<f64>]) -> f64 {
    let n = cost.len();
    let (mut u, mut v) = (vec![0.0; n + 1], vec![0.0; n + 1]);
    let mut p = vec![0usize; n + 1];
    let mut way = vec![0usize; n + 1];
    for i in 1..=n {
        p[0] = i;
        let mut j0 = 0;
        let mut minv = vec![f64::INFINITY; n + 1];
        let mut used = vec![false; n + 1];
        loop {
            used[j0] = true;
            let i0 = p[j0];
            let (mut delta, mut j1) = (f64::INFINITY, 0);
            for j in 1..=n {
                if !used[j] {
                    let cur = cost[i0 - 1][j - 1] - u[i0] - v[j];
                    if cur < minv[j] {
                        minv[j] = cur;
                        way[j] = j0;
                    }
                    if minv[j] < delta {
                        delta = minv[j];
                        j1 = j;
                    }
                }
            }
            for j in 0..=n {
                if used[j] {
                    u[p[j]] += delta;
                    v[j] -= delta;
                } else {
                    minv[j] -= delta;
                }
            }
            j0 = j1;
            if p[j0] == 0 {
                break;
            }
        }
        loop {
            let j1 = way[j0];
            p[j0] = p[j1];
            j0 = j1;
            if j0 == 0 {
                break;
            }
        }
    }
    (1..=n).map(|j| cost[p[j] - 1][j - 1]).sum::<f64>() / n as f64
}

fn cost_matrix(a: &[Vec3], b: &[Vec3]) -> Vec<Vec<f64>> {
    a.iter()
        .map(|p| {
            b.iter()
                .map(|q| p.as_dvec3().distance(q.as_dvec3()))
                .collect()
        })
        .collect()
}

fn check_permutation(e: &Emd, n: usize) {
    let mut seen = vec![false; n];
    for &j in &e.assignment {
        assert!(!seen[j as usize], "column {j} assigned twice");
        seen[j as usize] = true;
    }
}

fn check_exact(a: &[Vec3], b: &[Vec3]) {
    let e = emd(a, b, EmdOptions::default()).unwrap();
    check_permutation(&e, a.len());
    let optimum = hungarian(&cost_matrix(a, b));
    assert!(
        (e.distance - optimum).abs() <= 1e-5 * optimum.max(1e-12),
        "n = {}: {} vs {optimum}",
        a.len(),
        e.distance
    );
    assert!(e.gap.abs() <= 1e-5 * optimum.max(1e-12), "gap {}", e.gap);
}

#[test]
fn exact_matches_an_independent_hungarian_solver() {
    let mut rng = Rng::new(5);
    for &n in &[1usize, 2, 7, 33, 200, 513] {
        let a = random_cloud(&mut rng, n, 1.0, 0.0);
        let b = random_cloud(&mut rng, n, 0.5, 0.3);
        check_exact(&a, &b);
        // Many equal costs.
        check_exact(&grid_cloud(&mut rng, n, 3), &grid_cloud(&mut rng, n, 3));
    }
}

/// The part-aware cost `|a_i - b_j| + m [labels differ]` against the Hungarian solver
/// on random clouds with random labels; at m = 0 it is plain EMD, and a large m keeps
/// every label on its own label when the counts allow it.
#[test]
fn labelled_exact_matches_the_hungarian_solver_on_the_penalised_cost() {
    use godeform_core::geometry::emd::{LabelPenalty, emd_with_labels};
    let mut rng = Rng::new(17);
    for &n in &[1usize, 5, 40, 150] {
        let a = random_cloud(&mut rng, n, 1.0, 0.0);
        let b = random_cloud(&mut rng, n, 0.6, 0.2);
        let la: Vec<u32> = (0..n).map(|_| rng.below(3) as u32).collect();
        let mut lb = la.clone();
        for i in (1..n).rev() {
            lb.swap(i, rng.below(i as u64 + 1) as usize);
        }
        for m in [0.0f32, 0.3, 5.0] {
            let labels = LabelPenalty {
                a: &la,
                b: &lb,
                mismatch: m,
            };
            let e = emd_with_labels(&a, &b, labels, EmdOptions::default()).unwrap();
            check_permutation(&e, n);
            let mut cost = cost_matrix(&a, &b);
            for (i, row) in cost.iter_mut().enumerate() {
                for (j, c) in row.iter_mut().enumerate() {
                    *c += if la[i] == lb[j] { 0.0 } else { f64::from(m) };
                }
            }
            let optimum = hungarian(&cost);
            assert!(
                (e.distance - optimum).abs() <= 1e-5 * optimum.max(1e-12),
                "n = {n}, m = {m}: {} vs {optimum}",
                e.distance
            );
            if m == 0.0 {
                let plain = emd(&a, &b, EmdOptions::default()).unwrap();
                assert!((plain.distance - e.distance).abs() <= 1e-6 * optimum.max(1e-12));
            }
            if m == 5.0 {
                // Same label counts on both sides: no mismatch is ever worth 5.
                assert!(
                    e.assignment
                        .iter()
                        .enumerate()
                        .all(|(i, &j)| la[i] == lb[j as usize])
                );
            }
        }
    }
    let (a, b) = (
        random_cloud(&mut rng, 4, 1.0, 0.0),
        random_cloud(&mut rng, 4, 1.0, 0.0),
    );
    let bad = |la: &[u32], m: f32| {
        emd_with_labels(
            &a,
            &b,
            LabelPenalty {
                a: la,
                b: &[0; 4],
                mismatch: m,
            },
            EmdOptions::default(),
        )
        .unwrap_err()
        .to_string()
    };
    assert!(bad(&[0; 3], 0.3).contains("3 labels for 4 points"));
    assert!(bad(&[0; 4], f32::NAN).contains("mismatch cost"));
    assert!(bad(&[0; 4], -1.0).contains("mismatch cost"));
}

#[test]
fn identical_clouds_have_zero_emd_and_identity_assignment() {
    let a = random_cloud(&mut Rng::new(6), 300, 1.0, 0.0);
    let e = emd(&a, &a, EmdOptions::default()).unwrap();
    assert_eq!(e.distance, 0.0);
    assert_eq!(e.assignment, (0..300).collect::<Vec<u32>>());
}

#[test]
fn approximate_mode_reports_a_true_gap() {
    let mut rng = Rng::new(7);
    let a = random_cloud(&mut rng, 400, 1.0, 0.0);
    let b = random_cloud(&mut rng, 400, 1.0, 0.2);
    let optimum = hungarian(&cost_matrix(&a, &b));
    for gap in [1e-1, 1e-2, 1e-3] {
        let e = emd(
            &a,
            &b,
            EmdOptions {
                mode: EmdMode::Approximate {
                    max_relative_gap: gap,
                },
                ..EmdOptions::default()
            },
        )
        .unwrap();
        check_permutation(&e, a.len());
        assert!(
            e.lower_bound <= optimum * (1.0 + 1e-9),
            "the bound {} exceeds the optimum {optimum}",
            e.lower_bound
        );
        assert!(e.distance >= optimum * (1.0 - 1e-9));
        assert!(
            e.gap <= gap * e.distance * (1.0 + 1e-9),
            "gap {} above the requested {gap}",
            e.gap / e.distance
        );
    }
    assert!(
        emd(
            &a,
            &b,
            EmdOptions {
                mode: EmdMode::Approximate {
                    max_relative_gap: 0.0
                },
                ..EmdOptions::default()
            }
        )
        .is_err()
    );
}

/// Beyond the memory budget the approximate mode computes each cost row when it reads
/// it: the same costs, so the same bijection and bounds as with the dense matrix; the
/// exact mode is refused with what to use instead.
#[test]
fn approximate_mode_beyond_the_memory_budget_matches_the_dense_solver() {
    use godeform_core::geometry::emd::{LabelPenalty, emd_with_labels};
    let mut rng = Rng::new(17);
    for n in [1, 37, 300] {
        let a = random_cloud(&mut rng, n, 1.0, 0.0);
        let b = random_cloud(&mut rng, n, 1.0, 0.3);
        let la: Vec<u32> = (0..n).map(|_| rng.below(3) as u32).collect();
        let lb: Vec<u32> = (0..n).map(|_| rng.below(3) as u32).collect();
        let labels = LabelPenalty {
            a: &la,
            b: &lb,
            mismatch: 0.25,
        };
        let options = |budget| EmdOptions {
            mode: EmdMode::Approximate {
                max_relative_gap: 1e-3,
            },
            max_cost_bytes: budget,
        };
        let (dense, lazy) = (options(None), options(Some(1)));
        assert_eq!(emd(&a, &b, lazy).unwrap(), emd(&a, &b, dense).unwrap());
        assert_eq!(
            emd_with_labels(&a, &b, labels, lazy).unwrap(),
            emd_with_labels(&a, &b, labels, dense).unwrap()
        );
        let exact = EmdOptions {
            max_cost_bytes: Some(1),
            ..EmdOptions::default()
        };
        let err = emd(&a, &b, exact).unwrap_err().to_string();
        assert!(
            err.contains("exact EMD") && err.contains("--emd-max-gap"),
            "{err}"
        );
    }
}

#[test]
fn batches_and_bad_input() {
    let mut rng = Rng::new(8);
    let a = random_cloud(&mut rng, 4 * 50, 1.0, 0.0);
    let b = random_cloud(&mut rng, 4 * 50, 1.0, 0.0);
    let batch = emd_batch(
        Batch::new(&a, 50).unwrap(),
        Batch::new(&b, 50).unwrap(),
        EmdOptions::default(),
    )
    .unwrap();
    for (i, e) in batch.iter().enumerate() {
        assert_eq!(
            *e,
            emd(
                &a[i * 50..(i + 1) * 50],
                &b[i * 50..(i + 1) * 50],
                EmdOptions::default()
            )
            .unwrap()
        );
    }
    let err = emd(&a[..10], &b[..11], EmdOptions::default())
        .unwrap_err()
        .to_string();
    assert!(err.contains("10 and 11"), "{err}");
    assert!(emd(&[], &[], EmdOptions::default()).is_err());
    let mut bad = a[..10].to_vec();
    bad[0].x = f32::NAN;
    assert!(emd(&bad, &b[..10], EmdOptions::default()).is_err());
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(40))]
    #[test]
    fn exact_is_optimal_on_random_clouds(seed in any::<u64>(), n in 1usize..120, tied in any::<bool>()) {
        let mut rng = Rng::new(seed);
        let (a, b) = if tied {
            (grid_cloud(&mut rng, n, 3), grid_cloud(&mut rng, n, 3))
        } else {
            (random_cloud(&mut rng, n, 1.0, 0.0), random_cloud(&mut rng, n, 1.0, 0.5))
        };
        check_exact(&a, &b);
    }
}

/// The memory budget holds for a whole batch: pairs run at most as many at once as their
/// cost matrices fit in it, with the results of one pair at a time.
#[test]
fn batches_run_as_many_pairs_at_once_as_the_budget_holds() {
    use godeform_core::geometry::cloud::Batch;
    use godeform_core::geometry::emd::{EmdOptions, cost_bytes, emd, emd_batch};
    use std::sync::atomic::{AtomicUsize, Ordering};
    let mut rng = godeform_core::rng::Rng::new(21);
    let (count, n) = (6, 200);
    let a = crate::common::random_cloud(&mut rng, count * n, 1.0, 0.0);
    let b = crate::common::random_cloud(&mut rng, count * n, 1.0, 0.3);
    let (ba, bb) = (Batch::new(&a, n).unwrap(), Batch::new(&b, n).unwrap());
    for at_once in [1, 2, 4] {
        let (flight, most) = (AtomicUsize::new(0), AtomicUsize::new(0));
        ba.zip_map_at_most(&bb, at_once, |_, _| {
            let now = flight.fetch_add(1, Ordering::SeqCst) + 1;
            most.fetch_max(now, Ordering::SeqCst);
            std::thread::sleep(std::time::Duration::from_millis(20));
            flight.fetch_sub(1, Ordering::SeqCst);
            Ok(())
        })
        .unwrap();
        assert!(most.load(Ordering::SeqCst) <= at_once, "{at_once}");
    }
    // A budget of one matrix: the same results as the pairs one by one.
    let options = EmdOptions {
        max_cost_bytes: Some(cost_bytes(n) + 1),
        ..EmdOptions::default()
    };
    let batched = emd_batch(ba, bb, options).unwrap();
    for (i, r) in batched.iter().enumerate() {
        let single = emd(ba.cloud(i), bb.cloud(i), options).unwrap();
        assert_eq!(r.assignment, single.assignment);
        assert_eq!(r.distance, single.distance);
    }
}
