//! End-to-end tests of the `godeform` binary on the shipped assets.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use godeform_core::data::shapes::Category;

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

fn godeform(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_godeform"))
        .args(args)
        .current_dir(root())
        .output()
        .expect("the godeform binary runs")
}

/// Runs the binary, which must succeed, and parses its stdout as JSON.
fn godeform_json(args: &[&str]) -> serde_json::Value {
    let out = godeform(args);
    assert!(
        out.status.success(),
        "godeform {}: {}",
        args.join(" "),
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("JSON on stdout")
}

/// Writes a grasp file of `(position, inward normal)` contacts with the library's writer.
fn write_grasp(
    path: &Path,
    friction: f64,
    contacts: impl Iterator<Item = (godeform_core::Vec3, godeform_core::Vec3)>,
) {
    use godeform_core::grasp::{Contact, Grasp};
    let grasp = Grasp {
        contacts: contacts
            .map(|(position, normal)| Contact { position, normal })
            .collect(),
        friction,
        torque_scale: None,
    };
    let text = godeform_core::io::grasp_json::grasp_to_json(&grasp).unwrap();
    std::fs::write(path, text).unwrap();
}

/// A fresh folder `<tmp>/<name>-<pid>` holding a small generated dataset in `data/`
/// (4 shapes per seen category, 64 px, one view, 256 points): `(folder, dataset)`.
fn small_dataset(name: &str) -> (PathBuf, PathBuf) {
    generated_dataset(name, &["--shapes-per-category", "4", "--resolution", "64"])
}

/// The dataset's first test target and the first template of its category: (template
/// folder, target folder, category).
fn first_test_pair(data: &Path) -> (PathBuf, PathBuf, String) {
    use godeform_core::data::dataset::{Role, read_manifest, shape_dir};
    let manifest = read_manifest(data).unwrap();
    let test = manifest
        .shapes
        .iter()
        .find(|e| e.role == Role::Test)
        .unwrap();
    let template = manifest
        .shapes
        .iter()
        .find(|e| e.role == Role::Template && e.category == test.category)
        .unwrap();
    (
        shape_dir(data, template).unwrap(),
        shape_dir(data, test).unwrap(),
        test.category.clone(),
    )
}

/// A small dataset the embedded network takes (its 1024 points per shape): four shapes
/// per seen category at 64 pixels, as [`generated_dataset`] places it.
fn network_dataset(name: &str) -> (PathBuf, PathBuf) {
    generated_dataset_with_points(
        name,
        "1024",
        &["--shapes-per-category", "4", "--resolution", "64"],
    )
}

/// A fresh folder `<tmp>/<name>-<pid>` holding a dataset generated into `data/` with one
/// template per seen category, one view, 256 points and the `extra` options.
fn generated_dataset(name: &str, extra: &[&str]) -> (PathBuf, PathBuf) {
    generated_dataset_with_points(name, "256", extra)
}

/// [`generated_dataset`] with `points` points per shape.
/// A fresh folder `<tmp>/<name>-<pid>` for the outputs of one test.
fn fresh_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn generated_dataset_with_points(name: &str, points: &str, extra: &[&str]) -> (PathBuf, PathBuf) {
    let dir = fresh_dir(name);
    let data = dir.join("data");
    let mut args = vec![
        "dataset",
        "generate",
        data.to_str().unwrap(),
        "--templates",
        "1",
        "--views",
        "1",
        "--points",
        points,
    ];
    args.extend_from_slice(extra);
    let out = godeform(&args);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    (dir, data)
}

#[test]
fn generate_takes_the_unseen_categories_sizes_the_aspect_jitter_and_the_extra_categories() {
    let (dir, data) = generated_dataset(
        "godeform-cli-unseen",
        &[
            "--shapes-per-category",
            "2",
            "--unseen-templates",
            "3",
            "--unseen-targets",
            "2",
            "--resolution",
            "16",
            "--aspect-jitter",
            "0.2",
            "--extra-categories",
            "watercraft,lamp,watercraft",
        ],
    );
    let manifest: godeform_core::data::dataset::Manifest =
        serde_json::from_str(&std::fs::read_to_string(data.join("manifest.json")).unwrap())
            .unwrap();
    let count = |role: godeform_core::data::dataset::Role| {
        manifest
            .shapes
            .iter()
            .filter(|e| e.category == "mug" && e.role == role)
            .count()
    };
    assert_eq!(count(godeform_core::data::dataset::Role::Template), 3);
    assert_eq!(count(godeform_core::data::dataset::Role::Test), 2);
    assert_eq!(
        (
            manifest.config.unseen_templates,
            manifest.config.unseen_targets
        ),
        (3, 2)
    );
    assert_eq!(manifest.config.aspect_jitter, 0.2);
    // Given twice and out of order, kept once each in declaration order.
    assert_eq!(
        manifest.config.extra_categories,
        [Category::Lamp, Category::Watercraft]
    );
    assert!(!manifest.shapes.iter().any(|e| e.category == "faucet"));
    assert_eq!(
        manifest
            .shapes
            .iter()
            .filter(|e| e.category == "watercraft" && e.seen)
            .count(),
        2
    );
    assert_eq!(
        manifest
            .shapes
            .iter()
            .filter(|e| e.role == godeform_core::data::dataset::Role::Train)
            .count(),
        9,
        "one training target per seen category, the 2 extra ones included"
    );
    for e in &manifest.shapes {
        let train = e.role == godeform_core::data::dataset::Role::Train;
        assert_eq!(e.stretch.is_some(), train, "{}", e.id);
    }
    let bad = godeform(&[
        "dataset",
        "generate",
        dir.join("bad").to_str().unwrap(),
        "--aspect-jitter",
        "1.5",
    ]);
    assert!(!bad.status.success());
    let stderr = String::from_utf8_lossy(&bad.stderr);
    assert!(
        stderr.contains("aspect_jitter") && stderr.contains("1.5"),
        "{stderr}"
    );
    for (name, says) in [("sofa", "unknown category"), ("mug", "not an extra one")] {
        let bad = godeform(&[
            "dataset",
            "generate",
            dir.join("bad").to_str().unwrap(),
            "--extra-categories",
            name,
        ]);
        assert!(!bad.status.success());
        let stderr = String::from_utf8_lossy(&bad.stderr);
        assert!(stderr.contains(name) && stderr.contains(says), "{stderr}");
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

const TEMPLATE: &str = "assets/geometry/template.ply";
const TARGET: &str = "assets/geometry/target.ply";

#[test]
fn metrics_on_the_shipped_clouds_agree_with_the_library() {
    let out = godeform(&["metrics", TEMPLATE, TARGET, "--format", "json"]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let json: serde_json::Value = serde_json::from_slice(&out.stdout).expect("JSON on stdout");
    let a = godeform_core::io::read_mesh(root().join(TEMPLATE))
        .unwrap()
        .vertices
        .positions;
    let b = godeform_core::io::read_mesh(root().join(TARGET))
        .unwrap()
        .vertices
        .positions;
    let cd = godeform_core::geometry::chamfer::chamfer(&a, &b, Default::default()).unwrap();
    let emd = godeform_core::geometry::emd::emd(&a, &b, Default::default()).unwrap();
    assert_eq!(json["chamfer"]["distance"].as_f64(), Some(cd.distance));
    assert_eq!(json["emd"]["distance"].as_f64(), Some(emd.distance));
    assert_eq!(json["a"]["points"].as_u64(), Some(1024));
    // The two shipped shapes differ: a box and its tapered, bent version.
    assert!(cd.distance > 1e-3 && emd.distance > 1e-2);

    let text = godeform(&["metrics", TEMPLATE, TARGET]);
    let text = String::from_utf8_lossy(&text.stdout);
    assert!(
        text.contains(&format!("CD  x 1e3: {:.4}", cd.distance * 1e3)),
        "{text}"
    );
    assert!(
        text.contains(&format!("EMD x 1e2: {:.4}", emd.distance * 1e2)),
        "{text}"
    );
}

#[test]
fn bad_input_exits_with_2_and_names_the_file() {
    let out = godeform(&["metrics", TEMPLATE, "assets/geometry/missing.ply"]);
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("missing.ply") && err.contains("No such file"),
        "{err}"
    );

    let dir = std::env::temp_dir().join(format!("godeform-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let bad = dir.join("truncated.ply");
    std::fs::write(&bad, "ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\nproperty float z\nend_header\n0 0 0\n").unwrap();
    let out = godeform(&["metrics", bad.to_str().unwrap(), TARGET]);
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("truncated.ply") && err.contains("vertex 1"),
        "{err}"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn emd_is_reported_as_undefined_for_unequal_sizes() {
    let dir = std::env::temp_dir().join(format!("godeform-cli-sizes-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let mesh = godeform_core::io::read_mesh(root().join(TARGET)).unwrap();
    let half = godeform_core::TriMesh::new(mesh.vertices.positions[..512].to_vec(), Vec::new());
    let path = dir.join("half.ply");
    godeform_core::io::ply::write_ply(&path, &half, Default::default()).unwrap();
    let out = godeform(&[
        "metrics",
        TEMPLATE,
        path.to_str().unwrap(),
        "--format",
        "json",
    ]);
    assert!(out.status.success());
    let json: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert!(json["emd"].is_null());
    assert!(json["chamfer"]["distance"].as_f64().unwrap() > 0.0);
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn shapes_sheet_writes_a_grid_of_renders() {
    let dir = std::env::temp_dir().join(format!("godeform-sheet-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let out = dir.join("sheet.png");
    let run = godeform(&[
        "shapes",
        "sheet",
        out.to_str().unwrap(),
        "--per-category",
        "3",
        "--resolution",
        "40",
        "--categories",
        "mug,chair",
    ]);
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    let sheet = godeform_core::io::image::read_rgb(&out).unwrap();
    assert_eq!((sheet.width, sheet.height), (120, 80));
    // Every tile shows something: not all background.
    for row in 0..2u32 {
        for col in 0..3u32 {
            let drawn = (0..40)
                .flat_map(|y| (0..40).map(move |x| (x, y)))
                .filter(|&(x, y)| *sheet.get(col * 40 + x, row * 40 + y) != [255, 255, 255])
                .count();
            assert!(drawn > 50, "tile ({row}, {col}) has {drawn} drawn pixels");
        }
    }
    let bad = godeform(&[
        "shapes",
        "sheet",
        out.to_str().unwrap(),
        "--categories",
        "sofa",
    ]);
    assert_eq!(bad.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&bad.stderr).contains("unknown category"));
    std::fs::remove_dir_all(&dir).unwrap();
}

/// `godeform fit` on a generated dataset pair writes a PLY in correspondence with the
/// template, a panel of four tiles and an MCAP recording that reads back.
#[test]
fn fit_writes_points_panel_and_a_recording_that_reads_back() {
    let (dir, data) = small_dataset("godeform-cli-fit");
    let shapes = data.join("shapes/chair");
    let (template, target) = (shapes.join("chair_0000"), shapes.join("chair_0001"));
    let path = |d: &Path, f: &str| d.join(f).to_str().unwrap().to_owned();
    let (ply, png, mcap) = (
        dir.join("fit.ply"),
        dir.join("panel.png"),
        dir.join("fit.mcap"),
    );
    let now = || {
        std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .unwrap()
            .as_nanos() as u64
    };
    let started = now();
    let report = godeform_json(&[
        "fit",
        "--template",
        &path(&template, "points.ply"),
        "--depth",
        &path(&target, "views/00/depth.png"),
        "--camera",
        &path(&target, "views/00/camera.json"),
        "--image",
        &path(&target, "views/00/rgb.png"),
        "--ground-truth",
        &path(&target, "points.ply"),
        "--out",
        ply.to_str().unwrap(),
        "--render",
        png.to_str().unwrap(),
        "--mcap",
        mcap.to_str().unwrap(),
        "--format",
        "json",
    ]);
    assert!(report["cd"].as_f64().unwrap() < report["cd_before"].as_f64().unwrap());
    assert!(report["energy"].as_f64().unwrap() < report["energy_before"].as_f64().unwrap());

    // The PLY: deformed points, displacement from the template, template index.
    let template_points = godeform_core::io::read_mesh(template.join("points.ply"))
        .unwrap()
        .vertices
        .positions;
    let fitted = godeform_core::io::ply::read_ply(&ply).unwrap().vertices;
    assert_eq!(fitted.len(), template_points.len());
    let index = fitted.property("template_index").unwrap();
    let dx = fitted.property("dx").unwrap();
    for i in 0..fitted.len() {
        assert_eq!(index.get_f64(i), Some(i as f64));
        let expected = fitted.positions[i].x - template_points[i].x;
        assert!((dx.get_f64(i).unwrap() - f64::from(expected)).abs() < 1e-6);
    }

    let ended = now();
    // The panel: image, template, result, ground truth side by side, each under its
    // label (dark text on a white strip), over the colours' legend.
    let panel = godeform_core::io::image::read_rgb(&png).unwrap();
    assert_eq!(panel.width, 4 * 64);
    let image = godeform_core::io::image::read_rgb(target.join("views/00/rgb.png")).unwrap();
    // At 64 pixels a tile's label is at scale 1: 8-pixel glyphs with 4-pixel margins.
    let strip = 16;
    assert!(panel.height > strip + 64 + 16, "{}", panel.height);
    for y in 0..64 {
        for x in 0..64 {
            assert_eq!(panel.get(x, strip + y), image.get(x, y));
        }
    }
    for tile in 0..4 {
        let ink = (0..strip)
            .flat_map(|y| (tile * 64..tile * 64 + 64).map(move |x| (x, y)))
            .filter(|&(x, y)| panel.get(x, y).iter().all(|&c| c < 80))
            .count();
        assert!(ink > 10, "tile {tile}'s label has {ink} dark pixels");
    }

    // The recording: Foxglove messages on the expected topics, the deformed cloud's
    // bytes equal to the PLY's points.
    let bytes = std::fs::read(&mcap).unwrap();
    let mut topics = std::collections::BTreeMap::new();
    for message in mcap::MessageStream::new(&bytes).unwrap() {
        let message = message.unwrap();
        let schema = message.channel.schema.as_ref().unwrap();
        assert_eq!(message.channel.message_encoding, "json");
        assert_eq!(schema.encoding, "jsonschema");
        let json: serde_json::Value = serde_json::from_slice(&message.data).unwrap();
        // Logged at the wall clock of the run, the message's own stamp the same time.
        assert!((started..=ended).contains(&message.log_time));
        if let Some(stamp) = json.get("timestamp") {
            assert_eq!(stamp["sec"], message.log_time / 1_000_000_000);
        }
        if message.channel.topic == "/deformed" {
            assert_eq!(schema.name, "foxglove.PointCloud");
            use base64::Engine;
            let data = base64::engine::general_purpose::STANDARD
                .decode(json["data"].as_str().unwrap())
                .unwrap();
            assert_eq!(data.len(), 16 * fitted.len());
            for (chunk, p) in data.chunks_exact(16).zip(&fitted.positions) {
                let x = f32::from_le_bytes(chunk[0..4].try_into().unwrap());
                let z = f32::from_le_bytes(chunk[8..12].try_into().unwrap());
                assert_eq!((x, z), (p.x, p.z));
            }
        }
        if message.channel.topic == "/target/image" {
            assert_eq!(schema.name, "foxglove.RawImage");
            assert_eq!(json["width"], 64);
        }
        *topics.entry(message.channel.topic.clone()).or_insert(0) += 1;
    }
    let expected = [
        "/deformed",
        "/ground_truth",
        "/target/calibration",
        "/target/image",
        "/template",
        "/tf",
    ];
    assert_eq!(
        topics.keys().map(String::as_str).collect::<Vec<_>>(),
        expected
    );
    assert!(topics.values().all(|&n| n == 1));
    std::fs::remove_dir_all(&dir).unwrap();
}

/// `godeform transfer`: part labels of a template through a fit's correspondence onto
/// the deformed points, and onto the target's own points by nearest neighbours.
#[test]
fn transfer_moves_labels_through_the_correspondence_and_onto_a_target() {
    let (dir, data) = small_dataset("godeform-cli-transfer");
    let shapes = data.join("shapes/mug");
    let (template, target) = (shapes.join("mug_0000"), shapes.join("mug_0005"));
    let s = |p: &Path| p.to_str().unwrap().to_owned();
    let fitted = dir.join("fit.ply");
    let out = godeform(&[
        "fit",
        "--template",
        &s(&template.join("points.ply")),
        "--depth",
        &s(&target.join("views/00/depth.png")),
        "--camera",
        &s(&target.join("views/00/camera.json")),
        "--out",
        &s(&fitted),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let keypoints = dir.join("kp.json");
    std::fs::write(&keypoints, r#"{"rim": [0.0, 0.5, 0.0]}"#).unwrap();
    let (onto, labels, png) = (
        dir.join("onto.ply"),
        dir.join("part.npy"),
        dir.join("t.png"),
    );
    let report = godeform_json(&[
        "transfer",
        "--template",
        &s(&template),
        "--deformed",
        &s(&fitted),
        "--onto",
        &s(&target.join("points.ply")),
        "--keypoints",
        &s(&keypoints),
        "--out",
        &s(&onto),
        "--npy",
        &s(&labels),
        "--render",
        &s(&png),
        "--format",
        "json",
    ]);
    assert_eq!(report["attributes"], serde_json::json!(["part"]));
    let tp = godeform_core::io::ply::read_ply(template.join("points.ply"))
        .unwrap()
        .vertices;
    let fit_points = godeform_core::io::ply::read_ply(&fitted)
        .unwrap()
        .vertices
        .positions;
    let target_points = godeform_core::io::read_mesh(target.join("points.ply"))
        .unwrap()
        .vertices
        .positions;
    let got = godeform_core::io::ply::read_ply(&onto).unwrap().vertices;
    assert_eq!(got.positions, target_points);
    // Each target point carries the template label of its nearest fitted point (brute force).
    let template_parts = tp.property("part").unwrap();
    let transferred = got.property("part").unwrap();
    for (j, q) in target_points.iter().enumerate() {
        let nearest = (0..fit_points.len())
            .min_by(|&a, &b| {
                fit_points[a]
                    .distance_squared(*q)
                    .total_cmp(&fit_points[b].distance_squared(*q))
                    .then(a.cmp(&b))
            })
            .unwrap();
        assert_eq!(transferred.get_f64(j), template_parts.get_f64(nearest));
    }
    let npy = godeform_core::io::npy::read_npy(&labels).unwrap();
    assert_eq!(npy.shape, [target_points.len()]);
    let kp = &report["keypoints"][0];
    let i = kp["template_point"].as_u64().unwrap() as usize;
    let p = fit_points[i];
    assert_eq!(kp["position"], serde_json::json!([p.x, p.y, p.z]));
    assert!(godeform_core::io::image::read_rgb(&png).is_ok());
    let bad = godeform(&["transfer", "--template", &s(&template), "--out", &s(&onto)]);
    assert_eq!(bad.status.code(), Some(2));
    assert!(
        String::from_utf8_lossy(&bad.stderr).contains("give --deformed d.ply or --image x.png")
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

/// A template cloud denser than the network's N: deform, `template prepare`, and
/// `transfer` read it once and the same way, and every result's `template_index` leads
/// back to the point of the file it came from.
#[test]
fn a_dense_template_cloud_is_read_once_and_its_indices_lead_back_to_its_points() {
    use godeform_core::geometry::cloud::{PointCloud, Scalars};
    let dir = fresh_dir("godeform-cli-dense-template");
    let s = |p: &Path| p.to_str().unwrap().to_owned();
    let mesh =
        godeform_core::io::read_mesh(root().join("assets/templates/chair/chair_0000/mesh.ply"))
            .unwrap();
    let samples = godeform_core::geometry::sampling::sample_surface(&mesh, 2048, 7).unwrap();
    let mut cloud = PointCloud::from_positions(samples.positions);
    cloud
        .set_property("label", Scalars::I32((0..2048).collect()))
        .unwrap();
    let dense = dir.join("dense.ply");
    godeform_core::io::ply::write_ply_cloud(
        &dense,
        &cloud,
        godeform_core::io::ply::Encoding::BinaryLittleEndian,
    )
    .unwrap();
    let image = "assets/examples/chair/rgb.png";
    let index_of = |p: &Path| -> Vec<i32> {
        let read = godeform_core::io::ply::read_ply(p).unwrap().vertices;
        match read.property("template_index") {
            Some(Scalars::I32(v)) => v.clone(),
            other => panic!("{}: template_index {other:?}", p.display()),
        }
    };
    let deformed = dir.join("deformed.ply");
    let deform = |template: &Path, out: &Path| {
        let args = [
            "deform",
            "--template",
            &s(template),
            "--image",
            image,
            "--out",
            &s(out),
            "--device",
            "cpu",
            "--format",
            "json",
        ];
        godeform_json(&args)
    };
    deform(&dense, &deformed);
    let index = index_of(&deformed);
    let got = godeform_core::io::ply::read_ply(&deformed)
        .unwrap()
        .vertices;
    assert_eq!(index.len(), 1024);
    let distinct: std::collections::BTreeSet<i32> = index.iter().copied().collect();
    assert_eq!(distinct.len(), 1024, "the kept points are distinct");
    assert!(
        index.iter().any(|&i| i >= 1024),
        "kept from all over the cloud, not its first 1024"
    );
    let component = |name: &str| match got.property(name) {
        Some(Scalars::F32(v)) => v.clone(),
        other => panic!("{name}: {other:?}"),
    };
    let (dx, dy, dz) = (component("dx"), component("dy"), component("dz"));
    for (k, &i) in index.iter().enumerate() {
        let back = got.positions[k] - godeform_core::Vec3::new(dx[k], dy[k], dz[k]);
        assert!(
            (back - cloud.positions[i as usize]).length() < 1e-5,
            "point {k}: template_index {i}"
        );
    }
    // The prepared cache keeps the indices.
    let cache = dir.join("dense.template.safetensors");
    let prepared = godeform(&[
        "template",
        "prepare",
        &s(&dense),
        "--out",
        &s(&cache),
        "--device",
        "cpu",
        "--quiet",
    ]);
    assert!(
        prepared.status.success(),
        "{}",
        String::from_utf8_lossy(&prepared.stderr)
    );
    let from_cache = dir.join("from_cache.ply");
    deform(&cache, &from_cache);
    assert_eq!(index_of(&from_cache), index);
    assert_eq!(ply_points(&from_cache), got.positions);
    // transfer, on the network's deformation and on the deform output, carries each kept
    // point's own label: its index in the file.
    for (source, out) in [("--image", "by_image.ply"), ("--deformed", "by_file.ply")] {
        let out = dir.join(out);
        let from = if source == "--image" {
            image.to_owned()
        } else {
            s(&deformed)
        };
        let args = [
            "transfer",
            "--template",
            &s(&dense),
            source,
            &from,
            "--out",
            &s(&out),
            "--device",
            "cpu",
            "--format",
            "json",
        ];
        godeform_json(&args);
        let t = godeform_core::io::ply::read_ply(&out).unwrap().vertices;
        let labels: Vec<f64> = (0..t.len())
            .map(|k| t.property("label").unwrap().get_f64(k).unwrap())
            .collect();
        assert_eq!(
            labels,
            index.iter().map(|&i| f64::from(i)).collect::<Vec<_>>(),
            "{source}"
        );
        assert_eq!(t.positions, got.positions, "{source}");
    }
    // A mesh's sample count is the network's own with --image.
    let refused = godeform(&[
        "transfer",
        "--template",
        "assets/templates/chair/chair_0000/mesh.ply",
        "--image",
        image,
        "--points",
        "512",
        "--device",
        "cpu",
    ]);
    assert_eq!(refused.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&refused.stderr).contains("--points 512"));
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn grasp_moves_contacts_reports_quality_and_writes_a_scene() {
    use godeform_core::geometry::cloud::{PointCloud, Scalars};
    use godeform_core::io::ply::{Encoding, write_ply_cloud};
    let dir = fresh_dir("godeform-cli-grasp");
    let s = |p: &Path| p.to_str().unwrap().to_owned();
    // A sphere of points, and its deformation stretched 1.5x along x.
    let mut rng = godeform_core::rng::Rng::new(9);
    let sphere: Vec<godeform_core::Vec3> = (0..1500)
        .map(|_| {
            godeform_core::Vec3::new(
                rng.normal() as f32,
                rng.normal() as f32,
                rng.normal() as f32,
            )
            .normalize()
                * 0.5
        })
        .collect();
    let (template, deformed) = (dir.join("sphere.ply"), dir.join("deformed.ply"));
    write_ply_cloud(
        &template,
        &PointCloud::from_positions(sphere.clone()),
        Encoding::Ascii,
    )
    .unwrap();
    let mut stretched = PointCloud::from_positions(
        sphere
            .iter()
            .map(|p| *p * godeform_core::Vec3::new(1.5, 1.0, 1.0))
            .collect(),
    );
    stretched
        .set_property("template_index", Scalars::U32((0..1500).collect()))
        .unwrap();
    write_ply_cloud(&deformed, &stretched, Encoding::BinaryLittleEndian).unwrap();
    // Three fingers at 120 degrees on the equator, pushing in.
    let grasp = dir.join("grasp.json");
    write_grasp(
        &grasp,
        0.5,
        (0..3).map(|i| {
            let a = std::f32::consts::TAU * i as f32 / 3.0;
            let radial = godeform_core::Vec3::new(a.cos(), 0.0, a.sin());
            (0.5 * radial, -radial)
        }),
    );
    let (out, png, scene) = (
        dir.join("moved.json"),
        dir.join("g.png"),
        dir.join("g.mcap"),
    );
    let report = godeform_json(&[
        "grasp",
        "--grasp",
        &s(&grasp),
        "--template",
        &s(&template),
        "--deformed",
        &s(&deformed),
        "--out",
        &s(&out),
        "--render",
        &s(&png),
        "--mcap",
        &s(&scene),
        "--format",
        "json",
    ]);
    assert_eq!(report["before"]["force_closure"], true);
    assert_eq!(report["after"]["force_closure"], true);
    assert!(report["before"]["epsilon"].as_f64().unwrap() > 0.0);
    let moved = godeform_core::io::grasp_json::read_grasp(&out).unwrap();
    for (i, c) in moved.contacts.iter().enumerate() {
        let a = std::f32::consts::TAU * i as f32 / 3.0;
        let expected = godeform_core::Vec3::new(0.75 * a.cos(), 0.0, 0.5 * a.sin());
        assert!(c.position.distance(expected) < 0.08, "{c:?} vs {expected}");
        assert!(c.normal.dot(-expected.normalize()) > 0.9, "{c:?}");
    }
    assert!(godeform_core::io::image::read_rgb(&png).is_ok());
    let bytes = std::fs::read(&scene).unwrap();
    let mut arrows = 0;
    for message in mcap::MessageStream::new(&bytes).unwrap() {
        let message = message.unwrap();
        if message.channel.topic == "/deformed/grasp" {
            let v: serde_json::Value = serde_json::from_slice(&message.data).unwrap();
            arrows += v["entities"][0]["arrows"].as_array().unwrap().len();
        }
    }
    assert_eq!(arrows, 3);
    // A broken grasp file is named.
    std::fs::write(&grasp, r#"{"friction": 0.5, "contacts": []}"#).unwrap();
    let bad = godeform(&[
        "grasp",
        "--grasp",
        &s(&grasp),
        "--template",
        &s(&template),
        "--deformed",
        &s(&deformed),
    ]);
    assert_eq!(bad.status.code(), Some(2));
    let err = String::from_utf8_lossy(&bad.stderr);
    assert!(
        err.contains("grasp.json") && err.contains("no contacts"),
        "{err}"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

/// The embedded default model in assets/model (the tests that need it).
fn default_model() -> PathBuf {
    root().join("assets/model/model.safetensors")
}

/// The points of a PLY file.
fn ply_points(p: &Path) -> Vec<godeform_core::Vec3> {
    godeform_core::io::ply::read_ply(p)
        .unwrap()
        .vertices
        .positions
}

/// `godeform deform --format json` of a shipped example with a category's first shipped
/// template (and `extra` flags) into `out`: its JSON summary.
fn deform_shipped_example(category: &str, out: &Path, extra: &[&str]) -> serde_json::Value {
    let template = format!("assets/templates/{category}/{category}_0000");
    let image = format!("assets/examples/{category}/rgb.png");
    let args = [
        &[
            "deform",
            "--template",
            &template,
            "--image",
            &image,
            "--out",
            out.to_str().unwrap(),
            "--device",
            "cpu",
            "--format",
            "json",
        ][..],
        extra,
    ]
    .concat();
    godeform_json(&args)
}

#[test]
fn the_embedded_model_brings_the_templates_closer_to_the_shipped_examples() {
    assert!(
        default_model().exists(),
        "assets/model/model.safetensors is missing"
    );
    let dir = fresh_dir("godeform-cli-default");
    let cd = |a: &[godeform_core::Vec3], b: &[godeform_core::Vec3]| {
        godeform_core::geometry::chamfer::chamfer(a, b, Default::default())
            .unwrap()
            .distance
    };
    // Over the seen categories' examples, with each category's first shipped template,
    // the deformation brings the template closer to the object in the image on average.
    let (mut before, mut after) = (0.0, 0.0);
    for category in [
        "chair", "table", "airplane", "car", "cabinet", "bowl", "bottle",
    ] {
        let out = dir.join(format!("{category}.ply"));
        let report = deform_shipped_example(category, &out, &[]);
        // Trained weights (untrained ones would carry trained_steps 0 and a warning).
        assert!(report["trained_steps"].as_u64().unwrap() > 0);
        let truth = ply_points(&root().join(format!("assets/examples/{category}/points.ply")));
        let template = root().join(format!(
            "assets/templates/{category}/{category}_0000/points.ply"
        ));
        before += cd(&ply_points(&template), &truth);
        after += cd(&ply_points(&out), &truth);
    }
    assert!(
        after < 0.8 * before,
        "mean CD {after} after vs {before} before"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn weights_in_a_training_run_folder_deform_as_the_embedded_ones() {
    // The same weights in a training run folder, where config.json is the trainer's
    // config: the model config is taken from model.json, and the result is the same.
    let dir = fresh_dir("godeform-cli-run-folder");
    let run = dir.join("run");
    std::fs::create_dir_all(&run).unwrap();
    for name in ["model.safetensors", "model.json"] {
        std::fs::copy(root().join("assets/model").join(name), run.join(name)).unwrap();
    }
    std::fs::write(
        run.join("config.json"),
        r#"{"seed": 0, "optim": {"steps": 1}}"#,
    )
    .unwrap();
    let (embedded, copy) = (dir.join("embedded.ply"), dir.join("copy.ply"));
    deform_shipped_example("chair", &embedded, &[]);
    let weights = run.join("model.safetensors");
    let report = deform_shipped_example("chair", &copy, &["--weights", weights.to_str().unwrap()]);
    assert!(report["trained_steps"].as_u64().unwrap() > 0);
    assert_eq!(ply_points(&copy), ply_points(&embedded));
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn grasp_moves_a_mug_grasp_onto_the_shipped_example() {
    let dir = fresh_dir("godeform-cli-mug-grasp");
    // A grasp on the mug template, moved onto the mug in the image by the network.
    let mug =
        godeform_core::io::ply::read_ply(root().join("assets/templates/mug/mug_0000/points.ply"))
            .unwrap()
            .vertices;
    let normals = mug.normals.clone().expect("template points carry normals");
    let grasp = dir.join("mug-grasp.json");
    write_grasp(
        &grasp,
        0.6,
        [0usize, 300, 700]
            .iter()
            .map(|&i| (mug.positions[i], -normals[i])),
    );
    let moved = dir.join("moved.json");
    let report = godeform_json(&[
        "grasp",
        "--grasp",
        grasp.to_str().unwrap(),
        "--template",
        "assets/templates/mug/mug_0000",
        "--image",
        "assets/examples/mug/rgb.png",
        "--out",
        moved.to_str().unwrap(),
        "--device",
        "cpu",
        "--format",
        "json",
    ]);
    assert!(report["before"]["rank"].as_u64().is_some() && report["after"]["epsilon"].is_number());
    let g = godeform_core::io::grasp_json::read_grasp(&moved).unwrap();
    assert_eq!(g.contacts.len(), 3);
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn eval_scores_the_model_with_retrieved_templates_and_resumes() {
    let dir = std::env::temp_dir().join(format!("godeform-cli-evalmodel-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let data = dir.join("data");
    let s = |p: &Path| p.to_str().unwrap().to_owned();
    let generate = godeform(&[
        "dataset",
        "generate",
        &s(&data),
        "--shapes-per-category",
        "12",
        "--templates",
        "2",
        "--resolution",
        "64",
        "--views",
        "1",
        "--points",
        "1024",
    ]);
    assert!(
        generate.status.success(),
        "{}",
        String::from_utf8_lossy(&generate.stderr)
    );
    let (results, grid) = (dir.join("r.jsonl"), dir.join("grid.png"));
    let args = [
        "eval",
        &s(&data),
        "--method",
        "identity",
        "--method",
        "model",
        "--selection",
        "retrieved,random",
        "--category",
        "mug,chair",
        "--limit",
        "2",
        "--results",
        &s(&results),
        "--device",
        "cpu",
        "--grid",
        &s(&grid),
        "--format",
        "json",
    ];
    let run = godeform(&args);
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    let rows = godeform_core::data::eval::read_results(&results).unwrap();
    // 3 targets (chair's one test target, mug's first two) x 2 methods x 2 selections.
    assert_eq!(rows.len(), 12, "{rows:?}");
    // Generated templates have meshes: each pair's moved mesh is scored too, and the
    // table's cells carry its mean.
    assert!(
        rows.iter().all(|r| r.mesh_cd.is_some_and(|m| m > 0.0)),
        "{rows:?}"
    );
    let table: serde_json::Value = serde_json::from_slice(&run.stdout).unwrap();
    assert!(
        table["table"][0]["cells"][0]["scores"]["mesh_cd"]
            .as_f64()
            .is_some()
    );
    let manifest: godeform_core::data::dataset::Manifest =
        serde_json::from_str(&std::fs::read_to_string(data.join("manifest.json")).unwrap())
            .unwrap();
    let retrieved: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(data.join("eval/retrieved-canonical.json")).unwrap(),
    )
    .unwrap();
    for r in &rows {
        let template = manifest.shapes.iter().find(|e| e.id == r.template).unwrap();
        assert_eq!(template.category, r.category);
        if r.selection == godeform_core::data::eval::Selection::Retrieved {
            assert_eq!(retrieved["templates"][&r.target], r.template.as_str());
        }
    }
    // Same pairs for both methods; the model's predictions are kept on disk.
    let pairs = |m: &str| {
        let mut p: Vec<_> = rows
            .iter()
            .filter(|r| r.method.starts_with(m))
            .map(|r| (r.target.clone(), r.selection, r.template.clone()))
            .collect();
        p.sort_by(|a, b| format!("{a:?}").cmp(&format!("{b:?}")));
        p
    };
    assert_eq!(pairs("identity"), pairs("model"));
    assert!(godeform_core::io::image::read_rgb(&grid).is_ok());
    // A rerun scores and predicts nothing new.
    let again = godeform(&args);
    assert!(again.status.success());
    assert_eq!(
        godeform_core::data::eval::read_results(&results)
            .unwrap()
            .len(),
        12
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

/// Every file under `dir` with its bytes, for checking that nothing changed there.
fn snapshot(dir: &Path) -> Vec<(PathBuf, Vec<u8>)> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else {
                out.push((p.clone(), std::fs::read(&p).unwrap()));
            }
        }
    }
    out.sort();
    out
}

/// A dataset is untrusted input: a manifest whose names would lead out of the dataset
/// is refused whole (exit 2, naming the entry) before anything is read or written, and
/// a shape folder that is a symlink out of the dataset is reported, not read.
#[test]
fn hostile_manifests_are_refused_and_nothing_outside_the_dataset_is_touched() {
    let (dir, data) = small_dataset("godeform-cli-hostile");
    let manifest_path = data.join("manifest.json");
    let original: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&manifest_path).unwrap()).unwrap();
    let shapes = original["shapes"].as_array().unwrap();
    let (test, test_id) = shapes
        .iter()
        .enumerate()
        .find(|(_, s)| s["role"] == "test")
        .map(|(i, s)| (i, s["id"].as_str().unwrap().to_owned()))
        .unwrap();
    let category = shapes[test]["category"].as_str().unwrap().to_owned();
    // A copy of the target's folder outside the dataset, where an escaping id would lead.
    let sentinel = dir.join("sentinel");
    let source = data.join("shapes").join(&category).join(&test_id);
    std::fs::create_dir_all(sentinel.join("escaped")).unwrap();
    for f in ["points.ply", "dense.ply", "mesh.ply"] {
        std::fs::copy(source.join(f), sentinel.join("escaped").join(f)).unwrap();
    }
    let before = snapshot(&sentinel);
    let score_identity = || {
        godeform(&[
            "eval",
            data.to_str().unwrap(),
            "--method",
            "identity",
            "--selection",
            "random",
        ])
    };
    let long = "x".repeat(200);
    let cases: Vec<(&str, serde_json::Value, &str)> = vec![
        ("id", "../../../sentinel/escaped".into(), "path separator"),
        ("id", "..".into(), "starts with a dot"),
        ("id", ".hidden".into(), "starts with a dot"),
        ("id", "-rf".into(), "starts with a dash"),
        ("id", "bell\u{7}".into(), "control character"),
        ("id", long.as_str().into(), "bytes long"),
        ("id", "".into(), "is empty"),
        ("category", "../../sentinel".into(), "path separator"),
        ("category", "a\\b".into(), "path separator"),
    ];
    for (field, value, why) in cases {
        let mut m = original.clone();
        m["shapes"][test][field] = value.clone();
        std::fs::write(&manifest_path, serde_json::to_string(&m).unwrap()).unwrap();
        let out = score_identity();
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{field} = {value}: {err}");
        assert!(
            err.contains(&format!("shapes[{test}].{field}")) && err.contains(why),
            "{field} = {value}: {err}"
        );
        assert!(
            !data.join("eval").exists(),
            "{field} = {value}: eval wrote results"
        );
    }
    // A duplicated id, an unknown version, a pair naming a shape that is not there.
    let same_category = shapes
        .iter()
        .find(|s| s["category"] == shapes[test]["category"] && s["id"] != shapes[test]["id"])
        .unwrap();
    let mut m = original.clone();
    m["shapes"][test]["id"] = same_category["id"].clone();
    let mut v = original.clone();
    v["version"] = 7.into();
    let mut p = original.clone();
    p["random_pairs"][0]["template"] = "nobody_0000".into();
    for (m, why) in [
        (m, "appears twice"),
        (v, "version"),
        (p, "random_pairs[0].template"),
    ] {
        std::fs::write(&manifest_path, serde_json::to_string(&m).unwrap()).unwrap();
        let out = godeform(&["eval", data.to_str().unwrap(), "--method", "identity"]);
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{err}");
        assert!(err.contains(why) && err.contains("manifest.json"), "{err}");
    }
    // The target's folder replaced by a symlink to the copy outside: reported, not read.
    std::fs::write(&manifest_path, serde_json::to_string(&original).unwrap()).unwrap();
    // A results file is untrusted too: a row naming a path is refused with its line.
    std::fs::create_dir_all(data.join("eval")).unwrap();
    let row = serde_json::json!({"method": "identity", "selection": "random", "target": "../../sentinel/escaped",
        "template": "mug_0000", "category": "mug", "seen": false, "cd": 0.0, "emd": 0.0, "siou": 1.0});
    std::fs::write(data.join("eval/results.jsonl"), format!("{row}\n")).unwrap();
    let out = godeform(&["eval", data.to_str().unwrap(), "--merge"]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(
        err.contains("results.jsonl") && err.contains("line 1") && err.contains("path separator"),
        "{err}"
    );
    std::fs::remove_dir_all(data.join("eval")).unwrap();
    let moved = dir.join("moved");
    std::fs::rename(&source, &moved).unwrap();
    std::os::unix::fs::symlink(sentinel.join("escaped"), &source).unwrap();
    let out = score_identity();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(
        err.contains(&test_id) && err.contains("leads outside"),
        "{err}"
    );
    assert_eq!(
        snapshot(&sentinel),
        before,
        "files outside the dataset changed"
    );
    std::fs::remove_file(&source).unwrap();
    std::fs::rename(&moved, &source).unwrap();

    // Links inside the dataset to files outside it: a shape's points.ply, the results
    // file, its lock, the eval folder. Each is refused naming the link (a file in a
    // shape folder as that pair's failure, the others before anything is written), by
    // eval and by report, and the outside files are untouched.
    let victim = sentinel.join("victim.txt");
    std::fs::write(&victim, "precious\nunterminated").unwrap();
    let before = snapshot(&sentinel);
    let eval = data.join("eval");
    let points = source.join("points.ply");
    let kept = dir.join("points.ply");
    std::fs::rename(&points, &kept).unwrap();
    std::os::unix::fs::symlink(sentinel.join("escaped/points.ply"), &points).unwrap();
    let out = score_identity();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(
        err.contains("points.ply") && err.contains("leads outside"),
        "{err}"
    );
    std::fs::remove_file(&points).unwrap();
    std::fs::rename(&kept, &points).unwrap();
    std::fs::remove_dir_all(&eval).ok();
    // (what the error names, the link, where it leads, whether eval/ is a real folder)
    let links = [
        ("results.jsonl", eval.join("results.jsonl"), &victim, true),
        (
            "results.jsonl.lock",
            eval.join("results.jsonl.lock"),
            &victim,
            true,
        ),
        ("eval", eval.clone(), &sentinel, false),
    ];
    for (name, link, to, folder) in links {
        if folder {
            std::fs::create_dir_all(&eval).unwrap();
        }
        std::os::unix::fs::symlink(to, &link).unwrap();
        let out = score_identity();
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{name}: {err}");
        assert!(
            err.contains(name) && err.contains("leads outside"),
            "{name}: {err}"
        );
        assert_eq!(snapshot(&sentinel), before, "{name}: files outside changed");
        // `godeform report` reads the results files and writes eval/report.html: the
        // same links are refused, and nothing outside is written.
        if name != "results.jsonl.lock" {
            let out = godeform(&["report", data.to_str().unwrap()]);
            let err = String::from_utf8_lossy(&out.stderr);
            assert_eq!(out.status.code(), Some(2), "report, {name}: {err}");
            assert!(
                err.contains(name) && err.contains("leads outside"),
                "report, {name}: {err}"
            );
            assert_eq!(
                snapshot(&sentinel),
                before,
                "report, {name}: files outside changed"
            );
        }
        if eval.is_symlink() {
            std::fs::remove_file(&eval).unwrap();
        } else {
            std::fs::remove_dir_all(&eval).unwrap();
        }
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

/// `--appearance` reaches the manifest; an unknown one is refused naming it.
#[test]
fn dataset_appearance_is_recorded_and_checked() {
    let (dir, data) = generated_dataset(
        "godeform-cli-appearance",
        &[
            "--shapes-per-category",
            "3",
            "--resolution",
            "32",
            "--appearance",
            "plain",
        ],
    );
    let m: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(data.join("manifest.json")).unwrap())
            .unwrap();
    assert_eq!(m["config"]["appearance"], "plain");
    let out = godeform(&[
        "dataset",
        "generate",
        dir.join("x").to_str().unwrap(),
        "--appearance",
        "chrome",
    ]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(
        err.contains("chrome") && err.contains("parts, plain or random"),
        "{err}"
    );
    assert!(!dir.join("x").exists());
    std::fs::remove_dir_all(&dir).unwrap();
}

/// A closed stdout ends a run quietly (as Unix tools do); a full one is an error.
#[test]
fn a_closed_stdout_ends_quietly_and_a_full_one_is_an_error() {
    use std::process::Stdio;
    let mut child = Command::new(env!("CARGO_BIN_EXE_godeform"))
        .args(["metrics", TEMPLATE, TARGET, "--format", "json"])
        .current_dir(root())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    drop(child.stdout.take());
    let out = child.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(0), "{err}");
    assert!(!err.contains("panicked"), "{err}");
    if Path::new("/dev/full").exists() {
        let full = std::fs::OpenOptions::new()
            .write(true)
            .open("/dev/full")
            .unwrap();
        let out = Command::new(env!("CARGO_BIN_EXE_godeform"))
            .args(["metrics", TEMPLATE, TARGET])
            .current_dir(root())
            .stdout(full)
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{err}");
        assert!(
            err.contains("writing to stdout") && err.contains("No space"),
            "{err}"
        );
        // The help and the version too.
        for args in [&["--help"][..], &["eval", "--help"], &["--version"]] {
            let full = std::fs::OpenOptions::new()
                .write(true)
                .open("/dev/full")
                .unwrap();
            let out = Command::new(env!("CARGO_BIN_EXE_godeform"))
                .args(args)
                .stdout(full)
                .output()
                .unwrap();
            let err = String::from_utf8_lossy(&out.stderr);
            assert_eq!(out.status.code(), Some(2), "{args:?}: {err}");
            assert!(err.contains("No space"), "{args:?}: {err}");
        }
    }
}

/// An interrupted eval (its last row cut short) resumes cleanly: the fragment is dropped
/// and its pair scored again, and later runs and --merge read the file; a second eval on
/// the same results file while one holds it is refused, naming the holder.
#[test]
fn eval_resumes_after_a_torn_last_row_and_one_writer_holds_the_results() {
    let (dir, data) = small_dataset("godeform-cli-torn");
    let eval = |extra: &[&str]| {
        let mut args = vec![
            "eval",
            data.to_str().unwrap(),
            "--method",
            "identity",
            "--selection",
            "random",
            "--format",
            "json",
        ];
        args.extend_from_slice(extra);
        godeform_json(&args)
    };
    let first = eval(&[]);
    let results = data.join("eval/results.jsonl");
    let text = std::fs::read_to_string(&results).unwrap();
    let rows = text.lines().count();
    // Cut the last row in half, as a kill mid-write leaves it.
    let cut = text.len() - text.lines().last().unwrap().len() / 2 - 1;
    std::fs::write(&results, &text[..cut]).unwrap();
    let resumed = eval(&[]);
    let after = std::fs::read_to_string(&results).unwrap();
    assert_eq!(after.lines().count(), rows, "{after}");
    assert!(
        after
            .lines()
            .all(|l| serde_json::from_str::<serde_json::Value>(l).is_ok())
    );
    // The same scores (means over the same pairs, summed in another order).
    let scores = |v: &serde_json::Value| -> Vec<f64> {
        v["table"][0]["cells"]
            .as_array()
            .unwrap()
            .iter()
            .flat_map(|c| ["cd", "emd", "siou", "pairs"].map(|k| c["scores"][k].as_f64().unwrap()))
            .collect()
    };
    let close = |a: Vec<f64>, b: Vec<f64>| {
        a.iter()
            .zip(&b)
            .all(|(x, y)| (x - y).abs() <= 1e-12 * x.abs().max(1.0))
    };
    assert!(
        close(scores(&first), scores(&resumed)),
        "{first} vs {resumed}"
    );
    assert!(close(scores(&first), scores(&eval(&["--merge"]))));
    // A second writer while the lock is held (here by this test, as another eval would).
    let lock = std::fs::OpenOptions::new()
        .create(true)
        .truncate(false)
        .write(true)
        .open(data.join("eval/results.jsonl.lock"))
        .unwrap();
    lock.try_lock().unwrap();
    let out = godeform(&["eval", data.to_str().unwrap(), "--method", "identity"]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(
        err.contains("another evaluation") && err.contains("results.jsonl"),
        "{err}"
    );
    drop(lock);
    std::fs::remove_dir_all(&dir).unwrap();
}

/// Settings and clouds beyond what memory allows are refused up front, with what to do.
#[test]
fn oversized_requests_are_refused_before_anything_is_allocated_or_created() {
    let dir = std::env::temp_dir().join(format!("godeform-cli-huge-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let out = godeform(&[
        "dataset",
        "generate",
        dir.join("d").to_str().unwrap(),
        "--resolution",
        "100000",
    ]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(
        err.contains("resolution") && err.contains("100000 x 100000"),
        "{err}"
    );
    assert!(!dir.join("d").exists(), "a folder was left behind");
    for (flag, value) in [
        ("--points", "1000000000"),
        ("--shapes-per-category", "1000000000"),
        ("--views", "100000"),
    ] {
        let out = godeform(&[
            "dataset",
            "generate",
            dir.join("d").to_str().unwrap(),
            flag,
            value,
        ]);
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{flag}: {err}");
        assert!(err.contains("more than the limit"), "{flag}: {err}");
        assert!(!dir.join("d").exists(), "{flag}: a folder was left behind");
    }
    std::fs::create_dir_all(&dir).unwrap();
    let big = dir.join("big.npy");
    let array = godeform_core::io::npy::NpyArray {
        shape: vec![40_000, 3],
        data: godeform_core::io::npy::NpyData::F32(vec![0.0; 120_000]),
    };
    godeform_core::io::npy::write_npy(&big, &array).unwrap();
    let b = big.to_str().unwrap();
    let out = godeform(&["metrics", b, b]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(
        err.contains("big.npy") && err.contains("--chamfer-only"),
        "{err}"
    );
    assert!(err.contains("--emd-max-gap"), "{err}");
    let out = godeform(&["metrics", b, b, "--chamfer-only"]);
    assert_eq!(out.status.code(), Some(0));
    assert!(String::from_utf8_lossy(&out.stdout).contains("CD"));
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn deform_refines_against_depth_and_eval_scores_model_plus_fit_and_refine() {
    let (dir, data) = network_dataset("godeform-cli-modelfit");
    let s = |p: &Path| p.to_str().unwrap().to_owned();
    let (template, target, category) = first_test_pair(&data);
    let view = target.join("views/00");
    let (plain_out, refined_out) = (dir.join("plain.ply"), dir.join("refined.ply"));
    let base = [
        "deform",
        "--template",
        &s(&template),
        "--image",
        &s(&view.join("rgb.png")),
        "--device",
        "cpu",
        "--format",
        "json",
    ];
    let plain = godeform_json(&[&base[..], &["--out", &s(&plain_out)]].concat());
    assert!(plain["results"][0]["refinement"].is_null());
    let with_depth = [
        "--depth",
        &s(&view.join("depth.png")),
        "--camera",
        &s(&view.join("camera.json")),
    ];
    let refined =
        godeform_json(&[&base[..], &with_depth[..], &["--out", &s(&refined_out)]].concat());
    let r = &refined["results"][0]["refinement"];
    assert!(r["energy"].as_f64().unwrap() <= r["energy_before"].as_f64().unwrap());
    let read = |p: &Path| godeform_core::io::ply::read_ply(p).unwrap().vertices;
    let truth = read(&target.join("points.ply")).positions;
    let cd = |p: &Path| {
        godeform_core::geometry::chamfer::chamfer(&read(p).positions, &truth, Default::default())
            .unwrap()
            .distance
    };
    assert!(
        cd(&refined_out) < cd(&plain_out),
        "refined CD {} vs {}",
        cd(&refined_out),
        cd(&plain_out)
    );
    // The refined points keep the template correspondence.
    assert_eq!(
        read(&refined_out).property("template_index"),
        read(&plain_out).property("template_index")
    );
    // Counts and sizes that do not fit are named.
    let rgb = s(&view.join("rgb.png"));
    let two_images = [&base[..], &["--image", &rgb], &with_depth[..]].concat();
    let out = godeform(&two_images);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("1 depth maps for 2 target images"));
    let small = dir.join("small.npy");
    let array = godeform_core::io::npy::NpyArray {
        shape: vec![4, 4],
        data: godeform_core::io::npy::NpyData::F32(vec![1.0; 16]),
    };
    godeform_core::io::npy::write_npy(&small, &array).unwrap();
    let out = godeform(
        &[
            &base[..],
            &[
                "--depth",
                &s(&small),
                "--camera",
                &s(&view.join("camera.json")),
            ],
        ]
        .concat(),
    );
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("small.npy") && err.contains("4 x 4"), "{err}");
    // eval --method model+fit: one row per pair next to the model's own.
    let results = dir.join("r.jsonl");
    let run = godeform(&[
        "eval",
        &s(&data),
        "--method",
        "model",
        "--method",
        "model+fit",
        "--method",
        "model+refine",
        "--method",
        "fit",
        "--selection",
        "random",
        "--limit",
        "1",
        "--category",
        &category,
        "--results",
        &s(&results),
        "--device",
        "cpu",
    ]);
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    let rows = godeform_core::data::eval::read_results(&results).unwrap();
    let methods: Vec<&str> = rows.iter().map(|r| r.method.as_str()).collect();
    assert_eq!(rows.len(), 4, "{methods:?}");
    assert!(
        methods
            .iter()
            .any(|m| m.starts_with("model@") && m.ends_with("+fit"))
    );
    // model+refine's row carries its pose error against the view's camera, and its
    // view ranking lies beside the prediction.
    let refined = rows
        .iter()
        .find(|r| r.method.ends_with("+refine"))
        .expect("a model+refine row");
    let pose = refined.pose.expect("a pose error");
    assert!((0.0..=180.0).contains(&pose.rotation_degrees), "{pose:?}");
    assert!(pose.iou > 0.0 && pose.iou <= 1.0, "{pose:?}");
    assert!(rows.iter().filter(|r| r.pose.is_some()).count() == 1);
    let stdout = String::from_utf8_lossy(&run.stdout);
    assert!(stdout.contains("median pose errors"), "{stdout}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_run_without_a_display_session_prints_only_godeforms_own_lines() {
    let dir = std::env::temp_dir().join(format!("godeform-cli-quiet-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    // Preparing a template probes for a GPU adapter (lavapipe here and in CI).
    let out = Command::new(env!("CARGO_BIN_EXE_godeform"))
        .args([
            "template",
            "prepare",
            "assets/templates/chair/chair_0000/points.ply",
            "--out",
        ])
        .arg(dir.join("t.bin"))
        .current_dir(root())
        .env_remove("XDG_RUNTIME_DIR")
        .env_remove("NODEVICE_SELECT")
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    assert!(err.lines().all(|l| l.starts_with("godeform")), "{err}");
    std::fs::remove_dir_all(&dir).unwrap();
}

/// `godeform deform --mask --camera --pose-out --out --render --turntable` on the first
/// test pair of a fresh network dataset (removed on drop).
struct PoseRun {
    dir: PathBuf,
    template: PathBuf,
    /// The target view's folder (rgb.png, mask.png, camera.json).
    view: PathBuf,
    pose_json: PathBuf,
    out: PathBuf,
    panel: PathBuf,
    turntable: PathBuf,
}

impl PoseRun {
    fn new(name: &str) -> PoseRun {
        let (dir, data) = network_dataset(name);
        let (template, target, _) = first_test_pair(&data);
        let run = PoseRun {
            view: target.join("views/00"),
            template,
            pose_json: dir.join("pose.json"),
            out: dir.join("out.ply"),
            panel: dir.join("panel.png"),
            turntable: dir.join("turn.png"),
            dir,
        };
        let s = |p: &Path| p.to_str().unwrap().to_owned();
        let mut args = run.base();
        for (flag, path) in [
            ("--mask", run.view.join("mask.png")),
            ("--camera", run.view.join("camera.json")),
            ("--pose-out", run.pose_json.clone()),
            ("--out", run.out.clone()),
            ("--render", run.panel.clone()),
            ("--turntable", run.turntable.clone()),
        ] {
            args.extend([flag.to_owned(), s(&path)]);
        }
        let done = godeform(&args.iter().map(String::as_str).collect::<Vec<_>>());
        assert!(
            done.status.success(),
            "{}",
            String::from_utf8_lossy(&done.stderr)
        );
        run
    }

    /// The `deform` arguments for the run's image on the CPU.
    fn base(&self) -> Vec<String> {
        let s = |p: &Path| p.to_str().unwrap().to_owned();
        vec![
            "deform".to_owned(),
            "--template".into(),
            s(&self.template),
            "--image".into(),
            s(&self.view.join("rgb.png")),
            "--device".into(),
            "cpu".into(),
        ]
    }

    /// The run's pose JSON.
    fn pose(&self) -> serde_json::Value {
        serde_json::from_str(&std::fs::read_to_string(&self.pose_json).unwrap()).unwrap()
    }

    /// The rigid camera_from_object of the run's pose JSON.
    fn camera_from_object(&self) -> godeform_core::render::camera::Pose {
        let rows: Vec<[f32; 4]> =
            serde_json::from_value(self.pose()["camera_from_object"].clone()).unwrap();
        godeform_core::render::camera::Pose::from_rows(&[rows[0], rows[1], rows[2], rows[3]])
            .expect("camera_from_object is rigid")
    }
}

impl Drop for PoseRun {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

#[test]
fn deform_pose_out_writes_the_pose_and_the_shape_in_both_frames() {
    let run = PoseRun::new("godeform-cli-pose");
    let (pose, m) = (run.pose(), run.camera_from_object());
    let iou = pose["silhouette_iou"].as_f64().unwrap();
    assert!(iou > 0.3 && iou <= 1.0, "{pose}");
    // The shape is refined exactly when the prediction's IoU under the first pose reaches
    // the default minimum; otherwise the objective stays where it started.
    let start_iou = pose["start_silhouette_iou"].as_f64().unwrap();
    let refined = pose["shape_refined"].as_bool().unwrap();
    assert_eq!(refined, start_iou >= 0.78, "{pose}");
    if !refined {
        assert_eq!(
            pose["energy"]["shape_objective"],
            pose["energy"]["shape_objective_before"]
        );
    }
    assert!(
        pose["energy"]["shape_objective"].as_f64()
            <= pose["energy"]["shape_objective_before"].as_f64()
    );
    // The camera-frame shape is the canonical one under the pose, point for point.
    let canonical = godeform_core::io::ply::read_ply(&run.out)
        .unwrap()
        .vertices
        .positions;
    let in_camera = godeform_core::io::ply::read_ply(run.dir.join("pose.camera.ply"))
        .unwrap()
        .vertices
        .positions;
    assert_eq!(canonical.len(), in_camera.len());
    for (a, b) in canonical.iter().zip(&in_camera) {
        assert!((m.apply(*a) - *b).length() < 1e-4, "{a} -> {b}");
    }
    // In front of the camera, at about the dataset's camera distance.
    let depth = in_camera.iter().map(|p| p.z).sum::<f32>() / in_camera.len() as f32;
    assert!((1.0..3.0).contains(&depth), "mean depth {depth}");
    // The panel gains the overlay tile: image, template, result, overlay (square tiles
    // of the display size), under their labels and over the legend.
    let picture = godeform_core::io::image::read_rgb(&run.panel).unwrap();
    let tile = 256;
    assert!(
        picture.width == 4 * tile && (tile + 16..tile + 80).contains(&picture.height),
        "{}x{}",
        picture.width,
        picture.height
    );
}

#[test]
fn deform_turntable_is_an_animated_png_of_the_coloured_points() {
    let run = PoseRun::new("godeform-cli-turntable");
    // The turntable: an animated PNG of 36 frames, looping, whose first frame (what a
    // viewer without APNG shows) holds the coloured points.
    let apng = std::fs::read(&run.turntable).unwrap();
    let be = |i: usize| u32::from_be_bytes(apng[i..i + 4].try_into().unwrap());
    // The chunks, walked by their lengths: (type, data offset).
    let mut chunks = Vec::new();
    let mut at = 8;
    while at < apng.len() {
        chunks.push((&apng[at + 4..at + 8], at + 8));
        at += 12 + be(at) as usize;
    }
    let actl: Vec<usize> = chunks
        .iter()
        .filter(|c| c.0 == b"acTL")
        .map(|c| c.1)
        .collect();
    assert_eq!(actl.len(), 1);
    assert_eq!((be(actl[0]), be(actl[0] + 4)), (36, 0));
    assert_eq!(chunks.iter().filter(|c| c.0 == b"fcTL").count(), 36);
    let first = godeform_core::io::image::read_rgb(&run.turntable).unwrap();
    assert_eq!((first.width, first.height), (320, 320));
    let coloured = first
        .pixels
        .iter()
        .filter(|p| p.iter().max().unwrap() - p.iter().min().unwrap() > 40)
        .count();
    assert!(coloured > 1000, "{coloured} coloured pixels");
}

#[test]
fn grasp_with_the_pose_comes_out_in_the_camera_frame_and_a_non_rigid_pose_is_refused() {
    let run = PoseRun::new("godeform-cli-pose-grasp");
    let (dir, m) = (&run.dir, run.camera_from_object());
    let s = |p: &Path| p.to_str().unwrap().to_owned();
    let out_s = s(&run.out);
    // A grasp on the template comes out in the camera frame too: the canonical one
    // under the pose.
    let template_ply = s(&run.template.join("points.ply"));
    let grasp = dir.join("grasp.json");
    let t0 = godeform_core::io::ply::read_ply(&template_ply)
        .unwrap()
        .vertices
        .positions;
    write_grasp(
        &grasp,
        0.5,
        [0usize, 300, 700]
            .into_iter()
            .map(|i| (t0[i], -t0[i].normalize())),
    );
    let moved = dir.join("moved.json");
    // `grasp` of the template's grasp onto the deformed template, with a pose file.
    let grasp_with_pose = |pose: &Path, out: &Path| {
        godeform(&[
            "grasp",
            "--grasp",
            &s(&grasp),
            "--template",
            &template_ply,
            "--deformed",
            &out_s,
            "--pose",
            &s(pose),
            "--out",
            &s(out),
        ])
    };
    let run = grasp_with_pose(&run.pose_json, &moved);
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    let read_grasp = |p: &Path| godeform_core::io::grasp_json::read_grasp(p).unwrap();
    let (canonical_grasp, camera_grasp) = (
        read_grasp(&moved),
        read_grasp(&dir.join("moved.camera.json")),
    );
    for (a, b) in canonical_grasp.contacts.iter().zip(&camera_grasp.contacts) {
        assert!((m.apply(a.position) - b.position).length() < 1e-4);
        assert!((m.rotation * a.normal - b.normal).length() < 1e-4);
    }
    // A pose that is not rigid is refused before anything is written.
    let bad_pose = dir.join("bad_pose.json");
    std::fs::write(
        &bad_pose,
        r#"{"camera_from_object": [[2,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]}"#,
    )
    .unwrap();
    let refused = dir.join("refused.json");
    let bad = grasp_with_pose(&bad_pose, &refused);
    assert_eq!(bad.status.code(), Some(2));
    let err = String::from_utf8_lossy(&bad.stderr);
    assert!(
        err.contains("bad_pose.json") && err.contains("rigid"),
        "{err}"
    );
    assert!(!refused.exists());
    // So are intrinsics that are not a camera's (a negative focal length, a missing
    // field): named, nothing written.
    for (name, intrinsics) in [
        (
            "negative_focal",
            r#"{"fx": -1, "fy": 100, "cx": 32, "cy": 32, "width": 64, "height": 64}"#,
        ),
        (
            "no_width",
            r#"{"fx": 100, "fy": 100, "cx": 32, "cy": 32, "height": 64}"#,
        ),
        ("not_an_object", "[1, 2]"),
    ] {
        let pose = dir.join(format!("{name}.json"));
        std::fs::write(
            &pose,
            format!(r#"{{"camera_from_object": [[1,0,0,0],[0,1,0,0],[0,0,1,2],[0,0,0,1]], "intrinsics": {intrinsics}}}"#),
        )
        .unwrap();
        let bad = grasp_with_pose(&pose, &refused);
        assert_eq!(bad.status.code(), Some(2), "{name}");
        let err = String::from_utf8_lossy(&bad.stderr);
        assert!(
            err.contains(&format!("{name}.json")) && err.contains("intrinsics"),
            "{name}: {err}"
        );
        assert!(!refused.exists(), "{name}");
    }
}

#[test]
fn grasp_with_the_pose_and_the_image_draws_and_records_it_from_the_camera() {
    let run = PoseRun::new("godeform-cli-pose-grasp-image");
    let dir = &run.dir;
    let s = |p: &Path| p.to_str().unwrap().to_owned();
    let template_ply = s(&run.template.join("points.ply"));
    let t0 = ply_points(&run.template.join("points.ply"));
    let grasp = dir.join("grasp.json");
    write_grasp(
        &grasp,
        0.5,
        [0usize, 300, 700]
            .into_iter()
            .map(|i| (t0[i], -t0[i].normalize())),
    );
    let (png, scene) = (dir.join("grasp.png"), dir.join("grasp.mcap"));
    let done = godeform(&[
        "grasp",
        "--grasp",
        &s(&grasp),
        "--template",
        &template_ply,
        "--image",
        &s(&run.view.join("rgb.png")),
        "--device",
        "cpu",
        "--pose",
        &s(&run.pose_json),
        "--out",
        &s(&dir.join("moved.json")),
        "--render",
        &s(&png),
        "--mcap",
        &s(&scene),
    ]);
    assert!(
        done.status.success(),
        "{}",
        String::from_utf8_lossy(&done.stderr)
    );
    // The panel gains a third tile, the result and its contacts over the image from the
    // pose's camera (the image's size); the contacts' red is drawn there.
    let camera = godeform_core::io::camera_json::read_camera(run.view.join("camera.json")).unwrap();
    let picture = godeform_core::io::image::read_rgb(&png).unwrap();
    let width = camera.intrinsics.width;
    assert_eq!(picture.width, 2 * 320 + width);
    let red = (0..picture.height)
        .flat_map(|y| (2 * 320..picture.width).map(move |x| (x, y)))
        .filter(|&(x, y)| picture.pixels[(y * picture.width + x) as usize] == [220, 30, 30])
        .count();
    assert!(red > 0, "no contact drawn in the camera tile");
    // The recording holds the image and the camera at the pose (its /tf the inverse of
    // camera_from_object), so Foxglove draws the object over the image.
    let bytes = std::fs::read(&scene).unwrap();
    let mut topics = std::collections::BTreeSet::new();
    let m = run.camera_from_object().inverse();
    for message in mcap::MessageStream::new(&bytes).unwrap() {
        let message = message.unwrap();
        if message.channel.topic == "/tf" {
            let v: serde_json::Value = serde_json::from_slice(&message.data).unwrap();
            let t = &v["translation"];
            let got = godeform_core::Vec3::new(
                t["x"].as_f64().unwrap() as f32,
                t["y"].as_f64().unwrap() as f32,
                t["z"].as_f64().unwrap() as f32,
            );
            assert!(
                (got - m.translation).length() < 1e-4,
                "{got} vs {}",
                m.translation
            );
        }
        topics.insert(message.channel.topic.clone());
    }
    for topic in [
        "/target/image",
        "/target/calibration",
        "/tf",
        "/deformed/grasp",
    ] {
        assert!(topics.contains(topic), "{topic} missing from {topics:?}");
    }
}

#[test]
fn deform_refuses_pose_inputs_it_cannot_use_naming_them() {
    let run = PoseRun::new("godeform-cli-pose-refusals");
    let dir = &run.dir;
    let s = |p: &Path| p.to_str().unwrap().to_owned();
    let base = run.base();
    let base: Vec<&str> = base.iter().map(String::as_str).collect();
    let (mask, camera, pose_json) = (
        s(&run.view.join("mask.png")),
        s(&run.view.join("camera.json")),
        run.pose_json.clone(),
    );
    // Without a mask, a render's object is told from its one-colour background (the
    // shipped example); this dataset's renders (random appearance: textured
    // backgrounds) get the automatic mask, and seen as they are (`--mask none`) are
    // refused, asking for a mask.
    let no_mask = godeform(&[
        "deform",
        "--template",
        "assets/templates/chair/chair_0000",
        "--image",
        "assets/examples/chair/rgb.png",
        "--device",
        "cpu",
        "--pose-out",
        &s(&dir.join("bg.json")),
        "--out",
        &s(&dir.join("bg.ply")),
    ]);
    assert!(
        no_mask.status.success(),
        "{}",
        String::from_utf8_lossy(&no_mask.stderr)
    );
    let refused = godeform(
        &[
            &base[..],
            &[
                "--mask",
                "none",
                "--pose-out",
                &s(&dir.join("n.json")),
                "--out",
                &s(&dir.join("n.ply")),
            ],
        ]
        .concat(),
    );
    assert_eq!(refused.status.code(), Some(2));
    let err = String::from_utf8_lossy(&refused.stderr);
    assert!(
        err.contains("rgb.png") && err.contains("give its mask"),
        "{err}"
    );
    let small = dir.join("small.json");
    let k = godeform_core::render::camera::Intrinsics::from_fov(40.0, 32, 32).unwrap();
    let cam = godeform_core::render::camera::orbit_camera(0.0, 20.0, 2.0, k).unwrap();
    godeform_core::io::camera_json::write_camera(&small, &cam).unwrap();
    let wrong = godeform(
        &[
            &base[..],
            &[
                "--mask",
                &mask,
                "--camera",
                &s(&small),
                "--pose-out",
                &s(&pose_json),
            ],
        ]
        .concat(),
    );
    assert_eq!(wrong.status.code(), Some(2));
    let err = String::from_utf8_lossy(&wrong.stderr);
    assert!(err.contains("small.json") && err.contains("32x32"), "{err}");
    // A camera with neither --depth nor --pose-out is a mistake, named.
    let stray = godeform(&[&base[..], &["--camera", &camera]].concat());
    assert_eq!(stray.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&stray.stderr).contains("--camera is the camera of"));
}

#[test]
fn quiet_runs_print_only_results_and_settings_errors_name_their_flags() {
    let dir = std::env::temp_dir().join(format!("godeform-cli-q-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let data = dir.join("data");
    let s = |p: &Path| p.to_str().unwrap().to_owned();
    let out = godeform(&[
        "dataset",
        "generate",
        &s(&data),
        "--shapes-per-category",
        "6",
        "--templates",
        "1",
        "--resolution",
        "32",
        "--views",
        "1",
        "--format",
        "json",
        "-q",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        out.stderr.is_empty(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let summary: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let manifest = godeform_core::data::dataset::read_manifest(&data).unwrap();
    use godeform_core::data::dataset::Role;
    for (key, role) in [
        ("templates", Role::Template),
        ("train", Role::Train),
        ("test", Role::Test),
    ] {
        let n = manifest.shapes.iter().filter(|e| e.role == role).count();
        assert_eq!(summary[key].as_u64(), Some(n as u64), "{key}: {summary}");
    }
    // Preparing a template quietly: nothing on stderr, whatever adapter there is.
    let prepared = godeform(&[
        "template",
        "prepare",
        "assets/templates/chair/chair_0000/points.ply",
        "--out",
        &s(&dir.join("t.bin")),
        "--quiet",
    ]);
    assert!(prepared.status.success());
    assert!(
        prepared.stderr.is_empty(),
        "{}",
        String::from_utf8_lossy(&prepared.stderr)
    );
    // fit takes a dataset shape folder as its template, as the other commands do.
    let shape = |role: Role| {
        let e = manifest
            .shapes
            .iter()
            .find(|e| e.role == role && e.category == "mug")
            .unwrap();
        godeform_core::data::dataset::shape_dir(&data, e).unwrap()
    };
    let (template, target) = (shape(Role::Template), shape(Role::Test));
    let fitted = godeform(&[
        "fit",
        "--template",
        &s(&template),
        "--depth",
        &s(&target.join("views/00/depth.png")),
        "--camera",
        &s(&target.join("views/00/camera.json")),
        "--out",
        &s(&dir.join("f.ply")),
        "-q",
    ]);
    assert!(
        fitted.status.success(),
        "{}",
        String::from_utf8_lossy(&fitted.stderr)
    );
    let n = godeform_core::io::ply::read_ply(dir.join("f.ply"))
        .unwrap()
        .vertices
        .len();
    let points = godeform_core::io::ply::read_ply(template.join("points.ply"))
        .unwrap()
        .vertices
        .len();
    assert_eq!(n, points);
    // Bad settings are named by their flags.
    let bad = godeform(&[
        "dataset",
        "generate",
        &s(&dir.join("x")),
        "--templates",
        "0",
    ]);
    assert_eq!(bad.status.code(), Some(2));
    let err = String::from_utf8_lossy(&bad.stderr);
    assert!(
        err.contains("--templates 0") && err.contains("--shapes-per-category"),
        "{err}"
    );
    let bad = godeform(&["dataset", "generate", &s(&dir.join("x")), "--views", "0"]);
    assert!(String::from_utf8_lossy(&bad.stderr).contains("--views"));
    std::fs::remove_dir_all(&dir).unwrap();
}

/// `godeform completions SHELL` prints a script that the shell parses and that offers
/// the subcommands and their options; the top-level help states the exit codes.
#[test]
fn completions_for_each_shell_and_the_exit_codes_in_the_help() {
    for shell in ["bash", "zsh", "fish"] {
        let out = godeform(&["completions", shell]);
        assert!(out.status.success(), "{shell}");
        let script = String::from_utf8(out.stdout).unwrap();
        for word in ["deform", "eval", "dataset", "--template"] {
            assert!(script.contains(word), "{shell} completions lack {word}");
        }
        if shell == "bash" {
            let path = std::env::temp_dir()
                .join(format!("godeform-completions-{}.bash", std::process::id()));
            std::fs::write(&path, &script).unwrap();
            let parsed = Command::new("bash").arg("-n").arg(&path).status().unwrap();
            assert!(parsed.success(), "bash -n refuses the script");
            std::fs::remove_file(&path).unwrap();
        }
    }
    let out = godeform(&["completions", "tcsh"]);
    assert_eq!(out.status.code(), Some(2));
    let help = String::from_utf8(godeform(&["--help"]).stdout).unwrap();
    assert!(
        help.contains("Exit status: 0") && help.contains("2 on an error"),
        "{help}"
    );
}

/// An RGBA image with a transparent background is a cut-out: its alpha is the mask
/// (the same deformation as the opaque image with that mask given), said on stderr; a
/// tiny image deforms with a warning.
#[test]
fn cutouts_use_their_alpha_as_the_mask_and_tiny_images_are_warned_about() {
    let (dir, data) = small_dataset("godeform-cli-cutout");
    let (_, target, category) = first_test_pair(&data);
    // The network's own template of the category (the small dataset's have too few points).
    let mut shipped: Vec<PathBuf> =
        std::fs::read_dir(root().join("assets/templates").join(&category))
            .unwrap()
            .map(|e| e.unwrap().path())
            .collect();
    shipped.sort();
    let template = shipped[0].clone();
    let s = |p: &Path| p.to_str().unwrap().to_owned();
    let view = target.join("views/00");
    let rgb = godeform_core::io::image::read_rgb(view.join("rgb.png")).unwrap();
    let mask = godeform_core::io::image::read_mask(view.join("mask.png")).unwrap();
    let mut rgba = Vec::new();
    for (p, &m) in rgb.pixels.iter().zip(&mask.pixels) {
        rgba.extend_from_slice(&[p[0], p[1], p[2], if m { 255 } else { 0 }]);
    }
    let cutout = dir.join("cutout.png");
    let file = std::fs::File::create(&cutout).unwrap();
    let mut encoder = png::Encoder::new(file, rgb.width, rgb.height);
    encoder.set_color(png::ColorType::Rgba);
    encoder
        .write_header()
        .unwrap()
        .write_image_data(&rgba)
        .unwrap();
    let run = |image: &Path, extra: &[&str], out: &Path| {
        let mut args = vec![
            "deform".to_owned(),
            "--device".to_owned(),
            "cpu".to_owned(),
            "--template".to_owned(),
            s(&template),
            "--image".to_owned(),
            s(image),
            "--out".to_owned(),
            s(out),
        ];
        args.extend(extra.iter().map(|a| a.to_string()));
        let refs: Vec<&str> = args.iter().map(String::as_str).collect();
        let o = godeform(&refs);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        String::from_utf8_lossy(&o.stderr).into_owned()
    };
    let err = run(&cutout, &[], &dir.join("cutout.ply"));
    assert!(err.contains("transparent background"), "{err}");
    let mask_path = s(&view.join("mask.png"));
    run(
        &view.join("rgb.png"),
        &["--mask", &mask_path],
        &dir.join("masked.ply"),
    );
    assert_eq!(
        std::fs::read(dir.join("cutout.ply")).unwrap(),
        std::fs::read(dir.join("masked.ply")).unwrap()
    );
    // An opaque RGBA image is no cut-out; a 4 x 4 image deforms with a warning.
    let tiny = dir.join("tiny.png");
    godeform_core::io::image::write_rgb(
        &tiny,
        &godeform_core::render::Image {
            width: 4,
            height: 4,
            pixels: vec![[200, 30, 30]; 16],
        },
    )
    .unwrap();
    let err = run(&tiny, &[], &dir.join("tiny.ply"));
    assert!(
        err.contains("only 4 x 4 pixels") && !err.contains("transparent"),
        "{err}"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

/// An output that cannot be written is refused before any work, and nothing is written;
/// a write that fails after others names the files already written.
#[test]
fn a_deform_that_cannot_write_an_output_writes_none_or_names_what_it_wrote() {
    let dir = fresh_dir("godeform-cli-outputs");
    let s = |p: &Path| p.to_str().unwrap().to_owned();
    let (out, pose) = (dir.join("o.ply"), dir.join("p.json"));
    let base = |extra: &[String]| {
        let mut args: Vec<String> = [
            "deform",
            "--device",
            "cpu",
            "--template",
            "assets/templates/mug/mug_0000",
            "--image",
            "assets/examples/mug/rgb.png",
        ]
        .map(String::from)
        .to_vec();
        args.extend(extra.iter().cloned());
        let args: Vec<&str> = args.iter().map(String::as_str).collect();
        godeform(&args)
    };
    let refused = [
        ("--render", s(&dir.join("missing/r.png")), "does not exist"),
        (
            "--turntable",
            s(&dir.join("missing/t.png")),
            "does not exist",
        ),
        ("--mesh-out", s(&dir), "is a folder"),
        (
            "--mask-out",
            s(&dir.join("nowhere/m.png")),
            "does not exist",
        ),
    ];
    for (flag, at, why) in refused {
        let r = base(&[
            "--out".into(),
            s(&out),
            "--pose-out".into(),
            s(&pose),
            flag.into(),
            at.clone(),
        ]);
        let stderr = String::from_utf8_lossy(&r.stderr);
        assert_eq!(r.status.code(), Some(2), "{flag} {at}: {stderr}");
        assert!(stderr.contains(flag) && stderr.contains(why), "{stderr}");
        let left: Vec<_> = std::fs::read_dir(&dir).unwrap().collect();
        assert!(left.is_empty(), "{flag}: wrote {left:?}");
    }
    // Several images: a folder output that is a file is refused the same way.
    let file = dir.join("file");
    std::fs::write(&file, b"x").unwrap();
    let r = base(&[
        "--image".into(),
        "assets/examples/chair/rgb.png".into(),
        "--out".into(),
        s(&dir.join("many")),
        "--render".into(),
        s(&file),
    ]);
    let stderr = String::from_utf8_lossy(&r.stderr);
    assert_eq!(r.status.code(), Some(2), "{stderr}");
    assert!(stderr.contains("is a file"), "{stderr}");
    std::fs::remove_file(&file).unwrap();
    // A folder no file can be made in (procfs, even for root): the write fails after the
    // PLY and the pose were written, and the error names them.
    if Path::new("/proc/self").is_dir() {
        let r = base(&[
            "--out".into(),
            s(&out),
            "--pose-out".into(),
            s(&pose),
            "--render".into(),
            "/proc/godeform-render.png".into(),
        ]);
        let stderr = String::from_utf8_lossy(&r.stderr);
        assert_eq!(r.status.code(), Some(2), "{stderr}");
        for written in [&out, &pose] {
            assert!(
                written.is_file() && stderr.contains(&s(written)),
                "{stderr}"
            );
        }
        assert!(stderr.contains("/proc/godeform-render.png"), "{stderr}");
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

/// `grasp --hand shadow`: the whole chain from an image (the network's deformation, the
/// template's contact map carried to it) to a Shadow Hand configuration, the same for a
/// seed; its joints named and within their limits, the posed hand as a mesh, a picture;
/// the object given directly as --shape; bad objects refused by name.
#[test]
fn grasp_with_a_hand_synthesises_a_configuration_from_an_image() {
    use godeform_core::io::npy::{NpyArray, NpyData, write_npy};
    let dir = fresh_dir("godeform-cli-hand-grasp");
    let s = |p: &Path| p.to_str().unwrap().to_owned();
    let template = root().join("assets/templates/mug/mug_0000");
    let cloud = godeform_core::io::ply::read_ply(template.join("points.ply"))
        .unwrap()
        .vertices;
    let parts = cloud.property("part").unwrap();
    // The outside of the mug (part 0), where a hand holds it.
    let contact: Vec<f32> = (0..cloud.len())
        .map(|i| f32::from(parts.get_f64(i) == Some(0.0)))
        .collect();
    let map = dir.join("contact.npy");
    write_npy(
        &map,
        &NpyArray::new(vec![contact.len()], NpyData::F32(contact.clone())).unwrap(),
    )
    .unwrap();
    let out = |name: &str| dir.join(name).to_string_lossy().into_owned();
    let map_path = s(&map);
    let run_with = |contacts: [&str; 2], json: &str| {
        godeform_json(&[
            "grasp",
            "--hand",
            "shadow",
            "--template",
            &s(&template),
            "--image",
            &s(&root().join("assets/examples/mug/rgb.png")),
            contacts[0],
            contacts[1],
            "--object-size",
            "0.15",
            "--starts",
            "4",
            "--out",
            &out(json),
            "--hand-mesh",
            &out("hand.glb"),
            "--render",
            &out("hand.png"),
            "--format",
            "json",
        ])
    };
    let run = |json: &str| run_with(["--contacts", &map_path], json);
    let first = run("a.json");
    let grasp = &first["grasp"];
    let hand =
        godeform_core::hand::read_hand(&root().join("assets/hands/shadow/hand.xml")).unwrap();
    let joints = grasp["joints"].as_object().unwrap();
    assert_eq!(joints.len(), hand.joints.len());
    for j in &hand.joints {
        let v = joints[&j.name].as_f64().unwrap();
        let (lo, hi) = j.range.unwrap();
        assert!(
            v >= lo - 1e-12 && v <= hi + 1e-12,
            "{}: {v} outside [{lo}, {hi}]",
            j.name
        );
        assert!(grasp["close"][&j.name].is_number());
    }
    let rows: Vec<Vec<f64>> = serde_json::from_value(grasp["object_from_hand"].clone()).unwrap();
    let m = glam::DMat4::from_cols_array_2d(&std::array::from_fn(|c| {
        std::array::from_fn(|r| rows[r][c])
    }));
    godeform_core::hand::Frame::from_matrix(m).expect("a rigid wrist pose");
    // Five fingertips and the palm.
    assert_eq!(grasp["contacts"].as_array().unwrap().len(), 6);
    assert!(grasp["penetration"].as_f64().unwrap() < 0.02, "{grasp}");
    // The shape folder's mesh, moved with the template, is the surface penetration is
    // measured to.
    assert_eq!(grasp["penetration_to"], "mesh");
    let mesh = godeform_core::io::read_mesh(dir.join("hand.glb")).unwrap();
    assert!(mesh.faces.len() > 1000, "{} faces", mesh.faces.len());
    assert!(godeform_core::io::image::read_rgb(dir.join("hand.png")).is_ok());
    // Every stage of the chain timed, in seconds, and their total.
    let seconds = grasp["seconds"].as_object().unwrap();
    let mut keys: Vec<&str> = seconds.keys().map(String::as_str).collect();
    keys.sort_unstable();
    assert_eq!(
        keys,
        ["deform", "hand", "search", "total", "transfer"],
        "{seconds:?}"
    );
    let sum: f64 = ["hand", "deform", "transfer", "search"]
        .iter()
        .map(|k| seconds[*k].as_f64().unwrap())
        .inspect(|t| assert!(*t >= 0.0))
        .sum();
    assert!((seconds["total"].as_f64().unwrap() - sum).abs() < 1e-9);
    assert!(seconds["search"].as_f64().unwrap() > 0.0);
    // The same seed, the same grasp (the timings aside).
    let second = run("b.json");
    let strip = |mut v: serde_json::Value| {
        v["grasp"]["seconds"] = serde_json::Value::Null;
        v["out"] = serde_json::Value::Null;
        v
    };
    let first = strip(first);
    assert_eq!(first, strip(second));
    // The same map named as the template's part: the same grasp.
    let by_part = run_with(["--contact-part", "outside"], "by-part.json");
    assert_eq!(strip(by_part), first);

    // The object as points with normals and its own map, without and with its mesh (the
    // template's own: the shape is the undeformed template).
    let shape = s(&template.join("points.ply"));
    let on_shape = |extra: &[&str], json: &str| {
        let out = out(json);
        let args = [
            &[
                "grasp",
                "--hand",
                "shadow",
                "--shape",
                &shape,
                "--contacts",
                &map_path,
                "--object-size",
                "0.15",
                "--starts",
                "2",
                "--out",
                &out,
                "--format",
                "json",
            ][..],
            extra,
        ]
        .concat();
        godeform_json(&args)
    };
    let direct = on_shape(&[], "c.json");
    assert!(direct["grasp"]["joints"].is_object());
    assert_eq!(direct["grasp"]["penetration_to"], "points");
    // A shape read, not deformed: its stage is `read`.
    let mut keys: Vec<&str> = direct["grasp"]["seconds"]
        .as_object()
        .unwrap()
        .keys()
        .map(String::as_str)
        .collect();
    keys.sort_unstable();
    assert_eq!(keys, ["hand", "read", "search", "total"]);
    let meshed = on_shape(&["--mesh", &s(&template.join("mesh.ply"))], "d.json");
    assert_eq!(meshed["grasp"]["penetration_to"], "mesh");

    let refused = |args: &[&str], why: &str| {
        let o = godeform(args);
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success() && err.contains(why), "{args:?}: {err}");
    };
    let base = ["grasp", "--hand", "shadow", "--shape"];
    refused(
        &[
            &base[..],
            &[&s(&template.join("points.ply")), "--contacts", &s(&map)],
        ]
        .concat(),
        "--object-size",
    );
    refused(
        &[
            &base[..],
            &[
                &s(&template.join("points.ply")),
                "--contacts",
                &s(&map),
                "--object-size",
                "0.1",
                "--mesh",
                &s(&template.join("points.ply")),
            ],
        ]
        .concat(),
        "has no faces",
    );
    let zeros = dir.join("zeros.npy");
    write_npy(
        &zeros,
        &NpyArray::new(vec![contact.len()], NpyData::F32(vec![0.0; contact.len()])).unwrap(),
    )
    .unwrap();
    refused(
        &[
            &base[..],
            &[
                &s(&template.join("points.ply")),
                "--contacts",
                &s(&zeros),
                "--object-size",
                "0.1",
            ],
        ]
        .concat(),
        "contact map: is empty",
    );
    let bare = dir.join("bare.ply");
    godeform_core::io::ply::write_ply_cloud(
        &bare,
        &godeform_core::PointCloud::from_positions(cloud.positions.clone()),
        godeform_core::io::ply::Encoding::Ascii,
    )
    .unwrap();
    refused(
        &[
            &base[..],
            &[&s(&bare), "--contacts", &s(&map), "--object-size", "0.1"],
        ]
        .concat(),
        "no normals",
    );
    refused(
        &[
            "grasp",
            "--hand",
            "shadow",
            "--template",
            &s(&template),
            "--deformed",
            &s(&bare),
            "--object-size",
            "0.1",
        ],
        "--contacts",
    );
    // A part the template does not have, named with the ones it has; a template file
    // without part labels.
    let template_points = template.join("points.ply");
    let by_part = |template: &str| {
        vec![
            "grasp".to_owned(),
            "--hand".into(),
            "shadow".into(),
            "--template".into(),
            template.into(),
            "--deformed".into(),
            s(&template_points),
            "--contact-part".into(),
            "rim".into(),
            "--object-size".into(),
            "0.1".into(),
        ]
    };
    let args = by_part(&s(&template));
    refused(
        &args.iter().map(String::as_str).collect::<Vec<_>>(),
        r#"its parts are ["handle", "inside", "outside"]"#,
    );
    let args = by_part(&s(&template_points));
    refused(
        &args.iter().map(String::as_str).collect::<Vec<_>>(),
        "must be a dataset shape folder with part labels",
    );
}
