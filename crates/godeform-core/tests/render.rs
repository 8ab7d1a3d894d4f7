use glam::Vec2;
use godeform_core::render::camera::{
    Camera, Intrinsics, Pose, orbit_camera, random_view, template_views,
};
use godeform_core::render::{
    FaceColors, RenderOptions, mask_iou, render_mesh, silhouette_iou, splat_points,
};
use godeform_core::rng::Rng;
use godeform_core::{TriMesh, Vec3};

use crate::common::random_cloud;

fn intrinsics(size: u32) -> Intrinsics {
    Intrinsics::from_fov(40.0, size, size).unwrap()
}

/// A UV sphere of radius `r` at the origin.
fn sphere(r: f32, rings: usize, segments: usize) -> TriMesh {
    let mut v = vec![Vec3::new(0.0, r, 0.0)];
    for i in 1..rings {
        let theta = std::f32::consts::PI * i as f32 / rings as f32;
        for j in 0..segments {
            let phi = std::f32::consts::TAU * j as f32 / segments as f32;
            v.push(
                r * Vec3::new(
                    theta.sin() * phi.cos(),
                    theta.cos(),
                    theta.sin() * phi.sin(),
                ),
            );
        }
    }
    v.push(Vec3::new(0.0, -r, 0.0));
    let last = v.len() as u32 - 1;
    let at = |i: usize, j: usize| (1 + (i - 1) * segments + j % segments) as u32;
    let mut f = Vec::new();
    for j in 0..segments {
        f.push([0, at(1, j + 1), at(1, j)]);
        f.push([last, at(rings - 1, j), at(rings - 1, j + 1)]);
    }
    for i in 1..rings - 1 {
        for j in 0..segments {
            f.push([at(i, j), at(i, j + 1), at(i + 1, j)]);
            f.push([at(i, j + 1), at(i + 1, j + 1), at(i + 1, j)]);
        }
    }
    TriMesh::new(v, f)
}

#[test]
fn cameras_follow_the_opencv_convention() {
    let k = intrinsics(128);
    let cam = Camera::look_at(Vec3::new(0.0, 0.0, 3.0), Vec3::ZERO, Vec3::Y, k).unwrap();
    // The target lands on the principal point at depth 3; world up is image up (v smaller).
    let centre = cam.project(Vec3::ZERO).unwrap();
    assert!(
        (centre.pixel - Vec2::new(64.0, 64.0)).length() < 1e-4 && (centre.depth - 3.0).abs() < 1e-6
    );
    assert!(cam.project(Vec3::new(0.0, 0.5, 0.0)).unwrap().pixel.y < 64.0);
    // Looking along -z with y up, world +x is image right.
    assert!(cam.project(Vec3::new(0.5, 0.0, 0.0)).unwrap().pixel.x > 64.0);
    assert!(
        cam.project(Vec3::new(0.0, 0.0, 4.0)).is_none(),
        "behind the camera"
    );
    let r = cam.world_from_camera.rotation;
    assert!((r.determinant() - 1.0).abs() < 1e-6);
    let pose = cam.world_from_camera;
    let back = Pose::from_rows(&pose.to_rows()).unwrap();
    assert!((back.translation - pose.translation).length() < 1e-6);
    let p = Vec3::new(0.3, -0.2, 0.9);
    assert!((pose.inverse().apply(pose.apply(p)) - p).length() < 1e-5);
    assert!(
        Pose::from_rows(&[
            [2.0, 0.0, 0.0, 0.0],
            [0.0, 1.0, 0.0, 0.0],
            [0.0, 0.0, 1.0, 0.0],
            [0.0, 0.0, 0.0, 1.0]
        ])
        .is_err()
    );
    assert!(Camera::look_at(Vec3::Y, Vec3::ZERO, Vec3::Y, k).is_err());
}

#[test]
fn template_and_target_views_sit_on_the_upper_hemisphere() {
    let k = intrinsics(64);
    for count in [1usize, 3, 8, 16] {
        let views = template_views(count, 2.5, k).unwrap();
        assert_eq!(views.len(), count);
        for v in &views {
            let eye = v.world_from_camera.translation;
            assert!(eye.y > 0.0 && (eye.length() - 2.5).abs() < 1e-4);
            assert!((v.project(Vec3::ZERO).unwrap().pixel - Vec2::new(32.0, 32.0)).length() < 1e-3);
        }
    }
    let mut rng = Rng::new(3);
    let a: Vec<_> = (0..50)
        .map(|_| random_view(&mut rng, 2.5, k).unwrap())
        .collect();
    let mut rng = Rng::new(3);
    let b: Vec<_> = (0..50)
        .map(|_| random_view(&mut rng, 2.5, k).unwrap())
        .collect();
    assert_eq!(a, b, "seeded");
    assert!(a.iter().all(|c| c.world_from_camera.translation.y > 0.0));
}

#[test]
fn a_facing_square_covers_its_projection_at_constant_depth() {
    let k = intrinsics(101);
    let cam = Camera::look_at(Vec3::new(0.0, 0.0, 2.0), Vec3::ZERO, Vec3::Y, k).unwrap();
    let s = 0.4;
    let quad = TriMesh::new(
        vec![
            Vec3::new(-s, -s, 0.0),
            Vec3::new(s, -s, 0.0),
            Vec3::new(s, s, 0.0),
            Vec3::new(-s, s, 0.0),
        ],
        vec![[0, 1, 2], [0, 2, 3]],
    );
    let r = render_mesh(
        &quad,
        FaceColors::Uniform([200, 100, 50]),
        &cam,
        &RenderOptions::default(),
    )
    .unwrap();
    // Pixel centres strictly inside the projected square (side 2 s f / 2).
    let half = s * k.fx / 2.0;
    let (lo, hi) = (k.cx - half, k.cx + half);
    for y in 0..101u32 {
        for x in 0..101u32 {
            let (u, v) = (x as f32 + 0.5, y as f32 + 0.5);
            let inside = u > lo + 1e-3 && u < hi - 1e-3 && v > lo + 1e-3 && v < hi - 1e-3;
            let outside = u < lo - 1e-3 || u > hi + 1e-3 || v < lo - 1e-3 || v > hi + 1e-3;
            if inside {
                assert!(*r.mask.get(x, y), "({x}, {y}) should be covered");
                assert!((r.depth.get(x, y) - 2.0).abs() < 1e-5);
                // Facing the headlight (lit along the view ray to each face's centre):
                // within a level or two of full brightness.
                let rgb = *r.rgb.get(x, y);
                assert!(
                    rgb.iter()
                        .zip([200u8, 100, 50])
                        .all(|(&c, b)| c <= b && c + 2 >= b),
                    "{rgb:?}"
                );
            }
            if outside {
                assert!(
                    !*r.mask.get(x, y)
                        && *r.depth.get(x, y) == 0.0
                        && *r.rgb.get(x, y) == [255, 255, 255]
                );
            }
        }
    }
}

#[test]
fn depth_is_perspective_correct_on_a_tilted_plane() {
    let k = intrinsics(64);
    let cam = orbit_camera(0.0, 0.0, 2.0, k).unwrap();
    // A large plane through the origin tilted about the y axis.
    let n = Vec3::new(0.5, 0.0, 1.0).normalize();
    let (a, b) = (Vec3::Y, n.cross(Vec3::Y).normalize());
    let c = [-1.5f32, 1.5];
    let plane = TriMesh::new(
        vec![
            c[0] * a + c[0] * b,
            c[1] * a + c[0] * b,
            c[1] * a + c[1] * b,
            c[0] * a + c[1] * b,
        ],
        vec![[0, 1, 2], [0, 2, 3]],
    );
    let r = render_mesh(
        &plane,
        FaceColors::Uniform([128; 3]),
        &cam,
        &RenderOptions::default(),
    )
    .unwrap();
    let to_world = cam.world_from_camera;
    let mut checked = 0;
    for y in 0..64u32 {
        for x in 0..64u32 {
            if !*r.mask.get(x, y) {
                continue;
            }
            // The ray through the pixel centre, intersected with the plane in world space.
            let dir_cam = Vec3::new(
                (x as f32 + 0.5 - k.cx) / k.fx,
                (y as f32 + 0.5 - k.cy) / k.fy,
                1.0,
            );
            let origin = to_world.translation;
            let dir = to_world.rotation * dir_cam;
            let t = -origin.dot(n) / dir.dot(n);
            // Camera z of the hit point is t (dir_cam has z = 1).
            assert!(
                (r.depth.get(x, y) - t).abs() < 1e-4 * t,
                "pixel ({x}, {y}): {} vs {t}",
                r.depth.get(x, y)
            );
            checked += 1;
        }
    }
    assert!(checked > 3000);
}

#[test]
fn a_sphere_covers_its_analytic_disk_and_rendering_is_deterministic() {
    let k = intrinsics(128);
    let cam = orbit_camera(30.0, 20.0, 3.0, k).unwrap();
    let mesh = sphere(0.5, 48, 96);
    let colors: Vec<[u8; 3]> = (0..mesh.faces.len())
        .map(|f| godeform_core::render::part_color((f % 3) as u32))
        .collect();
    let r = render_mesh(
        &mesh,
        FaceColors::PerFace(&colors),
        &cam,
        &RenderOptions::default(),
    )
    .unwrap();
    let area = r.mask.pixels.iter().filter(|&&m| m).count() as f64;
    // A sphere of radius r at distance d projects to a disk of radius f r / sqrt(d^2 - r^2).
    let radius_px = f64::from(k.fy) * 0.5 / (9.0f64 - 0.25).sqrt();
    let want = std::f64::consts::PI * radius_px * radius_px;
    assert!((area - want).abs() / want < 0.02, "area {area} vs {want}");
    // The nearest depth is d - r at the centre.
    let centre = *r.depth.get(64, 64);
    assert!((centre - 2.5).abs() < 0.01, "centre depth {centre}");
    let single = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .unwrap();
    let again = single.install(|| {
        render_mesh(
            &mesh,
            FaceColors::PerFace(&colors),
            &cam,
            &RenderOptions::default(),
        )
        .unwrap()
    });
    assert_eq!(again, r, "the same bits on one thread");
    assert!(
        render_mesh(
            &mesh,
            FaceColors::PerFace(&colors[1..]),
            &cam,
            &RenderOptions::default()
        )
        .is_err()
    );
}

#[test]
fn silhouette_iou_matches_a_brute_force_splat() {
    let k = intrinsics(96);
    let cam = orbit_camera(45.0, 30.0, 2.5, k).unwrap();
    let mut rng = Rng::new(17);
    let a = random_cloud(&mut rng, 700, 0.4, 0.0);
    let b: Vec<Vec3> = a
        .iter()
        .map(|&p| p * 1.1 + Vec3::new(0.05, 0.0, 0.0))
        .collect();
    let radius = 0.02;
    // Brute force: a pixel is covered when some point's disk contains its centre.
    let brute = |points: &[Vec3]| -> Vec<bool> {
        let disks: Vec<_> = points
            .iter()
            .filter_map(|&p| {
                cam.project(p)
                    .map(|pr| (pr.pixel, radius * k.fy / pr.depth))
            })
            .collect();
        (0..96 * 96)
            .map(|i| {
                let c = Vec2::new((i % 96) as f32 + 0.5, (i / 96) as f32 + 0.5);
                disks.iter().any(|(p, r)| c.distance_squared(*p) <= r * r)
            })
            .collect()
    };
    let (ma, mb) = (brute(&a), brute(&b));
    let both = ma.iter().zip(&mb).filter(|(x, y)| **x && **y).count() as f64;
    let either = ma.iter().zip(&mb).filter(|(x, y)| **x || **y).count() as f64;
    let got = silhouette_iou(&a, &b, &cam, radius).unwrap();
    assert!(
        (got - both / either).abs() < 1e-12,
        "{got} vs {}",
        both / either
    );
    assert!(got > 0.3 && got < 0.95);
    assert_eq!(splat_points(&a, &cam, radius).unwrap().0.pixels, ma);
    assert_eq!(silhouette_iou(&a, &a, &cam, radius).unwrap(), 1.0);
    let far: Vec<Vec3> = a.iter().map(|&p| p + Vec3::new(5.0, 0.0, 0.0)).collect();
    assert_eq!(silhouette_iou(&a, &far, &cam, radius).unwrap(), 0.0);
    let (empty, _) = splat_points(&[], &cam, radius).unwrap();
    assert_eq!(mask_iou(&empty, &empty), 1.0);
    assert!(splat_points(&a, &cam, 0.0).is_err());
}

#[test]
fn images_and_cameras_round_trip_through_their_files() {
    use godeform_core::io::camera_json::{camera_from_json, read_camera, write_camera};
    use godeform_core::io::image::{
        DEPTH_SCALE, read_depth, read_mask, read_rgb, write_depth, write_mask, write_rgb,
    };
    let dir = std::env::temp_dir().join(format!("godeform-images-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let k = intrinsics(48);
    let cam = orbit_camera(10.0, 35.0, 2.5, k).unwrap();
    let r = render_mesh(
        &sphere(0.5, 12, 24),
        FaceColors::Uniform([10, 200, 30]),
        &cam,
        &RenderOptions::default(),
    )
    .unwrap();
    write_rgb(dir.join("rgb.png"), &r.rgb).unwrap();
    write_mask(dir.join("mask.png"), &r.mask).unwrap();
    write_depth(dir.join("depth.png"), &r.depth).unwrap();
    assert_eq!(read_rgb(dir.join("rgb.png")).unwrap(), r.rgb);
    assert_eq!(read_mask(dir.join("mask.png")).unwrap(), r.mask);
    let depth = read_depth(dir.join("depth.png")).unwrap();
    for (a, b) in depth.pixels.iter().zip(&r.depth.pixels) {
        assert!((a - b).abs() <= 0.5 / DEPTH_SCALE + 1e-6);
    }
    let far = godeform_core::render::Image::filled(2, 2, 7.0f32);
    assert!(
        write_depth(dir.join("far.png"), &far)
            .unwrap_err()
            .to_string()
            .contains("does not fit")
    );
    std::fs::write(dir.join("bad.png"), b"not a png").unwrap();
    assert!(
        read_rgb(dir.join("bad.png"))
            .unwrap_err()
            .to_string()
            .contains("bad.png")
    );
    assert!(
        read_depth(dir.join("rgb.png")).is_err(),
        "an RGB image is not a depth map"
    );

    write_camera(dir.join("camera.json"), &cam).unwrap();
    let back = read_camera(dir.join("camera.json")).unwrap();
    assert_eq!(back.intrinsics, cam.intrinsics);
    assert!(
        (back.world_from_camera.translation - cam.world_from_camera.translation).length() < 1e-6
    );
    let err = camera_from_json(r#"{"fx": 1, "fy": 1, "cx": 0, "cy": 0, "width": 4}"#)
        .unwrap_err()
        .to_string();
    assert!(err.contains("height"), "{err}");
    std::fs::remove_dir_all(&dir).unwrap();
}

/// The rasteriser against parry's ray casts through the same pixel centres, on
/// generated shapes of every category from random views: the same coverage and depth
/// except on silhouette and crease pixels.
#[test]
fn rasterised_depth_matches_ray_casts() {
    use godeform_core::data::shapes::{Category, generate};
    use godeform_core::render::visibility::RayScene;
    let mut rng = Rng::new(21);
    for (c, category) in Category::ALL.iter().enumerate() {
        let shape = generate(*category, c as u64).unwrap();
        let camera = random_view(&mut rng, 2.0, intrinsics(128)).unwrap();
        let raster = render_mesh(
            &shape.mesh,
            FaceColors::Uniform([255, 255, 255]),
            &camera,
            &RenderOptions::default(),
        )
        .unwrap();
        let rays = RayScene::new(&shape.mesh).unwrap().depth(&camera);
        let (mut both, mut differ, mut agree_depth) = (0usize, 0usize, 0usize);
        for (r, d) in rays.pixels.iter().zip(&raster.depth.pixels) {
            if (*r > 0.0) != (*d > 0.0) {
                differ += 1;
            } else if *r > 0.0 {
                both += 1;
                if (r - d).abs() < 1e-4 * r {
                    agree_depth += 1;
                }
            }
        }
        assert!(both > 300, "{category:?}: {both} covered pixels");
        assert!(
            differ * 50 < both,
            "{category:?}: coverage differs at {differ} of {both}"
        );
        assert!(
            agree_depth * 100 > 98 * both,
            "{category:?}: depth agrees at {agree_depth} of {both}"
        );
    }
}

/// Ray-cast visibility of surface points against the z-test on the rasterised depth
/// that the model's lifting uses.
#[test]
fn ray_cast_visibility_agrees_with_the_depth_test() {
    use godeform_core::data::shapes::{Category, generate};
    use godeform_core::geometry::sampling::sample_surface;
    use godeform_core::render::visibility::RayScene;
    let shape = generate(Category::Chair, 3).unwrap();
    let points = sample_surface(&shape.mesh, 2000, 1).unwrap().positions;
    let scene = RayScene::new(&shape.mesh).unwrap();
    for camera in template_views(4, 2.0, intrinsics(256)).unwrap() {
        let seen = scene.visible(&camera, &points, 2e-3).unwrap();
        let depth = render_mesh(
            &shape.mesh,
            FaceColors::Uniform([255, 255, 255]),
            &camera,
            &RenderOptions::default(),
        )
        .unwrap()
        .depth;
        let z_test: Vec<bool> = points
            .iter()
            .map(|&p| {
                let pr = camera.project(p).unwrap();
                let (x, y) = (pr.pixel.x as u32, pr.pixel.y as u32);
                let d = *depth.get(x.min(255), y.min(255));
                d > 0.0 && pr.depth <= d + 0.01
            })
            .collect();
        // The z-test is discrete (one depth per pixel): it misses some visible points
        // on grazing and thin parts, and lets a few just-hidden ones through.
        let visible = seen.iter().filter(|&&v| v).count();
        let passed = z_test.iter().filter(|&&v| v).count();
        let both = seen.iter().zip(&z_test).filter(|(a, b)| **a && **b).count();
        assert!(visible > 300 && visible < 1900, "{visible} visible");
        assert!(both * 100 >= 92 * passed, "precision: {both} of {passed}");
        assert!(both * 100 >= 85 * visible, "recall: {both} of {visible}");
    }
}
