use std::collections::BTreeSet;

use godeform_core::data::shapes::{Category, generate, variant};
use godeform_core::geometry::frame::Aabb;
use godeform_core::geometry::sampling::sample_surface;

#[test]
fn every_category_gives_valid_labelled_shapes_in_the_canonical_frame() {
    for category in Category::ALL {
        let mut variants = BTreeSet::new();
        for seed in 0..40 {
            let shape = generate(category, seed).unwrap();
            assert_eq!(
                shape,
                generate(category, seed).unwrap(),
                "{} seed {seed} is deterministic",
                category.name()
            );
            shape.mesh.validate().unwrap();
            assert_eq!(shape.face_parts.len(), shape.mesh.faces.len());
            assert!(
                shape
                    .face_parts
                    .iter()
                    .all(|&p| (p as usize) < shape.parts.len())
            );
            assert!(
                shape.parts.len() >= 2,
                "{} has parts {:?}",
                category.name(),
                shape.parts
            );
            let aabb = Aabb::of(shape.mesh.positions()).unwrap();
            assert!(aabb.center().length() < 1e-5 && (aabb.diagonal() - 1.0).abs() < 1e-5);
            // A surface to sample: some faces of positive area.
            let samples = sample_surface(&shape.mesh, 1024, seed).unwrap();
            assert_eq!(samples.positions.len(), 1024);
            assert_eq!(variant(category, seed), shape.variant);
            variants.insert(shape.variant);
        }
        // The variants are all reachable.
        assert_eq!(
            variants.len(),
            category.variants().len(),
            "{}: {variants:?}",
            category.name()
        );
    }
}

#[test]
fn seeds_give_different_proportions_and_names_parse() {
    let a = generate(Category::Chair, 1).unwrap();
    let b = generate(Category::Chair, 2).unwrap();
    assert_ne!(a.mesh, b.mesh);
    for c in Category::ALL {
        assert_eq!(c.name().parse::<Category>().unwrap(), c);
    }
    // The paper's split, 7 seen and 4 unseen, and 8 extra seen categories.
    let count = |f: fn(&Category) -> bool| Category::ALL.iter().filter(|c| f(c)).count();
    assert_eq!(count(|c| c.seen() && !c.extra()), 7);
    assert_eq!(count(|c| !c.seen()), 4);
    assert_eq!(count(|c| c.extra()), 8);
    assert!(Category::ALL.iter().all(|c| c.seen() || !c.extra()));
    assert!(
        "sofa"
            .parse::<Category>()
            .unwrap_err()
            .to_string()
            .contains("unknown category")
    );
}
