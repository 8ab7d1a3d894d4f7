use std::collections::HashMap;
use std::path::{Path, PathBuf};

use godeform_core::data::appearance::{Appearance, jpeg_round_trip, render_fixed};
use godeform_core::data::dataset::{
    DatasetConfig, Manifest, Role, generate_dataset, plan, shape_dir, write_shape,
};
use godeform_core::io::camera_json::read_camera;
use godeform_core::io::image::{read_depth, read_mask, read_rgb};
use godeform_core::io::npy::{NpyData, read_npy};
use godeform_core::io::read_mesh;
use godeform_core::render::{Image, rasterize_mesh};

use crate::common::files;

fn tmp(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("godeform-app-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

fn small(appearance: Appearance, seed: u64) -> DatasetConfig {
    DatasetConfig {
        seed,
        shapes_per_category: 8,
        templates: 2,
        resolution: 48,
        points: 64,
        dense_points: 64,
        views: 3,
        appearance,
        ..DatasetConfig::default()
    }
}

fn generate(root: &Path, config: &DatasetConfig) -> Manifest {
    generate_dataset(root, config, |_, _, _| {}).unwrap()
}

#[test]
fn appearances_parse_by_name_and_refuse_others_naming_them() {
    for a in Appearance::ALL {
        assert_eq!(a.name().parse::<Appearance>().unwrap(), a);
    }
    let e = "textured".parse::<Appearance>().unwrap_err().to_string();
    assert!(
        e.contains("textured") && e.contains("parts, plain or random"),
        "{e}"
    );
    // A manifest written before appearances were recorded reads as `parts`.
    let mut json: serde_json::Value = serde_json::to_value(small(Appearance::Parts, 1)).unwrap();
    json.as_object_mut().unwrap().remove("appearance");
    let old: DatasetConfig = serde_json::from_value(json).unwrap();
    assert_eq!(old.appearance, Appearance::Parts);
}

/// The shipped example images were rendered before appearances existed; `parts` must
/// reproduce them byte for byte (and their cameras).
#[test]
fn parts_renders_are_byte_for_byte_the_shipped_examples() {
    let examples = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../assets/examples");
    let config = DatasetConfig {
        seed: 200,
        shapes_per_category: 220,
        templates: 10,
        resolution: 128,
        views: 8,
        points: 1024,
        appearance: Appearance::Parts,
        ..DatasetConfig::default()
    };
    let manifest = plan(&config).unwrap();
    let root = tmp("examples");
    let mut checked = 0;
    for dir in std::fs::read_dir(&examples).unwrap() {
        let dir = dir.unwrap().path();
        let source = std::fs::read_to_string(dir.join("source.txt")).unwrap();
        let id = source.split_whitespace().next().unwrap();
        let entry = manifest.shapes.iter().find(|e| e.id == id).unwrap();
        std::fs::create_dir_all(shape_dir(&root, entry).unwrap().parent().unwrap()).unwrap();
        write_shape(&root, entry, &manifest).unwrap();
        let view = shape_dir(&root, entry).unwrap().join("views/00");
        for name in ["rgb.png", "camera.json"] {
            assert!(
                std::fs::read(view.join(name)).unwrap() == std::fs::read(dir.join(name)).unwrap(),
                "{id}: {name} differs from {}",
                dir.display()
            );
        }
        checked += 1;
    }
    assert!(checked >= 10, "only {checked} examples");
    std::fs::remove_dir_all(&root).unwrap();
}

#[test]
fn random_renders_are_deterministic_per_seed_and_thread_count_and_differ_by_seed() {
    let run = |threads: usize, seed: u64, name: &str| {
        let root = tmp(name);
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        pool.install(|| generate(&root, &small(Appearance::Random, seed)));
        let out = files(&root);
        std::fs::remove_dir_all(&root).unwrap();
        out
    };
    let one = run(1, 3, "det1");
    let two = run(2, 3, "det2");
    assert!(one == two, "the thread count changed a random dataset");
    let other = run(2, 4, "det3");
    let rgb = |f: &[(PathBuf, Vec<u8>)]| -> Vec<Vec<u8>> {
        f.iter()
            .filter(|(p, _)| p.ends_with("views/00/rgb.png"))
            .map(|(_, b)| b.clone())
            .collect()
    };
    assert_ne!(rgb(&one), rgb(&other));
}

/// Per random target: the stored mask is exactly the object's pixels (those of a plain
/// render from the stored camera, and the non-zero depth), whatever the background; and
/// a good share of the backgrounds are not white.
#[test]
fn the_stored_mask_is_the_object_on_every_background() {
    let root = tmp("mask");
    let manifest = generate(&root, &small(Appearance::Random, 11));
    let (mut targets, mut coloured_backgrounds) = (0, 0);
    for entry in manifest.shapes.iter().filter(|e| e.role != Role::Template) {
        let dir = shape_dir(&root, entry).unwrap();
        let view = dir.join("views/00");
        let mask = read_mask(view.join("mask.png")).unwrap();
        let camera = read_camera(view.join("camera.json")).unwrap();
        let mesh = read_mesh(dir.join("mesh.ply")).unwrap();
        let NpyData::U32(parts) = read_npy(dir.join("face_parts.npy")).unwrap().data else {
            panic!("face parts are not u32");
        };
        let plain = render_fixed(&mesh, &parts, Appearance::Plain, &camera).unwrap();
        assert_eq!(mask, plain.mask, "{}", entry.id);
        let depth = read_depth(view.join("depth.png")).unwrap();
        assert!(
            depth
                .pixels
                .iter()
                .zip(&mask.pixels)
                .all(|(&d, &m)| (d > 0.0) == m)
        );
        let rgb = read_rgb(view.join("rgb.png")).unwrap();
        let white_background = rgb
            .pixels
            .iter()
            .zip(&mask.pixels)
            .filter(|(_, m)| !**m)
            .all(|(c, _)| c.iter().all(|&v| v >= 235));
        coloured_backgrounds += usize::from(!white_background);
        targets += 1;
    }
    assert!(targets > 50);
    assert!(
        coloured_backgrounds * 2 > targets,
        "{coloured_backgrounds} of {targets}"
    );
    // Template views are plain: one grey on white, as a user's template renders.
    let template = manifest
        .shapes
        .iter()
        .find(|e| e.role == Role::Template)
        .unwrap();
    let rgb = read_rgb(shape_dir(&root, template).unwrap().join("views/00/rgb.png")).unwrap();
    assert!(rgb.pixels.iter().all(|c| c[0] == c[1] && c[1] == c[2]));
    std::fs::remove_dir_all(&root).unwrap();
}

/// Mutual information (bits) between the colour of an object pixel (4 levels per channel)
/// and its part name, over the target views of each category of a dataset, divided by
/// the part's entropy and averaged over categories: 1 when the colour tells the part, 0
/// when it tells nothing. With `shuffle`, each shape's part names are permuted at random
/// first: the null model, which keeps what a single render shows (its parts differ) but
/// breaks any link between a colour and a part's role across shapes.
fn colour_part_information(root: &Path, manifest: &Manifest, shuffle: bool) -> f64 {
    let mut per_category: HashMap<String, HashMap<(u32, String), f64>> = HashMap::new();
    for entry in manifest.shapes.iter().filter(|e| e.role != Role::Template) {
        let dir = shape_dir(root, entry).unwrap();
        let view = dir.join("views/00");
        let camera = read_camera(view.join("camera.json")).unwrap();
        let mesh = read_mesh(dir.join("mesh.ply")).unwrap();
        let NpyData::U32(face_parts) = read_npy(dir.join("face_parts.npy")).unwrap().data else {
            panic!("face parts are not u32");
        };
        let mut names: Vec<String> =
            serde_json::from_str(&std::fs::read_to_string(dir.join("parts.json")).unwrap())
                .unwrap();
        if shuffle {
            let mut rng = godeform_core::rng::Rng::new(entry.shape_seed);
            for i in (1..names.len()).rev() {
                names.swap(i, rng.below(i as u64 + 1) as usize);
            }
        }
        let raster = rasterize_mesh(&mesh, &camera).unwrap();
        let rgb: Image<[u8; 3]> = read_rgb(view.join("rgb.png")).unwrap();
        for (c, &f) in rgb.pixels.iter().zip(&raster.face.pixels) {
            if f == u32::MAX {
                continue;
            }
            let bin = c.iter().fold(0u32, |acc, &v| acc * 4 + u32::from(v / 64));
            let part = names[face_parts[f as usize] as usize].clone();
            let joint = per_category.entry(entry.category.clone()).or_default();
            *joint.entry((bin, part)).or_default() += 1.0;
        }
    }
    let shares: Vec<f64> = per_category
        .values()
        .map(normalised_information)
        .filter(|s| s.is_finite())
        .collect();
    shares.iter().sum::<f64>() / shares.len() as f64
}

/// `I(colour; part) / H(part)` of a joint histogram (NaN when the part is constant).
fn normalised_information(joint: &HashMap<(u32, String), f64>) -> f64 {
    let total: f64 = joint.values().sum();
    let (mut colour, mut part) = (HashMap::new(), HashMap::new());
    for ((c, p), n) in joint {
        *colour.entry(*c).or_insert(0.0) += n / total;
        *part.entry(p.clone()).or_insert(0.0) += n / total;
    }
    let mi: f64 = joint
        .iter()
        .map(|((c, p), n)| {
            let pj = n / total;
            pj * (pj / (colour[c] * part[p])).log2()
        })
        .sum();
    let h: f64 = part.values().map(|p| -p * p.log2()).sum();
    mi / h
}

#[test]
fn the_colour_no_longer_tells_the_part_in_random_renders() {
    let root = tmp("mi");
    let mut config = small(Appearance::Parts, 21);
    config.shapes_per_category = 24;
    let mut measure = |appearance| {
        config.appearance = appearance;
        let manifest = generate(&root, &config);
        let out = [false, true].map(|s| colour_part_information(&root, &manifest, s));
        std::fs::remove_dir_all(&root).unwrap();
        out
    };
    let ([parts, parts_null], [random, random_null]) =
        (measure(Appearance::Parts), measure(Appearance::Random));
    eprintln!(
        "colour-to-part information: parts {parts:.3} (shuffled {parts_null:.3}), random {random:.3} (shuffled {random_null:.3})"
    );
    assert!(
        parts > parts_null + 0.3,
        "part colours tell {parts:.3} of the part"
    );
    assert!(
        random < random_null + 0.05,
        "random colours tell {random:.3} of the part, against {random_null:.3} by chance"
    );
}

#[test]
fn jpeg_re_encoding_keeps_the_picture_and_loses_detail_with_quality() {
    let mut rng = godeform_core::rng::Rng::new(9);
    let image = Image {
        width: 40,
        height: 24,
        pixels: (0..40 * 24)
            .map(|i| {
                let (x, y) = (i % 40, i / 40);
                let noise = (rng.next_f64() * 40.0) as u8;
                [
                    ((x * 5) as u8).wrapping_add(noise),
                    (y * 10) as u8,
                    128u8.wrapping_add(noise),
                ]
            })
            .collect(),
    };
    let error = |q: u8| {
        let out = jpeg_round_trip(&image, q).unwrap();
        assert_eq!((out.width, out.height), (40, 24));
        let sum: f64 = out
            .pixels
            .iter()
            .flatten()
            .zip(image.pixels.iter().flatten())
            .map(|(&a, &b)| (f64::from(a) - f64::from(b)).abs())
            .sum();
        sum / (40.0 * 24.0 * 3.0)
    };
    let (fine, coarse) = (error(95), error(20));
    assert!(fine < 8.0, "quality 95: mean error {fine}");
    assert!(
        coarse > fine,
        "quality 20 ({coarse}) should lose more than 95 ({fine})"
    );
    assert_eq!(
        jpeg_round_trip(&image, 50).unwrap(),
        jpeg_round_trip(&image, 50).unwrap()
    );
}
