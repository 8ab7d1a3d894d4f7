//! Every kernel level (portable, AVX2, AVX-512) gives bit-identical results: the
//! brute-force and kd-tree Chamfer, k-NN and exact EMD.

use godeform_core::geometry::chamfer::{ChamferOptions, Direction, Method, chamfer};
use godeform_core::geometry::emd::{EmdOptions, emd};
use godeform_core::geometry::neighbors::knn;
use godeform_core::rng::Rng;
use godeform_core::simd::{Simd, limit_simd, simd};

use crate::common::{grid_cloud, random_cloud};

#[test]
fn every_simd_level_gives_identical_results() {
    let mut rng = Rng::new(40);
    let cases = [
        (
            random_cloud(&mut rng, 1000, 1.0, 0.0),
            random_cloud(&mut rng, 1000, 1.0, 0.2),
        ),
        (grid_cloud(&mut rng, 333, 4), grid_cloud(&mut rng, 333, 4)),
        (
            random_cloud(&mut rng, 7, 1.0, 0.0),
            random_cloud(&mut rng, 7, 1.0, 0.0),
        ),
    ];
    let brute = ChamferOptions {
        direction: Direction::Both,
        method: Method::BruteForce,
    };
    let kdtree = ChamferOptions {
        method: Method::KdTree,
        ..brute
    };
    let best = simd();
    let reference: Vec<_> = cases
        .iter()
        .map(|(a, b)| {
            (
                chamfer(a, b, brute).unwrap(),
                emd(a, b, EmdOptions::default()).unwrap(),
                knn(a, b, 5).unwrap(),
            )
        })
        .collect();
    for level in [Simd::Portable, Simd::Avx2, Simd::Avx512] {
        limit_simd(level);
        println!("level {:?} runs as {:?}", level, simd());
        for ((a, b), (cd, e, nn)) in cases.iter().zip(&reference) {
            assert_eq!(chamfer(a, b, brute).unwrap(), *cd, "Chamfer at {level:?}");
            assert_eq!(chamfer(a, b, kdtree).unwrap(), *cd, "kd-tree at {level:?}");
            let got = knn(a, b, 5).unwrap();
            assert_eq!(
                (got.indices, got.sq_dists),
                (nn.indices.clone(), nn.sq_dists.clone()),
                "k-NN at {level:?}"
            );
            let got = emd(a, b, EmdOptions::default()).unwrap();
            assert_eq!(got.assignment, e.assignment, "EMD at {level:?}");
            assert_eq!(got.distance, e.distance);
        }
    }
    limit_simd(Simd::Avx512);
    assert_eq!(simd(), best);
}
