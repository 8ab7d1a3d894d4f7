use godeform_core::Vec3;
use godeform_core::data::shapes::{Category, generate};
use godeform_core::fit::{FitObjective, FitOptions, fit, refine};
use godeform_core::geometry::chamfer::{ChamferOptions, chamfer};
use godeform_core::geometry::sampling::sample_surface;
use godeform_core::render::camera::{Intrinsics, orbit_camera};
use godeform_core::render::{FaceColors, RenderOptions, depth_points, render_mesh};
use godeform_core::rng::Rng;
use proptest::prelude::*;

use crate::common::{check_gradient, gradient_points, random_cloud};

#[test]
fn objective_gradient_matches_finite_differences() {
    for seed in 0..3 {
        let mut rng = Rng::new(seed);
        let template = random_cloud(&mut rng, 60, 0.5, 0.0);
        // Partial points near distinct template points, so that small moves keep the
        // nearest-neighbour assignment and the objective is smooth where it is probed.
        let partial: Vec<Vec3> = template
            .iter()
            .step_by(3)
            .map(|&p| p + Vec3::new(0.004, -0.003, 0.002))
            .collect();
        let options = FitOptions {
            arap_weight: 0.7,
            laplacian_weight: 0.3,
            neighbors: 6,
            ..FitOptions::default()
        };
        let objective = FitObjective::new(&template, &partial, options).unwrap();
        let deformed: Vec<Vec3> = template
            .iter()
            .map(|&p| p + 0.01 * Vec3::new(p.y, p.z, p.x).sin())
            .collect();
        let e = objective.evaluate(&deformed).unwrap();
        let grad = gradient_points(&e.gradient);
        check_gradient(|x| objective.evaluate(x).unwrap().value, &deformed, &grad);
    }
}

#[test]
fn refining_a_good_start_beats_the_template_start_and_never_loses_to_it() {
    // The target is the template turned a quarter turn about y, seen from one side:
    // fitting from the template falls into a local minimum; a start near the answer
    // (a prediction) does not. Refining takes whichever start ends lower.
    let mut rng = Rng::new(9);
    let template: Vec<Vec3> = random_cloud(&mut rng, 300, 0.4, 0.0)
        .into_iter()
        .map(|p| p * Vec3::new(1.0, 0.6, 0.3))
        .collect();
    let turn = glam::Quat::from_rotation_y(std::f32::consts::FRAC_PI_2);
    let target: Vec<Vec3> = template.iter().map(|&p| turn * p).collect();
    let partial: Vec<Vec3> = target.iter().copied().filter(|p| p.z > -0.02).collect();
    let options = FitOptions::default();
    let plain = fit(&template, &partial, options).unwrap();
    let good_start: Vec<Vec3> = target.iter().map(|&p| p + Vec3::splat(0.01)).collect();
    let refined = refine(&template, &good_start, &partial, options).unwrap();
    assert!(
        refined.energy < 0.8 * plain.energy,
        "refined {} vs fit {}",
        refined.energy,
        plain.energy
    );
    let cd = |x: &[Vec3]| {
        chamfer(x, &target, ChamferOptions::default())
            .unwrap()
            .distance
    };
    let (a, b) = (cd(&refined.points), cd(&plain.points));
    assert!(a < 0.8 * b, "refined CD {a} vs fit {b}");
    // A useless start (far away) loses to the template start, which is then returned.
    let bad_start: Vec<Vec3> = template
        .iter()
        .map(|&p| p + Vec3::new(5.0, 0.0, 0.0))
        .collect();
    // Its energy before refining is still the start's.
    let fallback = refine(&template, &bad_start, &partial, options).unwrap();
    assert_eq!(
        (&fallback.points, fallback.energy, fallback.iterations),
        (&plain.points, plain.energy, plain.iterations)
    );
    assert!(
        fallback.initial_energy > 10.0 * plain.initial_energy,
        "{} vs {}",
        fallback.initial_energy,
        plain.initial_energy
    );
    assert_eq!(
        refine(&template, &good_start, &partial, options).unwrap(),
        refined
    );
    // A start of another size is refused, naming it.
    let err = refine(&template, &good_start[1..], &partial, options).unwrap_err();
    assert!(
        err.to_string()
            .contains("299 points for a 300-point template"),
        "{err}"
    );
}

#[test]
fn recovers_a_translation_from_half_the_points() {
    let mut rng = Rng::new(4);
    let template = random_cloud(&mut rng, 400, 0.4, 0.0);
    let shift = Vec3::new(0.03, -0.02, 0.015);
    let truth: Vec<Vec3> = template.iter().map(|&p| p + shift).collect();
    // Only the front half is seen; ARAP and Laplacian energies are zero under a
    // translation, so the hidden half must follow.
    let partial: Vec<Vec3> = truth.iter().copied().filter(|p| p.z > 0.0).collect();
    let result = fit(&template, &partial, FitOptions::default()).unwrap();
    let worst = result
        .points
        .iter()
        .zip(&truth)
        .map(|(a, b)| a.distance(*b))
        .fold(0.0f32, f32::max);
    assert!(worst < 2e-3, "worst point error {worst}");
    assert!(result.energy < 1e-3 * result.initial_energy);
}

#[test]
fn fit_to_rendered_depth_maps_brings_templates_closer() {
    // For templates and targets of several categories, the target seen from a random view.
    let k = Intrinsics::from_fov(40.0, 160, 160).unwrap();
    let (mut before, mut after) = (0.0, 0.0);
    for (i, category) in [
        Category::Chair,
        Category::Table,
        Category::Bottle,
        Category::Mug,
    ]
    .into_iter()
    .enumerate()
    {
        let template_shape = generate(category, 10 + i as u64).unwrap();
        let target_shape = generate(category, 20 + i as u64).unwrap();
        let template = sample_surface(&template_shape.mesh, 1024, 0)
            .unwrap()
            .positions;
        let truth = sample_surface(&target_shape.mesh, 1024, 0)
            .unwrap()
            .positions;
        let camera = orbit_camera(30.0 + 70.0 * i as f32, 25.0, 2.0, k).unwrap();
        let render = render_mesh(
            &target_shape.mesh,
            FaceColors::Uniform([200, 200, 200]),
            &camera,
            &RenderOptions::default(),
        )
        .unwrap();
        let partial = depth_points(&render.depth, &camera).unwrap();
        assert!(
            partial.len() > 500,
            "{category:?}: {} depth points",
            partial.len()
        );
        let result = fit(&template, &partial, FitOptions::default()).unwrap();
        assert!(result.energy < result.initial_energy, "{category:?}");
        let cd = |p: &[Vec3]| {
            chamfer(p, &truth, ChamferOptions::default())
                .unwrap()
                .distance
        };
        before += cd(&template);
        after += cd(&result.points);
    }
    assert!(after < 0.7 * before, "total CD {before} -> {after}");
}

#[test]
fn bad_inputs_are_errors() {
    let mut rng = Rng::new(5);
    let template = random_cloud(&mut rng, 50, 0.5, 0.0);
    assert!(fit(&template, &[], FitOptions::default()).is_err());
    let nan = vec![Vec3::new(f32::NAN, 0.0, 0.0)];
    assert!(fit(&template, &nan, FitOptions::default()).is_err());
    let negative = FitOptions {
        arap_weight: -1.0,
        ..FitOptions::default()
    };
    let err = fit(&template, &template, negative).unwrap_err().to_string();
    assert!(err.contains("ARAP weight"), "{err}");
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(16))]

    /// Unprojecting a projected point gives it back, from any camera of the hemisphere.
    #[test]
    fn unproject_inverts_project(
        az in 0.0f32..360.0, el in 5.0f32..80.0,
        x in -0.5f32..0.5, y in -0.5f32..0.5, z in -0.5f32..0.5,
    ) {
        let camera = orbit_camera(az, el, 2.0, Intrinsics::from_fov(40.0, 64, 48).unwrap()).unwrap();
        let p = Vec3::new(x, y, z);
        let pr = camera.project(p).unwrap();
        let back = camera.unproject(pr.pixel, pr.depth);
        prop_assert!(back.distance(p) < 1e-5, "{p} -> {back}");
    }
}
