//! A cancellation request stops the EMD and `fit` solvers in flight, and the kd-tree,
//! k-NN, Chamfer and farthest-point-sampling calls, with `Error::Cancelled`; once
//! cleared, the same calls run to their normal results. One test: the request is
//! process-wide, so no other test of this binary may run beside it.

use std::time::{Duration, Instant};

use godeform_core::Error;
use godeform_core::Vec3;
use godeform_core::cancel;
use godeform_core::fit::{FitOptions, fit};
use godeform_core::geometry::chamfer::{ChamferOptions, Method, chamfer};
use godeform_core::geometry::emd::{EmdOptions, emd};
use godeform_core::geometry::neighbors::{KdTree, knn};
use godeform_core::geometry::sampling::farthest_point_sampling;
use godeform_core::rng::Rng;

fn cloud(rng: &mut Rng, n: usize, offset: f32) -> Vec<Vec3> {
    (0..n)
        .map(|_| {
            Vec3::new(
                rng.next_f64() as f32,
                rng.next_f64() as f32,
                rng.next_f64() as f32 + offset,
            )
        })
        .collect()
}

/// Runs `work` while another thread requests cancellation after `delay`; returns what
/// it gave and how long after the request it ended.
fn cancelled_after<T: Send>(delay: Duration, work: impl FnOnce() -> T + Send) -> (T, Duration) {
    std::thread::scope(|s| {
        let requested = s.spawn(move || {
            std::thread::sleep(delay);
            cancel::request();
            Instant::now()
        });
        let out = work();
        let ended = Instant::now();
        let at = requested.join().unwrap();
        cancel::clear();
        (out, ended.saturating_duration_since(at))
    })
}

#[test]
fn a_request_stops_the_solvers_and_clearing_it_lets_them_run() {
    let mut rng = Rng::new(3);
    let (a, b) = (cloud(&mut rng, 3000, 0.0), cloud(&mut rng, 3000, 0.5));
    let started = Instant::now();
    let reference = emd(&a, &b, EmdOptions::default()).unwrap();
    let full = started.elapsed();
    // Requested a tenth of the way in, the exact EMD stops well before it would end.
    let (out, after) = cancelled_after(full / 10, || emd(&a, &b, EmdOptions::default()));
    assert!(matches!(out, Err(Error::Cancelled)), "{out:?}");
    assert!(
        after < full / 2 + Duration::from_millis(50),
        "ended {after:?} after the request (a full run takes {full:?})"
    );
    assert_eq!(emd(&a, &b, EmdOptions::default()).unwrap(), reference);

    let big = cloud(&mut rng, 40_000, 0.0);
    let brute = ChamferOptions {
        method: Method::BruteForce,
        ..ChamferOptions::default()
    };
    let tree = ChamferOptions {
        method: Method::KdTree,
        ..ChamferOptions::default()
    };
    let expected = (
        knn(&a, &b, 4).unwrap(),
        chamfer(&a, &b, brute).unwrap(),
        chamfer(&a, &b, tree).unwrap(),
        farthest_point_sampling(&a, 10, 0).unwrap(),
    );
    let template = cloud(&mut rng, 400, 0.0);
    let partial: Vec<Vec3> = template.iter().map(|&p| p * 1.2).collect();
    // A pending request stops both at their first check.
    cancel::request();
    let stopped = fit(&template, &partial, FitOptions::default());
    assert!(
        matches!(stopped, Err(Error::Cancelled)),
        "{:?}",
        stopped.map(|f| f.iterations)
    );
    assert!(matches!(
        emd(&a[..10], &b[..10], EmdOptions::default()),
        Err(Error::Cancelled)
    ));
    assert!(matches!(KdTree::build(&big), Err(Error::Cancelled)));
    assert!(matches!(knn(&a, &b, 4), Err(Error::Cancelled)));
    assert!(matches!(chamfer(&a, &b, brute), Err(Error::Cancelled)));
    assert!(matches!(chamfer(&a, &b, tree), Err(Error::Cancelled)));
    assert!(matches!(
        farthest_point_sampling(&a, 10, 0),
        Err(Error::Cancelled)
    ));
    cancel::clear();
    assert!(fit(&template, &partial, FitOptions::default()).is_ok());
    assert!(KdTree::build(&big).is_ok());
    let again = (
        knn(&a, &b, 4).unwrap(),
        chamfer(&a, &b, brute).unwrap(),
        chamfer(&a, &b, tree).unwrap(),
        farthest_point_sampling(&a, 10, 0).unwrap(),
    );
    assert_eq!(again, expected);
}
