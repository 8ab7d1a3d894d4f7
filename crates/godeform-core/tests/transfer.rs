use godeform_core::Vec3;
use godeform_core::geometry::cloud::Scalars;
use godeform_core::geometry::transfer::{by_correspondence, by_nearest, keypoints};
use godeform_core::rng::Rng;

use crate::common::random_cloud;

#[test]
fn attributes_follow_the_correspondence_and_the_nearest_points() {
    let mut rng = Rng::new(8);
    let template = random_cloud(&mut rng, 50, 0.5, 0.0);
    let labels = Scalars::U32((0..50).map(|i| i % 4).collect());
    // A deformed shape listing the template's points in a shuffled order.
    let mut index: Vec<u32> = (0..50).collect();
    for i in (1..50).rev() {
        index.swap(i, rng.below(i as u64 + 1) as usize);
    }
    let moved = by_correspondence(&labels, &index).unwrap();
    for (k, &i) in index.iter().enumerate() {
        assert_eq!(moved.get_f64(k), labels.get_f64(i as usize));
    }
    assert!(
        by_correspondence(&labels, &[50])
            .unwrap_err()
            .to_string()
            .contains("50")
    );
    // Nearest-neighbour transfer equals a brute-force search.
    let scalar = Scalars::F64((0..50).map(|i| i as f64 * 0.5).collect());
    let target = random_cloud(&mut rng, 30, 0.5, 0.0);
    let onto = by_nearest(&scalar, &template, &target).unwrap();
    for (j, q) in target.iter().enumerate() {
        let best = (0..50)
            .min_by(|&a, &b| {
                template[a]
                    .distance_squared(*q)
                    .total_cmp(&template[b].distance_squared(*q))
            })
            .unwrap();
        assert_eq!(onto.get_f64(j), Some(best as f64 * 0.5));
    }
    assert!(by_nearest(&scalar, &template[..10], &target).is_err());
    // Keypoints snap to their nearest template point and move with it.
    let deformed: Vec<Vec3> = template.iter().map(|&p| p + Vec3::X).collect();
    let at = template[7] + Vec3::splat(1e-4);
    let kp = keypoints(&[("tip".into(), at)], &template, &deformed).unwrap();
    assert_eq!(kp, vec![("tip".to_owned(), 7, deformed[7])]);
}
