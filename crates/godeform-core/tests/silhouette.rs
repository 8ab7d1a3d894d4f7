use glam::{Mat3, Quat};
use godeform_core::Vec3;
use godeform_core::data::shapes::{Category, generate};
use godeform_core::fit::silhouette::{
    MaskTarget, ShapeObjective, SilhouetteOptions, estimate_pose, refine, rotation_error_degrees,
    silhouette_energy,
};
use godeform_core::geometry::sampling::sample_surface;
use godeform_core::render::camera::{Camera, Intrinsics, Pose, random_view, template_views};
use godeform_core::render::{Image, rasterize_mesh};
use godeform_core::rng::Rng;

use crate::common::{check_gradient_with_step, gradient_points};

fn intrinsics() -> Intrinsics {
    Intrinsics::from_fov(40.0, 128, 128).unwrap()
}

/// A shape of `category` (seed), its surface sample, a random view of it and its mask.
fn scene(category: Category, seed: u64) -> (Vec<Vec3>, Camera, Image<bool>) {
    let shape = generate(category, seed).unwrap();
    let points = sample_surface(&shape.mesh, 1024, seed).unwrap().positions;
    let mut rng = Rng::new(100 + seed);
    let camera = random_view(&mut rng, 2.0, intrinsics()).unwrap();
    let mask = rasterize_mesh(&shape.mesh, &camera).unwrap().mask();
    (points, camera, mask)
}

/// The energy of the module documentation by brute force: every point against every
/// mask pixel (distance to the pixel's square), every sampled pixel centre (the grid of
/// stride `s`) against every projected point.
fn brute_energy(points: &[Vec3], pose: &Pose, k: &Intrinsics, mask: &Image<bool>, s: usize) -> f64 {
    let u: Vec<(f64, f64)> = points
        .iter()
        .map(|&p| {
            let c = pose.rotation * p + pose.translation;
            let c = c.as_dvec3();
            (
                k.fx as f64 * c.x / c.z + k.cx as f64,
                k.fy as f64 * c.y / c.z + k.cy as f64,
            )
        })
        .collect();
    let w = mask.width as usize;
    let pixels: Vec<(usize, usize)> = (0..mask.pixels.len())
        .filter(|&i| mask.pixels[i])
        .map(|i| (i % w, i / w))
        .collect();
    let to_square = |(x, y): (f64, f64), (px, py): (usize, usize)| {
        let dx = x - x.clamp(px as f64, px as f64 + 1.0);
        let dy = y - y.clamp(py as f64, py as f64 + 1.0);
        dx * dx + dy * dy
    };
    let a: f64 = u
        .iter()
        .map(|&q| {
            pixels
                .iter()
                .map(|&p| to_square(q, p))
                .fold(f64::MAX, f64::min)
        })
        .sum::<f64>()
        / u.len() as f64;
    let samples: Vec<(f64, f64)> = pixels
        .iter()
        .filter(|&&(x, y)| x % s == 0 && y % s == 0)
        .map(|&(x, y)| (x as f64 + 0.5, y as f64 + 0.5))
        .collect();
    // Distances beyond the points' reach only: 1.5 sqrt(area / N) pixels.
    let reach = 1.5 * (pixels.len() as f64 / u.len() as f64).sqrt();
    let b: f64 = samples
        .iter()
        .map(|&(qx, qy)| {
            let d = u
                .iter()
                .map(|&(x, y)| ((x - qx).powi(2) + (y - qy).powi(2)).sqrt())
                .fold(f64::MAX, f64::min);
            (d - reach).max(0.0).powi(2)
        })
        .sum::<f64>()
        / samples.len() as f64;
    let z = points
        .iter()
        .map(|&p| (pose.rotation * p + pose.translation).z as f64)
        .sum::<f64>()
        / points.len() as f64;
    (a + b) * (z / k.fx as f64).powi(2)
}

#[test]
fn energy_matches_brute_force_on_random_poses() {
    let k = intrinsics();
    let mut rng = Rng::new(3);
    for (i, category) in [Category::Chair, Category::Mug, Category::Lamp]
        .into_iter()
        .enumerate()
    {
        let (points, camera, mask) = scene(category, i as u64);
        let points = &points[..300];
        // All pixels sampled (stride 1): at most 128 x 128 of them.
        let options = SilhouetteOptions {
            mask_samples: 128 * 128,
            ..SilhouetteOptions::default()
        };
        let target = MaskTarget::new(&mask, &options).unwrap();
        for _ in 0..3 {
            let mut c = || (rng.next_f64() as f32 - 0.5) * 0.4;
            let turn = Quat::from_euler(glam::EulerRot::XYZ, c(), c(), c());
            let truth = camera.camera_from_world();
            let pose = Pose {
                rotation: Mat3::from_quat(turn) * truth.rotation,
                translation: truth.translation + Vec3::new(c(), c(), c()),
            };
            let e = silhouette_energy(points, &pose, &k, &target).unwrap();
            let b = brute_energy(points, &pose, &k, &mask, 1);
            // The module measures to the square of the nearest pixel centre, brute force to
            // the nearest square: at least as far, and only a little farther.
            assert!(
                e >= b * (1.0 - 1e-9) && e <= b * 1.005 + 1e-12,
                "{category:?}: {e} vs brute {b}"
            );
        }
    }
}

#[test]
fn recovers_the_pose_of_rendered_shapes() {
    // From the rig view nearest the truth (what view retrieval gives at best) and three
    // others, the pose of a shape of known geometry is found within a few degrees.
    let k = intrinsics();
    let rig = template_views(16, 2.0, k).unwrap();
    let options = SilhouetteOptions::default();
    let mut errors = Vec::new();
    // Categories without a symmetry that leaves their silhouettes unchanged (a lamp
    // turned about its axis, a table by a quarter turn): for those the rotation is not
    // observable from a silhouette.
    let categories = [
        Category::Chair,
        Category::Airplane,
        Category::Car,
        Category::Mug,
        Category::Display,
        Category::Watercraft,
    ];
    for (i, &category) in categories.iter().cycle().take(18).enumerate() {
        let (points, camera, mask) = scene(category, 20 + i as u64);
        let truth = camera.camera_from_world();
        let mut starts: Vec<Mat3> = rig.iter().map(|v| v.camera_from_world().rotation).collect();
        starts.sort_by(|a, b| {
            rotation_error_degrees(a, &truth.rotation)
                .total_cmp(&rotation_error_degrees(b, &truth.rotation))
        });
        let target = MaskTarget::new(&mask, &options).unwrap();
        let pose = estimate_pose(&points, &target, &k, &starts, &options).unwrap();
        let rotation = rotation_error_degrees(&pose.camera_from_object.rotation, &truth.rotation);
        let translation = pose
            .camera_from_object
            .translation
            .distance(truth.translation);
        errors.push(rotation);
        // Splats of 1024 points leave holes in thin parts: the IoU is below 1 even at the
        // true pose.
        assert!(pose.iou > 0.5, "{category:?}: IoU {}", pose.iou);
        if rotation < 5.0 {
            // The canonical frame's diagonal is 1: a few hundredths off at a distance of 2.
            assert!(
                translation < 0.1,
                "{category:?}: translation off by {translation}"
            );
        }
    }
    errors.sort_by(f64::total_cmp);
    let median = errors[errors.len() / 2];
    let within = errors.iter().filter(|&&e| e < 5.0).count();
    assert!(
        median < 4.0,
        "median rotation error {median} degrees: {errors:?}"
    );
    assert!(within >= 13, "{within} of 18 within 5 degrees: {errors:?}");
}

#[test]
fn the_pose_fit_never_raises_the_energy_and_is_deterministic() {
    let k = intrinsics();
    let options = SilhouetteOptions::default();
    let (points, camera, mask) = scene(Category::Chair, 5);
    let target = MaskTarget::new(&mask, &options).unwrap();
    let truth = camera.camera_from_world();
    let start = Mat3::from_quat(Quat::from_rotation_y(0.5)) * truth.rotation;
    let pose = estimate_pose(&points, &target, &k, &[start], &options).unwrap();
    assert_eq!(
        estimate_pose(&points, &target, &k, &[start], &options).unwrap(),
        pose
    );
    // Its energy is the module's energy at the pose, and below the truth's rotation
    // turned away with the same translation.
    let at = silhouette_energy(&points, &pose.camera_from_object, &k, &target).unwrap();
    assert!(
        (at - pose.energy).abs() <= 1e-6 * at.max(1e-12),
        "{at} vs {}",
        pose.energy
    );
    let away = Pose {
        rotation: start,
        translation: pose.camera_from_object.translation,
    };
    assert!(pose.energy < silhouette_energy(&points, &away, &k, &target).unwrap());
}

#[test]
fn shape_objective_gradient_matches_finite_differences() {
    let k = intrinsics();
    let options = SilhouetteOptions {
        arap_weight: 0.3,
        laplacian_weight: 0.5,
        neighbors: 6,
        ..SilhouetteOptions::default()
    };
    let (points, camera, mask) = scene(Category::Mug, 2);
    let points: Vec<Vec3> = points[..120].to_vec();
    let target = MaskTarget::new(&mask, &options).unwrap();
    let pose = camera.camera_from_world();
    // Shrunk by 20%: many points project outside the (rescaled) mask's pixels, so that
    // both terms are active.
    let pose = Pose {
        rotation: pose.rotation,
        translation: pose.translation * 0.8,
    };
    let objective = ShapeObjective::new(&points, &pose, &k, &target, &options).unwrap();
    let deformed: Vec<Vec3> = points
        .iter()
        .map(|&p| p + 0.02 * Vec3::new(p.y, p.z, p.x).sin())
        .collect();
    let e = objective.evaluate(&deformed).unwrap();
    let grad = gradient_points(&e.gradient);
    // A small step: the nearest-point assignments switch over moves of a pixel.
    check_gradient_with_step(
        |x| objective.evaluate(x).unwrap().value,
        &deformed,
        &grad,
        1e-4,
    );
}

#[test]
fn refinement_lowers_its_objective_and_matches_the_mask_better() {
    // The shape of one chair, the mask of another: refining toward the mask lowers the
    // objective from its start and raises the silhouette IoU (whatever the first pose's
    // IoU: the minimum is tested below).
    let k = intrinsics();
    let options = SilhouetteOptions {
        min_pose_iou: 0.0,
        ..SilhouetteOptions::default()
    };
    let (start, _, _) = scene(Category::Chair, 7);
    let (_, camera, mask) = scene(Category::Chair, 8);
    let target = MaskTarget::new(&mask, &options).unwrap();
    let truth = camera.camera_from_world();
    let before = estimate_pose(&start, &target, &k, &[truth.rotation], &options).unwrap();
    let refined = refine(&start, &target, &k, &[truth.rotation], &options).unwrap();
    assert!(refined.energy <= refined.initial_energy);
    assert!(
        refined.pose.iou > before.iou,
        "IoU {} after vs {} before",
        refined.pose.iou,
        before.iou
    );
    assert_eq!(refined.points.len(), start.len());
    assert!(refined.shape_refined);
    assert_eq!(refined.start_iou, before.iou);
    assert_eq!(
        refine(&start, &target, &k, &[truth.rotation], &options).unwrap(),
        refined
    );
}

#[test]
fn a_pose_below_the_minimum_iou_leaves_the_shape_alone() {
    // The same pair with the minimum IoU just above and just below the first pose's: above
    // it the start and the first pose come back unchanged, at or below it the shape moves.
    let k = intrinsics();
    let (start, _, _) = scene(Category::Chair, 7);
    let (_, camera, mask) = scene(Category::Chair, 8);
    let options = SilhouetteOptions::default();
    let target = MaskTarget::new(&mask, &options).unwrap();
    let rotations = [camera.camera_from_world().rotation];
    let first = estimate_pose(&start, &target, &k, &rotations, &options).unwrap();
    let strict = SilhouetteOptions {
        min_pose_iou: (first.iou + 1e-6).min(1.0),
        ..options
    };
    let kept = refine(&start, &target, &k, &rotations, &strict).unwrap();
    assert!(!kept.shape_refined);
    assert_eq!(kept.points, start);
    assert_eq!(kept.pose, first);
    assert_eq!((kept.iterations, kept.energy), (0, kept.initial_energy));
    let loose = SilhouetteOptions {
        min_pose_iou: first.iou,
        ..options
    };
    let moved = refine(&start, &target, &k, &rotations, &loose).unwrap();
    assert!(moved.shape_refined && moved.points != start);
    assert_eq!(kept.initial_energy, moved.initial_energy);
}

#[test]
fn bad_inputs_are_named_errors() {
    let k = intrinsics();
    let options = SilhouetteOptions::default();
    let empty = Image::filled(128, 128, false);
    let err = MaskTarget::new(&empty, &options).unwrap_err();
    assert!(
        err.to_string().contains("mask") && err.to_string().contains("empty"),
        "{err}"
    );
    let (points, camera, mask) = scene(Category::Mug, 1);
    let target = MaskTarget::new(&mask, &options).unwrap();
    let small = Intrinsics::from_fov(40.0, 64, 64).unwrap();
    let r = camera.camera_from_world().rotation;
    let err = estimate_pose(&points, &target, &small, &[r], &options).unwrap_err();
    assert!(
        err.to_string()
            .contains("128x128 but the camera's image is 64x64"),
        "{err}"
    );
    let err = estimate_pose(&points, &target, &k, &[], &options).unwrap_err();
    assert!(err.to_string().contains("starting rotations"), "{err}");
    let sheared = Mat3::from_cols(Vec3::X, Vec3::new(0.5, 1.0, 0.0), Vec3::Z);
    let err = estimate_pose(&points, &target, &k, &[sheared], &options).unwrap_err();
    assert!(err.to_string().contains("is not a rotation"), "{err}");
    let mut nan = points.clone();
    nan[3].x = f32::NAN;
    assert!(estimate_pose(&nan, &target, &k, &[r], &options).is_err());
    let bad = SilhouetteOptions {
        silhouette_weight: -1.0,
        ..options
    };
    let err = MaskTarget::new(&mask, &bad).unwrap_err();
    assert!(err.to_string().contains("silhouette weight"), "{err}");
    for iou in [-0.1, 1.5, f64::NAN] {
        let bad = SilhouetteOptions {
            min_pose_iou: iou,
            ..options
        };
        let err = MaskTarget::new(&mask, &bad).unwrap_err();
        assert!(err.to_string().contains("minimum pose IoU"), "{err}");
    }
}
