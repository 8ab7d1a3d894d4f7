//! Every kernel level (portable, AVX2, AVX-512) gives bit-identical results.

use godeform_core::geometry::chamfer::{ChamferOptions, Direction, Method, chamfer};
use godeform_core::geometry::emd::{EmdOptions, emd};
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
    let best = simd();
    let reference: Vec<_> = cases
        .iter()
        .map(|(a, b)| {
            (
                chamfer(a, b, brute).unwrap(),
                emd(a, b, EmdOptions::default()).unwrap(),
            )
        })
        .collect();
    for level in [Simd::Portable, Simd::Avx2, Simd::Avx512] {
        limit_simd(level);
        println!("level {:?} runs as {:?}", level, simd());
        for ((a, b), (cd, e)) in cases.iter().zip(&reference) {
            assert_eq!(chamfer(a, b, brute).unwrap(), *cd, "Chamfer at {level:?}");
            let got = emd(a, b, EmdOptions::default()).unwrap();
            assert_eq!(got.assignment, e.assignment, "EMD at {level:?}");
            assert_eq!(got.distance, e.distance);
        }
    }
    limit_simd(Simd::Avx512);
    assert_eq!(simd(), best);
}
